"""Synthetic bright-field micrographs of a held oocyte, with exact ground truth.

The generator draws the scene of the paper's Fig. 3(a): a porcine oocyte held by suction on the
left, an injection pipette entering from the right. Every image has its own style:

* grey background with a smooth illumination gradient and vignetting;
* the holding pipette as a horizontal glass tube from the left border, with dark outer walls and a
  bright lumen, its tip face tangent to the zona pellucida;
* the zona pellucida as a textured translucent elliptical ring with dark edges and a bright halo;
* dark granular cytoplasm (porcine oocytes are rich in lipid droplets), slightly off-centre;
* the polar body, a smaller granular disc in the perivitelline space, pressed against the zona;
* the injection pipette as a thin glass tip with dark edges and a bevel, entering from the right
  border (the right-angled trapezoid of the simulator: horizontal lower edge, tip at the lower-left
  vertex, bevel at the apex angle 2λ);
* defocus blur, sensor noise, dust, contrast and scale (µm per pixel) drawn per image.

The ground truth follows the detection format of ``DESIGN.md``: pixel coordinates with x right and
y down (pixel centres at integer coordinates, as OpenCV), angles in the world convention
(counter-clockwise from three o'clock, y up). The polar-body angle is measured about the zona
centre, which is the cell centre of the simulator.

Three hard cases can be forced (or are drawn at random by :func:`random_style`): the polar body
near the holding pipette, the injection pipette touching the cell, and low contrast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "HARD_CASES",
    "SynthImage",
    "SynthStyle",
    "random_style",
    "synthesize",
]

HARD_CASES = ("pb_near_holding", "touching", "low_contrast")
"""Names of the hard cases that :class:`SynthStyle` can force."""


@dataclass(frozen=True)
class SynthStyle:
    """Imaging conditions and hard cases of one synthetic micrograph.

    Attributes
    ----------
    um_per_px : float
        Image scale [µm / px].
    background : float
        Mean background grey level [0-255].
    contrast : float
        Multiplier of every structure's deviation from the background (1 = nominal).
    illumination_gradient : float
        Relative brightness change across the image from the illumination gradient.
    vignetting : float
        Relative darkening at the image corners.
    blur_px : float
        Standard deviation of the Gaussian defocus blur [px].
    noise_sigma : float
        Standard deviation of the additive sensor noise [grey levels].
    n_dust : int
        Number of dust particles.
    hard_cases : tuple of str
        Hard cases to force, a subset of :data:`HARD_CASES`.
    """

    um_per_px: float = 0.6
    background: float = 175.0
    contrast: float = 1.0
    illumination_gradient: float = 0.1
    vignetting: float = 0.2
    blur_px: float = 1.0
    noise_sigma: float = 3.0
    n_dust: int = 4
    hard_cases: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.hard_cases) - set(HARD_CASES))
        if unknown:
            raise ValueError(
                f"unknown hard case(s) {', '.join(unknown)}; valid: {', '.join(HARD_CASES)}"
            )
        if not 0.05 <= self.um_per_px <= 10.0:
            raise ValueError(f"um_per_px = {self.um_per_px!r} is outside [0.05, 10]")


def random_style(rng: np.random.Generator, hard_case_prob: float = 0.15) -> SynthStyle:
    """Draw the imaging style of one image.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    hard_case_prob : float, default 0.15
        Probability of each hard case, drawn independently.

    Returns
    -------
    SynthStyle
    """
    hard = tuple(h for h in HARD_CASES if rng.random() < hard_case_prob)
    low = "low_contrast" in hard
    return SynthStyle(
        um_per_px=float(rng.uniform(0.45, 0.75)),
        background=float(rng.uniform(140.0, 200.0)),
        contrast=float(rng.uniform(0.35, 0.5) if low else rng.uniform(0.6, 1.2)),
        illumination_gradient=float(rng.uniform(0.0, 0.25)),
        vignetting=float(rng.uniform(0.05, 0.35)),
        blur_px=float(rng.uniform(0.4, 1.8)),
        noise_sigma=float(rng.uniform(1.0, 6.0)),
        n_dust=int(rng.integers(0, 9)),
        hard_cases=hard,
    )


@dataclass(frozen=True)
class SynthImage:
    """One synthetic micrograph and its ground truth.

    Attributes
    ----------
    image : ndarray of uint8, shape (H, W)
        The grey micrograph.
    truth : dict
        Ground truth in the detection format of ``DESIGN.md`` (``cytoplasm``, ``zona``,
        ``holding_pipette``, ``injection_pipette``, ``polar_body``) plus ``um_per_px`` and
        ``style``.
    polar_body_mask : ndarray of bool, shape (H, W)
        Pixels inside the polar body (the U-Net's training target).
    style : SynthStyle
        The imaging conditions used.
    """

    image: NDArray[np.uint8]
    truth: dict[str, Any]
    polar_body_mask: NDArray[np.bool_]
    style: SynthStyle = field(default_factory=SynthStyle)


def _inside(sd: NDArray[np.float64], aa: float = 0.7) -> NDArray[np.float64]:
    """Anti-aliased indicator of ``sd < 0`` (signed distance in px)."""
    return np.clip(0.5 - sd / (2.0 * aa), 0.0, 1.0)


def _line(sd: NDArray[np.float64], width: float) -> NDArray[np.float64]:
    """Soft line profile along the contour ``sd = 0``."""
    return np.exp(-((sd / width) ** 2))


def _ellipse_sd(
    x: NDArray[np.float64], y: NDArray[np.float64], a: float, b: float, angle_img: float
) -> NDArray[np.float64]:
    """Approximate signed distance [px] to an ellipse centred at the origin (image frame)."""
    c, s = math.cos(angle_img), math.sin(angle_img)
    xr = x * c + y * s
    yr = -x * s + y * c
    rho = np.sqrt((xr / a) ** 2 + (yr / b) ** 2)
    grad = np.sqrt((xr / a**2) ** 2 + (yr / b**2) ** 2) / np.maximum(rho, 1e-9)
    return (rho - 1.0) / np.maximum(grad, 1e-9)


def _ellipse_radius(a: float, b: float, angle: float) -> float:
    """Distance from the centre to an ellipse along a direction ``angle`` from its major axis."""
    return a * b / math.hypot(b * math.cos(angle), a * math.sin(angle))


def _texture(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> NDArray:
    """Zero-mean, unit-variance smooth random texture."""
    n = rng.standard_normal(shape).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), sigma_px)
    return (n - n.mean()) / (n.std() + 1e-6)


def synthesize(
    rng: np.random.Generator,
    style: SynthStyle | None = None,
    shape: tuple[int, int] = (480, 640),
) -> SynthImage:
    """Draw one synthetic bright-field micrograph with its ground truth.

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness (scene and, when ``style`` is None, the style).
    style : SynthStyle, optional
        Imaging conditions; drawn with :func:`random_style` when omitted.
    shape : tuple of int, default (480, 640)
        Image shape (H, W) [px].

    Returns
    -------
    SynthImage
    """
    if style is None:
        style = random_style(rng)
    h, w = shape
    s = style.um_per_px
    hard = set(style.hard_cases)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)

    # --- scene geometry in µm, then px --------------------------------------------------------
    b_um = rng.uniform(60.0, 65.0)  # zona outer semi-minor axis (cell_minor_axis_um / 2)
    a_um = b_um * rng.uniform(1.0, 1.05)
    theta_w = rng.uniform(-math.pi / 2, math.pi / 2)  # major-axis direction, world
    zona_t_um = rng.uniform(7.0, 11.0)
    pvs_um = rng.uniform(3.0, 7.0)
    r_pb_um = rng.uniform(7.5, 10.0)
    a, b = a_um / s, b_um / s
    theta_img = -theta_w
    # horizontal half-extent of the rotated ellipse
    x_ext = math.sqrt((a * math.cos(theta_img)) ** 2 + (b * math.sin(theta_img)) ** 2)
    y_ext = math.sqrt((a * math.sin(theta_img)) ** 2 + (b * math.cos(theta_img)) ** 2)
    cx = rng.uniform(max(0.36 * w, x_ext + 40.0), max(0.5 * w, x_ext + 45.0))
    cy = rng.uniform(0.45 * h, 0.55 * h)
    cy = float(np.clip(cy, y_ext + 8.0, h - y_ext - 8.0))
    ai, bi = a - zona_t_um / s, b - zona_t_um / s  # inner zona edge

    off = rng.uniform(0.0, 1.5) / s
    off_dir = rng.uniform(0.0, 2 * math.pi)
    ccx, ccy = cx + off * math.cos(off_dir), cy + off * math.sin(off_dir)
    r_c = bi - pvs_um / s - off

    if "pb_near_holding" in hard:
        phi_w = math.pi + rng.uniform(-0.4, 0.4)
    else:
        phi_w = rng.uniform(-math.pi, math.pi)
    phi_w = math.atan2(math.sin(phi_w), math.cos(phi_w))
    r_pb = r_pb_um / s
    d_pb = _ellipse_radius(ai, bi, phi_w - theta_w) - r_pb - rng.uniform(0.0, 0.8) / s
    pbx, pby = cx + d_pb * math.cos(phi_w), cy - d_pb * math.sin(phi_w)

    hold_axis = cy + rng.uniform(-3.0, 3.0) / s
    hold_r_out = rng.uniform(48.0, 52.0) / s
    hold_r_in = rng.uniform(10.0, 20.0) / s
    hold_x = cx - x_ext  # tip face tangent to the zona

    inj_d = rng.uniform(18.0, 22.0) / s  # outer diameter
    half_apex = math.radians(rng.uniform(25.0, 35.0))
    bevel_dx = inj_d / math.tan(2 * half_apex)
    if "touching" in hard:
        # tip on the zona's outer edge, slightly indenting it, on the right half
        # upper-right quadrant: the body runs right of the tip and stays off the cell
        psi = rng.uniform(0.0, 1.1)
        r_edge = _ellipse_radius(a, b, psi - theta_w)
        depth = rng.uniform(0.0, 2.0) / s
        tx = cx + (r_edge - depth) * math.cos(psi)
        ty = cy - (r_edge - depth) * math.sin(psi)
    else:
        ty = rng.uniform(cy - 1.2 * y_ext, cy + 1.2 * y_ext + inj_d)
        ty = float(np.clip(ty, inj_d + 10.0, h - 10.0))
        # right boundary of the zona over the pipette's rows
        rows = np.linspace(ty - inj_d, ty, 12) - cy
        xs = []
        for r in rows:
            # solve the rotated ellipse for x at height r: quadratic in x
            c, sn = math.cos(theta_img), math.sin(theta_img)
            qa = (c / a) ** 2 + (sn / b) ** 2
            qb = 2 * r * c * sn * (1 / a**2 - 1 / b**2)
            qc = (r * sn / a) ** 2 + (r * c / b) ** 2 - 1
            disc = qb * qb - 4 * qa * qc
            if disc > 0:
                xs.append((-qb + math.sqrt(disc)) / (2 * qa))
        x_right = cx + (max(xs) if xs else -x_ext)
        x_right = max(x_right, cx - x_ext) + 4.0 / s  # halo clearance
        tx = x_right + rng.uniform(5.0, 90.0) / s
        tx = float(min(tx, w - bevel_dx - max(30.0, 1.5 * inj_d)))
    tx, ty = float(tx), float(ty)

    # --- transmission map T (1 = background) --------------------------------------------------
    t = np.ones(shape, dtype=np.float64)
    sd_out = _ellipse_sd(xx - cx, yy - cy, a, b, theta_img)
    sd_in = _ellipse_sd(xx - cx, yy - cy, ai, bi, theta_img)
    halo_w = rng.uniform(2.0, 5.0) / s
    t += rng.uniform(0.05, 0.18) * np.exp(-((np.maximum(sd_out, 0.0) / halo_w) ** 2)) * (sd_out > 0)
    ring = _inside(sd_out) * (1.0 - _inside(sd_in))
    zona_level = rng.uniform(0.78, 0.9)
    zona_tex = _texture(rng, shape, rng.uniform(0.8, 1.6))
    t = t * (1 - ring) + ring * (zona_level + 0.035 * zona_tex)
    line_w = max(0.6 / s, 0.8)
    t -= rng.uniform(0.18, 0.35) * _line(sd_out, line_w)
    t -= rng.uniform(0.08, 0.2) * _line(sd_in, line_w)
    inner = _inside(sd_in)
    pvs_level = rng.uniform(0.9, 1.0)
    t = t * (1 - inner) + inner * pvs_level

    sd_pb = np.hypot(xx - pbx, yy - pby) - r_pb
    gap = rng.uniform(0.8, 2.0) / s
    sd_c = np.maximum(np.hypot(xx - ccx, yy - ccy) - r_c, -(sd_pb - gap))
    cyto = _inside(sd_c)
    c_level = rng.uniform(0.3, 0.48)
    granules = _texture(rng, shape, rng.uniform(0.7, 1.5) / max(s / 0.6, 0.5))
    big = _texture(rng, shape, 6.0 / s)
    t = t * (1 - cyto) + cyto * (c_level + 0.09 * granules + 0.04 * big)
    t -= 0.12 * _line(sd_c, line_w)
    pb = _inside(sd_pb)
    pb_level = c_level + rng.uniform(0.08, 0.2)
    pb_tex = _texture(rng, shape, rng.uniform(0.7, 1.3))
    t = t * (1 - pb) + pb * (pb_level + 0.08 * pb_tex)
    t -= rng.uniform(0.08, 0.18) * _line(sd_pb, line_w)

    # holding pipette: tube from the left border to the tip face at hold_x
    dy = np.abs(yy - hold_axis)
    sd_tube = np.maximum(dy - hold_r_out, xx - hold_x)  # inside the outer outline
    wall = _inside(sd_tube) * (1.0 - _inside(dy - hold_r_in))
    lumen = _inside(sd_tube) * _inside(dy - hold_r_in)
    wall_level = rng.uniform(0.72, 0.9)
    t = t * (1 - wall) + wall * (wall_level + 0.05 * (dy - hold_r_in) / (hold_r_out - hold_r_in))
    t = t * (1 - lumen) + lumen * rng.uniform(1.0, 1.08)
    face = np.exp(-(((xx - hold_x) / line_w) ** 2)) * (dy <= hold_r_out) * (dy >= hold_r_in)
    outer_line = np.exp(-(((dy - hold_r_out) / (1.5 * line_w)) ** 2)) * (xx <= hold_x)
    inner_line = np.exp(-(((dy - hold_r_in) / line_w) ** 2)) * (xx <= hold_x)
    t -= rng.uniform(0.3, 0.5) * outer_line + rng.uniform(0.1, 0.25) * (inner_line + face)

    # injection pipette: lower edge y = ty (image), upper edge ty - inj_d, bevel from the tip
    n_bevel = np.array([-inj_d, -bevel_dx]) / math.hypot(inj_d, bevel_dx)  # outward normal
    sd_low = yy - ty
    sd_up = (ty - inj_d) - yy
    sd_bev = (xx - tx) * n_bevel[0] + (yy - ty) * n_bevel[1]
    sd_inj = np.maximum(np.maximum(sd_low, sd_up), sd_bev)
    inj = _inside(sd_inj)
    wall_t = 0.28 * inj_d
    inj_lumen = _inside(sd_inj + wall_t)
    t = t * (1 - inj) + inj * rng.uniform(0.82, 0.95)
    t = t * (1 - inj_lumen) + inj_lumen * rng.uniform(1.0, 1.1)
    t -= rng.uniform(0.3, 0.55) * _line(sd_inj, line_w) * (xx > tx - 2 * line_w)
    t -= 0.12 * _line(sd_inj + wall_t, line_w) * (xx > tx)

    # dust: small dark specks and out-of-focus rings
    for _ in range(style.n_dust):
        dx0, dy0 = rng.uniform(0, w), rng.uniform(0, h)
        rr = rng.uniform(1.0, 6.0) / s
        dist = np.hypot(xx - dx0, yy - dy0)
        if rng.random() < 0.6:
            t -= rng.uniform(0.05, 0.3) * np.exp(-((dist / rr) ** 2))
        else:
            t -= rng.uniform(0.03, 0.12) * _line(dist - 2 * rr, 1.0 / s)

    # --- optics and sensor -----------------------------------------------------------------------
    t = 1.0 + style.contrast * (t - 1.0)
    g_dir = rng.uniform(0, 2 * math.pi)
    u = ((xx - w / 2) * math.cos(g_dir) + (yy - h / 2) * math.sin(g_dir)) / max(h, w)
    r2 = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
    illum = (1.0 + style.illumination_gradient * u) * (1.0 - style.vignetting * r2)
    img = style.background * illum * t
    if style.blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_px)
    img = (
        img
        + rng.normal(0.0, style.noise_sigma, shape)
        + rng.normal(0.0, 1.0, shape) * np.sqrt(np.maximum(img, 0.0) / 40.0)
    )
    image = np.clip(np.rint(img), 0, 255).astype(np.uint8)

    pb_angle_deg = math.degrees(math.atan2(-(pby - cy), pbx - cx))
    zona_angle = math.degrees(theta_w)
    major, minor = (a, b) if a >= b else (b, a)
    truth: dict[str, Any] = {
        "cytoplasm": {"center_px": [ccx, ccy], "radius_px": r_c},
        "zona": {"center_px": [cx, cy], "axes_px": [major, minor], "angle_deg": zona_angle},
        "holding_pipette": {
            "bbox_px": [0.0, hold_axis - hold_r_out, hold_x, hold_axis + hold_r_out]
        },
        "injection_pipette": {"tip_px": [tx, ty]},
        "polar_body": {"center_px": [pbx, pby], "radius_px": r_pb, "angle_deg": pb_angle_deg},
        "um_per_px": s,
        "half_apex_deg": math.degrees(half_apex),
        "injection_outer_diameter_px": inj_d,
        "style": {k: v for k, v in style.__dict__.items() if k != "hard_cases"}
        | {"hard_cases": list(style.hard_cases)},
    }
    return SynthImage(image=image, truth=truth, polar_body_mask=sd_pb < 0, style=style)


def with_hard_cases(style: SynthStyle, *cases: str) -> SynthStyle:
    """Return ``style`` with some hard cases forced (low contrast also lowers the contrast)."""
    out = replace(style, hard_cases=tuple(sorted(set(style.hard_cases) | set(cases))))
    if "low_contrast" in cases:
        out = replace(out, contrast=min(out.contrast, 0.42))
    return out
