"""Losses on hand-made batches: margin loss, n-step and double-DQN targets, terminal handling."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from agents.dqn.buffers import TensorBatch
from agents.dqn.losses import dqn_loss, large_margin_loss, n_step_return, td_target


def test_large_margin_loss_values():
    q = torch.tensor([[1.0, 2.0, 0.5, 0.0, 0.0], [3.0, 2.0, 0.0, 0.0, 0.0], [0.0, 9.0, 0, 0, 0]])
    actions = torch.tensor([0, 0, 0])
    is_demo = torch.tensor([True, True, False])
    # row 0: max(1 + 0, 2 + 0.8, 0.5 + 0.8, 0.8, 0.8) - 1 = 1.8; row 1: max(3, 2.8) - 3 = 0
    # row 2 is not a demonstration and does not count
    loss = large_margin_loss(q, actions, is_demo, margin=0.8)
    assert loss.item() == pytest.approx((1.8 + 0.0) / 2)
    assert large_margin_loss(q, actions, torch.zeros(3, dtype=torch.bool)).item() == 0.0


def test_n_step_return():
    r = torch.tensor([[1.0, 1.0, 1.0], [2.0, 0.0, 4.0]])
    torch.testing.assert_close(n_step_return(r, 0.5), torch.tensor([1.75, 3.0]))


def test_double_dqn_target_uses_the_online_argmax():
    returns = torch.tensor([0.5, 0.5])
    discounts = torch.tensor([0.9, 0.0])  # the second transition terminated
    next_target = torch.tensor([[1.0, 5.0], [1.0, 5.0]])
    next_online = torch.tensor([[3.0, 0.0], [3.0, 0.0]])
    dqn = td_target(returns, discounts, next_target)
    double = td_target(returns, discounts, next_target, next_online)
    torch.testing.assert_close(dqn, torch.tensor([0.5 + 0.9 * 5.0, 0.5]))
    torch.testing.assert_close(double, torch.tensor([0.5 + 0.9 * 1.0, 0.5]))


class Table(nn.Module):
    """A Q-'network' that looks its values up by the observation's first entry."""

    def __init__(self, table):
        super().__init__()
        self.table = nn.Parameter(torch.tensor(table))

    def forward(self, obs):
        return self.table[obs[:, 0].long()]


def _batch(**kw):
    base = {
        "obs": torch.tensor([[0], [1]]),
        "actions": torch.tensor([1, 0]),
        "rewards": torch.tensor([1.0, -1.0]),
        "returns": torch.tensor([1.0, -1.0]),
        "next_obs": torch.tensor([[2], [3]]),
        "discounts": torch.tensor([0.5, 0.0]),
        "is_demo": torch.tensor([True, False]),
        "cost_returns": torch.zeros(2),
    }
    base.update(kw)
    return TensorBatch(**base)


def test_dqn_loss_huber_and_margin_terms():
    table = [[0.0, 2.0], [1.0, 0.0], [4.0, 6.0], [100.0, 100.0]]
    online = Table(table)
    target = Table([[0.0, 0.0], [0.0, 0.0], [2.0, 8.0], [50.0, 50.0]])
    terms = dqn_loss(online, target, _batch(), double_dqn=False, huber_delta=1.0, margin_weight=0.0)
    # y0 = 1 + 0.5 * max(2, 8) = 5 (Q = 2, |err| = 3 -> 2.5); y1 = -1 (terminated; Q = 1 -> 1.5)
    assert terms.td.item() == pytest.approx((2.5 + 1.5) / 2)
    assert terms.margin.item() == 0.0
    double = dqn_loss(online, target, _batch(), double_dqn=True, margin_weight=2.0)
    # online argmax at s'=2 is action 1 -> same y0 = 5; the margin term of row 0 (demo, a=1):
    # max(0 + 0.8, 2 + 0) - 2 = 0
    assert double.td.item() == pytest.approx(2.0)
    assert double.total.item() == pytest.approx(2.0)
    online.table.data[0] = torch.tensor([3.0, 2.0])  # now the expert's action is not the best
    m = dqn_loss(online, target, _batch(), margin_weight=2.0)
    assert m.margin.item() == pytest.approx(3.8 - 2.0)
    assert m.total.item() == pytest.approx(m.td.item() + 2.0 * 1.8)


def test_loss_gradient_flows_only_into_the_online_network():
    online = Table([[0.0, 2.0], [1.0, 0.0], [4.0, 6.0], [1.0, 1.0]])
    target = Table([[0.0, 0.0], [0.0, 0.0], [2.0, 8.0], [5.0, 5.0]])
    dqn_loss(online, target, _batch()).total.backward()
    assert online.table.grad is not None and online.table.grad.abs().sum() > 0
    assert target.table.grad is None
    # only Q(s, a) of the taken actions get a TD gradient
    assert online.table.grad[0, 0] == 0 and online.table.grad[0, 1] != 0


def test_advantage_learning_lowers_the_target_by_alpha_times_the_action_gap():
    online = Table([[0.0, 2.0], [1.0, 0.0], [4.0, 6.0], [100.0, 100.0]])
    # target at s: row 0 gap max(3, 1) - Q(0, a=1) = 2, row 1 (a=0 is greedy) gap 0
    target = Table([[3.0, 1.0], [2.0, -1.0], [2.0, 8.0], [50.0, 50.0]])
    plain = dqn_loss(online, target, _batch())
    al = dqn_loss(online, target, _batch(), advantage_alpha=0.5)
    # y0 = 1 + 0.5 * 8 - 0.5 * 2 = 4 (Q = 2, |err| = 2 -> 1.5); y1 = -1 - 0 (Q = 1 -> 1.5)
    assert plain.td.item() == pytest.approx((2.5 + 1.5) / 2)
    assert al.td.item() == pytest.approx((1.5 + 1.5) / 2)
