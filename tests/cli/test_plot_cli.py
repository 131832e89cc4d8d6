"""`cellsim plot` on runs shorter than --window: the window is fitted and the curves drawn."""

import csv
import json
import math

import pytest

from cellsim.cli import main

pytest.importorskip("matplotlib")

COLUMNS = ("episode", "return", "success", "out_of_sight", "total_force_n", "total_indentation_um")


def _run_dir(path, n_episodes, success=True):
    path.mkdir()
    with open(path / "episodes.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for i in range(1, n_episodes + 1):
            ok = int(success and i % 2 == 0)
            w.writerow([i, 10.0 * ok - 2.0, ok, 1 - ok, 2e-5 * ok, 500.0 * ok])
    (path / "config.json").write_text(json.dumps({"prior_step1": True, "prior_step2": True}))
    return path


def _drawn_points(ax):
    return [sum(math.isfinite(v) for v in line.get_ydata()) for line in ax.get_lines()]


def test_a_run_shorter_than_the_window_is_averaged_over_shorter_blocks(tmp_path, capsys):
    run = _run_dir(tmp_path / "short", 57)
    fig = tmp_path / "fig.png"
    assert main(["plot", str(run), "--out", str(fig)]) == 0  # --window 100
    out = capsys.readouterr().out
    assert f"note: --window 100 is longer than half of {run} (57 episodes):" in out
    assert "averaging per 5 episodes instead" in out
    assert fig.stat().st_size > 0


def test_the_fitted_window_draws_every_panel():
    from pathlib import Path

    import matplotlib.pyplot as plt

    from cellsim.commands.plot import draw_figure, fit_window

    runs = [{"dir": Path("short"), "rows": [], "levels": {}, "config": {}}]
    runs[0]["rows"] = [
        dict(zip(COLUMNS, map(str, (i, 1.0, 1, 0, 1e-5, 100.0)), strict=True)) for i in range(1, 8)
    ]
    window, note = fit_window(runs, 100)
    assert window == 1 and "averaging per 1 episode instead" in note
    fig = draw_figure(runs, None, window)
    try:
        assert all(min(_drawn_points(ax)) == 7 for ax in fig.axes)  # every curve has its points
    finally:
        plt.close(fig)
    assert fit_window(runs, 3) == (3, None)  # two blocks or more: the window is kept


def test_a_single_episode_is_still_drawn():
    from pathlib import Path

    import matplotlib.pyplot as plt

    from cellsim.commands.plot import draw_figure

    rows = [dict(zip(COLUMNS, ("1", "3.0", "0", "0", "0.0", "0.0"), strict=True))]
    runs = [{"dir": Path("one"), "rows": rows, "levels": {}, "config": {}}]
    fig = draw_figure(runs, None, 1)
    try:
        ax5, *axes6 = fig.axes
        assert ax5.get_lines()[0].get_marker() == "o"  # one point shows as a dot
        texts = [t.get_text() for ax in axes6 for t in ax.texts]
        assert texts.count("no successful episode yet") == 2  # (c) and (d) say why they're empty
    finally:
        plt.close(fig)
