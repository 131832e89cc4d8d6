import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from calibration.synth import random_style, synthesize
from cellsim.cli import main


def _run(*argv):
    return subprocess.run(
        [sys.executable, "-m", "cellsim.cli", *argv], capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    assert main(["calibrate", "synth", "--n", "3", "--seed", "4", "--out", str(out)]) == 0
    return out


def test_synth_writes_images_and_truth(synth_dir):
    pngs = sorted(synth_dir.glob("*.png"))
    assert [p.name for p in pngs] == ["synth_0000.png", "synth_0001.png", "synth_0002.png"]
    truth = json.loads((synth_dir / "synth_0001.json").read_text())
    assert truth["image"] == "synth_0001.png"
    assert cv2.imread(str(pngs[1]), cv2.IMREAD_UNCHANGED).shape == (480, 640)


def test_detect_one_image_json_and_outputs(synth_dir, tmp_path, capsys):
    truth = json.loads((synth_dir / "synth_0000.json").read_text())
    rc = main(
        ["calibrate", "detect", str(synth_dir / "synth_0000.png"), "--um-per-px",
         str(truth["um_per_px"]), "--json", "--out", str(tmp_path)]
    )  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    err = np.hypot(*np.subtract(out["cytoplasm"]["center_px"], truth["cytoplasm"]["center_px"]))
    assert err * truth["um_per_px"] <= 2.0
    for name in ("detection.json", "overlay.png", "abstract.png", "scene.json"):
        assert (tmp_path / f"synth_0000_{name}").is_file()
    assert cv2.imread(str(tmp_path / "synth_0000_abstract.png"), 0).shape == (80, 80)
    scene = json.loads((tmp_path / "synth_0000_scene.json").read_text())
    assert scene["format"] == "cellsim-scene/1"


def test_detect_zona_method_option(synth_dir, capsys):
    from calibration.detect import ZONA_METHODS

    truth = json.loads((synth_dir / "synth_0001.json").read_text())
    argv = ["calibrate", "detect", str(synth_dir / "synth_0001.png"), "--um-per-px",
            str(truth["um_per_px"]), "--polar-body", "classical", "--json"]  # fmt: skip
    zona = {}
    for method in (None, "canny", "radial"):
        assert main(argv + ([] if method is None else ["--zona-method", method])) == 0
        zona[method] = json.loads(capsys.readouterr().out)["zona"]
        assert zona[method]["axes_px"] == pytest.approx(truth["zona"]["axes_px"], rel=0.03)
    assert zona[None] == zona[ZONA_METHODS[0]]
    assert zona["canny"] != zona["radial"]
    with pytest.raises(SystemExit):
        main([*argv, "--zona-method", "hough"])
    assert "invalid choice: 'hough'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["calibrate", "detect", "--help"])
    assert "--zona-method {canny,radial}" in capsys.readouterr().out


def test_detect_folder(synth_dir, capsys):
    assert main(["calibrate", "detect", str(synth_dir), "--um-per-px", "0.6"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and all("polar body at" in line for line in lines)


def test_detect_video_writes_per_frame_angles(tmp_path, capsys):
    rng = np.random.default_rng(9)
    style = random_style(rng, 0.0)
    frames = [synthesize(np.random.default_rng(50 + i), style) for i in range(3)]
    video = tmp_path / "clip.avi"
    wr = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (640, 480), False)
    if not wr.isOpened():
        pytest.skip("this OpenCV build cannot write AVI")
    for f in frames:
        wr.write(f.image)
    wr.release()
    rc = main(["calibrate", "detect", str(video), "--um-per-px", str(style.um_per_px), "--out",
               str(tmp_path)])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    rows = (tmp_path / "clip_angles.csv").read_text().splitlines()
    assert len(rows) == 4
    for f, row in zip(frames, rows[1:], strict=True):
        ang = float(row.split(",")[2])
        assert abs((ang - f.truth["polar_body"]["angle_deg"] + 180) % 360 - 180) <= 5.0


def test_corrupt_image_exits_2_without_traceback(tmp_path):
    path = tmp_path / "img.png"
    path.write_bytes(b"garbage")
    res = _run("calibrate", "detect", str(path), "--um-per-px", "0.6")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.count("\n") == 1 and "cannot decode image" in res.stderr


def _main_err(capsys, *argv):
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def test_uniform_tiny_and_16bit_images(tmp_path, capsys):
    uni = tmp_path / "uniform.png"
    cv2.imwrite(str(uni), np.full((480, 640), 90, np.uint8))
    rc, _, err = _main_err(capsys, "calibrate", "detect", str(uni), "--um-per-px", "0.6")
    assert rc == 2 and "uniform" in err and err.count("\n") == 1
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.full((20, 30), 90, np.uint8))
    rc, _, err = _main_err(capsys, "calibrate", "detect", str(tiny), "--um-per-px", "0.6")
    assert rc == 2 and "too small" in err
    si = synthesize(np.random.default_rng(5), random_style(np.random.default_rng(5), 0.0))
    deep = tmp_path / "deep.png"
    cv2.imwrite(str(deep), si.image.astype(np.uint16) * 200)
    col = tmp_path / "colour.png"
    cv2.imwrite(str(col), cv2.cvtColor(si.image, cv2.COLOR_GRAY2BGR))
    for path in (deep, col):
        rc, out, _ = _main_err(
            capsys, "calibrate", "detect", str(path), "--um-per-px", str(si.style.um_per_px),
            "--json",
        )  # fmt: skip
        assert rc == 0
        c = json.loads(out)["cytoplasm"]["center_px"]
        assert np.hypot(*np.subtract(c, si.truth["cytoplasm"]["center_px"])) < 3.0


def test_no_cell_and_wrong_scale_exit_1_naming_what_is_missing(synth_dir, tmp_path, capsys):
    rng = np.random.default_rng(0)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.clip(150 + rng.normal(0, 5, (480, 640)), 0, 255).astype(np.uint8))
    rc, out, err = _main_err(capsys, "calibrate", "detect", str(blank), "--um-per-px", "0.6",
                             "--json")  # fmt: skip
    assert rc == 1 and "cytoplasm not found" in err and err.count("\n") == 1
    assert json.loads(out)["cytoplasm"] is None
    for scale in ("2.5", "0.15"):
        img = str(synth_dir / "synth_0000.png")
        rc, _, err = _main_err(capsys, "calibrate", "detect", img, "--um-per-px", scale)
        assert rc == 1 and "check --um-per-px" in err, err


