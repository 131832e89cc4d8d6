import numpy as np
import pytest

from cellsim.errors import CellsimError
from cellsim.params import ParamRanges, SimParams, field_names
from cellsim.sweep.spec import build_cells, cell_ranges, cell_seed, parse_param, parse_params


def test_range_axis_gives_evenly_spaced_values_with_both_ends():
    axis = parse_param("youngs_modulus_pa=8000:12000:5")
    assert axis.grid_values() == (8000.0, 9000.0, 10000.0, 11000.0, 12000.0)


def test_list_axis_keeps_the_given_order():
    axis = parse_param("mu_holding=0.065, 0.04,0.05")
    assert axis.values == (0.065, 0.04, 0.05)
    assert (axis.low, axis.high) == (0.04, 0.065)


def test_grid_is_the_full_product_last_axis_fastest():
    axes = parse_params(["youngs_modulus_pa=8000:12000:3", "mu_holding=0.04,0.06"])
    cells = build_cells(axes)
    assert [c.index for c in cells] == list(range(6))
    assert [tuple(c.values.values()) for c in cells] == [
        (8000.0, 0.04),
        (8000.0, 0.06),
        (10000.0, 0.04),
        (10000.0, 0.06),
        (12000.0, 0.04),
        (12000.0, 0.06),
    ]


def test_random_design_stays_in_bounds_and_repeats_with_the_seed():
    axes = parse_params(["youngs_modulus_pa=8000:12000", "mu_holding=0.04,0.05,0.06"])
    a = build_cells(axes, "random", n=50, seed=3)
    b = build_cells(axes, "random", n=50, seed=3)
    c = build_cells(axes, "random", n=50, seed=4)
    assert [x.values for x in a] == [x.values for x in b]
    assert [x.values for x in a] != [x.values for x in c]
    e = np.array([x.values["youngs_modulus_pa"] for x in a])
    assert ((e >= 8000) & (e <= 12000)).all()
    assert {x.values["mu_holding"] for x in a} <= {0.04, 0.05, 0.06}


def test_lhs_puts_exactly_one_point_in_every_stratum_of_every_axis():
    n = 20
    axes = parse_params(["youngs_modulus_pa=8000:12000", "holding_pressure_pa=3000:5000"])
    cells = build_cells(axes, "lhs", n=n, seed=7)
    for axis in axes:
        u = np.array([(c.values[axis.name] - axis.low) / (axis.high - axis.low) for c in cells])
        assert sorted(np.floor(u * n).astype(int)) == list(range(n))


def test_lhs_spreads_a_list_axis_evenly():
    axes = parse_params(["mu_holding=0.04,0.05", "youngs_modulus_pa=8000:12000"])
    cells = build_cells(axes, "lhs", n=10, seed=1)
    values = [c.values["mu_holding"] for c in cells]
    assert values.count(0.04) == values.count(0.05) == 5


def test_cell_seeds_depend_on_sweep_seed_and_index_only():
    axes = parse_params(["youngs_modulus_pa=8000:12000:4"])
    cells = build_cells(axes, seed=11)
    assert [c.seed for c in cells] == [cell_seed(11, i) for i in range(4)]
    assert len({c.seed for c in cells}) == 4
    expected = int(np.random.SeedSequence([11, 2]).generate_state(1, dtype=np.uint32)[0] >> 1)
    assert cells[2].seed == expected
    # A longer grid keeps the seeds of the cells it shares by index.
    longer = build_cells(parse_params(["youngs_modulus_pa=8000:12000:9"]), seed=11)
    assert [c.seed for c in longer[:4]] == [c.seed for c in cells]


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("youngs_modulus=1:2:3", "valid names: cell_minor_axis_um"),
        ("youngs_modulus_pa", "expected NAME=LO:HI:N"),
        ("youngs_modulus_pa=", "expected NAME=LO:HI:N"),
        ("youngs_modulus_pa=8000:x:3", "'x' is not a number"),
        ("youngs_modulus_pa=8000:12000:2.5", "whole number"),
        ("youngs_modulus_pa=8000:12000:1", "must be ≥ 2"),
        ("youngs_modulus_pa=12000:8000:3", "must be below HI"),
        ("youngs_modulus_pa=1:2:3:4", "expected LO:HI:N"),
        ("youngs_modulus_pa=1,2:3", "not both"),
        ("mu_holding=0.04,0.04", "repeated"),
        ("mu_holding=nan,0.1", "not a finite number"),
    ],
)
def test_bad_syntax_gives_a_one_line_message(text, needle):
    with pytest.raises(CellsimError) as exc:
        parse_param(text)
    assert needle in str(exc.value)
    assert "\n" not in str(exc.value)


def test_unknown_name_lists_every_valid_name():
    with pytest.raises(CellsimError) as exc:
        parse_param("stiffness=1:2:3")
    for name in field_names():
        assert name in str(exc.value)


@pytest.mark.parametrize(
    "text",
    [
        "youngs_modulus_pa=-1000:12000:3",
        "poisson_ratio=0.3:0.6:3",
        "ellipticity=0.9,1.0",
        "half_apex_deg=10:45:3",
        "mu_holding=-0.1:0.1:3",
    ],
)
def test_values_outside_physics_are_refused_naming_the_field(text):
    with pytest.raises(ValueError) as exc:
        parse_param(text)
    name = text.split("=")[0]
    assert name in str(exc.value) and "outside the allowed range" in str(exc.value)
    assert "\n" not in str(exc.value)


def test_repeated_parameter_and_missing_parameter_are_refused():
    with pytest.raises(CellsimError, match="more than once"):
        parse_params(["mu_holding=0.04,0.05", "mu_holding=0.06"])
    with pytest.raises(CellsimError, match="at least one --param"):
        parse_params([])


def test_design_options_are_checked():
    axes = parse_params(["youngs_modulus_pa=8000:12000"])
    with pytest.raises(CellsimError, match="needs a count"):
        build_cells(axes, "grid")
    with pytest.raises(CellsimError, match="needs --n"):
        build_cells(axes, "lhs")
    with pytest.raises(CellsimError, match="--n is for"):
        build_cells(parse_params(["youngs_modulus_pa=8000:12000:3"]), "grid", n=5)
    with pytest.raises(CellsimError, match="choose one of"):
        build_cells(axes, "sobol", n=5)


def test_cell_ranges_pin_the_swept_fields_and_keep_the_others():
    base_ranges = ParamRanges()
    cell = build_cells(parse_params(["youngs_modulus_pa=9000,11000"]))[1]
    ranges = cell_ranges(cell, base_ranges, SimParams())
    assert ranges.ranges["youngs_modulus_pa"] == (11000.0, 11000.0)
    assert ranges.ranges["mu_holding"] == base_ranges.ranges["mu_holding"]
    drawn = ranges.sample(np.random.default_rng(0))
    assert drawn.cell.youngs_modulus_pa == 11000.0


def test_cross_field_clash_names_the_cell():
    # A 19 µm cell holds the nominal 17.5 µm polar body but not the 15-20 µm range.
    cell = build_cells(parse_params(["cell_minor_axis_um=19,125"]))[0]
    with pytest.raises(ValueError, match=r"cell 0 \(cell_minor_axis_um=19\)"):
        cell_ranges(cell, ParamRanges(), SimParams())
