from __future__ import annotations

import pytest

from agents.dqn.config import (
    TUNED_UPDATES,
    VARIANTS,
    TrainConfig,
    budget_hint,
    build_config,
    load_toml,
    parse_overrides,
    preset,
    resolve_threads,
)
from cellsim.errors import CellsimError
from cellsim.task import RewardWeights


def test_paper_preset_is_the_paper():
    cfg = preset("paper", "pixels")
    assert (cfg.stack, cfg.network, cfg.batch_size, cfg.demo_fraction) == (4, "paper", 64, 0.4)
    assert (cfg.buffer_size, cfg.learning_starts, cfg.pretrain_updates) == (50_000, 5000, 10**6)
    assert (cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_anneal_frames) == (0.2, 1e-4, 200_000)
    assert cfg.train_episodes == 9000 and cfg.variant == "both"
    assert not cfg.double_dqn and cfg.n_step == 1 and cfg.margin_weight == 0.0
    # every episode a new scene drawn as the env draws it
    assert cfg.hard_start_fraction == 0.0 and cfg.replay_failed_fraction == 0.0
    assert preset("paper", "state").hard_start_fraction == 0.0
    assert preset("fast", "state").hard_start_fraction == 0.5
    assert preset("fast", "state").stroke_memory and not preset("paper", "state").stroke_memory
    # leaving the field of view costs Eq. 5's fail term alone in the paper preset
    assert preset("paper", "state").exit_penalty == 0.0 == preset("paper", "pixels").exit_penalty
    assert preset("fast", "state").exit_penalty == 20.0


@pytest.mark.parametrize("name", ["paper", "fast"])
@pytest.mark.parametrize("obs", ["pixels", "state"])
def test_presets_are_valid_for_both_observations(name, obs):
    cfg = preset(name, obs)
    assert cfg.obs_mode == obs
    # the fast pixel preset's Q-network is an MLP on the state estimator's reading of the frames
    assert (cfg.network == "mlp") == (obs == "state" or cfg.state_estimator)
    assert cfg.state_estimator == ((name, obs) == ("fast", "pixels"))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_overrides_are_coerced_and_validated():
    cfg = build_config("fast", "state", overrides=parse_overrides(
        ["hidden_sizes=64,32", "double_dqn=no", "pretrain_updates=1e3", "learning_rate=3e-4"]
    ))  # fmt: skip
    assert cfg.hidden_sizes == (64, 32)
    assert cfg.double_dqn is False
    assert cfg.pretrain_updates == 1000
    assert cfg.learning_rate == pytest.approx(3e-4)
    with pytest.raises(ValueError, match="did you mean gamma"):
        cfg.replace(gama=0.9)
    with pytest.raises(ValueError, match=r"gamma = 2\.0"):
        cfg.replace(gamma=2)
    with pytest.raises(ValueError, match="batch_size"):
        cfg.replace(batch_size="many")
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["gamma"])
    with pytest.raises(ValueError, match="mlp"):
        cfg.replace(network="paper")
    with pytest.raises(ValueError, match=r"force_weight_scale = -1\.0: must be ≥ 0"):
        cfg.replace(force_weight_scale=-1)


def test_force_weight_scale_changes_only_the_training_env():
    cfg = preset("paper", "state")
    assert cfg.force_weight_scale == 1.0 and "reward_weights" not in cfg.train_env_kwargs()
    assert preset("fast", "state").force_weight_scale == 10.0
    scaled = cfg.replace(force_weight_scale=4)
    weights = scaled.train_env_kwargs()["reward_weights"]
    assert weights.force_per_n == pytest.approx(4 * RewardWeights().force_per_n)
    assert weights.rotation_per_rad == RewardWeights().rotation_per_rad
    assert "reward_weights" not in scaled.env_kwargs()  # evaluations: the paper's reward


def test_variants_set_the_prior_flags():
    for name, (s1, s2) in VARIANTS.items():
        cfg = TrainConfig(prior_step1=s1, prior_step2=s2)
        assert cfg.variant == name
        assert cfg.uses_demos == (s1 or s2)


