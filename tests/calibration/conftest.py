"""Shared inputs of the calibration tests: generated cells and clips (seeded, made once), and
the shared folder of hand-labelled real micrographs."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from calibration.synth import Geometry, HoldingGlass, NeedleGlass, random_style, synthesize

REAL_DIR = Path(__file__).resolve().parents[2].parent / "shared" / "real-micrographs"
"""The hand-labelled development images (never copied into the repository)."""

SCALE = 0.6
"""Scale of the held cells and the clip [µm / px]."""

HELD_GEOMETRY = Geometry(
    zona_semi_axes_um=(63.0, 61.0),
    zona_angle_deg=20.0,
    zona_thickness_um=10.0,
    cytoplasm_radius_um=49.0,
    polar_body_angle_deg=60.0,
    polar_body_diameter_um=17.0,
    holding=HoldingGlass(100.0, 25.0, -60.0, 0.0),
    needle=NeedleGlass((90.0, 8.0), 18.0, "bevel", 0.0, 30.0),
)
"""A porcine oocyte held by the holding pipette, the needle outside it on the right."""

HELD_CENTER_PX = (290.0, 245.0)

# (modality, style seed, image seed): one image per modality on which every step succeeds
HELD_CASES = (("brightfield", 52, 2), ("hoffman", 50, 0), ("dic", 50, 0))


def held_style(modality: str, seed: int):
    """A random style of the modality at :data:`SCALE`, without cumulus or neighbours."""
    st = random_style(np.random.default_rng(seed), 0.0, modality=modality)
    return dataclasses.replace(st, um_per_px=SCALE, cumulus=0.0, n_neighbours=0)


def held_cell(modality="brightfield", style_seed=52, seed=2, geometry=HELD_GEOMETRY):
    """One 480x640 image of :data:`HELD_GEOMETRY` (or another geometry)."""
    return synthesize(
        np.random.default_rng(seed), held_style(modality, style_seed), (480, 640),
        geometry=geometry, center_px=HELD_CENTER_PX,
    )  # fmt: skip


@pytest.fixture(scope="session")
def held_cells():
    """The held cell in each modality (:data:`HELD_CASES`)."""
    return [held_cell(*case) for case in HELD_CASES]


CLIP_A0_DEG = 30.0
CLIP_STEP_DEG = 4.0
CLIP_MISSING = 8
"""Frame of the clip in which the polar body is not drawn."""


@pytest.fixture(scope="session")
def clip():
    """A 12-frame rotation: the polar body turns by 4° a frame, absent in frame 8.

    Returns (frames, true angles); the true angle of the missing frame is where the rotation
    would have put it.
    """
    frames, angles = [], []
    for i in range(12):
        a = CLIP_A0_DEG + CLIP_STEP_DEG * i
        g = dataclasses.replace(
            HELD_GEOMETRY, polar_body_angle_deg=None if i == CLIP_MISSING else a
        )
        frames.append(held_cell("brightfield", 52, 300 + i, g).image)
        angles.append(a)
    return frames, angles


@pytest.fixture(scope="session")
def real_dir():
    """The shared real-micrograph folder; skips the test when it is absent."""
    if not (REAL_DIR / "labels.json").is_file():
        pytest.skip(f"{REAL_DIR}: the shared real-micrograph folder is absent")
    return REAL_DIR
