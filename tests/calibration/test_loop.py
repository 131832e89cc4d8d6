"""Vision in the loop (calibration.loop): geometry, the micrograph wrapper and its fallback."""

import json
import math
import pickle
import re
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import calibration.loop as loop
import cellsim
from agents.evaluate import run_episode
from agents.expert import ExpertPolicy
from calibration.detect import Expected
from calibration.loop import (
    SETUP_TIP_GATE_UM,
    SETUP_TIP_UM,
    MicrographObservation,
    MicrographRenderer,
    MicrographWrapper,
    geometry_from_world,
    species_proportions,
    wrap_micrograph,
)
from cellsim.cli import main
from cellsim.params import SimParams
from cellsim.task import FIELD_OF_VIEW_UM
from cellsim.world import World

ROOT = Path(__file__).resolve().parents[2]


def _angle_diff(a, b, period=360.0):
    return abs((a - b + period / 2) % period - period / 2)


def _world():
    return World(SimParams(), math.radians(100.0), (120.0, 30.0), math.radians(20.0))


def test_geometry_from_world_round_trip():
    world = _world()
    g = geometry_from_world(world)
    prop = species_proportions("porcine")
    b = world.params.cell.semi_minor_um
    assert g.zona_semi_axes_um == (world.params.cell.semi_major_um, b)
    assert g.zona_thickness_um == pytest.approx(prop.zona_thickness_per_semi_minor * b)
    assert g.cytoplasm_radius_um + g.zona_thickness_um < b
    assert g.holding.tip_face_x_um == world.holding_rect_um[2]
    r = MicrographRenderer(np.random.default_rng(1))
    shot = r.render(world)
    s = r.um_per_px
    h, w = shot.image.shape
    assert (h, w) == r.shape_px
    x0, y0, x1, y1 = FIELD_OF_VIEW_UM  # the whole field of view is in the image
    for corner in ((x0, y0), (x1, y1)):
        cx, cy = r.center_px[0] + corner[0] / s, r.center_px[1] - corner[1] / s
        assert 0 <= cx <= w - 1 and 0 <= cy <= h - 1
    t = shot.truth
    assert np.allclose(t["zona"]["center_px"], r.center_px, atol=1e-6)
    assert _angle_diff(t["zona"]["angle_deg"], 20.0, 180.0) < 0.5
    assert _angle_diff(t["polar_body"]["angle_deg"], 100.0) < 0.5
    tip = r.to_world_um(t["injection_pipette"]["tip_px"])
    assert math.dist(tip, world.tip_um) < 0.5 * s + 1e-6


def _perfect(env):
    """A detector that reads the simulator's truth (tests the wrapper's plumbing)."""

    def detector(image, s):
        world = env.unwrapped.world
        r = env.renderer

        def px(x, y):
            return (r.center_px[0] + x / s, r.center_px[1] - y / s)

        p = world.params
        _, y0, x1, y1 = world.holding_rect_um
        d_inj = p.pipettes.injection_outer_diameter_um
        return SimpleNamespace(
            um_per_px=s,
            cytoplasm=SimpleNamespace(center_px=r.center_px),
            zona=SimpleNamespace(
                center_px=r.center_px,
                axes_px=(p.cell.semi_major_um / s, p.cell.semi_minor_um / s),
                angle_deg=math.degrees(world.major_axis_angle_rad),
            ),
            polar_body=SimpleNamespace(
                center_px=px(*world.polar_body_center_um), radius_px=p.cell.polar_body_radius_um / s
            ),
            injection_pipette=SimpleNamespace(
                tip_px=px(*world.tip_um), outer_diameter_px=d_inj / s
            ),
            holding_pipette=SimpleNamespace(
                bbox_px=(0.0, *px(x1, y1)[1:], px(x1, y0)[0], px(x1, y0)[1]),
                outer_diameter_px=(y1 - y0) / s,
            ),
        )

    return detector


