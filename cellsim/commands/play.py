"""``cellsim play``: human teleoperation in a pygame window, recorded as demonstrations."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Mapping

from cellsim.commands import _policy_args as common

HEADLESS_DRIVERS = frozenset({"offscreen", "dummy"})
"""SDL video drivers that draw nowhere: a window on them could never be seen or closed."""

DESCRIPTION = """\
Rotate the cell yourself: a window shows the scene (the colour view, scaled up) with the force
F_I, the indentation d, the polar angle, the episode's return and outcome. Every transition is
recorded and saved to --out (the cellsim-demos/1 format of `cellsim demos`) when you press S,
press Esc or close the window, so a person can record the paper's 200 episodes in a sitting.
Needs pygame: pip install 'cellsim[play]'.

keys:
  arrow keys    move the pipette 1 um per press; held, they repeat at --rate per second
  space         wait one step (action 0, stay)
  Enter         start the next episode after one ends (an arrow key does too)
  R             abandon the current episode (not saved) and start a new one
  S             save now; Esc or closing the window saves and quits

It needs a display: without one (no DISPLAY or WAYLAND_DISPLAY on Linux, or SDL_VIDEODRIVER set
to offscreen or dummy) it says so and exits with code 2."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``play`` sub-command."""
    p = subparsers.add_parser(
        "play", help="teleoperate the pipette and record demonstrations",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument(
        "--out", default="demos-human.npz", help="recording file (default: demos-human.npz)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the episode sequence (default: 0)")
    p.add_argument(
        "--episodes", type=int, default=None,
        help="save and close after this many finished episodes (default: until you quit)",
    )  # fmt: skip
    p.add_argument(
        "--rate", type=float, default=15.0,
        help="moves per second while a key is held (default: 15)",
    )  # fmt: skip
    p.add_argument(
        "--scale", type=float, default=2.0, help="window scale of the 400 px view (default: 2)"
    )
    common.add_env_args(p)
    p.set_defaults(func=run)


def display_problem(
    environ: Mapping[str, str] | None = None, platform: str | None = None
) -> str | None:
    """Why no window could be shown here, or None when a display looks available.

    Parameters
    ----------
    environ : mapping, optional
        The environment (default: ``os.environ``).
    platform : str, optional
        ``sys.platform`` (default: this one's).

    Returns
    -------
    str or None
        A one-line reason, or None.
    """
    environ = os.environ if environ is None else environ
    platform = sys.platform if platform is None else platform
    driver = environ.get("SDL_VIDEODRIVER", "").strip().lower()
    if driver in HEADLESS_DRIVERS:
        return f"SDL_VIDEODRIVER={driver} draws no window"
    unix_desktop = not platform.startswith(("win", "darwin", "cygwin"))
    has_display = environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY")
    if not driver and unix_desktop and not has_display:
        return "neither DISPLAY nor WAYLAND_DISPLAY is set"
    return None


def _check_display(pygame: object) -> None:
    """Refuse to open a window that nobody could see (SDL would fall back to offscreen)."""
    from cellsim.errors import CellsimError

    hint = "run it in a desktop session, or record demonstrations with `cellsim demos`"
    reason = display_problem()
    if reason is None:
        try:
            pygame.display.init()
        except pygame.error as exc:
            reason = f"SDL cannot open a window ({exc})"
        else:
            driver = pygame.display.get_driver()
            if driver in HEADLESS_DRIVERS:
                reason = f"SDL found only its {driver} video driver"
    if reason is not None:
        raise CellsimError(f"no display: {reason}; {hint}")


def run(args: argparse.Namespace) -> int:
    """Open the window and record until the person quits."""
    from agents.teleop import TeleopApp, TeleopSession
    from cellsim.errors import CellsimError, require

    pygame = require("pygame", "play")
    if args.seed < 0:
        raise CellsimError(f"--seed {args.seed}: must be ≥ 0")
    if args.episodes is not None and args.episodes < 1:
        raise CellsimError(f"--episodes {args.episodes}: must be ≥ 1")
    if not args.rate > 0 or not args.scale > 0:
        raise CellsimError("--rate and --scale must be > 0")
    out = common.check_writable(args.out)
    _check_display(pygame)
    session = TeleopSession(
        out, seed=args.seed, env_kwargs=common.env_kwargs(args),
        repeat_hz=args.rate, max_episodes=args.episodes,
    )  # fmt: skip
    try:
        saved = TeleopApp(session, scale=args.scale).run()
    finally:
        session.close()
    n = session.recorder.n_episodes
    if saved is None:
        print("nothing recorded")
    else:
        print(f"wrote {saved}: {n} finished episodes ({session.message})")
    return 0
