"""Reading the scene's state from the frames: the pixel agent's state estimator (step 0).

A Q-network that learns the abstract frames end to end must learn, from the reward alone, to see
a 1 µm indentation in an 80×80 frame at 4 µm per pixel; on a CPU it makes too few updates in an
hour to get there (docs/experiments.md, "The end-to-end CNN"). The demonstrations hold, beside
every frame, the state vector of the same instant, so the pixel agent can instead be taught to
*see* by supervised learning first, and to *act* by reinforcement learning on what it sees:

* **step 0** (:func:`fit_estimator`): a small CNN, :class:`StateEstimator`, is fitted to map each
  stack of frames to the 13 fields of the state vector (:data:`cellsim.env.STATE_FIELDS`) and to
  whether the last move turned the cell. Its input also carries the image moments of each grey
  level of the last two frames (area, centroid, second moments: :func:`frame_moments`), which
  give the positions and the polar body's direction with sub-pixel precision where the
  convolutions would need many updates to learn them;
* :class:`StrokeTracker` keeps the stroke memory (:data:`cellsim.env.MEMORY_FIELDS`) from the
  estimates, as the env does from its contacts: the depth of the last move that turned the cell
  and where, and the deepest press since;
* steps 1 and 2 are the state agent's, on the estimated vectors: the Q-network is an MLP on the
  last ``stack`` estimates (:class:`EstimatedObservation`, :class:`EstimatedStateEnv`).

The agent's only input is the frames, in training and in evaluation; the true state is used once,
as the supervised target of step 0 (privileged information available in simulation, as in
asymmetric actor-critic training, Pinto et al. 2018). ``cellsim evaluate`` on such a checkpoint
plays the pixel env (:class:`agents.dqn.checkpoint.DQNPolicy` with ``estimator``).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from cellsim.env import MEMORY_FIELDS, STATE_FIELDS
from cellsim.errors import CellsimError
from cellsim.render import FRAME_SIZE_PX, GREY_LEVELS
from cellsim.task import EDGE_MARGIN_CAP_UM

__all__ = [
    "ESTIMATED_FIELDS",
    "OBS_FIELDS",
    "EstimatedObservation",
    "EstimatedStateEnv",
    "EstimatorFit",
    "StateEstimator",
    "StrokeTracker",
    "estimated_states",
    "fit_estimator",
    "frame_moments",
    "turn_labels",
    "with_tip_reading",
]

ESTIMATED_FIELDS: tuple[str, ...] = (*(f[0] for f in STATE_FIELDS), "turned")
"""Outputs of :class:`StateEstimator`: the state vector's 13 fields, then P(the last move turned
the cell)."""

OBS_FIELDS: tuple[str, ...] = (*(f[0] for f in STATE_FIELDS), *(f[0] for f in MEMORY_FIELDS))
"""Fields of one estimated observation vector: the 13 estimated state fields and the tracked
stroke memory, in the order of ``CellRotationEnv(obs_mode="state", stroke_memory=True)``."""

_N_STATE = len(STATE_FIELDS)
_IN_CONTACT = ESTIMATED_FIELDS.index("in_contact")
_TIP_X, _TIP_Y = ESTIMATED_FIELDS.index("tip_x"), ESTIMATED_FIELDS.index("tip_y")
_EDGE_MARGIN = ESTIMATED_FIELDS.index("edge_margin")
_INDENT = ESTIMATED_FIELDS.index("indentation")
_NORMAL = (ESTIMATED_FIELDS.index("normal_cos"), ESTIMATED_FIELDS.index("normal_sin"))
_LEVELS = tuple(sorted(v / 255.0 for v in GREY_LEVELS.values()))
N_MOMENTS = 6 * len(_LEVELS)
"""Image moments per frame (:func:`frame_moments`)."""
_CELL_LEVEL = _LEVELS.index(GREY_LEVELS["cell"] / 255.0)
_POLAR_LEVEL = _LEVELS.index(GREY_LEVELS["polar_body"] / 255.0)


def _level_weights() -> np.ndarray:
    """``(256, 5)``: the weight of each grey level of :data:`_LEVELS` for every uint8 value."""
    values = np.arange(256) / 255.0
    levels = np.asarray(_LEVELS)
    table = np.stack(
        [np.interp(values, levels, np.eye(len(levels))[k]) for k in range(len(levels))]
    )
    return np.ascontiguousarray(table.T, dtype=np.float32)


_WEIGHTS = _level_weights()
_MOMENT_CHUNK = 1024  # frames per look-up in frame_moments (131 MB of weights at 80×80)
_BASES: dict[tuple[int, int], np.ndarray] = {}


def _basis(h: int, w: int) -> np.ndarray:
    """``(6, H·W)``: 1, x, y, x², y², xy of every pixel, x and y in [−1, 1] (cached)."""
    if (h, w) not in _BASES:
        ys, xs = np.meshgrid(
            np.linspace(-1.0, 1.0, h, dtype=np.float32),
            np.linspace(-1.0, 1.0, w, dtype=np.float32),
            indexing="ij",
        )
        ys, xs = ys.reshape(-1), xs.reshape(-1)
        _BASES[h, w] = np.stack([np.ones_like(xs), xs, ys, xs * xs, ys * ys, xs * ys])
    return _BASES[h, w]


def frame_moments(frames: torch.Tensor | np.ndarray) -> torch.Tensor:
    """Area, centroid and second moments of each grey level of abstract frames.

    Each pixel belongs to the grey levels of :data:`cellsim.render.GREY_LEVELS` with triangular
    weights (1 at the level, falling to 0 at the next level up or down), so an anti-aliased edge
    pixel counts partly to both shapes it mixes. Per level: area (share of the frame × 10),
    centroid (x rightwards and y downwards, the image's rows, in [−1, 1] across the frame) and
    the variances and covariance of x and y (× 10). Computed in numpy, a table look-up and one
    matrix product per frame; each frame's moments do not depend on the others in the batch.

    Parameters
    ----------
    frames : torch.Tensor or numpy.ndarray
        ``(n, H, W)`` uint8 grey levels.

    Returns
    -------
    torch.Tensor
        ``(n, 30)`` float32: the six moments of each of the five levels, level by level.
    """
    arr = frames.numpy() if isinstance(frames, torch.Tensor) else np.asarray(frames)
    n, h, w = arr.shape
    raw = np.empty((n, 6, len(_LEVELS)), dtype=np.float32)  # sums of 1, x, y, x², y², xy
    for i in range(0, n, _MOMENT_CHUNK):  # the look-up table's (chunk, HW, 5) weights at a time
        weight = _WEIGHTS.take(arr[i : i + _MOMENT_CHUNK].reshape(-1, h * w), axis=0)
        np.matmul(_basis(h, w), weight, out=raw[i : i + _MOMENT_CHUNK])
    area = raw[:, 0] + 1e-3
    mx, my = raw[:, 1] / area, raw[:, 2] / area
    vx = raw[:, 3] / area - mx * mx
    vy = raw[:, 4] / area - my * my
    cxy = raw[:, 5] / area - mx * my
    moments = np.stack([area * (10.0 / (h * w)), mx, my, vx * 10.0, vy * 10.0, cxy * 10.0], 2)
    return torch.from_numpy(np.ascontiguousarray(moments, dtype=np.float32).reshape(n, -1))


class StateEstimator(nn.Module):
    """CNN from a stack of abstract frames to the state vector and whether the cell turned.

    Four stride-2 convolutions (16, 32, 64, 64 channels; 80 → 5 px) and a 256-unit layer see
    the whole stack; the image moments of the last two frames (:func:`frame_moments`) join
    them, standardised (``moment_mean``, ``moment_scale``), before two more layers give the 14
    outputs of :data:`ESTIMATED_FIELDS`, standardised too (``target_mean``, ``target_scale``;
    all four are buffers, saved with the weights). About 7 M multiply-adds per stack, against
    the Fig. 4 Q-network's 5.8 M.

    Parameters
    ----------
    stack : int, default 4
        Frames per input (≥ 2: whether the cell turned needs two).
    frame_size : int, default 80
        Side of a frame [px].
    """

    def __init__(self, stack: int = 4, frame_size: int = FRAME_SIZE_PX) -> None:
        super().__init__()
        if int(stack) < 2:
            raise ValueError(f"stack = {stack!r}: the state estimator needs at least 2 frames")
        self.stack = int(stack)
        self.frame_size = int(frame_size)
        self.cnn = nn.Sequential(
            nn.Conv2d(self.stack, 16, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(16, 32, 3, 2, 1),
            nn.ReLU(),
            nn.Conv2d(32, 64, 3, 2, 1),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, 2, 1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            n_conv = self.cnn(torch.zeros(1, self.stack, self.frame_size, self.frame_size)).shape[1]
        self.cnn.append(nn.Linear(n_conv, 256))
        self.cnn.append(nn.ReLU())
        n_out = len(ESTIMATED_FIELDS)
        self.head = nn.Sequential(
            nn.Linear(256 + 2 * N_MOMENTS, 256), nn.ReLU(), nn.Linear(256, n_out)
        )
        self.register_buffer("target_mean", torch.zeros(n_out))
        self.register_buffer("target_scale", torch.ones(n_out))
        self.register_buffer("moment_mean", torch.zeros(2 * N_MOMENTS))
        self.register_buffer("moment_scale", torch.ones(2 * N_MOMENTS))

    @staticmethod
    def moments(frames: torch.Tensor) -> torch.Tensor:
        """Image moments of the last two frames of uint8 stacks, unstandardised ``(n, 60)``."""
        return torch.cat([frame_moments(frames[:, -1]), frame_moments(frames[:, -2])], 1)

    @staticmethod
    def turn_deg(moments: torch.Tensor) -> torch.Tensor:
        """How far the cell turned between the last two frames [deg], read from their moments.

        The change of the polar body's direction seen from the cell's centre (the centroids
        of their grey levels), as a magnitude. A turn of Eq. 3 moves the polar body about
        1° per step, a fifth of a pixel; the centroids of the anti-aliased shapes resolve that,
        and a press that does not turn the cell changes it by hundredths of a degree.

        Parameters
        ----------
        moments : torch.Tensor
            ``(n, 60)`` output of :meth:`moments`.

        Returns
        -------
        torch.Tensor
            ``(n,)`` float32, in [0, 180].
        """

        def direction(frame: int) -> torch.Tensor:
            m = moments[:, frame * N_MOMENTS : (frame + 1) * N_MOMENTS].reshape(-1, len(_LEVELS), 6)
            d = m[:, _POLAR_LEVEL, 1:3] - m[:, _CELL_LEVEL, 1:3]
            return torch.atan2(d[:, 1], d[:, 0])

        change = direction(0) - direction(1)
        return torch.rad2deg(torch.remainder(change + math.pi, 2 * math.pi) - math.pi).abs()

    def forward(self, frames: torch.Tensor, moments: torch.Tensor | None = None) -> torch.Tensor:
        """Standardised outputs ``(n, 14)`` of uint8 frames ``(n, stack, H, W)``.

        ``moments`` (:meth:`moments` of the same frames) saves computing them again.
        """
        if frames.dtype != torch.uint8:
            raise TypeError(f"the state estimator reads uint8 frames, got {frames.dtype}")
        x = frames.float().div_(255.0)
        raw = self.moments(frames) if moments is None else moments
        features = self.cnn(x.contiguous(memory_format=torch.channels_last))
        return self.head(torch.cat([features, (raw - self.moment_mean) / self.moment_scale], 1))

    @torch.no_grad()
    def estimate(
        self,
        frames: np.ndarray,
        batch_size: int = 512,
        turn_threshold_deg: float = 0.0,
        moments: torch.Tensor | np.ndarray | None = None,
    ) -> np.ndarray:
        """Estimates in the state vector's units, ``(n, 14)``; the last column is P(turned).

        Parameters
        ----------
        frames : numpy.ndarray
            ``(n, stack, H, W)`` uint8 stacks, or one ``(stack, H, W)`` stack (then ``(14,)``).
        batch_size : int, default 512
            Stacks per forward pass.
        turn_threshold_deg : float, default 0.0
            If > 0, the last column is instead 1.0 where the cell turned by more than this
            between the last two frames (:meth:`turn_deg`), else 0.0: the moments read a turn
            more reliably than the learned classifier (BENCHMARKS.md, "Pixel observations,
            the `fast` preset", "Which of the estimator's readings cost most").
        moments : torch.Tensor or numpy.ndarray, optional
            ``(n, 60)`` (or ``(60,)`` with one stack): :meth:`moments` of these stacks, if
            already known (the same numbers: each frame's moments are its own).
        """
        frames = np.asarray(frames)
        single = frames.ndim == 3
        batch = frames[None] if single else frames
        expected = (self.stack, self.frame_size, self.frame_size)
        if batch.ndim != 4 or batch.shape[1:] != expected:
            raise CellsimError(
                f"the state estimator reads stacks of shape {expected}, got {frames.shape}"
            )
        known = None
        if moments is not None:
            known = torch.as_tensor(moments, dtype=torch.float32).reshape(len(batch), -1)
        was_training = self.training
        if was_training:
            self.eval()
        out, turns = [], []
        with torch.inference_mode():
            for i in range(0, len(batch), int(batch_size)):
                chunk = torch.from_numpy(
                    np.ascontiguousarray(batch[i : i + int(batch_size)], dtype=np.uint8)
                )
                m = self.moments(chunk) if known is None else known[i : i + int(batch_size)]
                z = self(chunk, m)
                out.append(z * self.target_scale + self.target_mean)
                if turn_threshold_deg > 0:
                    turns.append(self.turn_deg(m))
        if was_training:
            self.train()
        est = torch.cat(out).numpy() if out else np.zeros((0, len(ESTIMATED_FIELDS)), np.float32)
        if turn_threshold_deg > 0:
            est[:, -1] = torch.cat(turns).numpy() > turn_threshold_deg if turns else 0.0
        else:
            est[:, -1] = 1.0 / (1.0 + np.exp(-est[:, -1]))  # the logit → P(turned)
        return est[0] if single else est


class StrokeTracker:
    """The stroke memory kept from estimates, as the env keeps it from its contacts.

    The env's rule (``CellRotationEnv._remember``): after a move in contact with the cell, if
    the cell turned, remember the move's indentation and contact normal and reset the deepest
    press; if it did not, raise the deepest press to the move's indentation. Here "in contact"
    is ``in_contact`` > 0.5 and "turned" P(turned) > 0.5 of :meth:`StateEstimator.estimate`.
    """

    def __init__(self) -> None:
        self.memory = np.zeros(len(MEMORY_FIELDS), dtype=np.float32)
        self._moved = False

    def reset(self) -> None:
        """Start an episode: nothing remembered; the first estimate is the reset frame's."""
        self.memory[:] = 0.0
        self._moved = False

    def update(self, estimate: np.ndarray) -> np.ndarray:
        """Fold in the estimate of the newest frame; return the 17-field observation vector."""
        est = np.asarray(estimate, dtype=np.float32)
        if self._moved and est[_IN_CONTACT] > 0.5:
            depth = max(float(est[_INDENT]), 0.0)
            if est[-1] > 0.5:
                self.memory[:] = (depth, est[_NORMAL[0]], est[_NORMAL[1]], 0.0)
            else:
                self.memory[3] = max(float(self.memory[3]), depth)
        self._moved = True
        return np.concatenate([est[:_N_STATE], self.memory]).astype(np.float32)


def _stack_indices(episode_start: np.ndarray, n_frames: int, stack: int) -> np.ndarray:
    """``(F, stack)`` frame indices of the stack ending at each frame (reset-frame padding)."""
    idx = np.arange(n_frames, dtype=np.int64)
    ep = np.searchsorted(episode_start, idx, side="right") - 1
    start = np.asarray(episode_start, dtype=np.int64)[ep]
    return np.maximum(start[:, None], idx[:, None] + np.arange(-(stack - 1), 1))


def turn_labels(memory: np.ndarray, episode_start: np.ndarray) -> np.ndarray:
    """Whether the move that led to each frame turned the cell, from the recorded stroke memory.

    The env rewrites the memory's turn fields (and zeroes the deepest press) on every move that
    turns the cell, so a frame is labelled "turned" when its turn fields differ from the
    previous frame's, or when they are equal but the deepest press fell. Reset frames are not.

    Parameters
    ----------
    memory : numpy.ndarray
        ``(F, 4)`` stroke memory of every frame (the demonstrations' ``memory``).
    episode_start : numpy.ndarray
        Frame index of each episode's reset frame.

    Returns
    -------
    numpy.ndarray of bool, shape (F,)
    """
    memory = np.asarray(memory)
    n = len(memory)
    prev = _stack_indices(episode_start, n, 2)[:, 0]
    changed = np.any(memory[:, :3] != memory[prev, :3], axis=1)
    rearmed = (memory[:, 0] > 0) & (memory[:, 3] < memory[prev, 3])
    labels = changed | rearmed
    labels[np.asarray(episode_start, dtype=np.int64)] = False
    return labels


def _targets(data: Mapping[str, np.ndarray]) -> np.ndarray:
    """``(F, 14)`` float32 targets of recorded frames: the 13 state fields, then "turned"."""
    starts = np.asarray(data["episode_start"], dtype=np.int64)
    return np.concatenate(
        [
            np.asarray(data["states"], dtype=np.float32)[:, :_N_STATE],
            turn_labels(data["memory"], starts)[:, None].astype(np.float32),
        ],
        axis=1,
    )


def _loss(
    estimator: StateEstimator,
    frames: torch.Tensor,
    targets: torch.Tensor,
    moments: torch.Tensor | None = None,
) -> torch.Tensor:
    """Step 0's loss: MSE on the standardised fields, binary cross-entropy on "turned"."""
    out = estimator(frames, moments)
    return nn.functional.mse_loss(
        out[:, :-1], targets[:, :-1]
    ) + nn.functional.binary_cross_entropy_with_logits(out[:, -1], targets[:, -1])


def _stack_moments(per_frame: torch.Tensor, stacks: np.ndarray) -> torch.Tensor:
    """:meth:`StateEstimator.moments` of ``frames[stacks]`` from each frame's ``(F, 30)``."""
    return torch.cat([per_frame[stacks[:, -1]], per_frame[stacks[:, -2]]], 1)


def _estimate_stacks(
    estimator: StateEstimator,
    frames: np.ndarray,
    stacks: np.ndarray,
    batch_size: int = 512,
    turn_threshold_deg: float = 0.0,
    per_frame: torch.Tensor | None = None,
) -> np.ndarray:
    """:meth:`StateEstimator.estimate` of ``frames[stacks]``, gathered one batch at a time.

    ``per_frame``: :func:`frame_moments` of ``frames``, if already known.
    """
    chunks = []
    for i in range(0, len(stacks), batch_size):
        idx = stacks[i : i + batch_size]
        m = None if per_frame is None else _stack_moments(per_frame, idx)
        chunks.append(estimator.estimate(frames[idx], batch_size, turn_threshold_deg, m))
    return np.concatenate(chunks) if chunks else np.zeros((0, len(ESTIMATED_FIELDS)), np.float32)


def estimated_states(
    estimator: StateEstimator,
    frames: np.ndarray,
    episode_start: np.ndarray,
    batch_size: int = 512,
    turn_threshold_deg: float = 0.0,
    moments: torch.Tensor | None = None,
    tip_reader: Any = None,
) -> np.ndarray:
    """The observation vectors an agent with ``estimator`` had at every frame of recorded episodes.

    Parameters
    ----------
    estimator : StateEstimator
        Fitted estimator.
    frames : numpy.ndarray
        ``(F, H, W)`` uint8 frames of whole episodes (the demonstrations' ``frames``).
    episode_start : numpy.ndarray
        Frame index of each episode's reset frame.
    batch_size : int, default 512
        Stacks per forward pass.
    turn_threshold_deg : float, default 0.0
        How the stroke memory learns that a move turned the cell: 0 from the estimator's
        classifier, > 0 from the moments (:meth:`StateEstimator.estimate`).
    moments : torch.Tensor, optional
        ``(F, 30)`` :func:`frame_moments` of ``frames``, if already known
        (:attr:`EstimatorFit.moments`); the same estimates, without computing them again.
    tip_reader : agents.dqn.tip_reader.TipReader, optional
        Read the tip from each frame by the pipette's shape, as :class:`EstimatedObservation`
        does with one (:func:`with_tip_reading`).

    Returns
    -------
    numpy.ndarray
        ``(F, 17)`` float32: estimated state fields and tracked stroke memory (:data:`OBS_FIELDS`).
    """
    starts = np.asarray(episode_start, dtype=np.int64)
    stacks = _stack_indices(starts, len(frames), estimator.stack)
    est = _estimate_stacks(estimator, frames, stacks, batch_size, turn_threshold_deg, moments)
    if tip_reader is not None:
        for i in range(len(frames)):
            est[i] = with_tip_reading(est[i], tip_reader.read(frames[i]))
    out = np.zeros((len(frames), len(OBS_FIELDS)), dtype=np.float32)
    is_start = np.zeros(len(frames), dtype=bool)
    is_start[starts] = True
    tracker = StrokeTracker()
    for i in range(len(frames)):
        if is_start[i]:
            tracker.reset()
        out[i] = tracker.update(est[i])
    return out


def with_tip_reading(estimate: np.ndarray, reading: Any) -> np.ndarray:
    """An estimate with the tip's position and ``edge_margin`` read from the frame instead.

    Where :class:`agents.dqn.tip_reader.TipReader` found the tip (within 12 µm of an edge,
    ``reading.tip_um`` given), its position (within about 0.5 µm) replaces the estimator's
    ``tip_x``, ``tip_y`` and ``edge_margin``, which near the edges are several µm off
    (docs/experiments.md, "The observed guard on the estimator's readings"); elsewhere
    ``estimate`` is returned unchanged.

    Parameters
    ----------
    estimate : numpy.ndarray
        ``(14,)`` :meth:`StateEstimator.estimate` of one stack.
    reading : agents.dqn.tip_reader.TipReading or None
        The reader's reading of the stack's newest frame.

    Returns
    -------
    numpy.ndarray
        ``(14,)``, a copy where changed.
    """
    if reading is None or reading.tip_um is None:
        return estimate
    out = np.array(estimate, dtype=np.float32, copy=True)
    out[_TIP_X], out[_TIP_Y] = reading.tip_um[0] / 100.0, reading.tip_um[1] / 100.0
    out[_EDGE_MARGIN] = min(max(min(reading.distances_um), 0.0), EDGE_MARGIN_CAP_UM) / 10.0
    return out


class EstimatedObservation:
    """Stacks of frames in, stacks of estimated observation vectors out, one step at a time.

    Parameters
    ----------
    estimator : StateEstimator
        Fitted estimator.
    stack : int
        Estimated vectors per output (the reset vector repeated at the start, as
        ``FrameStackObservation`` pads).
    turn_threshold_deg : float, default 0.0
        Whether a move turned the cell, for the stroke memory: 0 = the estimator's classifier,
        > 0 = the moments' reading of the turn above this (:meth:`StateEstimator.estimate`).
    tip_reader : agents.dqn.tip_reader.TipReader, optional
        Near the edges, take the tip's position and ``edge_margin`` from the newest frame read by
        the pipette's shape (:func:`with_tip_reading`); None = the estimator's alone.

    Notes
    -----
    The estimator's input includes the image moments of the last two frames. Stepping through an
    episode, the second-to-last frame of each stack is the last of the one before, so its
    moments are kept from that call and only the newest frame's are computed (the same numbers
    as computing both: each frame's moments are its own).
    """

    def __init__(
        self,
        estimator: StateEstimator,
        stack: int,
        turn_threshold_deg: float = 0.0,
        tip_reader: Any = None,
    ) -> None:
        self.estimator = estimator.eval()
        self.stack = int(stack)
        self.turn_threshold_deg = float(turn_threshold_deg)
        self.tip_reader = tip_reader
        self.tracker = StrokeTracker()
        self.seconds = 0.0  # spent estimating [s]
        self._vectors: deque[np.ndarray] = deque(maxlen=self.stack)
        self._last: tuple[np.ndarray, torch.Tensor] | None = None  # newest frame, its moments

    def reset(self) -> None:
        """Start an episode."""
        self.tracker.reset()
        self._vectors.clear()
        self._last = None

    def _moments(self, frames: np.ndarray) -> torch.Tensor:
        """:meth:`StateEstimator.moments` of one stack ``(1, 60)``, the older frame's kept."""
        newest = frame_moments(frames[-1:])
        if self._last is not None and np.array_equal(self._last[0], frames[-2]):
            older = self._last[1]
        elif np.array_equal(frames[-1], frames[-2]):  # the reset stack repeats its frame
            older = newest
        else:
            older = frame_moments(frames[-2:-1])
        self._last = (frames[-1].copy(), newest)
        return torch.cat([newest, older], 1)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        """The ``(stack, 17)`` observation after the newest frame stack ``(stack_px, H, W)``."""
        t0 = time.perf_counter()
        frames = np.asarray(frames)
        estimate = self.estimator.estimate(
            frames, turn_threshold_deg=self.turn_threshold_deg, moments=self._moments(frames)
        )
        if self.tip_reader is not None:
            estimate = with_tip_reading(estimate, self.tip_reader.read(frames))
        vector = self.tracker.update(estimate)
        self.seconds += time.perf_counter() - t0
        if not self._vectors:
            self._vectors.extend([vector] * self.stack)
        else:
            self._vectors.append(vector)
        return np.stack(self._vectors) if self.stack > 1 else self._vectors[-1].copy()


class EstimatedStateEnv(gym.Wrapper):
    """A stacked-frames env whose observations are the estimator's stacked vectors.

    The agent of a ``state_estimator`` run trains in this env: the wrapped env renders the
    frames, the estimator reads them, and the agent's replay memory stores the ``(stack, 17)``
    estimates (:class:`EstimatedObservation`, ``turn_threshold_deg`` and ``tip_reader`` as
    there). Rewards, episode ends and ``info`` are the wrapped env's.
    """

    def __init__(
        self,
        env: gym.Env,
        estimator: StateEstimator,
        stack: int,
        turn_threshold_deg: float = 0.0,
        tip_reader: Any = None,
    ) -> None:
        super().__init__(env)
        self._estimate = EstimatedObservation(estimator, stack, turn_threshold_deg, tip_reader)
        shape = (int(stack), len(OBS_FIELDS)) if int(stack) > 1 else (len(OBS_FIELDS),)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape, np.float32)

    @property
    def estimate_seconds(self) -> float:
        """Wall time spent in the estimator so far [s]."""
        return self._estimate.seconds

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the wrapped env and the estimates; the first observation's estimate."""
        obs, info = self.env.reset(**kwargs)
        self._estimate.reset()
        return self._estimate(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Step the wrapped env; its reward, ends and info with the estimated observation."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        return self._estimate(obs), reward, terminated, truncated, info


@dataclass(frozen=True)
class EstimatorFit:
    """What :func:`fit_estimator` produced.

    Attributes
    ----------
    estimator : StateEstimator
        The fitted network (eval mode).
    updates : int
        Gradient steps taken.
    seconds : float
        Wall-clock time of the fit [s].
    validation : dict
        On the held-out episodes' frames: ``mae`` (field → mean absolute error in the state
        vector's units), ``indentation_mae_um`` (in contact only, µm), ``polar_mae_deg`` (the
        polar body's direction, degrees), ``turned_accuracy`` and ``frames``.
    moments : torch.Tensor or None
        ``(F, 30)`` :func:`frame_moments` of the demonstrations' frames, computed once for the
        fit; :func:`estimated_states` takes them to read the demonstrations again.
    """

    estimator: StateEstimator
    updates: int
    seconds: float
    validation: dict[str, Any] = field(default_factory=dict)
    moments: torch.Tensor | None = None


def fit_estimator(
    data: Mapping[str, np.ndarray],
    rng: np.random.Generator,
    stack: int = 4,
    batch_size: int = 128,
    learning_rate: float = 1e-3,
    max_updates: int = 10_000,
    validation_fraction: float = 0.05,
    log: Callable[[str], None] | None = None,
) -> EstimatorFit:
    """Step 0: fit a :class:`StateEstimator` to recorded frames and their state vectors.

    Parameters
    ----------
    data : mapping of str to numpy.ndarray
        Demonstration arrays (:func:`agents.demos.load_demos`) with ``frames``, ``states``
        (the first 13 fields are the targets), ``memory`` (for the "turned" labels,
        :func:`turn_labels`) and ``episode_start``.
    rng : numpy.random.Generator
        Draws the held-out episodes and the batches.
    stack : int, default 4
        Frames per input.
    batch_size : int, default 128
        Stacks per update.
    learning_rate : float, default 1e-3
        Adam's rate at the start; it falls linearly to a tenth by the last update.
    max_updates : int, default 10000
        Updates (≥ 1).
    validation_fraction : float, default 0.05
        Share of the episodes held out for :attr:`EstimatorFit.validation` (at least one).
    log : callable, optional
        Receives a progress line every 30 s.

    Returns
    -------
    EstimatorFit

    Raises
    ------
    CellsimError
        If the demonstrations lack the stroke memory or hold fewer than two episodes.
    """
    say = log or (lambda _msg: None)
    _check_fit_inputs(data, max_updates)
    frames = np.asarray(data["frames"])
    starts = np.asarray(data["episode_start"], dtype=np.int64)
    t0 = time.perf_counter()  # the fit's time counts the moments, computed once per frame
    per_frame = frame_moments(frames)
    targets = _targets(data)
    stacks = _stack_indices(starts, len(frames), stack)
    train_idx, val_idx = _split_episodes(starts, len(frames), validation_fraction, rng)
    est = _standardised_estimator(
        stack, frames.shape[-1], targets[train_idx], per_frame, stacks, train_idx, rng
    )
    optimizer = torch.optim.Adam(est.parameters(), lr=learning_rate)
    norm_targets = torch.from_numpy((targets - est.target_mean.numpy()) / est.target_scale.numpy())
    next_log = 30.0
    est.train()
    for updates in range(max_updates):
        for group in optimizer.param_groups:
            group["lr"] = learning_rate * (1.0 - 0.9 * (updates / max_updates))
        idx = train_idx[rng.integers(len(train_idx), size=batch_size)]
        x = torch.from_numpy(frames[stacks[idx]])
        loss = _loss(est, x, norm_targets[idx], _stack_moments(per_frame, stacks[idx]))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if time.perf_counter() - t0 >= next_log:
            next_log += 30.0
            say(f"step 0: {updates + 1} estimator updates, loss {float(loss.detach()):.4f}")
    seconds = time.perf_counter() - t0
    est.eval()
    pred = _estimate_stacks(est, frames, stacks[val_idx], per_frame=per_frame)
    validation = _validation(pred, targets[val_idx])
    return EstimatorFit(est, max_updates, seconds, validation, per_frame)


def _check_fit_inputs(data: Mapping[str, np.ndarray], max_updates: int) -> None:
    if max_updates < 1:
        raise ValueError(f"max_updates = {max_updates!r}: fit_estimator needs ≥ 1")
    if "memory" not in data:
        raise CellsimError(
            "the state estimator learns from demonstrations with a stroke memory: record them"
            " again with cellsim demos"
        )
    if len(data["episode_start"]) < 2:
        raise CellsimError("the state estimator needs demonstrations of at least 2 episodes")


def _split_episodes(
    starts: np.ndarray, n_frames: int, validation_fraction: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Frame indices of the training and the held-out episodes."""
    episode = np.searchsorted(starts, np.arange(n_frames), side="right") - 1
    n_val = max(1, round(validation_fraction * len(starts)))
    held_out = np.zeros(len(starts), dtype=bool)
    held_out[rng.choice(len(starts), n_val, replace=False)] = True
    return np.flatnonzero(~held_out[episode]), np.flatnonzero(held_out[episode])


def _standardised_estimator(
    stack: int,
    frame_size: int,
    train_targets: np.ndarray,
    per_frame: torch.Tensor,
    stacks: np.ndarray,
    train_idx: np.ndarray,
    rng: np.random.Generator,
) -> StateEstimator:
    """A new estimator whose targets and moments are standardised on the training frames."""
    est = StateEstimator(stack, frame_size)
    mean = train_targets.mean(0)
    scale = train_targets.std(0) + 1e-3
    mean[-1], scale[-1] = 0.0, 1.0  # the turned logit is not standardised
    est.target_mean.copy_(torch.from_numpy(mean))
    est.target_scale.copy_(torch.from_numpy(scale))
    with torch.no_grad():  # the moments' spread on up to 4096 training stacks
        sample = train_idx[rng.integers(len(train_idx), size=min(4096, len(train_idx)))]
        m = _stack_moments(per_frame, stacks[sample])
        est.moment_mean.copy_(m.mean(0))
        est.moment_scale.copy_(m.std(0) + 1e-4)
    return est


def _validation(pred: np.ndarray, true: np.ndarray) -> dict[str, Any]:
    """The estimates' errors on held-out frames (:attr:`EstimatorFit.validation`)."""
    mae = {
        name: float(np.mean(np.abs(pred[:, j] - true[:, j])))
        for j, name in enumerate(ESTIMATED_FIELDS[:-1])
    }
    contact = true[:, _IN_CONTACT] > 0.5
    polar = ESTIMATED_FIELDS.index("polar_cos")
    angle_err = np.arctan2(pred[:, polar + 1], pred[:, polar]) - np.arctan2(
        true[:, polar + 1], true[:, polar]
    )
    angle_err = np.abs((angle_err + math.pi) % (2 * math.pi) - math.pi)
    some = len(true) > 0
    return {
        "frames": len(true),
        "mae": mae,
        "indentation_mae_um": float(
            np.mean(np.abs(pred[contact, _INDENT] - true[contact, _INDENT])) * 10.0
        )
        if contact.any()
        else math.nan,
        "polar_mae_deg": float(np.degrees(angle_err.mean())) if some else math.nan,
        "turned_accuracy": float(np.mean((pred[:, -1] > 0.5) == (true[:, -1] > 0.5)))
        if some
        else math.nan,
    }
