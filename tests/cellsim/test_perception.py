"""The state as an imperfect vision reads it: per-episode errors, the simulation untouched."""

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellsim
from cellsim.perception import PerceptionError, PerceptionOffsets


def _wrapped(**kw):
    return PerceptionError(cellsim.make_env(stack=1, obs_mode="state"), **kw)


def test_without_errors_the_observation_is_the_simulators():
    env = _wrapped(tip_um=0.0, cell_um=0.0, polar_deg=0.0)
    obs, info = env.reset(seed=3)
    assert info["perception"] == PerceptionOffsets()
    np.testing.assert_allclose(obs, env.unwrapped.state_vector(), atol=1e-6)


def test_errors_are_drawn_per_episode_from_the_seed_and_leave_the_scene_alone():
    env, plain = _wrapped(), cellsim.make_env(stack=1, obs_mode="state")
    _, a = env.reset(seed=5)
    plain.reset(seed=5)
    assert env.unwrapped.world.tip_um == plain.unwrapped.world.tip_um
    assert env.reset(seed=6)[1]["perception"] != a["perception"]
    assert env.reset(seed=5)[1]["perception"] == a["perception"]
    off = a["perception"]
    assert off.tip_um != (0.0, 0.0) and off.cell_um != 0.0 and off.polar_deg != 0.0
    # the episode keeps its offsets from step to step
    for action in (1, 2, 3):
        *_, info = env.step(action)
        assert info["perception"] == off


def test_a_cell_seen_larger_is_pressed_before_it_is_touched():
    env = _wrapped(tip_um=0.0, cell_um=0.0, polar_deg=0.0)
    env.reset(seed=1)
    world = env.unwrapped.world
    b = world.params.cell.semi_minor_um
    env.unwrapped.reset(seed=1, options={"pipette_tip_um": (0.0, b + 1.0)})  # 1 µm above it
    env.offsets = PerceptionOffsets(cell_um=3.0)
    seen = env.seen_world()
    assert seen.params.cell.semi_minor_um == pytest.approx(b + 3.0)
    contact = seen.move(0.0, 0.0)
    assert contact.in_contact and contact.indentation_um == pytest.approx(2.0, abs=0.2)
    assert not env.unwrapped.world.move(0.0, 0.0).in_contact
    env.offsets = PerceptionOffsets(tip_um=(0.5, -2.0), polar_deg=10.0)
    seen = env.seen_world()
    assert seen.tip_um == pytest.approx((0.5, b - 1.0))
    turned = math.degrees(seen.polar_angle_rad - env.unwrapped.world.polar_angle_rad)
    assert abs(turned - 10.0) <= 4 * 3.0  # plus the per-frame scatter (3° standard deviation)


# check_env says that it was handed a wrapper (it checks the env it is given all the same)
@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
def test_make_env_puts_it_under_the_stack_and_the_env_checks_pass():
    env = cellsim.make_env(obs_mode="state", perception_error=True)
    assert isinstance(env.env, PerceptionError)
    obs, _ = env.reset(seed=0)
    assert obs.shape == env.observation_space.shape and env.observation_space.contains(obs)
    check_env(_wrapped(), skip_render_check=True)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"obs_mode": "pixels"}, "state obs"), ({"obs_mode": "state", "tip_um": -1.0}, "tip_um")],
)
def test_bad_arguments_are_refused(kwargs, message):
    sd = {k: kwargs.pop(k) for k in ("tip_um",) if k in kwargs}
    with pytest.raises(ValueError, match=message):
        PerceptionError(cellsim.make_env(stack=1, **kwargs), **sd)
