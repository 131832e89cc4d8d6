"""Searching where a tracker expects a structure, and dead reckoning of the injection pipette.

The vision loop renders the held cell where its set-up holds it and drives the needle itself:
the detector is told where to look (:class:`calibration.detect.Expected`), and the tracker
predicts the needle from its commanded moves.
"""

import itertools
import math

import numpy as np
import pytest

import calibration.track as track
import cellsim
from calibration.detect import Cytoplasm, Expected, InjectionPipette, Zona
from calibration.loop import MICROGRAPH_STREAM, MicrographRenderer
from calibration.pipeline import STEPS, Detection, detect
from calibration.polar_body import PolarBody
from calibration.track import TrackConfig, Tracker


def _scene(env_seed: int, style_seed: int):
    """A micrograph of a reset env's state, with the true cell centre and tip [px]."""
    env = cellsim.make_env(obs_mode="state")
    env.reset(seed=env_seed)
    world = env.unwrapped.world
    r = MicrographRenderer(np.random.default_rng([style_seed, MICROGRAPH_STREAM]))
    s = r.um_per_px
    tip = (r.center_px[0] + world.tip_um[0] / s, r.center_px[1] - world.tip_um[1] / s)
    return r.render(world).image, s, r.center_px, tip


@pytest.fixture(scope="module")
def crowded():
    """A scene whose imaging style puts neighbouring oocytes in the field (style seed 1)."""
    return _scene(1, 1)


def test_the_held_cell_is_found_where_it_is_expected(crowded):
    image, s, center, tip = crowded
    det = detect(image, s, cytoplasm_near=Expected(center, 40.0), tip_near=Expected(tip, 15.0))
    assert det.cytoplasm is not None and det.zona is not None
    # measured: 4.4 µm and 3.4 µm (the whole image's search takes a neighbour, 155 µm away)
    assert math.dist(det.cytoplasm.center_px, center) * s <= 8.0
    assert math.dist(det.injection_pipette.tip_px, tip) * s <= 7.0


def test_nothing_is_made_up_where_no_cell_is_expected(crowded):
    image, s, center, _ = crowded
    empty = (center[0] + 150.0 / s, center[1] - 150.0 / s)  # medium, above the needle
    det = detect(image, s, cytoplasm_near=Expected(empty, 10.0))
    assert det.cytoplasm is None
    assert "cytoplasm not found" in det.status["cytoplasm"]


def test_no_needle_is_reported_far_from_its_prediction(crowded):
    image, s, center, tip = crowded
    det = detect(image, s, cytoplasm_near=Expected(center, 40.0),
                 tip_near=Expected((tip[0], tip[1] + 60.0 / s), 10.0))  # fmt: skip
    assert det.injection_pipette is None
    assert "injection pipette not found" in det.status["injection_pipette"]


def _tracked_needles(seeds):
    """(detected needle, scale, true tip) of each scene whose needle, expected at its true tip
    with the loop's known 20 µm width, is found."""
    for k in seeds:
        image, s, center, tip = _scene(k, k)
        det = detect(image, s, cytoplasm_near=Expected(center, 40.0),
                     tip_near=Expected(tip, 15.0, diameter_um=20.0))  # fmt: skip
        if det.injection_pipette is not None:
            yield det.injection_pipette, s, tip


def test_a_needle_of_known_width_is_placed_on_its_walls_outer_edge():
    # the loop's bevelled 20 µm needle on 16 scenes, each with its own imaging style: the ridge
    # the rays follow lies inside the glass by 1-4 µm depending on the style; from the axis
    # between the two walls the tip is on the glass's edge
    errors = []
    for pipette, s, tip in _tracked_needles(range(100, 116)):
        errors.append(abs(pipette.tip_px[1] - tip[1]) * s)
        assert pipette.outer_diameter_px * s == pytest.approx(20.0)
    assert len(errors) >= 14
    # measured: median 0.48 µm, p90 1.9 µm, max 2.3 (without the width: 1.1, 4.0, 5.2)
    assert np.median(errors) <= 0.9
    assert np.percentile(errors, 90) <= 2.6


def test_a_tracked_needle_is_found_at_its_tip_on_almost_every_scene():
    # 40 loop scenes, the tip expected where it is: the ray's running sum can end well past the
    # glass (the ridge filter's blur, a dust particle or a faint line on the ray), and a longer
    # line elsewhere in the band used to hide the needle; the tip is where the contrast along
    # the ray, walked from the shank, stays below half of the shank's
    errors = [math.dist(p.tip_px, tip) * s for p, s, tip in _tracked_needles(range(1000, 1040))]
    assert len(errors) >= 37  # measured: 38 of 40 (one without a cytoplasm); before: 34
    # measured: median 2.4 µm, p90 6.4 µm
    assert np.median(errors) <= 3.5
    assert np.percentile(errors, 90) <= 9.0


@pytest.mark.parametrize(
    ("center", "radius", "message"),
    [((float("nan"), 1.0), 5.0, "finite"), ((1.0, 1.0), 0.0, "positive")],
)
def test_expected_is_validated(center, radius, message):
    with pytest.raises(ValueError, match=message):
        Expected(center, radius)
    with pytest.raises(ValueError, match="diameter_um"):
        Expected((1.0, 1.0), 5.0, diameter_um=0.0)


