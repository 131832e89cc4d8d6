from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.dqn.checkpoint import load_checkpoint, load_policy, save_checkpoint
from agents.dqn.config import preset
from agents.dqn.networks import make_network
from agents.policies import Policy
from cellsim.env import STATE_FIELDS
from cellsim.errors import CellsimError


def _save(path, obs_mode="state", fields=None):
    cfg = preset("fast", obs_mode).replace(hidden_sizes=(16, 16), stroke_memory=False)
    fields = len(STATE_FIELDS) if fields is None else fields
    shape = (cfg.stack, fields) if obs_mode == "state" else (4, 80, 80)
    torch.manual_seed(0)
    net = make_network(cfg.network, shape, 5, hidden_sizes=cfg.hidden_sizes)
    save_checkpoint(
        path,
        {
            "config": cfg.to_dict(),
            "env_spec": {"obs_mode": obs_mode, "stack": cfg.stack, "obs_shape": list(shape),
                         "n_actions": 5, "env_kwargs": cfg.env_kwargs()},
            "network": net.state_dict(),
            "counters": {"phase": "done", "updates": 3},
        },
    )  # fmt: skip
    return net, shape


def cfg_stack(obs_mode):
    return preset("fast", obs_mode).stack


@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_round_trip_gives_the_same_greedy_policy(tmp_path, obs_mode):
    path = tmp_path / "model.pt"
    net, shape = _save(path, obs_mode)
    rng = np.random.default_rng(0)
    if obs_mode == "state":
        obs = rng.normal(size=(20, *shape)).astype(np.float32)
    else:
        obs = rng.integers(0, 256, size=(20, *shape), dtype=np.uint8)
    with torch.no_grad():
        expected = net(torch.as_tensor(obs)).argmax(1).numpy()
    for source in (path, path.read_bytes()):
        policy = load_policy(source, threads=None)
        assert isinstance(policy, Policy)  # the agents.policies protocol
        assert policy.obs_mode == obs_mode and policy.stack == cfg_stack(obs_mode)
        got = np.array([policy.act(o, None) for o in obs])
        np.testing.assert_array_equal(got, expected)
    assert load_checkpoint(path)["counters"]["updates"] == 3


def test_corrupt_truncated_and_foreign_files_give_one_line_errors(tmp_path):
    good = tmp_path / "model.pt"
    _save(good)
    data = good.read_bytes()
    cases = {
        "garbage.pt": b"not a checkpoint at all",
        "truncated.pt": data[: len(data) // 2],
    }
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CellsimError, match="not a readable checkpoint") as info:
            load_policy(tmp_path / name)
        assert "\n" not in str(info.value)
    torch.save({"format": "something-else"}, tmp_path / "foreign.pt")
    with pytest.raises(CellsimError, match="not a cellsim DQN checkpoint"):
        load_policy(tmp_path / "foreign.pt")
    with pytest.raises(CellsimError, match="not found"):
        load_policy(tmp_path / "missing.pt")


def test_mismatched_weights_are_reported(tmp_path):
    path = tmp_path / "model.pt"
    _save(path)
    ckpt = load_checkpoint(path)
    ckpt["config"]["hidden_sizes"] = [32, 32]  # the stored weights are 16 wide
    save_checkpoint(path, ckpt)
    with pytest.raises(CellsimError, match="does not match"):
        load_policy(path)


def test_checkpoint_of_an_older_state_vector_is_refused_in_one_line(tmp_path):
    import cellsim
    from agents.evaluate import run_episode

    path = tmp_path / "old.pt"
    _save(path, fields=12)  # before edge_margin
    policy = load_policy(path)
    env = cellsim.make_env(obs_mode="state", stack=policy.stack)
    with pytest.raises(CellsimError, match=r"shape \(4, 12\), the env gives \(4, 13\)"):
        run_episode(policy, env, seed=0)


