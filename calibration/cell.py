"""The cell in a real micrograph: the cytoplasm (Fig. 3, step 1) and the zona pellucida (step 4).

Real oocytes do not look alike under the microscope. In bright field the cytoplasm is often no
darker than the medium; Hoffman modulation contrast and DIC turn every edge into relief, bright on
one side and dark on the other; the zona is a translucent ring whose outer edge is faint, and
cumulus cells, sperm or neighbouring oocytes crowd the field. Two cues hold across all of them,
and the steps rest on those alone:

* the **oolemma is a closed ring of edge energy**: the gradient magnitude, whatever its sign, is
  high on the cytoplasm's boundary and lower just inside and just outside it;
* the **cytoplasm is granular**: its fine texture (the local mean of the absolute high-pass) drops
  across the boundary into the smoother perivitelline space and zona.

Step 1 scores every circle of the accepted radii on a coarse grid by the ring's edge energy minus
that of the rings 5 µm inside and outside it, plus the drop of texture across it (both are
correlations with ring kernels, so the whole grid costs a few filters), refines the best few
circles at 1 µm per pixel by sampling the same score on rays, and keeps the most significant one
(its score, times the root of its radius, times the eighth power of the fraction of rays on which
the ring stands out).

Step 4 unwraps the edge energy along 120 rays from the cytoplasm, takes the ring of the median
radial profile that a prior on the zona's size favours (its outer edge is faint, and the zona's
inner ring, a halo or cumulus cells give rings of their own), and fits an ellipse with outlier
rejection to each ray's edge near that radius. Rays blocked by a pipette or leaving the image are
dropped.

All lengths are micrometres, converted with the image's scale.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import Cytoplasm, DetectionError, Expected, Zona

__all__ = ["CELL_WORK_UM_PER_PX", "find_cytoplasm", "find_zona"]

CELL_WORK_UM_PER_PX = 1.0
"""Scale at which the cell is refined [µm / px]; the coarse search runs at twice it."""

RING_OFFSET_UM = 5.0
"""Distance of the inner and outer comparison rings from a candidate boundary [µm]."""

TEXTURE_OFFSET_UM = 6.0
"""Distance inside and outside a candidate boundary at which the texture is compared [µm]."""

N_CANDIDATES = 4
"""Circles of the coarse search that are refined and compared."""

MIN_CYTOPLASM_SCORE = 0.6
"""Below this ring score (edge energy above its surroundings, in units of the image's median
gradient) no cytoplasm is reported."""

ZONA_TO_CYTOPLASM_RATIO = (1.28, 0.07)
"""Prior on the zona's outer radius over the cytoplasm's radius, mean and standard deviation:
≈ 150 µm over 115 µm for human oocytes and ≈ 100 over 75 µm for mouse ones (see the species
presets)."""

ZONA_RING_SCALE = 0.3
"""The zona's score is ``1 - exp(-strength / ZONA_RING_SCALE)``, with the strength of its ring in
the median radial profile (edge energy above its mean 5 µm either side, in units of the image's
median gradient). The outer edge of a real zona is faint: 0.07-0.75 on the development images,
about 0.06 on pure noise, so the zona's size leans on its prior and its score says how much."""

BORDER_STRIP_PX = 4
"""Width of the strip along the image border that the cues ignore [px at the working scale]."""

ZONA_THICKNESS_UM = (6.0, 40.0)
"""Accepted distance from the cytoplasm's edge to the zona's outer edge [µm] (perivitelline space
included): mouse zonae are ≈ 7 µm thick, human and porcine ones 12-20 µm."""


def _resample(g: NDArray[np.float32], s: float, work: float) -> tuple[NDArray[np.float32], float]:
    """The image at ``work`` µm / px and the factor from its pixels to the image's."""
    f = s / work
    h, w = g.shape
    size = (max(8, round(w * f)), max(8, round(h * f)))
    interp = cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR
    out = cv2.resize(g, size, interpolation=interp)
    return out, w / size[0]


