r"""Accuracy and speed of the vision pipeline: real hand-labelled micrographs and generated ones.

Real images: a folder of hand-labelled micrographs with ``labels.json`` (see
:mod:`calibration.accuracy`; labelled images are not part of the repository), scored with one rule
per structure. Generated images: N micrographs of
:mod:`calibration.synth` (all modalities and species, sizes 300-1600 px) from a seed never used
while developing. Prints per-image pass/fail for the real set, median and 90th-percentile errors
for both, the found and false-positive rates, the time per 640x480 image in-process, and
CartPole-v1 steps/s as the machine's speed anchor. ``--logs N`` also fits the identifiable
mechanics (the rotation threshold C) to N simulated manipulation logs.

Usage::

    python benchmarks/calibration_accuracy.py --real LABELLED_DIR \
        --n 200 --seed 2024 [--method auto|classical|learned] [--logs 10]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from calibration.accuracy import STRUCTURES, load_labels, score_labelled, synthetic_errors
from calibration.fit import fit_log, identifiable_combination, simulate_log
from calibration.pipeline import detect, load_image
from calibration.synth import synthesize
from cellsim.params import SimParams, load_preset

SHORT = {"cytoplasm": "cyto", "zona": "zona", "holding_pipette": "hold",
         "injection_pipette": "tip", "polar_body": "pb"}  # fmt: skip


def _cell(r: dict) -> str:
    if not r["labelled"]:
        return "FP" if r["false_positive"] else "-"
    if not r["found"]:
        return "MISS"
    return "ok" if r["pass"] else "BAD"


def real_set(folder: Path, method: str) -> None:
    entries = load_labels(folder)
    rows, scored = [], []
    for e in entries:
        det = detect(load_image(folder / e["local_name"]), e["um_per_px"], method=method)
        res = score_labelled(det.to_dict(), e)
        ok = all(r["pass"] is not False for r in res.values())
        scored.append((res, ok))
        cells = [_cell(res[k]) for k in STRUCTURES]
        rows.append([e["local_name"], *cells, "PASS" if ok else "fail"])
    print(f"\n### Real micrographs ({folder.name}, {len(entries)} images, method {method})\n")
    print("| image | " + " | ".join(SHORT[k] for k in STRUCTURES) + " | result |")
    print("|---" * (len(STRUCTURES) + 2) + "|")
    for r in rows:
        print("| " + " | ".join(r) + " |")

    def med(key: str, field: str) -> str:
        v = [abs(res[key][field][0] if isinstance(res[key][field], tuple) else res[key][field])
             for res, _ in scored if res[key]["labelled"] and res[key]["found"]]  # fmt: skip
        return "-" if not v else f"{statistics.median(v):.1f}"

    n_pass = sum(ok for _, ok in scored)
    no_pb = [res for res, _ in scored if not res["polar_body"]["labelled"]]
    print(
        f"\npass {n_pass}/{len(entries)}; median errors: cytoplasm centre"
        f" {med('cytoplasm', 'center_pct')} % of R, radius {med('cytoplasm', 'radius_pct')} %,"
        f" zona semi-axes {med('zona', 'axes_pct')} %, polar-body angle"
        f" {med('polar_body', 'angle_deg')}°; polar body reported on"
        f" {sum(r['polar_body']['false_positive'] for r in no_pb)} of {len(no_pb)} images"
        " without one"
    )
    for key in STRUCTURES:
        found = [res[key] for res, _ in scored if res[key]["labelled"]]
        fp = sum(res[key]["false_positive"] for res, _ in scored)
        print(
            f"  {key}: found {sum(r['found'] for r in found)}/{len(found)},"
            f" pass {sum(bool(r['pass']) for r in found)}/{len(found)}, false positives {fp}"
        )


def _pct(values: list[float], q: float) -> str:
    return "-" if not values else f"{float(np.percentile(values, q)):.2f}"


def generated_set(n: int, seed: int, method: str) -> None:
    rng = np.random.default_rng(seed)
    errs: dict[str, list[float]] = {}
    counts = {k: [0, 0, 0, 0] for k in STRUCTURES}  # true&found, true, false&found, false
    for _ in range(n):
        si = synthesize(rng)
        det = detect(si.image, si.truth["um_per_px"], method=method)
        for k, v in synthetic_errors(det, si.truth).items():
            errs.setdefault(k, []).append(v)
        for k in STRUCTURES:
            true, found = si.truth.get(k) is not None, getattr(det, k) is not None
            c = counts[k]
            c[0 if true else 2] += found
            c[1 if true else 3] += 1
    print(f"\n### Generated micrographs ({n} images, seed {seed}, method {method})\n")
    print("| error | median | 90th pct |\n|---|---|---|")
    for k, v in errs.items():
        print(f"| {k} | {_pct(v, 50)} | {_pct(v, 90)} |")
    print("\n| structure | found where present | reported where absent |\n|---|---|---|")
    for k, (tf, t, ff, f) in counts.items():
        print(f"| {k} | {tf}/{t} | {ff}/{f} |")


def timing(method: str, repeats: int = 20) -> None:
    rng = np.random.default_rng(7)
    images = [synthesize(rng, shape=(480, 640)) for _ in range(4)]
    detect(images[0].image, images[0].truth["um_per_px"], method=method)  # warm-up
    times = []
    for i in range(repeats):
        si = images[i % len(images)]
        t0 = time.perf_counter()
        detect(si.image, si.truth["um_per_px"], method=method)
        times.append(time.perf_counter() - t0)
    env = gym.make("CartPole-v1")
    env.reset(seed=0)
    t0, steps = time.perf_counter(), 20000
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            env.reset()
    anchor = steps / (time.perf_counter() - t0)
    print(
        f"\nper 640x480 image: median {1000 * statistics.median(times):.0f} ms"
        f" (CartPole-v1 anchor {anchor:,.0f} steps/s in the same run)"
    )


def identification(n: int, seed: int) -> None:
    """The identifiable threshold C fitted to simulated manipulation logs (porcine ranges)."""
    lrng = np.random.default_rng(seed)
    ranges = load_preset("porcine").ranges
    rel, rel_geo, covered = [], [], 0
    for _ in range(n):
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
    print(f"\n### Identification: {n} simulated logs (porcine ranges)\n")
    print("| fitted threshold C vs truth | goal | median | max | CI95 covers truth |")
    print("|---|---|---|---|---|")
    print(f"| simulator's indentation in the log | ≤ 10% | {100 * np.median(rel):.2f}% |"
          f" {100 * np.max(rel):.2f}% | {covered}/{n} |")  # fmt: skip
    print(f"| tip + angle only (contact recomputed) | ≤ 10% | {100 * np.median(rel_geo):.2f}% |"
          f" {100 * np.max(rel_geo):.2f}% | |")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--real", type=Path, default=None, help="folder with labels.json")
    ap.add_argument("--n", type=int, default=200, help="generated images (default: 200)")
    ap.add_argument("--seed", type=int, default=2024, help="seed of the generated set")
    ap.add_argument("--method", default="auto", choices=("auto", "classical", "learned"))
    ap.add_argument("--logs", type=int, default=0, help="simulated logs to identify (default: 0)")
    a = ap.parse_args()
    if a.real is not None:
        real_set(a.real, a.method)
    if a.n > 0:
        generated_set(a.n, a.seed, a.method)
    timing(a.method)
    if a.logs > 0:
        identification(a.logs, a.seed)


if __name__ == "__main__":
    main()
