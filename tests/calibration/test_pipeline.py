"""calibration.pipeline: the whole detection, scale estimation, frames, scenes, overlays."""

import dataclasses
import math
import re

import cv2
import gymnasium as gym
import numpy as np
import pytest

import cellsim  # noqa: F401  (registers CellRotation-v0)
from calibration.abstract import abstract_frame
from calibration.accuracy import synthetic_errors
from calibration.detect import DetectionError, HoldingPipette, InjectionPipette, as_gray
from calibration.pipeline import (
    STEPS,
    angle_error_deg,
    clear_frame,
    detect,
    draw_overlay,
    estimate_scale,
    glass_mask,
    load_image,
    scene_from_detection,
    species_cytoplasm_radius_um,
)
from calibration.synth import random_style, synthesize
from cellsim.errors import CellsimError
from cellsim.render import GREY_LEVELS
from cellsim.scene import load_scene, save_scene
from tests.calibration.conftest import HELD_GEOMETRY, held_cell

# calibration/glass.py:144 (np.nanmedian of an all-NaN strip) warns; see test_accuracy.py

# measured errors on the three held cells (brightfield, hoffman, dic)
HELD_MAX = {"cyto_center_um": 0.45, "cyto_radius_um": 2.25, "zona_axes_pct": 2.15,
            "hold_face_um": 3.89, "tip_um": 3.88, "pb_deg": 3.18}  # fmt: skip


@pytest.fixture(scope="module")
def held_dets(held_cells):
    return [detect(si.image, si.truth["um_per_px"]) for si in held_cells]


def test_every_step_succeeds_on_the_held_cells(held_cells, held_dets):
    for si, det in zip(held_cells, held_dets, strict=True):
        assert det.ok, det.status
        assert det.status == dict.fromkeys(STEPS, "ok") and det.failures == []
        assert det.scale_source == "given" and det.warnings == () and det.method == "auto"
        err = synthetic_errors(det, si.truth)
        assert set(err) == set(HELD_MAX)
        for k, v in err.items():
            assert v <= 2.0 * HELD_MAX[k], (si.style.modality, k, v)


def test_detection_json_has_the_design_keys(held_cells, held_dets):
    si, det = held_cells[0], held_dets[0]
    d = det.to_dict()
    assert set(d["cytoplasm"]) >= {"center_px", "radius_px", "score"}
    assert set(d["zona"]) >= {"center_px", "axes_px", "angle_deg"}
    assert len(d["holding_pipette"]["bbox_px"]) == 4
    assert len(d["injection_pipette"]["tip_px"]) == 2
    assert set(d["polar_body"]) >= {"center_px", "radius_px", "angle_deg"}
    assert d["status"] == dict.fromkeys(STEPS, "ok")
    assert d["um_per_px"] == 0.6 and d["scale_source"] == "given" and d["warnings"] == []
    assert d["image_shape_px"] == [480, 640] and d["method"] == "auto"
    for k in STEPS:  # the generator's truth uses the same keys
        assert set(si.truth[k]) <= set(d[k])
        assert 0.0 <= d[k]["score"] <= 1.0


def test_scene_round_trip_into_the_env(held_cells, held_dets, tmp_path):
    si, det = held_cells[0], held_dets[0]
    s, t = si.truth["um_per_px"], si.truth
    scene = scene_from_detection(det, {"image": "x.png"})
    zx, zy = t["zona"]["center_px"]
    tx, ty = t["injection_pipette"]["tip_px"]
    assert scene.pipette_tip_um == pytest.approx(((tx - zx) * s, -(ty - zy) * s), abs=5.0)
    assert angle_error_deg(scene.polar_angle_deg, t["polar_body"]["angle_deg"]) <= 5.0
    assert scene.params["cell_minor_axis_um"] == pytest.approx(
        2 * t["zona"]["axes_px"][1] * s, rel=0.03
    )
    # measured 137 µm for the 100 µm pipette: glass.py's band takes in the dark wall halo
    assert 80.0 <= scene.params["holding_outer_diameter_um"] <= 160.0
    assert scene.source["image"] == "x.png" and scene.source["um_per_px"] == s
    path = tmp_path / "scene.json"
    save_scene(scene, path)
    assert load_scene(path) == scene
    env = gym.make("CellRotation-v0")
    _, info = env.reset(seed=0, options={"scene": str(path)})
    assert info["polar_angle_deg"] == pytest.approx(scene.polar_angle_deg, abs=1e-6)
    assert info["pipette_tip_um"] == pytest.approx(scene.pipette_tip_um, abs=1e-6)
    p = env.unwrapped.params
    assert p.cell.cell_minor_axis_um == pytest.approx(scene.params["cell_minor_axis_um"])
    assert p.cell.polar_body_diameter_um == pytest.approx(scene.params["polar_body_diameter_um"])
    env.close()


