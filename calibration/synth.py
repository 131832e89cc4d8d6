"""Synthetic micrographs of an oocyte (free or held for injection), with exact ground truth.

The generator covers the appearances of real oocyte micrographs, not one schematic scene:

* modalities (:data:`MODALITIES`): bright field (absorption plus the bright/dark defocus halo of
  phase edges), Hoffman modulation contrast (relief: each edge bright on one side and dark on the
  other along a shear direction) and DIC-like rendering (stronger relief, fine texture); dark-ish
  bright-field backgrounds and contrast-enhanced near-white backgrounds;
* the cytoplasm at a grey near the medium's, with granular speckle of several scales, uneven
  shading, sometimes a thin dark or bright oolemma rim, sometimes slightly oval;
* the zona pellucida as a thick translucent ring (faint outer edge, darker inner ring) and the
  perivitelline space between it and the cytoplasm, thin or wide, sometimes wider on one side;
* the polar body, a small flattened body in the perivitelline space, sharp or out of focus;
* cumulus remnants stuck to the zona, neighbouring oocytes partly in frame, dust and debris;
* the holding pipette, thick glass from the left border holding the cell at its tip face (the
  zona bulging into its lumen), often cut by the image border;
* the injection needle (bevelled or spiked) from the right, outside the cell, in the zona or in
  the cytoplasm, drawn over them as slightly transparent glass;
* illumination gradient, vignetting, defocus, sensor noise, resampling and JPEG compression.

The scene is drawn in two maps, an attenuation map ``A`` (image = background x (1 - A)) and an
optical-thickness map ``P`` (phase, arbitrary units); the modality turns ``P`` into intensity
(:func:`_render_modality`). Geometry is in µm in the world frame (origin at the zona centre, +x
right, +y up, angles counter-clockwise from +x); sizes come from the species presets
(``cellsim/presets/*.toml``: outer zona diameter, ellipticity and polar body from ``[ranges]``,
cytoplasm diameter, zona thickness and perivitelline gap from ``[vision]``).

The ground truth is in the detection format (docs/calibration.md): pixel coordinates with x right
and y down (pixel centres at integer coordinates, as OpenCV), angles in the world convention. The
polar-body angle is measured about the cytoplasm centre. The label map gives, per pixel, the class
id (index in :data:`CLASSES`) of the topmost structure of the target cell: the needle over
everything, the holding glass over the zona, the polar body over the zona and the cytoplasm.
Cumulus, neighbouring cells and dust are ``background``.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, replace
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CLASSES",
    "HARD_CASES",
    "MODALITIES",
    "SPECIES",
    "Geometry",
    "HoldingGlass",
    "NeedleGlass",
    "SynthImage",
    "SynthStyle",
    "random_geometry",
    "random_style",
    "synthesize",
    "with_hard_cases",
]

CLASSES = (
    "background",
    "cytoplasm",
    "zona",
    "holding_pipette",
    "injection_pipette",
    "polar_body",
)
"""Class names of the label map; the label id is the index."""
MODALITIES = ("brightfield", "hoffman", "dic")
"""Rendering modalities of :class:`SynthStyle`."""
SPECIES = ("porcine", "human", "mouse")
"""Species presets with appearance sizes (``cellsim/presets``)."""
HARD_CASES = ("pb_near_holding", "touching", "low_contrast")
"""Hard cases that :class:`SynthStyle` can force: the polar body next to the holding pipette, the
injection needle's tip on the zona's outer edge, low contrast."""

_F32 = np.float32
_MIN_SIDE, _MAX_SIDE = 300, 1600


# ----------------------------------------------------------------------------------- geometry
@dataclass(frozen=True)
class HoldingGlass:
    """Holding pipette: a glass tube along a horizontal axis entering from the left border.

    Attributes
    ----------
    outer_diameter_um, inner_diameter_um : float
        Outer and lumen diameters [µm].
    tip_face_x_um : float
        World x of the tip face [µm] (negative: left of the zona centre).
    axis_y_um : float, default 0
        World y of the tube's axis [µm].
    """

    outer_diameter_um: float
    inner_diameter_um: float
    tip_face_x_um: float
    axis_y_um: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.inner_diameter_um < self.outer_diameter_um:
            raise ValueError(
                f"holding glass: need 0 < inner_diameter_um ({self.inner_diameter_um!r}) <"
                f" outer_diameter_um ({self.outer_diameter_um!r})"
            )


@dataclass(frozen=True)
class NeedleGlass:
    """Injection needle entering from the right.

    Attributes
    ----------
    tip_um : tuple of float
        World position of the tip [µm]. For ``"bevel"`` the tip is the vertex of the lower wall
        and the bevel face; for ``"spike"`` the apex of the taper, on the needle's axis.
    outer_diameter_um : float
        Outer diameter [µm].
    shape : {"bevel", "spike"}
        Tip shape.
    angle_deg : float, default 0
        Direction from the tip to the shank, world, from +x counter-clockwise (0: the shank runs
        horizontally to the right).
    half_apex_deg : float, default 30
        Half-apex angle λ: the bevel face makes 2λ with the wall; a spike tapers over
        ``outer_diameter / tan(λ)``.
    """

    tip_um: tuple[float, float]
    outer_diameter_um: float
    shape: str = "bevel"
    angle_deg: float = 0.0
    half_apex_deg: float = 30.0

    def __post_init__(self) -> None:
        if self.shape not in ("bevel", "spike"):
            raise ValueError(f"needle shape {self.shape!r}: expected 'bevel' or 'spike'")
        if not self.outer_diameter_um > 0.0 or not 5.0 <= self.half_apex_deg < 45.0:
            raise ValueError("needle: need outer_diameter_um > 0 and half_apex_deg in [5, 45)")


@dataclass(frozen=True)
class Geometry:
    """Scene geometry in µm, world frame (origin at the zona centre, +x right, +y up).

    Attributes
    ----------
    zona_semi_axes_um : tuple of float
        (semi-major, semi-minor) of the zona's outer edge [µm].
    zona_angle_deg : float
        World direction of the major axis [deg].
    zona_thickness_um : float
        Zona thickness [µm].
    cytoplasm_radius_um : float
        Equal-area radius of the cytoplasm [µm].
    cytoplasm_offset_um : tuple of float, default (0, 0)
        Cytoplasm centre minus zona centre, world [µm].
    polar_body_angle_deg : float or None, default None
        Direction of the polar body about the cytoplasm centre (world); None: no polar body.
    polar_body_diameter_um : float, default 15
        Equal-area diameter of the (flattened) polar body [µm].
    holding : HoldingGlass or None
        The holding pipette, or None.
    needle : NeedleGlass or None
        The injection needle, or None.
    cytoplasm_axis_ratio : float, default 1
        Major over minor axis of the cytoplasm (major axis along the zona's), area kept.
    polar_body_flattening : float, default 0.8
        Minor over major axis of the polar body (its minor axis radial), area kept.
    """

    zona_semi_axes_um: tuple[float, float]
    zona_angle_deg: float
    zona_thickness_um: float
    cytoplasm_radius_um: float
    cytoplasm_offset_um: tuple[float, float] = (0.0, 0.0)
    polar_body_angle_deg: float | None = None
    polar_body_diameter_um: float = 15.0
    holding: HoldingGlass | None = None
    needle: NeedleGlass | None = None
    cytoplasm_axis_ratio: float = 1.0
    polar_body_flattening: float = 0.8

    def __post_init__(self) -> None:
        a, b = self.zona_semi_axes_um
        if not 0.0 < b <= a:
            raise ValueError(f"zona_semi_axes_um = {self.zona_semi_axes_um!r}: need 0 < b <= a")
        if not 0.0 < self.zona_thickness_um < b or not self.cytoplasm_radius_um > 0.0:
            raise ValueError("need 0 < zona_thickness_um < semi-minor axis, cytoplasm radius > 0")
        if (
            not 1.0 <= self.cytoplasm_axis_ratio <= 1.5
            or not 0.3 <= self.polar_body_flattening <= 1
        ):
            raise ValueError("need cytoplasm_axis_ratio in [1, 1.5], flattening in [0.3, 1]")


@functools.lru_cache(maxsize=8)
def _species_sizes(species: str) -> dict[str, tuple[float, float]]:
    """Size intervals of a species preset [µm] (``[ranges]`` and ``[vision]`` tables)."""
    from cellsim.params import load_preset

    if species not in SPECIES:
        raise ValueError(f"species {species!r}: expected one of {', '.join(SPECIES)}")
    preset = load_preset(species)
    p, r = preset.params, preset.ranges.ranges
    out = {k: r.get(k, (getattr(p.cell, k),) * 2) for k in ("cell_minor_axis_um", "ellipticity")}
    out["polar_body_diameter_um"] = r.get(
        "polar_body_diameter_um", (p.cell.polar_body_diameter_um,) * 2
    )
    out.update(preset.vision)
    out["holding_od_um"] = (p.pipettes.holding_outer_diameter_um,) * 2
    out["holding_id_um"] = (2.0 * p.pipettes.holding_inner_radius_um,) * 2
    out["needle_od_um"] = (p.pipettes.injection_outer_diameter_um,) * 2
    return out


def _ellipse_radius(a: float, b: float, angle: float) -> float:
    """Distance from an ellipse's centre to its edge along ``angle`` from its major axis."""
    return a * b / math.hypot(b * math.cos(angle), a * math.sin(angle))


def _zona_x_at(g: Geometry, y_um: float, side: int) -> float:
    """World x of the zona's outer edge at height ``y_um`` (side +1: right, -1: left)."""
    a, b = g.zona_semi_axes_um
    t = math.radians(g.zona_angle_deg)
    c, s = math.cos(t), math.sin(t)
    qa = (c / a) ** 2 + (s / b) ** 2
    qb = 2.0 * y_um * c * s * (1.0 / a**2 - 1.0 / b**2)
    qc = (y_um * s / a) ** 2 + (y_um * c / b) ** 2 - 1.0
    disc = qb * qb - 4.0 * qa * qc
    if disc < 0.0:
        return 0.0
    return (-qb + side * math.sqrt(disc)) / (2.0 * qa)


def random_geometry(
    rng: np.random.Generator, species: str = "porcine", hard_cases: tuple[str, ...] = ()
) -> Geometry:
    """Draw a scene geometry from a species' sizes.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    species : {"porcine", "human", "mouse"}
        Preset whose sizes are used.
    hard_cases : tuple of str, default ()
        ``"pb_near_holding"`` puts the polar body next to the holding pipette (and forces the
        pipette), ``"touching"`` the needle's tip on the zona's outer edge.

    Returns
    -------
    Geometry
    """
    z = _species_sizes(species)
    u = lambda key: float(rng.uniform(*z[key]))  # noqa: E731
    b = 0.5 * u("cell_minor_axis_um")
    a = b * u("ellipticity")
    t = u("zona_thickness_um")
    q = u("cytoplasm_axis_ratio") if rng.random() < 0.5 else 1.0
    off_r = rng.uniform(0.0, 0.07) * b if rng.random() < 0.6 else 0.0
    off_t = rng.uniform(0.0, 2.0 * math.pi)
    r_max = (b - t - off_r - u("perivitelline_gap_um")) / math.sqrt(q)
    r_c = min(0.5 * u("cytoplasm_diameter_um"), r_max)
    pb = "pb_near_holding" in hard_cases
    g = Geometry(
        zona_semi_axes_um=(a, b),
        zona_angle_deg=float(rng.uniform(-90.0, 90.0)),
        zona_thickness_um=t,
        cytoplasm_radius_um=r_c,
        cytoplasm_offset_um=(off_r * math.cos(off_t), off_r * math.sin(off_t)),
        polar_body_angle_deg=_random_pb_angle(rng, pb),
        polar_body_diameter_um=u("polar_body_diameter_um"),
        cytoplasm_axis_ratio=q,
        polar_body_flattening=float(rng.uniform(0.55, 0.95)),
    )
    if pb or rng.random() < 0.65:
        g = replace(g, holding=_random_holding(rng, g, z))
    return replace(g, needle=_random_needle(rng, g, z, "touching" in hard_cases))


def _random_pb_angle(rng: np.random.Generator, near_holding: bool) -> float | None:
    """Polar-body direction (None one time in six)."""
    if near_holding:
        return float(180.0 + rng.uniform(-23.0, 23.0) + 180.0) % 360.0 - 180.0
    if rng.random() < 1.0 / 6.0:
        return None
    return float(rng.uniform(-180.0, 180.0))


def _random_holding(rng: np.random.Generator, g: Geometry, z: dict) -> HoldingGlass:
    """Holding pipette at the zona's left edge, pushing 0.5-4 µm into it."""
    od = z["holding_od_um"][0] * rng.uniform(0.8, 1.25)
    idia = min(z["holding_id_um"][0] * rng.uniform(0.8, 1.6), 0.45 * od)
    ay = float(rng.uniform(-4.0, 4.0))
    face = _zona_x_at(g, ay, -1) + rng.uniform(0.5, 4.0)
    return HoldingGlass(float(od), float(idia), float(face), ay)


def _random_needle(
    rng: np.random.Generator, g: Geometry, z: dict, touching: bool
) -> NeedleGlass | None:
    """Needle outside the cell, in the zona, in the cytoplasm, touching it, or none."""
    mode = "touching" if touching else rng.choice(["none", "outside", "zona", "cytoplasm"],
                                                  p=[0.35, 0.35, 0.1, 0.2])  # fmt: skip
    if mode == "none":
        return None
    d = float(np.clip(z["needle_od_um"][0] * rng.uniform(0.6, 1.6), 4.0, 20.0))
    shape = "bevel" if touching or rng.random() < 0.6 else "spike"
    angle = 0.0 if touching else float(rng.uniform(-8.0, 8.0))
    a, b = g.zona_semi_axes_um
    th = math.radians(g.zona_angle_deg)
    if mode in ("touching", "zona"):
        psi = rng.uniform(0.0, 1.1) if touching else rng.uniform(-0.8, 0.8)
        depth = rng.uniform(0.0, 2.0) if touching else rng.uniform(0.2, 0.8) * g.zona_thickness_um
        r = _ellipse_radius(a, b, psi - th) - depth
        tip = (r * math.cos(psi), r * math.sin(psi))
    elif mode == "cytoplasm":
        psi, rho = rng.uniform(-1.0, 1.0), rng.uniform(0.0, 0.8) * g.cytoplasm_radius_um
        ox, oy = g.cytoplasm_offset_um
        tip = (ox + rho * math.cos(psi), oy + rho * math.sin(psi))
    else:
        ty = float(rng.uniform(-1.1 * b, 1.0 * b))
        xr = max(_zona_x_at(g, y, +1) for y in np.linspace(ty - d, ty + d, 9))
        tip = (xr + rng.uniform(4.0, 80.0), ty)
    return NeedleGlass((float(tip[0]), float(tip[1])), d, shape, angle, float(rng.uniform(20, 35)))


# -------------------------------------------------------------------------------------- style
@dataclass(frozen=True)
class SynthStyle:
    """Imaging conditions of one synthetic micrograph (units in the field names).

    Attributes
    ----------
    modality : {"brightfield", "hoffman", "dic"}
        How optical thickness becomes intensity.
    um_per_px : float
        Image scale [µm / px].
    background_grey : float
        Mean background grey level [0-255].
    contrast : float
        Multiplier of every structure's deviation from the background (1 = nominal).
    relief_gain : float
        Strength of the phase signal: the defocus halo (bright field) or the relief (Hoffman,
        DIC) [grey fraction per unit phase gradient].
    shear_angle_deg : float
        Hoffman/DIC shear direction, world [deg]: edges whose optical thickness rises along it are
        bright, the opposite edges dark. For bright field the sign of ``cos`` chooses the defocus
        side (bright or dark halo).
    cytoplasm_tone : float
        Attenuation of the cytoplasm (0: the medium's grey, > 0 darker, < 0 brighter).
    oolemma_rim : float
        Attenuation of a thin rim at the cytoplasm's edge (> 0 dark, < 0 bright, 0 none).
    granularity : float
        Amplitude of the cytoplasm's speckle (several scales).
    shading : float
        Amplitude of the cytoplasm's uneven low-frequency shading.
    illumination_gradient : float
        Relative brightness change across the image.
    vignetting : float
        Relative darkening at the corners.
    blur_px : float
        Gaussian defocus blur of the whole image [px].
    polar_body_blur_um : float
        Extra blur of the polar body (out of focus, ring-like when large) [µm].
    noise_sigma_grey : float
        Additive sensor noise [grey levels].
    jpeg_quality : int
        JPEG quality 1-100 of the compression round trip; 0: none.
    resample_factor : float
        Down-scaling factor in (0, 1] before scaling back up (1: none).
    cumulus : float
        Coverage of cumulus remnants around the zona, in [0, 1] (0: none).
    n_neighbours : int
        Neighbouring oocytes partly in frame.
    n_dust : int
        Dust and debris particles.
    hard_cases : tuple of str
        Hard cases to force, a subset of :data:`HARD_CASES`.
    """

    modality: str = "brightfield"
    um_per_px: float = 0.6
    background_grey: float = 175.0
    contrast: float = 1.0
    relief_gain: float = 0.6
    shear_angle_deg: float = 135.0
    cytoplasm_tone: float = 0.1
    oolemma_rim: float = 0.0
    granularity: float = 1.0
    shading: float = 0.5
    illumination_gradient: float = 0.1
    vignetting: float = 0.15
    blur_px: float = 0.6
    polar_body_blur_um: float = 0.0
    noise_sigma_grey: float = 2.0
    jpeg_quality: int = 0
    resample_factor: float = 1.0
    cumulus: float = 0.0
    n_neighbours: int = 0
    n_dust: int = 3
    hard_cases: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        unknown = sorted(set(self.hard_cases) - set(HARD_CASES))
        if unknown:
            raise ValueError(
                f"unknown hard case(s) {', '.join(unknown)}; valid: {', '.join(HARD_CASES)}"
            )
        if self.modality not in MODALITIES:
            raise ValueError(f"modality {self.modality!r}: expected one of {MODALITIES}")
        if not 0.05 <= self.um_per_px <= 10.0:
            raise ValueError(f"um_per_px = {self.um_per_px!r} is outside [0.05, 10]")
        checks = {
            "background_grey": 0.0 <= self.background_grey <= 255.0,
            "contrast": 0.0 <= self.contrast <= 5.0,
            "blur_px": 0.0 <= self.blur_px <= 20.0,
            "polar_body_blur_um": 0.0 <= self.polar_body_blur_um <= 20.0,
            "noise_sigma_grey": 0.0 <= self.noise_sigma_grey <= 50.0,
            "jpeg_quality": self.jpeg_quality == 0 or 1 <= self.jpeg_quality <= 100,
            "resample_factor": 0.1 <= self.resample_factor <= 1.0,
            "cumulus": 0.0 <= self.cumulus <= 1.0,
            "n_neighbours": 0 <= self.n_neighbours <= 8,
            "n_dust": 0 <= self.n_dust <= 200,
            "vignetting": 0.0 <= self.vignetting < 1.0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r} is out of range")


def random_style(
    rng: np.random.Generator,
    hard_case_prob: float = 0.15,
    *,
    modality: str | None = None,
    species: str | None = None,
) -> SynthStyle:
    """Draw the imaging style of one image.

    Parameters
    ----------
    rng : numpy.random.Generator
        Source of randomness.
    hard_case_prob : float, default 0.15
        Probability of each hard case, drawn independently.
    modality : str, optional
        One of :data:`MODALITIES`; drawn (bright field 40 %, Hoffman 35 %, DIC 25 %) if None.
    species : str, optional
        With a species, the scale (0.3-1.2 µm/px) is capped so that its cell spans at least
        ~150 px.

    Returns
    -------
    SynthStyle
    """
    hard = tuple(h for h in HARD_CASES if rng.random() < hard_case_prob)
    mod = modality or str(rng.choice(MODALITIES, p=[0.4, 0.35, 0.25]))
    bf = mod == "brightfield"
    kind = str(
        rng.choice(["mid", "dark", "white"], p=[0.7, 0.15 if bf else 0.0, 0.15 if bf else 0.3])
    )
    bg = {"mid": (140.0, 215.0), "dark": (40.0, 80.0), "white": (228.0, 248.0)}[kind]
    relief = {"brightfield": (0.15, 0.6), "hoffman": (0.35, 0.8), "dic": (0.8, 1.6)}[mod]
    tone = (0.0, 0.3) if mod == "brightfield" else (-0.04, 0.08)
    contrast = rng.uniform(0.35, 0.42) if "low_contrast" in hard else rng.uniform(0.7, 1.3)
    return SynthStyle(
        modality=mod,
        um_per_px=float(rng.uniform(0.3, _max_scale(species))),
        background_grey=float(rng.uniform(*bg)),
        # structures modulate the transmitted light, so a dark field needs more contrast for the
        # cell to stand out as much as it does in a real dark bright-field image
        contrast=float(contrast * {"white": 1.5, "dark": 2.5}.get(kind, 1.0)),
        relief_gain=float(rng.uniform(*relief)),
        shear_angle_deg=float(rng.uniform(-180.0, 180.0)),
        cytoplasm_tone=float(rng.uniform(*tone) if kind != "dark" else rng.uniform(-0.2, 0.0)),
        oolemma_rim=float(rng.choice([0.0, 1.0, -1.0], p=[0.4, 0.4, 0.2]) * rng.uniform(0.1, 0.4)),
        granularity=float(rng.uniform(0.4, 1.4)),
        shading=float(rng.uniform(0.0, 1.0)),
        illumination_gradient=float(rng.uniform(0.0, 0.3)),
        vignetting=float(rng.uniform(0.0, 0.35)),
        blur_px=float(rng.uniform(0.0, 1.5)),
        polar_body_blur_um=float(rng.uniform(2.0, 5.0) if rng.random() < 0.3 else 0.0),
        noise_sigma_grey=float(rng.uniform(0.5, 6.0)),
        jpeg_quality=int(rng.integers(25, 96)) if rng.random() < 0.6 else 0,
        resample_factor=float(rng.uniform(0.35, 1.0)) if rng.random() < 0.5 else 1.0,
        cumulus=float(rng.uniform(0.1, 1.0)) if rng.random() < 0.4 else 0.0,
        n_neighbours=int(rng.integers(1, 4)) if rng.random() < 0.25 else 0,
        n_dust=int(rng.integers(0, 25)),
        hard_cases=hard,
    )


def _max_scale(species: str | None) -> float:
    """Largest drawn scale [µm/px]: 1.2, or what keeps the species' cell 150 px across."""
    if species is None:
        return 1.2
    return float(np.clip(_species_sizes(species)["cell_minor_axis_um"][0] / 150.0, 0.45, 1.2))


def with_hard_cases(style: SynthStyle, *cases: str) -> SynthStyle:
    """Return ``style`` with some hard cases forced (low contrast also lowers the contrast)."""
    out = replace(style, hard_cases=tuple(sorted(set(style.hard_cases) | set(cases))))
    if "low_contrast" in cases:
        out = replace(out, contrast=min(out.contrast, 0.42))
    return out


# -------------------------------------------------------------------------------------- image
@dataclass(frozen=True)
class SynthImage:
    """One synthetic micrograph and its ground truth.

    Attributes
    ----------
    image : ndarray of uint8, shape (H, W)
        The grey micrograph.
    truth : dict
        Ground truth in the detection format (``cytoplasm``, ``zona``, ``holding_pipette``,
        ``injection_pipette``, ``polar_body``, ``um_per_px``, ``style``, ``species``).
    labels : ndarray of uint8, shape (H, W)
        Class id (:data:`CLASSES`) of the topmost structure per pixel.
    style : SynthStyle
        Imaging conditions.
    geometry : Geometry
        Scene geometry.
    """

    image: NDArray[np.uint8]
    truth: dict[str, Any]
    labels: NDArray[np.uint8]
    style: SynthStyle
    geometry: Geometry

    @property
    def polar_body_mask(self) -> NDArray[np.bool_]:
        """Pixels of the polar body (label 5)."""
        return self.labels == 5


@dataclass
class _Scene:
    """Maps being drawn: attenuation, optical thickness, labels, and the world-to-pixel frame."""

    a: NDArray[np.float32]
    p: NDArray[np.float32]
    labels: NDArray[np.uint8]
    cx: float
    cy: float
    s: float
    tex: dict[str, NDArray[np.float32]]

    def px(self, x_um: float, y_um: float) -> tuple[float, float]:
        """Pixel position of a world point [µm]."""
        return self.cx + x_um / self.s, self.cy - y_um / self.s

    def window(self, x: float, y: float, rx: float, ry: float) -> tuple[Any, Any, Any] | None:
        """Slices and local pixel grids of a box about (x, y) [px], or None if off-image."""
        h, w = self.labels.shape
        x0, x1 = max(math.floor(x - rx) - 2, 0), min(math.ceil(x + rx) + 3, w)
        y0, y1 = max(math.floor(y - ry) - 2, 0), min(math.ceil(y + ry) + 3, h)
        if x0 >= x1 or y0 >= y1:
            return None
        xs = np.arange(x0, x1, dtype=_F32)[None, :] - _F32(x)
        ys = np.arange(y0, y1, dtype=_F32)[:, None] - _F32(y)
        return (slice(y0, y1), slice(x0, x1)), xs, ys


def _inside(sd: NDArray, aa: float = 0.7) -> NDArray[np.float32]:
    """Anti-aliased indicator of ``sd < 0`` (signed distance in px)."""
    return np.clip(_F32(0.5) - sd * _F32(0.5 / aa), 0.0, 1.0)


def _line(sd: NDArray, width: float) -> NDArray[np.float32]:
    """Soft line profile along the contour ``sd = 0``."""
    return np.exp(-((sd * _F32(1.0 / width)) ** 2))


def _ellipse_sd(xs: NDArray, ys: NDArray, a: float, b: float, angle_img: float) -> NDArray:
    """Approximate signed distance [px] to an ellipse centred at the origin (image angle)."""
    c, s = _F32(math.cos(angle_img)), _F32(math.sin(angle_img))
    xr, yr = xs * c + ys * s, ys * c - xs * s
    ia2, ib2 = _F32(1.0 / a**2), _F32(1.0 / b**2)
    rho = np.sqrt(xr * xr * ia2 + yr * yr * ib2)
    grad = np.sqrt((xr * ia2) ** 2 + (yr * ib2) ** 2)
    return (rho - 1.0) * rho / np.maximum(grad, _F32(1e-9))


def _white(rng: np.random.Generator, shape: tuple[int, int]) -> NDArray[np.float32]:
    """Zero-mean, unit-variance white noise (triangular: the sum of two uniform bytes; fast)."""
    n = shape[0] * shape[1]
    b = np.frombuffer(rng.bytes(2 * n), np.uint8).reshape(2, *shape)
    out = cv2.add(b[0], b[1], dtype=cv2.CV_32F)
    return cv2.addWeighted(
        out, 1.0 / (73.9 * math.sqrt(2.0)), out, 0.0, -255.0 / (73.9 * math.sqrt(2.0))
    )


def _noise(rng: np.random.Generator, shape: tuple[int, int], sigma_px: float) -> NDArray:
    """Zero-mean, unit-variance smooth random field (coarse fields drawn small and upscaled)."""
    h, w = shape
    k = max(1.0, sigma_px / 2.0)
    sh, sw = max(2, math.ceil(h / k) + 1), max(2, math.ceil(w / k) + 1)
    n = rng.standard_normal((sh, sw), dtype=_F32)
    n = cv2.GaussianBlur(n, (0, 0), sigma_px / k)
    n = (n - n.mean()) / (n.std() + 1e-6)
    if k > 1.0:
        n = cv2.resize(n, (int(sw * k), int(sh * k)), interpolation=cv2.INTER_LINEAR)[:h, :w]
    return n


def _textures(rng: np.random.Generator, shape: tuple[int, int], s: float) -> dict[str, NDArray]:
    """Shared random fields: granules (fine, medium, coarse speckle), shading, cumulus blobs."""
    white = _white(rng, shape)
    out = {}
    for name, sig_um in (("fine", 0.45), ("medium", 1.3)):
        n = cv2.GaussianBlur(white, (0, 0), max(0.5, sig_um / s))
        out[name] = n * _F32(1.0 / (n[::7, ::7].std() + 1e-6))
    out["coarse"] = _noise(rng, shape, 4.0 / s)
    out["shade"] = _noise(rng, shape, 25.0 / s)
    out["blob"] = _noise(rng, shape, 3.0 / s)
    return out


# ---------------------------------------------------------------------------------- structures
def _draw_zona(rng: np.random.Generator, sc: _Scene, g: Geometry, style: SynthStyle) -> None:
    """Zona pellucida (translucent ring, faint outer edge, darker inner ring) and cumulus."""
    a, b = (v / sc.s for v in g.zona_semi_axes_um)
    t = g.zona_thickness_um / sc.s
    margin = 32.0 / sc.s
    win = sc.window(sc.cx, sc.cy, a + margin, a + margin)
    if win is None:
        return
    sl, xs, ys = win
    sd = _ellipse_sd(xs, ys, a, b, -math.radians(g.zona_angle_deg))
    depth = np.clip(-sd / _F32(t), 0.0, 1.0)  # 0 at the outer edge, 1 at the inner edge
    ring = _inside(sd) * (1.0 - _inside(sd + _F32(t)))
    ramp = np.clip(depth / _F32(rng.uniform(0.15, 0.5)), 0.0, 1.0)
    prof = (ramp * ramp * (3.0 - 2.0 * ramp)) * _F32(rng.uniform(0.6, 1.0)) + depth * _F32(0.3)
    fine = sc.tex["fine"][sl]
    sc.p[sl] += ring * (_F32(rng.uniform(0.3, 0.6)) * prof + _F32(0.04) * fine)
    inner = np.exp(-(((depth - 0.88) / 0.1) ** 2)) * ring
    sc.a[sl] += ring * _F32(rng.uniform(-0.03, 0.04)) + inner * _F32(rng.uniform(0.0, 0.12))
    sc.labels[sl][(sd < 0) & (sd >= -t)] = 2
    if style.cumulus > 0.0:
        _draw_cumulus(rng, sc, sl, sd, style.cumulus)


def _draw_cumulus(
    rng: np.random.Generator, sc: _Scene, sl: Any, sd: NDArray, coverage: float
) -> None:
    """Irregular textured cumulus blobs in a band just outside the zona (labels unchanged)."""
    width = rng.uniform(8.0, 30.0) / sc.s
    band = _inside(sd - _F32(width), aa=4.0 / sc.s) * (1.0 - _inside(sd + _F32(2.0 / sc.s)))
    thr = _F32(1.3 - 1.2 * coverage) + _F32(0.5) * sc.tex["shade"][sl]
    mask = np.clip((sc.tex["blob"][sl] - thr) * _F32(2.5), 0.0, 1.0) * band
    tex = _F32(1.0) + _F32(0.5) * sc.tex["medium"][sl] + _F32(0.25) * sc.tex["fine"][sl]
    sc.p[sl] += mask * tex * _F32(rng.uniform(0.3, 0.9))
    sc.a[sl] += mask * (_F32(rng.uniform(-0.05, 0.12)) + _F32(0.08) * sc.tex["fine"][sl])


def _draw_cytoplasm(rng: np.random.Generator, sc: _Scene, g: Geometry, style: SynthStyle) -> None:
    """Granular cytoplasm near the medium's grey, uneven shading, optional oolemma rim."""
    q = math.sqrt(g.cytoplasm_axis_ratio)
    r = g.cytoplasm_radius_um / sc.s
    x, y = sc.px(*g.cytoplasm_offset_um)
    win = sc.window(x, y, r * q + 4, r * q + 4)
    if win is None:
        return
    sl, xs, ys = win
    sd = _ellipse_sd(xs, ys, r * q, r / q, -math.radians(g.zona_angle_deg))
    inside = _inside(sd)
    f, m, c = sc.tex["fine"][sl], sc.tex["medium"][sl], sc.tex["coarse"][sl]
    k = _F32(style.granularity)
    w = rng.uniform(0.3, 1.0, 3).astype(_F32)
    if style.modality == "dic":  # DIC resolves the fine granules best
        w[0] *= _F32(1.8)
    grain = w[0] * f + w[1] * m + w[2] * c
    sc.p[sl] += inside * (_F32(1.0) + k * _F32(0.12) * grain)
    shade = _F32(0.08 * style.shading) * sc.tex["shade"][sl]
    cortex = np.exp(-(((sd + _F32(3.0 / sc.s)) * _F32(sc.s / 2.5)) ** 2))
    tone = (
        _F32(style.cytoplasm_tone)
        + k * _F32(0.025) * (f + m - _F32(0.5) * c)
        + shade
        + _F32(rng.uniform(0.0, 0.1) if rng.random() < 0.3 else 0.0) * cortex
    )
    sc.a[sl] += inside * tone + _F32(style.oolemma_rim) * _line(sd, max(0.8, 0.7 / sc.s))
    sc.labels[sl][sd < 0] = 1


def _polar_body_pose(sc: _Scene, g: Geometry) -> tuple[float, float, float, float, float]:
    """Centre (x, y) [px], semi-axes (major, minor) [px] and image angle of the polar body."""
    phi = math.radians(g.polar_body_angle_deg or 0.0)
    q = math.sqrt(g.cytoplasm_axis_ratio)
    rc = _ellipse_radius(q, 1.0 / q, phi - math.radians(g.zona_angle_deg)) * g.cytoplasm_radius_um
    rp = 0.5 * g.polar_body_diameter_um
    fl = math.sqrt(g.polar_body_flattening)
    dist = rc + rp * fl + 0.3
    ox, oy = g.cytoplasm_offset_um
    x, y = sc.px(ox + dist * math.cos(phi), oy + dist * math.sin(phi))
    return x, y, rp / fl / sc.s, rp * fl / sc.s, -(phi + math.pi / 2)


def _draw_polar_body(
    rng: np.random.Generator, sc: _Scene, g: Geometry, style: SynthStyle
) -> tuple[float, float]:
    """Flattened polar body in the perivitelline space, sharp or out of focus; its centre [px]."""
    x, y, ra, rb, ang = _polar_body_pose(sc, g)
    blur = style.polar_body_blur_um / sc.s
    win = sc.window(x, y, ra + 3 * blur + 4, ra + 3 * blur + 4)
    if win is None:
        return x, y
    sl, xs, ys = win
    sd = _ellipse_sd(xs, ys, ra, rb, ang)
    m = _inside(sd)
    p = m * (_F32(rng.uniform(0.8, 1.3)) + _F32(0.12) * sc.tex["medium"][sl])
    rim = _line(sd, max(0.7, 0.8 / sc.s))
    a = m * _F32(rng.uniform(-0.12, 0.15)) + _F32(rng.uniform(0.1, 0.3)) * rim
    if blur > 0.3:
        m, p, a = (cv2.GaussianBlur(v, (0, 0), blur) for v in (m, p, a))
        a = a - _F32(rng.uniform(0.05, 0.2)) * _line(sd, max(blur, 1.0))  # bright ring
    sc.p[sl] = sc.p[sl] * (1.0 - m) + p
    sc.a[sl] = sc.a[sl] * (1.0 - m) + a
    sc.labels[sl][sd < 0] = 5
    return x, y


def _neighbour_centres(
    rng: np.random.Generator, sc: _Scene, g: Geometry, n: int
) -> list[tuple[float, float]]:
    """Centres [px] of neighbouring oocytes cut by the image border, clear of the cell."""
    pipettes = g.holding is not None or g.needle is not None
    h, w = sc.labels.shape
    rad = g.zona_semi_axes_um[0] / sc.s
    out: list[tuple[float, float]] = []
    for _ in range(12 * n):
        if len(out) == n:
            break
        ang = rng.uniform(0.0, 2.0 * math.pi)
        if pipettes and abs(math.sin(ang)) < 0.6:  # keep the pipettes' sides clear
            continue
        d = rng.uniform(2.05, 2.6) * rad
        x, y = sc.cx + d * math.cos(ang), sc.cy + d * math.sin(ang)
        visible = -0.6 * rad < x < w + 0.6 * rad and -0.6 * rad < y < h + 0.6 * rad
        clear = all(math.hypot(x - u, y - v) > 2.05 * rad for u, v in out)
        if visible and clear:
            out.append((x, y))
    return out


def _draw_neighbours(rng: np.random.Generator, sc: _Scene, g: Geometry, style: SynthStyle) -> None:
    """Neighbouring oocytes partly in frame (zona ring and granular cytoplasm; background)."""
    b = g.zona_semi_axes_um[1]
    n = style.n_neighbours
    t = g.zona_thickness_um / sc.s
    for x, y in _neighbour_centres(rng, sc, g, n):
        r = rng.uniform(0.95, 1.05) * b / sc.s
        win = sc.window(x, y, r + 2, r + 2)
        if win is None:
            continue
        sl, xs, ys = win
        sd = np.sqrt(xs * xs + ys * ys) - _F32(r)
        zona = _inside(sd) * (1.0 - _inside(sd + _F32(t)))
        cyto = _inside(sd + _F32(t + rng.uniform(1.0, 6.0) / sc.s))
        grain = (sc.tex["fine"][sl] + sc.tex["medium"][sl]) * _F32(0.6 * style.granularity)
        sc.p[sl] += _F32(0.45) * zona + cyto * (_F32(1.0) + _F32(0.12) * grain)
        sc.a[sl] += cyto * (_F32(rng.uniform(0.0, 0.2)) + _F32(0.05) * grain)


def _draw_holding(rng: np.random.Generator, sc: _Scene, hg: HoldingGlass) -> None:
    """Holding pipette: thick glass walls with rounded (fire-polished) ends, bright lumen."""
    fx, ay = sc.px(hg.tip_face_x_um, hg.axis_y_um)
    ro, ri = 0.5 * hg.outer_diameter_um / sc.s, 0.5 * hg.inner_diameter_um / sc.s
    win = sc.window(0.5 * fx, ay, 0.5 * fx + 2, ro + 2)
    if win is None:
        return
    sl, xs, ys = win
    xs = xs + _F32(0.5 * fx - fx)  # x relative to the tip face
    half = 0.5 * (ro - ri)
    dx = np.maximum(xs + _F32(half), 0.0)
    dy = np.abs(ys) - _F32(ri + half)
    sd = np.sqrt(dx * dx + dy * dy) - _F32(half)  # both walls (capsules ending at the face)
    m = _inside(sd)
    depth = np.clip(-sd / _F32(half), 0.0, 1.0)
    sign = 1.0 if rng.random() < 0.5 else -1.0  # dark or bright walls
    p_glass = m * np.sqrt(depth) * _F32(rng.uniform(0.8, 1.5))
    edge = _line(sd, 1.5 / sc.s) + _F32(0.5) * _line(np.abs(ys) - _F32(ri), 0.8 / sc.s) * m
    a_glass = m * _F32(sign * rng.uniform(0.05, 0.25)) + edge * _F32(rng.uniform(0.35, 0.8))
    lumen = _inside(np.abs(ys) - _F32(ri)) * _inside(xs) * (1.0 - m)
    free = sc.labels[sl] == 0
    sc.p[sl] = sc.p[sl] * (1.0 - m) + p_glass
    sc.a[sl] = sc.a[sl] * (1.0 - m) + a_glass - lumen * free * _F32(rng.uniform(0.0, 0.12))
    lab = sc.labels[sl]
    lab[(sd < 0) | ((np.abs(ys) < ri) & (xs <= 0) & (lab == 0))] = 3


def _needle_frame(sc: _Scene, ng: NeedleGlass) -> tuple[float, float, float, float]:
    """Tip [px] and image direction (cos, sin) of the needle's shank."""
    tx, ty = sc.px(*ng.tip_um)
    al = math.radians(ng.angle_deg)
    return tx, ty, math.cos(al), -math.sin(al)


def _needle_points(sc: _Scene, ng: NeedleGlass) -> tuple[list[float], list[float]]:
    """Tip and upper-left corner (where the bevel or taper meets the upper wall) [px]."""
    tx, ty, ux, uy = _needle_frame(sc, ng)
    d = ng.outer_diameter_um / sc.s
    lam = math.radians(ng.half_apex_deg)
    if ng.shape == "bevel":
        along, up = d / math.tan(2.0 * lam), d
    else:
        along, up = 0.5 * d / math.tan(lam), 0.5 * d
    nx, ny = uy, -ux  # world-up normal in the image (y down)
    return [tx, ty], [tx + along * ux + up * nx, ty + along * uy + up * ny]


def _draw_needle(rng: np.random.Generator, sc: _Scene, ng: NeedleGlass) -> None:
    """Injection needle from the right: slightly transparent glass with dark/bright edges."""
    w = sc.labels.shape[1]
    tx, ty, ux, uy = _needle_frame(sc, ng)
    d = ng.outer_diameter_um / sc.s
    span = max(w - tx, 1.0) / max(abs(ux), 0.2)
    ex, ey = tx + span * ux, ty + span * uy
    win = sc.window(0.5 * (tx + ex), 0.5 * (ty + ey), 0.5 * abs(ex - tx) + 2 * d,
                    0.5 * abs(ey - ty) + 2 * d)  # fmt: skip
    if win is None:
        return
    sl, xs, ys = win
    xs, ys = xs + _F32(0.5 * (ex - tx)), ys + _F32(0.5 * (ey - ty))  # relative to the tip
    s_ = xs * _F32(ux) + ys * _F32(uy)
    v = xs * _F32(uy) - ys * _F32(ux)  # towards world "up" of the shank
    lam = math.radians(ng.half_apex_deg)
    if ng.shape == "bevel":
        face = v * _F32(math.cos(2 * lam)) - s_ * _F32(math.sin(2 * lam))
        sd = np.maximum(np.maximum(-v, v - _F32(d)), face)
        vc = v - _F32(0.5 * d)
    else:
        av = np.abs(v)
        taper = (av - s_ * _F32(math.tan(lam))) * _F32(math.cos(lam))
        sd = np.maximum(np.maximum(av - _F32(0.5 * d), taper), -s_)
        vc = v
    m = _inside(sd)
    rr = np.clip(np.abs(vc) / _F32(0.5 * d), 0.0, 1.0)
    ri = rng.uniform(0.45, 0.75)
    wall = np.sqrt(1.0 - rr * rr) - np.sqrt(np.clip(ri * ri - rr * rr, 0.0, None))
    alpha = _F32(rng.uniform(0.2, 0.5))
    edge = _line(sd, max(0.7, 0.5 / sc.s)) * _F32(rng.uniform(0.2, 0.5))
    sc.p[sl] = sc.p[sl] * (1.0 - alpha * m) + m * wall * _F32(rng.uniform(0.5, 1.0))
    sc.a[sl] = (
        sc.a[sl] * (1.0 - alpha * m)
        + edge
        + m * (_F32(rng.uniform(0.0, 0.12)) * wall - _F32(rng.uniform(0.0, 0.08)) * (rr < ri))
    )
    sc.labels[sl][sd < 0] = 4


def _draw_dust(rng: np.random.Generator, sc: _Scene, g: Geometry, n: int) -> None:
    """Dark specks, debris bound to the zona and out-of-focus rings (background)."""
    h, w = sc.labels.shape
    for _ in range(n):
        if rng.random() < 0.4:  # debris (sperm heads, granules) on the zona's outer edge
            ang, rad = rng.uniform(0, 2 * math.pi), g.zona_semi_axes_um[1] + rng.uniform(0, 15)
            x, y = sc.px(rad * math.cos(ang), rad * math.sin(ang))
        else:
            x, y = rng.uniform(0, w), rng.uniform(0, h)
        ring = rng.random() < 0.25
        r = rng.uniform(4.0, 12.0) / sc.s if ring else rng.uniform(0.5, 2.5) / sc.s
        win = sc.window(x, y, 2 * r + 2, 2 * r + 2)
        if win is None:
            continue
        sl, xs, ys = win
        dist = np.sqrt(xs * xs + ys * ys)
        if ring:
            sc.p[sl] += _F32(rng.uniform(0.1, 0.3)) * _line(dist - _F32(r), 1.0 / sc.s)
        else:
            sc.a[sl] += _F32(rng.uniform(0.1, 0.5)) * np.exp(-((dist / _F32(r)) ** 2))
            sc.p[sl] += _F32(rng.uniform(0.0, 0.5)) * np.exp(-((dist / _F32(r)) ** 2))


# ---------------------------------------------------------------------------- optics, sensor
def _render_modality(sc: _Scene, style: SynthStyle) -> NDArray[np.float32]:
    """Transmitted intensity relative to the background: absorption plus the phase signal."""
    s = sc.s
    sig_um = {"brightfield": 1.2, "hoffman": 0.9, "dic": 0.6}[style.modality]
    pb = cv2.GaussianBlur(sc.p, (0, 0), max(0.5, sig_um / s))
    th = math.radians(style.shear_angle_deg)
    if style.modality == "brightfield":
        lap = cv2.Laplacian(pb, cv2.CV_32F, ksize=3) * _F32(1.0 / (s * s))
        relief = lap * _F32(-0.5 * math.copysign(1.0, math.cos(th)))
        absorb = sc.a
    else:
        gx = cv2.Sobel(pb, cv2.CV_32F, 1, 0, ksize=3) * _F32(0.125 / s)
        gy = cv2.Sobel(pb, cv2.CV_32F, 0, 1, ksize=3) * _F32(0.125 / s)
        relief = gx * _F32(math.cos(th)) - gy * _F32(math.sin(th))
        absorb = sc.a * _F32(0.5 if style.modality == "dic" else 0.7)
    return _F32(1.0) + _F32(style.contrast) * (relief * _F32(style.relief_gain) - absorb)


def _illumination(rng: np.random.Generator, shape: tuple[int, int], style: SynthStyle) -> NDArray:
    """Smooth illumination gradient times vignetting (1 at the centre)."""
    h, w = shape
    d = rng.uniform(0.0, 2.0 * math.pi)
    xs = (np.arange(w, dtype=_F32)[None, :] - _F32(w / 2)) / _F32(max(h, w))
    ys = (np.arange(h, dtype=_F32)[:, None] - _F32(h / 2)) / _F32(max(h, w))
    grad = _F32(1.0) + _F32(style.illumination_gradient) * (
        xs * _F32(math.cos(d)) + ys * _F32(math.sin(d))
    )
    r2 = (xs * xs + ys * ys) * _F32(max(h, w) ** 2 / ((w / 2) ** 2 + (h / 2) ** 2))
    return grad * (_F32(1.0) - _F32(style.vignetting) * r2)


def _degrade(rng: np.random.Generator, img: NDArray, style: SynthStyle) -> NDArray[np.uint8]:
    """Defocus blur, sensor noise, resampling and JPEG compression."""
    h, w = img.shape
    if style.blur_px > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), style.blur_px)
    sd = cv2.sqrt(cv2.max(img, 0.0) * _F32(0.02) + _F32(style.noise_sigma_grey**2))
    img = img + cv2.multiply(_white(rng, img.shape), sd)
    if style.resample_factor < 0.999:
        small = (max(2, round(w * style.resample_factor)), max(2, round(h * style.resample_factor)))
        img = cv2.resize(img, small, interpolation=cv2.INTER_AREA)
        img = cv2.resize(img, (w, h), interpolation=cv2.INTER_LINEAR)
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if style.jpeg_quality:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(style.jpeg_quality)])
        if ok:
            out = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    return out


