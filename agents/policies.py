"""The policy interface shared by scripted policies, human teleoperation and trained DQN agents.

A policy is any object with ``name``, ``obs_mode``, ``stack``, ``reset(rng)`` and
``act(obs, env)`` (:class:`Policy`). :func:`make_policy` builds one from a short name or from the
path of a DQN checkpoint, so that ``cellsim evaluate``, ``cellsim demos`` and the sweep tool treat
every controller alike.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from cellsim.errors import CellsimError

__all__ = [
    "POLICY_NAMES",
    "PRETRAINED",
    "Policy",
    "RandomPolicy",
    "make_policy",
    "pretrained_path",
    "resolve_policy_spec",
]

POLICY_NAMES: tuple[str, ...] = ("expert", "probing-expert", "noisy-expert", "naive", "random")
"""Built-in policies accepted by :func:`make_policy` (besides ``PATH.pt`` checkpoints)."""


@runtime_checkable
class Policy(Protocol):
    """What ``evaluate``, ``demos`` and the sweep need from a controller.

    Attributes
    ----------
    name : str
        Shown in reports.
    obs_mode : str
        ``"pixels"`` or ``"state"``: the observation the env must produce for it.
    stack : int
        Observations stacked by :func:`cellsim.make_env` for it (1 for policies that read the
        world).

    A policy may also have ``env_options``, a mapping of further arguments the env must be made
    with (a DQN trained with the stroke memory: ``{"stroke_memory": True}``).
    """

    name: str
    obs_mode: str
    stack: int

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; ``rng`` is the policy's only source of randomness."""

    def act(self, obs: np.ndarray, env: Any) -> int:
        """Choose one of the five actions; ``env`` is the *unwrapped* env (true state)."""


class RandomPolicy:
    """Uniformly random actions, the paper's "random performance level"."""

    name = "random"
    obs_mode = "state"
    stack = 1

    def __init__(self) -> None:
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Start an episode; actions are drawn from ``rng``."""
        self._rng = rng

    def act(self, obs: np.ndarray, env: Any) -> int:
        """A uniformly random action in 0-4."""
        return int(self._rng.integers(5))


RUN_CHECKPOINT = "best.pt"
"""The checkpoint of a ``cellsim train`` run directory that a policy spec naming the directory
means (the best evaluation so far)."""


PRETRAINED: dict[str, str] = {"state": "state.pt", "pixels": "pixels.pt"}
"""The agents shipped with the package (``pretrained:NAME``): name → file in
``agents/pretrained/``, whose ``README.md`` is their model card."""


def pretrained_path(name: str) -> Path:
    """The checkpoint of the shipped agent ``name`` (a key of :data:`PRETRAINED`).

    Raises
    ------
    CellsimError
        For a name that is not shipped, or a package installed without its agents (one line).
    """
    if name not in PRETRAINED:
        raise CellsimError(
            f"no pretrained agent {name!r}: this version ships {', '.join(PRETRAINED)}"
            " (train another with `cellsim train`)"
        )
    path = Path(__file__).resolve().parent / "pretrained" / PRETRAINED[name]
    if not path.is_file():
        raise CellsimError(f"pretrained agent {name!r}: {path} is missing from this install")
    return path


def resolve_policy_spec(spec: str) -> str:
    """The policy spec with a shipped agent or a training run directory replaced by its file.

    Parameters
    ----------
    spec : str
        A built-in name, ``pretrained:NAME`` (:data:`PRETRAINED`), a checkpoint ``PATH.pt`` or a
        ``cellsim train`` run directory.

    Returns
    -------
    str
        ``spec`` itself, the shipped checkpoint's path, or ``RUN_DIR/best.pt`` (the path as
        given, joined) for a run directory.

    Raises
    ------
    CellsimError
        For an unknown pretrained agent or a directory without ``best.pt``.
    """
    spec = str(spec)
    if spec.startswith("pretrained:"):
        return str(pretrained_path(spec.removeprefix("pretrained:")))
    if spec in POLICY_NAMES or not Path(spec).is_dir():
        return spec
    best = Path(spec) / RUN_CHECKPOINT
    if not best.is_file():
        raise CellsimError(
            f"policy {spec!r} is a directory without {RUN_CHECKPOINT}: give a checkpoint"
            " PATH.pt or a `cellsim train` run directory"
        )
    return str(best)


def make_policy(spec: str, **options: Any) -> Policy:
    """Build a policy from its name or a DQN checkpoint path.

    Parameters
    ----------
    spec : str
        ``"expert"``, ``"noisy-expert"``, ``"naive"``, ``"random"``, a shipped agent
        ``"pretrained:state"`` or ``"pretrained:pixels"``, the path of a trained DQN checkpoint
        ``*.pt`` (loaded by ``agents.dqn.load_policy``) or a ``cellsim train`` run directory (its
        ``best.pt``, :func:`resolve_policy_spec`).
    **options
        Keyword arguments of the policy's class, e.g. ``action_noise=0.1`` for
        ``noisy-expert`` (:class:`agents.expert.NoisyExpertPolicy`).

    Returns
    -------
    Policy

    Raises
    ------
    CellsimError
        For an unknown name, a bad option, or a missing or unloadable checkpoint (one line).
    """
    from agents.expert import ExpertPolicy, NaivePolicy, NoisyExpertPolicy, ProbingExpertPolicy

    builders: dict[str, Any] = {
        "expert": ExpertPolicy,
        "probing-expert": ProbingExpertPolicy,
        "noisy-expert": NoisyExpertPolicy,
        "naive": NaivePolicy,
        "random": RandomPolicy,
    }
    given, spec = str(spec), resolve_policy_spec(spec)
    if spec in builders:
        try:
            return builders[spec](**options)
        except TypeError as exc:
            raise CellsimError(f"policy {spec!r}: {exc}") from None
        except ValueError as exc:
            raise CellsimError(f"policy {spec!r}: {exc}") from None
    if spec.endswith(".pt"):
        policy = _load_checkpoint_policy(spec, options)
        if given.startswith("pretrained:"):
            policy.name = given  # reports name the shipped agent, not its install path
        return policy
    raise CellsimError(
        f"unknown policy {spec!r}: expected one of {', '.join(POLICY_NAMES)},"
        f" {', '.join('pretrained:' + k for k in PRETRAINED)}, a checkpoint PATH.pt or a run"
        " directory"
    )


def _load_checkpoint_policy(spec: str, options: dict[str, Any]) -> Policy:
    path = Path(spec)
    if not path.is_file():
        raise CellsimError(f"policy checkpoint {spec!r} does not exist")
    try:
        try:
            from agents.dqn import load_policy
        except ImportError:
            from agents.dqn.checkpoint import load_policy
    except ImportError as exc:
        raise CellsimError(
            f"cannot load {spec!r}: the DQN agent (agents.dqn) is not available ({exc})"
        ) from None
    try:
        policy = load_policy(path, **options)
    except CellsimError as exc:
        raise CellsimError(f"policy checkpoint {spec!r}: {exc}") from None
    except Exception as exc:  # a corrupt file can fail anywhere inside torch.load
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CellsimError(f"policy checkpoint {spec!r} cannot be loaded: {first}") from None
    policy.name = f"dqn:{spec}"  # the path as given: two runs' best.pt stay apart in reports
    return policy
