"""Synthetic micrographs: appearances, truth against labels, determinism, ranges, validation."""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from calibration.synth import (
    CLASSES,
    Geometry,
    HoldingGlass,
    NeedleGlass,
    SynthStyle,
    random_geometry,
    random_style,
    synthesize,
    with_hard_cases,
)
from cellsim.params import load_preset

SHAPE = (360, 420)
PLAIN = SynthStyle(
    um_per_px=0.6, background_grey=170.0, noise_sigma_grey=0.0, blur_px=0.0, n_dust=0,
    vignetting=0.0, illumination_gradient=0.0, oolemma_rim=0.0, cytoplasm_tone=0.0,
)  # fmt: skip
GEOM = Geometry((62.0, 61.0), 0.0, 10.0, 47.0)  # no polar body, no pipettes


def _edge_bands(si, inside_um=2.5):
    """Mean grey of thin bands just inside the cytoplasm's left and right edges."""
    (cx, cy), r = si.truth["cytoplasm"]["center_px"], si.truth["cytoplasm"]["radius_px"]
    w = inside_um / si.truth["um_per_px"]
    rows = slice(int(cy - 0.3 * r), int(cy + 0.3 * r))
    left = si.image[rows, int(cx - r + 1) : int(cx - r + w)].astype(float).mean()
    right = si.image[rows, int(cx + r - w) : int(cx + r - 1)].astype(float).mean()
    return left, right


def _draw(style, geometry=GEOM, seed=3, shape=SHAPE, center=(200.0, 180.0)):
    return synthesize(np.random.default_rng(seed), style, shape, geometry=geometry,
                      center_px=center)  # fmt: skip


def test_same_seed_same_image_and_truth():
    a = synthesize(np.random.default_rng(7))
    b = synthesize(np.random.default_rng(7))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.labels, b.labels)
    assert a.truth == b.truth
    c = synthesize(np.random.default_rng(8))
    assert a.image.shape != c.image.shape or not np.array_equal(a.image, c.image)


def test_hoffman_relief_follows_the_shear_direction():
    # shear +x: the left edge (thickness rises along +x) is bright, the right one dark
    st = replace(PLAIN, modality="hoffman", shear_angle_deg=0.0, relief_gain=0.6)
    left, right = _edge_bands(_draw(st))
    assert left - right > 15.0
    left, right = _edge_bands(_draw(replace(st, shear_angle_deg=180.0)))
    assert right - left > 15.0


def test_dic_relief_is_stronger_and_finer_than_brightfield():
    dic = _draw(replace(PLAIN, modality="dic", shear_angle_deg=0.0, relief_gain=1.2))
    bf = _draw(replace(PLAIN, modality="brightfield", relief_gain=0.4))
    left, right = _edge_bands(dic)
    assert left - right > 25.0
    bl, br = _edge_bands(bf)
    assert abs(bl - br) < 0.4 * (left - right)  # bright field: no one-sided relief

    def texture(si):
        m = si.labels == 1
        hp = si.image.astype(np.float32) - cv2.GaussianBlur(si.image.astype(np.float32), (0, 0), 2)
        return hp[m].std()

    assert texture(dic) > 1.5 * texture(bf)


@pytest.mark.parametrize("bg", [55.0, 170.0, 240.0])
def test_brightfield_cytoplasm_grey_near_the_background(bg):
    st = replace(PLAIN, modality="brightfield", background_grey=bg, cytoplasm_tone=0.1)
    si = _draw(st)
    cyto = si.image[si.labels == 1].mean()
    back = si.image[si.labels == 0].mean()
    assert abs(cyto - back) < 0.3 * back


