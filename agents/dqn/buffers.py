"""Replay memories that store every frame once, the demonstration buffer and mixed batches.

A DQN observation is a stack of the last 4 frames, so consecutive observations share 3 of their 4
frames. Storing ``(s, a, r, s')`` with both stacks would keep every frame 8 times; the paper's
50,000 pixel transitions would take 2.6 GB. :class:`FrameReplay` stores each frame once
(``uint8`` for pixels) in a preallocated ring and rebuilds the stacks when it samples:

* slot ``j`` holds one frame. A *first* slot holds an episode's reset frame; any other slot holds
  the frame reached by the transition ``j-1 → j`` together with that transition's action, reward,
  an optional cost (a second reward channel, weighted at sampling time) and its two end flags,
  kept apart: ``terminated`` (success or out of sight: no bootstrap) and
  ``truncated`` (the 500-step limit: the target bootstraps from the final observation);
* the stack of slot ``j`` is ``frames[j-3 .. j]``, padded with the episode's reset frame at an
  episode border, exactly as ``gymnasium.wrappers.FrameStackObservation`` pads after ``reset``;
* n-step returns are summed at sampling time, stopping at the end of an episode or at the newest
  slot.

The demonstration buffer is a :class:`FrameReplay` that is filled once from a demonstrations
``.npz`` (format in ``docs/INTERFACES.md``; its ``frames`` are laid out exactly like the slots) and
never overwritten; :class:`MixedSampler` draws every batch from both at a fixed ratio (paper: 64
per batch, 60% agent, 40% demonstrations).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import torch

__all__ = [
    "Batch",
    "FrameReplay",
    "MixedSampler",
    "TensorBatch",
    "collate",
]


class Batch(NamedTuple):
    """A sampled batch as numpy arrays (B = batch size).

    Attributes
    ----------
    obs : numpy.ndarray
        ``(B, *obs_shape)`` observations s_t (``uint8`` pixels or ``float32`` states).
    actions : numpy.ndarray
        ``(B,)`` int64 actions a_t.
    rewards : numpy.ndarray
        ``(B,)`` float32 one-step rewards r_t.
    returns : numpy.ndarray
        ``(B,)`` float32 n-step discounted reward sums r_t + γ r_{t+1} + … (k terms).
    next_obs : numpy.ndarray
        ``(B, *obs_shape)`` the observation s_{t+k} to bootstrap from.
    discounts : numpy.ndarray
        ``(B,)`` float32 γ^k, or 0 where the episode terminated within the k steps.
    is_demo : numpy.ndarray
        ``(B,)`` bool, the sample comes from the demonstrations.
    cost_returns : numpy.ndarray
        ``(B,)`` float32 n-step discounted sums of the stored per-step costs, over the same k
        steps as ``returns`` (all 0 unless costs were stored). The trainer subtracts a multiple of
        it from ``returns`` when the multiple changes during a run (a Lagrange multiplier).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    returns: np.ndarray
    next_obs: np.ndarray
    discounts: np.ndarray
    is_demo: np.ndarray
    cost_returns: np.ndarray