# --------------------------------------------------------------------------- framing, truth
def _extent_um(g: Geometry) -> tuple[float, float, float]:
    """Leftmost and rightmost world x that must be in view, and the zona's half-height [µm]."""
    a, b = g.zona_semi_axes_um
    t = math.radians(g.zona_angle_deg)
    x_ext = math.hypot(a * math.cos(t), b * math.sin(t))
    y_ext = math.hypot(a * math.sin(t), b * math.cos(t))
    lo = g.holding.tip_face_x_um if g.holding else -x_ext
    hi = max(x_ext, g.needle.tip_um[0] + 2.0 * g.needle.outer_diameter_um) if g.needle else x_ext
    return lo, hi, y_ext


def _draw_shape(rng: np.random.Generator, g: Geometry, s: float) -> tuple[int, int]:
    """Image shape (H, W) with the cell 50-95 % of the short side where the limits allow."""
    lo, hi, y_ext = _extent_um(g)
    side = 2.0 * y_ext / s / rng.uniform(0.5, 0.95)
    hgt = int(np.clip(side * rng.uniform(0.85, 1.15), _MIN_SIDE, _MAX_SIDE))
    need_w = (hi - lo) / s + 12.0
    wid = int(np.clip(max(hgt * rng.uniform(1.0, 1.45), need_w), _MIN_SIDE, _MAX_SIDE))
    return hgt, wid


