"""Replay memory: stacks rebuilt as FrameStackObservation builds them, n-step, mixing, memory."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.wrappers import FrameStackObservation

from agents.dqn.buffers import FrameReplay, MixedSampler


class CounterEnv(gym.Env):
    """Frames are a global counter (unique ids); episodes end at random by either flag."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(0, 1 << 30, shape=(1,), dtype=np.int64)
        self.action_space = spaces.Discrete(5)
        self.count = 0
        self.t = 0

    def _obs(self) -> np.ndarray:
        self.count += 1
        return np.array([self.count], dtype=np.int64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.length = int(self.np_random.integers(1, 9))
        self.trunc_end = bool(self.np_random.random() < 0.5)
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        end = self.t >= self.length
        reward = float(self.count % 7) - 3.0
        return self._obs(), reward, end and not self.trunc_end, end and self.trunc_end, {}


def record(stack: int, capacity: int, steps: int, n_step: int = 1, gamma: float = 0.9):
    env = FrameStackObservation(CounterEnv(), stack) if stack > 1 else CounterEnv()
    buf = FrameReplay(capacity, (1,), stack, dtype=np.int64, gamma=gamma, n_step=n_step)
    rng = np.random.default_rng(0)
    reference = {}  # newest frame id of s_{t+1} -> (s_t, a, r, s_{t+1}, term, trunc)
    obs, _ = env.reset(seed=1)
    buf.start_episode(obs)
    for _ in range(steps):
        a = int(rng.integers(5))
        nxt, r, term, trunc, _ = env.step(a)
        buf.add(a, r, nxt, term, trunc, cost=abs(r))  # the costs: |r|, to check their sums
        reference[int(np.asarray(nxt).reshape(-1)[-1])] = (obs, a, r, nxt, term, trunc)
        if term or trunc:
            obs, _ = env.reset()
            buf.start_episode(obs)
        else:
            obs = nxt
    return buf, reference


@pytest.mark.parametrize("stack", [1, 4])
def test_stacks_match_frame_stack_wrapper_across_borders_and_wraparound(stack):
    buf, reference = record(stack, capacity=37, steps=300)
    assert buf.wrapped
    batch = buf.sample(500, np.random.default_rng(2))
    for i in range(500):
        key = int(batch.next_obs[i].reshape(-1)[-1])
        obs, a, r, nxt, term, _trunc = reference[key]
        np.testing.assert_array_equal(batch.obs[i], obs)
        np.testing.assert_array_equal(batch.next_obs[i], nxt)
        assert batch.actions[i] == a
        assert batch.rewards[i] == pytest.approx(r)
        # timeouts bootstrap, terminations do not
        assert batch.discounts[i] == pytest.approx(0.0 if term else 0.9)


def test_every_stored_transition_is_sampleable_and_nothing_else():
    buf, reference = record(4, capacity=1000, steps=200)
    assert not buf.wrapped
    assert buf.n_transitions == 200
    keys = {
        int(buf.batch_at(np.array([j])).next_obs[0, -1, 0])
        for j in range(buf.size)
        if not buf.first[j]
    }
    assert keys == set(reference)


def test_wrapped_buffer_never_samples_a_stack_reaching_into_overwritten_slots():
    buf, reference = record(4, capacity=16, steps=400)
    slots = buf.sample_slots(2000, np.random.default_rng(3))
    # the oldest `stack` slots are excluded because their history is gone
    dist = (slots - buf.pos) % buf.capacity
    assert dist.min() >= 4
    batch = buf.batch_at(slots)
    for row_obs, row_next in zip(batch.obs, batch.next_obs, strict=True):
        np.testing.assert_array_equal(row_obs, reference[int(row_next[-1, 0])][0])


def test_n_step_returns_stop_at_episode_end_and_keep_timeouts_apart():
    gamma, n = 0.9, 3
    buf, reference = record(1, capacity=1000, steps=200, n_step=n, gamma=gamma)
    # reference n-step from the recorded sequence
    seq = [reference[k] for k in sorted(reference)]
    newest = max(reference)
    by_obs = {int(t[0][-1]): i for i, t in enumerate(seq)}
    for j in range(buf.size):
        if buf.first[j]:
            continue
        b = buf.batch_at(np.array([j]))
        i = by_obs[int(b.obs[0][-1])]
        ret, cost, k, term = 0.0, 0.0, 0, False
        while k < n:
            _, _, r, nxt, te, tr = seq[i + k]
            ret += gamma**k * r
            cost += gamma**k * abs(r)
            k += 1
            if te or tr or int(nxt[-1]) == newest:
                term = te
                break
        assert b.returns[0] == pytest.approx(ret, rel=1e-5)
        # the costs are summed over the same steps, apart from the rewards
        assert b.cost_returns[0] == pytest.approx(cost, rel=1e-5)
        assert b.discounts[0] == pytest.approx(0.0 if term else gamma**k)
        np.testing.assert_array_equal(b.next_obs[0], seq[i + k - 1][3])


def _demo_arrays(lengths, frame_shape=(3, 3)):
    """A synthetic demonstrations dataset in the docs/INTERFACES.md layout."""
    frames, starts, next_frame, actions, rewards, term, trunc = [], [], [], [], [], [], []
    for e, n in enumerate(lengths):
        starts.append(len(frames))
        frames.append(len(frames))
        for t in range(n):
            frames.append(len(frames))
            next_frame.append(len(frames) - 1)
            actions.append((e + t) % 5)
            rewards.append(float(t))
            term.append(t == n - 1 and e % 2 == 0)
            trunc.append(t == n - 1 and e % 2 == 1)
    fr = np.array(frames, dtype=np.uint8)[:, None, None] * np.ones(frame_shape, np.uint8)
    return {
        "frames": fr,
        "states": fr.reshape(len(fr), -1).astype(np.float32),
        "actions": np.array(actions, np.int64),
        "rewards": np.array(rewards, np.float32),
        "terminated": np.array(term),
        "truncated": np.array(trunc),
        "next_frame": np.array(next_frame, np.int64),
        "episode_start": np.array(starts, np.int64),
        "excess_force_n": 1e-6 * np.array(rewards, np.float64),
    }


def test_demo_buffer_follows_the_documented_stacking_rule():
    data = _demo_arrays([5, 1, 7, 2])
    buf = FrameReplay.from_demos(data, "pixels", stack=4)
    assert buf.n_transitions == 15
    starts = data["episode_start"]
    for idx, nf in enumerate(data["next_frame"]):
        s = starts[starts <= nf - 1].max()
        i = nf - 1
        expected = data["frames"][[max(s, i - 3), max(s, i - 2), max(s, i - 1), i]]
        b = buf.batch_at(np.array([nf]))
        np.testing.assert_array_equal(b.obs[0], expected)
        assert b.actions[0] == data["actions"][idx]
        assert b.discounts[0] == pytest.approx(0.0 if data["terminated"][idx] else 0.99)


def test_demo_buffer_costs_come_from_the_named_array_only():
    data = _demo_arrays([4, 3])
    plain = FrameReplay.from_demos(data, "state", stack=1, n_step=2, gamma=0.5)
    charged = FrameReplay.from_demos(
        data, "state", stack=1, n_step=2, gamma=0.5, cost_key="excess_force_n"
    )
    slots = data["next_frame"]
    a, b = plain.batch_at(slots), charged.batch_at(slots)
    np.testing.assert_array_equal(a.cost_returns, 0.0)
    np.testing.assert_array_equal(a.returns, b.returns)
    # each transition's cost, plus half the next one's inside the episode: rewards are t, so
    # the costs are 1e-6 t; the last transition of an episode has no next one
    t = data["rewards"].astype(np.float64)
    last = np.r_[np.diff(data["next_frame"]) != 1, True]
    expected = 1e-6 * np.where(last, t, t + 0.5 * (t + 1))
    np.testing.assert_allclose(b.cost_returns, expected, rtol=1e-6)
    with pytest.raises(ValueError, match="lack the arrays excess_force_n"):
        no_cost = {k: v for k, v in data.items() if k != "excess_force_n"}
        FrameReplay.from_demos(no_cost, "state", 1, cost_key="excess_force_n")


def test_demo_buffer_rejects_inconsistent_data():
    data = _demo_arrays([3, 3])
    bad = dict(data, next_frame=data["next_frame"].copy())
    bad["next_frame"][1] = data["episode_start"][1]
    with pytest.raises(ValueError, match="reset frame"):
        FrameReplay.from_demos(bad, "pixels", stack=4)
    with pytest.raises(ValueError, match="lack"):
        FrameReplay.from_demos({k: v for k, v in data.items() if k != "actions"}, "pixels", 4)


def test_mixed_batches_keep_the_ratio_and_the_sources_apart():
    agent, _ = record(4, capacity=500, steps=300)
    demo_data = _demo_arrays([6, 6, 6])
    demo_data["frames"] = (10_000 + np.arange(len(demo_data["frames"]))).astype(np.int64)[:, None]
    demos = FrameReplay.from_demos(demo_data, "pixels", stack=4)
    sampler = MixedSampler(agent, demos, batch_size=64, demo_fraction=0.4)
    assert (sampler.n_agent, sampler.n_demo) == (38, 26)
    batch = sampler.sample(np.random.default_rng(0))
    assert batch.obs.shape[0] == 64
    assert int(batch.is_demo.sum()) == 26
    from_demo = batch.next_obs[:, -1, 0] >= 10_000
    np.testing.assert_array_equal(from_demo.numpy(), batch.is_demo.numpy())
    only_demos = MixedSampler(None, demos, batch_size=64, demo_fraction=0.4)
    assert only_demos.n_demo == 64
    no_demos = MixedSampler(agent, None, batch_size=64, demo_fraction=0.4)
    assert no_demos.n_demo == 0


def test_memory_accounting_and_the_paper_budget():
    buf = FrameReplay(1000, (80, 80), stack=4)
    assert buf.nbytes == FrameReplay.estimate_nbytes(1000, (80, 80))
    paper = FrameReplay.estimate_nbytes(50_000, (80, 80))
    naive = 50_000 * 2 * 4 * 80 * 80  # s and s' stored as stacks
    assert paper < 400e6
    assert paper < naive / 7


def test_state_dict_round_trip_gives_the_same_samples():
    buf, _ = record(4, capacity=50, steps=120)
    copy = FrameReplay(50, (1,), 4, dtype=np.int64, gamma=0.9)
    copy.load_state_dict(buf.state_dict())
    a = buf.sample(32, np.random.default_rng(5))
    b = copy.sample(32, np.random.default_rng(5))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.cost_returns.any()
    # a replay file written before costs were stored loads with no cost
    old = {k: v for k, v in buf.state_dict().items() if k != "costs"}
    copy.load_state_dict(old)
    c = copy.sample(32, np.random.default_rng(5))
    np.testing.assert_array_equal(c.returns, a.returns)
    np.testing.assert_array_equal(c.cost_returns, 0.0)


def test_add_without_an_open_episode_is_refused():
    buf = FrameReplay(10, (1,), 1, dtype=np.int64)
    with pytest.raises(RuntimeError):
        buf.add(0, 0.0, np.zeros(1), False, False)
    with pytest.raises(ValueError, match="no transition"):
        buf.sample(1, np.random.default_rng(0))


def test_sampling_a_memory_of_episode_starts_only_is_refused():
    buf = FrameReplay(10, (1,), 1, dtype=np.int64)
    buf.start_episode(np.zeros(1))  # one frame, no transition ends at it
    with pytest.raises(ValueError, match="no transition"):
        buf.sample(4, np.random.default_rng(0))