def test_abstract_frame_shows_the_detected_polar_body(held_dets):
    scene = scene_from_detection(held_dets[1])
    frame = abstract_frame(scene)
    assert frame.shape == (80, 80) and frame.dtype == np.uint8
    # the polar body sits at 4 µm / px from the frame's world origin (x in [-130, 190])
    r = scene.params["cell_minor_axis_um"] / 2 - scene.params["polar_body_diameter_um"] / 2
    phi = math.radians(scene.polar_angle_deg)
    col = (r * math.cos(phi) + 130.0) / 4.0
    row = (160.0 - r * math.sin(phi)) / 4.0
    patch = frame[int(row) - 1 : int(row) + 2, int(col) - 1 : int(col) + 2]
    assert patch.max() >= GREY_LEVELS["polar_body"] - 20
    other = abstract_frame(dataclasses.replace(scene, polar_angle_deg=scene.polar_angle_deg + 90))
    assert not np.array_equal(frame, other)


def test_partial_results_when_the_needle_is_absent():
    si = held_cell(geometry=dataclasses.replace(HELD_GEOMETRY, needle=None))
    det = detect(si.image, si.truth["um_per_px"])
    assert not det.ok
    assert det.status["injection_pipette"].startswith("injection pipette not found")
    for k in ("cytoplasm", "holding_pipette", "zona", "polar_body"):
        assert det.status[k] == "ok", det.status
    assert det.failures == [det.status["injection_pipette"]]
    assert det.to_dict()["injection_pipette"] is None
    scene = scene_from_detection(det)
    assert scene.pipette_tip_um is None
    overlay = draw_overlay(si.image, det)
    assert overlay.shape == (*si.image.shape, 3) and overlay.dtype == np.uint8
    # the failure is written on the overlay in red
    assert (overlay[:20, :, 2] > 200).sum() > (overlay[:20, :, 0] > 200).sum()


def _noise(seed=1):
    rng = np.random.default_rng(seed)
    return np.clip(160 + rng.normal(0, 4, (480, 640)), 0, 255).astype(np.uint8)


def test_no_cell_every_status_says_why():
    det = detect(_noise(), 0.6)
    assert det.cytoplasm is None and det.zona is None and det.polar_body is None
    assert det.status["cytoplasm"].startswith("cytoplasm not found")
    assert "check --um-per-px" in det.status["cytoplasm"]
    for k in STEPS[1:]:
        assert det.status[k] == f"{k.replace('_', ' ')} not searched: the cytoplasm was not found"
    assert len(det.failures) == len(STEPS) and not det.ok
    with pytest.raises(DetectionError, match="no scene"):
        scene_from_detection(det)
    # without a scale: every step says that no cell was found at any size
    det = detect(_noise(), None)
    assert det.scale_source == "estimated" and det.cytoplasm is None
    for k in STEPS:
        assert det.status[k].startswith("cytoplasm not found") and "(at any scale)" in det.status[k]
    assert all("\n" not in v for v in det.status.values())


def test_bad_arguments_raise_one_line_value_errors(held_cells):
    img = held_cells[0].image
    for kw, msg in (({"method": "hough"}, "method 'hough'"),):
        with pytest.raises(ValueError, match=msg):
            detect(img, 0.6, **kw)
    for bad in (-1.0, 0.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="um_per_px: expected a positive number"):
            detect(img, bad)
    with pytest.raises(CellsimError):
        species_cytoplasm_radius_um("dragon")


