import math

import pytest

from cellsim.errors import CellsimError
from cellsim.sweep.store import SweepStore, read_table

COLUMNS = [("cell", "int"), ("x", "float"), ("seed", "int"), ("policy", "str"), ("y", "float")]


def _rows(cell, y):
    return [{"cell": cell, "x": 0.1 * cell, "seed": 7 + cell, "policy": "expert, v1", "y": y}]


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_rows_round_trip_exactly_with_nan_and_inf(tmp_path, suffix):
    path = tmp_path / f"t{suffix}"
    store = SweepStore(path, COLUMNS)
    assert store.load() == {}
    store.start()
    values = [1 / 3, math.inf, math.nan, -0.0]
    for cell, y in zip([2, 0, 3, 1], values, strict=True):
        store.add_cell(_rows(cell, y))
    store.finish()
    names, rows = read_table(path)
    assert names == [n for n, _ in COLUMNS]
    assert [r["cell"] for r in rows] == [0, 1, 2, 3]
    by_cell = {r["cell"]: r for r in rows}
    assert by_cell[2]["y"] == 1 / 3 and by_cell[0]["y"] == math.inf
    assert math.isnan(by_cell[3]["y"])
    assert by_cell[1]["x"] == 0.1 and by_cell[1]["policy"] == "expert, v1"
    again = SweepStore(path, COLUMNS).load()
    assert sorted(again) == [0, 1, 2, 3] and again[2][0]["y"] == 1 / 3


def test_csv_rows_are_on_disk_as_soon_as_a_cell_is_added(tmp_path):
    path = tmp_path / "t.csv"
    store = SweepStore(path, COLUMNS)
    store.load()
    store.start()
    store.add_cell(_rows(0, 1.0))
    store.add_cell(_rows(1, 2.0))
    assert sorted(SweepStore(path, COLUMNS).load()) == [0, 1]


def test_a_line_cut_short_by_a_crash_is_dropped_on_resume(tmp_path):
    path = tmp_path / "t.csv"
    store = SweepStore(path, COLUMNS)
    store.load()
    store.start()
    store.add_cell(_rows(0, 1.0))
    with open(path, "a", encoding="utf-8") as fh:
        fh.write("1,0.1,8,expe")  # a write cut short
    resumed = SweepStore(path, COLUMNS)
    assert sorted(resumed.load()) == [0]
    resumed.start()
    resumed.add_cell(_rows(1, 2.0))
    assert sorted(SweepStore(path, COLUMNS).load()) == [0, 1]


def test_a_table_of_another_sweep_is_refused(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("cell,youngs_modulus_pa,seed\n0,8000.0,1\n", encoding="utf-8")
    with pytest.raises(CellsimError, match="columns of another sweep"):
        SweepStore(path, COLUMNS).load()


def test_garbage_in_a_table_is_a_one_line_error(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text("cell,x,seed,policy,y\n0,abc,1,e,2\n", encoding="utf-8")
    with pytest.raises(CellsimError, match="line 2"):
        SweepStore(path, COLUMNS).load()
    bad = tmp_path / "t.parquet"
    bad.write_bytes(b"not parquet at all")
    with pytest.raises(CellsimError, match="not a readable Parquet"):
        SweepStore(bad, COLUMNS).load()


def test_unknown_suffix_is_refused(tmp_path):
    with pytest.raises(CellsimError, match=r"\.csv or \.parquet"):
        SweepStore(tmp_path / "t.xlsx", COLUMNS)
