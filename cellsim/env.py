"""Gymnasium environment ``CellRotation-v0``: robotic rotation of an oocyte (the paper, Sec. II).

Source: "Automatic Cell Rotation Method Based on Deep Reinforcement Learning", Sections II-B and
II-C. The physics is :class:`cellsim.world.World` (pymunk, Eq. 1-4) and the task rules and reward
(Eq. 5) are :class:`cellsim.task.CellRotationTask`; this module adapts them to gymnasium and draws
the observations (:mod:`cellsim.render`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from cellsim.errors import require
from cellsim.params import ParamRanges, SimParams, load_preset
from cellsim.render import FRAME_SIZE_PX, FrameRenderer
from cellsim.scene import load_scene
from cellsim.task import (
    ACTION_DELTAS_UM,
    FIELD_OF_VIEW_UM,
    MAX_EPISODE_STEPS,
    CellRotationTask,
    RewardWeights,
    TaskStep,
    edge_margin_um,
    in_field_of_view,
)
from cellsim.world import MoveResult, StartOverlapError, World

__all__ = ["MEMORY_FIELDS", "RESET_OPTIONS", "STATE_FIELDS", "CellRotationEnv", "state_fields"]

RENDER_SIZE_PX = 400
"""Side of the colour view of ``render_mode="rgb_array"`` and ``"human"`` [px]."""

STATE_FIELDS: tuple[tuple[str, str, float, float], ...] = (
    ("tip_x", "pipette tip x / 100 µm", -3.0, 3.0),
    ("tip_y", "pipette tip y / 100 µm", -3.0, 3.0),
    ("polar_cos", "cos of the polar body direction", -1.0, 1.0),
    ("polar_sin", "sin of the polar body direction", -1.0, 1.0),
    ("semi_major", "cell semi-major axis a / 100 µm", 0.0, 100.0),
    ("semi_minor", "cell semi-minor axis b / 100 µm", 0.0, 100.0),
    ("axis_cos2", "cos 2θ of the major-axis direction θ", -1.0, 1.0),
    ("axis_sin2", "sin 2θ of the major-axis direction θ", -1.0, 1.0),
    ("indentation", "indentation depth d / 10 µm", 0.0, 20.0),
    ("in_contact", "1 when the pipette indents the cell, else 0", 0.0, 1.0),
    ("normal_cos", "cos α of the contact normal (0 without contact)", -1.0, 1.0),
    ("normal_sin", "sin α of the contact normal (0 without contact)", -1.0, 1.0),
    ("edge_margin", "tip's distance to the field of view's nearest edge / 10 µm, ≤ 5", 0.0, 5.0),
)
"""Fields of the ``obs_mode="state"`` vector: (name, meaning, low, high)."""

MEMORY_FIELDS: tuple[tuple[str, str, float, float], ...] = (
    (
        "turn_depth",
        "indentation d that last turned the cell / 10 µm (0 before any turn)",
        0.0,
        20.0,
    ),
    ("turn_normal_cos", "cos α of the contact normal when the cell last turned", -1.0, 1.0),
    ("turn_normal_sin", "sin α of the contact normal when the cell last turned", -1.0, 1.0),
    ("press_depth", "deepest indentation since the cell last turned / 10 µm", 0.0, 20.0),
)
"""Fields appended to the state vector with ``stroke_memory=True``: (name, meaning, low, high)."""

RESET_OPTIONS = frozenset(
    {"params", "polar_angle_deg", "pipette_tip_um", "major_axis_angle_deg", "scene"}
)
"""Keys accepted in ``reset(options=...)``."""


def _finite(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"reset option {name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"reset option {name}: expected a finite number, got {value!r}")
    return v


def state_fields(world: World, contact: MoveResult | None) -> tuple[float, ...]:
    """The 13 fields of :data:`STATE_FIELDS` for a world and its last move's contact.

    Parameters
    ----------
    world : World
        The scene (tip, polar angle, cell axes and orientation).
    contact : MoveResult, optional
        The last move (None before the first).

    Returns
    -------
    tuple of float
        Scaled as the state observation: positions and axes in units of 100 µm, the
        indentation and the edge margin in units of 10 µm, angles as cosine and sine.
    """
    x, y = world.tip_um
    phi = world.polar_angle_rad
    th = world.major_axis_angle_rad
    p = world.params.cell
    on = contact is not None and contact.in_contact
    alpha = contact.contact_angle_rad if on else 0.0
    return (
        x / 100.0, y / 100.0, math.cos(phi), math.sin(phi),
        p.semi_major_um / 100.0, p.semi_minor_um / 100.0,
        math.cos(2.0 * th), math.sin(2.0 * th),
        (contact.indentation_um / 10.0) if on else 0.0, 1.0 if on else 0.0,
        math.cos(alpha) if on else 0.0, math.sin(alpha) if on else 0.0,
        edge_margin_um(world.tip_um) / 10.0,
    )  # fmt: skip


class CellRotationEnv(gym.Env):
    """Rotate an oocyte's polar body to three o'clock with an injection micropipette.

    ## Description
    A cell (the zona pellucida as an ellipse, minor axis 120-130 µm, ellipticity 1-1.05) is held
    by aspiration against a holding pipette on the left of the field of view. An injection
    pipette (a right-angled trapezoid pointing left, 20 µm thick) moves in 1 µm steps. When it
    indents the cell by d, it exerts F_I (Hertz, Eq. 1-2); when it moves while F_I is at least
    the minimum rotation force F_I.min of the contact angle (Eq. 3), the cell turns with it
    (Eq. 4). Contacts near three o'clock are self-locking. The task: bring the polar body within
    5° of three o'clock, quickly and with little force.

    ## Action Space
    ``Discrete(5)``: 0 stay, 1 up (+y), 2 down (−y), 3 left (−x), 4 right (+x); 1 µm per step.

    ## Observation Space
    ``obs_mode="pixels"`` (default): ``Box(0, 255, (80, 80), uint8)``, the abstract frame of
    Fig. 3(q) at 4 µm/px (background 0, holding pipette 100, cell 160, polar body 240, injection
    pipette 60, drawn anti-aliased with 1/16-px precision). Use :func:`cellsim.make_env` with
    ``stack=4`` for the paper's 4×80×80 input, or ``channel_axis=True`` for one frame as an image
    with a channel axis, ``(1, 80, 80)``.

    ``obs_mode="state"``: ``Box(float32, (13,))``:

    ===  ===========  =============================================  ======  =====
    idx  name         meaning                                         min     max
    ===  ===========  =============================================  ======  =====
    0    tip_x        pipette tip x / 100 µm                          -3      3
    1    tip_y        pipette tip y / 100 µm                          -3      3
    2    polar_cos    cos of the polar body direction                 -1      1
    3    polar_sin    sin of the polar body direction                 -1      1
    4    semi_major   cell semi-major axis a / 100 µm                 0       100
    5    semi_minor   cell semi-minor axis b / 100 µm                 0       100
    6    axis_cos2    cos 2θ, θ the major-axis direction              -1      1
    7    axis_sin2    sin 2θ                                          -1      1
    8    indentation  indentation depth d / 10 µm                     0       20
    9    in_contact   1 when the pipette indents the cell             0       1
    10   normal_cos   cos α of the contact normal (0 without contact) -1      1
    11   normal_sin   sin α of the contact normal (0 without contact) -1      1
    12   edge_margin  tip's distance to the nearest edge of the       0       5
                      field of view / 10 µm, capped at 5 (50 µm)
    ===  ===========  =============================================  ======  =====

    ``edge_margin`` resolves what the position fields (1 µm = 0.01) barely do: how many 1 µm
    steps are left before the tip leaves the field of view and the episode fails (the pixel
    observation shows it as the tip's distance to the frame's border).

    With ``stroke_memory=True`` four fields follow (``Box(float32, (17,))``), a memory of the
    episode that no stack of recent observations holds (:data:`MEMORY_FIELDS`):

    ===  ===============  ================================================  ======  =====
    idx  name             meaning                                           min     max
    ===  ===============  ================================================  ======  =====
    13   turn_depth       indentation d of the last move that turned the    0       20
                          cell / 10 µm (0 until the cell first turns)
    14   turn_normal_cos  cos α of the contact normal at that move (0)      -1      1
    15   turn_normal_sin  sin α of the contact normal at that move (0)      -1      1
    16   press_depth      deepest indentation since the cell last turned    0       20
                          / 10 µm (moves that did not turn it)
    ===  ===============  ================================================  ======  =====

    The cell's mechanics (E, μ, the aspiration pressure) are drawn anew for every episode and
    are not observed, so the depth at which a stroke turns the cell (Eq. 3) must be found by
    pressing; these fields keep what was found, as the probing expert
    (:class:`agents.expert.ProbingExpertPolicy`) and a human operator do.

    ## Rewards
    Eq. 5, six named terms, reported in ``info["reward_terms"]`` (weights from
    :class:`cellsim.task.RewardWeights`): ``success`` +20 on success; ``fail`` −2 when the tip
    leaves the field of view or at the step limit; ``time`` −0.01 per step; ``force``
    −50000·F_I (F_I in N); ``approach`` +0.1 per µm the tip gets closer to the cell centre while
    farther than 120 µm (negative when it retreats); ``rotation`` +30 per rad the polar body turns
    toward three o'clock (negative away from it).

    ## Starting State
    Parameters drawn uniformly from their ranges (``ranges``; the paper's porcine ranges by
    default, off with ``randomize=False``); the cell's major axis horizontal; the polar body at a
    uniformly random direction outside the 5° target zone; the tip uniformly in x ∈ [100, 180] µm,
    y ∈ [−140, 140] µm (the right side of the field of view, clear of the cell). The field of view
    is x ∈ [−130, 190] µm, y ∈ [−160, 160] µm around the cell centre
    (:data:`cellsim.task.FIELD_OF_VIEW_UM`). ``reset(options=...)`` sets any of these:
    ``params`` ({field: value}), ``polar_angle_deg``, ``pipette_tip_um`` ((x, y)),
    ``major_axis_angle_deg``, ``scene`` (a scene file from ``cellsim calibrate detect``; explicit
    options override it). A start whose injection pipette overlaps the cell or the holding
    pipette raises :class:`ValueError`.

    ## Episode End
    Terminated on success (polar body within 5° of three o'clock) or when the tip leaves the field
    of view (a failure, even on the step that brings the polar body into the target); truncated
    after ``max_episode_steps`` (500) steps, counted by the env itself, with the failure penalty
    included in that step's reward. Moves into the holding pipette are refused
    (``info["blocked"]``).

    ## Arguments
    ``gymnasium.make("CellRotation-v0", obs_mode="pixels", render_mode=None, ranges=None,
    randomize=True, reward_weights=None, max_episode_steps=500, preset=None, stroke_memory=False,
    channel_axis=False)``:
    ``ranges`` a :class:`cellsim.params.ParamRanges` or ``{field: (low, high)}``; ``preset`` a
    species preset name or TOML path (its nominal values and ranges); ``reward_weights`` a
    :class:`cellsim.task.RewardWeights` or a dict of its fields; ``stroke_memory`` the four
    memory fields of the state vector (``obs_mode="state"`` only); ``channel_axis`` a leading
    channel axis on the frame, ``Box(0, 255, (1, 80, 80), uint8)`` (``obs_mode="pixels"``
    only), the image layout of CNN policies such as Stable-Baselines3's ``CnnPolicy`` (a stack
    of frames, ``cellsim.make_env(stack=4)``, is already (4, 80, 80)). ``gymnasium.make`` keeps a
    ``max_episode_steps`` argument for its own ``TimeLimit`` wrapper and does not pass it on, so
    it can shorten the episodes but not lengthen them past the env's 500: set a longer limit with
    ``cellsim.make_env(max_episode_steps=...)`` or ``CellRotationEnv(max_episode_steps=...)``.

    ## Version History
    * v0: initial version, following the paper.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 30}  # noqa: RUF012 (gym API)

    def __init__(
        self,
        obs_mode: str = "pixels",
        render_mode: str | None = None,
        ranges: ParamRanges | Mapping[str, tuple[float, float]] | None = None,
        randomize: bool = True,
        reward_weights: RewardWeights | Mapping[str, float] | None = None,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        preset: str | Path | None = None,
        stroke_memory: bool = False,
        channel_axis: bool = False,
    ) -> None:
        if obs_mode not in ("pixels", "state"):
            raise ValueError(f"obs_mode = {obs_mode!r}: expected 'pixels' or 'state'")
        if stroke_memory and obs_mode != "state":
            raise ValueError("stroke_memory = True needs obs_mode = 'state'")
        if channel_axis and obs_mode != "pixels":
            raise ValueError("channel_axis = True needs obs_mode = 'pixels'")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode = {render_mode!r}: expected one of {self.metadata['render_modes']}"
            )
        base = load_preset(preset) if preset is not None else None
        if ranges is None:
            ranges = base.ranges if base is not None else ParamRanges()
        elif not isinstance(ranges, ParamRanges):
            ranges = ParamRanges(ranges=dict(ranges), base=base.params if base else SimParams())
        if reward_weights is None:
            reward_weights = RewardWeights()
        elif not isinstance(reward_weights, RewardWeights):
            reward_weights = RewardWeights(**dict(reward_weights))
        self.obs_mode = obs_mode
        self.stroke_memory = bool(stroke_memory)
        self.channel_axis = bool(channel_axis)
        self._memory = [0.0] * len(MEMORY_FIELDS)
        self.render_mode = render_mode
        self.task = CellRotationTask(
            ranges=ranges,
            randomize=bool(randomize),
            weights=reward_weights,
            max_episode_steps=int(max_episode_steps),
        )
        self.action_space = spaces.Discrete(len(ACTION_DELTAS_UM))
        if obs_mode == "pixels":
            shape = (FRAME_SIZE_PX, FRAME_SIZE_PX)
            self.observation_space = spaces.Box(
                0, 255, shape=(1, *shape) if self.channel_axis else shape, dtype=np.uint8
            )
        else:
            fields = STATE_FIELDS + (MEMORY_FIELDS if self.stroke_memory else ())
            low = np.array([f[2] for f in fields], dtype=np.float32)
            high = np.array([f[3] for f in fields], dtype=np.float32)
            self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self._frames = FrameRenderer(FRAME_SIZE_PX)
        self._view: FrameRenderer | None = None
        self._last: MoveResult | None = None
        self._last_terms: dict[str, float] = {}
        self._screen = None
        self._clock = None

    # ------------------------------------------------------------------ properties
    @property
    def world(self) -> World:
        """The current episode's pymunk world."""
        if self.task.world is None:
            raise RuntimeError("call reset() first")
        return self.task.world

    @property
    def params(self) -> SimParams:
        """The current episode's parameters."""
        return self.world.params

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; see the class docstring for ``options``."""
        super().reset(seed=seed)
        options = options or {}
        kwargs = self._parse_options(options)
        try:
            world = self.task.reset(self.np_random, **kwargs)
        except StartOverlapError as exc:
            if "pipette_tip_um" in options or "scene" not in options:
                raise
            raise StartOverlapError(
                f"reset option scene {str(options['scene'])!r}: {exc}, or set the scene's"
                " pipette_tip_um to null (the env then draws a start)"
            ) from None
        self._last = None
        self._memory = [0.0] * len(MEMORY_FIELDS)
        self._last_terms = dict.fromkeys(
            ("success", "fail", "time", "force", "approach", "rotation"), 0.0
        )
        if self.render_mode == "human":
            self.render()
        return self._observe(), self._info(world, None, False, False, self._last_terms)

    def _parse_options(self, options: Mapping[str, Any]) -> dict[str, Any]:
        unknown = sorted(set(options) - RESET_OPTIONS)
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {', '.join(map(repr, unknown))};"
                f" expected some of {', '.join(sorted(RESET_OPTIONS))}"
            )
        out: dict[str, Any] = {}
        fixed: dict[str, float] = {}
        if "scene" in options:
            scene = load_scene(options["scene"])
            fixed.update(scene.params)
            out["polar_angle_rad"] = math.radians(scene.polar_angle_deg)
            out["major_axis_angle_rad"] = math.radians(scene.major_axis_angle_deg)
            if scene.pipette_tip_um is not None:
                out["tip_um"] = scene.pipette_tip_um
        if "params" in options:
            given = options["params"]
            if not isinstance(given, Mapping):
                raise ValueError(f"reset option params: expected a mapping, got {given!r}")
            for name, value in given.items():
                fixed[name] = _finite(f"params[{name!r}]", value)
        if "polar_angle_deg" in options:
            out["polar_angle_rad"] = math.radians(
                _finite("polar_angle_deg", options["polar_angle_deg"])
            )
        if "major_axis_angle_deg" in options:
            out["major_axis_angle_rad"] = math.radians(
                _finite("major_axis_angle_deg", options["major_axis_angle_deg"])
            )
        if "pipette_tip_um" in options:
            tip = options["pipette_tip_um"]
            try:
                x, y = tip
            except (TypeError, ValueError):
                raise ValueError(
                    f"reset option pipette_tip_um: expected (x, y), got {tip!r}"
                ) from None
            out["tip_um"] = (_finite("pipette_tip_um", x), _finite("pipette_tip_um", y))
            if not in_field_of_view(out["tip_um"]):
                raise ValueError(
                    f"reset option pipette_tip_um = {tip!r} is outside the field of view"
                    f" {FIELD_OF_VIEW_UM}"
                )
        if fixed:
            # Draw as usual (same random stream), then pin the asked-for fields.
            task = self.task
            drawn = task.ranges.sample(self.np_random) if task.randomize else task.ranges.nominal()
            try:
                out["params"] = drawn.replace(**fixed)
            except ValueError as exc:
                raise ValueError(f"reset option params: {exc}") from None
        return out

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the pipette by one action and return (obs, reward, terminated, truncated, info)."""
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise ValueError(f"action {action!r} is not an integer in [0, 5)") from None
        if not 0 <= a < len(ACTION_DELTAS_UM) or a != action:
            raise ValueError(f"action {action!r} is not an integer in [0, 5)")
        res: TaskStep = self.task.step(a)
        self._last = res.move
        self._last_terms = res.reward_terms
        if self.stroke_memory:
            self._remember(res.move)
        if self.render_mode == "human":
            self.render()
        info = self._info(self.world, res.move, res.is_success, res.out_of_sight, res.reward_terms)
        return self._observe(), res.reward, res.terminated, res.truncated, info

    # ------------------------------------------------------------------ observations
    def _remember(self, m: MoveResult) -> None:
        """Update the stroke memory (:data:`MEMORY_FIELDS`) after a move."""
        if not m.in_contact:
            return
        if m.rotation_rad != 0.0:  # the cell turned: remember how deep and where
            a = m.contact_angle_rad
            self._memory = [m.indentation_um / 10.0, math.cos(a), math.sin(a), 0.0]
        else:  # pressed without turning it
            self._memory[3] = max(self._memory[3], m.indentation_um / 10.0)

    def _observe(self) -> np.ndarray:
        if self.obs_mode == "pixels":
            frame = self._frames.abstract_frame(self.world)
            return frame[np.newaxis] if self.channel_axis else frame
        return self.state_vector()

    def state_vector(self) -> np.ndarray:
        """The state observation of the current scene, whatever ``obs_mode`` is.

        The 13 fields of :data:`STATE_FIELDS` (then the 4 of :data:`MEMORY_FIELDS` with
        ``stroke_memory=True``), as ``obs_mode="state"`` returns them. With pixels this is the
        simulator's label of the frame the agent sees, as a perception model's training target
        (``agents.dqn.estimator``); it is not part of the pixel observation.
        """
        vec = state_fields(self.world, self._last)
        if self.stroke_memory:
            vec = vec + tuple(self._memory)
        return np.array(vec, dtype=np.float32)

    @staticmethod
    def _info(
        world: World,
        m: MoveResult | None,
        success: bool,
        out_of_sight: bool,
        terms: Mapping[str, float],
    ) -> dict[str, Any]:
        contact = m is not None and m.in_contact
        return {
            "is_success": bool(success),
            "out_of_sight": bool(out_of_sight),
            "in_contact": bool(contact),
            "blocked": bool(m is not None and m.blocked),
            "pipette_tip_um": world.tip_um,
            "contact_point_um": m.contact_point_um if contact else None,
            "indentation_um": m.indentation_um if contact else 0.0,
            "force_n": m.force_n if contact else 0.0,
            "min_force_n": m.min_force_n if contact else math.inf,
            "contact_angle_deg": math.degrees(m.contact_angle_rad) if contact else None,
            "polar_angle_deg": math.degrees(world.polar_angle_rad),
            "rotated_deg": math.degrees(m.rotation_rad) if m is not None else 0.0,
            "reward_terms": dict(terms),
        }

    # ------------------------------------------------------------------ rendering
    def _rgb(self) -> np.ndarray:
        if self._view is None:
            self._view = FrameRenderer(RENDER_SIZE_PX)
        m = self._last
        overlay = {
            "F_I [µN]": (m.force_n * 1e6) if m else 0.0,
            "d [µm]": (m.indentation_um if m and m.in_contact else 0.0),
            "polar [deg]": math.degrees(self.world.polar_angle_rad),
            "step": float(self.task.steps),
        }
        return self._view.rgb_frame(self.world, overlay)

    def render(self) -> np.ndarray | None:
        """Draw the scene: an RGB array (``rgb_array``) or a pygame window (``human``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode=...")
            return None
        frame = self._rgb()
        if self.render_mode == "rgb_array":
            return frame
        pygame = require("pygame", "play")
        if self._screen is None:
            pygame.display.init()  # display only: no audio device needed
            self._screen = pygame.display.set_mode((RENDER_SIZE_PX, RENDER_SIZE_PX))
            pygame.display.set_caption("cellsim CellRotation-v0")
            self._clock = pygame.time.Clock()
        surface = pygame.surfarray.make_surface(np.transpose(frame, (1, 0, 2)))
        self._screen.blit(surface, (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])
        return None

    def close(self) -> None:
        """Close the pygame window if one is open."""
        if self._screen is not None:
            import pygame

            pygame.display.quit()
            self._screen = None
