"""The whole detection pipeline of Fig. 3, the scene file (step 6) and the overlay for people.

:func:`detect` runs steps 1-5 on one image and returns a :class:`Detection` that keeps the result,
the confidence and the status of every step: a step that finds nothing is reported by its
one-line reason and the steps that do not depend on it still run (the pipettes, the zona and the
polar body need the cytoplasm). Two methods find the structures:

* ``"classical"``: the image-processing steps of :mod:`calibration.cell` (cytoplasm and zona),
  :mod:`calibration.glass` (holding and injection pipettes) and :mod:`calibration.polar_body`,
  designed on the appearance of real micrographs;
* ``"learned"``: the segmentation network of :mod:`calibration.segment`, with the geometry
  fitted on its masks;
* ``"auto"`` (the default, the best of the three on the real development images): the classical
  steps, and where they find no polar body the network's, if it is confident
  (:data:`LEARNED_POLAR_BODY_SCORE`); the network runs through OpenCV (its ONNX export), so
  torch is not imported.

The scale may be left out: it is then estimated from the cytoplasm's size in pixels and the
species' cytoplasm diameter (:func:`estimate_scale`). A given scale at which the cell's size is
outside the species' range gets a warning that names the likely scale.

:func:`scene_from_detection` converts pixels to the simulator's world frame (origin at the zona
centre, +x right, +y up, micrometres):

    x_um = (x_px - cx_px) * um_per_px,    y_um = -(y_px - cy_px) * um_per_px.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.cell import find_cytoplasm, find_zona
from calibration.detect import (
    CYTOPLASM_RADIUS_UM,
    Cytoplasm,
    DetectionError,
    Expected,
    HoldingPipette,
    InjectionPipette,
    Zona,
    _check_scale,
    as_gray,
)
from calibration.glass import find_holding_pipette, find_injection_pipette
from calibration.polar_body import PolarBody, find_polar_body
from cellsim.errors import CellsimError
from cellsim.params import load_preset
from cellsim.scene import Scene

__all__ = [
    "IMAGE_SUFFIXES",
    "METHODS",
    "STEPS",
    "VIDEO_SUFFIXES",
    "Detection",
    "angle_error_deg",
    "detect",
    "draw_overlay",
    "estimate_scale",
    "load_image",
    "scene_from_detection",
]

STEPS = ("cytoplasm", "holding_pipette", "injection_pipette", "zona", "polar_body")
"""Detection steps, in the order they run (the keys of the detection JSON)."""

METHODS = ("auto", "classical", "learned")
"""Ways to find the structures (see the module docstring)."""

LEARNED_POLAR_BODY_SCORE = 0.8
"""``method="auto"``: where the classical step finds no polar body, the learned detector's is
taken if its confidence is at least this. On 80 generated images (seed 4242, never used in
training or tuning) this finds 58 of 69 polar bodies instead of 50, 49 instead of 41 within 5°,
and adds no false positive on the 11 without one (the learned detector alone reports none of
them at this confidence)."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
"""Image files that a folder scan picks up."""

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".gif")
"""Files read as videos."""

WORK_UM_PER_PX = 0.4
"""Finer images are downscaled to this scale before detection [µm / px] (speed; every step works
at 1 µm / px or coarser)."""

SCALE_SEARCH_SIDE_PX = 240.0
"""With no scale given, the cytoplasm is searched on the image resampled to this shorter side."""

SCALE_TOLERANCE = 0.15
"""A given scale is questioned when the cytoplasm's radius is this fraction outside the
species' range."""


