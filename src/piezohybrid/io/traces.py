"""Trace files in and out: CSV, MATLAB .mat (v5 and v7.3) and HDF5.

A :class:`Trace` is a set of equally long, uniformly sampled signals: named 1-D float64
columns with units, the sampling interval ``dt`` [s], the start time ``t0`` [s], the name
of the file it came from and free metadata. It is what identification reads from a lab
recording (any actuator, any sampling rate, any units).

Every reader takes the same selection options:

* ``columns``: names to keep, in that order (default: every column). A name matches a
  column exactly or, when unique, by its last path component (``"Out1"`` matches the
  ControlDesk signal ``"Model Root/Plant/Out1"``).
* ``time_column``: the column holding time; it becomes ``dt`` and ``t0`` and is not a
  column of the trace. Time must be uniform: every step within 1e-6 (relative) of the
  mean step. Its unit (header or ``units``) is converted to seconds; none means seconds.
* ``dt``: the sampling interval [s] when the file has no time, or a check of the time
  column (they must agree within 1e-6 relative).
  Without ``time_column``, a single column named ``time`` (else ``t``), any case, is taken
  as the time column (and checked against ``dt`` if given); a MATLAB struct export brings its
  own time.
* ``units``: ``{column: unit}`` to add or override units.
* ``si``: convert every column to SI on load (:func:`to_si`), e.g. mV to V and um to m.

Bad input (missing columns, NaN or inf, mismatched lengths, non-uniform time, empty
files, unreadable files) raises :class:`~piezohybrid.errors.PiezoValueError` with the
file, the column and, where it applies, the first bad sample index.

Formats:

* CSV: one header row naming the columns, ``name [unit]`` for a unit; ``,`` ``;`` or tab
  separated (detected from the header, or ``delimiter=``); leading lines starting with
  ``#`` are skipped. :func:`write_csv` writes a ``time [s]`` column first and every value
  with 17 significant digits (exact round trip). CSV keeps names, units and time only.
* MATLAB .mat: v5 through ``scipy.io.loadmat``, v7.3 (HDF5 inside) through h5py. Three
  layouts are recognised: the ControlDesk / dSPACE capture struct (``S.X.Data`` time,
  ``S.Y(i).Name``, ``S.Y(i).Data``, optional ``.Unit``), the Simulink "structure with
  time" (``S.time``, ``S.signals(i).values`` and ``.label``), and plain variables (each
  numeric vector is a column; an n x k matrix gives ``name(1)`` .. ``name(k)``). With one
  struct export in the file it is used; with several, name one by ``variable=``.
  :func:`write_mat` writes the ControlDesk layout (variable ``trace`` by default) plus a
  ``Metadata`` field holding the metadata as JSON; for v7.3 a valid HDF5 file with
  MATLAB's 512-byte userblock header, ``MATLAB_class`` attributes, ``MATLAB_fields`` and
  ``#refs#`` object references for the struct array, as MATLAB writes them.
* HDF5 (:func:`write_hdf5`): root attributes ``piezohybrid_format = "trace"``,
  ``format_version``, ``dt`` [s], ``t0`` [s], ``metadata`` (JSON) and ``column_order``;
  one dataset per column in group ``signals`` with attributes ``name`` and ``unit``.
  :func:`read_hdf5` also reads other HDF5 files: every 1-D numeric dataset is a column
  named by its path, with a ``unit`` (or ``units``) attribute if present.

Writes are atomic (:func:`piezohybrid.io.atomic.atomic_path`).
"""
from __future__ import annotations

import csv
import datetime as _dt
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np
import scipy.io

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_choice, require_positive
from piezohybrid.io.atomic import atomic_path

__all__ = [
    "Trace",
    "known_units",
    "read_csv",
    "read_hdf5",
    "read_mat",
    "read_trace",
    "si_unit",
    "to_si",
    "write_csv",
    "write_hdf5",
    "write_mat",
    "write_trace",
]

#: Relative tolerance on the time step for a time column to count as uniform.
TIME_RTOL = 1e-6
_TIME_NAMES = ("time", "t")
_HDF5_FORMAT = "trace"
_HDF5_VERSION = 1
_MAT_VERSIONS = ("5", "7.3")
_MATLAB_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,62}$")
_HEADER_UNIT = re.compile(r"^(?P<name>.*?)\s*\[(?P<unit>[^\[\]]*)\]\s*$")


# ----------------------------------------------------------------------------- units

_PREFIXES = {"p": 1e-12, "n": 1e-9, "u": 1e-6, "\u00b5": 1e-6, "\u03bc": 1e-6,
             "m": 1e-3, "": 1.0, "k": 1e3, "M": 1e6}
_BASES = {"V": "V", "A": "A", "C": "C", "m": "m", "s": "s", "F": "F", "Hz": "Hz",
          "N": "N", "W": "W", "Ohm": "Ohm", "ohm": "Ohm", "\u03a9": "Ohm"}


def _unit_table() -> dict:
    table = {"": (1.0, ""), "1": (1.0, ""), "-": (1.0, ""), "cm": (1e-2, "m")}
    for base, si in _BASES.items():
        for prefix, factor in _PREFIXES.items():
            table.setdefault(prefix + base, (factor, si))
    return table


_UNITS = _unit_table()


def known_units() -> list[str]:
    """Every unit string :func:`to_si` understands (prefixes p n u µ m k M on V A C m s F Hz N W Ohm)."""
    return sorted(_UNITS)


def _lookup_unit(unit) -> tuple[float, str]:
    if not isinstance(unit, str):
        raise PiezoTypeError(f"unit: expected a str, got {unit!r}")
    key = unit.strip()
    if key not in _UNITS:
        raise PiezoValueError(
            f"unit: expected one of the known units (e.g. V, mV, kV, A, mA, uA, C, uC, nC, m, mm, "
            f"um, nm, s, ms, us; prefixes p n u m k M on V A C m s F Hz N W Ohm), got {unit!r}"
        )
    return _UNITS[key]


