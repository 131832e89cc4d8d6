"""calibration.accuracy: the scoring rule, and detection on the shared real micrographs."""

import warnings

import numpy as np
import pytest

from calibration.accuracy import STRUCTURES, load_labels, score_labelled, synthetic_errors
from calibration.detect import Cytoplasm
from calibration.pipeline import Detection, detect, load_image
from cellsim.errors import CellsimError

ENTRY = {
    "local_name": "hand.png",
    "um_per_px": 0.5,
    "labels": {
        "cytoplasm": {"center_px": [200, 150], "radius_px": 100, "center_unc_px": 4,
                      "radius_unc_px": 5},
        "zona": {"center_px": [201, 150], "axes_px": [130, 126], "center_unc_px": 5,
                 "axes_unc_px": 6},
        "holding_pipette": {"tip_face_x_px": 60, "unc_px": 3},
        "injection_pipette": None,
        "polar_body": {"center_px": [260, 80], "unc_px": 8},
    },
}  # fmt: skip
"""A hand-made labelled image; every tolerance is 2·unc + 0.1·R with R = 100 px."""


def _exact():
    lab = ENTRY["labels"]
    return {
        "cytoplasm": {"center_px": [200.0, 150.0], "radius_px": 100.0},
        "zona": {"center_px": [201.0, 150.0], "axes_px": [126.0, 130.0], "angle_deg": 90.0},
        "holding_pipette": {"bbox_px": [0.0, 100.0, 60.0, 200.0]},
        "injection_pipette": None,
        "polar_body": {"center_px": list(lab["polar_body"]["center_px"]), "radius_px": 8.0},
    }


def test_a_detection_at_the_labels_passes():
    res = score_labelled(_exact(), ENTRY)
    assert set(res) == set(STRUCTURES)
    for k in ("cytoplasm", "zona", "holding_pipette", "polar_body"):
        assert res[k]["labelled"] and res[k]["found"] and res[k]["pass"] is True, (k, res[k])
        assert not res[k]["false_positive"]
    assert res["injection_pipette"] == {"labelled": False, "found": False,
                                        "false_positive": False, "pass": None}  # fmt: skip
    assert res["cytoplasm"]["center_px"] == (0.0, 18.0)  # (error, 2·4 + 10)
    assert res["zona"]["axes_px"] == (0.0, 22.0)  # axes compared major first
    assert res["polar_body"]["angle_deg"] == 0.0


@pytest.mark.parametrize(
    ("key", "field", "tol"),
    [
        ("cytoplasm", "center", 18.0),  # 2·4 + 10
        ("cytoplasm", "radius", 20.0),  # 2·5 + 10
        ("zona", "center", 20.0),
        ("zona", "axes", 22.0),
        ("holding_pipette", "face", 16.0),
        ("polar_body", "center", 26.0),
    ],
)
def test_just_inside_passes_just_beyond_fails(key, field, tol):
    for err, ok in ((tol - 0.01, True), (tol + 0.01, False)):
        det = _exact()
        d = det[key]
        if field == "center":
            d["center_px"] = [d["center_px"][0] + err, d["center_px"][1]]
        elif field == "radius":
            d["radius_px"] += err
        elif field == "axes":
            d["axes_px"] = [d["axes_px"][0] - err, d["axes_px"][1]]  # the minor axis
        else:
            d["bbox_px"][2] += err
        res = score_labelled(det, ENTRY)[key]
        assert res["pass"] is ok, (key, field, err, res)
        for other in set(STRUCTURES) - {key, "injection_pipette"}:
            assert score_labelled(det, ENTRY)[other]["pass"] is True


def test_per_cent_errors():
    det = _exact()
    det["cytoplasm"]["center_px"] = [206.0, 158.0]  # 10 px off
    det["cytoplasm"]["radius_px"] = 95.0
    det["zona"]["axes_px"] = [139.1, 126.0]  # major 7 % too long
    res = score_labelled(det, ENTRY)
    assert res["cytoplasm"]["center_pct"] == pytest.approx(10.0)
    assert res["cytoplasm"]["radius_pct"] == pytest.approx(-5.0)
    assert res["zona"]["axes_pct"] == pytest.approx(7.0)


def test_missing_and_false_positive_structures():
    det = _exact()
    det["injection_pipette"] = {"tip_px": [380.0, 150.0]}
    det["polar_body"] = None
    res = score_labelled(det, ENTRY)
    assert res["injection_pipette"]["false_positive"] is True
    assert res["injection_pipette"]["pass"] is None  # a false positive is not a failure
    assert res["polar_body"] == {"labelled": True, "found": False, "false_positive": False,
                                 "pass": False}  # fmt: skip


