import json

import pytest

from cellsim.cli import main
from cellsim.sweep.store import read_table


def _fail(capsys, argv):
    code = main(["sweep", *argv])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cellsim sweep: error: ")
    return lines[0]


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--param", "stiffness=1:2:3"], "unknown parameter 'stiffness'; valid names: "),
        (["--param", "youngs_modulus_pa=-5:10:3"], "youngs_modulus_pa = -5.0 is outside"),
        (["--param", "youngs_modulus_pa=8000:12000:x"], "whole number"),
        (["--param", "mu_holding=0.04,abc"], "'abc' is not a number"),
        (["--param", "mu_holding=0.04:0.06"], "needs a count for --sample grid"),
        ([], "at least one --param"),
        (["--param", "mu_holding=0.04:0.06:3", "--episodes", "0"], "--episodes 0: must be ≥ 1"),
        (["--param", "mu_holding=0.04:0.06:3", "--workers", "0"], "--workers 0: must be ≥ 1"),
        (["--param", "mu_holding=0.04:0.06", "--sample", "lhs"], "needs --n M"),
        (["--param", "mu_holding=0.04:0.06:3", "--policy", "nope.pt"], "no such checkpoint"),
        (["--param", "mu_holding=0.04:0.06:3", "--preset", "martian"], "unknown preset"),
        (
            ["--metric", "threshold", "--param", "mu_holding=0.04:0.06:3", "--policy", "expert"],
            "--policy is not used by --metric threshold",
        ),
    ],
)
def test_bad_input_gives_one_line_errors(capsys, tmp_path, argv, needle):
    line = _fail(capsys, [*argv, "--out", str(tmp_path / "t.csv")])
    assert needle in line
    assert not (tmp_path / "t.csv").exists()


def test_unknown_policy_and_corrupt_checkpoint_are_one_line_errors(capsys, tmp_path):
    argv = ["--param", "mu_holding=0.04:0.06:3", "--out", str(tmp_path / "t.csv")]
    assert "unknown policy 'smart'" in _fail(capsys, [*argv, "--policy", "smart"])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage")
    assert "bad.pt" in _fail(capsys, [*argv, "--policy", str(bad)])
    assert not (tmp_path / "t.csv").exists()


def test_expert_sweep_from_the_command_line(capsys, tmp_path):
    out = tmp_path / "e.csv"
    argv = ["sweep", "--param", "holding_pressure_pa=3000,5000", "--episodes", "2", "--seed", "9"]
    assert main([*argv, "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cells"] == 2 and summary["episodes_per_s"] > 0
    names, rows = read_table(out)
    assert names[3:] == [
        "base_id",
        "policy",
        "episodes",
        "success_rate",
        "success_ci95_lo",
        "success_ci95_hi",
        "out_of_sight_rate",
        "mean_return",
        "mean_steps",
        "mean_total_force_n",
        "mean_total_indentation_um",
    ]
    assert [r["episodes"] for r in rows] == [2, 2] and {r["policy"] for r in rows} == {"expert"}


def test_out_is_required(capsys):
    assert "--out FILE.csv" in _fail(capsys, ["--param", "mu_holding=0.04:0.06:3"])


def test_preset_file_sets_the_base_parameters(capsys, tmp_path):
    preset = tmp_path / "stiff.toml"
    preset.write_text(
        'name = "stiff"\n[params]\nyoungs_modulus_pa = 50000.0\nholding_pressure_pa = 2000.0\n',
        encoding="utf-8",
    )
    out = tmp_path / "m.csv"
    base = ["--metric", "threshold", "--param", "mu_holding=0.05", "--angles-deg", "100"]
    assert main(["sweep", *base, "--out", str(out), "--quiet"]) == 0
    assert main(["sweep", *base, "--preset", str(preset), "--out", str(out.with_stem("s"))]) == 0
    capsys.readouterr()
    (_, porcine), (_, stiff) = read_table(out), read_table(out.with_stem("s"))
    # Stiffer cell, weaker aspiration: less indentation needed.
    assert stiff[0]["threshold_depth_um"] < porcine[0]["threshold_depth_um"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nyoungs_modulus_pa = -1.0\n", encoding="utf-8")
    line = _fail(capsys, [*base, "--preset", str(bad), "--out", str(tmp_path / "b.csv")])
    assert "youngs_modulus_pa" in line


def test_threshold_sweep_json_summary_and_resume(capsys, tmp_path):
    out = tmp_path / "m.csv"
    argv = ["sweep", "--metric", "threshold", "--param", "mu_holding=0.04:0.065:3"]
    argv += ["--param", "holding_pressure_pa=3000,5000", "--angles-deg", "0:180:7"]
    argv += ["--out", str(out), "--json"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cells"] == 6 and summary["cells_run"] == 6 and summary["rows"] == 42
    assert main(argv) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["cells_run"] == 0 and again["cells_resumed"] == 6
    names, rows = read_table(out)
    assert names[:5] == ["cell", "mu_holding", "holding_pressure_pa", "seed", "base_id"]
    assert len(rows) == 42


def test_summary_table_is_printed(capsys, tmp_path):
    out = tmp_path / "m.csv"
    argv = ["sweep", "--metric", "threshold", "--param", "youngs_modulus_pa=8000,12000"]
    assert main([*argv, "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| youngs_modulus_pa | best_contact_angle_deg | min_threshold_depth_um" in text
    assert "2 cells (0 resumed)" in text


def test_sweep_plot_draws_heatmap_and_line(capsys, tmp_path):
    out = tmp_path / "m.csv"
    argv = ["sweep", "--metric", "threshold", "--param", "youngs_modulus_pa=8000:12000:3"]
    argv += ["--param", "mu_holding=0.04:0.065:3", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    fig = tmp_path / "heat.png"
    assert main(["sweep", "plot", str(out), "--out", str(fig)]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    line = tmp_path / "line.png"
    code = main(["sweep", "plot", str(out), "--metric", "min_rotation_force_n", "--y", "none"])
    assert code == 0
    default = tmp_path / "m_min_rotation_force_n.png"
    assert default.is_file()
    assert main(["sweep", "plot", str(out), "--x", "contact_angle_deg", "--out", str(line)]) == 0
    assert line.is_file()
    capsys.readouterr()
    assert "choose one of threshold_depth_um" in _fail(
        capsys, ["plot", str(out), "--metric", "success_rate"]
    )
    assert "choose one of youngs_modulus_pa, mu_holding" in _fail(
        capsys, ["plot", str(out), "--x", "poisson_ratio"]
    )
    assert "no sweep table" in _fail(capsys, ["plot", str(tmp_path / "none.csv")])


def test_sweep_plot_of_a_foreign_file_names_the_table_not_out(capsys, tmp_path):
    corrupt = tmp_path / "corrupt.npz"
    corrupt.write_bytes(b"\x00garbage")
    line = _fail(capsys, ["plot", str(corrupt)])
    assert f"sweep table {str(corrupt)!r}: the file name must end in .csv or .parquet" in line
    assert "--out" not in line
    assert f"{str(tmp_path)!r} is a directory, not a sweep table" in _fail(
        capsys, ["plot", str(tmp_path)]
    )


def test_a_run_directory_without_best_pt_is_one_line(capsys, tmp_path):
    argv = ["--param", "mu_holding=0.04:0.06:3", "--out", str(tmp_path / "t.csv")]
    run = tmp_path / "run"
    run.mkdir()
    assert "is a directory without best.pt" in _fail(capsys, [*argv, "--policy", str(run)])