@dataclass(frozen=True)
class Detection:
    """The result of every detection step on one image.

    Attributes
    ----------
    um_per_px : float
        Image scale [µm / px], given or estimated.
    image_shape : tuple of int
        (H, W) [px].
    cytoplasm, holding_pipette, injection_pipette, zona, polar_body
        Step results in image pixels, each with a ``score``; None where not found.
    status : Mapping[str, str]
        ``"ok"`` or the one-line reason, for every step of :data:`STEPS`.
    elapsed_s : float
        Wall time of the detection [s].
    scale_source : str
        ``"given"`` or ``"estimated"`` (from the species' cytoplasm diameter).
    warnings : tuple of str
        One-line warnings (a scale that does not fit the species' sizes).
    method : str
        One of :data:`METHODS`.
    """

    um_per_px: float
    image_shape: tuple[int, int]
    cytoplasm: Cytoplasm | None = None
    holding_pipette: HoldingPipette | None = None
    injection_pipette: InjectionPipette | None = None
    zona: Zona | None = None
    polar_body: PolarBody | None = None
    status: Mapping[str, str] = field(default_factory=dict)
    elapsed_s: float = 0.0
    scale_source: str = "given"
    warnings: tuple[str, ...] = ()
    method: str = METHODS[0]

    @property
    def ok(self) -> bool:
        """Every step succeeded."""
        return all(self.status.get(k) == "ok" for k in STEPS)

    @property
    def failures(self) -> list[str]:
        """One-line reasons of the failed steps, in step order."""
        return [self.status[k] for k in STEPS if self.status.get(k, "ok") != "ok"]

    def to_dict(self) -> dict[str, Any]:
        """Detection JSON (a missing structure is null) plus status, scale and warnings."""
        out: dict[str, Any] = {}
        for k in STEPS:
            v = getattr(self, k)
            out[k] = None if v is None else v.to_dict()
        out["status"] = dict(self.status)
        out["um_per_px"] = self.um_per_px
        out["scale_source"] = self.scale_source
        out["warnings"] = list(self.warnings)
        out["method"] = self.method
        out["image_shape_px"] = list(self.image_shape)
        return out


def _scaled(obj: Any, f: float) -> Any:
    """Scale a step result's pixel quantities by ``f`` (from working to image pixels)."""
    if obj is None or f == 1.0:
        return obj
    changes: dict[str, Any] = {}
    for fld in dataclasses.fields(obj):
        v = getattr(obj, fld.name)
        if fld.name in ("center_px", "tip_px", "upper_left_px"):
            changes[fld.name] = _sp(v, f)
        elif fld.name in ("radius_px", "outer_diameter_px"):
            changes[fld.name] = v * f
        elif fld.name == "axes_px":
            changes[fld.name] = (v[0] * f, v[1] * f)
        elif fld.name == "bbox_px":
            changes[fld.name] = tuple(c * f for c in v)
    return dataclasses.replace(obj, **changes)


def _sp(p: tuple[float, float], f: float) -> tuple[float, float]:
    # pixel centres at integer coordinates: x_img = (x_work + 0.5) * f - 0.5
    return ((p[0] + 0.5) * f - 0.5, (p[1] + 0.5) * f - 0.5)


def species_cytoplasm_radius_um(species: str) -> tuple[float, float]:
    """The species preset's range of the cytoplasm's radius [µm].

    Parameters
    ----------
    species : str
        A shipped preset name or a preset TOML path; its ``[vision]`` table gives
        ``cytoplasm_diameter_um``.

    Returns
    -------
    tuple of float
        (low, high) [µm].

    Raises
    ------
    CellsimError
        If the preset is unknown or has no cytoplasm diameter.
    """
    preset = load_preset(species)
    if "cytoplasm_diameter_um" not in preset.vision:
        raise CellsimError(f"species preset {species!r} has no vision.cytoplasm_diameter_um")
    lo, hi = preset.vision["cytoplasm_diameter_um"]
    return 0.5 * lo, 0.5 * hi


def estimate_scale(gray: NDArray[np.float32], species: str = "porcine") -> float:
    """Estimate the image scale from the cytoplasm's size and the species' cytoplasm diameter.

    The cytoplasm is searched at any radius from 8 % to 50 % of the image's shorter side; the
    scale is the species' mean cytoplasm radius over the radius found in pixels.

    Parameters
    ----------
    gray : ndarray of float32, shape (H, W)
        Grey image.
    species : str, default "porcine"
        Species preset.

    Returns
    -------
    float
        Scale [µm / px].

    Raises
    ------
    DetectionError
        If no cytoplasm is found at any size.
    """
    lo, hi = species_cytoplasm_radius_um(species)
    s0 = SCALE_SEARCH_SIDE_PX / min(gray.shape)
    side = SCALE_SEARCH_SIDE_PX
    cyto = find_cytoplasm(gray, s0, (0.08 * side, 0.5 * side))
    return 0.5 * (lo + hi) / cyto.radius_px