def to_si(values, unit: str) -> np.ndarray:
    """Convert ``values`` given in ``unit`` to the SI base unit (V, A, C, m, s, F, Hz, N, W, Ohm).

    Parameters
    ----------
    values : array_like
        Numbers in ``unit`` [unit].
    unit : str
        Unit of ``values``, e.g. ``"mV"``, ``"um"`` (or ``"µm"``), ``"nC"``, ``"ms"``;
        ``""`` means dimensionless (no change).

    Returns
    -------
    numpy.ndarray
        ``values`` in SI [the SI unit :func:`si_unit` returns].
    """
    factor, _ = _lookup_unit(unit)
    return np.asarray(values, dtype=np.float64) * factor


def si_unit(unit: str) -> str:
    """SI base unit that :func:`to_si` converts ``unit`` to (``"um"`` -> ``"m"``)."""
    return _lookup_unit(unit)[1]


# ----------------------------------------------------------------------------- Trace

def _where(source) -> str:
    return f"{source}: " if source else ""


def _first_bad(arr: np.ndarray) -> int | None:
    bad = ~np.isfinite(arr)
    return int(np.argmax(bad)) if bad.any() else None


@dataclass(eq=False)
class Trace:
    """Uniformly sampled named signals with units.

    Parameters
    ----------
    columns : dict of str to array_like
        Signal name -> 1-D samples, all of one length [in ``units[name]``].
    units : dict of str to str, or None
        Signal name -> unit (missing names get ``""``, dimensionless or unknown).
    dt : float
        Sampling interval [s].
    source : str, optional
        Name of the file the trace was read from.
    metadata : dict
        Free, JSON-safe information (kept by the HDF5 and .mat formats).
    t0 : float
        Time of the first sample [s].
    """

    columns: dict
    units: dict | None
    dt: float
    source: str | None = None
    metadata: dict = field(default_factory=dict)
    t0: float = 0.0

    def __post_init__(self):
        where = _where(self.source)
        if not isinstance(self.columns, dict) or not self.columns:
            raise PiezoValueError(f"{where}columns: expected a non-empty dict of name -> 1-D array, got {self.columns!r}")
        cols, n_ref, ref_name = {}, None, None
        for name, values in self.columns.items():
            if not isinstance(name, str) or not name:
                raise PiezoTypeError(f"{where}columns: expected non-empty str names, got {name!r}")
            try:
                arr = np.array(values, dtype=np.float64)
            except (TypeError, ValueError):
                raise PiezoTypeError(f"{where}column {name!r}: expected numbers, got {type(values).__name__}") from None
            if arr.ndim != 1:
                raise PiezoTypeError(f"{where}column {name!r}: expected a 1-D array, got shape {arr.shape}")
            if arr.size == 0:
                raise PiezoValueError(f"{where}column {name!r}: expected at least one sample, got none")
            if n_ref is None:
                n_ref, ref_name = arr.size, name
            elif arr.size != n_ref:
                raise PiezoValueError(
                    f"{where}column {name!r}: expected {n_ref} samples (as column {ref_name!r}), got {arr.size}"
                )
            i = _first_bad(arr)
            if i is not None:
                raise PiezoValueError(f"{where}column {name!r}: expected finite samples, got {float(arr[i])!r} at index {i}")
            cols[name] = arr
        self.columns = cols
        units = dict(self.units or {})
        for name, unit in units.items():
            if name not in cols:
                raise PiezoValueError(
                    f"{where}units: expected units of existing columns {list(cols)}, got one for {name!r}"
                )
            if not isinstance(unit, str):
                raise PiezoTypeError(f"{where}units[{name!r}]: expected a str, got {unit!r}")
        self.units = {name: units.get(name, "").strip() for name in cols}
        self.dt = require_positive("dt", self.dt)
        t0 = float(self.t0)
        if not math.isfinite(t0):
            raise PiezoValueError(f"{where}t0: expected a finite start time, got {self.t0!r}")
        self.t0 = t0
        if not isinstance(self.metadata, dict):
            raise PiezoTypeError(f"{where}metadata: expected a dict, got {type(self.metadata).__name__}")
        self.metadata = dict(self.metadata)

    @classmethod
    def from_result(cls, result, columns=None) -> "Trace":
        """Trace of an engine result (``piezohybrid.engine.result.SimulationResult``).

        Uses the result's ``signals``, ``units``, ``dt`` [s] and ``time[0]`` [s]; its
        ``params`` go to ``metadata["params"]``. Signals holding NaN or inf are refused.

        Parameters
        ----------
        result : SimulationResult
            Any object with those attributes.
        columns : list of str, optional
            Signals to keep, in order.
        """
        try:
            signals, units, dt = result.signals, result.units, result.dt
            t0, params = float(result.time[0]), result.params
        except AttributeError as exc:
            raise PiezoTypeError(
                f"result: expected a SimulationResult (signals, units, dt, time, params), got "
                f"{type(result).__name__} without {exc.name!r}"
            ) from None
        keys = list(signals) if columns is None else _resolve_many(columns, list(signals), None)
        return cls({k: signals[k] for k in keys}, {k: units.get(k, "") for k in keys}, dt,
                   None, {"format": "simulation", "params": params}, t0)

    @property
    def names(self) -> list[str]:
        """Column names in order."""
        return list(self.columns)

    @property
    def n_samples(self) -> int:
        """Samples per column."""
        return next(iter(self.columns.values())).size

    def __len__(self) -> int:
        return self.n_samples

    def __contains__(self, name) -> bool:
        return name in self.columns

    @property
    def time(self) -> np.ndarray:
        """Sample times ``t0 + k dt`` [s]."""
        return self.t0 + self.dt * np.arange(self.n_samples)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[_resolve(name, list(self.columns), self.source, "column")]

    def unit(self, name: str) -> str:
        """Unit of column ``name``."""
        return self.units[_resolve(name, list(self.columns), self.source, "column")]

    def select(self, names) -> "Trace":
        """New trace with only ``names`` (in that order)."""
        keys = _resolve_many(names, list(self.columns), self.source)
        return Trace({k: self.columns[k] for k in keys}, {k: self.units[k] for k in keys},
                     self.dt, self.source, self.metadata, self.t0)

    def to_si(self) -> "Trace":
        """New trace with every column converted to SI (:func:`to_si`)."""
        cols, units = {}, {}
        for name, values in self.columns.items():
            unit = self.units[name]
            try:
                factor, si = _lookup_unit(unit)
            except PiezoValueError as exc:
                raise PiezoValueError(f"{_where(self.source)}column {name!r}: {exc}") from None
            cols[name], units[name] = values * factor, si
        return Trace(cols, units, self.dt, self.source, self.metadata, self.t0)


