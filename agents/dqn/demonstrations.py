"""The demonstrations a run learns from, and the reference levels drawn beside its curves.

:func:`load_demonstrations` reads ``--demos`` (or takes arrays) and checks them against the
run's configuration before anything is written; :func:`demo_levels` and :func:`random_levels`
are the human and random levels of the paper's Fig. 5/6; :func:`budget_reference_n` is the
force a force budget is a fraction of.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import cellsim
from agents.demos import load_demos
from agents.dqn.callbacks import EVAL_SEED_ROOT
from agents.dqn.config import DEMO_POLICIES, TrainConfig
from cellsim.errors import CellsimError

__all__ = [
    "Demonstrations",
    "budget_reference_n",
    "check_budget_recorder",
    "demo_levels",
    "load_demo_arrays",
    "load_demonstrations",
    "random_levels",
    "with_stroke_memory",
]


_OBSERVATION_KWARGS = ("stack", "obs_mode", "stroke_memory")


@dataclass(frozen=True)
class Demonstrations:
    """A run's demonstrations.

    Attributes
    ----------
    data : dict of str to numpy.ndarray
        Their arrays as recorded (Eq. 5 rewards).
    recorder : str or None
        The policy that recorded a file (None: arrays given in memory).
    source : str
        Where they came from, for error messages.
    """

    data: dict[str, np.ndarray]
    recorder: str | None
    source: str


def load_demonstrations(
    demos: str | Path | Mapping[str, np.ndarray], cfg: TrainConfig
) -> Demonstrations:
    """Read and check a run's demonstrations (before anything of the run is written).

    Raises
    ------
    CellsimError
        If the file is missing or not a demonstrations file, or lacks what the
        configuration needs (a stroke memory, per-step forces), or was recorded by a scripted
        policy other than ``demo_policy`` while a force budget compares the two.
    """
    if isinstance(demos, str | Path):
        dataset = load_demos(demos)
        found = Demonstrations(dataset.arrays(), str(dataset.policy), str(demos))
    else:
        found = Demonstrations(dict(demos), None, "in memory")
    if cfg.uses_demos:
        check_budget_recorder(cfg, found.recorder, found.source)
        if cfg.stroke_memory:
            with_stroke_memory(found.data, found.source)  # refuses a file without it
    return found


def load_demo_arrays(path: str | Path) -> dict[str, np.ndarray]:
    """Arrays of a demonstrations ``.npz`` (:func:`agents.demos.load_demos`).

    Raises
    ------
    CellsimError
        If the file is missing, unreadable or not a cellsim demonstrations file.
    """
    return load_demos(path).arrays()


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

    env_kwargs = {k: v for k, v in cfg.env_kwargs().items() if k not in _OBSERVATION_KWARGS}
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
