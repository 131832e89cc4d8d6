"""Demonstration datasets: the paper's "prior knowledge" transitions (s, a, r, s', done).

A dataset holds whole episodes recorded by a policy (``cellsim demos``) or by a person
(``cellsim play``), with both observation forms: the 80×80 abstract frames and the state vectors.
Each frame is stored **once**; a stacked observation of 4 frames is rebuilt from indices
(:meth:`DemoDataset.stacked_obs`), exactly as ``gymnasium.wrappers.FrameStackObservation`` built
it during the episode (padding with the reset frame).

File format ``cellsim-demos/1``: one compressed NumPy ``.npz`` archive (``numpy.load`` reads it
without cellsim) with the arrays

==========================  ============  =====================================================
key                         shape, dtype  meaning
==========================  ============  =====================================================
frames                      (F, 80, 80)   abstract frames: each episode's reset frame, then the
                            uint8         frame after every step
states                      (F, D) f32    state vectors of the same instants (``obs_mode="state"``)
actions                     (N,) int64    a_t, 0 stay, 1 up, 2 down, 3 left, 4 right
rewards                     (N,) f32      r_t (Eq. 5)
terminated, truncated       (N,) bool     episode end flags of the step
next_frame                  (N,) int64    frame index of s_{t+1}; s_t is ``next_frame - 1``
episode                     (N,) int64    episode index of the transition
episode_start               (E,) int64    frame index of each episode's reset frame
episode_length              (E,) int64    steps of each episode
episode_seed                (E,) int64    ``env.reset(seed=...)`` of each episode
episode_success             (E,) bool     outcome
episode_out_of_sight        (E,) bool     outcome
episode_return              (E,) f32      sum of rewards
episode_total_force_n       (E,) f64      sum of F_I over the steps [N]
episode_total_indentation   (E,) f64      sum of the indentation over the steps [µm]
_um
force_n                     (N,) f64      F_I of each step [N] (optional: files written before
                                          it was added lack it)
excess_force_n              (N,) f64      F_I − F_I,min of each step that pressed past the
                                          turning threshold (Eq. 3), 0 otherwise [N]: the
                                          force beyond what a turn needs (optional, as force_n)
memory                      (F, 4) f32    the env's stroke memory at the same instants
                                          (``cellsim.env.MEMORY_FIELDS``; optional: files
                                          written before it was added lack it)
format                      ()  str       ``"cellsim-demos/1"``
stack                       ()  int64     frames the recording policy saw stacked
policy                      ()  str       name of the recording policy (``"human"`` for play)
==========================  ============  =====================================================
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from agents.evaluate import EpisodeMetrics, EvalReport, episode_seeds, policy_rng
from agents.policies import Policy, make_policy
from cellsim.env import MEMORY_FIELDS, STATE_FIELDS
from cellsim.errors import CellsimError
from cellsim.fileio import atomic_path

__all__ = [
    "DEMOS_FORMAT",
    "DemoBatch",
    "DemoDataset",
    "DemoRecorder",
    "FrameDrawer",
    "load_demos",
    "record_demos",
    "save_demos",
]

DEMOS_FORMAT = "cellsim-demos/1"
"""Value of the ``format`` entry of a demonstrations file."""

_FRAME_ARRAYS = {"frames": np.uint8, "states": np.float32}
_STEP_ARRAYS = {
    "actions": np.int64,
    "rewards": np.float32,
    "terminated": np.bool_,
    "truncated": np.bool_,
    "next_frame": np.int64,
    "episode": np.int64,
}
_OPTIONAL_STEP_ARRAYS = {"force_n": np.float64, "excess_force_n": np.float64}
_OPTIONAL_FRAME_ARRAYS = {"memory": np.float32}
_EPISODE_ARRAYS = {
    "episode_start": np.int64,
    "episode_length": np.int64,
    "episode_seed": np.int64,
    "episode_success": np.bool_,
    "episode_out_of_sight": np.bool_,
    "episode_return": np.float32,
    "episode_total_force_n": np.float64,
    "episode_total_indentation_um": np.float64,
}


class DemoBatch(NamedTuple):
    """Transitions with their observations, as a replay buffer wants them.

    Attributes
    ----------
    obs : ndarray
        s_t: ``(n, stack, 80, 80)`` uint8 for pixels (``(n, 80, 80)`` when stack=1), or
        ``(n, stack, D)`` / ``(n, D)`` float32 for states.
    actions : ndarray of int64, shape (n,)
    rewards : ndarray of float32, shape (n,)
    next_obs : ndarray
        s_{t+1}, shaped like ``obs``.
    terminated : ndarray of bool, shape (n,)
    truncated : ndarray of bool, shape (n,)
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray


@dataclass(frozen=True, eq=False)
class DemoDataset:
    """A set of recorded episodes (see the module docstring for the arrays).

    Attributes
    ----------
    frames, states : ndarray
        Per-instant observations, ``(F, 80, 80)`` uint8 and ``(F, D)`` float32.
    actions, rewards, terminated, truncated, next_frame, episode : ndarray
        Per-transition arrays, length N.
    episode_start, episode_length, episode_seed, episode_success, episode_out_of_sight,
    episode_return, episode_total_force_n, episode_total_indentation_um : ndarray
        Per-episode arrays, length E.
    stack : int
        Frames the recording policy saw stacked.
    policy : str
        Name of the recording policy.
    force_n : ndarray or None
        F_I of each transition [N], length N (None for a file recorded before it was stored);
        lets training re-weigh the force term of Eq. 5 (``force_weight_scale``).
    excess_force_n : ndarray or None
        F_I − F_I,min (Eq. 3) of each transition that pressed past the turning threshold, 0
        otherwise [N] (None for a file recorded before it was stored); for
        ``excess_force_weight_scale``.
    memory : ndarray or None
        The env's stroke memory ``(F, 4)`` float32 at the instants of :attr:`states`
        (:data:`cellsim.env.MEMORY_FIELDS`; None for a file recorded before it was stored), for
        agents trained with ``stroke_memory``.
    """

    frames: np.ndarray
    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    next_frame: np.ndarray
    episode: np.ndarray
    episode_start: np.ndarray
    episode_length: np.ndarray
    episode_seed: np.ndarray
    episode_success: np.ndarray
    episode_out_of_sight: np.ndarray
    episode_return: np.ndarray
    episode_total_force_n: np.ndarray
    episode_total_indentation_um: np.ndarray
    stack: int = 4
    policy: str = ""
    force_n: np.ndarray | None = None
    excess_force_n: np.ndarray | None = None
    memory: np.ndarray | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def n_transitions(self) -> int:
        """Number of transitions N."""
        return int(self.actions.shape[0])

    @property
    def n_episodes(self) -> int:
        """Number of episodes E."""
        return int(self.episode_start.shape[0])

    @property
    def nbytes(self) -> int:
        """Memory held by the arrays [bytes]."""
        return sum(a.nbytes for a in self.arrays().values())

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array by its file key (without the scalars)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _SCALARS}
        return {k: v for k, v in out.items() if v is not None}

    # ------------------------------------------------------------------ observations
    def frame_episode_start(self, frame_indices: np.ndarray) -> np.ndarray:
        """Frame index of the reset frame of the episode each frame belongs to."""
        idx = np.asarray(frame_indices, dtype=np.int64)
        ep = np.searchsorted(self.episode_start, idx, side="right") - 1
        return self.episode_start[ep]

    def _stack_indices(self, frame_indices: np.ndarray, stack: int) -> np.ndarray:
        if int(stack) < 1:
            raise ValueError(f"stack = {stack!r} must be ≥ 1")
        idx = np.asarray(frame_indices, dtype=np.int64)
        start = self.frame_episode_start(idx)
        offsets = np.arange(-(int(stack) - 1), 1, dtype=np.int64)
        return np.maximum(start[..., None], idx[..., None] + offsets)

    def stacked_obs(self, frame_indices: np.ndarray, stack: int = 4) -> np.ndarray:
        """Stacked frames ending at each frame index, padded with the episode's reset frame.

        Parameters
        ----------
        frame_indices : array_like of int, shape (n,)
            Indices into :attr:`frames`.
        stack : int, default 4
            Frames per observation (the paper's 4).

        Returns
        -------
        ndarray of uint8
            ``(n, stack, 80, 80)``, or ``(n, 80, 80)`` for ``stack=1`` (as ``cellsim.make_env``).
        """
        if int(stack) == 1:
            return self.frames[np.asarray(frame_indices, dtype=np.int64)]
        return self.frames[self._stack_indices(frame_indices, stack)]

    def stacked_states(
        self, frame_indices: np.ndarray, stack: int = 1, stroke_memory: bool = False
    ) -> np.ndarray:
        """State vectors ``(n, D)`` (stack=1) or ``(n, stack, D)``, padded like stacked_obs.

        With ``stroke_memory`` the vectors are those of an env made with ``stroke_memory=True``
        (:attr:`memory` appended).
        """
        states = self.states_with_memory() if stroke_memory else self.states
        if int(stack) == 1:
            return states[np.asarray(frame_indices, dtype=np.int64)]
        return states[self._stack_indices(frame_indices, stack)]

    def states_with_memory(self) -> np.ndarray:
        """:attr:`states` with :attr:`memory` appended, ``(F, D + 4)``.

        Raises
        ------
        CellsimError
            If the dataset has no stroke memory (recorded before it was stored).
        """
        if self.memory is None:
            raise CellsimError(
                "these demonstrations have no stroke memory (recorded before cellsim stored "
                "it): record them again with cellsim demos"
            )
        return np.concatenate([self.states, self.memory], axis=1)

    def transitions(
        self,
        indices: np.ndarray | None = None,
        obs_mode: str = "pixels",
        stack: int = 4,
        stroke_memory: bool = False,
    ) -> DemoBatch:
        """Transitions with observations built from the stored frames or states.

        Parameters
        ----------
        indices : array_like of int, optional
            Transition indices (default: all; mind the memory of 4 stacked frames each).
        obs_mode : {"pixels", "state"}
            Observation form.
        stack : int, default 4
            Observations stacked.
        stroke_memory : bool, default False
            State vectors with the stroke memory appended (:meth:`stacked_states`).

        Returns
        -------
        DemoBatch
        """
        idx = (
            np.arange(self.n_transitions)
            if indices is None
            else np.asarray(indices, dtype=np.int64)
        )
        nxt = self.next_frame[idx]
        if obs_mode == "pixels":
            build = self.stacked_obs
        elif obs_mode == "state":

            def build(i: np.ndarray, k: int) -> np.ndarray:
                return self.stacked_states(i, k, stroke_memory)

        else:
            raise ValueError(f"obs_mode = {obs_mode!r}: expected 'pixels' or 'state'")
        return DemoBatch(
            obs=build(nxt - 1, stack),
            actions=self.actions[idx],
            rewards=self.rewards[idx],
            next_obs=build(nxt, stack),
            terminated=self.terminated[idx],
            truncated=self.truncated[idx],
        )

    # ------------------------------------------------------------------ metrics
    def episode_metrics(self) -> list[EpisodeMetrics]:
        """The per-episode metrics, as :func:`agents.evaluate.run_episode` reports them."""
        return [
            EpisodeMetrics(
                seed=int(self.episode_seed[i]),
                success=bool(self.episode_success[i]),
                out_of_sight=bool(self.episode_out_of_sight[i]),
                ret=float(self.episode_return[i]),
                steps=int(self.episode_length[i]),
                total_force_n=float(self.episode_total_force_n[i]),
                total_indentation_um=float(self.episode_total_indentation_um[i]),
            )
            for i in range(self.n_episodes)
        ]

    def summary(self) -> dict[str, Any]:
        """The evaluation summary of the recorded episodes (keys of ``cellsim evaluate``)."""
        return EvalReport(self.episode_metrics(), policy=self.policy).summary()