# ----------------------------------------------------------------------------- selection

def _short(name: str) -> str:
    """Last path component of a ControlDesk/Simulink signal path, without quotes."""
    last = re.split(r"[/\\]", name)[-1]
    return last.strip().strip('"').strip()


def _resolve(name, available: list[str], source, what: str) -> str:
    if not isinstance(name, str):
        raise PiezoTypeError(f"{_where(source)}{what}: expected a column name (str), got {name!r}")
    if name in available:
        return name
    matches = [a for a in available if _short(a) == name]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise PiezoValueError(
            f"{_where(source)}{what} {name!r}: expected a unique name, got several matches {matches}"
        )
    raise PiezoValueError(
        f"{_where(source)}{what} {name!r}: expected one of the available columns {available}, got no such column"
    )


def _resolve_many(names, available: list[str], source) -> list[str]:
    if isinstance(names, str) or not hasattr(names, "__iter__"):
        raise PiezoTypeError(f"{_where(source)}columns: expected a list of names, got {names!r}")
    keys = [_resolve(n, available, source, "column") for n in names]
    if not keys:
        raise PiezoValueError(f"{_where(source)}columns: expected at least one name, got an empty list")
    dup = [k for i, k in enumerate(keys) if k in keys[:i]]
    if dup:
        raise PiezoValueError(f"{_where(source)}columns: expected each column once, got {dup[0]!r} twice")
    return keys


def _uniform_dt(t: np.ndarray, source, name: str) -> tuple[float, float]:
    """``(dt, t0)`` of a uniform time vector [s]; raise naming the first bad index.

    Every step must lie within ``TIME_RTOL`` (relative) of the median step, so one bad
    step is reported where it is; ``dt`` is then the mean step ``(t[-1] - t[0]) / (n - 1)``.
    """
    where = _where(source)
    if t.size < 2:
        raise PiezoValueError(f"{where}time column {name!r}: expected at least 2 samples to give dt, got {t.size}")
    steps = np.diff(t)
    ref = float(np.median(steps))
    if not ref > 0.0:
        i = int(np.argmax(steps <= 0.0)) + 1
        raise PiezoValueError(
            f"{where}time column {name!r}: expected increasing time, got {float(t[i])!r} s after "
            f"{float(t[i - 1])!r} s at index {i}"
        )
    bad = np.abs(steps - ref) > TIME_RTOL * ref
    if bad.any():
        i = int(np.argmax(bad)) + 1
        raise PiezoValueError(
            f"{where}time column {name!r}: expected uniform steps of {ref!r} s (within {TIME_RTOL} relative), "
            f"got a step of {float(steps[i - 1])!r} s from index {i - 1} to {i} (first bad index {i})"
        )
    return float((t[-1] - t[0]) / (t.size - 1)), float(t[0])


def _check_units_option(units, available: list[str], source) -> dict:
    if units is None:
        return {}
    if not isinstance(units, dict):
        raise PiezoTypeError(f"{_where(source)}units: expected a dict of column -> unit, got {units!r}")
    out = {}
    for name, unit in units.items():
        key = _resolve(name, available, source, "units: column")
        if not isinstance(unit, str):
            raise PiezoTypeError(f"{_where(source)}units[{name!r}]: expected a str, got {unit!r}")
        out[key] = unit.strip()
    return out


def _find_time(source, raw: dict, unit_of: dict, time_column, dt, implicit_time, implicit_dt):
    """Pick the time source: ``(time_key or None, name, values or None, unit)``."""
    available = list(raw)
    if time_column is not None:
        key = _resolve(time_column, available, source, "time_column")
        return key, key, raw[key], unit_of.get(key, "")
    if implicit_time is not None:
        name, values, unit = implicit_time
        return None, name, values, unit
    if implicit_dt is not None:
        return None, None, None, ""
    auto = []
    for candidate in _TIME_NAMES:  # "time" before "t"
        auto = auto or [a for a in available if a.strip().lower() == candidate]
    if len(auto) == 1:
        return auto[0], auto[0], raw[auto[0]], unit_of.get(auto[0], "")
    if dt is None:
        raise PiezoValueError(
            f"{_where(source)}time: expected time_column=, dt= or one column named 'time' or 't', "
            f"got none of them among the columns {available}"
        )
    return None, None, None, ""


