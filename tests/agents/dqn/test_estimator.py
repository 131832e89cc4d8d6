"""The pixel agent's state estimator: moments, labels, the stroke tracker, fitting, the policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import cellsim
from agents.demos import load_demos
from agents.dqn.checkpoint import DQNPolicy, load_checkpoint, load_policy, save_checkpoint
from agents.dqn.config import preset
from agents.dqn.estimator import (
    ESTIMATED_FIELDS,
    OBS_FIELDS,
    EstimatedObservation,
    EstimatedStateEnv,
    StateEstimator,
    StrokeTracker,
    estimated_states,
    fit_estimator,
    frame_moments,
    turn_labels,
    with_tip_reading,
)
from agents.dqn.networks import make_network
from agents.dqn.tip_reader import TipReader
from agents.dqn.train import train
from agents.evaluate import evaluate
from agents.expert import ProbingExpertPolicy
from cellsim.errors import CellsimError
from cellsim.task import FIELD_OF_VIEW_UM


@pytest.fixture(scope="module")
def demo_arrays(expert_demos):
    return load_demos(expert_demos).arrays()


def test_moments_of_a_rectangle_and_of_mixed_pixels():
    frame = np.zeros((1, 80, 80), np.uint8)
    frame[0, 10:20, 40:60] = 240  # rows 10-19 (y), columns 40-59 (x)
    m = frame_moments(torch.from_numpy(frame)).numpy().reshape(5, 6)
    grid = np.linspace(-1.0, 1.0, 80)
    polar = 4  # levels in ascending order: 0, 60, 100, 160, 240
    assert m[polar, 0] == pytest.approx(200 * 10 / 6400, rel=1e-3)
    assert m[polar, 1] == pytest.approx(grid[40:60].mean(), abs=1e-4)  # x centroid
    assert m[polar, 2] == pytest.approx(grid[10:20].mean(), abs=1e-4)  # y centroid
    assert m[polar, 3] == pytest.approx(grid[40:60].var() * 10, rel=1e-3)
    assert m[polar, 5] == pytest.approx(0.0, abs=1e-5)  # no covariance in an axis-aligned box
    assert m[0, 0] == pytest.approx(6200 * 10 / 6400, rel=1e-3)  # the background's area
    # a pixel half-way between the cell (160) and the polar body (240) counts half to each
    mixed = np.full((1, 80, 80), 200, np.uint8)
    m = frame_moments(torch.from_numpy(mixed)).numpy().reshape(5, 6)
    assert m[3, 0] == pytest.approx(5.0, rel=1e-3) and m[4, 0] == pytest.approx(5.0, rel=1e-3)
    assert m[:3, 0].max() < 1e-2


def test_each_frames_moments_are_its_own_whatever_the_batch(demo_arrays, monkeypatch):
    """Computed alone, in a batch or across look-up chunks: the same numbers, bit for bit."""
    import agents.dqn.estimator as estimator_module

    frames = demo_arrays["frames"][:40]
    batch = frame_moments(frames).numpy()
    alone = np.concatenate([frame_moments(frames[i : i + 1]).numpy() for i in range(40)])
    np.testing.assert_array_equal(batch, alone)
    monkeypatch.setattr(estimator_module, "_MOMENT_CHUNK", 7)
    np.testing.assert_array_equal(frame_moments(torch.from_numpy(frames)).numpy(), batch)
    assert len(np.unique(batch[:, 1])) > 1  # the frames differ, so the check means something


def test_online_reading_keeps_the_older_frames_moments_only_when_it_is_that_frame(
    demo_arrays, monkeypatch
):
    """EstimatedObservation computes one frame's moments per step and answers as estimate()."""
    import agents.dqn.estimator as estimator_module

    est = StateEstimator(4).eval()
    frames = demo_arrays["frames"]
    n0 = int(demo_arrays["episode_length"][0]) + 1  # episode 0's frames, then episode 1's
    stacks = [np.stack([frames[max(0, i - k)] for k in (3, 2, 1, 0)]) for i in range(n0)]
    stacks += [np.stack([frames[n0 + max(0, i - k)] for k in (3, 2, 1, 0)]) for i in range(30)]
    late = stacks[5]  # replayed out of order, without a reset
    assert not np.array_equal(late[-1], late[-2])
    counted = []

    def counting(f):
        counted.append(len(f))
        return frame_moments(f)

    monkeypatch.setattr(estimator_module, "frame_moments", counting)
    online = EstimatedObservation(est, 1, turn_threshold_deg=0.4)
    got = []
    for i, stack in enumerate(stacks):
        if i == n0:
            online.reset()
        got.append(online(stack))
    assert sum(counted) == len(stacks)  # one new frame per step
    late_vector = online(late)
    assert sum(counted) == len(stacks) + 2  # a stack that does not follow: both frames
    monkeypatch.undo()
    tracker, want = StrokeTracker(), []
    for i, stack in enumerate(stacks):
        if i == n0:
            tracker.reset()
        want.append(tracker.update(est.estimate(stack, turn_threshold_deg=0.4)))
    np.testing.assert_array_equal(np.stack(got), np.stack(want))
    np.testing.assert_array_equal(late_vector[:13], est.estimate(late)[:13])


