"""The cell-rotation task of the paper (Section II-B, II-C), free of gymnasium.

This module defines what an episode is: the field of view, the five actions, how a scene is
drawn at the start, the success and failure rules and the six reward terms of Eq. 5.
:class:`CellRotationTask` runs episodes on a :class:`cellsim.world.World`;
:class:`cellsim.env.CellRotationEnv` adapts it to gymnasium and adds the observations.

Conventions: world frame (origin at the cell centre, +x to three o'clock, +y up), micrometres,
radians counter-clockwise from +x; degrees only in names ending in ``_deg``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import numpy as np

from cellsim import mechanics
from cellsim.params import ParamRanges, SimParams
from cellsim.world import MoveResult, World

__all__ = [
    "ACTION_DELTAS_UM",
    "ACTION_NAMES",
    "APPROACH_RADIUS_UM",
    "EDGE_MARGIN_CAP_UM",
    "FIELD_OF_VIEW_UM",
    "MAX_EPISODE_STEPS",
    "STEP_UM",
    "SUCCESS_TOLERANCE_DEG",
    "TIP_START_X_UM",
    "TIP_START_Y_UM",
    "CellRotationTask",
    "RewardWeights",
    "TaskStep",
    "edge_margin_um",
    "in_field_of_view",
]

FIELD_OF_VIEW_UM: tuple[float, float, float, float] = (-130.0, -160.0, 190.0, 160.0)
"""Field of view (x0, y0, x1, y1) [µm] in the world frame: 320 µm square, the holding pipette
entering from the left edge, the cell centre 130 µm from it."""

STEP_UM = 1.0
"""Pipette displacement of one action [µm] (the paper's moving step)."""

ACTION_NAMES: tuple[str, ...] = ("stay", "up", "down", "left", "right")
"""Names of the five discrete actions, by index."""

ACTION_DELTAS_UM: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (0.0, STEP_UM),
    (0.0, -STEP_UM),
    (-STEP_UM, 0.0),
    (STEP_UM, 0.0),
)
"""Pipette displacement (dx, dy) [µm] of each action: 0 stay, 1 up, 2 down, 3 left, 4 right."""

SUCCESS_TOLERANCE_DEG = 5.0
"""Success: the polar body within this angle of three o'clock [deg]."""

MAX_EPISODE_STEPS = 500
"""Steps after which an unfinished episode is truncated and penalised (the paper's 500)."""

APPROACH_RADIUS_UM = 120.0
"""The approach reward is paid while the tip is farther than this from the cell centre [µm]."""

TIP_START_X_UM: tuple[float, float] = (100.0, 180.0)
"""Range of the initial tip x [µm]: the right side of the field of view, clear of the cell."""

TIP_START_Y_UM: tuple[float, float] = (-140.0, 140.0)
"""Range of the initial tip y [µm]."""


def in_field_of_view(tip_um: tuple[float, float]) -> bool:
    """Whether the pipette tip is inside :data:`FIELD_OF_VIEW_UM` (edges included)."""
    x0, y0, x1, y1 = FIELD_OF_VIEW_UM
    return x0 <= tip_um[0] <= x1 and y0 <= tip_um[1] <= y1


EDGE_MARGIN_CAP_UM = 50.0
"""Largest distance :func:`edge_margin_um` reports [µm]."""