def _time_base(source, name, values, unit, dt, implicit_dt):
    """``(dt, t0, n_samples or None)`` from a time vector, the file's dt or the caller's dt [s]."""
    where = _where(source)
    if values is not None:
        t = np.asarray(values, dtype=np.float64).ravel()
        i = _first_bad(t)
        if i is not None:
            raise PiezoValueError(f"{where}time column {name!r}: expected finite values, got {float(t[i])!r} at index {i}")
        factor, base = _lookup_unit(unit or "s")
        if base != "s":
            raise PiezoValueError(f"{where}time column {name!r}: expected a unit of time, got {unit!r}")
        t_dt, t0 = _uniform_dt(t * factor, source, name)
        if dt is not None and abs(t_dt - dt) > TIME_RTOL * dt:
            raise PiezoValueError(
                f"{where}dt: expected the time column's step {t_dt!r} s (within {TIME_RTOL} relative), got dt={dt!r} s"
            )
        return t_dt, t0, t.size
    if implicit_dt is not None:
        file_dt, t0 = implicit_dt
        if dt is not None and abs(file_dt - dt) > TIME_RTOL * dt:
            raise PiezoValueError(f"{where}dt: expected the file's sampling interval {file_dt!r} s, got dt={dt!r} s")
        return float(file_dt), float(t0), None
    return dt, 0.0, None


def _collect_columns(source, raw: dict, keys: list[str], n_ref, ref: str | None) -> dict:
    """Selected columns as float64 vectors, checked for equal length and finite samples."""
    where = _where(source)
    cols = {}
    for k in keys:
        v = np.asarray(raw[k], dtype=np.float64).ravel()
        if v.size == 0:
            raise PiezoValueError(f"{where}column {k!r}: expected samples, got an empty column")
        if n_ref is None:
            n_ref, ref = v.size, f"column {k!r}"
        elif v.size != n_ref:
            raise PiezoValueError(f"{where}column {k!r}: expected {n_ref} samples (as {ref}), got {v.size}")
        i = _first_bad(v)
        if i is not None:
            raise PiezoValueError(f"{where}column {k!r}: expected finite samples, got {float(v[i])!r} at index {i}")
        cols[k] = v
    return cols


def _assemble(source, raw: dict, raw_units: dict, *, columns, time_column, dt, units, si,
              implicit_time=None, implicit_dt=None, metadata=None) -> Trace:
    """Build a Trace from raw file columns, applying the common reader options.

    ``implicit_time`` is ``(name, values, unit)`` from a struct export; ``implicit_dt`` is
    ``(dt, t0)`` stored by our own HDF5 format.
    """
    available = list(raw)
    if not available:
        raise PiezoValueError(f"{_where(source)}expected at least one signal column, got none")
    unit_of = dict(raw_units)
    unit_of.update(_check_units_option(units, available, source))
    if dt is not None:
        dt = require_positive("dt", dt)
    time_key, t_name, t_values, t_unit = _find_time(source, raw, unit_of, time_column, dt,
                                                    implicit_time, implicit_dt)
    dt_final, t0, n_time = _time_base(source, t_name, t_values, t_unit, dt, implicit_dt)
    data_names = [a for a in available if a != time_key]
    keys = data_names if columns is None else _resolve_many(columns, data_names, source)
    if not keys:
        raise PiezoValueError(
            f"{_where(source)}expected at least one signal besides the time column {time_key!r}, got none"
        )
    cols = _collect_columns(source, raw, keys, n_time, None if n_time is None else f"time column {t_name!r}")
    trace = Trace(cols, {k: unit_of.get(k, "") for k in keys}, dt_final, source, metadata or {}, t0)
    return trace.to_si() if si else trace


def _check_file(path) -> Path:
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
        raise PiezoTypeError(f"path: expected a str or os.PathLike, got {path!r}")
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: expected an existing file, got no such file")
    if p.stat().st_size == 0:
        raise PiezoValueError(f"{p}: expected data, got an empty file")
    return p


# ----------------------------------------------------------------------------- CSV

def _split_header(cell: str) -> tuple[str, str]:
    m = _HEADER_UNIT.match(cell)
    if m:
        return m.group("name").strip(), m.group("unit").strip()
    return cell.strip(), ""


def _detect_delimiter(line: str) -> str:
    counts = {d: line.count(d) for d in (",", ";", "\t")}
    best = max(counts, key=counts.get)
    return best if counts[best] > 0 else ","


def _parse_csv_rows(p: Path, delimiter):
    with open(p, "r", encoding="utf-8-sig", newline="") as fh:
        text = fh.read()
    lines = text.splitlines()
    start = 0
    while start < len(lines) and (not lines[start].strip() or lines[start].lstrip().startswith("#")):
        start += 1
    if start == len(lines):
        raise PiezoValueError(f"{p}: expected a header row naming the columns, got only blank or comment lines")
    delim = delimiter if delimiter is not None else _detect_delimiter(lines[start])
    reader = csv.reader(lines[start:], delimiter=delim)
    header = next(reader)
    rows, line_numbers = [], []
    for j, row in enumerate(reader):
        if not row or all(not c.strip() for c in row):
            continue
        rows.append(row)
        line_numbers.append(start + 2 + j)
    return header, rows, line_numbers, delim


def read_csv(path, columns=None, time_column=None, dt=None, units=None, *, si=False,
             delimiter=None) -> Trace:
    """Read a CSV trace (module docstring for the options).

    Parameters
    ----------
    path : str or os.PathLike
        CSV file with one header row.
    columns : list of str, optional
        Columns to keep, in order.
    time_column : str, optional
        Column holding time [its header unit, default s].
    dt : float, optional
        Sampling interval [s].
    units : dict, optional
        Column -> unit, overriding the header.
    si : bool
        Convert every column to SI.
    delimiter : str, optional
        Field separator (default: detected from the header among ``,`` ``;`` tab).
    """
    p = _check_file(path)
    header, rows, line_numbers, delim = _parse_csv_rows(p, delimiter)
    names, raw_units = [], {}
    for k, cell in enumerate(header):
        name, unit = _split_header(cell)
        if not name:
            raise PiezoValueError(f"{p}: header column {k + 1}: expected a name, got {cell!r}")
        if name in names:
            raise PiezoValueError(f"{p}: header: expected unique column names, got {name!r} twice")
        names.append(name)
        raw_units[name] = unit
    if not rows:
        raise PiezoValueError(f"{p}: expected data rows after the header, got none")
    for row, line in zip(rows, line_numbers):
        if len(row) != len(names):
            raise PiezoValueError(
                f"{p}: line {line}: expected {len(names)} fields (one per header column, separator {delim!r}), got {len(row)}"
            )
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
    raw = {name: data[:, k] for k, name in enumerate(names)}
    return _assemble(p.name, raw, raw_units, columns=columns, time_column=time_column, dt=dt,
                     units=units, si=si, metadata={"format": "csv"})