_SCALARS = ("stack", "policy")


class DemoRecorder:
    """Collects episodes of transitions for a :class:`DemoDataset`, frames stored once.

    Memory: 6400 bytes per frame plus 4·D bytes per state vector plus 34 bytes per transition,
    so about 6.5 kB per step (≈ 330 MB for the paper's 50,000 transitions) until
    :meth:`dataset` concatenates them (which briefly needs as much again).

    State vectors of an env made with ``stroke_memory=True`` (17 fields) are split into the
    dataset's ``states`` (the 13 fields of :data:`cellsim.env.STATE_FIELDS`) and ``memory``.

    Parameters
    ----------
    policy : str
        Name stored in the dataset.
    stack : int, default 4
        Frames the recording policy saw stacked (stored in the dataset).
    """

    def __init__(self, policy: str, stack: int = 4) -> None:
        self.policy = str(policy)
        self.stack = int(stack)
        self._episodes: list[dict[str, Any]] = []
        self._current: dict[str, Any] | None = None
        self._frames_before = 0

    @property
    def n_episodes(self) -> int:
        """Finished episodes so far."""
        return len(self._episodes)

    @property
    def n_transitions(self) -> int:
        """Transitions of the finished episodes."""
        return sum(len(e["actions"]) for e in self._episodes)

    @property
    def in_episode(self) -> bool:
        """An episode has begun and not ended."""
        return self._current is not None

    def begin_episode(self, seed: int, frame: np.ndarray, state: np.ndarray) -> None:
        """Start an episode with its reset observation (an unfinished one is discarded)."""
        self._current = {
            "seed": int(seed),
            "frames": [np.asarray(frame, dtype=np.uint8)],
            "states": [np.asarray(state, dtype=np.float32)],
            "actions": [],
            "rewards": [],
            "terminated": [],
            "truncated": [],
            "force_n": [],
            "excess_force_n": [],
            "force": 0.0,
            "indentation": 0.0,
            "success": False,
            "out_of_sight": False,
        }

    def frames_so_far(self) -> list[np.ndarray]:
        """Frames of the current episode (reset frame first)."""
        return [] if self._current is None else self._current["frames"]

    def states_so_far(self) -> list[np.ndarray]:
        """State vectors of the current episode (reset state first)."""
        return [] if self._current is None else self._current["states"]

    def add_step(
        self,
        action: int,
        reward: float,
        terminated: bool,
        truncated: bool,
        frame: np.ndarray,
        state: np.ndarray,
        info: Mapping[str, Any],
    ) -> None:
        """Record one transition: the action, its result and the next observation."""
        cur = self._current
        if cur is None:
            raise RuntimeError("begin_episode() first")
        cur["actions"].append(int(action))
        cur["rewards"].append(float(reward))
        cur["terminated"].append(bool(terminated))
        cur["truncated"].append(bool(truncated))
        cur["frames"].append(np.asarray(frame, dtype=np.uint8))
        cur["states"].append(np.asarray(state, dtype=np.float32))
        cur["force_n"].append(float(info["force_n"]))
        cur["excess_force_n"].append(excess_force_n(info))
        cur["force"] += float(info["force_n"])
        cur["indentation"] += float(info["indentation_um"])
        cur["success"] = bool(info["is_success"])
        cur["out_of_sight"] = bool(info["out_of_sight"])

    def end_episode(self) -> EpisodeMetrics | None:
        """Keep the current episode (if it has a step) and return its metrics."""
        cur, self._current = self._current, None
        if cur is None or not cur["actions"]:
            return None
        self._episodes.append(cur)
        return EpisodeMetrics(
            seed=cur["seed"],
            success=cur["success"],
            out_of_sight=cur["out_of_sight"],
            ret=_running_sum(cur["rewards"]),
            steps=len(cur["actions"]),
            total_force_n=cur["force"],
            total_indentation_um=cur["indentation"],
        )

    def discard_episode(self) -> None:
        """Drop the current, unfinished episode."""
        self._current = None

    def dataset(self, include_unfinished: bool = False) -> DemoDataset:
        """The finished episodes as one :class:`DemoDataset`.

        Parameters
        ----------
        include_unfinished : bool, default False
            Also include the current episode if it has steps (its last transition is then
            neither terminated nor truncated), e.g. when a person closes the window mid-episode.
        """
        eps = list(self._episodes)
        if include_unfinished and self._current is not None and self._current["actions"]:
            eps.append(self._current)
        if not eps:
            raise CellsimError("no finished episode to save")
        lengths = np.array([len(e["actions"]) for e in eps], dtype=np.int64)
        starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)
        next_frame = np.concatenate(
            [s + np.arange(1, n + 1, dtype=np.int64) for s, n in zip(starts, lengths, strict=True)]
        )
        cat = np.concatenate
        vectors = np.stack([s for e in eps for s in e["states"]])
        n_state = len(STATE_FIELDS)
        memory = None
        if vectors.shape[1] == n_state + len(MEMORY_FIELDS):
            vectors, memory = vectors[:, :n_state], vectors[:, n_state:]
        return DemoDataset(
            frames=np.stack([f for e in eps for f in e["frames"]]),
            states=np.ascontiguousarray(vectors),
            actions=cat([np.asarray(e["actions"], dtype=np.int64) for e in eps]),
            rewards=cat([np.asarray(e["rewards"], dtype=np.float32) for e in eps]),
            terminated=cat([np.asarray(e["terminated"], dtype=np.bool_) for e in eps]),
            truncated=cat([np.asarray(e["truncated"], dtype=np.bool_) for e in eps]),
            next_frame=next_frame,
            episode=np.repeat(np.arange(len(eps), dtype=np.int64), lengths),
            episode_start=starts,
            episode_length=lengths,
            episode_seed=np.array([e["seed"] for e in eps], dtype=np.int64),
            episode_success=np.array([e["success"] for e in eps], dtype=np.bool_),
            episode_out_of_sight=np.array([e["out_of_sight"] for e in eps], dtype=np.bool_),
            episode_return=np.array([_running_sum(e["rewards"]) for e in eps], dtype=np.float32),
            episode_total_force_n=np.array([e["force"] for e in eps], dtype=np.float64),
            episode_total_indentation_um=np.array(
                [e["indentation"] for e in eps], dtype=np.float64
            ),
            stack=self.stack,
            policy=self.policy,
            force_n=cat([np.asarray(e["force_n"], dtype=np.float64) for e in eps]),
            excess_force_n=cat([np.asarray(e["excess_force_n"], dtype=np.float64) for e in eps]),
            memory=None if memory is None else np.ascontiguousarray(memory),
        )


