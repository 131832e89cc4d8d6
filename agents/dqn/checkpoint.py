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
``scene``      the seed of the episode just begun (a step 2 checkpoint at an episode's start:
               ``--resume`` replays it, so the resumed run goes on exactly)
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
    "EDGE_AMBIGUITY_UM",
    "FIELD_GUARDS",
    "OBSERVED_GUARD_MARGIN_UM",
    "DQNPolicy",
    "build_network",
    "edge_distances_um",
    "load_checkpoint",
    "load_policy",
    "observed_edge_distances_um",
    "observed_tip_um",
    "save_checkpoint",
]

CHECKPOINT_FORMAT = "cellsim-dqn/1"
"""Format tag of DQN checkpoints."""

FIELD_GUARDS: tuple[str, ...] = ("off", "env", "observed")
"""Values of :class:`DQNPolicy`'s ``field_guard``."""

OBSERVED_GUARD_MARGIN_UM = 1.5
"""Default ``guard_margin_um`` of the ``"observed"`` guard of a pixel policy [µm]: the margin
that absorbs the error of the tip read from the frame (:class:`agents.dqn.tip_reader.TipReader`:
99% of its readings near the edges within 0.6 µm, the worst 1.9 µm, near the right-hand corners;
BENCHMARKS.md, "Pixel observations, the `fast` preset", "The tip reader on tips placed anywhere
near the edges")."""

EDGE_AMBIGUITY_UM = 15.0
"""How much farther than the nearest edge, by the observed tip position, an edge may be and
still be taken for the one ``edge_margin`` measures [µm] (:func:`observed_edge_distances_um`;
above the estimator's largest position error near the edges)."""

