"""``cellsim record``: run one episode and save the colour view as a GIF or MP4."""

from __future__ import annotations

import argparse

from cellsim.commands import _policy_args as common

DESCRIPTION = """\
Run one CellRotation-v0 episode with a policy and save what a person would see (the colour view
with force, indentation and polar angle) as an animated GIF, or MP4 if imageio-ffmpeg is
installed. The last frame says the episode's outcome and return, and is held for a second.
Prints the outcome."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``record`` sub-command."""
    p = subparsers.add_parser(
        "record", help="save one episode as a GIF/MP4", description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--out", required=True, help="output file, .gif or .mp4")
    p.add_argument(
        "--policy", default="random", help=common.POLICY_HELP + " (default: random)"
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="episode seed, ≥ 0 (default: 0)")
    p.add_argument(
        "--fps", type=float, default=30.0, help="frames per second of the file (default: 30)"
    )
    p.add_argument("--every", type=int, default=1, help="keep every k-th step's frame (default: 1)")
    p.add_argument("--max-steps", type=int, default=500, help="episode step limit (default: 500)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Record the episode."""
    from pathlib import Path

    import numpy as np

    from cellsim.env import CellRotationEnv
    from cellsim.errors import CellsimError
    from cellsim.render import caption
    from cellsim.video import save_video

    out = Path(args.out)
    if out.suffix.lower() not in (".gif", ".mp4"):
        raise CellsimError(f"--out {str(out)!r}: expected a .gif or .mp4 file name")
    if args.every < 1 or args.fps <= 0 or args.max_steps < 1:
        raise CellsimError("--every and --max-steps must be ≥ 1 and --fps > 0")
    if args.seed < 0:
        raise CellsimError(f"--seed {args.seed}: must be ≥ 0")
    if args.policy == "random":
        policy = None
        obs_mode, stack = "state", 1
    else:
        from agents.policies import make_policy

        policy = make_policy(args.policy)
        obs_mode, stack = policy.obs_mode, policy.stack
    env = CellRotationEnv(
        obs_mode=obs_mode,
        render_mode="rgb_array",
        max_episode_steps=args.max_steps,
        **dict(getattr(policy, "env_options", {})),  # a DQN's stroke memory, say
    )
    wrapped = env
    if stack > 1:
        from gymnasium.wrappers import FrameStackObservation

        wrapped = FrameStackObservation(env, stack)
    rng = np.random.default_rng(args.seed)
    if policy is not None:
        policy.reset(rng)
    obs, info = wrapped.reset(seed=args.seed)
    frames = [env.render()]
    total, steps = 0.0, 0
    while True:
        action = int(rng.integers(5)) if policy is None else policy.act(obs, env)
        obs, reward, term, trunc, info = wrapped.step(action)
        total += reward
        steps += 1
        if steps % args.every == 0 or term or trunc:
            frames.append(env.render())
        if term or trunc:
            break
    outcome = (
        "success" if info["is_success"] else "out of sight" if info["out_of_sight"] else "timeout"
    )
    summary = f"{outcome} after {steps} steps, return {total:.2f}"
    last = caption(frames[-1], summary)
    frames[-1:] = [last] * max(1, round(args.fps))  # the outcome stays on screen for a second
    save_video(frames, out, fps=args.fps)
    print(f"{summary}; wrote {out}")
    return 0