def excess_force_n(info: Mapping[str, Any]) -> float:
    """F_I − F_I,min of a step's ``info`` [N]: the force beyond what turning the cell needed.

    Eq. 4 turns the cell when F_I ≥ F_I,min (Eq. 3); below the threshold nothing turns and the
    excess is 0, as it is without contact (F_I,min = +inf) or when the contact self-locks.
    """
    excess = float(info["force_n"]) - float(info.get("min_force_n", math.inf))
    return excess if math.isfinite(excess) and excess > 0.0 else 0.0


def _running_sum(values: list[float]) -> float:
    """Left-to-right float sum, as :func:`agents.evaluate.run_episode` accumulates returns."""
    total = 0.0
    for v in values:
        total += v
    return total


class FrameDrawer:
    """Draws the abstract frame of an env's current world (for recording both observations).

    Recording runs the env with ``obs_mode="state"``; the frame is drawn by the same
    :class:`cellsim.render.FrameRenderer` the pixel env uses, so it equals the pixel observation.
    """

    def __init__(self) -> None:
        from cellsim.render import FRAME_SIZE_PX, FrameRenderer

        self._renderer = FrameRenderer(FRAME_SIZE_PX)

    def frame(self, env: Any) -> np.ndarray:
        """The 80×80 abstract frame of ``env``'s current world."""
        return self._renderer.abstract_frame(env.unwrapped.world)


