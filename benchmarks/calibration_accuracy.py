"""Accuracy and speed of the calibration pipeline on held-out synthetic micrographs.

Generates N synthetic 640x480 images of varied style (hard cases each with probability 0.15:
polar body near the holding pipette, pipette touching the cell, low contrast) with a seed that the
U-Net never saw (it was trained with seed 0), runs :func:`calibration.pipeline.detect` on each,
once per zona method of step 4 (``zona_method=``, :data:`calibration.detect.ZONA_METHODS`), and
prints a markdown table of median errors against the goals of the calibration issue (the zona
for both methods, everything else with the default one), a breakdown by hard case, the per-image
time of the whole pipeline with each zona method (steps 1-5, U-Net included, after one warm-up
image) and the identification of simulated logs.

Usage::

    python benchmarks/calibration_accuracy.py --n 200 --seed 2024
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from calibration.detect import ZONA_METHODS, as_gray, normalise_illumination
from calibration.fit import fit_log, identifiable_combination, simulate_log
from calibration.pipeline import angle_error_deg, detect
from calibration.polar_body import _classical
from calibration.synth import random_style, synthesize
from cellsim.params import SimParams, load_preset


def _zona_errors(det, t, method):
    if det.zona is None:
        return {}
    a, b = t["zona"]["axes_px"]
    return {
        f"zona_a_pct_{method}": 100 * abs(det.zona.axes_px[0] / a - 1),
        f"zona_b_pct_{method}": 100 * abs(det.zona.axes_px[1] / b - 1),
        f"zona_c_um_{method}": math.dist(det.zona.center_px, t["zona"]["center_px"])
        * t["um_per_px"],
    }


def _label(text, method):
    return f"{text}, {method}" + (" (default)" if method == ZONA_METHODS[0] else "")


def _errors(det, t):
    s = t["um_per_px"]
    e = {}
    if det.cytoplasm is not None:
        e["cyto_um"] = math.dist(det.cytoplasm.center_px, t["cytoplasm"]["center_px"]) * s
    if det.holding_pipette is not None:
        d = np.abs(np.subtract(det.holding_pipette.bbox_px, t["holding_pipette"]["bbox_px"]))
        e["hold_um"] = float(d[1:].max()) * s
    if det.injection_pipette is not None:
        e["tip_um"] = math.dist(det.injection_pipette.tip_px, t["injection_pipette"]["tip_px"]) * s
    if det.polar_body is not None:
        e["pb_deg"] = angle_error_deg(det.polar_body.angle_deg, t["polar_body"]["angle_deg"])
    return e


def _med(rows, key):
    v = [r[key] for r in rows if key in r]
    return (float(np.median(v)) if v else float("nan")), len(v)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="number of images (default: 200)")
    ap.add_argument("--seed", type=int, default=2024, help="image seed (default: 2024)")
    ap.add_argument("--logs", type=int, default=10, help="simulated logs to fit (default: 10)")
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    images = [synthesize(rng, random_style(rng, 0.15)) for _ in range(args.n)]
    for m in ZONA_METHODS:  # warm-up: torch import, weights
        detect(images[0].image, images[0].truth["um_per_px"], zona_method=m)
    rows, cls_err = [], []
    times = {m: [] for m in ZONA_METHODS}
    for si in images:
        t = si.truth
        e = {}
        for m in ZONA_METHODS:  # the default first: the other rows use its detections
            t0 = time.perf_counter()
            det_m = detect(si.image, t["um_per_px"], zona_method=m)
            times[m].append(time.perf_counter() - t0)
            e.update(_zona_errors(det_m, t, m))
            if m == ZONA_METHODS[0]:
                det = det_m
        e.update(_errors(det, t))
        e["hard"] = tuple(si.style.hard_cases)
        rows.append(e)
        if det.cytoplasm is not None:  # the classical fallback on the same detections
            n = normalise_illumination(as_gray(si.image), t["um_per_px"])
            try:
                pb = _classical(n, t["um_per_px"], det.cytoplasm, det.zona)
                cls_err.append(angle_error_deg(pb.angle_deg, t["polar_body"]["angle_deg"]))
            except Exception:  # counted as a miss
                cls_err.append(float("inf"))

    n = len(rows)
    pb = [r.get("pb_deg", float("inf")) for r in rows]
    pb_rate = float(np.mean([p <= 5.0 for p in pb]))
    cls_rate = float(np.mean([p <= 5.0 for p in cls_err])) if cls_err else float("nan")
    print(f"### Calibration accuracy: {n} synthetic images, seed {args.seed}\n")
    print("| quantity | goal | median | p90 | found |")
    print("|---|---|---|---|---|")
    spec = [
        ("cytoplasm centre [µm]", "cyto_um", "≤ 2"),
        *[(_label("zona semi-major [%]", m), f"zona_a_pct_{m}", "≤ 3") for m in ZONA_METHODS],
        *[(_label("zona semi-minor [%]", m), f"zona_b_pct_{m}", "≤ 3") for m in ZONA_METHODS],
        *[(_label("zona centre [µm]", m), f"zona_c_um_{m}", "") for m in ZONA_METHODS],
        ("holding-pipette edges, worst of 3 [µm]", "hold_um", "≤ 5"),
        ("injection tip [µm]", "tip_um", "≤ 5"),
        ("polar-body angle, U-Net [°]", "pb_deg", "≤ 5"),
    ]
    for label, key, goal in spec:
        v = [r[key] for r in rows if key in r]
        med = np.median(v) if v else float("nan")
        p90 = np.percentile(v, 90) if v else float("nan")
        print(f"| {label} | {goal} | {med:.2f} | {p90:.2f} | {len(v)}/{n} |")
    ce = [c for c in cls_err if math.isfinite(c)]
    print(
        f"| polar-body angle, classical fallback [°] | ≤ 5 | {np.median(ce):.2f} |"
        f" {np.percentile(ce, 90):.2f} | {len(ce)}/{n} |"
    )
    print(
        f"| polar body detected with angle error ≤ 5°, U-Net | ≥ 95% | {100 * pb_rate:.1f}% | | |"
    )
    print(f"| same, classical fallback | | {100 * cls_rate:.1f}% | | |")
    for m in ZONA_METHODS:
        ms = 1000 * np.asarray(times[m])
        print(
            f"| {_label('whole pipeline per 640×480 image [ms]', m)} | ≤ 50 |"
            f" {np.median(ms):.1f} | {np.percentile(ms, 90):.1f} | |"
        )

    zona_cols = "".join(f" zona a [%], {m} |" for m in ZONA_METHODS)
    print(f"\n| hard case | images | cytoplasm [µm] | tip [µm] |{zona_cols} PB ≤ 5° |")
    print("|---|---|---|---|" + "---|" * len(ZONA_METHODS) + "---|")
    for case in ("none", "pb_near_holding", "touching", "low_contrast"):
        sel = [r for r in rows if (not r["hard"] if case == "none" else case in r["hard"])]
        if not sel:
            continue
        rate = np.mean([r.get("pb_deg", float("inf")) <= 5.0 for r in sel])
        zona = "".join(f" {_med(sel, f'zona_a_pct_{m}')[0]:.2f} |" for m in ZONA_METHODS)
        print(
            f"| {case} | {len(sel)} | {_med(sel, 'cyto_um')[0]:.2f} | {_med(sel, 'tip_um')[0]:.2f}"
            f" |{zona} {100 * rate:.0f}% |"
        )

    if args.logs:
        lrng = np.random.default_rng(args.seed)
        ranges = load_preset("porcine").ranges
        rel, rel_geo, covered = [], [], 0
        for _ in range(args.logs):
            p = ranges.sample(lrng)
            log = simulate_log(p, lrng)
            c = identifiable_combination(p)
            res = fit_log(log, base=p)
            rel.append(abs(res.threshold_um2 / c - 1))
            covered += res.threshold_ci95_um2[0] <= c <= res.threshold_ci95_um2[1]
            bare = type(log)(log.scene, log.tip_um, log.polar_angle_deg, None, None, log.truth)
            rel_geo.append(
                abs(fit_log(bare, base=SimParams().replace(**log.truth)).threshold_um2 / c - 1)
            )
        print(f"\n### Identification: {args.logs} simulated logs (porcine ranges)\n")
        print("| fitted threshold C vs truth | goal | median | max | CI95 covers truth |")
        print("|---|---|---|---|---|")
        print(
            f"| simulator's indentation in the log | ≤ 10% | {100 * np.median(rel):.2f}% |"
            f" {100 * np.max(rel):.2f}% | {covered}/{args.logs} |"
        )
        print(
            f"| tip + angle only (contact recomputed) | ≤ 10% | {100 * np.median(rel_geo):.2f}% |"
            f" {100 * np.max(rel_geo):.2f}% | |"
        )


if __name__ == "__main__":
    main()
