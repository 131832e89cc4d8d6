"""The sweep table on disk: CSV or Parquet, rows added as cells finish, resumable.

A table has fixed, typed columns (``int``, ``float`` or ``str``; see
:func:`cellsim.sweep.cells.columns`) and rows keyed by the ``cell`` column; a cell owns one or
more rows, always written together.

* **CSV** (``.csv``): the header, then one line per row. A finished cell's rows are appended with
  a single ``write`` of whole lines, so an interrupted or killed sweep leaves complete cells
  only; floats are written with Python's ``repr`` (exact round trip, ``nan``/``inf`` included).
* **Parquet** (``.parquet``, needs pyarrow from ``cellsim[distributed]``): the whole file is
  rewritten atomically (temporary file, then rename) at most every ``flush_interval_s`` seconds
  and when the sweep ends or is interrupted.

When the sweep completes the file is rewritten atomically with the rows sorted by cell, so the
same sweep gives the same file whatever the order in which its cells finished.
"""

from __future__ import annotations

import csv
import io
import math
import os
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from cellsim.errors import CellsimError, require
from cellsim.fileio import atomic_path, atomic_write_text

__all__ = ["FORMATS", "SweepStore", "read_table", "same_value"]

FORMATS: dict[str, str] = {".csv": "csv", ".parquet": "parquet"}
"""File suffix -> table format."""

Row = dict[str, Any]

_KNOWN_KINDS = {"cell": "int", "seed": "int", "episodes": "int", "policy": "str", "base_id": "str"}
"""Columns of every sweep table whose type is not guessed from the text (a hash may look
like a number)."""


def _format_of(path: Path, what: str = "--out") -> str:
    """The table format of ``path`` from its suffix; ``what`` names it in the error."""
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise CellsimError(f"{what} {str(path)!r}: the file name must end in .csv or .parquet")
    return fmt


def _cell_text(value: Any, kind: str) -> str:
    if kind == "float":
        return repr(float(value))
    if kind == "int":
        return str(int(value))
    return str(value)


def _parse(text: str, kind: str) -> Any:
    if kind == "float":
        return float(text)
    if kind == "int":
        return int(text)
    return text


def _csv_lines(rows: Iterable[Row], columns: Sequence[tuple[str, str]]) -> str:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    for row in rows:
        writer.writerow([_cell_text(row[name], kind) for name, kind in columns])
    return buf.getvalue()


def _read_csv(path: Path) -> tuple[list[str], list[list[str]], bool]:
    """Header, data lines and whether the last line was cut short (no newline)."""
    text = path.read_text(encoding="utf-8")
    if not text:
        return [], [], False
    truncated = not text.endswith("\n")
    lines = text.splitlines(keepends=True)
    if truncated:
        lines = lines[:-1]  # a write cut short by a crash; its cell is run again
    records = list(csv.reader(lines))
    if not records:
        return [], [], truncated
    return records[0], records[1:], truncated


def read_table(path: str | os.PathLike[str]) -> tuple[list[str], list[Row]]:
    """Read a sweep table written by :class:`SweepStore` (for plotting and analysis).

    Numbers come back as floats or ints (a CSV column whose every value is an integer literal is
    read as int), text as str.

    Parameters
    ----------
    path : path-like
        A ``.csv`` or ``.parquet`` sweep table.

    Returns
    -------
    columns : list of str
        Column names in file order.
    rows : list of dict
        The rows.

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    CellsimError
        If it is not a readable sweep table.
    """
    path = Path(path)
    if path.is_dir():
        raise CellsimError(f"{str(path)!r} is a directory, not a sweep table")
    fmt = _format_of(path, "sweep table")
    if not path.is_file():
        raise FileNotFoundError(f"no sweep table at {str(path)!r}")
    if fmt == "parquet":
        names, rows = _read_parquet(path)
        return names, rows
    header, records, _ = _read_csv(path)
    if not header:
        raise CellsimError(f"{str(path)!r} is empty, not a sweep table")
    kinds = {}
    for j, name in enumerate(header):
        col = [r[j] for r in records if len(r) == len(header)]
        kinds[name] = _KNOWN_KINDS.get(name) or _guess_kind(col)
    rows = []
    for i, rec in enumerate(records, start=2):
        if len(rec) != len(header):
            raise CellsimError(
                f"{str(path)!r} line {i}: {len(rec)} fields, the header has {len(header)}"
            )
        rows.append({n: _parse(v, kinds[n]) for n, v in zip(header, rec, strict=True)})
    return header, rows


def _guess_kind(values: Sequence[str]) -> str:
    def all_ok(conv: Any) -> bool:
        try:
            for v in values:
                conv(v)
        except ValueError:
            return False
        return True

    if values and all_ok(int):
        return "int"
    if all_ok(float):
        return "float"
    return "str"


def _read_parquet(path: Path) -> tuple[list[str], list[Row]]:
    pq = require("pyarrow.parquet", "distributed")
    try:
        table = pq.read_table(path)
    except Exception as exc:  # pyarrow raises its own ArrowInvalid / OSError subclasses
        raise CellsimError(f"{str(path)!r} is not a readable Parquet file: {exc}") from None
    return list(table.column_names), table.to_pylist()


