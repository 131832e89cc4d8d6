import math

import cv2
import numpy as np
import pytest

from calibration.detect import (
    ZONA_METHODS,
    Cytoplasm,
    DetectionError,
    Zona,
    as_gray,
    detect_cytoplasm,
    detect_holding_pipette,
    detect_injection_pipette,
    detect_zona,
    normalise_illumination,
)
from calibration.polar_body import detect_polar_body, detect_polar_body_classical
from cellsim.errors import CellsimError


def _dist_um(p, q, s):
    return math.dist(p, q) * s


def _steps(si, zona_method=ZONA_METHODS[0]):
    s = si.truth["um_per_px"]
    cyto = detect_cytoplasm(si.image, s)
    hold = detect_holding_pipette(si.image, s, cyto)
    inj = detect_injection_pipette(si.image, s)
    zona = detect_zona(si.image, s, cyto, hold, inj, method=zona_method)
    return cyto, hold, inj, zona


def _all(plain, hard):
    return plain + [si for v in hard.values() for si in v]


def test_cytoplasm_centre_within_2um(plain_images, hard_images):
    for si in _all(plain_images, hard_images):
        t, s = si.truth, si.truth["um_per_px"]
        c = detect_cytoplasm(si.image, s)
        assert _dist_um(c.center_px, t["cytoplasm"]["center_px"], s) <= 2.0
        assert c.radius_px == pytest.approx(t["cytoplasm"]["radius_px"], rel=0.03)


def test_holding_pipette_edges_within_5um(plain_images, hard_images):
    for si in _all(plain_images, hard_images):
        t, s = si.truth, si.truth["um_per_px"]
        cyto = detect_cytoplasm(si.image, s)
        hp = detect_holding_pipette(si.image, s, cyto)
        err = np.abs(np.subtract(hp.bbox_px, t["holding_pipette"]["bbox_px"]))[1:] * s
        assert err.max() <= 5.0, (err, si.style)
        assert hp.outer_diameter_px * s == pytest.approx(100.0, abs=6.0)


def test_injection_tip_within_5um_also_when_touching(plain_images, hard_images):
    for si in _all(plain_images, hard_images):
        t, s = si.truth, si.truth["um_per_px"]
        inj = detect_injection_pipette(si.image, s)
        assert _dist_um(inj.tip_px, t["injection_pipette"]["tip_px"], s) <= 5.0, si.style
        assert inj.outer_diameter_px == pytest.approx(t["injection_outer_diameter_px"], rel=0.1)
        # the bevel gives the half-apex angle (25-35° in the generator)
        assert inj.half_apex_deg == pytest.approx(t["half_apex_deg"], abs=4.0)


@pytest.mark.parametrize("method", ZONA_METHODS)
def test_zona_semi_axes_within_3_percent(plain_images, hard_images, method):
    for si in _all(plain_images, hard_images):
        t = si.truth
        _, _, _, zona = _steps(si, method)
        a, b = t["zona"]["axes_px"]
        assert zona.axes_px[0] == pytest.approx(a, rel=0.03)
        assert zona.axes_px[1] == pytest.approx(b, rel=0.03)
        assert _dist_um(zona.center_px, t["zona"]["center_px"], t["um_per_px"]) <= 2.0


@pytest.mark.parametrize(("method", "offset_px"), [("radial", 0.0), ("canny", 2.5)])
def test_zona_angle_follows_the_world_convention(method, offset_px):
    # an elongated dark-edged ring, major axis at +30° (counter-clockwise, y up)
    img = np.full((400, 400), 180, np.uint8)
    rng = np.random.default_rng(3)
    cv2.ellipse(img, (200, 200), (120, 90), -30, 0, 360, 120, 3, cv2.LINE_AA)
    cv2.circle(img, (200, 200), 60, 70, -1, cv2.LINE_AA)
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    zona = detect_zona(img, 0.5, Cytoplasm((200.0, 200.0), 60.0), method=method)
    assert zona.angle_deg == pytest.approx(30.0, abs=2.0)
    # radial finds the centre of the dark line (5 px wide with anti-aliasing), Canny its outer
    # flank, where the medium begins
    assert zona.axes_px == pytest.approx((120.0 + offset_px, 90.0 + offset_px), abs=2.0)


def test_canny_zona_with_the_injection_pipette_touching_the_cell():
    from calibration.synth import random_style, synthesize, with_hard_cases

    for seed in range(400, 404):
        rng = np.random.default_rng(seed)
        si = synthesize(rng, with_hard_cases(random_style(rng, 0.0), "touching"))
        t, s = si.truth, si.truth["um_per_px"]
        zt = Zona(tuple(t["zona"]["center_px"]), tuple(t["zona"]["axes_px"]),
                  t["zona"]["angle_deg"])  # fmt: skip
        # the generated tip lies on the zona's outer edge (indenting it by up to 2 µm)
        tx, ty = t["injection_pipette"]["tip_px"]
        cx, cy = zt.center_px
        gap_px = math.hypot(tx - cx, ty - cy) - zt.radius_px(math.atan2(-(ty - cy), tx - cx))
        assert -2.5 / s <= gap_px <= 0.5
        _, _, _, zona = _steps(si, "canny")
        assert zona.axes_px == pytest.approx(zt.axes_px, rel=0.03), seed
        assert _dist_um(zona.center_px, zt.center_px, s) <= 2.0


