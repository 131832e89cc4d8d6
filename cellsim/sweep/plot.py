"""Figures of a sweep table: a line plot over one parameter, a heatmap over two (matplotlib).

The axes of a table are its swept fields (the columns between ``cell`` and ``seed``) and, for a
``threshold`` table, ``contact_angle_deg``. A metric is any other numeric column
(``success_rate``, ``mean_steps``, ``threshold_depth_um``, ...). Rows that share the plotted
axes' values are averaged over the other swept fields and, when the contact angle is not
plotted, reduced to the easiest contact angle (the smallest value); the title says so. A full
grid is drawn as a heatmap of cells; a random or LHS design as a scatter coloured by the metric.
Infinite values (self-locking contacts, where no indentation rotates the cell) are drawn grey
and labelled. A heatmap's colour scale ignores far outliers (:func:`colour_range`), which are
drawn in the over/under colours; a success-rate line keeps its Wilson 95 % band
(:func:`success_band`). Notes and legends sit outside the plotted area.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cellsim.errors import CellsimError, require
from cellsim.fileio import atomic_path
from cellsim.sweep.store import read_table

__all__ = [
    "LABELS",
    "axes_of",
    "colour_range",
    "metrics_of",
    "plot_sweep",
    "plot_values",
    "success_band",
    "sweep_figure",
]

LABELS: dict[str, str] = {
    "youngs_modulus_pa": "Young's modulus E [Pa]",
    "poisson_ratio": "Poisson's ratio ν",
    "mu_holding": "friction μ_H (holding pipette)",
    "mu_injection": "friction μ_I (injection pipette)",
    "holding_pressure_pa": "aspiration pressure P_H [Pa]",
    "cell_minor_axis_um": "cell minor axis [µm]",
    "ellipticity": "ellipticity (major/minor)",
    "polar_body_diameter_um": "polar body diameter [µm]",
    "holding_outer_diameter_um": "holding pipette outer diameter [µm]",
    "holding_inner_radius_um": "holding pipette inner radius [µm]",
    "injection_outer_diameter_um": "injection pipette outer diameter [µm]",
    "half_apex_deg": "half-apex angle λ [deg]",
    "contact_angle_deg": "contact angle α [deg from three o'clock]",
    "success_rate": "success rate",
    "out_of_sight_rate": "out-of-sight rate",
    "mean_return": "mean return",
    "mean_steps": "mean steps",
    "mean_total_force_n": "mean total force [N]",
    "mean_total_indentation_um": "mean total indentation [µm]",
    "threshold_depth_um": "indentation to rotate [µm]",
    "min_rotation_force_n": "minimum rotation force F_I.min [N]",
}
"""Axis labels for people, by column name."""

_NOT_METRICS = {"cell", "seed", "base_id", "episodes", "policy"}
_NOT_METRICS |= {"success_ci95_lo", "success_ci95_hi"}


def axes_of(names: Sequence[str]) -> list[str]:
    """The columns a sweep varies: swept fields, plus ``contact_angle_deg`` if present."""
    names = list(names)
    if "cell" not in names or "seed" not in names:
        raise CellsimError("not a sweep table: it needs 'cell' and 'seed' columns")
    axes = names[names.index("cell") + 1 : names.index("seed")]
    if "contact_angle_deg" in names:
        axes.append("contact_angle_deg")
    return axes


def metrics_of(names: Sequence[str], rows: Sequence[dict[str, Any]]) -> list[str]:
    """Numeric columns that can be plotted."""
    axes = set(axes_of(names))
    out = []
    for n in names:
        if n in axes or n in _NOT_METRICS:
            continue
        if rows and all(isinstance(r[n], (int, float)) for r in rows):
            out.append(n)
    return out


def _label(name: str) -> str:
    return LABELS.get(name, name)


def plot_sweep(
    path: str | os.PathLike[str],
    metric: str,
    x: str | None = None,
    y: str | None = None,
    out: str | os.PathLike[str] | None = None,
    line: bool = False,
) -> Path:
    """Draw one metric of a sweep table over one or two of its axes and save the figure.

    Parameters
    ----------
    path : path-like
        The sweep table (``.csv`` or ``.parquet``).
    metric : str
        Column to draw (see :func:`metrics_of`).
    x : str, optional
        Horizontal axis; default the first swept field.
    y : str, optional
        Vertical axis of a heatmap; default the second axis if there is one (for a threshold
        table with one swept field: ``contact_angle_deg``). ``x`` alone gives a line plot.
    out : path-like, optional
        Image file (``.png``, ``.pdf``, ``.svg``); default ``<table>_<metric>.png`` beside it.
    line : bool, default False
        Draw a line plot over ``x`` even when the table has a second axis (averaging over it).

    Returns
    -------
    pathlib.Path
        The image written.

    Raises
    ------
    CellsimError
        On an unknown metric or axis (the message lists the valid ones), or matplotlib missing.
    """
    require("matplotlib", "plot")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names, rows = read_table(path)
    if not rows:
        raise CellsimError(f"{str(path)!r} has no rows to plot")
    x, y = _plotted_axes(names, rows, metric, x, y, line)
    out_path = (
        Path(out) if out is not None else Path(path).with_name(f"{Path(path).stem}_{metric}.png")
    )
    fig = sweep_figure(names, rows, metric, x, y)
    fmt = out_path.suffix.lstrip(".").lower() or "png"
    try:
        with atomic_path(out_path) as tmp:
            fig.savefig(tmp, format=fmt)
    except ValueError as exc:  # unknown image format
        raise CellsimError(f"--out {str(out_path)!r}: {exc}") from None
    finally:
        plt.close(fig)
    return out_path


def _plotted_axes(
    names: Sequence[str],
    rows: Sequence[dict[str, Any]],
    metric: str,
    x: str | None,
    y: str | None,
    line: bool,
) -> tuple[str, str | None]:
    """Check ``metric``, ``x`` and ``y`` against the table and fill in the default axes."""
    axes = axes_of(names)
    metrics = metrics_of(names, rows)
    if metric not in metrics:
        raise CellsimError(f"--metric {metric!r}: choose one of {', '.join(metrics)}")
    for which, value in (("--x", x), ("--y", y)):
        if value is not None and value not in axes:
            raise CellsimError(f"{which} {value!r}: choose one of {', '.join(axes)}")
    if x is None:
        x = axes[0]
    if y is None and not line and len(axes) > 1:
        y = next(a for a in axes if a != x)
    if x == y:
        raise CellsimError(f"--x and --y are both {x!r}")
    return x, y


def sweep_figure(
    names: Sequence[str],
    rows: Sequence[dict[str, Any]],
    metric: str,
    x: str,
    y: str | None = None,
) -> Any:
    """The figure of one metric of a sweep table: a line over ``x``, or a heatmap over (x, y).

    Parameters
    ----------
    names : sequence of str
        The table's columns.
    rows : sequence of dict
        Its rows.
    metric : str
        Column to draw.
    x : str
        Horizontal axis.
    y : str, optional
        Vertical axis of a heatmap; None for a line plot.

    Returns
    -------
    matplotlib.figure.Figure
        The caller saves and closes it.
    """
    import matplotlib.pyplot as plt

    values, notes = plot_values(names, rows, metric, x, y)
    fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=120)
    if y is None:
        _line(ax, values, metric, x, success_band(names, rows, metric, x, y=None))
    else:
        _heatmap(fig, ax, values, metric, x, y)
    title = f"{_label(metric)}"
    policy = {str(r.get("policy")) for r in rows if "policy" in r}
    if len(policy) == 1:
        title += f" — {policy.pop()}"
    if notes:
        title += f"\n({'; '.join(notes)})"
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return fig


def success_band(
    names: Sequence[str],
    rows: Sequence[dict[str, Any]],
    metric: str,
    x: str,
    y: str | None = None,
) -> tuple[list[float], list[float]] | None:
    """The Wilson 95 % band of a success-rate line, or None for another metric.

    A point that averages several cells (the other swept parameters) gets the interval of their
    pooled episodes (successes summed over the cells, as the averaged rate is); a point of one
    cell, the table's own ``success_ci95_lo``/``_hi``.

    Returns
    -------
    tuple of list of float or None
        (low, high) per plotted point, in the order of :func:`plot_values`.
    """
    if metric != "success_rate" or not {"success_ci95_lo", "success_ci95_hi"} <= set(names):
        return None
    _, notes = plot_values(names, rows, metric, x, y)
    if not any(n.startswith("mean over") for n in notes):
        lo = plot_values(names, rows, "success_ci95_lo", x, y)[0]
        hi = plot_values(names, rows, "success_ci95_hi", x, y)[0]
        return list(lo.values()), list(hi.values())
    if "episodes" not in names:
        return None
    pooled: dict[tuple[float, ...], list[int]] = {}
    keys = [x] if y is None else [x, y]
    for r in rows:
        n = int(r["episodes"])
        acc = pooled.setdefault(tuple(float(r[k]) for k in keys), [0, 0])
        acc[0] += round(float(r["success_rate"]) * n)
        acc[1] += n
    bands = [_wilson(k, n) for k, n in (pooled[key] for key in sorted(pooled))]
    return [b[0] for b in bands], [b[1] for b in bands]


def _wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of ``successes`` in ``n`` (as ``cellsim evaluate`` reports it)."""
    if n < 1:
        return (math.nan, math.nan)
    p = successes / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z / (1 + z2 / n) * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def plot_values(
    names: Sequence[str],
    rows: Sequence[dict[str, Any]],
    metric: str,
    x: str,
    y: str | None = None,
) -> tuple[dict[tuple[float, ...], float], list[str]]:
    """The numbers a plot draws: ``metric`` per ``(x,)`` or ``(x, y)`` value, and how reduced.

    Over the contact angle of a threshold table (when it is not plotted) each cell keeps its
    smallest value, the easiest contact; then rows that share the plotted values are averaged
    over the other swept fields (an infinite value stays infinite: a locked cell cannot be
    averaged away).

    Parameters
    ----------
    names : sequence of str
        The table's columns.
    rows : sequence of dict
        Its rows.
    metric : str
        Column to reduce.
    x : str
        First plotted axis.
    y : str, optional
        Second plotted axis.

    Returns
    -------
    values : dict of tuple to float
        Sorted by key.
    notes : list of str
        What was reduced, for the title.
    """
    axes = axes_of(names)
    notes = []
    if "contact_angle_deg" in axes and "contact_angle_deg" not in (x, y):
        best: dict[int, dict[str, Any]] = {}
        for r in rows:
            c = int(r["cell"])
            if c not in best or float(r[metric]) < float(best[c][metric]):
                best[c] = r
        rows = list(best.values())
        notes.append("at the easiest contact angle")
    keys = [x] if y is None else [x, y]
    averaged = [
        a for a in axes if a not in (*keys, "contact_angle_deg") and len({r[a] for r in rows}) > 1
    ]
    if averaged:
        notes.append(f"mean over {', '.join(averaged)}")
    return _groups(rows, keys, metric), notes


