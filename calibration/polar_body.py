"""Polar-body detection (Fig. 3, step 5) on real micrographs: a compact anomaly in the annulus.

The polar body is a small (8-25 µm) flattened body in the perivitelline space, between the
cytoplasm's edge and the zona; it can be sharp or out of focus (a bright ring), bright or dark,
granular, or projected over the edge of the cytoplasm. What all its appearances share is that
they break the rotational symmetry of the cell: everything else there (the oolemma, the
perivitelline space, the zona, the cytoplasm's granular texture) looks about the same in every
direction. :func:`find_polar_body`

1. unwraps the annulus ``ρ ∈ [0.5 R, zona + 6 µm]`` around the cytoplasm centre into a polar
   image on a 1 µm radial grid and 1° angular grid (pixels under the pipettes are left out);
2. removes the rings: per radius, a running median over ±45° (so that a slightly off-centre or
   oval cytoplasm, and an illumination gradient, cancel too) and divides by the robust spread of
   that radius over all angles;
3. clips the residual to ±:data:`CLIP` (a polar body is many moderately odd samples, dust a few
   extreme ones) and filters it with differences of Gaussians at the polar body's scales
   (:data:`SIGMA_UM`): a bright or dark body, or the bright ring of an out-of-focus one, gives a
   strong response of either sign, normalised per radius by its robust spread over angles;
4. takes, per direction, the strongest anomaly whose centre can hold a polar body
   (``ρ ∈ [0.55 R, R + 0.7 (zona - R)]``) and is compact along the radius (a needle or a
   pipette edge crosses the whole annulus);
5. scores the best direction against the robust spread of that profile over all angles: the
   polar body is reported only when it stands out (:data:`Z_MIN` robust standard deviations);
6. measures its distance from the centre on the anomaly's peak region and its direction on the
   residual's local magnitude there (:func:`_energy`): relief contrast draws a polar body as a
   bright half and a dark half along the shear, and the strongest lobe of the blob filter is
   one of them.

Angles are in the world convention (degrees, counter-clockwise from three o'clock, y up) and
about the *cytoplasm* centre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import Cytoplasm, DetectionError, Zona, as_gray

__all__ = [
    "PB_RADIUS_UM",
    "Z_MIN",
    "PolarBody",
    "detect_polar_body",
    "find_polar_body",
]

CLIP = 3.0
"""Residuals are clipped to ±CLIP robust sd: a polar body is many moderately odd samples, not a
few extreme ones (dust)."""

N_THETA = 360
"""Angular samples of the polar image (1° each)."""

DR_UM = 1.0
"""Radial step of the polar image [µm]."""

PB_RADIUS_UM = (4.0, 12.5)
"""Range of the polar body's radius [µm] (diameter 8-25 µm)."""

Z_MIN = 5.0
"""Detection threshold: robust standard deviations of the anomaly above its angular median."""

BG_HALF_WINDOW_DEG = 45
"""Half-width of the running angular median that removes the rings [deg]."""


