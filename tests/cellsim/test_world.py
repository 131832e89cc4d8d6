"""The pymunk world: indentation from contacts, Eq. 4 rotation, lock zone, blocking, replay."""

import math
import pickle

import pytest

from cellsim import mechanics
from cellsim.params import SimParams
from cellsim.world import World

P = SimParams()  # nominal: a = 64.0625 µm, b = 62.5 µm


def poke_from_top(depth_um, x_um=-20.0, polar_deg=90.0):
    """Lower the pipette's flat bottom edge onto the top of the cell to ``depth_um``."""
    b = P.cell.semi_minor_um
    w = World(P, math.radians(polar_deg), (x_um, b + 10.0))
    steps = round(10.0 + depth_um)
    for _ in range(steps):
        r = w.move(0.0, -1.0)
    return w, r


def test_flat_poke_indentation_is_the_geometric_overlap():
    # The 64-gon has a vertex exactly at (0, b); the bottom edge at y = b - 3 overlaps it by 3 µm.
    _, r = poke_from_top(3.0)
    assert r.in_contact
    assert r.indentation_um == pytest.approx(3.0, abs=1e-6)
    assert r.contact_point_um[1] == pytest.approx(P.cell.semi_minor_um, abs=0.2)
    assert math.degrees(r.contact_angle_rad) == pytest.approx(90.0, abs=1.0)


def test_record_forces_follow_eq1_to_eq3():
    _, r = poke_from_top(4.0)
    p = P
    f_in = mechanics.indentation_force(
        r.indentation_um * 1e-6, p.cell.youngs_modulus_pa, p.pipettes.half_apex_rad, 0.5
    )
    assert r.indentation_force_n == pytest.approx(f_in, rel=1e-12)
    assert r.force_n == pytest.approx(
        mechanics.max_friction_force(f_in, p.contact.mu_injection), rel=1e-12
    )
    f_min = mechanics.min_rotation_force(
        r.contact_angle_rad, p.contact.mu_holding, p.contact.mu_injection, p.holding_force_n
    )
    assert r.min_force_n == pytest.approx(f_min, rel=1e-12)


def test_sliding_past_threshold_turns_the_cell_by_delta_phi_in():
    # Threshold at 12 o'clock is ≈ 4.6 µm for the nominal parameters.
    assert World(P, 0.0, (150.0, 0.0)).threshold_depth_um(math.pi / 2) == pytest.approx(
        4.605, abs=0.01
    )
    w, _ = poke_from_top(7.0)
    start = w.polar_angle_rad
    total = 0.0
    for _ in range(10):
        r = w.move(1.0, 0.0)
        assert r.force_n >= r.min_force_n
        assert r.rotation_rad == r.delta_phi_in_rad
        assert r.rotation_rad < 0  # sliding right on top turns the cell clockwise
        total += r.rotation_rad
    # ≈ 1 µm / 55 µm per step (contact radius b - d)
    assert total == pytest.approx(-10.0 / 55.5, rel=0.03)
    assert mechanics.wrap_angle(w.polar_angle_rad - start) == pytest.approx(total, abs=1e-12)


def test_below_threshold_no_rotation():
    w, r = poke_from_top(2.0)
    assert r.force_n < r.min_force_n
    start = w.polar_angle_rad
    for _ in range(10):
        r = w.move(1.0, 0.0)
        assert r.in_contact and r.rotation_rad == 0.0
    assert w.polar_angle_rad == start


def test_three_oclock_is_self_locking():
    a = P.cell.semi_major_um
    w = World(P, math.radians(90.0), (a + 15.0, -5.0))
    for _ in range(15 + 10):  # 10 µm deep into the cell at three o'clock
        r = w.move(-1.0, 0.0)
    assert r.in_contact and r.indentation_um > 8.0
    assert abs(math.degrees(r.contact_angle_rad)) < 10.0
    assert r.min_force_n == math.inf
    start = w.polar_angle_rad
    for dy in [1.0] * 5 + [-1.0] * 10:
        r = w.move(0.0, dy)
        assert r.rotation_rad == 0.0
    assert w.polar_angle_rad == start


def test_polar_body_turns_with_the_cell():
    w, _ = poke_from_top(7.0, polar_deg=45.0)
    cx, cy = w.polar_body_center_um
    r0 = math.hypot(cx, cy)
    before = math.atan2(cy, cx)
    turned = sum(w.move(1.0, 0.0).rotation_rad for _ in range(8))
    cx, cy = w.polar_body_center_um
    assert math.hypot(cx, cy) == pytest.approx(r0, rel=1e-9)
    assert mechanics.wrap_angle(math.atan2(cy, cx) - before) == pytest.approx(turned, abs=1e-9)
    assert w.polar_angle_rad == pytest.approx(math.radians(45.0) + turned, abs=1e-9)
    # it sits inside the edge: r_edge - r_pb from the centre
    assert r0 < P.cell.semi_major_um - P.cell.polar_body_radius_um + 1e-6


