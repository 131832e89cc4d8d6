import math

import cv2
import gymnasium as gym
import numpy as np
import pytest

import cellsim  # noqa: F401  (registers CellRotation-v0)
from calibration.abstract import abstract_frame
from calibration.detect import ZONA_METHODS, DetectionError, detect_zona
from calibration.pipeline import (
    STEPS,
    angle_error_deg,
    detect,
    draw_overlay,
    load_image,
    scene_from_detection,
    video_csv,
)
from cellsim.errors import CellsimError
from cellsim.render import GREY_LEVELS
from cellsim.scene import load_scene, save_scene


def test_detection_json_has_the_design_keys(plain_images):
    si = plain_images[0]
    det = detect(si.image, si.truth["um_per_px"])
    assert det.ok, det.status
    d = det.to_dict()
    assert set(d["cytoplasm"]) >= {"center_px", "radius_px"}
    assert set(d["zona"]) >= {"center_px", "axes_px", "angle_deg"}
    assert len(d["holding_pipette"]["bbox_px"]) == 4
    assert len(d["injection_pipette"]["tip_px"]) == 2
    assert set(d["polar_body"]) >= {"center_px", "radius_px", "angle_deg"}
    assert d["status"] == dict.fromkeys(STEPS, "ok")
    # the truth files of the generator use the same keys
    for k in STEPS:
        assert set(si.truth[k]) <= set(d[k])


def test_scene_round_trip_into_the_env(plain_images, tmp_path):
    si = plain_images[4]
    s = si.truth["um_per_px"]
    det = detect(si.image, s)
    scene = scene_from_detection(det, {"image": "x.png"})
    t = si.truth
    # world frame: origin at the zona centre, y up
    zx, zy = t["zona"]["center_px"]
    tx, ty = t["injection_pipette"]["tip_px"]
    assert scene.pipette_tip_um == pytest.approx(((tx - zx) * s, -(ty - zy) * s), abs=3.0)
    assert angle_error_deg(scene.polar_angle_deg, t["polar_body"]["angle_deg"]) <= 5.0
    assert scene.params["cell_minor_axis_um"] == pytest.approx(
        2 * t["zona"]["axes_px"][1] * s, rel=0.03
    )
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


def test_abstract_frame_shows_the_detected_polar_body(plain_images):
    si = plain_images[4]
    det = detect(si.image, si.truth["um_per_px"])
    scene = scene_from_detection(det)
    frame = abstract_frame(scene)
    assert frame.shape == (80, 80) and frame.dtype == np.uint8
    # the polar body sits at 4 µm / px from the frame's world origin (x in [-130, 190])
    r = scene.params["cell_minor_axis_um"] / 2 - scene.params["polar_body_diameter_um"] / 2
    phi = math.radians(scene.polar_angle_deg)
    col = (r * math.cos(phi) + 130.0) / 4.0
    row = (160.0 - r * math.sin(phi)) / 4.0
    patch = frame[int(row) - 1 : int(row) + 2, int(col) - 1 : int(col) + 2]
    assert patch.max() >= GREY_LEVELS["polar_body"] - 20
    # and it moves when the polar angle changes
    other = abstract_frame(
        type(scene)(**{**scene.__dict__, "polar_angle_deg": scene.polar_angle_deg + 90})
    )
    assert not np.array_equal(frame, other)


def test_partial_results_when_the_injection_pipette_is_missing(plain_images):
    si = plain_images[5]
    s = si.truth["um_per_px"]
    tip_x = int(si.truth["injection_pipette"]["tip_px"][0])
    img = si.image.copy()
    # paint the pipette over with the local background
    img[:, tip_x - 5 :] = np.median(img[:40, tip_x - 5 :])
    det = detect(img, s)
    assert not det.ok
    assert det.status["injection_pipette"].startswith("injection pipette not found")
    assert det.status["cytoplasm"] == det.status["zona"] == det.status["polar_body"] == "ok"
    assert det.to_dict()["injection_pipette"] is None
    scene = scene_from_detection(det)
    assert scene.pipette_tip_um is None
    overlay = draw_overlay(img, det)
    assert overlay.shape == (*img.shape, 3)
    # the failure is written on the overlay in red
    assert (overlay[:20, :, 2] > 200).sum() > (overlay[:20, :, 0] > 200).sum()


@pytest.mark.parametrize("zona_method", ZONA_METHODS)
def test_no_cell_reports_cytoplasm_and_skips_the_rest(zona_method):
    rng = np.random.default_rng(1)
    img = np.clip(160 + rng.normal(0, 4, (480, 640)), 0, 255).astype(np.uint8)
    det = detect(img, 0.6, zona_method=zona_method)
    assert det.cytoplasm is None and det.polar_body is None
    assert det.status["cytoplasm"].startswith("cytoplasm not found")
    assert "not searched" in det.status["zona"]
    with pytest.raises(DetectionError, match="no scene"):
        scene_from_detection(det)


def test_zona_method_is_threaded_through_detect(plain_images):
    si = plain_images[1]
    s = si.truth["um_per_px"]
    zonas = {}
    for method in ZONA_METHODS:
        det = detect(si.image, s, polar_body="classical", zona_method=method)
        assert det.ok, det.status
        steps = (det.cytoplasm, det.holding_pipette, det.injection_pipette)
        assert det.zona == detect_zona(si.image, s, *steps, method=method)
        zonas[method] = det.zona
    assert zonas["canny"] != zonas["radial"]
    assert detect(si.image, s, polar_body="classical").zona == zonas[ZONA_METHODS[0]]
    with pytest.raises(ValueError, match="zona method 'hough'"):
        detect(si.image, s, zona_method="hough")


def test_fine_images_are_detected_at_working_resolution(plain_images):
    si = plain_images[0]
    s = si.truth["um_per_px"]
    big = cv2.resize(si.image, None, fx=2.0, fy=2.0, interpolation=cv2.INTER_CUBIC)
    det = detect(big, s / 2.0)
    assert det.ok, det.status
    cx, cy = si.truth["cytoplasm"]["center_px"]
    # pixel centres: x_big = 2 x + 0.5
    assert math.dist(det.cytoplasm.center_px, (2 * cx + 0.5, 2 * cy + 0.5)) * s / 2 <= 2.0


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


def test_video_csv_rows(plain_images):
    rows = [(i, detect(si.image, si.truth["um_per_px"])) for i, si in enumerate(plain_images[:2])]
    text = video_csv(rows, fps=10.0).splitlines()
    assert text[0] == "frame,time_s,polar_angle_deg,tip_x_um,tip_y_um,status"
    for (_, si), line in zip(enumerate(plain_images[:2]), text[1:], strict=True):
        cells = line.split(",")
        assert angle_error_deg(float(cells[2]), si.truth["polar_body"]["angle_deg"]) <= 5.0
        assert cells[-1] == "ok"
