"""Tests of calibration.glass: holding pipette and injection needle detectors."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.detect import Cytoplasm, DetectionError, Zona
from calibration.glass import find_holding_pipette, find_injection_pipette
from calibration.synth import random_geometry, synthesize

REAL = Path(__file__).parents[2].parent / "shared" / "real-micrographs"


def _truth_cell(t: dict) -> tuple[Cytoplasm, Zona]:
    c = Cytoplasm(tuple(t["cytoplasm"]["center_px"]), t["cytoplasm"]["radius_px"])
    z = Zona(tuple(t["zona"]["center_px"]), tuple(t["zona"]["axes_px"]), t["zona"]["angle_deg"])
    return c, z


def _real(name: str) -> tuple[np.ndarray, dict, Cytoplasm, Zona]:
    if not (REAL / "labels.json").exists():
        pytest.skip(f"real micrographs not available at {REAL}")
    entry = next(
        e for e in json.loads((REAL / "labels.json").read_text()) if e["local_name"] == name
    )
    gray = cv2.cvtColor(cv2.imread(str(REAL / name)), cv2.COLOR_BGR2GRAY).astype(np.float32)
    lab = entry["labels"]
    c = Cytoplasm(tuple(lab["cytoplasm"]["center_px"]), lab["cytoplasm"]["radius_px"])
    ax = tuple(sorted(lab["zona"]["axes_px"], reverse=True))
    z = Zona(tuple(lab["zona"]["center_px"]), ax, 90.0 if lab["zona"]["major_axis"] == "y" else 0.0)
    return gray, entry, c, z


@pytest.mark.parametrize("name", ["r_dz1.png", "r_dz2.png", "r_dz3.png"])
def test_holding_real(name: str) -> None:
    gray, entry, c, z = _real(name)
    hp = find_holding_pipette(gray, entry["um_per_px"], c, z)
    err_um = (
        abs(hp.bbox_px[2] - entry["labels"]["holding_pipette"]["tip_face_x_px"])
        * entry["um_per_px"]
    )
    assert err_um <= 8.0  # measured 2.9-3.8 µm
    assert 0.0 <= hp.score <= 1.0


@pytest.mark.parametrize(
    "name", ["r03_usama_center.png", "s_memea75.png", "s_fss_o2.png", "s_fss_p2.png",
             "s_oocytor_262.png"],
)  # fmt: skip
def test_holding_real_absent(name: str) -> None:
    gray, entry, c, z = _real(name)
    with pytest.raises(DetectionError, match="holding pipette not found"):
        find_holding_pipette(gray, entry["um_per_px"], c, z)


def test_holding_generated_found() -> None:
    errs = []
    for seed in range(12):
        si = synthesize(np.random.default_rng(2000 + seed))
        t = si.truth
        if t["holding_pipette"] is None:
            continue
        c, z = _truth_cell(t)
        try:
            hp = find_holding_pipette(si.image.astype(np.float32), t["um_per_px"], c, z)
        except DetectionError:
            continue
        errs.append(abs(hp.bbox_px[2] - t["holding_pipette"]["bbox_px"][2]) * t["um_per_px"])
    assert errs, "no holding pipette found in 12 generated images"
    assert np.median(errs) <= 3.0  # measured median ~1.4 µm


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_none_here(seed: int) -> None:
    rng = np.random.default_rng(300 + seed)
    g = replace(random_geometry(rng), holding=None, needle=None)
    si = synthesize(rng, geometry=g)
    c, z = _truth_cell(si.truth)
    gray, s = si.image.astype(np.float32), si.truth["um_per_px"]
    with pytest.raises(DetectionError, match="holding pipette not found"):
        find_holding_pipette(gray, s, c, z)


def test_needle_blank_absent() -> None:
    gray = np.full((300, 400), 150.0, np.float32)
    c, z = Cytoplasm((200.0, 150.0), 80.0), Zona((200.0, 150.0), (100.0, 100.0), 0.0)
    with pytest.raises(DetectionError, match="injection pipette not found"):
        find_injection_pipette(gray, 0.8, c, z)
