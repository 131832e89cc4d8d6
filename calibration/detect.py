"""Detection of the cell and the micropipettes in a bright-field micrograph (Fig. 3, steps 1-4).

Each step is a function that takes the image first and returns a frozen dataclass in pixel
coordinates (x right, y down, pixel centres at integer coordinates, as OpenCV); angles are in the
world convention of ``DESIGN.md`` (degrees, counter-clockwise from three o'clock, y up). A step
that cannot find its structure raises :class:`DetectionError`, whose one-line message names what
was not found. :func:`detect` runs every step, records a per-step status and keeps the partial
results of the steps that succeeded.

The steps follow Section II-B of the paper, with sub-pixel refinements where the paper's
operations alone are coarser than the accuracy goals:

1. cytoplasm: Otsu thresholding (three-class, so the translucent zona and the pipette walls do not
   join the dark cytoplasm), Hough circle detection, then a robust least-squares circle fit to the
   mask boundary near the Hough circle;
2. holding pipette: the crop left of the cytoplasm is binarised, opened with a disc of 10 px
   (scaled with the image: 6 µm) and its bounding rectangle taken; the edges are then refined on
   averaged row and column profiles (the dark outer walls and the tip face);
3. injection pipette: its two dark walls are found at the right border (this closes its contour at
   the border, as in the paper), the candidate is filtered by its width and aspect ratio, and the
   bevel (upper-left to lower-left vertex) is fitted row by row; the tip is the lower-left vertex;
4. zona pellucida, two methods (``detect_zona(..., method=)``): ``"canny"`` (the default, the
   paper's) takes Canny edges, subtracts the cytoplasm disc and both pipettes, closes the edge
   with a morphological closing and keeps the components that pass an area filter; ``"radial"``
   takes the outermost rising edge (non-maximum suppressed gradient) of every ray outward of
   the cytoplasm. Both fit an ellipse with outlier rejection and check it against an area range.

All thresholds that are lengths are given in micrometres and converted with ``um_per_px``.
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
    "ZONA_METHODS",
    "ZONA_SEMI_AXIS_UM",
    "Cytoplasm",
    "DetectionError",
    "HoldingPipette",
    "InjectionPipette",
    "Zona",
    "as_gray",
    "detect_cytoplasm",
    "detect_holding_pipette",
    "detect_injection_pipette",
    "detect_zona",
    "normalise_illumination",
]

CYTOPLASM_RADIUS_UM = (30.0, 75.0)
"""Accepted radius of the cytoplasm [µm]: porcine oocytes are 100-130 µm across without zona."""

ZONA_SEMI_AXIS_UM = (40.0, 100.0)
"""Accepted semi-axes of the zona pellucida's outer edge [µm]."""

ZONA_RING_UM = (3.0, 40.0)
"""Both zona methods look for the zona's outer edge this far outside the cytoplasm [µm]."""

ZONA_METHODS = ("canny", "radial")
"""Methods of :func:`detect_zona` (step 4); the first is the default."""

MAX_IMAGE_SIDE_PX = 8192
"""Largest accepted image side [px]."""

MIN_IMAGE_SIDE_PX = 64
"""Smallest accepted image side [px]."""


class DetectionError(CellsimError):
    """A structure could not be found in the image; the message names it."""


