"""``cellsim demos``: record prior-knowledge demonstrations with a scripted policy."""

from __future__ import annotations

import argparse

from cellsim.commands import _policy_args as common

DESCRIPTION = """\
Record the paper's "prior knowledge": whole episodes of transitions (s_t, a_t, r_t, s_t+1,
terminated, truncated) played by a policy, with both observation forms (the 80x80 abstract
frames, each stored once, and the state vectors) and each episode's metrics. The file is one
compressed .npz in the cellsim-demos/1 format (agents.demos.load_demos reads it; cellsim play
writes the same format). The paper used 200 human episodes (about 50,000 transitions); the
noisy expert stands in for those human operators."""

EPILOG = """\
examples:
  cellsim demos --policy noisy-expert --episodes 200 --seed 0 --out demos.npz
  cellsim demos --policy expert --episodes 50 --seed 1 --out expert.npz --json"""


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
    p.add_argument("--out", required=True, help="output file, e.g. demos.npz")
    p.add_argument("--json", action="store_true", help="print a JSON summary of the recording")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    common.add_env_args(p)
    common.add_noise_args(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Record and save the demonstrations."""
    import json
    import os

    from agents.demos import record_demos, save_demos

    common.check_counts(args)
    options = common.policy_options(args)
    env_kwargs = common.env_kwargs(args)
    out = common.check_writable(args.out)
    data = record_demos(
        args.policy, args.episodes, args.seed, env_kwargs,
        policy_options=options, progress=common.show_progress(args),
    )  # fmt: skip
    save_demos(data, out)
    info = {
        "out": str(out),
        "policy": data.policy,
        "episodes": data.n_episodes,
        "transitions": data.n_transitions,
        "file_bytes": os.path.getsize(out),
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