def _header_cell(name: str, unit: str) -> str:
    if unit or "[" in name or "]" in name:
        return f"{name} [{unit}]"
    return name


def write_csv(trace: Trace, path, *, time_column: str | None = "time") -> Path:
    """Write ``trace`` as CSV: a ``time [s]`` column first (unless ``time_column=None``), then the columns.

    Parameters
    ----------
    trace : Trace
        The trace to write.
    path : str or os.PathLike
        Destination (written atomically).
    time_column : str or None
        Name of the time column written first; None writes no time (dt is then lost).
    """
    if not isinstance(trace, Trace):
        raise PiezoTypeError(f"trace: expected a Trace, got {type(trace).__name__}")
    if time_column is not None and time_column in trace.columns:
        raise PiezoValueError(
            f"time_column: expected a name that is not a column of the trace, got {time_column!r}; "
            "pass another name or time_column=None"
        )
    header = [_header_cell(n, trace.units[n]) for n in trace.names]
    arrays = list(trace.columns.values())
    if time_column is not None:
        header.insert(0, _header_cell(time_column, "s"))
        arrays.insert(0, trace.time)
    data = np.column_stack(arrays)
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8", newline="") as fh:
            csv.writer(fh, lineterminator="\n").writerow(header)
            np.savetxt(fh, data, delimiter=",", fmt="%.17g")
    return Path(path)


# ----------------------------------------------------------------------------- MATLAB

def _as_str(v) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray):
        if v.size == 0:
            return ""
        if v.dtype.kind in "US":
            return "".join(str(s) for s in v.ravel())
    return ""


def _as_list(v) -> list:
    if isinstance(v, dict):
        return [v]
    if isinstance(v, (list, tuple)):
        return list(v)
    if isinstance(v, np.ndarray) and v.dtype == object:
        return list(v.ravel())
    return []


def _numeric(v) -> np.ndarray | None:
    """``v`` as a float64 array if it is numeric, else None."""
    if isinstance(v, (bool, np.bool_)):
        return None
    if isinstance(v, (int, float, np.integer, np.floating)):
        return np.array([float(v)])
    if isinstance(v, np.ndarray) and v.dtype.kind in "iuf":
        return np.asarray(v, dtype=np.float64)
    return None


def _vector(v, where: str) -> np.ndarray:
    a = _numeric(v)
    if a is None:
        raise PiezoValueError(f"{where}: expected numeric data, got {type(v).__name__}")
    if a.ndim > 1 and sum(s > 1 for s in a.shape) > 1:
        raise PiezoValueError(f"{where}: expected a vector, got an array of shape {a.shape}")
    return a.ravel()


def _unique_name(name: str, taken: dict) -> str:
    if name not in taken:
        return name
    k = 2
    while f"{name}#{k}" in taken:
        k += 1
    return f"{name}#{k}"


def _metadata_field(struct: dict) -> dict:
    meta = {}
    text = _as_str(struct.get("Metadata", ""))
    if text:
        try:
            parsed = json.loads(text)
        except json.JSONDecodeError:
            parsed = {"Metadata": text}
        if isinstance(parsed, dict):
            meta.update(parsed)
    desc = struct.get("Description")
    if isinstance(desc, str) and desc:
        meta["description"] = desc
    return meta


def _from_controldesk(var: str, s: dict, source):
    xs = _as_list(s["X"])
    if not xs or not isinstance(xs[0], dict) or "Data" not in xs[0]:
        raise PiezoValueError(f"{_where(source)}{var}.X: expected a struct with field Data (time), got {s['X']!r}")
    x = xs[0]
    t = _vector(x["Data"], f"{_where(source)}{var}.X.Data")
    t_unit = _as_str(x.get("Unit", "")) or "s"
    raw, units = {}, {}
    for i, y in enumerate(_as_list(s["Y"])):
        if not isinstance(y, dict) or "Data" not in y:
            raise PiezoValueError(f"{_where(source)}{var}.Y({i + 1}): expected a struct with field Data, got {y!r}")
        name = _as_str(y.get("Name", "")).strip() or f"Y({i + 1})"
        name = _unique_name(name, raw)
        raw[name] = _vector(y["Data"], f"{_where(source)}{var}.Y({i + 1}).Data ({name!r})")
        units[name] = _as_str(y.get("Unit", ""))
    meta = _metadata_field(s)
    meta.update({"format": "mat", "layout": "controldesk", "variable": var})
    if len(xs) > 1:
        meta["note"] = f"{len(xs)} X rasters in the file; the first one is used as time"
    return raw, units, ("X.Data", t, t_unit), meta


def _from_simulink(var: str, s: dict, source):
    t = _vector(s["time"], f"{_where(source)}{var}.time")
    raw = {}
    for i, sig in enumerate(_as_list(s["signals"])):
        if not isinstance(sig, dict) or "values" not in sig:
            raise PiezoValueError(f"{_where(source)}{var}.signals({i + 1}): expected a struct with field values, got {sig!r}")
        label = _as_str(sig.get("label", "")).strip()
        block = _short(_as_str(sig.get("blockName", "")))
        name = label or block or f"signal{i + 1}"
        values = _numeric(sig["values"])
        if values is None:
            raise PiezoValueError(f"{_where(source)}{var}.signals({i + 1}).values: expected numeric data")
        if values.ndim == 2 and min(values.shape) > 1:
            for j in range(values.shape[1]):
                raw[_unique_name(f"{name}({j + 1})", raw)] = values[:, j]
        else:
            raw[_unique_name(name, raw)] = values.ravel()
    meta = {"format": "mat", "layout": "simulink-structure-with-time", "variable": var}
    implicit = ("time", t, "s") if t.size > 0 else None
    return raw, {}, implicit, meta


