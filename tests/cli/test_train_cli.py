"""`cellsim train` / `cellsim plot` end to end: smoke run, kill and --resume, one-line errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from agents.dqn.checkpoint import load_checkpoint
from agents.dqn.logging import read_csv
from agents.policies import make_policy
from cellsim.cli import main

TINY = [
    "--set", "hidden_sizes=32,32",
    "--set", "learning_starts=50",
    "--set", "log_interval=10",
    "--set", "buffer_size=5000",
    "--set", "eval_episodes=3",
]  # fmt: skip


def cellsim(*args, timeout=240):
    env = dict(os.environ, PYTHONWARNINGS="error::DeprecationWarning")
    return subprocess.run(
        [sys.executable, "-m", "cellsim.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from agents.demos import record_demos, save_demos

    path = tmp_path_factory.mktemp("demos") / "d.npz"
    save_demos(record_demos("expert", 6, seed=77), path)
    return path


@pytest.mark.slow
def test_smoke_train_records_demos_then_plot_and_evaluate(tmp_path):
    out = tmp_path / "run"
    res = cellsim(
        "train", "--recipe", "fast", "--obs", "state", "--out", str(out), "--quiet", "--json",
        *TINY, "--set", "demo_episodes=3", "--set", "pretrain_updates=30",
        "--set", "train_env_steps=1000", "--set", "train_frequency=8",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["counters"]["env_steps"] == 1000
    # recorded because --demos was omitted, with the fast preset's demonstrator
    with np.load(out / "demos.npz") as demos:
        assert str(demos["policy"]) == "probing-expert"
    assert load_checkpoint(out / "model.pt")["counters"]["phase"] == "done"
    # the final greedy evaluation kept a network; summary.json is strict JSON
    assert summary["counters"]["evals"] >= 1 and (out / "best.pt").is_file()
    json.loads((out / "summary.json").read_text(), parse_constant=pytest.fail)
    assert read_csv(out / "episodes.csv")
    policy = make_policy(str(out / "model.pt"))
    assert (policy.obs_mode, policy.stack) == ("state", 4)  # the fast state preset stacks 4
    assert policy.env_options == {"stroke_memory": True}  # and remembers the strokes
    res = cellsim(
        "evaluate", "--policy", str(out / "best.pt"), "--episodes", "3", "--seed", "2",
        "--field-guard", "--json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert report["field_guard"] == "env" and report["out_of_sight_rate"] == 0.0
    res = cellsim(
        "evaluate", "--policy", str(out / "best.pt"), "--episodes", "3", "--seed", "2",
        "--field-guard", "observed", "--guard-margin-um", "1", "--json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    observed = json.loads(res.stdout)
    assert (observed["field_guard"], observed["guard_margin_um"]) == ("observed", 1.0)
    assert observed["out_of_sight_rate"] == 0.0
    gif = tmp_path / "agent.gif"
    res = cellsim(
        "record", "--policy", str(out / "best.pt"), "--out", str(gif), "--max-steps", "30"
    )
    assert res.returncode == 0, res.stderr
    assert gif.read_bytes()[:6] == b"GIF89a"
    fig = tmp_path / "fig.png"
    assert main(["plot", str(out), str(out), "--out", str(fig), "--window", "2"]) == 0
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_resume_after_kill_continues_from_the_last_checkpoint(tmp_path, demos):
    out = tmp_path / "run"
    args = [
        "train", "--recipe", "fast", "--obs", "state", "--out", str(out), "--quiet",
        "--demos", str(demos), *TINY, "--set", "pretrain_updates=50",
        "--set", "train_env_steps=800", "--set", "train_frequency=2",
        "--set", "checkpoint_interval=100",
    ]  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-m", "cellsim.cli", *args], stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 180
        while not (out / "replay.npz").exists():  # written by the first step-2 checkpoint
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stderr.close()
    killed = load_checkpoint(out / "model.pt")["counters"]
    assert killed["phase"] == "interact" and killed["env_steps"] < 800

    res = cellsim(*args, "--resume")
    assert res.returncode == 0, res.stderr
    final = load_checkpoint(out / "model.pt")["counters"]
    assert final["phase"] == "done" and final["env_steps"] == 800
    assert final["updates"] > killed["updates"]
    episodes = [int(r["episode"]) for r in read_csv(out / "episodes.csv")]
    assert episodes == list(range(1, len(episodes) + 1))  # no episode lost or logged twice
    updates = [int(r["update"]) for r in read_csv(out / "losses.csv")]
    assert updates == sorted(set(updates))
    assert final["updates"] - killed["updates"] <= 800  # continued, not restarted


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--set", "gama=0.9"], "did you mean gamma"),
        (["--set", "batch_size=0"], "batch_size"),
        (["--demos", "missing.npz"], "not found"),
        (["--obs", "state", "--set", "network=paper"], "network"),
        (["--preset", "fast"], "--recipe fast"),
        (["--preset", "martian"], "martian"),
        (["--minutes", "0"], "--minutes 0: must be > 0"),
        (["--set", "ema_tau=0.1"], "ema_tau was removed"),
    ],
)
def test_bad_input_is_one_line(tmp_path, capsys, extra, message):
    code = main(["train", "--out", str(tmp_path / "r"), *extra])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.startswith("cellsim train: error:") and message in err
    assert "\n" not in err


def test_resume_with_corrupt_checkpoint_is_one_line(tmp_path, capsys):
    (tmp_path / "model.pt").write_bytes(b"\x00garbage")
    code = main(["train", "--out", str(tmp_path), "--resume", "--obs", "state"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "not a readable checkpoint" in err and "\n" not in err


def test_plot_errors(tmp_path, capsys):
    assert main(["plot", str(tmp_path / "nope"), "--out", str(tmp_path / "f.png")]) == 2
    assert "not found" in capsys.readouterr().err
    assert main(["plot", str(tmp_path), "--out", str(tmp_path / "f.png")]) == 2
    assert "episodes.csv" in capsys.readouterr().err


def test_help_params_lists_the_parameters(capsys):
    assert main(["train", "--help-params"]) == 0
    out = capsys.readouterr().out
    assert "demo_fraction" in out and "epsilon_anneal_frames" in out
    # the values shown are the selected recipe's, not the paper's
    assert main(["train", "--help-params", "--recipe", "fast", "--obs", "state"]) == 0
    assert "train_env_steps (440000)" in capsys.readouterr().out


def test_train_names_the_ensembles_members(tmp_path, demos, capsys):
    out = tmp_path / "run"
    code = main([
        "train", "--recipe", "fast", "--obs", "state", "--out", str(out), "--demos", str(demos),
        "--quiet", *TINY, "--set", "pretrain_updates=20", "--set", "train_env_steps=600",
        "--set", "max_episode_steps=100", "--set", "eval_interval_episodes=1",
        "--set", "ensemble_size=2",
    ])  # fmt: skip
    assert code == 0
    printed = capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    final, other = summary["ensemble_episodes"]
    assert final == summary["counters"]["episodes"]
    assert (
        f"best:       {out / 'best.pt'} (mean Q-values of 2 networks: the final one and the"
        f" best-evaluated after training episode(s) {other};"
    ) in printed
    assert len(load_checkpoint(out / "best.pt")["ensemble"]) == 2


@pytest.mark.parametrize("content", [b"hello, not an archive\n", b"PK\x03\x04 truncated"])
def test_unreadable_demos_leave_no_run_folder_and_no_pickle_advice(tmp_path, capsys, content):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(content)
    out = tmp_path / "run"
    code = main(["train", "--out", str(out), "--demos", str(bad), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "not a" in err and "pickle" not in err
    assert not out.exists()


def test_train_prints_its_plan_and_warns_when_the_cap_ends_it_before_step_2(tmp_path, demos,
                                                                          capsys):  # fmt: skip
    out = tmp_path / "run"
    code = main([
        "train", "--recipe", "fast", "--demos", str(demos), "--out", str(out), *TINY,
        "--set", "pretrain_updates=100000", "--set", "train_env_steps=200", "--minutes", "0.05",
    ])  # fmt: skip
    assert code == 0
    err = capsys.readouterr().err
    assert "plan: step 1: 100,000 updates" in err and "expected duration" in err
    assert "WARNING: the wall-clock cap" in err and "before step 2" in err
    assert load_checkpoint(out / "model.pt")["counters"]["phase"] == "done"


def test_demos_without_what_the_recipe_needs_leave_no_run_folder(tmp_path, demos, capsys):
    from agents.demos import DEMOS_FORMAT
    from agents.dqn.demonstrations import load_demo_arrays

    old = {k: v for k, v in load_demo_arrays(demos).items() if k != "force_n"}
    np.savez(tmp_path / "old.npz", format=np.array(DEMOS_FORMAT), stack=1, policy="x", **old)
    out = tmp_path / "run"
    code = main(["train", "--out", str(out), "--demos", str(tmp_path / "old.npz"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "lack the per-step force_n" in err and "\n" not in err
    assert not out.exists()
