"""The MLP's optional differences of stacked state vectors; the dueling head."""

from __future__ import annotations

import pytest
import torch

from agents.dqn.networks import DuelingHead, MLPQNetwork, make_network


def test_stack_differences_are_fed_scaled_and_only_when_asked():
    torch.manual_seed(0)
    with_d = make_network("mlp", (4, 12), 5, hidden_sizes=(32,), delta_scale=50.0)
    plain = make_network("mlp", (4, 12), 5, hidden_sizes=(32,))
    assert with_d.net[1].in_features == 4 * 12 + 3 * 12
    assert plain.net[1].in_features == 4 * 12
    # the same parameter names as before the option existed (older checkpoints load)
    assert list(plain.state_dict()) == ["net.1.weight", "net.1.bias", "net.3.weight", "net.3.bias"]
    with torch.no_grad():
        plain.net[1].weight.copy_(with_d.net[1].weight[:, :48])
        plain.net[1].bias.copy_(with_d.net[1].bias)
        plain.net[3].load_state_dict(with_d.net[3].state_dict())
    still = torch.randn(1, 12).repeat(3, 4, 1)  # nothing changes between stacked vectors
    torch.testing.assert_close(with_d(still), plain(still))
    moving = torch.randn(3, 4, 12)
    d = (moving[:, 1:] - moving[:, :-1]).flatten(1) * 50.0
    pre = moving.flatten(1) @ with_d.net[1].weight[:, :48].T + d @ with_d.net[1].weight[:, 48:].T
    expected = with_d.net[3](torch.relu(pre + with_d.net[1].bias))
    torch.testing.assert_close(with_d(moving), expected)
    # one unstacked vector has no differences: the option is ignored
    assert MLPQNetwork((12,), 5, (8,), delta_scale=50.0).net[1].in_features == 12


@pytest.mark.parametrize("name, shape", [("mlp", (4, 13)), ("paper", (4, 80, 80))])
def test_dueling_head_averages_its_advantages_into_the_state_value(name, shape):
    torch.manual_seed(0)
    net = make_network(name, shape, 5, hidden_sizes=(16,), dueling=True)
    head = net.net[-1] if name == "mlp" else net.head
    assert isinstance(head, DuelingHead)
    obs = torch.rand(3, *shape)  # (float frames are taken as already scaled)
    q = net(obs)
    features = net.net[:-1](obs.float()) if name == "mlp" else net.features(obs)
    # the mean over the actions is V(s): the advantages are centred
    torch.testing.assert_close(q.mean(1, keepdim=True), head.value(features))
    with torch.no_grad():
        head.value.bias.add_(7.0) if name == "mlp" else head.value[-1].bias.add_(7.0)
    torch.testing.assert_close(net(obs), q + 7.0)  # the value shifts every action alike
    # without the option the layers and their names are the single-stream ones
    assert not any(
        "value" in k for k in make_network(name, shape, 5, hidden_sizes=(16,)).state_dict()
    )
