"""Two-step DQN training with prior knowledge (the paper, Sections II-C and III).

Read top to bottom, as CleanRL's ``dqn.py``:

1. **Setup** — one seeding block (numpy ``Generator`` for everything the loop draws, torch for
   the network init), the env from :func:`cellsim.make_env`, the Q-network and its target, Adam,
   the replay memory (:class:`agents.dqn.buffers.FrameReplay`) and the demonstration buffer.
2. **Step 0** (``state_estimator``, the ``fast`` pixel preset) — a CNN is fitted to read the
   state vector from the demonstrations' frames (:func:`agents.dqn.estimator.fit_estimator`,
   ``estimator_time_min``); from then on the agent's observations are its stacked estimates
   (:class:`agents.dqn.estimator.EstimatedStateEnv`), the demonstrations' included, and the
   Q-network is an MLP on them. The fitted estimator is saved in every checkpoint. With
   ``turn_threshold_deg`` > 0 the stroke memory takes "the move turned the cell" from the image
   moments of the last two frames instead of the estimator's classifier.
3. **Step 1** (``prior_step1``) — ``pretrain_updates`` updates on batches of demonstrations
   only; no env interaction.
4. **Step 2** — ε-greedy interaction starting from step 1's network: ``learning_starts``
   observation frames, then one batch of ``gradient_steps`` updates every ``train_frequency``
   env steps; each batch mixes the agent's replay and (``prior_step2``) a fixed share of
   demonstrations. ε anneals from ``epsilon_start`` to ``epsilon_end`` over
   ``epsilon_anneal_frames`` frames. A truncated episode (step limit) bootstraps from its final
   observation; a terminated one (success, out of sight) does not. Each episode's seed is
   logged; with ``replay_failed_fraction`` > 0 a share of the episodes replays the scene of a
   failed one until it is solved (:class:`FailedScenes`); with ``hard_start_fraction`` > 0
   that share of the episodes are new scenes whose polar body starts at least
   ``hard_start_deg`` from three o'clock (the seed redrawn until one does), where the
   failures are. With ``ema_tau`` > 0 the policy is a Polyak average of the online network
   (:func:`polyak_update`). With ``force_weight_scale`` ≠ 1 the training env's force penalty
   (Eq. 5) is multiplied and the demonstrations' rewards re-weighed from their per-step
   forces; with ``excess_force_weight_scale`` > 0 the force beyond each turn's threshold
   (F_I − F_I,min, Eq. 3) is charged besides, to the agent's transitions and the
   demonstrations' alike (:func:`charge_excess_force`); with ``force_budget_fraction`` > 0 a
   Lagrange multiplier adds to that charge, raised or lowered after each greedy evaluation by how
   far its mean total force is from the budget, a fraction of the demonstrator's force on the same
   scenes (:func:`budget_reference_n`, :func:`next_multiplier`);
   the excess is then stored as each transition's cost and charged at sampling time, so the
   whole replay always pays the current multiplier; with ``exit_penalty`` > 0 the agent's
   exits from the field of view are stored with that much less reward (the demonstrations have
   none); the logged returns, the evaluations and ``best.pt``'s choice keep the paper's reward
   (with a force budget the choice looks at the force after the success).
   With ``ensemble_size`` N > 1 the N best-evaluated networks are kept (``DIR/snapshots.pt``)
   and at the end ``best.pt`` becomes a snapshot ensemble: the final network and the N − 1
   best before it, acting on their mean Q-values (:class:`agents.dqn.networks.QEnsemble`).

The four variants of the paper's comparison are ``prior_step1`` × ``prior_step2``
(:data:`agents.dqn.config.VARIANTS`). Every ``checkpoint_interval`` updates and at the end,
``DIR/model.pt`` (and ``DIR/replay.npz``, the replay memory) are written atomically; ``resume``
continues from there. ``DIR/levels.json`` holds the human (demonstrations) and random levels of
the paper's Fig. 5/6; ``DIR/summary.json`` the final counters, throughput and time split.
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import cellsim
from agents.demos import excess_force_n, load_demos
from agents.dqn.buffers import FrameReplay, MixedSampler
from agents.dqn.checkpoint import CHECKPOINT_FORMAT, DQNPolicy, load_checkpoint, save_checkpoint
from agents.dqn.config import DEMO_POLICIES, TrainConfig, resolve_threads
from agents.dqn.estimator import (
    EstimatedStateEnv,
    EstimatorTuner,
    StateEstimator,
    VisitedFrames,
    estimated_states,
    fit_estimator,
)
from agents.dqn.logging import MetricsLogger
from agents.dqn.losses import dqn_loss
from agents.dqn.networks import make_network, numpy_forward
from agents.dqn.schedules import EpsilonSchedule
from agents.dqn.tip_reader import TipReader, pipettes_of
from agents.evaluate import episode_seeds, run_episode
from cellsim.errors import CellsimError
from cellsim.fileio import atomic_path, atomic_write_text
from cellsim.task import ACTION_DELTAS_UM, RewardWeights

__all__ = [
    "FailedScenes",
    "TrainResult",
    "demo_levels",
    "load_demo_arrays",
    "polyak_update",
    "random_levels",
    "train",
]

SUCCESS_WINDOW = 100
"""Episodes in the running success rate of the progress bar (the paper averages per 100)."""

EVAL_SEED_ROOT = 7_000_000
"""In-training greedy evaluations play ``episode_seeds(EVAL_SEED_ROOT + seed, eval_episodes)``:
the same held-out episodes every time, disjoint from training and from ``cellsim evaluate``'s
usual small seeds."""


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train` produced.

    Attributes
    ----------
    out_dir : pathlib.Path
        Run directory.
    checkpoint : pathlib.Path
        ``out_dir / "model.pt"``.
    summary : dict
        Content of ``summary.json``: counters, throughput, time split, last-100 metrics.
    """

    out_dir: Path
    checkpoint: Path
    summary: dict[str, Any]

    @property
    def policy_path(self) -> Path:
        """The network to deploy: ``best.pt`` if the run kept one, else ``model.pt``."""
        best = self.out_dir / "best.pt"
        return best if best.is_file() else self.checkpoint


