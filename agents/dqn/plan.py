"""The plan a run prints before it starts: its steps, their budgets and how long they will take.

The duration is estimated from the costs measured on this machine at the start (a few updates
of a copy of the agent, a few env steps of a separate env, a few estimator updates), times the
budgets; a wall-clock cap that would end the run before step 2 is announced loudly.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

import cellsim
from agents.dqn.buffers import FrameReplay, MixedSampler

__all__ = ["Costs", "Plan", "measure_costs", "plan_of", "print_plan"]


@dataclass(frozen=True)
class Costs:
    """Seconds per operation, measured on this machine."""

    update_s: float
    env_step_s: float
    estimator_update_s: float = 0.0


@dataclass(frozen=True)
class Plan:
    """A run's steps in counts and estimated seconds (what is left of them)."""

    step0_updates: int
    step1_updates: int
    step2_env_steps: int
    step2_updates: int
    seconds: tuple[float, float, float]

    @property
    def total_s(self) -> float:
        """The estimated duration of what is left [s]."""
        return sum(self.seconds)


def measure_costs(run: Any, updates: int = 12, env_steps: int = 60) -> Costs:
    """Time a few updates, env steps and estimator updates without touching the run's state.

    The updates run on a copy of the agent with batches drawn by a generator of their own, the
    env steps on an env of their own: the run's weights and generators are as before.
    """
    cfg = run.cfg
    rng = np.random.default_rng(12345)
    agent = copy.deepcopy(run.agent)
    buffer = run.demo_buf if run.demo_buf is not None else _random_replay(run, rng)
    sampler = MixedSampler(None, buffer, cfg.batch_size, 1.0)
    agent.train_step(sampler.sample(rng), cfg.margin_weight)  # warm-up
    t0 = time.perf_counter()
    for _ in range(updates):
        agent.train_step(sampler.sample(rng), cfg.margin_weight)
    update_s = (time.perf_counter() - t0) / updates
    env = cellsim.make_env(**cfg.env_kwargs())
    obs, _ = env.reset(seed=0)
    acting = run.estimator is None  # a pixel agent's Q-network reads estimates, timed below
    t0 = time.perf_counter()
    for _ in range(env_steps):
        action = agent.act(obs, 0.5, rng) if acting else int(rng.integers(env.action_space.n))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(2**31)))
    env_step_s = (time.perf_counter() - t0) / env_steps + _estimate_cost(run)
    env.close()
    return Costs(update_s, env_step_s, _estimator_update_cost(run, rng))


def _random_replay(run: Any, rng: np.random.Generator) -> FrameReplay:
    """A small replay of random observations, to time updates on when there are no demos."""
    cfg = run.cfg
    shape = run.obs_shape[1:] if cfg.stack > 1 else run.obs_shape
    replay = FrameReplay(
        256, shape, cfg.stack, run.env.observation_space.dtype, cfg.gamma, cfg.n_step
    )
    space = run.env.observation_space
    replay.start_episode(np.zeros(space.shape, space.dtype))
    for _ in range(255):
        replay.add(int(rng.integers(5)), 0.0, np.zeros(space.shape, space.dtype), False, False)
    return replay


def _estimate_cost(run: Any) -> float:
    """The state estimator's reading of one frame stack [s] (0 without an estimator)."""
    if run.estimator is None:
        return 0.0
    from agents.dqn.estimator import EstimatedObservation

    reader = EstimatedObservation(copy.deepcopy(run.estimator), run.cfg.stack)
    frames = np.zeros((run.cfg.stack, *run.pixel_shape[-2:]), np.uint8)
    reader(frames)
    t0 = time.perf_counter()
    for _ in range(5):
        reader(frames)
    return (time.perf_counter() - t0) / 5


def _estimator_update_cost(run: Any, rng: np.random.Generator) -> float:
    if run.estimator is None or run.demo_data is None:
        return 0.0
    from agents.dqn.estimator import fit_estimator

    sample = _first_episodes(run.demo_data, 2)
    with torch.random.fork_rng():  # the estimator's init draws from torch's generator
        t0 = time.perf_counter()
        fit_estimator(sample, rng, stack=run.cfg.stack, max_updates=3, validation_fraction=0.5)
        return (time.perf_counter() - t0) / 3