def test_toml_config(tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[train]\nbatch_size = 32\ndouble_dqn = true\nhidden_sizes = [8, 8]\n")
    cfg = build_config("paper", "state", toml_path=path, overrides={"batch_size": "16"})
    assert cfg.batch_size == 16  # --set wins over the file
    assert cfg.double_dqn and cfg.hidden_sizes == (8, 8)
    (tmp_path / "bad.toml").write_text("batch_size = = 3")
    with pytest.raises(CellsimError, match="not valid TOML"):
        load_toml(tmp_path / "bad.toml")
    with pytest.raises(CellsimError, match="not found"):
        load_toml(tmp_path / "missing.toml")


def test_describe_lists_every_field_with_help():
    text = TrainConfig.describe()
    for name in TrainConfig.__dataclass_fields__:
        assert f"  {name} (default" in text


def _summary(updates: int, by_time: bool = True, threads: int | None = None) -> dict:
    summary = {"counters": {"updates": updates}, "stopped_by_time_limit": by_time}
    if threads is not None:
        summary["torch_threads"] = threads
    return summary


def test_budget_hint_names_the_time_limit_that_buys_the_tuned_updates():
    tuned = TUNED_UPDATES[("fast", "state")]
    # half the tuned updates in 10 minutes: 20 minutes (rounded up) would buy them
    hint = budget_hint("fast", "state", _summary(tuned // 2 - 100), 10.0)
    assert hint is not None
    assert "--set time_limit_min=21" in hint
    assert f"{tuned // 2 - 100:,} updates in 10 min" in hint
    # close enough to the tuned count, not stopped by the clock, or an untuned preset: no hint
    assert budget_hint("fast", "state", _summary(int(0.85 * tuned)), 10.0) is None
    assert budget_hint("fast", "state", _summary(tuned // 2, by_time=False), 10.0) is None
    assert budget_hint("paper", "state", _summary(100), 10.0) is None
    assert budget_hint("fast", "pixels", _summary(100), 60.0) is None
    assert budget_hint("fast", "state", _summary(0), 10.0) is None
    # a time limit other than the preset's was chosen on purpose
    assert budget_hint("fast", "state", _summary(100), 0.5) is None


def test_budget_hint_names_the_threads_and_suggests_all_cores_when_a_run_used_fewer(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # this "machine" has 2 cores for the run
    half = TUNED_UPDATES[("fast", "state")] // 2
    one = budget_hint("fast", "state", _summary(half, threads=1), 10.0)
    assert "min on 1 torch thread;" in one and "--set torch_threads=0" in one and "all 2" in one
    two = budget_hint("fast", "state", _summary(half, threads=2), 10.0)
    assert "min on 2 torch threads;" in two and "torch_threads" not in two.split(";")[1]


def _fake_cpus(root, cores):
    """sysfs topology under ``root``: logical CPU i on physical core ``cores[i]``, package 0."""
    for cpu, core in enumerate(cores):
        topology = root / f"cpu{cpu}" / "topology"
        topology.mkdir(parents=True)
        (topology / "physical_package_id").write_text("0\n")
        (topology / "core_id").write_text(f"{core}\n")


def test_resolve_threads_counts_physical_cores_of_the_affinity(tmp_path, monkeypatch):
    import agents.dqn.config as config

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(config.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    monkeypatch.setattr(config, "SYSFS_CPU", tmp_path / "ht")
    _fake_cpus(tmp_path / "ht", [0, 0, 1, 1])  # two cores with two hyperthreads each
    assert resolve_threads(0) == 2
    monkeypatch.setattr(config, "SYSFS_CPU", tmp_path / "plain")
    _fake_cpus(tmp_path / "plain", [0, 1, 2, 3])
    assert resolve_threads(0) == 4
    monkeypatch.setattr(config.os, "sched_getaffinity", lambda pid: {1, 3}, raising=False)
    assert resolve_threads(0) == 2  # only the CPUs this process may run on
    monkeypatch.setattr(config, "SYSFS_CPU", tmp_path / "missing")
    assert resolve_threads(0) == 2  # no topology: logical CPUs
    assert resolve_threads(3) == 3  # an explicit count is kept
    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # a scheduler's share wins
    assert resolve_threads(0) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "many")  # not a count: ignored
    assert resolve_threads(0) == 2
    with pytest.raises(ValueError, match=r"torch_threads = -1: must be ≥ 0"):
        TrainConfig(torch_threads=-1)
