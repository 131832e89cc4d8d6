"""The work of one sweep cell: evaluate a policy at the cell's parameters, or tabulate mechanics.

Two metrics:

* ``evaluate`` -- run ``episodes`` episodes of ``CellRotation-v0`` with the swept fields pinned at
  the cell's values (the other fields drawn from the preset's ranges, as in training, unless
  ``randomize_others`` is off) and report the ``cellsim evaluate`` metrics. Episode seeds come
  from the cell's seed, so a cell gives the same row wherever it runs.
* ``threshold`` -- no policy, no episodes: for every contact angle α the indentation depth at
  which the cell starts to rotate (Eq. 1-3 solved for d, :func:`cellsim.mechanics.
  rotation_threshold_depth`) and the minimum rotation force F_I.min (Eq. 3). ``inf`` marks a
  self-locking contact, where no indentation rotates the cell. This is the mechanics map of a
  species.

A :class:`SweepTask` holds what every cell shares (it is shipped to each worker once); a cell is
a :class:`cellsim.sweep.spec.Cell`. :func:`run_cell` turns one cell into its table rows.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cellsim import mechanics
from cellsim.errors import CellsimError
from cellsim.params import ParamRanges, SimParams
from cellsim.sweep.spec import Cell, cell_params, cell_ranges

__all__ = [
    "DEFAULT_ANGLES_DEG",
    "EVALUATE_COLUMNS",
    "METRICS",
    "THRESHOLD_COLUMNS",
    "SweepTask",
    "checkpoint_label",
    "columns",
    "evaluate_policy",
    "load_policy",
    "parse_angles",
    "run_cell",
    "validate_cells",
]

METRICS: tuple[str, ...] = ("evaluate", "threshold")
"""What a cell computes: policy metrics (``evaluate``) or the physics-only ``threshold`` map."""

EVALUATE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("policy", "str"),
    ("episodes", "int"),
    ("success_rate", "float"),
    ("success_ci95_lo", "float"),
    ("success_ci95_hi", "float"),
    ("out_of_sight_rate", "float"),
    ("mean_return", "float"),
    ("mean_steps", "float"),
    ("mean_total_force_n", "float"),
    ("mean_total_indentation_um", "float"),
)
"""Metric columns of an ``evaluate`` sweep (name, type), after the cell's parameters and seed.

The names are those of ``cellsim evaluate --json``; ``success_ci95`` [lo, hi] (the Wilson 95%
interval) is split in two columns. ``mean_total_force_n`` and ``mean_total_indentation_um`` are
over successful episodes and NaN when a cell has none."""

THRESHOLD_COLUMNS: tuple[tuple[str, str], ...] = (
    ("contact_angle_deg", "float"),
    ("threshold_depth_um", "float"),
    ("min_rotation_force_n", "float"),
)
"""Columns of a ``threshold`` sweep (one row per cell and contact angle), after the parameters.

