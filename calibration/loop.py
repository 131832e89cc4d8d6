"""Vision in the loop: the agent sees only what the detector reads from a micrograph of the state.

The paper's agent acts on 80 x 80 abstract frames built from microscope images. Here every state
of ``CellRotation-v0`` is rendered to a realistic bright-field micrograph
(:func:`calibration.synth.synthesize`, with :func:`geometry_from_world` as its geometry), the
micrograph is read by the detector (:func:`calibration.pipeline.detect`), and the observation is
rebuilt from the detection alone:

* ``obs_mode="pixels"``: the abstract frame that :class:`cellsim.render.FrameRenderer` draws of the
  detected scene (the frame of :func:`calibration.abstract.abstract_frame`, with the holding
  pipette at its detected face), stacked by the env's own ``FrameStackObservation``;
* ``obs_mode="state"``: the state vector of :data:`cellsim.env.STATE_FIELDS` computed from the
  detected geometry (the contact fields from the detected tip and cell outline).

Scripted policies read the world instead of the observation; :class:`MicrographObservation`
exposes ``policy_view``, an env-like object whose ``world`` holds the detected geometry (and the
episode's true mechanics, which a skilled operator knows by feel), and
:func:`agents.evaluate.run_episode` hands that to ``policy.act``.

Tracking
--------
The micrographs of an episode are read by one :class:`calibration.track.Tracker`
(:data:`LOOP_TRACKING`), as a rig would read its camera: the first frame's cytoplasm is searched
within :data:`SETUP_CELL_GATE_UM` of where the set-up holds the cell (so a neighbouring oocyte
is never taken for it), later ones near the track; the injection pipette's tip, until it is
first found, in the region where the set-up starts it (:data:`SETUP_TIP_UM`,
:data:`SETUP_TIP_GATE_UM`: a long straight line elsewhere, such as a row of JPEG block edges,
is not taken for it), and then it is dead-reckoned from
the commanded actions (:data:`cellsim.task.ACTION_DELTAS_UM`) and corrected by the running
average of its detections (:meth:`calibration.track.Tracker.update`).
The needle's width is not measured: the set-up's is known, and the detected tip is placed on its
wall's outer edge from the needle's axis (the midpoint of its two walls), so that how the walls
look under the episode's illumination does not shift it across the shank. The cell is held in
place, so its zona is the average of its detections, none read while the needle is at it
(``TrackConfig.held_cell``).

Fallback when a structure is not found
--------------------------------------
Each of the zona (the cell outline), the polar body, the injection pipette and the holding
pipette keeps its value from the last frame where it was detected (the cell centre, the origin of
the world frame, falls back from the zona's centre to the cytoplasm's, then to the last frame's).
Before the first detection of an episode it takes its default: the species' nominal geometry, the
polar body at twelve o'clock, the tip at :data:`calibration.abstract.DEFAULT_TIP_UM`, the cell
centre where the set-up places it. Every frame with at least one structure not found counts in
``info["vision_lost"]``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from numpy.typing import NDArray

from calibration.abstract import DEFAULT_TIP_UM
from calibration.detect import Expected
from calibration.pipeline import angle_error_deg
from calibration.synth import (
    Geometry,
    HoldingGlass,
    NeedleGlass,
    SynthImage,
    SynthStyle,
    random_style,
    synthesize,
)
from calibration.track import TrackConfig, Tracker
from cellsim.env import state_fields
from cellsim.params import SimParams, load_preset
from cellsim.render import FRAME_SIZE_PX, FrameRenderer
from cellsim.task import ACTION_DELTAS_UM, FIELD_OF_VIEW_UM, TIP_START_X_UM, TIP_START_Y_UM
from cellsim.world import MoveResult, World, WorldState

__all__ = [
    "MICROGRAPH_STREAM",
    "SETUP_CELL_GATE_UM",
    "SETUP_TIP_GATE_UM",
    "SETUP_TIP_UM",
    "TRACKED",
    "CellProportions",
    "MicrographObservation",
    "MicrographRenderer",
    "MicrographWrapper",
    "Perception",
    "geometry_from_world",
    "perceive",
    "species_proportions",
    "state_vector",
    "wrap_micrograph",
]

MICROGRAPH_STREAM = 0x1C20
"""Second word of the seed sequence of an episode's micrograph generator (apart from the env's
and the policy's streams)."""