def _scale_warning(
    g: NDArray[np.float32], cyto: Any, s: float, f: float, species: str
) -> str | None:
    """A one-line warning when the cytoplasm's radius at scale ``s`` does not fit the species.

    ``g`` is the working image, ``s`` its scale, ``f`` the factor from its pixels to the user's
    image (whose scale is ``s / f``). The likely scale comes from a search at any size
    (:func:`estimate_scale`): the cytoplasm found within the accepted radii at a wrong scale is
    likely a wrong ring.
    """
    lo, hi = species_cytoplasm_radius_um(species)
    r_um = cyto.radius_px * s
    if (1 - SCALE_TOLERANCE) * lo <= r_um <= (1 + SCALE_TOLERANCE) * hi:
        return None
    given = f"the cytoplasm's radius is {r_um:.0f} µm at {s / f:g} µm/px, outside the {species}"
    try:
        likely = estimate_scale(g, species) / f
    except DetectionError:
        return f"{given} range {lo:.0f}-{hi:.0f} µm: check --um-per-px"
    return f"{given} range {lo:.0f}-{hi:.0f} µm: the likely scale is {likely:.3g} µm/px"


def detect(
    image: NDArray[Any],
    um_per_px: float | None = None,
    *,
    method: str = METHODS[0],
    species: str = "porcine",
    weights: str | Path | None = None,
    radius_range_um: tuple[float, float] = CYTOPLASM_RADIUS_UM,
    cytoplasm_near: Expected | None = None,
    tip_near: Expected | None = None,
) -> Detection:
    """Run detection steps 1-5 on one micrograph.

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 3) or (H, W, 4)
        Micrograph: grey or BGR(A), uint8, uint16 or float.
    um_per_px : float, optional
        Scale [µm / px]; estimated with :func:`estimate_scale` when None.
    method : {"auto", "classical", "learned"}, default "auto"
        How the structures are found (see the module docstring).
    species : str, default "porcine"
        Species preset whose cytoplasm diameter estimates or checks the scale.
    weights : path-like, optional
        Segmentation-network weights for ``"learned"`` and ``"auto"`` (default: the shipped
        ones).
    radius_range_um : tuple of float, default :data:`calibration.detect.CYTOPLASM_RADIUS_UM`
        Accepted cytoplasm radius [µm] (classical method; a tracker narrows it).
    cytoplasm_near, tip_near : Expected, optional
        Where a tracker expects the cytoplasm's centre and the injection pipette's tip, in the
        image's pixels (classical method): the search keeps to those discs, which is faster
        and cannot pick a neighbouring cell or a stray line.

    Returns
    -------
    Detection
        Never raises for a structure that is not found: see :attr:`Detection.status`.

    Raises
    ------
    ValueError
        If ``um_per_px`` is not a positive number, the array is not a usable image (too small,
        too large, uniform, not numeric) or ``method`` is unknown.
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"method {method!r}: expected one of {', '.join(map(repr, METHODS))}")
    g = clear_frame(as_gray(image))
    h, w = g.shape
    source, notes = "given", []
    if um_per_px is None:
        try:
            um_per_px, source = estimate_scale(g, species), "estimated"
        except DetectionError as exc:
            status = dict.fromkeys(STEPS, f"{exc} (at any scale)")
            return Detection(1.0, (h, w), status=status, scale_source="estimated", method=method)
    _check_scale(um_per_px)
    g, f, s = _working_image(g, float(um_per_px))
    if method == "learned":
        from calibration.segment import detect_learned

        res, status = detect_learned(g, s, weights=weights)
    else:
        near = tuple(None if e is None else e.scaled(f) for e in (cytoplasm_near, tip_near))
        res, status = _classical_steps(g, s, radius_range_um, *near)
        if method == "auto" and res["polar_body"] is None and res["cytoplasm"] is not None:
            _learned_polar_body(g, s, res, status, weights)
    if res.get("cytoplasm") is not None and source == "given":
        warning = _scale_warning(g, res["cytoplasm"], s, f, species)
        notes += [warning] if warning else []
    return Detection(
        um_per_px=float(um_per_px),
        image_shape=(h, w),
        status=status,
        elapsed_s=time.perf_counter() - t0,
        scale_source=source,
        warnings=tuple(notes),
        method=method,
        **{k: _scaled(res.get(k), f) for k in STEPS},
    )


def clear_frame(g: NDArray[np.float32], max_fraction: float = 0.03) -> NDArray[np.float32]:
    """Replace a frame line along the image border by the image just inside it.

    Figures, video grabbers and some cameras draw a dark or bright line of a few pixels along
    the border; every step would see it as a perfect straight edge. From each side, rows (or
    columns) whose mean differs from that of the image just inside by more than 20 grey levels
    are overwritten with the first row (or column) that does not, up to ``max_fraction`` of the
    image's size.

    Parameters
    ----------
    g : ndarray of float32, shape (H, W)
        Grey image.
    max_fraction : float, default 0.03
        Largest width of a frame, as a fraction of the image's side.

    Returns
    -------
    ndarray of float32, shape (H, W)
        A copy with the frame lines replaced.
    """
    out = g.copy()
    for arr in (out, out.T):  # rows, then columns (the transpose is a view)
        n = arr.shape[0]
        depth = max(1, int(max_fraction * n))
        for side in (1, -1):
            rows = list(range(depth)) if side == 1 else [n - 1 - i for i in range(depth)]
            ref = float(np.median(arr[rows[-1] + side * np.arange(1, 6)]))
            bad = [r for r in rows if abs(float(arr[r].mean()) - ref) > 20.0]
            if not bad:
                continue
            last = max(bad, key=lambda r: side * r)
            arr[bad] = arr[last + side]
    return out


def _working_image(g: NDArray[np.float32], s: float) -> tuple[NDArray[np.float32], float, float]:
    """The image downscaled to :data:`WORK_UM_PER_PX` if finer, the factor back, its scale."""
    if s >= WORK_UM_PER_PX:
        return g, 1.0, s
    h, w = g.shape
    f = WORK_UM_PER_PX / s
    small = cv2.resize(g, (round(w / f), round(h / f)), interpolation=cv2.INTER_AREA)
    f = w / small.shape[1]
    return small, f, s * f


def _classical_steps(
    g: NDArray[np.float32],
    s: float,
    radius_range_um: tuple[float, float],
    cytoplasm_near: Expected | None = None,
    tip_near: Expected | None = None,
) -> tuple[dict[str, Any], dict[str, str]]:
    """Steps 1-5 by image processing; results in ``g``'s pixels and per-step status."""
    res: dict[str, Any] = dict.fromkeys(STEPS)
    status: dict[str, str] = {}

    def run(name: str, fn: Any, *args: Any, **kw: Any) -> Any:
        try:
            res[name] = fn(*args, **kw)
            status[name] = "ok"
        except DetectionError as exc:
            status[name] = str(exc)
        return res[name]

    cyto = run("cytoplasm", find_cytoplasm, g, s, radius_range_um, cytoplasm_near)
    if cyto is None:
        for k in STEPS[1:]:
            status[k] = f"{k.replace('_', ' ')} not searched: the cytoplasm was not found"
        return res, status
    hold = run("holding_pipette", find_holding_pipette, g, s, cyto, None)
    inj = run("injection_pipette", find_injection_pipette, g, s, cyto, None, tip_near)
    blocked = glass_mask(g.shape, s, hold, inj)
    zona = run("zona", find_zona, g, s, cyto, blocked)
    run("polar_body", find_polar_body, g, s, cyto, zona, exclude=blocked)
    return res, status


