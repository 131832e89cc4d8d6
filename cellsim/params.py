"""Parameters of the cell-rotation simulator: cell, pipettes and contact mechanics.

All parameters are frozen dataclasses whose field names carry their unit. They are validated on
construction: a non-finite or out-of-physics value raises ``ValueError`` naming the field, the
value and the allowed range. Values follow the paper (Section II-B, mature porcine oocytes);
two parameters the paper does not give have documented defaults:

* ``holding_inner_radius_um`` = 12.5 µm, the holding pipette's lumen radius (F_H = π R² P_H);
* ``half_apex_deg`` = 30°, the injection pipette's half-apex angle λ in the Hertz model (Eq. 1).

With these the indentation that starts a rotation at the best contact angle is 3-6 µm over the
paper's ranges: a few 1 µm actions.

A :class:`ParamRanges` holds one ``(low, high)`` interval per field and draws a fresh
:class:`SimParams` from a ``numpy.random.Generator`` (domain randomisation). A species preset
(TOML, see ``cellsim/presets/porcine.toml``) gives both the nominal values and the ranges.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cellsim.errors import CellsimError

__all__ = [
    "CellParams",
    "ContactParams",
    "ParamRanges",
    "PipetteParams",
    "Preset",
    "SimParams",
    "field_names",
    "load_preset",
]


@dataclass(frozen=True)
class _Bound:
    """Allowed physical interval of one field; ``None`` is unbounded."""

    low: float | None
    high: float | None
    low_open: bool = True
    high_open: bool = False

    def contains(self, value: float) -> bool:
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (
            self.high is not None and (value > self.high or (self.high_open and value == self.high))
        )

    def describe(self) -> str:
        lo = "-inf" if self.low is None else f"{self.low:g}"
        hi = "inf" if self.high is None else f"{self.high:g}"
        return f"{'(' if self.low_open else '['}{lo}, {hi}{')' if self.high_open else ']'}"


def _meta(bound: _Bound, paper: str, doc: str) -> dict[str, Any]:
    return {"bound": bound, "paper": paper, "doc": doc}


_POSITIVE = _Bound(0.0, None, low_open=True, high_open=True)


def _validate(obj: Any) -> None:
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ValueError(f"{f.name}: expected a number, got {value!r}")
        value = float(value)
        object.__setattr__(obj, f.name, value)
        bound: _Bound = f.metadata["bound"]
        if not math.isfinite(value) or not bound.contains(value):
            raise ValueError(
                f"{f.name} = {value!r} is outside the allowed range {bound.describe()}"
                f" ({f.metadata['doc']})"
            )


@dataclass(frozen=True)
class CellParams:
    """Geometry and elasticity of the oocyte (zona pellucida ellipse and polar body).

    Attributes
    ----------
    cell_minor_axis_um : float
        Full length of the cell's short axis [µm] (paper: 120-130).
    ellipticity : float
        Major over minor axis length, ≥ 1 (paper: 1-1.05).
    polar_body_diameter_um : float
        Diameter of the polar body [µm] (paper: 15-20).
    youngs_modulus_pa : float
        Young's modulus E of the cell [Pa] (paper: 8000-12000).
    poisson_ratio : float
        Poisson's ratio ν, in (0, 0.5] (paper: 0.5, incompressible).
    """

    cell_minor_axis_um: float = field(
        default=125.0,
        metadata=_meta(_Bound(1.0, 10_000.0), "120-130", "full short-axis length in µm"),
    )
    ellipticity: float = field(
        default=1.025,
        metadata=_meta(_Bound(1.0, 2.0, low_open=False), "1-1.05", "major/minor axis ratio"),
    )
    polar_body_diameter_um: float = field(
        default=17.5, metadata=_meta(_POSITIVE, "15-20", "polar body diameter in µm")
    )
    youngs_modulus_pa: float = field(
        default=10_000.0, metadata=_meta(_POSITIVE, "8000-12000", "Young's modulus in Pa")
    )
    poisson_ratio: float = field(
        default=0.5, metadata=_meta(_Bound(0.0, 0.5), "0.5", "Poisson's ratio, in (0, 0.5]")
    )

    def __post_init__(self) -> None:
        _validate(self)
        if self.polar_body_diameter_um >= self.cell_minor_axis_um:
            raise ValueError(
                f"polar_body_diameter_um = {self.polar_body_diameter_um!r} must be smaller than"
                f" cell_minor_axis_um = {self.cell_minor_axis_um!r}"
            )

    @property
    def semi_major_um(self) -> float:
        """Semi-major axis a of the cell ellipse [µm]."""
        return 0.5 * self.cell_minor_axis_um * self.ellipticity

    @property
    def semi_minor_um(self) -> float:
        """Semi-minor axis b of the cell ellipse [µm]."""
        return 0.5 * self.cell_minor_axis_um

    @property
    def polar_body_radius_um(self) -> float:
        """Radius of the polar body [µm]."""
        return 0.5 * self.polar_body_diameter_um


@dataclass(frozen=True)
class PipetteParams:
    """Geometry of the holding and injection micropipettes.

    Attributes
    ----------
    holding_outer_diameter_um : float
        Outer diameter of the holding pipette [µm] (paper: 100).
    holding_inner_radius_um : float
        Lumen radius R_H.in of the holding pipette [µm]; not in the paper, default 12.5.
    injection_outer_diameter_um : float
        Outer diameter of the injection pipette [µm] (paper: 20).
    half_apex_deg : float
        Half-apex angle λ of the injection pipette tip [deg], in (0, 90); not in the paper,
        default 30. The drawn bevel of the tip has the full apex angle 2λ.
    """

    holding_outer_diameter_um: float = field(
        default=100.0, metadata=_meta(_POSITIVE, "100", "holding pipette outer diameter in µm")
    )
    holding_inner_radius_um: float = field(
        default=12.5,
        metadata=_meta(_POSITIVE, "not given (12.5)", "holding pipette lumen radius in µm"),
    )
    injection_outer_diameter_um: float = field(
        default=20.0, metadata=_meta(_POSITIVE, "20", "injection pipette outer diameter in µm")
    )
    half_apex_deg: float = field(
        default=30.0,
        metadata=_meta(
            _Bound(0.0, 45.0, high_open=True), "not given (30)", "half-apex angle λ in (0, 45) deg"
        ),
    )

    def __post_init__(self) -> None:
        _validate(self)
        if self.holding_inner_radius_um >= 0.5 * self.holding_outer_diameter_um:
            raise ValueError(
                f"holding_inner_radius_um = {self.holding_inner_radius_um!r} must be smaller than"
                f" half of holding_outer_diameter_um = {self.holding_outer_diameter_um!r}"
            )

    @property
    def half_apex_rad(self) -> float:
        """Half-apex angle λ [rad]."""
        return math.radians(self.half_apex_deg)


@dataclass(frozen=True)
class ContactParams:
    """Friction coefficients and aspiration pressure (Eq. 2-3).

    Attributes
    ----------
    mu_holding : float
        Friction coefficient μ_H between the cell and the holding pipette (paper: 0.04-0.065).
    mu_injection : float
        Friction coefficient μ_I between the cell and the injection pipette (paper: 0.11-0.2).
    holding_pressure_pa : float
        Aspiration (negative) pressure P_H of the holding pipette, as a magnitude [Pa]
        (paper: 3000-5000).
    """

    mu_holding: float = field(
        default=0.0525,
        metadata=_meta(_Bound(0.0, 10.0, low_open=False), "0.04-0.065", "friction μ_H ≥ 0"),
    )
    mu_injection: float = field(
        default=0.155,
        metadata=_meta(_Bound(0.0, 10.0, low_open=False), "0.11-0.2", "friction μ_I ≥ 0"),
    )
    holding_pressure_pa: float = field(
        default=4000.0, metadata=_meta(_POSITIVE, "3000-5000", "aspiration pressure in Pa")
    )

    def __post_init__(self) -> None:
        _validate(self)


_GROUPS: dict[str, type] = {"cell": CellParams, "pipettes": PipetteParams, "contact": ContactParams}
_FIELD_GROUP: dict[str, str] = {f.name: g for g, cls in _GROUPS.items() for f in fields(cls)}


def field_names() -> tuple[str, ...]:
    """All parameter field names, in a stable order (cell, pipettes, contact)."""
    return tuple(_FIELD_GROUP)


def _field(name: str) -> dataclasses.Field[Any]:
    cls = _GROUPS[_FIELD_GROUP[name]]
    return next(f for f in fields(cls) if f.name == name)


def _check_names(names: Any, what: str) -> None:
    unknown = sorted(set(names) - set(_FIELD_GROUP))
    if unknown:
        raise ValueError(
            f"unknown {what} {', '.join(unknown)}; valid names: {', '.join(field_names())}"
        )


@dataclass(frozen=True)
class SimParams:
    """All parameters of one simulated episode.

    Attributes
    ----------
    cell : CellParams
        The oocyte.
    pipettes : PipetteParams
        The two micropipettes.
    contact : ContactParams
        Friction and aspiration.

    Examples
    --------
    >>> p = SimParams().replace(youngs_modulus_pa=9000.0)
    >>> p.cell.youngs_modulus_pa
    9000.0
    """

    cell: CellParams = field(default_factory=CellParams)
    pipettes: PipetteParams = field(default_factory=PipetteParams)
    contact: ContactParams = field(default_factory=ContactParams)

    def to_dict(self) -> dict[str, float]:
        """Flat ``{field: value}`` mapping of every parameter."""
        out: dict[str, float] = {}
        for group in _GROUPS:
            out.update(dataclasses.asdict(getattr(self, group)))
        return out

    @classmethod
    def from_dict(cls, values: Mapping[str, float], base: SimParams | None = None) -> SimParams:
        """Build parameters from a flat mapping; fields not given keep ``base``'s values.

        Raises
        ------
        ValueError
            On an unknown field name or an invalid value.
        """
        base = base if base is not None else cls()
        return base.replace(**values)

    def replace(self, **values: float) -> SimParams:
        """Return a copy with some flat fields changed (validated).

        Raises
        ------
        ValueError
            On an unknown field name or an invalid value.
        """
        _check_names(values, "parameter")
        groups = {}
        for group in _GROUPS:
            changes = {k: v for k, v in values.items() if _FIELD_GROUP[k] == group}
            groups[group] = dataclasses.replace(getattr(self, group), **changes)
        return SimParams(**groups)

    @property
    def holding_force_n(self) -> float:
        """Aspiration force F_H = π R_H.in² P_H of the holding pipette [N]."""
        r_m = self.pipettes.holding_inner_radius_um * 1e-6
        return math.pi * r_m**2 * self.contact.holding_pressure_pa


#: The paper's randomisation ranges (Section II-B), porcine oocytes.
PAPER_RANGES: dict[str, tuple[float, float]] = {
    "youngs_modulus_pa": (8000.0, 12000.0),
    "mu_holding": (0.04, 0.065),
    "mu_injection": (0.11, 0.2),
    "holding_pressure_pa": (3000.0, 5000.0),
    "cell_minor_axis_um": (120.0, 130.0),
    "ellipticity": (1.0, 1.05),
    "polar_body_diameter_um": (15.0, 20.0),
}


@dataclass(frozen=True)
class ParamRanges:
    """Uniform randomisation intervals, one ``(low, high)`` per parameter field.

    Fields not listed stay at the ``base`` parameters' value. Both ends of every interval must be
    valid values of the field.

    Attributes
    ----------
    ranges : Mapping[str, tuple[float, float]]
        ``{field: (low, high)}`` with ``low <= high``.
    base : SimParams
        Values of the fields that are not randomised.
    """

    ranges: Mapping[str, tuple[float, float]] = field(default_factory=lambda: dict(PAPER_RANGES))
    base: SimParams = field(default_factory=SimParams)

    def __post_init__(self) -> None:
        _check_names(self.ranges, "range")
        clean: dict[str, tuple[float, float]] = {}
        for name, pair in self.ranges.items():
            try:
                lo, hi = (float(v) for v in pair)
            except (TypeError, ValueError):
                raise ValueError(f"range of {name}: expected (low, high), got {pair!r}") from None
            if not lo <= hi:
                raise ValueError(f"range of {name}: low {lo!r} is above high {hi!r}")
            self.base.replace(**{name: lo})  # both ends must be physical
            self.base.replace(**{name: hi})
            clean[name] = (lo, hi)
        object.__setattr__(self, "ranges", clean)

    def sample(self, rng: np.random.Generator) -> SimParams:
        """Draw one parameter set, each listed field uniformly in its interval.

        Parameters
        ----------
        rng : numpy.random.Generator
            The only source of randomness (pass the env's ``np_random``).

        Returns
        -------
        SimParams
        """
        # Draw in the fixed field order so the same generator state gives the same parameters.
        draws = {
            name: float(rng.uniform(*self.ranges[name]))
            for name in field_names()
            if name in self.ranges
        }
        return self.base.replace(**draws)

    def nominal(self) -> SimParams:
        """Parameters at the middle of every interval."""
        return self.base.replace(**{k: 0.5 * (lo + hi) for k, (lo, hi) in self.ranges.items()})


@dataclass(frozen=True)
class Preset:
    """A species or set-up preset: nominal parameters and randomisation ranges.

    Attributes
    ----------
    name : str
        Preset name.
    description : str
        One line for people.
    params : SimParams
        Nominal values (used when randomisation is off).
    ranges : ParamRanges
        Randomisation intervals.
    vision : Mapping[str, tuple[float, float]]
        Appearance sizes for the synthetic micrographs (``calibration.synth``), each a
        ``(low, high)`` interval (a single value gives ``(v, v)``); empty when the preset has no
        ``[vision]`` table. The simulator ignores it.
    """

    name: str
    description: str
    params: SimParams
    ranges: ParamRanges
    vision: Mapping[str, tuple[float, float]] = field(default_factory=dict)


def load_preset(name_or_path: str | Path = "porcine") -> Preset:
    """Load a species preset from the shipped presets or a TOML file.

    The TOML file has a ``[params]`` table of nominal values and a ``[ranges]`` table of
    ``field = [low, high]`` intervals; both use the flat field names of :func:`field_names`. An
    optional ``[vision]`` table holds positive sizes or ``[low, high]`` intervals used only by the
    synthetic micrographs (:attr:`Preset.vision`).

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        A shipped preset name (``"porcine"``) or the path of a TOML file.

    Returns
    -------
    Preset

    Raises
    ------
    CellsimError
        If the file is missing or is not valid TOML.
    ValueError
        If a field is unknown or a value is out of range.
    """
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        shipped = resources.files("cellsim") / "presets" / f"{name_or_path}.toml"
        if not shipped.is_file():
            raise CellsimError(
                f"unknown preset {str(name_or_path)!r} (give a name or a .toml path)"
            )
        text = shipped.read_text(encoding="utf-8")
    else:
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise CellsimError(f"cannot read preset {str(path)!r}: {exc.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CellsimError(f"preset {str(name_or_path)!r} is not valid TOML: {exc}") from None
    extra = sorted(set(data) - {"name", "description", "params", "ranges", "vision"})
    if extra:
        raise ValueError(f"preset {str(name_or_path)!r}: unknown table(s) {', '.join(extra)}")
    params = SimParams().replace(**data.get("params", {}))
    ranges = ParamRanges(ranges=data.get("ranges", {}), base=params)
    return Preset(
        name=str(data.get("name", path.stem)),
        description=str(data.get("description", "")),
        params=params,
        ranges=ranges,
        vision=_vision_table(data.get("vision", {}), str(name_or_path)),
    )


def _vision_table(table: Any, where: str) -> dict[str, tuple[float, float]]:
    """Check a preset's ``[vision]`` table: positive numbers or ``[low, high]`` pairs."""
    if not isinstance(table, dict):
        raise ValueError(f"preset {where!r}: [vision] must be a table")
    out: dict[str, tuple[float, float]] = {}
    for key, value in table.items():
        pair = value if isinstance(value, list) else [value, value]
        ok = len(pair) == 2 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair
        )
        if not ok or not 0.0 < pair[0] <= pair[1] or not math.isfinite(pair[1]):
            raise ValueError(
                f"preset {where!r}: vision.{key} = {value!r}: expected a positive number or"
                " [low, high] with 0 < low <= high"
            )
        out[str(key)] = (float(pair[0]), float(pair[1]))
    return out
