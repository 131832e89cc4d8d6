"""The tip read from abstract frames by the injection pipette's known shape."""

import numpy as np
import pytest

from agents.dqn.tip_reader import RING_UM, TipReader, TipReading, injection_coverage
from cellsim.params import PipetteParams, SimParams
from cellsim.render import FrameRenderer
from cellsim.task import FIELD_OF_VIEW_UM
from cellsim.world import World, WorldState

X0, Y0, X1, Y1 = FIELD_OF_VIEW_UM


def _frame(tip, params=None):
    world = World.from_state(WorldState(params or SimParams(), tip, 0.3, 1.0, 0))
    return FrameRenderer().abstract_frame(world)


def _true(tip):
    return tip[0] - X0, X1 - tip[0], tip[1] - Y0, Y1 - tip[1]


def _near_edge_tips(rng, n, within_um):
    """Tips within ``within_um`` of an edge, clear of the cell and the holding pipette."""
    tips = []
    while len(tips) < n:
        side, dist = rng.integers(4), rng.uniform(0.05, within_um)
        if side == 0:  # beside the holding pipette, above or below it
            tip = (X0 + dist, rng.choice([rng.uniform(52, Y1), rng.uniform(Y0, -72)]))
        elif side == 1:
            tip = (X1 - dist, rng.uniform(Y0, Y1))
        elif side == 2:
            tip = (rng.uniform(80, X1), Y0 + dist)
        else:
            tip = (rng.uniform(X0, X1), Y1 - dist)
        if tip[1] >= 75 or tip[1] + 20 <= -75 or tip[0] > 80:  # the rod passes the cell
            tips.append((float(tip[0]), float(tip[1])))
    return tips


def test_reads_every_edge_within_a_micrometre_near_the_edges():
    reader = TipReader()
    errors, corner_errors = [], []
    for tip in _near_edge_tips(np.random.default_rng(3), 240, 6.0):
        reading = reader.read(_frame(tip))
        true = _true(tip)
        if reading is None:  # only a rod all but out of sight, at the right edge
            assert true[1] < 0.1
            continue
        read = reading.distances_um
        assert reading.tip_um == pytest.approx(tip, abs=2.5)  # along a side: its far axis
        for r, t in zip(read, true, strict=True):
            if t < 6.0:
                corner = sorted(true)[1] < 2.0  # within 2 µm of two edges
                (corner_errors if corner else errors).append(r - t)
    errors = np.asarray(errors)
    assert len(errors) > 200
    assert np.quantile(np.abs(errors), 0.99) < 0.7
    assert errors.max() < 1.0  # never more than 1 µm farther than the truth
    assert max(corner_errors, default=0.0) < 2.0


def test_the_search_beats_the_rough_reading():
    # the same frames read roughly (the lowest, leftmost covered pixel) are up to 8 µm off
    reader = TipReader()
    tip = (X1 - 3.3, 40.6)
    reading = reader.read(_frame(tip))
    assert reading.distances_um[1] == pytest.approx(3.3, abs=0.6)
    assert reading.tip_um == pytest.approx(tip, abs=0.6)
    assert reader.searches == 1
    assert reader.read(_frame(tip)) is reading and reader.searches == 1  # the same frame again
    # one move on, the tip is found by drawing the pipette one move from the last reading
    assert reader.read(_frame((X1 - 4.3, 40.6))).distances_um[1] == pytest.approx(4.3, abs=0.6)
    assert (reader.searches, reader.tracked) == (1, 1)
    assert reader.read(_frame((X1 - 4.3, 42.6))).tip_um == pytest.approx((X1 - 4.3, 42.6), abs=0.6)
    assert (reader.searches, reader.tracked) == (2, 1)  # two moves on: searched again


def test_far_from_the_edges_it_gives_lower_bounds_without_searching():
    reader = TipReader()
    rng = np.random.default_rng(4)
    for _ in range(40):
        tip = (float(rng.uniform(80.0, X1 - 15.0)), float(rng.uniform(Y0 + 15.0, Y1 - 15.0)))
        if abs(tip[1] + 10.0) < 85.0:
            continue  # the rod would cross the cell
        reading = reader.read(_frame(tip))
        read, true = reading.distances_um, _true(tip)
        assert reading.tip_um is None or min(read) < 25.0
        assert all(r <= t + 1e-9 for r, t in zip(read, true, strict=True)), (tip, read)
        assert min(read) > 10.0 or min(true) < 25.0
    assert reader.searches < 40
    # only the rod crossing the right side: farther than the band's width from every edge
    assert reader.read(_frame((60.0, 100.0))) == TipReading((RING_UM,) * 4, None)


@pytest.mark.parametrize("x_um", [150.05, 150.5, 150.95])
@pytest.mark.parametrize("from_top_um", [0.05, 0.2, 0.5, 0.9])
def test_a_tip_at_the_top_in_the_right_sides_first_column_is_not_the_rod_crossing(
    x_um, from_top_um
):
    # The rod cut by the top edge, its tip in the first column of the right side's band, once
    # passed for the rod crossing that side: "40 µm from every edge", a move up allowed.
    tip = (x_um, Y1 - from_top_um)
    reading = TipReader().read(_frame(tip))
    assert reading is not None and reading.tip_um is not None
    assert reading.distances_um[3] <= from_top_um + 0.6


def test_reads_the_frames_of_an_episode_as_the_env_draws_them():
    import cellsim

    env = cellsim.make_env(obs_mode="pixels")
    obs, _ = env.reset(seed=5)
    reader = TipReader()
    world = env.unwrapped.world
    checked = 0
    for _ in range(500):  # up to 3 µm from the top, then right until out of sight
        obs, _, terminated, truncated, _ = env.step(1 if world.tip_um[1] < Y1 - 3.0 else 4)
        if terminated or truncated:
            break
        reading = reader.read(obs)  # the newest frame of the stack
        read, true = None if reading is None else reading.distances_um, _true(world.tip_um)
        corner = sorted(true)[1] < 10.0
        for k in range(4):
            if true[k] < 10.0 and read is not None:
                # within 1 µm; in a corner, where little of the rod is in sight, up to 1.5 µm
                # too far and 4 µm too near
                low, high = (4.0, 1.5) if corner else (1.0, 1.0)
                assert true[k] - low <= read[k] <= true[k] + high, (
                    world.tip_um,
                    read,
                )
                checked += 1
    assert terminated and env.unwrapped.world.tip_um[0] > X1  # it did leave at the right
    assert checked > 20


def test_gives_up_where_the_band_holds_something_else():
    reader = TipReader()
    frame = _frame((X1 - 5.0, 40.0))
    frame[5, 2] = 160  # a cell's grey level in the band
    assert injection_coverage(frame) is None
    assert reader.read(frame) is None
    assert reader.read(np.zeros((80, 80), np.uint8)) is None  # no pipette in sight
    with pytest.raises(ValueError, match="80×80 frames"):
        reader.read(np.zeros((40, 40), np.uint8))


def test_coverage_is_the_injection_pipettes_share_of_each_pixel():
    tip = (X0 + 12.0, 100.0)  # a whole number of µm: the rod fills whole sub-pixels
    cover = injection_coverage(_frame(tip))
    d = PipetteParams().injection_outer_diameter_um
    bevel = d / np.tan(np.radians(60.0))
    left_side = cover[:, :10].sum() * 16.0  # µm² in the first 40 µm
    assert left_side == pytest.approx(d * (RING_UM - 12.0) - 0.5 * d * bevel, abs=0.06 * d * 40)
    assert cover[:, 10:70].sum() == 0.0  # the interior is not read