def _plain_columns(items) -> dict:
    raw = {}
    for name, v in items:
        a = _numeric(v)
        if a is None or a.size < 2:
            continue
        if a.ndim <= 1 or sum(s > 1 for s in a.shape) == 1:
            raw[name] = a.ravel()
        elif a.ndim == 2:
            for j in range(a.shape[1]):
                raw[f"{name}({j + 1})"] = a[:, j]
    return raw


def _is_controldesk(v) -> bool:
    return isinstance(v, dict) and "X" in v and "Y" in v


def _is_simulink(v) -> bool:
    return isinstance(v, dict) and "time" in v and "signals" in v


def _interpret_mat(variables: dict, source, variable):
    """Turn loaded MATLAB variables into raw columns (see the module docstring)."""
    where = _where(source)
    if variable is not None:
        if variable not in variables:
            raise PiezoValueError(
                f"{where}variable {variable!r}: expected one of the file's variables {sorted(variables)}, got no such variable"
            )
        chosen = {variable: variables[variable]}
    else:
        exports = [k for k, v in variables.items() if _is_controldesk(v) or _is_simulink(v)]
        if len(exports) > 1:
            raise PiezoValueError(
                f"{where}variable: expected one struct export or variable=, got several {exports}"
            )
        chosen = {exports[0]: variables[exports[0]]} if exports else variables
    if len(chosen) == 1:
        (name, value), = chosen.items()
        if _is_controldesk(value):
            return _from_controldesk(name, value, source)
        if _is_simulink(value):
            return _from_simulink(name, value, source)
    raw = _plain_columns(chosen.items())
    if not raw:
        raise PiezoValueError(
            f"{where}expected a ControlDesk or Simulink struct or numeric vectors, got none among the variables "
            f"{sorted(variables)}"
        )
    return raw, {}, None, {"format": "mat", "layout": "plain"}


def _load_mat5(p: Path) -> dict:
    try:
        d = scipy.io.loadmat(str(p), simplify_cells=True)
    except Exception as exc:  # scipy raises several types for a damaged file; re-raised with the file
        raise PiezoValueError(f"{p}: expected a MATLAB .mat file, could not read it: {exc}") from exc
    return {k: v for k, v in d.items() if not k.startswith("__")}


def _attr_str(node, name: str) -> str:
    v = node.attrs.get(name)
    if v is None:
        return ""
    if isinstance(v, bytes):
        return v.decode("ascii", errors="replace")
    if isinstance(v, np.ndarray) and v.dtype.kind == "S":
        return b"".join(v.ravel()).decode("ascii", errors="replace")
    return str(v)


def _mat73_squeeze(a: np.ndarray):
    a = np.squeeze(a)
    if a.ndim == 0:
        return a.item()
    return a


def _mat73_value(node, f):
    """A MATLAB v7.3 HDF5 node as loadmat(simplify_cells=True) would give it."""
    cls = _attr_str(node, "MATLAB_class")
    if isinstance(node, h5py.Group):
        if cls not in ("", "struct"):
            return None
        fields = [k for k in node.keys()]
        members = {k: node[k] for k in fields}
        is_array = fields and all(
            isinstance(m, h5py.Dataset) and h5py.check_ref_dtype(m.dtype) is not None
            and not _attr_str(m, "MATLAB_class") for m in members.values()
        )
        if is_array:
            refs = {k: np.asarray(m[()]).ravel() for k, m in members.items()}
            n = min(r.size for r in refs.values())
            elems = [{k: _mat73_value(f[refs[k][i]], f) for k in fields} for i in range(n)]
            return elems[0] if n == 1 else elems
        return {k: _mat73_value(m, f) for k, m in members.items()}
    if "MATLAB_empty" in node.attrs and int(np.asarray(node.attrs["MATLAB_empty"]).ravel()[0]):
        return "" if cls == "char" else np.zeros(0)
    data = node[()]
    if h5py.check_ref_dtype(node.dtype) is not None:
        return [_mat73_value(f[r], f) for r in np.asarray(data).T.ravel()]
    arr = np.asarray(data)
    if cls == "char":
        codes = np.atleast_2d(arr.T.astype("<u2"))  # MATLAB orientation: one row per string
        rows = [np.ascontiguousarray(r).tobytes().decode("utf-16-le", errors="replace") for r in codes]
        return rows[0] if len(rows) == 1 else rows
    if arr.dtype.names:
        return None  # complex or other compound data is not a signal
    if cls == "logical":
        return _mat73_squeeze(arr.T.astype(bool))
    if arr.dtype.kind in "iuf":
        return _mat73_squeeze(arr.T)
    return None


def _load_mat73(p: Path) -> dict:
    try:
        with h5py.File(p, "r") as f:
            return {k: _mat73_value(f[k], f) for k in f.keys() if k not in ("#refs#", "#subsystem#")}
    except (OSError, KeyError, ValueError) as exc:
        raise PiezoValueError(f"{p}: expected a MATLAB v7.3 .mat file, could not read it: {exc}") from exc


def read_mat(path, columns=None, time_column=None, dt=None, units=None, *, si=False,
             variable: str | None = None) -> Trace:
    """Read a MATLAB .mat trace, v5 (scipy) or v7.3 (h5py) (module docstring for the layouts).

    Parameters
    ----------
    path : str or os.PathLike
        The .mat file.
    columns, time_column, dt, units, si
        As :func:`read_csv` (dt [s]).
    variable : str, optional
        The MATLAB variable to read (needed when the file holds several struct exports).
    """
    p = _check_file(path)
    variables = _load_mat73(p) if h5py.is_hdf5(p) else _load_mat5(p)
    raw, raw_units, implicit, meta = _interpret_mat(variables, p.name, variable)
    if time_column is not None:
        implicit = None
    return _assemble(p.name, raw, raw_units, columns=columns, time_column=time_column, dt=dt,
                     units=units, si=si, implicit_time=implicit, metadata=meta)


