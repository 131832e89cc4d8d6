"""Steps 1 and 4 (calibration.cell): the cytoplasm and the zona on generated images of every
modality and species, a field without a cell, colour and 16-bit inputs."""

import math

import cv2
import numpy as np
import pytest

from calibration.cell import find_cytoplasm, find_zona
from calibration.detect import CYTOPLASM_RADIUS_UM, Cytoplasm, DetectionError, as_gray
from calibration.synth import MODALITIES, SPECIES, random_style, synthesize

# calibration/glass.py:144 (np.nanmedian of an all-NaN strip) warns; see test_accuracy.py

PER_CELL = 4
"""Images per (species, modality): each modality and each species gets 12."""

# Medians measured on the seeded grid below, per group of 12 images:
# (cytoplasm centre [µm], cytoplasm radius [%], zona semi-axes [%], zona centre [µm],
#  zonae found of 12)
MEASURED = {
    "porcine": (1.33, 1.59, 3.14, 1.22, 12),
    "human": (1.02, 7.99, 2.30, 1.25, 12),
    "mouse": (1.89, 6.11, 4.37, 3.20, 10),
    "brightfield": (0.51, 6.32, 2.93, 1.41, 11),
    "hoffman": (1.46, 4.94, 3.00, 1.33, 11),
    "dic": (1.21, 4.76, 4.93, 2.83, 12),
}
LOSS = 1.9
"""A median may grow to this multiple of its measured value: a 2x loss of accuracy fails."""


def _pipette_mask(si):
    """The true pipettes' pixels grown by 3 µm (what the pipeline's glass mask blocks)."""
    m = np.isin(si.labels, (3, 4)).astype(np.uint8)
    k = 2 * math.ceil(3.0 / si.truth["um_per_px"]) + 1
    return cv2.dilate(m, np.ones((k, k), np.uint8)).astype(bool)


@pytest.fixture(scope="module")
def grid():
    """Errors of steps 1 and 4 on PER_CELL images of every (species, modality)."""
    rows = []
    for i, species in enumerate(SPECIES):
        for j, modality in enumerate(MODALITIES):
            for k in range(PER_CELL):
                rng = np.random.default_rng(7000 + 100 * i + 10 * j + k)
                style = random_style(rng, 0.0, modality=modality, species=species)
                si = synthesize(rng, style, species=species)
                t, s = si.truth, si.truth["um_per_px"]
                g = as_gray(si.image)
                row = {"species": species, "modality": modality}
                c = find_cytoplasm(g, s, CYTOPLASM_RADIUS_UM)  # found on all 36
                row["cc"] = math.dist(c.center_px, t["cytoplasm"]["center_px"]) * s
                row["cr"] = 100 * abs(c.radius_px / t["cytoplasm"]["radius_px"] - 1)
                try:
                    z = find_zona(g, s, c, _pipette_mask(si))
                except DetectionError as exc:
                    assert str(exc).startswith("zona pellucida not found")
                    rows.append(row)
                    continue
                row["za"] = 100 * max(
                    abs(x / y - 1) for x, y in zip(z.axes_px, t["zona"]["axes_px"], strict=True)
                )
                row["zc"] = math.dist(z.center_px, t["zona"]["center_px"]) * s
                assert 0.0 <= z.score <= 1.0 and z.n_points >= 20
                rows.append(row)
    return rows


def _medians(rows, key, value):
    sel = [r for r in rows if r[key] == value]
    assert len(sel) == 3 * PER_CELL
    out = [float(np.median([r[q] for r in sel if q in r])) for q in ("cc", "cr", "za", "zc")]
    return (*out, sum("za" in r for r in sel))


@pytest.mark.parametrize(("key", "value"), [("species", v) for v in SPECIES]
                         + [("modality", v) for v in MODALITIES])  # fmt: skip
