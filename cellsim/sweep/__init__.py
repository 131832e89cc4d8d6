"""Parameter sweeps: how a policy, or the mechanics alone, fare across cell species and set-ups.

The paper notes that the simulator "can be customized to investigate cell rotation in different
cell species or under diverse experimental conditions" by changing the mechanical parameters. A
sweep does that systematically: it varies some parameter fields over a grid, a random or a
Latin-hypercube design (:mod:`cellsim.sweep.spec`), computes for every cell either a policy's
``cellsim evaluate`` metrics or the physics-only rotation threshold (:mod:`cellsim.sweep.cells`),
runs the cells on this machine or a Ray cluster (:mod:`cellsim.sweep.backends`) and writes one
resumable CSV/Parquet table (:mod:`cellsim.sweep.store`, :mod:`cellsim.sweep.runner`), which
:mod:`cellsim.sweep.plot` draws. ``cellsim sweep`` is the command line for all of it.
"""

from __future__ import annotations

from cellsim.sweep.backends import BACKENDS, LocalBackend, RayBackend, make_backend
from cellsim.sweep.cells import METRICS, SweepTask, columns, parse_angles, run_cell
from cellsim.sweep.runner import SweepResult, run_sweep, summary_table
from cellsim.sweep.spec import SAMPLERS, Axis, Cell, build_cells, cell_seed, parse_params
from cellsim.sweep.store import SweepStore, read_table

__all__ = [
    "BACKENDS",
    "METRICS",
    "SAMPLERS",
    "Axis",
    "Cell",
    "LocalBackend",
    "RayBackend",
    "SweepResult",
    "SweepStore",
    "SweepTask",
    "build_cells",
    "cell_seed",
    "columns",
    "make_backend",
    "parse_angles",
    "parse_params",
    "read_table",
    "run_cell",
    "run_sweep",
    "summary_table",
]