@dataclass(frozen=True)
class Cytoplasm:
    """The cytoplasm, a circle (step 1).

    Attributes
    ----------
    center_px : tuple of float
        Centre (x, y) [px].
    radius_px : float
        Radius [px].
    """

    center_px: tuple[float, float]
    radius_px: float

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``center_px``, ``radius_px``)."""
        return {"center_px": list(self.center_px), "radius_px": self.radius_px}


@dataclass(frozen=True)
class HoldingPipette:
    """The holding pipette, a rectangle from the left border to its tip face (step 2).

    Attributes
    ----------
    bbox_px : tuple of float
        ``(x0, y0, x1, y1)`` [px]: left, top, right (the tip face) and bottom edges.
    """

    bbox_px: tuple[float, float, float, float]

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
        return {"bbox_px": list(self.bbox_px)}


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
    """

    tip_px: tuple[float, float]
    upper_left_px: tuple[float, float]
    outer_diameter_px: float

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
    """

    center_px: tuple[float, float]
    axes_px: tuple[float, float]
    angle_deg: float
    n_points: int = field(default=0, compare=False)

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
        g = np.clip((g - lo) * (255.0 / (hi - lo)), 0.0, 255.0)
    lo, hi = np.percentile(g[:: max(1, h // 200), :: max(1, w // 200)], [1, 99])
    if hi - lo < 4.0:
        raise ValueError("image is uniform (no contrast): no cell to find")
    return g


def normalise_illumination(image: NDArray[Any], um_per_px: float) -> NDArray[np.float32]:
    """Divide out uneven illumination and vignetting; the background becomes 1.

    The illumination is a cubic polynomial in (x, y), fitted robustly to a 1/8 downscaled image:
    pixels that differ from the fit by more than a few robust standard deviations (the cell, the
    pipettes, dust) are left out and the fit repeated. A linear gradient times a radial
    vignetting is exactly such a polynomial up to small terms.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey image (any numeric type).
    um_per_px : float
        Scale [µm / px] (unused by the polynomial model; kept so that every step has the same
        signature).

    Returns
    -------
    ndarray of float32, shape (H, W)
        Transmission, 1 for the background, below 1 for darker structures.
    """
    del um_per_px
    g = np.asarray(image, dtype=np.float32)
    h, w = g.shape
    # blocks of about 40 px: the 75th percentile of each is background unless a structure
    # covers the whole block; those blocks are outliers of the polynomial fit
    nb_x, nb_y = max(4, w // 40), max(4, h // 40)
    small = cv2.resize(g, (nb_x * 5, nb_y * 5), interpolation=cv2.INTER_AREA)
    blocks = small.reshape(nb_y, 5, nb_x, 5).transpose(0, 2, 1, 3).reshape(nb_y, nb_x, 25)
    z = np.percentile(blocks, 75, axis=2).ravel().astype(np.float64)
    yy, xx = np.mgrid[0:nb_y, 0:nb_x]
    u = (xx.ravel() + 0.5) / nb_x * 2 - 1
    v = (yy.ravel() + 0.5) / nb_y * 2 - 1
    basis = np.column_stack(
        [np.ones_like(u), u, v, u * u, u * v, v * v, u**3, u * u * v, u * v * v, v**3]
    )
    keep = z >= np.percentile(z, 30)
    coef = np.zeros(basis.shape[1])
    for _ in range(8):
        coef, *_ = np.linalg.lstsq(basis[keep], z[keep], rcond=None)
        res = z - basis @ coef
        mad = 1.4826 * float(np.median(np.abs(res[keep]))) + 1e-3
        new = (res > -2.0 * mad) & (res < 3.0 * mad)
        if new.sum() < basis.shape[1] * 2 or (new == keep).all():
            break
        keep = new
    uf = (np.arange(w, dtype=np.float64) + 0.5) / w * 2 - 1
    vf = (np.arange(h, dtype=np.float64) + 0.5) / h * 2 - 1
    c = coef
    # evaluate the cubic on the full grid as a sum of separable terms
    ux = np.vstack([np.ones_like(uf), uf, uf**2, uf**3])
    vy = np.vstack([np.ones_like(vf), vf, vf**2, vf**3])
    # coefficient matrix m[i, j] of v^i u^j
    m = np.zeros((4, 4))
    m[0, 0], m[0, 1], m[1, 0], m[0, 2], m[1, 1], m[2, 0] = c[0], c[1], c[2], c[3], c[4], c[5]
    m[0, 3], m[1, 2], m[2, 1], m[3, 0] = c[6], c[7], c[8], c[9]
    rows = (m @ ux).astype(np.float32)  # (4, W): the u-polynomial of each power of v
    vy32 = vy.astype(np.float32)
    bg = vy32[0][:, None] * rows[0][None, :]
    for i in range(1, 4):
        bg += vy32[i][:, None] * rows[i][None, :]
    return g / np.maximum(bg, 1.0)


def _noise_sigma(n: NDArray[np.float32]) -> float:
    """Robust per-pixel noise level of a normalised image (MAD of a high-pass)."""
    hp = (n - cv2.GaussianBlur(n, (0, 0), 2.0))[::4, ::4]
    return float(1.4826 * np.median(np.abs(hp - np.median(hp)))) + 1e-4


def _parabola_peak(values: NDArray[Any], i: int) -> float:
    """Sub-sample position of the extremum at index ``i`` by a parabola through 3 samples."""
    if i <= 0 or i >= len(values) - 1:
        return float(i)
    y0, y1, y2 = float(values[i - 1]), float(values[i]), float(values[i + 1])
    den = y0 - 2 * y1 + y2
    if den == 0:
        return float(i)
    return float(i + np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))


def _multi_otsu3(values: NDArray[np.uint8]) -> tuple[int, int]:
    """Two thresholds of the three-class Otsu method on uint8 values (exhaustive search)."""
    hist = np.bincount(values.ravel() >> 2, minlength=64).astype(np.float64)
    p = hist / hist.sum()
    levels = np.arange(64, dtype=np.float64) * 4 + 1.5
    w = np.cumsum(p)
    m = np.cumsum(p * levels)
    mt = m[-1]
    best, t1b, t2b = -1.0, 85, 170
    # between-class variance for classes [0, t1], (t1, t2], (t2, 255]
    t1 = np.arange(0, 62)[:, None]
    t2 = np.arange(1, 63)[None, :]
    w0 = w[t1]
    w1 = w[t2] - w[t1]
    w2 = 1.0 - w[t2]
    m0 = m[t1]
    m1 = m[t2] - m[t1]
    m2 = mt - m[t2]
    with np.errstate(divide="ignore", invalid="ignore"):
        var = m0**2 / w0 + m1**2 / w1 + m2**2 / w2
    var = np.where((t2 > t1) & (w0 > 0) & (w1 > 0) & (w2 > 0), var, -1.0)
    idx = int(np.argmax(var))
    best = var.ravel()[idx]
    if best > 0:
        t1b = 4 * int(t1.ravel()[idx // var.shape[1]]) + 3
        t2b = 4 * int(t2.ravel()[idx % var.shape[1]]) + 3
    return t1b, t2b


def _fit_circle(xs: NDArray[np.float64], ys: NDArray[np.float64]) -> tuple[float, float, float]:
    """Least-squares (Kåsa) circle through points; returns (cx, cy, r)."""
    a = np.column_stack([xs, ys, np.ones_like(xs)])
    rhs = xs**2 + ys**2
    sol, *_ = np.linalg.lstsq(a, rhs, rcond=None)
    cx, cy = 0.5 * sol[0], 0.5 * sol[1]
    r = math.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
    return float(cx), float(cy), float(r)


# --------------------------------------------------------------------------------------------
# step 1: cytoplasm


def detect_cytoplasm(
    image: NDArray[Any],
    um_per_px: float,
    *,
    radius_range_um: tuple[float, float] = CYTOPLASM_RADIUS_UM,
) -> Cytoplasm:
    """Find the cytoplasm: Otsu thresholding, Hough circle, robust circle fit (step 1).

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Bright-field micrograph.
    um_per_px : float
        Scale [µm / px].
    radius_range_um : tuple of float, default :data:`CYTOPLASM_RADIUS_UM`
        Accepted radius [µm].

    Returns
    -------
    Cytoplasm

    Raises
    ------
    DetectionError
        If no dark disc of an accepted radius is found.
    """
    _check_scale(um_per_px)
    g = as_gray(image)
    n = normalise_illumination(g, um_per_px)
    return _cytoplasm(n, um_per_px, radius_range_um)


def _check_scale(um_per_px: float) -> None:
    if not (isinstance(um_per_px, (int, float)) and math.isfinite(um_per_px) and um_per_px > 0):
        raise ValueError(f"um_per_px: expected a positive number, got {um_per_px!r}")


def _cytoplasm(n: NDArray[np.float32], s: float, radius_range_um: tuple[float, float]) -> Cytoplasm:
    # at half resolution while a 30 µm radius stays over 20 px (speed; the circle fit
    # to hundreds of boundary points keeps the centre well within a pixel)
    if radius_range_um[0] / s >= 40.0:
        h, w = n.shape
        half = cv2.resize(n, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
        fx, fy = w / (w // 2), h / (h // 2)
        c = _cytoplasm_at(half, s * fx, radius_range_um)
        x, y = c.center_px
        return Cytoplasm(((x + 0.5) * fx - 0.5, (y + 0.5) * fy - 0.5), c.radius_px * fx)
    return _cytoplasm_at(n, s, radius_range_um)


def _cytoplasm_at(
    n: NDArray[np.float32], s: float, radius_range_um: tuple[float, float]
) -> Cytoplasm:
    h, w = n.shape
    r_lo, r_hi = radius_range_um[0] / s, radius_range_um[1] / s
    where = (
        f"cytoplasm not found: no dark disc of radius {radius_range_um[0]:g}-"
        f"{radius_range_um[1]:g} µm ({r_lo:.0f}-{r_hi:.0f} px at {s:g} µm/px; check --um-per-px)"
    )
    if 2 * r_lo > min(h, w):
        raise DetectionError(where + f"; the image is only {w}x{h} px")
    sm = cv2.GaussianBlur(n, (0, 0), max(1.0, 1.0 / s))
    u8 = np.clip(sm * 170.0, 0, 255).astype(np.uint8)
    t1, _ = _multi_otsu3(u8[::2, ::2])
    dark = (u8 <= t1).astype(np.uint8)
    r_open = max(1, round(2.0 / s))
    r_close = max(1, round(3.0 / s))
    dark = cv2.morphologyEx(
        dark, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_close + 1,) * 2)
    )
    dark = cv2.morphologyEx(
        dark, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_open + 1,) * 2)
    )
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(dark, connectivity=8)
    area_lo = 0.5 * math.pi * r_lo**2
    area_hi = 1.6 * math.pi * r_hi**2
    # a compact dark disc larger than the accepted range means a wrong scale, not a missing cell
    for i in range(1, n_lab):
        bw, bh, area = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT], stats[i, 4]
        if area > area_hi and area > 0.6 * bw * bh and max(bw, bh) < 1.5 * min(bw, bh):
            r_um = math.sqrt(area / math.pi) * s
            raise DetectionError(
                f"cytoplasm not found: the dark disc in the image has a radius of {r_um:.0f} µm"
                f" at {s:g} µm/px, outside {radius_range_um[0]:g}-{radius_range_um[1]:g} µm;"
                " check --um-per-px"
            )
    cands = [i for i in range(1, n_lab) if area_lo <= stats[i, cv2.CC_STAT_AREA] <= area_hi]
    if not cands:
        raise DetectionError(where)
    # Hough on a half-resolution copy of the candidate masks, then refine at full resolution
    f = 2 if r_lo > 60 else 1
    mask = np.isin(labels, cands).astype(np.uint8) * 255
    small = cv2.resize(mask, (w // f, h // f), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), 1.5)
    circles = cv2.HoughCircles(
        small,
        cv2.HOUGH_GRADIENT,
        dp=1,
        minDist=max(h, w),
        param1=100,
        param2=max(10, int(0.25 * math.pi * r_lo / f)),
        minRadius=int(r_lo / f),
        maxRadius=math.ceil(r_hi / f),
    )
    if circles is None:
        raise DetectionError(where)
    hx, hy, hr = (float(v) * f for v in circles[0, 0])
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    d = np.hypot(pts[:, 0] - hx, pts[:, 1] - hy)
    pts = pts[np.abs(d - hr) < 6.0 / s]
    if len(pts) < 20:
        raise DetectionError(where)
    cx, cy, r = hx, hy, hr
    for _ in range(4):
        cx, cy, r = _fit_circle(pts[:, 0], pts[:, 1])
        res = np.hypot(pts[:, 0] - cx, pts[:, 1] - cy) - r
        mad = 1.4826 * np.median(np.abs(res)) + 0.3
        keep = np.abs(res) < 2.5 * mad
        if keep.all() or keep.sum() < 20:
            break
        pts = pts[keep]
    if not r_lo <= r <= r_hi:
        raise DetectionError(where)
    # the mask boundary lies on the dark side of the blurred edge: half a pixel outward
    return Cytoplasm(center_px=(cx, cy), radius_px=r + 0.5)


# --------------------------------------------------------------------------------------------
# step 2: holding pipette


def detect_holding_pipette(
    image: NDArray[Any], um_per_px: float, cytoplasm: Cytoplasm
) -> HoldingPipette:
    """Find the holding pipette left of the cytoplasm (step 2).

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Bright-field micrograph.
    um_per_px : float
        Scale [µm / px].
    cytoplasm : Cytoplasm
        Result of step 1; the search is restricted to the image left of it.

    Returns
    -------
    HoldingPipette

    Raises
    ------
    DetectionError
        If no pipette-like band touches the left border.
    """
    _check_scale(um_per_px)
    n = normalise_illumination(as_gray(image), um_per_px)
    return _holding(n, um_per_px, cytoplasm)


def _holding(n: NDArray[np.float32], s: float, cyto: Cytoplasm) -> HoldingPipette:
    h, w = n.shape
    cx, cy = cyto.center_px
    x_crop = int(cx - cyto.radius_px - 2.0 / s)
    if x_crop < 10.0 / s:
        raise DetectionError("holding pipette not found: no room left of the cytoplasm")
    crop = cv2.GaussianBlur(n[:, :x_crop], (0, 0), 1.0)
    # the binary map of the glass: a strong blur first (the walls are tens of µm thick)
    dev = np.abs(cv2.GaussianBlur(n[:, :x_crop], (0, 0), max(1.0, 2.0 / s)) - 1.0)
    sigma = _noise_sigma(n)
    u8 = np.clip(dev * 1000.0, 0, 255).astype(np.uint8)
    thr, _ = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    thr = max(thr, 3.0 * sigma * 1000.0 / 2.0)
    binary = (u8 > thr).astype(np.uint8)
    # the paper's disc of size 10 px, scaled with the image (6 µm)
    r_disc = max(2, round(6.0 / s))
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_disc + 1,) * 2)
    binary = cv2.morphologyEx(
        binary, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (3, 3))
    )
    opened = cv2.morphologyEx(binary, cv2.MORPH_OPEN, se)
    n_lab, _labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    # the two glass walls may be separate components: take every large piece touching the left
    # border near the cell's height, and their bounding rectangle
    parts = [
        i
        for i in range(1, n_lab)
        if stats[i, cv2.CC_STAT_LEFT] == 0
        and stats[i, cv2.CC_STAT_AREA] >= (10.0 / s) ** 2
        and abs(stats[i, cv2.CC_STAT_TOP] + 0.5 * stats[i, cv2.CC_STAT_HEIGHT] - cy) < 75.0 / s
    ]
    if not parts:
        raise DetectionError(
            "holding pipette not found: nothing touches the left border left of the cell"
        )
    y0c = int(min(stats[i, cv2.CC_STAT_TOP] for i in parts))
    y1c = int(max(stats[i, cv2.CC_STAT_TOP] + stats[i, cv2.CC_STAT_HEIGHT] - 1 for i in parts))
    if y1c - y0c + 1 > 250.0 / s:
        raise DetectionError(
            f"holding pipette not found: the band at the left border is {(y1c - y0c) * s:.0f}"
            " µm tall"
        )
    # The outer walls are the two dark lines of the row profile averaged over the far (left)
    # part of the crop, 40-250 µm apart, centred within 12 µm of the cell (it is aspirated on
    # the axis), that bracket the pieces found above (one wall alone may survive the opening at
    # low contrast).
    x_far = max(4, int(0.7 * x_crop))
    prof = crop[:, :x_far].mean(axis=1)
    noise = sigma / math.sqrt(x_far)
    mins = np.nonzero((prof[1:-1] <= prof[:-2]) & (prof[1:-1] <= prof[2:]))[0] + 1
    mins = mins[1.0 - prof[mins] > 3 * noise]  # significant dips only
    best: tuple[float, int, int] | None = None
    tol = 15.0 / s
    for i, ya in enumerate(mins):
        for yb in mins[i + 1 :]:
            if not 40.0 / s <= yb - ya <= 250.0 / s:
                continue
            if ya > y0c + tol or yb < y1c - tol:  # must contain the pieces
                continue
            # the cell is aspirated on the pipette's axis
            offset_um = abs(0.5 * (ya + yb) - cy) * s
            if offset_um > 12.0:
                continue
            depth = (1.0 - prof[ya]) + (1.0 - prof[yb])
            score = depth - 0.002 * offset_um
            if depth > 6 * noise and (best is None or score > best[0]):
                best = (score, int(ya), int(yb))
    if best is None:
        raise DetectionError(
            "holding pipette not found: no pair of dark walls 40-250 µm apart, centred on the"
            " cell, at the left border"
        )
    y0 = _parabola_peak(prof, best[1])
    y1 = _parabola_peak(prof, best[2])
    if y1 - y0 < 30.0 / s:
        raise DetectionError("holding pipette not found: its walls are too close together")
    # the tip face, on the column profile through the glass walls
    axis, half = 0.5 * (y0 + y1), 0.5 * (y1 - y0)
    rows = np.r_[
        int(axis - 0.85 * half) : int(axis - 0.45 * half),
        int(axis + 0.45 * half) : int(axis + 0.85 * half),
    ]
    rows = rows[(rows >= 0) & (rows < h)]
    x_end = min(w, int(cx))
    colp = cv2.GaussianBlur(n[rows, :x_end], (0, 0), 1.0).mean(axis=0)
    wall = float(np.median(colp[int(0.1 * x_crop) : int(0.5 * x_crop) + 1]))
    # the background level next to the pipette, above and below it
    bg_rows = np.r_[
        max(0, int(y0 - 30.0 / s)) : max(0, int(y0 - 5.0 / s)),
        int(y1 + 5.0 / s) : min(h, int(y1 + 30.0 / s)),
    ]
    bg = float(np.median(crop[bg_rows, : int(0.5 * x_crop) + 1])) if len(bg_rows) else 1.0
    mid = 0.5 * (wall + bg)
    start = int(0.5 * x_crop)
    above = np.nonzero(colp[start:] > mid)[0] if wall < mid else np.array([], dtype=int)
    if len(above) == 0:
        raise DetectionError("holding pipette not found: its tip face is not visible")
    x_cross = start + int(above[0])
    lo = max(start, x_cross - int(4.0 / s))
    seg = colp[lo : x_cross + 1]
    i = int(np.argmin(seg))
    x1 = lo + _parabola_peak(seg, i) if seg[i] < wall - 0.3 * (bg - wall) else float(x_cross)
    return HoldingPipette(bbox_px=(0.0, float(y0), float(x1), float(y1)))


# --------------------------------------------------------------------------------------------
# step 3: injection pipette


def detect_injection_pipette(
    image: NDArray[Any],
    um_per_px: float,
    *,
    diameter_range_um: tuple[float, float] = (8.0, 40.0),
) -> InjectionPipette:
    """Find the injection pipette entering from the right border and its tip (step 3).

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Bright-field micrograph.
    um_per_px : float
        Scale [µm / px].
    diameter_range_um : tuple of float, default (8, 40)
        Accepted outer diameter [µm].

    Returns
    -------
    InjectionPipette

    Raises
    ------
    DetectionError
        If no pair of pipette walls is found at the right border or the bevel cannot be fitted.
    """
    _check_scale(um_per_px)
    n = normalise_illumination(as_gray(image), um_per_px)
    return _injection(n, um_per_px, diameter_range_um)


def _injection(
    n: NDArray[np.float32], s: float, diameter_range_um: tuple[float, float]
) -> InjectionPipette:
    _h, w = n.shape
    sigma = _noise_sigma(n)
    k = max(4, int(10.0 / s))
    strip = n[:, w - k - 2 : w - 2]
    prof = cv2.GaussianBlur(strip.mean(axis=1).reshape(-1, 1), (1, 0), 0.8).ravel()
    d_lo, d_hi = diameter_range_um[0] / s, diameter_range_um[1] / s
    # local background of the profile: a running median longer than any pipette
    mwin = int(2 * d_hi) | 1
    pad = np.pad(prof, mwin // 2, mode="edge")
    base_y = np.median(np.lib.stride_tricks.sliding_window_view(pad, mwin), axis=1)
    noise = sigma / math.sqrt(k)
    dips = base_y - prof
    minima = [
        int(i + 1)
        for i in np.nonzero(
            (prof[1:-1] < prof[:-2])
            & (prof[1:-1] <= prof[2:])
            & (dips[1:-1] > max(6 * noise, 0.03))
        )[0]
    ]
    best: tuple[float, int, int] | None = None
    for i, yt in enumerate(minima):
        for yb in minima[i + 1 :]:
            sep = yb - yt
            if not d_lo <= sep <= d_hi:
                continue
            inner = prof[yt + 1 : yb]
            # the glass between the walls must be brighter than the walls themselves
            if inner.max() < max(prof[yt], prof[yb]) + 3 * noise:
                continue
            score = dips[yt] + dips[yb] - 0.5 * abs(dips[yt] - dips[yb])
            if best is None or score > best[0]:
                best = (score, yt, yb)
    if best is None:
        raise DetectionError(
            "injection pipette not found: no pair of dark pipette walls "
            f"{diameter_range_um[0]:g}-{diameter_range_um[1]:g} µm apart at the right border"
        )
    _, yt_i, yb_i = best
    y_top = _parabola_peak(prof, yt_i)
    y_bot = _parabola_peak(prof, yb_i)
    depth = float(min(dips[yt_i], dips[yb_i]))
    base = float(0.5 * (base_y[yt_i] + base_y[yb_i]))
    od = y_bot - y_top
    sm = cv2.GaussianBlur(n, (0, 0), 1.0)
    thr = base - 0.5 * depth
    gap = max(2, int(2.0 / s))

    def _wall_end(y: float) -> float:
        """Left end of a wall line: walk left from the border while the line is dark."""
        yi = round(y)
        row = sm[max(0, yi - 1) : yi + 2, :].mean(axis=0)
        x, last = w - k, w - k
        while x > 0:
            if row[x] < thr:
                last = x
            elif last - x > gap:
                break
            x -= 1
        return float(last)

    # The top wall ends at the upper-left vertex; the bottom wall may run into the cell when the
    # tip touches it, so the bevel is anchored at the top wall's end and its slope is the one
    # whose line passes through the most (and deepest) dark minima of the lumen rows.
    end_t = _wall_end(y_top)
    rows_y, rows_x, rows_d = [], [], []
    for y in range(math.ceil(y_top + 0.3 * od), int(y_bot - 0.3 * od) + 1):
        row = sm[max(0, y - 1) : y + 2, :].mean(axis=0)
        lo = max(1, int(end_t - 1.6 * od))
        hi = min(w - 2, int(end_t + 0.3 * od) + 1)
        seg = row[lo - 1 : hi + 2]
        j = np.nonzero((seg[1:-1] <= seg[:-2]) & (seg[1:-1] <= seg[2:]) & (seg[1:-1] < thr))[0]
        for jj in j:
            rows_y.append(float(y))
            rows_x.append(lo + jj + _parabola_peak(seg, int(jj) + 1) - (jj + 1))
            rows_d.append(base - float(seg[jj + 1]))
    if len(rows_y) < 3:
        raise DetectionError("injection pipette not found: its bevel is not visible")
    yv, xv, dv = np.asarray(rows_y), np.asarray(rows_x), np.asarray(rows_d)
    best_score, best_slope = -1.0, 0.0
    for slope in np.linspace(-0.1, 1.6, 86):
        pred = end_t - slope * (yv - y_top)
        near = np.abs(xv - pred) < 1.5
        score = float(dv[near].sum())
        if score > best_score:
            best_score, best_slope = score, float(slope)
    pred = end_t - best_slope * (yv - y_top)
    keep = np.abs(xv - pred) < 2.0
    if keep.sum() < 3:
        raise DetectionError("injection pipette not found: its bevel is not visible")
    yv, xv = yv[keep], xv[keep]
    coef = np.polyfit(y_bot - yv, xv, 1) if np.ptp(yv) > 2 else np.array([best_slope, 0.0])
    if np.ptp(yv) <= 2:
        coef[1] = end_t - best_slope * od
    slope, tip_x = float(coef[0]), float(coef[1])
    upper_x = tip_x + slope * od
    if not -0.2 <= slope <= 3.0:
        raise DetectionError("injection pipette not found: its end does not look like a bevel")
    if w - tip_x < 1.2 * od:
        raise DetectionError(
            "injection pipette not found: the candidate at the right border is too short"
        )
    return InjectionPipette(
        tip_px=(tip_x, float(y_bot)),
        upper_left_px=(float(upper_x), float(y_top)),
        outer_diameter_px=float(od),
    )


def _injection_mask(
    shape: tuple[int, int], inj: InjectionPipette, margin_px: float
) -> NDArray[np.bool_]:
    """Pixels covered by the injection pipette (trapezoid to the right border) plus a margin."""
    _h, w = shape
    tx, ty = inj.tip_px
    ux, uy = inj.upper_left_px
    poly = np.array(
        [
            [tx - margin_px * 1.5, ty + margin_px],
            [ux - margin_px * 1.5, uy - margin_px],
            [w + 10, uy - margin_px],
            [w + 10, ty + margin_px],
        ],
        dtype=np.float64,
    )
    m = np.zeros(shape, dtype=np.uint8)
    cv2.fillPoly(m, [np.round(poly * 16).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=4)
    return m.astype(bool)


# --------------------------------------------------------------------------------------------
# step 4: zona pellucida


def detect_zona(
    image: NDArray[Any],
    um_per_px: float,
    cytoplasm: Cytoplasm,
    holding: HoldingPipette | None = None,
    injection: InjectionPipette | None = None,
    *,
    method: str = ZONA_METHODS[0],
    semi_axis_range_um: tuple[float, float] = ZONA_SEMI_AXIS_UM,
) -> Zona:
    """Find the outer edge of the zona pellucida and fit an ellipse (step 4).

    Two methods find the edge points, in a ring 3-40 µm outside the cytoplasm; both fit the
    ellipse with outlier rejection and check it against the same range of semi-axes:

    * ``"canny"`` (default), the paper's method, Fig. 3(j)-(m): ``cv2.Canny`` on the
      illumination-normalised image blurred with σ = 1 px. Its high threshold is Otsu's
      threshold of the gradient magnitudes in the ring, but at least 5 noise standard
      deviations of a gradient component (from the image's noise level), the low one half of
      it, at least 2; only edges rising away from the cytoplasm are kept (the outer edge of the
      zona is the step from its dark outer line to the brighter medium). The cytoplasm (a disc
      3 µm larger) and the holding pipette's rectangle (3 µm larger) are subtracted, the
      injection pipette is removed with its quadrilateral of step 3, dilated by 3 µm, and the
      edge is closed with a disc of 2 µm radius. The area filter keeps the components that run
      along the cell for at least 10°; the outermost pixel of those in every direction about the
      cytoplasm centre (the outer contour) goes to ``cv2.fitEllipse``, and the ellipse must
      enclose the cytoplasm;
    * ``"radial"``: the rising edge (non-maximum suppressed gradient) along 360 rays outward
      of the cytoplasm, with the cytoplasm disc and both pipettes removed; the centre of the
      dark outer line just inside the outermost edge of every ray.

    ``"canny"`` is the default because it is the more accurate of the two on the benchmark
    (``benchmarks/calibration_accuracy.py --n 200 --seed 2024``, ``BENCHMARKS.md``): median
    semi-axis errors of 0.9 % against 1.3-1.4 % for ``"radial"`` (90th percentile 1.1 %
    against 1.9 %), also with the injection pipette touching the cell, and a centre within
    0.04 µm against 0.3 µm (90th percentiles); both meet the 3 % goal, at the same speed.
    Both errors are mostly a bias: the radial method finds the dark outer line's minimum,
    which the bright halo outside it pulls inward; Canny marks the line's outer flank, about a
    pixel outside its centre.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Bright-field micrograph.
    um_per_px : float
        Scale [µm / px].
    cytoplasm : Cytoplasm
        Result of step 1: the search runs outward from its edge.
    holding, injection : HoldingPipette or InjectionPipette, optional
        Results of steps 2 and 3; their pixels are removed from the edge map.
    method : {"canny", "radial"}, default "canny"
        How the edge points are found (see above).
    semi_axis_range_um : tuple of float, default :data:`ZONA_SEMI_AXIS_UM`
        Accepted semi-axes of the fitted ellipse [µm].

    Returns
    -------
    Zona

    Raises
    ------
    DetectionError
        If too few edge points are found or the fitted ellipse is implausible.
    ValueError
        If ``method`` is not one of :data:`ZONA_METHODS`.
    """
    _check_scale(um_per_px)
    _check_zona_method(method)
    n = normalise_illumination(as_gray(image), um_per_px)
    return _zona(n, um_per_px, cytoplasm, holding, injection, semi_axis_range_um, method=method)


def _check_zona_method(method: str) -> None:
    """Raise a one-line ``ValueError`` unless ``method`` is one of :data:`ZONA_METHODS`."""
    if method not in ZONA_METHODS:
        raise ValueError(
            f"zona method {method!r}: expected one of {', '.join(map(repr, ZONA_METHODS))}"
        )


def _zona(
    n: NDArray[np.float32],
    s: float,
    cyto: Cytoplasm,
    holding: HoldingPipette | None,
    injection: InjectionPipette | None,
    semi_axis_range_um: tuple[float, float] = ZONA_SEMI_AXIS_UM,
    *,
    method: str = ZONA_METHODS[0],
) -> Zona:
    _check_zona_method(method)
    if method == "canny":
        return _zona_canny(n, s, cyto, holding, injection, semi_axis_range_um)
    return _zona_radial(n, s, cyto, holding, injection, semi_axis_range_um)


def _zona_radial(
    n: NDArray[np.float32],
    s: float,
    cyto: Cytoplasm,
    holding: HoldingPipette | None,
    injection: InjectionPipette | None,
    semi_axis_range_um: tuple[float, float],
) -> Zona:
    h, w = n.shape
    cx, cy = cyto.center_px
    r_c = cyto.radius_px
    r_min, r_max = (r_c + d_um / s for d_um in ZONA_RING_UM)
    n_theta = 360
    n_r = math.ceil(r_max)
    sm = cv2.GaussianBlur(n, (0, 0), 0.7)
    polar = cv2.warpPolar(
        sm, (n_r, n_theta), (cx, cy), float(n_r), cv2.WARP_POLAR_LINEAR | cv2.INTER_LINEAR
    )
    # smooth across neighbouring rays (about 3.5 px apart at the zona) and along the ray
    wrap = np.vstack([polar[-4:], polar, polar[:4]])
    polar = cv2.GaussianBlur(wrap, (0, 0), sigmaX=0.8, sigmaY=1.2)[4:-4]
    grad = np.zeros_like(polar)
    grad[:, 1:-1] = 0.5 * (polar[:, 2:] - polar[:, :-2])
    # validity: inside the image and outside the pipettes
    theta = np.arange(n_theta) * (2 * math.pi / n_theta)
    rr = np.arange(n_r, dtype=np.float64)
    px = cx + rr[None, :] * np.cos(theta)[:, None]
    py = cy + rr[None, :] * np.sin(theta)[:, None]
    bad = (px < 1) | (px > w - 2) | (py < 1) | (py > h - 2)
    margin = 3.0 / s
    if holding is not None:
        _x0, y0, x1, y1 = holding.bbox_px
        bad |= (px <= x1 + margin) & (py >= y0 - margin) & (py <= y1 + margin)
    if injection is not None:
        m = _injection_mask((h, w), injection, margin)
        ix = np.clip(np.round(px).astype(int), 0, w - 1)
        iy = np.clip(np.round(py).astype(int), 0, h - 1)
        bad |= m[iy, ix]
    i0, i1 = int(r_min), min(n_r - 2, int(r_max))
    g = grad[:, i0:i1]
    nms = (g > 0) & (g >= np.roll(g, 1, axis=1)) & (g >= np.roll(g, -1, axis=1))
    strength = np.where(nms, g, 0.0)
    ray_bad = bad[:, i0:i1].any(axis=1)
    peak = strength.max(axis=1)
    good_peaks = peak[~ray_bad]
    if len(good_peaks) < 30:
        raise DetectionError("zona pellucida not found: the pipettes hide most of its edge")
    gw = grad[:, i0:i1][~ray_bad]
    noise_g = 1.4826 * float(np.median(np.abs(gw - np.median(gw))))
    thr = max(0.35 * float(np.median(good_peaks)), 3.0 * noise_g)
    xs, ys = [], []
    line_win = max(2, int(3.0 / s))
    for k in range(n_theta):
        if ray_bad[k]:
            continue
        idx = np.nonzero(strength[k] > thr)[0]
        if len(idx) == 0:
            continue
        j = i0 + int(idx[-1])
        # centre of the dark edge line just inside the outermost rise
        lo = max(i0, j - line_win)
        seg = polar[k, lo : j + 1]
        m = int(np.argmin(seg))
        r_edge = lo + _parabola_peak(seg, m) if 0 < m < len(seg) - 1 else float(j) - 0.5
        xs.append(cx + r_edge * math.cos(theta[k]))
        ys.append(cy + r_edge * math.sin(theta[k]))
    if len(xs) < 30:
        raise DetectionError(
            f"zona pellucida not found: only {len(xs)} edge points outside the cytoplasm"
        )
    pts = np.column_stack([xs, ys]).astype(np.float32)
    return _fit_zona(pts, s, semi_axis_range_um)


def _gradient_noise_gain(sigma_px: float) -> float:
    """Standard deviation of a 3x3 Sobel derivative of unit white noise blurred with ``sigma_px``.

    The root sum of squares of the combined (Gaussian then Sobel) kernel, so that the Canny
    thresholds can be set in units of the gradient's noise.
    """
    k = 2 * math.ceil(4 * sigma_px) + 7
    delta = np.zeros((k, k), np.float32)
    delta[k // 2, k // 2] = 1.0
    kern = cv2.Sobel(cv2.GaussianBlur(delta, (0, 0), sigma_px), cv2.CV_32F, 1, 0, ksize=3)
    return float(np.sqrt(np.sum(np.square(kern, dtype=np.float64))))


def _bilinear(img: NDArray[np.float32], x: NDArray[Any], y: NDArray[Any]) -> NDArray[np.float32]:
    """Bilinear samples of an image at points (x, y) [px] (border pixels repeated)."""
    mx = np.asarray(x, np.float32).reshape(1, -1)
    my = np.asarray(y, np.float32).reshape(1, -1)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()


def _zona_canny(
    n: NDArray[np.float32],
    s: float,
    cyto: Cytoplasm,
    holding: HoldingPipette | None,
    injection: InjectionPipette | None,
    semi_axis_range_um: tuple[float, float],
) -> Zona:
    # The paper's step 4, Fig. 3(j)-(m), on a crop around the cell (speed): the zona's outer
    # edge lies 3-40 µm outside the cytoplasm, the same search ring as the radial method.
    h, w = n.shape
    cx, cy = cyto.center_px
    r_c = cyto.radius_px
    r_in, r_out = (r_c + d_um / s for d_um in ZONA_RING_UM)
    pad = 4
    x0, x1 = max(0, int(cx - r_out) - pad), min(w, math.ceil(cx + r_out) + pad + 1)
    y0, y1 = max(0, int(cy - r_out) - pad), min(h, math.ceil(cy + r_out) + pad + 1)
    crop = n[y0:y1, x0:x1]
    ch, cw = crop.shape
    if ch < 16 or cw < 16:
        raise DetectionError("zona pellucida not found: the cytoplasm is outside the image")
    ccx, ccy = cx - x0, cy - y0
    # Canny on the float image: our own Sobel derivatives (no 8-bit rounding) of the lightly
    # blurred image, scaled so that the background is 1000
    blur = 1.0
    sm = cv2.GaussianBlur(crop, (0, 0), blur) * 1000.0
    dxf = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3)
    dyf = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)
    xx = np.arange(cw, dtype=np.float32)[None, :] - np.float32(ccx)
    yy = np.arange(ch, dtype=np.float32)[:, None] - np.float32(ccy)
    rr = np.sqrt(xx * xx + yy * yy)
    # subtract the cytoplasm (a disc 3 µm larger), everything beyond the search ring and the
    # image border (where the derivatives see a replicated border)
    bad = (rr <= r_in) | (rr >= r_out)
    bad[:1, :] |= y0 == 0
    bad[-1:, :] |= y1 == h
    bad[:, :1] |= x0 == 0
    bad[:, -1:] |= x1 == w
    margin = 3.0 / s
    if holding is not None:  # subtract the holding pipette's rectangle, 3 µm larger
        _hx0, hy0, hx1, hy1 = holding.bbox_px
        bad |= (
            (np.arange(cw)[None, :] + x0 <= hx1 + margin)
            & (np.arange(ch)[:, None] + y0 >= hy0 - margin)
            & (np.arange(ch)[:, None] + y0 <= hy1 + margin)
        )
    if injection is not None:  # remove the injection pipette: its region of step 3, dilated
        bad |= _injection_mask((h, w), injection, margin)[y0:y1, x0:x1]
    # thresholds from the image: the high one is Otsu's threshold of the gradient magnitudes in
    # the search ring (edges against texture and background), but at least 5 noise standard
    # deviations of a gradient component; the low one is half of it, at least 2 noise sigmas
    mag = np.sqrt(dxf * dxf + dyf * dyf)
    ring_mag = mag[~bad]
    if ring_mag.size < 100:
        raise DetectionError("zona pellucida not found: the pipettes hide most of its edge")
    sigma_g = _gradient_noise_gain(blur) * _noise_sigma(crop) * 1000.0
    top = float(ring_mag.max()) + 1e-6
    u8 = np.clip(ring_mag * (255.0 / top), 0, 255).astype(np.uint8).reshape(-1, 1)
    otsu, _ = cv2.threshold(u8, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    hi = max(float(otsu) * top / 255.0, 5.0 * sigma_g)
    lo = max(0.5 * hi, 2.0 * sigma_g)
    dx = np.clip(np.rint(dxf), -32767, 32767).astype(np.int16)
    dy = np.clip(np.rint(dyf), -32767, 32767).astype(np.int16)
    edges = cv2.Canny(dx, dy, lo, hi, L2gradient=True) > 0
    # the outer edge of the zona is the rise from its dark outer line to the bright medium:
    # keep the edges whose gradient points away from the cytoplasm (as the radial method)
    edges &= (dxf * xx + dyf * yy) > 0
    edges &= ~bad
    # close the zona's edge (gaps of up to 4 µm) with a disc of 2 µm radius
    r_close = max(1, round(2.0 / s))
    se = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_close + 1,) * 2)
    closed = cv2.morphologyEx(edges.astype(np.uint8), cv2.MORPH_CLOSE, se)
    closed[bad] = 0
    # area filter: components that run along the cell for at least 10° (texture, dust and
    # noise are shorter) and have at least as many pixels as such an arc is long
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    ys, xs = np.nonzero(labels)
    if len(xs) == 0:
        raise DetectionError("zona pellucida not found: no edge outside the cytoplasm")
    lab = labels[ys, xs]
    n_bins = 720
    ang = np.arctan2(ys - ccy, xs - ccx)
    bins = (np.floor((ang + math.pi) * (n_bins / (2 * math.pi))).astype(np.int64)) % n_bins
    span = np.bincount(np.unique(lab.astype(np.int64) * n_bins + bins) // n_bins, minlength=n_lab)
    min_span = n_bins * 10 // 360
    min_area = math.radians(10.0) * r_in
    ok = (span >= min_span) & (stats[:, cv2.CC_STAT_AREA] >= min_area)
    ok[0] = False
    sel = ok[lab]
    # the outer contour: the outermost pixel of the kept components in every direction, except
    # along the cuts of the subtracted regions (those are not the zona's edge)
    near_cut = cv2.dilate(bad.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    sel &= ~near_cut[ys, xs]
    xs, ys, bins = xs[sel], ys[sel], bins[sel]
    if len(xs) < 30:
        raise DetectionError(
            "zona pellucida not found: no edge outside the cytoplasm runs 10° along the cell"
        )
    r = rr[ys, xs]
    order = np.lexsort((-r, bins))
    first = np.r_[True, bins[order][1:] != bins[order][:-1]]
    outer = order[first]
    if len(outer) < 30:
        raise DetectionError(
            f"zona pellucida not found: only {len(outer)} edge points outside the cytoplasm"
        )
    # sub-pixel position of each edge point: the gradient-magnitude peak along the gradient
    # (a parabola through the magnitudes one pixel before and after it)
    px, py = xs[outer].astype(np.float32), ys[outer].astype(np.float32)
    gx, gy = dxf[ys[outer], xs[outer]], dyf[ys[outer], xs[outer]]
    gn = np.maximum(np.hypot(gx, gy), 1e-6)
    ux, uy = gx / gn, gy / gn
    m0 = mag[ys[outer], xs[outer]]
    mm = _bilinear(mag, px - ux, py - uy)
    mp = _bilinear(mag, px + ux, py + uy)
    den = mm - 2.0 * m0 + mp
    off = np.where(den < 0, 0.5 * (mm - mp) / np.where(den < 0, den, -1.0), 0.0)
    off = np.clip(off, -0.5, 0.5)
    pts = np.column_stack([px + off * ux + x0, py + off * uy + y0]).astype(np.float32)
    zona = _fit_zona(pts, s, semi_axis_range_um)
    # plausibility: the zona encloses the cytoplasm
    t = np.linspace(0.0, 2 * math.pi, 36, endpoint=False)
    px, py = cx + r_c * np.cos(t), cy + r_c * np.sin(t)
    ex, ey = zona.center_px
    d = np.hypot(px - ex, py - ey)
    if np.any(d > zona.radius_px(np.arctan2(-(py - ey), px - ex))):
        raise DetectionError(
            "zona pellucida not found: the fitted ellipse does not enclose the cytoplasm"
        )
    return zona


def _fit_zona(pts: NDArray[np.float32], s: float, semi_axis_range_um: tuple[float, float]) -> Zona:
    """Ellipse through edge points with outlier rejection, checked against the area range."""
    keep = np.ones(len(pts), dtype=bool)
    ell = cv2.fitEllipse(pts)
    for _ in range(5):
        ell = cv2.fitEllipse(pts[keep])
        res = _ellipse_residual(pts, ell)
        mad = 1.4826 * float(np.median(np.abs(res[keep]))) + 0.3
        new = np.abs(res) < 3.0 * mad
        if new.sum() < 20 or (new == keep).all():
            break
        keep = new
    (ex, ey), (d1, d2), ang = ell
    a_px, b_px = 0.5 * max(d1, d2), 0.5 * min(d1, d2)
    lo_um, hi_um = semi_axis_range_um
    if not (lo_um / s <= b_px and a_px <= hi_um / s and a_px <= 1.5 * b_px):
        raise DetectionError(
            f"zona pellucida not found: the fitted ellipse ({2 * a_px * s:.0f} x "
            f"{2 * b_px * s:.0f} µm) is outside the accepted {2 * lo_um:g}-{2 * hi_um:g} µm"
        )
    # cv2 angle: rotation of the first axis (d1) from +x toward +y (image, y down)
    major_img = ang if d1 >= d2 else ang + 90.0
    angle_w = -major_img
    angle_w = (angle_w + 90.0) % 180.0 - 90.0
    if angle_w == -90.0:
        angle_w = 90.0
    return Zona(
        center_px=(float(ex), float(ey)),
        axes_px=(float(a_px), float(b_px)),
        angle_deg=float(angle_w),
        n_points=int(keep.sum()),
    )


def _ellipse_residual(pts: NDArray[np.float32], ell: Any) -> NDArray[np.float64]:
    """Approximate signed distance [px] of points to a cv2 ellipse."""
    (ex, ey), (d1, d2), ang = ell
    a, b = max(d1 / 2, 1e-6), max(d2 / 2, 1e-6)
    t = math.radians(ang)
    x = pts[:, 0] - ex
    y = pts[:, 1] - ey
    xr = x * math.cos(t) + y * math.sin(t)
    yr = -x * math.sin(t) + y * math.cos(t)
    rho = np.sqrt((xr / a) ** 2 + (yr / b) ** 2)
    r = np.hypot(xr, yr)
    return (1.0 - 1.0 / np.maximum(rho, 1e-9)) * r


def status_line(status: Mapping[str, str]) -> str:
    """One line summarising a per-step status mapping (``step: ok`` or the error)."""
    return "; ".join(f"{k}: {v}" for k, v in status.items())
