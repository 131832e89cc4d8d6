"""The abstract 80 x 80 frame of Fig. 3(q) for a detected scene (step 6).

The frame is drawn by the simulator's own renderer (:class:`cellsim.render.FrameRenderer`) from a
:class:`cellsim.world.World` built from the scene, so that the frame of a real cell is exactly what
``CellRotation-v0`` shows its policy for the same geometry: holding-pipette rectangle, cell
ellipse, polar-body circle and injection-pipette trapezoid as flat grey levels
(:data:`cellsim.render.GREY_LEVELS`), anti-aliased with sub-pixel precision, over the field of view
:data:`cellsim.task.FIELD_OF_VIEW_UM`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from cellsim.params import SimParams
from cellsim.scene import Scene

__all__ = ["DEFAULT_TIP_UM", "abstract_frame", "world_from_scene"]

DEFAULT_TIP_UM = (150.0, 40.0)
"""Pipette tip used when a scene has none (injection pipette not detected) [µm]."""


def world_from_scene(scene: Scene, base: SimParams | None = None) -> object:
    """Build the simulator's :class:`cellsim.world.World` for a scene.

    Parameters
    ----------
    scene : Scene
        Geometry (and any parameters) from :func:`calibration.pipeline.scene_from_detection`.
    base : SimParams, optional
        Values of the parameters the scene does not fix (default: nominal).

    Returns
    -------
    cellsim.world.World

    Raises
    ------
    ValueError
        If the pipette tip lies inside the holding pipette.
    """
    from cellsim.world import World

    tip = scene.pipette_tip_um if scene.pipette_tip_um is not None else DEFAULT_TIP_UM
    return World(
        scene.sim_params(base),
        polar_angle_rad=math.radians(scene.polar_angle_deg),
        tip_um=tip,
        major_axis_angle_rad=math.radians(scene.major_axis_angle_deg),
    )


def abstract_frame(scene: Scene, base: SimParams | None = None) -> NDArray[np.uint8]:
    """Render the abstract frame of a scene, as the environment would.

    Parameters
    ----------
    scene : Scene
        The scene.
    base : SimParams, optional
        Parameters the scene does not fix (default: nominal).

    Returns
    -------
    ndarray of uint8, shape (80, 80)
        Grey levels of :data:`cellsim.render.GREY_LEVELS`.
    """
    from cellsim.render import FrameRenderer

    return FrameRenderer().abstract_frame(world_from_scene(scene, base))
