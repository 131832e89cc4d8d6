"""The whole detection pipeline of Fig. 3, the scene file (step 6) and the overlay for people.

:func:`detect` runs steps 1-5 on one image and returns a :class:`Detection` that keeps the result
and the status of every step: a step that fails is reported by its one-line message and the
steps that do not depend on it still run (the holding and injection pipettes and the zona need the
cytoplasm; the polar body needs the cytoplasm). :func:`scene_from_detection` converts pixels to the
simulator's world frame (origin at the zona centre, +x right, +y up, micrometres):

    x_um = (x_px - cx_px) * um_per_px,    y_um = -(y_px - cy_px) * um_per_px.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import (
    CYTOPLASM_RADIUS_UM,
    ZONA_METHODS,
    Cytoplasm,
    DetectionError,
    HoldingPipette,
    InjectionPipette,
    Zona,
    _check_scale,
    _check_zona_method,
    _cytoplasm,
    _holding,
    _injection,
    _zona,
    as_gray,
    normalise_illumination,
)
from calibration.polar_body import PolarBody, _polar_body
from cellsim.errors import CellsimError
from cellsim.scene import Scene

__all__ = [
    "IMAGE_SUFFIXES",
    "STEPS",
    "VIDEO_SUFFIXES",
    "Detection",
    "detect",
    "detect_video",
    "draw_overlay",
    "load_image",
    "scene_from_detection",
]

STEPS = ("cytoplasm", "holding_pipette", "injection_pipette", "zona", "polar_body")
"""Detection steps, in the order they run (the keys of the detection JSON)."""

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp")
"""Image files that a folder scan picks up."""

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".gif")
"""Files read as videos."""

WORK_UM_PER_PX = 0.4
"""Finer images are downscaled to this scale before detection [µm / px] (speed; the accuracy
goals are met well above it)."""


@dataclass(frozen=True)
class Detection:
    """The result of every detection step on one image.

    Attributes
    ----------
    um_per_px : float
        Image scale [µm / px].
    image_shape : tuple of int
        (H, W) [px].
    cytoplasm, holding_pipette, injection_pipette, zona, polar_body
        Step results in image pixels, None where the step failed.
    status : Mapping[str, str]
        ``"ok"`` or the one-line reason, for every step of :data:`STEPS`.
    elapsed_s : float
        Wall time of the detection [s].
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

    @property
    def ok(self) -> bool:
        """Every step succeeded."""
        return all(self.status.get(k) == "ok" for k in STEPS)

    @property
    def failures(self) -> list[str]:
        """One-line reasons of the failed steps, in step order."""
        return [self.status[k] for k in STEPS if self.status.get(k, "ok") != "ok"]

    def to_dict(self) -> dict[str, Any]:
        """Detection JSON of ``DESIGN.md`` (a missing structure is null) plus status and scale."""
        out: dict[str, Any] = {}
        for k in STEPS:
            v = getattr(self, k)
            out[k] = None if v is None else v.to_dict()
        out["status"] = dict(self.status)
        out["um_per_px"] = self.um_per_px
        out["image_shape_px"] = list(self.image_shape)
        return out


def _scaled(obj: Any, f: float) -> Any:
    """Scale a step result's pixel quantities by ``f`` (from working to image pixels)."""
    if obj is None or f == 1.0:
        return obj
    if isinstance(obj, Cytoplasm):
        return Cytoplasm(center_px=_sp(obj.center_px, f), radius_px=obj.radius_px * f)
    if isinstance(obj, HoldingPipette):
        x0, y0, x1, y1 = obj.bbox_px
        return HoldingPipette(bbox_px=(x0 * f, y0 * f, x1 * f, y1 * f))
    if isinstance(obj, InjectionPipette):
        return InjectionPipette(
            tip_px=_sp(obj.tip_px, f),
            upper_left_px=_sp(obj.upper_left_px, f),
            outer_diameter_px=obj.outer_diameter_px * f,
        )
    if isinstance(obj, Zona):
        a, b = obj.axes_px
        return Zona(_sp(obj.center_px, f), (a * f, b * f), obj.angle_deg, obj.n_points)
    if isinstance(obj, PolarBody):
        return PolarBody(
            _sp(obj.center_px, f), obj.radius_px * f, obj.angle_deg, obj.score, obj.method
        )
    raise TypeError(type(obj))


def _sp(p: tuple[float, float], f: float) -> tuple[float, float]:
    # pixel centres at integer coordinates: x_img = (x_work + 0.5) * f - 0.5
    return ((p[0] + 0.5) * f - 0.5, (p[1] + 0.5) * f - 0.5)