def test_cytoplasm_and_zona_median_errors(grid, key, value):
    got = _medians(grid, key, value)
    want = MEASURED[value]
    for name, g, w in zip(("cyto centre µm", "cyto radius %", "zona axes %", "zona centre µm"),
                          got[:4], want[:4], strict=True):  # fmt: skip
        assert g <= LOSS * w, (value, name, g, w)
    assert got[4] >= want[4], (value, "zonae found", got[4])


def test_most_cytoplasm_centres_are_close(grid):
    # measured: 30 of 36 within 3 µm, 1 more than 20 µm off (a neighbouring cell)
    close = sum(r["cc"] <= 3.0 for r in grid)
    assert close >= 27, close
    assert sum(r["cc"] > 20.0 for r in grid) <= 2


@pytest.mark.parametrize("angle_deg", [30.0, -50.0])
def test_zona_angle_follows_the_world_convention(angle_deg):
    # a granular disc inside a thin elongated ring, major axis at angle_deg (counter-clockwise,
    # y up); sizes within the zona-to-cytoplasm prior
    rng = np.random.default_rng(3)
    img = np.full((400, 400), 170.0, np.float32)
    cv2.ellipse(img, (200, 200), (118, 106), -angle_deg, 0, 360, 120, 2, cv2.LINE_AA)
    disc = np.zeros_like(img)
    cv2.circle(disc, (200, 200), 88, 1.0, -1, cv2.LINE_AA)
    img += disc * (rng.normal(-20, 12, img.shape))
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.float32)
    cyto = find_cytoplasm(img, 0.6, CYTOPLASM_RADIUS_UM)
    assert math.dist(cyto.center_px, (200, 200)) <= 1.5
    assert cyto.radius_px == pytest.approx(88.0, abs=2.0)
    zona = find_zona(img, 0.6, cyto)
    assert zona.angle_deg == pytest.approx(angle_deg, abs=2.5)  # measured 30.0
    assert zona.axes_px == pytest.approx((118.0, 106.0), abs=3.0)  # measured 115.9, 104.2


def _noise(seed=0, shape=(480, 640)):
    rng = np.random.default_rng(seed)
    return np.clip(170 + rng.normal(0, 4, shape), 0, 255).astype(np.uint8)


@pytest.mark.parametrize("seed", [0, 1])
def test_no_cell_is_a_one_line_detection_error(seed):
    with pytest.raises(DetectionError, match=r"cytoplasm not found.*check --um-per-px") as info:
        find_cytoplasm(as_gray(_noise(seed)), 0.6, CYTOPLASM_RADIUS_UM)
    assert "\n" not in str(info.value)


def test_a_zona_without_an_edge_says_so_by_its_score(held_cells):
    # the outer edge of a real zona can be as faint as noise, so the size prior places it; the
    # score tells how much of it the image showed
    noise = find_zona(as_gray(_noise(2)), 0.6, Cytoplasm((320.0, 240.0), 80.0))
    si = held_cells[0]
    s = si.truth["um_per_px"]
    seen = find_zona(
        as_gray(si.image), s, find_cytoplasm(as_gray(si.image), s, CYTOPLASM_RADIUS_UM)
    )
    assert noise.score < 0.25 < seen.score


def test_colour_and_16bit_give_the_same_cytoplasm(held_cells):
    si = held_cells[1]
    s = si.truth["um_per_px"]
    ref = find_cytoplasm(as_gray(si.image), s, CYTOPLASM_RADIUS_UM)
    bgr = cv2.cvtColor(si.image, cv2.COLOR_GRAY2BGR)
    bgra = cv2.cvtColor(si.image, cv2.COLOR_GRAY2BGRA)
    deep = si.image.astype(np.uint16) * 257
    for other in (bgr, bgra, deep):
        c = find_cytoplasm(as_gray(other), s, CYTOPLASM_RADIUS_UM)
        assert math.dist(c.center_px, ref.center_px) <= 0.5
        assert c.radius_px == pytest.approx(ref.radius_px, abs=0.5)
    # and the reference is right
    assert math.dist(ref.center_px, si.truth["cytoplasm"]["center_px"]) * s <= 1.0
