import dataclasses

import pytest

from cellsim.errors import CellsimError
from cellsim.params import load_preset
from cellsim.sweep.backends import LocalBackend
from cellsim.sweep.cells import SweepTask, columns
from cellsim.sweep.runner import run_sweep
from cellsim.sweep.spec import build_cells, parse_params
from cellsim.sweep.store import SweepStore, read_table


def _sweep(texts=("youngs_modulus_pa=8000:12000:3", "mu_holding=0.04:0.065:3"), seed=3):
    preset = load_preset("porcine")
    axes = parse_params(list(texts), preset.params)
    task = SweepTask(
        metric="threshold",
        names=tuple(a.name for a in axes),
        base=preset.params,
        base_ranges=preset.ranges,
        angles_deg=(10.0, 60.0, 100.0, 170.0),
    )
    return task, build_cells(axes, seed=seed)


def _interrupt_after(n):
    seen = []

    def on_cell(cell, rows):
        seen.append(cell.index)
        if len(seen) == n:
            raise KeyboardInterrupt

    return on_cell


def _cells_in(path, task):
    return sorted(SweepStore(path, columns(task)).load())


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_resume_after_interruption_gives_the_uninterrupted_table(tmp_path, suffix):
    task, cells = _sweep()
    whole = tmp_path / f"whole{suffix}"
    run_sweep(task, cells, whole)
    part = tmp_path / f"part{suffix}"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(task, cells, part, on_cell=_interrupt_after(4))
    assert _cells_in(part, task) == [0, 1, 2, 3]
    result = run_sweep(task, cells, part)
    assert (result.cells_skipped, result.cells_run) == (4, len(cells) - 4)
    assert part.read_bytes() == whole.read_bytes()


def test_interrupting_a_pool_keeps_finished_cells_and_resume_completes(tmp_path):
    task, cells = _sweep(("youngs_modulus_pa=8000:12000:4", "mu_holding=0.04:0.065:4"))
    whole = tmp_path / "whole.csv"
    run_sweep(task, cells, whole)
    part = tmp_path / "part.csv"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(task, cells, part, backend=LocalBackend(2), on_cell=_interrupt_after(5))
    kept = _cells_in(part, task)
    assert len(kept) == 5
    result = run_sweep(task, cells, part, backend=LocalBackend(2))
    assert result.cells_skipped == 5
    assert part.read_bytes() == whole.read_bytes()


def test_a_cell_cut_short_is_run_again(tmp_path):
    task, cells = _sweep()
    whole = tmp_path / "whole.csv"
    run_sweep(task, cells, whole)
    part = tmp_path / "part.csv"
    lines = whole.read_text(encoding="utf-8").splitlines(keepends=True)
    # Header, the 4 rows of cell 0 and 2 of the 4 rows of cell 1.
    part.write_text("".join(lines[:7]), encoding="utf-8")
    result = run_sweep(task, cells, part)
    assert result.cells_skipped == 1
    assert part.read_bytes() == whole.read_bytes()


def test_finished_sweep_is_not_recomputed(tmp_path):
    task, cells = _sweep()
    out = tmp_path / "t.csv"
    run_sweep(task, cells, out)
    again = run_sweep(task, cells, out)
    assert again.cells_run == 0 and again.cells_skipped == len(cells)
    _, rows = read_table(out)
    assert len(rows) == len(cells) * len(task.angles_deg)


def test_resuming_into_a_table_of_another_sweep_is_refused(tmp_path):
    task, cells = _sweep()
    out = tmp_path / "t.csv"
    run_sweep(task, cells, out)
    other_task, other_cells = _sweep(seed=4)  # same values, other seeds
    with pytest.raises(CellsimError, match="holds another sweep: cell 0 has seed"):
        run_sweep(other_task, other_cells, out)
    moved_task, moved_cells = _sweep(("youngs_modulus_pa=9000:12000:3", "mu_holding=0.04:0.065:3"))
    with pytest.raises(CellsimError, match=r"cell 0 has youngs_modulus_pa=8000\.0"):
        run_sweep(moved_task, moved_cells, out)
    small_task, small_cells = _sweep(("youngs_modulus_pa=8000", "mu_holding=0.04"))
    with pytest.raises(CellsimError, match="has cell 1, which this sweep lacks"):
        run_sweep(small_task, small_cells, out)


def test_resuming_with_other_fixed_parameters_is_refused(tmp_path):
    task, cells = _sweep()
    out = tmp_path / "t.csv"
    run_sweep(task, cells, out)
    other = dataclasses.replace(task, base=task.base.replace(holding_inner_radius_um=10.0))
    assert other.base_id() != task.base_id()
    with pytest.raises(CellsimError, match="cell 0 has base_id="):
        run_sweep(other, cells, out)
    assert dataclasses.replace(task).base_id() == task.base_id()


def test_unwritable_output_is_a_one_line_error(tmp_path):
    task, cells = _sweep()
    (tmp_path / "dir.csv").mkdir()
    with pytest.raises(CellsimError, match="is a directory"):
        run_sweep(task, cells, tmp_path / "dir.csv")
    blocker = tmp_path / "file"
    blocker.write_text("x", encoding="utf-8")
    with pytest.raises(CellsimError, match="cannot write"):
        run_sweep(task, cells, blocker / "t.csv")
