"""Holding and injection pipettes in real micrographs.

Both detectors take the whole grey image, its scale and the cell (cytoplasm, zona) found
before, and work at about 1 µm / px. They report "not found" (:class:`DetectionError`) unless
the evidence clears a confidence threshold: many micrographs show no pipette at all.

* The holding pipette enters from the left border and holds the cell aspirated at its tip face,
  so its glass lies left of the zona, around the cell's height. It is found from the row profile
  of a strip along the left border: thick glass gives a band 40-170 µm tall of strong, sharp
  contrast (bright and dark walls, lumen) where plain medium, a blurred object or the zona give
  little. The tip face is where the glass ends in the column profile of that band, searched
  next to the zona's left edge.
* The injection needle enters from the right border: a thin, straight line (4-20 µm) within
  ±20° of the horizontal. Its ridge response, against that of the rays beside it, is summed
  along straight rays from the right border; the sum of the best ray peaks at the tip, or at the
  heel of a bevel, when a parallel wall reaches farther left (then that wall's end is the tip).
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import (
    Cytoplasm,
    DetectionError,
    Expected,
    HoldingPipette,
    InjectionPipette,
    Zona,
)

__all__ = ["find_holding_pipette", "find_injection_pipette"]

_WORK_UM_PER_PX = 1.0
"""Working scale of both detectors [µm / px]."""
_FRAME_UM = 2.0
"""Border strip skipped for figure frames and edge artefacts [µm]."""
_HOLD_HALF_UM = (20.0, 85.0)
"""Accepted half-height of the holding pipette's glass band [µm]."""
_HOLD_AXIS_UM = 25.0
"""Largest offset of the holding pipette's axis from the cell's height [µm]."""
_HOLD_MIN_SCORE = 0.5
_NEEDLE_MIN_SCORE = 0.5


