"""Polar-body detection (Fig. 3, step 5): a small U-Net on the cell's ROI, and a classical fallback.

The paper uses an improved U-Net on the ROI of the cell [Fig. 3(n)], then binarisation and
non-maximum suppression of its output [Fig. 3(o)] to get the polar body's contour, centre and
radius [Fig. 3(p)]. Here:

* :class:`PolarBodyUNet` is a three-level U-Net (8-16-32 channels, about 30 k weights) on a
  64 x 64 ROI centred on the zona and 2.3 zona semi-major axes wide, illumination-normalised;
* :func:`train_polar_body_unet` trains it on crops of the synthetic generator
  (:mod:`calibration.synth`); the weights shipped in ``calibration/weights/polar_body_unet.pt`` are
  reproduced by ``cellsim calibrate train-polar-body --n 700 --epochs 10 --seed 0``;
* :func:`detect_polar_body` binarises the U-Net's probability map at 0.5, keeps the strongest
  component (non-maximum suppression of the others) and returns its probability-weighted centre,
  its area-equivalent radius and its angle about the cell (zona) centre;
* :func:`detect_polar_body_classical` needs no torch: the polar body is the only dark object in
  the perivitelline space, the thin clear band just outside the cytoplasm; the darkest direction
  in that band, with its angular width and radial extent, gives the centre and radius.

Angles are in the world convention (degrees, counter-clockwise from three o'clock, y up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from calibration.detect import (
    Cytoplasm,
    DetectionError,
    Zona,
    as_gray,
    normalise_illumination,
)
from cellsim.errors import CellsimError

__all__ = [
    "ROI_PX",
    "ROI_SCALE",
    "PolarBody",
    "PolarBodyUNet",
    "default_weights_path",
    "detect_polar_body",
    "detect_polar_body_classical",
    "load_polar_body_unet",
    "roi_transform",
    "train_polar_body_unet",
]

ROI_PX = 64
"""Side of the U-Net's input ROI [px]."""

ROI_SCALE = 2.3
"""Side of the ROI in units of the zona's semi-major axis."""

WEIGHTS_FORMAT = "cellsim-polar-body-unet/1"
"""Format tag stored with the shipped weights."""


@dataclass(frozen=True)
class PolarBody:
    """The polar body, a circle (step 5).

    Attributes
    ----------
    center_px : tuple of float
        Centre (x, y) [px].
    radius_px : float
        Radius [px].
    angle_deg : float
        Direction of the centre from the cell (zona) centre [deg], world convention, (-180, 180].
    score : float
        Detection confidence in [0, 1] (U-Net: peak probability; classical: contrast ratio).
    method : str
        ``"unet"`` or ``"classical"``.
    """

    center_px: tuple[float, float]
    radius_px: float
    angle_deg: float
    score: float = 1.0
    method: str = "unet"

    def to_dict(self) -> dict[str, Any]:
        """Detection-JSON mapping (``center_px``, ``radius_px``, ``angle_deg``, ...)."""
        return {
            "center_px": list(self.center_px),
            "radius_px": self.radius_px,
            "angle_deg": self.angle_deg,
            "score": self.score,
            "method": self.method,
        }


def _world_angle_deg(dx_px: float, dy_px: float) -> float:
    """World angle of an image-frame vector (y down) [deg], in (-180, 180]."""
    a = math.degrees(math.atan2(-dy_px, dx_px))
    return 180.0 if a == -180.0 else a


# --------------------------------------------------------------------------------------------
# classical fallback


def detect_polar_body_classical(
    image: NDArray[Any], um_per_px: float, cytoplasm: Cytoplasm, zona: Zona | None = None
) -> PolarBody:
    """Find the polar body without a network: the darkest spot of the perivitelline space.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Bright-field micrograph.
    um_per_px : float
        Scale [µm / px].
    cytoplasm : Cytoplasm
        Result of step 1.
    zona : Zona, optional
        Result of step 4; its centre is the cell centre for the angle (else the cytoplasm's).

    Returns
    -------
    PolarBody

    Raises
    ------
    DetectionError
        If no dark spot stands out in the perivitelline space.
    """
    n = normalise_illumination(as_gray(image), um_per_px)
    return _classical(n, um_per_px, cytoplasm, zona)