MIN_IMAGE_SIDE_PX = 300
"""Smallest side of a rendered micrograph [px] (the generator's and the detector's minimum)."""

SETUP_CELL_GATE_UM = 40.0
"""How far from where the set-up holds it the cell's cytoplasm is searched on an episode's first
frame [µm]: the held cell, not a neighbour."""

SETUP_TIP_UM = (0.5 * sum(TIP_START_X_UM), 0.5 * sum(TIP_START_Y_UM))
"""Centre of the region where the set-up starts the needle (world frame) [µm]."""

SETUP_TIP_GATE_UM = 0.5 * math.hypot(np.ptp(TIP_START_X_UM), np.ptp(TIP_START_Y_UM)) + 5.0
"""How far from :data:`SETUP_TIP_UM` the needle's tip is searched until it is first found [µm]:
the region :data:`cellsim.task.TIP_START_X_UM` x :data:`cellsim.task.TIP_START_Y_UM`, and 5 µm."""

LOOP_TRACKING = TrackConfig(smoothing=0.2, held_cell=True)
"""The loop's tracking: a held cell keeps its size and place, so its fits are averaged over more
frames than in a video, and its zona over every frame where the needle is clear of it."""

TRACKED = ("zona", "polar_body", "injection_pipette", "holding_pipette")
"""Structures the observation is built from; each falls back to its last detection."""


@dataclass(frozen=True)
class CellProportions:
    """How the simulated cell (the zona's outer edge) divides into zona and cytoplasm.

    Attributes
    ----------
    zona_thickness_per_semi_minor : float
        Zona pellucida thickness over the outer semi-minor axis.
    cytoplasm_radius_per_semi_minor : float
        Cytoplasm radius over the outer semi-minor axis; the rest is the perivitelline space.
    """

    zona_thickness_per_semi_minor: float
    cytoplasm_radius_per_semi_minor: float

    def __post_init__(self) -> None:
        t, r = self.zona_thickness_per_semi_minor, self.cytoplasm_radius_per_semi_minor
        if not (0.0 < t < 0.5 and r > 0.0 and t + r < 1.0):
            raise ValueError(f"CellProportions({t!r}, {r!r}): need 0 < t < 0.5, r > 0, t + r < 1")


@functools.lru_cache(maxsize=8)
def species_proportions(species: str = "porcine") -> CellProportions:
    """The zona and cytoplasm proportions of a species, from its preset's ``[vision]`` table.

    The middles of the preset's ``zona_thickness_um``, ``cytoplasm_diameter_um`` and
    ``perivitelline_gap_um`` intervals, over the nominal outer semi-minor axis (the cytoplasm
    shrunk where it would leave less than that gap); for porcine oocytes a zona of 10 µm and a
    cytoplasm of 49 µm radius in a 125 µm cell.

    Parameters
    ----------
    species : str, default "porcine"
        A shipped species preset (``cellsim/presets``).

    Returns
    -------
    CellProportions
    """
    preset = load_preset(species)
    vision = getattr(preset, "vision", {})
    b = preset.params.cell.semi_minor_um

    def mid(key: str, default_per_b: float) -> float:
        lo, hi = vision.get(key, (default_per_b * b,) * 2)
        return 0.5 * (lo + hi)

    zona = mid("zona_thickness_um", 0.16)
    gap = mid("perivitelline_gap_um", 0.05)
    radius = min(0.5 * mid("cytoplasm_diameter_um", 1.6), b - zona - gap)
    return CellProportions(zona / b, radius / b)


