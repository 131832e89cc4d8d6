"""Demonstrations round-trip through a Minari dataset that Minari itself reads."""

import numpy as np
import pytest

from agents.demos import record_demos
from cellsim.errors import CellsimError

minari = pytest.importorskip(
    "minari", reason="needs the minari extra: pip install 'cellsim[minari]'"
)

from agents.minari_io import DEFAULT_DATASET_ID, load_minari, save_minari  # noqa: E402


@pytest.fixture(scope="module")
def demos():
    return record_demos("expert", 2, seed=4)


@pytest.fixture(scope="module")
def written(demos, tmp_path_factory):
    root = tmp_path_factory.mktemp("minari") / "root"
    return root, save_minari(demos, root)


def test_round_trip_is_exact(demos, written):
    root, _ = written
    back = load_minari(root)
    assert back.policy == demos.policy and back.stack == demos.stack
    for key, value in demos.arrays().items():
        got = getattr(back, key)
        assert got.dtype == value.dtype, key
        np.testing.assert_array_equal(got, value, err_msg=key)


def test_minari_reads_it_without_cellsim_help(demos, written, monkeypatch):
    root, folder = written
    assert folder == root / DEFAULT_DATASET_ID
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    data = minari.load_dataset(DEFAULT_DATASET_ID)
    assert data.total_episodes == demos.n_episodes
    assert data.total_steps == demos.n_transitions
    first = next(data.iterate_episodes())
    assert first.observations["frame"].shape == (demos.episode_length[0] + 1, 80, 80)
    assert data.spec.env_spec.id == "CellRotation-v0"
    env = data.recover_environment()
    assert env.action_space.n == 5
    env.close()


def test_transitions_match_for_training(demos, written):
    back = load_minari(written[1])
    a = demos.transitions(obs_mode="state", stack=4, stroke_memory=True)
    b = back.transitions(obs_mode="state", stack=4, stroke_memory=True)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_refuses_to_overwrite_and_leaves_nothing(demos, tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    with pytest.raises(CellsimError, match="not an empty folder"):
        save_minari(demos, tmp_path / "full")
    assert [p.name for p in (tmp_path / "full").iterdir()] == ["keep.txt"]
    with pytest.raises(CellsimError, match="namespace/name-vN"):
        save_minari(demos, tmp_path / "new", dataset_id="no-version")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["full"]


def test_unreadable_folders_get_one_line(tmp_path):
    with pytest.raises(CellsimError, match="no Minari dataset"):
        load_minari(tmp_path)
    with pytest.raises(CellsimError, match="not a folder"):
        load_minari(tmp_path / "missing")


def test_cli_writes_minari_and_training_reads_it(tmp_path, capsys):
    import json

    from agents.demos import load_demos
    from cellsim.cli import main

    out = tmp_path / "expert-minari"
    argv = ["demos", "--policy", "expert", "--episodes", "2", "--seed", "4", "--quiet"]
    assert main([*argv, "--format", "minari", "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert info["format"] == "minari" and info["episodes"] == 2
    back = load_demos(out)  # what cellsim train --demos reads
    native = record_demos("expert", 2, seed=4)
    np.testing.assert_array_equal(back.states, native.states)
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    assert main([*argv, "--format", "minari", "--out", str(out)]) == 2
    assert "needs a new folder" in capsys.readouterr().err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
