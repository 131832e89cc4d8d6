"""Demonstration datasets: exact round trip, frames equal to the pixel env, stacking, bad files."""

import numpy as np
import pytest

import cellsim
from agents.demos import DEMOS_FORMAT, DemoRecorder, load_demos, record_demos, save_demos
from agents.evaluate import evaluate
from cellsim.errors import CellsimError


@pytest.fixture(scope="module")
def small():
    return record_demos("noisy-expert", 3, seed=4)


def test_round_trip_gives_the_same_arrays(small, tmp_path):
    path = save_demos(small, tmp_path / "d.npz")
    back = load_demos(path)
    assert back.policy == small.policy == "noisy-expert" and back.stack == small.stack
    for key, arr in small.arrays().items():
        got = back.arrays()[key]
        assert got.dtype == arr.dtype and got.shape == arr.shape, key
        assert np.array_equal(got, arr), key
    raw = np.load(path)
    assert str(raw["format"]) == DEMOS_FORMAT


def test_recorded_episodes_are_those_evaluate_scores(small):
    report = evaluate("noisy-expert", 3, seed=4)
    for got, want in zip(small.episode_metrics(), report.episodes, strict=True):
        assert (got.seed, got.success, got.steps) == (want.seed, want.success, want.steps)
        assert got.total_force_n == want.total_force_n
        assert got.ret == pytest.approx(want.ret, rel=1e-6)
    n = small.n_transitions
    assert n == int(small.episode_length.sum())
    assert len(small.frames) == n + small.n_episodes  # each frame once


def test_per_step_forces_add_up_to_the_episode_totals(small, tmp_path):
    assert small.force_n is not None and small.force_n.shape == small.actions.shape
    totals = np.bincount(small.episode, weights=small.force_n, minlength=small.n_episodes)
    np.testing.assert_allclose(totals, small.episode_total_force_n, rtol=1e-12)
    assert small.force_n.max() > 0  # the noisy expert presses on the cell
    # a file recorded before force_n was stored still loads, without it
    old = tmp_path / "old.npz"
    arrays = {k: v for k, v in small.arrays().items() if k != "force_n"}
    np.savez(old, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays)
    assert load_demos(old).force_n is None and "force_n" not in load_demos(old).arrays()
    np.savez(old, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays, force_n=[1.0])
    with pytest.raises(CellsimError, match="per-transition arrays differ in length"):
        load_demos(old)


def test_frames_states_and_stacks_match_a_pixel_env_replay(small):
    """Replaying the recorded actions in stacked pixel and state envs gives the stored views."""
    ep = 1
    start, length = int(small.episode_start[ep]), int(small.episode_length[ep])
    seed = int(small.episode_seed[ep])
    actions = small.actions[small.episode == ep]
    pix = cellsim.make_env(stack=4, obs_mode="pixels")
    st = cellsim.make_env(stack=1, obs_mode="state")
    obs, _ = pix.reset(seed=seed)
    sobs, _ = st.reset(seed=seed)
    assert np.array_equal(small.stacked_obs([start])[0], obs)
    assert np.array_equal(small.states[start], sobs)
    for t, a in enumerate(actions):
        obs, *_ = pix.step(int(a))
        sobs, *_ = st.step(int(a))
        i = start + t + 1
        assert np.array_equal(small.stacked_obs([i], stack=4)[0], obs)
        assert np.array_equal(small.states[i], sobs)
    assert len(actions) == length
    batch = small.transitions(np.flatnonzero(small.episode == ep)[:5], "pixels", 4)
    assert batch.obs.shape == (5, 4, 80, 80)
    assert np.array_equal(batch.obs[1:], batch.next_obs[:-1])
    assert np.array_equal(batch.obs[0], np.stack([small.frames[start]] * 4))
    states = small.transitions(None, "state", 1)
    assert states.obs.shape == (small.n_transitions, small.states.shape[1])
    assert states.terminated.sum() + states.truncated.sum() == small.n_episodes