def _groups(rows: Sequence[dict[str, Any]], keys: Sequence[str], metric: str) -> dict:
    acc: dict[tuple, list[float]] = {}
    for r in rows:
        acc.setdefault(tuple(float(r[k]) for k in keys), []).append(float(r[metric]))
    return {k: _mean(v) for k, v in sorted(acc.items())}


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if not math.isnan(v)]
    if not finite:
        return math.nan
    if any(math.isinf(v) for v in finite):
        return math.inf  # a locked contact anywhere in the group: cannot be averaged away
    return float(np.mean(finite))


def _line(
    ax: Any,
    g: dict[tuple[float, ...], float],
    metric: str,
    x: str,
    ci: tuple[list[float], list[float]] | None,
) -> None:
    xs = np.array([k[0] for k in g])
    ys = np.array(list(g.values()))
    finite = np.isfinite(ys)
    ax.plot(xs[finite], ys[finite], "o-", color="C0", label=_label(metric))
    if ci is not None:
        ax.fill_between(xs, ci[0], ci[1], color="C0", alpha=0.2, label="Wilson 95% CI")
        ax.set_ylim(-0.02, 1.02)
    if (~finite).any():
        ymax = np.nanmax(ys[finite]) if finite.any() else 1.0
        ax.plot(xs[~finite], np.full((~finite).sum(), ymax), "x", color="0.5", label="locked (∞)")
    ax.set_xlabel(_label(x))
    ax.set_ylabel(_label(metric))
    ax.grid(alpha=0.3)
    # below the axes, so that it never covers a point or the band
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)


