"""DQN checkpoints: atomic save, validated load, and the greedy policy of a checkpoint.

``DIR/model.pt`` is a ``torch.save`` of a plain dict (loaded with ``weights_only=True``: no code
is unpickled):

=============  ==============================================================================
key            content
=============  ==============================================================================
``format``     ``"cellsim-dqn/1"``
``config``     :meth:`agents.dqn.config.TrainConfig.to_dict`
``env_spec``   ``obs_mode``, ``stack``, ``obs_shape``, ``n_actions``, ``env_kwargs`` (of
               :func:`cellsim.make_env`), ``env_id``
``network``    state dict of the online Q-network
``policy``     state dict of the Polyak-averaged network (only with ``ema_tau`` > 0); when
               present it is the checkpoint's policy (:func:`load_policy`)
``ensemble``   list of state dicts (only in ``best.pt`` with ``ensemble_size`` > 1): the
               snapshot ensemble whose mean Q-values are the checkpoint's policy
``estimator``  state dict of the :class:`agents.dqn.estimator.StateEstimator` (only for runs
               with ``state_estimator``; ``env_spec["q_obs_shape"]`` is then the Q-network's
               input, the stacked estimates)
``target``     state dict of the target network
``optimizer``  state dict of Adam
``counters``   ``phase`` ("pretrain", "interact" or "done"), ``updates``, ``pretrain_updates``,
               ``env_steps``, ``episodes``, ``wall_s``
``rng``        ``numpy`` (bit-generator state) and ``torch`` (CPU RNG state), for ``--resume``
=============  ==============================================================================

A missing, corrupt, truncated or mismatched file raises :class:`cellsim.errors.CellsimError`
with one line saying which.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.dqn.networks import QEnsemble, make_network, numpy_forward
from cellsim.errors import CellsimError
from cellsim.fileio import atomic_path

__all__ = [
    "CHECKPOINT_FORMAT",
    "DQNPolicy",
    "build_network",
    "load_checkpoint",
    "load_policy",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "cellsim-dqn/1"
"""Format tag of DQN checkpoints."""

_REQUIRED = ("format", "config", "env_spec", "network", "counters")


def save_checkpoint(path: str | os.PathLike[str], checkpoint: Mapping[str, Any]) -> None:
    """Write a checkpoint dict atomically (a crash leaves the previous file intact)."""
    data = {"format": CHECKPOINT_FORMAT, **checkpoint}
    with atomic_path(path) as tmp:
        torch.save(data, tmp)


def load_checkpoint(source: str | os.PathLike[str] | bytes) -> dict[str, Any]:
    """Read and check a checkpoint.

    Parameters
    ----------
    source : path or bytes
        ``model.pt`` path, or its bytes.

    Returns
    -------
    dict
        The checkpoint dict (see the module docstring).

    Raises
    ------
    CellsimError
        If the file is missing, unreadable, corrupt or not a cellsim DQN checkpoint.
    """
    if isinstance(source, bytes | bytearray | memoryview):
        name, fh = "checkpoint bytes", io.BytesIO(bytes(source))
    else:
        p = Path(source)
        name = str(p)
        if not p.is_file():
            raise CellsimError(f"checkpoint not found: {name}")
        fh = p  # type: ignore[assignment]
    try:
        data = torch.load(fh, map_location="cpu", weights_only=True)
    except Exception as exc:  # the unpickler raises many types on garbage
        # torch's own message for a garbage file is a paragraph about `weights_only`; the
        # exception type says enough.
        raise CellsimError(
            f"{name} is not a readable checkpoint (corrupt, truncated or not written by"
            f" cellsim train): {type(exc).__name__}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise CellsimError(
            f"{name} is not a cellsim DQN checkpoint (format {found!r}, expected "
            f"{CHECKPOINT_FORMAT!r})"
        )
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise CellsimError(f"{name}: checkpoint lacks {', '.join(missing)}")
    return data


def build_network(checkpoint: Mapping[str, Any], key: str = "network") -> nn.Module:
    """The Q-network of a checkpoint, with its weights loaded.

    Raises
    ------
    CellsimError
        If the stored weights do not fit the architecture the checkpoint's config names.
    """
    cfg, spec = checkpoint["config"], checkpoint["env_spec"]
    if key == "ensemble":
        members = checkpoint["ensemble"]
        if not isinstance(members, list) or not members:
            raise CellsimError("checkpoint's ensemble is not a list of networks")
        return QEnsemble([build_network({**checkpoint, "member": m}, "member") for m in members])
    try:
        net = make_network(
            cfg["network"],
            tuple(spec.get("q_obs_shape", spec["obs_shape"])),
            int(spec["n_actions"]),
            hidden_sizes=tuple(cfg.get("hidden_sizes", (256, 256))),
            delta_scale=float(cfg.get("state_delta_scale", 0.0)),
            dueling=bool(cfg.get("dueling", False)),
        )
        net.load_state_dict(checkpoint[key])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CellsimError(f"checkpoint does not match its network: {first}") from None
    return net


class DQNPolicy:
    """Greedy policy of a trained Q-network (the ``agents.policies.Policy`` protocol).

    Parameters
    ----------
    net : torch.nn.Module
        The Q-network.
    obs_mode : {"pixels", "state"}
        Observation the env must produce.
    stack : int
        Frames the env must stack (``cellsim.make_env(stack=...)``).
    name : str, default "dqn"
        Name shown in reports.
    threads : int or None, default 1
        ``torch.set_num_threads`` applied when the policy is built (one observation at a time
        is fastest on one thread); None leaves torch's setting alone.
    epsilon : float, default 0.0
        Probability of a uniformly random action at each step (ε-greedy evaluation, as the
        Nature DQN was evaluated with ε = 0.05); 0 is the greedy policy. The random actions are
        drawn from the generator given to :meth:`reset`, so an evaluation stays reproducible.
    obs_shape : tuple of int, optional
        Shape of the observations the network was trained on; given, an observation of another
        shape (an env of another cellsim version, say) raises a one-line
        :class:`cellsim.errors.CellsimError` instead of a matrix-size error.
    env_options : mapping, optional
        Arguments the env must be made with besides ``obs_mode`` and ``stack``
        (``{"stroke_memory": True}`` for a network trained with it); ``cellsim evaluate``
        applies them (:func:`agents.evaluate.make_policy_env`).
    field_guard : bool, default False
        Never choose a move that would take the pipette tip out of the field of view (the
        travel limits a manipulator's controller would set): such moves are masked before
        the argmax (and the ε-greedy draw), reading the tip's position from the ``env`` given
        to :meth:`act`. Off, the policy is the network alone, as the paper's agent.
    estimator : agents.dqn.estimator.StateEstimator, optional
        For a network trained with ``state_estimator``: the observations are stacks of frames,
        read into stacked state estimates (:class:`agents.dqn.estimator.EstimatedObservation`,
        one call per step, restarted by :meth:`reset`) before the network sees them.
    turn_threshold_deg : float, default 0.0
        With ``estimator``: how the stroke memory learns that a move turned the cell
        (:class:`agents.dqn.estimator.EstimatedObservation`); the run's ``turn_threshold_deg``.
    """

    def __init__(
        self,
        net: nn.Module,
        obs_mode: str,
        stack: int,
        name: str = "dqn",
        threads: int | None = 1,
        epsilon: float = 0.0,
        obs_shape: tuple[int, ...] | None = None,
        env_options: Mapping[str, Any] | None = None,
        field_guard: bool = False,
        estimator: nn.Module | None = None,
        turn_threshold_deg: float = 0.0,
    ) -> None:
        if not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError(f"epsilon = {epsilon!r} must be in [0, 1]")
        self.obs_shape = None if obs_shape is None else tuple(int(n) for n in obs_shape)
        self.net = net.eval()
        self.obs_mode = obs_mode
        self.stack = int(stack)
        self.name = name
        self.epsilon = float(epsilon)
        self.env_options = dict(env_options or {})
        self.field_guard = bool(field_guard)
        self._rng = np.random.default_rng(0)
        self._estimated = None
        if estimator is not None:
            from agents.dqn.estimator import EstimatedObservation

            self._estimated = EstimatedObservation(estimator, self.stack, turn_threshold_deg)
        self._numpy = numpy_forward(self.net)  # the MLPs: ≈ 4× faster one observation at a time
        if threads is not None:
            torch.set_num_threads(int(threads))

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` draws the ε-greedy random actions."""
        self._rng = rng
        if self._estimated is not None:
            self._estimated.reset()

    @torch.no_grad()
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values ``(5,)`` of one observation (with ``estimator``: call once per step)."""
        obs = np.asarray(obs)
        if self.obs_shape is not None and obs.shape != self.obs_shape:
            raise CellsimError(
                f"{self.name} was trained on observations of shape {self.obs_shape}, the env "
                f"gives {obs.shape}: retrain it (state vectors have had 13 fields since "
                "edge_margin was added) or evaluate it with the cellsim that trained it"
            )
        if self._estimated is not None:
            obs = self._estimated(obs)
        if self._numpy is not None:
            return self._numpy(obs)
        return self.net(torch.as_tensor(obs).unsqueeze(0))[0].numpy()

    def act(self, obs: np.ndarray, env: Any = None) -> int:
        """The action with the highest Q-value, or with probability ε a random one.

        ``env`` (the unwrapped env) is needed with ``field_guard`` only.
        """
        allowed = self._allowed(env) if self.field_guard else None
        if self.epsilon > 0.0 and self._rng.random() < self.epsilon:
            if allowed is None:
                return int(self._rng.integers(5))
            return int(self._rng.choice(np.flatnonzero(allowed)))
        q = self.q_values(obs)
        if allowed is not None:
            q = np.where(allowed, q, -np.inf)
        return int(np.argmax(q))

    @staticmethod
    def _allowed(env: Any) -> np.ndarray:
        """Mask of the moves that keep the tip in the field of view (``stay`` always does)."""
        from cellsim.task import ACTION_DELTAS_UM, in_field_of_view

        if env is None:
            raise ValueError("field_guard needs the env: call act(obs, env.unwrapped)")
        x, y = env.unwrapped.world.tip_um
        return np.array([in_field_of_view((x + dx, y + dy)) for dx, dy in ACTION_DELTAS_UM])


def load_policy(
    path_or_bytes: str | os.PathLike[str] | bytes,
    threads: int | None = 1,
    epsilon: float = 0.0,
    field_guard: bool = False,
) -> DQNPolicy:
    """Load the greedy policy of a DQN checkpoint.

    The policy is the checkpoint's snapshot ensemble if it holds one (``best.pt`` of a run
    with ``ensemble_size`` > 1), else its Polyak-averaged network (``ema_tau`` > 0), else its
    online network.

    Parameters
    ----------
    path_or_bytes : path or bytes
        ``model.pt`` or its content (Ray ships checkpoints as bytes).
    threads : int or None, default 1
        See :class:`DQNPolicy`.
    epsilon : float, default 0.0
        ε-greedy evaluation (see :class:`DQNPolicy`); 0 is greedy.
    field_guard : bool, default False
        Mask the moves that would leave the field of view (see :class:`DQNPolicy`).

    Returns
    -------
    DQNPolicy
        With ``obs_mode``, ``stack`` and ``env_options`` from the checkpoint.

    Raises
    ------
    CellsimError
        For a missing, corrupt or mismatched checkpoint.
    """
    if not 0.0 <= float(epsilon) <= 1.0:
        raise CellsimError(f"epsilon = {epsilon!r} must be in [0, 1]")
    ckpt = load_checkpoint(path_or_bytes)
    key = next(k for k in ("ensemble", "policy", "network") if k in ckpt)
    net = build_network(ckpt, key)
    spec = ckpt["env_spec"]
    estimator = None
    if "estimator" in ckpt:
        from agents.dqn.estimator import StateEstimator

        try:
            estimator = StateEstimator(int(spec["stack"]))
            estimator.load_state_dict(ckpt["estimator"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CellsimError(f"checkpoint's state estimator does not match: {first}") from None
    name = "dqn" if isinstance(path_or_bytes, bytes) else f"dqn:{Path(path_or_bytes).name}"
    try:
        shape = tuple(int(n) for n in spec["obs_shape"])
        memory = bool(dict(spec.get("env_kwargs", {})).get("stroke_memory", False))
        return DQNPolicy(
            net, str(spec["obs_mode"]), int(spec["stack"]), name, threads, epsilon, shape,
            env_options={"stroke_memory": True} if memory else {}, field_guard=field_guard,
            estimator=estimator,
            turn_threshold_deg=float(ckpt["config"].get("turn_threshold_deg", 0.0)),
        )  # fmt: skip
    except (KeyError, TypeError, ValueError) as exc:
        raise CellsimError(f"checkpoint env_spec is incomplete: {exc}") from None
