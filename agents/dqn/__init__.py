"""The DQN agent of the paper with two-step prior-knowledge training (Sections II-C and III).

* :mod:`agents.dqn.networks` — Q-networks by name: ``paper`` (Fig. 4), ``nature``, ``small``,
  ``mlp``;
* :mod:`agents.dqn.buffers` — replay memory storing each frame once, demonstration buffer, mixed
  batches (paper: 64 per batch, 40% demonstrations);
* :mod:`agents.dqn.losses` — Huber TD loss with a target network, Double DQN, n-step returns,
  the DQfD large-margin loss;
* :mod:`agents.dqn.schedules` — the ε annealing;
* :mod:`agents.dqn.config` — :class:`TrainConfig`, recipes ``paper``, ``fast`` and ``gentle``, TOML;
* :mod:`agents.dqn.train` — the two-step training, CleanRL-style (``from agents.dqn.train import
  train``), built from :mod:`agents.dqn.agent` (networks, optimiser, act, update),
  :mod:`agents.dqn.reward` (the training reward), :mod:`agents.dqn.curriculum` (the episodes'
  scenes), :mod:`agents.dqn.callbacks` (evaluations and ``best.pt``, the ensemble, the force
  budget, logs, checkpoints, the wall-clock cap), :mod:`agents.dqn.plan` (the plan printed at
  the start) and :mod:`agents.dqn.demonstrations`;
* :mod:`agents.dqn.checkpoint` — ``model.pt`` save/load and :func:`load_policy`;
* :mod:`agents.dqn.estimator` — the ``fast`` pixel preset's state estimator (step 0): a CNN
  fitted to read the state vector from the frames, and the stroke memory kept from its readings.

Importing this package imports torch.
"""

from __future__ import annotations

from agents.dqn.buffers import Batch, FrameReplay, MixedSampler, TensorBatch, collate
from agents.dqn.checkpoint import (
    CHECKPOINT_FORMAT,
    DQNPolicy,
    load_checkpoint,
    load_policy,
    save_checkpoint,
)
from agents.dqn.config import PRESETS, VARIANTS, TrainConfig, build_config, preset
from agents.dqn.losses import LossTerms, dqn_loss, large_margin_loss, td_target
from agents.dqn.networks import NETWORKS, make_network
from agents.dqn.schedules import EpsilonSchedule, linear_schedule

__all__ = [
    "CHECKPOINT_FORMAT",
    "NETWORKS",
    "PRESETS",
    "VARIANTS",
    "Batch",
    "DQNPolicy",
    "EpsilonSchedule",
    "FrameReplay",
    "LossTerms",
    "MixedSampler",
    "TensorBatch",
    "TrainConfig",
    "build_config",
    "collate",
    "dqn_loss",
    "large_margin_loss",
    "linear_schedule",
    "load_checkpoint",
    "load_policy",
    "make_network",
    "preset",
    "save_checkpoint",
    "td_target",
]
