"""``cellsim sweep``: how a policy, or the mechanics alone, fare as the cell parameters vary.

``cellsim sweep --param NAME=LO:HI:N ... --out FILE.csv`` runs the sweep;
``cellsim sweep plot FILE --metric M`` draws it. Only the standard library is imported here; the
sweep machinery is imported when the command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from cellsim.commands._policy_args import POLICY_HELP

__all__ = ["register", "run", "run_plot"]

_DESCRIPTION = """\
Evaluate a policy (or, with --metric threshold, only the contact mechanics) at every point of a
grid, random or Latin-hypercube design over the simulator's parameters, and write one table row
per point ("cell"). The parameters not swept keep the preset's values (--preset; default: the
paper's porcine oocytes) and, for a policy, stay randomised over the preset's ranges.

Rerunning the same command with the same --out resumes: cells already in the file are skipped.
Every cell's episode seeds derive from --seed and the cell's index, so the same sweep gives the
same table on any backend and with any number of workers.

parameter names (units in the name): youngs_modulus_pa, poisson_ratio, mu_holding, mu_injection,
holding_pressure_pa, cell_minor_axis_um, ellipticity, polar_body_diameter_um,
holding_outer_diameter_um, holding_inner_radius_um, injection_outer_diameter_um, half_apex_deg
"""

_EPILOG = """\
examples:
  cellsim sweep --param youngs_modulus_pa=8000:12000:5 --param holding_pressure_pa=3000:5000:5 \\
      --policy expert --episodes 20 --seed 0 --workers 2 --out sweep.csv
  cellsim sweep --metric threshold --param mu_holding=0.02:0.1:9 --out mechanics.csv
  cellsim sweep --param mu_injection=0.05:0.3 --sample lhs --n 50 --backend ray \\
      --address HEAD_HOST:6379 --out lhs.parquet
  cellsim sweep plot sweep.csv --metric success_rate --out sweep.png
