"""`cellsim evaluate` and `cellsim demos`: JSON keys, determinism, tables, one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

from agents.demos import load_demos
from agents.evaluate import SUMMARY_KEYS, episode_seeds, evaluate, hard_episode_seeds
from cellsim.cli import main


def _json(capsys, argv):
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_evaluate_json_keys_and_determinism(capsys):
    argv = ["evaluate", "--policy", "noisy-expert", "--episodes", "4", "--seed", "9", "--json"]
    a = _json(capsys, argv)
    assert set(SUMMARY_KEYS) <= set(a) and a["policy"] == "noisy-expert" and a["seed"] == 9
    assert a == _json(capsys, argv)
    assert a["episodes"] == 4 and len(a["success_ci95"]) == 2
    want = evaluate("noisy-expert", 4, 9).summary()
    assert {k: a[k] for k in SUMMARY_KEYS} == json.loads(json.dumps(want))
    other = _json(capsys, [*argv[:-2], "10", "--json"])
    assert other["mean_return"] != a["mean_return"]


def test_evaluate_min_start_deg_plays_only_far_starting_scenes(capsys, tmp_path):
    csv = tmp_path / "eps.csv"
    argv = ["evaluate", "--policy", "expert", "--episodes", "3", "--seed", "4",
            "--min-start-deg", "130", "--per-episode", str(csv), "--json"]  # fmt: skip
    a = _json(capsys, argv)
    assert a["min_start_deg"] == 130.0 and a["episodes"] == 3
    seeds = [int(line.split(",")[0]) for line in csv.read_text().splitlines()[1:]]
    assert seeds == hard_episode_seeds(4, 3, 130.0) and seeds != episode_seeds(4, 3)


def test_evaluate_table_and_per_episode_csv(capsys, tmp_path):
    csv = tmp_path / "eps.csv"
    assert (
        main(["evaluate", "--policy", "expert", "--episodes", "2", "--per-episode", str(csv)]) == 0
    )
    out = capsys.readouterr().out
    assert "success rate" in out and "95% CI" in out and "mean total force" in out
    lines = csv.read_text().splitlines()
    assert lines[0].startswith("seed,success") and len(lines) == 3


def test_demos_writes_a_loadable_dataset(capsys, tmp_path):
    out = tmp_path / "sub" / "d.npz"
    info = _json(capsys, ["demos", "--policy", "expert", "--episodes", "2", "--seed", "3",
                          "--out", str(out), "--json"])  # fmt: skip
    data = load_demos(out)
    assert data.n_episodes == 2 and data.n_transitions == info["transitions"]
    assert data.policy == "expert" and info["summary"]["episodes"] == 2
    assert np.array_equal(data.episode_seed, [e.seed for e in evaluate("expert", 2, 3).episodes])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--policy", "clever"], "unknown policy 'clever'"),
        (["evaluate", "--episodes", "0"], "--episodes 0: must be ≥ 1"),
        (["evaluate", "--workers", "0"], "--workers 0: must be ≥ 1"),
        (["evaluate", "--policy", "missing.pt"], "does not exist"),
        (["evaluate", "--policy", "expert", "--hesitation", "0.2"], "only apply to"),
        (["evaluate", "--policy", "noisy-expert", "--action-noise", "2"], "action_noise"),
        (["evaluate", "--min-start-deg", "180"], "--min-start-deg 180.0: must be in [0, 180)"),
        (["evaluate", "--policy", "expert", "--field-guard"], "only applies to a DQN checkpoint"),
        (["evaluate", "--policy", "expert", "--guard-margin-um", "2"], "needs --field-guard"),
        (["demos", "--episodes", "0", "--out", "x.npz"], "--episodes 0"),
    ],
)
def test_bad_input_is_one_line(capsys, argv, message):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and err.startswith("cellsim ")


def test_unwritable_output_is_one_line_in_a_real_process(tmp_path):
    locked = tmp_path / "dir"
    locked.mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "cellsim.cli", "demos", "--episodes", "1", "--out", str(locked)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "is a directory" in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0


def test_help_states_the_observed_guards_default_margin(capsys):
    from agents.dqn.checkpoint import OBSERVED_GUARD_MARGIN_UM

    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--help"])
    assert info.value.code == 0
    help_text = " ".join(capsys.readouterr().out.split())  # argparse wraps the lines
    assert f"default: {OBSERVED_GUARD_MARGIN_UM:g} for 'observed'" in help_text


def _tiny_checkpoint(path):
    """A small untrained state DQN checkpoint (what `cellsim train` writes as best.pt)."""
    import torch

    from agents.dqn.checkpoint import save_checkpoint
    from agents.dqn.config import preset
    from agents.dqn.networks import make_network
    from cellsim.env import STATE_FIELDS

    cfg = preset("fast", "state").replace(hidden_sizes=(16, 16), stroke_memory=False)
    shape = (cfg.stack, len(STATE_FIELDS))
    torch.manual_seed(0)
    net = make_network(cfg.network, shape, 5, hidden_sizes=cfg.hidden_sizes)
    spec = {"obs_mode": "state", "stack": cfg.stack, "obs_shape": list(shape), "n_actions": 5,
            "env_kwargs": cfg.env_kwargs()}  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, {"config": cfg.to_dict(), "env_spec": spec,
                           "network": net.state_dict(), "counters": {"phase": "done"}})  # fmt: skip
    return path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run = tmp_path_factory.mktemp("runs") / "state-seed3"
    _tiny_checkpoint(run / "best.pt")
    return run


def test_a_run_directory_is_its_best_checkpoint_and_reports_keep_the_path(run_dir, capsys):
    argv = ["evaluate", "--episodes", "1", "--max-steps", "5", "--json"]
    by_dir = _json(capsys, [*argv, "--policy", str(run_dir)])
    by_file = _json(capsys, [*argv, "--policy", str(run_dir / "best.pt")])
    assert by_dir["policy"] == by_file["policy"] == f"dqn:{run_dir / 'best.pt'}"
    assert by_dir["success_rate"] == by_file["success_rate"]


def test_a_directory_without_best_pt_is_one_line(tmp_path, capsys):
    assert main(["evaluate", "--policy", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"policy {str(tmp_path)!r} is a directory without best.pt" in err
    assert err.count("\n") == 1


def test_record_names_a_negative_seed(tmp_path, capsys):
    assert main(["record", "--seed", "-5", "--out", str(tmp_path / "x.gif")]) == 2
    err = capsys.readouterr().err
    assert "cellsim record: error: --seed -5: must be ≥ 0" in err and err.count("\n") == 1
    assert not (tmp_path / "x.gif").exists()
