"""``cellsim calibrate``: synthetic micrographs, detection (Fig. 3), learned detector, fits."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

DESCRIPTION = """\
Bridge between the microscope and the simulator (Section II-B, Fig. 3 of the paper):
  synth             synthetic micrographs with ground-truth JSON and label maps
  detect            cytoplasm, pipettes, zona and polar body in an image, a folder or a video;
                    overlay PNG, abstract 80x80 frame and a scene file for CellRotation-v0
  train-segmenter   train the learned detector's segmentation network on synthetic images
  simulate-log      write a manipulation log from the simulator (for trying `fit`)
  fit               identify the rotation threshold (stiffness over holding friction) from a
                    manipulation log"""

EPILOG = """\
examples:
  cellsim calibrate synth --n 20 --seed 0 --out synth/
  cellsim calibrate detect synth/synth_0000.png --um-per-px 0.6 --json --out det/
  cellsim calibrate simulate-log --seed 0 --out log.json
  cellsim calibrate fit log.json --json"""

FIT_FREE_PARAMETERS = (
    "youngs_modulus_pa",
    "holding_pressure_pa",
    "mu_holding",
    "half_apex_deg",
    "holding_inner_radius_um",
)
"""``calibrate fit --free`` choices, the default first (:data:`calibration.fit.FREE_PARAMETERS`)."""


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``calibrate`` sub-command and its sub-commands."""
    p = subparsers.add_parser(
        "calibrate", help="micrograph detection, synthetic images, parameter identification",
        description=DESCRIPTION, epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    sub = p.add_subparsers(dest="calibrate_command", metavar="SUBCOMMAND")
    p.set_defaults(func=lambda args: _help(p))
    _register_synth(sub)
    _register_detect(sub)
    _register_train(sub)
    _register_simulate_log(sub)
    _register_fit(sub)


def _register_synth(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate synth``."""
    s = sub.add_parser(
        "synth", help="write synthetic micrographs and their ground truth",
        description="Write N synthetic micrographs (PNG: bright field, Hoffman or DIC-like) of an "
        "oocyte, free or held for injection, each with its ground truth (JSON, the detection "
        "format of `calibrate detect --json`: pixels, world angles) and its label map "
        "(NAME_labels.png: class ids 0 background, 1 cytoplasm, 2 zona, 3 holding pipette, "
        "4 injection pipette, 5 polar body). Scale (0.3-1.2 µm/px) and image size "
        "(300-1600 px) are drawn per image.",
    )  # fmt: skip
    s.add_argument("--n", type=int, default=10, help="number of images (default: 10)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder")
    s.add_argument(
        "--species", choices=("porcine", "human", "mouse"), default="porcine",
        help="cell sizes from cellsim/presets/SPECIES.toml (default: porcine)",
    )  # fmt: skip
    s.add_argument(
        "--modality", choices=("brightfield", "hoffman", "dic", "mixed"), default="mixed",
        help="imaging modality; mixed draws one per image (default: mixed)",
    )  # fmt: skip
    s.add_argument(
        "--hard-case-prob", type=float, default=0.15, metavar="P",
        help="probability of each hard case: polar body near the holding pipette, pipette "
        "touching the cell, low contrast (default: 0.15)",
    )  # fmt: skip
    s.add_argument("--width", type=int, default=None, help="image width [px] (default: drawn)")
    s.add_argument("--height", type=int, default=None, help="image height [px] (default: drawn)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=run_synth)


def _register_detect(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate detect``."""
    d = sub.add_parser(
        "detect", help="detect the cell and the pipettes in an image, folder or video",
        description="Detect the cytoplasm, holding pipette, injection pipette tip, zona pellucida "
        "and polar body (Fig. 3, steps 1-6). IMAGE may be an image, a folder of images or a "
        "video (per-frame CSV of the polar-body angle). Exits 1 when a structure is not found, "
        "after reporting what was found.",
    )  # fmt: skip
    d.add_argument("image", metavar="IMAGE", help="image file, folder of images, or video")
    d.add_argument(
        "--um-per-px", type=float, default=None, metavar="X",
        help="image scale [µm per pixel], e.g. 0.6 (default: estimated from the cytoplasm's"
        " size and the --species preset's cytoplasm diameter, and printed)",
    )  # fmt: skip
    d.add_argument(
        "--species", default="porcine", metavar="NAME",
        help="species preset (porcine, human, mouse or a TOML path) whose cell size estimates"
        " or checks the scale (default: porcine)",
    )  # fmt: skip
    d.add_argument("--json", action="store_true", help="print the detections as JSON")
    d.add_argument(
        "--out", default=None, metavar="DIR",
        help="write <name>_detection.json, _overlay.png, _abstract.png and _scene.json here "
        "(videos: <name>_angles.csv)",
    )  # fmt: skip
    d.add_argument(
        "--method", choices=("auto", "classical", "learned"), default="auto",
        help="classical = the image-processing steps of Fig. 3, built on the appearance of real"
        " micrographs; learned = the segmentation network (shipped weights or --weights); auto ="
        " classical, and the network's polar body where the classical step finds none and the"
        " network is confident (default: auto, the best of the three on real images)",
    )  # fmt: skip
    d.add_argument(
        "--weights", default=None, metavar="FILE.pt",
        help="--method learned: segmentation-network weights (default: the shipped ones)",
    )  # fmt: skip
    d.add_argument(
        "--every", type=int, default=1, metavar="K", help="videos: every K-th frame (default: 1)"
    )
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=run_detect)


def _register_train(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate train-segmenter``."""
    t = sub.add_parser(
        "train-segmenter", help="train the learned detector on synthetic images",
        description="Train the segmentation network of `detect --method learned` on generated"
        " micrographs (all modalities and species; nothing real). The shipped weights come from"
        " the defaults: cellsim calibrate train-segmenter --seed 0 (1100 updates on 2400 images,"
        " about 23 minutes on one core of the 2-core development machine). The budget is in"
        " updates, so a seed gives the same weights on any machine with the same thread count.",
    )  # fmt: skip
    t.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    t.add_argument("--updates", type=int, default=1100, help="optimiser steps (default: 1100)")
    t.add_argument(
        "--images", type=int, default=2400, help="generated training images (default: 2400)"
    )
    t.add_argument(
        "--out", default=None, metavar="FILE.pt",
        help="weights file (default: the package's calibration/weights/segmenter.pt)",
    )  # fmt: skip
    t.add_argument("--threads", type=int, default=1, help="torch CPU threads (default: 1)")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.set_defaults(func=run_train)


def _register_simulate_log(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate simulate-log``."""
    g = sub.add_parser(
        "simulate-log", help="write a manipulation log from the simulator",
        description="Run a scripted approach/poke/slide sequence in the simulator with the "
        "porcine preset's parameters drawn at random (or fixed by --param) and write the log "
        "(JSON) with the true parameters, for `cellsim calibrate fit`.",
    )  # fmt: skip
    g.add_argument("--out", required=True, metavar="LOG.json", help="log file to write")
    g.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    g.add_argument("--pokes", type=int, default=6, help="number of pokes (default: 6)")
    g.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE",
        help="fix a parameter (repeatable), e.g. --param youngs_modulus_pa=9000",
    )  # fmt: skip
    g.add_argument(
        "--angle-noise-deg", type=float, default=0.0,
        help="noise on the recorded polar angle [deg] (default: 0)",
    )  # fmt: skip
    g.add_argument(
        "--no-geometry", action="store_true",
        help="leave out the simulator's indentation and contact angle (as a tracked video)",
    )  # fmt: skip
    g.set_defaults(func=run_simulate_log)


def _register_fit(sub: argparse._SubParsersAction) -> None:
    """Add ``calibrate fit``."""
    f = sub.add_parser(
        "fit", help="identify the rotation threshold from a manipulation log",
        description="Estimate, from the rotate/no-rotate events of a manipulation log, the "
        "rotation threshold C = mu_H*F_H / (K*sqrt(1+mu_I^2)*sqrt(1+mu_H^2)), K = "
        "(2/pi)*tan(lambda)*E/(1-nu^2): the events fix the stiffness E*tan(lambda)/(1-nu^2) only "
        "relative to the holding friction mu_H*F_H, not each alone. The threshold is converted "
        "to one free parameter (default: Young's modulus), every other parameter fixed from the "
        "porcine priors or --fix.",
    )  # fmt: skip
    f.add_argument("log", metavar="LOG", help="manipulation log (.json, or .csv with --scene)")
    f.add_argument("--scene", default=None, help="scene file with the cell geometry (CSV logs)")
    f.add_argument(
        "--free", default=None, choices=FIT_FREE_PARAMETERS,
        help="parameter to solve for; it cannot also be fixed (default: youngs_modulus_pa)",
    )  # fmt: skip
    f.add_argument(
        "--fix", action="append", default=[], metavar="NAME=VALUE",
        help="a measured parameter value (repeatable), e.g. --fix holding_pressure_pa=4200;"
        " fixing youngs_modulus_pa needs another --free",
    )  # fmt: skip
    f.add_argument(
        "--angle-tol-deg", type=float, default=0.05,
        help="smallest observed turn that counts as a rotation [deg] (default: 0.05; raise it "
        "to about 3x the tracking noise for video)",
    )  # fmt: skip
    f.add_argument("--seed", type=int, default=0, help="bootstrap seed (default: 0)")
    f.add_argument("--json", action="store_true", help="print the result as JSON")
    f.set_defaults(func=run_fit)


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 0


def _progress(args: argparse.Namespace) -> bool:
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def _pairs(items: list[str], flag: str) -> dict[str, float]:
    """Parse repeated ``NAME=VALUE`` parameter flags; each checked against :class:`SimParams`."""
    from cellsim.params import SimParams

    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"{flag} {item!r}: expected NAME=VALUE")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"{flag} {item!r}: {value!r} is not a number") from None
        out[name.strip()] = number
    try:
        SimParams().replace(**out)  # names and ranges, as the fit will use them
    except ValueError as exc:
        raise ValueError(f"{flag}: {exc}") from None
    return out