def geometry_from_world(world: World, species: str = "porcine") -> Geometry:
    """The generator's geometry of the simulator's current state (world frame, µm).

    The outer zona edge is the simulated cell ellipse; zona thickness and cytoplasm radius
    follow :func:`species_proportions`; the cytoplasm is centred, so that the polar body's angle
    about it is the simulator's polar angle about the cell centre.

    Parameters
    ----------
    world : World
        The simulator's state.
    species : str, default "porcine"
        A species preset (:func:`species_proportions`).

    Returns
    -------
    calibration.synth.Geometry
    """
    prop = species_proportions(species)
    p = world.params
    b = p.cell.semi_minor_um
    _, y0, face, y1 = world.holding_rect_um
    return Geometry(
        zona_semi_axes_um=(p.cell.semi_major_um, b),
        zona_angle_deg=math.degrees(world.major_axis_angle_rad),
        zona_thickness_um=prop.zona_thickness_per_semi_minor * b,
        cytoplasm_radius_um=prop.cytoplasm_radius_per_semi_minor * b,
        cytoplasm_offset_um=(0.0, 0.0),
        polar_body_angle_deg=math.degrees(world.polar_angle_rad),
        polar_body_diameter_um=p.cell.polar_body_diameter_um,
        holding=HoldingGlass(
            outer_diameter_um=p.pipettes.holding_outer_diameter_um,
            inner_diameter_um=2.0 * p.pipettes.holding_inner_radius_um,
            tip_face_x_um=face,
            axis_y_um=0.5 * (y0 + y1),
        ),
        needle=NeedleGlass(
            tip_um=world.tip_um,
            outer_diameter_um=p.pipettes.injection_outer_diameter_um,
            shape="bevel",
            angle_deg=0.0,
            half_apex_deg=p.pipettes.half_apex_deg,
        ),
    )


class MicrographRenderer:
    """Render simulator states to grey micrographs of one imaging style.

    The image covers :data:`cellsim.task.FIELD_OF_VIEW_UM` plus ``margin_um`` on every side at
    the style's scale (at least :data:`MIN_IMAGE_SIDE_PX` square, the field of view centred),
    the cell centre at :attr:`center_px` (x right, y down, pixel centres at integer
    coordinates).

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness: draws the style (unless given), then every image's noise.
    species : str, default "porcine"
        Species of the cell (:func:`species_proportions`, the generator's species).
    style : SynthStyle, optional
        Imaging conditions; drawn with :func:`calibration.synth.random_style` when omitted.
    margin_um : float, default 10
        Extra field around the env's field of view [µm].
    """

    def __init__(
        self,
        rng: np.random.Generator,
        species: str = "porcine",
        style: SynthStyle | None = None,
        margin_um: float = 10.0,
    ) -> None:
        if not margin_um >= 0.0:
            raise ValueError(f"margin_um = {margin_um!r} must be ≥ 0")
        self._rng = rng
        self.species = species
        self.style = style if style is not None else random_style(rng)
        s = self.style.um_per_px
        x0, y0, x1, y1 = FIELD_OF_VIEW_UM
        h = max(math.ceil((y1 - y0 + 2.0 * margin_um) / s) + 1, MIN_IMAGE_SIDE_PX)
        w = max(math.ceil((x1 - x0 + 2.0 * margin_um) / s) + 1, MIN_IMAGE_SIDE_PX)
        self.shape_px = (h, w)
        # the field of view centred in the image (which is larger at coarse scales)
        pad_x = 0.5 * (w - 1 - (x1 - x0) / s)
        pad_y = 0.5 * (h - 1 - (y1 - y0) / s)
        self.center_px = (pad_x - x0 / s, pad_y + y1 / s)

    @property
    def um_per_px(self) -> float:
        """Scale of the images [µm / px]."""
        return float(self.style.um_per_px)

    def render(self, world: World) -> SynthImage:
        """One micrograph of the world's current state (with the generator's ground truth)."""
        return synthesize(
            self._rng,
            self.style,
            self.shape_px,
            geometry=geometry_from_world(world, self.species),
            species=self.species,
            center_px=self.center_px,
        )

    def to_px(self, xy_um: tuple[float, float]) -> tuple[float, float]:
        """World frame [µm] -> image pixel of this renderer's placement of the cell."""
        s = self.um_per_px
        return (self.center_px[0] + xy_um[0] / s, self.center_px[1] - xy_um[1] / s)

    def to_world_um(self, xy_px: tuple[float, float]) -> tuple[float, float]:
        """Image pixel -> world frame [µm] of this renderer's placement of the cell."""
        s = self.um_per_px
        return ((xy_px[0] - self.center_px[0]) * s, -(xy_px[1] - self.center_px[1]) * s)