def test_fine_images_are_detected_at_working_resolution(held_cells):
    si = held_cells[0]
    s = si.truth["um_per_px"]
    big = cv2.resize(si.image, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
    det = detect(big, s / 2.0)
    assert det.ok, det.status
    assert det.image_shape == (960, 1280)
    cx, cy = si.truth["cytoplasm"]["center_px"]
    # pixel centres: x_big = 2 x + 0.5
    assert math.dist(det.cytoplasm.center_px, (2 * cx + 0.5, 2 * cy + 0.5)) * s / 2 <= 1.5
    assert det.cytoplasm.radius_px == pytest.approx(
        2 * si.truth["cytoplasm"]["radius_px"], rel=0.06
    )


# --------------------------------------------------------------------------------- scale
# (species, image seed): measured relative error of the estimated scale [%]
SCALE_CASES = {("porcine", 8002): -1.2, ("porcine", 8003): 10.5, ("human", 8000): 3.5,
               ("human", 8004): 4.0, ("mouse", 8000): -4.3}  # fmt: skip


def _species_image(species, seed):
    rng = np.random.default_rng(seed)
    return synthesize(rng, random_style(rng, 0.0, species=species), species=species)


@pytest.mark.parametrize(("species", "seed"), list(SCALE_CASES))
def test_scale_is_estimated_from_the_species_cell_size(species, seed):
    si = _species_image(species, seed)
    s = si.truth["um_per_px"]
    det = detect(si.image, None, species=species)
    assert det.scale_source == "estimated" and det.cytoplasm is not None
    err = 100 * (det.um_per_px / s - 1)
    assert abs(err) <= max(2.0 * abs(SCALE_CASES[species, seed]), 2.0), err
    assert det.warnings == ()  # an estimated scale is not questioned
    assert estimate_scale(clear_frame(as_gray(si.image)), species) == pytest.approx(det.um_per_px)


def test_held_cell_scale_estimate(held_cells):
    det = detect(held_cells[0].image, None)
    assert det.um_per_px == pytest.approx(0.6, rel=0.04) and det.ok, det.status  # measured 0.612


def _likely(warning):
    m = re.search(r"the likely scale is ([0-9.]+) µm/px", warning)
    assert m, warning
    return float(m.group(1))


def test_a_scale_2x_off_gives_a_warning_naming_the_likely_scale():
    # mouse: at twice the scale the cytoplasm still falls in the searched radii
    si = _species_image("mouse", 8000)
    s = si.truth["um_per_px"]
    det = detect(si.image, 2 * s, species="mouse")
    assert det.scale_source == "given" and det.um_per_px == 2 * s
    (w,) = det.warnings
    assert "outside the mouse range" in w and "\n" not in w
    assert _likely(w) == pytest.approx(s, rel=0.1)  # measured 0.552 for 0.537
    assert detect(si.image, s, species="mouse").warnings == ()


@pytest.mark.parametrize("factor", [2.0, 0.5])
def test_a_porcine_scale_2x_off_is_questioned(held_cells, factor):
    det = detect(held_cells[0].image, 0.6 * factor)
    (w,) = det.warnings
    assert "outside the porcine range" in w and "the likely scale is" in w
    if factor == 0.5:
        assert _likely(w) == pytest.approx(0.6, rel=0.25)  # measured 0.677


def test_the_likely_scale_of_a_porcine_cell_2x_too_coarse_is_right(held_cells):
    det = detect(held_cells[0].image, 1.2)
    assert _likely(det.warnings[0]) == pytest.approx(0.6, rel=0.2)


# --------------------------------------------------------------------------------- frames
def _framed(img, value, width=2):
    out = img.copy()
    out[:width, :] = out[-width:, :] = value
    out[:, :width] = out[:, -width:] = value
    return out


@pytest.mark.parametrize("value", [0, 255])
def test_clear_frame_replaces_a_frame_line(held_cells, value):
    g = as_gray(held_cells[0].image)
    framed = as_gray(_framed(held_cells[0].image, value))
    out = clear_frame(framed)
    assert out is not framed and np.array_equal(
        framed, as_gray(_framed(held_cells[0].image, value))
    )
    assert np.array_equal(out[2:-2, 2:-2], g[2:-2, 2:-2])
    border = np.ones(g.shape, bool)
    border[2:-2, 2:-2] = False
    assert np.abs(framed - g)[border].mean() > 60.0
    assert np.abs(out - g)[border].mean() < 5.0  # replaced by the rows just inside


def test_clear_frame_leaves_an_unframed_image_unchanged(held_cells):
    for si in held_cells:
        g = as_gray(si.image)
        assert np.array_equal(clear_frame(g), g)


def test_a_frame_does_not_change_the_detection(held_cells, held_dets):
    det = detect(_framed(held_cells[0].image, 0), 0.6)
    assert det.ok, det.status
    assert math.dist(det.cytoplasm.center_px, held_dets[0].cytoplasm.center_px) <= 0.5


def test_glass_mask_covers_the_pipettes():
    hold = HoldingPipette((0.0, 100.0, 50.0, 200.0))
    inj = InjectionPipette((300.0, 160.0), (306.0, 150.0), 10.0)
    m = glass_mask((300, 400), 1.0, hold, inj, margin_um=3.0)
    assert m.dtype == bool and m.shape == (300, 400)
    assert m[150, 25] and m[98, 25] and not m[95, 25] and m[150, 52] and not m[150, 56]
    assert m[155, 350] and m[155, 399] and not m[130, 350] and not m[155, 280]
    assert not glass_mask((300, 400), 1.0, None, None).any()


def test_load_image_errors(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"\x89PNG not really")
    with pytest.raises(CellsimError, match="cannot decode"):
        load_image(bad)
    with pytest.raises(FileNotFoundError):
        load_image(tmp_path / "missing.png")
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(CellsimError, match="cannot decode"):
        load_image(empty)
    with pytest.raises(CellsimError, match="is a folder"):
        load_image(tmp_path)
    deep = tmp_path / "deep.png"
    cv2.imwrite(str(deep), np.full((70, 80), 4000, np.uint16))
    assert load_image(deep).dtype == np.uint16
