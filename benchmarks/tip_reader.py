"""How well and how fast the tip is read from a frame by the injection pipette's shape.

:class:`agents.dqn.tip_reader.TipReader` reads the tip's distances to the field of view's edges
from an abstract frame. This places the tip at random within ``--within-um`` of an edge (on
scenes of the porcine preset's nominal cell, the rod clear of the cell and the holding
pipette), renders the frame as the env does, and reports quantiles of (read − true) distance for
every edge within that distance (and the worst): positive errors are what a field guard's
margin must absorb.
Tips within 2 µm of two edges (``corner``) are reported apart: little of the rod is in sight
there. The others (``side``) are also reported by edge. ``top_edge``: as many tips again,
within 3 µm of the top edge, anywhere right of the cell, where strokes along the top of the
cell run (the readings more than 0.6 µm too far, and how many of them are within 5 µm of the
right edge, where the rod is almost out of sight).

Speed: the reader's time per frame (searching each frame afresh, and following the tip along
its 1 µm moves), against the anchor of the same run, one ``step`` of the pixel env with random
actions (which renders one frame).

Run: ``.venv/bin/python benchmarks/tip_reader.py --tips 2000 --seed 1`` (BENCHMARKS.md,
"Pixel observations, the `fast` preset", "The tip reader on tips placed anywhere near the
edges"). Prints one JSON line.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import cellsim
from agents.dqn.tip_reader import TipReader
from cellsim.params import SimParams
from cellsim.render import FrameRenderer
from cellsim.task import FIELD_OF_VIEW_UM
from cellsim.world import World, WorldState

X0, Y0, X1, Y1 = FIELD_OF_VIEW_UM
EDGES = ("left", "right", "bottom", "top")


def near_edge_tip(rng: np.random.Generator, within_um: float) -> tuple[float, float]:
    """A tip within ``within_um`` of an edge, its rod clear of the cell and the holding pipette."""
    while True:
        side, dist = rng.integers(4), rng.uniform(0.0, within_um)
        if side == 0:
            tip = (X0 + dist, rng.choice([rng.uniform(52.0, Y1), rng.uniform(Y0, -72.0)]))
        elif side == 1:
            tip = (X1 - dist, rng.uniform(Y0, Y1))
        elif side == 2:
            tip = (rng.uniform(80.0, X1), Y0 + dist)
        else:
            tip = (rng.uniform(X0, X1), Y1 - dist)
        if tip[1] >= 75.0 or tip[1] + 20.0 <= -75.0 or tip[0] > 80.0:
            return float(tip[0]), float(tip[1])


def quantiles(values: list[float]) -> dict[str, float | int | None]:
    """Count, 1st, 50th and 99th percentile, minimum and maximum (None when empty)."""
    if not values:
        return {"n": 0}
    v = np.asarray(values)
    q = np.quantile(v, [0.01, 0.5, 0.99])
    return {
        "n": len(v),
        "min": round(float(v.min()), 3),
        "p01": round(float(q[0]), 3),
        "p50": round(float(q[1]), 3),
        "p99": round(float(q[2]), 3),
        "max": round(float(v.max()), 3),
    }


def placed_tips(args: argparse.Namespace, rng: np.random.Generator) -> dict:
    """Tips placed near the edges: errors by kind and by edge, unread frames, the worst."""
    renderer, params = FrameRenderer(), SimParams()
    errors: dict[str, list[float]] = {"side": [], "corner": []}
    by_edge: dict[str, list[float]] = {e: [] for e in EDGES}  # the side tips, by edge
    unread = 0
    frames = []
    worst = {"error_um": -np.inf}
    for _ in range(args.tips):
        tip = near_edge_tip(rng, args.within_um)
        frame = renderer.abstract_frame(World.from_state(WorldState(params, tip, 0.3, 1.0, 0)))
        frames.append(frame)
        reading = TipReader().read(frame)  # a fresh reader: every frame searched
        true = (tip[0] - X0, X1 - tip[0], tip[1] - Y0, Y1 - tip[1])
        if reading is None:
            unread += 1
            continue
        kind = "corner" if sorted(true)[1] < 2.0 else "side"
        for edge, (read, t) in enumerate(zip(reading.distances_um, true, strict=True)):
            if t < args.within_um:
                errors[kind].append(read - t)
                if kind == "side":
                    by_edge[EDGES[edge]].append(read - t)
                if read - t > worst["error_um"]:
                    worst = {"error_um": round(read - t, 3), "edge": EDGES[edge],
                             "tip_um": [round(v, 2) for v in tip],
                             "true_um": [round(v, 2) for v in true]}  # fmt: skip
    return {"errors": errors, "by_edge": by_edge, "unread": unread, "frames": frames,
            "worst": worst}  # fmt: skip


def top_edge(args: argparse.Namespace, rng: np.random.Generator) -> dict:
    """The top edge, where strokes along the top of the cell run.

    Tips within 3 µm of it, x anywhere right of the cell (the corners near the right edge
    included).
    """
    renderer, params = FrameRenderer(), SimParams()
    top: list[tuple[float, float]] = []  # (tip x, read − true distance to the top edge)
    top_worst: dict = {"error_um": -np.inf}
    for _ in range(args.tips):
        tip = (float(rng.uniform(80.0, X1 - 0.05)), float(Y1 - rng.uniform(0.01, 3.0)))
        frame = renderer.abstract_frame(World.from_state(WorldState(params, tip, 0.3, 1.0, 0)))
        reading = TipReader().read(frame)
        if reading is None:
            continue
        error = float(reading.distances_um[3] - (Y1 - tip[1]))
        top.append((tip[0], error))
        if error > top_worst["error_um"]:
            top_worst = {"error_um": round(error, 3), "tip_um": [round(v, 2) for v in tip]}
    over = [x for x, e in top if e > 0.6]
    return {
        "error_um": quantiles([e for _, e in top]),
        "over_0.6um": len(over),
        "over_0.6um_within_5um_of_right": sum(x > X1 - 5.0 for x in over),
        "worst": top_worst,
    }


def timings(args: argparse.Namespace, frames: list) -> dict:
    """Searching every frame afresh, and following one tip along an episode's moves."""
    n_time = min(len(frames), 300)
    t0 = time.perf_counter()
    for frame in frames[:n_time]:
        TipReader().read(frame)
    search_ms = (time.perf_counter() - t0) / n_time * 1e3
    env = cellsim.make_env(obs_mode="pixels", stack=1)
    env.reset(seed=args.seed)
    world, reader = env.unwrapped.world, TipReader()
    followed = []  # the tip walked up to the top edge and along it, one frame per move
    while world.tip_um[1] < Y1 - 3.0:
        followed.append(env.step(1)[0])
    for _ in range(60):
        followed.append(env.step(3)[0])
    t0 = time.perf_counter()
    for frame in followed:
        reader.read(frame)
    follow_ms = (time.perf_counter() - t0) / len(followed) * 1e3
    env.reset(seed=args.seed)
    actions = np.random.default_rng(0).integers(5, size=500)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    step_ms = (time.perf_counter() - t0) / len(actions) * 1e3
    return {
        "anchor_env_step_ms": round(step_ms, 3),
        "search_ms": round(search_ms, 3),
        "search_per_env_step": round(search_ms / step_ms, 2),
        "follow_ms": round(follow_ms, 3),
        "follow_per_env_step": round(follow_ms / step_ms, 2),
        "followed_frames": len(followed),
        "followed_searches": reader.searches,
    }


def main(argv: list[str] | None = None) -> int:
    """Read placed tips and time the reader; print one JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tips", type=int, default=2000, help="tips placed near the edges")
    ap.add_argument("--within-um", type=float, default=6.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    placed = placed_tips(args, rng)
    top = top_edge(args, rng)
    report = {
        "tips": args.tips,
        "within_um": args.within_um,
        "seed": args.seed,
        "unread": placed["unread"],
        "error_um": {k: quantiles(v) for k, v in placed["errors"].items()},
        "side_error_um_by_edge": {k: quantiles(v) for k, v in placed["by_edge"].items()},
        "worst": placed["worst"],
        "top_edge": top,
        **timings(args, placed["frames"]),
    }
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
