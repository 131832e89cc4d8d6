"""Cost of one ``World.move`` (median µs), against a bare pymunk step of the same space.

Run::

    python benchmarks/world_move.py [--moves 20000]

Prints a markdown table: the median over batches of 1000 moves, with the pipette out of contact
and indenting the cell (the contact callback, Eq. 1-4, runs), and, as the anchor, pymunk's own
contact computation for the same pair of shapes (``Shape.shapes_collide``). The ratio is the
number that stays comparable on a noisy machine.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from cellsim.params import SimParams
from cellsim.world import World


def batches(fn, n_moves: int, batch: int = 1000) -> float:
    times = []
    for _ in range(max(1, n_moves // batch)):
        t = time.perf_counter()
        for i in range(batch):
            fn(i)
        times.append((time.perf_counter() - t) / batch * 1e6)
    return statistics.median(times)


def _indenting(p: SimParams, b: float) -> World:
    """A world whose pipette indents the cell 6 µm from above (a world cannot start inside)."""
    world = World(p, 1.0, (-5.0, b + 1.0))
    for _ in range(7):
        world.move(0.0, -1.0)
    return world


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--moves", type=int, default=20000)
    args = parser.parse_args()
    p = SimParams()
    b = p.cell.semi_minor_um
    slide = ((1.0, 0.0), (-1.0, 0.0))

    free = World(p, 1.0, (150.0, 0.0))
    free_us = batches(lambda i: free.move(*slide[i % 2]), args.moves)
    touching = _indenting(p, b)
    contact_us = batches(lambda i: touching.move(*slide[i % 2]), args.moves)
    # Anchor: pymunk's own contact geometry for the same pair of shapes, no Python physics.
    anchor = _indenting(p, b)
    pip, cell = anchor._pipette_shape, anchor._cell_shape
    bare_us = batches(lambda i: pip.shapes_collide(cell), args.moves)

    print("| case | median µs per call | × anchor |")
    print("|---|---:|---:|")
    print(f"| pymunk `shapes_collide`, same contact (anchor) | {bare_us:.1f} | 1.0 |")
    print(f"| `World.move`, no contact | {free_us:.1f} | {free_us / bare_us:.1f} |")
    print(f"| `World.move`, indenting (Eq. 1-4) | {contact_us:.1f} | {contact_us / bare_us:.1f} |")
    assert math.isfinite(contact_us)


if __name__ == "__main__":
    main()