@pytest.fixture
def blank_images(monkeypatch):
    """Skip the (slow) micrograph synthesis where the detector does not read the image."""

    def fake(rng, style=None, shape=None, **kw):
        return SimpleNamespace(image=np.zeros(shape, np.uint8))

    monkeypatch.setattr(loop, "synthesize", fake)


@pytest.mark.parametrize("obs_mode", ["state", "pixels"])
def test_perfect_vision_sees_the_simulator(blank_images, obs_mode):
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode=obs_mode))
    env.detector = _perfect(env)
    obs, info = env.reset(seed=4)
    base = env.unwrapped
    for _ in range(30):
        assert env.observation_space.contains(obs)
        want = base.state_vector() if obs_mode == "state" else base._observe()
        assert np.abs(obs.astype(float) - want).max() <= (1e-5 if obs_mode == "state" else 1.0)
        obs, *_, info = env.step(3)
    assert info["vision_lost"] == 0 and info["vision_tip_error_um"] < 1e-9
    assert info["vision"]["frames"] == 31


def test_perfect_vision_plays_the_same_episode(blank_images):
    seed = 5
    plain = run_episode(ExpertPolicy(), cellsim.make_env(stack=1, obs_mode="state"), seed)
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    env.detector = _perfect(env)
    seen = run_episode(ExpertPolicy(), env, seed)  # the expert reads env.policy_view's world
    assert seen.vision_frames == seen.steps + 1 and seen.vision_lost_frames == 0
    assert (seen.success, seen.steps, seen.ret) == (plain.success, plain.steps, plain.ret)


def test_lost_structures_fall_back_to_the_last_detection(blank_images):
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    perfect = _perfect(env)
    env.detector = perfect
    first, _ = env.reset(seed=2)
    env.detector = lambda image, s: SimpleNamespace(
        um_per_px=s, zona=None, cytoplasm=None, polar_body=None,
        injection_pipette=None, holding_pipette=None,
    )  # fmt: skip
    obs, *_, info = env.step(3)  # the tip moved 1 µm left; vision does not see it
    assert np.array_equal(obs, first)
    assert info["vision_lost"] == 1 and set(info["vision_lost_structures"]) == set(loop.TRACKED)
    assert info["vision_tip_error_um"] == pytest.approx(1.0)
    assert env.policy_view.world.tip_um == pytest.approx(tuple(first[:2] * 100.0), abs=1e-4)
    # a detector that rejects the image (a blank one) counts every structure as lost
    from calibration.pipeline import detect

    env.detector = detect
    obs, *_, info = env.step(0)
    assert np.array_equal(obs, first) and info["vision_lost"] == 2
    env.detector = perfect
    obs, *_, info = env.step(0)
    assert info["vision_lost"] == 2 and info["vision_lost_structures"] == ()
    assert info["vision"] == {
        "frames": 4, "lost_frames": 2, "mean_tip_error_um": pytest.approx(0.5),
        "mean_polar_error_deg": pytest.approx(0.0, abs=1e-9),
    }  # fmt: skip


def test_before_any_detection_the_defaults_are_used(blank_images):
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    obs, info = env.reset(seed=0)  # blank image: nothing found
    assert info["vision_lost"] == 1
    assert tuple(obs[:2] * 100.0) == pytest.approx(loop.DEFAULT_TIP_UM)
    assert obs[2:4] == pytest.approx([0.0, 1.0], abs=1e-6)  # polar body at twelve o'clock


