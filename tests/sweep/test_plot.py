import math

import pytest

from cellsim.errors import CellsimError
from cellsim.sweep.plot import axes_of, metrics_of, plot_sweep, plot_values
from cellsim.sweep.store import SweepStore

NAMES = ["cell", "e", "p", "seed", "base_id", "contact_angle_deg", "depth"]


def _rows():
    rows = []
    cell = 0
    for e in (1.0, 2.0):
        for p in (10.0, 20.0):
            for angle, depth in ((0.0, math.inf), (90.0, e + p), (150.0, 2 * (e + p))):
                rows.append(
                    {"cell": cell, "e": e, "p": p, "seed": 7, "base_id": "0123456789ab",
                     "contact_angle_deg": angle, "depth": depth}
                )  # fmt: skip
            cell += 1
    return rows


def test_axes_and_metrics_of_a_threshold_table():
    assert axes_of(NAMES) == ["e", "p", "contact_angle_deg"]
    assert metrics_of(NAMES, _rows()) == ["depth"]
    with pytest.raises(CellsimError, match="not a sweep table"):
        axes_of(["a", "b"])


def test_heatmap_values_take_the_easiest_contact_angle_of_each_cell():
    values, notes = plot_values(NAMES, _rows(), "depth", "e", "p")
    assert values == {(1.0, 10.0): 11.0, (1.0, 20.0): 21.0, (2.0, 10.0): 12.0, (2.0, 20.0): 22.0}
    assert notes == ["at the easiest contact angle"]


def test_line_values_average_the_other_parameter():
    values, notes = plot_values(NAMES, _rows(), "depth", "e")
    assert values == {(1.0,): 16.0, (2.0,): 17.0}
    assert notes == ["at the easiest contact angle", "mean over p"]


def test_a_locked_contact_is_not_averaged_away():
    values, _ = plot_values(NAMES, _rows(), "depth", "contact_angle_deg", "e")
    assert math.isinf(values[(0.0, 1.0)]) and values[(90.0, 1.0)] == 16.0


def test_random_design_is_drawn_as_a_scatter(tmp_path):
    path = tmp_path / "t.csv"
    kinds = {"cell": "int", "seed": "int", "base_id": "str"}
    store = SweepStore(path, [(n, kinds.get(n, "float")) for n in NAMES])
    store.load()
    store.start()
    for i, row in enumerate(_rows()):
        store.add_cell([{**row, "cell": i, "e": row["e"] + 0.01 * i}])  # no two share a grid
    store.finish()
    fig = plot_sweep(path, "depth", x="e", y="p", out=tmp_path / "f.svg")
    assert "<svg" in fig.read_text(encoding="utf-8")[:500]
    with pytest.raises(CellsimError, match="--out"):
        plot_sweep(path, "depth", out=tmp_path / "f.xyz")
