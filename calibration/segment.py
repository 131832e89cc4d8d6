"""A learned detector: a small U-Net that segments the whole micrograph, and fits on its masks.

The network labels every pixel of the grey image, resampled to a fixed scale
(:attr:`NetConfig.net_um_per_px`) and normalised per image (median subtracted, divided by a
robust spread), with one of the six classes of :data:`calibration.synth.CLASSES`: background,
cytoplasm, zona, holding pipette, injection pipette and polar body. It is trained only on the
project's generator (:func:`calibration.synth.synthesize`), see :func:`train_segmenter`.

:func:`detect_learned` turns the probability maps into the step results of
:mod:`calibration.detect` and :mod:`calibration.polar_body` (ellipse and circle fits to the
mask boundaries) with a per-structure status. Pixel coordinates are those of the input image (x
right, y down, pixel centres at integers); angles are in the world convention (counter-clockwise
from +x, y up).

Training the shipped weights (``calibration/weights/segmenter.pt``; 2400 images, 1100 updates
of 12 crops of 144 x 144 px, one CPU thread, 23 min wall time on a shared 2-core machine)::

    cellsim calibrate train-segmenter --seed 0

Training also exports the network to ONNX (``segmenter.onnx`` beside the checkpoint), which
detection runs through OpenCV's dnn module (:class:`OnnxSegmenter`): the same probabilities, and
detection never imports torch. torch is imported lazily, only to train, to export or to run a
checkpoint given by path.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import Cytoplasm, HoldingPipette, InjectionPipette, Zona
from calibration.polar_body import PolarBody
from cellsim.errors import CellsimError

__all__ = [
    "STRUCTURES",
    "WEIGHTS_FORMAT",
    "DetectConfig",
    "NetConfig",
    "Segmenter",
    "TrainConfig",
    "default_weights_path",
    "detect_learned",
    "fit_structures",
    "learned_polar_body",
    "normalise",
    "train_segmenter",
]

WEIGHTS_FORMAT = "cellsim-segmenter/1"
"""Format tag stored in the checkpoint."""
STRUCTURES = ("cytoplasm", "holding_pipette", "injection_pipette", "zona", "polar_body")
"""Keys of the results and statuses of :func:`detect_learned`."""
N_CLASSES = 6
BG, CYTO, ZONA, HOLD, INJ, PB = range(N_CLASSES)
TRAIN_SEED_TAG = 1
"""Training image ``i`` of seed ``s`` is drawn from ``numpy.random.default_rng([1, s, i])``."""
SPECIES_CYCLE = ("porcine", "human", "mouse")
POLAR_BODY_REACH_UM = 60.0
"""Farthest a polar body's centre can be outside the cytoplasm [µm]."""
_WINDOW_MARGIN_UM = 30.0
"""Context around that reach that :func:`learned_polar_body` gives the network [µm]."""


@dataclass(frozen=True)
class NetConfig:
    """Architecture and input scale of the segmentation network.

    Attributes
    ----------
    net_um_per_px : float
        Scale the image is resampled to before the network [µm / px].
    channels : tuple of int
        Feature channels of the U-Net's levels (full resolution first); each further level halves
        the resolution, so inputs are padded to a multiple of ``2 ** (len(channels) - 1)``.
    """

    net_um_per_px: float = 1.5
    channels: tuple[int, ...] = (8, 16, 32, 64, 128)

    @property
    def multiple_px(self) -> int:
        """Input sides are padded to a multiple of this [px]."""
        return 2 ** (len(self.channels) - 1)


@dataclass(frozen=True)
class TrainConfig:
    """Training set, augmentation and optimiser settings of :func:`train_segmenter`.

    Attributes
    ----------
    n_images : int
        Generated images (one in twenty is held out for validation).
    updates : int
        Optimiser steps (the training budget).
    batch_size : int
        Crops per step.
    crop_px : int
        Side of the training crops at the network scale [px].
    lr : float
        Peak AdamW learning rate (one-cycle schedule).
    weight_decay : float
        AdamW weight decay.
    scale_jitter : float
        Relative error of the assumed scale drawn per image (log-uniform, ±).
    tight_crop_prob : float
        Probability of a crop that cuts the scene closely (the rest padded with the median).
    blank_prob : float
        Probability of a blank (noise, gradient) all-background sample.
    dice_weight : float
        Weight of the soft Dice loss of the small classes (pipettes, polar body).
    threads : int
        Torch CPU threads (1: on a shared 2-core machine, 2 threads ran each update about twice
        as slowly as 1).
    """

    n_images: int = 2400
    updates: int = 1100
    batch_size: int = 12
    crop_px: int = 144
    lr: float = 3e-3
    weight_decay: float = 1e-4
    scale_jitter: float = 0.12
    tight_crop_prob: float = 0.3
    blank_prob: float = 0.03
    dice_weight: float = 0.5
    threads: int = 1


def default_weights_path() -> Path:
    """Path of the shipped weights (which may be absent in a source tree)."""
    return Path(str(resources.files("calibration") / "weights" / "segmenter.pt"))


def _torch() -> Any:
    from cellsim.errors import require

    return require("torch", "calibration")


# --------------------------------------------------------------------------------------------
# preprocessing


def _gray(image: NDArray[Any]) -> NDArray[np.float32]:
    """Grey float32 of a grey, BGR or BGRA image (uniform images allowed)."""
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] in (3, 4):
        code = cv2.COLOR_BGR2GRAY if arr.shape[2] == 3 else cv2.COLOR_BGRA2GRAY
        arr = cv2.cvtColor(arr.astype(np.float32), code)
    elif arr.ndim == 3 and arr.shape[2] == 1:
        arr = arr[:, :, 0]
    if arr.ndim != 2 or min(arr.shape) < 8:
        raise ValueError(f"image: expected a grey or colour image, got shape {arr.shape}")
    return arr.astype(np.float32)


def _resample(img: NDArray[Any], factor: float) -> NDArray[Any]:
    """Resize by ``factor`` (area when shrinking); the output side is ``round(side * factor)``."""
    h, w = img.shape[:2]
    size = (max(8, round(w * factor)), max(8, round(h * factor)))
    interp = cv2.INTER_AREA if factor < 1.0 else cv2.INTER_LINEAR
    return cv2.resize(img, size, interpolation=interp)


