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


EVAL_NAMES = ["cell", "e", "p", "seed", "base_id", "policy", "episodes", "success_rate",
              "success_ci95_lo", "success_ci95_hi", "mean_steps"]  # fmt: skip


def _eval_rows(extreme=None, locked=None):
    """A 3 × 3 evaluate table: 20 episodes per cell; one cell's mean_steps may be extreme or ∞."""
    rows = []
    for i, (e, p) in enumerate((e, p) for e in (1.0, 2.0, 3.0) for p in (10.0, 20.0, 30.0)):
        steps = 300.0 + 10.0 * i
        steps = extreme if i == 4 and extreme is not None else steps
        steps = math.inf if i == locked else steps
        rows.append({"cell": i, "e": e, "p": p, "seed": 0, "base_id": "0123456789ab",
                     "policy": "expert", "episodes": 20, "success_rate": (5 + i) / 20,
                     "success_ci95_lo": 0.1, "success_ci95_hi": 0.9,
                     "mean_steps": steps})  # fmt: skip
    return rows


@pytest.fixture
def close_figures():
    import matplotlib.pyplot as plt

    yield
    plt.close("all")


def test_one_extreme_cell_does_not_set_the_colour_scale():
    import numpy as np

    from cellsim.sweep.plot import colour_range

    values = np.array([300.0 + 10.0 * i for i in range(8)] + [30000.0, math.inf])
    assert colour_range(values, "mean_steps") == (300.0, 370.0)
    assert colour_range(values[:8], "mean_steps") == (300.0, 370.0)  # no outlier: min to max
    assert colour_range(np.array([0.2, 0.3]), "success_rate") == (0.0, 1.0)


def test_the_heatmap_marks_cells_beyond_the_scale_and_infinite_cells(close_figures):
    from cellsim.sweep.plot import sweep_figure

    fig = sweep_figure(EVAL_NAMES, _eval_rows(extreme=30000.0, locked=8), "mean_steps", "e", "p")
    ax = fig.axes[0]
    assert "red: above 370" in ax.get_xlabel() and "∞ (no rotation possible)" in ax.get_xlabel()
    mesh = ax.collections[0]
    assert mesh.norm.vmax == 370.0
    assert tuple(mesh.cmap.get_over()) != tuple(mesh.cmap(1.0))  # a colour of its own
    assert {t.get_text() for t in ax.texts} >= {"3e+04", "∞"}  # both printed in their cells


def test_a_two_parameter_line_plot_keeps_its_95_percent_band(close_figures):
    from matplotlib.collections import PolyCollection

    from cellsim.sweep.plot import success_band, sweep_figure

    rows = _eval_rows()
    lo, hi = success_band(EVAL_NAMES, rows, "success_rate", "e")
    # e = 1: cells 0-2 pool 5 + 6 + 7 = 18 successes in 60 episodes (Wilson 0.199-0.425)
    assert lo[0] == pytest.approx(0.1993, abs=1e-3) and hi[0] == pytest.approx(0.4247, abs=1e-3)
    fig = sweep_figure(EVAL_NAMES, rows, "success_rate", "e", None)
    (ax,) = fig.axes
    assert any(isinstance(c, PolyCollection) for c in ax.collections)
    assert "Wilson 95% CI" in [t.get_text() for t in ax.get_legend().get_texts()]


def test_legend_and_notes_stay_off_the_data(close_figures):
    from cellsim.sweep.plot import sweep_figure

    line = sweep_figure(EVAL_NAMES, _eval_rows(locked=8), "mean_steps", "e", None)
    line.canvas.draw()
    (ax,) = line.axes
    legend, plot_area = ax.get_legend().get_window_extent(), ax.get_window_extent()
    assert legend.y1 <= plot_area.y0  # below the axes
    heat = sweep_figure(EVAL_NAMES, _eval_rows(locked=8), "mean_steps", "e", "p")
    assert not [t for t in heat.axes[0].texts if "no rotation" in t.get_text()]