_TIP_X, _TIP_Y, _EDGE_MARGIN = 0, 1, 12  # their indices in cellsim.env.STATE_FIELDS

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
    field_guard : {"off", "env", "observed"} or bool, default "off"
        Never choose a move that would take the pipette tip out of the field of view (the
        travel limits a manipulator's controller would set): such moves are masked before
        the argmax (and the ε-greedy draw). ``"env"`` (or True) reads the tip's true position
        from the ``env`` given to :meth:`act`, a diagnostic a real set-up does not have;
        ``"observed"`` reads it from what the policy observes: the state vector's ``tip_x``,
        ``tip_y`` and ``edge_margin`` (:func:`observed_edge_distances_um`), or with
        ``estimator`` the newest frame, matched against the injection pipette's known shape
        (:class:`agents.dqn.tip_reader.TipReader`, within about 0.5 µm near the edges; the
        estimates where the frame cannot be read). ``"off"`` (or False) is the network alone,
        as the paper's agent.
    guard_margin_um : float, optional
        With ``field_guard``: the moves are masked that would take the tip within this distance
        of the field of view's edge [µm], to absorb the error of an estimated position. Default
        :data:`OBSERVED_GUARD_MARGIN_UM` for ``"observed"`` with ``estimator``, else 0.
    read_tip : bool, default False
        With ``estimator``: near the edges, the tip's position and ``edge_margin`` in the
        network's input are read from the frame by the pipette's shape (the run's
        ``tip_reader``; :func:`agents.dqn.estimator.with_tip_reading`).
    pipettes : cellsim.params.PipetteParams, optional
        With ``estimator``: the pipettes whose shape the frames are read with (default: the
        nominal ones; :func:`load_policy` takes those of the checkpoint's env).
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
        field_guard: str | bool = "off",
        estimator: nn.Module | None = None,
        turn_threshold_deg: float = 0.0,
        guard_margin_um: float | None = None,
        read_tip: bool = False,
        pipettes: Any = None,
    ) -> None:
        if not 0.0 <= float(epsilon) <= 1.0:
            raise ValueError(f"epsilon = {epsilon!r} must be in [0, 1]")
        guard = ("env" if field_guard else "off") if isinstance(field_guard, bool) else field_guard
        if guard not in FIELD_GUARDS:
            raise ValueError(f"field_guard = {field_guard!r} must be one of {FIELD_GUARDS}")
        if guard == "observed" and obs_mode != "state" and estimator is None:
            raise ValueError(
                "field_guard='observed' needs a policy that observes the tip: a state-observation "
                "network or one with a state estimator (the fast pixel preset)"
            )
        if guard_margin_um is None:
            guard_margin_um = (
                OBSERVED_GUARD_MARGIN_UM if guard == "observed" and estimator is not None else 0.0
            )
        if not 0.0 <= float(guard_margin_um) <= 50.0:
            raise ValueError(f"guard_margin_um = {guard_margin_um!r} must be in [0, 50] µm")
        self.obs_shape = None if obs_shape is None else tuple(int(n) for n in obs_shape)
        self.net = net.eval()
        self.obs_mode = obs_mode
        self.stack = int(stack)
        self.name = name
        self.epsilon = float(epsilon)
        self.env_options = dict(env_options or {})
        self.field_guard = guard
        self.guard_margin_um = float(guard_margin_um)
        self.last_input: np.ndarray | None = None  # the network's input at the latest call
        self._rng = np.random.default_rng(0)
        self._estimated = None
        self._tip_reader = None
        if estimator is not None and (read_tip or guard == "observed"):
            from agents.dqn.tip_reader import TipReader

            self._tip_reader = TipReader(pipettes)  # one reader: each frame is read once
        if estimator is not None:
            from agents.dqn.estimator import EstimatedObservation

            self._estimated = EstimatedObservation(
                estimator, self.stack, turn_threshold_deg, self._tip_reader if read_tip else None
            )
        self._numpy = numpy_forward(self.net)  # the MLPs: ≈ 4× faster one observation at a time
        if threads is not None:
            torch.set_num_threads(int(threads))

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` draws the ε-greedy random actions."""
        self._rng = rng
        if self._estimated is not None:
            self._estimated.reset()

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values ``(5,)`` of one observation (with ``estimator``: call once per step)."""
        return self._q(self._observe(obs))

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        """The network's input: ``obs`` checked, and with ``estimator`` read into estimates."""
        obs = np.asarray(obs)
        if self.obs_shape is not None and obs.shape != self.obs_shape:
            raise CellsimError(
                f"{self.name} was trained on observations of shape {self.obs_shape}, the env "
                f"gives {obs.shape}: retrain it (state vectors have had 13 fields since "
                "edge_margin was added) or evaluate it with the cellsim that trained it"
            )
        self.last_input = obs if self._estimated is None else self._estimated(obs)
        return self.last_input

    @torch.no_grad()
    def _q(self, obs: np.ndarray) -> np.ndarray:
        if self._numpy is not None:
            return self._numpy(obs)
        return self.net(torch.as_tensor(obs).unsqueeze(0))[0].numpy()

    def act(self, obs: np.ndarray, env: Any = None) -> int:
        """The action with the highest Q-value, or with probability ε a random one.

        ``env`` (the unwrapped env) is needed with ``field_guard="env"`` only.
        """
        seen = self._observe(obs)
        allowed = None
        if self.field_guard == "env":
            if env is None:
                raise ValueError("field_guard needs the env: call act(obs, env.unwrapped)")
            allowed = self._allowed(edge_distances_um(env.unwrapped.world.tip_um))
        elif self.field_guard == "observed":
            read = None if self._tip_reader is None else self._tip_reader.read(obs)
            allowed = self._allowed(
                observed_edge_distances_um(seen) if read is None else read.distances_um
            )
        if self.epsilon > 0.0 and self._rng.random() < self.epsilon:
            if allowed is None:
                return int(self._rng.integers(5))
            return int(self._rng.choice(np.flatnonzero(allowed)))
        q = self._q(seen)
        if allowed is not None:
            q = np.where(allowed, q, -np.inf)
        return int(np.argmax(q))

    def _allowed(self, distances_um: tuple[float, float, float, float]) -> np.ndarray:
        """Mask of the moves that keep the tip ``guard_margin_um`` inside the field of view.

        ``distances_um`` are the tip's distances to the left, right, bottom and top edges
        (:func:`edge_distances_um`, :func:`observed_edge_distances_um`). ``stay`` is always
        allowed, and so is every move away from an edge the tip is already within the margin
        of.
        """
        from cellsim.task import ACTION_DELTAS_UM

        m = self.guard_margin_um
        left, right, bottom, top = distances_um
        allowed = np.ones(len(ACTION_DELTAS_UM), dtype=bool)
        for i, (dx, dy) in enumerate(ACTION_DELTAS_UM):
            allowed[i] = not (
                (dx < 0 and left + dx < m) or (dx > 0 and right - dx < m)
                or (dy < 0 and bottom + dy < m) or (dy > 0 and top - dy < m)
            )  # fmt: skip
        return allowed


def edge_distances_um(tip_um: tuple[float, float]) -> tuple[float, float, float, float]:
    """Distances [µm] from a tip position to the field of view's left, right, bottom, top edges.

    Negative outside the field of view (:data:`cellsim.task.FIELD_OF_VIEW_UM`).
    """
    from cellsim.task import FIELD_OF_VIEW_UM

    x0, y0, x1, y1 = FIELD_OF_VIEW_UM
    x, y = tip_um
    return x - x0, x1 - x, y - y0, y1 - y


def _newest_vector(obs: np.ndarray) -> np.ndarray:
    """The newest state vector of an observation: the last row of a stack, or the vector."""
    vector = np.asarray(obs, dtype=np.float64)
    return vector[-1] if vector.ndim == 2 else vector


def observed_tip_um(obs: np.ndarray) -> tuple[float, float]:
    """The pipette tip's position [µm] in a state observation (the newest of a stack).

    ``obs`` is a state vector (:data:`cellsim.env.STATE_FIELDS`, optionally followed by the
    stroke memory) or a stack of them, as an estimator's observation; its ``tip_x`` and
    ``tip_y`` are in units of 100 µm.
    """
    vector = _newest_vector(obs)
    return float(vector[_TIP_X]) * 100.0, float(vector[_TIP_Y]) * 100.0


def observed_edge_distances_um(obs: np.ndarray) -> tuple[float, float, float, float]:
    """The tip's distances [µm] to the four edges (as :func:`edge_distances_um`) in an observation.

    Two fields of the (newest) state vector say where the tip is: its position ``tip_x``,
    ``tip_y``, and ``edge_margin``, its distance to the nearest edge (capped at 50 µm). An
    estimator reads the second far better near the edges (docs/experiments.md, "The observed
    guard on the estimator's readings": the position's distance to the nearest edge is up to
    12 µm too long there, the margin's up to 3 µm), so the position only says which edge is
    near: every edge that the position puts within :data:`EDGE_AMBIGUITY_UM` of the nearest gets
    the ``edge_margin`` distance, the others their distance from the position. For an exact state
    vector the nearest edge's distance is exact; near a corner the farther edge gets the nearer
    one's distance, which only masks more.
    """
    vector = _newest_vector(obs)
    from_tip = edge_distances_um(observed_tip_um(vector))
    margin = float(vector[_EDGE_MARGIN]) * 10.0
    nearest = min(from_tip)
    left, right, bottom, top = (margin if d <= nearest + EDGE_AMBIGUITY_UM else d for d in from_tip)
    return left, right, bottom, top


def load_policy(
    path_or_bytes: str | os.PathLike[str] | bytes,
    threads: int | None = 1,
    epsilon: float = 0.0,
    field_guard: str | bool = "off",
    guard_margin_um: float | None = None,
) -> DQNPolicy:
    """Load the greedy policy of a DQN checkpoint.

    The policy is the checkpoint's snapshot ensemble if it holds one (``best.pt`` of a run
    with ``ensemble_size`` > 1), else its online network (``policy``: the averaged network of
    checkpoints written by versions that had one).

    Parameters
    ----------
    path_or_bytes : path or bytes
        ``model.pt`` or its content (Ray ships checkpoints as bytes).
    threads : int or None, default 1
        See :class:`DQNPolicy`.
    epsilon : float, default 0.0
        ε-greedy evaluation (see :class:`DQNPolicy`); 0 is greedy.
    field_guard : {"off", "env", "observed"} or bool, default "off"
        Mask the moves that would leave the field of view (see :class:`DQNPolicy`).
    guard_margin_um : float, optional
        See :class:`DQNPolicy`.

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
        obs_mode, stack = str(spec["obs_mode"]), int(spec["stack"])
        turn_threshold_deg = float(ckpt["config"].get("turn_threshold_deg", 0.0))
        read_tip = bool(ckpt["config"].get("tip_reader", False))
        env_kwargs = dict(spec.get("env_kwargs", {}))
    except (KeyError, TypeError, ValueError) as exc:
        raise CellsimError(f"checkpoint env_spec is incomplete: {exc}") from None
    pipettes = None
    if estimator is not None:
        from agents.dqn.tip_reader import pipettes_of

        pipettes = pipettes_of(env_kwargs)
    try:
        return DQNPolicy(
            net, obs_mode, stack, name, threads, epsilon, shape,
            env_options={"stroke_memory": True} if memory else {}, field_guard=field_guard,
            estimator=estimator, turn_threshold_deg=turn_threshold_deg,
            guard_margin_um=guard_margin_um, read_tip=read_tip, pipettes=pipettes,
        )  # fmt: skip
    except ValueError as exc:  # a bad field_guard or guard_margin_um
        raise CellsimError(str(exc)) from None
