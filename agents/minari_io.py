"""Demonstrations as `Minari <https://minari.farama.org>`_ datasets, the offline-RL standard.

:func:`save_minari` writes a :class:`agents.demos.DemoDataset` as a Minari dataset;
:func:`load_minari` reads one back (any Minari dataset of ``CellRotation-v0`` written this way),
so ``cellsim demos --format minari`` and ``cellsim train --demos`` work with Minari's tools and
with cellsim's own. Needs the ``minari`` extra (``pip install 'cellsim[minari]'``).

Layout: a Minari root folder (what ``MINARI_DATASETS_PATH`` points at) holding one dataset,
``cellsim/demos-v0`` unless named otherwise, in Minari's HDF5 format:

* observations: a ``Dict`` space with ``frame`` (80×80 uint8, the abstract frame), ``state``
  (the 13 :data:`cellsim.env.STATE_FIELDS`) and ``memory`` (the 4
  :data:`cellsim.env.MEMORY_FIELDS`), one per instant (each episode's reset, then every step);
* actions (``Discrete(5)``), rewards, terminations, truncations as Minari stores them;
* infos per step: ``force_n`` and ``excess_force_n`` [N];
* per episode: its reset seed (Minari's ``seed``) and, as episode metadata, ``success``,
  ``out_of_sight``, ``total_force_n`` and ``total_indentation_um``;
* dataset metadata: the env spec (``cellsim:CellRotation-v0``), the recording policy as
  ``algorithm_name`` and the frames it saw stacked in the description.

Read it without cellsim::

    import minari  # with MINARI_DATASETS_PATH=DIR in the environment
    data = minari.load_dataset("cellsim/demos-v0")
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from agents.demos import DemoDataset
from cellsim.env import MEMORY_FIELDS, STATE_FIELDS
from cellsim.errors import CellsimError, require

__all__ = ["DEFAULT_DATASET_ID", "load_minari", "save_minari"]

DEFAULT_DATASET_ID = "cellsim/demos-v0"
"""The dataset id :func:`save_minari` writes unless told otherwise."""

_ID = re.compile(r"^[A-Za-z0-9_.-]+/[A-Za-z0-9_.-]+-v\d+$")
_STACK = re.compile(r"stacked (\d+) frames")


def _minari() -> Any:
    return require("minari", "minari")


def _observation_space() -> Any:
    from gymnasium import spaces

    def box(n: int) -> Any:
        return spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)

    return spaces.Dict(
        {
            "frame": spaces.Box(0, 255, shape=(80, 80), dtype=np.uint8),
            "state": box(len(STATE_FIELDS)),
            "memory": box(len(MEMORY_FIELDS)),
        }
    )


def _episode_buffers(dataset: DemoDataset) -> Iterator[Any]:
    from minari.data_collector.episode_buffer import EpisodeBuffer

    if dataset.memory is None:
        raise CellsimError("these demonstrations have no stroke memory: record them again")
    zeros = np.zeros(dataset.n_transitions)
    force = dataset.force_n if dataset.force_n is not None else zeros
    excess = dataset.excess_force_n if dataset.excess_force_n is not None else zeros
    for e in range(dataset.n_episodes):
        f0, n = int(dataset.episode_start[e]), int(dataset.episode_length[e])
        t0 = int(np.searchsorted(dataset.episode, e))
        frames, steps = slice(f0, f0 + n + 1), slice(t0, t0 + n)
        yield EpisodeBuffer(
            id=e,
            seed=int(dataset.episode_seed[e]),
            observations={
                "frame": dataset.frames[frames],
                "state": dataset.states[frames],
                "memory": dataset.memory[frames],
            },
            actions=dataset.actions[steps],
            rewards=dataset.rewards[steps].astype(np.float64),
            terminations=dataset.terminated[steps],
            truncations=dataset.truncated[steps],
            infos={"force_n": force[steps], "excess_force_n": excess[steps]},
        )


@contextlib.contextmanager
def _datasets_root(root: Path) -> Iterator[None]:
    """Point Minari's ``MINARI_DATASETS_PATH`` at ``root`` for the duration."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def save_minari(
    dataset: DemoDataset, out_dir: str | os.PathLike[str], dataset_id: str = DEFAULT_DATASET_ID
) -> Path:
    """Write demonstrations as a Minari dataset under a new root folder, atomically.

    Parameters
    ----------
    dataset : DemoDataset
        The demonstrations (with stroke memory, as ``cellsim demos`` records them).
    out_dir : path-like
        The Minari root to create (must not exist, or be an empty folder).
    dataset_id : str, default "cellsim/demos-v0"
        Minari's ``namespace/name-vN``.

    Returns
    -------
    pathlib.Path
        The dataset's folder, ``out_dir/namespace/name-vN``.

    Raises
    ------
    CellsimError
        For an existing non-empty ``out_dir``, a bad id or a failed write (one line); nothing
        is left behind then.
    """
    minari = _minari()
    import gymnasium as gym

    import cellsim

    dest = Path(out_dir)
    if not _ID.match(dataset_id):
        raise CellsimError(f"dataset id {dataset_id!r}: expected namespace/name-vN")
    if dest.exists() and (not dest.is_dir() or any(dest.iterdir())):
        raise CellsimError(f"{dest} exists and is not an empty folder: give a new one")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        env = gym.make(f"cellsim:{cellsim.ENV_ID}", obs_mode="state")
        with _datasets_root(tmp), warnings.catch_warnings():
            # Minari asks for an author, e-mail and code link that a local recording lacks
            warnings.filterwarnings("ignore", category=UserWarning, module="minari")
            written = minari.create_dataset_from_buffers(
                dataset_id,
                list(_episode_buffers(dataset)),
                env=env,
                eval_env=env,
                algorithm_name=dataset.policy or "unknown",
                observation_space=_observation_space(),
                action_space=env.action_space,
                description=(
                    f"cellsim demonstrations by {dataset.policy or 'an unnamed policy'}, which"
                    f" stacked {int(dataset.stack)} frames; observations hold both forms"
                ),
                data_format="hdf5",
                jpeg_encoding=False,  # the frames stay exact (Minari's default is lossy JPEG)
            )
            written.storage.update_episode_metadata(_episode_metadata(dataset))
        env.close()
        if dest.exists():
            dest.rmdir()
        os.replace(tmp, dest)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, (OSError, ValueError)):
            raise CellsimError(f"cannot write the Minari dataset {dest}: {exc}") from None
        raise
    return dest / dataset_id