def colour_range(values: np.ndarray, metric: str) -> tuple[float, float]:
    """The colour scale of a heatmap: robust to a few extreme cells.

    Rates keep their full scale [0, 1], so that two figures compare. Otherwise the scale spans
    the finite values inside Tukey's far-out fences (quartiles ∓ 3 interquartile ranges): one
    extreme cell does not wash out the others; it takes the over (or under) colour.

    Parameters
    ----------
    values : ndarray
        The plotted values (±∞ and NaN ignored).
    metric : str
        The metric's column name.

    Returns
    -------
    tuple of float
        (vmin, vmax).
    """
    if metric.endswith("_rate"):
        return 0.0, 1.0
    finite = values[np.isfinite(values)]
    if not finite.size:
        return 0.0, 1.0
    q1, q3 = (float(v) for v in np.percentile(finite, [25, 75]))
    far = 3.0 * (q3 - q1)
    inside = finite[(finite >= q1 - far) & (finite <= q3 + far)]
    lo, hi = float(inside.min()), float(inside.max())
    if hi <= lo:
        return float(finite.min()), float(finite.max())
    return lo, hi


_OVER, _UNDER = "tab:red", "tab:orange"
"""Heatmap colours of the cells above and below the colour scale."""


def _heatmap(
    fig: Any, ax: Any, g: dict[tuple[float, ...], float], metric: str, x: str, y: str
) -> None:
    import matplotlib.pyplot as plt

    xs = sorted({k[0] for k in g})
    ys = sorted({k[1] for k in g})
    values = np.array(list(g.values()))
    vmin, vmax = colour_range(values, metric)
    cmap = plt.get_cmap(matplotlib_cmap(metric)).with_extremes(over=_OVER, under=_UNDER)
    if len(g) == len(xs) * len(ys):  # a full grid: one coloured cell per point
        z = np.full((len(ys), len(xs)), np.nan)
        for (kx, ky), v in g.items():
            z[ys.index(ky), xs.index(kx)] = v
        masked = np.ma.masked_invalid(z)
        mesh = ax.pcolormesh(
            _edges(xs), _edges(ys), masked, cmap=cmap, vmin=vmin, vmax=vmax, shading="flat"
        )
        ax.set_facecolor("0.75")  # masked cells (∞: self-locking) show the grey background
        if len(xs) <= 12 and len(ys) <= 12:  # small grids: print the value in each cell
            _cell_texts(ax, g, (vmin, vmax), metric)
    else:  # random / LHS design: scattered points
        pts = np.array(list(g.keys()))
        ok = np.isfinite(values)
        mesh = ax.scatter(
            pts[ok, 0], pts[ok, 1], c=values[ok], cmap=cmap, vmin=vmin, vmax=vmax, s=40
        )
        if (~ok).any():
            ax.scatter(pts[~ok, 0], pts[~ok, 1], marker="x", color="0.4", s=30)
    finite = values[np.isfinite(values)]
    above, below = bool((finite > vmax).any()), bool((finite < vmin).any())
    extend = {(True, True): "both", (True, False): "max", (False, True): "min"}
    cbar = fig.colorbar(mesh, ax=ax, extend=extend.get((above, below), "neither"))
    cbar.set_label(_label(metric))
    notes = []
    if not np.isfinite(values).all():
        notes.append("grey / ×: ∞ (no rotation possible)")
    if above:
        notes.append(f"red: above {vmax:.3g}")
    if below:
        notes.append(f"orange: below {vmin:.3g}")
    # the notes go under the axis label, outside the data
    ax.set_xlabel(_label(x) + (f"\n{'; '.join(notes)}" if notes else ""))
    ax.set_ylabel(_label(y))


