import math

import numpy as np
import pytest

from calibration.synth import SynthStyle, random_style, synthesize, with_hard_cases


def test_same_seed_same_image_and_truth():
    a = synthesize(np.random.default_rng(7))
    b = synthesize(np.random.default_rng(7))
    assert np.array_equal(a.image, b.image)
    assert a.truth == b.truth
    c = synthesize(np.random.default_rng(8))
    assert not np.array_equal(a.image, c.image)


def test_truth_geometry_is_consistent(plain_images):
    for si in plain_images:
        t = si.truth
        s = t["um_per_px"]
        zx, zy = t["zona"]["center_px"]
        a, b = t["zona"]["axes_px"]
        assert a >= b
        assert 60.0 <= b * s <= 65.0 and a / b <= 1.05 + 1e-9
        # cytoplasm inside the zona, polar body inside the zona and off the centre
        cx, cy = t["cytoplasm"]["center_px"]
        assert math.hypot(cx - zx, cy - zy) + t["cytoplasm"]["radius_px"] < b
        px, py = t["polar_body"]["center_px"]
        d = math.hypot(px - zx, py - zy)
        assert t["cytoplasm"]["radius_px"] - t["polar_body"]["radius_px"] < d < b
        # world angle: counter-clockwise from three o'clock with y up
        ang = math.degrees(math.atan2(-(py - zy), px - zx))
        assert ang == pytest.approx(t["polar_body"]["angle_deg"], abs=1e-9)
        # holding pipette from the left border to the zona's leftmost point
        x0, y0, x1, y1 = t["holding_pipette"]["bbox_px"]
        assert x0 == 0.0 and 96.0 <= (y1 - y0) * s <= 104.0
        assert x1 < zx - b
        # the injection tip is right of the holding pipette, and its body reaches the border
        tx = t["injection_pipette"]["tip_px"][0]
        assert x1 < tx < si.image.shape[1] - 1.5 * t["injection_outer_diameter_px"]
        # the mask is the polar body's disc
        area = si.polar_body_mask.sum()
        assert area == pytest.approx(math.pi * t["polar_body"]["radius_px"] ** 2, rel=0.05)


def test_hard_cases_are_what_they_say(hard_images):
    for si in hard_images["pb_near_holding"]:
        assert abs(abs(si.truth["polar_body"]["angle_deg"]) - 180.0) < 25.0
    for si in hard_images["touching"]:
        t = si.truth
        tx, ty = t["injection_pipette"]["tip_px"]
        zx, zy = t["zona"]["center_px"]
        a, b = t["zona"]["axes_px"]
        # within 2 µm inside the zona's outer edge
        r = math.hypot(tx - zx, ty - zy)
        assert b - 2.5 / t["um_per_px"] <= r <= a + 0.5
    for si in hard_images["low_contrast"]:
        assert si.style.contrast <= 0.5


def test_style_validation():
    with pytest.raises(ValueError, match="unknown hard case"):
        SynthStyle(hard_cases=("nope",))
    with pytest.raises(ValueError, match="um_per_px"):
        SynthStyle(um_per_px=0.0)
    style = with_hard_cases(random_style(np.random.default_rng(0), 0.0), "low_contrast")
    assert style.contrast <= 0.42 and style.hard_cases == ("low_contrast",)
