"""What happens around the step 2 loop, one small class each.

* :class:`GreedyEvaluation` — every ``eval_interval_episodes`` episodes, play the held-out
  episodes greedily and keep the best network so far as ``best.pt`` (ranked by
  :func:`evaluation_rank`);
* :class:`SnapshotEnsemble` — the ``ensemble_size`` best-evaluated networks
  (``snapshots.pt``), and at the end ``best.pt`` as their snapshot ensemble with the final one;
* :class:`ForceBudget` — the force budget's Lagrange multiplier, stepped after each evaluation;
* :class:`LossLog` — the means of the update statistics, one ``losses.csv`` row per interval;
* :class:`CheckpointSchedule` — when ``model.pt`` is due;
* :class:`WallClock` — the optional wall-clock cap (``cellsim train --minutes``).

Each keeps its own state and gives it to the checkpoint (``counters``) so that ``--resume``
restores it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

import cellsim
from agents.dqn.agent import UpdateStats
from agents.dqn.checkpoint import CHECKPOINT_FORMAT, DQNPolicy
from agents.evaluate import episode_seeds, run_episode
from cellsim.errors import CellsimError
from cellsim.fileio import atomic_path

__all__ = [
    "EVAL_SEED_ROOT",
    "CheckpointSchedule",
    "ForceBudget",
    "GreedyEvaluation",
    "LossLog",
    "SnapshotEnsemble",
    "WallClock",
    "evaluation_rank",
    "next_multiplier",
]

EVAL_SEED_ROOT = 7_000_000
"""In-training greedy evaluations play ``episode_seeds(EVAL_SEED_ROOT + seed, eval_episodes)``:
the same held-out episodes every time, disjoint from training and from ``cellsim evaluate``'s
usual small seeds."""

MULTIPLIER_LR = 10.0
"""The force budget multiplier's change per evaluation per unit of relative overshoot."""

MULTIPLIER_MAX = 200.0
"""The force budget multiplier's ceiling."""


def evaluation_rank(entry: Mapping[str, Any]) -> tuple[float, float, float]:
    """How greedy evaluations are ordered for ``best.pt`` and the ensemble (higher is better).

    Success first, then (with a force budget) the least relative overshoot of the budget
    (``entry["over"]``, 0 without one), then the mean return of Eq. 5.
    """
    return (entry["success"], -entry.get("over", 0.0), entry["return"])


def next_multiplier(
    multiplier: float,
    force_n: float,
    budget_n: float,
    lr: float = MULTIPLIER_LR,
    ceiling: float = MULTIPLIER_MAX,
) -> float:
    """One step of the force budget's Lagrange multiplier (projected gradient ascent).

    ``multiplier + lr × clip(force_n / budget_n − 1, −1, 1)``, clipped to ``[0, ceiling]``: it
    grows while the evaluated force is over the budget and shrinks while under, by at most
    ``lr`` per step. A NaN force (no successful evaluation episode) leaves it unchanged.
    """
    if not math.isfinite(force_n):
        return float(multiplier)
    overshoot = float(np.clip(force_n / budget_n - 1.0, -1.0, 1.0))
    return float(np.clip(multiplier + lr * overshoot, 0.0, ceiling))


class ForceBudget:
    """A budget on the greedy evaluations' mean total force, kept by a Lagrange multiplier.

    Parameters
    ----------
    budget_n : float or None
        The budget [N] (None: no budget; the multiplier stays 0).
    multiplier : float, default 0.0
        The multiplier so far (a resumed run's).
    """

    def __init__(self, budget_n: float | None, multiplier: float = 0.0) -> None:
        self.budget_n = budget_n
        self.multiplier = float(multiplier)

    @property
    def active(self) -> bool:
        """Whether there is a budget."""
        return self.budget_n is not None

    def overshoot(self, force_n: float, solved: bool) -> float:
        """How far over the budget a force is, relative (∞ for an evaluation that solved none)."""
        assert self.budget_n is not None
        return max(0.0, force_n / self.budget_n - 1.0) if solved else math.inf

    def step(self, force_n: float) -> None:
        """Raise or lower the multiplier after an evaluation of mean force ``force_n``."""
        if self.budget_n is not None:
            self.multiplier = next_multiplier(self.multiplier, force_n, self.budget_n)

    def counters(self) -> dict[str, float]:
        """Its part of the checkpoint's counters."""
        if self.budget_n is None:
            return {}
        return {"force_multiplier": self.multiplier, "force_budget_n": self.budget_n}


