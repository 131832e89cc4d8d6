"""Exploration schedules: the paper's ε annealing (Section III, step 2).

The paper: "an initial random phase of 5000 frames for agent observation and an annealing phase of
200000 frames for exploration (number of frames to change from 20% random actions to 0.01% random
actions)". :class:`EpsilonSchedule` holds ε at its start value during the observation frames, then
lowers it linearly to its end value and keeps it there.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EpsilonSchedule", "linear_schedule"]


def linear_schedule(start: float, end: float, duration: int, t: int) -> float:
    """Value at time ``t`` of a ramp from ``start`` (t = 0) to ``end`` (t ≥ ``duration``).

    Parameters
    ----------
    start, end : float
        Values at the two ends of the ramp.
    duration : int
        Length of the ramp; ``duration <= 0`` gives ``end`` at once.
    t : int
        Time (clipped below at 0).

    Returns
    -------
    float
        The interpolated value.
    """
    if duration <= 0:
        return float(end)
    frac = min(max(t, 0) / duration, 1.0)
    return float(start + frac * (end - start))


@dataclass(frozen=True)
class EpsilonSchedule:
    """ε of ε-greedy exploration as a function of the env frame count of step 2.

    Attributes
    ----------
    start : float
        ε during the observation frames and at the start of the annealing (paper: 0.2).
    end : float
        ε after the annealing (paper: 0.0001).
    anneal_frames : int
        Frames over which ε falls linearly from ``start`` to ``end`` (paper: 200,000).
    observe_frames : int
        Frames before the annealing (and the learning) begins (paper: 5,000).
    """

    start: float = 0.2
    end: float = 0.0001
    anneal_frames: int = 200_000
    observe_frames: int = 5_000

    def __post_init__(self) -> None:
        for name in ("start", "end"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"epsilon {name} = {value!r} must be in [0, 1]")
        for name in ("anneal_frames", "observe_frames"):
            if getattr(self, name) < 0:
                raise ValueError(f"epsilon {name} = {getattr(self, name)!r} must be ≥ 0")

    def __call__(self, frame: int) -> float:
        """ε at env frame ``frame`` (0-based) of step 2."""
        return linear_schedule(
            self.start, self.end, self.anneal_frames, frame - self.observe_frames
        )