def _draw_center(
    rng: np.random.Generator, g: Geometry, s: float, shape: tuple[int, int]
) -> tuple[float, float]:
    """Zona centre [px] with the scene mostly in view (holding tip face 3 px or more inside)."""
    h, w = shape
    lo, hi, y_ext = _extent_um(g)
    span = (hi - lo) / s
    first = 3.0 if g.holding else -0.08 * span
    room = max(0.0, w - 3.0 - span - first)
    left = first + room * (rng.uniform(0.0, 0.5) ** 2 * 4.0 if g.holding else rng.uniform(0, 1))
    cx = min(left, first + room) - lo / s
    ry = y_ext / s
    if h > 1.8 * ry:
        cy = rng.uniform(0.9 * ry, h - 0.9 * ry)
    else:
        cy = 0.5 * h + rng.uniform(-0.05, 0.05) * h
    return float(cx), float(cy)


def _truth(
    sc: _Scene, g: Geometry, style: SynthStyle, species: str, pb_px: tuple[float, float]
) -> dict[str, Any]:
    """Ground truth in the detection format (pixels, world angles)."""
    a, b = g.zona_semi_axes_um
    truth: dict[str, Any] = {
        "cytoplasm": {"center_px": list(sc.px(*g.cytoplasm_offset_um)),
                      "radius_px": g.cytoplasm_radius_um / sc.s},
        "zona": {"center_px": [sc.cx, sc.cy], "axes_px": [a / sc.s, b / sc.s],
                 "angle_deg": g.zona_angle_deg},
        "holding_pipette": None,
        "injection_pipette": None,
        "polar_body": None,
    }  # fmt: skip
    if g.holding is not None:
        fx, ay = sc.px(g.holding.tip_face_x_um, g.holding.axis_y_um)
        ro = 0.5 * g.holding.outer_diameter_um / sc.s
        truth["holding_pipette"] = {"bbox_px": [0.0, ay - ro, fx, ay + ro]}
    if g.needle is not None:
        tip, ul = _needle_points(sc, g.needle)
        d_px = g.needle.outer_diameter_um / sc.s
        truth["injection_pipette"] = {"tip_px": tip, "upper_left_px": ul, "outer_diameter_px": d_px}
    if g.polar_body_angle_deg is not None:
        truth["polar_body"] = {"center_px": list(pb_px),
                               "radius_px": 0.5 * g.polar_body_diameter_um / sc.s,
                               "angle_deg": g.polar_body_angle_deg}  # fmt: skip
    style_dict = dataclasses.asdict(style)
    style_dict["hard_cases"] = list(style.hard_cases)
    truth.update(um_per_px=sc.s, style=style_dict, species=species)
    return truth