def _cell_texts(
    ax: Any, g: dict[tuple[float, ...], float], scale: tuple[float, float], metric: str
) -> None:
    """Each grid cell's value (∞ included) in a colour readable on the cell."""
    vmin, vmax = scale
    mid = 0.5 * (vmin + vmax)
    for (kx, ky), v in g.items():
        if math.isnan(v):
            continue
        if not math.isfinite(v) or v > vmax or v < vmin:
            dark = False  # grey, red or orange cells
        else:
            dark = (v > mid) == (matplotlib_cmap(metric) == "viridis_r")
        text = "∞" if math.isinf(v) else f"{v:.3g}"
        ax.text(kx, ky, text, ha="center", va="center", fontsize=7,
                color="white" if dark else "black")  # fmt: skip


def matplotlib_cmap(metric: str) -> str:
    """Colour map of a metric: success-like metrics bright when high, costs bright when low."""
    return "viridis" if metric in ("success_rate", "mean_return") else "viridis_r"


def _edges(values: Sequence[float]) -> np.ndarray:
    v = np.asarray(values, dtype=float)
    if v.size == 1:
        half = 0.05 * abs(v[0]) or 0.5
        return np.array([v[0] - half, v[0] + half])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[v[0] - (mid[0] - v[0])], mid, [v[-1] + (v[-1] - mid[-1])]])
