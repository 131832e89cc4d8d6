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


def _save(path, obs_mode="state", fields=None, dueling=False):
    cfg = preset("fast", obs_mode).replace(
        hidden_sizes=(16, 16), dueling=dueling, stroke_memory=False
    )
    fields = len(STATE_FIELDS) if fields is None else fields
    shape = (cfg.stack, fields) if obs_mode == "state" else (4, 80, 80)
    torch.manual_seed(0)
    net = make_network(cfg.network, shape, 5, hidden_sizes=cfg.hidden_sizes, dueling=dueling)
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


@pytest.mark.parametrize(
    "obs_mode, dueling", [("state", False), ("pixels", False), ("state", True)]
)
def test_round_trip_gives_the_same_greedy_policy(tmp_path, obs_mode, dueling):
    path = tmp_path / "model.pt"
    net, shape = _save(path, obs_mode, dueling=dueling)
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


def test_field_guard_never_leaves_the_field_of_view():
    import cellsim
    from agents.dqn.checkpoint import DQNPolicy
    from cellsim.task import FIELD_OF_VIEW_UM

    x1 = FIELD_OF_VIEW_UM[2]
    env = cellsim.make_env(obs_mode="state", stack=1)
    obs, _ = env.reset(seed=0, options={"pipette_tip_um": (x1 - 3.0, 0.0)})
    free = DQNPolicy(_Prefers(4), "state", 1, threads=None)  # always "right"
    guarded = DQNPolicy(_Prefers(4), "state", 1, threads=None, field_guard=True)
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
    with pytest.raises(ValueError, match="field_guard needs the env"):
        guarded.act(obs)
