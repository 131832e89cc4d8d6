"""``cellsim train``: two-step DQN training with prior knowledge (the paper, Section III)."""

from __future__ import annotations

import argparse
from typing import Any

DESCRIPTION = """\
Train the paper's DQN agent in two steps. Step 1 trains the Q-network on demonstrations alone
(no interaction with the simulator); step 2 starts from that network and interacts with
CellRotation-v0 (ε-greedy), every batch keeping a share of demonstrations (paper: 64 per batch,
40% demonstrations).

Recipes (--recipe): 'paper' is the paper's settings (4×80×80 pixels, Fig. 4 network, 1,000,000
step-1 updates, 9,000 episodes, replay 50,000, ε 0.2 → 0.0001 over 200,000 frames; many hours
on a CPU); 'fast' is a shorter set tuned on a 2-core CPU: 3,000 step-1 updates and 440,000
step-2 env steps (≈ 58,000 updates); with pixels it adds a step 0 of 10,000 updates that fits
a CNN to read the state vector from the demonstrations' frames (state_estimator), and the agent
learns on its estimates, the frames staying all it sees. 'gentle' is the fast state recipe
learning from the noisy expert with a force budget (it presses less than its demonstrator).
Budgets are counts, never time: the same settings and seed give the same weights on any
machine. Training first prints its plan and how long it expects to take here; --minutes caps
the wall time (and warns if that would end the run before step 2). --preset names the species
of the cells (cellsim/presets), as in the other commands. Any parameter can be changed with
--set key=value (repeatable) or a TOML file (--config); --help-params lists them all.

Writes into --out: model.pt (checkpoint: network, config, env spec, the state estimator if any;
also what --resume needs), best.pt (the network of the best greedy evaluation on held-out
episodes, when eval_interval_episodes > 0 as in the fast recipe: the one to deploy), replay.npz,
episodes.csv, losses.csv and evaluations.csv (metrics), estimator.json (step 0's errors on
held-out frames), levels.json (human and random levels for `cellsim plot`), config.json,
summary.json, demos.npz (when recorded here), and tb/ with --tensorboard. Without --demos,
demonstrations are first recorded with the recipe's demo_policy (fast: the probing expert,
which like the agent does not see the mechanics)."""

EPILOG = """\
examples:
  cellsim train --recipe fast --obs state --out runs/state
  cellsim train --recipe fast --obs pixels --demos demos.npz --out runs/pixels --seed 1
  cellsim train --recipe fast --obs state --preset mouse --out runs/mouse
  cellsim train --recipe fast --obs state --variant dqn --out runs/plain-dqn --minutes 5
  cellsim train --out runs/state --resume          (continue a killed run)
  cellsim train --recipe fast --obs state --seeds 0:5 --workers 2 --out runs/seeds
  cellsim train --recipe fast --seeds 0:20 --backend ray --address auto --out /shared/runs
  cellsim train --recipe fast --obs state --set double_dqn=false --set n_step=1 --out runs/x"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``train`` sub-command."""
    p = subparsers.add_parser(
        "train",
        help="two-step DQN training with prior knowledge",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", metavar="DIR", help="run directory (created)")
    p.add_argument(
        "--recipe",
        choices=("paper", "fast", "gentle"),
        default="fast",
        help="training settings (default: fast)",
    )
    p.add_argument(
        "--preset",
        default=None,
        metavar="SPECIES",
        help="species preset of the cells: name or TOML file (default: porcine, the paper)",
    )
    p.add_argument(
        "--obs",
        choices=("pixels", "state"),
        default="state",
        help="observation: state vector or stacked 80×80 frames, the paper's (default: state)",
    )
    p.add_argument(
        "--minutes",
        type=float,
        default=None,
        metavar="M",
        help="cap on the run's wall time in minutes (default: none; the budgets are counts)",
    )
    p.add_argument(
        "--demos",
        metavar="PATH",
        help="demonstrations .npz from `cellsim demos`; default: record them with demo_policy",
    )
    p.add_argument(
        "--variant",
        choices=("both", "step1", "step2", "dqn"),
        help="prior knowledge in both steps (paper's method), step 1 only, step 2 only, or none "
        "(plain DQN); default: the recipe's (both)",
    )
    p.add_argument("--seed", type=int, help="seed of the run (default: 0)")
    _add_seeds_args(p)
    p.add_argument("--config", metavar="TOML", help="TOML file of parameters (a [train] table)")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change one parameter, e.g. --set learning_rate=3e-4 (see --help-params)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (its stored settings are used)",
    )
    p.add_argument(
        "--tensorboard", action="store_true", help="also log to DIR/tb (cellsim[tensorboard])"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar or status lines")
    p.add_argument("--json", action="store_true", help="print summary.json on stdout at the end")
    p.add_argument(
        "--help-params", action="store_true", help="list every training parameter and exit"
    )
    p.set_defaults(func=run)


def _add_seeds_args(p: argparse.ArgumentParser) -> None:
    """The ``--seeds`` options: many training seeds, one report."""
    p.add_argument(
        "--seeds",
        metavar="A:B|A,B,...",
        help="train these seeds side by side into DIR/seed-S and write one report"
        " (DIR/seeds.json, DIR/seeds.md): mean and IQM with 95%% bootstrap intervals",
    )
    p.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="with --seeds: processes here, or Ray tasks (cellsim[distributed]) (default: local)",
    )
    p.add_argument(
        "--workers", type=int, help="with --seeds: seeds at a time (default: local 1, ray: all)"
    )
    p.add_argument("--address", help="with --seeds --backend ray: a running cluster's address")
    p.add_argument(
        "--eval-episodes",
        type=int,
        default=1000,
        help="with --seeds: evaluation episodes of each seed's best.pt (default: 1000)",
    )
    p.add_argument(
        "--eval-seed",
        type=int,
        default=7,
        help="with --seeds: evaluation seed, the same for every seed (default: 7, never used"
        " in tuning)",
    )


