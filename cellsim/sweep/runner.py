"""Run a sweep: resume from the table on disk, run the missing cells, keep every finished one.

:func:`run_sweep` is what ``cellsim sweep`` calls; it can be used from a script or notebook::

    from cellsim.params import load_preset
    from cellsim.sweep import SweepTask, build_cells, parse_params, run_sweep

    preset = load_preset("porcine")
    axes = parse_params(["youngs_modulus_pa=8000:12000:3", "mu_holding=0.04:0.065:3"],
                        preset.params)
    task = SweepTask(metric="threshold", names=tuple(a.name for a in axes), base=preset.params,
                     base_ranges=preset.ranges)
    result = run_sweep(task, build_cells(axes, seed=0), "mechanics.csv")
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cellsim.errors import CellsimError
from cellsim.sweep.backends import LocalBackend, RayBackend
from cellsim.sweep.cells import SweepTask, columns, validate_cells
from cellsim.sweep.spec import Cell
from cellsim.sweep.store import SweepStore, same_value

__all__ = ["SweepResult", "check_resume", "run_sweep", "summary_table"]


@dataclass(frozen=True)
class SweepResult:
    """Outcome of :func:`run_sweep`.

    Attributes
    ----------
    path : pathlib.Path
        The table.
    columns : list of str
        Its column names.
    rows : list of dict
        Every row, sorted by cell.
    cells_total : int
        Cells of the sweep.
    cells_run : int
        Cells computed by this call.
    cells_skipped : int
        Cells already in the table (resumed).
    elapsed_s : float
        Wall time of this call [s].
    """

    path: Path
    columns: list[str]
    rows: list[dict[str, Any]]
    cells_total: int
    cells_run: int
    cells_skipped: int
    elapsed_s: float


def _expected_rows(task: SweepTask) -> int:
    return len(task.angles_deg) if task.metric == "threshold" else 1


def check_resume(
    task: SweepTask, cells: Sequence[Cell], found: dict[int, list[dict[str, Any]]], path: Path
) -> tuple[set[int], set[int]]:
    """Match the rows found in an existing table against the sweep.

    Parameters
    ----------
    task : SweepTask
        The sweep being run.
    cells : sequence of Cell
        Its cells.
    found : dict of int to list of dict
        Rows already in the table, by cell (:meth:`SweepStore.load`).
    path : pathlib.Path
        The table (for messages).

    Returns
    -------
    done : set of int
        Cells whose rows are complete and match: they are skipped.
    incomplete : set of int
        Cells with some but not all of their rows (cut short): they are run again.

    Raises
    ------
    CellsimError
        If the table holds rows of another sweep (other values, seed, fixed parameters, policy,
        episodes or contact angles for the same cell index), so resuming would mix two sweeps.
    """
    by_index = {c.index: c for c in cells}
    done: set[int] = set()
    incomplete: set[int] = set()
    hint = "choose another --out, or delete the file to start over"
    for index, rows in found.items():
        cell = by_index.get(index)
        if cell is None:
            raise CellsimError(f"{str(path)!r} has cell {index}, which this sweep lacks; {hint}")
        want: dict[str, Any] = {**cell.values, "seed": cell.seed, "base_id": task.base_id()}
        if task.metric == "evaluate":
            want.update(policy=task.policy, episodes=int(task.episodes))
        for row in rows:
            for key, value in want.items():
                if not same_value(row[key], value):
                    raise CellsimError(
                        f"{str(path)!r} holds another sweep: cell {index} has {key}={row[key]!r},"
                        f" this sweep {value!r}; {hint}"
                    )
        if task.metric == "threshold":
            angles = [float(r["contact_angle_deg"]) for r in rows]
            if angles != list(task.angles_deg)[: len(angles)]:
                raise CellsimError(
                    f"{str(path)!r} holds another sweep: cell {index} has other contact angles"
                    f" (--angles-deg); {hint}"
                )
        if len(rows) == _expected_rows(task):
            done.add(index)
        else:
            incomplete.add(index)
    return done, incomplete


def run_sweep(
    task: SweepTask,
    cells: Sequence[Cell],
    out: str | os.PathLike[str],
    backend: LocalBackend | RayBackend | None = None,
    progress: bool = False,
    on_cell: Callable[[Cell, list[dict[str, Any]]], None] | None = None,
) -> SweepResult:
    """Run the cells not yet in ``out`` and write their rows as they finish.

    Every cell is validated before anything runs. Rerunning the same sweep with the same ``out``
    skips the cells already written; an interruption (Ctrl-C, a killed worker) loses at most the
    cells in flight. When all cells are done the table is rewritten sorted by cell.

    Parameters
    ----------
    task : SweepTask
        What each cell computes.
    cells : sequence of Cell
        The sweep's cells (:func:`cellsim.sweep.spec.build_cells`).
    out : path-like
        ``FILE.csv`` or ``FILE.parquet``.
    backend : LocalBackend or RayBackend, optional
        Where cells run (default: this process).
    progress : bool, default False
        Show a progress bar over cells with an ETA (tqdm, on stderr).
    on_cell : callable, optional
        Called with ``(cell, rows)`` after each finished cell is written.

    Returns
    -------
    SweepResult

    Raises
    ------
    CellsimError
        On a table of another sweep, an unwritable ``out``, or a failed cell.
    ValueError
        If a cell's parameters are not physical.
    """
    t0 = time.perf_counter()
    store, done = _open_store(task, cells, Path(out))
    todo = [c for c in cells if c.index not in done]
    backend = backend if backend is not None else LocalBackend(1)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(cells), initial=len(done), unit="cell", desc="sweep", leave=False)
    ran = _run_cells(task, todo, backend, store, bar, on_cell)
    rows = store.finish()
    return SweepResult(
        path=store.path,
        columns=store.names,
        rows=rows,
        cells_total=len(cells),
        cells_run=ran,
        cells_skipped=len(done),
        elapsed_s=time.perf_counter() - t0,
    )


def _open_store(task: SweepTask, cells: Sequence[Cell], path: Path) -> tuple[SweepStore, set[int]]:
    """Validate the sweep, open its table for writing and find the cells already done.

    Returns
    -------
    store : SweepStore
        Started: incomplete cells dropped, ready for new rows.
    done : set of int
        Indices of the cells the table already holds in full.
    """
    if not cells:
        raise CellsimError("the sweep has no cells")
    validate_cells(task, cells)
    if path.is_dir():
        raise CellsimError(f"--out {str(path)!r} is a directory; give a .csv or .parquet file")
    store = SweepStore(path, columns(task))
    done, incomplete = check_resume(task, cells, store.load(), path)
    store.drop_cells(incomplete)
    try:
        store.start()
    except OSError as exc:
        raise CellsimError(f"cannot write {str(path)!r}: {exc.strerror or exc}") from None
    return store, done


def _run_cells(
    task: SweepTask,
    todo: Sequence[Cell],
    backend: LocalBackend | RayBackend,
    store: SweepStore,
    bar: Any,
    on_cell: Callable[[Cell, list[dict[str, Any]]], None] | None,
) -> int:
    """Run ``todo`` on ``backend``, writing each cell's rows as it finishes; the cells run.

    On any exit (Ctrl-C included) the workers are stopped and the rows written so far flushed.
    """
    results = backend.run(task, todo)
    ran = 0
    try:
        for cell, rows in results:
            store.add_cell(rows)
            ran += 1
            if bar is not None:
                bar.update(1)
            if on_cell is not None:
                on_cell(cell, rows)
    finally:
        results.close()  # stop the workers now if we are leaving early
        if bar is not None:
            bar.close()
        store.flush()
    return ran


def summary_table(result: SweepResult, names: Sequence[str], metric: str, limit: int = 40) -> str:
    """A markdown table of the sweep for the terminal (at most ``limit`` rows shown).

    Parameters
    ----------
    result : SweepResult
        The finished sweep.
    names : sequence of str
        The swept fields.
    metric : {"evaluate", "threshold"}
        The sweep's metric (which columns to show).
    limit : int, default 40
        Rows shown; the rest are counted in a last line.

    Returns
    -------
    str
    """
    rows = result.rows
    if metric == "evaluate":
        cols = [*names, "success_rate", "success_ci95_lo", "success_ci95_hi", "mean_steps"]
        cols += ["out_of_sight_rate", "mean_return"]
        shown = rows
    else:
        # One line per cell: the easiest contact angle and its threshold depth.
        cols = [*names, "best_contact_angle_deg", "min_threshold_depth_um", "locked_angles"]
        shown = []
        by_cell: dict[int, list[dict[str, Any]]] = {}
        for r in rows:
            by_cell.setdefault(int(r["cell"]), []).append(r)
        for group in by_cell.values():
            best = min(group, key=lambda r: r["threshold_depth_um"])
            locked = sum(1 for r in group if not math.isfinite(r["threshold_depth_um"]))
            shown.append(
                {
                    **{n: best[n] for n in names},
                    "best_contact_angle_deg": best["contact_angle_deg"],
                    "min_threshold_depth_um": best["threshold_depth_um"],
                    "locked_angles": f"{locked}/{len(group)}",
                }
            )
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in shown[:limit]:
        lines.append("| " + " | ".join(_fmt(r[c]) for c in cols) + " |")
    if len(shown) > limit:
        lines.append(f"... {len(shown) - limit} more cells in {result.path}")
    return "\n".join(lines)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.5g}"
    return str(value)
