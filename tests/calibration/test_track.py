"""calibration.track: following the polar body through a generated rotation clip."""

import csv
import io

import numpy as np
import pytest

from calibration.pipeline import angle_error_deg, detect
from calibration.track import TrackConfig, Tracker, angles_deg, video_csv
from tests.calibration.conftest import CLIP_MISSING, CLIP_STEP_DEG, SCALE

# calibration/glass.py:144 (np.nanmedian of an all-NaN strip) warns; see test_accuracy.py


@pytest.fixture(scope="module")
def tracked(clip):
    frames, _ = clip
    tracker = Tracker(SCALE)
    return [tracker.update(f) for f in frames]


def test_tracked_angles_follow_the_rotation(clip, tracked):
    _, truth = clip
    got = angles_deg(tracked)
    assert got.shape == (12,) and np.isfinite(got).all()
    err = np.array([angle_error_deg(a, t) for a, t in zip(got, truth, strict=True)])
    # measured: median 0.3°, largest 4.0° (frame 2, where the detector misses the polar body)
    assert np.median(err) <= 0.8, err
    assert err.max() <= 8.0, err
    for det in tracked:
        assert det.status["cytoplasm"] == det.status["zona"] == "ok"
        assert det.um_per_px == SCALE


def test_a_missing_polar_body_is_predicted_from_the_rotation(clip, tracked):
    _, truth = clip
    det = tracked[CLIP_MISSING]
    assert det.status["polar_body"].startswith("predicted: polar body not found")
    assert not det.ok
    a = det.polar_body.angle_deg
    assert angle_error_deg(a, truth[CLIP_MISSING]) <= 2.0  # measured 0.2°
    # it continues the rotation from the frame before
    step = a - tracked[CLIP_MISSING - 1].polar_body.angle_deg
    assert step == pytest.approx(CLIP_STEP_DEG, abs=2.0)
    # and the frame-by-frame detector finds nothing there
    assert detect(clip[0][CLIP_MISSING], SCALE).polar_body is None


def test_video_csv_of_the_tracked_clip(tracked):
    rows = list(enumerate(tracked))
    table = list(csv.reader(io.StringIO(video_csv(rows, fps=10.0))))
    assert table[0] == ["frame", "time_s", "polar_angle_deg", "tip_x_um", "tip_y_um", "status"]
    assert len(table) == 13
    for (i, det), cells in zip(rows, table[1:], strict=True):
        assert int(cells[0]) == i and float(cells[1]) == pytest.approx(i / 10.0)
        assert float(cells[2]) == pytest.approx(det.polar_body.angle_deg, abs=1e-3)
        assert cells[5] == ("ok" if det.ok else det.failures[0])
        assert cells[3] and cells[4]  # the needle's tip, in the zona's world frame
    assert table[1 + CLIP_MISSING][5].startswith("predicted: polar body not found")


def test_scale_is_estimated_once_and_kept(clip):
    frames, truth = clip
    tracker = Tracker()
    first = tracker.update(frames[0])
    assert first.scale_source == "estimated"
    assert first.um_per_px == pytest.approx(SCALE, rel=0.05)
    second = tracker.update(frames[1])
    assert second.um_per_px == first.um_per_px and second.scale_source == "given"
    assert angle_error_deg(second.polar_body.angle_deg, truth[1]) <= 3.0


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"smoothing": 0.0}, "smoothing"),
        ({"smoothing": 1.5}, "smoothing"),
        ({"angle_gain": -0.1}, "angle_gain"),
        ({"velocity_gain": 1.1}, "velocity_gain"),
        ({"gate_center_um": 0.0}, "gates"),
        ({"gate_angle_deg": -5.0}, "gates"),
        ({"radius_window": 0.0}, "radius window"),
        ({"max_lost_frames": -1}, "max_lost_frames"),
    ],
)
def test_track_config_validation(kw, message):
    with pytest.raises(ValueError, match=message) as info:
        TrackConfig(**kw)
    assert "\n" not in str(info.value)


def test_track_config_defaults_are_valid():
    c = TrackConfig()
    assert 0 < c.smoothing <= 1 and c.max_lost_frames >= 0
    assert TrackConfig(smoothing=1.0, velocity_gain=0.0, max_lost_frames=0).smoothing == 1.0
