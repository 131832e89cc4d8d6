"""Parameter dataclasses: paper values, validation of every field, ranges and presets."""

import math

import numpy as np
import pytest

from cellsim.errors import CellsimError
from cellsim.params import (
    PAPER_RANGES,
    CellParams,
    ContactParams,
    ParamRanges,
    PipetteParams,
    SimParams,
    field_names,
    load_preset,
)


def test_defaults_are_the_papers_nominal_values():
    p = SimParams()
    assert p.cell.semi_minor_um == 62.5
    assert p.cell.semi_major_um == pytest.approx(62.5 * 1.025)
    assert p.pipettes.holding_outer_diameter_um == 100.0
    assert p.pipettes.injection_outer_diameter_um == 20.0
    assert p.pipettes.half_apex_rad == pytest.approx(math.pi / 6)
    # F_H = π (12.5 µm)² · 4000 Pa
    assert p.holding_force_n == pytest.approx(math.pi * (12.5e-6) ** 2 * 4000.0)


def test_flat_round_trip_and_replace():
    p = SimParams().replace(youngs_modulus_pa=9000, mu_holding=0.05)
    flat = p.to_dict()
    assert set(flat) == set(field_names())
    assert flat["youngs_modulus_pa"] == 9000.0 and isinstance(flat["youngs_modulus_pa"], float)
    assert SimParams.from_dict(flat) == p


@pytest.mark.parametrize(
    ("field", "value", "fragment"),
    [
        ("youngs_modulus_pa", -1.0, "youngs_modulus_pa = -1.0 is outside"),
        ("youngs_modulus_pa", 0.0, "(0, inf)"),
        ("youngs_modulus_pa", math.nan, "youngs_modulus_pa = nan"),
        ("youngs_modulus_pa", math.inf, "youngs_modulus_pa = inf"),
        ("poisson_ratio", 0.6, "(0, 0.5]"),
        ("poisson_ratio", 0.0, "(0, 0.5]"),
        ("ellipticity", 0.99, "[1, 2]"),
        ("cell_minor_axis_um", -5.0, "cell_minor_axis_um"),
        ("polar_body_diameter_um", 0.0, "polar_body_diameter_um"),
        ("mu_holding", -0.01, "[0, 10]"),
        ("mu_injection", -0.5, "mu_injection"),
        ("holding_pressure_pa", -3000.0, "holding_pressure_pa"),
        ("holding_outer_diameter_um", 0.0, "holding_outer_diameter_um"),
        ("holding_inner_radius_um", -1.0, "holding_inner_radius_um"),
        ("injection_outer_diameter_um", -20.0, "injection_outer_diameter_um"),
        ("half_apex_deg", 45.0, "half_apex_deg"),
        ("half_apex_deg", 0.0, "half_apex_deg"),
    ],
)
def test_every_field_rejects_out_of_physics_values(field, value, fragment):
    with pytest.raises(ValueError) as info:
        SimParams().replace(**{field: value})
    message = str(info.value)
    assert fragment in message and field in message and "\n" not in message


def test_non_numbers_are_rejected():
    with pytest.raises(ValueError, match="ellipticity: expected a number"):
        CellParams(ellipticity="round")
    with pytest.raises(ValueError, match="mu_holding: expected a number"):
        ContactParams(mu_holding=True)


def test_cross_field_constraints():
    with pytest.raises(ValueError, match=r"polar_body_diameter_um .* smaller than"):
        CellParams(polar_body_diameter_um=130.0, cell_minor_axis_um=125.0)
    with pytest.raises(ValueError, match=r"holding_inner_radius_um .* smaller than"):
        PipetteParams(holding_inner_radius_um=60.0)


def test_unknown_field_lists_valid_names():
    with pytest.raises(ValueError, match="unknown parameter youngs_modulus; valid names: "):
        SimParams().replace(youngs_modulus=1.0)


def test_ranges_sample_within_bounds_and_deterministic():
    ranges = ParamRanges()
    a = [ranges.sample(np.random.default_rng(7)) for _ in range(2)]
    assert a[0] == a[1]
    draws = [ranges.sample(np.random.default_rng(s)).to_dict() for s in range(200)]
    for name, (lo, hi) in PAPER_RANGES.items():
        values = [d[name] for d in draws]
        assert lo <= min(values) and max(values) <= hi
        assert max(values) - min(values) > 0.8 * (hi - lo)  # really spread over the range
    assert {d["half_apex_deg"] for d in draws} == {30.0}  # not randomised


def test_ranges_validation():
    with pytest.raises(ValueError, match=r"low 2.0 is above high 1.0"):
        ParamRanges(ranges={"ellipticity": (2.0, 1.0)})
    with pytest.raises(ValueError, match=r"ellipticity = 0.5 is outside"):
        ParamRanges(ranges={"ellipticity": (0.5, 1.0)})
    with pytest.raises(ValueError, match="unknown range stiffness"):
        ParamRanges(ranges={"stiffness": (1.0, 2.0)})
    with pytest.raises(ValueError, match=r"expected \(low, high\)"):
        ParamRanges(ranges={"ellipticity": 1.0})


def test_pinned_range_gives_that_value():
    r = ParamRanges(ranges={**PAPER_RANGES, "youngs_modulus_pa": (9500.0, 9500.0)})
    assert r.sample(np.random.default_rng(0)).cell.youngs_modulus_pa == 9500.0


def test_porcine_preset_is_the_paper():
    preset = load_preset("porcine")
    assert dict(preset.ranges.ranges) == PAPER_RANGES
    assert preset.params.contact.holding_pressure_pa == 4000.0
    assert preset.params.pipettes.holding_inner_radius_um == 12.5


def test_preset_from_file(tmp_path):
    path = tmp_path / "mouse.toml"
    path.write_text(
        'name = "mouse"\n[params]\ncell_minor_axis_um = 80.0\n'
        "[ranges]\nyoungs_modulus_pa = [2000.0, 3000.0]\n"
    )
    preset = load_preset(path)
    assert preset.name == "mouse"
    assert preset.params.cell.cell_minor_axis_um == 80.0
    s = preset.ranges.sample(np.random.default_rng(1))
    assert 2000.0 <= s.cell.youngs_modulus_pa <= 3000.0
    assert s.cell.cell_minor_axis_um == 80.0


def test_preset_errors(tmp_path):
    with pytest.raises(CellsimError, match="unknown preset 'hamster'"):
        load_preset("hamster")
    with pytest.raises(CellsimError, match="cannot read preset"):
        load_preset(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[params\n")
    with pytest.raises(CellsimError, match="not valid TOML"):
        load_preset(bad)
    extra = tmp_path / "extra.toml"
    extra.write_text("[physics]\nx = 1\n")
    with pytest.raises(ValueError, match="unknown table"):
        load_preset(extra)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[params]\npoisson_ratio = 0.7\n")
    with pytest.raises(ValueError, match=r"poisson_ratio = 0.7"):
        load_preset(wrong)
