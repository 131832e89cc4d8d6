"""Scripted policies: expert success and contact discipline, noisy expert, naive baseline."""

import math

import numpy as np
import pytest

import cellsim
from agents.evaluate import episode_seeds, evaluate, policy_rng, run_episode
from agents.expert import (
    NAIVE_DEPTH_UM,
    PROBE_BELIEF,
    ExpertPolicy,
    NaivePolicy,
    NoisyExpertPolicy,
    ProbingExpertPolicy,
)
from agents.policies import RandomPolicy, make_policy
from cellsim import mechanics
from cellsim.errors import CellsimError
from cellsim.task import SUCCESS_TOLERANCE_DEG


@pytest.fixture(scope="module")
def expert_report():
    return evaluate("expert", episodes=100, seed=2024)


@pytest.mark.slow
def test_expert_succeeds_on_100_seeded_episodes(expert_report):
    s = expert_report.summary()
    assert s["success_rate"] >= 0.95
    assert s["out_of_sight_rate"] == 0.0
    assert all(e.steps <= 500 for e in expert_report.episodes)


@pytest.mark.slow
def test_noisy_expert_scores_below_expert_on_same_seeds(expert_report):
    noisy = evaluate("noisy-expert", episodes=100, seed=2024).summary()
    expert = expert_report.summary()
    assert noisy["mean_return"] < expert["mean_return"]
    assert noisy["mean_steps"] > expert["mean_steps"]


@pytest.mark.slow
def test_naive_uses_more_force_and_indentation_than_expert(expert_report):
    naive = evaluate("naive", episodes=40, seed=2024).summary()
    expert = expert_report.summary()
    assert naive["mean_total_force_n"] > expert["mean_total_force_n"]
    assert naive["mean_total_indentation_um"] > expert["mean_total_indentation_um"]


def _trace(policy, seed, options=None):
    """Run one episode, returning per-step (info, move result) pairs."""
    env = cellsim.make_env(stack=1, obs_mode="state")
    obs, info = env.reset(seed=seed, options=options)
    policy.reset(policy_rng(seed))
    steps = []
    while True:
        obs, _, term, trunc, info = env.step(policy.act(obs, env.unwrapped))
        steps.append((info, env.unwrapped.world.params))
        if term or trunc:
            return steps


@pytest.mark.parametrize("polar_deg", [-150.0, -60.0, 40.0, 170.0])
def test_expert_never_rotates_from_the_locking_zone_and_stops_within_tolerance(polar_deg):
    steps = _trace(ExpertPolicy(), 5, {"polar_angle_deg": polar_deg})
    final, params = steps[-1]
    assert final["is_success"]
    assert abs(final["polar_angle_deg"]) <= SUCCESS_TOLERANCE_DEG
    lock = math.degrees(
        mechanics.lock_half_angle(params.contact.mu_holding, params.contact.mu_injection)
    )
    for info, _ in steps:
        if info["in_contact"]:
            assert abs(info["contact_angle_deg"]) > lock + 20.0


def test_expert_indents_just_past_the_threshold_when_turning():
    steps = _trace(ExpertPolicy(), 11, {"polar_angle_deg": -120.0})
    turning = [info for info, _ in steps if abs(info["rotated_deg"]) > 0.0]
    assert len(turning) > 50
    # Each turning step's force is at the threshold F_I.min, never far above it (Eq. 1-3):
    # F ∝ d², and the expert keeps d within 1 µm of d_thr + margin.
    ratios = [info["force_n"] / info["min_force_n"] for info in turning]
    assert min(ratios) >= 1.0
    assert np.median(ratios) < 1.4


def test_expert_turns_the_short_way():
    # Polar body slightly above three o'clock: a clockwise turn (bottom side) is far shorter.
    steps = _trace(ExpertPolicy(), 3, {"polar_angle_deg": 30.0, "pipette_tip_um": (150.0, 0.0)})
    rotated = sum(info["rotated_deg"] for info, _ in steps)
    assert steps[-1][0]["is_success"]
    assert -30.0 < rotated < -20.0


def test_naive_pushes_to_its_fixed_depth():
    steps = _trace(NaivePolicy(), 8, {"polar_angle_deg": -90.0})
    depths = [info["indentation_um"] for info, _ in steps if abs(info["rotated_deg"]) > 0]
    assert depths
    assert np.median(depths) >= NAIVE_DEPTH_UM - 0.5


def test_noisy_expert_imperfections_are_seeded_and_tunable():
    env = cellsim.make_env(stack=1, obs_mode="state")
    seed = episode_seeds(1, 1)[0]
    a = run_episode(NoisyExpertPolicy(), env, seed)
    b = run_episode(NoisyExpertPolicy(), env, seed)
    assert a == b
    perfect = run_episode(NoisyExpertPolicy(0.0, 0.0, 0.0), env, seed)
    assert perfect == run_episode(ProbingExpertPolicy(), env, seed)
    knowing = run_episode(NoisyExpertPolicy(0.0, 0.0, 0.0, probing=False), env, seed)
    assert knowing == run_episode(ExpertPolicy(), env, seed)
    with pytest.raises(ValueError, match="action_noise"):
        NoisyExpertPolicy(action_noise=1.5)