"""


def register(subparsers: Any) -> None:
    """Add ``sweep`` (and ``sweep plot``) to the ``cellsim`` command line."""
    p = subparsers.add_parser(
        "sweep",
        help="evaluate a policy or the mechanics over a grid of cell parameters",
        description=_DESCRIPTION,
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_what_to_vary(p.add_argument_group("what to vary"))
    _add_what_to_compute(p.add_argument_group("what to compute"))
    _add_where_to_run(p.add_argument_group("where to run"))
    _add_output(p.add_argument_group("output"))
    p.set_defaults(func=run)
    _register_plot(p.add_subparsers(dest="sweep_action", metavar="{plot}", title="plot a sweep"))


def _add_what_to_vary(what: Any) -> None:
    """``--param``, ``--preset``, ``--sample``, ``--n``, ``--nominal-others``."""
    what.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=LO:HI:N|NAME=v1,v2,...",
        help="a swept parameter: N values from LO to HI (both included), LO:HI (for random/lhs)"
        " or a list of values; repeat for more parameters",
    )
    what.add_argument(
        "--preset",
        default="porcine",
        metavar="NAME|FILE.toml",
        help="base parameters and ranges of the species or set-up (default: porcine, the"
        " paper's); see cellsim/presets/porcine.toml for the format",
    )
    what.add_argument(
        "--sample",
        choices=("grid", "random", "lhs"),
        default="grid",
        help="design: every combination (grid, default), uniform random points, or a Latin"
        " hypercube (lhs); random and lhs need --n",
    )
    what.add_argument(
        "--n", type=int, default=None, metavar="M", help="points of a random/lhs design"
    )
    what.add_argument(
        "--nominal-others",
        action="store_true",
        help="keep the parameters not swept at the preset's nominal values instead of drawing"
        " them from its ranges at every episode",
    )


def _add_what_to_compute(how: Any) -> None:
    """``--metric``, ``--policy``, ``--episodes``, ``--angles-deg``, ``--seed``."""
    how.add_argument(
        "--metric",
        choices=("evaluate", "threshold"),
        default="evaluate",
        help="evaluate: the policy's success rate (Wilson 95%% interval), out-of-sight rate,"
        " mean return, steps, total force and indentation (default); threshold: no policy, the"
        " indentation [µm] and force [N] needed to rotate the cell at each contact angle",
    )
    how.add_argument(
        "--policy",
        default=None,
        metavar="P",
        help=f"policy to evaluate: {POLICY_HELP} (default: expert)",
    )
    how.add_argument(
        "--episodes", type=int, default=None, metavar="E", help="episodes per cell (default: 20)"
    )
    how.add_argument(
        "--angles-deg",
        default="0:180:37",
        metavar="LO:HI:N|a1,a2,...",
        help="contact angles of --metric threshold, degrees counter-clockwise from three"
        " o'clock (default: 0:180:37, every 5°; the model is mirror symmetric)",
    )
    how.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the design and of every cell's episodes (default: 0)",
    )


def _add_where_to_run(run_on: Any) -> None:
    """``--backend``, ``--workers``, ``--address``, ``--cpus-per-task``, ``--max-retries``."""
    run_on.add_argument(
        "--backend",
        choices=("local", "ray"),
        default="local",
        help="local: processes on this machine (default); ray: Ray tasks on a cluster (needs"
        " pip install 'cellsim[distributed]')",
    )
    run_on.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="local: worker processes (default 1); ray: cells in flight at once (default: all"
        " CPUs of the cluster)",
    )
    run_on.add_argument(
        "--address",
        default=None,
        metavar="A",
        help="ray: cluster address (auto, HOST:6379 or ray://HOST:10001); default: start a"
        " local Ray instance",
    )
    run_on.add_argument(
        "--cpus-per-task", type=float, default=1.0, help="ray: CPUs reserved per cell (default 1)"
    )
    run_on.add_argument(
        "--max-retries",
        type=int,
        default=3,
        help="ray: retries of a cell whose worker or node died (default 3)",
    )


def _add_output(out: Any) -> None:
    """``--out``, ``--quiet``, ``--json``."""
    out.add_argument(
        "--out",
        default=None,
        metavar="FILE.csv|FILE.parquet",
        help="the table (one row per cell; per cell and contact angle for threshold);"
        " an existing file of the same sweep is resumed (.parquet needs cellsim[distributed])",
    )
    out.add_argument("--quiet", action="store_true", help="no progress bar, no summary table")
    out.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _register_plot(sub: Any) -> None:
    """Add ``sweep plot``."""
    pl = sub.add_parser(
        "plot",
        help="draw a metric of a sweep table: a line over one parameter, a heatmap over two",
        description="Draw one metric of a sweep table over one parameter (line plot) or two"
        " (heatmap; a random/lhs design as a coloured scatter). Rows that differ only in other"
        " swept parameters are averaged. Infinite values (self-locking contacts) are grey;"
        " a heatmap's colour scale ignores far outliers, which are drawn red (above) or orange"
        " (below).",
    )
    pl.add_argument("file", metavar="FILE", help="a table written by cellsim sweep")
    pl.add_argument(
        "--metric",
        default=None,
        help="column to draw, e.g. success_rate, mean_steps, threshold_depth_um (default:"
        " success_rate, or threshold_depth_um for a threshold table)",
    )
    pl.add_argument("--x", default=None, help="parameter on the horizontal axis (default: first)")
    pl.add_argument(
        "--y",
        default=None,
        help="parameter on the vertical axis (default: the second, if any; 'none' for a line plot)",
    )
    pl.add_argument(
        "--out",
        dest="plot_out",
        default=None,
        metavar="FIG.png",
        help="image file (.png, .pdf, .svg; default: FILE_<metric>.png)",
    )
    pl.set_defaults(func=run_plot)


def _policy(args: argparse.Namespace) -> tuple[str, bytes | None]:
    """Policy label and checkpoint bytes; loads the policy once here to fail before running."""
    from agents.policies import resolve_policy_spec
    from cellsim.errors import CellsimError
    from cellsim.sweep.cells import checkpoint_label, load_policy

    spec = resolve_policy_spec(args.policy or "expert")  # a run directory: its best.pt
    path = Path(spec)
    if path.suffix == ".pt" or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"--policy {spec}: no such checkpoint file")
        content = path.read_bytes()
        label = checkpoint_label(path.name, content)
        try:
            load_policy(label, content)
        except Exception as exc:  # a corrupt file can fail deep inside torch.load
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise CellsimError(f"--policy {spec}: {first}") from None
        return label, content
    load_policy(spec)
    return spec, None


def _build(args: argparse.Namespace) -> tuple[Any, Any, Any]:
    from cellsim.errors import CellsimError
    from cellsim.params import load_preset
    from cellsim.sweep.backends import make_backend
    from cellsim.sweep.cells import SweepTask, parse_angles
    from cellsim.sweep.spec import build_cells, parse_params

    if args.out is None:
        raise CellsimError("--out FILE.csv (or FILE.parquet) is required")
    preset = load_preset(args.preset)
    axes = parse_params(args.param, preset.params)
    cells = build_cells(axes, args.sample, args.n, args.seed)
    names = tuple(a.name for a in axes)
    backend = make_backend(
        args.backend, args.workers, args.address, args.cpus_per_task, args.max_retries
    )
    if args.metric == "threshold":
        for flag, value in (("--policy", args.policy), ("--episodes", args.episodes)):
            if value is not None:
                raise CellsimError(f"{flag} is not used by --metric threshold (no episodes run)")
        task = SweepTask(
            metric="threshold",
            names=names,
            base=preset.params,
            base_ranges=preset.ranges,
            angles_deg=parse_angles(args.angles_deg),
        )
    else:
        episodes = 20 if args.episodes is None else args.episodes
        if episodes < 1:
            raise CellsimError(f"--episodes {episodes}: must be ≥ 1")
        label, content = _policy(args)
        task = SweepTask(
            metric="evaluate",
            names=names,
            base=preset.params,
            base_ranges=preset.ranges,
            policy=label,
            policy_bytes=content,
            episodes=episodes,
            randomize_others=not args.nominal_others,
        )
    return task, cells, backend


def run(args: argparse.Namespace) -> int:
    """Run a sweep; returns the exit code."""
    from cellsim.sweep.runner import run_sweep, summary_table

    task, cells, backend = _build(args)
    progress = not args.quiet and sys.stderr.isatty()
    try:
        result = run_sweep(task, cells, args.out, backend=backend, progress=progress)
    except KeyboardInterrupt:
        print(
            f"cellsim sweep: the finished cells are saved in {args.out};"
            " rerun the same command to resume",
            file=sys.stderr,
        )
        raise
    if args.json:
        summary = {
            "out": str(result.path),
            "metric": task.metric,
            "cells": result.cells_total,
            "cells_run": result.cells_run,
            "cells_resumed": result.cells_skipped,
            "rows": len(result.rows),
            "elapsed_s": round(result.elapsed_s, 3),
        }
        if task.metric == "evaluate":
            summary["episodes_per_s"] = (
                round(result.cells_run * task.episodes / result.elapsed_s, 3)
                if result.elapsed_s > 0
                else None
            )
        print(json.dumps(summary))
    elif not args.quiet:
        print(summary_table(result, task.names, task.metric))
        print(
            f"{len(result.rows)} rows, {result.cells_total} cells ({result.cells_skipped}"
            f" resumed) in {result.path}; {result.elapsed_s:.1f} s"
        )
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """Draw a sweep table; returns the exit code."""
    from cellsim.sweep.plot import plot_sweep
    from cellsim.sweep.store import read_table

    metric = args.metric
    if metric is None:
        names, _ = read_table(args.file)
        metric = "threshold_depth_um" if "threshold_depth_um" in names else "success_rate"
    line = args.y is not None and args.y.lower() == "none"
    y = None if line else args.y
    out = plot_sweep(args.file, metric, x=args.x, y=y, out=args.plot_out, line=line)
    print(out)
    return 0