def test_stroke_memory_is_stored_as_a_stroke_memory_env_sees_it(small, tmp_path):
    from cellsim.env import MEMORY_FIELDS, STATE_FIELDS

    assert small.memory is not None
    assert small.memory.shape == (len(small.frames), len(MEMORY_FIELDS))
    assert small.states.shape[1] == len(STATE_FIELDS)  # the usual vector, as before
    ep = 2
    start = int(small.episode_start[ep])
    env = cellsim.make_env(stack=1, obs_mode="state", stroke_memory=True)
    obs, _ = env.reset(seed=int(small.episode_seed[ep]))
    full = small.states_with_memory()
    assert np.array_equal(full[start], obs)
    for t, a in enumerate(small.actions[small.episode == ep]):
        obs, *_ = env.step(int(a))
        assert np.array_equal(full[start + t + 1], obs)
    assert small.memory[:, 0].max() > 0  # the noisy expert turned its cells
    stacked = small.transitions(None, "state", 4, stroke_memory=True)
    assert stacked.obs.shape == (small.n_transitions, 4, 17)
    # a file recorded before the memory was stored loads without it, and says so when asked
    old = tmp_path / "old.npz"
    arrays = {k: v for k, v in small.arrays().items() if k != "memory"}
    np.savez(old, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays)
    back = load_demos(old)
    assert back.memory is None and "memory" not in back.arrays()
    with pytest.raises(CellsimError, match=r"no stroke memory.*cellsim demos"):
        back.stacked_states([0], 1, stroke_memory=True)
    np.savez(old, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays, memory=full)
    with pytest.raises(CellsimError, match="memory has shape"):
        load_demos(old)


def test_recorder_discards_unfinished_episodes():
    rec = DemoRecorder("human", stack=1)
    frame, state = np.zeros((80, 80), np.uint8), np.zeros(12, np.float32)
    info = {"force_n": 1e-7, "indentation_um": 2.0, "is_success": False, "out_of_sight": False}
    rec.begin_episode(1, frame, state)
    rec.add_step(3, -0.01, False, False, frame + 1, state, info)
    rec.discard_episode()
    rec.begin_episode(2, frame, state)
    rec.add_step(4, 0.5, False, False, frame + 2, state, {**info, "min_force_n": 0.4e-7})
    rec.add_step(1, 20.0, True, False, frame + 3, state, {**info, "is_success": True})
    m = rec.end_episode()
    assert m.success and m.steps == 2 and m.total_indentation_um == pytest.approx(4.0)
    ds = rec.dataset()
    assert ds.n_episodes == 1 and list(ds.actions) == [4, 1]
    assert list(ds.episode_seed) == [2] and list(ds.next_frame) == [1, 2]
    # the force beyond the turning threshold: 0 where the info gives no threshold
    np.testing.assert_allclose(ds.excess_force_n, [0.6e-7, 0.0])
    with pytest.raises(CellsimError, match="no finished episode"):
        DemoRecorder("x").dataset()


def test_bad_files_give_one_line_errors(small, tmp_path):
    with pytest.raises(CellsimError, match="does not exist"):
        load_demos(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"\x00garbage")
    with pytest.raises(CellsimError, match="not a demonstrations file"):
        load_demos(junk)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(CellsimError, match="not a cellsim-demos/1"):
        load_demos(other)
    arrays = {k: v for k, v in small.arrays().items() if k != "rewards"}
    broken = tmp_path / "broken.npz"
    np.savez(broken, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays)
    with pytest.raises(CellsimError, match="lacks the arrays rewards"):
        load_demos(broken)
    arrays = dict(small.arrays(), next_frame=small.next_frame + 1000)
    np.savez(broken, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays)
    with pytest.raises(CellsimError, match="out of range"):
        load_demos(broken)
    with pytest.raises(IsADirectoryError):
        save_demos(small, tmp_path)


def test_loading_a_directory_says_it_is_one(tmp_path):
    with pytest.raises(
        CellsimError, match=r"is a directory, not a demonstrations file or a Minari dataset$"
    ):
        load_demos(tmp_path)
    (tmp_path / "demos.npz").write_bytes(b"")
    with pytest.raises(CellsimError, match=r"did you mean .*demos\.npz\?"):
        load_demos(tmp_path)


def test_a_file_that_is_no_archive_gets_no_pickle_advice(tmp_path):
    text = tmp_path / "notes.npz"
    text.write_text("not an archive")
    good = tmp_path / "good.npz"
    save_demos(record_demos("expert", 1, seed=3), good)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    for path in (text, truncated):
        with pytest.raises(CellsimError, match="is not a demonstrations file") as info:
            load_demos(path)
        assert "pickle" not in str(info.value)
