"""Losses and targets of the DQN agent: TD with a target network, Double DQN, DQfD margin loss.

With a batch of transitions (s_t, a_t, R_t^(k), s_{t+k}, γ_t) — R the k-step discounted return
and γ_t = γ^k, or 0 when the episode *terminated* within the k steps (a truncation at the step
limit keeps γ^k, so the target bootstraps) — the TD target is

    y = R + γ_t · Q_target(s_{t+k}, a*),    a* = argmax_a Q_target(s_{t+k}, a)          (DQN)
                                            a* = argmax_a Q_online(s_{t+k}, a)          (Double DQN)

and the TD loss is the Huber loss of Q_online(s_t, a_t) − y. The DQfD large-margin loss (Hester
et al. 2018) on demonstration samples,

    J_E = max_a [Q(s, a) + l(a_E, a)] − Q(s, a_E),   l = margin if a ≠ a_E else 0,

pushes the demonstrated action's value above the others by at least the margin (0.8 here).

The optional advantage-learning target (Baird 1999; Bellemare et al. 2016, "Increasing the
action gap") subtracts a share α of the target network's action gap at s_t,

    y_AL = y − α · (max_a Q_target(s_t, a) − Q_target(s_t, a_t)),

which leaves the greedy policy's values unchanged but lowers every other action's: the gaps
between actions grow, and the greedy choice is less easily flipped by the network's errors.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from agents.dqn.buffers import TensorBatch

__all__ = ["LossTerms", "dqn_loss", "large_margin_loss", "n_step_return", "td_target"]


class LossTerms(NamedTuple):
    """The loss of one update and its named parts (all scalar tensors).

    Attributes
    ----------
    total : torch.Tensor
        ``td + margin_weight · margin``, what is minimised.
    td : torch.Tensor
        Huber TD loss, mean over the batch.
    margin : torch.Tensor
        Large-margin loss, mean over the batch's demonstration samples (0 without any).
    q_mean : torch.Tensor
        Mean Q(s_t, a_t), for monitoring.
    """

    total: torch.Tensor
    td: torch.Tensor
    margin: torch.Tensor
    q_mean: torch.Tensor


def n_step_return(rewards: torch.Tensor, gamma: float) -> torch.Tensor:
    """Discounted sum ``Σ_m γ^m r_m`` along the last axis of ``rewards`` ``(..., k)``."""
    k = rewards.shape[-1]
    powers = gamma ** torch.arange(k, dtype=rewards.dtype, device=rewards.device)
    return (rewards * powers).sum(-1)


@torch.no_grad()
def td_target(
    returns: torch.Tensor,
    discounts: torch.Tensor,
    next_q_target: torch.Tensor,
    next_q_online: torch.Tensor | None = None,
) -> torch.Tensor:
    """TD targets ``R + γ_t · Q_target(s', a*)``.

    Parameters
    ----------
    returns : torch.Tensor
        ``(B,)`` k-step discounted returns.
    discounts : torch.Tensor
        ``(B,)`` γ^k, 0 for terminated transitions.
    next_q_target : torch.Tensor
        ``(B, A)`` target-network Q-values of s_{t+k}.
    next_q_online : torch.Tensor, optional
        ``(B, A)`` online-network Q-values of s_{t+k}; given, a* is chosen by them (Double DQN).

    Returns
    -------
    torch.Tensor
        ``(B,)`` targets.
    """
    if next_q_online is None:
        next_v = next_q_target.max(dim=1).values
    else:
        best = next_q_online.argmax(dim=1, keepdim=True)
        next_v = next_q_target.gather(1, best).squeeze(1)
    return returns + discounts * next_v


def large_margin_loss(
    q: torch.Tensor, actions: torch.Tensor, is_demo: torch.Tensor, margin: float = 0.8
) -> torch.Tensor:
    """DQfD supervised loss ``max_a [Q(s,a) + l(a_E,a)] − Q(s,a_E)``, mean over demo samples.

    Parameters
    ----------
    q : torch.Tensor
        ``(B, A)`` online Q-values of s_t.
    actions : torch.Tensor
        ``(B,)`` the actions taken (the expert's, on demonstration samples).
    is_demo : torch.Tensor
        ``(B,)`` bool; only these samples count.
    margin : float, default 0.8
        l(a_E, a) for a ≠ a_E.

    Returns
    -------
    torch.Tensor
        Scalar loss, 0 when the batch holds no demonstration.
    """
    if not bool(is_demo.any()):
        return q.new_zeros(())
    q_d, a_d = q[is_demo], actions[is_demo]
    penalty = torch.full_like(q_d, float(margin))
    penalty.scatter_(1, a_d.unsqueeze(1), 0.0)
    q_expert = q_d.gather(1, a_d.unsqueeze(1)).squeeze(1)
    return ((q_d + penalty).max(dim=1).values - q_expert).mean()


def dqn_loss(
    online: nn.Module,
    target: nn.Module,
    batch: TensorBatch,
    double_dqn: bool = False,
    huber_delta: float = 1.0,
    margin_weight: float = 0.0,
    margin: float = 0.8,
    advantage_alpha: float = 0.0,
) -> LossTerms:
    """Loss of one DQN update on a batch.

    Parameters
    ----------
    online, target : torch.nn.Module
        Online and target Q-networks.
    batch : TensorBatch
        Sampled transitions (from :class:`agents.dqn.buffers.MixedSampler`).
    double_dqn : bool, default False
        Choose the bootstrap action with the online network (van Hasselt et al. 2016).
    huber_delta : float, default 1.0
        Threshold between the quadratic and linear parts of the Huber loss.
    margin_weight : float, default 0.0
        Weight λ of the large-margin loss (0: off, the paper's setting).
    margin : float, default 0.8
        Margin of the large-margin loss.
    advantage_alpha : float, default 0.0
        α of the advantage-learning target (0: off, the plain TD target).

    Returns
    -------
    LossTerms
        The total and its parts.
    """
    q = online(batch.obs)
    q_taken = q.gather(1, batch.actions.unsqueeze(1)).squeeze(1)
    with torch.no_grad():
        # s' in its own gradient-free pass: one pass over [s; s'] would run the backward
        # over both halves (1.2-2× slower per update at the batch sizes used here)
        next_q_online = online(batch.next_obs) if double_dqn else None
        if advantage_alpha:
            # the target network's values of s and s' in one pass
            both = target(torch.cat((batch.obs, batch.next_obs)))
            q_target_s, next_q_target = both[: len(q)], both[len(q) :]
        else:
            next_q_target = target(batch.next_obs)
        y = td_target(batch.returns, batch.discounts, next_q_target, next_q_online)
        if advantage_alpha:
            taken = q_target_s.gather(1, batch.actions.unsqueeze(1)).squeeze(1)
            y = y - float(advantage_alpha) * (q_target_s.max(dim=1).values - taken)
    td = F.huber_loss(q_taken, y, delta=float(huber_delta))
    if margin_weight:
        jm = large_margin_loss(q, batch.actions, batch.is_demo, margin)
    else:
        jm = q.new_zeros(())
    return LossTerms(
        total=td + float(margin_weight) * jm, td=td, margin=jm, q_mean=q_taken.mean().detach()
    )
