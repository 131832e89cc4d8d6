"""CellRotation-v0: gymnasium and SB3 conformance, determinism, reset options, Eq. 5 terms."""

import math
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import cellsim
from cellsim.env import MEMORY_FIELDS, STATE_FIELDS, CellRotationEnv
from cellsim.task import FIELD_OF_VIEW_UM


@pytest.mark.parametrize(
    ("obs_mode", "memory", "channel"),
    [("pixels", False, False), ("pixels", False, True), ("state", False, False),
     ("state", True, False)],
)  # fmt: skip
def test_gymnasium_check_env_without_warnings(obs_mode, memory, channel):
    env = gym.make("CellRotation-v0", obs_mode=obs_mode, stroke_memory=memory, channel_axis=channel)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_make_by_module_path_and_stacking():
    env = gym.make("cellsim:CellRotation-v0")
    assert isinstance(env.unwrapped, CellRotationEnv)
    stacked = cellsim.make_env(stack=4)
    obs, _ = stacked.reset(seed=3)
    assert obs.shape == (4, 80, 80) and obs.dtype == np.uint8
    assert all(np.array_equal(obs[0], obs[k]) for k in range(4))  # padded with the reset frame
    obs2, *_ = stacked.step(3)
    assert np.array_equal(obs2[:3], obs[1:]) and not np.array_equal(obs2[3], obs[3])
    state = cellsim.make_env(stack=1, obs_mode="state")
    o, _ = state.reset(seed=0)
    assert o.shape == (len(STATE_FIELDS),) and o.dtype == np.float32


def test_edge_margin_counts_the_steps_left_in_the_field_of_view():
    from cellsim.task import FIELD_OF_VIEW_UM, edge_margin_um

    x0, _, x1, y1 = FIELD_OF_VIEW_UM
    assert edge_margin_um((x0 + 7.0, 0.0)) == 7.0
    assert edge_margin_um((0.0, y1 - 3.0)) == 3.0
    assert edge_margin_um((x0, 0.0)) == 0.0 and edge_margin_um((x0 - 5.0, 0.0)) == 0.0
    assert edge_margin_um((0.0, 0.0)) == 50.0  # capped
    env = cellsim.make_env(obs_mode="state", stack=1)
    index = [f[0] for f in STATE_FIELDS].index("edge_margin")
    obs, _ = env.reset(seed=0, options={"pipette_tip_um": (x1 - 12.0, 0.0)})
    assert obs[index] == pytest.approx(1.2)
    for step in range(12):  # right: one step closer to the edge each time
        obs, _, terminated, _, info = env.step(4)
        assert obs[index] == pytest.approx((11 - step) / 10.0, abs=1e-6)
        assert not terminated
    _, _, terminated, _, info = env.step(4)  # past the edge
    assert terminated and info["out_of_sight"]


def test_a_channel_axis_makes_one_frame_an_image_for_sb3():
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = CellRotationEnv(channel_axis=True)
    assert env.observation_space.shape == (1, 80, 80)
    obs, _ = env.reset(seed=0)
    plain, _ = CellRotationEnv().reset(seed=0)
    assert obs.shape == (1, 80, 80) and np.array_equal(obs[0], plain)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "unconventional shape" warning
        sb3_check_env(env, warn=True)
    with pytest.warns(UserWarning, match="unconventional shape"):  # what it fixes
        sb3_check_env(CellRotationEnv(), warn=True)
    model = DQN("CnnPolicy", env, buffer_size=100, learning_starts=20, batch_size=8,
                seed=0, verbose=0, device="cpu")  # fmt: skip
    model.learn(total_timesteps=40)
    assert model.num_timesteps == 40


def test_channel_axis_needs_pixels_and_no_stack():
    with pytest.raises(ValueError, match="channel_axis = True needs obs_mode = 'pixels'"):
        CellRotationEnv(obs_mode="state", channel_axis=True)
    with pytest.raises(ValueError, match="the stack is already the channel axis"):
        cellsim.make_env(stack=4, channel_axis=True)
    assert cellsim.make_env(stack=1, channel_axis=True).observation_space.shape == (1, 80, 80)


@pytest.mark.slow
def test_sb3_check_env_and_dqn_cnn_learns():
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    sb3_check_env(cellsim.make_env(stack=4), warn=True)
    env = cellsim.make_env(stack=4)
    model = DQN(
        "CnnPolicy", env, buffer_size=500, learning_starts=50, train_freq=4, batch_size=16,
        seed=0, verbose=0, device="cpu",
    )  # fmt: skip
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    after = list(model.q_net.parameters())
    assert any(
        not np.allclose(b.numpy(), a.detach().numpy()) for b, a in zip(before, after, strict=True)
    )
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert 0 <= int(action) < 5