def _first_episodes(data: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The arrays of the first ``n`` episodes of a demonstrations dataset (frames, states)."""
    starts = np.asarray(data["episode_start"])
    end = int(starts[n]) if len(starts) > n else len(data["frames"])
    keys = ("frames", "states", "memory")
    return {**{k: data[k][:end] for k in keys}, "episode_start": starts[:n]}


def plan_of(run: Any, costs: Costs) -> Plan:
    """What is left of the run's budgets, in counts and in estimated seconds."""
    cfg, p = run.cfg, run.progress
    done0 = run.ckpt is not None and "estimator" in run.ckpt
    step0 = cfg.estimator_updates if cfg.state_estimator and not done0 else 0
    step1 = max(0, cfg.pretrain_updates - p.pretrain_updates) if p.phase == "pretrain" else 0
    env_steps = max(0, _step2_env_steps(run) - p.env_steps)
    learning = max(0, _step2_env_steps(run) - max(p.env_steps, cfg.learning_starts))
    step2_updates = learning // cfg.train_frequency
    episode_len = _mean_episode_steps(run)
    evals = 0.0
    if cfg.eval_interval_episodes:
        evals = env_steps / episode_len / cfg.eval_interval_episodes + 1
    eval_s = evals * cfg.eval_episodes * episode_len * costs.env_step_s
    seconds = (
        step0 * costs.estimator_update_s,
        step1 * costs.update_s,
        step2_updates * costs.update_s + env_steps * costs.env_step_s + eval_s,
    )
    return Plan(step0, step1, env_steps, step2_updates, seconds)


def _step2_env_steps(run: Any) -> int:
    """Step 2's budget in env steps (episodes × the mean demonstration episode's length)."""
    cfg = run.cfg
    if cfg.train_env_steps:
        return cfg.train_env_steps
    return int(cfg.train_episodes * _mean_episode_steps(run))


def _mean_episode_steps(run: Any) -> float:
    data = run.demos.data if run.demos is not None else None
    if data is not None and "episode_length" in data and len(data["episode_length"]):
        return float(np.mean(data["episode_length"]))
    return float(run.cfg.max_episode_steps) / 2


def print_plan(run: Any, say: Callable[[str], None]) -> Plan:
    """Measure the costs, estimate the duration and say the plan (and a cap's warning)."""
    costs = measure_costs(run)
    plan = plan_of(run, costs)
    s0, s1, s2 = (f"{s / 60:.1f} min" for s in plan.seconds)
    lines = []
    if plan.step0_updates:
        lines.append(f"step 0: {plan.step0_updates:,} estimator updates (≈ {s0})")
    if plan.step1_updates:
        lines.append(f"step 1: {plan.step1_updates:,} updates on the demonstrations (≈ {s1})")
    if plan.step2_env_steps:
        lines.append(
            f"step 2: {plan.step2_env_steps:,} env steps, {plan.step2_updates:,} updates (≈ {s2})"
        )
    say("plan: " + "; ".join(lines))
    say(
        f"expected duration ≈ {plan.total_s / 60:.1f} min here ({1e3 * costs.update_s:.1f} ms"
        f" per update, {1e3 * costs.env_step_s:.2f} ms per env step on {run.threads} torch"
        f" thread{'s' if run.threads != 1 else ''})"
    )
    cap = run.clock.cap_s - run.clock()
    before_step2 = plan.seconds[0] + plan.seconds[1]
    if cap < before_step2 and plan.step2_env_steps:
        say(
            f"WARNING: the wall-clock cap ({cap / 60:.1f} min left) ends this run before step 2"
            f" (steps 0 and 1 take ≈ {before_step2 / 60:.1f} min): the agent will never"
            " interact with the env. Raise --minutes or lower the budgets"
        )
    elif cap < plan.total_s:
        say(
            f"warning: the wall-clock cap ({cap / 60:.1f} min left) ends step 2 at about"
            f" {max(0.0, (cap - before_step2) / plan.seconds[2]):.0%} of its budget"
        )
    return plan
