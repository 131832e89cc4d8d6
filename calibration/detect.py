"""What detection finds in a micrograph, and the checks of its input (Fig. 3, steps 1-5).

Each structure is a frozen dataclass in pixel coordinates (x right, y down, pixel centres at
integer coordinates, as OpenCV) with a ``score``, its confidence in [0, 1]; angles are in the
world convention (degrees, counter-clockwise from three o'clock, y up). A step that cannot find
its structure, or whose evidence is below its threshold, raises :class:`DetectionError`, whose
one-line message names what was not found and why: a structure is never made up.

The steps themselves live in :mod:`calibration.cell` (cytoplasm, zona), :mod:`calibration.glass`
(holding and injection pipettes) and :mod:`calibration.polar_body`; :mod:`calibration.pipeline`
runs them in order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from cellsim.errors import CellsimError

__all__ = [
    "CYTOPLASM_RADIUS_UM",
    "Cytoplasm",
    "DetectionError",
    "Expected",
    "HoldingPipette",
    "InjectionPipette",
    "Zona",
    "as_gray",
    "status_line",
]

CYTOPLASM_RADIUS_UM = (30.0, 75.0)
"""Accepted radius of the cytoplasm [µm]: mouse oocytes are ≈ 75 µm across without the zona,
porcine ones ≈ 100 µm and human ones ≈ 115 µm."""

MAX_IMAGE_SIDE_PX = 8192
"""Largest accepted image side [px]."""

MIN_IMAGE_SIDE_PX = 64
"""Smallest accepted image side [px]."""


class DetectionError(CellsimError):
    """A structure could not be found in the image; the message names it."""


@dataclass(frozen=True)
class Expected:
    """Where a tracker expects a structure: a disc of the image that its search keeps to.

    Attributes
    ----------
    center_px : tuple of float
        Expected position (x, y) [px]: the cytoplasm's centre or the injection pipette's tip.
    radius_um : float
        Largest distance from it at which the structure is accepted [µm].
    diameter_um : float, optional
        The structure's known outer diameter [µm], where a set-up knows it (its injection
        needle): the needle's tip is then placed from its axis, not from one wall.
    """

    center_px: tuple[float, float]
    radius_um: float
    diameter_um: float | None = None

    def __post_init__(self) -> None:
        if not (self.radius_um > 0 and all(math.isfinite(v) for v in self.center_px)):
            raise ValueError(f"Expected({self.center_px!r}, {self.radius_um!r}): need a finite"
                             " centre and a positive radius")  # fmt: skip
        if self.diameter_um is not None and not self.diameter_um > 0:
            raise ValueError(f"Expected: diameter_um = {self.diameter_um!r} must be positive")

    def scaled(self, f: float) -> Expected:
        """The same disc in an image resized by 1 / ``f`` (pixel centres kept)."""
        x, y = self.center_px
        return Expected(((x + 0.5) / f - 0.5, (y + 0.5) / f - 0.5), self.radius_um,
                        self.diameter_um)  # fmt: skip


@dataclass(frozen=True)
class Cytoplasm:
    """The cytoplasm, a circle (step 1).

    Attributes
    ----------
    center_px : tuple of float
        Centre (x, y) [px].
    radius_px : float
        Radius [px].
    score : float
        Confidence in [0, 1].
    """

    center_px: tuple[float, float]
    radius_px: float
    score: float = 1.0

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``center_px``, ``radius_px``, ``score``)."""
        return {"center_px": list(self.center_px), "radius_px": self.radius_px, "score": self.score}


