"""agents.evaluate: seeds, Wilson interval, summary keys, determinism across worker counts."""

import math

import pytest

from agents.evaluate import (
    SUMMARY_KEYS,
    EpisodeMetrics,
    EvalReport,
    episode_seeds,
    evaluate,
    hard_episode_seeds,
    wilson_interval,
)
from cellsim.params import ParamRanges


def test_episode_seeds_are_deterministic_prefix_stable_and_distinct():
    a = episode_seeds(7, 50)
    assert a == episode_seeds(7, 50)
    assert episode_seeds(7, 10) == a[:10]
    assert len(set(a)) == 50
    assert set(a).isdisjoint(episode_seeds(8, 50))
    assert all(0 <= s < 2**63 for s in a)
    with pytest.raises(ValueError, match="seed"):
        episode_seeds(-1, 3)


def test_wilson_interval_known_values_and_edges():
    # Textbook example: 8/10 → (0.490, 0.943) at 95 %.
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == pytest.approx(1.0)
    lo, hi = wilson_interval(50, 100)
    assert lo < 0.5 < hi and hi - 0.5 == pytest.approx(0.5 - lo)
    with pytest.raises(ValueError):
        wilson_interval(3, 0)


def test_summary_means_force_over_successful_episodes_only():
    eps = [
        EpisodeMetrics(1, True, False, 10.0, 100, 2e-6, 50.0),
        EpisodeMetrics(2, False, True, -4.0, 30, 9e-6, 500.0),
        EpisodeMetrics(3, True, False, 20.0, 200, 4e-6, 150.0),
    ]
    s = EvalReport(eps).summary()
    assert list(s) == list(SUMMARY_KEYS)
    assert s["success_rate"] == pytest.approx(2 / 3)
    assert s["out_of_sight_rate"] == pytest.approx(1 / 3)
    assert s["mean_return"] == pytest.approx(26 / 3)
    assert s["mean_steps"] == pytest.approx(110)
    assert s["mean_total_force_n"] == pytest.approx(3e-6)
    assert s["mean_total_indentation_um"] == pytest.approx(100.0)
    assert s["success_ci95"] == list(wilson_interval(2, 3))
    none = EvalReport([eps[1]]).summary()
    assert none["mean_total_force_n"] is None and none["mean_total_indentation_um"] is None


def test_evaluate_is_deterministic_and_env_kwargs_pin_parameters():
    a = evaluate("random", 3, seed=5)
    assert a.episodes == evaluate("random", 3, seed=5).episodes
    assert a.episodes != evaluate("random", 3, seed=6).episodes
    assert [e.seed for e in a.episodes] == episode_seeds(5, 3)
    pinned = evaluate(
        "expert", 2, seed=5, env_kwargs={"ranges": ParamRanges({"youngs_modulus_pa": (8e3, 8e3)})}
    )
    assert pinned.episodes != evaluate("expert", 2, seed=5).episodes
    for bad in (0, -3, 1.5):
        with pytest.raises(ValueError, match="episodes"):
            evaluate("random", bad, seed=1)


def _start_deg(seed):
    import cellsim

    env = cellsim.make_env(obs_mode="state")
    return abs(env.reset(seed=seed)[1]["polar_angle_deg"])


def test_hard_episode_seeds_are_the_far_starting_subsequence_of_the_ordinary_ones():
    ordinary = episode_seeds(3, 60)
    far = [s for s in ordinary if _start_deg(s) >= 120.0]
    assert 0 < len(far) < 60  # a third of the scenes start that far
    assert hard_episode_seeds(3, len(far), 120.0) == far
    more = hard_episode_seeds(3, len(far) + 5, 120.0)
    assert more[: len(far)] == far and all(_start_deg(s) >= 120.0 for s in more)
    report = evaluate("random", 4, seed=3, min_start_deg=120.0)
    assert [e.seed for e in report.episodes] == far[:4]
    assert hard_episode_seeds(3, 5, 0.0) == ordinary[:5]
    for bad in (-1.0, 180.0, float("nan"), "far"):
        with pytest.raises(ValueError, match="min_start_deg"):
            hard_episode_seeds(3, 2, bad)
    with pytest.raises(ValueError, match="only 0 of 10 scenes"):
        hard_episode_seeds(3, 2, 179.999, max_scanned=10)


@pytest.mark.slow
def test_results_do_not_depend_on_worker_count():
    one = evaluate("noisy-expert", 6, seed=11, workers=1)
    two = evaluate("noisy-expert", 6, seed=11, workers=2)
    assert one.episodes == two.episodes
    assert all(math.isfinite(e.ret) for e in one.episodes)
