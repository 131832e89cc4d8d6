"""The paper's ablation on this CPU: four prior-knowledge variants and SB3's DQN, same budget.

Trains, one after the other with the same seed and wall-clock budget, the four variants of the
paper's Fig. 5 (prior knowledge in both steps, step 1 only, step 2 only, none = plain DQN) with
the ``fast`` preset, and Stable-Baselines3's ``DQN`` (``MlpPolicy``, its defaults except the
exploration schedule) on the same env as an outside reference; then evaluates each greedy
policy on the same evaluation episodes. The anchor is the scripted expert that recorded the
demonstrations (and the random policy).

Run: ``.venv/bin/python benchmarks/dqn_ablation.py --obs state --minutes 3 --episodes 200``
(run directories go to ``--out``, default a temporary directory).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import cellsim
from agents.dqn.checkpoint import load_policy
from agents.dqn.config import VARIANTS, preset
from agents.dqn.train import train
from agents.evaluate import evaluate

EVAL_SEED = 31337


class SB3Policy:
    """An SB3 model as an ``agents.policies.Policy`` (greedy)."""

    def __init__(self, model, obs_mode: str, stack: int) -> None:
        self.model, self.obs_mode, self.stack, self.name = model, obs_mode, stack, "sb3-dqn"

    def reset(self, rng: np.random.Generator) -> None:
        """Nothing to reset (greedy)."""

    def act(self, obs: np.ndarray, env) -> int:
        """Greedy action of the SB3 Q-network."""
        return int(self.model.predict(obs, deterministic=True)[0])


def train_sb3(obs_mode: str, minutes: float, seed: int):
    from stable_baselines3 import DQN
    from stable_baselines3.common.callbacks import BaseCallback

    class WallClock(BaseCallback):
        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.deadline = time.perf_counter() + seconds

        def _on_step(self) -> bool:
            return time.perf_counter() < self.deadline

    stack = 1 if obs_mode == "state" else 4
    env = cellsim.make_env(stack=stack, obs_mode=obs_mode)
    model = DQN(
        "MlpPolicy" if obs_mode == "state" else "CnnPolicy",
        env,
        seed=seed,
        exploration_fraction=0.1,
        verbose=0,
        device="cpu",
        policy_kwargs={"normalize_images": True} if obs_mode == "pixels" else None,
    )
    model.learn(total_timesteps=10**8, callback=WallClock(60 * minutes))
    return SB3Policy(model, obs_mode, stack), int(model.num_timesteps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs", choices=("state", "pixels"), default="state")
    parser.add_argument("--minutes", type=float, default=3.0, help="budget per run")
    parser.add_argument("--episodes", type=int, default=200, help="evaluation episodes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--demos", help="demonstrations .npz (default: record 200 expert episodes)")
    parser.add_argument("--out", help="directory for the runs (default: temporary)")
    parser.add_argument("--no-sb3", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        demos = args.demos
        if demos is None:
            from agents.demos import record_demos, save_demos

            demos = str(out / "demos.npz")
            if not Path(demos).is_file():
                save_demos(record_demos("expert", 200, seed=10_000 + args.seed), demos)
        rows = []
        for variant, (s1, s2) in VARIANTS.items():
            cfg = preset("fast", args.obs).replace(
                prior_step1=s1, prior_step2=s2, seed=args.seed, time_limit_min=args.minutes
            )
            res = train(cfg, out / f"{args.obs}-{variant}", demos=demos)
            policy = load_policy(res.checkpoint)
            c = res.summary["counters"]
            rows.append((variant, c["env_steps"], evaluate(policy, args.episodes, EVAL_SEED)))
        if not args.no_sb3:
            policy, steps = train_sb3(args.obs, args.minutes, args.seed)
            rows.append(("SB3 DQN (no demos)", steps, evaluate(policy, args.episodes, EVAL_SEED)))
        for name in ("expert", "random"):
            rows.append((f"anchor: {name}", 0, evaluate(name, args.episodes, EVAL_SEED)))

    print(f"obs {args.obs}, {args.minutes:g} min per run, seed {args.seed}, "
          f"{args.episodes} evaluation episodes (seed {EVAL_SEED})\n")  # fmt: skip
    print("| policy | env steps trained | success | 95% CI | out of sight | mean return | "
          "total force [µN] | total indentation [µm] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for name, steps, report in rows:
        s = report.summary()
        f = s["mean_total_force_n"]
        i = s["mean_total_indentation_um"]
        lo, hi = s["success_ci95"]
        print(f"| {name} | {steps:,} | {s['success_rate']:.1%} | [{lo:.2f}, {hi:.2f}] | "
              f"{s['out_of_sight_rate']:.1%} | {s['mean_return']:.2f} | "
              f"{'n/a' if f is None else f'{f * 1e6:.2f}'} | "
              f"{'n/a' if i is None else f'{i:.0f}'} |")  # fmt: skip


if __name__ == "__main__":
    main()
