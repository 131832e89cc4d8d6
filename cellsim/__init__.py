"""cellsim: a simulator of robotic cell rotation and the gymnasium task ``CellRotation-v0``.

Implements "Automatic Cell Rotation Method Based on Deep Reinforcement Learning": the contact
mechanics of Eq. 1-4 in a pymunk world (:mod:`cellsim.world`), the task and reward of Eq. 5
(:mod:`cellsim.task`) and the gymnasium environment (:mod:`cellsim.env`).

``import cellsim`` registers ``CellRotation-v0`` with gymnasium (also reachable as
``gymnasium.make("cellsim:CellRotation-v0")``); the env module itself is imported only when an env
is made, so the physics core stays free of gymnasium, torch and OpenCV.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from gymnasium.envs.registration import register, registry

from cellsim.params import ParamRanges, SimParams, load_preset

__all__ = ["ENV_ID", "ParamRanges", "SimParams", "__version__", "load_preset", "make_env"]

__version__ = "0.1.0"

ENV_ID = "CellRotation-v0"
"""The gymnasium id of the cell-rotation env."""

if ENV_ID not in registry:
    # The env counts its own steps (the timeout penalty is part of the reward), so no TimeLimit.
    register(id=ENV_ID, entry_point="cellsim.env:CellRotationEnv", max_episode_steps=None)


def make_env(stack: int = 4, **kwargs: Any) -> Any:
    """Make ``CellRotation-v0``, with the last ``stack`` observations stacked.

    Parameters
    ----------
    stack : int, default 4
        Number of consecutive observations stacked by gymnasium's ``FrameStackObservation``
        (padded with the reset observation); 4 with pixels is the paper's 4×80×80 input. With
        ``stack=1`` the env is returned unstacked.
    **kwargs
        Arguments of :class:`cellsim.env.CellRotationEnv` (``obs_mode``, ``render_mode``,
        ``ranges``, ``randomize``, ``reward_weights``, ``max_episode_steps``, ``preset``,
        ``stroke_memory``, ``channel_axis``). ``channel_axis=True`` is for an unstacked pixel env
        (``stack=1``): a stack already is the frames' channel axis.

    Returns
    -------
    gymnasium.Env
        The (wrapped) environment.
    """
    import gymnasium as gym
    from gymnasium.wrappers import FrameStackObservation

    if int(stack) < 1:
        raise ValueError(f"stack = {stack!r} must be ≥ 1")
    if kwargs.get("channel_axis") and int(stack) > 1:
        raise ValueError(
            f"channel_axis = True with stack = {stack}: the stack is already the channel axis"
            " (stack, 80, 80); use channel_axis only with stack = 1"
        )
    spec = gym.spec(ENV_ID)
    if "max_episode_steps" in kwargs:
        # gym.make keeps a max_episode_steps argument for its own TimeLimit wrapper and does
        # not pass it on; the env counts its steps itself, so it goes in through the spec
        steps = kwargs.pop("max_episode_steps")
        spec = dataclasses.replace(spec, kwargs={**spec.kwargs, "max_episode_steps": steps})
    env = gym.make(spec, **kwargs)
    return FrameStackObservation(env, int(stack)) if int(stack) > 1 else env
