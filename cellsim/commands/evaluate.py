"""``cellsim evaluate``: score a policy on seeded episodes with the paper's metrics."""

from __future__ import annotations

import argparse

from cellsim.commands import _policy_args as common

DESCRIPTION = """\
Run a policy on N randomised CellRotation-v0 episodes and report the metrics of the paper's
Fig. 6: success rate (with a 95% Wilson interval), out-of-sight rate, mean return (Eq. 5), mean
steps, and the mean total force and total indentation summed over an episode's steps (over
successful episodes only). Episode i's seed derives from --seed, so two runs with the same
arguments agree exactly, whatever --workers is.

With --observe micrograph the policy sees only what the microscope vision reads: every state is
rendered to a realistic synthetic micrograph (a new imaging style per episode, seeded from the
episode seed), the detector reads it, and the observation (frame or state vector, and the world
that scripted policies read) is rebuilt from the detection alone; a structure that is not found
keeps its last detection. The scenes are those of --observe sim; the report adds the vision's
failure rate (frames with a structure not found) and the mean tip and polar-angle errors."""

EPILOG = """\
examples:
  cellsim evaluate --policy expert --episodes 1000 --seed 0
  cellsim evaluate --policy runs/paper/model.pt --episodes 200 --workers 2 --json
  cellsim evaluate --policy runs/fast/best.pt --episodes 300 --min-start-deg 110
  cellsim evaluate --policy runs/fast/best.pt --episodes 1000 --seed 1 --field-guard
  cellsim evaluate --policy runs/pixels/best.pt --episodes 1000 --seed 1 --field-guard observed
  cellsim evaluate --policy expert --episodes 20 --observe micrograph --workers 2"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``evaluate`` sub-command."""
    p = subparsers.add_parser(
        "evaluate", help="score a policy on seeded episodes", description=DESCRIPTION,
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--policy", default="expert", help=common.POLICY_HELP + " (default: expert)")
    p.add_argument("--episodes", type=int, default=100, help="number of episodes (default: 100)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed, ≥ 0 (default: 0)")
    p.add_argument(
        "--workers", type=int, default=1,
        help="worker processes; results do not depend on it (default: 1)",
    )  # fmt: skip
    p.add_argument(
        "--obs", choices=("pixels", "state"), default=None,
        help="observation the env produces (default: the policy's own; a checkpoint's is fixed)",
    )  # fmt: skip
    p.add_argument(
        "--observe", choices=("sim", "micrograph"), default="sim",
        help="what the policy perceives: the simulator's state ('sim', the default) or what the"
        " vision pipeline detects in a synthetic micrograph of it ('micrograph', vision in the"
        " loop; slow, about 0.1 s per step)",
    )  # fmt: skip
    p.add_argument(
        "--min-start-deg", type=float, default=0.0, metavar="DEG",
        help="play only scenes whose polar body starts at least DEG degrees from three o'clock,"
        " where trained agents fail (e.g. 110); the first N such scenes of the seed's sequence"
        " (default: 0, every scene)",
    )  # fmt: skip
    p.add_argument(
        "--field-guard", nargs="?", const="env", default=None, choices=("env", "observed"),
        help="DQN checkpoints: never choose a move that would take the tip out of the field of"
        " view (the travel limits a manipulator's controller would set; the paper's agent has"
        " none, so the default is off). 'env' (the default of a bare --field-guard) reads the"
        " tip's true position from the simulator; 'observed' reads it from what the agent"
        " observes, a pixel agent's estimate from its frames, as a real set-up would",
    )  # fmt: skip
    p.add_argument(
        "--guard-margin-um", type=float, default=None, metavar="UM",
        help="with --field-guard: also forbid moves that bring the tip within UM µm of the"
        " edge (default: 1.5 for 'observed' on a pixel checkpoint, to absorb the error of"
        " the tip read from the frame; else 0)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument(
        "--per-episode", default=None, metavar="FILE.csv",
        help="also write one CSV row per episode (seed, success, return, steps, totals)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    common.add_env_args(p)
    common.add_noise_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Evaluate and print the metrics."""
    import json

    from agents.evaluate import evaluate
    from agents.policies import make_policy, resolve_policy_spec
    from cellsim.errors import CellsimError

    common.check_counts(args)
    spec = str(args.policy)
    args.policy = resolve_policy_spec(args.policy)  # a run directory: its best.pt
    is_dqn = args.policy.endswith(".pt")
    if is_dqn and spec.startswith("pretrained:"):
        args.policy = spec  # checked where it is, reported by its name
    if not 0.0 <= args.min_start_deg < 180.0:
        raise CellsimError(f"--min-start-deg {args.min_start_deg}: must be in [0, 180) degrees")
    options = common.policy_options(args)
    if args.guard_margin_um is not None and args.field_guard is None:
        raise CellsimError("--guard-margin-um needs --field-guard")
    if args.field_guard:
        if not is_dqn:
            raise CellsimError("--field-guard only applies to a DQN checkpoint PATH.pt")
        options["field_guard"] = args.field_guard
        if args.guard_margin_um is not None:
            options["guard_margin_um"] = args.guard_margin_um
    env_kwargs = common.env_kwargs(args)
    if args.per_episode is not None:
        common.check_writable(args.per_episode, "--per-episode")
    policy = make_policy(args.policy, **options)
    obs_mode = args.obs
    if obs_mode is not None and is_dqn and obs_mode != policy.obs_mode:
        raise CellsimError(
            f"--obs {obs_mode}: the checkpoint was trained on {policy.obs_mode} observations"
        )
    env_wrapper = None
    if args.observe == "micrograph":
        from calibration.loop import MicrographWrapper

        env_wrapper = MicrographWrapper()
    report = evaluate(
        args.policy if args.workers > 1 else policy,
        args.episodes,
        args.seed,
        workers=args.workers,
        env_kwargs=env_kwargs,
        policy_options=options,
        obs_mode=obs_mode,
        progress=common.show_progress(args),
        min_start_deg=args.min_start_deg,
        env_wrapper=env_wrapper,
    )
    summary = report.summary()
    if args.per_episode is not None:
        _write_csv(args.per_episode, report.rows())
    if args.json:
        extra = {"min_start_deg": args.min_start_deg} if args.min_start_deg else {}
        if args.observe != "sim":
            extra["observe"] = args.observe
        if args.field_guard:
            extra["field_guard"] = args.field_guard
            extra["guard_margin_um"] = policy.guard_margin_um
        print(json.dumps({**summary, "policy": report.policy, "seed": args.seed, **extra}))
    else:
        print(format_table(report.policy, args.seed, summary))
    return 0


def format_table(policy: str, seed: int, s: dict) -> str:
    """A readable table of an evaluation summary."""
    lo, hi = s["success_ci95"]
    force = s["mean_total_force_n"]
    indent = s["mean_total_indentation_um"]
    rows = [
        (
            "success rate",
            f"{100 * s['success_rate']:.1f} %  (95% CI {100 * lo:.1f}-{100 * hi:.1f} %)",
        ),
        ("out-of-sight rate", f"{100 * s['out_of_sight_rate']:.1f} %"),
        ("mean return", f"{s['mean_return']:.2f}"),
        ("mean steps", f"{s['mean_steps']:.1f}"),
        (
            "mean total force",
            "-" if force is None else f"{force * 1e6:.2f} µN  (successful episodes)",
        ),
        (
            "mean total indentation",
            "-" if indent is None else f"{indent:.0f} µm  (successful episodes)",
        ),
    ]
    if "vision_failure_rate" in s:
        rows += [
            ("vision failure rate", f"{100 * s['vision_failure_rate']:.1f} %  (frames)"),
            ("mean tip error", f"{s['mean_tip_error_um']:.2f} µm"),
            ("mean polar error", f"{s['mean_polar_error_deg']:.2f}°"),
        ]
    width = max(len(r[0]) for r in rows)
    head = f"policy {policy}: {s['episodes']} episodes, seed {seed}"
    return "\n".join([head, *(f"  {name:<{width}}  {value}" for name, value in rows)])


def _write_csv(path: str, rows: list[dict]) -> None:
    import csv
    import io

    from cellsim.fileio import atomic_write_text

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())
