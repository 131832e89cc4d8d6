"""The DQN agent: online and target Q-networks, Adam, ε-greedy acting and one update.

The training is CleanRL-style: :func:`agents.dqn.train.train` is a short script that reads top
to bottom, and this object is what it trains. ``train_step`` is one gradient step of
:func:`agents.dqn.losses.dqn_loss` on a sampled batch; the target network is copied from the
online one every ``target_update_interval`` updates.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from agents.dqn.buffers import TensorBatch
from agents.dqn.losses import dqn_loss
from agents.dqn.networks import make_network, numpy_forward

__all__ = ["DQNAgent", "UpdateStats"]


class UpdateStats(NamedTuple):
    """What one update measured: total loss, TD loss, margin loss, mean Q, gradient norm."""

    loss: float
    td: float
    margin: float
    q: float
    grad: float


class DQNAgent:
    """Online and target Q-networks with their optimiser.

    Parameters
    ----------
    network : str
        Architecture (:func:`agents.dqn.networks.make_network`).
    obs_shape : sequence of int
        The Q-network's input shape.
    n_actions : int
        Number of actions.
    cfg : agents.dqn.config.TrainConfig
        The loss and optimiser settings (``hidden_sizes``, ``learning_rate``, ``double_dqn``,
        ``margin_weight``, ``advantage_alpha``, ``max_grad_norm``, ``target_update_interval``).
    """

    def __init__(self, network: str, obs_shape: Sequence[int], n_actions: int, cfg: Any) -> None:
        self.cfg = cfg
        self.n_actions = int(n_actions)
        self.online = make_network(network, obs_shape, n_actions, hidden_sizes=cfg.hidden_sizes)
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        # fused Adam: one kernel for all parameters (≈ 1/3 less time per MLP update on the CPU)
        self.optimizer = torch.optim.Adam(
            self.online.parameters(), lr=cfg.learning_rate, fused=True
        )
        self.updates = 0
        self._numpy = numpy_forward(self.online)  # None for the pixel CNNs: torch acts for them

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
        """ε-greedy: with probability ``epsilon`` a uniform action, else the greedy one."""
        if rng.random() < epsilon:
            return int(rng.integers(self.n_actions))
        if self._numpy is not None:
            return int(np.argmax(self._numpy(obs)))
        with torch.inference_mode():
            return int(self.online(torch.as_tensor(obs).unsqueeze(0)).argmax())

    def set_learning_rate(self, lr: float) -> None:
        """Adam's rate from now on."""
        for group in self.optimizer.param_groups:
            group["lr"] = lr

    def train_step(self, batch: TensorBatch, margin_weight: float) -> UpdateStats:
        """One gradient step on ``batch``; syncs the target network when it is due."""
        cfg = self.cfg
        terms = dqn_loss(
            self.online,
            self.target,
            batch,
            cfg.double_dqn,
            margin_weight=margin_weight,
            advantage_alpha=cfg.advantage_alpha,
        )
        self.optimizer.zero_grad(set_to_none=True)
        terms.total.backward()
        grad = math.nan
        if cfg.max_grad_norm > 0:
            grad = float(
                torch.nn.utils.clip_grad_norm_(self.online.parameters(), cfg.max_grad_norm)
            )
        self.optimizer.step()
        self.updates += 1
        if self.updates % cfg.target_update_interval == 0:
            self.sync_target()
        # one tensor → list conversion instead of four .item() calls per update
        with torch.no_grad():
            values = torch.stack((terms.total, terms.td, terms.margin, terms.q_mean)).tolist()
        return UpdateStats(*values, grad)

    def sync_target(self) -> None:
        """Copy the online network's weights into the target network."""
        self.target.load_state_dict(self.online.state_dict())

    @property
    def policy_net(self) -> nn.Module:
        """The network the greedy policy acts with (the online one)."""
        return self.online

    def state_dict(self) -> dict[str, Any]:
        """Networks and optimiser, for a checkpoint."""
        return {
            "network": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any], updates: int) -> None:
        """Restore :meth:`state_dict`; ``updates`` is the run's update count so far."""
        self.online.load_state_dict(state["network"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.updates = int(updates)