def _learned_polar_body(
    g: NDArray[np.float32],
    s: float,
    res: dict[str, Any],
    status: dict[str, str],
    weights: str | Path | None,
) -> None:
    """Take the learned detector's polar body where the classical step found none (in place).

    The network's polar body (:func:`calibration.segment.learned_polar_body`, searched around the
    classical cytoplasm and its angle measured about that centre, like every other step's)
    counts only at :data:`LEARNED_POLAR_BODY_SCORE` or above. Without the network's weights
    nothing changes.
    """
    from calibration.segment import default_weights_path, learned_polar_body

    if weights is None and not default_weights_path().is_file():
        return
    pb, _ = learned_polar_body(g, s, res["cytoplasm"], weights=weights)
    if pb is None or pb.score < LEARNED_POLAR_BODY_SCORE:
        if pb is not None:
            status["polar_body"] += (
                f"; the learned detector's has confidence {pb.score:.2f}"
                f" < {LEARNED_POLAR_BODY_SCORE}"
            )
        return
    res["polar_body"] = pb
    status["polar_body"] = "ok"


def glass_mask(
    shape: tuple[int, int],
    um_per_px: float,
    holding: HoldingPipette | None,
    injection: InjectionPipette | None,
    margin_um: float = 3.0,
) -> NDArray[np.bool_]:
    """Pixels covered by the pipettes, grown by ``margin_um``.

    Parameters
    ----------
    shape : tuple of int
        (H, W) [px].
    um_per_px : float
        Scale [µm / px].
    holding, injection : HoldingPipette or InjectionPipette, optional
        Detected pipettes; the needle runs from its tip to the right border along the line
        through its tip and its upper-left vertex's height.
    margin_um : float, default 3.0
        Growth [µm].

    Returns
    -------
    ndarray of bool, shape (H, W)
    """
    h, w = shape
    m = np.zeros((h, w), dtype=np.uint8)
    pad = margin_um / um_per_px
    if holding is not None:
        x0, y0, x1, y1 = holding.bbox_px
        p0 = (max(0, math.floor(x0 - pad)), max(0, math.floor(y0 - pad)))
        p1 = (min(w - 1, math.ceil(x1 + pad)), min(h - 1, math.ceil(y1 + pad)))
        cv2.rectangle(m, p0, p1, 1, -1)
    if injection is not None:
        tx, ty = injection.tip_px
        cy = 0.5 * (ty + injection.upper_left_px[1])
        width = max(1, round(injection.outer_diameter_px + 2 * pad))
        cv2.line(m, (round(tx), round(cy)), (w - 1, round(cy)), 1, width)
        cv2.circle(m, (round(tx), round(ty)), max(1, round(pad)), 1, -1)
    return m.astype(bool)


