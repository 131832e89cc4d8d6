"""Sweep throughput: episodes per second of the expert over a 4×4 parameter grid.

Runs the same sweep (Young's modulus × aspiration pressure, 4 values each, the scripted expert,
``--episodes`` per cell) on

* the local backend with 1 worker (the anchor: cells run in the calling process),
* the local backend with 2 worker processes (goal: ≥ 1.7× the anchor),
* the Ray backend with 2 CPUs, the local Ray instance started and stopped by the sweep, as
  ``cellsim sweep --backend ray`` does (goal: within 15% of local with 2 workers),
* the Ray backend on an already running Ray instance (the cluster case: no start-up),

checks that all four tables are identical, and prints a markdown table. Wall times include the
backend's start-up (process pool, Ray instance) because a user waits for it too.

Usage::

    python benchmarks/sweep_scaling.py --episodes 40
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from cellsim.params import load_preset
from cellsim.sweep import LocalBackend, RayBackend, SweepTask, build_cells, parse_params, run_sweep


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=40, help="episodes per cell")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", default="expert")
    parser.add_argument("--skip-ray", action="store_true")
    args = parser.parse_args()

    preset = load_preset("porcine")
    axes = parse_params(
        ["youngs_modulus_pa=8000:12000:4", "holding_pressure_pa=3000:5000:4"], preset.params
    )
    cells = build_cells(axes, seed=args.seed)
    task = SweepTask(
        metric="evaluate",
        names=tuple(a.name for a in axes),
        base=preset.params,
        base_ranges=preset.ranges,
        policy=args.policy,
        episodes=args.episodes,
    )
    episodes = len(cells) * args.episodes
    runs: list[tuple[str, object]] = [
        ("local, 1 worker (anchor)", LocalBackend(1)),
        ("local, 2 workers", LocalBackend(2)),
    ]
    if not args.skip_ray:
        runs.append(("ray, 2 CPUs, instance started by the sweep", RayBackend(workers=2)))
        runs.append(("ray, 2 CPUs, running instance", "ray-warm"))
    results: list[tuple[str, float]] = []
    tables: list[bytes] = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, backend) in enumerate(runs):
            out = Path(tmp) / f"run{i}.csv"
            if backend == "ray-warm":
                import ray

                ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
                try:
                    t0 = time.perf_counter()
                    run_sweep(task, cells, out, backend=RayBackend(workers=2))
                    wall = time.perf_counter() - t0
                finally:
                    ray.shutdown()
            else:
                t0 = time.perf_counter()
                run_sweep(task, cells, out, backend=backend)
                wall = time.perf_counter() - t0
            results.append((label, wall))
            tables.append(out.read_bytes())
    identical = all(t == tables[0] for t in tables)

    anchor = results[0][1]
    local2 = results[1][1]
    print(
        f"Sweep throughput, {args.policy}, 4×4 grid × {args.episodes} episodes"
        f" = {episodes} episodes; {os.cpu_count()} CPUs, load average"
        f" {os.getloadavg()[0]:.2f} at the end{_cpu_pressure()}; Python"
        f" {platform.python_version()}\n"
    )
    print("| backend | wall [s] | episodes/s | vs local 1 worker | vs local 2 workers |")
    print("|---|---|---|---|---|")
    for label, wall in results:
        print(
            f"| {label} | {wall:.2f} | {episodes / wall:.1f} | {anchor / wall:.2f}×"
            f" | {local2 / wall:.2f}× |"
        )
    print(f"\nAll tables identical: {identical}")
    if not identical:
        raise SystemExit("tables differ between backends")


def _cpu_pressure() -> str:
    """Linux CPU pressure (share of time runnable tasks waited for a CPU), if available."""
    try:
        line = Path("/proc/pressure/cpu").read_text(encoding="utf-8").splitlines()[0]
    except OSError:
        return ""
    avg60 = dict(kv.split("=") for kv in line.split()[1:])["avg60"]
    return f", CPU pressure {avg60}% (avg60)"


if __name__ == "__main__":
    main()
