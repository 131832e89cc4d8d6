"""Tracking a cell through the frames of a rotation video.

A frame-by-frame detection forgets what the previous frame showed: a polar body that a pipette
hides for a moment, or a frame blurred by the motion, loses the structure, and a jitter of a few
pixels in the cytoplasm's fit becomes a jitter of the angle. :class:`Tracker` keeps the previous
frame's state and uses it three ways:

* **a narrower search**: the cytoplasm is searched only near the previous centre and at radii
  near the previous one (the cell does not change size between frames), the injection pipette's
  tip only near its prediction (the previous tip, moved by the manipulator's commanded move when
  the caller knows it); a neighbouring cell or a stray line cannot take over the track;
* **a gate**: a detection far from the prediction (the cytoplasm's centre moved by more than
  ``gate_center_um``, or the polar body by more than ``gate_angle_deg``) is taken for a wrong one
  and replaced by the prediction;
* **smoothing**: positions and sizes are exponentially smoothed towards the prediction
  (``smoothing``) and the polar
  body's angle follows an alpha-beta filter, which keeps its angular velocity, so that a
  rotation is followed without lag.

A structure that is not found, or is gated out, is predicted for at most ``max_lost_frames``
frames (its status says ``"predicted: <reason>"``); after that it is reported as lost and the
next detection re-initialises it (re-detection, with the whole radius range again when the
cytoplasm was lost).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import CYTOPLASM_RADIUS_UM, Expected
from calibration.pipeline import STEPS, Detection, detect
from cellsim.errors import CellsimError

__all__ = ["TrackConfig", "Tracker", "angles_deg", "detect_video", "video_csv"]


@dataclass(frozen=True)
class TrackConfig:
    """How :class:`Tracker` uses the previous frames.

    Attributes
    ----------
    smoothing : float
        Weight of the new measurement in the exponential smoothing of positions and sizes, in
        (0, 1]; 1 = no smoothing.
    angle_gain : float
        Alpha of the polar body's alpha-beta filter (weight of the new angle), in (0, 1].
    velocity_gain : float
        Beta of that filter (weight of the new angular velocity), in [0, 1].
    gate_center_um : float
        A cytoplasm whose centre moved more than this from the previous frame is rejected [µm].
    gate_angle_deg : float
        A polar body more than this from the predicted angle is rejected [deg].
    gate_tip_um : float
        The injection pipette's tip is searched within this of its prediction [µm].
    needle_gain : float
        Least weight of a detected tip against the dead-reckoned one when the commanded moves
        are known (:meth:`Tracker.update`), in (0, 1]: the k-th accepted detection weighs
        ``max(1 / k, needle_gain)``, so the offset between the commanded and the seen tip is
        averaged over the detections, then followed slowly (a manipulator's drift).
    max_lost_frames : int
        Frames a missing structure is predicted for before it is reported lost.
    radius_window : float
        The cytoplasm is searched at radii within this fraction of the previous radius.
    held_cell : bool
        The cell is held in place (a rig's holding pipette): the zona's centre and semi-axes are
        the average of its detections (the k-th weighs 1/k), and a detection while the needle's
        tip is within :data:`HELD_CLEAR_UM` of the zona, where the glass hides and dents its
        outline, is not used; the zona's major axis turns with the polar body, at their average
        angle to each other (:meth:`Tracker._turn_held_zona`).
    """

    smoothing: float = 0.6
    angle_gain: float = 0.7
    velocity_gain: float = 0.3
    gate_center_um: float = 15.0
    gate_angle_deg: float = 35.0
    gate_tip_um: float = 15.0
    needle_gain: float = 0.05
    max_lost_frames: int = 5
    radius_window: float = 0.12
    held_cell: bool = False

    def __post_init__(self) -> None:
        for name in ("smoothing", "angle_gain", "needle_gain"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ValueError(f"TrackConfig.{name} = {v!r}: expected a number in (0, 1]")
        if not 0.0 <= self.velocity_gain <= 1.0:
            raise ValueError(f"TrackConfig.velocity_gain = {self.velocity_gain!r}: not in [0, 1]")
        gates = (self.gate_center_um, self.gate_angle_deg, self.gate_tip_um, self.radius_window)
        if min(gates) <= 0:
            raise ValueError("TrackConfig: gates and the radius window must be positive")
        if self.max_lost_frames < 0:
            raise ValueError(f"TrackConfig.max_lost_frames = {self.max_lost_frames!r}: < 0")


NEEDLE_CLEAR_UM = 5.0
"""A dead-reckoned tip this close to the zona's edge, or inside it, is not corrected [µm]."""
NEEDLE_GATE_UM = 5.0
"""A locked track ignores detections farther than this from the dead-reckoned tip [µm]."""
HELD_CLEAR_UM = 10.0
"""A held cell's zona is not updated while the needle's tip is this close to it [µm]."""
NEEDLE_LOCK = 10
"""Accepted detections after which the dead-reckoned track is locked: gated, never restarted."""


def _mix(a: float, new: Any, old: Any, names: tuple[str, ...]) -> dict[str, tuple[float, ...]]:
    """``a * new + (1 - a) * old`` of the tuple fields ``names`` of two detections."""
    return {
        f: tuple(a * x + (1 - a) * y for x, y in zip(getattr(new, f), getattr(old, f), strict=True))
        for f in names
    }


def _wrap_deg(a: float) -> float:
    """An angle difference wrapped to (-180, 180] [deg]."""
    a = (a + 180.0) % 360.0 - 180.0
    return 180.0 if a == -180.0 else a


class Tracker:
    """Detection through a sequence of frames, using the previous frames (see the module).

    Parameters
    ----------
    um_per_px : float, optional
        Scale [µm / px]; estimated on the first frame when None and then kept.
    method : str, default "auto"
        Detection method (:data:`calibration.pipeline.METHODS`).
    species : str, default "porcine"
        Species preset (scale estimation and checks).
    config : TrackConfig, optional
        Tracking settings.
    expect_cell : Expected, optional
        Where the cytoplasm's centre is searched while the track has none (the first frame, or
        after the cell was lost): where a set-up holds the cell. The whole image when None.
    expect_tip : Expected, optional
        Where the injection pipette's tip is searched before the track has found it: where a
        set-up starts its needle. The whole image when None.
    needle_diameter_um : float, optional
        The injection needle's outer diameter where the set-up knows it [µm]: the tracked tip
        is then placed from the needle's axis (:class:`calibration.detect.Expected`).
    """

    def __init__(
        self,
        um_per_px: float | None = None,
        *,
        method: str = "auto",
        species: str = "porcine",
        config: TrackConfig | None = None,
        expect_cell: Expected | None = None,
        expect_tip: Expected | None = None,
        needle_diameter_um: float | None = None,
    ) -> None:
        self.um_per_px = um_per_px
        self.method = method
        self.species = species
        self.config = config or TrackConfig()
        self.expect_cell = expect_cell
        self.expect_tip = expect_tip
        self.needle_diameter_um = needle_diameter_um
        self._last: dict[str, Any] = dict.fromkeys(STEPS)
        self._lost = dict.fromkeys(STEPS, 0)
        self._omega_deg = 0.0
        self._needle_shift_px = (0.0, 0.0)
        self._needle_seen = 0  # detections averaged into the dead-reckoned tip
        self._tip_found = False  # whether the track has had a needle
        self._zona_seen = 0  # detections averaged into a held cell's zona
        self._zona_fresh = False  # whether this frame's zona detection was averaged in
        self._zona_offset = np.zeros(2)  # sum of the doubled zona-to-polar-body angles

    def update(
        self, frame: NDArray[Any], needle_shift_px: tuple[float, float] | None = None
    ) -> Detection:
        """Detect one frame and fuse it with the track.

        Parameters
        ----------
        frame : ndarray
            The next frame (as :func:`calibration.pipeline.detect` accepts).
        needle_shift_px : tuple of float, optional
            The injection pipette's commanded move since the previous frame [px], where the
            caller drives the manipulator. The tip is then dead-reckoned: predicted by the
            move and corrected by the running average of the detections
            (``TrackConfig.needle_gain``), not at all while the tip is inside the zona or within
            :data:`NEEDLE_CLEAR_UM` of it (where the needle's end is hidden against the zona
            and the detection stops at its edge), and never by a detection more than
            :data:`NEEDLE_GATE_UM` from the prediction once :data:`NEEDLE_LOCK` detections
            agree; it is never lost.

        Returns
        -------
        Detection
            The tracked result: smoothed where detected, predicted (status ``"predicted: ..."``)
            where missing for at most ``max_lost_frames`` frames.
        """
        self._dead_reckoning = needle_shift_px is not None
        self._needle_shift_px = (0.0, 0.0) if needle_shift_px is None else needle_shift_px
        det = detect(
            frame,
            self.um_per_px,
            method=self.method,
            species=self.species,
            radius_range_um=self._radius_range(),
            cytoplasm_near=self._expected_cell(),
            tip_near=self._expected_tip(),
        )
        self.um_per_px = det.um_per_px
        self._zona_fresh = False
        fused: dict[str, Any] = {}
        status: dict[str, str] = {}
        for k in STEPS:
            fused[k], status[k] = self._fuse(k, getattr(det, k), det.status.get(k, "ok"))
        self._tip_found = self._tip_found or fused["injection_pipette"] is not None
        if self.config.held_cell:
            fused["zona"] = self._turn_held_zona(fused["zona"], fused["polar_body"])
        return dataclasses.replace(det, status=status, **fused)

    def _expected_cell(self) -> Expected | None:
        """The disc the cytoplasm's centre is searched in."""
        c = self._last["cytoplasm"]
        if c is None or self.um_per_px is None:
            return self.expect_cell
        return Expected(c.center_px, self.config.gate_center_um)

    def _expected_tip(self) -> Expected | None:
        """The disc the injection pipette's tip is searched in (None: the whole image)."""
        p = self._last["injection_pipette"]
        if p is None and not self._tip_found and self.expect_tip is not None:
            return replace(self.expect_tip, diameter_um=self.needle_diameter_um)
        lost = self._lost["injection_pipette"] > self.config.max_lost_frames
        lost = lost and not (self._dead_reckoning and self._needle_seen >= NEEDLE_LOCK)
        if p is None or self.um_per_px is None or lost:
            return None
        tip = self._predict("injection_pipette", p).tip_px
        return Expected(tip, self.config.gate_tip_um, self.needle_diameter_um)

    def _radius_range(self) -> tuple[float, float]:
        """The cytoplasm's radius range: near the previous radius once the track has one."""
        c = self._last["cytoplasm"]
        if c is None or self.um_per_px is None:
            return CYTOPLASM_RADIUS_UM
        r = c.radius_px * self.um_per_px
        w = self.config.radius_window
        return (max(1.0, r * (1 - w)), r * (1 + w))

    def _fuse(self, key: str, new: Any, reason: str) -> tuple[Any, str]:
        """Fuse one structure's detection with its track; returns (result, status)."""
        prev = self._last[key]
        if key == "injection_pipette" and self._dead_reckoning and prev is not None:
            return self._dead_reckon_needle(new, prev, reason)
        if key == "zona" and self.config.held_cell and prev is not None:
            return self._hold_zona(new, prev, reason)
        if new is not None and prev is not None and not self._plausible(key, new, prev):
            reason = f"{key.replace('_', ' ')} jumped away from its track"
            new = None
        if new is None:
            self._lost[key] += 1
            if prev is None or self._lost[key] > self.config.max_lost_frames:
                self._last[key] = None
                return None, reason
            pred = self._predict(key, prev)
            self._last[key] = pred
            return pred, f"predicted: {reason}"
        self._lost[key] = 0
        self._zona_fresh = self._zona_fresh or key == "zona"
        out = new if prev is None else self._smooth(key, new, self._predict(key, prev))
        self._last[key] = out
        return out, "ok"

    def _dead_reckon_needle(self, new: Any, prev: Any, reason: str) -> tuple[Any, str]:
        """The needle moved by its commanded move, corrected by the average of its detections.

        Until the track is locked (:data:`NEEDLE_LOCK` detections), a needle not seen near its
        prediction, clear of the zona, for more than ``max_lost_frames`` frames is searched in
        the whole image, and the track restarts where it is found: a wrong first detection does
        not hold the track for ever.
        """
        key = "injection_pipette"
        pred = self._predict(key, prev)
        self._needle_seen = max(self._needle_seen, 1)  # the track's first detection
        locked = self._needle_seen >= NEEDLE_LOCK
        if new is not None and self._lost[key] > self.config.max_lost_frames and not locked:
            self._last[key], self._lost[key], self._needle_seen = new, 0, 1
            return new, "ok"
        s = self.um_per_px or 1.0
        if self._near_zona(pred.tip_px, NEEDLE_CLEAR_UM / s):
            self._last[key] = pred
            return pred, "dead-reckoned: the tip is at or inside the zona"
        if new is not None and locked and math.dist(new.tip_px, pred.tip_px) * s > NEEDLE_GATE_UM:
            reason = f"the detection is more than {NEEDLE_GATE_UM:g} µm from the track"
            new = None
        if new is None:
            self._lost[key] += 1
            self._last[key] = pred
            return pred, f"dead-reckoned: {reason}"
        self._needle_seen += 1
        a = max(1.0 / self._needle_seen, self.config.needle_gain)
        blend = _mix(a, new, pred, ("tip_px", "upper_left_px"))
        self._last[key], self._lost[key] = dataclasses.replace(pred, **blend), 0
        return self._last[key], "ok"

    def _hold_zona(self, new: Any, prev: Any, reason: str) -> tuple[Any, str]:
        """A held cell's zona: the average of its detections, none while the needle is at it."""
        tip = self._last["injection_pipette"]
        s = self.um_per_px or 1.0
        if tip is not None and self._near_zona(tip.tip_px, HELD_CLEAR_UM / s):
            return prev, "kept: the needle is at the zona"
        if new is None:
            return prev, f"kept: {reason}"
        self._zona_fresh = True
        self._zona_seen = max(self._zona_seen, 1) + 1  # the track's first detection counts
        mean = _mix(1.0 / self._zona_seen, new, prev, ("center_px", "axes_px"))
        self._last["zona"] = dataclasses.replace(new, **mean)
        return self._last["zona"], "ok"

    def _turn_held_zona(self, zona: Any, polar: Any) -> Any:
        """A held cell's zona turns with the cell: its major axis keeps its angle to the polar body.

        The cell is rigid, so the angle from the polar body's direction to the zona's major axis
        stays what it was; it is averaged (modulo 180°) over the frames whose zona detection
        was used, and the zona's axis is placed at that angle from the tracked polar body on
        every frame, also while the needle hides the zona (a rolled cell's outline turns with
        it). Without a polar body track the zona keeps its last detected angle.
        """
        if zona is None or polar is None:
            return zona
        if self._zona_fresh:
            d = math.radians(2.0 * (zona.angle_deg - polar.angle_deg))
            self._zona_offset += (math.cos(d), math.sin(d))
        if not self._zona_offset.any():
            return zona
        off = 0.5 * math.degrees(math.atan2(self._zona_offset[1], self._zona_offset[0]))
        angle = (polar.angle_deg + off + 90.0) % 180.0 - 90.0
        turned = dataclasses.replace(zona, angle_deg=90.0 if angle == -90.0 else angle)
        self._last["zona"] = turned
        return turned

    def _near_zona(self, xy_px: tuple[float, float], margin_px: float) -> bool:
        """Whether a point lies inside the track's zona ellipse grown by ``margin_px``."""
        z = self._last["zona"]
        if z is None:
            return False
        dx, dy = xy_px[0] - z.center_px[0], -(xy_px[1] - z.center_px[1])
        return math.hypot(dx, dy) < float(z.radius_px(math.atan2(dy, dx))) + margin_px

    def _plausible(self, key: str, new: Any, prev: Any) -> bool:
        """Whether a detection is within the gates of its prediction."""
        s = self.um_per_px or 1.0
        if key == "cytoplasm":
            d = math.dist(new.center_px, prev.center_px) * s
            return d <= self.config.gate_center_um
        if key == "polar_body":
            pred = prev.angle_deg + self._omega_deg
            return abs(_wrap_deg(new.angle_deg - pred)) <= self.config.gate_angle_deg
        return True

    def _predict(self, key: str, prev: Any) -> Any:
        """The structure one frame on (the others stay where they were).

        The polar body turns on at its angular velocity, the injection pipette moves by its
        commanded move.
        """
        if key == "injection_pipette":
            dx, dy = self._needle_shift_px
            return dataclasses.replace(
                prev,
                tip_px=(prev.tip_px[0] + dx, prev.tip_px[1] + dy),
                upper_left_px=(prev.upper_left_px[0] + dx, prev.upper_left_px[1] + dy),
            )
        if key != "polar_body":
            return prev
        c = self._last["cytoplasm"]
        angle = _wrap_deg(prev.angle_deg + self._omega_deg)
        if c is None:
            return dataclasses.replace(prev, angle_deg=angle)
        d = math.dist(prev.center_px, c.center_px)
        a = math.radians(angle)
        center = (c.center_px[0] + d * math.cos(a), c.center_px[1] - d * math.sin(a))
        return dataclasses.replace(prev, angle_deg=angle, center_px=center)

    def _smooth(self, key: str, new: Any, pred: Any) -> Any:
        """Exponential smoothing towards the prediction; alpha-beta filter of the angle.

        Positions and sizes move from ``pred`` (:meth:`_predict`) towards ``new``; the polar
        body's angle and angular velocity follow the alpha-beta filter.
        """
        a = self.config.smoothing
        changes: dict[str, Any] = {}
        for f in dataclasses.fields(new):
            v, p = getattr(new, f.name), getattr(pred, f.name)
            if f.name in ("center_px", "tip_px", "upper_left_px", "axes_px", "bbox_px"):
                changes[f.name] = tuple(a * x + (1 - a) * y for x, y in zip(v, p, strict=True))
            elif f.name in ("radius_px", "outer_diameter_px"):
                changes[f.name] = a * v + (1 - a) * p
        if key == "polar_body":
            err = _wrap_deg(new.angle_deg - pred.angle_deg)
            changes["angle_deg"] = _wrap_deg(pred.angle_deg + self.config.angle_gain * err)
            self._omega_deg += self.config.velocity_gain * err
            changes["center_px"] = new.center_px
        elif key == "zona":
            changes["angle_deg"] = new.angle_deg
        return dataclasses.replace(new, **changes)


def angles_deg(detections: list[Detection]) -> NDArray[np.float64]:
    """The polar body's angle of each detection [deg] (NaN where none)."""
    return np.array(
        [np.nan if d.polar_body is None else d.polar_body.angle_deg for d in detections]
    )


def detect_video(
    path: str | Path,
    um_per_px: float | None = None,
    *,
    method: str = "auto",
    species: str = "porcine",
    every: int = 1,
    max_frames: int | None = None,
    config: TrackConfig | None = None,
) -> Iterator[tuple[int, Detection]]:
    """Track the cell through every ``every``-th frame of a video (see :class:`Tracker`).

    Parameters
    ----------
    path : path-like
        Video file readable by OpenCV (or an animated GIF).
    um_per_px : float, optional
        Scale [µm / px]; estimated on the first frame when None.
    method : str, default "auto"
        Detection method.
    species : str, default "porcine"
        Species preset.
    every : int, default 1
        Frame stride.
    max_frames : int, optional
        Stop after this many detected frames.
    config : TrackConfig, optional
        Tracking settings.

    Yields
    ------
    tuple of (int, Detection)
        Frame index and its tracked detection.

    Raises
    ------
    CellsimError
        If the file cannot be opened as a video.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"video {str(p)!r} not found")
    tracker = Tracker(um_per_px, method=method, species=species, config=config)
    count = 0
    for i, frame in _iter_frames(p):
        if i % max(1, every):
            continue
        yield i, tracker.update(frame)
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