def test_turn_labels_mark_rewritten_turn_fields():
    memory = np.array(
        [
            [0.0, 0.0, 0.0, 0.0],  # reset frame of episode 0
            [0.0, 0.0, 0.0, 0.4],  # pressed, no turn
            [0.5, 0.9, 0.1, 0.0],  # turned
            [0.5, 0.9, 0.1, 0.3],  # pressed again
            [0.5, 0.9, 0.1, 0.0],  # turned with the same depth and normal: press zeroed
            [0.7, 0.8, 0.2, 0.0],  # reset frame of episode 1 (differs, but is a reset)
            [0.7, 0.8, 0.2, 0.0],  # nothing changed
        ],
        np.float32,
    )
    labels = turn_labels(memory, np.array([0, 5]))
    np.testing.assert_array_equal(labels, [False, False, True, False, True, False, False])


def test_tracker_on_true_states_rebuilds_the_envs_stroke_memory(demo_arrays):
    """With perfect estimates, the tracker keeps exactly the memory the env recorded."""
    states, memory = demo_arrays["states"], demo_arrays["memory"]
    starts = demo_arrays["episode_start"]
    perfect = np.concatenate([states, turn_labels(memory, starts)[:, None]], 1).astype(np.float32)
    tracker = StrokeTracker()
    rebuilt = np.zeros_like(memory)
    is_start = np.zeros(len(states), bool)
    is_start[starts] = True
    for i in range(len(states)):
        if is_start[i]:
            tracker.reset()
        vector = tracker.update(perfect[i])
        np.testing.assert_array_equal(vector[: states.shape[1]], states[i])
        rebuilt[i] = vector[states.shape[1] :]
    assert memory[:, 0].max() > 0  # the expert's strokes turned cells
    np.testing.assert_allclose(rebuilt, memory, atol=1e-6)


def test_fit_learns_far_better_than_the_mean_and_reports_held_out_errors(demo_arrays):
    rng = np.random.default_rng(0)
    fit = fit_estimator(demo_arrays, rng, batch_size=32, max_updates=150, validation_fraction=0.1)
    assert fit.updates == 150
    v = fit.validation
    assert v["frames"] > 0 and set(v["mae"]) == set(ESTIMATED_FIELDS[:-1])
    # against always answering the training mean (the starting point)
    states = demo_arrays["states"]
    baseline = np.mean(np.abs(states[:, 0] - states[:, 0].mean()))
    assert v["mae"]["tip_x"] < 0.5 * baseline
    assert v["polar_mae_deg"] < 45.0  # a uniformly wrong direction errs by 90° on average
    assert v["turned_accuracy"] > 0.75
    assert not fit.estimator.training
    # the moments it computed once for every frame, for estimated_states to reuse
    frames = demo_arrays["frames"]
    assert fit.moments.shape == (len(frames), 30)
    np.testing.assert_array_equal(fit.moments[::97].numpy(), frame_moments(frames[::97]).numpy())
    starts = demo_arrays["episode_start"]
    np.testing.assert_array_equal(
        estimated_states(fit.estimator, frames, starts, moments=fit.moments),
        estimated_states(fit.estimator, frames, starts),
    )


def test_fit_refuses_demonstrations_it_cannot_learn_from(demo_arrays):
    rng = np.random.default_rng(0)
    without = {k: v for k, v in demo_arrays.items() if k != "memory"}
    with pytest.raises(CellsimError, match="stroke memory"):
        fit_estimator(without, rng, max_updates=1)
    with pytest.raises(ValueError, match="max_updates = 0"):
        fit_estimator(demo_arrays, rng, max_updates=0)


