"""``cellsim calibrate``: synth, detect (image, folder, video), simulate-log, fit; bad inputs."""

import csv
import io
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from cellsim.cli import main
from tests.calibration.conftest import CLIP_A0_DEG, CLIP_STEP_DEG, SCALE


def _run(*argv):
    return subprocess.run(
        [sys.executable, "-m", "cellsim.cli", *argv], capture_output=True, text=True, timeout=300
    )


def _main_err(capsys, *argv):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _one_line_error(rc, err, text, code=2):
    assert rc == code, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert text in err, err


@pytest.fixture(scope="module")
def synth_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth")
    assert main(["calibrate", "synth", "--n", "3", "--seed", "4", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def held_pngs(held_cells, tmp_path_factory):
    out = tmp_path_factory.mktemp("held")
    for si, name in zip(held_cells, ("bf", "hoff", "dic"), strict=True):
        cv2.imwrite(str(out / f"{name}.png"), si.image)
    return out


def test_synth_writes_images_and_truth(synth_dir):
    pngs = sorted(synth_dir.glob("synth_000?.png"))
    assert [p.name for p in pngs] == ["synth_0000.png", "synth_0001.png", "synth_0002.png"]
    truth = json.loads((synth_dir / "synth_0001.json").read_text())
    assert truth["image"] == "synth_0001.png" and truth["labels"] == "synth_0001_labels.png"
    img = cv2.imread(str(pngs[1]), cv2.IMREAD_UNCHANGED)
    assert img.ndim == 2 and img.dtype == np.uint8
    lab = cv2.imread(str(synth_dir / "synth_0001_labels.png"), cv2.IMREAD_UNCHANGED)
    assert lab.shape == img.shape and lab.max() <= 5


def test_detect_one_image_json_and_outputs(held_cells, held_pngs, tmp_path, capsys):
    truth = held_cells[0].truth
    rc, out, err = _main_err(capsys, "calibrate", "detect", held_pngs / "bf.png", "--um-per-px",
                             SCALE, "--json", "--out", tmp_path)  # fmt: skip
    assert rc == 0, err
    d = json.loads(out)
    assert d["status"]["polar_body"] == "ok" and d["scale_source"] == "given"
    err_px = np.hypot(*np.subtract(d["cytoplasm"]["center_px"], truth["cytoplasm"]["center_px"]))
    assert err_px * SCALE <= 1.0
    for name in ("detection.json", "overlay.png", "abstract.png", "scene.json"):
        assert (tmp_path / f"bf_{name}").is_file()
        assert name.split(".")[0] in d["outputs"]
    assert cv2.imread(str(tmp_path / "bf_abstract.png"), 0).shape == (80, 80)
    scene = json.loads((tmp_path / "bf_scene.json").read_text())
    assert scene["format"] == "cellsim-scene/1"


def test_detect_without_a_scale_prints_the_estimate(held_pngs, capsys):
    rc, out, err = _main_err(capsys, "calibrate", "detect", held_pngs / "bf.png")
    assert rc == 0, err
    assert "bf.png: scale 0.612 µm/px (estimated)" in out  # measured 0.6122 for 0.6
    rc, out, _ = _main_err(capsys, "calibrate", "detect", held_pngs / "bf.png", "--json")
    d = json.loads(out)
    assert d["scale_source"] == "estimated" and d["um_per_px"] == pytest.approx(0.6, rel=0.04)


def test_a_wrong_scale_is_warned_about_in_one_line(held_pngs, capsys):
    rc, _, err = _main_err(capsys, "calibrate", "detect", held_pngs / "bf.png",
                           "--um-per-px", 0.3)  # fmt: skip
    assert rc in (0, 1)  # the warning comes whether or not a structure is missed
    lines = err.splitlines()
    assert lines[0].startswith("cellsim calibrate: warning: bf.png: the cytoplasm's radius is")
    assert "the likely scale is" in lines[0]


def test_detect_folder(held_pngs, capsys):
    rc, out, err = _main_err(capsys, "calibrate", "detect", held_pngs, "--um-per-px", SCALE)
    assert rc == 0, err
    lines = out.strip().splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["bf.png", "dic.png", "hoff.png"]
    assert all("polar body at" in ln for ln in lines)


def test_detect_folder_skips_the_label_maps_of_synth(held_pngs, tmp_path, capsys):
    import shutil

    folder = tmp_path / "with_labels"
    shutil.copytree(held_pngs, folder)
    shutil.copy(folder / "bf.png", folder / "bf_labels.png")
    rc, out, err = _main_err(capsys, "calibrate", "detect", folder, "--um-per-px", SCALE)
    assert rc == 0, err
    names = [ln.split(":")[0] for ln in out.strip().splitlines()]
    assert names == ["bf.png", "dic.png", "hoff.png"]


def test_detect_gif_writes_per_frame_angles(clip, tmp_path, capsys):
    import imageio.v3 as iio

    frames, truth = clip
    video = tmp_path / "clip.gif"
    iio.imwrite(video, np.stack([np.repeat(f[:, :, None], 3, axis=2) for f in frames[:4]]),
                duration=200, loop=0)  # fmt: skip
    rc, out, err = _main_err(capsys, "calibrate", "detect", video, "--um-per-px", SCALE,
                             "--out", tmp_path / "out")  # fmt: skip
    assert rc == 0, err
    assert "clip.gif: 4 frames, polar body found in 4" in out
    rows = list(csv.reader(io.StringIO((tmp_path / "out" / "clip_angles.csv").read_text())))
    assert rows[0][:3] == ["frame", "time_s", "polar_angle_deg"] and len(rows) == 5
    for i, row in enumerate(rows[1:]):
        assert int(row[0]) == i
        err_deg = abs((float(row[2]) - truth[i] + 180) % 360 - 180)
        assert err_deg <= 8.0, (i, row)  # measured at most 4.0° (frame 2 is predicted)
    assert truth[0] == CLIP_A0_DEG and truth[1] - truth[0] == CLIP_STEP_DEG
    # every other frame
    rc, out, _ = _main_err(capsys, "calibrate", "detect", video, "--um-per-px", SCALE,
                           "--every", 2)  # fmt: skip
    assert rc == 0 and [r.split(",")[0] for r in out.splitlines()[1:3]] == ["0", "2"]


def test_corrupt_image_exits_2_without_traceback(tmp_path):
    path = tmp_path / "img.png"
    path.write_bytes(b"garbage")
    res = _run("calibrate", "detect", str(path), "--um-per-px", "0.6", "--out", str(tmp_path / "o"))
    _one_line_error(res.returncode, res.stderr, "cannot decode image")
    assert not (tmp_path / "o").exists()


def test_uniform_tiny_and_16bit_images(held_cells, tmp_path, capsys):
    out = tmp_path / "out"
    uni = tmp_path / "uniform.png"
    cv2.imwrite(str(uni), np.full((480, 640), 90, np.uint8))
    rc, _, err = _main_err(capsys, "calibrate", "detect", uni, "--um-per-px", 0.6, "--out", out)
    _one_line_error(rc, err, "uniform")
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), np.full((20, 30), 90, np.uint8))
    rc, _, err = _main_err(capsys, "calibrate", "detect", tiny, "--um-per-px", 0.6, "--out", out)
    _one_line_error(rc, err, "too small")
    assert not out.exists()  # nothing half-written
    si = held_cells[0]
    deep = tmp_path / "deep.png"
    cv2.imwrite(str(deep), si.image.astype(np.uint16) * 200)
    col = tmp_path / "colour.png"
    cv2.imwrite(str(col), cv2.cvtColor(si.image, cv2.COLOR_GRAY2BGR))
    for path in (deep, col):
        rc, stdout, err = _main_err(capsys, "calibrate", "detect", path, "--um-per-px", SCALE,
                                    "--json")  # fmt: skip
        assert rc == 0, err
        c = json.loads(stdout)["cytoplasm"]["center_px"]
        assert np.hypot(*np.subtract(c, si.truth["cytoplasm"]["center_px"])) < 2.0


