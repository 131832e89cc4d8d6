"""What a parameter sweep varies: ``--param`` axes, sampling, and the validated list of cells.

A sweep varies some fields of the parameter dataclasses (:func:`cellsim.params.field_names`) and
leaves the others at a preset's values. Each ``--param`` is one axis:

* ``NAME=LO:HI:N`` -- ``N`` evenly spaced values from ``LO`` to ``HI`` (both included);
* ``NAME=LO:HI`` -- the interval only, for ``--sample random`` and ``--sample lhs``;
* ``NAME=v1,v2,...`` -- an explicit list of values (one value pins the field).

The axes combine into *cells*, one parameter set each:

* ``grid`` -- every combination of the axes' values (the full factorial design);
* ``random`` -- ``n`` points, each field drawn uniformly in its interval (or from its list);
* ``lhs`` -- ``n`` points of a Latin hypercube: each axis cut into ``n`` equal strata, every
  stratum used exactly once per axis, a uniform draw inside each stratum.

Random and LHS designs draw from one ``numpy.random.Generator`` seeded with the sweep's seed, so
the same command gives the same cells. Every cell is validated against the physics (the parameter
dataclasses' ranges, the cross-field rules such as polar body smaller than the cell) *before*
anything runs, and a cell's episode seed is derived from the sweep seed and the cell's index
(:func:`cell_seed`), so a cell gives the same numbers on any backend and any number of workers.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cellsim.errors import CellsimError
from cellsim.params import ParamRanges, SimParams, field_names

__all__ = [
    "SAMPLERS",
    "Axis",
    "Cell",
    "build_cells",
    "cell_params",
    "cell_ranges",
    "cell_seed",
    "parse_param",
    "parse_params",
]

SAMPLERS: tuple[str, ...] = ("grid", "random", "lhs")
"""Names of the sampling designs."""

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


@dataclass(frozen=True)
class Axis:
    """One swept parameter field.

    Attributes
    ----------
    name : str
        Flat field name, e.g. ``"youngs_modulus_pa"`` (units as in the name).
    low, high : float
        Interval of a range axis; for a list axis, the smallest and largest value.
    count : int or None
        Number of grid values of a range axis (``LO:HI:N``); ``None`` for ``LO:HI`` or a list.
    values : tuple of float or None
        The explicit values of a list axis (``v1,v2,...``); ``None`` for a range axis.
    """

    name: str
    low: float
    high: float
    count: int | None = None
    values: tuple[float, ...] | None = None

    @property
    def is_list(self) -> bool:
        """Whether the axis is an explicit list of values."""
        return self.values is not None

    def grid_values(self) -> tuple[float, ...]:
        """The axis' values in a grid design.

        Raises
        ------
        CellsimError
            For a ``LO:HI`` range without a count.
        """
        if self.values is not None:
            return self.values
        if self.count is None:
            raise CellsimError(
                f"--param {self.name}={self.low:g}:{self.high:g} needs a count for --sample grid"
                f" ({self.name}=LO:HI:N), or use --sample random|lhs"
            )
        return tuple(float(v) for v in np.linspace(self.low, self.high, self.count))

    def spec(self) -> str:
        """The axis written back in ``--param`` syntax."""
        if self.values is not None:
            return f"{self.name}={','.join(f'{v:g}' for v in self.values)}"
        tail = "" if self.count is None else f":{self.count}"
        return f"{self.name}={self.low:g}:{self.high:g}{tail}"


@dataclass(frozen=True)
class Cell:
    """One point of a sweep.

    Attributes
    ----------
    index : int
        Position in the design (0-based); the key under which its rows are stored.
    values : dict of str to float
        The swept fields' values, in the axes' order.
    seed : int
        The cell's seed, derived from the sweep seed and ``index`` (:func:`cell_seed`).
    """

    index: int
    values: Mapping[str, float]
    seed: int


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise CellsimError(f"{what}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise CellsimError(f"{what}: {text.strip()!r} is not a finite number")
    return value


def parse_param(text: str, base: SimParams | None = None) -> Axis:
    """Parse one ``--param`` argument and check its values against the physics.

    Parameters
    ----------
    text : str
        ``NAME=LO:HI:N``, ``NAME=LO:HI`` or ``NAME=v1,v2,...``.
    base : SimParams, optional
        Parameters the values are validated against (a preset's); default :class:`SimParams`.

    Returns
    -------
    Axis

    Raises
    ------
    CellsimError
        On bad syntax or an unknown name (the message lists the valid names).
    ValueError
        On a value outside the field's physical range (the message names field, value, range).

    Examples
    --------
    >>> parse_param("youngs_modulus_pa=8000:12000:5").grid_values()
    (8000.0, 9000.0, 10000.0, 11000.0, 12000.0)
    >>> parse_param("mu_holding=0.04,0.065").values
    (0.04, 0.065)
    """
    base = base if base is not None else SimParams()
    what = f"--param {text}"
    name, sep, rhs = text.partition("=")
    name = name.strip()
    if not sep or not name or not rhs.strip():
        raise CellsimError(f"{what}: expected NAME=LO:HI:N or NAME=v1,v2,...")
    if not _NAME_RE.match(name) or name not in field_names():
        raise CellsimError(
            f"{what}: unknown parameter {name!r}; valid names: {', '.join(field_names())}"
        )
    if ":" in rhs and "," in rhs:
        raise CellsimError(f"{what}: use either LO:HI:N or v1,v2,..., not both")
    if ":" in rhs:
        parts = rhs.split(":")
        if len(parts) not in (2, 3):
            raise CellsimError(f"{what}: expected LO:HI:N (or LO:HI for random/lhs)")
        low = _number(parts[0], what)
        high = _number(parts[1], what)
        if not low < high:
            raise CellsimError(f"{what}: LO = {low:g} must be below HI = {high:g}")
        count = None
        if len(parts) == 3:
            try:
                count = int(parts[2])
            except ValueError:
                raise CellsimError(
                    f"{what}: N = {parts[2].strip()!r} must be a whole number ≥ 2"
                ) from None
            if count < 2:
                raise CellsimError(
                    f"{what}: N = {count} must be ≥ 2 (pin a single value with {name}=v)"
                )
        axis = Axis(name=name, low=low, high=high, count=count)
        checks: Sequence[float] = (low, high)
    else:
        values = tuple(_number(v, what) for v in rhs.split(","))
        if len(set(values)) != len(values):
            raise CellsimError(f"{what}: a value is repeated")
        axis = Axis(name=name, low=min(values), high=max(values), values=values)
        checks = values
    for value in checks:
        try:
            base.replace(**{name: value})
        except ValueError as exc:
            raise ValueError(f"{what}: {exc}") from None
    return axis


def parse_params(texts: Sequence[str], base: SimParams | None = None) -> list[Axis]:
    """Parse every ``--param`` argument; a field may be swept only once.

    Parameters
    ----------
    texts : sequence of str
        The ``--param`` arguments, in order (the order of the table's columns).
    base : SimParams, optional
        Parameters the values are validated against.

    Returns
    -------
    list of Axis

    Raises
    ------
    CellsimError
        When no axis is given, on bad syntax or a repeated name.
    ValueError
        On a value outside physics.
    """
    if not texts:
        raise CellsimError("give at least one --param NAME=LO:HI:N (or NAME=v1,v2,...)")
    axes = [parse_param(t, base) for t in texts]
    names = [a.name for a in axes]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise CellsimError(f"--param {', '.join(repeated)} is given more than once")
    return axes


def cell_seed(seed: int, index: int) -> int:
    """Seed of one cell, derived from the sweep seed and the cell's index.

    ``SeedSequence([seed, index])`` so that cells are independent streams and a cell's seed does
    not depend on which other cells exist, which backend runs it or in what order.

    Parameters
    ----------
    seed : int
        The sweep's ``--seed`` (≥ 0).
    index : int
        The cell's index.

    Returns
    -------
    int
        A seed in [0, 2**31) (small enough for every consumer).
    """
    state = np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)
    return int(state[0] >> np.uint32(1))


def _random_points(axes: Sequence[Axis], n: int, rng: np.random.Generator) -> list[list[float]]:
    points = []
    for _ in range(n):
        row = []
        for axis in axes:  # one draw per axis per point, in axis order
            if axis.values is not None:
                row.append(axis.values[int(rng.integers(len(axis.values)))])
            else:
                row.append(float(rng.uniform(axis.low, axis.high)))
        points.append(row)
    return points


def _lhs_points(axes: Sequence[Axis], n: int, rng: np.random.Generator) -> list[list[float]]:
    columns = []
    for axis in axes:
        strata = rng.permutation(n)
        u = (strata + rng.uniform(size=n)) / n  # one point in each of the n strata of [0, 1)
        if axis.values is not None:
            # Each list value gets an equal share of the strata.
            idx = np.minimum((u * len(axis.values)).astype(np.int64), len(axis.values) - 1)
            columns.append([axis.values[i] for i in idx])
        else:
            columns.append([float(axis.low + (axis.high - axis.low) * x) for x in u])
    return [list(row) for row in zip(*columns, strict=True)]


def build_cells(
    axes: Sequence[Axis], sample: str = "grid", n: int | None = None, seed: int = 0
) -> list[Cell]:
    """Combine the axes into the sweep's cells.

    Parameters
    ----------
    axes : sequence of Axis
        The swept fields (from :func:`parse_params`).
    sample : {"grid", "random", "lhs"}, default "grid"
        The design (see the module docstring).
    n : int, optional
        Number of points of a random or LHS design; must not be given for a grid.
    seed : int, default 0
        Sweep seed: seeds the one generator of the random/LHS designs and every cell's seed.

    Returns
    -------
    list of Cell
        In design order; a grid varies the last axis fastest.

    Raises
    ------
    CellsimError
        On an unknown design, a missing or superfluous ``n``, a negative seed, or a range axis
        without a count in a grid.
    """
    if sample not in SAMPLERS:
        raise CellsimError(f"--sample {sample!r}: choose one of {', '.join(SAMPLERS)}")
    if int(seed) < 0:
        raise CellsimError(f"--seed {seed}: must be ≥ 0")
    if sample == "grid":
        if n is not None:
            raise CellsimError(
                "--n is for --sample random|lhs; a grid has one cell per combination"
            )
        points = [list(p) for p in itertools.product(*(a.grid_values() for a in axes))]
    else:
        if n is None or n < 1:
            raise CellsimError(f"--sample {sample} needs --n M ≥ 1 (the number of cells)")
        rng = np.random.default_rng(int(seed))
        points = (_random_points if sample == "random" else _lhs_points)(axes, n, rng)
    names = [a.name for a in axes]
    return [
        Cell(index=i, values=dict(zip(names, p, strict=True)), seed=cell_seed(seed, i))
        for i, p in enumerate(points)
    ]


def cell_params(cell: Cell, base: SimParams) -> SimParams:
    """Base parameters with the cell's swept values set (validated).

    Raises
    ------
    ValueError
        If the combination is not physical (naming the cell and its values).
    """
    try:
        return base.replace(**cell.values)
    except ValueError as exc:
        raise ValueError(f"cell {_describe(cell)}: {exc}") from None


def cell_ranges(cell: Cell, base_ranges: ParamRanges, base: SimParams) -> ParamRanges:
    """Randomisation ranges of one cell: the swept fields pinned, the others as in the preset.

    The swept fields get the interval ``(v, v)`` and the base parameters carry their values, so
    an env built with these ranges draws every episode at the cell's values while the other
    fields stay domain-randomised as the policy saw them in training.

    Parameters
    ----------
    cell : Cell
        The cell.
    base_ranges : ParamRanges
        The preset's ranges.
    base : SimParams
        The preset's nominal parameters.

    Returns
    -------
    ParamRanges

    Raises
    ------
    ValueError
        If the cell's values clash with another field's range (e.g. a cell smaller than the
        largest polar body of the preset's range).
    """
    params = cell_params(cell, base)
    ranges = dict(base_ranges.ranges)
    ranges.update({k: (v, v) for k, v in cell.values.items()})
    try:
        return ParamRanges(ranges=ranges, base=params)
    except ValueError as exc:
        raise ValueError(f"cell {_describe(cell)}: {exc}") from None


def _describe(cell: Cell) -> str:
    return f"{cell.index} (" + ", ".join(f"{k}={v:g}" for k, v in cell.values.items()) + ")"