def scene_from_detection(det: Detection, source: Mapping[str, Any] | None = None) -> Scene:
    """The simulator scene of a detection (step 6): geometry in the world frame.

    The cell centre is the zona's centre; the fixed parameters are the measured geometry
    (``cell_minor_axis_um``, ``ellipticity``, ``polar_body_diameter_um``,
    ``holding_outer_diameter_um``, ``injection_outer_diameter_um``) when detected; mechanics keep
    the environment's randomisation.

    Parameters
    ----------
    det : Detection
        Needs at least the zona (and the cytoplasm it depends on) and the polar body.
    source : Mapping, optional
        Provenance stored in the scene (image name, ...).

    Returns
    -------
    Scene

    Raises
    ------
    DetectionError
        If the zona or the polar body was not found.
    """
    if det.zona is None:
        raise DetectionError(f"no scene: {det.status.get('zona', 'zona not found')}")
    if det.polar_body is None:
        raise DetectionError(f"no scene: {det.status.get('polar_body', 'polar body not found')}")
    s = det.um_per_px
    cx, cy = det.zona.center_px
    a, b = det.zona.axes_px
    params: dict[str, float] = {
        "cell_minor_axis_um": 2.0 * b * s,
        "ellipticity": float(min(max(a / b, 1.0), 1.999)),
        "polar_body_diameter_um": float(min(2.0 * det.polar_body.radius_px * s, 1.9 * b * s)),
    }
    if det.holding_pipette is not None:
        params["holding_outer_diameter_um"] = det.holding_pipette.outer_diameter_px * s
    tip = None
    if det.injection_pipette is not None:
        params["injection_outer_diameter_um"] = det.injection_pipette.outer_diameter_px * s
        tx, ty = det.injection_pipette.tip_px
        tip = ((tx - cx) * s, -(ty - cy) * s)
    src = {"um_per_px": s, "detector": "cellsim calibrate detect"}
    src.update(dict(source or {}))
    return Scene(
        params=params,
        major_axis_angle_deg=det.zona.angle_deg,
        polar_angle_deg=det.polar_body.angle_deg,
        pipette_tip_um=tip,
        source=src,
    )