class SweepStore:
    """A sweep table that grows cell by cell and can be resumed.

    Parameters
    ----------
    path : path-like
        ``FILE.csv`` or ``FILE.parquet``.
    columns : sequence of (str, str)
        Column names and types (``int``, ``float``, ``str``); must include ``cell``.
    flush_interval_s : float, default 1.0
        Parquet only: the shortest time between two rewrites of the file [s].

    Raises
    ------
    CellsimError
        On an unknown suffix, or pyarrow missing for Parquet.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        columns: Sequence[tuple[str, str]],
        flush_interval_s: float = 1.0,
    ) -> None:
        self.path = Path(path)
        self.format = _format_of(self.path)
        self.columns = [(str(n), str(k)) for n, k in columns]
        if "cell" not in dict(self.columns):
            raise ValueError("a sweep table needs a 'cell' column")
        if self.format == "parquet":
            require("pyarrow", "distributed")
        self.flush_interval_s = float(flush_interval_s)
        self._rows: list[Row] = []
        self._dirty = False
        self._last_flush = 0.0

    @property
    def names(self) -> list[str]:
        """Column names, in order."""
        return [n for n, _ in self.columns]

    @property
    def rows(self) -> list[Row]:
        """All rows held (loaded and added), in the order they were added."""
        return list(self._rows)

    # ------------------------------------------------------------------ reading
    def load(self) -> dict[int, list[Row]]:
        """Read the rows already in the file (resume), grouped by cell.

        A missing or empty file is an empty table. The rows are kept, and later
        :meth:`add_cell` calls add to them.

        Returns
        -------
        dict of int to list of dict
            Rows by cell index, in file order.

        Raises
        ------
        CellsimError
            If the file's columns are not this sweep's, or a value cannot be read.
        """
        self._rows = []
        if self.path.exists() and self.path.stat().st_size > 0:
            self._rows = self._read_csv() if self.format == "csv" else self._read_parquet()
        by_cell: dict[int, list[Row]] = {}
        for row in self._rows:
            by_cell.setdefault(int(row["cell"]), []).append(row)
        return by_cell

    def _check_header(self, header: Sequence[str]) -> None:
        if list(header) != self.names:
            raise CellsimError(
                f"{str(self.path)!r} has the columns of another sweep"
                f" ({', '.join(header[:6])}{', ...' if len(header) > 6 else ''});"
                " choose another --out or delete the file"
            )

    def _read_csv(self) -> list[Row]:
        header, records, truncated = _read_csv(self.path)
        self._check_header(header)
        kinds = dict(self.columns)
        rows = []
        for i, rec in enumerate(records, start=2):
            try:
                if len(rec) != len(header):
                    raise ValueError(f"{len(rec)} fields, expected {len(header)}")
                rows.append({n: _parse(v, kinds[n]) for n, v in zip(header, rec, strict=True)})
            except ValueError as exc:
                raise CellsimError(f"{str(self.path)!r} line {i}: {exc}") from None
        if truncated:
            self._dirty = True  # rewrite without the partial line before appending
        return rows

    def _read_parquet(self) -> list[Row]:
        names, rows = _read_parquet(self.path)
        self._check_header(names)
        return rows

    # ------------------------------------------------------------------ writing
    def drop_cells(self, cells: Iterable[int]) -> None:
        """Forget the rows of some cells (incomplete ones found on resume); rewritten on flush."""
        drop = {int(c) for c in cells}
        if drop:
            self._rows = [r for r in self._rows if int(r["cell"]) not in drop]
            self._dirty = True

    def start(self) -> None:
        """Make the file hold exactly the rows loaded (a header only for a new CSV)."""
        if self._dirty or not self.path.exists() or self.path.stat().st_size == 0:
            self._rewrite(self._rows)

    def add_cell(self, rows: Sequence[Row]) -> None:
        """Add one finished cell's rows (CSV: appended now; Parquet: at the next flush).

        Parameters
        ----------
        rows : sequence of dict
            The cell's rows; every key of :attr:`columns` must be present.
        """
        missing = [n for n in self.names if any(n not in r for r in rows)]
        if missing:
            raise ValueError(f"sweep rows lack column(s) {', '.join(missing)}")
        self._rows.extend(dict(r) for r in rows)
        if self.format == "csv":
            data = _csv_lines(rows, self.columns).encode("utf-8")
            fd = os.open(self.path, os.O_WRONLY | os.O_APPEND)
            try:
                os.write(fd, data)  # one write: a kill leaves the whole cell or none of it
            finally:
                os.close(fd)
        else:
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self.flush()

    def flush(self) -> None:
        """Write pending Parquet rows now (CSV rows are already on disk)."""
        if self.format == "parquet" and self._dirty:
            self._rewrite(self._rows)

    def finish(self) -> list[Row]:
        """Rewrite the file atomically with every row sorted by cell; return those rows."""
        rows = sorted(self._rows, key=lambda r: int(r["cell"]))  # stable: a cell keeps its order
        self._rewrite(rows)
        self._rows = rows
        return rows

    def _rewrite(self, rows: Sequence[Row]) -> None:
        if self.format == "csv":
            header = _csv_lines([{n: n for n in self.names}], [(n, "str") for n in self.names])
            atomic_write_text(self.path, header + _csv_lines(rows, self.columns))
        else:
            pa = require("pyarrow", "distributed")
            pq = require("pyarrow.parquet", "distributed")
            types = {"int": pa.int64(), "float": pa.float64(), "str": pa.string()}
            schema = pa.schema([(n, types[k]) for n, k in self.columns])
            data = {n: [_coerce(r[n], k) for r in rows] for n, k in self.columns}
            table = pa.Table.from_pydict(data, schema=schema)
            with atomic_path(self.path) as tmp:
                pq.write_table(table, tmp)
        self._dirty = False
        self._last_flush = time.monotonic()


def _coerce(value: Any, kind: str) -> Any:
    if kind == "float":
        return float(value)
    if kind == "int":
        return int(value)
    return str(value)


def same_value(a: Any, b: Any) -> bool:
    """Equality of two table values, NaN equal to NaN (for resume checks)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b
