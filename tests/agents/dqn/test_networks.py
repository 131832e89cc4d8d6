"""The small CNN and
the channels-last layout of the pixel networks; the numpy forward pass used for acting."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.dqn.networks import QEnsemble, make_network, numpy_forward


def _multiply_adds(net: torch.nn.Module, shape: tuple[int, ...]) -> int:
    """Multiply-adds of one forward pass, counted from the conv and linear layers' outputs."""
    total = 0

    def count(module, _inputs, out):
        nonlocal total
        if isinstance(module, torch.nn.Conv2d):
            per_output = module.in_channels * module.kernel_size[0] * module.kernel_size[1]
            total += out.numel() * per_output
        elif isinstance(module, torch.nn.Linear):
            total += out.numel() * module.in_features

    hooks = [m.register_forward_hook(count) for m in net.modules()]
    with torch.no_grad():
        net(torch.zeros(1, *shape, dtype=torch.uint8))
    for h in hooks:
        h.remove()
    return total


def test_small_network_is_the_2013_dqn_and_under_half_the_papers_cost():
    torch.manual_seed(0)
    net = make_network("small", (4, 80, 80), 5)
    x = torch.randint(0, 256, (2, 4, 80, 80), dtype=torch.uint8)
    with torch.no_grad():
        maps = net.features[:3](x.float() / 255.0)
        assert maps.shape == (2, 32, 8, 8)  # 80 → 19 → 8 without padding
        assert net.head[0].in_features == 2048 and net.head[0].out_features == 256
        # uint8 stacks are scaled to [0, 1] by the network itself
        torch.testing.assert_close(net(x), net(x.float() / 255.0))
    small = _multiply_adds(net, (4, 80, 80))
    paper = _multiply_adds(make_network("paper", (4, 80, 80), 5), (4, 80, 80))
    assert 2.3e6 < small < 2.7e6 and 5.5e6 < paper < 6.2e6
    assert small < 0.5 * paper


@pytest.mark.parametrize("name", ["paper", "nature", "small"])
def test_pixel_networks_run_channels_last_with_the_channels_first_values(name):
    torch.manual_seed(0)
    net = make_network(name, (4, 80, 80), 5)
    x = torch.randint(0, 256, (3, 4, 80, 80), dtype=torch.uint8)
    with torch.no_grad():
        reference = net.head(net.features(x.float() / 255.0))  # the channels-first layout
        torch.testing.assert_close(net(x), reference, rtol=1e-4, atol=1e-5)


def test_the_small_network_is_a_training_option_for_pixels_only():
    from agents.dqn.config import TrainConfig

    assert TrainConfig(network="small").network == "small"
    with pytest.raises(ValueError, match="network"):
        TrainConfig(obs_mode="state", network="small")


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"hidden_sizes": (48, 32, 16)}],
    ids=["plain", "three-layers"],
)
def test_numpy_forward_is_the_torch_forward_and_follows_the_optimizer(kwargs):
    torch.manual_seed(0)
    net = make_network("mlp", (4, 17), 5, **{"hidden_sizes": (64, 64), **kwargs})
    forward = numpy_forward(net)
    obs = torch.randn(20, 4, 17)
    want = net(obs).detach().numpy()
    got = np.stack([forward(o) for o in obs.numpy()])
    assert got.shape == (20, 5) and got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    # the weights are read through views: an optimizer step shows through without a rebuild
    opt = torch.optim.Adam(net.parameters(), lr=0.05)
    net(obs).square().mean().backward()
    opt.step()
    after = net(obs).detach().numpy()
    assert np.abs(after - want).max() > 1e-2
    np.testing.assert_allclose(
        np.stack([forward(o) for o in obs.numpy()]), after, rtol=1e-5, atol=1e-5
    )


def test_numpy_forward_of_an_ensemble_is_the_mean_and_none_for_pixel_networks():
    torch.manual_seed(1)
    members = [make_network("mlp", (4, 17), 5, hidden_sizes=(32, 32)) for _ in range(3)]
    ensemble = QEnsemble(members)
    obs = torch.randn(4, 17)
    got = numpy_forward(ensemble)(obs.numpy())
    np.testing.assert_allclose(got, ensemble(obs[None])[0].detach().numpy(), rtol=1e-5, atol=1e-6)
    assert numpy_forward(make_network("small", (4, 80, 80), 5)) is None
    assert numpy_forward(QEnsemble([members[0], make_network("small", (4, 80, 80), 5)])) is None
