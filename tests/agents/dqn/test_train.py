"""The two-step training loop on tiny budgets: learnability, variants, checkpoints, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import cellsim
import cellsim.task
from agents.dqn.callbacks import EVAL_SEED_ROOT, MULTIPLIER_LR, evaluation_rank, next_multiplier
from agents.dqn.checkpoint import load_checkpoint, load_policy
from agents.dqn.config import preset
from agents.dqn.demonstrations import load_demo_arrays, with_stroke_memory
from agents.dqn.logging import read_csv
from agents.dqn.train import train
from agents.evaluate import evaluate
from cellsim.errors import CellsimError

TINY = {
    "hidden_sizes": (64, 64),
    "pretrain_updates": 60,
    "train_env_steps": 400,
    "learning_starts": 100,
    "train_frequency": 4,
    "checkpoint_interval": 40,
    "log_interval": 10,
    "buffer_size": 2000,
    "eval_episodes": 3,
}


def tiny(**kw):
    return preset("fast", "state").replace(**{**TINY, **kw})


@pytest.mark.slow
def test_learns_to_rotate_far_better_than_random(tmp_path, expert_demos):
    cfg = preset("fast", "state").replace(
        hidden_sizes=(128, 128),
        # the 10-minute preset explores for 100,000 frames; this 3,000-step check needs less
        epsilon_start=0.05,
        epsilon_end=0.001,
        epsilon_anneal_frames=2000,
        pretrain_updates=2500,
        train_env_steps=3000,
        learning_starts=500,
        train_frequency=4,
        checkpoint_interval=10**6,
    )
    result = train(cfg, tmp_path / "run", demos=expert_demos)
    policy = load_policy(result.checkpoint, threads=None)
    trained = evaluate(policy, episodes=20, seed=99).summary()
    rand = evaluate("random", episodes=20, seed=99).summary()
    assert trained["success_rate"] >= rand["success_rate"] + 0.3
    assert trained["mean_return"] >= rand["mean_return"] + 20.0


def test_the_wall_clock_cap_covers_the_final_evaluation(tmp_path, expert_demos):
    """Step 2 stops as long before the cap as the last held-out evaluation took."""
    cfg = tiny(train_env_steps=10**7, eval_interval_episodes=1, eval_episodes=100)
    result = train(cfg, tmp_path / "run", demos=expert_demos, max_minutes=0.5)
    walls = [float(row["wall_s"]) for row in read_csv(tmp_path / "run" / "evaluations.csv")]
    assert result.summary["stopped_by_time_limit"] and walls
    if len(walls) < 3:  # step 1 and the first evaluations took most of the 30 s
        pytest.skip("the machine was too loaded for three held-out evaluations in 30 s")
    durations = np.diff(walls)  # an evaluation (100 episodes) and one training episode
    assert np.median(durations) > 1.0  # long enough for an overrun to show
    assert result.summary["counters"]["wall_s"] <= 30.0 + 0.5 * np.median(durations)


def test_variants_use_demonstrations_only_where_asked(tmp_path, expert_demos):
    step1 = train(tiny(prior_step2=False, margin_weight=1.0), tmp_path / "s1", demos=expert_demos)
    rows = read_csv(tmp_path / "s1" / "losses.csv")
    pre = [float(r["margin_loss"]) for r in rows if r["phase"] == "pretrain"]
    inter = [float(r["margin_loss"]) for r in rows if r["phase"] == "interact"]
    assert pre and inter
    assert max(pre) > 0  # demonstrations in step 1 ...
    assert max(inter) == 0  # ... and none in step 2
    assert step1.summary["counters"]["pretrain_updates"] == 60

    step2 = train(tiny(prior_step1=False, margin_weight=1.0), tmp_path / "s2", demos=expert_demos)
    rows = read_csv(tmp_path / "s2" / "losses.csv")
    assert {r["phase"] for r in rows} == {"interact"}
    assert max(float(r["margin_loss"]) for r in rows) > 0
    assert step2.summary["counters"]["pretrain_updates"] == 0

    plain = train(tiny(prior_step1=False, prior_step2=False), tmp_path / "dqn")  # no demos needed
    assert plain.summary["variant"] == "dqn"
    assert "human" not in json.loads((tmp_path / "dqn" / "levels.json").read_text())


def test_run_directory_contents_and_counters(tmp_path, expert_demos):
    result = train(tiny(), tmp_path / "run", demos=expert_demos)
    ckpt = load_checkpoint(result.checkpoint)
    c = ckpt["counters"]
    assert c["phase"] == "done" and c["env_steps"] == 400 and c["pretrain_updates"] == 60
    # updates: step 1, then one every 4 env steps after the 100 observation frames
    assert c["updates"] == 60 + (400 - 100) // 4
    episodes = read_csv(tmp_path / "run" / "episodes.csv")
    assert [int(r["episode"]) for r in episodes] == list(range(1, len(episodes) + 1))
    assert sum(int(r["steps"]) for r in episodes) <= 400
    assert ckpt["env_spec"]["obs_mode"] == "state" and ckpt["env_spec"]["stack"] == 4
    levels = json.loads((tmp_path / "run" / "levels.json").read_text())
    assert levels["human"]["success"] == 1.0  # the expert's demonstrations
    # one torch thread by default: the same weights whatever the machine's cores
    assert result.summary["torch_threads"] == 1 == torch.get_num_threads()
    assert np.isfinite(levels["random"]["return"])


def test_refusals(tmp_path, expert_demos):
    with pytest.raises(CellsimError, match="needs demonstrations"):
        train(tiny(), tmp_path / "a")
    train(tiny(train_env_steps=150), tmp_path / "b", demos=expert_demos)
    with pytest.raises(CellsimError, match="already holds a run"):
        train(tiny(), tmp_path / "b", demos=expert_demos)
    with pytest.raises(CellsimError, match="no checkpoint"):
        train(tiny(), tmp_path / "c", demos=expert_demos, resume=True)
    with pytest.raises(CellsimError, match=r"does not exist|not found"):
        train(tiny(), tmp_path / "d", demos=tmp_path / "missing.npz")


def test_greedy_evaluations_keep_the_best_network(tmp_path, expert_demos):
    from agents.evaluate import episode_seeds, run_episode

    cfg = tiny(
        eval_interval_episodes=1,
        eval_episodes=2,
        train_env_steps=1200,
        seed=3,
        ensemble_size=1,  # best.pt: the single best network
    )
    result = train(cfg, tmp_path / "run", demos=expert_demos)
    rows = read_csv(tmp_path / "run" / "evaluations.csv")
    # one evaluation per episode after the observation frames, and one at the end
    assert len(rows) == result.summary["counters"]["evals"] >= 2
    scores = [(float(r["success"]), float(r["return"])) for r in rows]
    flagged = [i for i, r in enumerate(rows) if r["best"] == "1"]
    assert flagged[0] == 0
    assert all(scores[i] > max(scores[:i]) for i in flagged[1:])
    best = max(scores)
    # best.pt is that network: replaying the held-out episodes gives the same score
    policy = load_policy(tmp_path / "run" / "best.pt", threads=None)
    env = cellsim.make_env(**cfg.env_kwargs())
    played = [run_episode(policy, env, s) for s in episode_seeds(EVAL_SEED_ROOT + 3, 2)]
    assert np.mean([e.success for e in played]) == best[0]
    assert np.mean([e.ret for e in played]) == pytest.approx(best[1], abs=1e-4)
    counters = load_checkpoint(tmp_path / "run" / "best.pt")["counters"]
    assert counters["best_success"] == best[0]


def test_learning_rate_decays_linearly_over_the_budget(tmp_path, expert_demos):
    cfg = tiny(lr_end_fraction=0.1, learning_rate=1e-3)
    train(cfg, tmp_path / "run", demos=expert_demos)
    lr = load_checkpoint(tmp_path / "run" / "model.pt")["optimizer"]["param_groups"][0]["lr"]
    # last update at env step 400 of 400: lr = 1e-3 · (1 − 0.9 · 1)
    assert lr == pytest.approx(1e-4, rel=0.02)
    with pytest.raises(ValueError, match="lr_end_fraction"):
        tiny(lr_end_fraction=0.0)


def test_resume_never_replaces_a_newer_best_network_with_a_worse_one(tmp_path, expert_demos):
    import torch

    from agents.dqn.checkpoint import save_checkpoint

    cfg = tiny(eval_interval_episodes=1, eval_episodes=2, train_env_steps=1200, seed=3)
    train(cfg, tmp_path / "run", demos=expert_demos)
    kept = load_checkpoint(tmp_path / "run" / "best.pt")["counters"]
    before = (kept["best_success"], kept["best_return"])
    # As if killed after best.pt was written but before the checkpoint recorded it: the
    # checkpoint knows of no evaluation yet and has budget left.
    ckpt = torch.load(tmp_path / "run" / "model.pt", weights_only=True)
    ckpt["counters"].update(phase="interact", best_success=-1.0, best_return=-1e9)
    resumed_at = ckpt["counters"]["episodes"]
    ckpt["config"]["train_env_steps"] = ckpt["counters"]["env_steps"] + 1500
    save_checkpoint(tmp_path / "run" / "model.pt", {k: v for k, v in ckpt.items() if k != "format"})
    train(cfg, tmp_path / "run", demos=expert_demos, resume=True)
    rows = read_csv(tmp_path / "run" / "evaluations.csv")
    later = [r for r in rows if int(r["episode"]) > resumed_at]
    assert later
    for r in later:  # a network became best.pt only by beating the one kept before the kill
        if r["best"] == "1":
            assert (float(r["success"]), float(r["return"])) > before
    kept = load_checkpoint(tmp_path / "run" / "best.pt")["counters"]
    assert (kept["best_success"], kept["best_return"]) >= before


def test_failed_scenes_are_replayed_until_solved(tmp_path):
    # 15-step episodes never rotate the cell: every episode fails
    base = {
        "prior_step1": False,
        "prior_step2": False,
        "max_episode_steps": 15,
        "hard_start_fraction": 0.0,  # every episode a replay or a new scene of any start
    }
    cfg = tiny(**base, train_env_steps=300, replay_failed_fraction=1.0)
    train(cfg, tmp_path / "replay")
    seeds = [int(r["seed"]) for r in read_csv(tmp_path / "replay" / "episodes.csv")]
    assert len(seeds) == 20
    # every episode after the first replays one of the kept failures: the first seed recurs
    # and only the first one is new
    assert len(set(seeds)) == 1

    train(tiny(**base, train_env_steps=300, replay_failed_fraction=0.0), tmp_path / "fresh")
    fresh = [int(r["seed"]) for r in read_csv(tmp_path / "fresh" / "episodes.csv")]
    assert len(set(fresh)) == len(fresh) == 20


def test_hard_starts_draw_scenes_far_from_the_target(tmp_path):
    # every episode's logged seed rebuilds its scene: with hard_start_fraction = 1 each starts
    # at least 110° from three o'clock, without it some start nearer
    base = {"prior_step1": False, "prior_step2": False, "max_episode_steps": 15}
    env = cellsim.make_env(stack=1, obs_mode="state")

    def starts(run):
        rows = read_csv(tmp_path / run / "episodes.csv")
        return [abs(env.reset(seed=int(r["seed"]))[1]["polar_angle_deg"]) for r in rows]

    train(tiny(**base, hard_start_fraction=1.0), tmp_path / "hard")
    hard = starts("hard")
    assert len(hard) == 26 and min(hard) >= 110.0
    train(tiny(**base, hard_start_fraction=0.0), tmp_path / "any")
    assert min(starts("any")) < 110.0


def test_recorded_demonstrations_store_the_excess_force_where_the_cell_turned(expert_demos):
    # recorded demonstrations: an excess where the cell turned (a press straight at the centre
    # can pass the threshold without turning it: rare), never above F_I
    demos = load_demo_arrays(expert_demos)
    excess, force = demos["excess_force_n"], demos["force_n"]
    turned = np.diff(demos["states"][:, 2:4], axis=0)  # the polar body's direction moved
    moved = np.any(np.abs(turned) > 1e-7, axis=1)[demos["next_frame"] - 1]
    assert (excess > 0).sum() > 0.5 * moved.sum() > 0
    assert (excess[~moved] > 0).sum() <= 0.01 * (excess > 0).sum()
    assert np.all(excess >= 0.0) and np.all(excess <= force)


def test_stroke_memory_trains_and_evaluates_with_the_memory_fields(tmp_path, expert_demos):
    from agents.evaluate import run_episode

    result = train(tiny(stroke_memory=True), tmp_path / "run", demos=expert_demos)
    spec = load_checkpoint(result.checkpoint)["env_spec"]
    assert spec["obs_shape"] == [4, 17] and spec["env_kwargs"]["stroke_memory"] is True
    policy = load_policy(result.checkpoint)
    assert policy.env_options == {"stroke_memory": True}
    # evaluate builds the env the network needs (a 13-field env would be refused) ...
    report = evaluate(str(result.checkpoint), episodes=2, seed=5)
    # ... and plays exactly what the policy plays in a stroke-memory env by hand
    env = cellsim.make_env(stack=4, obs_mode="state", stroke_memory=True)
    seeds = [e.seed for e in report.episodes]
    assert [run_episode(policy, env, s) for s in seeds] == report.episodes
    with pytest.raises(CellsimError, match="trained on observations of shape"):
        run_episode(policy, cellsim.make_env(stack=4, obs_mode="state"), seeds[0])


def test_stroke_memory_needs_demonstrations_that_stored_it(tmp_path, expert_demos):
    from agents.demos import DEMOS_FORMAT

    data = load_demo_arrays(expert_demos)
    full = with_stroke_memory(data)
    assert full["states"].shape == (len(data["states"]), 17)
    assert np.array_equal(full["states"][:, 13:], data["memory"])
    old = tmp_path / "old.npz"
    arrays = {k: v for k, v in data.items() if k != "memory"}
    np.savez(old, format=np.array(DEMOS_FORMAT), stack=1, policy="x", **arrays)
    with pytest.raises(CellsimError, match=r"old\.npz have no stroke memory"):
        train(tiny(stroke_memory=True), tmp_path / "run", demos=old)
    with pytest.raises(ValueError, match="stroke_memory"):
        preset("fast", "pixels").replace(stroke_memory=True)


# every action random, no demonstrations, no evaluation, every episode a new scene: runs that
# differ only in how rewards are weighed take the same actions
RANDOM_ACTIONS = dict(
    prior_step1=False,
    prior_step2=False,
    epsilon_start=1.0,
    epsilon_end=1.0,
    train_env_steps=0,
    eval_interval_episodes=0,
    replay_failed_fraction=0.0,
)


def test_force_weight_scale_logs_the_papers_returns(tmp_path, monkeypatch):
    # the tip starts touching the cell and every action is random, with no update before the
    # end: both runs take the same actions, so the logged returns (Eq. 5 with the paper's
    # weights) must agree although one run trains on a force penalty 4× the paper's
    monkeypatch.setattr(cellsim.task, "TIP_START_X_UM", (66.5, 68.5))
    monkeypatch.setattr(cellsim.task, "TIP_START_Y_UM", (-5.0, 5.0))
    kw = dict(RANDOM_ACTIONS, learning_starts=10**6, train_episodes=3, max_episode_steps=80)
    paper = read_csv(train(tiny(**kw), tmp_path / "a").out_dir / "episodes.csv")
    scaled = read_csv(
        train(tiny(force_weight_scale=4.0, **kw), tmp_path / "b").out_dir / "episodes.csv"
    )
    assert sum(float(r["total_force_n"]) for r in paper) > 0  # the runs did press on the cell
    for a, b in zip(paper, scaled, strict=True):
        assert a["total_force_n"] == b["total_force_n"]
        assert float(b["return"]) == pytest.approx(float(a["return"]), abs=1e-9)
    cfg = load_checkpoint(tmp_path / "b" / "model.pt")["config"]
    assert cfg["force_weight_scale"] == 4.0


def test_exit_penalty_is_in_the_replayed_rewards_only(tmp_path, monkeypatch):
    # the tip starts 1 µm from the right edge of the field of view and every action is random,
    # so both runs take the same actions and leave the field of view alike (the updates, which
    # write replay.npz with each checkpoint, do not choose the actions)
    monkeypatch.setattr(cellsim.task, "TIP_START_X_UM", (189.0, 189.5))
    monkeypatch.setattr(cellsim.task, "TIP_START_Y_UM", (-5.0, 5.0))
    kw = dict(
        RANDOM_ACTIONS,
        learning_starts=5,
        train_frequency=1,
        checkpoint_interval=5,
        train_episodes=12,
        max_episode_steps=40,
        hard_start_fraction=0.0,
    )
    runs = {}
    for name, penalty in (("paper", 0.0), ("penalised", 5.0)):
        out = train(tiny(exit_penalty=penalty, **kw), tmp_path / name).out_dir
        with np.load(out / "replay.npz") as z:
            runs[name] = (read_csv(out / "episodes.csv"), z["rewards"].copy(), z["terminated"])
    (rows_a, rewards_a, term), (rows_b, rewards_b, _) = runs["paper"], runs["penalised"]
    assert sum(int(r["out_of_sight"]) for r in rows_a) >= 6  # they left the field of view
    # the logged returns are Eq. 5's; the replay memory has 5 less on each exit, nothing else
    for a, b in zip(rows_a, rows_b, strict=True):
        assert float(b["return"]) == pytest.approx(float(a["return"]), abs=1e-9)
    assert len(rewards_a) == len(rewards_b) and term.sum() >= 3
    diff = rewards_b - rewards_a
    np.testing.assert_allclose(diff[term], -5.0, atol=1e-6)  # every ending here is an exit
    np.testing.assert_allclose(diff[~term], 0.0, atol=1e-6)


def test_excess_force_is_charged_in_the_replayed_rewards_only(tmp_path, monkeypatch):
    # the tip starts just clear of the default cell (semi-axes 64 and 62.5 µm), 40° above its
    # major axis, where random moves press past the turning threshold; every action is random
    # (as above), so the runs take the same actions and the charged one stores less reward
    # where a move pressed harder than turning the cell needed
    monkeypatch.setattr(cellsim.task, "TIP_START_X_UM", (50.0, 50.5))
    monkeypatch.setattr(cellsim.task, "TIP_START_Y_UM", (41.2, 41.7))
    kw = dict(
        RANDOM_ACTIONS,
        randomize=False,
        learning_starts=5,
        train_frequency=1,
        checkpoint_interval=5,
        train_episodes=3,
        max_episode_steps=80,
    )
    runs = {}
    for name, scale in (("paper", 0.0), ("charged", 50.0)):
        out = train(tiny(excess_force_weight_scale=scale, **kw), tmp_path / name).out_dir
        with np.load(out / "replay.npz") as z:
            runs[name] = (read_csv(out / "episodes.csv"), z["rewards"].copy())
    (rows_a, rewards_a), (rows_b, rewards_b) = runs["paper"], runs["charged"]
    for a, b in zip(rows_a, rows_b, strict=True):
        assert float(b["return"]) == pytest.approx(float(a["return"]), abs=1e-9)
    diff = rewards_b - rewards_a
    assert len(diff) and np.all(diff <= 1e-9) and (diff < -1e-6).any()
    assert (diff < -1e-6).mean() < 0.9  # not every step: only those that turned the cell
    # a negative weight is refused with a one-line error
    with pytest.raises(ValueError, match=r"excess_force_weight_scale = -1\.0: must be ≥ 0"):
        tiny(excess_force_weight_scale=-1.0)


def test_force_budget_multiplier_steps():
    # over the budget it grows by lr x the relative overshoot, capped at 1 per step
    assert next_multiplier(2.0, 12.0, 10.0, 10.0, 200.0) == pytest.approx(4.0)
    assert next_multiplier(2.0, 50.0, 10.0, 10.0, 200.0) == pytest.approx(12.0)
    # under it, it shrinks, never below 0; never above the ceiling; a NaN force keeps it
    assert next_multiplier(2.0, 9.0, 10.0, 10.0, 200.0) == pytest.approx(1.0)
    assert next_multiplier(2.0, 5.0, 10.0, 10.0, 200.0) == 0.0
    assert next_multiplier(195.0, 20.0, 10.0, 10.0, 200.0) == 200.0
    assert next_multiplier(7.0, float("nan"), 10.0, 10.0, 200.0) == 7.0
    # evaluations rank by success, then by the least overshoot, then by return
    a = {"success": 0.98, "over": 0.1, "return": 50.0}
    assert evaluation_rank(a) > evaluation_rank({**a, "over": 0.2, "return": 60.0})
    assert evaluation_rank(a) < evaluation_rank({**a, "success": 1.0, "over": 0.5})
    assert evaluation_rank(a) < evaluation_rank({**a, "return": 51.0})
    assert evaluation_rank({"success": 1.0, "return": 5.0}) == (1.0, 0.0, 5.0)  # no budget
    with pytest.raises(ValueError, match=r"force_budget_fraction = -0\.5: must be ≥ 0"):
        tiny(force_budget_fraction=-0.5)


def test_force_budget_charges_the_current_multiplier_on_the_stored_excess(
    tmp_path, expert_demos, monkeypatch
):
    import agents.dqn.agent as agent_module
    import agents.dqn.callbacks as callbacks_module
    from agents.demos import DEMOS_FORMAT
    from agents.dqn.buffers import MixedSampler
    from cellsim.task import RewardWeights

    with pytest.raises(ValueError, match="needs greedy evaluations"):
        tiny(force_budget_fraction=1.0, eval_interval_episodes=0)
    old = {k: v for k, v in load_demo_arrays(expert_demos).items() if k != "excess_force_n"}
    np.savez(tmp_path / "old.npz", format=np.array(DEMOS_FORMAT), stack=1, policy="x", **old)
    with pytest.raises(CellsimError, match=r"old\.npz lack the per-step excess_force_n"):
        train(tiny(force_budget_fraction=1.0), tmp_path / "b", demos=tmp_path / "old.npz")
    raw, seen = [], []  # the sampled batches, and the batches the loss saw
    sample, loss = MixedSampler.sample, agent_module.dqn_loss

    def spy_sample(self, rng):
        raw.append(sample(self, rng))
        return raw[-1]

    def spy_loss(online, target, batch, *args, **kwargs):
        seen.append(batch)
        return loss(online, target, batch, *args, **kwargs)

    monkeypatch.setattr(MixedSampler, "sample", spy_sample)
    monkeypatch.setattr(agent_module, "dqn_loss", spy_loss)
    # the greedy evaluations play scripted operators in turn, one per evaluation (a tiny
    # network solves no cell, and with no success there is no force to step the multiplier)
    from itertools import count

    from agents.evaluate import run_episode
    from agents.policies import make_policy

    players = [make_policy(name) for name in ("probing-expert", "expert", "noisy-expert")]
    calls = count()

    def play(_policy, env, seed):
        return run_episode(players[next(calls) // 2 % 3], env, seed)  # eval_episodes = 2

    monkeypatch.setattr(callbacks_module, "run_episode", play)
    # a budget a tenth of the demonstrator's force: the multiplier can only grow
    cfg = tiny(
        demo_policy="expert",  # the demonstrations' recorder
        force_budget_fraction=0.1,
        eval_interval_episodes=1,
        eval_episodes=2,
        train_env_steps=2000,
        ensemble_size=3,
    )
    train(cfg, tmp_path / "run", demos=expert_demos)
    rows = read_csv(tmp_path / "run" / "evaluations.csv")
    counters = load_checkpoint(tmp_path / "run" / "model.pt")["counters"]
    # the budget: a tenth of the demonstrator's force on the evaluations' own scenes
    env_kwargs = {"randomize": cfg.randomize, "max_episode_steps": 500}
    reference = evaluate(cfg.demo_policy, 2, EVAL_SEED_ROOT + cfg.seed, 1, env_kwargs).summary()
    budget = counters["force_budget_n"]
    assert budget == pytest.approx(0.1 * reference["mean_total_force_n"])
    # each evaluation steps the multiplier from its logged force
    multiplier, steps = 0.0, []
    for r in rows:
        multiplier = next_multiplier(multiplier, float(r["total_force_n"]), budget)
        steps.append(multiplier)
        assert float(r["force_multiplier"]) == pytest.approx(multiplier)
    # they press about 10x the budget: the overshoot is clipped to 1, +MULTIPLIER_LR each time
    expected = [min(MULTIPLIER_LR * (i + 1), 200.0) for i in range(len(rows))]
    assert len(rows) >= 4 and steps == pytest.approx(expected)
    assert counters["force_multiplier"] == pytest.approx(steps[-1])
    # the loss saw the returns less multiplier x Eq. 5's force weight x the stored excess;
    # the multiplier is 0 before the first evaluation, then one of the evaluations' values
    assert len(raw) == len(seen) > 0
    used = set()
    for a, b in zip(raw, seen, strict=True):
        charged = a.cost_returns > 1e-7  # float32 returns: the ratio is exact enough here
        if not charged.any():
            continue
        ratio = (b.returns - a.returns)[charged] / a.cost_returns[charged]
        m = float(ratio.mean()) / RewardWeights().force_per_n
        np.testing.assert_allclose(ratio, m * RewardWeights().force_per_n, rtol=1e-3, atol=1)
        used.add(round(m, 3))
    assert used - {0.0} and used <= {0.0, *(round(m, 3) for m in steps)}
    # the agent's replay stores each step's excess force, on the steps that pressed past it
    with np.load(tmp_path / "run" / "replay.npz") as z:
        costs = z["costs"]
    assert 0 < (costs > 0).sum() < 0.5 * len(costs) and costs.max() < 1e-4

    # the evaluations rank by success, then by overshoot, then by return
    def key(r):
        force = float(r["total_force_n"])
        over = max(0.0, force / budget - 1.0) if np.isfinite(force) else np.inf
        return (float(r["success"]), -over, float(r["return"]))

    flagged = [i for i, r in enumerate(rows) if r["best"] == "1"]
    assert flagged[0] == 0
    assert all(key(rows[i]) > max(map(key, rows[:i])) for i in flagged[1:])
    snaps = torch.load(tmp_path / "run" / "snapshots.pt", weights_only=True)["snapshots"]
    best3 = sorted(map(key, rows), reverse=True)[:3]
    kept = [(e["success"], -e["over"], e["return"]) for e in snaps]
    np.testing.assert_allclose(kept, best3, rtol=1e-9)
    assert len({round(k[1], 6) for k in map(key, rows)}) >= 3  # the overshoots differ


def test_force_budget_is_set_against_the_recorder_of_the_demonstrations(tmp_path, expert_demos):
    from agents.demos import DEMOS_FORMAT, load_demos

    # recorded by the expert, but the budget would be measured on the probing expert
    assert tiny().demo_policy == "probing-expert"
    with pytest.raises(
        CellsimError,
        match=r"expert30\.npz were recorded by expert, but demo_policy is probing-expert: .*"
        r"--set demo_policy=expert$",
    ):
        train(tiny(force_budget_fraction=0.9), tmp_path / "a", demos=expert_demos)
    assert not (tmp_path / "a" / "model.pt").exists()  # refused before any training
    # without a budget the recorder does not matter
    train(tiny(train_env_steps=100), tmp_path / "b", demos=expert_demos)
    # a person's demonstrations cannot replay the evaluations' scenes: the budget is a fraction
    # of their own mean total force over their successful episodes
    data = load_demos(expert_demos).arrays()
    data["episode_success"] = data["episode_success"].copy()
    data["episode_success"][::3] = False  # the failed ones do not count
    np.savez(tmp_path / "human.npz", format=np.array(DEMOS_FORMAT), stack=1, policy="human", **data)
    train(
        tiny(force_budget_fraction=0.5, train_env_steps=100), tmp_path / "c", tmp_path / "human.npz"
    )
    counters = load_checkpoint(tmp_path / "c" / "model.pt")["counters"]
    solved = data["episode_total_force_n"][data["episode_success"]]
    assert counters["force_budget_n"] == pytest.approx(0.5 * solved.mean(), rel=1e-12)
    assert abs(solved.mean() / data["episode_total_force_n"].mean() - 1) > 1e-3  # not all of them
    data["episode_success"][:] = False
    np.savez(tmp_path / "none.npz", format=np.array(DEMOS_FORMAT), stack=1, policy="human", **data)
    with pytest.raises(CellsimError, match="recorded by 'human' have no successful episode"):
        train(tiny(force_budget_fraction=0.5), tmp_path / "d", demos=tmp_path / "none.npz")


def test_best_pt_is_an_ensemble_of_the_final_and_the_best_evaluated_networks(
    tmp_path, expert_demos
):
    import torch

    from agents.dqn.checkpoint import build_network

    cfg = tiny(
        eval_interval_episodes=1,
        eval_episodes=2,
        train_env_steps=1200,
        max_episode_steps=100,
        seed=3,
        ensemble_size=3,
    )
    result = train(cfg, tmp_path / "run", demos=expert_demos)
    rows = read_csv(tmp_path / "run" / "evaluations.csv")
    assert len(rows) >= 4
    best = load_checkpoint(tmp_path / "run" / "best.pt")
    members = best["ensemble"]
    assert len(members) == 3
    final = load_checkpoint(tmp_path / "run" / "model.pt")["network"]
    assert all(torch.equal(members[0][k], final[k]) for k in final)  # the final network first
    # the candidates kept are the three best evaluations (success, then return)
    snaps = torch.load(tmp_path / "run" / "snapshots.pt", weights_only=True)["snapshots"]
    scores = sorted(((float(r["success"]), float(r["return"])) for r in rows), reverse=True)
    kept = [x for e in snaps for x in (e["success"], e["return"])]
    assert kept == pytest.approx([x for score in scores[:3] for x in score])
    others = [e["network"] for e in snaps if e["update"] != int(rows[-1]["update"])][:2]
    for got, want in zip(members[1:], others, strict=True):
        assert all(torch.equal(got[k], want[k]) for k in want)
    episodes = result.summary["ensemble_episodes"]
    assert episodes[0] == result.summary["counters"]["episodes"] and len(episodes) == 3
    # the policy acts on the members' mean Q-values
    policy = load_policy(tmp_path / "run" / "best.pt", threads=None)
    obs, _ = cellsim.make_env(**cfg.env_kwargs()).reset(seed=5)
    nets = [build_network({**best, "network": m}) for m in members]
    with torch.no_grad():
        q = torch.stack([n(torch.as_tensor(obs)[None])[0] for n in nets]).mean(0).numpy()
    np.testing.assert_allclose(policy.q_values(obs), q, rtol=1e-6)
    assert not np.allclose(q, nets[0](torch.as_tensor(obs)[None])[0].detach().numpy())


def test_the_same_seed_gives_identical_weights_and_another_seed_does_not(tmp_path, expert_demos):
    # budgets in env steps and updates only (no wall-clock limit): a seed means one run
    nets = {}
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        result = train(tiny(seed=seed), tmp_path / name, demos=expert_demos)
        nets[name] = load_checkpoint(result.checkpoint)["network"]
    assert nets["a"].keys() == nets["b"].keys()
    assert all(torch.equal(nets["a"][k], nets["b"][k]) for k in nets["a"])
    assert not all(torch.equal(nets["a"][k], nets["c"][k]) for k in nets["a"])


def test_a_killed_and_resumed_run_ends_with_the_weights_of_an_uninterrupted_one(
    tmp_path, expert_demos, monkeypatch
):
    from agents.dqn.train import Run

    # checkpoints every 20 updates, each at the next episode start: the resumed run replays
    # that episode's scene with the generators, replay memory and counters of that moment
    cfg = tiny(
        seed=2,
        train_env_steps=900,
        max_episode_steps=60,
        checkpoint_interval=20,
        eval_interval_episodes=3,
        eval_episodes=2,
    )
    whole = load_checkpoint(train(cfg, tmp_path / "whole", demos=expert_demos).checkpoint)
    save, saved = Run.save, []

    def save_then_die(run, scene=None):
        save(run, scene)
        saved.append(scene)
        if scene is not None and len([s for s in saved if s is not None]) == 3:
            raise KeyboardInterrupt  # killed right after its third step 2 checkpoint

    monkeypatch.setattr(Run, "save", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        train(cfg, tmp_path / "killed", demos=expert_demos)
    monkeypatch.setattr(Run, "save", save)
    mid = load_checkpoint(tmp_path / "killed" / "model.pt")["counters"]
    assert mid["phase"] == "interact" and 0 < mid["env_steps"] < 900
    resumed = train(cfg, tmp_path / "killed", demos=expert_demos, resume=True).checkpoint
    resumed = load_checkpoint(resumed)
    assert resumed["counters"]["updates"] == whole["counters"]["updates"]
    for key in ("network", "target"):
        assert all(torch.equal(resumed[key][k], whole[key][k]) for k in whole[key])
    seeds = [r["seed"] for r in read_csv(tmp_path / "killed" / "episodes.csv")]
    assert seeds == [r["seed"] for r in read_csv(tmp_path / "whole" / "episodes.csv")]


def test_the_target_network_is_synced_every_target_update_interval(tmp_path, expert_demos):
    cfg = tiny(prior_step2=False, target_update_interval=25, train_env_steps=200)
    ckpt = load_checkpoint(train(cfg, tmp_path / "run", demos=expert_demos).checkpoint)
    updates = ckpt["counters"]["updates"]  # 60 + (200 - 100) // 4 = 85: last sync at 75
    assert updates == 85
    assert not all(torch.equal(ckpt["target"][k], ckpt["network"][k]) for k in ckpt["network"])
    cfg = tiny(prior_step2=False, target_update_interval=17, train_env_steps=200)
    ckpt = load_checkpoint(train(cfg, tmp_path / "synced", demos=expert_demos).checkpoint)
    assert all(torch.equal(ckpt["target"][k], ckpt["network"][k]) for k in ckpt["network"])