# The corners of the paper's ranges with the smallest and the largest rotation threshold.
_EASY = dict(PROBE_BELIEF)
_HARD = {
    "youngs_modulus_pa": 8000.0,
    "mu_holding": 0.065,
    "mu_injection": 0.2,
    "holding_pressure_pa": 5000.0,
}


def _actions_and_turns(policy, params, seed=7):
    options = {"polar_angle_deg": -100.0, "pipette_tip_um": (150.0, 40.0), "params": params}
    steps = _trace(policy, seed, options)
    return steps, [abs(info["rotated_deg"]) > 0.0 for info, _ in steps]


def test_probing_expert_acts_alike_until_it_feels_the_mechanics():
    # Same scene, mechanics at the two extreme corners: a policy that does not read E, μ, P
    # must act identically until the cells respond differently (one turns, one does not).
    easy, easy_turns = _actions_and_turns(ProbingExpertPolicy(), _EASY)
    hard, hard_turns = _actions_and_turns(ProbingExpertPolicy(), _HARD)
    assert easy[-1][0]["is_success"] and hard[-1][0]["is_success"]
    pairs = zip(easy_turns, hard_turns, strict=False)
    first_diff = next(i for i, (a, b) in enumerate(pairs) if a != b)
    tips_easy = [info["pipette_tip_um"] for info, _ in easy[: first_diff + 1]]
    tips_hard = [info["pipette_tip_um"] for info, _ in hard[: first_diff + 1]]
    assert tips_easy == tips_hard
    assert first_diff > 20  # it travelled and pressed before the cells told them apart
    # The privileged expert, by contrast, picks its working height from the mechanics.
    e_easy, _ = _actions_and_turns(ExpertPolicy(), _EASY)
    e_hard, _ = _actions_and_turns(ExpertPolicy(), _HARD)
    n = min(len(e_easy), len(e_hard), first_diff)
    assert [i["pipette_tip_um"] for i, _ in e_easy[:n]] != [
        i["pipette_tip_um"] for i, _ in e_hard[:n]
    ]


def test_probing_expert_presses_deeper_on_a_stiff_threshold():
    policy = ProbingExpertPolicy()
    hard, hard_turns = _actions_and_turns(policy, _HARD)
    assert policy._ctl.probe_depth_um >= 1.0
    easy_policy = ProbingExpertPolicy()
    _actions_and_turns(easy_policy, _EASY)
    assert easy_policy._ctl.probe_depth_um < policy._ctl.probe_depth_um
    # Every turning step is at or above the hard cell's threshold force (Eq. 4).
    turning = [info for (info, _), t in zip(hard, hard_turns, strict=True) if t]
    assert len(turning) > 50
    assert min(info["force_n"] / info["min_force_n"] for info in turning) >= 1.0
    with pytest.raises(ValueError, match="probe_step_um"):
        ProbingExpertPolicy(probe_step_um=0.0)


@pytest.mark.slow
def test_probing_expert_succeeds_without_knowing_the_mechanics(expert_report):
    probing = evaluate("probing-expert", episodes=100, seed=2024).summary()
    expert = expert_report.summary()
    assert probing["success_rate"] >= 0.97
    assert probing["out_of_sight_rate"] == 0.0
    # Finding the threshold by feel costs some force over the all-knowing expert, not much.
    assert expert["mean_total_force_n"] < probing["mean_total_force_n"]
    assert probing["mean_total_force_n"] < 1.5 * expert["mean_total_force_n"]


def test_make_policy_names_and_errors(tmp_path):
    assert isinstance(make_policy("random"), RandomPolicy)
    assert make_policy("noisy-expert", hesitation=0.2).hesitation == 0.2
    for spec in ("expert", "probing-expert", "noisy-expert", "naive", "random"):
        pol = make_policy(spec)
        assert pol.name == spec and pol.obs_mode in ("pixels", "state") and pol.stack >= 1
    with pytest.raises(CellsimError, match="unknown policy 'clever'"):
        make_policy("clever")
    with pytest.raises(CellsimError, match="does not exist"):
        make_policy(str(tmp_path / "missing.pt"))
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CellsimError, match=r"bad\.pt"):
        make_policy(str(bad))
    with pytest.raises(CellsimError, match="hesitation"):
        make_policy("noisy-expert", hesitation=-1)
    with pytest.raises(CellsimError, match="unexpected keyword"):
        make_policy("expert", wobble=1)
