"""The learned detector: tiny training runs, the shipped weights, absent structures."""

import math

import numpy as np
import pytest

from calibration.segment import (
    STRUCTURES,
    NetConfig,
    Segmenter,
    TrainConfig,
    default_weights_path,
    detect_learned,
    train_segmenter,
)
from calibration.synth import random_style, synthesize

torch = pytest.importorskip("torch")
CYTO_RADIUS_TOL_UM = 2.0
"""About the 90th percentile of the radius error (1.7 µm; median 0.55 µm)."""

TINY = TrainConfig(
    n_images=4, updates=25, batch_size=2, crop_px=64, lr=1e-2, blank_prob=0.0, threads=1
)
TINY_NET = NetConfig(channels=(4, 8, 16))
CYTO_CENTRE_TOL_UM = 1.5
"""About twice the median cytoplasm-centre error (0.72 µm) of the shipped weights (benchmark)."""


@pytest.fixture(scope="module")
def shipped():
    if not default_weights_path().is_file():
        pytest.skip("shipped segmenter weights are absent")
    return Segmenter.load()


def test_tiny_training_lowers_the_loss_and_is_deterministic(tmp_path):
    a = train_segmenter(tmp_path / "a.pt", seed=3, config=TINY, net=TINY_NET)
    b = train_segmenter(tmp_path / "b.pt", seed=3, config=TINY, net=TINY_NET)
    la = a["losses"]
    assert len(la) == TINY.updates
    assert np.mean(la[-5:]) < np.mean(la[:5])
    assert la == b["losses"]
    sa = torch.load(tmp_path / "a.pt", weights_only=True)
    sb = torch.load(tmp_path / "b.pt", weights_only=True)
    assert sa["format"] == "cellsim-segmenter/1"
    assert sa["config"]["updates"] == TINY.updates
    assert all(torch.equal(sa["state_dict"][k], sb["state_dict"][k]) for k in sa["state_dict"])
    seg = Segmenter.load(tmp_path / "a.pt")
    prob = seg.predict(np.full((100, 120), 90, np.uint8), 1.5)
    assert prob.shape == (6, 100, 120)
    assert np.allclose(prob.sum(axis=0), 1.0, atol=1e-4)


def test_shipped_weights_find_the_cytoplasm(shipped):
    rng = np.random.default_rng([2, 10_007])  # the benchmark's held-out tag, past its range
    si = synthesize(rng, random_style(rng, hard_case_prob=0.0, species="human"), species="human")
    s = si.style.um_per_px
    res, status = detect_learned(si.image, s, segmenter=shipped)
    assert status["cytoplasm"] == "ok", status
    c, t = res["cytoplasm"], si.truth["cytoplasm"]
    assert math.dist(c.center_px, t["center_px"]) * s < CYTO_CENTRE_TOL_UM
    assert abs(c.radius_px - t["radius_px"]) * s < CYTO_RADIUS_TOL_UM
    assert res["zona"] is not None and 0 < res["zona"].score <= 1


def test_blank_image_reports_nothing(shipped):
    rng = np.random.default_rng(0)
    blank = np.clip(rng.normal(150.0, 2.0, (320, 400)), 0, 255).astype(np.uint8)
    res, status = detect_learned(blank, 0.6, segmenter=shipped)
    assert set(status) == set(STRUCTURES)
    for key in STRUCTURES:
        assert res[key] is None
        assert status[key].startswith(key.replace("_", " ") + " not found: ")


def test_the_onnx_export_predicts_what_the_checkpoint_does(shipped):
    from calibration.segment import OnnxSegmenter, default_onnx_path

    if not default_onnx_path().is_file():
        pytest.skip("the shipped ONNX export is absent")
    rng = np.random.default_rng([2, 10_011])
    si = synthesize(rng, random_style(rng, species="mouse"), species="mouse")
    s = si.style.um_per_px
    ref = shipped.predict(si.image, s)
    out = OnnxSegmenter(default_onnx_path()).predict(si.image, s)
    assert out.shape == ref.shape
    assert float(np.abs(out - ref).max()) < 1e-4


def test_only_the_default_architecture_is_exported(tmp_path):
    from calibration.segment import _build_unet, export_onnx

    seg = Segmenter(_build_unet(TINY_NET.channels), TINY_NET)
    with pytest.raises(ValueError, match="default NetConfig"):
        export_onnx(seg, tmp_path / "tiny.onnx")


def test_learned_detection_does_not_import_torch():
    import subprocess
    import sys

    from calibration.segment import default_onnx_path

    if not default_onnx_path().is_file():
        pytest.skip("the shipped ONNX export is absent")
    code = (
        "import sys, numpy as np\n"
        "from calibration.pipeline import detect\n"
        "from calibration.synth import synthesize\n"
        "si = synthesize(np.random.default_rng(5), shape=(300, 400))\n"
        "det = detect(si.image, si.style.um_per_px, method='learned')\n"
        "assert det.cytoplasm is not None, det.status\n"
        "print('torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr[-500:]