def _classical(n: NDArray[np.float32], s: float, cyto: Cytoplasm, zona: Zona | None) -> PolarBody:
    ccx, ccy = cyto.center_px
    rc = cyto.radius_px
    n_theta = 360
    r_max = rc + 30.0 / s
    n_r = math.ceil(r_max)
    sm = cv2.GaussianBlur(n, (0, 0), 0.8)
    polar = cv2.warpPolar(
        sm, (n_r, n_theta), (ccx, ccy), float(n_r), cv2.WARP_POLAR_LINEAR | cv2.INTER_LINEAR
    )
    # the perivitelline band, 1-2.5 µm outside the cytoplasm
    j0, j1 = int(rc + 1.0 / s), math.ceil(rc + 2.5 / s) + 1
    band = polar[:, j0:j1].mean(axis=1)
    dark = 1.0 - band
    wrap = np.r_[dark[-10:], dark, dark[:10]]
    dark = np.convolve(wrap, np.ones(3) / 3.0, mode="same")[10:-10]
    base = float(np.median(dark))
    k = int(np.argmax(dark))
    peak = float(dark[k] - base)
    inside = float(1.0 - np.median(polar[:, int(0.3 * rc) : int(0.8 * rc)]))
    score = peak / max(inside, 1e-3)
    if score < 0.25 or peak < 0.03:
        raise DetectionError(
            "polar body not found: no dark spot in the perivitelline space around the cytoplasm"
        )
    # the run of directions darker than half the peak, and its weighted centre
    half = base + 0.5 * peak
    lo = k
    while dark[(lo - 1) % n_theta] > half and k - lo < n_theta // 4:
        lo -= 1
    hi = k
    while dark[(hi + 1) % n_theta] > half and hi - k < n_theta // 4:
        hi += 1
    idx = np.arange(lo, hi + 1)
    wts = dark[idx % n_theta] - half
    theta = np.deg2rad(idx * (360.0 / n_theta))
    t_img = math.atan2(float((wts * np.sin(theta)).sum()), float((wts * np.cos(theta)).sum()))
    width = (hi - lo + 1) * (2 * math.pi / n_theta)
    rho = 0.5 * (j0 + j1)
    # radial extent along the peak direction: the outer edge of the dark polar body
    ray = polar[round(math.degrees(t_img) % 360.0) % n_theta]
    thr = 1.0 - (base + 0.5 * peak)
    r_out = float(j1)
    for j in range(j1, min(n_r, int(rc + 25.0 / s))):
        if ray[j] > thr:
            r_out = float(j)
            break
    # a circle of radius r centred at r_out - r spans ±width/2 at the band radius rho:
    # rho² + (r_out - r)² - r² = 2 rho (r_out - r) cos(width / 2), linear in r
    cb = math.cos(0.5 * width)
    den = 2.0 * (r_out - rho * cb)
    r_pb = (rho**2 + r_out**2 - 2.0 * rho * r_out * cb) / den if den > 0 else 0.0
    r_pb = float(np.clip(r_pb, 3.0 / s, 15.0 / s))
    d = max(r_out - r_pb, rc - r_pb)
    px = ccx + d * math.cos(t_img)
    py = ccy + d * math.sin(t_img)
    cx, cy = zona.center_px if zona is not None else cyto.center_px
    return PolarBody(
        center_px=(float(px), float(py)),
        radius_px=float(r_pb),
        angle_deg=_world_angle_deg(px - cx, py - cy),
        score=float(min(score, 1.0)),
        method="classical",
    )


# --------------------------------------------------------------------------------------------
# U-Net


def _torch() -> Any:
    from cellsim.errors import require

    return require("torch", "calibration")