``contact_angle_deg`` is the direction α of the contact normal (counter-clockwise from three
o'clock); ``threshold_depth_um`` the indentation that starts a rotation there and
``min_rotation_force_n`` F_I.min, both ``inf`` where the contact is self-locking."""

DEFAULT_ANGLES_DEG: tuple[float, ...] = tuple(float(a) for a in np.linspace(0.0, 180.0, 37))
"""Contact angles of a threshold sweep by default: 0° to 180° in 5° steps (the model is mirror
symmetric about the x axis, so negative angles repeat these)."""


@dataclass(frozen=True)
class SweepTask:
    """What every cell of a sweep shares.

    Attributes
    ----------
    metric : {"evaluate", "threshold"}
        What a cell computes.
    names : tuple of str
        The swept fields, in column order.
    base : SimParams
        The preset's nominal parameters (the non-swept fields of a threshold sweep).
    base_ranges : ParamRanges
        The preset's randomisation ranges (the non-swept fields of an evaluate sweep).
    policy : str
        ``expert``, ``noisy-expert``, ``random``, ... or, for a checkpoint, its label
        (file name and content hash) as written in the table.
    policy_bytes : bytes or None
        The checkpoint's content for a DQN policy; shipped to the workers with the task, so no
        shared filesystem is needed.
    episodes : int
        Episodes per cell (``evaluate``).
    randomize_others : bool
        Draw the non-swept fields from their ranges at each episode (``evaluate``); if False they
        stay at the preset's nominal values.
    angles_deg : tuple of float
        Contact angles of a ``threshold`` sweep [deg].
    """

    metric: str
    names: tuple[str, ...]
    base: SimParams = field(default_factory=SimParams)
    base_ranges: ParamRanges = field(default_factory=ParamRanges)
    policy: str = "expert"
    policy_bytes: bytes | None = field(default=None, repr=False)
    episodes: int = 20
    randomize_others: bool = True
    angles_deg: tuple[float, ...] = DEFAULT_ANGLES_DEG

    @property
    def preload(self) -> tuple[str, ...]:
        """Modules a pool worker imports first (for ``evaluate``: the env and the agents too)."""
        if self.metric == "evaluate":  # the env (gymnasium, OpenCV) and the policies
            return ("cellsim.sweep.cells", "cellsim.env", "agents.evaluate", "agents.expert")
        return ("cellsim.sweep.cells",)

    def run(self, cell: Cell) -> list[dict[str, Any]]:
        """The cell's rows (:func:`run_cell`); what a backend calls."""
        return run_cell(self, cell)

    def base_id(self) -> str:
        """Short hash of what the sweep holds fixed: the preset's values (and ranges, if drawn).

        Two tables with the same ``base_id`` swept over the same background; resuming a table
        with another ``base_id`` (another ``--preset`` or ``--nominal-others``) is refused.
        """
        return _base_id(self)

    def __post_init__(self) -> None:
        if self.metric not in METRICS:
            raise CellsimError(f"--metric {self.metric!r}: choose one of {', '.join(METRICS)}")
        if self.metric == "evaluate" and int(self.episodes) < 1:
            raise CellsimError(f"--episodes {self.episodes}: must be ≥ 1")
        if self.metric == "threshold" and not self.angles_deg:
            raise CellsimError("--angles-deg: give at least one contact angle")


def _base_id(task: SweepTask) -> str:
    fixed: dict[str, Any] = {"params": task.base.to_dict()}
    if task.metric == "evaluate":
        fixed["randomize_others"] = bool(task.randomize_others)
        if task.randomize_others:
            fixed["ranges"] = {k: list(v) for k, v in task.base_ranges.ranges.items()}
    text = json.dumps(fixed, sort_keys=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:12]


def columns(task: SweepTask) -> list[tuple[str, str]]:
    """The sweep table's columns (name, type ``int|float|str``), in order.

    ``cell`` (the cell's index), the swept fields, ``seed`` (the cell's seed), ``base_id``
    (:meth:`SweepTask.base_id`: which fixed parameters the other fields had), then the metric's
    columns (:data:`EVALUATE_COLUMNS` or :data:`THRESHOLD_COLUMNS`).
    """
    head = [("cell", "int"), *((n, "float") for n in task.names), ("seed", "int")]
    head.append(("base_id", "str"))
    tail = EVALUATE_COLUMNS if task.metric == "evaluate" else THRESHOLD_COLUMNS
    return [*head, *tail]


def parse_angles(text: str) -> tuple[float, ...]:
    """Parse ``--angles-deg``: ``LO:HI:N`` or ``a1,a2,...`` in degrees, each in [-180, 180].

    Raises
    ------
    CellsimError
        On bad syntax or an angle outside [-180, 180].
    """
    what = f"--angles-deg {text}"
    try:
        if ":" in text:
            lo, hi, n = text.split(":")
            count = int(n)
            if count < 1:
                raise CellsimError(f"{what}: N must be ≥ 1")
            angles = tuple(float(a) for a in np.linspace(float(lo), float(hi), count))
        else:
            angles = tuple(float(a) for a in text.split(","))
    except ValueError:
        raise CellsimError(f"{what}: expected LO:HI:N or a1,a2,... in degrees") from None
    bad = [a for a in angles if not (math.isfinite(a) and -180.0 <= a <= 180.0)]
    if bad:
        raise CellsimError(f"{what}: angle {bad[0]:g} is outside [-180, 180] degrees")
    return angles


def run_cell(task: SweepTask, cell: Cell) -> list[dict[str, Any]]:
    """Compute one cell's rows of the sweep table.

    Parameters
    ----------
    task : SweepTask
        What the sweep computes.
    cell : Cell
        The cell.

    Returns
    -------
    list of dict
        One row for ``evaluate``, one row per contact angle for ``threshold``; keys are
        :func:`columns`.
    """
    head: dict[str, Any] = {
        "cell": cell.index,
        **cell.values,
        "seed": cell.seed,
        "base_id": task.base_id(),
    }
    if task.metric == "threshold":
        return [{**head, **row} for row in _threshold_rows(task, cell)]
    return [{**head, **_evaluate_row(task, cell)}]


# ---------------------------------------------------------------------- threshold
def _threshold_rows(task: SweepTask, cell: Cell) -> list[dict[str, float]]:
    p = cell_params(cell, task.base)
    alpha_rad = np.radians(np.asarray(task.angles_deg, dtype=np.float64))
    common = dict(
        mu_holding=p.contact.mu_holding,
        mu_injection=p.contact.mu_injection,
        holding_force_n=p.holding_force_n,
    )
    f_min = np.atleast_1d(mechanics.min_rotation_force(alpha_rad, **common))
    depth_m = np.atleast_1d(
        mechanics.rotation_threshold_depth(
            alpha_rad,
            youngs_modulus_pa=p.cell.youngs_modulus_pa,
            half_apex_rad=p.pipettes.half_apex_rad,
            poisson_ratio=p.cell.poisson_ratio,
            **common,
        )
    )
    return [
        {
            "contact_angle_deg": float(a),
            "threshold_depth_um": float(d) * 1e6,
            "min_rotation_force_n": float(f),
        }
        for a, d, f in zip(task.angles_deg, depth_m, f_min, strict=True)
    ]


# ---------------------------------------------------------------------- evaluate
_POLICY_CACHE: dict[str, Any] = {}
"""Policies already built in this worker process, by name or checkpoint hash."""


def load_policy(spec: str, checkpoint: bytes | None = None) -> Any:
    """Build a policy once per process (``agents.policies.make_policy`` or a DQN checkpoint).

    Parameters
    ----------
    spec : str
        Policy name (``expert``, ``noisy-expert``, ``random``, ...) or a checkpoint label.
    checkpoint : bytes, optional
        A DQN checkpoint's content; when given, ``spec`` is only its label.

    Returns
    -------
    agents.policies.Policy
    """
    key = spec if checkpoint is None else "sha256:" + hashlib.sha256(checkpoint).hexdigest()
    if key not in _POLICY_CACHE:
        if checkpoint is not None:
            from agents.dqn import load_policy as load_dqn

            _POLICY_CACHE[key] = load_dqn(checkpoint)
        else:
            from agents.policies import make_policy

            _POLICY_CACHE[key] = make_policy(spec)
    return _POLICY_CACHE[key]


def _env_kwargs(task: SweepTask, cell: Cell) -> dict[str, Any]:
    if task.randomize_others:
        ranges = cell_ranges(cell, task.base_ranges, task.base)
    else:  # only the swept fields, pinned; everything else at the preset's nominal values
        ranges = ParamRanges(
            ranges={k: (v, v) for k, v in cell.values.items()}, base=cell_params(cell, task.base)
        )
    return {"ranges": ranges}


def evaluate_policy(
    policy: Any, episodes: int, seed: int, env_kwargs: Mapping[str, Any]
) -> Mapping[str, Any]:
    """Evaluate a policy for one cell: the only place the sweep calls into ``agents``.

    Parameters
    ----------
    policy : agents.policies.Policy
        The policy.
    episodes : int
        Number of episodes.
    seed : int
        The cell's seed; episode seeds derive from it (``agents.evaluate.episode_seeds``).
    env_kwargs : mapping
        Arguments of the env (the cell's ``ranges``).

    Returns
    -------
    mapping
        ``cellsim evaluate --json``'s keys (``success_rate``, ``success_ci95``, ...).
    """
    from agents.evaluate import evaluate

    report = evaluate(policy, episodes=episodes, seed=seed, workers=1, env_kwargs=dict(env_kwargs))
    return report.summary()


def _evaluate_row(task: SweepTask, cell: Cell) -> dict[str, Any]:
    policy = load_policy(task.policy, task.policy_bytes)
    summary = evaluate_policy(policy, task.episodes, cell.seed, _env_kwargs(task, cell))
    lo, hi = summary["success_ci95"]
    return {
        "policy": task.policy,
        "episodes": int(summary["episodes"]),
        "success_rate": float(summary["success_rate"]),
        "success_ci95_lo": float(lo),
        "success_ci95_hi": float(hi),
        **{
            k: _float(summary[k])
            for k, _ in EVALUATE_COLUMNS
            if k not in ("policy", "episodes", "success_rate", "success_ci95_lo", "success_ci95_hi")
        },
    }


def _float(value: Any) -> float:
    return float("nan") if value is None else float(value)


def checkpoint_label(name: str, content: bytes) -> str:
    """Label of a checkpoint in the table: file name and the start of its SHA-256."""
    return f"{name}@{hashlib.sha256(content).hexdigest()[:12]}"


def validate_cells(task: SweepTask, cells: Sequence[Cell]) -> None:
    """Check every cell's parameters before anything runs.

    Raises
    ------
    ValueError
        Naming the first cell whose combination of values is not physical.
    """
    for cell in cells:
        if task.metric == "evaluate":
            _env_kwargs(task, cell)
        else:
            cell_params(cell, task.base)
