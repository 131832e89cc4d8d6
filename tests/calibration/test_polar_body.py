"""Polar-body detection (step 5): generated images, none-here cases and the real dev images."""

import dataclasses
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.detect import Cytoplasm, DetectionError, Zona
from calibration.polar_body import PolarBody, detect_polar_body, find_polar_body
from calibration.synth import random_geometry, synthesize

REAL = Path(__file__).parents[2].parent / "shared" / "real-micrographs"
N_SYNTH = 60


def _angle_error(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def _truth_inputs(si):
    """Labelled cytoplasm and zona, and the pipettes' pixels as the exclusion mask."""
    t = si.truth
    cyto = Cytoplasm(tuple(t["cytoplasm"]["center_px"]), t["cytoplasm"]["radius_px"])
    z = t["zona"]
    zona = Zona(tuple(z["center_px"]), tuple(z["axes_px"]), z["angle_deg"])
    exclude = (si.labels == 3) | (si.labels == 4)
    return si.image.astype(np.float32), t["um_per_px"], cyto, zona, exclude


@pytest.fixture(scope="module")
def synth_results():
    """(truth angle or None, detection or None) on N_SYNTH generated images."""
    out = []
    for seed in range(N_SYNTH):
        si = synthesize(np.random.default_rng(5000 + seed))
        try:
            pb = find_polar_body(*_truth_inputs(si))
        except DetectionError:
            pb = None
        truth = si.truth["polar_body"]
        out.append((None if truth is None else truth["angle_deg"], pb))
    return out


def test_generated_found_rate_and_angle(synth_results):
    hits = [(a, pb) for a, pb in synth_results if a is not None]
    found = [(a, pb) for a, pb in hits if pb is not None]
    assert len(found) >= 0.55 * len(hits)  # measured: 39 of 52 (0.75)
    err = np.array([_angle_error(pb.angle_deg, a) for a, pb in found])
    # measured: 0.97° and 6.9° (1.3° and 10.4° with the centre from the blob filter's strongest
    # lobe, one half of a relief-contrast body)
    assert np.median(err) <= 2.0
    assert np.percentile(err, 90) <= 14.0
    for _, pb in found:
        assert isinstance(pb, PolarBody) and pb.method == "annulus"
        assert 0.5 <= pb.score <= 1.0
        assert pb.radius_px > 0


def test_generated_false_positive_rate(synth_results):
    absent = [pb for a, pb in synth_results if a is None]
    rng = np.random.default_rng(77)
    for _ in range(12):
        g = dataclasses.replace(random_geometry(rng), polar_body_angle_deg=None)
        si = synthesize(rng, geometry=g)
        try:
            absent.append(find_polar_body(*_truth_inputs(si)))
        except DetectionError as exc:
            assert str(exc).startswith("polar body not found: ")
            absent.append(None)
    fp = sum(pb is not None for pb in absent)
    assert fp <= 0.4 * len(absent)  # measured: 5 of 20


def test_angle_is_about_the_cytoplasm_centre():
    rng = np.random.default_rng(3)
    g = dataclasses.replace(random_geometry(rng), polar_body_angle_deg=60.0)
    si = synthesize(rng, geometry=g)
    pb = find_polar_body(*_truth_inputs(si))
    cx, cy = si.truth["cytoplasm"]["center_px"]
    px, py = pb.center_px
    assert pb.angle_deg == pytest.approx(math.degrees(math.atan2(-(py - cy), px - cx)))
    assert _angle_error(pb.angle_deg, 60.0) <= 10.0
    # the wrapper takes any image type
    _, s, cyto, zona, ex = _truth_inputs(si)
    pb2 = detect_polar_body(cv2.cvtColor(si.image, cv2.COLOR_GRAY2BGR), s, cyto, zona, ex)
    assert _angle_error(pb2.angle_deg, pb.angle_deg) <= 1.0


def test_forced_absence_raises():
    rng = np.random.default_rng(11)
    g = dataclasses.replace(random_geometry(rng), polar_body_angle_deg=None)
    si = synthesize(rng, geometry=g)
    with pytest.raises(DetectionError, match=r"^polar body not found: "):
        find_polar_body(*_truth_inputs(si))


def _cell(rng, nucleus: bool, pb_angle: float | None) -> np.ndarray:
    """A plain cell: granular cytoplasm, perivitelline space, zona; a GV nucleus or a polar body."""
    h = w = 400
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    r = np.hypot(xx - 200, yy - 200)
    img = np.full((h, w), 170.0, np.float32)
    img[r < 150] = 150.0  # zona
    img[r < 132] = 180.0  # perivitelline space
    tex = cv2.GaussianBlur(rng.normal(0, 25, (h, w)).astype(np.float32), (0, 0), 1.5)
    img[r < 120] = 120.0 + tex[r < 120]  # granular cytoplasm
    if nucleus:  # nucleus (clear) with a dark nucleolus at 0.35 R
        rn = np.hypot(xx - 200, yy - 242)
        img[rn < 22] = 165.0
        img[rn < 10] = 90.0
        img[(rn > 21) & (rn < 24)] = 100.0
    if pb_angle is not None:
        a = math.radians(pb_angle)
        rp = np.hypot(xx - (200 + 126 * math.cos(a)), yy - (200 - 126 * math.sin(a)))
        img[rp < 9] = 110.0
    img += rng.normal(0, 3, (h, w)).astype(np.float32)
    return np.clip(img, 0, 255)


def test_nucleus_inside_is_not_a_polar_body():
    rng = np.random.default_rng(0)
    cyto, zona = Cytoplasm((200.0, 200.0), 120.0), Zona((200.0, 200.0), (150.0, 150.0), 0.0)
    with pytest.raises(DetectionError, match=r"^polar body not found: "):
        find_polar_body(_cell(rng, nucleus=True, pb_angle=None), 0.5, cyto, zona)
    pb = find_polar_body(_cell(rng, nucleus=True, pb_angle=135.0), 0.5, cyto, zona)
    assert _angle_error(pb.angle_deg, 135.0) <= 5.0


def test_bad_input():
    with pytest.raises(ValueError):
        find_polar_body(np.zeros((100, 100), np.float32), 0.0, Cytoplasm((50.0, 50.0), 30.0), None)


def _real_entries():
    labels = json.loads((REAL / "labels.json").read_text())
    for e in labels:
        lb = e["labels"]
        img = cv2.imread(str(REAL / e["local_name"]), cv2.IMREAD_GRAYSCALE).astype(np.float32)
        c, z = lb["cytoplasm"], lb["zona"]
        axes = sorted(z["axes_px"], reverse=True)
        zona = Zona(tuple(z["center_px"]), tuple(axes), 90.0 if z["major_axis"] == "y" else 0.0)
        ex = np.zeros(img.shape, bool)
        if lb["holding_pipette"]:
            ex[:, : int(lb["holding_pipette"]["tip_face_x_px"]) + 1] = True
        if lb["injection_pipette"]:
            tx, ty = lb["injection_pipette"]["tip_px"]
            hw = int(4.0 / e["um_per_px"])
            ex[int(ty) - hw : int(ty) + hw + 1, int(tx) :] = True
        cyto = Cytoplasm(tuple(c["center_px"]), c["radius_px"])
        yield e, img, cyto, zona, ex


@pytest.mark.skipif(not (REAL / "labels.json").exists(), reason=f"real micrographs absent: {REAL}")
def test_real_dev_images():
    found, fp, passed = 0, 0, 0
    for e, img, cyto, zona, ex in _real_entries():
        lab = e["labels"]["polar_body"]
        try:
            pb = find_polar_body(img, e["um_per_px"], cyto, zona, ex)
        except DetectionError:
            pb = None
        if lab is None:
            fp += pb is not None
            continue
        if pb is not None:
            found += 1
            err = math.hypot(
                pb.center_px[0] - lab["center_px"][0], pb.center_px[1] - lab["center_px"][1]
            )
            passed += err <= 2 * lab["unc_px"] + 0.1 * cyto.radius_px
            # measured: 7.3°, 3.6°, 15.5° (r03, s_fss_o2, s_fss_p2)
            assert _angle_error(pb.angle_deg, lab["angle_deg"]) <= 20.0, e["local_name"]
    assert fp == 0  # r_dz2, r_dz3, s_sergi_f0, s_oocytor_262: no polar body
    assert found >= 3 and passed >= 3  # measured: 3 of 5 (r03, s_fss_o2, s_fss_p2)