def _policy_obs(policy: Policy, recorder: DemoRecorder) -> np.ndarray:
    """The observation a policy expects, rebuilt from the episode recorded so far.

    The recording env keeps the stroke memory; policies that were not trained with it get the
    13 fields of :data:`cellsim.env.STATE_FIELDS` only.
    """
    if policy.obs_mode == "pixels":
        items = recorder.frames_so_far()
    else:
        items = recorder.states_so_far()
        if not dict(getattr(policy, "env_options", {})).get("stroke_memory"):
            items = [v[: len(STATE_FIELDS)] for v in items]
    k = int(policy.stack)
    if k == 1:
        return items[-1]
    window = items[-k:]
    return np.stack([items[0]] * (k - len(window)) + window)


def record_demos(
    policy: str | Policy,
    episodes: int,
    seed: int,
    env_kwargs: Mapping[str, Any] | None = None,
    *,
    policy_options: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> DemoDataset:
    """Record ``episodes`` episodes of a policy with both observation forms.

    Episode ``i`` uses the seed ``episode_seeds(seed, episodes)[i]`` and the policy generator
    :func:`agents.evaluate.policy_rng` of that seed, so the recorded episodes are exactly those
    that ``evaluate(policy, episodes, seed)`` scores.

    Parameters
    ----------
    policy : str or Policy
        A :func:`agents.policies.make_policy` spec or a policy object.
    episodes : int
        Number of episodes (≥ 1).
    seed : int
        Recording seed (≥ 0).
    env_kwargs : mapping, optional
        Arguments of :class:`cellsim.env.CellRotationEnv` (not ``obs_mode``).
    policy_options : mapping, optional
        Options of a named policy.
    progress : bool, default False
        Show a tqdm progress bar.

    Returns
    -------
    DemoDataset
    """
    import cellsim

    seeds = episode_seeds(seed, episodes)
    if not seeds:
        raise ValueError(f"episodes = {episodes!r} must be ≥ 1")
    env_kwargs = dict(env_kwargs or {})
    if "obs_mode" in env_kwargs:
        raise ValueError("env_kwargs must not set obs_mode: demos record both forms")
    pol = make_policy(policy, **dict(policy_options or {})) if isinstance(policy, str) else policy
    env_kwargs["stroke_memory"] = True  # stored as the dataset's memory
    env = cellsim.make_env(stack=1, obs_mode="state", **env_kwargs)
    draw = FrameDrawer()
    recorder = DemoRecorder(pol.name, stack=pol.stack)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(seeds), desc=f"demos {pol.name}", unit="ep", leave=False)
    try:
        for s in seeds:
            state, _ = env.reset(seed=s)
            pol.reset(policy_rng(s))
            recorder.begin_episode(s, draw.frame(env), state)
            base = env.unwrapped
            while True:
                action = pol.act(_policy_obs(pol, recorder), base)
                state, reward, terminated, truncated, info = env.step(action)
                recorder.add_step(
                    action, reward, terminated, truncated, draw.frame(env), state, info
                )
                if terminated or truncated:
                    break
            recorder.end_episode()
            if bar is not None:
                bar.update(1)
    finally:
        env.close()
        if bar is not None:
            bar.close()
    return recorder.dataset()


