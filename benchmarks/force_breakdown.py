"""Where a policy's force goes: contact steps, turning steps, depth and F_I / F_I,min per step.

Plays each policy on the same scenes (``env.reset(seed=first_seed + i)``) and, over the
successful episodes, splits the total force of Eq. 2 into the steps that turned the cell and
the other contact steps, with the mean indentation of each and the mean ratio of the force to
the turning threshold F_I,min of Eq. 3 on the turning steps (Eq. 4 turns the cell by the same
angle whatever that ratio is, so anything above 1 buys only a margin).

Run: ``.venv/bin/python benchmarks/force_breakdown.py probing-expert DIR/best.pt --episodes 50``
(any names ``cellsim evaluate --policy`` accepts; BENCHMARKS.md, "Force, fourteenth pass").
"""

from __future__ import annotations

import argparse

import numpy as np

import cellsim
from agents.policies import make_policy


def breakdown(policy, episodes: int, first_seed: int) -> dict[str, float]:
    """Per-episode means over the successful episodes of ``policy`` on the scenes."""
    options = dict(getattr(policy, "env_options", {}))
    env = cellsim.make_env(stack=policy.stack, obs_mode=policy.obs_mode, **options)
    rows, ratios, depth_turn, depth_other = [], [], [], []
    for i in range(episodes):
        seed = first_seed + i
        obs, info = env.reset(seed=seed)
        policy.reset(np.random.default_rng(seed))
        ep = {"steps": 0, "contact": 0, "turning": 0, "force_turn": 0.0, "force_other": 0.0}
        ep_ratios, ep_turn, ep_other = [], [], []
        done = False
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.act(obs, env))
            done = terminated or truncated
            ep["steps"] += 1
            if not info["in_contact"]:
                continue
            ep["contact"] += 1
            if info["rotated_deg"] != 0.0:
                ep["turning"] += 1
                ep["force_turn"] += info["force_n"]
                ep_turn.append(info["indentation_um"])
                ep_ratios.append(info["force_n"] / info["min_force_n"])
            else:
                ep["force_other"] += info["force_n"]
                ep_other.append(info["indentation_um"])
        if info["is_success"]:
            rows.append(ep)
            ratios += ep_ratios
            depth_turn += ep_turn
            depth_other += ep_other
    env.close()

    def mean(key: str) -> float:
        return float(np.mean([r[key] for r in rows])) if rows else float("nan")

    return {
        "success": len(rows) / episodes,
        "steps": mean("steps"),
        "contact": mean("contact"),
        "turning": mean("turning"),
        "force_turn_uN": 1e6 * mean("force_turn"),
        "force_other_uN": 1e6 * mean("force_other"),
        "depth_turn_um": float(np.mean(depth_turn)) if depth_turn else float("nan"),
        "depth_other_um": float(np.mean(depth_other)) if depth_other else float("nan"),
        "force_ratio": float(np.mean(ratios)) if ratios else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="policy names or DQN checkpoints (PATH.pt)")
    ap.add_argument("--episodes", type=int, default=50, help="scenes per policy (default 50)")
    ap.add_argument("--first-seed", type=int, default=5000, help="seed of the first scene")
    args = ap.parse_args()
    print(
        "| policy | success | steps / in contact / turning | force [µN]: turning / other contact"
        " | depth [µm]: turning / other contact | F_I / F_I,min turning |"
    )
    print("|---|---|---|---|---|---|")
    for name in args.policies:
        b = breakdown(make_policy(name), args.episodes, args.first_seed)
        total = b["force_turn_uN"] + b["force_other_uN"]
        print(
            f"| {name} | {b['success']:.0%} | {b['steps']:.0f} / {b['contact']:.0f} /"
            f" {b['turning']:.0f} | {total:.1f}: {b['force_turn_uN']:.1f} /"
            f" {b['force_other_uN']:.1f} | {b['depth_turn_um']:.2f} / {b['depth_other_um']:.2f}"
            f" | {b['force_ratio']:.2f} |"
        )


if __name__ == "__main__":
    main()
