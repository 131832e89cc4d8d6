"""Physics sandbox (a): the indentation needed to rotate the cell, all around it.

Prints, for contact normals every 10° around the cell, the indentation at which the injection
pipette's force F_I (Eq. 1-2) reaches the minimum rotation force F_I.min (Eq. 3) — the inverse of
Eq. 1-3, :meth:`cellsim.world.World.threshold_depth_um`. Then it checks one angle in the pymunk
world itself: the pipette's flat edge is lowered onto twelve o'clock 1 µm at a time and, after
each step, a copy of the world tries a 1 µm slide; the first depth at which the slide turns the
cell is printed next to the prediction.

Run::

    python examples/sandbox_poke_map.py                  # table
    python examples/sandbox_poke_map.py --plot map.png   # and a polar plot (needs matplotlib)

The lock zone around three o'clock shows as ``inf``: there no indentation can rotate the cell.
"""

from __future__ import annotations

import argparse
import math

from cellsim.params import SimParams
from cellsim.world import World


def threshold_table(params: SimParams, step_deg: float = 10.0) -> list[tuple[float, float]]:
    """Threshold indentation [µm] per contact normal angle [deg], from Eq. 1-3."""
    world = World(params, 0.0, (150.0, 0.0))
    rows = []
    angle = -180.0 + step_deg
    while angle <= 180.0 + 1e-9:
        rows.append((angle, world.threshold_depth_um(math.radians(angle))))
        angle += step_deg
    return rows


def measured_onset_from_top(params: SimParams, x_um: float = -10.0) -> float:
    """Indentation at which sliding right starts to turn the cell, measured in the world [µm].

    The pipette's flat bottom edge is lowered onto the top of the cell 1 µm at a time; after each
    step a probe copy of the world slides 1 µm to the right, and the first depth at which that
    slide turns the cell is returned.
    """
    b = params.cell.semi_minor_um
    world = World(params, math.radians(45.0), (x_um, b + 5.0))
    for _ in range(60):
        r = world.move(0.0, -1.0)
        probe = world.copy()
        if probe.move(1.0, 0.0).rotation_rad != 0.0:
            return r.indentation_um
    return math.inf


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--step-deg", type=float, default=10.0, help="angle step [deg]")
    parser.add_argument("--plot", metavar="PNG", help="also save a polar plot (matplotlib)")
    args = parser.parse_args()

    params = SimParams()
    rows = threshold_table(params, args.step_deg)
    print("contact angle α [deg]   threshold indentation [µm]")
    for angle, depth in rows:
        bar = "" if math.isinf(depth) else "#" * min(60, round(depth * 4))
        print(f"{angle:8.1f}              {depth:8.2f}  {bar}")
    onset = measured_onset_from_top(params)
    print(
        f"\nmeasured in the pymunk world at twelve o'clock: rotation starts at "
        f"{onset:.2f} µm indentation (Eq. 1-3 at α = 90°: "
        f"{World(params, 0.0, (150.0, 0.0)).threshold_depth_um(math.pi / 2):.2f} µm;"
        " 1 µm steps)"
    )
    if args.plot:
        from cellsim.errors import require

        plt = require("matplotlib.pyplot", "plot")
        finite = [(math.radians(a), d) for a, d in rows if math.isfinite(d)]
        fig = plt.figure(figsize=(5, 5))
        ax = fig.add_subplot(projection="polar")
        ax.plot([a for a, _ in finite], [d for _, d in finite], "o-")
        ax.set_title("indentation to rotate [µm] vs contact angle\n(gap: lock zone at 3 o'clock)")
        fig.savefig(args.plot, dpi=120, bbox_inches="tight")
        print(f"plot written to {args.plot}")


if __name__ == "__main__":
    main()