def test_cli_argument_errors(tmp_path, capsys):
    rc, _, err = _main_err(capsys, "calibrate", "detect", str(tmp_path / "none.png"),
                           "--um-per-px", "0.6")  # fmt: skip
    assert rc == 2 and "not found" in err
    rc, _, err = _main_err(capsys, "calibrate", "detect", str(tmp_path), "--um-per-px", "-1")
    assert rc == 2 and "--um-per-px" in err
    rc, _, err = _main_err(capsys, "calibrate", "synth", "--n", "0", "--out", str(tmp_path))
    assert rc == 2 and "--n" in err


def test_simulate_log_and_fit(tmp_path, capsys):
    log = tmp_path / "log.json"
    assert main(["calibrate", "simulate-log", "--seed", "3", "--out", str(log)]) == 0
    capsys.readouterr()
    assert main(["calibrate", "fit", str(log), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["threshold_um2"] == pytest.approx(out["truth_threshold_um2"], rel=0.10)
    assert "youngs_modulus_pa" in out and out["n_rotate"] >= 1
    bad = tmp_path / "bad.json"
    bad.write_text("[]")
    assert main(["calibrate", "fit", str(bad)]) == 2
    assert "expected a JSON object" in capsys.readouterr().err


@pytest.mark.slow
def test_train_polar_body_tiny(tmp_path):
    from calibration.polar_body import load_polar_body_unet

    out = tmp_path / "w.pt"
    rc = main(["calibrate", "train-polar-body", "--n", "10", "--epochs", "1", "--out", str(out),
               "--quiet"])  # fmt: skip
    assert rc == 0 and out.is_file() and out.stat().st_size < 2_000_000
    net = load_polar_body_unet(out)
    prob = net.predict(np.zeros((64, 64), np.float32))
    assert prob.shape == (64, 64) and 0.0 <= prob.min() <= prob.max() <= 1.0


def test_calibrate_without_subcommand_prints_help(capsys):
    assert main(["calibrate"]) == 0
    assert "train-polar-body" in capsys.readouterr().out


def test_fit_a_csv_log_with_a_scene(tmp_path, capsys):
    from calibration.fit import identifiable_combination, simulate_log
    from cellsim.params import SimParams
    from cellsim.scene import save_scene

    p = SimParams().replace(youngs_modulus_pa=9000.0, holding_pressure_pa=4500.0)
    log = simulate_log(p, np.random.default_rng(5), n_pokes=4)
    csv = tmp_path / "tracked.csv"
    lines = ["frame,tip_x_um,tip_y_um,polar_angle_deg"]
    pairs = zip(log.tip_um, log.polar_angle_deg, strict=True)
    lines += [f"{i},{x},{y},{a}" for i, ((x, y), a) in enumerate(pairs)]
    csv.write_text("\n".join(lines) + "\n")
    scene = tmp_path / "scene.json"
    save_scene(log.scene, scene)
    rc = main(["calibrate", "fit", str(csv), "--scene", str(scene), "--json",
               "--fix", "youngs_modulus_pa=9000", "--free", "holding_pressure_pa"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["threshold_um2"] == pytest.approx(identifiable_combination(p), rel=0.10)
    assert out["holding_pressure_pa"] == pytest.approx(4500.0, rel=0.10)