def _downsample(gray: NDArray[np.float32], um_per_px: float) -> tuple[NDArray[np.float32], int]:
    """Grey image at about :data:`_WORK_UM_PER_PX` (integer factor) and that factor."""
    k = max(1, int(_WORK_UM_PER_PX / um_per_px))
    if k == 1:
        return np.asarray(gray, np.float32), 1
    h, w = gray.shape
    small = cv2.resize(gray, (w // k, h // k), interpolation=cv2.INTER_AREA)
    return small.astype(np.float32), k


def _cell(cyto: Cytoplasm, zona: Zona | None, k: int) -> tuple[float, float, float, float]:
    """Zona centre, horizontal half-width and vertical half-height at the working scale [px]."""
    if zona is None:
        r = 1.25 * cyto.radius_px
        return cyto.center_px[0] / k, cyto.center_px[1] / k, r / k, r / k
    cx, cy = zona.center_px
    return (
        cx / k,
        cy / k,
        float(zona.radius_px(math.pi)) / k,
        float(zona.radius_px(0.5 * math.pi)) / k,
    )


def _inside_zona(
    shape: tuple[int, int],
    cell: tuple[float, float, float, float],
    zona: Zona | None,
    k: int,
    grow: float,
) -> NDArray[np.bool_]:
    """Pixels inside the zona (an ellipse, or the cytoplasm-based circle) grown by ``grow`` px."""
    h, w = shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    dx, dy = xs - cell[0], ys - cell[1]
    if zona is None:
        return np.hypot(dx, dy) < cell[2] + grow
    t = math.radians(zona.angle_deg)
    u = dx * math.cos(t) - dy * math.sin(t)
    v = dx * math.sin(t) + dy * math.cos(t)
    a, b = zona.axes_px[0] / k + grow, zona.axes_px[1] / k + grow
    return (u / a) ** 2 + (v / b) ** 2 < 1.0


# ------------------------------------------------------------------------------ holding pipette
def find_holding_pipette(
    gray: NDArray[np.float32], um_per_px: float, cyto: Cytoplasm, zona: Zona | None
) -> HoldingPipette:
    """Find the holding pipette that enters from the left border and holds the cell.

    Parameters
    ----------
    gray : ndarray, shape (H, W), float32
        The whole image, grey levels in [0, 255].
    um_per_px : float
        Scale [µm / px].
    cyto : Cytoplasm
        The cytoplasm (its height sets the pipette's axis when ``zona`` is None).
    zona : Zona or None
        The zona's outer edge; the tip face is searched next to its left edge.

    Returns
    -------
    HoldingPipette
        ``bbox_px = (0, top, tip face, bottom)`` and ``score`` in [0, 1].

    Raises
    ------
    DetectionError
        If no band of glass touches the left border at the cell's height, or its evidence is
        below the confidence threshold.
    """
    g, k = _downsample(gray, um_per_px)
    s = um_per_px * k
    sm = cv2.GaussianBlur(g, (0, 0), max(0.6, 1.0 / s))
    cell = _cell(cyto, zona, k)
    inside = _inside_zona(g.shape, cell, zona, k, 1.0 / s)
    band, _, bg = _holding_band(sm, s, cell, inside)
    y0, y1, score = band
    if score < _HOLD_MIN_SCORE:
        raise DetectionError(
            f"holding pipette not found: the glass evidence at the left border is weak "
            f"(score {score:.2f})"
        )
    x1 = _holding_face(sm, s, cell, inside, (y0, y1), bg)
    return HoldingPipette(bbox_px=(0.0, y0 * k, x1 * k, y1 * k), score=score)


def _holding_band(
    sm: NDArray[np.float32],
    s: float,
    cell: tuple[float, float, float, float],
    inside: NDArray[np.bool_],
) -> tuple[tuple[float, float, float], NDArray[np.float64], float]:
    """Glass band (top, bottom, score) in the row profile of the left-border strip."""
    h, w = sm.shape
    cx, cy, hw, _ = cell
    # strip: from past the frame to just left of the zona (at most 40 µm wide)
    xa = math.ceil(_FRAME_UM / s) + 1
    xb = int(max(xa + 4.0 / s, min(cx - hw - 2.0 / s, xa + 40.0 / s)))
    strip = np.where(inside[:, xa : xb + 1], np.nan, sm[:, xa : xb + 1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # rows wholly inside the zona
        prof = np.nanmedian(strip, axis=1)
    bg = float(
        np.nanmedian(
            sm[:, xa : min(w, xa + int(80.0 / s))][~inside[:, xa : min(w, xa + int(80.0 / s))]]
        )
    )
    bg = max(bg, 1.0)
    # rows of strong deviation from the medium, grouped across the lumen (gaps <= 45 µm)
    dev = np.abs(np.nan_to_num(prof, nan=bg) - bg) / bg
    strong = dev > 0.08
    lo, hi = (
        int(max(0, cy - (_HOLD_AXIS_UM + _HOLD_HALF_UM[1]) / s)),
        int(min(h, cy + (_HOLD_AXIS_UM + _HOLD_HALF_UM[1]) / s)),
    )
    rows = np.nonzero(strong[lo:hi])[0] + lo
    if len(rows) == 0:
        return (0.0, 0.0, 0.0), prof, bg
    groups = np.split(rows, np.nonzero(np.diff(rows) > 45.0 / s)[0] + 1)
    best = max(groups, key=lambda r: dev[r].sum() - 0.02 * abs(0.5 * (r[0] + r[-1]) - cy) / s)
    y0 = float(max(best[0], cy - _HOLD_HALF_UM[1] / s))
    y1 = float(min(best[-1], cy + _HOLD_HALF_UM[1] / s))
    half_um, off_um = 0.5 * (y1 - y0) * s, abs(0.5 * (y0 + y1) - cy) * s
    # evidence: contrast range and sharpness inside the band; shape: height, centring
    seg = np.nan_to_num(prof[best[0] : best[-1] + 1], nan=bg)
    rng_c = (seg.max() - seg.min()) / bg
    sharp = float(np.abs(np.diff(seg)).max() / bg / s) if len(seg) > 1 else 0.0
    ok = _HOLD_HALF_UM[0] <= half_um <= _HOLD_HALF_UM[1] and off_um <= _HOLD_AXIS_UM
    score = float(np.clip(rng_c / 0.35, 0, 1) * np.clip(sharp / 0.2, 0, 1)) if ok else 0.0
    return (y0, y1, score), prof, bg


def _holding_face(
    sm: NDArray[np.float32],
    s: float,
    cell: tuple[float, float, float, float],
    inside: NDArray[np.bool_],
    band: tuple[float, float],
    bg: float,
) -> float:
    """Tip face: where the glass's column activity ends near the zona's left edge [px]."""
    _, w = sm.shape
    cx, _, hw, _ = cell
    x_zl = cx - hw
    xa = math.ceil(_FRAME_UM / s) + 1
    x_hi = int(min(w - 1, x_zl + 10.0 / s))
    rows = slice(int(band[0]), int(band[1]) + 1)
    act = np.abs(sm[rows, xa : x_hi + 1] - bg) / bg
    act = np.where(inside[rows, xa : x_hi + 1], np.nan, act)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # columns wholly inside the zona
        col = np.nanpercentile(act, 75, axis=0)
    col = np.nan_to_num(col, nan=0.0)
    glass = float(np.max(col[: max(1, int(min(len(col), (x_zl - xa) + 1)))]))
    above = np.nonzero(col > 0.5 * glass)[0]
    face = xa + float(above[-1]) if len(above) else x_zl
    return float(np.clip(face, x_zl - 15.0 / s, x_zl + 8.0 / s))


# ---------------------------------------------------------------------------- injection needle
_NEEDLE_ANGLES_DEG = np.arange(-20.0, 20.01, 2.0)
"""Candidate directions of the needle's shank (world, from +x) [deg]."""
_NEEDLE_SIGMAS_UM = (1.0, 2.0)
"""Scales of the ridge filter: needles 2-8 µm wide [µm]."""
_NEEDLE_SIDE_UM = 4.0
"""The ridge is compared with the rays this far above and below it [µm]."""
_NEEDLE_LEVEL = 1.5
"""Contrast (robust standard deviations of the ridge response) a ray must keep to grow."""
_NEEDLE_MIN_LENGTH_UM = 45.0
"""Below this evidence (µm of ray at the contrast level) no needle is reported."""
_NEEDLE_MAX_UM = 22.0
"""Widest needle: the farthest apart its two walls can be [µm]."""
_NEEDLE_MIN_NEAR_UM = 10.0
"""The least evidence of a needle where a tracker expects it, even at the right border [µm]."""
_TYPICAL_NEEDLE_UM = 6.0
"""Outer diameter assumed for a needle whose width is not known (an ICSI needle) [µm]."""
_AXIS_SHANK_UM = (4.0, 40.0)
"""The walls' cross profile is averaged over this stretch of shank behind the bevel's heel [µm]."""
_AXIS_MIN_SHANK_UM = 10.0
"""Least length of shank in the image for that profile [µm]."""
_AXIS_STEP_PX = 0.25
"""Sampling step of that profile across the shank [px]."""
_SHANK_FROM_UM = 5.0
"""The shank's contrast level is read from this far behind the coarse tip end [µm]: nearer, the
ridge filter's blur of the taper lowers it, and the half level is reached only past the
glass's end (a bias towards −x)."""
_SHANK_TO_UM = 40.0
"""... and up to this far [µm]: past how far beyond the glass a coarse end can lie."""
_POINT_AHEAD_PER_D = (0.3, 0.85)
"""How far ahead of its heel a bevel's point lies, per outer diameter: half-apex angles of
25-37° (the paper's set-up: 30°, 0.58)."""
_TIP_GAP_UM = 3.0
"""The glass ends where its contrast stays below half the shank's for this long [µm]."""


def find_injection_pipette(
    gray: NDArray[np.float32],
    um_per_px: float,
    cyto: Cytoplasm,
    zona: Zona | None,
    near: Expected | None = None,
) -> InjectionPipette:
    """Find the injection needle that enters from the right border and its tip.

    A needle is a thin straight ridge, bright or dark. The ridge response (the second derivative
    across near-horizontal lines at two scales, in robust standard deviations of the image's
    response) is compared with the rays 4 µm above and below, clipped, and summed along every
    straight ray from the right border after subtracting a level; the best ray's running sum peaks
    at the tip. The evidence is that peak: how many micrometres the ray keeps a clear ridge.

    Parameters
    ----------
    gray : ndarray, shape (H, W), float32
        The whole image, grey levels in [0, 255].
    um_per_px : float
        Scale [µm / px].
    cyto, zona : Cytoplasm, Zona or None
        The cytoplasm and the zona (unused; accepted for a uniform interface).
    near : Expected, optional
        Where a tracker expects the tip: only the band of rays that can end there is read, the
        tip must lie in the disc, a needle whose tip is close to the right border needs only
        half of the glass visible up to it (not the 45 µm of a needle found anywhere), and the
        tip is put where the needle's contrast falls to half (:func:`_tip_end`).

    Returns
    -------
    InjectionPipette
        ``tip_px`` (the leftmost point of the glass), ``upper_left_px`` (the other end of the
        bevel, from the typical 6 µm width), ``outer_diameter_px`` and ``score`` in [0, 1].

    Raises
    ------
    DetectionError
        If no straight ridge enters from the right border for long enough.
    """
    del cyto, zona
    h0, w0 = gray.shape
    f = um_per_px / _WORK_UM_PER_PX
    g = cv2.resize(
        gray, (max(16, round(w0 * f)), max(16, round(h0 * f))), interpolation=cv2.INTER_AREA
    )
    k = w0 / g.shape[1]
    s = um_per_px * k
    x0, y0, w = 0, 0, g.shape[1]
    if near is not None:
        near = near.scaled(k)
        g, x0, y0 = _needle_band(g, s, near)
    ridges = [_ridge(g, max(0.7, sig_um / s)) for sig_um in _NEEDLE_SIGMAS_UM]
    disc = None if near is None else (near.center_px[0] - x0, near.center_px[1] - y0,
                                      near.radius_um / s)  # fmt: skip
    evidence_um, tip_x, tip_y, ang, contrast = _best_ray(ridges, s, disc)
    if near is not None and contrast is not None:  # a tracked needle: the sub-pixel end
        end_x = _tip_end(contrast, tip_x, s)
        tip_y -= (end_x - tip_x) * math.tan(math.radians(ang))
        tip_x = end_x
    if near is not None and near.diameter_um is not None:  # a set-up's needle of known width
        tip_x, tip_y = _tip_on_outer_edge(ridges[0], s, (tip_x, tip_y), ang, near.diameter_um)
        tip_x, tip_y = _outline_point(g, s, (tip_x, tip_y), near.diameter_um)
    evidence_um, tip_x, tip_y = evidence_um * s, tip_x + x0, tip_y + y0
    min_um = _NEEDLE_MIN_LENGTH_UM
    if near is not None:  # half the glass visible from the tip to the border
        visible_um = (w - 1 - tip_x) * s
        min_um = min(_NEEDLE_MIN_LENGTH_UM, max(0.5 * visible_um, _NEEDLE_MIN_NEAR_UM))
    if evidence_um < min_um:
        raise DetectionError(
            "injection pipette not found: no straight thin line enters from the right border"
            f" ({max(evidence_um, 0.0):.0f} < {min_um:.0f} µm of clear ridge)"
        )
    if near is not None and math.dist((tip_x, tip_y), near.center_px) * s > near.radius_um:
        raise DetectionError(
            f"injection pipette not found within {near.radius_um:g} µm of where it was expected"
        )
    d_um = _TYPICAL_NEEDLE_UM if near is None or near.diameter_um is None else near.diameter_um
    d_px = d_um / s
    ux, uy = math.cos(math.radians(ang)), -math.sin(math.radians(ang))
    ul = (tip_x + d_px * ux + d_px * uy, tip_y + d_px * uy - d_px * ux)
    return InjectionPipette(
        tip_px=((tip_x + 0.5) * k - 0.5, (tip_y + 0.5) * k - 0.5),
        upper_left_px=((ul[0] + 0.5) * k - 0.5, (ul[1] + 0.5) * k - 0.5),
        outer_diameter_px=d_px * k,
        score=float(1.0 - math.exp(-evidence_um / _NEEDLE_MIN_LENGTH_UM)),
    )


def _tip_on_outer_edge(
    ridge: NDArray[np.float32], s: float, tip: tuple[float, float], ang_deg: float, d_um: float
) -> tuple[float, float]:
    """Move the tip across the shank onto the outer edge of its wall, for a known width.

    ``ridge`` is the ridge response at 1 µm (:func:`_ridge`, the finer of the search's scales).

    The ridge that the rays follow is a wall's brightest or darkest line, which lies inside the
    glass by an amount that depends on the glass and the illumination (1-4 µm). The needle's two
    walls look alike, so the midpoint of their ridges is its axis whatever that inset, and the
    outer edge of the tip's wall lies half the known diameter from the axis. Returns the tip
    unchanged when the other wall is not seen ``d_um`` - 9 to ``d_um`` + 1 µm across: at least
    30 % of the tip wall's contrast, or a fainter line (some illuminations show one wall
    only faintly) at four times the profile's median and three times the best on the
    opposite side.
    """
    a = math.radians(ang_deg)
    nx, ny = -math.sin(a), -math.cos(a)  # world "up" of the shank, in the image (y down)
    vs, prof = _cross_profile(ridge, s, tip, ang_deg, d_um)
    if prof is None:
        return tip
    step = _AXIS_STEP_PX
    i0 = int(np.argmin(np.abs(vs)))
    win = round(3.0 / s / step)
    iw = max(0, i0 - win) + int(np.argmax(prof[max(0, i0 - win) : i0 + win + 1]))
    peaks: list[tuple[float, int, int]] = []  # (strength, index, side) of each side's best
    for side in (1, -1):
        lo, hi = round((d_um - 9.0) / s / step), round((d_um + 1.0) / s / step)
        j = np.arange(iw + side * lo, iw + side * hi, side)
        j = j[(j >= 0) & (j < len(vs))]
        if j.size:
            k = int(j[np.argmax(prof[j])])
            peaks.append((float(prof[k]), k, side))
    if not peaks:
        return tip
    strength, k, side = max(peaks)
    opposite = min(peaks)[0] if len(peaks) == 2 else 0.0
    # the other wall: clear against the tip's wall, or faint (an illumination that shows one
    # wall) but well above the profile's floor and alone on its side
    clear = strength >= 0.3 * float(prof[iw])
    faint = strength >= 3.0 * opposite and strength >= 4.0 * float(np.median(prof))
    if not (clear or faint):
        return tip
    axis_v = 0.5 * (vs[iw] + vs[k])
    edge_v = float(axis_v - side * 0.5 * d_um / s)
    return tip[0] + edge_v * nx, tip[1] + edge_v * ny


def _outline_point(
    g: NDArray[np.float32], s: float, tip: tuple[float, float], d_um: float
) -> tuple[float, float]:
    """The bevel's point, where the rays followed the upper wall to the heel.

    Some illuminations (DIC's shear along the needle) hide the lower wall; the bevel's face, at
    an angle to the walls, still shows. The outline is the edges (gradient magnitude above a
    third of the strongest near the tip) connected to the tip; when its leftmost point lies
    where a bevel puts the point from its heel (0.6-1.2 diameters below it and
    :data:`_POINT_AHEAD_PER_D` ahead), the glass ends there.
    """
    h, w = g.shape
    x, y = tip
    x0, x1 = max(0, round(x - 1.2 * d_um / s)), min(w, round(x + 4.0 / s) + 1)
    y0, y1 = max(0, round(y - (d_um + 4.0) / s)), min(h, round(y + (d_um + 4.0) / s) + 1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return tip
    b = cv2.GaussianBlur(g[y0:y1, x0:x1], (0, 0), max(0.7, 1.0 / s))
    mag = cv2.magnitude(cv2.Sobel(b, cv2.CV_32F, 1, 0), cv2.Sobel(b, cv2.CV_32F, 0, 1))
    edges = (mag > 0.33 * float(np.percentile(mag, 99))).astype(np.uint8)
    _, labels = cv2.connectedComponents(edges, connectivity=8)
    r = max(1, round(2.0 / s))
    tx, ty = round(x) - x0, round(y) - y0
    near = labels[max(0, ty - r) : ty + r + 1, max(0, tx - r) : tx + r + 1]
    ids = near[near > 0]
    if ids.size == 0:
        return tip
    ys, xs = np.nonzero(labels == np.bincount(ids).argmax())
    i = int(np.argmin(xs))
    px, py = float(xs[i] + x0), float(ys[i] + y0)
    ahead, below = (x - px) * s / d_um, (py - y) * s / d_um  # in diameters
    if not (_POINT_AHEAD_PER_D[0] <= ahead <= _POINT_AHEAD_PER_D[1] and 0.6 <= below <= 1.2):
        return tip
    return px, py


def _cross_profile(
    ridge: NDArray[np.float32], s: float, tip: tuple[float, float], ang_deg: float, d_um: float
) -> tuple[NDArray[np.float32], NDArray[np.float32] | None]:
    """Ridge strength across the shank behind the bevel, offsets ``vs`` [px] from the tip's ray.

    The profile is the absolute ridge response (``ridge``) against its median,
    averaged along :data:`_AXIS_SHANK_UM` behind the heel (0.6 diameters behind the tip, the
    bevel's length at the sharpest half-apex angle), over one diameter and 8 µm on either side of
    the ray; None when less than :data:`_AXIS_MIN_SHANK_UM` of that stretch is in the image.
    """
    a = math.radians(ang_deg)
    ux, uy = math.cos(a), -math.sin(a)
    nx, ny = uy, -ux
    reach = (d_um + 8.0) / s
    vs = np.arange(-reach, reach + 1e-6, _AXIS_STEP_PX, dtype=np.float32)
    t0, t1 = ((0.6 * d_um + v) / s for v in _AXIS_SHANK_UM)
    tt, vv = np.meshgrid(np.arange(t0, t1, 1.0, dtype=np.float32), vs)
    map_x = (tip[0] + tt * ux + vv * nx).astype(np.float32)
    map_y = (tip[1] + tt * uy + vv * ny).astype(np.float32)
    sh = cv2.remap(ridge, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                   borderValue=float("nan"))  # fmt: skip
    inside = np.isfinite(sh).all(axis=0)  # the stretches of shank in the image
    if inside.sum() * s < _AXIS_MIN_SHANK_UM:
        return vs, None
    prof = sh[:, inside].mean(axis=1)
    return vs, np.abs(prof - np.median(prof)).astype(np.float32)


def _needle_band(
    g: NDArray[np.float32], s: float, near: Expected
) -> tuple[NDArray[np.float32], int, int]:
    """The part of the image that a needle from the right border to ``near`` crosses.

    Returns the crop and its offset (x, y). The crop has the columns from just left of the disc
    to the right border and the rows that rays at up to the steepest needle angle from there
    reach.
    """
    h, w = g.shape
    x, y = near.center_px
    r = near.radius_um / s
    x0 = int(min(max(0.0, x - r - 2 * _NEEDLE_SIDE_UM / s), w - 16))
    slope = math.tan(math.radians(float(np.max(np.abs(_NEEDLE_ANGLES_DEG)))))
    dy = r + (w - x0) * slope + 2 * _NEEDLE_SIDE_UM / s
    y0, y1 = max(0, math.floor(y - dy)), min(h, math.ceil(y + dy) + 1)
    if y1 - y0 < 16:
        raise DetectionError("injection pipette not found: the expected tip is outside the image")
    return g[y0:y1, x0:], x0, y0


def _ridge(g: NDArray[np.float32], sigma_px: float) -> NDArray[np.float32]:
    """Bright-ridge response across near-horizontal lines, in robust standard deviations."""
    b = cv2.GaussianBlur(g, (0, 0), sigma_px)
    r = -cv2.Sobel(b, cv2.CV_32F, 0, 2, ksize=3) * np.float32(sigma_px * sigma_px)
    mad = 1.4826 * float(np.median(np.abs(r - np.median(r)))) + 1e-6
    return (r / mad).astype(np.float32)


def _best_ray(
    ridges: list[NDArray[np.float32]], s: float, disc: tuple[float, float, float] | None = None
) -> tuple[Any, ...]:
    """Best ray from the right border over the ridge maps of every filter scale.

    Returns (evidence [px], tip x, tip y [px], angle [deg], contrast): the contrast of the ray
    against its sides at every x of the image (for :func:`_tip_end`). Of equal evidence, the
    first scale's and the first angle's ray is kept. With ``disc`` (centre x, y and radius
    [px]) only rays that end in it count: a longer line elsewhere does not hide the needle.
    """
    h, w = ridges[0].shape
    strip = math.ceil(_FRAME_UM / s) + 1
    off = max(2, round(_NEEDLE_SIDE_UM / s))
    # a figure's frame line along the top or bottom border is a perfect ridge: rays get no
    # evidence there
    ridges = [r.copy() for r in ridges]
    for r in ridges:
        r[: strip + 1] = r[-strip - 1 :] = np.nan
    xa = w - 1 - strip
    # column k of the sheared map is x = xa - k: the running sums go from the right border left
    xs = np.arange(xa, -1, -1, dtype=np.float32)
    map_x = np.broadcast_to(xs, (h, len(xs))).astype(np.float32)
    best = [(-np.inf, 0.0, 0.0, 0.0, None) for _ in ridges]
    for ang in _NEEDLE_ANGLES_DEG:
        # row r of the sheared map is the ray that meets x = xa at height r
        map_y = np.arange(h, dtype=np.float32)[:, None] + (xa - xs)[None, :] * np.float32(
            math.tan(math.radians(ang))
        )
        ends = None
        if disc is not None:
            ends = (xs[None, :] - disc[0]) ** 2 + (map_y - disc[1]) ** 2 <= disc[2] ** 2
        for i, ridge in enumerate(ridges):
            sh = cv2.remap(ridge, map_x, map_y, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))  # fmt: skip
            ray = _ray_evidence(sh, off, strip, s, ends)
            if ray is not None and ray[0] > best[i][0]:
                evidence, r, j, contrast = ray
                best[i] = (evidence, float(xa - j), float(map_y[r, j]), float(ang), contrast)
    return max(best, key=lambda b: b[0])


def _ray_evidence(
    sh: NDArray[np.float32],
    off: int,
    strip: int,
    s: float,
    ends: NDArray[np.bool_] | None = None,
) -> tuple[float, int, int, NDArray[np.float32]] | None:
    """The best ray of one sheared ridge map (columns from the right border leftward).

    Returns (evidence [px] of the best row, the row of the wall that ends at the tip
    (:func:`_leftmost_wall`), the column of its end, its contrast in the image's x order), or
    None when no row can carry a needle. A line that runs out of the map's left side is not a
    needle, which ends at its tip: a scratch, a frame, or the edge of a row of a JPEG's 8 x 8
    blocks where the illumination's gradient steps from one block to the next. With ``ends``
    (the map's points where a tip may lie) a row counts only if its ray ends there.
    """
    h = sh.shape[0]
    if h <= 2 * (off + strip):
        return None
    mid, up, down = sh[off : h - off], sh[: h - 2 * off], sh[2 * off :]
    through = sh.shape[1] - 1 - round(_FRAME_UM / s)  # a ray ending beyond runs out of the left
    best: tuple[float, int, int, NDArray[np.float32]] | None = None
    # a bright needle stands above both sides, a dark one below both
    for contrast in (mid - np.fmax(up, down), np.fmin(up, down) - mid):
        gain = np.clip(contrast, -3.0, 3.0) - np.float32(_NEEDLE_LEVEL)
        gain[np.isnan(gain)] = -3.0
        run = np.cumsum(gain, axis=1)
        j = np.argmax(run, axis=1)
        v = np.full(h, -np.inf)
        ok = j < through
        if ends is not None:
            ok &= ends[off : h - off][np.arange(h - 2 * off), j]
        v[off : h - off] = np.where(ok, run[np.arange(h - 2 * off), j], -np.inf)
        v[: off + strip] = v[h - off - strip :] = -np.inf
        r = int(np.argmax(v))
        if best is None or v[r] > best[0]:
            evidence = float(v[r])
            jj = np.zeros(h, dtype=j.dtype)
            jj[off : h - off] = j
            r = _leftmost_wall(v, jj, r, off, s)
            row = np.nan_to_num(contrast[r - off, ::-1], nan=0.0)
            best = (evidence, r, int(jj[r]), row)
    return best


def _leftmost_wall(v: NDArray[Any], j: NDArray[Any], r: int, off: int, s: float) -> int:
    """The ray of the needle's wall that reaches farthest left, given its best ray ``r``.

    A thick needle shows two walls; a bevelled one's upper wall ends at the heel, up to a
    diameter short of the point. A parallel ray within :data:`_NEEDLE_MAX_UM` that is a
    distinct line (at least two side offsets away), has at least half the best ray's evidence
    and reaches 3 µm or more farther left is the wall that ends at the tip.
    """
    reach = round(_NEEDLE_MAX_UM / s)
    rows = np.arange(max(0, r - reach), min(len(v), r + reach + 1))
    rows = rows[(np.abs(rows - r) >= 2 * off) & (v[rows] >= 0.5 * v[r])]
    if rows.size == 0:
        return r
    k = int(rows[np.argmax(j[rows])])
    return k if j[k] - j[r] >= 3.0 / s else r


def _tip_end(contrast: NDArray[np.float32], tip_x: float, s: float) -> float:
    """Where the needle's contrast along its ray falls to half the shank's [px, sub-pixel].

    The running sum of :func:`_best_ray` peaks where the contrast falls below its level, which
    the ridge filter's blur puts a few micrometres beyond the glass, farther where a dust
    particle or a structure lies on the ray beyond the tip. The shank's contrast is the median
    along the ray from ``_SHANK_FROM_UM`` to ``_SHANK_TO_UM`` behind the coarse end; walking
    from there towards the tip, the glass ends where the contrast stays below half of it for
    :data:`_TIP_GAP_UM` (a bevel's point can show as a separate spot, a few micrometres from
    the shank).
    """
    i0, n = int(tip_x), len(contrast)
    start, stop = i0 + round(_SHANK_FROM_UM / s), min(n, i0 + round(_SHANK_TO_UM / s))
    shank = contrast[start:stop]
    level = float(np.median(shank)) if shank.size else 0.0
    if not level > _NEEDLE_LEVEL:
        return tip_x
    half = 0.5 * level
    gap = max(1, round(_TIP_GAP_UM / s))
    lo = max(0, i0 - round(10.0 / s))
    below = (contrast[lo:stop] < half).astype(np.int32)
    runs = np.nonzero(np.convolve(below, np.ones(gap, dtype=np.int32), "valid") == gap)[0]
    if runs.size == 0:
        return tip_x
    i = lo + int(runs[-1]) + gap  # the first pixel after the last gap: above half
    if i >= stop or contrast[i] < half:
        return tip_x
    # linear interpolation between the last pixel above half the level and the one before it
    a, b = float(contrast[i - 1]), float(contrast[i])
    return (i - 1) + (half - a) / (b - a)
