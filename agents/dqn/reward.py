"""The training reward: Eq. 5 as published, plus what the training adds, defined once.

The env always pays Eq. 5 with the paper's weights (what evaluations, ``best.pt``'s choice and
the logged returns use). The agent learns from that reward plus :meth:`TrainingReward.extra`,
a function of three per-step quantities that the env's ``info`` and the demonstrations' arrays
both hold, so the agent's transitions and the demonstrations are rewarded the same way:

* ``(force_weight_scale − 1) × w_F × F_I``: Eq. 5's force term counted ``force_weight_scale``
  times (``w_F`` = :attr:`cellsim.task.RewardWeights.force_per_n`, negative);
* ``excess_force_weight_scale × w_F × (F_I − F_I,min)``: the force beyond what turning the cell
  needed (Eq. 3), known to the simulator;
* ``−exit_penalty`` on a step that leaves the field of view.

With a force budget the excess force is also stored as each transition's *cost*, and
:meth:`TrainingReward.charge` subtracts the budget's current multiplier times it from the
sampled returns, so the whole replay always pays the current multiplier.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from agents.demos import excess_force_n
from agents.dqn.buffers import TensorBatch
from cellsim.errors import CellsimError
from cellsim.task import RewardWeights

__all__ = ["TrainingReward"]

_PAPER_FORCE_PER_N = RewardWeights().force_per_n


@dataclass(frozen=True)
class TrainingReward:
    """What the training adds to Eq. 5 (all three 0 / 1: the paper's reward).

    Attributes
    ----------
    force_weight_scale : float
        Eq. 5's force term counts this many times.
    excess_force_weight_scale : float
        The force beyond each turn's threshold is charged this many times Eq. 5's force weight.
    exit_penalty : float
        Subtracted on a step that leaves the field of view.
    stores_cost : bool
        Store the excess force as each transition's cost (a force budget).
    """

    force_weight_scale: float = 1.0
    excess_force_weight_scale: float = 0.0
    exit_penalty: float = 0.0
    stores_cost: bool = False

    @classmethod
    def of(cls, cfg: Any) -> TrainingReward:
        """The training reward of a :class:`agents.dqn.config.TrainConfig`."""
        return cls(
            cfg.force_weight_scale,
            cfg.excess_force_weight_scale,
            cfg.exit_penalty,
            cfg.force_budget_fraction > 0,
        )

    @property
    def needs_excess(self) -> bool:
        """Whether the excess force is read (charged or stored as cost)."""
        return self.excess_force_weight_scale > 0 or self.stores_cost

    def extra(self, force_n: Any, excess_force_n: Any, out_of_sight: Any) -> Any:
        """The training reward minus Eq. 5's, per step (scalars or arrays alike)."""
        extra = (self.force_weight_scale - 1.0) * _PAPER_FORCE_PER_N * force_n
        extra = extra + self.excess_force_weight_scale * _PAPER_FORCE_PER_N * excess_force_n
        return extra - self.exit_penalty * out_of_sight

    def step(self, reward: float, info: Mapping[str, Any]) -> tuple[float, float]:
        """The stored reward and cost of one env step (``reward``: Eq. 5, the env's)."""
        excess = excess_force_n(info) if self.needs_excess else 0.0
        extra = self.extra(float(info["force_n"]), excess, float(bool(info["out_of_sight"])))
        return float(reward) + extra, excess if self.stores_cost else 0.0

    def demonstrations(
        self, data: Mapping[str, np.ndarray], source: object = "in memory"
    ) -> dict[str, np.ndarray]:
        """The demonstrations with their rewards made the training reward (not in place).

        Raises
        ------
        CellsimError
            If the demonstrations lack a per-step array the reward needs (``force_n``,
            ``excess_force_n``: files recorded before they were stored).
        """
        needed = {"force_n": self.force_weight_scale != 1.0, "excess_force_n": self.needs_excess}
        for key, needs in needed.items():
            if needs and key not in data:
                raise CellsimError(
                    f"demonstrations {source} lack the per-step {key}, needed for this"
                    " training reward: record them again with cellsim demos"
                )
        rewards = np.asarray(data["rewards"], dtype=np.float64)
        zeros = np.zeros_like(rewards)
        force = np.asarray(data["force_n"], np.float64) if needed["force_n"] else zeros
        excess = (
            np.asarray(data["excess_force_n"], np.float64) if needed["excess_force_n"] else zeros
        )
        exits = _exits(data) if self.exit_penalty else zeros
        if not (self.force_weight_scale != 1.0 or self.excess_force_weight_scale or exits.any()):
            return dict(data)
        return {**data, "rewards": (rewards + self.extra(force, excess, exits)).astype(np.float32)}

    @staticmethod
    def charge(batch: TensorBatch, multiplier: float) -> TensorBatch:
        """A batch whose returns pay ``multiplier`` × Eq. 5's force weight × the stored cost."""
        if not multiplier:
            return batch
        per_n = multiplier * _PAPER_FORCE_PER_N  # negative: a charge
        return batch._replace(returns=batch.returns + per_n * batch.cost_returns)


def _exits(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """1.0 on the demonstrations' transitions that left the field of view, else 0.0."""
    terminated = np.asarray(data["terminated"], dtype=bool)
    if "episode_out_of_sight" not in data or not terminated.any():
        return np.zeros(len(terminated))
    starts = np.asarray(data["episode_start"], dtype=np.int64)
    episode = np.searchsorted(starts, np.asarray(data["next_frame"]), side="right") - 1
    out = np.asarray(data["episode_out_of_sight"], dtype=bool)[episode]
    return (terminated & out).astype(np.float64)
