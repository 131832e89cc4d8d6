"""The scene curriculum: failed scenes replayed until solved, hard starts."""

from __future__ import annotations

import numpy as np

import cellsim
from agents.dqn.curriculum import HARD_START_DEG, FailedScenes, SceneCurriculum


def test_failed_scene_bookkeeping():
    rng = np.random.default_rng(0)
    scenes = FailedScenes(0.5, capacity=2)
    first = scenes.draw(rng)  # nothing failed yet: a new seed
    scenes.record(first, success=False)
    draws = [scenes.draw(rng) for _ in range(400)]
    share = draws.count(first) / len(draws)
    assert 0.4 < share < 0.6  # replayed at the configured fraction
    scenes.record(11, success=False)
    scenes.record(12, success=False)  # capacity 2: the oldest (first) is forgotten
    assert scenes.seeds() == [11, 12]
    scenes.record(11, success=True)  # solved: dropped
    scenes.record(12, success=False)  # already kept: not doubled
    assert scenes.seeds() == [12]
    restored = FailedScenes(0.5, capacity=2)
    restored.load(scenes.seeds())
    assert restored.seeds() == [12] and len(restored) == 1
    off = FailedScenes(0.0, capacity=2)
    off.record(5, success=False)
    assert len(off) == 0


def test_hard_starts_are_far_from_the_target_and_their_seed_replays_the_scene():
    env = cellsim.make_env(stack=1, obs_mode="state")
    rng = np.random.default_rng(1)
    hard = SceneCurriculum(1.0, 0.0)
    for _ in range(5):
        obs, seed = hard.reset(env, rng)
        again, info = env.reset(seed=seed)
        assert abs(info["polar_angle_deg"]) >= HARD_START_DEG
        assert np.array_equal(obs, again)
    replay = SceneCurriculum(0.0, 1.0)
    _, seed = replay.reset(env, rng)
    replay.record(seed, success=False)
    assert replay.reset(env, rng)[1] == seed  # the failure, replayed