def test_wrapper_keeps_the_env_spaces_and_stack():
    from gymnasium.utils.env_checker import check_env

    plain = cellsim.make_env(stack=2, obs_mode="pixels")
    env = wrap_micrograph(cellsim.make_env(stack=2, obs_mode="pixels"), 0)
    assert env.observation_space == plain.observation_space
    assert isinstance(env.env, MicrographObservation) and env.stack_size == 2
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    assert env.get_wrapper_attr("policy_view").world.params is not None
    state = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"), 0)
    with warnings.catch_warnings():  # the checker warns that it is given a wrapper, as it is
        warnings.filterwarnings("ignore", message=".*different from the unwrapped")
        check_env(state, skip_render_check=True)
    with pytest.raises(ValueError, match="stacked"):
        MicrographObservation(cellsim.make_env(stack=2, obs_mode="state"))
    wrapper = pickle.loads(pickle.dumps(MicrographWrapper()))  # goes to worker processes
    assert isinstance(wrapper(cellsim.make_env(stack=1)), MicrographObservation)


def test_style_is_seeded_from_the_episode_seed(blank_images):
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    env.reset(seed=7)
    a = env.renderer.style
    env.reset(seed=8)
    assert env.renderer.style != a
    env.reset(seed=7)
    assert env.renderer.style == a


def test_cli_evaluate_observe_micrograph(capsys):
    args = ["evaluate", "--policy", "expert", "--episodes", "2", "--max-steps", "3", "--quiet"]
    assert main([*args, "--observe", "micrograph", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["observe"] == "micrograph" and got["episodes"] == 2
    assert 0.0 <= got["vision_failure_rate"] <= 1.0 and got["mean_tip_error_um"] >= 0.0
    assert main([*args, "--observe", "micrograph"]) == 0
    assert "vision failure rate" in capsys.readouterr().out
    assert main([*args, "--json"]) == 0
    assert "vision_failure_rate" not in json.loads(capsys.readouterr().out)


def test_layering_agents_and_calibration_do_not_import_each_other():
    pattern = {
        "agents": r"^\s*(from|import) calibration\b",
        "calibration": r"^\s*(from|import) agents\b",
    }
    for package, regex in pattern.items():
        for path in (ROOT / package).rglob("*.py"):
            text = path.read_text(encoding="utf-8")
            assert not re.search(regex, text, re.MULTILINE), path


def test_the_loop_reads_the_held_cell_not_a_neighbour():
    # episode 1's imaging style puts neighbouring oocytes in the field; a search of the whole
    # image takes one of them (test_expected.py), the loop's tracker keeps to the held cell
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    _, info = env.reset(seed=1)
    s = env.renderer.um_per_px
    assert math.dist(env._perception.origin_px, env.renderer.center_px) * s <= 9.0
    errors = [info["vision_tip_error_um"]]
    for _ in range(3):
        *_, info = env.step(3)
        errors.append(info["vision_tip_error_um"])
    assert max(errors) <= 9.0, errors  # measured: 4.5-5.6 µm (origin 5.3 µm off)
    assert "injection_pipette" not in info["vision_lost_structures"]


def test_the_needle_is_first_searched_where_the_set_up_starts_it():
    # this scene's JPEG blocks step along a whole row near the bottom border, a longer straight
    # line than the needle: the whole image's search took it (the tip 273 µm off)
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    _, info = env.reset(seed=1117353933592787484)
    assert info["vision_tip_error_um"] <= 4.0  # measured: 1.8 µm
    tip = Expected(env.renderer.to_px(SETUP_TIP_UM), SETUP_TIP_GATE_UM)
    assert env._tracker.expect_tip == tip


@pytest.mark.parametrize("seed", [2828272309339296825, 4213143709258834931])
def test_a_needle_whose_lower_wall_does_not_show_is_found_at_its_point(seed):
    # DIC with its shear along the needle hides the bevelled needle's lower wall: the rays
    # follow the upper wall to the heel, a diameter above the point (21 and 23 µm off before);
    # the bevel's face still shows, and the outline leads to the point
    env = MicrographObservation(cellsim.make_env(stack=1, obs_mode="state"))
    _, info = env.reset(seed=seed)
    assert env.renderer.style.modality == "dic"
    assert info["vision_tip_error_um"] <= 7.0  # measured: 3.1 and 4.6 µm
