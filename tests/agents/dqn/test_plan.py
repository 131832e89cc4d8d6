"""The plan a run prints: what is left of its budgets and how long that takes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from agents.dqn.config import preset
from agents.dqn.plan import Costs, plan_of, print_plan
from agents.dqn.train import Progress


def _run(cfg, progress=None):
    data = {"episode_length": np.array([200, 200])}
    return SimpleNamespace(cfg=cfg, progress=progress or Progress(), ckpt=None,
                           demos=SimpleNamespace(data=data))  # fmt: skip


def test_plan_counts_the_budgets_left_and_prices_them():
    cfg = preset("fast", "state").replace(eval_interval_episodes=0)
    plan = plan_of(_run(cfg), Costs(update_s=0.01, env_step_s=1e-4))
    assert (plan.step0_updates, plan.step1_updates) == (0, 3000)
    assert plan.step2_env_steps == 440_000 and plan.step2_updates == 439_000 // 8
    assert plan.seconds == pytest.approx((0.0, 30.0, 54_875 * 0.01 + 440_000 * 1e-4))
    resumed = _run(cfg, Progress(phase="interact", pretrain_updates=3000, env_steps=240_000))
    later = plan_of(resumed, Costs(0.01, 1e-4))
    assert later.step1_updates == 0 and later.step2_env_steps == 200_000
    pixels = plan_of(_run(preset("fast", "pixels")), Costs(0.01, 1e-4, estimator_update_s=0.1))
    assert pixels.step0_updates == 10_000 and pixels.seconds[0] == pytest.approx(1000.0)


def test_a_cap_before_step_2_is_announced_loudly(monkeypatch):
    import agents.dqn.plan as plan_module

    cfg = preset("fast", "state").replace(eval_interval_episodes=0)
    run = _run(cfg)
    run.threads = 1
    run.clock = type("Clock", (), {"cap_s": 10.0, "__call__": lambda self: 0.0})()
    monkeypatch.setattr(plan_module, "measure_costs", lambda run: Costs(0.01, 1e-4))
    said = []
    print_plan(run, said.append)
    assert said[0].startswith("plan: step 1: 3,000 updates")
    assert said[-1].startswith("WARNING: the wall-clock cap (0.2 min left) ends this run before")
