"""``cellsim plot``: the paper's Fig. 5 and Fig. 6 from one or more training runs."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

DESCRIPTION = """\
Draw the paper's training curves from `cellsim train` run directories, several runs overlaid
(e.g. the four prior-knowledge variants of the ablation):

  Fig. 5     total reward of an episode, averaged per block of --window training episodes,
             with the human level (the demonstrations; purple dotted) and the random level
             (grey dotted);
  Fig. 6(a)  out-of-sight rate, (b) success rate, (c) total force [µN] and (d) total
             indentation [µm] accumulated over an episode, (c, d) over successful episodes only.

Reads DIR/episodes.csv, DIR/levels.json and DIR/config.json of each run. One PNG (or any
format matplotlib writes, by the file extension) with both figures. A run with fewer than two
blocks of --window episodes is averaged over shorter blocks (a tenth of the run), and the
command says so. Needs matplotlib (pip install 'cellsim[plot]')."""

PANELS: tuple[tuple[str, str, float], ...] = (
    ("out_of_sight", "(a) out-of-sight rate", 1.0),
    ("success", "(b) success rate", 1.0),
    ("total_force_n", "(c) total force [µN]", 1e6),
    ("total_indentation_um", "(d) total indentation [µm]", 1.0),
)
"""Fig. 6 panels: column of episodes.csv, title, scale to the plotted unit."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``plot`` sub-command."""
    p = subparsers.add_parser(
        "plot",
        help="the paper's Fig. 5 and Fig. 6 from training runs",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("runs", nargs="+", metavar="DIR", help="run directories of `cellsim train`")
    p.add_argument("--out", required=True, metavar="FIG.png", help="output figure")
    p.add_argument(
        "--window", type=int, default=100,
        help="episodes per averaged point; shortened for a run of fewer than twice as many"
        " (default: 100)",
    )  # fmt: skip
    p.add_argument("--labels", help="comma-separated legend labels, one per run")
    p.add_argument("--title", help="figure title")
    p.set_defaults(func=run)


def block_means(
    rows: Sequence[dict[str, str]], key: str, window: int, success_only: bool = False
) -> tuple[list[float], list[float]]:
    """Mean of ``key`` per block of ``window`` episodes (a last partial block included).

    Parameters
    ----------
    rows : sequence of dict
        Rows of ``episodes.csv``.
    key : str
        Column to average.
    window : int
        Episodes per block.
    success_only : bool, default False
        Average over the block's successful episodes only (NaN where there is none).

    Returns
    -------
    x, y : list of float
        Episode number at the end of each block, and the block means.
    """
    xs, ys = [], []
    for start in range(0, len(rows), window):
        block = rows[start : start + window]
        if success_only:
            block = [r for r in block if float(r["success"]) > 0]
        values = [float(r[key]) for r in block]
        xs.append(float(int(rows[min(start + window, len(rows)) - 1]["episode"])))
        ys.append(sum(values) / len(values) if values else math.nan)
    return xs, ys


def _load_run(path: Any) -> dict[str, Any]:
    import json
    from pathlib import Path

    from agents.dqn.logging import read_csv
    from cellsim.errors import CellsimError

    d = Path(path)
    if not d.is_dir():
        raise CellsimError(f"run directory not found: {d}")
    if not (d / "episodes.csv").is_file():
        raise CellsimError(f"{d} has no episodes.csv: not a `cellsim train` run directory")
    rows = read_csv(d / "episodes.csv")
    if not rows:
        raise CellsimError(f"{d}: no training episode recorded yet")
    levels, config = {}, {}
    try:
        if (d / "levels.json").is_file():
            levels = json.loads((d / "levels.json").read_text(encoding="utf-8"))
        if (d / "config.json").is_file():
            config = json.loads((d / "config.json").read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CellsimError(f"{d}: unreadable levels.json or config.json: {exc}") from None
    return {"dir": d, "rows": rows, "levels": levels, "config": config}


def _variant(config: dict[str, Any]) -> str:
    names = {(True, True): "prior in steps 1+2", (True, False): "prior in step 1",
             (False, True): "prior in step 2", (False, False): "plain DQN"}  # fmt: skip
    key = (bool(config.get("prior_step1", True)), bool(config.get("prior_step2", True)))
    return names[key]


MIN_POINTS = 10
"""A run with fewer than two blocks of --window episodes is averaged over blocks this many times
shorter than the run (or per episode), so that its curves have points to draw."""


def fit_window(runs: Sequence[dict[str, Any]], window: int) -> tuple[int, str | None]:
    """The averaging window that gives every run at least two points, and a note if it changed.

    Parameters
    ----------
    runs : sequence of dict
        Loaded runs (``rows`` holds each run's episodes).
    window : int
        The asked-for ``--window``.

    Returns
    -------
    window : int
        ``window`` itself when the shortest run has at least two blocks of it; else the run's
        length over :data:`MIN_POINTS` (at least 1).
    note : str or None
        What was changed and why, for the user.
    """
    shortest = min(runs, key=lambda r: len(r["rows"]))
    n = len(shortest["rows"])
    if n >= 2 * window:
        return window, None
    fitted = max(1, n // MIN_POINTS)
    return fitted, (
        f"--window {window} is longer than half of {shortest['dir']} ({n} episodes):"
        f" averaging per {fitted} episode{'s' if fitted > 1 else ''} instead"
    )


def _check_out(out: Any) -> str:
    """The figure format of ``--out`` (its extension), refused when missing or unwritable."""
    from cellsim.errors import CellsimError, require

    fmt = out.suffix.lstrip(".").lower()
    if not fmt:
        raise CellsimError(f"--out {out}: give a file extension such as .png or .pdf")
    matplotlib = require("matplotlib", "plot")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if fmt not in plt.gcf().canvas.get_supported_filetypes():
        raise CellsimError(f"--out {out}: matplotlib cannot write .{fmt} files")
    plt.close("all")
    return fmt


def draw_figure(runs: Sequence[dict[str, Any]], labels: Sequence[str] | None, window: int) -> Any:
    """Fig. 5 and Fig. 6 of the loaded runs, averaged per ``window`` episodes.

    Parameters
    ----------
    runs : sequence of dict
        Loaded runs.
    labels : sequence of str, optional
        Legend labels, one per run (default: the directory and the prior-knowledge variant).
    window : int
        Episodes per averaged point.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 10), layout="constrained")
    grid = fig.add_gridspec(3, 2, height_ratios=(1.2, 1, 1))
    ax5 = fig.add_subplot(grid[0, :])
    axes6 = [fig.add_subplot(grid[1 + i // 2, i % 2]) for i in range(4)]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, r in enumerate(runs):
        label = labels[i] if labels else f"{r['dir'].name} ({_variant(r['config'])})"
        style = {"color": colours[i % len(colours)], "label": label, "marker": "o", "ms": 3}
        x, y = block_means(r["rows"], "return", window)
        ax5.plot(x, y, **_markers_if_few(style, len(x)))
        for ax, (key, _, scale) in zip(axes6, PANELS, strict=True):
            x, y = block_means(r["rows"], key, window, success_only=key.startswith("total"))
            ax.plot(x, [v * scale for v in y], **_markers_if_few(style, len(x)))
    _draw_levels(runs, ax5, axes6)
    ax5.set(title="Fig. 5  total reward of an episode", xlabel="training episode",
            ylabel=f"mean reward per {window} episodes")  # fmt: skip
    ax5.legend(fontsize="small")
    for ax, (key, title, _) in zip(axes6, PANELS, strict=True):
        ax.set(title=f"Fig. 6{title}", xlabel="training episode")
        if key in ("out_of_sight", "success"):
            ax.set_ylim(-0.03, 1.03)
        elif not any(math.isfinite(v) for line in ax.get_lines() for v in line.get_ydata()):
            ax.text(0.5, 0.5, "no successful episode yet", transform=ax.transAxes,
                    ha="center", va="center", color="grey")  # fmt: skip
    axes6[1].legend(fontsize="x-small")
    return fig


def _markers_if_few(style: dict[str, Any], n_points: int) -> dict[str, Any]:
    """Line style: markers only when a curve has few points (a single one is a dot)."""
    if n_points > 20:
        return {k: v for k, v in style.items() if k not in ("marker", "ms")}
    return style


def _draw_levels(runs: Sequence[dict[str, Any]], ax5: Any, axes6: Sequence[Any]) -> None:
    """The human and random levels of the first run that has them (same env across runs)."""
    human = next((r["levels"]["human"] for r in runs if "human" in r["levels"]), None)
    rand = next((r["levels"]["random"] for r in runs if "random" in r["levels"]), None)
    if human:
        ax5.axhline(human["return"], color="purple", ls=":", label="human level (demonstrations)")
        for ax, (key, _, scale) in zip(axes6, PANELS, strict=True):
            ax.axhline(human[key] * scale, color="purple", ls=":", label="human level")
    if rand:
        ax5.axhline(rand["return"], color="grey", ls=":", label="random level")


def run(args: argparse.Namespace) -> int:
    """Draw the figure."""
    from pathlib import Path

    from cellsim.errors import CellsimError
    from cellsim.fileio import atomic_path

    if args.window < 1:
        raise CellsimError(f"--window {args.window}: must be ≥ 1")
    runs = [_load_run(r) for r in args.runs]
    labels = [s.strip() for s in args.labels.split(",")] if args.labels else None
    if labels is not None and len(labels) != len(runs):
        raise CellsimError(f"--labels has {len(labels)} names for {len(runs)} runs")
    out = Path(args.out)
    fmt = _check_out(out)
    window, note = fit_window(runs, args.window)
    if note:
        print(f"note: {note}")
    fig = draw_figure(runs, labels, window)
    if args.title:
        fig.suptitle(args.title)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, format=fmt, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    print(f"figure: {out}")
    return 0
