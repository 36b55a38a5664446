"""The one CSV reader and writer of piezohybrid, for every trace type.

Layout (written): leading ``# key: <JSON>`` lines (the trace's :meth:`~piezohybrid.io.trace.Trace.file_header`),
a header row ``time [s],name [unit],...`` (``name`` alone when dimensionless and free of brackets),
then one row per sample, every number as ``%.17g`` so that float64 values (NaN and inf
included) come back exactly.

Read: any such file, also from another program: blank lines and lines starting with ``#``
before the header are skipped (``# key: <JSON>`` lines are the header of a piezohybrid file,
recognised by its ``format`` entry); fields separated by ``,`` ``;`` or tab (detected from
the header row, or ``delimiter=``); a header cell ``name [unit]`` gives the unit. Earlier
piezohybrid CSV files (``SimulationResult`` with ``name [unit]`` on every column, ``Trace``
without ``#`` lines) read the same way.
"""
from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.io.atomic import atomic_path
from piezohybrid.io.raw import RawFile, check_file
from piezohybrid.io.trace import Trace, dumps

__all__ = ["header_cell", "read", "split_header", "write"]

_HEADER_UNIT = re.compile(r"^(?P<name>.*?)\s*\[(?P<unit>[^\[\]]*)\]\s*$")
_META_LINE = re.compile(r"^#\s*(?P<key>[A-Za-z_][A-Za-z0-9_]*): (?P<value>.*)$")


def split_header(cell: str) -> tuple[str, str]:
    """``"x [um]"`` -> ``("x", "um")``; ``"x"`` -> ``("x", "")``."""
    m = _HEADER_UNIT.match(cell)
    if m:
        return m.group("name").strip(), m.group("unit").strip()
    return cell.strip(), ""


def header_cell(name: str, unit: str) -> str:
    """The header cell of a column: ``name [unit]``, or ``name`` when dimensionless and free of brackets."""
    if unit or "[" in name or "]" in name:
        return f"{name} [{unit}]"
    return name


def _detect_delimiter(line: str) -> str:
    counts = {d: line.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)
    return best if counts[best] > 0 else ","


def _leading_header(p: Path, lines: list[str]) -> tuple[int, dict]:
    """Index of the header row and the ``# key: JSON`` entries before it."""
    entries, bad = {}, []
    start = 0
    while start < len(lines) and (not lines[start].strip() or lines[start].lstrip().startswith("#")):
        m = _META_LINE.match(lines[start].strip())
        if m:
            try:
                entries[m["key"]] = json.loads(m["value"])
            except json.JSONDecodeError as exc:
                bad.append((m["key"], start + 1, exc))
        start += 1
    fmt = entries.get("format")
    own = isinstance(fmt, str) and fmt.startswith("piezohybrid.")
    if own and bad:
        key, number, exc = bad[0]
        raise PiezoValueError(f"path: expected JSON after '# {key}: ' on line {number} of {str(p)!r}, got {exc}")
    return start, (entries if own else {})


def read(path, delimiter: str | None = None) -> RawFile:
    """Read a CSV file into a :class:`~piezohybrid.io.raw.RawFile` (NaN and inf are kept as numbers).

    Parameters
    ----------
    path : str or os.PathLike
        The CSV file.
    delimiter : str, optional
        Field separator (default: detected from the header row among ``,`` ``;`` tab).
    """
    p = check_file(path)
    with open(p, "r", encoding="utf-8-sig", newline="") as fh:
        lines = fh.read().splitlines()
    start, header = _leading_header(p, lines)
    if start == len(lines):
        raise PiezoValueError(f"{p}: expected a header row naming the columns, got only blank or comment lines")
    delim = delimiter if delimiter is not None else _detect_delimiter(lines[start])
    reader = csv.reader(lines[start:], delimiter=delim)
    cells = next(reader)
    names, units = [], {}
    for k, cell in enumerate(cells):
        name, unit = split_header(cell)
        if not name:
            raise PiezoValueError(f"{p}: header column {k + 1}: expected a name, got {cell!r}")
        if name in units:
            raise PiezoValueError(f"{p}: header: expected unique column names, got {name!r} twice")
        names.append(name)
        units[name] = unit
    rows, line_numbers = [], []
    for j, row in enumerate(reader):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(names):
            raise PiezoValueError(
                f"{p}: line {start + 2 + j}: expected {len(names)} fields (as many as the header's columns, "
                f"separator {delim!r}), got {len(row)}"
            )
        rows.append(row)
        line_numbers.append(start + 2 + j)
    if not rows:
        raise PiezoValueError(f"{p}: expected data rows after the header, got none")
    try:
        data = np.array(rows, dtype=np.float64)
    except ValueError:
        for i, (row, line) in enumerate(zip(rows, line_numbers)):
            for name, cell in zip(names, row):
                try:
                    float(cell)
                except ValueError:
                    raise PiezoValueError(
                        f"{p}: column {name!r}, line {line} (index {i}): expected a number, got {cell!r}"
                    ) from None
        raise
    columns = {name: data[:, k] for k, name in enumerate(names)}
    time_key = names[0] if header and names[0] == "time" and units[names[0]] == "s" else None
    return RawFile(p.name, columns, units, header, {"format": "csv"}, time_key=time_key)


def write(path, trace: Trace, *, time_column: str | None = "time") -> Path:
    """Write ``trace`` (any trace type) as CSV, atomically; returns the path.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; parent directories are created.
    trace : Trace
        The trace to write (a member axis becomes columns ``name@b``).
    time_column : str or None
        Name of the time column written first [s]; None writes none (the header keeps dt and t0).
    """
    if not isinstance(trace, Trace):
        raise PiezoTypeError(f"trace: expected a Trace, got {type(trace).__name__}")
    names, units, arrays = trace.flat_columns()
    if time_column is not None and time_column in names:
        raise PiezoValueError(
            f"time_column: expected a name that is not a column of the trace, got {time_column!r}; "
            "pass another name or time_column=None"
        )
    head = trace.file_header()
    cells = [header_cell(n, u) for n, u in zip(names, units)]
    if time_column is not None:
        cells.insert(0, header_cell(time_column, "s"))
        arrays = [trace.time] + arrays
    data = np.column_stack(arrays)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            for key, value in head.items():
                fh.write(f"# {key}: {dumps(value)}\n")
            csv.writer(fh, lineterminator="\n").writerow(cells)
            np.savetxt(fh, data, delimiter=",", fmt="%.17g")
    return Path(path)
