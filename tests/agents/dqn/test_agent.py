"""The DQN agent: ε-greedy acting, one update, the target network's sync, its state."""

from __future__ import annotations

import numpy as np
import torch

from agents.dqn.agent import DQNAgent
from agents.dqn.buffers import TensorBatch
from agents.dqn.config import preset


def _batch(n=32, d=6):
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(n, d, generator=g)
    return TensorBatch(obs, torch.randint(0, 5, (n,), generator=g), torch.zeros(n),
                       torch.randn(n, generator=g), torch.randn(n, d, generator=g),
                       torch.full((n,), 0.9), torch.zeros(n, dtype=torch.bool),
                       torch.zeros(n))  # fmt: skip


def _same(a, b):
    return all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


def test_act_is_greedy_at_epsilon_0_and_uniform_at_1():
    torch.manual_seed(0)
    agent = DQNAgent("mlp", (6,), 5, preset("paper", "state").replace(hidden_sizes=(8,)))
    obs = np.ones(6, np.float32)
    greedy = int(agent.online(torch.as_tensor(obs)[None]).argmax())
    rng = np.random.default_rng(0)
    assert {agent.act(obs, 0.0, rng) for _ in range(20)} == {greedy}
    assert len({agent.act(obs, 1.0, rng) for _ in range(200)}) == 5


def test_updates_lower_the_loss_and_sync_the_target_on_schedule():
    torch.manual_seed(0)
    cfg = preset("paper", "state").replace(hidden_sizes=(16,), learning_rate=1e-2,
                                           target_update_interval=10)  # fmt: skip
    agent = DQNAgent("mlp", (6,), 5, cfg)
    batch = _batch()
    first = agent.train_step(batch, 0.0)
    for _ in range(8):
        agent.train_step(batch, 0.0)
    assert not _same(agent.online, agent.target) and agent.updates == 9
    last = agent.train_step(batch, 0.0)  # the 10th: the target becomes the online network
    assert last.td < first.td
    assert _same(agent.online, agent.target)
    clone = DQNAgent("mlp", (6,), 5, cfg)
    clone.load_state_dict(agent.state_dict(), agent.updates)
    assert clone.updates == 10
    assert _same(agent.online, clone.online)