def save_demos(dataset: DemoDataset, path: str | os.PathLike[str]) -> Path:
    """Write a dataset to one compressed ``.npz`` file, atomically.

    Parameters
    ----------
    dataset : DemoDataset
    path : path-like
        Destination (written as given, whatever its suffix).

    Returns
    -------
    pathlib.Path
        The path written.
    """
    dest = Path(path)
    if dest.is_dir():
        raise IsADirectoryError(f"{dest} is a directory; give a file name such as demos.npz")
    arrays = dataset.arrays()
    arrays["format"] = np.array(DEMOS_FORMAT)
    arrays["stack"] = np.array(int(dataset.stack), dtype=np.int64)
    arrays["policy"] = np.array(str(dataset.policy))
    try:
        with atomic_path(dest) as tmp, open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    except OSError as exc:
        raise CellsimError(f"cannot write {dest}: {exc.strerror or exc}") from None
    return dest


def load_demos(path: str | os.PathLike[str]) -> DemoDataset:
    """Read a dataset written by :func:`save_demos` (``cellsim demos`` or ``cellsim play``).

    Parameters
    ----------
    path : path-like
        A ``cellsim-demos/1`` file, or the folder of a Minari dataset written by
        ``cellsim demos --format minari`` (read by :func:`agents.minari_io.load_minari`).

    Returns
    -------
    DemoDataset

    Raises
    ------
    CellsimError
        If the file is missing, not a demonstrations file, or inconsistent (one line).
    """
    src = Path(path)
    if src.is_dir():
        if any(src.glob("data/metadata.json")) or any(src.glob("*/*/data/metadata.json")):
            from agents.minari_io import load_minari

            return load_minari(src)
        hint = f" (did you mean {src / 'demos.npz'}?)" if (src / "demos.npz").is_file() else ""
        raise CellsimError(
            f"{src} is a directory, not a demonstrations file or a Minari dataset{hint}"
        )
    if not src.is_file():
        raise CellsimError(f"demonstrations file {src} does not exist")
    if not zipfile.is_zipfile(src):  # numpy's own error would advise allow_pickle
        raise CellsimError(
            f"{src} is not a demonstrations file (an .npz is a zip archive): record one with"
            " cellsim demos"
        )
    try:
        with np.load(src, allow_pickle=False) as data:
            if "format" not in data.files or str(data["format"]) != DEMOS_FORMAT:
                raise CellsimError(f"{src} is not a {DEMOS_FORMAT} demonstrations file")
            missing = [
                k for k in (*_FRAME_ARRAYS, *_STEP_ARRAYS, *_EPISODE_ARRAYS) if k not in data.files
            ]
            if missing:
                raise CellsimError(f"{src} lacks the arrays {', '.join(missing)}")
            arrays = {k: data[k] for k in (*_FRAME_ARRAYS, *_STEP_ARRAYS, *_EPISODE_ARRAYS)}
            optional = {
                k: data[k]
                for k in (*_OPTIONAL_STEP_ARRAYS, *_OPTIONAL_FRAME_ARRAYS)
                if k in data.files
            }
            stack, policy = int(data["stack"]), str(data["policy"])
    except CellsimError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, KeyError, EOFError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CellsimError(f"{src} is not a readable demonstrations file: {first}") from None
    _validate({**arrays, **optional}, src)
    return DemoDataset(**arrays, **optional, stack=stack, policy=policy)