def normalise(img: NDArray[Any]) -> NDArray[np.float32]:
    """Subtract the median, divide by a robust spread ((p98 - p2) / 4, at least 1 grey level).

    Parameters
    ----------
    img : ndarray, shape (H, W)
        Grey image at the network scale.

    Returns
    -------
    ndarray of float32, shape (H, W)
        Normalised image, clipped to [-8, 8].
    """
    g = np.asarray(img, dtype=np.float32)
    lo, med, hi = np.percentile(g, [2.0, 50.0, 98.0])
    spread = max(float(hi - lo) / 4.0, 1.0)
    return np.clip((g - np.float32(med)) / np.float32(spread), -8.0, 8.0).astype(np.float32)


def _labels_at_scale(labels: NDArray[np.uint8], factor: float) -> NDArray[np.uint8]:
    """Resample a label map by area-averaged one-hot votes (thin structures survive)."""
    votes = [_resample((labels == c).astype(np.float32), factor) for c in range(N_CLASSES)]
    stack = np.stack(votes)
    stack[1:] *= 1.15  # a thin needle or pipette wall wins a tie with the background
    return np.argmax(stack, axis=0).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# network


def _build_unet(channels: tuple[int, ...]) -> Any:
    """U-Net: double 3x3 conv blocks, max-pool down, transposed-conv up, 6 logits per pixel."""
    torch = _torch()
    nn = torch.nn

    def block(cin: int, cout: int) -> Any:
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    class _UNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.enc = nn.ModuleList()
            cin = 1
            for c in channels:
                self.enc.append(block(cin, c))
                cin = c
            self.up, self.dec = nn.ModuleList(), nn.ModuleList()
            for c in reversed(channels[:-1]):
                self.up.append(nn.ConvTranspose2d(cin, c, 2, stride=2))
                self.dec.append(block(2 * c, c))
                cin = c
            self.head = nn.Conv2d(cin, N_CLASSES, 1)

        def forward(self, x: Any) -> Any:
            skips = []
            for i, enc in enumerate(self.enc):
                x = enc(x if i == 0 else nn.functional.max_pool2d(x, 2))
                skips.append(x)
            for up, dec, skip in zip(self.up, self.dec, reversed(skips[:-1]), strict=True):
                x = dec(torch.cat([up(x), skip], dim=1))
            return self.head(x)

    return _UNet()


def _network_input(gray: NDArray[Any], factor: float) -> NDArray[np.float32]:
    """The image resampled to the network scale by ``factor`` and normalised (:func:`normalise`)."""
    if not (math.isfinite(factor) and factor > 0):
        raise ValueError(f"um_per_px: expected a positive number, got {factor!r}")
    return normalise(_resample(_gray(gray), factor))


def _pad_to(x: NDArray[np.float32], multiple: int) -> NDArray[np.float32]:
    """Pad at the bottom and right with zeros (the normalised median) to a multiple of sides."""
    h, w = x.shape
    ph, pw = (-h) % multiple, (-w) % multiple
    return np.pad(x, ((0, ph), (0, pw))) if ph or pw else x