def test_zona_methods_name_what_is_missing():
    rng = np.random.default_rng(1)
    empty = np.clip(170 + rng.normal(0, 3, (480, 640)), 0, 255).astype(np.uint8)
    disc = empty.copy()  # a cytoplasm without a zona around it
    cv2.circle(disc, (320, 240), 80, 90, -1, cv2.LINE_AA)
    for img in (empty, disc):
        with pytest.raises(DetectionError, match="zona pellucida not found") as info:
            detect_zona(img, 0.6, Cytoplasm((320.0, 240.0), 80.0), method="canny")
        assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="zona method 'hough'"):
        detect_zona(empty, 0.6, Cytoplasm((320.0, 240.0), 80.0), method="hough")


def test_polar_body_angle_within_5deg_both_methods(plain_images, hard_images):
    radius_err = {"unet": [], "classical": []}
    for si in _all(plain_images, hard_images):
        t, s = si.truth, si.truth["um_per_px"]
        cyto, _, _, zona = _steps(si)
        truth = t["polar_body"]["angle_deg"]
        for method in ("unet", "classical"):
            pb = detect_polar_body(si.image, s, cyto, zona, method=method)
            assert pb.method == method
            err = abs((pb.angle_deg - truth + 180) % 360 - 180)
            assert err <= 5.0, (method, err, si.style)
            radius_err[method].append(abs(pb.radius_px - t["polar_body"]["radius_px"]) * s)
    # the radius is not a goal of the issue, but the scene uses it: typically within 1 µm,
    # and up to about 3 µm next to the holding pipette
    for errs in radius_err.values():
        assert np.median(errs) <= 1.0 and max(errs) <= 3.5, errs


def test_classical_fallback_is_the_public_function(plain_images):
    si = plain_images[0]
    s = si.truth["um_per_px"]
    cyto = detect_cytoplasm(si.image, s)
    pb = detect_polar_body_classical(si.image, s, cyto)
    err = abs((pb.angle_deg - si.truth["polar_body"]["angle_deg"] + 180) % 360 - 180)
    assert err <= 6.0  # about the cytoplasm centre, which is up to 1.5 µm off the zona's


def test_illumination_is_flattened(plain_images):
    si = plain_images[1]
    n = normalise_illumination(si.image, si.truth["um_per_px"])
    corners = [n[:40, :40], n[:40, -40:], n[-40:, :40], n[-40:, -40:]]
    for c in corners:
        assert np.median(c) == pytest.approx(1.0, abs=0.04)


def test_steps_name_what_is_missing():
    rng = np.random.default_rng(0)
    empty = np.clip(170 + rng.normal(0, 3, (480, 640)), 0, 255).astype(np.uint8)
    with pytest.raises(DetectionError, match=r"cytoplasm not found.*check --um-per-px"):
        detect_cytoplasm(empty, 0.6)
    with pytest.raises(DetectionError, match="injection pipette not found"):
        detect_injection_pipette(empty, 0.6)
    with pytest.raises(DetectionError, match="holding pipette not found"):
        detect_holding_pipette(empty, 0.6, Cytoplasm((320.0, 240.0), 80.0))
    with pytest.raises(DetectionError, match="polar body not found"):
        detect_polar_body_classical(empty, 0.6, Cytoplasm((320.0, 240.0), 80.0))


def test_wrong_scale_is_reported(plain_images):
    si = plain_images[2]
    with pytest.raises(DetectionError, match="check --um-per-px"):
        detect_cytoplasm(si.image, si.truth["um_per_px"] * 3.0)
    with pytest.raises(DetectionError, match="check --um-per-px"):
        detect_cytoplasm(si.image, si.truth["um_per_px"] / 3.0)


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((480, 640), np.uint8), "uniform"),
        (np.full((480, 640), 128, np.uint16), "uniform"),
        (np.zeros((20, 30), np.uint8), "too small"),
        (np.broadcast_to(np.uint8(0), (9000, 9000)), "larger than"),
        (np.zeros((480, 640, 2), np.uint8), "expected a grey or colour image"),
        (np.full((480, 640), np.nan, np.float32), "NaN"),
    ],
)
def test_bad_images_give_one_line_errors(image, message):
    with pytest.raises(ValueError, match=message) as info:
        as_gray(image)
    assert "\n" not in str(info.value)


def test_colour_and_16bit_give_the_same_cytoplasm(plain_images):
    si = plain_images[3]
    s = si.truth["um_per_px"]
    ref = detect_cytoplasm(si.image, s)
    bgr = cv2.cvtColor(si.image, cv2.COLOR_GRAY2BGR)
    col = detect_cytoplasm(bgr, s)
    deep = detect_cytoplasm(si.image.astype(np.uint16) * 257 + 100, s)
    for other in (col, deep):
        assert math.dist(other.center_px, ref.center_px) < 0.5
        assert other.radius_px == pytest.approx(ref.radius_px, abs=0.5)


def test_auto_falls_back_to_classical_without_weights(plain_images, monkeypatch, tmp_path):
    import calibration.polar_body as pbm

    monkeypatch.setattr(pbm, "default_weights_path", lambda: tmp_path / "absent.pt")
    pbm._CACHE.clear()
    si = plain_images[0]
    s = si.truth["um_per_px"]
    cyto, _, _, zona = _steps(si)
    pb = detect_polar_body(si.image, s, cyto, zona, method="auto")
    assert pb.method == "classical"
    assert abs((pb.angle_deg - si.truth["polar_body"]["angle_deg"] + 180) % 360 - 180) <= 5.0
    with pytest.raises(CellsimError, match="U-Net weights are not installed"):
        detect_polar_body(si.image, s, cyto, zona, method="unet")
    with pytest.raises(CellsimError, match="not found"):
        detect_polar_body(si.image, s, cyto, zona, weights=tmp_path / "missing.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a torch file")
    with pytest.raises(CellsimError, match="cannot be read"):
        detect_polar_body(si.image, s, cyto, zona, weights=bad)
    pbm._CACHE.clear()
