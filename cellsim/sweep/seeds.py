"""Many training seeds of one configuration, on this machine or a Ray cluster, and their report.

A DQN result is a distribution over training seeds, not one run. :class:`SeedsTask` trains one
seed (:func:`agents.dqn.train.train` into ``OUT/seed-S``) and evaluates its ``best.pt`` on the
same held-out episodes as every other seed; it runs on the sweep backends
(:mod:`cellsim.sweep.backends`: a process pool or Ray tasks), each seed one cell.
:func:`seed_report` aggregates the per-seed numbers the way deep-RL results are reported
(Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"): the mean and the
interquartile mean (IQM: the mean of the middle half of the seeds) with 95 % percentile-bootstrap
intervals over seeds, for the success rate, the out-of-sight rate and the mean total force.

On a cluster the run folders are written where each seed ran: give an ``out_root`` that every
node sees (a shared filesystem) to keep them together; the report comes back either way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cellsim.sweep.spec import Cell

__all__ = ["REPORT_METRICS", "SeedsTask", "parse_seeds", "seed_report"]

REPORT_METRICS: tuple[str, ...] = ("success_rate", "out_of_sight_rate", "mean_total_force_n")
"""The per-seed evaluation numbers that :func:`seed_report` aggregates."""

BOOTSTRAP_SAMPLES = 10_000
"""Resamples of the seeds for each bootstrap interval."""


def parse_seeds(text: str) -> tuple[int, ...]:
    """Training seeds from ``A:B`` (A, A + 1, ..., B − 1, as Python's range) or ``A,B,C``.

    Raises
    ------
    ValueError
        For anything else, negative seeds, repeats or an empty range (one line).
    """
    try:
        if ":" in text:
            lo, hi = (int(v) for v in text.split(":"))
            seeds = tuple(range(lo, hi))
        else:
            seeds = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"--seeds {text!r}: expected A:B or A,B,C with integers") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds {text!r}: need at least one seed, all ≥ 0 and distinct")
    return seeds


@dataclass(frozen=True)
class SeedsTask:
    """One training configuration, trained and evaluated once per seed (a sweep task).

    Attributes
    ----------
    config : agents.dqn.config.TrainConfig
        The configuration; each cell replaces its ``seed``.
    out_root : str
        Folder of the runs: seed S trains into ``out_root/seed-S``.
    demos : str or None
        Demonstrations file of the variants that use prior knowledge.
    eval_episodes : int
        Greedy evaluation episodes of each seed's ``best.pt``.
    eval_seed : int
        Evaluation seed, the same for every training seed (use one never tuned on).
    max_minutes : float or None
        Optional wall-clock cap of each run [min] (budgets are in steps and updates).
    """

    config: Any
    out_root: str
    demos: str | None
    eval_episodes: int
    eval_seed: int
    max_minutes: float | None = None

    @property
    def preload(self) -> tuple[str, ...]:
        """Modules a process-pool worker imports before its first seed."""
        return ("cellsim.sweep.seeds", "agents.dqn.train", "agents.evaluate")

    def run(self, cell: Cell) -> list[dict[str, Any]]:
        """Train seed ``cell.seed`` (resuming its run if one is there), evaluate ``best.pt``."""
        import torch

        from agents.dqn.train import train
        from agents.evaluate import evaluate

        torch.set_num_threads(1)  # one core per seed: the backend runs seeds side by side
        out = Path(self.out_root) / f"seed-{cell.seed}"
        result = train(
            self.config.replace(seed=cell.seed),
            out,
            demos=self.demos,
            resume=(out / "model.pt").is_file(),  # a rerun goes on where an interrupted one was
            max_minutes=self.max_minutes,
        )
        summary = evaluate(str(result.policy_path), self.eval_episodes, self.eval_seed).summary()
        counters = result.summary.get("counters", {})
        return [
            {
                "cell": cell.index,
                "seed": cell.seed,
                "run": str(out),
                "updates": int(counters.get("updates", 0)),
                "env_steps": int(counters.get("env_steps", 0)),
                **{k: _number(summary[k]) for k in REPORT_METRICS},
            }
        ]


def _number(value: Any) -> float | None:
    """A metric as a float; None stays None (the force of a seed without a success)."""
    return None if value is None else float(value)


def _iqm(values: np.ndarray) -> np.ndarray:
    """Interquartile mean along the last axis: the mean of the middle 50 % (trimmed 25 %)."""
    n = values.shape[-1]
    cut = math.floor(0.25 * n)
    ordered = np.sort(values, axis=-1)
    return ordered[..., cut : n - cut].mean(axis=-1)


def seed_report(
    rows: Sequence[dict[str, Any]], rng: np.random.Generator, samples: int = BOOTSTRAP_SAMPLES
) -> dict[str, Any]:
    """Aggregate per-seed rows: mean and IQM with 95 % bootstrap intervals, per metric.

    Parameters
    ----------
    rows : sequence of dict
        One row per seed with the keys of :data:`REPORT_METRICS`.
    rng : numpy.random.Generator
        Draws the bootstrap resamples of the seeds.
    samples : int, default 10000
        Bootstrap resamples.

    Returns
    -------
    dict
        ``seeds`` (the rows, by seed) and, for each metric, ``mean``, ``mean_ci95``, ``iqm``
        and ``iqm_ci95``; with one seed the intervals are that seed's value.
    """
    ordered = sorted(rows, key=lambda r: r["seed"])
    report: dict[str, Any] = {"seeds": ordered}
    for key in REPORT_METRICS:
        report[key] = _aggregate([r[key] for r in ordered if r[key] is not None], rng, samples)
    return report


def _aggregate(values: Sequence[float], rng: np.random.Generator, samples: int) -> dict[str, Any]:
    """Mean and IQM of the seeds that have the metric, each with its 95 % bootstrap interval.

    ``seeds`` says how many that is; with none (no seed had a success to measure a force on)
    every statistic is None.
    """
    if not values:
        return {"seeds": 0, "mean": None, "mean_ci95": None, "iqm": None, "iqm_ci95": None}
    x = np.asarray(values, dtype=float)
    boot = x[rng.integers(0, len(x), size=(samples, len(x)))]
    return {
        "seeds": len(x),
        "mean": float(x.mean()),
        "mean_ci95": [float(v) for v in np.percentile(boot.mean(axis=1), [2.5, 97.5])],
        "iqm": float(_iqm(x)),
        "iqm_ci95": [float(v) for v in np.percentile(_iqm(boot), [2.5, 97.5])],
    }


def report_table(report: dict[str, Any]) -> str:
    """The report as a Markdown table: one line per seed, then mean and IQM with intervals."""
    head = "| seed | success | out of sight | mean total force [µN] | updates |"
    lines = [head, "|---:|---:|---:|---:|---:|"]
    for r in report["seeds"]:
        win, lost = 100 * r["success_rate"], 100 * r["out_of_sight_rate"]
        force = "–" if r["mean_total_force_n"] is None else f"{1e6 * r['mean_total_force_n']:.1f}"
        lines.append(f"| {r['seed']} | {win:.1f} % | {lost:.1f} % | {force} | {r['updates']:,} |")
    for stat in ("mean", "iqm"):
        cells = []
        for key, scale, unit in zip(REPORT_METRICS, (100, 100, 1e6), (" %", " %", ""), strict=True):
            m = report[key]
            if m[stat] is None:
                cells.append("–")
                continue
            lo, hi = (scale * v for v in m[f"{stat}_ci95"])
            cells.append(f"{scale * m[stat]:.1f}{unit} [{lo:.1f}, {hi:.1f}]")
        lines.append(f"| {stat.upper() if stat == 'iqm' else stat} | {' | '.join(cells)} | |")
    return "\n".join(lines)