def _validate(arrays: dict[str, np.ndarray], src: Path) -> None:
    """Check dtypes and the consistency of the indices; one-line errors."""
    for group in (_FRAME_ARRAYS, _STEP_ARRAYS, _EPISODE_ARRAYS):
        for key, dtype in group.items():
            if arrays[key].dtype != np.dtype(dtype):
                raise CellsimError(f"{src}: {key} has dtype {arrays[key].dtype}, expected {dtype}")
    f, n, e = len(arrays["frames"]), len(arrays["actions"]), len(arrays["episode_start"])
    if arrays["frames"].ndim != 3 or arrays["states"].shape[0] != f:
        raise CellsimError(f"{src}: frames and states do not describe the same instants")
    for key, dtype in {**_OPTIONAL_STEP_ARRAYS, **_OPTIONAL_FRAME_ARRAYS}.items():
        if key in arrays and arrays[key].dtype != np.dtype(dtype):
            raise CellsimError(f"{src}: {key} has dtype {arrays[key].dtype}, expected {dtype}")
    want = (f, len(MEMORY_FIELDS))
    if "memory" in arrays and arrays["memory"].shape != want:
        raise CellsimError(f"{src}: memory has shape {arrays['memory'].shape}, expected {want}")
    steps = (*_STEP_ARRAYS, *(k for k in _OPTIONAL_STEP_ARRAYS if k in arrays))
    if any(len(arrays[k]) != n for k in steps):
        raise CellsimError(f"{src}: the per-transition arrays differ in length")
    if any(len(arrays[k]) != e for k in _EPISODE_ARRAYS):
        raise CellsimError(f"{src}: the per-episode arrays differ in length")
    lengths = arrays["episode_length"]
    if int(lengths.sum()) != n or f != n + e or (e and arrays["episode_start"][0] != 0):
        raise CellsimError(f"{src}: episode lengths do not add up to the transitions and frames")
    nxt = arrays["next_frame"]
    if n and (nxt.min() < 1 or nxt.max() >= f):
        raise CellsimError(f"{src}: next_frame indices out of range")
