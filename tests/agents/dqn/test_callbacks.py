"""What happens around the step 2 loop: evaluations, ensemble, force budget, logs, clock."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from agents.dqn.agent import UpdateStats
from agents.dqn.callbacks import (
    CheckpointSchedule,
    ForceBudget,
    GreedyEvaluation,
    LossLog,
    SnapshotEnsemble,
    WallClock,
)
from agents.dqn.config import preset
from agents.dqn.networks import make_network


def test_loss_log_gives_the_means_once_per_interval():
    log = LossLog(2)
    assert log.add(UpdateStats(1.0, 0.5, 0.1, 3.0, 2.0), 1) is None
    row = log.add(UpdateStats(3.0, 1.5, 0.3, 5.0, math.nan), 2)
    assert row["loss"] == 2.0 and row["q_mean"] == 4.0 and math.isnan(row["grad_norm"])
    assert log.stats == []


def test_checkpoint_schedule_and_wall_clock():
    due = CheckpointSchedule(10, updates=15)
    assert [u for u in range(15, 45) if due.due(u)] == [20, 30, 40]
    clock = WallClock(None)
    assert not clock.out_of_time(1e9) and clock.cap_s == math.inf
    capped = WallClock(1.0, so_far_s=59.5)
    assert not capped.out_of_time() and capped.out_of_time(reserve_s=1.0) and capped.stopped


def test_force_budget_multiplier_follows_the_evaluated_force():
    budget = ForceBudget(10.0)
    budget.step(30.0)  # far over: +10 (the overshoot clipped to 1)
    budget.step(float("nan"))  # nothing solved: unchanged
    assert budget.multiplier == 10.0
    budget.step(5.0)  # half the budget: −5
    assert budget.multiplier == 5.0
    assert budget.overshoot(12.0, True) == pytest.approx(0.2)
    assert budget.overshoot(1.0, False) == math.inf
    assert ForceBudget(None).counters() == {} and not ForceBudget(None).active


def test_snapshot_ensemble_keeps_the_best_and_puts_the_final_network_first(tmp_path):
    ensemble = SnapshotEnsemble(2, tmp_path / "snapshots.pt")
    nets = [make_network("mlp", (3,), 5, (4,)) for _ in range(4)]
    for i, (success, net) in enumerate(zip((0.2, 0.9, 0.5, 0.1), nets, strict=True)):
        ensemble.offer({"success": success, "return": 0.0, "episode": i, "update": 10 * i}, net)
    assert [e["success"] for e in ensemble.snapshots] == [0.9, 0.5]
    final = make_network("mlp", (3,), 5, (4,))
    members, episodes = ensemble.members(final, update=99)
    assert len(members) == 2 and episodes == [1, 2]
    assert all(torch.equal(members[0][k], final.state_dict()[k]) for k in members[0])
    assert all(torch.equal(members[1][k], nets[1].state_dict()[k]) for k in members[1])
    again = SnapshotEnsemble(2, tmp_path / "snapshots.pt")
    again.load()
    assert [e["episode"] for e in again.snapshots] == [1, 2]


def test_greedy_evaluation_keeps_a_network_only_when_it_ranks_higher(tmp_path, monkeypatch):
    cfg = preset("fast", "state").replace(eval_episodes=2, eval_interval_episodes=5)
    budget = ForceBudget(None)
    evaluation = GreedyEvaluation(cfg, tmp_path / "best.pt", budget, SnapshotEnsemble(1, tmp_path))
    scores = iter([(0.5, 1.0), (0.5, 0.5), (1.0, -3.0)])

    def play(_policy):
        success, ret = next(scores)
        return {"success": success, "return": ret, "force": 1e-5, "solved": True}

    monkeypatch.setattr(evaluation, "play", play)
    kept = []
    rows = [evaluation(None, None, {"episode": e, "update": e}, lambda e=e: kept.append(e))
            for e in (5, 10, 15)]  # fmt: skip
    assert [r["best"] for r in rows] == [True, False, True] and kept == [5, 15]
    assert evaluation.counters()["best_episode"] == 15 and evaluation.evals == 3
    assert evaluation.due(10, env_steps=cfg.learning_starts + 1)
    assert not evaluation.due(11, env_steps=10**6) and not evaluation.due(10, env_steps=0)
    assert np.isclose(rows[0]["total_force_n"], 1e-5)
