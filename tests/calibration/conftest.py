"""Shared synthetic images for the calibration tests (seeded, generated once per session)."""

import numpy as np
import pytest

from calibration.synth import random_style, synthesize, with_hard_cases


def _make(seed, *cases):
    rng = np.random.default_rng(seed)
    style = random_style(rng, hard_case_prob=0.0)
    if cases:
        style = with_hard_cases(style, *cases)
    return synthesize(rng, style)


@pytest.fixture(scope="session")
def plain_images():
    """Six ordinary images of varied style."""
    return [_make(100 + i) for i in range(6)]


@pytest.fixture(scope="session")
def hard_images():
    """Hard cases, two of each: polar body near the holding pipette, touching, low contrast."""
    return {
        case: [_make(200 + 10 * k + i, case) for i in range(2)]
        for k, case in enumerate(("pb_near_holding", "touching", "low_contrast"))
    }