def _fit_free_parameter(free: str | None, fixed: dict[str, float]) -> str:
    """The parameter ``calibrate fit`` solves for: ``--free``, or the default unless fixed."""
    if free is None:
        free = FIT_FREE_PARAMETERS[0]
        if free in fixed:
            others = ", ".join(FIT_FREE_PARAMETERS[1:])
            raise ValueError(
                f"--fix {free}={fixed[free]:g}: {free} is the parameter the fit solves for by"
                f" default; keep it fixed and choose the one to solve for with --free ({others})"
            )
    elif free in fixed:
        raise ValueError(
            f"--fix {free}={fixed[free]:g} and --free {free} contradict each other: a parameter"
            " is either measured (--fix) or solved for (--free)"
        )
    return free


def _write_png(path: Path, arr: Any) -> None:
    """Encode a PNG in memory and write it atomically."""
    import cv2

    from cellsim.fileio import atomic_write_bytes

    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise OSError(f"cannot encode {path}")
    atomic_write_bytes(path, buf.tobytes())


# ------------------------------------------------------------------------------------------- synth
def run_synth(args: argparse.Namespace) -> int:
    """Write synthetic micrographs, their truth JSON and label maps."""
    import numpy as np
    from tqdm import tqdm

    from calibration.synth import random_style, synthesize
    from cellsim.fileio import atomic_write_text

    if args.n < 1:
        raise ValueError(f"--n {args.n}: need at least 1 image")
    if not 0.0 <= args.hard_case_prob <= 1.0:
        raise ValueError(f"--hard-case-prob {args.hard_case_prob}: expected a value in [0, 1]")
    if (args.width is None) != (args.height is None):
        raise ValueError("--width/--height: give both or neither")
    if args.width is not None and not (300 <= args.width <= 4000 and 300 <= args.height <= 4000):
        raise ValueError("--width/--height: expected 300-4000 px")
    shape = None if args.width is None else (args.height, args.width)
    modality = None if args.modality == "mixed" else args.modality
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    for i in tqdm(range(args.n), desc="synth", disable=not _progress(args)):
        style = random_style(rng, args.hard_case_prob, modality=modality, species=args.species)
        si = synthesize(rng, style, shape, species=args.species)
        name = f"synth_{i:04d}"
        _write_png(out / f"{name}.png", si.image)
        _write_png(out / f"{name}_labels.png", si.labels)
        truth = dict(si.truth, image=f"{name}.png", labels=f"{name}_labels.png")
        atomic_write_text(out / f"{name}.json", json.dumps(truth, indent=1) + "\n")
    print(f"wrote {args.n} images, label maps and truth files to {out}")
    return 0