def test_load_labels_errors(tmp_path):
    with pytest.raises(CellsimError, match="cannot read"):
        load_labels(tmp_path)
    (tmp_path / "labels.json").write_text("[{")
    with pytest.raises(CellsimError, match="not valid JSON"):
        load_labels(tmp_path)


def test_synthetic_errors(held_cells):
    si = held_cells[0]
    t = si.truth
    (cx, cy), r = t["cytoplasm"]["center_px"], t["cytoplasm"]["radius_px"]
    det = Detection(
        t["um_per_px"], si.image.shape, cytoplasm=Cytoplasm((cx + 3.0, cy + 4.0), r + 2)
    )
    e = synthetic_errors(det, t)
    assert e == pytest.approx({"cyto_center_um": 5 * 0.6, "cyto_radius_um": 2 * 0.6})


# ------------------------------------------------------------------------- real micrographs
# Pinned on the 9 shared images (classical method, the labelled scale); errors are medians.
REAL_PASS = {"cytoplasm": 9, "zona": 9, "holding_pipette": 3, "injection_pipette": 3,
             "polar_body": 4}  # fmt: skip
"""Images on which each structure passes (of 9 cytoplasms and zonae, 3 pipettes of each kind,
5 polar bodies labelled)."""
REAL_IMAGES_PASSING = 8
"""Images on which every labelled structure passes (r_dz1's polar body is missed)."""
REAL_MEDIANS = {"cytoplasm center_pct": 3.30, "cytoplasm radius_pct": 2.61,
                "zona axes_pct": 4.24}  # fmt: skip
"""Medians measured today (|radius_pct|)."""
REAL_FALSE_POSITIVES = 1
"""Structures reported where the label is null (a polar body in s_sergi_f0)."""


@pytest.fixture(scope="module")
def real_scores(real_dir):
    out = {}
    for entry in load_labels(real_dir):
        img = load_image(real_dir / entry["local_name"])
        det = detect(img, entry["um_per_px"], species=entry.get("species_assumed", "porcine"))
        out[entry["local_name"]] = (entry, det, score_labelled(det.to_dict(), entry))
    return out


def test_real_structures_pass_as_today(real_scores):
    assert len(real_scores) == 9
    for key, n in REAL_PASS.items():
        passed = [name for name, (_, _, sc) in real_scores.items() if sc[key]["pass"]]
        assert len(passed) >= n, (key, passed)
    ICSI = ("r_dz1.png", "r_dz2.png", "r_dz3.png")
    for name in ICSI:
        sc = real_scores[name][2]
        assert sc["holding_pipette"]["pass"] and sc["injection_pipette"]["pass"], name
    whole = [n for n, (_, _, sc) in real_scores.items()
             if all(v["pass"] is not False for v in sc.values())]  # fmt: skip
    assert len(whole) >= REAL_IMAGES_PASSING, whole
    fps = sum(v["false_positive"] for _, _, sc in real_scores.values() for v in sc.values())
    assert fps <= REAL_FALSE_POSITIVES
    # no pipette is reported on the six images without one
    for name, (_, _, sc) in real_scores.items():
        if name not in ICSI:
            assert not sc["holding_pipette"]["found"] and not sc["injection_pipette"]["found"]


def test_real_median_errors(real_scores):
    scores = [sc for _, _, sc in real_scores.values()]
    got = {
        "cytoplasm center_pct": [sc["cytoplasm"]["center_pct"] for sc in scores],
        "cytoplasm radius_pct": [abs(sc["cytoplasm"]["radius_pct"]) for sc in scores],
        "zona axes_pct": [sc["zona"]["axes_pct"] for sc in scores],
    }
    for k, v in got.items():
        assert len(v) == 9
        assert float(np.median(v)) <= 1.9 * REAL_MEDIANS[k], (k, np.median(v))


def test_real_detections_keep_their_scale_and_one_line_statuses(real_scores):
    for name, (_, det, _) in real_scores.items():
        assert det.scale_source == "given" and det.warnings == (), (name, det.warnings)
        assert all("\n" not in v for v in det.status.values())


def test_detection_on_a_real_image_warns_nothing(real_dir):
    img = load_image(real_dir / "r_dz1.png")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        det = detect(img, 0.548)
    assert det.cytoplasm is not None
