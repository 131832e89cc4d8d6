"""Environment throughput: CellRotation-v0 (pixels, state) against CartPole-v1, one process.

Run::

    python benchmarks/env_throughput.py [--steps 20000] [--rounds 3]

Random actions, resets included, every env made by ``gymnasium.make`` (so with gymnasium's
default wrappers). The envs are measured in interleaved rounds and each rate is the median over
rounds, so that load on a shared machine hits all of them alike; the ratios to CartPole are the
numbers to compare (goals: pixels ≥ 0.25×, state ≥ 0.5×). It also measures
``gymnasium.make_vec(..., vectorization_mode="async")`` with 2 envs against 1 (pixels).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

import cellsim  # noqa: F401  (registers CellRotation-v0)


def rate(env: gym.Env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    actions = rng.integers(env.action_space.n, size=steps)
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(int(a))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    envs = {
        "CartPole-v1": gym.make("CartPole-v1"),
        "CellRotation-v0 pixels": gym.make("CellRotation-v0", obs_mode="pixels"),
        "CellRotation-v0 state": gym.make("CellRotation-v0", obs_mode="state"),
    }
    rates: dict[str, list[float]] = {k: [] for k in envs}
    for r in range(args.rounds):
        for name, env in envs.items():
            rates[name].append(rate(env, args.steps, seed=r))
    med = {k: statistics.median(v) for k, v in rates.items()}
    anchor = med["CartPole-v1"]
    print("| env | steps/s (median of rounds) | × CartPole-v1 |")
    print("|---|---:|---:|")
    for name, value in med.items():
        print(f"| {name} | {value:,.0f} | {value / anchor:.2f} |")
    one = vec_rate(1, args.steps // 2)
    two = vec_rate(2, args.steps // 2)
    print()
    print("| make_vec async (pixels) | steps/s | × 1 env |")
    print("|---|---:|---:|")
    print(f"| 1 env | {one:,.0f} | 1.00 |")
    print(f"| 2 envs | {two:,.0f} | {two / one:.2f} |")


if __name__ == "__main__":
    main()