def _episode_metadata(dataset: DemoDataset) -> list[dict[str, Any]]:
    return [
        {
            "success": bool(dataset.episode_success[e]),
            "out_of_sight": bool(dataset.episode_out_of_sight[e]),
            "total_force_n": float(dataset.episode_total_force_n[e]),
            "total_indentation_um": float(dataset.episode_total_indentation_um[e]),
        }
        for e in range(dataset.n_episodes)
    ]


def _dataset_folder(path: Path) -> Path:
    """The folder with ``data/`` of the one dataset at or under ``path``."""
    if (path / "data").is_dir():
        return path
    found = sorted(p.parent.parent for p in path.glob("*/*/data/metadata.json"))
    if len(found) != 1:
        what = "no Minari dataset" if not found else f"{len(found)} Minari datasets"
        raise CellsimError(f"{path} holds {what}: give the dataset's own folder")
    return found[0]


def load_minari(path: str | os.PathLike[str]) -> DemoDataset:
    """Read a Minari dataset written by :func:`save_minari` as demonstrations.

    Parameters
    ----------
    path : path-like
        The dataset's folder, or a Minari root holding exactly one dataset.

    Returns
    -------
    DemoDataset

    Raises
    ------
    CellsimError
        If the folder holds no such dataset or its observations are not cellsim's (one line).
    """
    minari = _minari()
    src = Path(path)
    if not src.is_dir():
        raise CellsimError(f"Minari dataset {src} is not a folder")
    folder = _dataset_folder(src)
    try:
        data = minari.MinariDataset(folder / "data")
        episodes = list(data.iterate_episodes())
        meta = list(data.storage.get_episode_metadata(range(data.total_episodes)))
    except (OSError, ValueError, KeyError) as exc:
        raise CellsimError(f"{folder} is not a readable Minari dataset: {exc}") from None
    if not episodes:
        raise CellsimError(f"{folder} holds no episodes")
    obs = episodes[0].observations
    if not isinstance(obs, dict) or set(obs) != {"frame", "state", "memory"}:
        raise CellsimError(f"{folder}: observations are not cellsim's (frame, state, memory)")
    info = data.storage.metadata
    stack = _STACK.search(str(info.get("description", "")))
    policy = str(info.get("algorithm_name", ""))
    return _to_demos(episodes, meta, policy, int(stack[1]) if stack else 1)


def _to_demos(episodes: list[Any], meta: list[dict], policy: str, stack: int) -> DemoDataset:
    lengths = np.array([len(ep.actions) for ep in episodes], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths + 1)[:-1]]).astype(np.int64)
    next_frame = np.concatenate(
        [s + 1 + np.arange(n) for s, n in zip(starts, lengths, strict=True)]
    )

    def cat(get: Any, dtype: Any) -> np.ndarray:
        return np.concatenate([np.asarray(get(ep)) for ep in episodes]).astype(dtype)

    rewards = [np.asarray(ep.rewards, dtype=np.float32) for ep in episodes]
    force = cat(lambda ep: ep.infos["force_n"], np.float64)
    return DemoDataset(
        frames=cat(lambda ep: ep.observations["frame"], np.uint8),
        states=cat(lambda ep: ep.observations["state"], np.float32),
        memory=cat(lambda ep: ep.observations["memory"], np.float32),
        actions=cat(lambda ep: ep.actions, np.int64),
        rewards=np.concatenate(rewards),
        terminated=cat(lambda ep: ep.terminations, np.bool_),
        truncated=cat(lambda ep: ep.truncations, np.bool_),
        next_frame=next_frame.astype(np.int64),
        episode=np.repeat(np.arange(len(episodes)), lengths).astype(np.int64),
        episode_start=starts,
        episode_length=lengths,
        episode_seed=np.array([-1 if m.get("seed") is None else m["seed"] for m in meta]),
        episode_success=np.array([bool(m.get("success", False)) for m in meta]),
        episode_out_of_sight=np.array([bool(m.get("out_of_sight", False)) for m in meta]),
        episode_return=np.array([r.sum() for r in rewards], dtype=np.float32),
        episode_total_force_n=np.array([float(m.get("total_force_n", 0.0)) for m in meta]),
        episode_total_indentation_um=np.array(
            [float(m.get("total_indentation_um", 0.0)) for m in meta]
        ),
        stack=stack,
        policy=policy,
        force_n=force,
        excess_force_n=cat(lambda ep: ep.infos["excess_force_n"], np.float64),
    )