# ---------------------------------------------------------------------- policy averaging
@torch.no_grad()
def polyak_update(average: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    """Move every parameter of ``average`` the fraction ``tau`` of the way to ``online``'s.

    ``θ_avg ← (1 − τ)·θ_avg + τ·θ``: an exponential moving average over about 1/τ updates.
    The greedy policy of a DQN changes at almost every update ("policy churn"); the average
    changes slowly, so the network that is evaluated and kept is not a lucky or unlucky
    snapshot (weight averaging for stability, as in Nikishin et al. 2018).
    """
    for avg, cur in zip(average.parameters(), online.parameters(), strict=True):
        avg.lerp_(cur, float(tau))


# ---------------------------------------------------------------------- episode scenes
class FailedScenes:
    """Scenes of failed training episodes, replayed until the agent solves them.

    Every step 2 episode starts from ``env.reset(seed=s)``; the seed fixes the whole scene (cell
    shape, mechanics, polar body, pipette start). With probability ``fraction`` a new episode
    replays the seed of a failed episode not yet solved instead of a new one, so the hard scenes
    (rotations of more than 120°, which need two strokes within the step limit) are practised
    more often, as in prioritised level replay (Jiang et al. 2021). A replayed scene that
    succeeds is dropped.

    Parameters
    ----------
    fraction : float
        Probability of replaying a kept failure (0: every episode is new, the paper's loop).
    capacity : int
        Most recent failures kept.
    """

    def __init__(self, fraction: float, capacity: int) -> None:
        self.fraction = float(fraction)
        self._seeds: deque[int] = deque(maxlen=int(capacity))

    def __len__(self) -> int:
        return len(self._seeds)

    def draw(self, rng: np.random.Generator) -> int:
        """The seed of the next episode: a new one, or a kept failure."""
        seed = int(rng.integers(2**31))
        if self.fraction > 0 and self._seeds and rng.random() < self.fraction:
            seed = self._seeds[int(rng.integers(len(self._seeds)))]
        return seed

    def record(self, seed: int, success: bool) -> None:
        """Keep a failed episode's seed; forget a solved one."""
        if self.fraction <= 0:
            return
        if success:
            if seed in self._seeds:
                self._seeds.remove(seed)
        elif seed not in self._seeds:
            self._seeds.append(int(seed))

    def seeds(self) -> list[int]:
        """The kept seeds, oldest first (saved in checkpoints)."""
        return list(self._seeds)

    def load(self, seeds: Sequence[int]) -> None:
        """Restore :meth:`seeds` from a checkpoint."""
        self._seeds.clear()
        self._seeds.extend(int(s) for s in seeds)


# ---------------------------------------------------------------------- demonstrations
def load_demo_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """Arrays of a demonstrations ``.npz`` (:func:`agents.demos.load_demos`).

    Raises
    ------
    CellsimError
        If the file is missing, unreadable or not a cellsim demonstrations file.
    """
    from agents.demos import load_demos

    return load_demos(path).arrays()


def _add_per_step(
    data: Mapping[str, np.ndarray], key: str, per_unit: float
) -> dict[str, np.ndarray]:
    """The arrays with ``per_unit × data[key]`` added to every reward (float64 sum, float32 out)."""
    rewards = np.asarray(data["rewards"], dtype=np.float64)
    rewards = rewards + float(per_unit) * np.asarray(data[key], dtype=np.float64)
    return {**data, "rewards": rewards.astype(np.float32)}


def reweigh_force(
    data: Mapping[str, np.ndarray], extra_force_per_n: float, source: object = "in memory"
) -> dict[str, np.ndarray]:
    """The demonstrations with ``extra_force_per_n × force_n`` added to every reward.

    Parameters
    ----------
    data : mapping of str to numpy.ndarray
        Demonstration arrays with the per-step ``force_n`` [N].
    extra_force_per_n : float
        Training force weight minus the paper's [reward per newton].
    source : object, default "in memory"
        Where the demonstrations came from, for the error message.

    Returns
    -------
    dict of str to numpy.ndarray
        The same arrays (not copied) but ``rewards``.

    Raises
    ------
    CellsimError
        If the demonstrations lack ``force_n`` (files recorded before it was stored).
    """
    if "force_n" not in data:
        raise CellsimError(
            f"demonstrations {source} lack per-step forces (force_n), needed for "
            "force_weight_scale ≠ 1: record them again with cellsim demos, or train with"
            " --set force_weight_scale=1"
        )
    return _add_per_step(data, "force_n", extra_force_per_n)


def charge_excess_force(
    data: Mapping[str, np.ndarray], excess_per_n: float, source: object = "in memory"
) -> dict[str, np.ndarray]:
    """The demonstrations with ``excess_per_n × excess_force_n`` added to every reward.

    Parameters
    ----------
    data : mapping of str to numpy.ndarray
        Demonstration arrays with the per-step ``excess_force_n`` [N] (F_I − F_I,min).
    excess_per_n : float
        Reward per newton of force beyond the turning threshold (negative: a charge).
    source : object, default "in memory"
        Where the demonstrations came from, for the error message.

    Returns
    -------
    dict of str to numpy.ndarray
        The same arrays (not copied) but ``rewards``.

    Raises
    ------
    CellsimError
        If the demonstrations lack ``excess_force_n`` (files recorded before it was stored).
    """
    if "excess_force_n" not in data:
        raise CellsimError(
            f"demonstrations {source} lack the per-step force beyond the threshold"
            " (excess_force_n), needed for excess_force_weight_scale > 0: record them again with"
            " cellsim demos, or train with --set excess_force_weight_scale=0"
        )
    return _add_per_step(data, "excess_force_n", excess_per_n)


def demonstrator_force_n(cfg: TrainConfig) -> float:
    """The demonstrator's mean total force on the greedy evaluations' own scenes [N].

    ``cfg.demo_policy`` (the scripted operator that records the demonstrations) plays the
    ``eval_episodes`` held-out scenes of the run's evaluations; the mean is over its successful
    episodes, as ``cellsim evaluate`` reports ``mean_total_force_n``. The force budget is a
    fraction of it, so every evaluation compares the agent with its demonstrator on the same
    cells (the mean over 50 scenes differs from the demonstrations' own by a few percent).
    Played once per run before the clock starts, like the random level of the figures.

    Raises
    ------
    CellsimError
        If the demonstrator solves none of the scenes.
    """
    from agents.evaluate import evaluate

    env_kwargs = {"randomize": cfg.randomize, "max_episode_steps": cfg.max_episode_steps}
    report = evaluate(cfg.demo_policy, cfg.eval_episodes, EVAL_SEED_ROOT + cfg.seed, 1, env_kwargs)
    force = report.summary()["mean_total_force_n"]
    if force is None:
        raise CellsimError(
            f"demo_policy {cfg.demo_policy!r} solves none of the {cfg.eval_episodes} evaluation"
            " scenes: no force budget can be set from it"
        )
    return float(force)


def budget_reference_n(
    cfg: TrainConfig, recorder: str | None, demo_data: Mapping[str, np.ndarray] | None
) -> tuple[float, str]:
    """The force the budget is a fraction of [N], and what it is (for the log).

    A scripted recorder (or demonstrations recorded in the run, ``recorder`` None) is played on
    the greedy evaluations' own scenes (:func:`demonstrator_force_n`). Demonstrations of another
    recorder (a person at ``cellsim play``, a trained network) cannot be replayed on those
    scenes; the budget is then a fraction of their own mean total force over their successful
    episodes. :func:`check_budget_recorder` has already refused a scripted recorder that is not
    ``cfg.demo_policy``.

    Raises
    ------
    CellsimError
        If the demonstrator solves none of the scenes, or none of the demonstrations succeeded.
    """
    if recorder is None or recorder in DEMO_POLICIES:
        force = demonstrator_force_n(cfg)
        return force, (
            f"{cfg.demo_policy}'s {1e6 * force:.2f} µN on the {cfg.eval_episodes} scenes of the"
            " greedy evaluations"
        )
    assert demo_data is not None
    success = np.asarray(demo_data["episode_success"], dtype=bool)
    if not success.any():
        raise CellsimError(
            f"the demonstrations recorded by {recorder!r} have no successful episode:"
            " no force budget can be set from them"
        )
    solved = np.asarray(demo_data["episode_total_force_n"], dtype=np.float64)[success]
    force = math.fsum(solved) / len(solved)
    return (
        force,
        f"the {1e6 * force:.2f} µN of {recorder!r}'s {len(solved)} successful demonstrations",
    )


def check_budget_recorder(cfg: TrainConfig, recorder: str | None, source: object) -> None:
    """Refuse a force budget measured against another scripted policy than the recorder's.

    ``cfg.demo_policy`` plays the evaluations' scenes for the budget; demonstrations recorded
    by another scripted policy (the file names its recorder) would set the agent a budget of
    a demonstrator it never learned from.

    Raises
    ------
    CellsimError
        If ``force_budget_fraction`` > 0 and ``recorder`` is a scripted policy other than
        ``cfg.demo_policy``.
    """
    scripted = recorder in DEMO_POLICIES
    if cfg.force_budget_fraction > 0 and scripted and recorder != cfg.demo_policy:
        raise CellsimError(
            f"demonstrations {source} were recorded by {recorder}, but demo_policy is"
            f" {cfg.demo_policy}: the force budget would compare the agent with a"
            f" demonstrator it did not learn from; train with --set demo_policy={recorder}"
        )


def lift_action(info: Mapping[str, Any]) -> int | None:
    """The move that takes the tip out of the cell along the contact normal, after a turn.

    ``lift_explore_prob``'s exploration: on a step that turned the cell (``rotated_deg`` ≠ 0)
    with the tip in contact, the one of the four 1 µm moves of
    :data:`cellsim.task.ACTION_DELTAS_UM` most aligned with the outward contact normal α (the
    move that indents least). None on any other step.

    Parameters
    ----------
    info : Mapping
        The env's ``info`` of the last step.

    Returns
    -------
    int or None
        The action, or None.
    """
    if not info.get("in_contact") or not info.get("rotated_deg"):
        return None
    alpha = math.radians(float(info["contact_angle_deg"]))
    nx, ny = math.cos(alpha), math.sin(alpha)
    scores = [dx * nx + dy * ny for dx, dy in ACTION_DELTAS_UM]
    scores[0] = -math.inf  # staying is not a lift
    return int(np.argmax(scores))


def next_multiplier(
    multiplier: float, force_n: float, budget_n: float, lr: float, ceiling: float
) -> float:
    """One step of the force budget's Lagrange multiplier (projected gradient ascent).

    ``multiplier + lr × clip(force_n / budget_n − 1, −1, 1)``, clipped to ``[0, ceiling]``: it
    grows while the evaluated force is over the budget and shrinks while under, by at most
    ``lr`` per step (the first evaluations, of a network that has barely interacted, can press
    twice as hard as the budget). A NaN force (no successful evaluation episode) leaves it
    unchanged.
    """
    if not math.isfinite(force_n):
        return float(multiplier)
    overshoot = float(np.clip(force_n / budget_n - 1.0, -1.0, 1.0))
    return float(np.clip(multiplier + lr * overshoot, 0.0, ceiling))


def evaluation_rank(entry: Mapping[str, Any]) -> tuple[float, float, float]:
    """How greedy evaluations are ordered for ``best.pt`` and the ensemble (higher is better).

    Success first, then (with a force budget) the least relative overshoot of the budget
    (``entry["over"]``, 0 without one), then the mean return of Eq. 5.
    """
    return (entry["success"], -entry.get("over", 0.0), entry["return"])


def with_stroke_memory(
    data: Mapping[str, np.ndarray], source: object = "in memory"
) -> dict[str, np.ndarray]:
    """The demonstrations with their stroke memory appended to the state vectors.

    Parameters
    ----------
    data : mapping of str to numpy.ndarray
        Demonstration arrays with the per-frame ``memory`` (:data:`cellsim.env.MEMORY_FIELDS`).
    source : object, default "in memory"
        Where the demonstrations came from, for the error message.

    Returns
    -------
    dict of str to numpy.ndarray
        The same arrays (not copied) but ``states``, ``(F, 17)`` as the env with
        ``stroke_memory=True`` observes them.

    Raises
    ------
    CellsimError
        If the demonstrations lack ``memory`` (files recorded before it was stored).
    """
    if "memory" not in data:
        raise CellsimError(
            f"demonstrations {source} have no stroke memory, needed for stroke_memory = true:"
            " record them again with cellsim demos, or train with --set stroke_memory=false"
        )
    states = np.concatenate([data["states"], data["memory"]], axis=1).astype(np.float32)
    return {**data, "states": states}


def demo_levels(data: Mapping[str, np.ndarray]) -> dict[str, float]:
    """The human level of Fig. 5/6 from the demonstrations' per-episode arrays."""
    success = np.asarray(data["episode_success"], dtype=bool)
    ok = success if success.any() else np.ones_like(success)
    return {
        "episodes": len(success),
        "return": float(np.mean(data["episode_return"])),
        "success": float(success.mean()),
        "out_of_sight": float(np.mean(data["episode_out_of_sight"])),
        "total_force_n": float(np.mean(np.asarray(data["episode_total_force_n"])[ok])),
        "total_indentation_um": float(
            np.mean(np.asarray(data["episode_total_indentation_um"])[ok])
        ),
        "steps": float(np.mean(data["episode_length"])),
    }


def random_levels(env_kwargs: Mapping[str, Any], episodes: int, seed: int) -> dict[str, float]:
    """The random level of Fig. 5/6: uniform random actions for ``episodes`` episodes."""
    env = cellsim.make_env(**{**env_kwargs, "stack": 1})
    rng = np.random.default_rng([seed, 7919])
    rows = []
    for _ in range(episodes):
        env.reset(seed=int(rng.integers(2**31)))
        ret = force = ind = 0.0
        steps = 0
        while True:
            _, r, term, trunc, info = env.step(int(rng.integers(env.action_space.n)))
            ret, force, ind, steps = (
                ret + r,
                force + info["force_n"],
                ind + info["indentation_um"],
                steps + 1,
            )
            if term or trunc:
                rows.append((ret, info["is_success"], info["out_of_sight"], force, ind, steps))
                break
    env.close()
    arr = np.array(rows, dtype=float).reshape(-1, 6)
    ok = arr[:, 1] > 0 if (arr[:, 1] > 0).any() else np.ones(len(arr), bool)
    return {
        "episodes": int(episodes),
        "return": float(arr[:, 0].mean()) if len(arr) else math.nan,
        "success": float(arr[:, 1].mean()) if len(arr) else math.nan,
        "out_of_sight": float(arr[:, 2].mean()) if len(arr) else math.nan,
        "total_force_n": float(arr[ok, 3].mean()) if len(arr) else math.nan,
        "total_indentation_um": float(arr[ok, 4].mean()) if len(arr) else math.nan,
        "steps": float(arr[:, 5].mean()) if len(arr) else math.nan,
    }


# ---------------------------------------------------------------------- training
class _Timer:
    """Accumulated wall time per named section (where the time goes)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def add(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.totals[name] = self.totals.get(name, 0.0) + now - t0
        return now


def train(
    cfg: TrainConfig,
    out_dir: str | Path,
    demos: str | Path | Mapping[str, np.ndarray] | None = None,
    resume: bool = False,
    progress: bool = False,
    tensorboard: bool = False,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Run (or resume) the two-step training.

    Parameters
    ----------
    cfg : TrainConfig
        Hyperparameters. On ``resume`` the checkpoint's configuration is used instead.
    out_dir : path
        Run directory (created).
    demos : path or mapping, optional
        Demonstrations ``.npz`` (or its arrays); required when the variant uses prior knowledge.
    resume : bool, default False
        Continue from ``out_dir/model.pt``.
    progress : bool, default False
        Show a tqdm progress bar on stderr.
    tensorboard : bool, default False
        Also log to TensorBoard (``cellsim[tensorboard]``).
    log : callable, optional
        Receives one-line status messages (default: silent).

    Returns
    -------
    TrainResult
        Paths and the summary.

    Raises
    ------
    CellsimError
        Missing demonstrations, an existing run without ``resume``, a bad checkpoint.
    """
    say = log or (lambda _msg: None)
    out = Path(out_dir)
    ckpt_path = out / "model.pt"
    best_path = out / "best.pt"
    snapshots_path = out / "snapshots.pt"  # the ensemble's candidates (ensemble_size > 1)
    replay_path = out / "replay.npz"
    ckpt: dict[str, Any] | None = None
    if resume:
        if not ckpt_path.is_file():
            raise CellsimError(f"--resume: no checkpoint {ckpt_path} to resume from")
        ckpt = load_checkpoint(ckpt_path)
        saved = TrainConfig.from_dict(ckpt["config"])
        if saved != cfg:
            say("resume: using the configuration stored in the checkpoint")
        cfg = saved
        if ckpt["counters"].get("phase") == "done":
            say(f"resume: {out} holds a finished run; nothing to do")
            summary_path = out / "summary.json"
            summary = json.loads(summary_path.read_text()) if summary_path.is_file() else {}
            return TrainResult(out_dir=out, checkpoint=ckpt_path, summary=summary)
    elif ckpt_path.exists():
        raise CellsimError(f"{out} already holds a run (model.pt): use --resume or another --out")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CellsimError(f"cannot create the run directory {out}: {exc.strerror}") from None
    if cfg.uses_demos and demos is None:
        raise CellsimError(f"variant {cfg.variant!r} needs demonstrations: pass --demos PATH")
    if cfg.force_budget_fraction > 0 and not cfg.eval_interval_episodes:
        raise CellsimError(
            "force_budget_fraction > 0 needs greedy evaluations (their force steps the"
            " multiplier): set eval_interval_episodes > 0"
        )

    # ---- seeding: one numpy Generator for every draw of the loop, torch for the init
    threads = resolve_threads(cfg.torch_threads)
    torch.set_num_threads(threads)
    rng = np.random.default_rng(cfg.seed)
    torch.manual_seed(cfg.seed)

    # ---- env, networks, optimizer
    env = cellsim.make_env(**cfg.train_env_kwargs())
    pixel_shape = tuple(env.observation_space.shape)
    # state_estimator: the agent sees the estimator's reading of the frames (fitted in step 0)
    estimator = StateEstimator(cfg.stack) if cfg.state_estimator else None
    # estimator_tune_interval: the frames the agent visits, labelled, to go on fitting it
    visited = (
        VisitedFrames(cfg.estimator_tune_capacity, cfg.stack, pixel_shape[-1])
        if cfg.estimator_tune_interval > 0
        else None
    )
    tuner: EstimatorTuner | None = None
    # tip_reader: near the edges the tip is read from the frame by the pipette's shape
    tip_reader = TipReader(pipettes_of(cfg.train_env_kwargs())) if cfg.tip_reader else None
    if estimator is not None:
        env = EstimatedStateEnv(
            env,
            estimator,
            cfg.stack,
            visited=visited,
            turn_threshold_deg=cfg.turn_threshold_deg,
            tip_reader=tip_reader,
        )
    # training reward − paper's reward per newton of F_I (0 unless force_weight_scale ≠ 1)
    extra_force_per_n = (cfg.force_weight_scale - 1.0) * RewardWeights().force_per_n
    # training reward per newton of F_I beyond the turning threshold (excess_force_weight_scale)
    excess_per_n = cfg.excess_force_weight_scale * RewardWeights().force_per_n
    obs_shape = tuple(env.observation_space.shape)
    n_actions = int(env.action_space.n)
    frame_shape = obs_shape[1:] if cfg.stack > 1 else obs_shape
    online = make_network(
        cfg.network,
        obs_shape,
        n_actions,
        hidden_sizes=cfg.hidden_sizes,
        delta_scale=cfg.state_delta_scale,
        dueling=cfg.dueling,
    )
    target = copy.deepcopy(online).requires_grad_(False)
    # the policy: the online network, or with ema_tau > 0 a Polyak average of it
    policy_net = copy.deepcopy(online).requires_grad_(False) if cfg.ema_tau > 0 else online
    # fused Adam: one kernel for all parameters (≈ 1/3 less time per MLP update on the CPU)
    optimizer = torch.optim.Adam(online.parameters(), lr=cfg.learning_rate, fused=True)
    env_spec = {
        "env_id": cellsim.ENV_ID,
        "obs_mode": cfg.obs_mode,
        "stack": cfg.stack,
        "obs_shape": list(pixel_shape),  # what the env gives the policy
        "n_actions": n_actions,
        "env_kwargs": cfg.env_kwargs(),
        # state_estimator: the Q-network's input, the stacked estimates
        **({"q_obs_shape": list(obs_shape)} if estimator is not None else {}),
    }

    # ---- buffers
    demo_data: Mapping[str, np.ndarray] | None = None
    demo_buf: FrameReplay | None = None
    recorder: str | None = None  # the policy that recorded a demonstrations file
    if demos is not None:  # also for the human level of the figures
        if isinstance(demos, str | Path):
            dataset = load_demos(demos)
            demo_data, recorder = dataset.arrays(), str(dataset.policy)
        else:
            demo_data = demos
    source = demos if isinstance(demos, str | Path) else "in memory"
    if cfg.uses_demos:
        check_budget_recorder(cfg, recorder, source)

    # force_budget_fraction: the excess force is stored as every transition's cost
    cost_key = "excess_force_n" if cfg.force_budget_fraction > 0 else None
    if cost_key and cfg.uses_demos and cost_key not in demo_data:  # type: ignore[operator]
        raise CellsimError(
            f"demonstrations {source} lack the per-step force beyond the threshold"
            " (excess_force_n), needed for force_budget_fraction > 0: record them again with"
            " cellsim demos, or train with --set force_budget_fraction=0"
        )

    def demo_buffer(data: Mapping[str, np.ndarray], obs_mode: str) -> FrameReplay:
        try:
            buf = FrameReplay.from_demos(
                data, obs_mode, cfg.stack, cfg.gamma, cfg.n_step, cost_key=cost_key
            )
        except ValueError as exc:
            raise CellsimError(f"demonstrations {demos}: {exc}") from None
        if buf.frame_shape != frame_shape:
            raise CellsimError(
                f"demonstrations have frames of shape {buf.frame_shape}, the env "
                f"{frame_shape} (obs_mode {cfg.obs_mode!r})"
            )
        return buf

    if cfg.uses_demos:
        assert demo_data is not None
        if extra_force_per_n:
            demo_data = reweigh_force(demo_data, extra_force_per_n, source)
        if excess_per_n:
            demo_data = charge_excess_force(demo_data, excess_per_n, source)
        if cfg.stroke_memory:
            demo_data = with_stroke_memory(demo_data, source)
        if estimator is None:  # state_estimator: built from the estimates after step 0
            demo_buf = demo_buffer(demo_data, cfg.obs_mode)
    replay = FrameReplay(
        cfg.buffer_size, frame_shape, cfg.stack, env.observation_space.dtype, cfg.gamma, cfg.n_step
    )

    failed_scenes = FailedScenes(cfg.replay_failed_fraction, cfg.failed_scenes_kept)
    snapshots: list[dict[str, Any]] = []  # the best evaluated networks (ensemble_size > 1)
    counters = {"phase": "pretrain", "updates": 0, "pretrain_updates": 0, "env_steps": 0,
                "episodes": 0, "wall_s": 0.0, "evals": 0, "best_success": -1.0,
                "best_return": -math.inf, "best_episode": -1}  # fmt: skip
    if not cfg.prior_step1:
        counters["phase"] = "interact"
    if cfg.force_budget_fraction > 0:
        counters["force_multiplier"] = 0.0
    if ckpt is not None:
        try:
            online.load_state_dict(ckpt["network"])
            target.load_state_dict(ckpt["target"])
            if policy_net is not online:
                policy_net.load_state_dict(ckpt.get("policy", ckpt["network"]))
            optimizer.load_state_dict(ckpt["optimizer"])
            rng.bit_generator.state = ckpt["rng"]["numpy"]
            torch.set_rng_state(ckpt["rng"]["torch"])
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise CellsimError(f"{ckpt_path} does not match this run: {exc}") from None
        counters.update(ckpt["counters"])
        failed_scenes.load(ckpt.get("failed_scenes", ()))
        if cfg.ensemble_size > 1 and snapshots_path.is_file():
            try:
                snapshots.extend(torch.load(snapshots_path, weights_only=True)["snapshots"])
            except Exception as exc:  # the unpickler raises many types on garbage
                raise CellsimError(
                    f"{snapshots_path} is not readable ({type(exc).__name__}): delete it to"
                    " resume without the ensemble's earlier candidates"
                ) from None
        if best_path.is_file():  # best.pt may be newer than the last checkpoint: never lose it
            kept = load_checkpoint(best_path)["counters"]
            for key in ("best_success", "best_return", "best_episode", "best_over"):
                if key in kept or key in counters:
                    counters[key] = kept.get(key, counters.get(key))
        if counters["phase"] == "interact" and cfg.save_replay and replay_path.is_file():
            with np.load(replay_path, allow_pickle=False) as npz:
                if int(npz["env_steps"]) == counters["env_steps"]:
                    replay.load_state_dict({k: npz[k] for k in npz.files})
                    say(f"resume: replay memory restored ({replay.size} frames)")
                else:
                    say("resume: replay memory is from another step; starting it empty")
        say(f"resume: {counters['phase']} at update {counters['updates']}, "
            f"episode {counters['episodes']}")  # fmt: skip

    # ---- force_budget_fraction: the demonstrator on the evaluations' scenes (once per run)
    if cfg.force_budget_fraction > 0 and "force_budget_n" not in counters:
        reference, what = budget_reference_n(cfg, recorder if cfg.uses_demos else None, demo_data)
        counters["force_budget_n"] = cfg.force_budget_fraction * reference
        say(
            f"force budget: {1e6 * counters['force_budget_n']:.2f} µN per episode"
            f" ({cfg.force_budget_fraction:g} × {what})"
        )

    # ---- levels of Fig. 5/6 (once per run)
    levels_path = out / "levels.json"
    if not levels_path.is_file():
        levels = {"random": random_levels(cfg.env_kwargs(), cfg.random_level_episodes, cfg.seed)}
        if demo_data is not None and "episode_return" in demo_data:
            levels["human"] = demo_levels(demo_data)
        atomic_write_text(levels_path, json.dumps(levels, indent=2) + "\n")
        atomic_write_text(out / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")

    logger = MetricsLogger(
        out,
        tensorboard=tensorboard,
        resume_episodes=counters["episodes"] if ckpt is not None else None,
        resume_updates=counters["updates"] if ckpt is not None else None,
    )
    timer = _Timer()
    start = time.perf_counter()
    wall0 = float(counters["wall_s"])
    deadline = wall0 + 60.0 * cfg.time_limit_min if cfg.time_limit_min > 0 else math.inf
    stats: dict[str, list[float]] = {k: [] for k in ("loss", "td", "margin", "q", "grad")}
    last_log = {"t": start, "updates": counters["updates"], "env_steps": counters["env_steps"]}
    next_ckpt = (counters["updates"] // cfg.checkpoint_interval + 1) * cfg.checkpoint_interval
    eps_schedule = EpsilonSchedule(
        cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_anneal_frames, cfg.learning_starts
    )

    def wall() -> float:
        return wall0 + time.perf_counter() - start

    def budget_fraction() -> float:
        """How much of the step-2 budget is used: the largest of its set limits' fractions."""
        used = [0.0]
        if cfg.train_episodes:
            used.append(counters["episodes"] / cfg.train_episodes)
        if cfg.train_env_steps:
            used.append(counters["env_steps"] / cfg.train_env_steps)
        if cfg.time_limit_min > 0:
            used.append(wall() / (60.0 * cfg.time_limit_min))
        return min(1.0, max(used))

    def network_checkpoint() -> dict[str, Any]:
        return {
            "config": cfg.to_dict(),
            "env_spec": env_spec,
            "network": policy_net.state_dict(),
            **({"estimator": estimator.state_dict()} if estimator is not None else {}),
            "counters": dict(counters),
            "cellsim_version": cellsim.__version__,
        }

    eval_env = None
    eval_seeds = episode_seeds(EVAL_SEED_ROOT + cfg.seed, cfg.eval_episodes)
    last_eval_s = [0.0]  # how long the last held-out evaluation took [s]

    def keep_snapshot(entry: dict[str, Any]) -> None:
        """Keep the evaluated network if it is among the ``ensemble_size`` best so far."""
        full = len(snapshots) >= cfg.ensemble_size
        if full and evaluation_rank(entry) <= min(map(evaluation_rank, snapshots)):
            return  # ties go to the older network; nothing to copy
        entry = {
            **entry,
            "episode": counters["episodes"],
            "update": counters["updates"],
            "network": {k: v.detach().clone() for k, v in policy_net.state_dict().items()},
        }
        ranked = sorted([*snapshots, entry], key=evaluation_rank, reverse=True)
        snapshots[:] = ranked[: cfg.ensemble_size]
        with atomic_path(snapshots_path) as tmp:
            torch.save({"format": CHECKPOINT_FORMAT, "snapshots": snapshots}, tmp)

    def greedy_evaluation() -> None:
        """Play the held-out episodes greedily; keep the best network so far as best.pt."""
        nonlocal eval_env
        t0 = time.perf_counter()
        if eval_env is None:
            eval_env = cellsim.make_env(**cfg.env_kwargs())
        greedy = DQNPolicy(  # sets eval mode; plays the frames through the estimator if any
            policy_net,
            cfg.obs_mode,
            cfg.stack,
            threads=None,
            estimator=estimator,
            turn_threshold_deg=cfg.turn_threshold_deg,
            read_tip=cfg.tip_reader,
        )
        played = [run_episode(greedy, eval_env, seed) for seed in eval_seeds]
        online.train()
        success = sum(e.success for e in played) / len(played)
        mean_return = math.fsum(e.ret for e in played) / len(played)
        solved = [e.total_force_n for e in played if e.success]
        force = math.fsum(solved) / len(solved) if solved else math.nan  # as cellsim evaluate
        entry = {"success": success, "return": mean_return}
        if cfg.force_budget_fraction > 0:
            budget_n = counters["force_budget_n"]
            # a failed evaluation counts as far over the budget
            entry["over"] = max(0.0, force / budget_n - 1.0) if solved else math.inf
        counters["evals"] += 1
        if cfg.ensemble_size > 1:
            keep_snapshot(entry)
        best = {"success": counters["best_success"], "return": counters["best_return"],
                "over": counters.get("best_over", 0.0)}  # fmt: skip
        improved = evaluation_rank(entry) > evaluation_rank(best)
        if improved:
            counters.update(
                best_success=success, best_return=mean_return, best_episode=counters["episodes"]
            )
            if "over" in entry:
                counters["best_over"] = entry["over"]
            save_checkpoint(best_path, network_checkpoint())
        if cfg.force_budget_fraction > 0:  # the multiplier for what follows
            counters["force_multiplier"] = next_multiplier(
                counters["force_multiplier"],
                force,
                budget_n,
                cfg.force_multiplier_lr,
                cfg.force_multiplier_max,
            )
        logger.evaluation({
            "episode": counters["episodes"],
            "update": counters["updates"],
            "success": success,
            "return": mean_return,
            "best": improved,
            "wall_s": wall(),
            "total_force_n": force,
            "force_multiplier": counters.get("force_multiplier", 0.0),
        })  # fmt: skip
        last_eval_s[0] = time.perf_counter() - t0
        timer.add("evaluate", t0)

    def save() -> None:
        t0 = time.perf_counter()
        counters["wall_s"] = wall()
        if cfg.save_replay and counters["phase"] == "interact":
            state = replay.state_dict()
            with atomic_path(replay_path) as tmp, open(tmp, "wb") as fh:
                np.savez(fh, env_steps=np.int64(counters["env_steps"]), **state)
        save_checkpoint(
            ckpt_path,
            {
                "config": cfg.to_dict(),
                "env_spec": env_spec,
                "network": online.state_dict(),
                **({"estimator": estimator.state_dict()} if estimator is not None else {}),
                "target": target.state_dict(),
                **({"policy": policy_net.state_dict()} if policy_net is not online else {}),
                "optimizer": optimizer.state_dict(),
                **({"estimator_optimizer": tuner.optimizer.state_dict()} if tuner else {}),
                "counters": dict(counters),
                "rng": {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state()},
                "failed_scenes": failed_scenes.seeds(),
                "cellsim_version": cellsim.__version__,
            },
        )
        logger.flush()
        timer.add("checkpoint", t0)

    def update(sampler: MixedSampler, epsilon: float) -> None:
        nonlocal next_ckpt
        t0 = time.perf_counter()
        batch = sampler.sample(rng)
        multiplier = counters.get("force_multiplier", 0.0)
        if multiplier:  # force_budget_fraction: the current charge on the stored excess force
            per_n = multiplier * RewardWeights().force_per_n  # negative: a charge
            batch = batch._replace(returns=batch.returns + per_n * batch.cost_returns)
        t0 = timer.add("sample", t0)
        # the decays of step 2 (lr_end_fraction, margin_end_fraction): 1 → end over its budget
        used = budget_fraction() if counters["phase"] == "interact" else 0.0
        terms = dqn_loss(
            online,
            target,
            batch,
            cfg.double_dqn,
            cfg.huber_delta,
            cfg.margin_weight * (1.0 - (1.0 - cfg.margin_end_fraction) * used),
            cfg.margin,
            cfg.advantage_alpha,
        )
        if cfg.lr_end_fraction < 1.0 and counters["phase"] == "interact":
            lr = cfg.learning_rate * (1.0 - (1.0 - cfg.lr_end_fraction) * used)
            for group in optimizer.param_groups:
                group["lr"] = lr
        optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        if cfg.max_grad_norm > 0:
            grad = float(torch.nn.utils.clip_grad_norm_(online.parameters(), cfg.max_grad_norm))
        else:
            grad = math.nan
        optimizer.step()
        if policy_net is not online:
            polyak_update(policy_net, online, cfg.ema_tau)
        timer.add("update", t0)
        counters["updates"] += 1
        if counters["phase"] == "pretrain":
            counters["pretrain_updates"] += 1
        if counters["updates"] % cfg.target_update_interval == 0:
            target.load_state_dict(online.state_dict())
        # one tensor → list conversion instead of four .item() calls per update
        with torch.no_grad():
            values = torch.stack((terms.total, terms.td, terms.margin, terms.q_mean)).tolist()
        for key, value in zip(("loss", "td", "margin", "q", "grad"), (*values, grad), strict=True):
            stats[key].append(float(value))
        if counters["updates"] % cfg.log_interval == 0:
            now = time.perf_counter()
            dt = max(now - last_log["t"], 1e-9)
            logger.losses({
                "phase": counters["phase"],
                "update": counters["updates"],
                "loss": np.mean(stats["loss"]),
                "td_loss": np.mean(stats["td"]),
                "margin_loss": np.mean(stats["margin"]),
                "q_mean": np.mean(stats["q"]),
                "grad_norm": np.mean(stats["grad"]),
                "epsilon": epsilon,
                "env_steps": counters["env_steps"],
                "updates_per_s": (counters["updates"] - last_log["updates"]) / dt,
                "env_steps_per_s": (counters["env_steps"] - last_log["env_steps"]) / dt,
                "wall_s": wall(),
            })  # fmt: skip
            for v in stats.values():
                v.clear()
            last_log.update(t=now, updates=counters["updates"], env_steps=counters["env_steps"])
        if counters["updates"] >= next_ckpt:
            save()
            next_ckpt += cfg.checkpoint_interval

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(dynamic_ncols=True, leave=True, smoothing=0.05)

    # ---- step 0 (state_estimator): learn to read the state from the demonstrations' frames
    if estimator is not None:
        assert demo_data is not None
        t0 = time.perf_counter()
        demo_moments = None  # the demonstrations' frame moments, if step 0 ran here
        if ckpt is not None and "estimator" in ckpt:
            try:
                estimator.load_state_dict(ckpt["estimator"])
            except (RuntimeError, TypeError) as exc:
                raise CellsimError(f"{ckpt_path}: its estimator does not match: {exc}") from None
        else:
            say(
                f"step 0: fitting the state estimator to {len(demo_data['frames'])} frames "
                f"for {cfg.estimator_time_min:g} min"
                + (f" or {cfg.estimator_updates} updates" if cfg.estimator_updates else "")
            )
            fit = fit_estimator(
                demo_data,
                rng,
                stack=cfg.stack,
                batch_size=cfg.estimator_batch_size,
                learning_rate=cfg.estimator_learning_rate,
                max_updates=cfg.estimator_updates,
                time_limit_s=60.0 * cfg.estimator_time_min,
                log=say,
            )
            estimator.load_state_dict(fit.estimator.state_dict())
            demo_moments = fit.moments
            report = {"updates": fit.updates, "seconds": round(fit.seconds, 1), **fit.validation}
            atomic_write_text(out / "estimator.json", json.dumps(report, indent=2) + "\n")
            v = fit.validation
            say(
                f"step 0: {fit.updates} updates in {fit.seconds / 60:.1f} min; held-out frames:"
                f" polar body {v['polar_mae_deg']:.2f}°, indentation {v['indentation_mae_um']:.2f}"
                f" µm, turned {v['turned_accuracy']:.1%} right → {out / 'estimator.json'}"
            )
        estimator.eval()
        if cfg.prior_step1 or cfg.prior_step2:  # the demonstrations as the agent would see them
            states = estimated_states(
                estimator,
                demo_data["frames"],
                demo_data["episode_start"],
                turn_threshold_deg=cfg.turn_threshold_deg,
                moments=demo_moments,
                tip_reader=tip_reader,
            )
            demo_buf = demo_buffer({**demo_data, "states": states}, "state")
        if visited is not None:  # estimator_tune_interval: step 2 goes on fitting it
            assert demo_data is not None
            tuner = EstimatorTuner(
                estimator,
                demo_data,
                visited,
                cfg.estimator_tune_batch_size,
                0.1 * cfg.estimator_learning_rate,  # where step 0's rate ended
            )
            if ckpt is not None and "estimator_optimizer" in ckpt:
                try:
                    tuner.optimizer.load_state_dict(ckpt["estimator_optimizer"])
                except (KeyError, RuntimeError, ValueError, TypeError) as exc:
                    raise CellsimError(
                        f"{ckpt_path}: its estimator's optimizer does not match: {exc}"
                    ) from None
                tuner.updates = int(counters.get("estimator_tune_updates", 0))
        timer.add("step0", t0)
        if ckpt is None:
            save()  # a kill in step 1 keeps the fitted estimator

    # ---- step 1: demonstrations only, no env interaction
    stopped_by_time = False
    if counters["phase"] == "pretrain":
        assert demo_buf is not None
        sampler = MixedSampler(None, demo_buf, cfg.batch_size, 1.0)
        say(
            f"step 1: {cfg.pretrain_updates} updates on {demo_buf.n_transitions} demonstrations"
            f" ({threads} torch thread{'s' if threads != 1 else ''})"
        )
        if bar is not None:
            bar.reset(total=cfg.pretrain_updates)
            bar.set_description("step 1 (demos)")
            bar.update(counters["pretrain_updates"])
        t_phase = time.perf_counter()
        u_phase = counters["pretrain_updates"]
        while counters["pretrain_updates"] < cfg.pretrain_updates:
            if wall() >= deadline:
                stopped_by_time = True
                break
            update(sampler, cfg.epsilon_start)
            if bar is not None:
                bar.update(1)
        timer.totals["pretrain_wall"] = time.perf_counter() - t_phase
        timer.totals["pretrain_count"] = counters["pretrain_updates"] - u_phase
        if not stopped_by_time:
            counters["phase"] = "interact"
            save()

    # ---- step 2: interaction, batches mixed with demonstrations
    recent: deque[tuple[bool, bool]] = deque(maxlen=SUCCESS_WINDOW)
    if counters["phase"] == "interact" and not stopped_by_time:
        sampler = MixedSampler(
            replay, demo_buf if cfg.prior_step2 else None, cfg.batch_size, cfg.demo_fraction
        )
        say(
            f"step 2: interacting ({sampler.n_agent} agent + {sampler.n_demo} demonstration "
            f"samples per batch)"
        )
        if bar is not None:
            total = cfg.train_episodes or None
            bar.reset(total=total)
            bar.set_description("step 2 (episodes)")
            bar.update(counters["episodes"])
        t_phase = time.perf_counter()
        s_phase, u_phase = counters["env_steps"], counters["updates"]
        last_bar = time.perf_counter()

        def new_episode() -> tuple[np.ndarray, int]:
            if cfg.hard_start_fraction > 0 and rng.random() < cfg.hard_start_fraction:
                while True:  # a new scene that starts far from the target (≈ 2.5 draws at 110°)
                    seed = int(rng.integers(2**31))
                    obs, info = env.reset(seed=seed)
                    if abs(info["polar_angle_deg"]) >= cfg.hard_start_deg:
                        break
            else:
                seed = failed_scenes.draw(rng)
                obs, _ = env.reset(seed=seed)
            replay.start_episode(obs)
            return obs, seed

        obs, scene = new_episode()
        last_info: Mapping[str, Any] = {}  # no turn before an episode's first step
        ep = {"return": 0.0, "force": 0.0, "ind": 0.0, "steps": 0}
        act_numpy = numpy_forward(online)  # None for the pixel CNNs: torch acts for them
        while True:
            if (cfg.train_episodes and counters["episodes"] >= cfg.train_episodes) or (
                cfg.train_env_steps and counters["env_steps"] >= cfg.train_env_steps
            ):
                break
            if wall() + last_eval_s[0] >= deadline:  # the final evaluation within the limit
                stopped_by_time = True
                break
            t0 = time.perf_counter()
            epsilon = eps_schedule(counters["env_steps"])
            lift = lift_action(last_info) if cfg.lift_explore_prob > 0 else None
            if lift is not None and rng.random() < cfg.lift_explore_prob:
                action = lift
            elif rng.random() < epsilon:
                action = int(rng.integers(n_actions))
            elif act_numpy is not None:
                action = int(np.argmax(act_numpy(obs)))
            else:
                with torch.inference_mode():
                    action = int(online(torch.as_tensor(obs).unsqueeze(0)).argmax())
            t0 = timer.add("act", t0)
            next_obs, reward, terminated, truncated, info = env.step(action)
            last_info = info
            t0 = timer.add("env", t0)
            if tuner is not None and (counters["env_steps"] + 1) % cfg.estimator_tune_interval == 0:
                tuner.update(rng)
                counters["estimator_tune_updates"] = tuner.updates
                t0 = timer.add("estimator_tune", t0)
            extra = -cfg.exit_penalty if info["out_of_sight"] else 0.0
            excess = excess_force_n(info) if excess_per_n or cost_key else 0.0
            extra += excess_per_n * excess
            cost = excess if cost_key else 0.0  # force_budget_fraction: charged at sampling
            replay.add(action, reward + extra, next_obs, terminated, truncated, cost)
            timer.add("store", t0)
            counters["env_steps"] += 1
            ep["return"] += float(reward) - extra_force_per_n * float(info["force_n"])
            ep["force"] += float(info["force_n"])
            ep["ind"] += float(info["indentation_um"])
            ep["steps"] += 1
            if terminated or truncated:
                counters["episodes"] += 1
                recent.append((bool(info["is_success"]), bool(info["out_of_sight"])))
                failed_scenes.record(scene, bool(info["is_success"]))
                logger.episode({
                    "episode": counters["episodes"],
                    "env_step": counters["env_steps"],
                    "update": counters["updates"],
                    "return": ep["return"],
                    "success": bool(info["is_success"]),
                    "out_of_sight": bool(info["out_of_sight"]),
                    "total_force_n": ep["force"],
                    "total_indentation_um": ep["ind"],
                    "steps": ep["steps"],
                    "epsilon": epsilon,
                    "wall_s": wall(),
                    "seed": scene,
                })  # fmt: skip
                ep = {"return": 0.0, "force": 0.0, "ind": 0.0, "steps": 0}
                if (
                    cfg.eval_interval_episodes
                    and counters["episodes"] % cfg.eval_interval_episodes == 0
                    and counters["env_steps"] > cfg.learning_starts
                    and wall() + 2 * last_eval_s[0] < deadline  # room for it and the final one
                ):
                    greedy_evaluation()
                t0 = time.perf_counter()
                obs, scene = new_episode()
                last_info = {}
                timer.add("env", t0)
                if bar is not None:
                    bar.update(1)
                    now = time.perf_counter()
                    if now - last_bar > 1.0:
                        dt = max(now - t_phase, 1e-9)
                        bar.set_postfix(
                            success=f"{np.mean([s for s, _ in recent]):.0%}",
                            sps=f"{(counters['env_steps'] - s_phase) / dt:.0f}",
                            ups=f"{(counters['updates'] - u_phase) / dt:.0f}",
                            eps=f"{epsilon:.3g}",
                            refresh=False,
                        )
                        last_bar = now
            else:
                obs = next_obs
            if (
                counters["env_steps"] > cfg.learning_starts
                and counters["env_steps"] % cfg.train_frequency == 0
            ):
                for _ in range(cfg.gradient_steps):
                    update(sampler, epsilon)
        timer.totals["interact_wall"] = time.perf_counter() - t_phase
        timer.totals["interact_steps"] = counters["env_steps"] - s_phase
        timer.totals["interact_updates"] = counters["updates"] - u_phase
    if bar is not None:
        bar.close()
    if cfg.eval_interval_episodes and counters["phase"] == "interact":
        greedy_evaluation()  # the final network competes too
    ensemble_episodes: list[int] = []
    if cfg.ensemble_size > 1 and snapshots and counters["phase"] == "interact":
        # the final network and the best-evaluated ones before it, the final one first
        before = [e for e in snapshots if e["update"] != counters["updates"]]
        members = [policy_net.state_dict(), *(e["network"] for e in before)]
        members = members[: cfg.ensemble_size]
        save_checkpoint(best_path, {**network_checkpoint(), "ensemble": members})
        ensemble_episodes = [counters["episodes"], *(e["episode"] for e in before)]
        ensemble_episodes = ensemble_episodes[: len(members)]
    counters["phase"] = "done"
    save()
    logger.close()
    env.close()
    if eval_env is not None:
        eval_env.close()

    if estimator is not None:  # the estimator's share of the env time, as its own section
        seconds = env.estimate_seconds
        timer.totals["estimate"] = seconds
        timer.totals["env"] = timer.totals.get("env", 0.0) - seconds
    summary = _summary(cfg, counters, timer.totals, recent, stopped_by_time, threads)
    if ensemble_episodes:
        summary["ensemble_episodes"] = ensemble_episodes  # the final network's first
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    say(
        f"done: {counters['episodes']} episodes, {counters['env_steps']} env steps, "
        f"{counters['updates']} updates in {counters['wall_s'] / 60:.1f} min → {ckpt_path}"
    )
    return TrainResult(out_dir=out, checkpoint=ckpt_path, summary=summary)


def _summary(
    cfg: TrainConfig,
    counters: Mapping[str, Any],
    totals: Mapping[str, float],
    recent: deque[tuple[bool, bool]],
    stopped_by_time: bool,
    threads: int,
) -> dict[str, Any]:
    def rate(n: str, t: str) -> float | None:
        return totals[n] / totals[t] if totals.get(t) else None

    sections = ("step0", "act", "env", "estimate", "estimator_tune", "store", "sample",
                "update", "checkpoint", "evaluate")  # fmt: skip
    return {
        "format": CHECKPOINT_FORMAT,
        "variant": cfg.variant,
        "obs_mode": cfg.obs_mode,
        "seed": cfg.seed,
        # JSON has no infinity: a run without evaluations reports best_return as null
        "counters": {
            k: None if isinstance(v, float) and not math.isfinite(v) else v
            for k, v in counters.items()
        },
        "stopped_by_time_limit": stopped_by_time,
        "torch_threads": threads,
        "pretrain_updates_per_s": rate("pretrain_count", "pretrain_wall"),
        "interact_env_steps_per_s": rate("interact_steps", "interact_wall"),
        "interact_updates_per_s": rate("interact_updates", "interact_wall"),
        "time_s": {k: round(totals.get(k, 0.0), 3) for k in sections},
        "last_100_success_rate": float(np.mean([s for s, _ in recent])) if recent else None,
        "last_100_out_of_sight_rate": float(np.mean([o for _, o in recent])) if recent else None,
    }