def cue_maps(g: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Edge energy and texture of an image at the working scale, each clipped and normalised.

    Parameters
    ----------
    g : ndarray of float32, shape (H, W)
        Grey image at :data:`CELL_WORK_UM_PER_PX`.

    Returns
    -------
    edge, texture : ndarray of float32, shape (H, W)
        Gradient magnitude (σ = 1 px) and local absolute high-pass, each divided by its median
        and clipped at its 97th percentile, so that no single feature (a needle, a pipette wall)
        dominates a ring's mean.
    """
    gs = cv2.GaussianBlur(g, (0, 0), 1.0)
    gx = cv2.Sobel(gs, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(gs, cv2.CV_32F, 0, 1, ksize=3)
    edge = cv2.GaussianBlur(np.hypot(gx, gy), (0, 0), 1.5)
    hp = np.abs(g - cv2.GaussianBlur(g, (0, 0), 1.0))
    tex = cv2.GaussianBlur(hp, (0, 0), 1.5) / np.maximum(cv2.GaussianBlur(g, (0, 0), 15.0), 1.0)
    out = []
    for m in (edge, tex):
        m = m / (float(np.median(m)) + 1e-6)
        m = np.minimum(m, float(np.percentile(m, 97))).astype(np.float32)
        # a frame line or a cut-off structure at the border is no evidence of a ring: the
        # strip along the border, and everything outside the image, count as typical (1)
        b = BORDER_STRIP_PX
        m[:b, :] = m[-b:, :] = m[:, :b] = m[:, -b:] = 1.0
        out.append(m)
    return out[0], out[1]


# --------------------------------------------------------------------------------------------
# step 1: cytoplasm


def find_cytoplasm(
    gray: NDArray[np.float32],
    um_per_px: float,
    radius_range_um: tuple[float, float],
    near: Expected | None = None,
) -> Cytoplasm:
    """Find the cytoplasm, the granular disc inside the strongest ring of edge energy.

    Parameters
    ----------
    gray : ndarray of float32, shape (H, W)
        Grey image in [0, 255].
    um_per_px : float
        Scale [µm / px].
    radius_range_um : tuple of float
        Accepted radius [µm].
    near : Expected, optional
        Search only centres within this disc (a tracker's prediction, or where a set-up holds
        the cell): only the part of the image that such a cell can cover is read.

    Returns
    -------
    Cytoplasm
        In the image's pixels, with ``score`` in [0, 1].

    Raises
    ------
    DetectionError
        If no ring of an accepted radius stands out of the image (or of the disc ``near``).
    """
    if near is not None:
        return _find_cytoplasm_near(gray, um_per_px, radius_range_um, near)
    fine, f = _resample(gray, um_per_px, CELL_WORK_UM_PER_PX)
    return _best_cytoplasm(fine, f, radius_range_um, None)


def _find_cytoplasm_near(
    gray: NDArray[np.float32], s: float, radius_range_um: tuple[float, float], near: Expected
) -> Cytoplasm:
    """:func:`find_cytoplasm` on the crop of the image that a cell centred in ``near`` covers."""
    reach = (near.radius_um + radius_range_um[1] + TEXTURE_OFFSET_UM + 4 * BORDER_STRIP_PX) / s
    x, y = near.center_px
    h, w = gray.shape
    x0, y0 = max(0, math.floor(x - reach)), max(0, math.floor(y - reach))
    x1, y1 = min(w, math.ceil(x + reach) + 1), min(h, math.ceil(y + reach) + 1)
    if x1 - x0 < 16 or y1 - y0 < 16:
        raise DetectionError("cytoplasm not found: the expected position is outside the image")
    fine, f = _resample(gray[y0:y1, x0:x1], s, CELL_WORK_UM_PER_PX)
    local = Expected((x - x0, y - y0), near.radius_um).scaled(f)
    c = _best_cytoplasm(fine, f, radius_range_um, local)
    return dataclasses.replace(c, center_px=(c.center_px[0] + x0, c.center_px[1] + y0))


def _best_cytoplasm(
    fine: NDArray[np.float32],
    f: float,
    radius_range_um: tuple[float, float],
    near: Expected | None,
) -> Cytoplasm:
    """The most significant refined circle of an image at the working scale (see above)."""
    edge, tex = cue_maps(fine)
    refined = [
        _refine_circle(edge, tex, c, radius_range_um)
        for c in _coarse_circles(edge, tex, radius_range_um, near=near)
    ]
    if near is not None:  # the refinement may walk out of the disc
        r_px = near.radius_um / CELL_WORK_UM_PER_PX
        refined = [c for c in refined if math.dist(c[:2], near.center_px) <= r_px + 1.0]
        if not refined:
            raise DetectionError(
                f"cytoplasm not found within {near.radius_um:g} µm of where it was expected"
            )
    cx, cy, r, score = max(refined, key=lambda c: _significance(edge, tex, c))
    if score < MIN_CYTOPLASM_SCORE:
        lo, hi = radius_range_um
        raise DetectionError(
            f"cytoplasm not found: no ring of edge energy of radius {lo:g}-{hi:g} µm stands out"
            f" (best {score:.2f} < {MIN_CYTOPLASM_SCORE}; check --um-per-px)"
        )
    return Cytoplasm(
        center_px=((cx + 0.5) * f - 0.5, (cy + 0.5) * f - 0.5),
        radius_px=r * f,
        score=float(1.0 - math.exp(-score / 2.0)),
    )


def _ring_kernel(r: float, size: int) -> NDArray[np.float32]:
    """A thin ring of radius ``r`` [px] with unit sum, in a ``size`` x ``size`` kernel."""
    return _ring_kernel_cached(round(float(r), 3), size)


@functools.lru_cache(maxsize=512)
def _ring_kernel_cached(r: float, size: int) -> NDArray[np.float32]:
    c = (size - 1) / 2
    yy, xx = np.mgrid[0:size, 0:size]
    k = np.exp(-0.5 * ((np.hypot(xx - c, yy - c) - r) / 0.7) ** 2).astype(np.float32)
    return k / k.sum()


def _coarse_circles(
    edge: NDArray[np.float32],
    tex: NDArray[np.float32],
    radius_range_um: tuple[float, float],
    n_best: int = N_CANDIDATES,
    near: Expected | None = None,
) -> list[tuple[float, float, float]]:
    """The best few circles on the whole image at half the working resolution.

    Every radius is scored at every centre by correlation with ring kernels (the mean over the
    circle); the candidates are the local maxima of the best score over radii, at least one
    smallest radius apart, with centres in the inner 80 % of the image (or in ``near``, in the
    working scale's pixels).
    """
    h0, w0 = edge.shape
    size = (max(8, w0 // 2), max(8, h0 // 2))
    edge = cv2.resize(edge, size, interpolation=cv2.INTER_AREA)
    tex = cv2.resize(tex, size, interpolation=cv2.INTER_AREA)
    work = 2 * CELL_WORK_UM_PER_PX
    d, t = RING_OFFSET_UM / work, TEXTURE_OFFSET_UM / work
    lo, hi = radius_range_um[0] / work, radius_range_um[1] / work
    h, w = edge.shape
    best = np.full((h, w), -np.inf, dtype=np.float32)
    best_r = np.zeros((h, w), dtype=np.float32)
    for r in np.arange(lo, hi + 0.75, 1.5):
        size_k = 2 * math.ceil(r + t + 2) + 1
        k0, kin, kout = (_ring_kernel(v, size_k) for v in (r, r - d, r + d))
        ke = k0 - 0.5 * (kin + kout)
        kt = _ring_kernel(max(r - t, 1.0), size_k) - _ring_kernel(r + t, size_k)
        # both kernels sum to 0: correlating (map - 1) pads the image with typical values
        sc = cv2.filter2D(edge - 1.0, -1, ke, borderType=cv2.BORDER_CONSTANT)
        sc += cv2.filter2D(tex - 1.0, -1, kt, borderType=cv2.BORDER_CONSTANT)
        better = sc > best
        best[better], best_r[better] = sc[better], r
    best[~_centre_mask((h, w), near, w0 / w)] = -np.inf
    out: list[tuple[float, float, float]] = []
    for i in np.argsort(best, axis=None)[::-1]:
        if not np.isfinite(best.flat[i]) or len(out) == n_best:
            break
        x, y = float(i % w), float(i // w)
        if all(math.hypot(x - cx, y - cy) >= lo for cx, cy, _ in out):
            out.append((x, y, float(best_r.flat[i])))
    if not out:
        raise DetectionError("cytoplasm not found: the image is too small for the radius range")
    fx, fy = w0 / w, h0 / h
    return [((x + 0.5) * fx - 0.5, (y + 0.5) * fy - 0.5, r * fx) for x, y, r in out]


def _centre_mask(shape: tuple[int, int], near: Expected | None, f: float) -> NDArray[np.bool_]:
    """Where a coarse centre may lie: the inner 80 % of the image, or the disc ``near``."""
    h, w = shape
    if near is None:
        inner = np.zeros((h, w), dtype=bool)
        inner[int(0.1 * h) : int(0.9 * h) + 1, int(0.1 * w) : int(0.9 * w) + 1] = True
        return inner
    (x, y), r = near.scaled(f).center_px, near.radius_um / (f * CELL_WORK_UM_PER_PX)
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx - x) ** 2 + (yy - y) ** 2 <= (r + 0.5) ** 2


def _ring_scores(
    edge: NDArray[np.float32],
    tex: NDArray[np.float32],
    cx: NDArray[np.float32],
    cy: NDArray[np.float32],
    radii: NDArray[np.float32],
    n_angles: int = 96,
) -> NDArray[np.float64]:
    """Ring score of every (centre, radius): shape (len(cx), len(radii)); NaN if mostly outside.

    The score of one circle is the mean over its rays of the edge energy on the circle above
    the mean of the circles 5 µm inside and outside it, plus the texture 6 µm inside it minus
    the texture 6 µm outside it.
    """
    th = np.linspace(0.0, 2 * math.pi, n_angles, endpoint=False)
    ux, uy = np.cos(th).astype(np.float32), np.sin(th).astype(np.float32)

    def ring_mean(img: NDArray[np.float32], rr: NDArray[np.float32]) -> NDArray[np.float64]:
        x = cx[:, None, None] + rr[None, :, None] * ux
        y = cy[:, None, None] + rr[None, :, None] * uy
        n = len(cx)
        v = cv2.remap(img, x.reshape(n, -1), y.reshape(n, -1), cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))  # fmt: skip
        return v.reshape(x.shape)

    d, t = RING_OFFSET_UM / CELL_WORK_UM_PER_PX, TEXTURE_OFFSET_UM / CELL_WORK_UM_PER_PX
    ring = ring_mean(edge, radii) - 0.5 * (ring_mean(edge, radii - d) + ring_mean(edge, radii + d))
    fall = ring_mean(tex, np.maximum(radii - t, 1.0)) - ring_mean(tex, radii + t)
    v = ring + fall
    ok = np.isfinite(v)
    mean = np.where(ok, v, 0.0).sum(axis=2) / np.maximum(ok.sum(axis=2), 1)
    return np.where(ok.mean(axis=2) >= 0.6, mean, np.nan)


def _significance(
    edge: NDArray[np.float32], tex: NDArray[np.float32], circle: tuple[float, float, float, float]
) -> float:
    """How much a refined circle is to be believed, to choose among the candidates.

    A ring's mean is the more significant the longer the ring (its noise falls as one over the
    root of the circumference), and the cytoplasm's ring is seen nearly all the way round
    (pipettes hide a little of it) where a circle fitted to the rounded end of a pipette or to a
    cluster of cumulus cells borrows edges on part of its circumference only: the score times the
    root of the radius times the eighth power of the fraction of rays on which the ring stands out.
    """
    cx, cy, r, score = circle
    if not np.isfinite(score):
        return -np.inf
    th = np.linspace(0.0, 2 * math.pi, 96, endpoint=False)
    rays = [
        _polar(m, (cx, cy), th, np.array([rho], dtype=np.float32))[:, 0]
        for m, rho in ((edge, r), (edge, r - RING_OFFSET_UM), (edge, r + RING_OFFSET_UM),
                       (tex, r - TEXTURE_OFFSET_UM), (tex, r + TEXTURE_OFFSET_UM))
    ]  # fmt: skip
    v = rays[0] - 0.5 * (rays[1] + rays[2]) + rays[3] - rays[4]
    v = v[np.isfinite(v)]
    coverage = float((v > 0).mean()) if v.size else 0.0
    return score * math.sqrt(r) * coverage**8


def _refine_circle(
    edge: NDArray[np.float32],
    tex: NDArray[np.float32],
    start: tuple[float, float, float],
    radius_range_um: tuple[float, float],
) -> tuple[float, float, float, float]:
    """Refine a circle at the working scale: a local grid of 1 px, then of 0.25 px."""
    cx0, cy0, r0 = start
    lo, hi = (v / CELL_WORK_UM_PER_PX for v in radius_range_um)
    best = (cx0, cy0, r0, -np.inf)
    for span, step in ((4.0, 1.0), (1.0, 0.25)):
        offs = np.arange(-span, span + 1e-6, step, dtype=np.float32)
        xx, yy = np.meshgrid(cx0 + offs, cy0 + offs)
        radii = np.clip(r0 + offs, lo, hi).astype(np.float32)
        sc = _ring_scores(edge, tex, xx.ravel(), yy.ravel(), radii)
        if not np.isfinite(sc).any():
            break
        i, j = np.unravel_index(int(np.nanargmax(sc)), sc.shape)
        cx0, cy0, r0 = float(xx.ravel()[i]), float(yy.ravel()[i]), float(radii[j])
        best = (cx0, cy0, r0, float(sc[i, j]))
    return best


# --------------------------------------------------------------------------------------------
# step 4: zona pellucida


def find_zona(
    gray: NDArray[np.float32],
    um_per_px: float,
    cyto: Cytoplasm,
    blocked: NDArray[np.bool_] | None = None,
    thickness_um: tuple[float, float] = ZONA_THICKNESS_UM,
) -> Zona:
    """Find the outer edge of the zona pellucida and fit an ellipse to it.

    Parameters
    ----------
    gray : ndarray of float32, shape (H, W)
        Grey image in [0, 255].
    um_per_px : float
        Scale [µm / px].
    cyto : Cytoplasm
        Step 1's result: the rays start at its edge.
    blocked : ndarray of bool, shape (H, W), optional
        Pixels covered by the pipettes; rays through them are dropped.
    thickness_um : tuple of float, default :data:`ZONA_THICKNESS_UM`
        Accepted distance from the cytoplasm's edge to the zona's outer edge [µm].

    Returns
    -------
    Zona
        In the image's pixels, with ``score`` from the strength of its ring
        (:data:`ZONA_RING_SCALE`).

    Raises
    ------
    DetectionError
        If too few rays find an edge or the ellipse is implausible; a zona whose edge is too
        faint to see still gets the ring the size prior favours, with a low score.
    """
    g, f = _resample(gray, um_per_px, CELL_WORK_UM_PER_PX)
    edge, _ = cue_maps(g)
    k = 1.0 / f
    cx, cy = ((cyto.center_px[0] + 0.5) * k - 0.5, (cyto.center_px[1] + 0.5) * k - 0.5)
    r = cyto.radius_px * k
    rho = np.arange(r + thickness_um[0], r + thickness_um[1] + 0.5, 0.5, dtype=np.float32)
    th = np.linspace(0.0, 2 * math.pi, 120, endpoint=False).astype(np.float32)
    prof = _polar(edge, (cx, cy), th, rho)
    if blocked is not None:
        bl = cv2.resize(blocked.astype(np.uint8), g.shape[::-1], interpolation=cv2.INTER_NEAREST)
        prof[_polar(bl.astype(np.float32), (cx, cy), th, rho) > 0.5] = np.nan
    radius, strength = _zona_radius(prof, rho, r)
    pts, ok = _zona_points(prof, rho, th, radius, (cx, cy))
    if ok.sum() < 24:
        raise DetectionError(
            f"zona pellucida not found: its outer edge is visible on {int(ok.sum())} of"
            f" {len(th)} rays (need 24)"
        )
    zona = _fit_ellipse(pts[ok], f)
    return dataclasses.replace(zona, score=float(1.0 - math.exp(-strength / ZONA_RING_SCALE)))


def _polar(
    img: NDArray[np.float32], c: tuple[float, float], th: NDArray[Any], rho: NDArray[Any]
) -> NDArray[np.float32]:
    """Bilinear samples of ``img`` on rays: shape (len(th), len(rho)); NaN outside the image."""
    x = (c[0] + np.cos(th)[:, None] * rho[None, :]).astype(np.float32)
    y = (c[1] + np.sin(th)[:, None] * rho[None, :]).astype(np.float32)
    return cv2.remap(img, x, y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=float("nan"))  # fmt: skip


def _zona_radius(
    prof: NDArray[np.float32], rho: NDArray[np.float32], r_cyto: float
) -> tuple[float, float]:
    """Radius of the zona's outer edge: the ring of edge energy that the size prior favours.

    The outer edge is faint, and the zona's inner ring, a halo or cumulus cells give rings of
    their own; each ring's strength (the median radial profile above its mean 5 µm either side)
    is weighted by the prior on the zona's size relative to the cytoplasm
    (:data:`ZONA_TO_CYTOPLASM_RATIO`). Returns the radius and the ring's strength there.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: rays off the image
        mean = np.nan_to_num(np.nanmedian(prof, axis=0), nan=0.0)
    d = max(1, round(RING_OFFSET_UM / 0.5))
    ring = mean - 0.5 * (np.roll(mean, d) + np.roll(mean, -d))
    ring[:d] = ring[-d:] = 0.0
    mu, sd = ZONA_TO_CYTOPLASM_RATIO
    q = rho / r_cyto
    weighted = np.maximum(ring, 0.0) * np.exp(-0.5 * ((q - mu) / sd) ** 2)
    weighted[np.abs(q - mu) > 2 * sd] = 0.0
    i = int(np.argmax(weighted))
    return float(rho[i]), float(max(ring[i], 0.0))


def _zona_points(
    prof: NDArray[np.float32],
    rho: NDArray[np.float32],
    th: NDArray[np.float32],
    radius: float,
    c: tuple[float, float],
    window_um: float = 5.0,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Edge point of every ray: the strongest edge within ``window_um`` of ``radius``."""
    near = np.abs(rho - radius) <= window_um
    sub = prof[:, near]
    ok = np.isfinite(sub).all(axis=1)
    idx = np.argmax(np.nan_to_num(sub, nan=-np.inf), axis=1)
    r = rho[near][idx]
    # a ray whose best is at the window's edge saw no peak of its own
    ok &= (idx > 0) & (idx < sub.shape[1] - 1)
    pts = np.column_stack([c[0] + np.cos(th) * r, c[1] + np.sin(th) * r]).astype(np.float32)
    return pts, ok


def _fit_ellipse(pts: NDArray[np.float32], f: float) -> Zona:
    """Ellipse through the edge points with outlier rejection, in the image's pixels."""
    keep = np.ones(len(pts), dtype=bool)
    ell = cv2.fitEllipse(pts)
    for _ in range(5):
        ell = cv2.fitEllipse(pts[keep])
        res = _ellipse_residual(pts, ell)
        mad = 1.4826 * float(np.median(np.abs(res[keep]))) + 0.5
        new = np.abs(res) < 2.5 * mad
        if new.sum() < 20 or (new == keep).all():
            break
        keep = new
    (ex, ey), (d1, d2), ang = ell
    a, b = 0.5 * max(d1, d2), 0.5 * min(d1, d2)
    if a > 1.3 * b:
        raise DetectionError(
            f"zona pellucida not found: the fitted ellipse is too elongated ({a / b:.2f}:1)"
        )
    major_img = ang if d1 >= d2 else ang + 90.0
    angle_w = (-major_img + 90.0) % 180.0 - 90.0
    return Zona(
        center_px=((ex + 0.5) * f - 0.5, (ey + 0.5) * f - 0.5),
        axes_px=(a * f, b * f),
        angle_deg=90.0 if angle_w == -90.0 else float(angle_w),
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
    return (1.0 - 1.0 / np.maximum(rho, 1e-9)) * np.hypot(xr, yr)
