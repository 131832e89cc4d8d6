"""``cellsim demos``: record prior-knowledge demonstrations with a scripted policy."""

from __future__ import annotations

import argparse
from pathlib import Path

from cellsim.commands import _policy_args as common

DESCRIPTION = """\
Record the paper's "prior knowledge": whole episodes of transitions (s_t, a_t, r_t, s_t+1,
terminated, truncated) played by a policy, with both observation forms (the 80x80 abstract
frames, each stored once, and the state vectors) and each episode's metrics. The file is one
compressed .npz in the cellsim-demos/1 format (agents.demos.load_demos reads it; cellsim play
writes the same format); with --format minari, a Minari dataset (the offline-RL standard,
cellsim[minari]) in a new folder. The paper used 200 human episodes (about 50,000 transitions); the
noisy expert stands in for those human operators."""

EPILOG = """\
examples:
  cellsim demos --policy noisy-expert --episodes 200 --seed 0 --out demos.npz
  cellsim demos --policy expert --episodes 50 --seed 1 --out expert.npz --json
  cellsim demos --policy expert --episodes 50 --seed 1 --format minari --out expert-minari"""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``demos`` sub-command."""
    p = subparsers.add_parser(
        "demos", help="record demonstration transitions", description=DESCRIPTION,
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument(
        "--policy", default="noisy-expert",
        help=common.POLICY_HELP + " (default: noisy-expert)",
    )  # fmt: skip
    p.add_argument("--episodes", type=int, default=200, help="episodes to record (default: 200)")
    p.add_argument("--seed", type=int, default=0, help="recording seed, ≥ 0 (default: 0)")
    p.add_argument(
        "--out", required=True,
        help="output file, e.g. demos.npz (with --format minari: a new folder)",
    )  # fmt: skip
    p.add_argument(
        "--format", choices=("npz", "minari"), default="npz",
        help="cellsim's .npz (default) or a Minari dataset (cellsim[minari])",
    )  # fmt: skip
    p.add_argument(
        "--dataset-id", default="cellsim/demos-v0",
        help="Minari dataset id, namespace/name-vN (default: cellsim/demos-v0)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print a JSON summary of the recording")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    common.add_env_args(p)
    common.add_noise_args(p)
    p.set_defaults(func=run)


def _check_out(args: argparse.Namespace) -> Path:
    """The output path, checked before anything is recorded (one line if unusable)."""
    from cellsim.errors import CellsimError, require

    if args.format == "npz":
        return common.check_writable(args.out)
    require("minari", "minari")
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CellsimError(f"--out {str(out)!r} exists: a Minari dataset needs a new folder")
    common.check_writable(out / "dataset")
    return out


def run(args: argparse.Namespace) -> int:
    """Record and save the demonstrations."""
    import json
    import os

    from agents.demos import record_demos, save_demos

    common.check_counts(args)
    options = common.policy_options(args)
    env_kwargs = common.env_kwargs(args)
    out = _check_out(args)
    data = record_demos(
        args.policy, args.episodes, args.seed, env_kwargs,
        policy_options=options, progress=common.show_progress(args),
    )  # fmt: skip
    if args.format == "minari":
        from agents.minari_io import save_minari

        folder = save_minari(data, out, args.dataset_id)
        size = sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())
    else:
        save_demos(data, out)
        size = os.path.getsize(out)
    info = {
        "out": str(out),
        "format": args.format,
        "policy": data.policy,
        "episodes": data.n_episodes,
        "transitions": data.n_transitions,
        "file_bytes": size,
        "summary": data.summary(),
    }
    if args.json:
        print(json.dumps(info))
    else:
        s = info["summary"]
        print(
            f"wrote {out}: {data.n_transitions} transitions in {data.n_episodes} episodes of"
            f" {data.policy} ({info['file_bytes'] / 1e6:.1f} MB); success"
            f" {100 * s['success_rate']:.1f} %, mean return {s['mean_return']:.2f}"
        )
    return 0
