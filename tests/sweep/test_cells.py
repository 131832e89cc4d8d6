import math

import numpy as np
import pytest

from cellsim import mechanics
from cellsim.errors import CellsimError
from cellsim.params import load_preset
from cellsim.sweep.cells import SweepTask, columns, parse_angles, run_cell
from cellsim.sweep.spec import build_cells, parse_params


def _threshold_task(axes, angles=(0.0, 10.0, 45.0, 90.0, 120.0, 180.0)):
    preset = load_preset("porcine")
    return SweepTask(
        metric="threshold",
        names=tuple(a.name for a in axes),
        base=preset.params,
        base_ranges=preset.ranges,
        angles_deg=angles,
    )


def test_threshold_rows_reproduce_the_mechanics_functions():
    axes = parse_params(["youngs_modulus_pa=8000,12000", "holding_pressure_pa=3000:5000:3"])
    task = _threshold_task(axes)
    base = task.base
    for cell in build_cells(axes, seed=5):
        rows = run_cell(task, cell)
        assert [r["contact_angle_deg"] for r in rows] == list(task.angles_deg)
        e = cell.values["youngs_modulus_pa"]
        f_h = (
            math.pi
            * (base.pipettes.holding_inner_radius_um * 1e-6) ** 2
            * (cell.values["holding_pressure_pa"])
        )
        for r in rows:
            alpha = math.radians(r["contact_angle_deg"])
            depth_m = mechanics.rotation_threshold_depth(
                alpha,
                e,
                math.radians(base.pipettes.half_apex_deg),
                base.cell.poisson_ratio,
                base.contact.mu_holding,
                base.contact.mu_injection,
                f_h,
            )
            f_min = mechanics.min_rotation_force(
                alpha, base.contact.mu_holding, base.contact.mu_injection, f_h
            )
            assert r["threshold_depth_um"] == pytest.approx(depth_m * 1e6, rel=1e-12)
            assert r["min_rotation_force_n"] == pytest.approx(f_min, rel=1e-12)
            assert r["seed"] == cell.seed and r["cell"] == cell.index


def test_threshold_is_infinite_inside_the_self_locking_zone_and_finite_outside():
    axes = parse_params(["mu_injection=0.11,0.2"])
    task = _threshold_task(axes, angles=(0.0, 5.0, 30.0, 150.0))
    for cell in build_cells(axes):
        rows = {r["contact_angle_deg"]: r["threshold_depth_um"] for r in run_cell(task, cell)}
        lock_deg = math.degrees(
            mechanics.lock_half_angle(task.base.contact.mu_holding, cell.values["mu_injection"])
        )
        assert lock_deg > 5.0
        assert math.isinf(rows[0.0]) and math.isinf(rows[5.0])
        assert math.isfinite(rows[30.0]) and math.isfinite(rows[150.0])


def test_stiffer_cells_need_less_indentation_and_harder_aspiration_more():
    axes = parse_params(["youngs_modulus_pa=8000,12000", "holding_pressure_pa=3000,5000"])
    task = _threshold_task(axes, angles=(100.0,))
    depth = {
        tuple(c.values.values()): run_cell(task, c)[0]["threshold_depth_um"]
        for c in build_cells(axes)
    }
    assert depth[(12000.0, 3000.0)] < depth[(8000.0, 3000.0)]
    assert depth[(8000.0, 5000.0)] > depth[(8000.0, 3000.0)]


def test_columns_start_with_cell_params_seed():
    axes = parse_params(["mu_holding=0.04,0.05"])
    names = [n for n, _ in columns(_threshold_task(axes))]
    assert names[:4] == ["cell", "mu_holding", "seed", "base_id"]
    assert names[4:] == ["contact_angle_deg", "threshold_depth_um", "min_rotation_force_n"]


def test_parse_angles():
    assert parse_angles("0:180:5") == (0.0, 45.0, 90.0, 135.0, 180.0)
    assert parse_angles("-90,90") == (-90.0, 90.0)
    with pytest.raises(CellsimError, match="outside"):
        parse_angles("0,200")
    with pytest.raises(CellsimError, match="expected"):
        parse_angles("0:90")


def test_bad_task_options_are_refused():
    with pytest.raises(CellsimError, match="--episodes 0"):
        SweepTask(metric="evaluate", names=("mu_holding",), episodes=0)
    with pytest.raises(CellsimError, match="--metric"):
        SweepTask(metric="speed", names=("mu_holding",))


def test_default_angles_cover_zero_to_180_in_5_degree_steps():
    task = SweepTask(metric="threshold", names=("mu_holding",))
    assert np.allclose(np.diff(task.angles_deg), 5.0)
    assert task.angles_deg[0] == 0.0 and task.angles_deg[-1] == 180.0