class SnapshotEnsemble:
    """The ``size`` best-evaluated networks so far, saved in ``path`` (``snapshots.pt``).

    At the end :meth:`members` gives the final network and the ``size − 1`` best-evaluated
    ones before it: the snapshot ensemble ``best.pt`` acts with (their mean Q-values).
    """

    def __init__(self, size: int, path: Path) -> None:
        self.size = int(size)
        self.path = Path(path)
        self.snapshots: list[dict[str, Any]] = []

    def load(self) -> None:
        """Restore the candidates of a resumed run."""
        if self.size <= 1 or not self.path.is_file():
            return
        try:
            self.snapshots = list(torch.load(self.path, weights_only=True)["snapshots"])
        except Exception:  # the unpickler raises many types on garbage
            raise CellsimError(
                f"{self.path} is not readable: delete it to resume without the ensemble's"
                " earlier candidates"
            ) from None

    def offer(self, entry: Mapping[str, Any], network: torch.nn.Module) -> None:
        """Keep the evaluated network if it is among the ``size`` best so far."""
        if self.size <= 1:
            return
        full = len(self.snapshots) >= self.size
        if full and evaluation_rank(entry) <= min(map(evaluation_rank, self.snapshots)):
            return  # ties go to the older network; nothing to copy
        state = {k: v.detach().clone() for k, v in network.state_dict().items()}
        ranked = sorted(
            [*self.snapshots, {**entry, "network": state}], key=evaluation_rank, reverse=True
        )
        self.snapshots = ranked[: self.size]
        with atomic_path(self.path) as tmp:
            torch.save({"format": CHECKPOINT_FORMAT, "snapshots": self.snapshots}, tmp)

    def members(self, final: torch.nn.Module, update: int) -> tuple[list[dict], list[int]]:
        """The ensemble's state dicts, the final network's first, and their episodes."""
        before = [e for e in self.snapshots if e["update"] != update]
        members = [final.state_dict(), *(e["network"] for e in before)][: self.size]
        episodes = [e["episode"] for e in before]
        return members, episodes


