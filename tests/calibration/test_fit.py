import json

import numpy as np
import pytest

from calibration.fit import (
    Event,
    ManipulationLog,
    contact_geometry,
    fit_log,
    fit_threshold,
    identifiable_combination,
    load_log,
    save_log,
    simulate_log,
)
from cellsim.errors import CellsimError
from cellsim.params import SimParams, load_preset
from cellsim.world import World


@pytest.fixture(scope="module")
def logs():
    rng = np.random.default_rng(11)
    ranges = load_preset("porcine").ranges
    return [simulate_log(ranges.sample(rng), rng) for _ in range(3)]


def test_only_the_ratio_is_identifiable():
    p = SimParams()
    c = identifiable_combination(p)
    # doubling the stiffness and the holding friction together leaves the threshold unchanged
    q = p.replace(
        youngs_modulus_pa=2 * p.cell.youngs_modulus_pa,
        holding_pressure_pa=2 * p.contact.holding_pressure_pa,
    )
    assert identifiable_combination(q) == pytest.approx(c, rel=1e-12)
    # each alone moves it
    assert identifiable_combination(p.replace(youngs_modulus_pa=12000.0)) < c
    # and it is the square of the world's threshold depth at the best contact angle
    w = World(p, 1.0, (150.0, 0.0))
    from cellsim.mechanics import optimal_contact_angle

    alpha = optimal_contact_angle(p.contact.mu_holding, p.contact.mu_injection)
    assert w.threshold_depth_um(alpha) ** 2 == pytest.approx(c, rel=1e-9)


def test_simulated_logs_are_fitted_back_within_10_percent(logs):
    for log in logs:
        truth = SimParams().replace(**log.truth)
        c = identifiable_combination(truth)
        res = fit_log(log, base=truth)
        assert res.threshold_um2 == pytest.approx(c, rel=0.10)
        assert res.threshold_ci95_um2[0] <= c <= res.threshold_ci95_um2[1]
        assert res.separable and res.n_rotate >= 3 and res.n_events > res.n_rotate
        # with every other parameter at its true value, E comes back too
        assert res.value == pytest.approx(truth.cell.youngs_modulus_pa, rel=0.10)


def test_fit_without_the_simulators_geometry(logs):
    # a tracked video knows only the tip and the angle: the contact is recomputed
    for log in logs[:2]:
        bare = ManipulationLog(log.scene, log.tip_um, log.polar_angle_deg, None, None, log.truth)
        truth = SimParams().replace(**log.truth)
        res = fit_log(bare, base=truth)
        assert res.threshold_um2 == pytest.approx(identifiable_combination(truth), rel=0.10)


def test_contact_geometry_matches_the_world():
    p = SimParams()
    y = 25.0
    edge = p.cell.semi_major_um * np.sqrt(1 - (y / p.cell.semi_minor_um) ** 2)
    w = World(p, 1.0, (edge + 2.0, y))
    hits = 0
    for _ in range(12):
        r = w.move(-1.0, 0.0)
        if r.in_contact:
            d, alpha, _ = contact_geometry(r.tip_um, p, w.major_axis_angle_rad)
            assert d == pytest.approx(r.indentation_um, abs=0.3)
            assert np.degrees(alpha) == pytest.approx(np.degrees(r.contact_angle_rad), abs=3.0)
            hits += 1
    assert hits >= 4


def test_noisy_angles_use_the_logistic_fit():
    rng = np.random.default_rng(2)
    p = SimParams()
    log = simulate_log(p, rng, n_pokes=4, angle_noise_deg=0.3)
    res = fit_log(log, base=p, angle_tol_deg=1.0, n_boot=50)
    assert res.threshold_um2 == pytest.approx(identifiable_combination(p), rel=0.25)


def test_inverted_bracket_and_missing_events():
    ev = [Event(x, x > 10, 1.0, 90.0) for x in (1.0, 5.0, 9.0, 11.0, 15.0, 20.0)]
    c, ci, bracket, sep = fit_threshold(ev)
    assert sep and bracket == (9.0, 11.0) and 9.0 < c < 11.0 and ci[0] <= 9.0 and ci[1] >= 11.0
    noisy = [*ev, Event(12.0, False, 1.0, 90.0), Event(8.0, True, 1.0, 90.0)]
    c2, _, _, sep2 = fit_threshold(noisy)
    assert not sep2 and 7.0 < c2 < 13.0
    with pytest.raises(CellsimError, match="no rotate event"):
        fit_threshold([Event(1.0, False, 1.0, 90.0), Event(2.0, False, 1.0, 90.0)])


def test_a_fixed_free_parameter_is_refused(logs):
    with pytest.raises(ValueError, match="youngs_modulus_pa is both fixed"):
        fit_log(logs[0], fixed={"youngs_modulus_pa": 9000.0})
    with pytest.raises(ValueError, match="free parameter: expected one of"):
        fit_log(logs[0], free="poisson_ratio")


def test_fixed_values_are_used(logs):
    truth = SimParams().replace(**logs[0].truth)
    res = fit_log(logs[0], base=truth, fixed={"youngs_modulus_pa": 9000.0}, free="mu_holding")
    assert res.fixed["youngs_modulus_pa"] == 9000.0 and res.free_parameter == "mu_holding"


def test_a_log_locked_by_the_friction_says_so(logs):
    # mu_holding = 7 widens the self-locking zone over every contact of the log
    n_contacts = int(np.sum(logs[0].indentation_um > 0))
    with pytest.raises(CellsimError) as info:
        fit_log(logs[0], fixed={"mu_holding": 7.0})
    message = str(info.value)
    assert "inside the self-locking zone" in message and "mu_holding = 7" in message
    assert "0 contact events" not in message
    assert n_contacts > 100


def test_a_log_without_contact_says_so():
    p = SimParams()
    log = simulate_log(p, np.random.default_rng(0), n_pokes=1)
    away = log.tip_um + np.array([300.0, 0.0])  # every step far to the right of the cell
    far = ManipulationLog(log.scene, away, log.polar_angle_deg, None, None)
    with pytest.raises(CellsimError, match=r"none of the log's .* steps slides the pipette"):
        fit_log(far, base=p)


def test_log_files_round_trip_and_errors(logs, tmp_path):
    path = tmp_path / "log.json"
    save_log(logs[0], path)
    back = load_log(path)
    assert np.allclose(back.tip_um, logs[0].tip_um)
    assert np.allclose(back.polar_angle_deg, logs[0].polar_angle_deg)
    assert back.truth == logs[0].truth
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(CellsimError, match="not valid JSON"):
        load_log(bad)
    bad.write_text(json.dumps({"format": "other"}))
    with pytest.raises(CellsimError, match="expected a JSON object with format"):
        load_log(bad)
    csv = tmp_path / "log.csv"
    csv.write_text("tip_x_um,tip_y_um,polar_angle_deg\n1,2,3\n")
    with pytest.raises(CellsimError, match="--scene"):
        load_log(csv)
    with pytest.raises(CellsimError, match="not found"):
        load_log(tmp_path / "nope.json")
