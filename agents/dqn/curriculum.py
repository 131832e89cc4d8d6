"""Which scene each step 2 episode plays: new ones, hard starts and replays of failed ones.

Every step 2 episode starts from ``env.reset(seed=s)``; the seed fixes the whole scene (cell
shape, mechanics, polar body, pipette start), and ``episodes.csv`` logs it. :class:`SceneCurriculum`
draws the seeds: with ``hard_start_fraction`` a share of the episodes are new scenes whose polar
body starts at least :data:`HARD_START_DEG` from three o'clock (where the failures are); of the
others, ``replay_failed_fraction`` replay the scene of a failed episode not yet solved
(:class:`FailedScenes`, as in prioritised level replay, Jiang et al. 2021).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["FAILED_SCENES_KEPT", "HARD_START_DEG", "FailedScenes", "SceneCurriculum"]

HARD_START_DEG = 110.0
"""The least distance of a hard start's polar body from three o'clock [deg] (a third of the
scenes; every failure of the ``fast`` state preset starts farther)."""

FAILED_SCENES_KEPT = 200
"""The most recent failed scenes kept for replay."""


class FailedScenes:
    """Scenes of failed training episodes, replayed until the agent solves them.

    With probability ``fraction`` a new episode replays the seed of a failed episode not yet
    solved instead of a new one; a replayed scene that succeeds is dropped.

    Parameters
    ----------
    fraction : float
        Probability of replaying a kept failure (0: every episode is new, the paper's loop).
    capacity : int, default FAILED_SCENES_KEPT
        Most recent failures kept.
    """

    def __init__(self, fraction: float, capacity: int = FAILED_SCENES_KEPT) -> None:
        self.fraction = float(fraction)
        self._seeds: deque[int] = deque(maxlen=int(capacity))

    def __len__(self) -> int:
        return len(self._seeds)

    def draw(self, rng: np.random.Generator) -> int:
        """The seed of the next episode: a new one, or a kept failure."""
        seed = int(rng.integers(2**31))
        if self.fraction > 0 and self._seeds and rng.random() < self.fraction:
            seed = self._seeds[int(rng.integers(len(self._seeds)))]
        return seed

    def record(self, seed: int, success: bool) -> None:
        """Keep a failed episode's seed; forget a solved one."""
        if self.fraction <= 0:
            return
        if success:
            if seed in self._seeds:
                self._seeds.remove(seed)
        elif seed not in self._seeds:
            self._seeds.append(int(seed))

    def seeds(self) -> list[int]:
        """The kept seeds, oldest first (saved in checkpoints)."""
        return list(self._seeds)

    def load(self, seeds: Sequence[int]) -> None:
        """Restore :meth:`seeds` from a checkpoint."""
        self._seeds.clear()
        self._seeds.extend(int(s) for s in seeds)


class SceneCurriculum:
    """Draws and resets each step 2 episode's scene.

    Parameters
    ----------
    hard_start_fraction : float
        Share of the episodes that are new scenes starting at least ``hard_start_deg`` away.
    replay_failed_fraction : float
        Share of the other episodes that replay a failed scene (:class:`FailedScenes`).
    hard_start_deg : float, default HARD_START_DEG
        The least starting distance of a hard start [deg].
    """

    def __init__(
        self,
        hard_start_fraction: float,
        replay_failed_fraction: float,
        hard_start_deg: float = HARD_START_DEG,
    ) -> None:
        self.hard_start_fraction = float(hard_start_fraction)
        self.hard_start_deg = float(hard_start_deg)
        self.failed = FailedScenes(replay_failed_fraction)

    def reset(self, env: Any, rng: np.random.Generator) -> tuple[np.ndarray, int]:
        """Reset ``env`` to the next episode's scene; its first observation and its seed."""
        if self.hard_start_fraction > 0 and rng.random() < self.hard_start_fraction:
            while True:  # a new scene that starts far from the target (≈ 2.5 draws at 110°)
                seed = int(rng.integers(2**31))
                obs, info = env.reset(seed=seed)
                if abs(info["polar_angle_deg"]) >= self.hard_start_deg:
                    return obs, seed
        seed = self.failed.draw(rng)
        obs, _ = env.reset(seed=seed)
        return obs, seed

    def record(self, seed: int, success: bool) -> None:
        """The outcome of the episode of ``seed``."""
        self.failed.record(seed, success)
