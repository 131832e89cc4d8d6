"""End-to-end main job (``make demo``): demos → two-step DQN → evaluation → figures → GIF.

The whole pipeline of the paper on this machine, with a GIF of the trained agent rotating a cell:

1. record the fast preset's number of demonstration episodes of the probing expert (1,000 for
   state observations; the paper has 200 episodes of prior knowledge) from an operator who, like
   the agent, does not see the cell's mechanics;
2. train with the ``fast`` recipe: step 1 on the demonstrations alone, step 2 interacting with
   every batch keeping a share of demonstrations, for the recipe's fixed budget of updates and
   env steps (``--minutes`` caps the wall time if given), keeping the network of the best greedy
   evaluation as ``best.pt``;
3. evaluate that greedy agent on ``--episodes`` new episodes with randomised mechanics, alone
   and with the field-of-view guard (``cellsim evaluate --field-guard``), next to the two
   shipped agents (``pretrained:state``, ``pretrained:pixels``), the two experts and the
   random policy (two worker processes);
4. draw Fig. 5 and Fig. 6 (``cellsim plot``);
5. record one episode of the agent as a GIF (``cellsim record``).

Run: ``.venv/bin/python examples/train_end_to_end.py [--out runs/end_to_end] [--obs state]``
(training prints its plan and expected duration first). Everything goes into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

EVAL_SEED = 2024
"""Seed of the evaluation episodes (the demonstrations use seeds from 10,000 + the run seed)."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/end_to_end", help="output directory")
    parser.add_argument("--obs", choices=("state", "pixels"), default="state")
    parser.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="optional cap on the training's wall time (default: none; the budget is counts)",
    )
    parser.add_argument("--episodes", type=int, default=200, help="evaluation episodes")
    parser.add_argument(
        "--demo-episodes",
        type=int,
        default=None,
        help="demonstration episodes (default: the fast preset's demo_episodes, 1000 for state)",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    from agents.demos import record_demos, save_demos
    from agents.dqn.config import preset
    from agents.evaluate import evaluate
    from cellsim.cli import main as cellsim

    out = Path(args.out)
    run_dir = out / "run"
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    demos = out / "demos.npz"
    if args.demo_episodes is None:
        args.demo_episodes = preset("fast", args.obs).demo_episodes
    if not demos.is_file():
        print(f"[1/5] recording {args.demo_episodes} probing-expert demonstration episodes",
              flush=True)  # fmt: skip
        save_demos(
            record_demos("probing-expert", args.demo_episodes, seed=10_000 + args.seed), demos
        )
    else:
        print(f"[1/5] reusing {demos}")

    print(f"[2/5] two-step training, fast recipe, {args.obs} observations", flush=True)
    train_args = ["train", "--recipe", "fast", "--obs", args.obs, "--demos", str(demos),
                  "--out", str(run_dir), "--seed", str(args.seed)]  # fmt: skip
    if args.minutes is not None:
        train_args += ["--minutes", f"{args.minutes:g}"]
    if (run_dir / "model.pt").is_file():
        train_args.append("--resume")  # an earlier invocation was interrupted (or finished)
    code = cellsim(train_args)
    if code != 0:
        return code
    model = run_dir / "best.pt"
    if not model.is_file():
        model = run_dir / "model.pt"

    print(f"[3/5] evaluating on {args.episodes} new episodes (seed {EVAL_SEED})", flush=True)
    runs = {  # row -> (policy, its options); the shipped pixel agent acts with its guard
        str(model): (str(model), {}),
        "field-guard": (str(model), {"field_guard": True}),
        "pretrained:state": ("pretrained:state", {}),
        "pretrained:pixels": ("pretrained:pixels", {"field_guard": "observed"}),
        **{name: (name, {}) for name in ("probing-expert", "expert", "random")},
    }
    rows = {
        row: evaluate(name, episodes=args.episodes, seed=EVAL_SEED, workers=2,
                      policy_options=options).summary()
        for row, (name, options) in runs.items()
    }  # fmt: skip
    report = out / "evaluation.json"
    report.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    print("| policy | success | out of sight | mean return | total force [µN] | "
          "total indentation [µm] |\n|---|---|---|---|---|---|")  # fmt: skip
    for name, s in rows.items():
        label = {
            str(model): "trained DQN",
            "field-guard": "trained DQN + field guard",
            "pretrained:state": "pretrained:state (shipped, for comparison)",
            "pretrained:pixels": "pretrained:pixels + observed field guard (shipped)",
        }.get(name, name)
        force = s["mean_total_force_n"]  # None without a successful episode
        force_un = "n/a" if force is None else f"{force * 1e6:.2f}"
        indent = s["mean_total_indentation_um"]
        indent_um = "n/a" if indent is None else f"{indent:.0f}"
        print(f"| {label} | {s['success_rate']:.1%} | {s['out_of_sight_rate']:.1%} | "
              f"{s['mean_return']:.2f} | {force_un} | {indent_um} |")  # fmt: skip

    figure = out / "fig5_fig6.png"
    episodes_csv = run_dir / "episodes.csv"
    if episodes_csv.is_file() and len(episodes_csv.read_text().splitlines()) > 1:
        print("[4/5] drawing Fig. 5 and Fig. 6", flush=True)
        label = "DQN with prior knowledge in steps 1 and 2"
        code = cellsim(["plot", str(run_dir), "--out", str(figure), "--labels", label])
        if code != 0:
            return code
    else:
        print("[4/5] no Fig. 5/6: --minutes ended the training before its first episode")
        figure = None

    print("[5/5] recording a GIF of the trained agent", flush=True)
    gif = out / "agent.gif"
    code = cellsim(["record", "--policy", str(model), "--out", str(gif), "--seed",
                    str(EVAL_SEED), "--every", "2"])  # fmt: skip
    if code != 0:
        return code

    minutes = (time.perf_counter() - t_start) / 60
    print(f"\ndone in {minutes:.1f} min. Outputs in {out}/:")
    for path in (demos, model, episodes_csv, report, figure, gif):
        if path is not None:
            print(f"  {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
