"""Q-networks by name: the paper's Fig. 4 CNN, the Nature-DQN CNN, a small CNN and an MLP.

Every network maps a batch of observations to one Q-value per action (no activation on the
output). Pixel networks take the raw ``uint8`` stack ``(B, stack, 80, 80)`` and scale it to
[0, 1] themselves, so that replay memories keep ``uint8`` and the conversion to float happens on
the sampled batch only. The MLP flattens ``(B, stack, D)`` or ``(B, D)`` state vectors.

Networks are built by name through :data:`NETWORKS` / :func:`make_network`, so a configuration
file says ``network = "paper"`` rather than importing a class.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import torch
from torch import nn

__all__ = [
    "NETWORKS",
    "MLPQNetwork",
    "NatureQNetwork",
    "PaperQNetwork",
    "QEnsemble",
    "SmallQNetwork",
    "make_network",
    "numpy_forward",
]


def _conv_out(module: nn.Module, obs_shape: Sequence[int]) -> int:
    with torch.no_grad():
        return int(module(torch.zeros(1, *obs_shape)).numel())


class _FrameQNetwork(nn.Module):
    """Common part of the CNNs: a 512-unit head on ``self.features`` and the uint8 scaling."""

    features: nn.Sequential

    def _add_head(self, obs_shape: Sequence[int], n_actions: int, width: int = 512) -> None:
        n_features = _conv_out(self.features, obs_shape)
        self.head = nn.Sequential(
            nn.Linear(n_features, width), nn.ReLU(), nn.Linear(width, n_actions)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values ``(B, n_actions)`` of a ``uint8`` or float batch ``(B, stack, H, W)``."""
        x = obs.float() / 255.0 if obs.dtype == torch.uint8 else obs
        # channels-last frames: on one CPU thread the Fig. 4 network's update is 1.5-1.7× faster
        # on them (BENCHMARKS.md), the values the same up to rounding
        return self.head(self.features(x.contiguous(memory_format=torch.channels_last)))