def synthesize(
    rng: np.random.Generator,
    style: SynthStyle | None = None,
    shape: tuple[int, int] | None = None,
    *,
    geometry: Geometry | None = None,
    species: str = "porcine",
    center_px: tuple[float, float] | None = None,
) -> SynthImage:
    """Draw one synthetic micrograph with its ground truth and label map.

    Parameters
    ----------
    rng : numpy.random.Generator
        The only source of randomness; the same state gives the same image.
    style : SynthStyle, optional
        Imaging conditions; :func:`random_style` when omitted.
    shape : tuple of int, optional
        Image shape (H, W) [px]; drawn in 300-1600 px per side (cell 50-95 % of the short side)
        when omitted.
    geometry : Geometry, optional
        Scene geometry [µm]; :func:`random_geometry` (with the style's hard cases) when omitted.
    species : {"porcine", "human", "mouse"}, default "porcine"
        Preset of the random geometry (recorded in the truth).
    center_px : tuple of float, optional
        Image position (x, y) of the zona centre; drawn so the scene is mostly in view (the
        holding pipette's tip face 3 px or more inside the left border) when omitted.

    Returns
    -------
    SynthImage
    """
    style = style if style is not None else random_style(rng, species=species)
    g = geometry if geometry is not None else random_geometry(rng, species, style.hard_cases)
    s = style.um_per_px
    shape = tuple(shape) if shape is not None else _draw_shape(rng, g, s)  # type: ignore[assignment]
    cx, cy = center_px if center_px is not None else _draw_center(rng, g, s, shape)
    h, w = shape
    sc = _Scene(np.zeros(shape, _F32), np.zeros(shape, _F32), np.zeros(shape, np.uint8),
                float(cx), float(cy), s, _textures(rng, shape, s))  # fmt: skip
    _draw_neighbours(rng, sc, g, style)
    _draw_zona(rng, sc, g, style)
    _draw_cytoplasm(rng, sc, g, style)
    pb_px = _draw_polar_body(rng, sc, g, style) if g.polar_body_angle_deg is not None else (0, 0)
    _draw_dust(rng, sc, g, style.n_dust)
    if g.holding is not None:
        _draw_holding(rng, sc, g.holding)
    if g.needle is not None:
        _draw_needle(rng, sc, g.needle)
    t = _render_modality(sc, style)
    img = t * _illumination(rng, (h, w), style) * _F32(style.background_grey)
    image = _degrade(rng, img, style)
    truth = _truth(sc, g, style, species, pb_px)
    return SynthImage(image=image, truth=truth, labels=sc.labels, style=style, geometry=g)