# ------------------------------------------------------------------------------------------ detect
def run_detect(args: argparse.Namespace) -> int:
    """Detect in an image, a folder or a video."""
    from calibration.pipeline import IMAGE_SUFFIXES, VIDEO_SUFFIXES

    if args.um_per_px is not None and not (args.um_per_px > 0 and args.um_per_px < float("inf")):
        raise ValueError(f"--um-per-px {args.um_per_px}: expected a positive scale in µm per px")
    from cellsim.params import load_preset

    load_preset(args.species)  # an unknown species is refused before any image is read
    if args.every < 1:
        raise ValueError(f"--every {args.every}: expected a positive stride")
    src = Path(args.image)
    if not src.exists():
        raise FileNotFoundError(f"{str(src)!r} not found")
    if src.is_dir():
        files = sorted(
            p
            for p in src.iterdir()
            # the label maps that `calibrate synth` writes beside its images are not micrographs
            if p.suffix.lower() in IMAGE_SUFFIXES and not p.stem.endswith("_labels")
        )
        if not files:
            raise ValueError(f"folder {str(src)!r} has no images ({', '.join(IMAGE_SUFFIXES)})")
        return _detect_folder(files, args)
    if src.suffix.lower() in VIDEO_SUFFIXES:
        return _detect_video(src, args)
    det, img = _detect_file(src, args)
    found = _write_outputs(src, img, det, args)
    if args.json:
        print(json.dumps(det.to_dict() | {"outputs": found}, indent=2))
    else:
        print(_summary(src.name, det))
    if not det.ok:
        print(f"cellsim calibrate: error: {det.failures[0]}", file=sys.stderr)
        return 1
    return 0