class PaperQNetwork(_FrameQNetwork):
    """The Q-network of the paper's Fig. 4 (the classic 80×80×4 DQN).

    conv 8×8 stride 4, 32 channels → max-pool 2×2 → conv 4×4 stride 2, 64 → conv 3×3 stride 1,
    64 → fully connected 512 → one Q-value per action, with a ReLU after every layer but the last.
    Convolutions use "same" padding as in the classic TensorFlow implementation of this network,
    so an 80×80 input gives 20×20 → 10×10 → 5×5 → 5×5 feature maps (1600 features before the
    fully connected layer); without padding the last map would be 1×1.

    Parameters
    ----------
    obs_shape : sequence of int
        ``(stack, height, width)``; the paper's is ``(4, 80, 80)``.
    n_actions : int
        Number of discrete actions (5).
    """

    def __init__(self, obs_shape: Sequence[int], n_actions: int) -> None:
        super().__init__()
        channels = int(obs_shape[0])
        self.features = nn.Sequential(
            nn.Conv2d(channels, 32, kernel_size=8, stride=4, padding=2),
            nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(32, 64, kernel_size=4, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1, padding=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self._add_head(obs_shape, n_actions)


class NatureQNetwork(_FrameQNetwork):
    """The Nature-DQN CNN (Mnih et al. 2015) on the stacked frames.

    conv 8×8 stride 4, 32 → conv 4×4 stride 2, 64 → conv 3×3 stride 1, 64 → 512 → actions, ReLU
    after every hidden layer, no padding (80×80 gives 19×19 → 8×8 → 6×6, 2304 features).

    Parameters
    ----------
    obs_shape : sequence of int
        ``(stack, height, width)``.
    n_actions : int
        Number of discrete actions.
    """

    def __init__(self, obs_shape: Sequence[int], n_actions: int) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(int(obs_shape[0]), 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self._add_head(obs_shape, n_actions)


class SmallQNetwork(_FrameQNetwork):
    """The first DQN's CNN (Mnih et al. 2013, "Playing Atari with deep RL"): a cheaper update.

    conv 8×8 stride 4, 16 channels → conv 4×4 stride 2, 32 → fully connected 256 → actions,
    ReLU after every hidden layer, no padding (80×80 gives 19×19 → 8×8, 2048 features). About
    2.5 M multiply-adds per frame stack against the Fig. 4 network's 5.8 M: on a CPU, where the
    pixel update is compute-bound, it does about 1.5× the updates in the same time (not the
    2.3× of the arithmetic: the smaller layers use the CPU less well).

    Parameters
    ----------
    obs_shape : sequence of int
        ``(stack, height, width)``.
    n_actions : int
        Number of discrete actions.
    """

    def __init__(self, obs_shape: Sequence[int], n_actions: int) -> None:
        super().__init__()
        self.features = nn.Sequential(
            nn.Conv2d(int(obs_shape[0]), 16, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(16, 32, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Flatten(),
        )
        self._add_head(obs_shape, n_actions, width=256)


class MLPQNetwork(nn.Module):
    """A multilayer perceptron on (stacked) state vectors, for ``obs_mode="state"``.

    Parameters
    ----------
    obs_shape : sequence of int
        ``(D,)`` or ``(stack, D)``; the input is flattened.
    n_actions : int
        Number of discrete actions.
    hidden_sizes : sequence of int, default (256, 256)
        Widths of the hidden layers, each followed by a ReLU.
    """

    def __init__(
        self,
        obs_shape: Sequence[int],
        n_actions: int,
        hidden_sizes: Sequence[int] = (256, 256),
    ) -> None:
        super().__init__()
        width = math.prod(int(s) for s in obs_shape)
        layers: list[nn.Module] = [nn.Flatten()]  # (a no-op on flat input; keeps the keys)
        for h in hidden_sizes:
            layers += [nn.Linear(width, int(h)), nn.ReLU()]
            width = int(h)
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values ``(B, n_actions)`` of a float batch ``(B, *obs_shape)``."""
        return self.net(obs.float().flatten(1))


def _numpy_layers(module: nn.Module) -> Callable[[np.ndarray], np.ndarray] | None:
    """``x ↦ module(x)`` in numpy on live views of the weights, for Linear/ReLU stacks only."""
    if isinstance(module, nn.Linear):
        # views, not copies: the optimizer's in-place steps show through
        w = module.weight.detach().numpy().T
        b = None if module.bias is None else module.bias.detach().numpy()
        return (lambda x: x @ w) if b is None else (lambda x: x @ w + b)
    if isinstance(module, nn.ReLU):
        return lambda x: np.maximum(x, np.float32(0.0))
    if isinstance(module, nn.Flatten):
        return lambda x: x.reshape(len(x), -1)
    if isinstance(module, nn.Sequential):
        steps = [_numpy_layers(m) for m in module]
        if any(f is None for f in steps):
            return None

        def run(x: np.ndarray) -> np.ndarray:
            for f in steps:
                x = f(x)
            return x

        return run
    return None


def numpy_forward(net: nn.Module) -> Callable[[np.ndarray], np.ndarray] | None:
    """The Q-values of one observation computed with numpy, for the networks that allow it.

    A state observation is a few dozen numbers: one forward pass of the MLP is ≈ 85,000
    multiply-adds, which numpy does in ≈ 20 µs where torch's per-module overhead makes it
    ≈ 80 µs (``benchmarks/dqn_training.py``, Part 1c). Acting and greedy evaluations run one
    observation at a time, so this is what they use. The function reads the network's
    parameters through numpy views: updates of the network done in place (optimizer steps,
    ``load_state_dict``) show through at once.

    Parameters
    ----------
    net : torch.nn.Module
        An :class:`MLPQNetwork` or a :class:`QEnsemble` of them.

    Returns
    -------
    callable or None
        ``f(obs) -> q`` mapping one observation (``float32`` array of the network's
        observation shape) to its ``(n_actions,)`` Q-values, equal to the torch forward pass
        up to float32 rounding; None for any other network (the pixel CNNs), which must then
        be run by torch.
    """
    if isinstance(net, QEnsemble):
        members = [numpy_forward(m) for m in net.members]
        if any(f is None for f in members):
            return None
        scale = np.float32(1.0 / len(members))
        return lambda obs: sum(f(obs) for f in members) * scale
    if not isinstance(net, MLPQNetwork):
        return None
    body = _numpy_layers(net.net)
    if body is None:
        return None

    def forward(obs: np.ndarray) -> np.ndarray:
        return body(np.asarray(obs, dtype=np.float32).reshape(1, -1))[0]

    return forward


NETWORKS: dict[str, Callable[..., nn.Module]] = {
    "paper": lambda obs_shape, n_actions, **_: PaperQNetwork(obs_shape, n_actions),
    "nature": lambda obs_shape, n_actions, **_: NatureQNetwork(obs_shape, n_actions),
    "small": lambda obs_shape, n_actions, **_: SmallQNetwork(obs_shape, n_actions),
    "mlp": MLPQNetwork,
}
"""Network builders by name: ``paper`` (Fig. 4), ``nature`` (Nature DQN), ``small`` (the 2013
DQN) and ``mlp`` (state)."""

PIXEL_NETWORKS = frozenset({"paper", "nature", "small"})
"""Names of the networks that read image stacks."""


class QEnsemble(nn.Module):
    """Mean of the Q-values of several networks of one architecture (a snapshot ensemble).

    Networks saved at different times of one run err differently; the greedy policy of their
    mean falls into fewer of the loops a single network's small value errors cause (Huang et
    al. 2017, "Snapshot ensembles").

    Parameters
    ----------
    members : sequence of torch.nn.Module
        The networks, each mapping a batch of observations to ``(B, n_actions)``.
    """

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        if not members:
            raise ValueError("QEnsemble needs at least one network")
        self.members = nn.ModuleList(members)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, n_actions)``: the members' Q-values averaged."""
        return torch.stack([m(obs) for m in self.members]).mean(dim=0)


def make_network(
    name: str,
    obs_shape: Sequence[int],
    n_actions: int,
    hidden_sizes: Sequence[int] = (256, 256),
) -> nn.Module:
    """Build a Q-network by name.

    Parameters
    ----------
    name : {"paper", "nature", "small", "mlp"}
        Architecture.
    obs_shape : sequence of int
        Shape of one observation (without the batch axis).
    n_actions : int
        Number of actions.
    hidden_sizes : sequence of int, default (256, 256)
        Hidden widths of the MLP (ignored by the CNNs).

    Returns
    -------
    torch.nn.Module
        The network, on the CPU, in training mode.

    Raises
    ------
    ValueError
        For an unknown name, or a pixel network given a non-image observation.
    """
    if name not in NETWORKS:
        raise ValueError(f"network = {name!r}: expected one of {', '.join(sorted(NETWORKS))}")
    if name in PIXEL_NETWORKS and len(obs_shape) != 3:
        raise ValueError(
            f"network = {name!r} needs image stacks (stack, H, W), got observation shape "
            f"{tuple(obs_shape)}: use network = 'mlp' for obs_mode = 'state'"
        )
    shape = tuple(int(s) for s in obs_shape)
    return NETWORKS[name](shape, int(n_actions), hidden_sizes=hidden_sizes)
