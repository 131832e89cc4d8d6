"""Arguments shared by ``cellsim evaluate``, ``demos``, ``record``, ``sweep`` (stdlib at import)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

POLICY_HELP = (
    "expert (scripted, reads the true state and mechanics), probing-expert (the expert "
    "without the mechanics: finds each cell's threshold by pressing deeper until it turns), "
    "noisy-expert (the probing expert with human-like imperfections), naive (push hard and slide), "
    "random, pretrained:state or pretrained:pixels (the agents shipped with the package; the"
    " pixel agent with --field-guard observed where the command has it), a trained DQN"
    " checkpoint PATH.pt, or a `cellsim train` run directory RUN_DIR (its RUN_DIR/best.pt)"
)


def add_noise_args(p: argparse.ArgumentParser) -> None:
    """Options of the noisy expert."""
    g = p.add_argument_group("noisy-expert imperfections")
    g.add_argument(
        "--action-noise", type=float, default=None, metavar="P",
        help="probability of a random key press per step (default 0.05)",
    )  # fmt: skip
    g.add_argument(
        "--over-indent-um", type=float, default=None, metavar="UM",
        help="mean extra indentation past the expert's, in µm (default 1.0)",
    )  # fmt: skip
    g.add_argument(
        "--hesitation", type=float, default=None, metavar="P",
        help="probability of waiting (action stay) per step (default 0.05)",
    )  # fmt: skip


def add_env_args(p: argparse.ArgumentParser) -> None:
    """Options of the environment."""
    g = p.add_argument_group("environment")
    g.add_argument(
        "--preset", default=None,
        help="species preset name or TOML file of parameter ranges (default: porcine, the paper)",
    )  # fmt: skip
    g.add_argument(
        "--max-steps", type=int, default=500, help="step limit of an episode (the paper's 500)"
    )


def policy_options(args: argparse.Namespace) -> dict[str, Any]:
    """Noisy-expert options given on the command line."""
    from cellsim.errors import CellsimError

    opts = {
        k: getattr(args, k)
        for k in ("action_noise", "over_indent_um", "hesitation")
        if getattr(args, k, None) is not None
    }
    if opts and args.policy != "noisy-expert":
        flags = ", ".join("--" + k.replace("_", "-") for k in opts)
        raise CellsimError(f"{flags} only apply to --policy noisy-expert")
    return opts


def env_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Environment arguments given on the command line."""
    from cellsim.errors import CellsimError

    if args.max_steps < 1:
        raise CellsimError(f"--max-steps {args.max_steps}: must be ≥ 1")
    kwargs: dict[str, Any] = {"max_episode_steps": args.max_steps}
    if args.preset is not None:
        kwargs["preset"] = args.preset
    return kwargs


def check_counts(args: argparse.Namespace) -> None:
    """Validate --episodes, --seed and --workers."""
    from cellsim.errors import CellsimError

    if args.episodes < 1:
        raise CellsimError(f"--episodes {args.episodes}: must be ≥ 1")
    if args.seed < 0:
        raise CellsimError(f"--seed {args.seed}: must be ≥ 0")
    if getattr(args, "workers", 1) < 1:
        raise CellsimError(f"--workers {args.workers}: must be ≥ 1")


def check_writable(path: str | os.PathLike[str], flag: str = "--out") -> Path:
    """Fail early, in one line, when an output file cannot be written."""
    from cellsim.errors import CellsimError

    dest = Path(path)
    if dest.is_dir():
        raise CellsimError(f"{flag} {str(dest)!r} is a directory; give a file name")
    parent = dest.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise CellsimError(f"{flag} {str(dest)!r}: directory {str(parent)!r} is not writable")
    if dest.exists() and not os.access(dest, os.W_OK):
        raise CellsimError(f"{flag} {str(dest)!r} is not writable")
    return dest


def show_progress(args: argparse.Namespace) -> bool:
    """A progress bar only for a person watching a terminal."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()