@dataclass(frozen=True)
class PolarBody:
    """The polar body, a circle (step 5).

    Attributes
    ----------
    center_px : tuple of float
        Centre (x, y) [px].
    radius_px : float
        Radius [px].
    angle_deg : float
        Direction of the centre from the *cytoplasm* centre [deg], world convention (CCW from +x,
        y up), in (-180, 180].
    score : float
        Detection confidence in [0, 1]; 0.5 at the threshold :data:`Z_MIN`.
    method : str
        ``"annulus"``, the only method.
    """

    center_px: tuple[float, float]
    radius_px: float
    angle_deg: float
    score: float = 1.0
    method: str = "annulus"

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``center_px``, ``radius_px``, ``angle_deg``, ...)."""
        return {
            "center_px": list(self.center_px),
            "radius_px": self.radius_px,
            "angle_deg": self.angle_deg,
            "score": self.score,
            "method": self.method,
        }


def _world_angle_deg(dx_px: float, dy_px: float) -> float:
    """World angle of an image-frame vector (y down) [deg], in (-180, 180]."""
    a = math.degrees(math.atan2(-dy_px, dx_px))
    return 180.0 if a == -180.0 else a


def _zona_radius_px(cyto: Cytoplasm, zona: Zona | None, theta: NDArray[np.float64]) -> NDArray:
    """Distance from the cytoplasm centre to the zona's outer edge along each world angle [px].

    Parameters
    ----------
    cyto : Cytoplasm
        The cytoplasm (the rays' origin).
    zona : Zona or None
        The zona's outer ellipse; without it a circle 1.3 times the cytoplasm stands in.
    theta : ndarray
        World angles of the rays [rad].

    Returns
    -------
    ndarray
        Distances [px], at least 1.05 cytoplasm radii.
    """
    rc = cyto.radius_px
    if zona is None:
        return np.full(theta.shape, 1.3 * rc)
    a, b = (max(float(v), 1.0) for v in zona.axes_px)
    phi = math.radians(zona.angle_deg)
    # cytoplasm centre relative to the zona's, world frame (y up), in the ellipse's axes
    dx = cyto.center_px[0] - zona.center_px[0]
    dy = -(cyto.center_px[1] - zona.center_px[1])
    p1, p2 = dx * math.cos(phi) + dy * math.sin(phi), -dx * math.sin(phi) + dy * math.cos(phi)
    u1, u2 = np.cos(theta - phi), np.sin(theta - phi)
    qa = (u1 / a) ** 2 + (u2 / b) ** 2
    qb = 2.0 * (p1 * u1 / a**2 + p2 * u2 / b**2)
    qc = (p1 / a) ** 2 + (p2 / b) ** 2 - 1.0
    disc = np.maximum(qb**2 - 4.0 * qa * qc, 0.0)
    t = (-qb + np.sqrt(disc)) / (2.0 * qa)
    return np.maximum(t, 1.05 * rc)


def _unwrap(
    gray: NDArray[np.float32],
    s: float,
    cyto: Cytoplasm,
    rho_max_px: float,
    exclude: NDArray[np.bool_] | None,
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """Polar image of the annulus around the cytoplasm centre.

    Parameters
    ----------
    gray : ndarray of float32, shape (H, W)
        The image.
    s : float
        Scale [µm / px].
    cyto : Cytoplasm
        Centre of the unwrapping; its radius sets the inner edge (0.5 R).
    rho_max_px : float
        Outer edge [px].
    exclude : ndarray of bool, optional
        Pixels to leave out (the pipettes).

    Returns
    -------
    polar : ndarray of float32, shape (N_THETA, n_rho)
        Row i is the world angle i°, column j the radius ``rho_px[j]``; NaN outside the image and
        on excluded pixels.
    rho_px : ndarray
        Radii of the columns [px].
    """
    cx, cy = cyto.center_px
    rho = np.arange(0.5 * cyto.radius_px, rho_max_px, DR_UM / s)
    theta = np.deg2rad(np.arange(N_THETA) * (360.0 / N_THETA))
    mx = (cx + np.cos(theta)[:, None] * rho[None, :]).astype(np.float32)
    my = (cy - np.sin(theta)[:, None] * rho[None, :]).astype(np.float32)
    sigma = 0.6 * DR_UM / s
    img = cv2.GaussianBlur(gray, (0, 0), sigma) if sigma > 0.6 else gray
    polar = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    h, w = gray.shape
    bad = (mx < 0) | (my < 0) | (mx > w - 1) | (my > h - 1)
    if exclude is not None:
        ex = np.asarray(exclude, dtype=np.uint8)
        k = 2 * round(4.0 / s) + 1
        ex = cv2.dilate(ex, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        bad |= cv2.remap(ex, mx, my, cv2.INTER_NEAREST, borderValue=0) > 0
    polar[bad] = np.nan
    return polar, rho


def _ring_residual(polar: NDArray[np.float32]) -> NDArray[np.float32]:
    """Remove the rings: running angular median per radius, robust z-score per radius.

    Parameters
    ----------
    polar : ndarray of float32, shape (N_THETA, n_rho)
        Polar image, NaN where invalid.

    Returns
    -------
    ndarray of float32, shape (N_THETA, n_rho)
        Residual in robust standard deviations of its radius; NaN where invalid.
    """
    step = 10
    centres = np.arange(0, N_THETA, step)
    win = np.arange(-BG_HALF_WINDOW_DEG, BG_HALF_WINDOW_DEG + 1)
    idx = (centres[:, None] + win[None, :]) % N_THETA
    med = _nanmedian(polar[idx], axis=1)  # (n_centres, n_rho)
    med = np.where(np.isnan(med), _nanmedian(polar, axis=0), med)
    # circular linear interpolation back to every degree
    k = np.arange(N_THETA)
    i0 = k // step
    f = ((k % step) / step)[:, None]
    bg = (1.0 - f) * med[i0 % len(centres)] + f * med[(i0 + 1) % len(centres)]
    res = polar - bg
    mad = 1.4826 * _nanmedian(np.abs(res), axis=0)
    floor = 0.3 * float(_nanmedian(mad, axis=0)) + 1e-6
    floor = floor if math.isfinite(floor) else 1.0
    return (res / np.maximum(np.nan_to_num(mad, nan=floor), floor)).astype(np.float32)


def _nanmedian(a: NDArray[np.float32], axis: int) -> NDArray[np.float32]:
    """Median along ``axis`` ignoring NaN (NaN where all are NaN); faster than numpy's for this."""
    srt = np.sort(a, axis=axis)  # NaN sort last
    n = np.isfinite(a).sum(axis=axis, keepdims=True)
    lo = np.take_along_axis(srt, np.maximum((n - 1) // 2, 0), axis=axis)
    hi = np.take_along_axis(srt, np.maximum(n // 2, 0), axis=axis)
    out = np.squeeze(0.5 * (lo + hi), axis=axis)
    return np.where(np.squeeze(n, axis=axis) > 0, out, np.nan).astype(np.float32)


def _smooth(a: NDArray[np.float32], sig_theta: float, sig_rho: float) -> NDArray[np.float32]:
    """Gaussian smoothing of a polar image, circular in angle (rows), reflected in radius."""
    pad = math.ceil(3.0 * sig_theta) + 1
    wrapped = np.concatenate([a[-pad:], a, a[:pad]], axis=0)
    out = cv2.GaussianBlur(wrapped, (0, 0), sigmaX=sig_rho, sigmaY=sig_theta)
    return out[pad:-pad]


def _robust_z(a: NDArray[np.float32]) -> NDArray[np.float32]:
    """Per radius (column): (value - median over angles) / robust spread over angles."""
    med = np.median(a, axis=0)
    mad = 1.4826 * np.median(np.abs(a - med), axis=0)
    return ((a - med) / np.maximum(mad, 1e-3 * (float(np.median(mad)) + 1e-6))).astype(np.float32)


def _anomaly(z: NDArray[np.float32], sig_theta: float, sig_rho: float) -> NDArray[np.float32]:
    """Blob response of the ring residual at one scale, in robust units per radius.

    Parameters
    ----------
    z : ndarray of float32, shape (N_THETA, n_rho)
        Ring residual (:func:`_ring_residual`), NaN where invalid.
    sig_theta, sig_rho : float
        Inner scale of the difference of Gaussians, in angular and radial samples.

    Returns
    -------
    ndarray of float32, shape (N_THETA, n_rho)
        ``|DoG|`` of the clipped residual (inner scale ``sig``, outer ``1.6 sig``) as a per-radius
        robust z-score; 0 where mostly invalid.
    """
    w = np.isfinite(z).astype(np.float32)
    z0 = np.where(w > 0, np.clip(z, -CLIP, CLIP), 0.0).astype(np.float32)
    ws = _smooth(w, sig_theta, sig_rho)
    wl = _smooth(w, 1.6 * sig_theta, 1.6 * sig_rho)
    inner = _smooth(z0 * w, sig_theta, sig_rho) / np.maximum(ws, 1e-3)
    outer = _smooth(z0 * w, 1.6 * sig_theta, 1.6 * sig_rho) / np.maximum(wl, 1e-3)
    a = np.abs(_robust_z(inner - outer))
    a[ws < 0.5] = 0.0
    return a


SIGMA_UM = (2.0, 3.0, 4.5)
"""Inner scales of the difference-of-Gaussians blob filter [µm] (outer: 1.6 times), about the
radius / sqrt(2) of small, middle and large polar bodies."""

COMPACT_UM = 14.0
"""Radial distance beyond which a polar body's anomaly has faded [µm]: a structure that is as
anomalous both that far inside and that far outside (a needle, a pipette) is not a polar body."""


def _anomaly_map(z: NDArray[np.float32], s: float, rc_px: float) -> NDArray[np.float32]:
    """Strongest anomaly over the scales :data:`SIGMA_UM`, minus its radial non-compactness."""
    arc_um = rc_px * s * 2.0 * math.pi / N_THETA
    a = np.max([_anomaly(z, sg / arc_um, sg / DR_UM) for sg in SIGMA_UM], axis=0)
    # a radially long structure: anomalous on both sides beyond COMPACT_UM
    n = a.shape[1]
    k = round(COMPACT_UM / DR_UM)
    if n <= 2 * k:
        return a
    cum_in = np.maximum.accumulate(a, axis=1)
    cum_out = np.maximum.accumulate(a[:, ::-1], axis=1)[:, ::-1]
    inner = np.zeros_like(a)
    outer = np.zeros_like(a)
    inner[:, k:] = cum_in[:, :-k]
    outer[:, :-k] = cum_out[:, k:]
    return a - np.minimum(inner, outer)


def find_polar_body(
    gray: NDArray[np.float32],
    um_per_px: float,
    cyto: Cytoplasm,
    zona: Zona | None,
    exclude: NDArray[np.bool_] | None = None,
) -> PolarBody:
    """Find the polar body: the most compact anomaly of the annulus around the cytoplasm.

    Parameters
    ----------
    gray : ndarray of float32, shape (H, W)
        The whole image, grey in [0, 255] (any affine scale works: the evidence is relative).
    um_per_px : float
        Scale [µm / px].
    cyto : Cytoplasm
        The cytoplasm (step 1); its centre is the centre of the unwrapping and of the angle.
    zona : Zona or None
        The zona's outer edge (step 4), the outer limit of the search; without it a circle 1.3
        times the cytoplasm stands in.
    exclude : ndarray of bool, shape (H, W), optional
        Pixels covered by the pipettes, ignored.

    Returns
    -------
    PolarBody
        Centre, radius, angle about the cytoplasm centre and confidence (``score`` 0.5 at the
        threshold, towards 1 for a clear body).

    Raises
    ------
    DetectionError
        ``"polar body not found: ..."`` when no direction stands out enough.
    ValueError
        On a bad scale, cytoplasm or image.
    """
    s = float(um_per_px)
    g = np.asarray(gray, dtype=np.float32)
    if g.ndim != 2 or min(g.shape) < 16 or not s > 0 or not cyto.radius_px * s > 5.0:
        raise ValueError("find_polar_body: expected a 2-D image, um_per_px > 0, a cytoplasm > 5 µm")
    theta = np.deg2rad(np.arange(N_THETA) * (360.0 / N_THETA))
    rc = float(cyto.radius_px)
    zr = _zona_radius_px(cyto, zona, theta)
    polar, rho = _unwrap(g, s, cyto, float(zr.max()) + 6.0 / s, exclude)
    if np.isnan(polar).mean() > 0.7:
        raise DetectionError("polar body not found: the annulus is mostly outside the image")
    z = _ring_residual(polar)
    a = _anomaly_map(z, s, rc)
    band = (rho[None, :] >= 0.55 * rc) & (rho[None, :] <= (rc + 0.7 * (zr - rc))[:, None])
    a = np.where(band & np.isfinite(polar), a, -np.inf)
    prof = a.max(axis=1)
    ok = np.isfinite(prof)
    if ok.mean() < 0.5:
        raise DetectionError("polar body not found: less than half of the annulus is visible")
    med = float(np.median(prof[ok]))
    spread = 1.4826 * float(np.median(np.abs(prof[ok] - med))) + 1e-6
    i = int(np.argmax(np.where(ok, prof, -np.inf)))
    zpk = (float(prof[i]) - med) / spread
    if zpk < Z_MIN:
        raise DetectionError(
            f"polar body not found: no compact anomaly in the perivitelline space"
            f" ({zpk:.1f} < {Z_MIN:.0f} robust sd)"
        )
    j = int(np.argmax(a[i]))
    return _refine(a, _energy(z, s, rc), i, j, rho, s, cyto, zpk)


def _energy(z: NDArray[np.float32], s: float, rc_px: float) -> NDArray[np.float32]:
    """Local energy of the ring residual: its smoothed magnitude, in robust units per radius.

    Relief contrast (Hoffman, DIC) draws a polar body as a bright half and a dark half along the
    shear; the blob filter's strongest lobe is one half, its magnitude covers both.
    """
    arc_um = rc_px * s * 2.0 * math.pi / N_THETA
    sg = SIGMA_UM[1]
    w = np.isfinite(z).astype(np.float32)
    m = np.where(w > 0, np.abs(np.clip(z, -CLIP, CLIP)), 0.0).astype(np.float32)
    ws = _smooth(w, sg / arc_um, sg / DR_UM)
    e = _robust_z(_smooth(m * w, sg / arc_um, sg / DR_UM) / np.maximum(ws, 1e-3))
    e[ws < 0.5] = 0.0
    return e


def _refine(
    a: NDArray[np.float32],
    e: NDArray[np.float32],
    i: int,
    j: int,
    rho: NDArray[np.float64],
    s: float,
    cyto: Cytoplasm,
    zpk: float,
) -> PolarBody:
    """Centre, radius and confidence of the polar body whose anomaly peaks at (i, j).

    Parameters
    ----------
    a : ndarray of float32, shape (N_THETA, n_rho)
        Anomaly map (``-inf`` outside the search band): the distance from the centre and the
        radius.
    e : ndarray of float32, shape (N_THETA, n_rho)
        Local energy (:func:`_energy`): the direction from the centre.
    i, j : int
        Peak (angle row, radius column).
    rho : ndarray
        Radii of the columns [px].
    s : float
        Scale [µm / px].
    cyto : Cytoplasm
        Centre of the polar image.
    zpk : float
        Peak z-score over the angular profile.

    Returns
    -------
    PolarBody
    """
    peak = float(a[i, j])
    half_t = math.ceil(math.degrees(PB_RADIUS_UM[1] * 1.5 / (s * rho[j])))
    rows = np.arange(i - half_t, i + half_t + 1)
    k = round(PB_RADIUS_UM[1] * 1.5 / DR_UM)
    cols = np.arange(max(j - k, 0), min(j + k + 1, a.shape[1]))
    win = a[rows[:, None] % N_THETA, cols[None, :]]
    w = np.maximum(np.nan_to_num(win - 0.5 * peak, neginf=0.0), 0.0)
    tt = np.deg2rad(rows * (360.0 / N_THETA))[:, None]
    rr = rho[cols][None, :]
    # the distance from the centre from the blob filter's peak region, the direction from the
    # energy's (a relief's bright and dark halves alike)
    ew = e[rows[:, None] % N_THETA, cols[None, :]]
    ew = np.maximum(ew - 0.5 * float(ew.max()), 0.0)
    if not ew.sum() > 0:
        ew = w
    dist = math.hypot((w * rr * np.cos(tt)).sum() / w.sum(), (w * rr * np.sin(tt)).sum() / w.sum())
    direction = math.atan2((ew * np.sin(tt)).sum(), (ew * np.cos(tt)).sum())
    x, y = dist * math.cos(direction), dist * math.sin(direction)
    # area of the half-peak region [µm²], minus the smoothing's blur
    area = float((w > 0).sum()) * DR_UM * (s * rho[j] * math.pi / 180.0)
    r_um = math.sqrt(max(area / math.pi - SIGMA_UM[0] ** 2, 0.0))
    r_um = float(np.clip(r_um, *PB_RADIUS_UM))
    cx, cy = cyto.center_px
    return PolarBody(
        center_px=(cx + x, cy - y),
        radius_px=r_um / s,
        angle_deg=_world_angle_deg(x, -y),
        score=float(zpk / (zpk + Z_MIN)),
        method="annulus",
    )


def detect_polar_body(
    image: NDArray[Any],
    um_per_px: float,
    cytoplasm: Cytoplasm,
    zona: Zona | None = None,
    exclude: NDArray[np.bool_] | None = None,
) -> PolarBody:
    """Find the polar body (step 5) in a micrograph of any type: :func:`find_polar_body`.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Micrograph (grey or BGR; uint8, uint16 or float).
    um_per_px : float
        Scale [µm / px].
    cytoplasm : Cytoplasm
        Result of step 1.
    zona : Zona, optional
        Result of step 4.
    exclude : ndarray of bool, shape (H, W), optional
        Pixels covered by the pipettes.

    Returns
    -------
    PolarBody

    Raises
    ------
    DetectionError
        If no polar body is visible.
    """
    return find_polar_body(as_gray(image), um_per_px, cytoplasm, zona, exclude)
