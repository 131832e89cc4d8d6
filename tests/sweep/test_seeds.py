"""Training seeds side by side, and their report as deep-RL results are reported."""

import numpy as np
import pytest

from cellsim.sweep.backends import make_backend
from cellsim.sweep.seeds import SeedsTask, parse_seeds, report_table, seed_report
from cellsim.sweep.spec import Cell


def test_parse_seeds():
    assert parse_seeds("0:3") == (0, 1, 2)
    assert parse_seeds("4,9") == (4, 9)
    for bad in ("3:3", "a:b", "1,1", "-1:2", ""):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)


def row(seed, success, lost=0.0, force=1e-6):
    return {"seed": seed, "success_rate": success, "out_of_sight_rate": lost,
            "mean_total_force_n": force, "updates": 10}  # fmt: skip


def test_report_mean_iqm_and_intervals():
    rows = [row(s, v) for s, v in enumerate([0.0, 0.9, 0.92, 0.94, 1.0, 0.5, 0.96, 0.98])]
    rep = seed_report(rows, np.random.default_rng(0))
    success = rep["success_rate"]
    assert success["mean"] == pytest.approx(np.mean([r["success_rate"] for r in rows]))
    # the IQM drops the two lowest and two highest of eight seeds
    assert success["iqm"] == pytest.approx(np.mean([0.92, 0.94, 0.9, 0.96]))
    for stat in ("mean", "iqm"):
        lo, hi = success[f"{stat}_ci95"]
        assert lo < success[stat] < hi
    # the outlier seed widens the mean's interval more than the IQM's
    width = {s: np.diff(success[f"{s}_ci95"])[0] for s in ("mean", "iqm")}
    assert width["iqm"] < width["mean"]
    assert [r["seed"] for r in rep["seeds"]] == list(range(8))
    table = report_table(rep)
    assert table.count("\n") == 2 + 8 + 1 and "IQM" in table


def test_one_seed_has_a_point_interval():
    rep = seed_report([row(3, 0.7)], np.random.default_rng(0))
    assert rep["success_rate"]["mean_ci95"] == [0.7, 0.7]


def test_seeds_without_a_force_are_left_out_of_its_statistics():
    rows = [row(0, 0.0, force=None), row(1, 0.5, force=2e-6), row(2, 1.0, force=4e-6)]
    rep = seed_report(rows, np.random.default_rng(0))
    assert rep["mean_total_force_n"]["seeds"] == 2
    assert rep["mean_total_force_n"]["mean"] == pytest.approx(3e-6)
    assert rep["success_rate"]["seeds"] == 3
    assert "| 0 | 0.0 % | 0.0 % | – |" in report_table(rep)
    none = seed_report([row(0, 0.0, force=None)], np.random.default_rng(0))
    assert none["mean_total_force_n"]["mean"] is None
    assert report_table(none).splitlines()[-1].count("–") == 1


def tiny_task(tmp_path, demos):
    from agents.dqn.config import preset

    cfg = preset("fast", "state").replace(
        hidden_sizes=(32, 32), pretrain_updates=20, train_env_steps=200,
        learning_starts=50, train_frequency=4, checkpoint_interval=1000, log_interval=10,
        buffer_size=1000, eval_episodes=2,
    )  # fmt: skip
    return SeedsTask(cfg, str(tmp_path / "runs"), str(demos), eval_episodes=2, eval_seed=77)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from agents.demos import record_demos, save_demos

    path = tmp_path_factory.mktemp("demos") / "expert.npz"
    save_demos(record_demos("expert", 4, seed=1234), path)
    return path


@pytest.mark.slow
def test_local_and_ray_backends_give_the_same_report(tmp_path, demos):
    pytest.importorskip(
        "ray", reason="needs the distributed extra: pip install 'cellsim[distributed]'"
    )
    cells = [Cell(i, {}, s) for i, s in enumerate((0, 1))]
    task = tiny_task(tmp_path / "local", demos)
    local = {c.seed: rows for c, rows in make_backend("local", workers=2).run(task, cells)}
    ray_task = tiny_task(tmp_path / "ray", demos)
    on_ray = {c.seed: rows for c, rows in make_backend("ray", workers=2).run(ray_task, cells)}
    for cell in cells:
        (a,), (b,) = local[cell.seed], on_ray[cell.seed]
        assert (tmp_path / "local" / "runs" / f"seed-{cell.seed}" / "best.pt").is_file()
        assert a["updates"] > 0 and a["env_steps"] == 200
        for key in ("success_rate", "out_of_sight_rate", "mean_total_force_n", "updates"):
            assert a[key] == b[key], key
    # two training seeds are two different agents
    w0 = (tmp_path / "local" / "runs" / "seed-0" / "model.pt").read_bytes()
    assert w0 != (tmp_path / "local" / "runs" / "seed-1" / "model.pt").read_bytes()


@pytest.mark.slow
def test_train_seeds_command_writes_one_report_and_resumes(tmp_path, demos, capsys):
    import json

    from cellsim.cli import main

    out = tmp_path / "seeds"
    argv = ["train", "--recipe", "fast", "--obs", "state", "--demos", str(demos), "--quiet",
            "--out", str(out), "--seeds", "3,4", "--workers", "2", "--eval-episodes", "2",
            "--set", "pretrain_updates=20", "--set", "train_env_steps=200",
            "--set", "learning_starts=50", "--set", "hidden_sizes=32,32",
            "--set", "eval_episodes=2"]  # fmt: skip
    assert main([*argv, "--json"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["seed"] for r in report["seeds"]] == [3, 4]
    assert json.loads((out / "seeds.json").read_text()) == report
    assert "IQM" in (out / "seeds.md").read_text()
    first = (out / "seed-3" / "model.pt").read_bytes()
    # the same command again resumes the finished runs: nothing retrained, the same report
    assert main(argv) == 0
    assert (out / "seed-3" / "model.pt").read_bytes() == first
    assert json.loads((out / "seeds.json").read_text())["seeds"] == report["seeds"]
    assert main([*argv, "--seed", "1"]) == 2
    assert "drop --seed" in capsys.readouterr().err
    junk = tmp_path / "junk.npz"
    junk.write_text("not an archive")
    fresh = tmp_path / "fresh"
    bad = [*argv[: argv.index("--out")], "--out", str(fresh), *argv[argv.index("--out") + 2 :]]
    bad[bad.index("--demos") + 1] = str(junk)
    assert main(bad) == 2
    assert "not a demonstrations file" in capsys.readouterr().err and not fresh.exists()
