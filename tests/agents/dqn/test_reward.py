"""The training reward: one function for the env's transitions and the demonstrations."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.dqn.buffers import TensorBatch
from agents.dqn.reward import TrainingReward
from cellsim.errors import CellsimError
from cellsim.task import RewardWeights

W = RewardWeights().force_per_n  # -50,000 per newton


def test_the_paper_reward_adds_nothing():
    paper = TrainingReward()
    assert paper.step(1.5, {"force_n": 3e-6, "out_of_sight": True}) == (1.5, 0.0)
    data = {"rewards": np.array([1.0, -0.5], np.float32)}
    assert paper.demonstrations(data)["rewards"] is data["rewards"]


def test_env_steps_and_demonstrations_get_the_same_extra():
    reward = TrainingReward(force_weight_scale=4.0, excess_force_weight_scale=2.0,
                            exit_penalty=20.0, stores_cost=True)  # fmt: skip
    info = {"force_n": 2e-6, "min_force_n": 1e-6, "out_of_sight": True}  # 1 µN beyond
    stored, cost = reward.step(0.5, info)
    assert stored == pytest.approx(0.5 + 3 * W * 2e-6 + 2 * W * 1e-6 - 20.0)
    assert cost == pytest.approx(1e-6)  # stored for the force budget
    # the same step as a demonstration: one transition that left the field of view
    data = {
        "rewards": np.array([0.5], np.float32), "force_n": np.array([2e-6]),
        "excess_force_n": np.array([1e-6]), "terminated": np.array([True]),
        "next_frame": np.array([1]), "episode_start": np.array([0]),
        "episode_out_of_sight": np.array([True]),
    }  # fmt: skip
    got = reward.demonstrations(data)["rewards"]
    assert got.dtype == np.float32 and got[0] == np.float32(stored)
    assert data["rewards"][0] == 0.5  # not in place


def test_demonstrations_without_the_per_step_forces_are_refused():
    data = {"rewards": np.zeros(2, np.float32), "terminated": np.zeros(2, bool)}
    with pytest.raises(CellsimError, match=r"old\.npz lack the per-step force_n"):
        TrainingReward(force_weight_scale=10.0).demonstrations(data, "old.npz")
    with pytest.raises(CellsimError, match="lack the per-step excess_force_n"):
        TrainingReward(excess_force_weight_scale=1.0).demonstrations(data, "old.npz")


def test_the_charge_pays_the_multiplier_on_the_stored_cost():
    z = torch.zeros(2)
    batch = TensorBatch(z, z.long(), z, torch.tensor([1.0, 2.0]), z, z, z.bool(),
                        torch.tensor([0.0, 1e-6]))  # fmt: skip
    assert TrainingReward.charge(batch, 0.0) is batch
    charged = TrainingReward.charge(batch, 3.0)
    torch.testing.assert_close(charged.returns, torch.tensor([1.0, 2.0 + 3.0 * W * 1e-6]))
