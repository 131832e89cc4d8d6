"""benchmarks/env_throughput.py: the expert-replay workload on a tiny budget."""

import dataclasses
import importlib.util
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import cellsim
from agents.evaluate import episode_seeds, run_episode
from agents.expert import ExpertPolicy

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "env_throughput.py"
_spec = importlib.util.spec_from_file_location("env_throughput", _PATH)
bench = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("env_throughput", bench)
_spec.loader.exec_module(bench)

EPISODES = 2


@pytest.fixture(scope="module")
def recorded():
    return bench.record_expert(EPISODES, seed=0)


def test_recording_is_the_expert_episode(recorded):
    env = cellsim.make_env(stack=1, obs_mode="state")
    try:
        expected = [run_episode(ExpertPolicy(), env, s) for s in episode_seeds(0, EPISODES)]
    finally:
        env.close()
    assert [ep.seed for ep in recorded] == [m.seed for m in expected]
    assert [(len(ep.actions), ep.success) for ep in recorded] == [
        (m.steps, m.success) for m in expected
    ]
    assert all(ep.success for ep in recorded)


@pytest.mark.parametrize("obs_mode", ["pixels", "state"])
def test_replay_reproduces_the_episodes_with_contact(recorded, obs_mode):
    env = gym.make("CellRotation-v0", obs_mode=obs_mode)
    try:
        stats = bench.replay(env, recorded)
    finally:
        env.close()
    assert stats.outcomes == [(len(ep.actions), ep.success) for ep in recorded]
    assert stats.steps == sum(len(ep.actions) for ep in recorded)
    assert 0.0 < stats.contact_fraction < 1.0
    assert stats.rate > 0.0


def test_replay_detects_a_diverged_episode(recorded):
    ep = recorded[0]
    cut = dataclasses.replace(ep, actions=ep.actions[:-1])  # ends one step early: not done
    env = gym.make("CellRotation-v0", obs_mode="state")
    try:
        with pytest.raises(RuntimeError, match="diverged"):
            bench.replay(env, [cut])
        with pytest.raises(RuntimeError, match="diverged"):
            bench.replay(env, [dataclasses.replace(ep, success=not ep.success)])
    finally:
        env.close()


def test_main_prints_both_workloads(monkeypatch, capsys):
    argv = ["env_throughput.py", "--steps", "200", "--rounds", "1", "--episodes", "1"]
    monkeypatch.setattr(sys, "argv", argv)
    bench.main()
    out = capsys.readouterr().out
    assert "| env | steps/s (median of rounds) | × CartPole-v1 |" in out  # the quoted table
    rows = [line for line in out.splitlines() if line.startswith(("| pixels |", "| state |"))]
    assert [row.split(" | ")[:2] for row in rows] == [
        ["| pixels", "random actions"],
        ["| pixels", "expert replay"],
        ["| state", "random actions"],
        ["| state", "expert replay"],
    ]
    replay_contact = [float(row.split(" | ")[4]) for row in rows if "expert replay" in row]
    assert all(f > 0.0 for f in replay_contact)
    assert "Goals" in out
    assert "| 2 envs |" in out