def _build_unet(channels: tuple[int, int, int] = (8, 16, 32)) -> Any:
    torch = _torch()
    nn = torch.nn

    def block(cin: int, cout: int) -> Any:
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, padding=1),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    c1, c2, c3 = channels

    class _UNet(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.enc1 = block(1, c1)
            self.enc2 = block(c1, c2)
            self.mid = block(c2, c3)
            self.up2 = nn.ConvTranspose2d(c3, c2, 2, stride=2)
            self.dec2 = block(2 * c2, c2)
            self.up1 = nn.ConvTranspose2d(c2, c1, 2, stride=2)
            self.dec1 = block(2 * c1, c1)
            self.head = nn.Conv2d(c1, 1, 1)
            self.pool = nn.MaxPool2d(2)

        def forward(self, x: Any) -> Any:
            e1 = self.enc1(x)
            e2 = self.enc2(self.pool(e1))
            m = self.mid(self.pool(e2))
            d2 = self.dec2(torch.cat([self.up2(m), e2], dim=1))
            d1 = self.dec1(torch.cat([self.up1(d2), e1], dim=1))
            return self.head(d1)

    return _UNet()


class PolarBodyUNet:
    """A trained polar-body U-Net with its preprocessing (ROI extraction and normalisation).

    Parameters
    ----------
    model : torch.nn.Module
        The network; maps (N, 1, ROI_PX, ROI_PX) normalised ROIs to logits of the same shape.
    meta : dict
        Training metadata stored with the weights.
    """

    def __init__(self, model: Any, meta: dict[str, Any] | None = None) -> None:
        self.model = model.eval()
        self.meta = dict(meta or {})

    def predict(self, roi: NDArray[np.float32]) -> NDArray[np.float32]:
        """Polar-body probability of every ROI pixel.

        Parameters
        ----------
        roi : ndarray of float32, shape (ROI_PX, ROI_PX)
            Normalised ROI (see :func:`roi_transform`).

        Returns
        -------
        ndarray of float32, shape (ROI_PX, ROI_PX)
            Probabilities in [0, 1].
        """
        torch = _torch()
        threads = torch.get_num_threads()
        torch.set_num_threads(1)  # a 64 x 64 ROI: more threads only add overhead
        try:
            with torch.inference_mode():
                x = torch.from_numpy(np.ascontiguousarray(roi, dtype=np.float32))[None, None]
                return torch.sigmoid(self.model(x))[0, 0].numpy()
        finally:
            torch.set_num_threads(threads)


def default_weights_path() -> Path:
    """Path of the shipped weights (which may be absent in a source tree)."""
    return Path(str(resources.files("calibration") / "weights" / "polar_body_unet.pt"))


_CACHE: dict[str, PolarBodyUNet] = {}


def load_polar_body_unet(path: str | Path | None = None) -> PolarBodyUNet | None:
    """Load U-Net weights; None when the default weights are absent (or torch is missing).

    Parameters
    ----------
    path : path-like, optional
        A weights file written by :func:`train_polar_body_unet`; default: the shipped weights.

    Returns
    -------
    PolarBodyUNet or None

    Raises
    ------
    CellsimError
        If an explicitly given file is missing or is not a polar-body weights file.
    """
    explicit = path is not None
    p = Path(path) if explicit else default_weights_path()
    key = str(p.resolve()) if p.exists() else str(p)
    if key in _CACHE:
        return _CACHE[key]
    if not p.is_file():
        if explicit:
            raise CellsimError(f"polar-body weights {str(p)!r} not found")
        return None
    try:
        torch = _torch()
    except ImportError:
        if explicit:
            raise
        return None
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a corrupt file
        raise CellsimError(
            f"polar-body weights {str(p)!r} cannot be read: {type(exc).__name__}"
        ) from None
    if not isinstance(data, dict) or data.get("format") != WEIGHTS_FORMAT:
        raise CellsimError(f"{str(p)!r} is not a polar-body weights file ({WEIGHTS_FORMAT})")
    model = _build_unet(tuple(data["channels"]))
    model.load_state_dict(data["state_dict"])
    net = PolarBodyUNet(model, data.get("meta", {}))
    _CACHE[key] = net
    return net


def roi_transform(center_px: tuple[float, float], semi_major_px: float) -> NDArray[np.float64]:
    """Affine map (2 x 3) from image pixels to ROI pixels.

    Parameters
    ----------
    center_px : tuple of float
        ROI centre in the image (x, y) [px], the zona centre.
    semi_major_px : float
        Zona semi-major axis [px]; the ROI is :data:`ROI_SCALE` of it wide.

    Returns
    -------
    ndarray, shape (2, 3)
        ``roi = M @ [x, y, 1]``.
    """
    side = ROI_SCALE * semi_major_px
    k = ROI_PX / side
    cx, cy = center_px
    c = (ROI_PX - 1) / 2.0
    return np.array([[k, 0.0, c - k * cx], [0.0, k, c - k * cy]])


def _extract_roi(n: NDArray[np.float32], m: NDArray[np.float64]) -> NDArray[np.float32]:
    roi = cv2.warpAffine(
        n,
        m,
        (ROI_PX, ROI_PX),
        flags=cv2.INTER_AREA if m[0, 0] < 1 else cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    med = float(np.median(roi))
    sd = float(roi.std()) + 1e-3
    return ((roi - med) / sd).astype(np.float32)


def detect_polar_body(
    image: NDArray[Any],
    um_per_px: float,
    cytoplasm: Cytoplasm,
    zona: Zona | None = None,
    *,
    method: str = "auto",
    weights: str | Path | None = None,
) -> PolarBody:
    """Find the polar body (step 5): U-Net, binarisation and non-maximum suppression.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        Bright-field micrograph.
    um_per_px : float
        Scale [µm / px].
    cytoplasm : Cytoplasm
        Result of step 1.
    zona : Zona, optional
        Result of step 4 (the ROI and the angle's centre); without it a circle 1.3 times the
        cytoplasm stands in.
    method : {"auto", "unet", "classical"}, default "auto"
        ``auto`` uses the U-Net when its weights load and the classical method otherwise or
        when the U-Net finds nothing.
    weights : path-like, optional
        U-Net weights (default: the shipped ones).

    Returns
    -------
    PolarBody

    Raises
    ------
    DetectionError
        If no polar body is found.
    ValueError
        On an unknown method.
    """
    n = normalise_illumination(as_gray(image), um_per_px)
    return _polar_body(n, um_per_px, cytoplasm, zona, method=method, weights=weights)


def _polar_body(
    n: NDArray[np.float32],
    s: float,
    cyto: Cytoplasm,
    zona: Zona | None,
    *,
    method: str = "auto",
    weights: str | Path | None = None,
) -> PolarBody:
    if method not in ("auto", "unet", "classical"):
        raise ValueError(f"polar-body method: expected auto, unet or classical, got {method!r}")
    net = None
    if method in ("auto", "unet"):
        net = load_polar_body_unet(weights)
        if net is None and method == "unet":
            raise CellsimError(
                "polar-body U-Net weights are not installed: train them with"
                " `cellsim calibrate train-polar-body` or use --polar-body classical"
            )
    if net is not None:
        try:
            return _unet_detect(net, n, cyto, zona)
        except DetectionError:
            if method == "unet":
                raise
    return _classical(n, s, cyto, zona)


def _unet_detect(
    net: PolarBodyUNet, n: NDArray[np.float32], cyto: Cytoplasm, zona: Zona | None
) -> PolarBody:
    if zona is not None:
        center, semi = zona.center_px, zona.axes_px[0]
    else:
        center, semi = cyto.center_px, 1.3 * cyto.radius_px
    m = roi_transform(center, semi)
    prob = net.predict(_extract_roi(n, m))
    binary = (prob > 0.5).astype(np.uint8)
    n_lab, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    if n_lab <= 1:
        raise DetectionError("polar body not found: the U-Net sees no polar body in the cell ROI")
    # non-maximum suppression: keep the component with the largest probability mass
    mass = np.bincount(labels.ravel(), weights=prob.ravel(), minlength=n_lab)
    mass[0] = 0.0
    best = int(np.argmax(mass))
    sel = labels == best
    ys, xs = np.nonzero(sel)
    w = prob[ys, xs].astype(np.float64)
    rx = float((xs * w).sum() / w.sum())
    ry = float((ys * w).sum() / w.sum())
    k = m[0, 0]
    px = (rx - m[0, 2]) / k
    py = (ry - m[1, 2]) / k
    # soft area: the probability mass around the component (a thresholded area shrinks when the
    # network is unsure, e.g. at low contrast)
    x0, y0 = stats[best, cv2.CC_STAT_LEFT], stats[best, cv2.CC_STAT_TOP]
    bw, bh = stats[best, cv2.CC_STAT_WIDTH], stats[best, cv2.CC_STAT_HEIGHT]
    pad = 2
    win = prob[max(0, y0 - pad) : y0 + bh + pad, max(0, x0 - pad) : x0 + bw + pad]
    area = max(float(win.sum()), float(stats[best, cv2.CC_STAT_AREA]))
    radius = math.sqrt(area / math.pi) / k
    cx, cy = center
    return PolarBody(
        center_px=(float(px), float(py)),
        radius_px=float(radius),
        angle_deg=_world_angle_deg(px - cx, py - cy),
        score=float(prob[sel].max()),
        method="unet",
    )


# --------------------------------------------------------------------------------------------
# training


def _training_sample(
    rng: np.random.Generator,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    from calibration.synth import synthesize

    si = synthesize(rng)
    t = si.truth
    s = t["um_per_px"]
    n = normalise_illumination(si.image.astype(np.float32), s)
    # jitter the ROI like the detection errors of steps 1 and 4 would
    cx, cy = t["zona"]["center_px"]
    cx += rng.normal(0.0, 1.5)
    cy += rng.normal(0.0, 1.5)
    semi = t["zona"]["axes_px"][0] * rng.uniform(0.96, 1.04)
    m = roi_transform((cx, cy), semi)
    roi = _extract_roi(n, m)
    mask = cv2.warpAffine(
        si.polar_body_mask.astype(np.float32), m, (ROI_PX, ROI_PX), flags=cv2.INTER_AREA
    )
    return roi, (mask > 0.5).astype(np.float32)


def train_polar_body_unet(
    out: str | Path,
    *,
    n_images: int = 700,
    epochs: int = 10,
    seed: int = 0,
    batch_size: int = 32,
    lr: float = 3e-3,
    threads: int = 1,
    progress: bool = False,
) -> dict[str, float]:
    """Train the polar-body U-Net on synthetic ROIs and write its weights atomically.

    Each synthetic image gives one ROI and its vertical mirror (the holding pipette stays on the
    left). The loss is binary cross-entropy plus a soft Dice term (the polar body covers about 1%
    of the ROI). One image in ten is held out for validation.

    Parameters
    ----------
    out : path-like
        Weights file to write (``.pt``).
    n_images : int, default 700
        Number of synthetic images.
    epochs : int, default 10
        Passes over the training set.
    seed : int, default 0
        Seeds the generator and torch.
    batch_size : int, default 32
        Mini-batch size.
    lr : float, default 3e-3
        Adam learning rate (cosine-decayed to zero).
    threads : int, default 1
        Torch CPU threads.
    progress : bool, default False
        Show tqdm progress bars.

    Returns
    -------
    dict
        ``val_dice`` (validation Dice at threshold 0.5), ``train_loss`` (last epoch), ``n_train``.
    """
    from tqdm import tqdm

    from cellsim.fileio import atomic_path

    torch = _torch()
    if n_images < 10:
        raise ValueError(f"n_images = {n_images!r}: need at least 10 images")
    if epochs < 1:
        raise ValueError(f"epochs = {epochs!r}: need at least 1")
    torch.manual_seed(seed)
    torch.set_num_threads(max(1, threads))
    rng = np.random.default_rng(seed)
    xs, ys = [], []
    for _ in tqdm(range(n_images), desc="synthesising", disable=not progress):
        roi, mask = _training_sample(rng)
        xs.append(roi)
        ys.append(mask)
    x = torch.from_numpy(np.stack(xs))[:, None]
    y = torch.from_numpy(np.stack(ys))[:, None]
    n_val = max(1, n_images // 10)
    xv, yv = x[:n_val], y[:n_val]
    xt = torch.cat([x[n_val:], torch.flip(x[n_val:], dims=[2])])
    yt = torch.cat([y[n_val:], torch.flip(y[n_val:], dims=[2])])
    channels = (8, 16, 32)
    model = _build_unet(channels)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    steps = epochs * math.ceil(len(xt) / batch_size)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps)
    bce = torch.nn.BCEWithLogitsLoss(pos_weight=torch.tensor(5.0))
    gen = torch.Generator().manual_seed(seed)
    last = float("nan")
    for _ in tqdm(range(epochs), desc="training", disable=not progress):
        model.train()
        perm = torch.randperm(len(xt), generator=gen)
        total, count = 0.0, 0
        for i in range(0, len(xt), batch_size):
            idx = perm[i : i + batch_size]
            logits = model(xt[idx])
            p = torch.sigmoid(logits)
            t = yt[idx]
            dice = 1 - (2 * (p * t).sum() + 1) / (p.sum() + t.sum() + 1)
            loss = bce(logits, t) + dice
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss.detach()) * len(idx)
            count += len(idx)
        last = total / max(count, 1)
    model.eval()
    with torch.inference_mode():
        pv = (torch.sigmoid(model(xv)) > 0.5).float()
        val_dice = float((2 * (pv * yv).sum() + 1) / (pv.sum() + yv.sum() + 1))
    meta = {
        "n_images": int(n_images),
        "epochs": int(epochs),
        "seed": int(seed),
        "roi_px": ROI_PX,
        "roi_scale": ROI_SCALE,
        "val_dice": val_dice,
        "command": (
            f"cellsim calibrate train-polar-body --n {n_images} --epochs {epochs} --seed {seed}"
        ),
    }
    data = {
        "format": WEIGHTS_FORMAT,
        "channels": list(channels),
        "state_dict": model.state_dict(),
        "meta": meta,
    }
    with atomic_path(out) as tmp:
        torch.save(data, tmp)
    _CACHE.clear()
    return {"val_dice": val_dice, "train_loss": last, "n_train": float(len(xt))}