@dataclass(frozen=True)
class HoldingPipette:
    """The holding pipette, a rectangle from the left border to its tip face (step 2).

    Attributes
    ----------
    bbox_px : tuple of float
        ``(x0, y0, x1, y1)`` [px]: left, top, right (the tip face) and bottom edges.
    score : float
        Confidence in [0, 1]; below the detector's threshold it reports "not found".
    """

    bbox_px: tuple[float, float, float, float]
    score: float = 1.0

    @property
    def axis_y_px(self) -> float:
        """Height of the pipette's axis [px]."""
        return 0.5 * (self.bbox_px[1] + self.bbox_px[3])

    @property
    def outer_diameter_px(self) -> float:
        """Outer diameter [px]."""
        return self.bbox_px[3] - self.bbox_px[1]

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``bbox_px``)."""
        return {"bbox_px": list(self.bbox_px), "score": self.score}


@dataclass(frozen=True)
class InjectionPipette:
    """The injection pipette, a right-angled trapezoid entering from the right (step 3).

    Attributes
    ----------
    tip_px : tuple of float
        The tip, the lower-left vertex (x, y) [px].
    upper_left_px : tuple of float
        The upper-left vertex (x, y) [px], the other end of the bevel.
    outer_diameter_px : float
        Distance between the two walls [px].
    score : float
        Confidence in [0, 1]; below the detector's threshold it reports "not found".
    """

    tip_px: tuple[float, float]
    upper_left_px: tuple[float, float]
    outer_diameter_px: float
    score: float = 1.0

    @property
    def half_apex_deg(self) -> float:
        """Half-apex angle λ [deg], from the bevel's angle 2λ to the horizontal lower edge."""
        dx = self.upper_left_px[0] - self.tip_px[0]
        return 0.5 * math.degrees(math.atan2(self.outer_diameter_px, max(dx, 1e-9)))

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``tip_px``, plus ``upper_left_px``, ``outer_diameter_px``)."""
        return {
            "tip_px": list(self.tip_px),
            "upper_left_px": list(self.upper_left_px),
            "outer_diameter_px": self.outer_diameter_px,
            "score": self.score,
        }


@dataclass(frozen=True)
class Zona:
    """The outer edge of the zona pellucida, an ellipse (step 4).

    Attributes
    ----------
    center_px : tuple of float
        Centre (x, y) [px]; the simulator's cell centre.
    axes_px : tuple of float
        ``(semi-major, semi-minor)`` [px].
    angle_deg : float
        Direction of the major axis [deg], world convention, in (-90, 90].
    n_points : int
        Number of edge points the ellipse was fitted to (after outlier rejection).
    score : float
        Confidence in [0, 1], from the strength of the edge's ring (a faint outer edge gives a
        low score; see :data:`calibration.cell.ZONA_RING_SCALE`).
    """

    center_px: tuple[float, float]
    axes_px: tuple[float, float]
    angle_deg: float
    n_points: int = field(default=0, compare=False)
    score: float = 1.0

    def radius_px(self, direction_rad: float | NDArray[np.float64]) -> Any:
        """Distance from the centre to the edge along a world direction [px]."""
        g = np.asarray(direction_rad) - math.radians(self.angle_deg)
        a, b = self.axes_px
        return a * b / np.hypot(b * np.cos(g), a * np.sin(g))

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``center_px``, ``axes_px``, ``angle_deg``)."""
        return {
            "center_px": list(self.center_px),
            "axes_px": list(self.axes_px),
            "angle_deg": self.angle_deg,
            "score": self.score,
        }


# --------------------------------------------------------------------------------------------
# image preparation


def as_gray(image: NDArray[Any]) -> NDArray[np.float32]:
    """Validate an image and convert it to grey float32 in [0, 255].

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 3) or (H, W, 4)
        Grey, BGR or BGRA image; uint8, uint16 (rescaled to its 0.1-99.9 percentile range) or
        float.

    Returns
    -------
    ndarray of float32, shape (H, W)

    Raises
    ------
    ValueError
        If the array is not an image, is too small or too large, or is uniform.
    """
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        if arr.dtype not in (np.uint8, np.uint16, np.float32):
            arr = arr.astype(np.float32)
        arr = cv2.cvtColor(arr, code)
    elif arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2:
        raise ValueError(
            f"image: expected a grey or colour image, got an array of shape {arr.shape}"
        )
    h, w = arr.shape
    if min(h, w) < MIN_IMAGE_SIDE_PX:
        raise ValueError(
            f"image is {w}x{h} px, too small to find a cell (need at least"
            f" {MIN_IMAGE_SIDE_PX} px on each side)"
        )
    if max(h, w) > MAX_IMAGE_SIDE_PX:
        raise ValueError(
            f"image is {w}x{h} px, larger than {MAX_IMAGE_SIDE_PX} px on a side: downscale it"
            " and scale --um-per-px by the same factor"
        )
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
    ):
        raise ValueError(f"image: unsupported pixel type {arr.dtype}")
    g = arr.astype(np.float32)
    if not np.all(np.isfinite(g)):
        raise ValueError("image contains NaN or infinite pixels")
    if arr.dtype != np.uint8:
        lo, hi = np.percentile(g, [0.1, 99.9])
        if hi - lo <= 0:
            raise ValueError("image is uniform (no contrast): no cell to find")
        g = np.clip((g - lo) * np.float32(255.0 / (hi - lo)), 0.0, 255.0).astype(np.float32)
    lo, hi = np.percentile(g[:: max(1, h // 200), :: max(1, w // 200)], [1, 99])
    if hi - lo < 4.0:
        raise ValueError("image is uniform (no contrast): no cell to find")
    return g


def _check_scale(um_per_px: float) -> None:
    if not (isinstance(um_per_px, (int, float)) and math.isfinite(um_per_px) and um_per_px > 0):
        raise ValueError(f"um_per_px: expected a positive number, got {um_per_px!r}")


def status_line(status: Mapping[str, str]) -> str:
    """One line summarising a per-step status mapping (``step: ok`` or the error)."""
    return "; ".join(f"{k}: {v}" for k, v in status.items())