def test_truth_agrees_with_the_labels():
    for seed in range(6):
        rng = np.random.default_rng(seed)
        g = replace(random_geometry(rng, ("porcine", "human", "mouse")[seed % 3]), needle=None)
        si = synthesize(rng, random_style(rng, 0.0), geometry=g)
        t, lab = si.truth, si.labels
        ys, xs = np.nonzero(lab == 1)
        cx, cy = t["cytoplasm"]["center_px"]
        assert math.hypot(xs.mean() - cx, ys.mean() - cy) < 1.0
        assert math.sqrt(len(xs) / math.pi) == pytest.approx(t["cytoplasm"]["radius_px"], abs=1.5)
        assert (lab == 2).sum() > 0.5 * math.pi * 2 * t["cytoplasm"]["radius_px"]  # a ring
        a, b = t["zona"]["axes_px"]
        assert a >= b
        # labels inside the zona's outer ellipse (where nothing covers it) are cell classes
        zx, zy = t["zona"]["center_px"]
        assert lab[round(zy), round(zx)] == 1 or g.cytoplasm_offset_um != (0, 0)
        pb = t["polar_body"]
        if pb is None:
            assert not si.polar_body_mask.any()
        else:
            area = si.polar_body_mask.sum()
            assert area == pytest.approx(math.pi * pb["radius_px"] ** 2, rel=0.15, abs=6)
            py, px = np.nonzero(si.polar_body_mask)
            assert math.hypot(px.mean() - pb["center_px"][0], py.mean() - pb["center_px"][1]) < 1
            ang = math.degrees(math.atan2(-(pb["center_px"][1] - cy), pb["center_px"][0] - cx))
            assert abs((ang - pb["angle_deg"] + 180) % 360 - 180) < 1e-6
        assert set(np.unique(lab)) <= set(range(len(CLASSES)))


def test_polar_body_absent_gives_null_truth_and_no_label():
    si = _draw(PLAIN, geometry=replace(GEOM, polar_body_angle_deg=None))
    assert si.truth["polar_body"] is None and not (si.labels == 5).any()
    si = _draw(PLAIN, geometry=replace(GEOM, polar_body_angle_deg=90.0))
    assert si.truth["polar_body"]["angle_deg"] == 90.0 and (si.labels == 5).any()
    assert si.truth["polar_body"]["center_px"][1] < si.truth["cytoplasm"]["center_px"][1]


def test_holding_pipette_touches_the_zona_and_is_cut_by_the_border():
    faces, cut = [], 0
    for seed in range(12):
        rng = np.random.default_rng(seed)
        g = random_geometry(rng, "human", ("pb_near_holding",))  # forces the pipette
        si = synthesize(rng, random_style(rng, 0.0, species="human"), geometry=g)
        t = si.truth
        x0, y0, x1, y1 = t["holding_pipette"]["bbox_px"]
        assert x0 == 0.0 and 2.5 <= x1 < si.image.shape[1]
        # the tip face pushes into the zona: right of the zona's leftmost point
        zx, _ = t["zona"]["center_px"]
        assert zx - t["zona"]["axes_px"][0] - 1 < x1 < zx
        assert (si.labels[:, : int(x1)] == 3).any()
        assert abs(abs(t["polar_body"]["angle_deg"]) - 180.0) <= 23.0 + 1e-9
        faces.append(x1)
        cut += x1 < 20.0 or y0 < 0 or y1 > si.image.shape[0]
    assert cut >= 2 and max(faces) > 20.0


def test_needle_inside_the_cell_when_the_geometry_says_so():
    for tip, shape in (((0.0, 5.0), "bevel"), ((-20.0, 0.0), "spike"), ((56.0, 0.0), "bevel")):
        g = replace(GEOM, needle=NeedleGlass(tip, 8.0, shape, 3.0))
        si = _draw(PLAIN, geometry=g)
        t = si.truth["injection_pipette"]
        tx, ty = t["tip_px"]
        assert t["outer_diameter_px"] == pytest.approx(8.0 / 0.6)
        assert (tx, ty) == pytest.approx((200.0 + tip[0] / 0.6, 180.0 - tip[1] / 0.6))
        assert t["upper_left_px"][0] > tx and t["upper_left_px"][1] < ty
        lab = si.labels
        assert lab[round(ty - 3), round(tx + 12)] == 4  # needle over the cell
        assert (lab[:, -1] == 4).any()  # the shank reaches the right border
        under = GEOM.cytoplasm_radius_um > math.hypot(*tip)
        assert (lab == 1).sum() < (_draw(PLAIN).labels == 1).sum() or not under