# ------------------------------------------------------------------ dead reckoning, no images
ZONA = Zona(center_px=(100.0, 100.0), axes_px=(60.0, 60.0), angle_deg=0.0)


def _needle(x: float, y: float = 100.0) -> InjectionPipette:
    return InjectionPipette(tip_px=(x, y), upper_left_px=(x + 6.0, y - 6.0), outer_diameter_px=6.0)


class FakeDetect:
    """Stands in for :func:`calibration.pipeline.detect`: returns the next scripted needle."""

    def __init__(self, needles):
        self.needles = list(needles)
        self.calls = []

    def __call__(self, frame, um_per_px, **kw):
        self.calls.append(kw)
        needle, near = self.needles.pop(0), kw.get("tip_near")
        far = near is not None and needle is not None  # the detector keeps to the disc
        if far and math.dist(needle.tip_px, near.center_px) * um_per_px > near.radius_um:
            needle = None
        status = dict.fromkeys(STEPS, "ok")
        if needle is None:
            status["injection_pipette"] = "injection pipette not found: hidden"
        return Detection(
            um_per_px, (200, 200), cytoplasm=Cytoplasm((100.0, 100.0), 45.0), zona=ZONA,
            injection_pipette=needle, status=status,
        )  # fmt: skip


def test_the_needle_is_dead_reckoned_from_its_commanded_moves(monkeypatch):
    # the needle moves 2 px left per frame; its detections err by ±3 px at random, and it is
    # not found on frame 3
    rng = np.random.default_rng(0)
    truth = [250.0 - 2.0 * i for i in range(40)]
    seen = [_needle(x + rng.uniform(-3.0, 3.0)) for x in truth]
    seen[3] = None
    fake = FakeDetect(seen)
    monkeypatch.setattr(track, "detect", fake)
    tracker = Tracker(1.0)
    out = [tracker.update(np.zeros((2, 2)), (0.0, 0.0))]
    out += [tracker.update(np.zeros((2, 2)), (-2.0, 0.0)) for _ in range(39)]
    tips = [d.injection_pipette.tip_px[0] for d in out]
    assert out[3].status["injection_pipette"].startswith("dead-reckoned: injection pipette")
    assert out[3].injection_pipette.tip_px[0] == pytest.approx(tips[2] - 2.0)
    # the detections' errors average out: after 20 frames the tip is within 0.8 px (the
    # detections' own spread is 1.7 px)
    assert all(abs(t - x) <= 0.8 for t, x in zip(tips[20:], truth[20:], strict=True)), tips
    # from frame 1 on the detector was told where the tip was predicted
    assert fake.calls[0]["tip_near"] is None
    assert fake.calls[2]["tip_near"].center_px == pytest.approx((tips[1] - 2.0, 100.0))


def test_a_locked_needle_track_ignores_a_stray_detection(monkeypatch):
    # after NEEDLE_LOCK agreeing detections, one 8 px off is ignored, and so are misses: the
    # track is not searched for in the whole image again
    seen = [_needle(250.0 - i) for i in range(track.NEEDLE_LOCK)] + [_needle(230.0)]
    seen += [None] * 8
    fake = FakeDetect(seen)
    monkeypatch.setattr(track, "detect", fake)
    tracker = Tracker(1.0)
    out = [tracker.update(np.zeros((2, 2)), (0.0, 0.0))]
    out += [tracker.update(np.zeros((2, 2)), (-1.0, 0.0)) for _ in range(len(seen) - 1)]
    tips = [d.injection_pipette.tip_px[0] for d in out]
    assert tips == pytest.approx([250.0 - i for i in range(len(seen))])
    assert "more than 5 µm from the track" in out[track.NEEDLE_LOCK].status["injection_pipette"]
    assert all(c["tip_near"] is not None for c in fake.calls[1:])


def test_at_the_zona_the_detection_does_not_pull_the_tip(monkeypatch):
    # the needle presses into the zona (edge at x = 160); the detector stops at the edge; from
    # within NEEDLE_CLEAR_UM of the edge on, only the commanded moves count
    truth = [172.0, 168.0, 164.0, 160.0, 156.0]
    seen = [_needle(172.0), _needle(169.0), _needle(163.0), _needle(160.0), _needle(160.0)]
    monkeypatch.setattr(track, "detect", FakeDetect(seen))
    tracker = Tracker(1.0)
    out = [tracker.update(np.zeros((2, 2)), (0.0, 0.0))]
    out += [tracker.update(np.zeros((2, 2)), (-4.0, 0.0)) for _ in range(4)]
    # frame 1: (169 + 168) / 2; from frame 2 on (predicted 164.5, 4.5 px from the edge) no pull
    assert [d.injection_pipette.tip_px[0] for d in out] == pytest.approx(
        [172.0, 168.5, *(t + 0.5 for t in truth[2:])]
    )
    status = out[-1].status["injection_pipette"]
    assert status == "dead-reckoned: the tip is at or inside the zona"