class TensorBatch(NamedTuple):
    """The same fields as :class:`Batch`, as CPU torch tensors (observations keep their dtype)."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    returns: torch.Tensor
    next_obs: torch.Tensor
    discounts: torch.Tensor
    is_demo: torch.Tensor
    cost_returns: torch.Tensor


def collate(*batches: Batch) -> TensorBatch:
    """Concatenate numpy batches and wrap them as tensors (no float conversion of pixels)."""
    if len(batches) == 1:
        fields = batches[0]
    else:
        fields = Batch(*(np.concatenate(parts) for parts in zip(*batches, strict=True)))
    return TensorBatch(*(torch.from_numpy(np.ascontiguousarray(a)) for a in fields))


class FrameReplay:
    """Ring replay memory storing each frame once and rebuilding frame stacks on sampling.

    Parameters
    ----------
    capacity : int
        Number of frame slots (≈ transitions: an episode of T steps takes T + 1 slots). The
        oldest slots are overwritten first.
    frame_shape : tuple of int
        Shape of one frame: ``(80, 80)`` for pixels, ``(D,)`` for state vectors.
    stack : int
        Frames per observation. With ``stack == 1`` an observation is one frame (no stack axis),
        as ``cellsim.make_env(stack=1)`` returns it.
    dtype : numpy dtype, default uint8
        Frame dtype (``float32`` for state vectors).
    gamma : float, default 0.99
        Discount of the n-step returns.
    n_step : int, default 1
        Rewards summed per sample before bootstrapping.

    Notes
    -----
    Memory: ``capacity × (frame bytes + 19)`` bytes, see :meth:`estimate_nbytes`; 50,000 pixel
    slots take 321 MB. Arrays are allocated up front (pages are touched as they are written).
    """

    def __init__(
        self,
        capacity: int,
        frame_shape: tuple[int, ...],
        stack: int,
        dtype: np.dtype | type = np.uint8,
        gamma: float = 0.99,
        n_step: int = 1,
    ) -> None:
        if int(capacity) < 2:
            raise ValueError(f"buffer capacity = {capacity!r} must be ≥ 2")
        self._check(stack, gamma, n_step)
        self.capacity = int(capacity)
        self.frame_shape = tuple(int(s) for s in frame_shape)
        self.stack = int(stack)
        self.gamma = float(gamma)
        self.n_step = int(n_step)
        self.frames = np.zeros((self.capacity, *self.frame_shape), dtype=dtype)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.costs = np.zeros(self.capacity, dtype=np.float32)
        self.terminated = np.zeros(self.capacity, dtype=bool)
        self.truncated = np.zeros(self.capacity, dtype=bool)
        self.first = np.ones(self.capacity, dtype=bool)
        self.pos = 0
        self.size = 0
        self.wrapped = False
        self._open = False  # the newest slot belongs to an episode that has not ended

    @staticmethod
    def _check(stack: int, gamma: float, n_step: int) -> None:
        if int(stack) < 1:
            raise ValueError(f"stack = {stack!r} must be ≥ 1")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"gamma = {gamma!r} must be in [0, 1]")
        if int(n_step) < 1:
            raise ValueError(f"n_step = {n_step!r} must be ≥ 1")

    # ------------------------------------------------------------------ memory
    @staticmethod
    def estimate_nbytes(
        capacity: int, frame_shape: tuple[int, ...], dtype: np.dtype | type = np.uint8
    ) -> int:
        """Bytes a buffer of this size takes once full (frames + per-slot fields)."""
        frame = math.prod(frame_shape) * np.dtype(dtype).itemsize
        per_slot = 8 + 4 + 4 + 1 + 1 + 1  # action, reward, cost, terminated, truncated, first
        return int(capacity) * (frame + per_slot)

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays."""
        return sum(
            a.nbytes
            for a in (
                self.frames,
                self.actions,
                self.rewards,
                self.costs,
                self.terminated,
                self.truncated,
                self.first,
            )
        )

    # ------------------------------------------------------------------ writing
    def _frame(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        return obs[-1] if self.stack > 1 else obs

    def _write(self, frame: np.ndarray) -> int:
        j = self.pos
        if self.size == self.capacity:
            self.wrapped = True
        self.frames[j] = frame
        self.pos = (j + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return j

    def start_episode(self, obs: np.ndarray) -> None:
        """Store the reset observation of a new episode (only its newest frame is kept)."""
        j = self._write(self._frame(obs))
        self.first[j] = True
        self.terminated[j] = self.truncated[j] = False
        self.actions[j] = 0
        self.rewards[j] = self.costs[j] = 0.0
        self._open = True

    def reopen(self) -> None:
        """Continue the episode whose reset frame is the newest slot (a resumed run's)."""
        if self.size == 0 or not self.first[(self.pos - 1) % self.capacity]:
            raise RuntimeError("reopen() needs an episode's reset frame in the newest slot")
        self._open = True

    def add(
        self,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        cost: float = 0.0,
    ) -> None:
        """Store one transition of the current episode: the action, reward and s_{t+1}.

        ``next_obs`` is the observation the env returned with this step, also at the last step
        of an episode (its final observation, which a truncated transition bootstraps from).
        ``cost`` is the step's value on the second channel (summed into ``cost_returns``).
        """
        if not self._open:
            raise RuntimeError("start_episode() must be called before add() after an episode end")
        j = self._write(self._frame(next_obs))
        self.first[j] = False
        self.actions[j] = int(action)
        self.rewards[j] = float(reward)
        self.costs[j] = float(cost)
        self.terminated[j] = bool(terminated)
        self.truncated[j] = bool(truncated)
        self._open = not (terminated or truncated)

    @classmethod
    def from_demos(
        cls,
        data: Mapping[str, np.ndarray],
        obs_mode: str,
        stack: int,
        gamma: float = 0.99,
        n_step: int = 1,
        cost_key: str | None = None,
    ) -> FrameReplay:
        """A read-only buffer over a demonstrations dataset (no copy of its frames).

        Parameters
        ----------
        data : mapping of str to numpy.ndarray
            The arrays of a demonstrations ``.npz`` (``docs/INTERFACES.md``): ``frames`` or
            ``states``, ``actions``, ``rewards``, ``terminated``, ``truncated``, ``next_frame``,
            ``episode_start``.
        obs_mode : {"pixels", "state"}
            Which of ``frames`` / ``states`` to use as the frames.
        stack : int
            Frames per observation (as the agent will see them).
        gamma : float, default 0.99
            Discount of the n-step returns.
        n_step : int, default 1
            Rewards summed per sample.
        cost_key : str, optional
            The per-transition array to store as the costs (e.g. ``"excess_force_n"``); none:
            all costs are 0.

        Returns
        -------
        FrameReplay
            A full buffer whose slots are the dataset's frames.

        Raises
        ------
        ValueError
            If the arrays are missing or inconsistent (one line, naming the problem).
        """
        key = {"pixels": "frames", "state": "states"}.get(obs_mode)
        if key is None:
            raise ValueError(f"obs_mode = {obs_mode!r}: expected 'pixels' or 'state'")
        cls._check(stack, gamma, n_step)
        frames, next_frame, first = _demo_layout(data, key, cost_key)
        n_frames = len(frames)
        buf = cls.__new__(cls)
        buf.capacity = buf.size = n_frames
        buf.frame_shape = tuple(frames.shape[1:])
        buf.stack, buf.gamma, buf.n_step = int(stack), float(gamma), int(n_step)
        buf.frames = frames
        buf.first = first
        buf.actions = np.zeros(n_frames, dtype=np.int64)
        buf.rewards = np.zeros(n_frames, dtype=np.float32)
        buf.costs = np.zeros(n_frames, dtype=np.float32)
        buf.terminated = np.zeros(n_frames, dtype=bool)
        buf.truncated = np.zeros(n_frames, dtype=bool)
        names = {"actions": "actions", "rewards": "rewards", "terminated": "terminated"}
        names |= {"truncated": "truncated", **({"costs": cost_key} if cost_key else {})}
        for field, name in names.items():
            values = np.asarray(data[name])
            if len(values) != len(next_frame):
                raise ValueError(
                    f"demonstrations: {name} has {len(values)} entries, expected {len(next_frame)}"
                )
            getattr(buf, field)[next_frame] = values
        buf.pos = 0
        buf.wrapped = False
        buf._open = False
        return buf

    # ------------------------------------------------------------------ reading
    @property
    def n_transitions(self) -> int:
        """Transitions that can be sampled."""
        return int(np.count_nonzero(self._valid(np.arange(self.size))))

    def _valid(self, slots: np.ndarray) -> np.ndarray:
        ok = ~self.first[slots]
        if self.wrapped:  # the oldest slots' predecessors were overwritten
            ok &= (slots - self.pos) % self.capacity >= self.stack
        return ok

    def stack_indices(self, slots: np.ndarray) -> np.ndarray:
        """Slot indices ``(B, stack)`` of the observations ending at ``slots``, oldest first."""
        slots = np.asarray(slots, dtype=np.int64)
        out = np.empty((len(slots), self.stack), dtype=np.int64)
        cur = slots
        out[:, -1] = cur
        for k in range(self.stack - 2, -1, -1):
            cur = np.where(self.first[cur], cur, (cur - 1) % self.capacity)
            out[:, k] = cur
        return out

    def observations(self, slots: np.ndarray) -> np.ndarray:
        """Observations ``(B, *obs_shape)`` ending at ``slots``."""
        if self.stack == 1:
            return self.frames[np.asarray(slots, dtype=np.int64)]
        return self.frames[self.stack_indices(slots)]

    def sample_slots(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` uniformly drawn slots that each end a stored transition."""
        if self.size == 0:
            raise ValueError("the replay memory holds no transition to sample")
        chosen = np.empty(0, dtype=np.int64)
        tries = 0
        while len(chosen) < n:
            draw = rng.integers(0, self.size, size=2 * (n - len(chosen)) + 8)
            chosen = np.concatenate([chosen, draw[self._valid(draw)]])
            tries += 1
            # scanning the whole memory costs O(size): only when rejection keeps failing
            if tries == 8 and not len(chosen) and not self._valid(np.arange(self.size)).any():
                raise ValueError("the replay memory holds no transition to sample")
        return chosen[:n]

    def sample(self, n: int, rng: np.random.Generator, is_demo: bool = False) -> Batch:
        """Draw ``n`` transitions uniformly, with their n-step returns.

        Parameters
        ----------
        n : int
            Batch size.
        rng : numpy.random.Generator
            The run's generator.
        is_demo : bool, default False
            Value of the batch's ``is_demo`` flags.

        Returns
        -------
        Batch
            The sampled transitions.
        """
        return self.batch_at(self.sample_slots(n, rng), is_demo)

    def batch_at(self, slots: np.ndarray, is_demo: bool = False) -> Batch:
        """The batch of the transitions ending at the given slots (see :meth:`sample`)."""
        slots = np.asarray(slots, dtype=np.int64)
        newest = (self.pos - 1) % self.capacity if self.size == self.capacity else self.size - 1
        returns = np.zeros(len(slots), dtype=np.float64)
        costs = np.zeros(len(slots), dtype=np.float64)
        k = np.zeros(len(slots), dtype=np.int64)
        last = slots.copy()
        term = np.zeros(len(slots), dtype=bool)
        alive = np.ones(len(slots), dtype=bool)
        for m in range(self.n_step):
            slot = (slots + m) % self.capacity
            returns += np.where(alive, self.gamma**m * self.rewards[slot], 0.0)
            costs += np.where(alive, self.gamma**m * self.costs[slot], 0.0)
            last = np.where(alive, slot, last)
            k = np.where(alive, m + 1, k)
            term = np.where(alive, self.terminated[slot], term)
            alive &= ~(self.terminated[slot] | self.truncated[slot] | (slot == newest))
        discounts = np.where(term, 0.0, self.gamma ** k.astype(np.float64))
        return Batch(
            obs=self.observations((slots - 1) % self.capacity),
            actions=self.actions[slots],
            rewards=self.rewards[slots],
            returns=returns.astype(np.float32),
            next_obs=self.observations(last),
            discounts=discounts.astype(np.float32),
            is_demo=np.full(len(slots), bool(is_demo)),
            cost_returns=costs.astype(np.float32),
        )

    # ------------------------------------------------------------------ resume
    def state_dict(self) -> dict[str, object]:
        """The buffer's contents and pointers, for a checkpoint (the arrays are not copied)."""
        return {
            "frames": self.frames[: self.size],
            "actions": self.actions[: self.size],
            "rewards": self.rewards[: self.size],
            "costs": self.costs[: self.size],
            "terminated": self.terminated[: self.size],
            "truncated": self.truncated[: self.size],
            "first": self.first[: self.size],
            "pos": self.pos,
            "size": self.size,
            "wrapped": self.wrapped,
        }

    def load_state_dict(self, state: Mapping[str, object]) -> None:
        """Restore contents saved by :meth:`state_dict` into this (same-shaped) buffer."""
        size = int(state["size"])  # type: ignore[call-overload]
        frames = np.asarray(state["frames"])
        if size > self.capacity or frames.shape[1:] != self.frame_shape:
            raise ValueError("saved replay memory does not fit this buffer's capacity or frames")
        for name in ("frames", "actions", "rewards", "terminated", "truncated", "first"):
            getattr(self, name)[:size] = np.asarray(state[name])
        # replay files written before costs were stored: no cost
        self.costs[:size] = np.asarray(state["costs"]) if "costs" in state else 0.0
        self.size = size
        self.pos = int(state["pos"])  # type: ignore[call-overload]
        self.wrapped = bool(state["wrapped"])
        self._open = False  # a resumed run starts a new episode


def _demo_layout(
    data: Mapping[str, np.ndarray], key: str, cost_key: str | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A demonstrations dataset's frames, each transition's frame and the reset-frame flags.

    Raises
    ------
    ValueError
        If the arrays are missing or inconsistent (one line, naming the problem).
    """
    needed = (key, "actions", "rewards", "terminated", "truncated", "next_frame")
    if cost_key is not None:
        needed = (*needed, cost_key)
    missing = [k for k in (*needed, "episode_start") if k not in data]
    if missing:
        raise ValueError(f"demonstrations lack the arrays {', '.join(missing)}")
    frames = np.asarray(data[key])
    n_frames = len(frames)
    next_frame = np.asarray(data["next_frame"], dtype=np.int64)
    starts = np.asarray(data["episode_start"], dtype=np.int64)
    if n_frames < 2 or len(next_frame) == 0:
        raise ValueError("demonstrations contain no transitions")
    if next_frame.min() < 1 or next_frame.max() >= n_frames:
        raise ValueError("demonstrations: next_frame indices outside the frames array")
    if starts.min() < 0 or starts.max() >= n_frames:
        raise ValueError("demonstrations: episode_start indices outside the frames array")
    first = np.zeros(n_frames, dtype=bool)
    first[starts] = True
    if first[next_frame].any():
        raise ValueError("demonstrations: a transition leads into an episode's reset frame")
    one_to_one = len(np.unique(next_frame)) == len(next_frame)
    if not one_to_one or len(next_frame) + len(starts) != n_frames:
        raise ValueError("demonstrations: frames and transitions do not match one to one")
    return frames, next_frame, first


class MixedSampler:
    """Batches drawn from the agent's replay memory and the demonstrations at a fixed ratio.

    Parameters
    ----------
    agent : FrameReplay or None
        The agent's own transitions (None in step 1: demonstrations only).
    demos : FrameReplay or None
        The demonstration buffer (None: agent transitions only).
    batch_size : int
        Transitions per batch (paper: 64).
    demo_fraction : float
        Share of demonstrations in each batch when both buffers are used (paper: 0.4). The count
        is ``round(batch_size × demo_fraction)``, the same in every batch (26 of 64).
    """

    def __init__(
        self,
        agent: FrameReplay | None,
        demos: FrameReplay | None,
        batch_size: int,
        demo_fraction: float,
    ) -> None:
        if agent is None and demos is None:
            raise ValueError("MixedSampler needs at least one buffer")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size = {batch_size!r} must be ≥ 1")
        if not 0.0 <= float(demo_fraction) <= 1.0:
            raise ValueError(f"demo_fraction = {demo_fraction!r} must be in [0, 1]")
        self.agent, self.demos = agent, demos
        self.batch_size = int(batch_size)
        if demos is None:
            self.n_demo = 0
        elif agent is None:
            self.n_demo = self.batch_size
        else:
            self.n_demo = round(self.batch_size * float(demo_fraction))
        self.n_agent = self.batch_size - self.n_demo

    def sample(self, rng: np.random.Generator) -> TensorBatch:
        """One mixed batch: the agent's samples first, then the demonstrations."""
        parts = []
        if self.n_agent:
            parts.append(self.agent.sample(self.n_agent, rng, is_demo=False))  # type: ignore[union-attr]
        if self.n_demo:
            parts.append(self.demos.sample(self.n_demo, rng, is_demo=True))  # type: ignore[union-attr]
        return collate(*parts)
