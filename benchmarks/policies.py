"""Scripted policies on the same seeded episodes: expert, noisy expert, naive baseline, random.

Runs ``agents.evaluate.evaluate`` for each policy on the same N randomised episodes (the paper's
ranges) and prints a markdown table of the paper's metrics (Fig. 6): success rate with its 95 %
Wilson interval, out-of-sight rate, mean return, mean steps, and the mean total force and total
indentation over successful episodes, with each policy's force and indentation relative to the
expert's (the anchor of the run) and the simulation speed.

    python benchmarks/policies.py --episodes 1000 --seed 0
"""

from __future__ import annotations

import argparse
import time

from agents.evaluate import evaluate

POLICIES = ("expert", "probing-expert", "noisy-expert", "naive", "random")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    rows = []
    for name in POLICIES:
        t0 = time.perf_counter()
        report = evaluate(name, args.episodes, args.seed, workers=args.workers)
        wall = time.perf_counter() - t0
        s = report.summary()
        steps = sum(e.steps for e in report.episodes)
        rows.append((name, s, wall, steps))
    anchor = rows[0][1]
    print(f"{args.episodes} episodes, seed {args.seed}, workers {args.workers}\n")
    print(
        "| policy | success | 95% CI | out of sight | return | steps | total force [µN] "
        "| total indentation [µm] | force / expert | indentation / expert | steps/s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, s, wall, steps in rows:
        lo, hi = s["success_ci95"]
        f, d = s["mean_total_force_n"], s["mean_total_indentation_um"]
        ratio_f = "-" if f is None else f"{f / anchor['mean_total_force_n']:.2f}"
        ratio_d = "-" if d is None else f"{d / anchor['mean_total_indentation_um']:.2f}"
        print(
            f"| {name} | {100 * s['success_rate']:.1f} % | {100 * lo:.1f}-{100 * hi:.1f} % "
            f"| {100 * s['out_of_sight_rate']:.1f} % | {s['mean_return']:.2f} "
            f"| {s['mean_steps']:.1f} | {'-' if f is None else f'{f * 1e6:.2f}'} "
            f"| {'-' if d is None else f'{d:.0f}'} | {ratio_f} | {ratio_d} "
            f"| {steps / wall:,.0f} |"
        )


if __name__ == "__main__":
    main()