def test_no_cell_exits_1_naming_what_is_missing(tmp_path, capsys):
    rng = np.random.default_rng(0)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.clip(150 + rng.normal(0, 5, (480, 640)), 0, 255).astype(np.uint8))
    rc, out, err = _main_err(capsys, "calibrate", "detect", blank, "--um-per-px", 0.6, "--json")
    _one_line_error(rc, err, "cytoplasm not found", code=1)
    d = json.loads(out)
    assert d["cytoplasm"] is None and "not searched" in d["status"]["zona"]
    rc, out, err = _main_err(capsys, "calibrate", "detect", blank)
    _one_line_error(rc, err, "(at any scale)", code=1)


@pytest.mark.parametrize(
    ("extra", "text"),
    [
        (["--um-per-px", "-1"], "--um-per-px"),
        (["--um-per-px", "nan"], "--um-per-px"),
        (["--every", "0"], "--every"),
        (["--species", "dragon"], "dragon"),
    ],
)
def test_detect_argument_errors(held_pngs, tmp_path, capsys, extra, text):
    out = tmp_path / "out"
    rc, _, err = _main_err(capsys, "calibrate", "detect", held_pngs / "bf.png", *extra,
                           "--out", out)  # fmt: skip
    _one_line_error(rc, err, text)
    assert not out.exists()


def test_missing_inputs_and_bad_options(tmp_path, capsys):
    rc, _, err = _main_err(capsys, "calibrate", "detect", tmp_path / "none.png")
    _one_line_error(rc, err, "not found")
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, _, err = _main_err(capsys, "calibrate", "detect", empty)
    _one_line_error(rc, err, "has no images")
    rc, _, err = _main_err(capsys, "calibrate", "synth", "--n", "0", "--out", tmp_path / "s")
    _one_line_error(rc, err, "--n")
    assert not (tmp_path / "s").exists()
    with pytest.raises(SystemExit) as info:
        main(["calibrate", "detect", str(tmp_path / "x.png"), "--method", "hough"])
    assert info.value.code == 2
    assert "invalid choice: 'hough'" in capsys.readouterr().err