def test_estimate_checks_its_input():
    est = StateEstimator(4)
    with pytest.raises(CellsimError, match=r"stacks of shape \(4, 80, 80\)"):
        est.estimate(np.zeros((3, 80, 80), np.uint8))
    with pytest.raises(TypeError, match="uint8"):
        est(torch.zeros(1, 4, 80, 80))
    with pytest.raises(ValueError, match="at least 2 frames"):
        StateEstimator(1)


def test_env_wrapper_and_policy_read_the_frames_the_same_way(demo_arrays):
    torch.manual_seed(0)
    est = StateEstimator(4).eval()
    env = EstimatedStateEnv(cellsim.make_env(stack=4, obs_mode="pixels"), est, 4)
    assert env.observation_space.shape == (4, len(OBS_FIELDS))
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs[0], obs[3])  # padded with the reset estimate
    net = make_network("mlp", (4, len(OBS_FIELDS)), 5, hidden_sizes=(32,))
    policy = DQNPolicy(net, "pixels", 4, obs_shape=(4, 80, 80), estimator=est)
    raw = cellsim.make_env(stack=4, obs_mode="pixels")
    frames, _ = raw.reset(seed=3)
    policy.reset(np.random.default_rng(0))
    for _ in range(20):  # the policy's estimates from raw frames = the wrapper's observations
        with torch.no_grad():
            expected = net(torch.as_tensor(obs).unsqueeze(0))[0].numpy()
        np.testing.assert_allclose(policy.q_values(frames), expected, rtol=1e-5, atol=1e-5)
        action = int(np.argmax(expected))
        obs, *_ = env.step(action)
        frames, *_ = raw.step(action)
        assert env.observation_space.contains(obs)
    # estimated_states over a recorded episode = stepping EstimatedObservation through it
    ep = slice(0, int(demo_arrays["episode_length"][0]) + 1)
    frames = demo_arrays["frames"][ep]
    batch = estimated_states(est, frames, np.array([0]))
    online = EstimatedObservation(est, 1)
    stacks = [np.stack([frames[max(0, i - k)] for k in (3, 2, 1, 0)]) for i in range(len(frames))]
    np.testing.assert_allclose(np.stack([online(s) for s in stacks]), batch, atol=1e-5)