class Segmenter:
    """A trained segmentation network with its preprocessing.

    Parameters
    ----------
    model : torch.nn.Module
        The U-Net (put in eval mode).
    net : NetConfig
        Its architecture and input scale.
    meta : dict, optional
        Training record stored with the weights.
    """

    def __init__(self, model: Any, net: NetConfig, meta: dict[str, Any] | None = None) -> None:
        self.model = model.eval()
        self.net = net
        self.meta = dict(meta or {})

    @classmethod
    def load(cls, path: str | Path | None = None) -> Segmenter:
        """Load weights written by :func:`train_segmenter` (default: the shipped weights).

        Raises
        ------
        FileNotFoundError
            If the file does not exist.
        ValueError
            If it is not a segmenter checkpoint of this format.
        """
        torch = _torch()
        p = Path(path) if path is not None else default_weights_path()
        if not p.is_file():
            raise FileNotFoundError(f"segmenter weights not found: {p}")
        data = torch.load(p, map_location="cpu", weights_only=True)
        if not isinstance(data, dict) or data.get("format") != WEIGHTS_FORMAT:
            raise ValueError(f"{p}: not a {WEIGHTS_FORMAT} checkpoint")
        net = NetConfig(**{**data["net"], "channels": tuple(data["net"]["channels"])})
        model = _build_unet(net.channels)
        model.load_state_dict({k: v.float() for k, v in data["state_dict"].items()})
        return cls(model, net, data.get("meta"))

    def scale_factor(self, um_per_px: float) -> float:
        """Resampling factor from the input image to the network scale."""
        return float(um_per_px) / self.net.net_um_per_px

    def predict(self, gray: NDArray[Any], um_per_px: float) -> NDArray[np.float32]:
        """Class probabilities of every pixel at the network scale.

        Parameters
        ----------
        gray : ndarray, shape (H, W) or (H, W, 3)
            The micrograph (grey or BGR).
        um_per_px : float
            Its scale [µm / px].

        Returns
        -------
        ndarray of float32, shape (6, H', W')
            Softmax probabilities; ``H' = round(H * f)``, ``W' = round(W * f)`` with
            ``f = um_per_px / net_um_per_px`` (:meth:`scale_factor`).
        """
        return self.forward(_network_input(gray, self.scale_factor(um_per_px)))

    def forward(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        """Class probabilities of a normalised image at the network scale, shape (6, H, W)."""
        torch = _torch()
        h, w = x.shape
        xp = _pad_to(x, self.net.multiple_px)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # a few hundred pixels a side: more threads only add overhead
        try:
            with torch.inference_mode():
                logits = self.model(torch.from_numpy(np.ascontiguousarray(xp))[None, None])
                prob = torch.softmax(logits[0, :, :h, :w], dim=0)
        finally:
            torch.set_num_threads(threads)
        return prob.numpy().astype(np.float32)


# --------------------------------------------------------------------------------------------
# training data


def _draw_training_image(
    rng: np.random.Generator, net: NetConfig, cfg: TrainConfig
) -> tuple[NDArray[np.uint8], NDArray[np.uint8]]:
    """One generated image and its label map at the network scale (scale error jittered)."""
    from calibration.synth import random_style, synthesize

    species = SPECIES_CYCLE[int(rng.integers(len(SPECIES_CYCLE)))]
    si = synthesize(rng, random_style(rng, species=species), species=species)
    jitter = math.exp(rng.uniform(-1.0, 1.0) * math.log1p(cfg.scale_jitter))
    f = si.style.um_per_px / (net.net_um_per_px * jitter)
    img = np.clip(np.rint(_resample(si.image.astype(np.float32), f)), 0, 255).astype(np.uint8)
    return img, _labels_at_scale(si.labels, f)


def _make_dataset(
    seed: int, net: NetConfig, cfg: TrainConfig, progress: bool = False
) -> list[tuple[NDArray[np.uint8], NDArray[np.uint8]]]:
    """The training images, image ``i`` from ``default_rng([TRAIN_SEED_TAG, seed, i])``."""
    out = []
    for i in range(cfg.n_images):
        out.append(_draw_training_image(np.random.default_rng([TRAIN_SEED_TAG, seed, i]), net, cfg))
        if progress and (i + 1) % 200 == 0:
            print(f"  generated {i + 1}/{cfg.n_images} images", flush=True)
    return out


def _photometric(rng: np.random.Generator, img: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Gamma, blur, normalisation, noise and a linear ramp (in units of the spread)."""
    g = img.astype(np.float32) / np.float32(255.0)
    g = np.power(np.clip(g, 1e-3, 1.0), np.float32(math.exp(rng.uniform(-0.5, 0.5))))
    if rng.random() < 0.3:
        g = cv2.GaussianBlur(g, (0, 0), float(rng.uniform(0.3, 1.2)))
    x = normalise(g * np.float32(255.0))
    h, w = x.shape
    if rng.random() < 0.5:
        x = x + rng.normal(0.0, rng.uniform(0.02, 0.25), x.shape).astype(np.float32)
    if rng.random() < 0.3:
        ang = rng.uniform(0.0, 2.0 * math.pi)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        ramp = (xx * math.cos(ang) + yy * math.sin(ang)) / max(h, w, 1)
        x = x + np.float32(rng.uniform(0.0, 0.8)) * ramp.astype(np.float32)
    return x.astype(np.float32)


def _crop_sample(
    rng: np.random.Generator, img: NDArray[np.uint8], lab: NDArray[np.uint8], cfg: TrainConfig
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """A random crop (y-flipped half the time, never x), augmented and padded to crop_px."""
    c = cfg.crop_px
    h, w = img.shape
    ch, cw = min(h, c), min(w, c)
    if rng.random() < cfg.tight_crop_prob:
        ch = int(rng.integers(max(8, int(0.55 * ch)), ch + 1))
        cw = int(rng.integers(max(8, int(0.55 * cw)), cw + 1))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    im, lb = img[y0 : y0 + ch, x0 : x0 + cw], lab[y0 : y0 + ch, x0 : x0 + cw]
    if rng.random() < 0.5:
        im, lb = im[::-1], lb[::-1]
    x = _photometric(rng, np.ascontiguousarray(im))
    px, py = int(rng.integers(0, c - cw + 1)), int(rng.integers(0, c - ch + 1))
    xo = np.zeros((c, c), np.float32)
    yo = np.zeros((c, c), np.int64)
    xo[py : py + ch, px : px + cw] = x
    yo[py : py + ch, px : px + cw] = lb
    return xo, yo


def _blank_sample(rng: np.random.Generator, c: int) -> tuple[NDArray[np.float32], NDArray]:
    """Noise over a smooth gradient, all background."""
    yy, xx = np.mgrid[0:c, 0:c].astype(np.float32) / np.float32(c)
    img = rng.uniform(30, 240) + rng.uniform(-20, 20) * xx + rng.uniform(-20, 20) * yy
    img = img + rng.normal(0.0, rng.uniform(0.5, 6.0), (c, c))
    return normalise(np.clip(img, 0, 255)), np.zeros((c, c), np.int64)


def _batch(
    rng: np.random.Generator, data: list, cfg: TrainConfig
) -> tuple[NDArray[np.float32], NDArray[np.int64]]:
    """A training batch of crops (N, 1, c, c) and labels (N, c, c)."""
    xs, ys = [], []
    for _ in range(cfg.batch_size):
        if rng.random() < cfg.blank_prob:
            x, y = _blank_sample(rng, cfg.crop_px)
        else:
            img, lab = data[int(rng.integers(len(data)))]
            x, y = _crop_sample(rng, img, lab, cfg)
        xs.append(x)
        ys.append(y)
    return np.stack(xs)[:, None], np.stack(ys)


# --------------------------------------------------------------------------------------------
# training


def _loss(torch: Any, logits: Any, target: Any, dice_weight: float) -> Any:
    """Cross-entropy plus a soft Dice term of the small classes (pipettes, polar body)."""
    ce = torch.nn.functional.cross_entropy(logits, target)
    p = torch.softmax(logits, dim=1)[:, [HOLD, INJ, PB]]
    t = torch.stack([target == c for c in (HOLD, INJ, PB)], dim=1).float()
    inter = (p * t).sum(dim=(0, 2, 3))
    dice = 1.0 - (2.0 * inter + 1.0) / (p.sum(dim=(0, 2, 3)) + t.sum(dim=(0, 2, 3)) + 1.0)
    return ce + dice_weight * dice.mean()


def _validation_iou(model: Any, val: list, net: NetConfig) -> dict[str, float]:
    """Per-class IoU over the held-out images (whole images, padded)."""
    from calibration.synth import CLASSES

    torch = _torch()
    inter, union = np.zeros(N_CLASSES), np.zeros(N_CLASSES)
    model.eval()
    with torch.inference_mode():
        for img, lab in val:
            x = _pad_to(normalise(img), net.multiple_px)
            out = model(torch.from_numpy(x)[None, None])[0, :, : lab.shape[0], : lab.shape[1]]
            pred = out.argmax(0).numpy()
            for c in range(N_CLASSES):
                inter[c] += np.sum((pred == c) & (lab == c))
                union[c] += np.sum((pred == c) | (lab == c))
    return {CLASSES[c]: float(inter[c] / max(union[c], 1.0)) for c in range(N_CLASSES)}


def _optimise(model: Any, data: list, cfg: TrainConfig, seed: int, progress: bool) -> list[float]:
    """Run ``cfg.updates`` AdamW steps on random crops; return the per-step losses."""
    torch = _torch()
    rng = np.random.default_rng([TRAIN_SEED_TAG, seed, 1 << 30])
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.lr, total_steps=max(cfg.updates, 2), pct_start=0.15
    )
    losses: list[float] = []
    t0 = time.perf_counter()
    model.train()
    for step in range(cfg.updates):
        xb, yb = _batch(rng, data, cfg)
        loss = _loss(torch, model(torch.from_numpy(xb)), torch.from_numpy(yb), cfg.dice_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
        if progress and (step + 1) % 50 == 0:
            recent = float(np.mean(losses[-50:]))
            print(f"  update {step + 1}/{cfg.updates} loss {recent:.4f} "
                  f"({time.perf_counter() - t0:.0f} s)", flush=True)  # fmt: skip
    return losses


def _save_checkpoint(
    out_path: str | Path, model: Any, net: NetConfig, cfg: TrainConfig, meta: dict[str, Any]
) -> None:
    """Write the checkpoint dict (format tag, configs, float32 weights, record) atomically."""
    from cellsim.fileio import atomic_path

    torch = _torch()
    ckpt = {
        "format": WEIGHTS_FORMAT,
        "net": {**dataclasses.asdict(net), "channels": list(net.channels)},
        "config": dataclasses.asdict(cfg),
        "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
        "meta": meta,
    }
    with atomic_path(out_path) as tmp:
        torch.save(ckpt, tmp)


def train_segmenter(
    out_path: str | Path,
    *,
    seed: int = 0,
    config: TrainConfig | None = None,
    net: NetConfig | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Train the segmentation network on generated images and write its checkpoint atomically.

    The training set (``config.n_images`` images of the three species, scale jittered,
    resampled to the network scale, kept in memory as uint8) is generated once; each update
    draws random crops with augmentation (y flips only, gamma, blur, noise, ramps, tight crops,
    blank samples). The budget is ``config.updates`` optimiser steps; everything is seeded by
    ``seed``, so a run is deterministic for a given thread count.

    Parameters
    ----------
    out_path : path-like
        Checkpoint to write (``torch.save`` of a dict: ``format``, ``net``, ``config``,
        ``state_dict``, ``meta``; loadable with ``weights_only=True``).
    seed : int, default 0
        Seeds the generator, the crops and torch.
    config : TrainConfig, optional
        Training settings (defaults: :class:`TrainConfig`).
    net : NetConfig, optional
        Architecture and scale (defaults: :class:`NetConfig`).
    progress : bool, default False
        Print progress lines.

    Returns
    -------
    dict
        ``losses`` (per update), ``val_iou`` (per class), ``wall_s``, ``n_params`` and
        ``onnx_path``: the network exported next to the checkpoint for detection without torch
        (:class:`OnnxSegmenter`), when the architecture is the default and the ``onnx`` package
        is installed; else None.
    """
    torch = _torch()
    cfg, net = config or TrainConfig(), net or NetConfig()
    if cfg.n_images < 2 or cfg.updates < 1:
        raise ValueError("train_segmenter: need n_images >= 2 and updates >= 1")
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    torch.set_num_threads(max(1, cfg.threads))
    data = _make_dataset(seed, net, cfg, progress)
    n_val = max(1, cfg.n_images // 20)
    val, train = data[:n_val], data[n_val:]
    t_data = time.perf_counter() - t0
    model = _build_unet(net.channels)
    losses = _optimise(model, train, cfg, seed, progress)
    val_iou = _validation_iou(model, val, net)
    wall = time.perf_counter() - t0
    n_params = int(sum(p.numel() for p in model.parameters()))
    meta = {
        "seed": int(seed),
        "updates": int(cfg.updates),
        "wall_s": float(wall),
        "data_s": float(t_data),
        "final_loss": float(np.mean(losses[-50:])),
        "val_iou": val_iou,
        "n_params": n_params,
        "torch": str(torch.__version__),
        "command": (
            f"cellsim calibrate train-segmenter --out {out_path} --seed {seed}"
            f" --updates {cfg.updates} --images {cfg.n_images} --threads {cfg.threads}"
        ),
    }
    _save_checkpoint(out_path, model, net, cfg, meta)
    onnx_path = None
    if net == NetConfig() and importlib.util.find_spec("onnx") is not None:
        onnx_path = export_onnx(Segmenter(model, net, meta), Path(out_path).with_suffix(".onnx"))
    _CACHE.clear()
    return {
        "losses": losses,
        "val_iou": val_iou,
        "wall_s": wall,
        "n_params": n_params,
        "onnx_path": onnx_path,
    }


def default_onnx_path() -> Path:
    """Path of the shipped network exported to ONNX (run by OpenCV, without torch)."""
    return default_weights_path().with_suffix(".onnx")


def export_onnx(segmenter: Segmenter, out_path: str | Path) -> Path:
    """Export a segmenter of the default architecture to ONNX, for :class:`OnnxSegmenter`.

    Parameters
    ----------
    segmenter : Segmenter
        The network; its :class:`NetConfig` must be the default (the ONNX file carries no
        configuration, and :class:`OnnxSegmenter` assumes the default's input scale).
    out_path : path-like
        The ``.onnx`` file to write.

    Returns
    -------
    Path

    Raises
    ------
    CellsimError
        If the ``onnx`` package (needed by torch's exporter) is missing.
    ValueError
        If the network's configuration is not the default.
    """
    torch = _torch()
    if segmenter.net != NetConfig():
        raise ValueError("export_onnx: only the default NetConfig can be exported")
    try:
        import onnx  # noqa: F401  (torch's exporter needs it)
    except ImportError:
        raise CellsimError(
            "exporting the segmenter to ONNX needs the onnx package: pip install onnx"
        ) from None
    out = Path(out_path)
    m = segmenter.model.eval()
    side = 4 * segmenter.net.multiple_px
    x = torch.zeros(1, 1, side, side)
    torch.onnx.export(
        m, x, str(out), dynamo=False, input_names=["x"], output_names=["logits"],
        dynamic_axes={"x": {2: "h", 3: "w"}, "logits": {2: "h", 3: "w"}}, opset_version=17,
    )  # fmt: skip
    return out


class OnnxSegmenter:
    """The exported network run by OpenCV's dnn module: the same predictions, no torch.

    Parameters
    ----------
    path : path-like
        An ``.onnx`` file written by :func:`export_onnx`.
    """

    def __init__(self, path: str | Path) -> None:
        p = Path(path)
        if not p.is_file():
            raise FileNotFoundError(f"segmenter weights not found: {p}")
        self.net = NetConfig()
        self._dnn = cv2.dnn.readNetFromONNX(str(p))

    def scale_factor(self, um_per_px: float) -> float:
        """Resampling factor from the input image to the network scale."""
        return float(um_per_px) / self.net.net_um_per_px

    def predict(self, gray: NDArray[Any], um_per_px: float) -> NDArray[np.float32]:
        """Class probabilities at the network scale, as :meth:`Segmenter.predict`."""
        return self.forward(_network_input(gray, self.scale_factor(um_per_px)))

    def forward(self, x: NDArray[np.float32]) -> NDArray[np.float32]:
        """Class probabilities of a normalised image at the network scale, shape (6, H, W)."""
        h, w = x.shape
        xp = _pad_to(x, self.net.multiple_px)
        self._dnn.setInput(np.ascontiguousarray(xp[None, None], dtype=np.float32))
        logits = self._dnn.forward()[0, :, :h, :w]
        e = np.exp(logits - logits.max(axis=0, keepdims=True))
        return (e / e.sum(axis=0, keepdims=True)).astype(np.float32)


_CACHE: dict[str, Segmenter | OnnxSegmenter] = {}


def _cached(path: str | Path | None) -> Segmenter | OnnxSegmenter:
    """The segmenter of ``path``, loaded once per process.

    With no path, the shipped network runs through OpenCV (:class:`OnnxSegmenter`) when its
    ONNX export is there, so that detection never imports torch; a ``.onnx`` path does the same;
    any other path is a torch checkpoint.
    """
    if path is None and default_onnx_path().is_file():
        path = default_onnx_path()
    key = str(Path(path) if path is not None else default_weights_path())
    if key not in _CACHE:
        is_onnx = key.endswith(".onnx")
        _CACHE[key] = OnnxSegmenter(key) if is_onnx else Segmenter.load(key)
    return _CACHE[key]


# --------------------------------------------------------------------------------------------
# geometry on the masks


@dataclass(frozen=True)
class DetectConfig:
    """Thresholds and plausible sizes of :func:`detect_learned` (units in the names).

    Attributes
    ----------
    min_score : float
        A structure scoring below this is reported absent.
    cytoplasm_radius_um, zona_semi_axis_um : tuple of float
        Plausible equal-area cytoplasm radius and zona semi-axes [µm].
    holding_height_um, needle_diameter_um, polar_body_radius_um : tuple of float
        Plausible holding-pipette height, needle outer diameter and polar-body radius [µm].
    needle_tip_shift_um : tuple of float
        Correction added to the needle's leftmost mask point, along the shank and towards its
        world-up side [µm]: the network's mask misses the thin glass at the very tip (median
        offset on generated images of seeds ``default_rng([3, i])``, i < 60, which neither
        training nor the benchmark uses).
    fine_max_px : int
        The probabilities are upsampled (up to 4x) so the longer side has at most this many
        pixels before the boundaries are traced.
    """

    min_score: float = 0.5
    cytoplasm_radius_um: tuple[float, float] = (15.0, 100.0)
    zona_semi_axis_um: tuple[float, float] = (25.0, 130.0)
    holding_height_um: tuple[float, float] = (20.0, 320.0)
    needle_diameter_um: tuple[float, float] = (2.0, 40.0)
    polar_body_radius_um: tuple[float, float] = (2.5, 18.0)
    needle_tip_shift_um: tuple[float, float] = (-2.0, -2.3)
    fine_max_px: int = 1200


@dataclass(frozen=True)
class _Maps:
    """Upsampled class probabilities and the map from their pixels to the input image's."""

    prob: NDArray[np.float32]  # (6, Hf, Wf)
    sx: float  # input px per fine px, x
    sy: float  # input px per fine px, y
    um_per_px: float  # input scale [µm / px]

    def to_input(self, a: Any, b: Any) -> tuple[Any, Any]:
        """Input-image coordinates of fine-grid pixel coordinates (pixel centres)."""
        return (np.asarray(a) + 0.5) * self.sx - 0.5, (np.asarray(b) + 0.5) * self.sy - 0.5

    def mask(self, *classes: int) -> NDArray[np.uint8]:
        """Pixels where the summed probability of ``classes`` exceeds 1/2."""
        return (self.prob[list(classes)].sum(axis=0) > 0.5).astype(np.uint8)


def _fine_maps(
    prob: NDArray[np.float32], shape: tuple[float, float], um: float, k_max: int
) -> _Maps:
    """Upsample the network-scale probabilities by an integer factor (bilinear).

    ``shape`` is the (H, W) the probabilities cover, in the input image's pixels.
    """
    _, hn, wn = prob.shape
    k = int(np.clip(k_max // max(hn, wn), 1, 4))
    fine = np.stack([cv2.resize(p, (wn * k, hn * k), interpolation=cv2.INTER_LINEAR) for p in prob])
    h, w = shape
    return _Maps(fine, w / (wn * k), h / (hn * k), um)


def _plausible(value: float, lo_hi: tuple[float, float]) -> float:
    """1 inside the interval, falling off as the squared ratio outside it."""
    lo, hi = lo_hi
    if value <= 0:
        return 0.0
    return float(min(1.0, value / lo, hi / value) ** 2)


def _components(mask: NDArray[np.uint8]) -> tuple[int, NDArray[np.int32], NDArray[np.int32]]:
    """Connected components (8-connected): count, label image, stats."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    return n, lab, stats


def _filled(mask: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The mask with the holes of its components filled (a ring becomes a disc)."""
    cs, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = np.zeros_like(mask)
    cv2.drawContours(out, cs, -1, 1, thickness=-1)
    return out


def _outline(comp: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Outer boundary pixels (x, y) of a component, holes ignored."""
    cs, _ = cv2.findContours(comp.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return max(cs, key=len)[:, 0, :].astype(np.float64)


def _on_hull(pts: NDArray[np.float64], tol_px: float) -> NDArray[np.bool_]:
    """Boundary points within ``tol_px`` of the convex hull (drops notches and dents)."""
    hull = cv2.convexHull(pts.astype(np.float32))[:, 0, :].astype(np.float64)
    p0, p1 = hull, np.roll(hull, -1, axis=0)
    seg = p1 - p0
    t = ((pts[:, None, :] - p0[None]) * seg[None]).sum(-1) / np.maximum((seg * seg).sum(-1), 1e-9)
    near = p0[None] + np.clip(t, 0.0, 1.0)[..., None] * seg[None]
    d = np.sqrt(((pts[:, None, :] - near) ** 2).sum(-1)).min(axis=1)
    return d <= tol_px


def _inside_frame(pts: NDArray[np.float64], shape: tuple[int, int]) -> NDArray[np.bool_]:
    """Points at least 2 px from the image border (the border cuts, it is no edge)."""
    h, w = shape
    x, y = pts[:, 0], pts[:, 1]
    return (x > 1) & (y > 1) & (x < w - 2) & (y < h - 2)


def _fit_ellipse(maps: _Maps, pts: NDArray[np.float64]) -> tuple[Any, ...]:
    """Ellipse through fine-grid boundary pixels, in input pixels, pushed out by half a pixel.

    Returns ``(cx, cy, semi_major, semi_minor, world_angle_deg)``.
    """
    x, y = maps.to_input(pts[:, 0], pts[:, 1])
    (cx, cy), (w, h), ang = cv2.fitEllipse(np.stack([x, y], axis=1).astype(np.float32))
    half = 0.25 * (maps.sx + maps.sy)
    major, minor, theta = (w, h, ang) if w >= h else (h, w, ang + 90.0)
    world = (-theta) % 180.0
    world = world - 180.0 if world > 90.0 else world
    return float(cx), float(cy), 0.5 * major + half, 0.5 * minor + half, float(world)


def _fit_cytoplasm(maps: _Maps, cfg: DetectConfig) -> tuple[Cytoplasm | None, str]:
    """Largest cytoplasm component; ellipse fit to its outline on the convex hull."""
    n, lab, stats = _components(maps.mask(CYTO))
    if n <= 1:
        return None, "no cytoplasm pixels"
    i = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    comp = lab == i
    pts = _outline(comp)
    keep = _on_hull(pts, 1.5) & _inside_frame(pts, comp.shape)
    if keep.sum() < 12:
        return None, f"only {int(keep.sum())} boundary points"
    cx, cy, a, b, _ = _fit_ellipse(maps, pts[keep])
    r = math.sqrt(a * b)
    score = float(maps.prob[CYTO][comp].mean()) * _plausible(
        r * maps.um_per_px, cfg.cytoplasm_radius_um
    )
    if score < cfg.min_score:
        return None, f"score {score:.2f} < {cfg.min_score} (radius {r * maps.um_per_px:.0f} µm)"
    return Cytoplasm(center_px=(cx, cy), radius_px=r, score=score), "ok"


def _cell_region(maps: _Maps, cyto: Cytoplasm | None) -> NDArray[np.bool_] | None:
    """Cytoplasm, zona and polar-body components of the cell (a ring cut by glass included)."""
    n, lab, stats, cents = cv2.connectedComponentsWithStats(
        _filled(maps.mask(CYTO, ZONA, PB)), connectivity=8
    )
    if n <= 1:
        return None
    areas = stats[1:, cv2.CC_STAT_AREA]
    if cyto is None:
        return lab == 1 + int(np.argmax(areas))
    x, y = maps.to_input(cents[1:, 0], cents[1:, 1])
    d_px = np.hypot(x - cyto.center_px[0], y - cyto.center_px[1])
    near = (d_px <= cyto.radius_px + 40.0 / maps.um_per_px) & (areas >= 0.01 * areas.max())
    if not near.any():
        return None
    return np.isin(lab, 1 + np.flatnonzero(near))


def _fit_zona(maps: _Maps, cyto: Cytoplasm | None, cfg: DetectConfig) -> tuple[Zona | None, str]:
    """Ellipse fit to the outer boundary of cytoplasm, zona and polar body (glass excluded)."""
    comp = _cell_region(maps, cyto)
    if comp is None:
        return None, "no zona pixels near the cytoplasm"
    cs, _ = cv2.findContours(comp.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    pts = np.concatenate([c[:, 0, :] for c in cs]).astype(np.float64)
    grow = max(3, round(3.0 / (maps.um_per_px * maps.sx)))
    glass = cv2.dilate(maps.mask(HOLD, INJ), np.ones((2 * grow + 1,) * 2, np.uint8))
    free = glass[pts[:, 1].astype(int), pts[:, 0].astype(int)] == 0
    keep = free & _inside_frame(pts, comp.shape) & _on_hull(pts, 2.0)
    if keep.sum() < 20:
        return None, f"only {int(keep.sum())} boundary points"
    cx, cy, a, b, ang = _fit_ellipse(maps, pts[keep])
    plaus = _plausible(a * maps.um_per_px, cfg.zona_semi_axis_um) * _plausible(
        b * maps.um_per_px, cfg.zona_semi_axis_um
    )
    ring = comp & (maps.prob[CYTO] < 0.5)
    zfrac = float(maps.prob[ZONA][ring].sum()) / max(float(comp.sum()), 1.0)
    score = float(maps.prob[ZONA][ring].mean() if ring.any() else 0.0) * plaus
    score *= min(1.0, zfrac / 0.05)
    if score < cfg.min_score:
        return None, f"score {score:.2f} < {cfg.min_score}"
    return Zona((cx, cy), (a, b), ang, n_points=int(keep.sum()), score=score), "ok"


def _fit_holding(maps: _Maps, cfg: DetectConfig) -> tuple[HoldingPipette | None, str]:
    """Holding-pipette components touching the left border (both walls); their bounding box."""
    n, lab, stats = _components(maps.mask(HOLD))
    left = [i for i in range(1, n) if stats[i, cv2.CC_STAT_LEFT] <= 2]
    if not left:
        return None, "no glass at the left border"
    big = max(stats[i, cv2.CC_STAT_AREA] for i in left)
    parts = [i for i in left if stats[i, cv2.CC_STAT_AREA] >= 0.1 * big]  # both walls
    x = min(int(stats[i, cv2.CC_STAT_LEFT]) for i in parts)
    y = min(int(stats[i, cv2.CC_STAT_TOP]) for i in parts)
    xe = max(int(stats[i, cv2.CC_STAT_LEFT] + stats[i, cv2.CC_STAT_WIDTH]) for i in parts)
    ye = max(int(stats[i, cv2.CC_STAT_TOP] + stats[i, cv2.CC_STAT_HEIGHT]) for i in parts)
    x0, y0 = maps.to_input(x - 0.5, y - 0.5)
    x1, y1 = maps.to_input(xe - 0.5, ye - 0.5)
    height_um = (y1 - y0) * maps.um_per_px
    comp = np.isin(lab, parts)
    score = float(maps.prob[HOLD][comp].mean()) * _plausible(height_um, cfg.holding_height_um)
    if score < cfg.min_score:
        return None, f"score {score:.2f} < {cfg.min_score} (height {height_um:.0f} µm)"
    bbox = (max(0.0, float(x0)), float(y0), float(x1), float(y1))
    return HoldingPipette(bbox_px=bbox, score=score), "ok"


def _needle_geometry(
    pts: NDArray[np.float64], px: float, shift_px: tuple[float, float]
) -> tuple[Any, ...]:
    """Tip, upper-left corner, outer diameter and length of needle pixels [input px].

    ``px`` is the size of a mask pixel, ``shift_px`` the tip correction (along the shank,
    towards world up).
    """
    xmin = pts[:, 0].min()
    tip = np.array([xmin - 0.5 * px, pts[pts[:, 0] <= xmin + 0.5 * px, 1].mean()])
    line = cv2.fitLine(pts.astype(np.float32), cv2.DIST_L2, 0, 0.01, 0.01)
    vx, vy = float(line[0, 0]), float(line[1, 0])
    if vx < 0:
        vx, vy = -vx, -vy
    rel = pts - tip
    s, v = rel @ np.array([vx, vy]), rel @ np.array([vy, -vx])
    shank = s > 0.5 * s.max()
    vs = v[shank] if shank.sum() >= 10 else v
    od = float(np.percentile(vs, 99) - np.percentile(vs, 1)) + px
    top = v >= np.percentile(vs, 99) - px
    j = int(np.argmin(np.where(top, s, np.inf)))
    tip = tip + shift_px[0] * np.array([vx, vy]) + shift_px[1] * np.array([vy, -vx])
    return (float(tip[0]), float(tip[1])), (float(pts[j, 0]), float(pts[j, 1])), od, float(s.max())


def _fit_needle(maps: _Maps, cfg: DetectConfig) -> tuple[InjectionPipette | None, str]:
    """The largest needle component touching the right border: tip, corner, diameter."""
    n, lab, stats = _components(maps.mask(INJ))
    wf = lab.shape[1]
    right = [i for i in range(1, n)
             if stats[i, cv2.CC_STAT_LEFT] + stats[i, cv2.CC_STAT_WIDTH] >= wf - 2]  # fmt: skip
    if not right:
        return None, "no glass at the right border"
    i = max(right, key=lambda j: stats[j, cv2.CC_STAT_AREA])
    comp = lab == i
    b, a = np.nonzero(comp)
    x, y = maps.to_input(a, b)
    shift = tuple(v / maps.um_per_px for v in cfg.needle_tip_shift_um)
    pts = np.stack([x, y], axis=1)
    tip, ul, od, length = _needle_geometry(pts, 0.5 * (maps.sx + maps.sy), shift)
    od_um = od * maps.um_per_px
    score = float(maps.prob[INJ][comp].mean()) * _plausible(od_um, cfg.needle_diameter_um)
    score *= min(1.0, length / max(3.0 * od, 1e-9))
    if score < cfg.min_score:
        return None, f"score {score:.2f} < {cfg.min_score} (diameter {od_um:.1f} µm)"
    return InjectionPipette(tip_px=tip, upper_left_px=ul, outer_diameter_px=od, score=score), "ok"


def _fit_polar_body(
    maps: _Maps, cyto: Cytoplasm | None, cfg: DetectConfig
) -> tuple[PolarBody | None, str]:
    """The most probable polar-body component near the cytoplasm: centroid, equal-area radius."""
    if cyto is None:
        return None, "no cytoplasm to measure its angle about"
    p = maps.prob[PB]
    n, lab, stats = _components(maps.mask(PB))
    px_um = maps.um_per_px * 0.5 * (maps.sx + maps.sy)
    min_area = math.pi * (0.6 * cfg.polar_body_radius_um[0] / px_um) ** 2
    best, best_mass = 0, 0.0
    for i in range(1, n):
        if stats[i, cv2.CC_STAT_AREA] >= min_area:
            mass = float(p[lab == i].sum())
            best, best_mass = (i, mass) if mass > best_mass else (best, best_mass)
    if best == 0:
        return None, "no polar-body pixels"
    comp = lab == best
    b, a = np.nonzero(comp)
    wgt = p[comp]
    x, y = maps.to_input(np.average(a, weights=wgt), np.average(b, weights=wgt))
    r = math.sqrt(comp.sum() / math.pi) + 0.5
    r_px = r * 0.5 * (maps.sx + maps.sy)
    d = math.hypot(x - cyto.center_px[0], y - cyto.center_px[1])
    if d > cyto.radius_px + POLAR_BODY_REACH_UM / maps.um_per_px:
        return None, f"the candidate is {d * maps.um_per_px:.0f} µm from the cytoplasm centre"
    score = float(wgt.mean()) * _plausible(r_px * maps.um_per_px, cfg.polar_body_radius_um)
    if score < cfg.min_score:
        return None, f"score {score:.2f} < {cfg.min_score}"
    ang = math.degrees(math.atan2(-(y - cyto.center_px[1]), x - cyto.center_px[0]))
    ang = 180.0 if ang == -180.0 else ang
    pb = PolarBody(center_px=(float(x), float(y)), radius_px=float(r_px), angle_deg=ang,
                   score=score, method="learned")  # fmt: skip
    return pb, "ok"


def learned_polar_body(
    gray: NDArray[Any],
    um_per_px: float,
    cyto: Cytoplasm,
    *,
    weights: str | Path | None = None,
    config: DetectConfig | None = None,
) -> tuple[PolarBody | None, str]:
    """The network's polar body about a cytoplasm found by other means (the classical step's).

    Only the square around the cytoplasm that the polar body can lie in (its radius and
    :data:`POLAR_BODY_REACH_UM`, plus 30 µm of context) is segmented, normalised as the whole
    image is: nearly the probabilities of :func:`detect_learned` there (on 200 generated images
    the polar body differed on 3), at a fraction of its time.

    Parameters
    ----------
    gray : ndarray, shape (H, W) or (H, W, 3)
        The micrograph.
    um_per_px : float
        Its scale [µm / px].
    cyto : calibration.detect.Cytoplasm
        The cytoplasm, in the image's pixels: the angle is measured about its centre.
    weights : path-like, optional
        Checkpoint (default: the shipped network).
    config : DetectConfig, optional
        Thresholds and plausible sizes.

    Returns
    -------
    polar_body : PolarBody or None
        ``method="learned"``, in the image's pixels.
    reason : str
        ``"ok"``, or why none was found.
    """
    seg = _cached(weights)
    f = seg.scale_factor(um_per_px)
    x = _network_input(gray, f)
    hn, wn = x.shape
    sx, sy = gray.shape[1] / wn, gray.shape[0] / hn  # input px per network px
    cx, cy = cyto.center_px
    reach = (cyto.radius_px * um_per_px + POLAR_BODY_REACH_UM + _WINDOW_MARGIN_UM) / um_per_px
    x0, x1 = max(0, math.floor((cx - reach) / sx)), min(wn, math.ceil((cx + reach) / sx) + 1)
    y0, y1 = max(0, math.floor((cy - reach) / sy)), min(hn, math.ceil((cy + reach) / sy) + 1)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None, "the cytoplasm is at the image's edge"
    prob = seg.forward(np.ascontiguousarray(x[y0:y1, x0:x1]))
    cfg = config or DetectConfig()
    maps = _fine_maps(prob, ((y1 - y0) * sy, (x1 - x0) * sx), um_per_px, cfg.fine_max_px)
    local = dataclasses.replace(cyto, center_px=(cx - x0 * sx, cy - y0 * sy))
    pb, why = _fit_polar_body(maps, local, cfg)
    if pb is None:
        return None, why
    px, py = pb.center_px
    return dataclasses.replace(pb, center_px=(px + x0 * sx, py + y0 * sy)), why


def fit_structures(
    prob: NDArray[np.float32],
    shape: tuple[int, int],
    um_per_px: float,
    config: DetectConfig | None = None,
) -> tuple[dict[str, Any], dict[str, str]]:
    """Step results from class probabilities (see :func:`detect_learned`).

    Parameters
    ----------
    prob : ndarray of float32, shape (6, H', W')
        Class probabilities at the network scale, covering the whole input image.
    shape : tuple of int
        The input image's (H, W) [px].
    um_per_px : float
        The input image's scale [µm / px].
    config : DetectConfig, optional
        Thresholds.

    Returns
    -------
    results, status : dict
        As :func:`detect_learned`.
    """
    cfg = config or DetectConfig()
    maps = _fine_maps(prob, shape, um_per_px, cfg.fine_max_px)
    res: dict[str, Any] = {}
    why: dict[str, str] = {}
    res["cytoplasm"], why["cytoplasm"] = _fit_cytoplasm(maps, cfg)
    res["holding_pipette"], why["holding_pipette"] = _fit_holding(maps, cfg)
    res["injection_pipette"], why["injection_pipette"] = _fit_needle(maps, cfg)
    res["zona"], why["zona"] = _fit_zona(maps, res["cytoplasm"], cfg)
    res["polar_body"], why["polar_body"] = _fit_polar_body(maps, res["cytoplasm"], cfg)
    status = {
        k: "ok" if why[k] == "ok" else f"{k.replace('_', ' ')} not found: {why[k]}"
        for k in STRUCTURES
    }
    return res, status


def detect_learned(
    gray: NDArray[Any],
    um_per_px: float,
    *,
    segmenter: Segmenter | None = None,
    weights: str | Path | None = None,
    config: DetectConfig | None = None,
) -> tuple[dict[str, Any], dict[str, str]]:
    """Detect every structure of a micrograph with the segmentation network.

    Parameters
    ----------
    gray : ndarray, shape (H, W) or (H, W, 3)
        The micrograph (grey or BGR), any background level or modality.
    um_per_px : float
        Its scale [µm / px].
    segmenter : Segmenter, optional
        A loaded network; else the weights of ``weights`` (default: the shipped ones), cached.
    weights : path-like, optional
        Checkpoint to load when ``segmenter`` is None.
    config : DetectConfig, optional
        Thresholds and plausible sizes.

    Returns
    -------
    results : dict
        ``cytoplasm`` (:class:`~calibration.detect.Cytoplasm`), ``holding_pipette``
        (:class:`~calibration.detect.HoldingPipette`), ``injection_pipette``
        (:class:`~calibration.detect.InjectionPipette`), ``zona``
        (:class:`~calibration.detect.Zona`), ``polar_body``
        (:class:`~calibration.polar_body.PolarBody`, ``method="learned"``, angle about the
        cytoplasm centre); None where not found.
    status : dict
        Per key, ``"ok"`` or ``"<structure> not found: <reason>"``.
    """
    seg = segmenter if segmenter is not None else _cached(weights)
    g = _gray(gray)
    prob = seg.predict(g, um_per_px)
    return fit_structures(prob, g.shape, um_per_px, config)
