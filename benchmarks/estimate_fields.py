"""Which of the state estimator's readings cost a state-trained Q-network its successes.

A Q-network trained on the simulator's state vectors (``cellsim train --obs state``) is played on
the pixel env with a state vector that is the simulator's own except for some fields, which
come from a fitted :class:`agents.dqn.estimator.StateEstimator` reading the frames (the
estimator of a ``--obs pixels`` run's checkpoint). The stroke memory is kept from that mixed
vector by :class:`agents.dqn.estimator.StrokeTracker`, as the pixel agent keeps it, so an
error in "the last move turned the cell" spoils the memory as it would there. With no field
estimated this is the state agent itself; with all of them, the pixel agent's input.

Groups: ``none``, ``all``, ``tip``, ``polar``, ``ellipse`` (the axes and their direction),
``contact`` (indentation, contact flag, contact normal and "turned"), ``indentation``,
``in_contact``, ``normal``, ``edge`` (``edge_margin``), ``turned``. With
``--turn-threshold-deg`` > 0, "turned" is read from the moments instead of the classifier
(:meth:`agents.dqn.estimator.StateEstimator.turn_deg`, the ``turn_threshold_deg`` setting).

Run: ``.venv/bin/python benchmarks/estimate_fields.py STATE_RUN/best.pt PIXEL_RUN/model.pt
--episodes 100 --seed 1 --groups none,turned,all`` (the scenes of ``cellsim evaluate --seed 1``).
Prints one JSON line per group (BENCHMARKS.md, "Pixel observations, the `fast` preset", "Which
of the estimator's readings cost most"); where fields are estimated, ``turn_errors`` counts, over
the steps that pressed the cell, the moves each reading of "turned" got wrong: [pressed without
turning but read as a turn, turned but missed], for the classifier (P > 0.5) and the moments
(> 0.4°).
"""

from __future__ import annotations

import argparse
import json
from collections import deque

import numpy as np
import torch

import cellsim
from agents.dqn.checkpoint import DQNPolicy, load_checkpoint, load_policy
from agents.dqn.estimator import ESTIMATED_FIELDS, StateEstimator, StrokeTracker
from agents.evaluate import episode_seeds

GROUPS: dict[str, tuple[str, ...]] = {
    "none": (),
    "all": ESTIMATED_FIELDS,
    "tip": ("tip_x", "tip_y"),
    "polar": ("polar_cos", "polar_sin"),
    "ellipse": ("semi_major", "semi_minor", "axis_cos2", "axis_sin2"),
    "contact": ("indentation", "in_contact", "normal_cos", "normal_sin", "turned"),
    "indentation": ("indentation",),
    "in_contact": ("in_contact",),
    "normal": ("normal_cos", "normal_sin"),
    "edge": ("edge_margin",),
    "turned": ("turned",),
}


def play(
    policy: DQNPolicy,
    estimator: StateEstimator,
    fields: tuple[str, ...],
    seeds: list[int],
    turn_threshold_deg: float = 0.0,
) -> dict[str, float]:
    """Success, exits and steps of ``policy`` on ``seeds`` with ``fields`` read from the frames."""
    mask = np.array([f in fields for f in ESTIMATED_FIELDS])
    env = cellsim.make_env(stack=estimator.stack, obs_mode="pixels")
    stack = policy.stack
    success = out_of_sight = steps = 0
    # along the way, both readings of "turned" against the truth, on the steps in contact
    errors = {"turns": 0, "presses": 0, "classifier": [0, 0], "moments": [0, 0]}
    for seed in seeds:
        frames, _ = env.reset(seed=int(seed))
        tracker, vectors, turned, contact = StrokeTracker(), deque(maxlen=stack), 0.0, False
        while True:
            truth = np.append(env.unwrapped.state_vector(), turned)
            if mask.any():
                read = estimator.estimate(frames)  # the classifier's P(turned) last
                moments = estimator.moments(torch.from_numpy(frames[None]))
                degrees = float(estimator.turn_deg(moments)[0])
                readings = {"classifier": read[-1] > 0.5, "moments": degrees > 0.4}
                if turn_threshold_deg > 0:
                    read[-1] = float(degrees > turn_threshold_deg)
                truth = np.where(mask, read, truth)
                if contact:
                    errors["turns" if turned else "presses"] += 1
                    for name, said in readings.items():
                        if said != bool(turned):  # [false turns, missed turns]
                            errors[name][int(bool(turned))] += 1
            vector = tracker.update(truth)
            vectors.extend([vector] * (stack if not vectors else 1))
            action = int(np.argmax(policy.q_values(np.stack(vectors))))
            frames, _, terminated, truncated, info = env.step(action)
            contact = bool(info["in_contact"])
            turned = float(contact and info["rotated_deg"] != 0.0)
            steps += 1
            if terminated or truncated:
                success += bool(info["is_success"])
                out_of_sight += bool(info["out_of_sight"])
                break
    n = len(seeds)
    row = {"success": success / n, "out_of_sight": out_of_sight / n, "steps": steps / n}
    return {**row, "turn_errors": errors} if mask.any() else row


def main(argv: list[str] | None = None) -> None:
    """Command line: see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("state_policy", help="checkpoint of a --obs state run (its best.pt)")
    parser.add_argument("estimator", help="checkpoint of a --obs pixels run holding an estimator")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1, help="evaluation seed of the scenes")
    parser.add_argument("--groups", default=",".join(GROUPS), help="comma-separated groups")
    parser.add_argument("--turn-threshold-deg", type=float, default=0.0)
    args = parser.parse_args(argv)
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    unknown = [g for g in groups if g not in GROUPS]
    if unknown:
        parser.error(f"unknown group(s) {', '.join(unknown)}: expected {', '.join(GROUPS)}")
    torch.set_num_threads(1)
    policy = load_policy(args.state_policy, threads=1)
    if policy.obs_mode != "state" or policy.obs_shape is None or policy.obs_shape[-1] != 17:
        parser.error(f"{args.state_policy} is not a state policy with a stroke memory")
    ckpt = load_checkpoint(args.estimator)
    if "estimator" not in ckpt:
        parser.error(f"{args.estimator} holds no state estimator (train with --obs pixels)")
    estimator = StateEstimator(int(ckpt["env_spec"]["stack"]))
    estimator.load_state_dict(ckpt["estimator"])
    estimator.eval()
    seeds = episode_seeds(args.seed, args.episodes)
    for group in groups:
        row = play(policy, estimator, GROUPS[group], seeds, args.turn_threshold_deg)
        print(json.dumps({"group": group, "turn_threshold_deg": args.turn_threshold_deg, **row}))


if __name__ == "__main__":
    main()