def _expert_episode(seed: int, steps: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Frame stacks, contact flags and turned flags along one probing-expert episode."""
    env = cellsim.make_env(stack=4, obs_mode="pixels")
    truth = cellsim.make_env(stack=1, obs_mode="state", stroke_memory=True)
    expert = ProbingExpertPolicy()
    expert.reset(np.random.default_rng(seed))
    frames, _ = env.reset(seed=seed)
    truth.reset(seed=seed)
    stacks, contact, turned = [], [], []
    for _ in range(steps):
        action = expert.act(None, truth)
        truth.step(action)
        frames, _, terminated, truncated, info = env.step(action)
        stacks.append(frames)
        contact.append(bool(info["in_contact"]))
        turned.append(bool(info["in_contact"]) and info["rotated_deg"] != 0.0)
        if terminated or truncated:
            break
    return np.stack(stacks), np.array(contact), np.array(turned)


def test_the_moments_read_the_turns_of_the_cell():
    """A turn moves the polar body ~1° about the cell's centre; a press without one does not."""
    stacks, contact, turned = _expert_episode(seed=23)
    est = StateEstimator(4)
    degrees = est.turn_deg(est.moments(torch.from_numpy(stacks))).numpy()
    assert turned.sum() > 30 and (contact & ~turned).sum() > 10  # both kinds of press
    assert np.median(degrees[turned]) == pytest.approx(1.0, abs=0.15)
    assert np.all(degrees[~contact] < 0.05)  # moving in free space turns nothing
    right = (degrees > 0.4) == turned
    assert right[contact].mean() > 0.95
    assert np.sum((degrees > 0.4) & ~turned) <= 1  # a press without a turn is not read as one
    # estimate(turn_threshold_deg=) puts that reading in the last column, as 0 or 1
    read = est.estimate(stacks, turn_threshold_deg=0.4)[:, -1]
    np.testing.assert_array_equal(read, (degrees > 0.4).astype(np.float32))
    p = est.estimate(stacks)[:, -1]  # by default the (untrained) classifier's probability
    assert np.all((p > 0) & (p < 1)) and len(np.unique(p)) > 2


@pytest.mark.parametrize("threshold", [0.0, 0.4])
def test_replayed_and_online_estimates_agree_for_both_turn_readings(demo_arrays, threshold):
    est = StateEstimator(4).eval()
    ep = slice(0, int(demo_arrays["episode_length"][0]) + 1)
    frames = demo_arrays["frames"][ep]
    batch = estimated_states(est, frames, np.array([0]), turn_threshold_deg=threshold)
    online = EstimatedObservation(est, 1, turn_threshold_deg=threshold)
    stacks = [np.stack([frames[max(0, i - k)] for k in (3, 2, 1, 0)]) for i in range(len(frames))]
    np.testing.assert_allclose(np.stack([online(s) for s in stacks]), batch, atol=1e-5)


def test_the_policy_reads_turns_as_its_run_was_configured(tmp_path):
    est = StateEstimator(4)
    net = make_network("mlp", (4, len(OBS_FIELDS)), 5, hidden_sizes=(16,))
    cfg = preset("fast", "pixels").replace(hidden_sizes=(16,))
    ckpt = {
        "config": cfg.to_dict(),
        "env_spec": {"obs_mode": "pixels", "stack": 4, "obs_shape": [4, 80, 80],
                     "q_obs_shape": [4, len(OBS_FIELDS)], "n_actions": 5, "env_kwargs": {}},
        "network": net.state_dict(),
        "estimator": est.state_dict(),
        "counters": {"phase": "done"},
    }  # fmt: skip
    save_checkpoint(tmp_path / "new.pt", ckpt)
    assert load_policy(tmp_path / "new.pt")._estimated.turn_threshold_deg == 0.4
    old = {**ckpt, "config": {k: v for k, v in ckpt["config"].items() if k != "turn_threshold_deg"}}
    save_checkpoint(tmp_path / "old.pt", old)  # a run from before the setting: the classifier
    assert load_policy(tmp_path / "old.pt")._estimated.turn_threshold_deg == 0.0


def test_config_checks_the_estimator_settings():
    cfg = preset("fast", "pixels")
    assert cfg.state_estimator and cfg.network == "mlp" and cfg.obs_mode == "pixels"
    assert cfg.uses_demos and cfg.replace(prior_step1=False, prior_step2=False).uses_demos
    with pytest.raises(ValueError, match=r"state_estimator.*obs_mode = 'pixels'"):
        preset("fast", "state").replace(state_estimator=True)
    with pytest.raises(ValueError, match=r"network.*needs network = 'mlp'"):
        cfg.replace(network="paper")
    with pytest.raises(ValueError, match=r"estimator_updates = 0: must be ≥ 1"):
        cfg.replace(estimator_updates=0)
    with pytest.raises(ValueError, match="estimator_time_min was removed"):
        cfg.replace(estimator_time_min=12.0)
    with pytest.raises(ValueError, match=r"stack.*at least 2"):
        cfg.replace(stack=1)
    assert cfg.turn_threshold_deg == 0.4
    with pytest.raises(ValueError, match=r"turn_threshold_deg.*≥ 0"):
        cfg.replace(turn_threshold_deg=-1.0)
    assert cfg.replace(tip_reader=True).tip_reader
    with pytest.raises(ValueError, match=r"tip_reader.*needs state_estimator"):
        preset("fast", "state").replace(tip_reader=True)


def _walk_to_the_right_edge(seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """The frames (one per step) and true tips of an episode that walks out on the right."""
    env = cellsim.make_env(stack=1, obs_mode="pixels")
    frame, _ = env.reset(seed=seed)
    frames, tips = [frame], [env.unwrapped.world.tip_um]
    while True:
        frame, _, terminated, truncated, _ = env.step(4)
        if terminated or truncated:
            break
        frames.append(frame)
        tips.append(env.unwrapped.world.tip_um)
    return np.stack(frames), np.array(tips)


def test_the_tip_read_from_the_frame_replaces_the_estimate_near_the_edges():
    frames, tips = _walk_to_the_right_edge()
    x1 = FIELD_OF_VIEW_UM[2]
    reader = TipReader()
    tip_x, tip_y, edge = (ESTIMATED_FIELDS.index(f) for f in ("tip_x", "tip_y", "edge_margin"))
    wrong = np.zeros(len(ESTIMATED_FIELDS), np.float32)
    wrong[edge] = 5.0  # "far from every edge"
    changed = 0
    for frame, tip in zip(frames, tips, strict=True):
        read = with_tip_reading(wrong, reader.read(frame))
        if x1 - tip[0] > 20.0 and abs(tip[1]) < 130.0:  # far from the edges: the estimate kept
            assert read is wrong
            continue
        if x1 - tip[0] > 8.0:  # searched for or not, by the pixel the tip is in
            continue
        changed += 1
        assert read is not wrong and wrong[edge] == 5.0  # a copy
        assert read[tip_x] * 100.0 == pytest.approx(tip[0], abs=0.6)
        assert read[tip_y] * 100.0 == pytest.approx(tip[1], abs=0.6)
        assert read[edge] * 10.0 == pytest.approx(x1 - tip[0], abs=0.6)
    assert changed >= 7
    assert with_tip_reading(wrong, None) is wrong


def test_replayed_and_online_estimates_agree_with_the_tip_reader():
    est = StateEstimator(4).eval()
    frames, tips = _walk_to_the_right_edge()
    batch = estimated_states(est, frames, np.array([0]), tip_reader=TipReader())
    online = EstimatedObservation(est, 1, tip_reader=TipReader())
    stacks = [np.stack([frames[max(0, i - k)] for k in (3, 2, 1, 0)]) for i in range(len(frames))]
    np.testing.assert_allclose(np.stack([online(s) for s in stacks]), batch, atol=1e-5)
    plain = estimated_states(est, frames, np.array([0]))
    x = OBS_FIELDS.index("tip_x")
    near = FIELD_OF_VIEW_UM[2] - tips[:, 0] < 10.0
    assert near.sum() >= 8
    np.testing.assert_allclose(batch[near, x] * 100.0, tips[near, 0], atol=0.6)
    assert np.abs(plain[near, x] * 100.0 - tips[near, 0]).max() > 5.0  # an untrained estimator


def test_state_vector_is_the_state_observation_whatever_the_obs_mode():
    pixels = cellsim.make_env(stack=1, obs_mode="pixels", stroke_memory=False)
    state = cellsim.make_env(stack=1, obs_mode="state")
    pixels.reset(seed=11)
    obs, _ = state.reset(seed=11)
    for action in (0, 0, 0, 2, 2, 1, 1, 1, 3, 4):
        np.testing.assert_array_equal(pixels.unwrapped.state_vector(), obs)
        pixels.step(action)
        obs, *_ = state.step(action)


TINY_PIXELS = {
    "hidden_sizes": (64, 64),
    "estimator_updates": 40,
    "pretrain_updates": 30,
    "train_env_steps": 600,
    "learning_starts": 100,
    "checkpoint_interval": 40,
    "buffer_size": 2000,
    "eval_interval_episodes": 1,
    "eval_episodes": 2,
    "ensemble_size": 2,
}


@pytest.mark.slow
def test_training_with_the_estimator_plays_the_pixel_env(tmp_path, expert_demos):
    cfg = preset("fast", "pixels").replace(**TINY_PIXELS, tip_reader=True)
    result = train(cfg, tmp_path / "run", demos=expert_demos)
    report = (tmp_path / "run" / "estimator.json").read_text()
    assert '"updates": 40' in report and "polar_mae_deg" in report
    summary = result.summary
    assert summary["time_s"]["step0"] > 0 and summary["time_s"]["estimate"] > 0
    best = load_checkpoint(result.policy_path)
    assert "estimator" in best and len(best["ensemble"]) == 2
    assert best["env_spec"]["obs_shape"] == [4, 80, 80]
    assert best["env_spec"]["q_obs_shape"] == [4, len(OBS_FIELDS)]
    policy = load_policy(result.policy_path, threads=None)
    assert policy.obs_mode == "pixels" and policy.stack == 4
    assert policy._estimated.tip_reader is policy._tip_reader is not None  # as it trained
    report = evaluate(policy, episodes=2, seed=5).summary()  # plays 4×80×80 frames
    assert report["episodes"] == 2 and 0.0 <= report["success_rate"] <= 1.0
    with pytest.raises(CellsimError, match="trained on observations of shape"):
        policy.q_values(np.zeros((4, 17), np.float32))  # state vectors are not its input
    # resuming the finished run does not fit the estimator again
    again = train(cfg, tmp_path / "run", demos=expert_demos, resume=True)
    assert again.summary == summary
    # a checkpoint whose estimator was damaged gives a one-line error
    bad = dict(best)
    bad["estimator"] = {k: v[..., :1] for k, v in best["estimator"].items()}
    save_checkpoint(tmp_path / "bad.pt", {k: v for k, v in bad.items() if k != "format"})
    with pytest.raises(CellsimError, match="state estimator does not match"):
        load_policy(tmp_path / "bad.pt")
