"""Vision in the loop: a policy observing the simulator against observing micrographs of it.

Run::

    python benchmarks/vision_in_loop.py [--policy expert] [--episodes 50] [--seed 0] [--workers 2]
        [--field-guard observed --guard-margin-um 2]

Evaluates the policy (any ``--policy`` of ``cellsim evaluate``: ``expert``, ``probing-expert``,
..., or a DQN checkpoint ``PATH.pt``) on the same seeded episodes twice, with ``--observe sim``
(the simulator's own observation and world) and with ``--observe micrograph`` (every state
rendered to a synthetic micrograph, read by the detector; :mod:`calibration.loop`), and prints
both success and out-of-sight rates, their ratio (micrograph / sim), the vision's failure rate
and errors, and the steps/s of both against CartPole-v1's (measured as in
``benchmarks/env_throughput.py``, the machine's speed anchor). ``--field-guard observed`` (a DQN
checkpoint's option, as in ``cellsim evaluate``) masks the moves that would bring the tip, where
the policy observes it, within ``--guard-margin-um`` of the field's edge: a rig's travel limits,
on both observations alike.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_throughput import rate

from agents.evaluate import EvalReport, evaluate
from calibration.loop import MicrographWrapper


def run(args: argparse.Namespace, observe: str) -> tuple[EvalReport, float]:
    """Evaluate the policy with one observation; returns the report and its steps/s."""
    t = time.perf_counter()
    report = evaluate(
        args.policy,
        args.episodes,
        args.seed,
        workers=args.workers,
        env_kwargs={"max_episode_steps": args.max_steps},
        env_wrapper=MicrographWrapper() if observe == "micrograph" else None,
        policy_options=_guard(args),
        progress=sys.stderr.isatty(),
    )
    steps = sum(e.steps for e in report.episodes)
    return report, steps / (time.perf_counter() - t)


def _guard(args: argparse.Namespace) -> dict[str, object] | None:
    """The DQN policy's field-guard options, if asked for."""
    if args.field_guard is None:
        return None
    return {"field_guard": args.field_guard, "guard_margin_um": args.guard_margin_um}


def _ratio(a: float, b: float) -> str:
    return f"{a / b:.2f}" if b else ("1.00" if a == b else "inf")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default="expert")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=500)
    parser.add_argument("--anchor-steps", type=int, default=20000)
    parser.add_argument("--field-guard", choices=("env", "observed"), default=None)
    parser.add_argument("--guard-margin-um", type=float, default=0.0)
    args = parser.parse_args()
    anchor = rate(gym.make("CartPole-v1"), args.anchor_steps, seed=0)
    out = {obs: run(args, obs) for obs in ("sim", "micrograph")}
    (sim, sim_rate), (mic, mic_rate) = out["sim"], out["micrograph"]
    s, m = sim.summary(), mic.summary()
    guard = ""
    if args.field_guard:
        guard = f", field guard {args.field_guard} at {args.guard_margin_um:g} µm"
    print(f"policy {sim.policy}, {args.episodes} episodes, seed {args.seed},"
          f" {args.workers} worker(s){guard}")  # fmt: skip
    print()
    print("| observe | success | out of sight | mean steps | steps/s | × CartPole-v1 |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, summ, r in (("sim", s, sim_rate), ("micrograph", m, mic_rate)):
        win, lost = 100 * summ["success_rate"], 100 * summ["out_of_sight_rate"]
        print(
            f"| {name} | {win:.1f} % | {lost:.1f} % | {summ['mean_steps']:.0f} | {r:,.1f}"
            f" | {r / anchor:.2g} |"
        )
    print()
    print(f"success ratio (micrograph / sim): {_ratio(m['success_rate'], s['success_rate'])}")
    print(
        "out-of-sight ratio (micrograph / sim):"
        f" {_ratio(m['out_of_sight_rate'], s['out_of_sight_rate'])}"
    )
    print(
        f"vision: {100 * m['vision_failure_rate']:.1f} % of frames with a structure not found,"
        f" mean tip error {m['mean_tip_error_um']:.2f} µm,"
        f" mean polar-angle error {m['mean_polar_error_deg']:.2f}°"
    )
    print(f"CartPole-v1 anchor: {anchor:,.0f} steps/s (one process)")


if __name__ == "__main__":
    main()