@dataclass(frozen=True)
class Perception:
    """The scene as the vision reads it, world frame (origin at the detected cell centre).

    Attributes
    ----------
    origin_px : tuple of float
        Cell centre in the image [px].
    semi_axes_um : tuple of float
        Cell semi-axes (a, b), a ≥ b [µm].
    major_axis_angle_deg : float
        Direction of the major axis [deg].
    polar_angle_deg : float
        Direction of the polar body from the cell centre [deg].
    polar_body_diameter_um : float
        Polar body diameter [µm].
    tip_um : tuple of float
        Injection pipette tip [µm].
    holding_face_um : float
        x of the holding pipette's tip face [µm].
    holding_outer_diameter_um : float
        Holding pipette diameter [µm].
    lost : tuple of str
        Structures of :data:`TRACKED` not found in this frame (their values are the last ones).
    """

    origin_px: tuple[float, float]
    semi_axes_um: tuple[float, float]
    major_axis_angle_deg: float
    polar_angle_deg: float
    polar_body_diameter_um: float
    tip_um: tuple[float, float]
    holding_face_um: float
    holding_outer_diameter_um: float
    lost: tuple[str, ...] = ()

    @classmethod
    def default(cls, params: SimParams, origin_px: tuple[float, float]) -> Perception:
        """What an episode assumes before its first detection (see the module docstring)."""
        c, pip = params.cell, params.pipettes
        return cls(
            origin_px=origin_px,
            semi_axes_um=(c.semi_major_um, c.semi_minor_um),
            major_axis_angle_deg=0.0,
            polar_angle_deg=90.0,
            polar_body_diameter_um=c.polar_body_diameter_um,
            tip_um=DEFAULT_TIP_UM,
            holding_face_um=-c.semi_major_um,
            holding_outer_diameter_um=pip.holding_outer_diameter_um,
            lost=TRACKED,
        )

    def world(self, base: SimParams) -> World:
        """A simulator world of this geometry; ``base`` gives what vision does not measure.

        The detected geometry replaces ``base``'s where it is a valid parameter set; the
        mechanics, the injection pipette's shape (its width is not measured: the detector
        assumes a typical one) and the holding pipette's lumen are ``base``'s.
        """
        a, b = self.semi_axes_um
        geo = {
            "cell_minor_axis_um": 2.0 * b,
            "ellipticity": min(max(a / b, 1.0), 1.999),
            "polar_body_diameter_um": min(self.polar_body_diameter_um, 1.9 * b),
            "holding_outer_diameter_um": self.holding_outer_diameter_um,
        }
        try:
            params = base.replace(**geo)
        except ValueError:  # e.g. a holding diameter below its lumen: keep the set-up's
            params = base.replace(**{k: geo[k] for k in list(geo)[:3]})
        theta = math.radians(self.major_axis_angle_deg)
        state = WorldState(
            params=params,
            tip_um=self.tip_um,
            cell_angle_rad=theta,
            polar_offset_rad=math.radians(self.polar_angle_deg) - theta,
            moves=0,
        )
        return World.from_state(state, holding_face_um=self.holding_face_um)


def _angle_deg(dx_px: float, dy_px: float) -> float:
    """World direction [deg] of an image vector (y down)."""
    return math.degrees(math.atan2(-dy_px, dx_px))


