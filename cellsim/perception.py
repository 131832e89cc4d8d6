"""Imperfect perception for state observations: the errors a vision system makes, without images.

A controller trained on the simulator's exact state meets, on a rig, a state read from a camera:
the injection pipette's tip, the cell's outline and the polar body are each measured with an
error that mostly holds for a whole episode (the illumination, the glass and the focus do not
change while one cell is turned) plus a little frame-to-frame scatter. Pressing to a few
micrometres of indentation, an agent that trusts a cell outline 3 µm too large never touches the
cell. :class:`PerceptionError` gives a state env those errors, so that an agent can be trained
to cope with them (domain randomization of the observation; the simulation itself is exact):

* the tip is seen shifted by an offset drawn per episode (each axis, standard deviation
  ``tip_um``);
* the cell is seen larger or smaller by an offset of its semi-axes drawn per episode (``cell_um``),
  its centre where it is;
* the polar body's angle is seen off by a per-episode offset and a per-frame scatter
  (``polar_deg`` each).

The contact fields (indentation, contact, normal) are those of the seen geometry, as a vision
system computes them (``calibration.loop`` does the same from real detections); the stroke
memory (``stroke_memory=True``) stays the simulator's, being what the operator felt rather than
saw. The defaults are the errors that the project's micrograph pipeline makes in the loop's
scenes (see ``docs/evaluation.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np

from cellsim.env import state_fields
from cellsim.world import World

__all__ = ["PERCEPTION_STREAM", "PerceptionError", "PerceptionOffsets"]

PERCEPTION_STREAM = 0x5EE
"""Second word of the seed sequence of an episode's perception errors (apart from the env's)."""


@dataclass(frozen=True)
class PerceptionOffsets:
    """One episode's perception errors.

    Attributes
    ----------
    tip_um : tuple of float
        Offset of the seen tip (x, y) [µm].
    cell_um : float
        Offset of both seen semi-axes [µm].
    polar_deg : float
        Offset of the seen polar-body angle [deg] (the per-frame scatter comes on top).
    """

    tip_um: tuple[float, float] = (0.0, 0.0)
    cell_um: float = 0.0
    polar_deg: float = 0.0


class PerceptionError(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """State observations of ``CellRotation-v0`` as an imperfect vision system reads them.

    Parameters
    ----------
    env : gymnasium.Env
        An unstacked ``CellRotation-v0`` with ``obs_mode="state"`` (put a frame stack on top).
    tip_um : float, default 1.5
        Standard deviation of the per-episode tip offset, each axis [µm].
    cell_um : float, default 2.5
        Standard deviation of the per-episode offset of the cell's semi-axes [µm].
    polar_deg : float, default 3.0
        Standard deviation of the per-episode polar-angle offset and of its per-frame scatter
        [deg].

    Notes
    -----
    The errors of an episode reset with a seed are drawn from
    ``SeedSequence([seed, PERCEPTION_STREAM])``: the scene is the env's, whatever the errors.
    ``info["perception"]`` holds the episode's :class:`PerceptionOffsets`.
    """

    def __init__(
        self, env: gym.Env, tip_um: float = 1.5, cell_um: float = 2.5, polar_deg: float = 3.0
    ) -> None:
        gym.utils.RecordConstructorArgs.__init__(
            self, tip_um=tip_um, cell_um=cell_um, polar_deg=polar_deg
        )
        gym.Wrapper.__init__(self, env)
        base = env.unwrapped
        if getattr(base, "obs_mode", None) != "state" or len(env.observation_space.shape) != 1:
            raise ValueError("PerceptionError wraps an unstacked CellRotation-v0 with state obs")
        for name, v in (("tip_um", tip_um), ("cell_um", cell_um), ("polar_deg", polar_deg)):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PerceptionError: {name} = {v!r} must be a number ≥ 0")
        self.sd = (float(tip_um), float(cell_um), float(polar_deg))
        self._rng = np.random.default_rng()
        self.offsets = PerceptionOffsets()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env and draw the episode's perception errors."""
        _, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), PERCEPTION_STREAM]))
        tip, cell, polar = self.sd
        x, y = self._rng.normal(0.0, tip, 2) if tip > 0 else (0.0, 0.0)
        self.offsets = PerceptionOffsets(
            tip_um=(float(x), float(y)),
            cell_um=float(self._rng.normal(0.0, cell)) if cell > 0 else 0.0,
            polar_deg=float(self._rng.normal(0.0, polar)) if polar > 0 else 0.0,
        )
        return self._observe(), {**info, "perception": self.offsets}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step the env; the observation is the seen state of its new scene."""
        _, reward, terminated, truncated, info = self.env.step(action)
        return self._observe(), reward, terminated, truncated, {**info, "perception": self.offsets}

    def seen_world(self) -> World:
        """The scene as seen this frame: tip, cell size and polar angle with their errors."""
        base = self.env.unwrapped
        world: World = base.world
        off = self.offsets
        scatter = self._rng.normal(0.0, self.sd[2]) if self.sd[2] > 0 else 0.0
        cell = world.params.cell
        a, b = cell.semi_major_um + off.cell_um, cell.semi_minor_um + off.cell_um
        try:
            params = world.params.replace(cell_minor_axis_um=2.0 * b, ellipticity=a / b)
        except ValueError:  # outside the model's ranges: the seen size stays the true one
            params = world.params
        state = world.snapshot()
        tip = (state.tip_um[0] + off.tip_um[0], state.tip_um[1] + off.tip_um[1])
        turn = math.radians(off.polar_deg + scatter)
        state = replace(state, params=params, tip_um=tip,
                        polar_offset_rad=state.polar_offset_rad + turn)  # fmt: skip
        return World.from_state(state, holding_face_um=world.holding_rect_um[2])

    def _observe(self) -> np.ndarray:
        base = self.env.unwrapped
        seen = self.seen_world()
        vec = np.array(state_fields(seen, seen.move(0.0, 0.0)), dtype=np.float32)
        if base.stroke_memory:
            vec = np.concatenate([vec, base.state_vector()[len(vec) :]])
        space = self.observation_space
        return np.clip(vec, space.low, space.high).astype(np.float32)