def rollout(env, seed, n=300):
    rng = np.random.default_rng(1234)
    obs, info = env.reset(seed=seed)
    out = [(obs.copy(), 0.0, info)]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(int(rng.integers(5)))
        out.append((obs.copy(), r, info))
        if term or trunc:
            obs, info = env.reset()
            out.append((obs.copy(), 0.0, info))
    return out


@pytest.mark.parametrize("obs_mode", ["pixels", "state"])
def test_same_seed_same_episode(obs_mode):
    a = rollout(CellRotationEnv(obs_mode=obs_mode), seed=11)
    b = rollout(CellRotationEnv(obs_mode=obs_mode), seed=11)
    assert len(a) == len(b)
    for (oa, ra, ia), (ob, rb, ib) in zip(a, b, strict=True):
        assert np.array_equal(oa, ob) and ra == rb and ia == ib


def test_different_seed_different_scene():
    e1, e2 = CellRotationEnv(), CellRotationEnv()
    e1.reset(seed=1)
    e2.reset(seed=2)
    assert e1.params != e2.params
    assert e1.world.tip_um != e2.world.tip_um
    assert e1.world.polar_angle_rad != e2.world.polar_angle_rad


def test_initial_scene_rules():
    env = CellRotationEnv()
    for seed in range(50):
        env.reset(seed=seed)
        x, y = env.world.tip_um
        assert 100.0 <= x <= 180.0 and -140.0 <= y <= 140.0
        assert abs(math.degrees(env.world.polar_angle_rad)) > 5.0
        p = env.params.to_dict()
        assert 8000.0 <= p["youngs_modulus_pa"] <= 12000.0


def test_reset_options_give_exactly_the_scene():
    env = CellRotationEnv()
    _, info = env.reset(
        seed=5,
        options={
            "params": {"youngs_modulus_pa": 9000.0, "ellipticity": 1.04},
            "polar_angle_deg": 123.0,
            "pipette_tip_um": (150.0, -20.0),
            "major_axis_angle_deg": 15.0,
        },
    )
    assert env.params.cell.youngs_modulus_pa == 9000.0
    assert env.params.cell.ellipticity == 1.04
    assert info["polar_angle_deg"] == pytest.approx(123.0)
    assert info["pipette_tip_um"] == (150.0, -20.0)
    assert math.degrees(env.world.major_axis_angle_rad) == pytest.approx(15.0)
    # unset fields still randomised, from the same stream as without options
    env2 = CellRotationEnv()
    env2.reset(seed=5)
    assert env.params.contact == env2.params.contact


def test_randomize_false_uses_nominal_parameters():
    env = CellRotationEnv(randomize=False)
    env.reset(seed=0)
    assert env.params == env.task.ranges.nominal()


@pytest.mark.parametrize(
    ("options", "fragment"),
    [
        ({"polar": 3}, "unknown reset option(s) 'polar'"),
        ({"params": {"youngs_modulus_pa": -1.0}}, "youngs_modulus_pa = -1.0"),
        ({"params": {"youngs_modulus_pa": math.nan}}, "params['youngs_modulus_pa']"),
        ({"params": {"stiffness": 1.0}}, "unknown parameter stiffness"),
        ({"polar_angle_deg": math.nan}, "polar_angle_deg"),
        ({"pipette_tip_um": (500.0, 0.0)}, "outside the field of view"),
        ({"pipette_tip_um": 3.0}, "pipette_tip_um: expected (x, y)"),
        ({"pipette_tip_um": (0.0, 0.0)}, "puts the pipette inside the cell"),
        ({"pipette_tip_um": (60.0, 0.0)}, "puts the pipette inside the cell"),
        ({"pipette_tip_um": (-120.0, 0.0)}, "puts the pipette inside the holding pipette"),
        ({"params": [1, 2]}, "params: expected a mapping"),
    ],
)
def test_bad_reset_options(options, fragment):
    with pytest.raises(ValueError) as info:
        CellRotationEnv().reset(seed=0, options=options)
    assert fragment in str(info.value)


def test_bad_actions_and_arguments():
    env = CellRotationEnv()
    env.reset(seed=0)
    for bad in (5, -1, 1.5, "up"):
        with pytest.raises(ValueError, match="is not an integer in"):
            env.step(bad)
    with pytest.raises(ValueError, match="obs_mode"):
        CellRotationEnv(obs_mode="rgb")
    with pytest.raises(ValueError, match="render_mode"):
        CellRotationEnv(render_mode="window")