class GreedyEvaluation:
    """Held-out greedy evaluations during step 2; the best network so far is ``best.pt``.

    Parameters
    ----------
    cfg : agents.dqn.config.TrainConfig
        ``eval_interval_episodes``, ``eval_episodes``, ``seed`` and the env's settings.
    best_path : pathlib.Path
        Where the best network is saved.
    budget : ForceBudget
        Ranks by the force's overshoot, and is stepped after each evaluation.
    ensemble : SnapshotEnsemble
        Offered every evaluated network.
    """

    def __init__(
        self, cfg: Any, best_path: Path, budget: ForceBudget, ensemble: SnapshotEnsemble
    ) -> None:
        self.cfg = cfg
        self.best_path = Path(best_path)
        self.budget, self.ensemble = budget, ensemble
        self.seeds = episode_seeds(EVAL_SEED_ROOT + cfg.seed, cfg.eval_episodes)
        self.best = {"success": -1.0, "return": -math.inf, "episode": -1, "over": None}
        self.evals = 0
        self.last_seconds = 0.0  # how long the last evaluation took [s]
        self._env: Any = None

    def due(self, episodes: int, env_steps: int) -> bool:
        """Whether an evaluation follows the episode just ended."""
        interval = self.cfg.eval_interval_episodes
        return bool(interval) and episodes % interval == 0 and env_steps > self.cfg.learning_starts

    def play(self, policy: DQNPolicy) -> dict[str, float]:
        """Success rate, mean return and mean force (successes) of ``policy`` on the seeds."""
        if self._env is None:
            self._env = cellsim.make_env(**self.cfg.env_kwargs())
        played = [run_episode(policy, self._env, seed) for seed in self.seeds]
        solved = [e.total_force_n for e in played if e.success]
        return {
            "success": sum(e.success for e in played) / len(played),
            "return": math.fsum(e.ret for e in played) / len(played),
            "force": math.fsum(solved) / len(solved) if solved else math.nan,  # as evaluate
            "solved": bool(solved),
        }

    def __call__(
        self,
        policy: DQNPolicy,
        network: torch.nn.Module,
        where: Mapping[str, int],
        save_best: Callable[[], None],
    ) -> dict[str, Any]:
        """Evaluate; keep the network as best.pt if it is the best so far; the CSV row."""
        t0 = time.perf_counter()
        result = self.play(policy)
        entry = {"success": result["success"], "return": result["return"]}
        if self.budget.active:  # a failed evaluation counts as far over the budget
            entry["over"] = self.budget.overshoot(result["force"], result["solved"])
        self.evals += 1
        self.ensemble.offer({**entry, **where}, network)
        improved = evaluation_rank(entry) > evaluation_rank(self._best_entry())
        if improved:
            self.best = {**entry, "episode": where["episode"], "over": entry.get("over")}
            save_best()
        self.budget.step(result["force"])  # the multiplier for what follows
        self.last_seconds = time.perf_counter() - t0
        return {
            "episode": where["episode"],
            "update": where["update"],
            "success": entry["success"],
            "return": entry["return"],
            "best": improved,
            "total_force_n": result["force"],
            "force_multiplier": self.budget.multiplier,
        }

    def _best_entry(self) -> dict[str, float]:
        over = self.best["over"]
        return {
            "success": self.best["success"],
            "return": self.best["return"],
            "over": 0.0 if over is None else over,
        }

    def counters(self) -> dict[str, Any]:
        """Its part of the checkpoint's counters."""
        out = {
            "evals": self.evals,
            "best_success": self.best["success"],
            "best_return": self.best["return"],
            "best_episode": self.best["episode"],
        }
        if self.best["over"] is not None:
            out["best_over"] = self.best["over"]
        return out

    def load_counters(self, counters: Mapping[str, Any]) -> None:
        """Restore :meth:`counters` (from the checkpoint, or a newer ``best.pt``'s)."""
        self.evals = int(counters.get("evals", self.evals))
        self.best = {
            "success": counters.get("best_success", self.best["success"]),
            "return": counters.get("best_return", self.best["return"]),
            "episode": counters.get("best_episode", self.best["episode"]),
            "over": counters.get("best_over", self.best["over"]),
        }

    def close(self) -> None:
        """Close its env."""
        if self._env is not None:
            self._env.close()


class LossLog:
    """The update statistics' means over ``interval`` updates, as ``losses.csv`` rows."""

    def __init__(self, interval: int) -> None:
        self.interval = int(interval)
        self.stats: list[UpdateStats] = []

    def add(self, stats: UpdateStats, updates: int) -> dict[str, float] | None:
        """Fold in one update's statistics; the row's means when ``updates`` ends an interval."""
        self.stats.append(stats)
        if updates % self.interval:
            return None
        columns = np.array(self.stats, dtype=np.float64).T.copy()  # contiguous rows
        self.stats = []
        return dict(
            zip(
                ("loss", "td_loss", "margin_loss", "q_mean", "grad_norm"),
                map(np.mean, columns),
                strict=True,
            )
        )


class CheckpointSchedule:
    """Checkpoints every ``interval`` updates."""

    def __init__(self, interval: int, updates: int) -> None:
        self.interval = int(interval)
        self.next = (int(updates) // self.interval + 1) * self.interval

    def due(self, updates: int) -> bool:
        """Whether a checkpoint is due at ``updates`` (then the next one is scheduled)."""
        if updates < self.next:
            return False
        self.next += self.interval
        return True


class WallClock:
    """The run's wall time, and an optional cap on it (``cellsim train --minutes``).

    Parameters
    ----------
    minutes : float or None
        The cap over every invocation of the run (None: none).
    so_far_s : float, default 0.0
        Wall time of earlier invocations (a resumed run's).
    """

    def __init__(self, minutes: float | None, so_far_s: float = 0.0) -> None:
        self.cap_s = 60.0 * minutes if minutes else math.inf
        self.so_far_s = float(so_far_s)
        self.start = time.perf_counter()
        self.stopped = False

    def __call__(self) -> float:
        """Wall time of the run so far [s]."""
        return self.so_far_s + time.perf_counter() - self.start

    def out_of_time(self, reserve_s: float = 0.0) -> bool:
        """Whether the cap leaves less than ``reserve_s`` (recorded in :attr:`stopped`)."""
        if self() + reserve_s >= self.cap_s:
            self.stopped = True
        return self.stopped
