"""Where a policy's force goes: contact steps, turning steps, depth and F_I / F_I,min per step.

Plays each policy on the same scenes (``env.reset(seed=first_seed + i)``) and, over the
successful episodes, splits the total force of Eq. 2 into the steps that turned the cell and
the other contact steps, with the mean indentation of each and the mean ratio of the force to
the turning threshold F_I,min of Eq. 3 on the turning steps (Eq. 4 turns the cell by the same
angle whatever that ratio is, so anything above 1 buys only a margin). It also gives, on the
turning steps, how much deeper than the threshold the tip pressed: Eq. 1 makes F_I grow as d²,
so the threshold depth is d·sqrt(F_I,min / F_I), and the excess d − that is exact. With 1 µm
moves a policy that knew the threshold could keep the excess in [0, 1) µm; the share of turning
steps 1 µm or more past it is force that one move out of the cell would have saved.

Last, the return each policy earns on the reward a DQN is trained on, from the first step with
the discount γ and over every episode: Eq. 5 with its force term ``force_weight_scale`` times
as heavy, ``excess_force_weight_scale`` times Eq. 5's force weight charged on F_I − F_I,min, and
``exit_penalty`` more for leaving the field of view (``--gamma``, ``--force-weight-scale`` and
``--exit-penalty`` default to ``--recipe fast --obs state``'s, ``--excess-force-weight-scale`` to
20). A trained agent that
presses deeper than its demonstrator but earns more of this return is doing what it was asked.

Run: ``.venv/bin/python benchmarks/force_breakdown.py probing-expert DIR/best.pt --episodes 50``
(any names ``cellsim evaluate --policy`` accepts; BENCHMARKS.md, "Force: less total force and
indentation than the demonstrations the agent learned from", its paragraphs "Where it goes" and
"What the training reward asks for").
"""

from __future__ import annotations

import argparse

import numpy as np

import cellsim
from agents.demos import excess_force_n
from agents.dqn.config import preset
from agents.policies import make_policy
from cellsim.task import RewardWeights


def breakdown(
    policy, episodes: int, first_seed: int, training: dict[str, float]
) -> dict[str, float]:
    """Per-episode means over the successful episodes of ``policy`` on the scenes.

    ``training`` holds ``gamma``, ``force_weight_scale``, ``excess_force_weight_scale`` and
    ``exit_penalty`` for the training return (``train_return``, over every episode).
    """
    force_per_n = RewardWeights().force_per_n  # Eq. 5's force weight, negative
    extra_per_n = (training["force_weight_scale"] - 1.0) * force_per_n
    excess_per_n = training["excess_force_weight_scale"] * force_per_n
    returns = []
    options = dict(getattr(policy, "env_options", {}))
    env = cellsim.make_env(stack=policy.stack, obs_mode=policy.obs_mode, **options)
    rows, ratios, depth_turn, depth_other, excess = [], [], [], [], []
    for i in range(episodes):
        seed = first_seed + i
        obs, info = env.reset(seed=seed)
        policy.reset(np.random.default_rng(seed))
        ep = {"steps": 0, "contact": 0, "turning": 0, "force_turn": 0.0, "force_other": 0.0}
        ep_ratios, ep_turn, ep_other, ep_excess = [], [], [], []
        done, discount, ret = False, 1.0, 0.0
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs, env))
            done = terminated or truncated
            reward += extra_per_n * info["force_n"] + excess_per_n * excess_force_n(info)
            reward -= training["exit_penalty"] if info["out_of_sight"] else 0.0
            ret += discount * reward
            discount *= training["gamma"]
            ep["steps"] += 1
            if not info["in_contact"]:
                continue
            ep["contact"] += 1
            if info["rotated_deg"] != 0.0:
                ep["turning"] += 1
                ep["force_turn"] += info["force_n"]
                ep_turn.append(info["indentation_um"])
                ratio = info["force_n"] / info["min_force_n"]
                ep_ratios.append(ratio)
                depth = info["indentation_um"]
                ep_excess.append(depth - depth / np.sqrt(ratio))  # Eq. 1: F_I ∝ d²
            else:
                ep["force_other"] += info["force_n"]
                ep_other.append(info["indentation_um"])
        returns.append(ret)
        if info["is_success"]:
            rows.append(ep)
            ratios += ep_ratios
            depth_turn += ep_turn
            depth_other += ep_other
            excess += ep_excess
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
        "excess_um": float(np.mean(excess)) if excess else float("nan"),
        "excess_1um": float(np.mean(np.asarray(excess) >= 1.0)) if excess else float("nan"),
        "train_return": float(np.mean(returns)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+", help="policy names or DQN checkpoints (PATH.pt)")
    ap.add_argument("--episodes", type=int, default=50, help="scenes per policy (default 50)")
    ap.add_argument("--first-seed", type=int, default=5000, help="seed of the first scene")
    fast = preset("fast", "state")
    ap.add_argument("--gamma", type=float, default=fast.gamma, help="the training return's γ")
    ap.add_argument("--force-weight-scale", type=float, default=fast.force_weight_scale)
    ap.add_argument("--excess-force-weight-scale", type=float, default=20.0)
    ap.add_argument("--exit-penalty", type=float, default=fast.exit_penalty)
    args = ap.parse_args()
    training = {
        "gamma": args.gamma,
        "force_weight_scale": args.force_weight_scale,
        "excess_force_weight_scale": args.excess_force_weight_scale,
        "exit_penalty": args.exit_penalty,
    }
    print(
        "| policy | success | steps / in contact / turning | force [µN]: turning / other contact"
        " | depth [µm]: turning / other contact | F_I / F_I,min turning"
        " | depth past the threshold [µm], turning (share ≥ 1 µm)"
        f" | training return (γ {args.gamma:g}, excess ×{args.excess_force_weight_scale:g}) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name in args.policies:
        b = breakdown(make_policy(name), args.episodes, args.first_seed, training)
        total = b["force_turn_uN"] + b["force_other_uN"]
        print(
            f"| {name} | {b['success']:.0%} | {b['steps']:.0f} / {b['contact']:.0f} /"
            f" {b['turning']:.0f} | {total:.1f}: {b['force_turn_uN']:.1f} /"
            f" {b['force_other_uN']:.1f} | {b['depth_turn_um']:.2f} / {b['depth_other_um']:.2f}"
            f" | {b['force_ratio']:.2f} | {b['excess_um']:.2f} ({b['excess_1um']:.0%})"
            f" | {b['train_return']:.2f} |"
        )


if __name__ == "__main__":
    main()