def edge_margin_um(tip_um: tuple[float, float]) -> float:
    """Distance from the tip to the nearest edge of :data:`FIELD_OF_VIEW_UM` [µm].

    0 on an edge (one more step outward leaves the field of view) and outside it, capped at
    :data:`EDGE_MARGIN_CAP_UM`.
    """
    x0, y0, x1, y1 = FIELD_OF_VIEW_UM
    x, y = tip_um
    return min(EDGE_MARGIN_CAP_UM, max(0.0, min(x - x0, x1 - x, y - y0, y1 - y)))


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the six reward terms of Eq. 5 (defaults: the paper's).

    Attributes
    ----------
    success : float
        R_suc, paid once when the polar body reaches the target.
    fail : float
        R_fail, paid once when the tip leaves the field of view or at the 500-step limit.
    time : float
        R_time, paid every step.
    force_per_n : float
        R_force = force_per_n · F_I every step, F_I in newtons (a penalty: negative).
    approach_per_um : float
        R_app per micrometre the tip gets closer to the cell centre while it is farther than
        :data:`APPROACH_RADIUS_UM` (negative when it retreats).
    rotation_per_rad : float
        R_rot per radian the polar body turns toward three o'clock (negative away from it).
    """

    success: float = 20.0
    fail: float = -2.0
    time: float = -0.01
    force_per_n: float = -50_000.0
    approach_per_um: float = 0.1
    rotation_per_rad: float = 30.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not math.isfinite(value):
                raise ValueError(f"reward weight {name} = {value!r} must be finite")


class TaskStep(NamedTuple):
    """Result of one :meth:`CellRotationTask.step` (an immutable record, built every step).

    Attributes
    ----------
    move : MoveResult
        What the world did.
    reward : float
        Sum of the reward terms.
    reward_terms : dict of str to float
        The six named terms of Eq. 5: success, fail, time, force, approach, rotation.
    terminated : bool
        Success or out of sight.
    truncated : bool
        The step limit was reached without success.
    is_success : bool
        The polar body is within the tolerance of three o'clock and the tip still in the field
        of view.
    out_of_sight : bool
        The tip left the field of view (a failure, whatever the polar body did on that step).
    """

    move: MoveResult
    reward: float
    reward_terms: dict[str, float]
    terminated: bool
    truncated: bool
    is_success: bool
    out_of_sight: bool


def _target_error_rad(polar_angle_rad: float) -> float:
    """Unsigned angle between the polar body and three o'clock [rad]."""
    return abs(mechanics.wrap_angle(float(polar_angle_rad)))


@dataclass
class CellRotationTask:
    """Episodes of the cell-rotation task on a pymunk :class:`World`.

    Parameters
    ----------
    ranges : ParamRanges, optional
        Randomisation intervals of the parameters (default: the paper's).
    randomize : bool, default True
        Draw the parameters from ``ranges`` at every reset; if False use ``ranges.nominal()``.
    weights : RewardWeights, optional
        Reward weights of Eq. 5.
    max_episode_steps : int, default 500
        Step limit (truncation with the failure penalty).
    """

    ranges: ParamRanges = field(default_factory=ParamRanges)
    randomize: bool = True
    weights: RewardWeights = field(default_factory=RewardWeights)
    max_episode_steps: int = MAX_EPISODE_STEPS

    def __post_init__(self) -> None:
        if int(self.max_episode_steps) < 1:
            raise ValueError(f"max_episode_steps = {self.max_episode_steps!r} must be ≥ 1")
        self.world: World | None = None
        self.steps = 0
        self._done = False

    def reset(
        self,
        rng: np.random.Generator,
        params: SimParams | None = None,
        polar_angle_rad: float | None = None,
        tip_um: tuple[float, float] | None = None,
        major_axis_angle_rad: float | None = None,
    ) -> World:
        """Start an episode; every value not given is drawn with ``rng``.

        The draws, in this order: parameters (from the ranges, if randomising), polar body
        direction (uniform outside the success tolerance), tip position (uniform in
        :data:`TIP_START_X_UM` × :data:`TIP_START_Y_UM`). The major axis starts horizontal unless
        given. Values that are given do not consume draws of the others' stream positions: each
        quantity is always drawn, then overridden, so a scene differs only where it was asked to.

        Returns
        -------
        World
            The new episode's world.
        """
        drawn = self.ranges.sample(rng) if self.randomize else self.ranges.nominal()
        tol = math.radians(SUCCESS_TOLERANCE_DEG)
        drawn_polar = float(rng.uniform(tol, 2.0 * math.pi - tol))
        drawn_tip = (float(rng.uniform(*TIP_START_X_UM)), float(rng.uniform(*TIP_START_Y_UM)))
        self.world = World(
            params if params is not None else drawn,
            polar_angle_rad=drawn_polar if polar_angle_rad is None else float(polar_angle_rad),
            tip_um=drawn_tip if tip_um is None else (float(tip_um[0]), float(tip_um[1])),
            major_axis_angle_rad=0.0 if major_axis_angle_rad is None else major_axis_angle_rad,
        )
        self.steps = 0
        self._done = False
        return self.world

    def step(self, action: int) -> TaskStep:
        """Apply one of the five actions and score it (Eq. 5)."""
        world = self.world
        if world is None:
            raise RuntimeError("call reset() before step()")
        dx, dy = ACTION_DELTAS_UM[action]
        prev_tip = world.tip_um
        prev_err = _target_error_rad(world.polar_angle_rad)
        move = world.move(dx, dy)
        self.steps += 1
        err = _target_error_rad(move.polar_angle_rad)
        out_of_sight = not in_field_of_view(move.tip_um)
        # the paper: a pipette that moves out of sight fails the task, even on the step that
        # brings the polar body within the tolerance
        success = err <= math.radians(SUCCESS_TOLERANCE_DEG) and not out_of_sight
        terminated = success or out_of_sight
        truncated = not terminated and self.steps >= self.max_episode_steps
        w = self.weights
        prev_dist = math.hypot(*prev_tip)
        approach = (
            w.approach_per_um * (prev_dist - math.hypot(*move.tip_um))
            if prev_dist > APPROACH_RADIUS_UM
            else 0.0
        )
        terms = {
            "success": w.success if success else 0.0,
            "fail": w.fail if (out_of_sight or truncated) else 0.0,
            "time": w.time,
            "force": w.force_per_n * move.force_n,
            "approach": approach,
            "rotation": w.rotation_per_rad * (prev_err - err),
        }
        return TaskStep(
            move=move,
            reward=float(sum(terms.values())),
            reward_terms=terms,
            terminated=terminated,
            truncated=truncated,
            is_success=success,
            out_of_sight=out_of_sight,
        )