def _check_variable(variable) -> str:
    if not isinstance(variable, str) or not _MATLAB_NAME.match(variable):
        raise PiezoValueError(
            f"variable: expected a MATLAB variable name (a letter, then letters, digits or _, at most 63), got {variable!r}"
        )
    return variable


def _metadata_json(trace: Trace) -> str:
    try:
        return json.dumps(trace.metadata, ensure_ascii=True, allow_nan=False, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise PiezoValueError(f"trace.metadata: expected JSON-safe values, got an error: {exc}") from None


def _write_mat5(tmp: Path, trace: Trace, variable: str, meta: str) -> None:
    y = np.empty((1, len(trace.names)), dtype=[("Name", object), ("Data", object), ("Unit", object)])
    for i, name in enumerate(trace.names):
        y[0, i] = (name, trace.columns[name], trace.units[name])
    struct = {"X": {"Name": "time", "Data": trace.time, "Unit": "s"}, "Y": y, "Metadata": meta}
    scipy.io.savemat(str(tmp), {variable: struct}, format="5", oned_as="row", appendmat=False)


def _mat73_class(obj, cls: str) -> None:
    obj.attrs["MATLAB_class"] = np.bytes_(cls)


def _mat73_fields(group, names: list[str]) -> None:
    vlen = h5py.vlen_dtype(np.dtype("S1"))
    arr = np.empty(len(names), dtype=vlen)
    for i, n in enumerate(names):
        arr[i] = np.array([c.encode("ascii") for c in n], dtype="S1")
    group.attrs.create("MATLAB_fields", arr, dtype=vlen)
    _mat73_class(group, "struct")


def _mat73_char(parent, name: str, text: str):
    if not text:
        ds = parent.create_dataset(name, data=np.zeros(2, dtype=np.uint64))
        _mat73_class(ds, "char")
        ds.attrs["MATLAB_empty"] = np.uint8(1)
        return ds
    codes = np.frombuffer(text.encode("utf-16-le"), dtype="<u2").reshape(-1, 1)  # MATLAB 1 x L
    ds = parent.create_dataset(name, data=codes)
    _mat73_class(ds, "char")
    ds.attrs["MATLAB_int_decode"] = np.int32(2)
    return ds


def _mat73_row(parent, name: str, values: np.ndarray):
    ds = parent.create_dataset(name, data=values.reshape(-1, 1))  # MATLAB 1 x n row vector
    _mat73_class(ds, "double")
    return ds


def _write_mat73(tmp: Path, trace: Trace, variable: str, meta: str) -> None:
    with h5py.File(tmp, "w", userblock_size=512) as f:
        refs = f.create_group("#refs#")
        empty = refs.create_dataset("a", data=np.zeros(2, dtype=np.uint64))
        _mat73_class(empty, "canonical empty")
        empty.attrs["MATLAB_empty"] = np.uint8(1)
        g = f.create_group(variable)
        _mat73_fields(g, ["X", "Y", "Metadata"])
        x = g.create_group("X")
        _mat73_fields(x, ["Name", "Data", "Unit"])
        _mat73_char(x, "Name", "time")
        _mat73_row(x, "Data", trace.time)
        _mat73_char(x, "Unit", "s")
        y = g.create_group("Y")
        _mat73_fields(y, ["Name", "Data", "Unit"])
        counter = iter(range(10**9))
        per_field = {"Name": [], "Data": [], "Unit": []}
        for name in trace.names:
            per_field["Name"].append(_mat73_char(refs, f"r{next(counter)}", name).ref)
            per_field["Data"].append(_mat73_row(refs, f"r{next(counter)}", trace.columns[name]).ref)
            per_field["Unit"].append(_mat73_char(refs, f"r{next(counter)}", trace.units[name]).ref)
        for fname, ref_list in per_field.items():
            arr = np.array(ref_list, dtype=h5py.ref_dtype).reshape(-1, 1)  # MATLAB 1 x N struct array
            y.create_dataset(fname, data=arr, dtype=h5py.ref_dtype)
        _mat73_char(g, "Metadata", meta)
    with open(tmp, "r+b") as fh:
        fh.write(_mat73_header())


def _mat73_header() -> bytes:
    """MATLAB's v7.3 userblock header: 116 text bytes, 8 subsystem-offset bytes, version 0x0200, 'IM'."""
    now = _dt.datetime.now()
    days = ("Mon", "Tue", "Wed", "Thu", "Fri", "Sat", "Sun")
    months = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
    stamp = f"{days[now.weekday()]} {months[now.month - 1]} {now.day:2d} {now:%H:%M:%S} {now.year}"
    text = f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {stamp} HDF5 schema 1.00 ."
    return text.encode("ascii").ljust(116, b" ")[:116] + b"\x00" * 8 + b"\x00\x02IM"


def write_mat(trace: Trace, path, version: str = "5", *, variable: str = "trace") -> Path:
    """Write ``trace`` as a MATLAB .mat file in the ControlDesk layout.

    ``variable.X.Data`` is time [s], ``variable.Y(i).Name``/``.Data``/``.Unit`` the columns,
    ``variable.Metadata`` the metadata as JSON text. In MATLAB:
    ``S = load(path); plot(S.trace.X.Data, S.trace.Y(1).Data)``.

    Parameters
    ----------
    trace : Trace
        The trace to write.
    path : str or os.PathLike
        Destination (written atomically).
    version : {"5", "7.3"}
        MAT-file version: v5 (scipy) or v7.3 (HDF5 with MATLAB's 512-byte userblock).
    variable : str
        MATLAB variable name of the struct.
    """
    if not isinstance(trace, Trace):
        raise PiezoTypeError(f"trace: expected a Trace, got {type(trace).__name__}")
    version = require_choice("version", str(version), _MAT_VERSIONS)
    variable = _check_variable(variable)
    meta = _metadata_json(trace)
    with atomic_path(path) as tmp:
        if version == "5":
            _write_mat5(tmp, trace, variable, meta)
        else:
            _write_mat73(tmp, trace, variable, meta)
    return Path(path)


# ----------------------------------------------------------------------------- HDF5

def _h5_key(name: str) -> str:
    key = name.replace("%", "%25").replace("/", "%2F")
    return "%2E" + key[1:] if key.startswith(".") else key


def write_hdf5(trace: Trace, path) -> Path:
    """Write ``trace`` to an HDF5 file (layout in the module docstring).

    Parameters
    ----------
    trace : Trace
        The trace to write.
    path : str or os.PathLike
        Destination (written atomically).
    """
    if not isinstance(trace, Trace):
        raise PiezoTypeError(f"trace: expected a Trace, got {type(trace).__name__}")
    meta = _metadata_json(trace)
    keys = [_h5_key(n) for n in trace.names]
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["piezohybrid_format"] = _HDF5_FORMAT
            f.attrs["format_version"] = _HDF5_VERSION
            f.attrs["dt"] = trace.dt
            f.attrs["t0"] = trace.t0
            f.attrs["metadata"] = meta
            f.attrs["column_order"] = json.dumps(keys)
            g = f.create_group("signals")
            for key, name in zip(keys, trace.names):
                ds = g.create_dataset(key, data=trace.columns[name])
                ds.attrs["name"] = name
                ds.attrs["unit"] = trace.units[name]
    return Path(path)


def _h5_attr_text(node, name: str, default: str = "") -> str:
    v = node.attrs.get(name, default)
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray):
        return _as_str(v.astype(str)) if v.dtype.kind in "SU" else default
    return str(v)


