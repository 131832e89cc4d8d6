"""The paper's ablation on this CPU: four prior-knowledge variants and SB3's DQN, same budget.

Trains, with the same seeds and budget, the four variants of the paper's Fig. 5 (prior knowledge
in both steps, step 1 only, step 2 only, none = plain DQN) with the ``fast`` recipe, and
Stable-Baselines3's ``DQN`` (``MlpPolicy``, its defaults except the exploration schedule) on the
same env as an outside reference; then evaluates each kept policy (``best.pt`` when the recipe
evaluates during training, else ``model.pt``; SB3's final model) greedily on the same evaluation
episodes. Anchors: the scripted experts and the random policy.

The budget is a count: every run makes ``--env-steps`` env steps in step 2 (default: the
recipe's ``train_env_steps``, 440,000), SB3's as many; the variants with prior knowledge in step
1 first make ``--pretrain-updates`` updates on the demonstrations (default: the recipe's 3,000),
and with ``--obs pixels`` every run first fits its state estimator (``--estimator-updates``,
default the recipe's 10,000). ``--minutes M`` also caps each run's wall time
(``train(..., max_minutes=M)``; SB3's training stops at the same time).

Run: ``.venv/bin/python benchmarks/dqn_ablation.py --obs state --seeds 0,1 --jobs 2
[--env-steps N] [--minutes M]`` (run directories go to ``--out``, default a temporary
directory). The runs trained at the same time split the physical cores' torch threads between
them: with ``--jobs 2`` on two cores, each has one thread.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import cellsim
from agents.dqn.checkpoint import load_policy
from agents.dqn.config import VARIANTS, preset, resolve_threads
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


def train_sb3(obs_mode: str, env_steps: int, minutes: float | None, seed: int):
    """SB3's DQN trained for ``env_steps`` env steps (ε annealed over the first 10% of them)."""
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
    clock = WallClock(60 * minutes) if minutes else None
    model.learn(total_timesteps=env_steps, callback=clock)
    return SB3Policy(model, obs_mode, stack), int(model.num_timesteps)


def _budget(obs: str, env_steps: int | None, pretrain: int | None, estimator: int | None) -> dict:
    """The count budget of every cellsim run: the recipe's where a flag is not given."""
    fast = preset("fast", obs)
    budget = {
        "train_env_steps": fast.train_env_steps if env_steps is None else env_steps,
        "pretrain_updates": fast.pretrain_updates if pretrain is None else pretrain,
    }
    if fast.state_estimator:
        budget["estimator_updates"] = fast.estimator_updates if estimator is None else estimator
    return budget


def _run_variant(
    job: tuple[str, str, int, dict, float | None, str, str, int, int],
) -> tuple[str, int, int, dict]:
    """Train one variant for one seed and evaluate its kept network (a worker process)."""
    variant, obs, seed, budget, minutes, demos, out, episodes, threads = job
    s1, s2 = VARIANTS[variant]
    cfg = preset("fast", obs).replace(
        prior_step1=s1, prior_step2=s2, seed=seed, torch_threads=threads, **budget
    )
    res = train(cfg, Path(out) / f"{obs}-{variant}-seed{seed}", demos=demos, max_minutes=minutes)
    best = res.out_dir / "best.pt"
    policy = load_policy(best if best.is_file() else res.checkpoint)
    steps = res.summary["counters"]["env_steps"]
    return variant, seed, steps, evaluate(policy, episodes, EVAL_SEED).summary()


def _run_sb3(job: tuple[str, int, int, float | None, int, int]) -> tuple[str, int, int, dict]:
    obs, seed, env_steps, minutes, episodes, threads = job
    import torch

    torch.set_num_threads(threads)  # as the cellsim runs: their share of the cores
    policy, steps = train_sb3(obs, env_steps, minutes, seed)
    return "sb3", seed, steps, evaluate(policy, episodes, EVAL_SEED).summary()


