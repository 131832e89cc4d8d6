"""`cellsim sweep --backend ray` with no Ray running: it starts a local instance and stops it."""

import json

import pytest

from cellsim.cli import main


@pytest.mark.slow
def test_ray_backend_starts_and_stops_its_own_instance(capsys, tmp_path):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    argv = ["sweep", "--param", "youngs_modulus_pa=8000,12000", "--param", "mu_holding=0.04,0.06"]
    argv += ["--episodes", "2", "--seed", "5", "--json"]
    assert main([*argv, "--out", str(tmp_path / "local.csv")]) == 0
    ray_argv = [*argv, "--backend", "ray", "--workers", "2", "--max-retries", "1"]
    assert main([*ray_argv, "--out", str(tmp_path / "ray.parquet")]) == 0
    assert not ray.is_initialized()
    out = capsys.readouterr().out.strip().splitlines()
    assert json.loads(out[-1])["cells_run"] == 4
    from cellsim.sweep.store import read_table

    assert read_table(tmp_path / "ray.parquet")[1] == read_table(tmp_path / "local.csv")[1]
