"""Eq. 1-4 against numbers worked out by hand, and their properties (hypothesis)."""

import math

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st

from cellsim import mechanics as m

DEG = math.pi / 180.0


# ---------------------------------------------------------------- hand-calculated values
def test_eq1_hertz_indentation_force_by_hand():
    # (2/π)·tan30°·E/(1-ν²)·d² = 0.6366198·0.5773503·10000/0.75·(5e-6)² = 1.2251753e-7 N
    f = m.indentation_force(5e-6, 10_000.0, 30 * DEG, 0.5)
    assert f == pytest.approx(1.2251753e-7, rel=1e-6)


def test_eq1_no_contact_gives_zero_force():
    assert m.indentation_force(-1e-6, 1e4, 30 * DEG) == 0.0
    assert m.indentation_force(0.0, 1e4, 30 * DEG) == 0.0


def test_eq2_friction_cone_by_hand():
    # μ_I = 0.75: cos(arctan 0.75) = 0.8, so F_I = F_In / 0.8
    assert m.max_friction_force(1e-7, 0.75) == pytest.approx(1.25e-7, rel=1e-12)


def test_aspiration_force_by_hand():
    # π·(12.5 µm)²·4000 Pa = π·6.25e-7 N = 1.9634954e-6 N
    assert m.aspiration_force(12.5e-6, 4000.0) == pytest.approx(1.9634954e-6, rel=1e-7)


def test_contact_normal_angle_by_hand():
    # a = 2, b = 1, γ = 45°: α = arctan(4) = 75.963757°
    assert m.contact_normal_angle(45 * DEG, 2.0, 1.0, 0.0) == pytest.approx(75.963757 * DEG)
    assert m.contact_normal_angle(45 * DEG, 2.0, 1.0, 10 * DEG) == pytest.approx(85.963757 * DEG)
    # second quadrant, where a naive arctan would be off by 180°
    assert m.contact_normal_angle(135 * DEG, 2.0, 1.0, 0.0) == pytest.approx(104.036243 * DEG)
    # a circle: the normal is radial
    assert m.contact_normal_angle(-120 * DEG, 1.0, 1.0, 0.0) == pytest.approx(-120 * DEG)


def test_eq3_force_triangle_by_hand():
    # μ_H = 0.75 → sqrt(1 + μ_H²) = 1.25 and arctan μ_H = 36.869898°; μ_I = 0.
    f_h = 1e-6
    opt = (90 + 36.869898) * DEG
    assert m.min_rotation_force(opt, 0.75, 0.0, f_h) == pytest.approx(0.6e-6, rel=1e-6)
    # 30° past the lock edge: sin 30° = 1/2 doubles the force
    assert m.min_rotation_force((36.869898 + 30) * DEG, 0.75, 0.0, f_h) == pytest.approx(
        1.2e-6, rel=1e-6
    )
    assert m.min_rotation_force(-(36.869898 + 30) * DEG, 0.75, 0.0, f_h) == pytest.approx(
        1.2e-6, rel=1e-6
    )
    assert m.min_rotation_force(30 * DEG, 0.75, 0.0, f_h) == math.inf


def test_eq4_rotation_rule():
    assert m.cell_rotation(0.01, 2.0, 1.0) == 0.01
    assert m.cell_rotation(0.01, 1.0, 1.0) == 0.01  # F_I = F_I.min rotates
    assert m.cell_rotation(0.01, 0.5, 1.0) == 0.0
    assert m.cell_rotation(0.01, 5.0, math.inf) == 0.0


def test_threshold_depth_by_hand():
    # F_I.min = 6e-7 N (case above), μ_I = 0 so F_In = F_I; stiffness 4900.701 N/m²:
    # d = sqrt(6e-7 / 4900.701) = 1.106488e-5 m
    opt = (90 + 36.869898) * DEG
    d = m.rotation_threshold_depth(opt, 1e4, 30 * DEG, 0.5, 0.75, 0.0, 1e-6)
    assert d == pytest.approx(1.106488e-5, rel=1e-5)


def test_threshold_depth_over_paper_ranges_is_a_few_steps():
    # the model's expectation: 3-6 µm at the best angle across the paper's ranges (corners checked)
    corners = [
        (e, mu_h, mu_i, p)
        for e in (8000.0, 12000.0)
        for mu_h in (0.04, 0.065)
        for mu_i in (0.11, 0.2)
        for p in (3000.0, 5000.0)
    ]
    depths = []
    for e, mu_h, mu_i, p in corners:
        f_h = m.aspiration_force(12.5e-6, p)
        opt = m.optimal_contact_angle(mu_h, mu_i)
        depths.append(m.rotation_threshold_depth(opt, e, 30 * DEG, 0.5, mu_h, mu_i, f_h) * 1e6)
    assert 3.0 < min(depths) < 3.3
    assert 6.2 < max(depths) < 6.5