def _detect_file(src: Path, args: argparse.Namespace) -> tuple[Any, Any]:
    from calibration.pipeline import detect, load_image

    img = load_image(src)
    try:
        det = detect(
            img, args.um_per_px, method=args.method, species=args.species, weights=args.weights
        )
    except ValueError as exc:
        raise ValueError(f"{src.name}: {exc}") from None
    for w in det.warnings:
        print(f"cellsim calibrate: warning: {src.name}: {w}", file=sys.stderr)
    return det, img


def _summary(name: str, det: Any) -> str:
    s = det.um_per_px
    parts = [f"{name}:"]
    if det.scale_source == "estimated":
        parts.append(f"scale {s:.3g} µm/px (estimated)")
    if det.cytoplasm is not None:
        c = det.cytoplasm
        parts.append(f"cytoplasm r={c.radius_px * s:.1f} µm")
    if det.zona is not None:
        a, b = det.zona.axes_px
        parts.append(f"zona {2 * a * s:.1f}x{2 * b * s:.1f} µm")
    if det.holding_pipette is not None:
        parts.append(f"holding pipette {det.holding_pipette.outer_diameter_px * s:.0f} µm")
    if det.injection_pipette is not None:
        tx, ty = det.injection_pipette.tip_px
        parts.append(f"tip ({tx:.1f}, {ty:.1f}) px")
    if det.polar_body is not None:
        parts.append(f"polar body at {det.polar_body.angle_deg:.1f}°")
    parts.append(f"[{1000 * det.elapsed_s:.0f} ms]")
    return " ".join(parts)


