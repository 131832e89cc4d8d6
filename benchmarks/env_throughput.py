"""Environment throughput: CellRotation-v0 (pixels, state) against CartPole-v1, one process.

Run::

    python benchmarks/env_throughput.py [--steps 20000] [--rounds 3] [--episodes 50] [--seed 0]

Two workloads, resets included, every env made by ``gymnasium.make`` (so with gymnasium's
default wrappers):

* **random actions**: ``--steps`` uniformly random actions per round (CartPole-v1 too, the
  anchor). The pipette then almost never reaches the cell, so this measures the no-contact path
  only.
* **expert replay**: the actions that the scripted expert (:class:`agents.expert.ExpertPolicy`)
  took in ``--episodes`` seeded episodes (seeds :func:`agents.evaluate.episode_seeds`
  ``(--seed, --episodes)``, played as :func:`agents.evaluate.run_episode` plays them), recorded
  once before the timing and replayed from the same seeds in every round. The timing thus
  measures the env on a representative episode (approach, indentation, turning the cell) and
  not the expert's planning. A replay that does not end where the expert's episode ended, with
  the same success, is an error (:func:`replay`).

The envs are measured in interleaved rounds and each rate is the median over rounds, so that
load on a shared machine hits all of them alike; the ratios to CartPole-v1 (random actions,
same run) are the numbers to compare, with the goals pixels ≥ 0.25× and state ≥ 0.5× for both
workloads. The script prints the random-action table, then a table of both workloads with the
fraction of steps in contact (``info["in_contact"]``) and whether each goal is met, then
``gymnasium.make_vec(..., vectorization_mode="async")`` with 2 envs against 1 (pixels).
``--episodes 0`` skips the expert replay.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np

import cellsim  # noqa: F401  (registers CellRotation-v0)

GOALS: dict[str, float] = {"pixels": 0.25, "state": 0.5}
"""Least steps/s of ``CellRotation-v0`` per ``obs_mode``, as a multiple of CartPole-v1's."""


@dataclass(frozen=True)
class RecordedEpisode:
    """One episode of the scripted expert, to be replayed.

    Attributes
    ----------
    seed : int
        The ``env.reset`` seed.
    actions : tuple of int
        The expert's actions, the last one ending the episode.
    success : bool
        ``info["is_success"]`` after the last action.
    """

    seed: int
    actions: tuple[int, ...]
    success: bool


@dataclass(frozen=True)
class ReplayStats:
    """Result of :func:`replay`.

    Attributes
    ----------
    steps : int
        Steps replayed (all episodes).
    in_contact : int
        Steps after which ``info["in_contact"]`` was true.
    seconds : float
        Wall-clock time of the replay, resets included.
    outcomes : list of (int, bool)
        Steps and final ``info["is_success"]`` of each replayed episode.
    """

    steps: int
    in_contact: int
    seconds: float
    outcomes: list[tuple[int, bool]]

    @property
    def rate(self) -> float:
        """Steps per second."""
        return self.steps / self.seconds

    @property
    def contact_fraction(self) -> float:
        """Fraction of the steps in contact."""
        return self.in_contact / self.steps if self.steps else 0.0


def rate(env: gym.Env, steps: int, seed: int) -> float:
    """Steps/s of ``env`` under ``steps`` uniformly random actions (seeded), resets included."""
    rng = np.random.default_rng(seed)
    actions = rng.integers(env.action_space.n, size=steps)
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def random_contact_rate(env: gym.Env, steps: int, seed: int) -> tuple[float, float]:
    """:func:`rate` of a cell-rotation env, also counting the steps in contact.

    The per-step bookkeeping is that of :func:`replay`, so the two workloads compare alike.

    Returns
    -------
    tuple of float
        (steps/s, fraction of the steps with ``info["in_contact"]``).
    """
    rng = np.random.default_rng(seed)
    actions = rng.integers(env.action_space.n, size=steps)
    env.reset(seed=seed)
    contact = 0
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, info = env.step(int(a))
        contact += info["in_contact"]
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t), contact / steps


def record_expert(episodes: int, seed: int = 0) -> list[RecordedEpisode]:
    """Play the scripted expert on seeded episodes and record its actions.

    Parameters
    ----------
    episodes : int
        Number of episodes (seeds :func:`agents.evaluate.episode_seeds` ``(seed, episodes)``).
    seed : int, default 0
        Evaluation seed.

    Returns
    -------
    list of RecordedEpisode
        As :func:`agents.evaluate.run_episode` plays them (policy reset with
        :func:`agents.evaluate.policy_rng`), in a ``gymnasium.make("CellRotation-v0",
        obs_mode="state")`` env.
    """
    from agents.evaluate import episode_seeds, policy_rng
    from agents.expert import ExpertPolicy

    policy = ExpertPolicy()
    env = gym.make("CellRotation-v0", obs_mode="state")
    recorded = []
    try:
        for s in episode_seeds(seed, episodes):
            obs, info = env.reset(seed=s)
            policy.reset(policy_rng(s))
            actions = []
            while True:
                a = int(policy.act(obs, env.unwrapped))
                actions.append(a)
                obs, _, term, trunc, info = env.step(a)
                if term or trunc:
                    break
            recorded.append(RecordedEpisode(s, tuple(actions), bool(info["is_success"])))
    finally:
        env.close()
    return recorded