def _read_own_hdf5(f, p: Path):
    version = int(f.attrs.get("format_version", -1))
    if version != _HDF5_VERSION:
        raise PiezoValueError(f"{p}: format_version: expected {_HDF5_VERSION}, got {version}")
    try:
        order = json.loads(_h5_attr_text(f, "column_order", "[]"))
        meta = json.loads(_h5_attr_text(f, "metadata", "{}"))
        g = f["signals"]
        file_dt, t0 = float(f.attrs["dt"]), float(f.attrs["t0"])
        raw, units = {}, {}
        for key in order:
            ds = g[key]
            name = _h5_attr_text(ds, "name", key)
            raw[name] = np.asarray(ds[()], dtype=np.float64)
            units[name] = _h5_attr_text(ds, "unit", "")
    except (KeyError, ValueError, TypeError) as exc:
        raise PiezoValueError(f"{p}: expected a complete piezohybrid trace file, got a damaged one: {exc!r}") from None
    if not isinstance(meta, dict):
        meta = {}
    meta["format"] = "hdf5"
    return raw, units, (file_dt, t0), meta


def _read_generic_hdf5(f, p: Path):
    raw, units = {}, {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and obj.dtype.kind in "iuf":
            a = np.asarray(obj[()])
            if a.size >= 2 and sum(s > 1 for s in a.shape) == 1:
                raw[name] = a.astype(np.float64).ravel()
                units[name] = _h5_attr_text(obj, "unit", "") or _h5_attr_text(obj, "units", "")

    f.visititems(visit)
    return raw, units, None, {"format": "hdf5"}


def read_hdf5(path, columns=None, time_column=None, dt=None, units=None, *, si=False) -> Trace:
    """Read an HDF5 trace: our own layout, or any HDF5 file's 1-D numeric datasets.

    Parameters
    ----------
    path : str or os.PathLike
        The HDF5 file.
    columns, time_column, dt, units, si
        As :func:`read_csv` (dt [s]).
    """
    p = _check_file(path)
    if not h5py.is_hdf5(p):
        raise PiezoValueError(f"{p}: expected an HDF5 file, got a file without the HDF5 signature")
    try:
        with h5py.File(p, "r") as f:
            own = _h5_attr_text(f, "piezohybrid_format") == _HDF5_FORMAT
            raw, raw_units, implicit_dt, meta = _read_own_hdf5(f, p) if own else _read_generic_hdf5(f, p)
    except OSError as exc:
        raise PiezoValueError(f"{p}: expected a readable HDF5 file, could not read it: {exc}") from exc
    return _assemble(p.name, raw, raw_units, columns=columns, time_column=time_column, dt=dt,
                     units=units, si=si, implicit_dt=implicit_dt if time_column is None else None,
                     metadata=meta)


# ----------------------------------------------------------------------------- by extension

_READERS = {".csv": read_csv, ".txt": read_csv, ".mat": read_mat,
            ".h5": read_hdf5, ".hdf5": read_hdf5, ".hdf": read_hdf5}
_WRITERS = {".csv": write_csv, ".mat": write_mat, ".h5": write_hdf5, ".hdf5": write_hdf5}


def read_trace(path, **options) -> Trace:
    """Read a trace, choosing the reader from the file extension (.csv .txt .mat .h5 .hdf5 .hdf)."""
    suffix = Path(path).suffix.lower()
    if suffix not in _READERS:
        raise PiezoValueError(f"path: expected one of the extensions {sorted(_READERS)}, got {str(path)!r}")
    return _READERS[suffix](path, **options)


def write_trace(trace: Trace, path, **options) -> Path:
    """Write a trace, choosing the writer from the file extension (.csv .mat .h5 .hdf5)."""
    suffix = Path(path).suffix.lower()
    if suffix not in _WRITERS:
        raise PiezoValueError(f"path: expected one of the extensions {sorted(_WRITERS)}, got {str(path)!r}")
    return _WRITERS[suffix](trace, path, **options)