def _write_outputs(src: Path, img: Any, det: Any, args: argparse.Namespace) -> dict[str, str]:
    if args.out is None:
        return {}
    from calibration.detect import DetectionError
    from calibration.pipeline import draw_overlay, scene_from_detection
    from cellsim.fileio import atomic_write_text
    from cellsim.scene import save_scene

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = src.stem
    written: dict[str, str] = {}

    def png(name: str, arr: Any) -> None:
        _write_png(out / name, arr)
        written[name.rsplit("_", 1)[-1].removesuffix(".png")] = str(out / name)

    atomic_write_text(out / f"{stem}_detection.json", json.dumps(det.to_dict(), indent=2) + "\n")
    written["detection"] = str(out / f"{stem}_detection.json")
    png(f"{stem}_overlay.png", draw_overlay(img, det))
    try:
        scene = scene_from_detection(det, {"image": src.name})
    except (DetectionError, ValueError) as exc:
        written["scene_error"] = str(exc)
        return written
    save_scene(scene, out / f"{stem}_scene.json")
    written["scene"] = str(out / f"{stem}_scene.json")
    try:
        png(f"{stem}_abstract.png", _abstract_of(scene))
    except ValueError as exc:  # e.g. the detected tip overlaps the holding pipette
        written["abstract_error"] = str(exc)
    return written


def _abstract_of(scene: Any) -> Any:
    """The abstract frame of a detected scene, also one whose needle is inside the cell.

    An episode cannot start from a needle in the cell (an injection micrograph), but the frame
    is a picture of the detection: it is drawn as detected.
    """
    import math

    from calibration.abstract import abstract_frame
    from cellsim.render import FrameRenderer
    from cellsim.world import StartOverlapError, World, WorldState

    try:
        return abstract_frame(scene)
    except StartOverlapError as exc:
        if "inside the cell" not in str(exc):
            raise
    theta = math.radians(scene.major_axis_angle_deg)
    state = WorldState(
        params=scene.sim_params(None),
        tip_um=scene.pipette_tip_um,
        cell_angle_rad=theta,
        polar_offset_rad=math.radians(scene.polar_angle_deg) - theta,
        moves=0,
    )
    return FrameRenderer().abstract_frame(World.from_state(state))


