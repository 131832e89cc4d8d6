from __future__ import annotations

import pytest

from agents.dqn.config import (
    VARIANTS,
    TrainConfig,
    build_config,
    load_toml,
    parse_overrides,
    preset,
    resolve_threads,
)
from cellsim.errors import CellsimError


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


@pytest.mark.parametrize(
    ("name", "obs"),
    [
        ("paper", "pixels"),
        ("paper", "state"),
        ("fast", "pixels"),
        ("fast", "state"),
        ("gentle", "state"),
    ],
)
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
        assert f"  {name} (" in text
    fast = TrainConfig.describe(preset("fast", "state"))
    assert "  obs_mode (state):" in fast and "  obs_mode (pixels):" in text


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


def test_budgets_are_counts_and_the_fast_state_recipe_buys_its_tuned_updates():
    fast = preset("fast", "state")
    step2 = (fast.train_env_steps - fast.learning_starts) // fast.train_frequency
    assert 57_000 <= fast.pretrain_updates + step2 <= 59_000  # ≈ 58,000, as tuned
    assert preset("fast", "pixels").estimator_updates == 10_000
    assert preset("gentle", "state").force_budget_fraction == 0.9
    with pytest.raises(ValueError, match="step 2 needs a budget"):
        fast.replace(train_env_steps=0)
    with pytest.raises(ValueError, match="recipe 'gentle' has 'state'"):
        preset("gentle", "pixels")


def test_every_field_declares_its_bounds_and_they_are_checked_alike():
    from dataclasses import fields

    assert len(fields(TrainConfig)) <= 50
    for f in fields(TrainConfig):
        assert f.metadata["help"]
    with pytest.raises(ValueError, match=r"lr_end_fraction = 0\.0: must be in \(0, 1\]"):
        TrainConfig(lr_end_fraction=0.0)
    with pytest.raises(ValueError, match=r"learning_rate = 0\.0: must be > 0"):
        TrainConfig(learning_rate=0.0)
    with pytest.raises(ValueError, match=r"hidden_sizes = \(8, 0\): must be ≥ 1"):
        TrainConfig(hidden_sizes=(8, 0))
    with pytest.raises(ValueError, match=r"demo_policy = 'me': expected one of expert\|"):
        TrainConfig(demo_policy="me")
    with pytest.raises(ValueError, match=r"gamma = nan"):
        TrainConfig(gamma=float("nan"))


def test_removed_parameters_are_named_and_old_configs_load_where_they_were_off():
    with pytest.raises(
        ValueError, match=r"^training parameter dueling was removed \(an experiment"
    ):
        preset("fast", "state").replace(dueling=True)
    with pytest.raises(ValueError, match="cellsim train --minutes"):
        preset("fast", "state").replace(time_limit_min=10)
    saved = {**preset("fast", "state").to_dict(), "ema_tau": 0.0, "dueling": False}
    assert TrainConfig.from_dict(saved) == preset("fast", "state")
    with pytest.raises(ValueError, match=r"ema_tau = 0\.01 was removed"):
        TrainConfig.from_dict({**saved, "ema_tau": 0.01})
    # a parameter that never changed the weights loads at any value, and cannot be set
    for episodes in (0, 20, 7):
        old = {**saved, "random_level_episodes": episodes}
        assert TrainConfig.from_dict(old) == preset("fast", "state")
    with pytest.raises(ValueError, match="random_level_episodes was removed"):
        preset("fast", "state").replace(random_level_episodes=20)


def test_the_default_turn_reading_is_the_kept_one_and_one_thread_is_the_default():
    assert TrainConfig().turn_threshold_deg == 0.4  # the moments, not the classifier
    assert TrainConfig().torch_threads == 1