def test_without_commanded_moves_the_needle_is_smoothed_as_before(monkeypatch):
    monkeypatch.setattr(track, "detect", FakeDetect([_needle(200.0), None, _needle(190.0)]))
    tracker = Tracker(1.0, config=TrackConfig(smoothing=0.5))
    out = [tracker.update(np.zeros((2, 2))) for _ in range(3)]
    assert out[1].status["injection_pipette"].startswith("predicted: injection pipette")
    assert out[1].injection_pipette.tip_px[0] == 200.0
    assert out[2].injection_pipette.tip_px[0] == pytest.approx(195.0)


def test_a_wrong_first_needle_does_not_hold_the_track(monkeypatch):
    # the first frame takes a stray line 50 px from the needle; near that line nothing is seen,
    # and after max_lost_frames the whole image is searched again and the track restarts
    monkeypatch.setattr(track, "detect", FakeDetect([_needle(250.0)] + [_needle(200.0)] * 8))
    tracker = Tracker(1.0, config=TrackConfig(max_lost_frames=5))
    out = [tracker.update(np.zeros((2, 2)), (0.0, 0.0)) for _ in range(9)]
    tips = [d.injection_pipette.tip_px[0] for d in out]
    assert tips[:7] == [250.0] * 7
    assert all(d.status["injection_pipette"].startswith("dead-reckoned") for d in out[1:7])
    assert tips[7:] == [200.0, 200.0] and out[7].status["injection_pipette"] == "ok"


def test_a_held_cells_zona_is_averaged_and_not_read_under_the_needle(monkeypatch):
    # the zona's detections scatter by ±4 px about the truth (radius 60 at x = 100); once the
    # needle's tip is within HELD_CLEAR_UM of it, a dented outline (radius 50) is not used
    rng = np.random.default_rng(1)
    tips = [260.0 - 10.0 * i for i in range(10)] + [165.0] * 4  # the last four at the zona
    dets = []
    for i, x in enumerate(tips):
        r = 50.0 if i >= 10 else 60.0 + rng.uniform(-4.0, 4.0)
        zona = Zona(center_px=(100.0 + rng.uniform(-2.0, 2.0), 100.0), axes_px=(r, r),
                    angle_deg=0.0)  # fmt: skip
        dets.append(Detection(1.0, (300, 300), cytoplasm=Cytoplasm((100.0, 100.0), 45.0),
                              zona=zona, injection_pipette=_needle(x),
                              status=dict.fromkeys(STEPS, "ok")))  # fmt: skip
    monkeypatch.setattr(track, "detect", lambda *a, **k: dets.pop(0))
    tracker = Tracker(1.0, config=TrackConfig(held_cell=True))
    out = [tracker.update(np.zeros((2, 2)), (0.0, 0.0))]
    moves = [(x1 - x0, 0.0) for x0, x1 in itertools.pairwise(tips)]
    out += [tracker.update(np.zeros((2, 2)), move) for move in moves]
    radii = [d.zona.axes_px[0] for d in out]
    assert abs(radii[9] - 60.0) <= 1.5  # the average of ten scattered fits
    assert radii[10:] == [radii[9]] * 4  # the needle at the zona: kept, not dented
    assert out[-1].status["zona"] == "kept: the needle is at the zona"
    plain = TrackConfig()
    assert not plain.held_cell


def test_a_held_cells_zona_turns_with_its_polar_body_under_the_needle(monkeypatch):
    # an elongated cell (axes 66 and 60 px, major axis 30° from its polar body) rolls by 4° a
    # frame; from frame 10 the needle is at the zona, whose detections are then not used, but
    # the outline a contact is measured on keeps turning with the cell
    dets = []
    for i in range(30):
        pb = 60.0 + 4.0 * i
        x, y = 100 + 50 * math.cos(math.radians(pb)), 100 - 50 * math.sin(math.radians(pb))
        major = (pb + 30.0 + 90.0) % 180.0 - 90.0
        zona = Zona(center_px=(100.0, 100.0), axes_px=(66.0, 60.0), angle_deg=major)
        needle = _needle(260.0 if i < 10 else 168.0)
        dets.append(Detection(1.0, (300, 300), cytoplasm=Cytoplasm((100.0, 100.0), 45.0),
                              zona=zona, injection_pipette=needle,
                              polar_body=PolarBody((x, y), 5.0, _wrap_deg(pb)),
                              status=dict.fromkeys(STEPS, "ok")))  # fmt: skip
    monkeypatch.setattr(track, "detect", lambda *a, **k: dets.pop(0))
    tracker = Tracker(1.0, config=TrackConfig(held_cell=True, angle_gain=1.0, velocity_gain=0.0))
    out = [tracker.update(np.zeros((2, 2))) for _ in range(30)]
    assert out[-1].status["zona"] == "kept: the needle is at the zona"
    for i, d in enumerate(out):
        axis_error = _wrap_deg(2.0 * (d.zona.angle_deg - (90.0 + 4.0 * i))) / 2.0
        assert abs(axis_error) < 0.5, f"frame {i}: the zona's axis is {axis_error:.1f}° off"


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0
