"""calibration.detect: the structures' dataclasses, input checks and the status line."""

import math

import cv2
import numpy as np
import pytest

from calibration.detect import (
    CYTOPLASM_RADIUS_UM,
    Cytoplasm,
    DetectionError,
    HoldingPipette,
    InjectionPipette,
    Zona,
    as_gray,
    status_line,
)
from cellsim.errors import CellsimError


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((480, 640), np.uint8), "uniform"),
        (np.full((480, 640), 128, np.uint16), "uniform"),
        (np.zeros((20, 30), np.uint8), "too small"),
        (np.broadcast_to(np.uint8(0), (9000, 9000)), "larger than"),
        (np.zeros((480, 640, 2), np.uint8), "expected a grey or colour image"),
        (np.zeros((4, 480, 640), np.uint8), "expected a grey or colour image"),
        (np.full((480, 640), np.nan, np.float32), "NaN"),
        (np.zeros((480, 640), bool), "unsupported pixel type"),
    ],
)
def test_bad_images_give_one_line_errors(image, message):
    with pytest.raises(ValueError, match=message) as info:
        as_gray(image)
    assert "\n" not in str(info.value)


def test_as_gray_of_colour_deep_and_float_inputs():
    rng = np.random.default_rng(0)
    g8 = rng.integers(0, 256, (120, 160)).astype(np.uint8)
    ref = as_gray(g8)
    assert ref.dtype == np.float32 and ref.shape == (120, 160)
    assert np.array_equal(ref, g8.astype(np.float32))  # uint8 grey is kept as it is
    for other in (cv2.cvtColor(g8, cv2.COLOR_GRAY2BGR), cv2.cvtColor(g8, cv2.COLOR_GRAY2BGRA),
                  g8[:, :, None]):  # fmt: skip
        assert np.abs(as_gray(other) - ref).max() <= 1.0
    # 16 bit and float are stretched to their 0.1-99.9 percentile range
    deep = as_gray(g8.astype(np.uint16) * 200 + 1000)
    assert deep.min() >= 0.0 and deep.max() <= 255.0
    assert np.corrcoef(deep.ravel(), ref.ravel())[0, 1] > 0.999
    flt = as_gray(g8.astype(np.float64) / 255.0)
    assert np.corrcoef(flt.ravel(), ref.ravel())[0, 1] > 0.999


def test_structures_geometry_and_json():
    c = Cytoplasm((10.0, 20.0), 30.0, 0.9)
    assert c.to_dict() == {"center_px": [10.0, 20.0], "radius_px": 30.0, "score": 0.9}
    h = HoldingPipette((0.0, 40.0, 55.0, 100.0))
    assert h.axis_y_px == 70.0 and h.outer_diameter_px == 60.0
    assert h.to_dict()["bbox_px"] == [0.0, 40.0, 55.0, 100.0]
    # bevel: the lower-left vertex to the upper-left one spans the outer diameter over dx
    n = InjectionPipette((100.0, 50.0), (100.0 + 10.0 / math.tan(math.radians(60)), 40.0), 10.0)
    assert n.half_apex_deg == pytest.approx(30.0)
    assert set(n.to_dict()) == {"tip_px", "upper_left_px", "outer_diameter_px", "score"}
    z = Zona((0.0, 0.0), (60.0, 50.0), 30.0, n_points=80, score=0.7)
    assert z.radius_px(math.radians(30.0)) == pytest.approx(60.0)
    assert z.radius_px(math.radians(120.0)) == pytest.approx(50.0)
    assert z.radius_px(np.radians([210.0, -60.0])) == pytest.approx([60.0, 50.0])
    assert z == Zona((0.0, 0.0), (60.0, 50.0), 30.0, n_points=3, score=0.7)  # n_points not compared
    assert set(z.to_dict()) == {"center_px", "axes_px", "angle_deg", "score"}


def test_status_line_and_error_type():
    assert status_line({"cytoplasm": "ok", "zona": "zona pellucida not found: x"}) == (
        "cytoplasm: ok; zona: zona pellucida not found: x"
    )
    assert issubclass(DetectionError, CellsimError)
    lo, hi = CYTOPLASM_RADIUS_UM
    assert lo < 37.5 and hi > 57.5  # mouse to human cytoplasm radii