def test_holding_pipette_blocks_the_injection_pipette():
    _, y0, x1, y1 = World(P, 0.0, (150.0, 0.0)).holding_rect_um
    assert x1 == pytest.approx(-P.cell.semi_major_um)  # tangent to the cell
    assert (y0, y1) == (-50.0, 50.0)
    # The rod runs over the cell to the right, so it starts above the cell's top and comes down
    # through the zona (a start on the holding pipette's face would overlap the cell).
    top = y1 + 14.0
    assert top > P.cell.semi_minor_um
    w = World(P, 0.0, (x1 - 30.0, top))
    results = [w.move(0.0, -1.0) for _ in range(17)]
    assert [r.blocked for r in results] == [False] * 14 + [True] * 3
    assert w.tip_um == (x1 - 30.0, y1)
    assert w.move(0.0, 1.0).blocked is False  # moving away is allowed
    with pytest.raises(ValueError, match="inside the holding pipette"):
        World(P, 0.0, (x1 - 30.0, 0.0))


@pytest.mark.parametrize(
    "tip",
    [
        (0.0, 0.0),  # the tip at the cell centre
        (P.cell.semi_major_um - 1.0, 0.0),  # the tip 1 µm into the zona at three o'clock
        (0.0, P.cell.semi_minor_um - 0.5),  # the rod's lower edge just inside the top
        (-100.0, P.cell.semi_minor_um - 0.5),  # the tip clear, the rod across the cell
    ],
)
def test_a_start_overlapping_the_cell_is_refused(tip):
    with pytest.raises(ValueError, match="puts the pipette inside the cell"):
        World(P, 0.0, tip)


def test_a_start_touching_or_clear_of_the_cell_is_accepted():
    a, b = P.cell.semi_major_um, P.cell.semi_minor_um
    for tip in ((a + 0.01, 0.0), (0.0, b + 0.01), (-100.0, b + 0.5), (150.0, 0.0)):
        assert World(P, 0.0, tip).move(0.0, 0.0).in_contact is False


def test_bad_construction_values():
    with pytest.raises(ValueError, match="polar_angle_rad"):
        World(P, math.nan, (150.0, 0.0))
    with pytest.raises(ValueError, match=r"tip_um\[1\]"):
        World(P, 0.0, (150.0, math.inf))


MOVES = [(0.0, -1.0)] * 20 + [(1.0, 0.0)] * 15 + [(0.0, 1.0)] * 3 + [(-1.0, 0.0)] * 12


def run(world, moves):
    return [world.move(*m) for m in moves]


def test_bit_identical_replay():
    a = run(World(P, 1.0, (-10.0, 75.0)), MOVES)
    b = run(World(P, 1.0, (-10.0, 75.0)), MOVES)
    assert a == b
    assert any(r.rotation_rad != 0.0 for r in a)


def test_pickle_and_copy_continue_identically():
    w = World(P, 1.0, (-10.0, 75.0))
    run(w, MOVES[:25])
    clone = pickle.loads(pickle.dumps(w))
    twin = w.copy()
    assert clone.snapshot() == w.snapshot()
    rest = MOVES[25:]
    expected = run(w, rest)
    assert run(clone, rest) == expected
    assert run(twin, rest) == expected
    assert clone.holding_rect_um == w.holding_rect_um


def test_rotated_ellipse_contact_angle_uses_the_paper_formula():
    p = SimParams().replace(ellipticity=1.05)
    theta = math.radians(30.0)
    w = World(p, 0.0, (-30.0, 90.0), major_axis_angle_rad=theta)
    r = None
    for _ in range(40):
        r = w.move(0.0, -1.0)
        if r.indentation_um > 2.0:
            break
    x, y = r.contact_point_um
    gamma = math.atan2(y, x) - theta
    expected = mechanics.contact_normal_angle(
        gamma, p.cell.semi_major_um, p.cell.semi_minor_um, theta
    )
    assert r.contact_angle_rad == pytest.approx(expected, abs=1e-12)


def test_errors_inside_the_collision_callback_are_raised_not_swallowed(monkeypatch):
    w, _ = poke_from_top(3.0)

    def broken(arbiter):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(w, "_apply_contact", broken)
    with pytest.raises(ZeroDivisionError, match="boom"):
        w.move(0.0, -1.0)


def test_bare_space_step_by_a_user_is_harmless():
    w, _ = poke_from_top(7.0)
    angle = w.major_axis_angle_rad
    w.space.step(1 / 60)  # zero move: Δφ_in = 0, no rotation
    assert w.major_axis_angle_rad == angle