def _detect_folder(files: list[Path], args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from cellsim.errors import CellsimError

    results: dict[str, Any] = {}
    n_bad = 0
    for f in tqdm(files, desc="detect", disable=not _progress(args)):
        try:
            det, img = _detect_file(f, args)
        except (CellsimError, ValueError) as exc:
            n_bad += 1
            results[f.name] = {"error": str(exc)}
            if not args.json:
                print(f"{f.name}: error: {exc}")
            continue
        found = _write_outputs(f, img, det, args)
        results[f.name] = det.to_dict() | {"outputs": found}
        if not det.ok:
            n_bad += 1
        if not args.json:
            print(_summary(f.name, det) + ("" if det.ok else f" — {det.failures[0]}"))
    if args.json:
        print(json.dumps(results, indent=2))
    if n_bad:
        print(
            f"cellsim calibrate: error: {n_bad} of {len(files)} images had a structure not found",
            file=sys.stderr,
        )
        return 1
    return 0


def _detect_video(src: Path, args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from calibration.track import detect_video, video_csv
    from cellsim.fileio import atomic_write_text

    frames = detect_video(
        src, args.um_per_px, method=args.method, species=args.species, every=args.every
    )
    rows = []
    for i, det in tqdm(
        frames,
        desc="frames",
        disable=not _progress(args),
    ):
        rows.append((i, det))
    text = video_csv(rows)
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / f"{src.stem}_angles.csv", text)
    if args.json:
        print(json.dumps([{"frame": i} | d.to_dict() for i, d in rows], indent=2))
    elif args.out is None:
        sys.stdout.write(text)
    n_miss = sum(d.polar_body is None for _, d in rows)
    print(f"{src.name}: {len(rows)} frames, polar body found in {len(rows) - n_miss}")
    if n_miss:
        print(
            f"cellsim calibrate: error: polar body not found in {n_miss} of {len(rows)} frames",
            file=sys.stderr,
        )
        return 1
    return 0


# ------------------------------------------------------------------------------------------- train
def run_train(args: argparse.Namespace) -> int:
    """Train the segmentation network of the learned detector."""
    from calibration.segment import TrainConfig, default_weights_path, train_segmenter

    for name in ("updates", "images", "threads"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} {getattr(args, name)}: expected a positive integer")
    out = Path(args.out) if args.out else default_weights_path()
    cfg = TrainConfig(n_images=args.images, updates=args.updates, threads=args.threads)
    res = train_segmenter(out, seed=args.seed, config=cfg, progress=_progress(args))
    iou = ", ".join(f"{k} {v:.2f}" for k, v in res["val_iou"].items())
    print(f"wrote {out}: {cfg.updates} updates in {res['wall_s']:.0f} s; validation IoU {iou}")
    if res["onnx_path"] is not None:
        print(f"wrote {res['onnx_path']} (the network for detection, run without torch)")
    else:
        print("no ONNX export (pip install onnx): detection with these weights imports torch")
    return 0


# -------------------------------------------------------------------------------------------- logs
def run_simulate_log(args: argparse.Namespace) -> int:
    """Write a simulated manipulation log."""
    import numpy as np

    from calibration.fit import ManipulationLog, save_log, simulate_log
    from cellsim.params import load_preset

    if args.pokes < 1:
        raise ValueError(f"--pokes {args.pokes}: need at least 1")
    rng = np.random.default_rng(args.seed)
    params = load_preset("porcine").ranges.sample(rng).replace(**_pairs(args.param, "--param"))
    log = simulate_log(params, rng, n_pokes=args.pokes, angle_noise_deg=args.angle_noise_deg)
    if args.no_geometry:
        log = ManipulationLog(log.scene, log.tip_um, log.polar_angle_deg, None, None, log.truth)
    save_log(log, args.out)
    print(f"wrote {len(log.tip_um)} steps to {args.out}")
    return 0


def run_fit(args: argparse.Namespace) -> int:
    """Fit the rotation threshold of a log."""
    from calibration.fit import fit_log, identifiable_combination, load_log
    from cellsim.params import SimParams
    from cellsim.scene import load_scene

    fixed = _pairs(args.fix, "--fix")
    free = _fit_free_parameter(args.free, fixed)
    scene = load_scene(args.scene) if args.scene else None
    log = load_log(args.log, scene)
    res = fit_log(
        log, fixed=fixed, free=free, angle_tol_deg=args.angle_tol_deg, seed=args.seed
    )  # fmt: skip
    out = res.to_dict()
    if log.truth:
        truth = SimParams().replace(**{k: v for k, v in log.truth.items()})
        out["truth_threshold_um2"] = identifiable_combination(truth)
        out[f"truth_{free}"] = float(log.truth.get(free, float("nan")))
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    lo, hi = res.threshold_ci95_um2
    print(
        f"rotation threshold C = {res.threshold_um2:.3f} µm² (95% {lo:.3f}-{hi:.3f}),"
        f" threshold depth {res.threshold_depth_um:.2f} µm at the best contact angle;"
        f" {res.n_rotate} of {res.n_events} contact events rotated"
    )
    vlo, vhi = res.ci95
    print(f"{res.free_parameter} = {res.value:.6g} (95% {vlo:.6g}-{vhi:.6g}), others fixed")
    if "truth_threshold_um2" in out:
        print(f"(log truth: C = {out['truth_threshold_um2']:.3f} µm²)")
    return 0