def test_calibrate_without_subcommand_prints_help(capsys):
    assert main(["calibrate"]) == 0
    out = capsys.readouterr().out
    assert "detect" in out and "synth" in out and "fit" in out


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
    rc, _, err = _main_err(capsys, "calibrate", "fit", bad)
    _one_line_error(rc, err, "expected a JSON object")


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    log = tmp_path_factory.mktemp("fit") / "log.json"
    assert main(["calibrate", "simulate-log", "--seed", "0", "--out", str(log)]) == 0
    return log


@pytest.mark.parametrize(
    ("extra", "text"),
    [
        (
            ["--fix", "youngs_modulus_pa=9000"],
            "--fix youngs_modulus_pa=9000: youngs_modulus_pa is the parameter the fit solves for"
            " by default; keep it fixed and choose the one to solve for with --free",
        ),
        (
            ["--fix", "mu_holding=0.3", "--free", "mu_holding"],
            "--fix mu_holding=0.3 and --free mu_holding contradict each other",
        ),
        (["--fix", "stiffness=3"], "--fix: unknown parameter stiffness; valid names:"),
        (["--fix", "youngs_modulus_pa=-5", "--free", "mu_holding"], "--fix: youngs_modulus_pa ="),
        (["--fix", "mu_holding=abc"], "--fix 'mu_holding=abc': 'abc' is not a number"),
        (
            ["--fix", "mu_holding=7"],
            "sliding contacts of the log are inside the self-locking zone |alpha| <= 92.7 deg"
            " that mu_holding = 7",
        ),
    ],
)
def test_fit_fixed_parameters_are_honoured_or_refused(sim_log, capsys, extra, text):
    rc, out, err = _main_err(capsys, "calibrate", "fit", sim_log, *extra)
    _one_line_error(rc, err, text)
    assert out == ""


def test_fit_a_fixed_youngs_modulus_with_another_free_parameter(sim_log, capsys):
    assert main(["calibrate", "fit", str(sim_log), "--json"]) == 0
    default = json.loads(capsys.readouterr().out)
    argv = ["calibrate", "fit", str(sim_log), "--json", "--fix", "youngs_modulus_pa=9000"]
    assert main([*argv, "--free", "holding_pressure_pa"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fixed"]["youngs_modulus_pa"] == 9000.0  # used, not overwritten
    assert out["threshold_um2"] == default["threshold_um2"]  # the events do not depend on E
    c = default["fixed"]["holding_pressure_pa"] * 9000.0 / default["youngs_modulus_pa"]
    assert out["holding_pressure_pa"] == pytest.approx(c, rel=1e-6)  # C ∝ P_H / E


def test_fit_free_choices_match_the_library():
    from calibration.fit import FREE_PARAMETERS
    from cellsim.commands.calibrate import FIT_FREE_PARAMETERS

    assert FIT_FREE_PARAMETERS == FREE_PARAMETERS


def test_fit_a_csv_log_with_a_scene(tmp_path, capsys):
    from calibration.fit import identifiable_combination, simulate_log
    from cellsim.params import SimParams
    from cellsim.scene import save_scene

    p = SimParams().replace(youngs_modulus_pa=9000.0, holding_pressure_pa=4500.0)
    log = simulate_log(p, np.random.default_rng(5), n_pokes=4)
    path = tmp_path / "tracked.csv"
    lines = ["frame,tip_x_um,tip_y_um,polar_angle_deg"]
    pairs = zip(log.tip_um, log.polar_angle_deg, strict=True)
    lines += [f"{i},{x},{y},{a}" for i, ((x, y), a) in enumerate(pairs)]
    path.write_text("\n".join(lines) + "\n")
    scene = tmp_path / "scene.json"
    save_scene(log.scene, scene)
    rc = main(["calibrate", "fit", str(path), "--scene", str(scene), "--json",
               "--fix", "youngs_modulus_pa=9000", "--free", "holding_pressure_pa"])  # fmt: skip
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["threshold_um2"] == pytest.approx(identifiable_combination(p), rel=0.10)
    assert out["holding_pressure_pa"] == pytest.approx(4500.0, rel=0.10)


def test_detect_draws_the_abstract_frame_of_a_needle_inside_the_cell(tmp_path, capsys):
    from calibration.synth import synthesize
    from cellsim.env import CellRotationEnv

    si = synthesize(np.random.default_rng(3))  # the needle 14 µm into the zona (an injection)
    image = tmp_path / "injection.png"
    cv2.imwrite(str(image), si.image)
    out = tmp_path / "det"
    scale = str(si.truth["um_per_px"])
    main(["calibrate", "detect", str(image), "--um-per-px", scale, "--out", str(out)])
    assert "tip (" in capsys.readouterr().out  # the needle was found
    assert cv2.imread(str(out / "injection_abstract.png"), 0).shape == (80, 80)
    with pytest.raises(ValueError, match="puts the pipette inside the cell"):  # not a start
        CellRotationEnv().reset(seed=0, options={"scene": str(out / "injection_scene.json")})