def perceive(det: Any, previous: Perception) -> Perception:
    """Merge one frame's detection into the perception, each lost structure keeping its value.

    Parameters
    ----------
    det : calibration.pipeline.Detection
        The frame's detection (structures None where not found).
    previous : Perception
        The last frame's perception (or :meth:`Perception.default`).

    Returns
    -------
    Perception
        ``lost`` lists the structures of :data:`TRACKED` this frame did not find.
    """
    s = det.um_per_px
    new: dict[str, Any] = {}
    if det.zona is not None:
        new["origin_px"] = tuple(map(float, det.zona.center_px))
    elif det.cytoplasm is not None:
        new["origin_px"] = tuple(map(float, det.cytoplasm.center_px))
    ox, oy = new.get("origin_px", previous.origin_px)
    if det.zona is not None:
        a, b = sorted((float(v) * s for v in det.zona.axes_px), reverse=True)
        new.update(semi_axes_um=(a, b), major_axis_angle_deg=float(det.zona.angle_deg))
    if det.polar_body is not None:
        px, py = det.polar_body.center_px
        new["polar_angle_deg"] = _angle_deg(px - ox, py - oy)
        new["polar_body_diameter_um"] = 2.0 * float(det.polar_body.radius_px) * s
    if det.injection_pipette is not None:
        tx, ty = det.injection_pipette.tip_px
        new["tip_um"] = ((tx - ox) * s, -(ty - oy) * s)
    if det.holding_pipette is not None:
        new["holding_face_um"] = (float(det.holding_pipette.bbox_px[2]) - ox) * s
        new["holding_outer_diameter_um"] = float(det.holding_pipette.outer_diameter_px) * s
    lost = tuple(k for k in TRACKED if getattr(det, k) is None)
    return replace(previous, **new, lost=lost)


def state_vector(world: World, contact: MoveResult | None) -> NDArray[np.float32]:
    """The 13 fields of :data:`cellsim.env.STATE_FIELDS` for a world and its contact.

    The same layout and scaling as :meth:`cellsim.env.CellRotationEnv.state_vector`
    (:func:`cellsim.env.state_fields`).
    """
    return np.array(state_fields(world, contact), dtype=np.float32)


class PerceivedWorld:
    """The world as the vision reads it, one object per episode for the policies that read it.

    Attribute reads go to the world rebuilt from the latest :class:`Perception`
    (:meth:`Perception.world`); the object itself stays the same all episode, so a scripted
    policy that plans once per world (:class:`agents.expert.StrokeController`) plans once.
    """

    def __init__(self, world: World) -> None:
        self._current = world

    def update(self, world: World) -> None:
        """Show a newly perceived world."""
        self._current = world

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.__dict__["_current"], name)


class VisionView:
    """An env-like view for policies that read ``env.world``: geometry only from the vision.

    Attributes
    ----------
    world : PerceivedWorld
        The perceived world (detected geometry, the episode's true mechanics).
    task : cellsim.task.CellRotationTask
        The env's task, for the step budget (an operator knows how long they have worked).
    """

    def __init__(self, env: Any, world: World) -> None:
        self.world = PerceivedWorld(world)
        self.task = env.task

    @property
    def unwrapped(self) -> VisionView:
        """The view itself (policies call ``env.unwrapped``)."""
        return self

    @property
    def params(self) -> SimParams:
        """The perceived world's parameters."""
        return self.world.params


@dataclass(frozen=True)
class _EpisodeStats:
    """Running vision statistics of one episode."""

    frames: int = 0
    lost_frames: int = 0
    tip_error_sum_um: float = 0.0
    polar_error_sum_deg: float = 0.0

    def add(self, lost: bool, tip_error_um: float, polar_error_deg: float) -> _EpisodeStats:
        return _EpisodeStats(
            self.frames + 1,
            self.lost_frames + int(lost),
            self.tip_error_sum_um + tip_error_um,
            self.polar_error_sum_deg + polar_error_deg,
        )

    def to_info(self) -> dict[str, float | int]:
        n = max(self.frames, 1)
        return {
            "frames": self.frames,
            "lost_frames": self.lost_frames,
            "mean_tip_error_um": self.tip_error_sum_um / n,
            "mean_polar_error_deg": self.polar_error_sum_deg / n,
        }


def _nothing_found(um_per_px: float, shape: tuple[int, int], reason: str) -> Any:
    """A detection with every structure missing (the detector rejected the image)."""
    from calibration.pipeline import STEPS, Detection

    return Detection(um_per_px, shape, status=dict.fromkeys(STEPS, reason))