def draw_overlay(image: NDArray[Any], det: Detection) -> NDArray[np.uint8]:
    """Draw every detection on the image for a person to check.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        The micrograph.
    det : Detection
        Its detection.

    Returns
    -------
    ndarray of uint8, shape (H, W, 3)
        BGR image: cytoplasm green, zona yellow, holding pipette blue, injection tip red,
        polar body magenta, with the status of failed steps written at the top.
    """
    g = as_gray(image)
    bgr = cv2.cvtColor(np.clip(g, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    sh = 4
    k = float(1 << sh)

    def pt(p: tuple[float, float]) -> tuple[int, int]:
        return (round(p[0] * k), round(p[1] * k))

    aa = cv2.LINE_AA
    if det.cytoplasm is not None:
        c = det.cytoplasm
        cv2.circle(bgr, pt(c.center_px), round(c.radius_px * k), (0, 200, 0), 1, aa, sh)
        cv2.drawMarker(bgr, tuple(round(v) for v in c.center_px), (0, 200, 0), cv2.MARKER_CROSS, 8)
    if det.zona is not None:
        z = det.zona
        cv2.ellipse(
            bgr,
            pt(z.center_px),
            (round(z.axes_px[0] * k), round(z.axes_px[1] * k)),
            -z.angle_deg,
            0,
            360,
            (0, 220, 255),
            1,
            aa,
            sh,
        )
    if det.holding_pipette is not None:
        x0, y0, x1, y1 = det.holding_pipette.bbox_px
        cv2.rectangle(bgr, pt((x0, y0)), pt((x1, y1)), (255, 120, 0), 1, aa, sh)
    if det.injection_pipette is not None:
        ip = det.injection_pipette
        cv2.line(bgr, pt(ip.tip_px), pt(ip.upper_left_px), (0, 0, 255), 1, aa, sh)
        cv2.circle(bgr, pt(ip.tip_px), round(3 * k), (0, 0, 255), -1, aa, sh)
    if det.polar_body is not None:
        p = det.polar_body
        cv2.circle(bgr, pt(p.center_px), round(p.radius_px * k), (255, 0, 255), 1, aa, sh)
        if det.cytoplasm is not None:  # its angle is measured about the cytoplasm's centre
            cv2.line(bgr, pt(det.cytoplasm.center_px), pt(p.center_px), (255, 0, 255), 1, aa, sh)
    y = 16
    for msg in det.failures:
        cv2.putText(bgr, msg[:100], (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 255), 1, aa)
        y += 16
    return bgr


def load_image(path: str | Path) -> NDArray[Any]:
    """Read an image file as it is stored (grey, colour, 8 or 16 bit).

    Parameters
    ----------
    path : path-like
        Image file.

    Returns
    -------
    ndarray, shape (H, W) or (H, W, C)

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    CellsimError
        If the file cannot be decoded as an image.
    """
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"image {str(p)!r} not found")
    if p.is_dir():
        raise CellsimError(f"{str(p)!r} is a folder, not an image")
    data = np.fromfile(p, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise CellsimError(f"cannot decode image {str(p)!r} (corrupt or not an image)")
    return img


def angle_error_deg(a_deg: float, b_deg: float) -> float:
    """Absolute difference of two directions [deg], in [0, 180]."""
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)