def run(args: argparse.Namespace) -> int:
    """Run the training; returns the exit code."""
    import json
    import sys
    from pathlib import Path

    from cellsim.errors import CellsimError

    if args.help_params:
        from agents.dqn.config import TrainConfig, preset

        print(
            f"training parameters (--set KEY=VALUE), with their values in --recipe {args.recipe}"
            f" --obs {args.obs}:"
        )
        print(TrainConfig.describe(preset(args.recipe, args.obs)))
        return 0
    if not args.out:
        raise CellsimError("--out DIR is required")
    _check_recipe_flags(args)
    from agents.dqn.config import build_config
    from agents.dqn.train import train

    try:
        cfg = build_config(args.recipe, args.obs, args.config, _overrides(args))
    except ValueError as exc:
        raise CellsimError(str(exc)) from None
    out = Path(args.out)
    verbose = not args.quiet

    def say(msg: str) -> None:
        if verbose:
            print(msg, file=sys.stderr, flush=True)

    if args.seeds is not None:
        return _run_seeds(args, cfg, out, say)
    _check_out(out, args.resume)

    result = train(
        cfg,
        out,
        demos=_demos(args, cfg, out, say),
        resume=args.resume,
        progress=verbose and sys.stderr.isatty(),
        tensorboard=args.tensorboard,
        log=say,
        max_minutes=args.minutes,
    )
    if args.json:
        print(json.dumps(result.summary, indent=2))
    else:
        _report(args, cfg, out, result)
    return 0


def _run_seeds(args: argparse.Namespace, cfg: Any, out: Any, say: Any) -> int:
    """``--seeds``: every seed trained and evaluated on a sweep backend, then one report."""
    import json

    import numpy as np

    from cellsim.errors import CellsimError
    from cellsim.fileio import atomic_path
    from cellsim.sweep.backends import make_backend
    from cellsim.sweep.seeds import SeedsTask, parse_seeds, report_table, seed_report
    from cellsim.sweep.spec import Cell

    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as exc:
        raise CellsimError(str(exc)) from None
    if args.seed is not None or args.resume:
        raise CellsimError("--seeds trains several seeds: drop --seed and --resume (a rerun of"
                           " the same command resumes the seeds that did not finish)")  # fmt: skip
    if args.eval_episodes < 1 or args.eval_seed < 0:
        raise CellsimError("--eval-episodes must be ≥ 1 and --eval-seed ≥ 0")
    if args.demos:  # refused here, before DIR is made, rather than in every worker
        from agents.demos import load_demos

        load_demos(args.demos)
    backend = make_backend(args.backend, args.workers, args.address)
    out.mkdir(parents=True, exist_ok=True)
    demos = _demos(args, cfg, out, say)
    task = SeedsTask(cfg, str(out), None if demos is None else str(demos),
                     args.eval_episodes, args.eval_seed, args.minutes)  # fmt: skip
    say(f"training seeds {', '.join(map(str, seeds))} on {args.backend} into {out}/seed-S")
    rows = []
    for cell, found in backend.run(task, [Cell(i, {}, s) for i, s in enumerate(seeds)]):
        rows += found
        say(f"seed {cell.seed}: success {found[0]['success_rate']:.1%}")
    report = seed_report(rows, np.random.default_rng(0))
    report.update(eval_episodes=args.eval_episodes, eval_seed=args.eval_seed)
    table = report_table(report)
    with atomic_path(out / "seeds.json") as tmp:
        tmp.write_text(json.dumps(report, indent=2), encoding="utf-8")
    with atomic_path(out / "seeds.md") as tmp:
        tmp.write_text(table + "\n", encoding="utf-8")
    print(json.dumps(report) if args.json else table)
    return 0


