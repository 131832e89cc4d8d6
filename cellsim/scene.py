"""Scene files: one concrete starting configuration of the simulator, as JSON.

A scene fixes what a reset would otherwise draw at random: the mechanical and geometric parameters,
the orientation of the cell's major axis, the polar body's direction and the injection pipette's
tip position. ``cellsim calibrate detect`` writes a scene measured from a micrograph, and
``CellRotation-v0`` starts from one with ``env.reset(options={"scene": PATH})``.

File format (``"format": "cellsim-scene/1"``), world frame (origin at the cell centre, +x to three
o'clock, +y to twelve o'clock, micrometres, degrees counter-clockwise from +x)::

    {
      "format": "cellsim-scene/1",
      "params": {"cell_minor_axis_um": 124.0, "ellipticity": 1.03, ...},
      "major_axis_angle_deg": 12.0,
      "polar_angle_deg": 97.5,
      "pipette_tip_um": [150.0, 20.0],
      "source": {"image": "oocyte.png", "um_per_px": 0.5}
    }

``params`` may list any subset of the parameter fields (the others keep the preset's nominal
values); ``pipette_tip_um`` may be ``null`` (the env then draws the tip position); ``source`` is
free-form provenance and is carried along unchanged.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cellsim.errors import CellsimError
from cellsim.fileio import atomic_write_text
from cellsim.params import SimParams

__all__ = ["SCENE_FORMAT", "Scene", "load_scene", "save_scene"]

SCENE_FORMAT = "cellsim-scene/1"
"""Format tag written in every scene file."""


@dataclass(frozen=True)
class Scene:
    """A concrete starting configuration.

    Attributes
    ----------
    params : Mapping[str, float]
        Parameter fields fixed by the scene (flat names of :class:`cellsim.params.SimParams`).
    major_axis_angle_deg : float
        Direction of the cell's major axis [deg], counter-clockwise from +x.
    polar_angle_deg : float
        Direction of the polar body from the cell centre [deg], counter-clockwise from +x.
    pipette_tip_um : tuple of float or None
        Injection pipette tip position (x, y) [µm], or None to let the env draw it.
    source : Mapping[str, Any]
        Provenance (image name, scale, ...), free-form.
    """

    params: Mapping[str, float] = field(default_factory=dict)
    major_axis_angle_deg: float = 0.0
    polar_angle_deg: float = 90.0
    pipette_tip_um: tuple[float, float] | None = None
    source: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        SimParams().replace(**dict(self.params))  # names and values must be valid
        for name in ("major_axis_angle_deg", "polar_angle_deg"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"scene {name}: expected a finite number, got {value!r}")
        if self.pipette_tip_um is not None:
            tip = tuple(float(v) for v in self.pipette_tip_um)
            if len(tip) != 2 or not all(math.isfinite(v) for v in tip):
                raise ValueError(
                    f"scene pipette_tip_um: expected (x, y), got {self.pipette_tip_um!r}"
                )
            object.__setattr__(self, "pipette_tip_um", tip)
        object.__setattr__(self, "params", {k: float(v) for k, v in self.params.items()})

    def sim_params(self, base: SimParams | None = None) -> SimParams:
        """The scene's parameters applied over ``base`` (default: nominal parameters)."""
        return (base if base is not None else SimParams()).replace(**dict(self.params))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready mapping in the file format."""
        return {
            "format": SCENE_FORMAT,
            "params": dict(self.params),
            "major_axis_angle_deg": self.major_axis_angle_deg,
            "polar_angle_deg": self.polar_angle_deg,
            "pipette_tip_um": None if self.pipette_tip_um is None else list(self.pipette_tip_um),
            "source": dict(self.source),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scene:
        """Parse the file format; raises ValueError naming a bad key."""
        if data.get("format") != SCENE_FORMAT:
            raise ValueError(f"scene format: expected {SCENE_FORMAT!r}, got {data.get('format')!r}")
        known = {
            "format",
            "params",
            "major_axis_angle_deg",
            "polar_angle_deg",
            "pipette_tip_um",
            "source",
        }
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"scene: unknown key(s) {', '.join(unknown)}")
        tip = data.get("pipette_tip_um")
        return cls(
            params=dict(data.get("params", {})),
            major_axis_angle_deg=data.get("major_axis_angle_deg", 0.0),
            polar_angle_deg=data.get("polar_angle_deg", 90.0),
            pipette_tip_um=None if tip is None else tuple(tip),
            source=dict(data.get("source", {})),
        )


def save_scene(scene: Scene, path: str | Path) -> None:
    """Write a scene file atomically."""
    atomic_write_text(path, json.dumps(scene.to_dict(), indent=2) + "\n")


def load_scene(path: str | Path) -> Scene:
    """Read a scene file.

    Raises
    ------
    CellsimError
        If the file is missing or not JSON.
    ValueError
        If a key or value is invalid.
    """
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CellsimError(f"cannot read scene {str(p)!r}: {exc.strerror}") from None
    except json.JSONDecodeError as exc:
        raise CellsimError(f"scene {str(p)!r} is not valid JSON: {exc.msg}") from None
    if not isinstance(data, dict):
        raise ValueError(f"scene {str(p)!r}: expected a JSON object")
    return Scene.from_dict(data)