def test_save_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "model.pt"
    _save(path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        _save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model.pt"]


def test_epsilon_greedy_evaluation_is_seeded_and_bounded(tmp_path):
    path = tmp_path / "model.pt"
    net, shape = _save(path)
    obs = np.random.default_rng(1).normal(size=(400, *shape)).astype(np.float32)
    with torch.no_grad():
        greedy = net(torch.as_tensor(obs)).argmax(1).numpy()

    def play(epsilon, seed):
        policy = load_policy(path, threads=None, epsilon=epsilon)
        policy.reset(np.random.default_rng(seed))
        return np.array([policy.act(o) for o in obs])

    np.testing.assert_array_equal(play(0.0, 5), greedy)
    a, b = play(0.25, 5), play(0.25, 5)
    np.testing.assert_array_equal(a, b)  # the random actions come from the episode's rng
    off = np.mean(a != greedy)  # a random action differs from the greedy one 4 times in 5
    assert 0.1 < off < 0.3
    assert set(play(1.0, 6)) == {0, 1, 2, 3, 4}
    with pytest.raises(CellsimError, match=r"^epsilon = 1.5 must be in \[0, 1\]$"):
        load_policy(path, epsilon=1.5)


class _Prefers(torch.nn.Module):
    """A 'network' whose Q-values are always the same: the highest for ``action``."""

    def __init__(self, action: int) -> None:
        super().__init__()
        self.q = torch.zeros(5)
        self.q[action] = 1.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.q.expand(x.shape[0], 5)


@pytest.mark.parametrize("guard", [True, "observed"])
def test_field_guard_never_leaves_the_field_of_view(guard):
    import cellsim
    from agents.dqn.checkpoint import DQNPolicy
    from cellsim.task import FIELD_OF_VIEW_UM

    x1 = FIELD_OF_VIEW_UM[2]
    env = cellsim.make_env(obs_mode="state", stack=1)
    obs, _ = env.reset(seed=0, options={"pipette_tip_um": (x1 - 3.0, 0.0)})
    free = DQNPolicy(_Prefers(4), "state", 1, threads=None)  # always "right"
    guarded = DQNPolicy(_Prefers(4), "state", 1, threads=None, field_guard=guard)
    # a state policy observes its tip exactly: the observed guard needs no margin
    assert guarded.field_guard == ("env" if guard is True else guard)
    assert guarded.guard_margin_um == 0.0
    for _ in range(3):
        assert guarded.act(obs, env.unwrapped) == free.act(obs) == 4  # inside: the network's
        obs, *_ = env.step(4)
    assert env.unwrapped.world.tip_um[0] == pytest.approx(x1)  # at the edge now
    assert free.act(obs) == 4  # would fail the episode
    assert guarded.act(obs, env.unwrapped) != 4
    randomly = DQNPolicy(_Prefers(4), "state", 1, threads=None, epsilon=1.0, field_guard=True)
    randomly.reset(np.random.default_rng(0))
    for _ in range(200):  # random moves along the edge never cross it
        obs, _, terminated, _, info = env.step(randomly.act(obs, env.unwrapped))
        assert not info["out_of_sight"]
        if terminated:
            break
    if guard is True:
        with pytest.raises(ValueError, match="field_guard needs the env"):
            guarded.act(obs)
    else:  # reads the tip from the observation alone
        assert guarded.act(obs) != 4


def test_guard_margin_keeps_the_tip_that_far_from_every_edge():
    from agents.dqn.checkpoint import DQNPolicy, edge_distances_um
    from cellsim.task import ACTION_NAMES, FIELD_OF_VIEW_UM

    x0, y0, x1, y1 = FIELD_OF_VIEW_UM
    policy = DQNPolicy(_Prefers(0), "state", 1, threads=None, field_guard="env",
                       guard_margin_um=3.0)  # fmt: skip

    def allowed(x, y):
        return {
            n
            for n, ok in zip(ACTION_NAMES, policy._allowed(edge_distances_um((x, y))), strict=True)
            if ok
        }

    every = set(ACTION_NAMES)
    assert allowed(0.0, 0.0) == every
    assert allowed(x1 - 4.0, 0.0) == every  # lands exactly on the margin
    assert allowed(x1 - 3.5, 0.0) == every - {"right"}
    assert allowed(x0 + 3.5, y1 - 3.5) == every - {"left", "up"}
    assert allowed(x1 - 1.0, y0 + 1.0) == every - {"right", "down"}  # inside it: back out only
    assert allowed(x1 + 2.0, 0.0) == every - {"right"}  # an estimate past the edge: back in


def test_observed_edge_distances_take_the_margin_field_for_the_edges_near_the_tip():
    from agents.dqn.checkpoint import EDGE_AMBIGUITY_UM, edge_distances_um
    from agents.dqn.checkpoint import observed_edge_distances_um as observed
    from cellsim.task import FIELD_OF_VIEW_UM

    names = [f[0] for f in STATE_FIELDS]
    assert names.index("tip_x") == 0 and names.index("tip_y") == 1
    edge = names.index("edge_margin")
    x0, y0, x1, y1 = FIELD_OF_VIEW_UM

    def vector(x, y, margin_um):
        v = np.zeros(len(STATE_FIELDS), np.float32)
        v[0], v[1], v[edge] = x / 100.0, y / 100.0, margin_um / 10.0
        return v

    # exact state vectors: the same as the true distances
    assert observed(vector(x1 - 4.0, 20.0, 4.0)) == pytest.approx(
        edge_distances_um((x1 - 4.0, 20.0)), abs=1e-4
    )
    # the position says 12 µm from the right edge, the margin 1.5 µm: the margin wins there
    left, right, bottom, top = observed(vector(x1 - 12.0, 20.0, 1.5))
    assert right == pytest.approx(1.5)
    assert (left, bottom, top) == pytest.approx((x1 - 12.0 - x0, 20.0 - y0, y1 - 20.0), abs=1e-3)
    # near a corner both edges the position puts near get the margin's distance
    d = observed(vector(x0 + 5.0, y1 - 5.0 - EDGE_AMBIGUITY_UM / 2, 3.0))
    assert (d[0], d[3]) == pytest.approx((3.0, 3.0)) and d[1] > 300 and d[2] > 300
    # a stack: the newest vector counts
    stack = np.stack([vector(0.0, 0.0, 50.0), vector(x1 - 1.0, 0.0, 1.0)])
    assert observed(stack)[1] == pytest.approx(1.0)


def test_observed_guard_falls_back_on_the_newest_estimate_where_no_pipette_is_seen():
    from agents.dqn.checkpoint import OBSERVED_GUARD_MARGIN_UM, DQNPolicy, observed_tip_um
    from agents.dqn.estimator import OBS_FIELDS, StateEstimator
    from cellsim.task import FIELD_OF_VIEW_UM

    assert list(OBS_FIELDS[: len(STATE_FIELDS)]) == [f[0] for f in STATE_FIELDS]
    x1 = FIELD_OF_VIEW_UM[2]
    edge = OBS_FIELDS.index("edge_margin")
    stack = np.zeros((4, len(OBS_FIELDS)), np.float32)
    stack[:, 0], stack[:, edge] = 0.5, 5.0
    stack[-1, :2] = ((x1 - 1.5) / 100.0, 0.2)  # the newest estimate: 1.5 µm from the edge
    stack[-1, edge] = 0.15
    assert observed_tip_um(stack) == pytest.approx((x1 - 1.5, 20.0), abs=1e-4)
    assert observed_tip_um(stack[0]) == pytest.approx((50.0, 0.0))
    policy = DQNPolicy(_Prefers(4), "pixels", 4, threads=None, field_guard="observed",
                       estimator=StateEstimator(4))  # fmt: skip
    assert policy.guard_margin_um == OBSERVED_GUARD_MARGIN_UM > 0.5
    policy._estimated = lambda frames: stack  # what the estimator reads from these frames
    frames = np.zeros((4, 80, 80), np.uint8)  # no pipette to read the tip from
    assert policy.act(frames) != 4  # right would end within the margin
    assert policy.last_input is stack
    stack[-1, 0], stack[-1, edge] = 0.0, 5.0
    assert policy.act(frames) == 4  # in the middle the network's own choice


@pytest.mark.parametrize("from_edge_um", [0.7, 1.2, 3.2, 8.0])
def test_observed_guard_of_a_pixel_policy_reads_the_tip_from_the_frame(from_edge_um):
    from agents.dqn.checkpoint import DQNPolicy
    from agents.dqn.estimator import OBS_FIELDS, StateEstimator
    from cellsim.params import SimParams
    from cellsim.render import FrameRenderer
    from cellsim.task import FIELD_OF_VIEW_UM
    from cellsim.world import World, WorldState

    x1 = FIELD_OF_VIEW_UM[2]
    tip = (x1 - from_edge_um, -40.3)
    frame = FrameRenderer().abstract_frame(World.from_state(WorldState(SimParams(), tip, 0, 0, 0)))
    middle = np.zeros((4, len(OBS_FIELDS)), np.float32)
    middle[:, OBS_FIELDS.index("edge_margin")] = 5.0  # the estimates: far from every edge
    policy = DQNPolicy(_Prefers(4), "pixels", 4, threads=None, field_guard="observed",
                       estimator=StateEstimator(4))  # fmt: skip
    policy._estimated = lambda frames: middle
    moves_right = policy.act(np.stack([frame] * 4)) == 4
    # right is masked where it would end within the 1.5 µm margin by the frame's reading
    # (within 0.5 µm here), whatever the estimates say
    assert moves_right == (from_edge_um > 3.0)


def test_bad_field_guards_are_refused_in_one_line(tmp_path):
    from agents.dqn.checkpoint import DQNPolicy

    with pytest.raises(ValueError, match="must be one of"):
        DQNPolicy(_Prefers(0), "state", 1, threads=None, field_guard="sometimes")
    with pytest.raises(ValueError, match="needs a policy that observes the tip"):
        DQNPolicy(_Prefers(0), "pixels", 4, threads=None, field_guard="observed")
    _save(tmp_path / "model.pt")
    with pytest.raises(CellsimError, match=r"guard_margin_um = -1\.0 must be in \[0, 50\]"):
        load_policy(tmp_path / "model.pt", field_guard="env", guard_margin_um=-1.0)