# ---------------------------------------------------------------- reward terms (Eq. 5)
def fixed_env(polar_deg, tip, **kwargs):
    env = CellRotationEnv(randomize=False, **kwargs)
    env.reset(seed=0, options={"polar_angle_deg": polar_deg, "pipette_tip_um": tip})
    return env


def test_approach_and_retreat_terms():
    env = fixed_env(90.0, (170.0, 0.0))
    _, r, *_, info = env.step(3)  # left: 1 µm closer, 170 > 120 µm
    t = info["reward_terms"]
    assert t["approach"] == pytest.approx(0.1)
    assert t["time"] == -0.01 and t["force"] == 0.0 and t["rotation"] == 0.0
    assert r == pytest.approx(0.1 - 0.01)
    _, r, *_, info = env.step(4)  # right: retreat
    assert info["reward_terms"]["approach"] == pytest.approx(-0.1)
    env = fixed_env(90.0, (100.0, 0.0))  # inside 120 µm: no approach reward
    *_, info = env.step(3)
    assert info["reward_terms"]["approach"] == 0.0


def poke_top(env, depth):
    b = env.params.cell.semi_minor_um
    steps = round(env.world.tip_um[1] - (b - depth))
    for _ in range(steps):
        out = env.step(2)
    return out


def test_rotation_and_force_terms_and_success():
    env = fixed_env(10.0, (-30.0, 75.0))
    *_, info = poke_top(env, 7.0)
    assert info["in_contact"] and info["reward_terms"]["force"] == pytest.approx(
        -50_000 * info["force_n"]
    )
    _, r, term, trunc, info = env.step(4)  # slide right on top: clockwise, toward 0°
    turned = math.radians(-info["rotated_deg"])
    assert turned > 0
    assert info["reward_terms"]["rotation"] == pytest.approx(30.0 * turned, rel=1e-9)
    assert r == pytest.approx(sum(info["reward_terms"].values()))
    while not term:
        _, r, term, trunc, info = env.step(4)
    assert info["is_success"] and not trunc
    assert abs(info["polar_angle_deg"]) <= 5.0
    assert info["reward_terms"]["success"] == 20.0 and info["reward_terms"]["fail"] == 0.0
    env = fixed_env(-10.0, (-30.0, 75.0))  # polar below: clockwise turns away from target
    poke_top(env, 7.0)
    *_, info = env.step(4)
    assert info["reward_terms"]["rotation"] < 0


def test_stroke_memory_keeps_the_depth_that_turned_the_cell():
    env = fixed_env(10.0, (-30.0, 75.0), obs_mode="state", stroke_memory=True)
    plain = fixed_env(10.0, (-30.0, 75.0), obs_mode="state")
    assert env.observation_space.shape == (len(STATE_FIELDS) + len(MEMORY_FIELDS),) == (17,)
    col = {f[0]: i for i, f in enumerate(STATE_FIELDS + MEMORY_FIELDS)}
    n = len(STATE_FIELDS)

    def both(action):
        out, ref = env.step(action), plain.step(action)
        assert np.array_equal(out[0][:n], ref[0])  # the 13 usual fields are untouched
        return out

    deepest = 0.0
    while env.world.tip_um[1] > env.params.cell.semi_minor_um - 2.0:  # press 2 µm: no turn
        obs, *_, info = both(2)
        deepest = max(deepest, info["indentation_um"])
    assert info["in_contact"] and info["rotated_deg"] == 0.0 and deepest > 1.0
    assert obs[col["press_depth"]] == pytest.approx(deepest / 10.0, abs=1e-6)
    assert obs[col["turn_depth"]] == obs[col["turn_normal_cos"]] == 0.0
    while env.world.tip_um[1] > env.params.cell.semi_minor_um - 7.0:  # 7 µm, then slide
        both(2)
    obs, *_, info = both(4)
    assert info["rotated_deg"] != 0.0
    alpha = math.radians(info["contact_angle_deg"])
    assert obs[col["turn_depth"]] == pytest.approx(info["indentation_um"] / 10.0, abs=1e-6)
    assert obs[col["turn_normal_cos"]] == pytest.approx(math.cos(alpha), abs=1e-6)
    assert obs[col["turn_normal_sin"]] == pytest.approx(math.sin(alpha), abs=1e-6)
    assert obs[col["press_depth"]] == 0.0  # nothing pressed since the turn
    while info["in_contact"]:  # lift off (the first moves up may turn the cell again)
        obs, *_, info = both(1)
    memory = obs[n:].copy()
    assert memory[0] > 0.0
    for _ in range(5):  # away from the cell the memory stays
        obs, *_, info = both(1)
    assert np.array_equal(obs[n:], memory)
    obs, _ = env.reset(seed=0)
    assert not obs[n:].any()  # a new episode forgets
    with pytest.raises(ValueError, match="stroke_memory"):
        CellRotationEnv(obs_mode="pixels", stroke_memory=True)