class MicrographObservation(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Replace the observation of ``CellRotation-v0`` by what vision reads from a micrograph.

    Every reset and step renders the true state with a :class:`MicrographRenderer` (a new
    imaging style per episode, seeded from the episode seed), detects it and rebuilds the
    observation from the detection (see the module docstring, also for the fallback). The
    observation space is the env's. ``info`` gains:

    * ``vision_lost``: frames of this episode so far with a structure not found;
    * ``vision_lost_structures``: the structures not found in this frame;
    * ``vision_tip_error_um``, ``vision_polar_error_deg``: this frame's error of the perceived
      tip and polar angle against the simulator's;
    * ``vision``: the episode's ``frames``, ``lost_frames``, ``mean_tip_error_um`` and
      ``mean_polar_error_deg`` so far.

    Parameters
    ----------
    env : gymnasium.Env
        An unstacked ``CellRotation-v0`` (use :func:`wrap_micrograph` for a stacked one).
    seed : int, optional
        Seeds the micrograph generator of episodes reset without a seed.
    species : str, default "porcine"
        Species of the generator and of :func:`species_proportions`.
    margin_um : float, default 10
        Image field beyond the env's field of view [µm].
    detector : callable, optional
        ``detector(image, um_per_px) -> Detection``, called on every frame. By default each
        episode has its own :class:`calibration.track.Tracker`: the first frame's cytoplasm is
        searched within :data:`SETUP_CELL_GATE_UM` of where the set-up holds the cell, later
        frames near the track, and the injection pipette's tip in the set-up's start region
        until it is found, then near the previous one moved by the commanded action (a rig's
        manipulator knows its moves).
    """

    def __init__(
        self,
        env: gym.Env,
        seed: int | None = None,
        *,
        species: str = "porcine",
        margin_um: float = 10.0,
        detector: Callable[[NDArray[np.uint8], float], Any] | None = None,
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, seed=seed, species=species, margin_um=margin_um, detector=detector
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        if not hasattr(base, "task") or getattr(base, "obs_mode", None) not in ("pixels", "state"):
            raise ValueError("MicrographObservation wraps an unstacked CellRotation-v0 env")
        if len(env.observation_space.shape) != (2 if base.obs_mode == "pixels" else 1):
            raise ValueError("MicrographObservation: stacked env; use wrap_micrograph()")
        species_proportions(species)  # fails early, in one line, on an unknown species
        self.species, self.margin_um = species, float(margin_um)
        self._unseeded = np.random.default_rng(seed)
        self.detector = detector
        self._tracker: Tracker | None = None
        self._frames = FrameRenderer(FRAME_SIZE_PX)
        self.renderer: MicrographRenderer | None = None
        self._view: VisionView | None = None
        self._perception: Perception | None = None
        self._stats = _EpisodeStats()
        self.last_image: NDArray[np.uint8] | None = None

    @property
    def policy_view(self) -> VisionView:
        """The env-like view that policies reading ``env.world`` get (:class:`VisionView`)."""
        if self._view is None:
            raise RuntimeError("call reset() first")
        return self._view

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env and draw the episode's imaging style; the first frame is detected."""
        _, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            rng = np.random.default_rng(np.random.SeedSequence([int(seed), MICROGRAPH_STREAM]))
            # later unseeded resets continue from the seed, as the env's own do
            self._unseeded = np.random.default_rng(
                np.random.SeedSequence([int(seed), MICROGRAPH_STREAM, 1])
            )
        else:
            rng = np.random.default_rng(self._unseeded.integers(2**63))
        self.renderer = MicrographRenderer(rng, self.species, margin_um=self.margin_um)
        if self.detector is None:
            r = self.renderer
            cell = Expected(r.center_px, SETUP_CELL_GATE_UM)
            tip = Expected(r.to_px(SETUP_TIP_UM), SETUP_TIP_GATE_UM)
            needle_um = self.env.unwrapped.world.params.pipettes.injection_outer_diameter_um
            self._tracker = Tracker(r.um_per_px, species=self.species, config=LOOP_TRACKING,
                                    expect_cell=cell, expect_tip=tip,
                                    needle_diameter_um=needle_um)  # fmt: skip
        nominal = self.env.unwrapped.task.ranges.nominal()
        self._perception = Perception.default(nominal, self.renderer.center_px)
        self._stats = _EpisodeStats()
        self._view = None
        return self._observe(info)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env and observe its new state through the micrograph."""
        _, reward, terminated, truncated, info = self.env.step(action)
        dx, dy = ACTION_DELTAS_UM[int(action)]
        s = self.renderer.um_per_px
        obs, info = self._observe(info, (dx / s, -dy / s))
        return obs, reward, terminated, truncated, info

    def _detect_frame(self, world: World, needle_shift_px: tuple[float, float]) -> Any:
        image = self.renderer.render(world).image
        self.last_image = image
        try:
            if self._tracker is not None:
                return self._tracker.update(image, needle_shift_px)
            return self.detector(image, self.renderer.um_per_px)
        except ValueError as exc:  # e.g. an image the detector rejects as uniform
            return _nothing_found(self.renderer.um_per_px, image.shape[:2], str(exc))

    def _observe(
        self, info: dict[str, Any], needle_shift_px: tuple[float, float] = (0.0, 0.0)
    ) -> tuple[Any, dict[str, Any]]:
        base = self.env.unwrapped
        truth = base.world
        det = self._detect_frame(truth, needle_shift_px)
        self._perception = perceive(det, self._perception)
        seen = self._perception.world(truth.params)
        contact = seen.move(0.0, 0.0)  # measures the contact of the perceived geometry
        if self._view is None:
            self._view = VisionView(base, seen)
        else:
            self._view.world.update(seen)
        if base.obs_mode == "pixels":
            obs = self._frames.abstract_frame(seen)
        else:
            vec = state_vector(seen, contact)
            if base.stroke_memory:  # what the operator felt, not seen: the env's own memory
                vec = np.concatenate([vec, base.state_vector()[len(vec) :]])
            space = self.observation_space
            obs = np.clip(vec, space.low, space.high).astype(np.float32)
        return obs, self._info(info, truth)

    def _info(self, info: dict[str, Any], truth: World) -> dict[str, Any]:
        p = self._perception
        tip_err = math.dist(p.tip_um, truth.tip_um)
        polar_err = angle_error_deg(p.polar_angle_deg, math.degrees(truth.polar_angle_rad))
        self._stats = self._stats.add(bool(p.lost), tip_err, polar_err)
        return {
            **info,
            "vision_lost": self._stats.lost_frames,
            "vision_lost_structures": p.lost,
            "vision_tip_error_um": tip_err,
            "vision_polar_error_deg": polar_err,
            "vision": self._stats.to_info(),
        }


def wrap_micrograph(env: gym.Env, seed: int | None = None, **kwargs: Any) -> gym.Env:
    """Put :class:`MicrographObservation` under the env's frame stack, if it has one.

    Parameters
    ----------
    env : gymnasium.Env
        ``CellRotation-v0`` as :func:`cellsim.make_env` makes it (stacked or not).
    seed : int, optional
        See :class:`MicrographObservation`.
    **kwargs
        Further arguments of :class:`MicrographObservation`.

    Returns
    -------
    gymnasium.Env
        The env with micrograph observations, stacked as ``env`` was.
    """
    from gymnasium.wrappers import FrameStackObservation

    if isinstance(env, FrameStackObservation):
        padding = env.padding_value if env.padding_type == "_custom" else env.padding_type
        inner = MicrographObservation(env.env, seed, **kwargs)
        return FrameStackObservation(inner, env.stack_size, padding_type=padding)
    return MicrographObservation(env, seed, **kwargs)


@dataclass(frozen=True)
class MicrographWrapper:
    """A picklable ``env_wrapper`` for :func:`agents.evaluate.evaluate` (worker processes).

    Attributes
    ----------
    species : str
        Species of the micrographs.
    margin_um : float
        Image field beyond the env's field of view [µm].
    """

    species: str = "porcine"
    margin_um: float = 10.0

    def __call__(self, env: gym.Env) -> gym.Env:
        """Wrap one env (:func:`wrap_micrograph`)."""
        return wrap_micrograph(env, 0, species=self.species, margin_um=self.margin_um)
