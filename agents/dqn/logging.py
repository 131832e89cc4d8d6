"""Training metrics: CSV files in the run directory and, optionally, TensorBoard.

``DIR/episodes.csv``: one row per step 2 episode — ``episode``, ``env_step``, ``update``,
``return``, ``success``, ``out_of_sight``, ``total_force_n``, ``total_indentation_um`` (sums
over the episode's steps of ``info["force_n"]`` and ``info["indentation_um"]``), ``steps``,
``epsilon``, ``wall_s``.

``DIR/losses.csv``: one row every ``log_interval`` updates — ``phase``, ``update``, ``loss``,
``td_loss``, ``margin_loss``, ``q_mean``, ``grad_norm`` (means over the interval), ``epsilon``,
``env_steps``, ``updates_per_s``, ``env_steps_per_s``, ``wall_s``.

``DIR/evaluations.csv`` (when ``eval_interval_episodes`` > 0): one row per greedy evaluation
on the held-out episodes — ``episode``, ``update``, ``success`` (rate), ``return`` (mean),
``best`` (1 when this network became ``best.pt``), ``wall_s``.

With TensorBoard (``pip install 'cellsim[tensorboard]'``) the same values go to ``DIR/tb`` under
CleanRL-style names (``charts/episodic_return``, ``losses/td_loss``, ...). On ``--resume`` the
rows written after the last checkpoint are dropped, so each episode appears once.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cellsim.errors import require
from cellsim.fileio import atomic_write_text

__all__ = ["EPISODE_FIELDS", "EVAL_FIELDS", "LOSS_FIELDS", "MetricsLogger", "read_csv"]

EPISODE_FIELDS: tuple[str, ...] = (
    "episode",
    "env_step",
    "update",
    "return",
    "success",
    "out_of_sight",
    "total_force_n",
    "total_indentation_um",
    "steps",
    "epsilon",
    "wall_s",
    "seed",
)
"""Columns of ``episodes.csv`` (``seed``: ``env.reset(seed=...)`` of the episode replays its
scene — cell, mechanics and start)."""

LOSS_FIELDS: tuple[str, ...] = (
    "phase",
    "update",
    "loss",
    "td_loss",
    "margin_loss",
    "q_mean",
    "grad_norm",
    "epsilon",
    "env_steps",
    "updates_per_s",
    "env_steps_per_s",
    "wall_s",
)
"""Columns of ``losses.csv``."""

EVAL_FIELDS: tuple[str, ...] = (
    "episode",
    "update",
    "success",
    "return",
    "best",
    "wall_s",
    "total_force_n",
    "force_multiplier",
)
"""Columns of ``evaluations.csv`` (``total_force_n``: the mean over the evaluation's successful
episodes; ``force_multiplier``: the force budget's multiplier after it, 0 without a budget)."""

_TB_EPISODE = {
    "return": "charts/episodic_return",
    "success": "charts/success",
    "out_of_sight": "charts/out_of_sight",
    "total_force_n": "charts/total_force_n",
    "total_indentation_um": "charts/total_indentation_um",
    "steps": "charts/episodic_length",
    "epsilon": "charts/epsilon",
}
_TB_LOSS = {
    "loss": "losses/loss",
    "td_loss": "losses/td_loss",
    "margin_loss": "losses/margin_loss",
    "q_mean": "losses/q_values",
    "grad_norm": "losses/grad_norm",
    "updates_per_s": "charts/updates_per_s",
    "env_steps_per_s": "charts/SPS",
}
_TB_EVAL = {"success": "eval/success", "return": "eval/mean_return"}


def read_csv(path: str | Path) -> list[dict[str, str]]:
    """Rows of a metrics CSV as dicts of strings (an unfinished last line is skipped)."""
    p = Path(path)
    if not p.is_file():
        return []
    text = p.read_text(encoding="utf-8")
    if text and not text.endswith("\n"):  # a crash in the middle of a row
        text = text[: text.rfind("\n") + 1]
    return list(csv.DictReader(io.StringIO(text)))


def _fmt(value: Any) -> str:
    if isinstance(value, bool):
        return str(int(value))
    if isinstance(value, float | np.floating):
        return repr(float(value)) if math.isfinite(value) else str(float(value))
    if isinstance(value, np.integer):
        return str(int(value))
    return str(value)


class MetricsLogger:
    """Append-only CSV metrics (and TensorBoard scalars) of one training run.

    Parameters
    ----------
    out_dir : path
        Run directory.
    tensorboard : bool, default False
        Also write TensorBoard event files under ``out_dir/tb`` (needs the extra).
    resume_episodes, resume_updates : int, optional
        On resume: keep only the rows up to this episode / update (the checkpoint's counters).
    """

    def __init__(
        self,
        out_dir: str | Path,
        tensorboard: bool = False,
        resume_episodes: int | None = None,
        resume_updates: int | None = None,
    ) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._files = {}
        self._writers = {}
        for name, cols, key, keep in (
            ("episodes", EPISODE_FIELDS, "episode", resume_episodes),
            ("losses", LOSS_FIELDS, "update", resume_updates),
            ("evaluations", EVAL_FIELDS, "episode", resume_episodes),
        ):
            path = self.dir / f"{name}.csv"
            if keep is None or not path.is_file():
                atomic_write_text(path, ",".join(cols) + "\n")
            else:
                rows = [r for r in read_csv(path) if _int(r.get(key)) <= keep]
                buf = io.StringIO()
                w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
                w.writeheader()
                w.writerows(rows)
                atomic_write_text(path, buf.getvalue())
            fh = open(path, "a", encoding="utf-8", newline="")  # noqa: SIM115 (kept open)
            self._files[name] = fh
            self._writers[name] = csv.DictWriter(
                fh, fieldnames=cols, extrasaction="ignore", lineterminator="\n"
            )
        self._tb = None
        if tensorboard:
            tb = require("torch.utils.tensorboard", "tensorboard")
            purge = resume_updates if resume_updates is not None else None
            self._tb = tb.SummaryWriter(str(self.dir / "tb"), purge_step=purge)

    def episode(self, row: Mapping[str, Any]) -> None:
        """Log one finished episode (keys: :data:`EPISODE_FIELDS`)."""
        self._writers["episodes"].writerow({k: _fmt(v) for k, v in row.items()})
        if self._tb is not None:
            for key, tag in _TB_EPISODE.items():
                self._tb.add_scalar(tag, float(row[key]), int(row["env_step"]))

    def losses(self, row: Mapping[str, Any]) -> None:
        """Log the means of one logging interval (keys: :data:`LOSS_FIELDS`)."""
        self._writers["losses"].writerow({k: _fmt(v) for k, v in row.items()})
        if self._tb is not None:
            for key, tag in _TB_LOSS.items():
                self._tb.add_scalar(tag, float(row[key]), int(row["update"]))

    def evaluation(self, row: Mapping[str, Any]) -> None:
        """Log one greedy evaluation (keys: :data:`EVAL_FIELDS`)."""
        self._writers["evaluations"].writerow({k: _fmt(v) for k, v in row.items()})
        if self._tb is not None:
            for key, tag in _TB_EVAL.items():
                self._tb.add_scalar(tag, float(row[key]), int(row["update"]))

    def flush(self) -> None:
        """Push buffered rows to disk (called at every checkpoint)."""
        for fh in self._files.values():
            fh.flush()
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        """Flush and close the files."""
        self.flush()
        for fh in self._files.values():
            fh.close()
        if self._tb is not None:
            self._tb.close()


def _int(value: str | None) -> int:
    try:
        return int(float(value))  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return 1 << 62  # unparsable rows are dropped on resume