def replay(env: gym.Env, episodes: Sequence[RecordedEpisode]) -> ReplayStats:
    """Time ``env`` replaying recorded episodes from their seeds.

    Parameters
    ----------
    env : gymnasium.Env
        A cell-rotation env (any ``obs_mode``; the trajectory does not depend on it).
    episodes : sequence of RecordedEpisode
        From :func:`record_expert`.

    Returns
    -------
    ReplayStats

    Raises
    ------
    RuntimeError
        If an episode ends before its last action, not at it, or with another success than the
        recorded one (the replay is then not the expert's episode).
    """
    steps = contact = 0
    outcomes: list[tuple[int, bool]] = []
    seconds = 0.0
    for ep in episodes:
        t = time.perf_counter()
        env.reset(seed=ep.seed)
        n = 0
        done = False
        info: dict = {}
        for a in ep.actions:
            _, _, term, trunc, info = env.step(a)
            contact += info["in_contact"]
            n += 1
            if term or trunc:
                done = True
                break
        seconds += time.perf_counter() - t
        steps += n
        success = bool(info.get("is_success", False))
        outcomes.append((n, success))
        if not done or n != len(ep.actions) or success != ep.success:
            raise RuntimeError(
                f"replay of seed {ep.seed} diverged: {n} steps (ended: {done}), success {success};"
                f" recorded {len(ep.actions)} steps, success {ep.success}"
            )
    return ReplayStats(steps, contact, seconds, outcomes)


def vec_rate(n_envs: int, steps: int) -> float:
    envs = gym.make_vec("cellsim:CellRotation-v0", num_envs=n_envs, vectorization_mode="async")
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    for _ in range(steps // n_envs):
        envs.step(rng.integers(5, size=n_envs))
    r = (steps // n_envs) * n_envs / (time.perf_counter() - t)
    envs.close()
    return r


def print_workloads(
    modes: Sequence[str],
    med: dict[str, float],
    cell: dict[str, str],
    contact: dict[str, list[float]],
    replays: dict[str, list[ReplayStats]] | None,
    anchor: float,
) -> None:
    """Print the table of both workloads per observation mode, and the goals not met."""
    print(
        "| obs_mode | workload | steps/s (median of rounds) | × CartPole-v1 | steps in contact"
        " | goal | met |"
    )
    print("|---|---|---:|---:|---:|---:|---|")
    unmet = []
    for m in modes:
        rows = [("random actions", med[cell[m]], statistics.fmean(contact[m]))]
        if replays:
            reps = replays[m]
            rows.append(
                (
                    "expert replay",
                    statistics.median(s.rate for s in reps),
                    sum(s.in_contact for s in reps) / sum(s.steps for s in reps),
                )
            )
        for workload, value, fraction in rows:
            ratio = value / anchor
            met = ratio >= GOALS[m]
            if not met:
                unmet.append(f"{m} / {workload}")
            print(
                f"| {m} | {workload} | {value:,.0f} | {ratio:.2f} | {fraction:.3f}"
                f" | ≥ {GOALS[m]:g}× | {'yes' if met else 'no'} |"
            )
    print()
    print("Goals: all met." if not unmet else f"Goals not met: {', '.join(unmet)}.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20000, help="random actions per round")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument(
        "--episodes", type=int, default=50, help="expert episodes replayed per round (0: none)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the expert's episodes")
    args = parser.parse_args()
    modes = ("pixels", "state")
    cell = {m: f"CellRotation-v0 {m}" for m in modes}
    envs = {
        "CartPole-v1": gym.make("CartPole-v1"),
        **{cell[m]: gym.make("CellRotation-v0", obs_mode=m) for m in modes},
    }
    recorded = record_expert(args.episodes, args.seed) if args.episodes > 0 else []
    rates: dict[str, list[float]] = {k: [] for k in envs}
    contact: dict[str, list[float]] = {m: [] for m in modes}
    replays: dict[str, list[ReplayStats]] = {m: [] for m in modes}
    for r in range(args.rounds):
        rates["CartPole-v1"].append(rate(envs["CartPole-v1"], args.steps, seed=r))
        for m in modes:
            value, fraction = random_contact_rate(envs[cell[m]], args.steps, seed=r)
            rates[cell[m]].append(value)
            contact[m].append(fraction)
        for m in modes if recorded else ():
            replays[m].append(replay(envs[cell[m]], recorded))
    med = {k: statistics.median(v) for k, v in rates.items()}
    anchor = med["CartPole-v1"]
    print("| env | steps/s (median of rounds) | × CartPole-v1 |")
    print("|---|---:|---:|")
    for name, value in med.items():
        print(f"| {name} | {value:,.0f} | {value / anchor:.2f} |")

    print()
    if recorded:
        wins = sum(ep.success for ep in recorded)
        n_steps = sum(len(ep.actions) for ep in recorded)
        print(
            f"Expert replay: {len(recorded)} episodes (seed {args.seed}), {n_steps:,} steps,"
            f" {wins}/{len(recorded)} successes."
        )
    else:
        print("Expert replay: skipped (--episodes 0).")
    print()
    print_workloads(modes, med, cell, contact, replays if recorded else None, anchor)

    one = vec_rate(1, args.steps // 2)
    two = vec_rate(2, args.steps // 2)
    print()
    print("| make_vec async (pixels) | steps/s | × 1 env |")
    print("|---|---:|---:|")
    print(f"| 1 env | {one:,.0f} | 1.00 |")
    print(f"| 2 envs | {two:,.0f} | {two / one:.2f} |")


if __name__ == "__main__":
    main()
