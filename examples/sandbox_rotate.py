"""Physics sandbox (b): approach, poke and rotate the polar body from 12 to 3 o'clock.

A scripted operator drives the injection pipette in the pymunk world with the env's 1 µm moves:
it lifts above the cell, moves over the top, lowers the pipette's flat edge onto the cell until
the indentation passes the rotation threshold of Eq. 1-3 (plus a margin), then slides right so
that the cell turns clockwise (Eq. 4); when the stroke runs out it lifts, moves back and pokes
again. Every step prints the force F_I, the minimum rotation force F_I.min, the indentation and
the polar body's angle.

Run::

    python examples/sandbox_rotate.py [--margin-um 1.0] [--quiet]
"""

from __future__ import annotations

import argparse
import math

from cellsim.params import SimParams
from cellsim.world import World

TARGET_DEG = 0.0
TOLERANCE_DEG = 5.0


class ScriptedOperator:
    """A minimal stroke-by-stroke operator for clockwise rotation from the top of the cell."""

    def __init__(self, world: World, margin_um: float) -> None:
        self.world = world
        b = world.params.cell.semi_minor_um
        depth = world.threshold_depth_um(math.pi / 2) + margin_um
        self.poke_y = b - math.ceil(depth)  # tip height while rotating (whole µm steps)
        self.lift_y = b + 4.0
        self.stroke_start_x = -40.0
        self.stroke_end_x = 0.0
        self.phase = "approach"

    def next_move(self) -> tuple[float, float]:
        """Return the next (dx, dy) in µm, one axis at a time, 1 µm at most."""
        x, y = self.world.tip_um
        if self.phase == "approach":  # up, then left above the cell, clear of the holding pipette
            if y < self.lift_y:
                return (0.0, 1.0)
            if x > self.stroke_start_x:
                return (-1.0, 0.0)
            self.phase = "poke"
        if self.phase == "poke":
            if y > self.poke_y:
                return (0.0, -1.0)
            self.phase = "slide"
        if self.phase == "slide":
            if x < self.stroke_end_x:
                return (1.0, 0.0)
            self.phase = "approach"  # lift and go back for another stroke
            return (0.0, 1.0)
        raise AssertionError(self.phase)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--margin-um", type=float, default=1.0, help="indentation past threshold")
    parser.add_argument("--quiet", action="store_true", help="print only the summary")
    args = parser.parse_args()

    params = SimParams()
    world = World(params, polar_angle_rad=math.radians(90.0), tip_um=(150.0, 30.0))
    operator = ScriptedOperator(world, args.margin_um)
    print(
        f"cell a = {params.cell.semi_major_um:.2f} µm, b = {params.cell.semi_minor_um:.2f} µm; "
        f"threshold at 12 o'clock {world.threshold_depth_um(math.pi / 2):.2f} µm"
    )
    if not args.quiet:
        print(" step   tip x,y [µm]     d [µm]   F_I [nN]  F_I.min [nN]  turned [deg]  polar [deg]")
    total_force_n = total_depth_um = 0.0
    for step in range(1, 2001):
        r = world.move(*operator.next_move())
        total_force_n += r.force_n
        total_depth_um += r.indentation_um
        polar_deg = math.degrees(r.polar_angle_rad)
        if not args.quiet:
            f_min = "inf" if math.isinf(r.min_force_n) else f"{r.min_force_n * 1e9:8.1f}"
            print(
                f"{step:5d}  ({r.tip_um[0]:6.1f},{r.tip_um[1]:6.1f})  {r.indentation_um:6.2f}"
                f"  {r.force_n * 1e9:8.1f}  {f_min:>12}  {math.degrees(r.rotation_rad):11.3f}"
                f"  {polar_deg:10.2f}"
            )
        if abs(polar_deg - TARGET_DEG) <= TOLERANCE_DEG:
            print(
                f"success after {step} steps: polar body at {polar_deg:.2f}°; total force "
                f"{total_force_n * 1e6:.3f} µN, total indentation {total_depth_um:.1f} µm"
            )
            return
    raise SystemExit("did not reach three o'clock within 2000 steps")


if __name__ == "__main__":
    main()