def test_touching_hard_case_tip_on_the_zona_edge():
    for seed in range(4):
        rng = np.random.default_rng(seed)
        si = synthesize(rng, with_hard_cases(random_style(rng, 0.0), "touching"))
        t, s = si.truth, si.truth["um_per_px"]
        tx, ty = t["injection_pipette"]["tip_px"]
        (zx, zy), (a, b) = t["zona"]["center_px"], t["zona"]["axes_px"]
        r = math.hypot(tx - zx, ty - zy)
        assert b - 2.5 / s <= r <= a + 0.5


def test_jpeg_and_resampling_are_applied():
    base = replace(PLAIN, modality="dic", relief_gain=1.2)
    raw = _draw(base).image.astype(float)
    jpg = _draw(replace(base, jpeg_quality=20)).image.astype(float)
    assert 0.3 < np.abs(jpg - raw).mean() < 8.0
    small = _draw(replace(base, resample_factor=0.4)).image.astype(float)

    def hf(img):
        return np.abs(np.diff(img, axis=1)).mean()

    assert hf(small) < 0.8 * hf(raw)


def test_scale_size_and_modality_ranges():
    seen = set()
    for seed in range(10):
        rng = np.random.default_rng(100 + seed)
        st = random_style(rng)
        assert 0.3 <= st.um_per_px <= 1.2 and st.modality in ("brightfield", "hoffman", "dic")
        seen.add(st.modality)
        si = synthesize(rng, st, species=("porcine", "human", "mouse")[seed % 3])
        h, w = si.image.shape
        assert 300 <= h <= 1600 and 300 <= w <= 1600 and si.labels.shape == (h, w)
        assert si.image.dtype == np.uint8 and si.truth["species"] in ("porcine", "human", "mouse")
        assert set(si.truth) == {"cytoplasm", "zona", "holding_pipette", "injection_pipette",
                                 "polar_body", "um_per_px", "style", "species"}  # fmt: skip
    assert len(seen) >= 2


def test_species_sizes_come_from_the_presets():
    for sp, (lo, hi) in (("human", (145, 155)), ("mouse", (94, 104)), ("porcine", (120, 130))):
        p = load_preset(sp)
        assert p.ranges.ranges["cell_minor_axis_um"] == (lo, hi)
        assert "zona_thickness_um" in p.vision and "cytoplasm_diameter_um" in p.vision
        g = random_geometry(np.random.default_rng(0), sp)
        assert lo <= 2 * g.zona_semi_axes_um[1] <= hi
        cyto = p.vision["cytoplasm_diameter_um"]
        assert 2 * g.cytoplasm_radius_um <= cyto[1] + 1e-9
        assert p.vision["zona_thickness_um"][0] <= g.zona_thickness_um


def test_preset_vision_table_is_validated(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[vision]\nzona_thickness_um = [5.0, 2.0]\n")
    with pytest.raises(ValueError, match=r"vision\.zona_thickness_um"):
        load_preset(bad)


def test_style_and_geometry_validation():
    with pytest.raises(ValueError, match="unknown hard case"):
        SynthStyle(hard_cases=("nope",))
    with pytest.raises(ValueError, match="um_per_px"):
        SynthStyle(um_per_px=0.0)
    with pytest.raises(ValueError, match="modality"):
        SynthStyle(modality="phase")
    with pytest.raises(ValueError, match="jpeg_quality"):
        SynthStyle(jpeg_quality=101)
    with pytest.raises(ValueError, match="resample_factor"):
        SynthStyle(resample_factor=0.0)
    with pytest.raises(ValueError, match="needle shape"):
        NeedleGlass((0.0, 0.0), 8.0, shape="round")
    with pytest.raises(ValueError, match="inner_diameter_um"):
        HoldingGlass(20.0, 30.0, -60.0)
    with pytest.raises(ValueError, match="species"):
        random_geometry(np.random.default_rng(0), "hamster")
    style = with_hard_cases(random_style(np.random.default_rng(0), 0.0), "low_contrast")
    assert style.contrast <= 0.42 and style.hard_cases == ("low_contrast",)