def test_out_of_sight_fails():
    x1 = FIELD_OF_VIEW_UM[2]
    env = fixed_env(90.0, (x1, 0.0))
    _, r, term, trunc, info = env.step(4)
    assert term and not trunc and info["out_of_sight"]
    assert info["reward_terms"]["fail"] == -2.0
    assert r == pytest.approx(-2.0 - 0.01 - 0.1)  # also 1 µm of retreat


def test_leaving_the_field_of_view_fails_even_on_the_step_that_reaches_the_target(monkeypatch):
    # the paper: moving out of sight fails the task. With a tolerance that takes in the polar
    # body wherever it is, the step that leaves the field of view is a failure, not a success
    x1 = FIELD_OF_VIEW_UM[2]
    env = fixed_env(90.0, (x1, 0.0))
    monkeypatch.setattr(cellsim.task, "SUCCESS_TOLERANCE_DEG", 180.0)
    _, r, term, trunc, info = env.step(4)
    assert term and not trunc and info["out_of_sight"] and not info["is_success"]
    assert info["reward_terms"]["success"] == 0.0 and info["reward_terms"]["fail"] == -2.0
    assert r == pytest.approx(-2.0 - 0.01 - 0.1)  # no +20
    # the same tolerance inside the field of view: a success
    env = fixed_env(90.0, (150.0, 0.0))
    *_, term, _, info = env.step(0)
    assert term and info["is_success"] and not info["out_of_sight"]
    assert info["reward_terms"]["success"] == 20.0


def test_timeout_at_500_steps_with_penalty():
    env = fixed_env(90.0, (150.0, 0.0))
    for k in range(1, 501):
        _, r, term, trunc, info = env.step(0)
        assert not term
        if k < 500:
            assert not trunc
    assert trunc and info["reward_terms"]["fail"] == -2.0
    assert r == pytest.approx(-2.01)


def test_make_env_passes_a_longer_step_limit_to_the_env():
    # gym.make keeps max_episode_steps for its own TimeLimit; the env's own counter must get it
    env = cellsim.make_env(stack=1, obs_mode="state", max_episode_steps=520)
    env.reset(seed=0, options={"polar_angle_deg": 90.0, "pipette_tip_um": (150.0, 0.0)})
    assert env.unwrapped.task.max_episode_steps == 520
    for k in range(1, 521):
        *_, term, trunc, info = env.step(0)
        assert not term and trunc == (k == 520), k
    assert info["reward_terms"]["fail"] == -2.0


def test_custom_reward_weights():
    env = fixed_env(90.0, (170.0, 0.0), reward_weights={"time": -1.0, "approach_per_um": 0.0})
    _, r, *_ = env.step(3)
    assert r == -1.0


# ---------------------------------------------------------------- Eq. 4 through the env
def test_eq4_along_a_scripted_trajectory():
    env = fixed_env(100.0, (-40.0, 80.0))
    script = [2] * 24 + [4] * 30 + [1] * 3 + [4] * 10 + [2] * 6 + [3] * 20
    turned_steps = 0
    for a in script:
        *_, info = env.step(a)
        if info["rotated_deg"] != 0.0:
            turned_steps += 1
            assert info["force_n"] >= info["min_force_n"]
        elif info["in_contact"] and a in (3, 4) and info["force_n"] > 1.2 * info["min_force_n"]:
            pytest.fail("a tangential step with F_I clearly above F_I.min did not turn the cell")
    assert turned_steps > 20


# ---------------------------------------------------------------- frames and rendering
def test_one_micrometre_changes_the_frame_and_indentation_shows():
    env = fixed_env(90.0, (-20.0, 70.0))
    f0 = env._observe()
    *_, _ = env.step(2)
    f1 = env._observe()
    assert (f0 != f1).sum() > 0
    # poke 8 µm: pipette grey (60) now covers pixels that were cell grey (160)
    before = f1.copy()
    for _ in range(15):
        obs, *_ = env.step(2)
    newly_covered = (before >= 150) & (obs <= 70)
    assert newly_covered.sum() >= 5


def test_render_modes_headless():
    env = CellRotationEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 400, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5
    human = CellRotationEnv(render_mode="human")
    human.reset(seed=0)
    human.step(3)
    assert human.render() is None
    human.close()


