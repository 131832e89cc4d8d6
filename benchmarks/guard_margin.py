"""How well a pixel agent sees the field of view's edges: the margin its field guard needs.

The ``observed`` field-of-view guard (``cellsim evaluate --field-guard observed``) masks the moves
that would bring the tip within ``guard_margin_um`` of an edge by the agent's own reading of
where the tip is. A move leaves the field only where that reading puts the tip farther from the
edge than it is by more than the margin. This plays a ``--obs pixels`` checkpoint (the network
alone, unless ``--guard`` is given) on the scenes of ``cellsim evaluate --seed S`` and, at every
step, compares with the truth four readings of the tip's distance to its nearest edge:

* ``tip``: from the estimated tip position ``tip_x``, ``tip_y``;
* ``edge_margin``: the estimator's own ``edge_margin`` field (capped at 50 µm);
* ``estimates``: the guard on the estimates that the frame's reading replaced
  (docs/experiments.md, "The observed guard on the estimator's readings";
  :func:`agents.dqn.checkpoint.observed_edge_distances_um`: ``edge_margin`` for every edge the
  position puts near the nearest);
* ``frame``: the tip read from the newest frame by the pipette's shape
  (:class:`agents.dqn.tip_reader.TipReader`), what the guard uses now (``estimates`` where the
  frame cannot be read).

For each it reports quantiles of (read − true) distance [µm] over the steps whose true tip is
within 10 µm of an edge (``near_edge``, where the guard acts) and within 40 µm; a positive value
is an error the margin has to absorb. ``abs_err_um`` is the position's error (Euclidean);
``success`` and ``out_of_sight`` count how the episodes ended.

Run: ``.venv/bin/python benchmarks/guard_margin.py PIXEL_RUN/best.pt --episodes 300 --seed 1``
(BENCHMARKS.md, "Pixel observations, the `fast` preset", "How far the guard can trust the
frame"). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from agents.dqn.checkpoint import (
    edge_distances_um,
    load_policy,
    observed_edge_distances_um,
    observed_tip_um,
)
from agents.dqn.tip_reader import TipReader
from agents.evaluate import episode_seeds, make_policy_env, policy_rng
from cellsim.env import STATE_FIELDS

NEAR_EDGE_UM = 10.0
"""Steps whose true tip is closer than this to an edge are reported as ``near_edge`` [µm]."""

WITHIN_UM = 40.0
"""And closer than this as ``within_40um`` [µm] (``edge_margin`` is capped at 50 µm)."""

_EDGE = [f[0] for f in STATE_FIELDS].index("edge_margin")


def quantiles(values: list[float]) -> dict[str, float | int | None]:
    """Count, median, 90th and 99th percentile and maximum of ``values`` (None when empty)."""
    if not values:
        return {"n": 0, "p50": None, "p90": None, "p99": None, "max": None}
    v = np.asarray(values)
    q = np.quantile(v, [0.5, 0.9, 0.99])
    return {
        "n": len(v),
        "p50": round(float(q[0]), 3),
        "p90": round(float(q[1]), 3),
        "p99": round(float(q[2]), 3),
        "max": round(float(v.max()), 3),
    }


def main(argv: list[str] | None = None) -> int:
    """Play the checkpoint and print the readings' errors as one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="a --obs pixels checkpoint with a state estimator (best.pt)")
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1, help="the scenes of cellsim evaluate --seed")
    ap.add_argument("--guard", choices=("off", "env", "observed"), default="off")
    ap.add_argument("--margin-um", type=float, default=None, help="the guard's margin [µm]")
    args = ap.parse_args(argv)

    policy = load_policy(args.policy, field_guard=args.guard, guard_margin_um=args.margin_um)
    env = make_policy_env(policy)
    readings = ("tip", "edge_margin", "estimates", "frame")
    reader = TipReader()
    over: dict[str, dict[str, list[float]]] = {
        r: {"near_edge": [], "within_40um": []} for r in readings
    }
    abs_err: dict[str, list[float]] = {"near_edge": [], "within_40um": []}
    out_of_sight = successes = 0
    for seed in episode_seeds(args.seed, args.episodes):
        obs, _ = env.reset(seed=seed)
        policy.reset(policy_rng(seed))
        while True:
            x, y = env.unwrapped.world.tip_um
            action = policy.act(obs, env.unwrapped)
            true = edge_distances_um((x, y))
            k = int(np.argmin(true))  # the nearest edge
            if true[k] < WITHIN_UM:
                seen = policy.last_input
                ex, ey = observed_tip_um(seen)
                from_frame = reader.read(obs)
                estimates = observed_edge_distances_um(seen)
                read = {
                    "tip": min(edge_distances_um((ex, ey))),
                    "edge_margin": float(np.asarray(seen)[-1][_EDGE]) * 10.0,
                    "estimates": estimates[k],
                    "frame": (estimates if from_frame is None else from_frame.distances_um)[k],
                }
                keys = ("near_edge", "within_40um") if true[k] < NEAR_EDGE_UM else ("within_40um",)
                for key in keys:
                    for r in readings:
                        over[r][key].append(read[r] - true[k])
                    abs_err[key].append(float(np.hypot(ex - x, ey - y)))
            obs, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                out_of_sight += bool(info["out_of_sight"])
                successes += bool(info["is_success"])
                break
    report = {
        "policy": args.policy,
        "seed": args.seed,
        "guard": policy.field_guard,
        "margin_um": policy.guard_margin_um,
        "episodes": args.episodes,
        "success": successes,
        "out_of_sight": out_of_sight,
        "over_um": {r: {k: quantiles(v) for k, v in over[r].items()} for r in readings},
        "abs_err_um": {k: quantiles(v) for k, v in abs_err.items()},
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