LABELS = {
    "dqn": "plain DQN (`dqn`)",
    "step1": "prior in step 1 only (`step1`)",
    "step2": "prior in step 2 only (`step2`)",
    "both": "prior in both steps (`both`, the paper's)",
    "sb3": "SB3 DQN (no demos)",
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs", choices=("state", "pixels"), default="state")
    parser.add_argument(
        "--env-steps", type=int, help="step 2 env steps per run, SB3's too (default: the recipe's)"
    )
    parser.add_argument(
        "--pretrain-updates", type=int, help="step 1 updates of step1/both (default: the recipe's)"
    )
    parser.add_argument(
        "--estimator-updates", type=int, help="pixels: step 0 updates (default: the recipe's)"
    )
    parser.add_argument(
        "--minutes", type=float, help="also cap each run's wall time [min] (default: no cap)"
    )
    parser.add_argument("--episodes", type=int, default=200, help="evaluation episodes")
    parser.add_argument("--seeds", default="0", help="comma-separated training seeds")
    parser.add_argument("--jobs", type=int, default=1, help="runs trained at the same time")
    parser.add_argument(
        "--demos", help="demonstrations .npz (default: record 200 probing-expert episodes)"
    )
    parser.add_argument("--out", help="directory for the runs (default: temporary)")
    parser.add_argument("--no-sb3", action="store_true")
    args = parser.parse_args()
    seeds = [int(v) for v in args.seeds.split(",") if v.strip()]
    if args.minutes is not None and not args.minutes > 0:
        parser.error(f"--minutes {args.minutes:g}: must be > 0")
    budget = _budget(args.obs, args.env_steps, args.pretrain_updates, args.estimator_updates)
    env_steps = budget["train_env_steps"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        demos = args.demos
        if demos is None:
            from agents.demos import record_demos, save_demos

            demos = str(out / "demos.npz")
            if not Path(demos).is_file():
                save_demos(record_demos("probing-expert", 200, seed=10_000), demos)
        threads = max(1, resolve_threads(0) // args.jobs)
        jobs = [(v, args.obs, s, budget, args.minutes, str(demos), str(out), args.episodes,
                 threads) for s in seeds for v in VARIANTS]  # fmt: skip
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=ctx) as pool:
            futures = [pool.submit(_run_variant, job) for job in jobs]
            if not args.no_sb3:
                sb3 = [(args.obs, s, env_steps, args.minutes, args.episodes, threads)
                       for s in seeds]  # fmt: skip
                futures += [pool.submit(_run_sb3, job) for job in sb3]
            results = [f.result() for f in futures]
        anchors = [(f"anchor: {name}", evaluate(name, args.episodes, EVAL_SEED).summary())
                   for name in ("expert", "probing-expert", "random")]  # fmt: skip

    budget_text = ", ".join(f"{k} {v:,}" for k, v in budget.items())
    budget_text = budget_text.replace("pretrain_updates", "(step1, both) pretrain_updates")
    cap = f", each capped at {args.minutes:g} min" if args.minutes else ""
    print(f"obs {args.obs}, {budget_text} per run (SB3: {env_steps:,} env steps){cap}, seeds "
          f"{args.seeds}, {args.jobs} at a time, {args.episodes} evaluation episodes "
          f"(seed {EVAL_SEED})\n")  # fmt: skip
    print("| policy | seed | env steps trained | success | 95% CI | out of sight | mean return | "
          "total force [µN] | total indentation [µm] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")

    def row(name: str, seed: str, steps: str, s: dict) -> None:
        f, i = s["mean_total_force_n"], s["mean_total_indentation_um"]
        lo, hi = s["success_ci95"]
        print(f"| {name} | {seed} | {steps} | {s['success_rate']:.1%} | [{lo:.2f}, {hi:.2f}] | "
              f"{s['out_of_sight_rate']:.1%} | {s['mean_return']:.2f} | "
              f"{'n/a' if f is None else f'{f * 1e6:.2f}'} | "
              f"{'n/a' if i is None else f'{i:.0f}'} |")  # fmt: skip

    for key, label in LABELS.items():
        mine = [r for r in results if r[0] == key]
        for _, seed, steps, summary in mine:
            row(label, str(seed), f"{steps:,}", summary)
    for name, summary in anchors:
        row(name, "-", "0", summary)
    print("\nmean over seeds:\n")
    print("| policy | success | out of sight | mean return |")
    print("|---|---|---|---|")
    for key, label in LABELS.items():
        mine = [r[3] for r in results if r[0] == key]
        if mine:
            m = {k: float(np.mean([s[k] for s in mine]))
                 for k in ("success_rate", "out_of_sight_rate", "mean_return")}  # fmt: skip
            print(f"| {label} | {m['success_rate']:.1%} | {m['out_of_sight_rate']:.1%} | "
                  f"{m['mean_return']:.2f} |")  # fmt: skip


if __name__ == "__main__":
    main()