def test_wrap_angle_range_and_vectorisation():
    a = np.array([0.0, math.pi, -math.pi, 3 * math.pi, -0.5, 7.0])
    w = m.wrap_angle(a)
    assert np.all(w > -math.pi) and np.all(w <= math.pi)
    assert w[2] == pytest.approx(math.pi)
    assert m.wrap_angle(-math.pi) == math.pi
    assert m.wrap_angle(7.0) == pytest.approx(7.0 - 2 * math.pi)


# ---------------------------------------------------------------- properties
mu = st.floats(0.0, 1.0)
alpha = st.floats(-math.pi, math.pi)
positive_force = st.floats(1e-9, 1e-3)


@given(alpha, st.floats(1e-3, 1.0), mu, positive_force)
def test_lock_zone_is_exactly_where_force_is_infinite(a, mu_h, mu_i, f_h):
    edge = math.atan(mu_i) + math.atan(mu_h)
    assume(abs(abs(a) - edge) > 1e-9)
    f = m.min_rotation_force(a, mu_h, mu_i, f_h)
    if abs(a) < edge:
        assert f == math.inf
    else:
        assert math.isfinite(f) and f > 0


@given(alpha, mu, mu, positive_force)
def test_minimum_is_at_the_optimal_angle(a, mu_h, mu_i, f_h):
    opt = m.optimal_contact_angle(mu_h, mu_i)
    assume(opt < math.pi)
    f_opt = m.min_rotation_force(opt, mu_h, mu_i, f_h)
    assert f_opt == pytest.approx(mu_h * f_h / math.sqrt(1 + mu_h**2), rel=1e-9)
    assert m.min_rotation_force(a, mu_h, mu_i, f_h) >= f_opt * (1 - 1e-12)
    assert m.min_rotation_force(-opt, mu_h, mu_i, f_h) == pytest.approx(f_opt, rel=1e-12)


@given(st.floats(1e-8, 1e-4), st.floats(1e-8, 1e-4), st.floats(100.0, 1e6), st.floats(0.01, 1.4))
def test_indentation_force_grows_with_depth_and_modulus(d1, d2, e, lam):
    assume(abs(d1 - d2) > 1e-12)
    lo, hi = sorted((d1, d2))
    assert m.indentation_force(lo, e, lam) < m.indentation_force(hi, e, lam)
    assert m.indentation_force(lo, e, lam) < m.indentation_force(lo, 2 * e, lam)


@given(alpha, st.floats(0.01, 0.5), st.floats(0.01, 0.5), mu, st.floats(1.0, 1e4))
def test_min_force_grows_with_pressure_and_holding_friction(a, mu_h1, mu_h2, mu_i, p):
    f1 = m.min_rotation_force(a, mu_h1, mu_i, m.aspiration_force(12.5e-6, p))
    f2 = m.min_rotation_force(a, mu_h1, mu_i, m.aspiration_force(12.5e-6, 2 * p))
    if math.isfinite(f1):
        assert f2 > f1
    lo, hi = sorted((mu_h1, mu_h2))
    assume(hi - lo > 1e-6)
    # dF/d(arctan μ_H) ∝ sin(|α| − arctan μ_I): 0 only at |α| = π with μ_I = 0, where F_I.min
    # = F_H for every μ_H (the pipette pushes the cell straight into the holding pipette)
    assume(math.sin(abs(m.wrap_angle(a)) - math.atan(mu_i)) > 1e-6)
    g_lo = m.min_rotation_force(a, lo, mu_i, 1e-6)
    g_hi = m.min_rotation_force(a, hi, mu_i, 1e-6)
    if math.isfinite(g_hi):
        assert g_hi > g_lo


@given(alpha, mu, mu, positive_force, st.floats(0.5, 2.0), st.floats(0.5, 2.0), alpha)
# near |α| = π the sine's argument cancels: the two paths once differed there by 2e-10 relative
@example(3.1415926535897927, 1e-6, 1e-6, 1e-3, 1.0, 1.0, 0.0)
def test_scalar_fast_path_matches_vector_path(a, mu_h, mu_i, f_h, ax, bx, th):
    vec = m.min_rotation_force(np.array([a]), mu_h, mu_i, f_h)[0]
    assert m.min_rotation_force(a, mu_h, mu_i, f_h) == pytest.approx(vec, rel=1e-12, abs=0)
    n_vec = m.contact_normal_angle(np.array([a]), ax, bx, th)[0]
    n_sca = m.contact_normal_angle(a, ax, bx, th)
    assert math.cos(n_sca - n_vec) == pytest.approx(1.0, abs=1e-12)


def test_functions_broadcast_over_arrays():
    alphas = np.linspace(-math.pi, math.pi, 7)
    f = m.min_rotation_force(alphas, 0.05, 0.15, 1e-6)
    assert f.shape == (7,)
    d = m.rotation_threshold_depth(alphas, 1e4, 30 * DEG, 0.5, 0.05, 0.15, 1e-6)
    assert d.shape == (7,) and np.isinf(d[3])