def _check_recipe_flags(args: argparse.Namespace) -> None:
    """Refuse the old ``--preset paper|fast`` and a non-positive ``--minutes``."""
    from agents.dqn.config import PRESETS
    from cellsim.errors import CellsimError

    if args.preset in PRESETS:
        raise CellsimError(
            f"--preset {args.preset}: --preset names the species of the cells (porcine, human,"
            f" mouse or a TOML file), as in the other commands; the training settings are"
            f" --recipe {args.preset}"
        )
    if args.minutes is not None and not args.minutes > 0:
        raise CellsimError(f"--minutes {args.minutes:g}: must be > 0")


def _overrides(args: argparse.Namespace) -> dict[str, object]:
    """The ``--set`` overrides plus those that ``--variant`` and ``--seed`` imply."""
    from agents.dqn.config import VARIANTS, parse_overrides
    from cellsim.errors import CellsimError

    overrides: dict[str, object] = dict(parse_overrides(args.overrides))
    if args.preset is not None:
        from cellsim.params import load_preset

        load_preset(args.preset)  # an unknown species is refused before anything is written
        overrides["species"] = args.preset
    if args.variant is not None:
        overrides["prior_step1"], overrides["prior_step2"] = VARIANTS[args.variant]
    if args.seed is not None:
        if args.seed < 0:
            raise CellsimError(f"--seed {args.seed}: must be ≥ 0")
        overrides["seed"] = args.seed
    return overrides


def _check_out(out: Any, resume: bool) -> None:
    """Refuse an ``--out`` that is a file, or that holds a run when not resuming."""
    from cellsim.errors import CellsimError

    if out.exists() and not out.is_dir():
        raise CellsimError(f"--out {out}: exists and is not a directory")
    if not resume and (out / "model.pt").exists():
        raise CellsimError(f"{out} already holds a run (model.pt): use --resume or another --out")


def _demos(args: argparse.Namespace, cfg: Any, out: Any, say: Any) -> Any:
    """The demonstrations file: ``--demos``, one an interrupted run recorded, or a new one."""
    from pathlib import Path

    from cellsim.errors import CellsimError

    demos = Path(args.demos) if args.demos else None
    if demos is not None and not demos.exists():
        raise CellsimError(f"--demos {demos}: file not found")
    if demos is None and (out / "demos.npz").is_file():
        demos = out / "demos.npz"  # recorded by an earlier, interrupted invocation
    if demos is None and cfg.uses_demos and not args.resume:
        demos = out / "demos.npz"
        say(f"recording {cfg.demo_episodes} demonstration episodes with {cfg.demo_policy}")
        _record_demos(cfg, demos, args.quiet)
    return demos


def _report(args: argparse.Namespace, cfg: Any, out: Any, result: Any) -> None:
    """The lines printed at the end of a run without ``--json``."""
    s = result.summary
    rate = s.get("last_100_success_rate")
    shown = "n/a" if rate is None else f"{rate:.0%}"
    print(f"checkpoint: {result.checkpoint}")
    if result.policy_path != result.checkpoint:
        print(f"best:       {result.policy_path} ({_best_what(s)})")
    print(f"metrics:    {out / 'episodes.csv'}, {out / 'losses.csv'}")
    print(f"success rate over the last 100 training episodes: {shown}")
    print(f"evaluate with: cellsim evaluate --policy {result.policy_path} --episodes 1000")
    if s.get("stopped_by_time_limit"):
        print(
            f"note: --minutes stopped the run before its budget ({s['counters']['updates']:,}"
            " updates): continue it with cellsim train --out DIR --resume"
        )


def _best_what(s: dict[str, Any]) -> str:
    """What ``best.pt`` holds, for the report."""
    c = s["counters"]
    members = s.get("ensemble_episodes")
    if not members:
        return (
            f"greedy success {c['best_success']:.0%} on the held-out evaluation episodes, after"
            f" training episode {c['best_episode']}"
        )
    what = "the final network"
    if len(members) > 1:
        others = ", ".join(map(str, members[1:]))
        what = (
            f"mean Q-values of {len(members)} networks: the final one and the"
            f" best-evaluated after training episode(s) {others}"
        )
    return (
        f"{what}; best greedy success {c['best_success']:.0%} on the held-out evaluation episodes"
    )


DEMO_SEED_OFFSET = 10_000
"""Demonstrations are recorded with seed ``DEMO_SEED_OFFSET + seed``, so that they do not share
episodes with evaluations run with small seeds."""


def _record_demos(cfg: Any, out: Any, quiet: bool) -> None:
    """Record demonstrations with the scripted expert (:func:`agents.demos.record_demos`)."""
    import sys

    from agents.demos import record_demos, save_demos

    ds = record_demos(
        cfg.demo_policy,
        cfg.demo_episodes,
        DEMO_SEED_OFFSET + cfg.seed,
        {
            "randomize": cfg.randomize,
            "max_episode_steps": cfg.max_episode_steps,
            **({"preset": cfg.species} if cfg.species != "porcine" else {}),
        },
        progress=not quiet and sys.stderr.isatty(),
    )
    save_demos(ds, out)