def test_mu_is_drawn_as_mu_not_u():
    from cellsim.render import put_text

    def lit_rows(text):
        img = np.zeros((40, 60, 3), np.uint8)
        end = put_text(img, text, (5, 25), 0.5, (255, 255, 255))
        return img.max(axis=(1, 2)) > 100, end

    mu, mu_end = lit_rows("µ")
    u, u_end = lit_rows("u")
    assert mu_end == u_end  # the same advance: the rest of a line does not move
    assert mu[27:].any() and not u[27:].any()  # only µ's stem goes below the baseline (y 25)


def test_the_colour_view_labels_its_units_in_micrometres(monkeypatch):
    from cellsim import render

    texts = []
    monkeypatch.setattr(render, "put_text", lambda img, text, *a: texts.append(text))
    env = CellRotationEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.render()
    assert texts[:2] == ["F_I [µN]: 0", "d [µm]: 0"]


def test_the_docs_gif_example_is_reproducible(tmp_path, monkeypatch):
    import re
    from pathlib import Path

    page = Path(__file__).resolve().parents[2] / "docs" / "environment.md"
    blocks = re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), flags=re.S)
    code = next(b for b in blocks if "random.gif" in b)
    gifs = []
    for k in range(2):
        (tmp_path / str(k)).mkdir()
        monkeypatch.chdir(tmp_path / str(k))
        exec(compile(code, str(page), "exec"), {"__name__": "docs"})
        gifs.append((tmp_path / str(k) / "random.gif").read_bytes())
    assert gifs[0] == gifs[1]


def test_env_pickles_mid_episode():
    env = CellRotationEnv()
    env.reset(seed=4)
    for _ in range(5):
        env.step(3)
    clone = pickle.loads(pickle.dumps(env))
    a = [env.step(a)[1:4] for a in (3, 3, 2, 2)]
    b = [clone.step(a)[1:4] for a in (3, 3, 2, 2)]
    assert a == b


def test_reset_from_a_scene_file(tmp_path):
    from cellsim.scene import Scene, save_scene

    path = tmp_path / "cell.json"
    save_scene(
        Scene(
            params={"cell_minor_axis_um": 122.0, "ellipticity": 1.03},
            major_axis_angle_deg=20.0,
            polar_angle_deg=-135.0,
            pipette_tip_um=(160.0, 40.0),
            source={"image": "oocyte.png"},
        ),
        path,
    )
    env = CellRotationEnv()
    _, info = env.reset(seed=0, options={"scene": str(path), "polar_angle_deg": -130.0})
    assert env.params.cell.cell_minor_axis_um == 122.0 and env.params.cell.ellipticity == 1.03
    assert math.degrees(env.world.major_axis_angle_rad) == pytest.approx(20.0)
    assert info["pipette_tip_um"] == (160.0, 40.0)
    assert info["polar_angle_deg"] == pytest.approx(-130.0)  # explicit option wins
    from cellsim.errors import CellsimError

    with pytest.raises(CellsimError, match="cannot read scene"):
        env.reset(options={"scene": str(tmp_path / "missing.json")})


def test_a_scene_whose_needle_is_in_the_cell_is_refused(tmp_path):
    from cellsim.scene import Scene, save_scene

    path = tmp_path / "injection.json"  # a micrograph taken during an injection
    save_scene(Scene(params={}, major_axis_angle_deg=0.0, polar_angle_deg=90.0,
                     pipette_tip_um=(30.0, -20.0), source={}), path)  # fmt: skip
    env = CellRotationEnv()
    with pytest.raises(ValueError) as info:
        env.reset(seed=0, options={"scene": str(path)})
    message = str(info.value)
    assert message.startswith(f"reset option scene {str(path)!r}: ")
    assert "puts the pipette inside the cell" in message and "pipette_tip_um to null" in message
    _, info = env.reset(seed=0, options={"scene": str(path), "pipette_tip_um": (150.0, 0.0)})
    assert info["pipette_tip_um"] == (150.0, 0.0)  # an explicit start overrides the scene's


@pytest.mark.parametrize(
    ("polar_deg", "success"),
    [(4.9, True), (-4.9, True), (5.1, False), (-5.1, False), (355.1, True), (354.9, False)],
)
def test_the_success_tolerance_is_five_degrees_either_side_of_three_o_clock(polar_deg, success):
    # the tip far from the cell: "stay" leaves the polar body where it was put
    env = fixed_env(polar_deg, (150.0, 0.0))
    *_, term, trunc, info = env.step(0)
    assert info["is_success"] is success and term is success and not trunc
    assert info["reward_terms"]["success"] == (20.0 if success else 0.0)