def detect(
    image: NDArray[Any],
    um_per_px: float,
    *,
    polar_body: str = "auto",
    weights: str | Path | None = None,
    zona_method: str = ZONA_METHODS[0],
) -> Detection:
    """Run detection steps 1-5 on one micrograph.

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 3) or (H, W, 4)
        Bright-field micrograph: grey or BGR(A), uint8, uint16 or float.
    um_per_px : float
        Scale [µm / px].
    polar_body : {"auto", "unet", "classical"}, default "auto"
        Polar-body method (see :func:`calibration.polar_body.detect_polar_body`).
    weights : path-like, optional
        U-Net weights (default: the shipped ones).
    zona_method : {"canny", "radial"}, default "canny"
        Zona-pellucida method (see :func:`calibration.detect.detect_zona`).

    Returns
    -------
    Detection
        Never raises for a structure that is not found: see :attr:`Detection.status`.

    Raises
    ------
    ValueError
        If ``um_per_px`` is not a positive number, the array is not a usable image (too small,
        too large, uniform, not numeric) or ``zona_method`` is unknown.
    """
    t0 = time.perf_counter()
    _check_scale(um_per_px)
    _check_zona_method(zona_method)
    g = as_gray(image)
    h, w = g.shape
    f = 1.0
    s = float(um_per_px)
    if s < WORK_UM_PER_PX:
        f = WORK_UM_PER_PX / s
        g = cv2.resize(g, (round(w / f), round(h / f)), interpolation=cv2.INTER_AREA)
        f = w / g.shape[1]
        s = s * f
    n = normalise_illumination(g, s)
    status: dict[str, str] = {}
    res: dict[str, Any] = dict.fromkeys(STEPS)

    def run(name: str, fn: Any, *args: Any, **kw: Any) -> Any:
        try:
            res[name] = fn(*args, **kw)
            status[name] = "ok"
        except DetectionError as exc:
            status[name] = str(exc)
        return res[name]

    cyto = run("cytoplasm", _cytoplasm, n, s, CYTOPLASM_RADIUS_UM)
    if cyto is None:
        for k in STEPS[1:]:
            status[k] = f"{k.replace('_', ' ')} not searched: the cytoplasm was not found"
    else:
        hold = run("holding_pipette", _holding, n, s, cyto)
        inj = run("injection_pipette", _injection, n, s, (8.0, 40.0))
        zona = run("zona", _zona, n, s, cyto, hold, inj, method=zona_method)
        run("polar_body", _polar_body, n, s, cyto, zona, method=polar_body, weights=weights)
    return Detection(
        um_per_px=float(um_per_px),
        image_shape=(h, w),
        status=status,
        elapsed_s=time.perf_counter() - t0,
        **{k: _scaled(v, f) for k, v in res.items()},
    )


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
        if det.zona is not None:
            cv2.line(bgr, pt(det.zona.center_px), pt(p.center_px), (255, 0, 255), 1, aa, sh)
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


def detect_video(
    path: str | Path,
    um_per_px: float,
    *,
    polar_body: str = "auto",
    every: int = 1,
    max_frames: int | None = None,
    zona_method: str = ZONA_METHODS[0],
) -> Iterator[tuple[int, Detection]]:
    """Detect every ``every``-th frame of a video.

    Parameters
    ----------
    path : path-like
        Video file readable by OpenCV (or an animated GIF).
    um_per_px : float
        Scale [µm / px].
    polar_body : str, default "auto"
        Polar-body method.
    every : int, default 1
        Frame stride.
    max_frames : int, optional
        Stop after this many detected frames.
    zona_method : {"canny", "radial"}, default "canny"
        Zona-pellucida method (see :func:`calibration.detect.detect_zona`).

    Yields
    ------
    tuple of (int, Detection)
        Frame index and its detection.

    Raises
    ------
    CellsimError
        If the file cannot be opened as a video.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"video {str(p)!r} not found")
    frames = _iter_frames(p)
    count = 0
    for i, frame in frames:
        if i % max(1, every):
            continue
        yield i, detect(frame, um_per_px, polar_body=polar_body, zona_method=zona_method)
        count += 1
        if max_frames is not None and count >= max_frames:
            break


def _iter_frames(p: Path) -> Iterator[tuple[int, NDArray[Any]]]:
    if p.suffix.lower() == ".gif":
        import imageio.v3 as iio

        try:
            for i, fr in enumerate(iio.imiter(p)):
                yield i, cv2.cvtColor(np.asarray(fr)[..., :3], cv2.COLOR_RGB2BGR)
        except (OSError, ValueError) as exc:
            raise CellsimError(f"cannot read video {str(p)!r}: {exc}") from None
        return
    cap = cv2.VideoCapture(str(p))
    if not cap.isOpened():
        raise CellsimError(f"cannot open video {str(p)!r} (unsupported or corrupt)")
    try:
        i = 0
        while True:
            ok, fr = cap.read()
            if not ok:
                break
            yield i, fr
            i += 1
        if i == 0:
            raise CellsimError(f"video {str(p)!r} has no readable frames")
    finally:
        cap.release()


def video_csv(rows: list[tuple[int, Detection]], fps: float | None = None) -> str:
    """Per-frame CSV of a video's polar-body angle and tip position (for tracking a rotation).

    Parameters
    ----------
    rows : list of (int, Detection)
        Output of :func:`detect_video`.
    fps : float, optional
        Frame rate, for a ``time_s`` column.

    Returns
    -------
    str
        CSV text with columns ``frame, time_s, polar_angle_deg, tip_x_um, tip_y_um, status``;
        positions in the world frame of each frame's zona (empty where not found).
    """
    buf = io.StringIO()
    wr = csv.writer(buf, lineterminator="\n")
    wr.writerow(["frame", "time_s", "polar_angle_deg", "tip_x_um", "tip_y_um", "status"])
    for i, det in rows:
        ang = "" if det.polar_body is None else f"{det.polar_body.angle_deg:.3f}"
        tx = ty = ""
        if det.injection_pipette is not None and det.zona is not None:
            s = det.um_per_px
            cx, cy = det.zona.center_px
            px, py = det.injection_pipette.tip_px
            tx, ty = f"{(px - cx) * s:.3f}", f"{-(py - cy) * s:.3f}"
        t = "" if not fps else f"{i / fps:.4f}"
        status = "ok" if det.ok else det.failures[0]
        wr.writerow([i, t, ang, tx, ty, status])
    return buf.getvalue()


def angle_error_deg(a_deg: float, b_deg: float) -> float:
    """Absolute difference of two directions [deg], in [0, 180]."""
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0)
