"""Recorded traces in and out: CSV, MATLAB .mat (v5 and v7.3) and HDF5.

What identification reads from a lab recording (any actuator, any sampling rate, any units)
is a :class:`~piezohybrid.io.trace.Trace`. The readers here apply the same options to every
format; the formats themselves are read and written by :mod:`~piezohybrid.io.csvfile`,
:mod:`~piezohybrid.io.matfile` and :mod:`~piezohybrid.io.hdf5file` (layouts there).

Options of every reader:

* ``columns``: names to keep, in that order (default: every column). A name matches a
  column exactly or, when unique, by its last path component (``"Out1"`` matches the
  ControlDesk signal ``"Model Root/Plant/Out1"``).
* ``time_column``: the column holding time; it becomes ``dt`` and ``t0`` and is not a
  column of the trace. Its unit (header or ``units``) is converted to seconds; none means
  seconds. Without ``time_column``, a single column named ``time`` (else ``t``), any case, is
  taken as the time column; a MATLAB struct export and a piezohybrid file bring their own time.
* ``time_tolerance``: the jitter a time column may have, as a fraction of its step (default
  0.01, 1 %): the step is the median of the differences, the jitter ``max |diff - step| / step``;
  gaps (a difference of 1.5 steps or more: missing samples) are reported by index
  (:mod:`piezohybrid.io.timebase`). ``dt`` is then the mean step.
* ``dt``: the sampling interval [s]. Without a time in the file it is required; with one it
  is used instead of it, and the trace's :attr:`~piezohybrid.io.trace.Trace.notices` say so
  (with what the file's time said).
* ``units``: ``{column: unit}`` to add or override units.
* ``si``: convert every column to SI on load (:meth:`~piezohybrid.io.trace.Trace.to_si`), e.g.
  mV to V and um to m (:mod:`piezohybrid.io.units`, the one unit table).

Bad input (missing columns, NaN or inf, mismatched lengths, a time column with too much jitter
or with gaps, empty files, unreadable files) raises :class:`~piezohybrid.errors.PiezoValueError`
with the file, the column and, where it applies, the first bad sample index.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_positive
from piezohybrid.io import csvfile, hdf5file, matfile
from piezohybrid.io.raw import RawFile
from piezohybrid.io.timebase import DEFAULT_TIME_TOLERANCE, analyse_time, check_tolerance, uniform_time_base
from piezohybrid.io.trace import Trace, resolve, resolve_many
from piezohybrid.io.units import lookup

__all__ = [
    "DEFAULT_TIME_TOLERANCE",
    "assemble",
    "read_csv",
    "read_hdf5",
    "read_mat",
    "read_raw",
    "read_trace",
    "write_csv",
    "write_hdf5",
    "write_mat",
    "write_trace",
]

_TIME_NAMES = ("time", "t")


def _where(source) -> str:
    return f"{source}: " if source else ""


def _check_units_option(units, available: list[str], source) -> dict:
    if units is None:
        return {}
    if not isinstance(units, dict):
        raise PiezoTypeError(f"{_where(source)}units: expected a dict of column -> unit, got {units!r}")
    out = {}
    for name, unit in units.items():
        key = resolve(name, available, source, "units: column")
        if not isinstance(unit, str):
            raise PiezoTypeError(f"{_where(source)}units[{name!r}]: expected a str, got {unit!r}")
        out[key] = unit.strip()
    return out


def _find_time(raw: RawFile, unit_of: dict, time_column, dt, has_file_dt: bool):
    """Pick the time source: ``(time_key or None, name, values or None, unit)``."""
    source, available = raw.source, list(raw.columns)
    if time_column is not None:
        key = resolve(time_column, available, source, "time_column")
        return key, key, raw.columns[key], unit_of.get(key, "")
    if raw.time is not None:
        return None, raw.time_name, raw.time, raw.time_unit
    auto = []
    for candidate in _TIME_NAMES:  # "time" before "t"
        auto = auto or [a for a in available if a.strip().lower() == candidate]
    if len(auto) == 1:
        return auto[0], auto[0], raw.columns[auto[0]], unit_of.get(auto[0], "")
    if dt is None and not has_file_dt:
        raise PiezoValueError(
            f"{_where(source)}time: expected time_column=, dt= or one column named 'time' or 't', "
            f"got none of them among the columns {available}"
        )
    return None, None, None, ""


def _given_dt_notice(source, name, t_si, dt) -> str:
    """What the time column said, for the notice that a given dt is used instead."""
    try:
        tb = analyse_time(t_si, "", name)
    except PiezoValueError as exc:
        said = f"not usable: {exc}"
    else:
        said = f"{tb.describe()}, {tb.step / dt - 1.0:+.3g} relative to dt"
    return f"{_where(source)}dt = {dt:.6g} s given: used instead of the time column {name!r} ({said})"


def _time_base(raw: RawFile, name, values, unit, dt, tolerance):
    """``(dt, t0, n_samples or None, notices)`` from a time vector, the file's header or the caller's dt [s]."""
    where = _where(raw.source)
    file_dt = raw.header.get("dt") if raw.own else None
    file_t0 = raw.header.get("t0") if raw.own else None
    if values is not None:
        t = np.asarray(values, dtype=np.float64).ravel()
        factor, base = lookup(unit or "s")
        if base != "s":
            raise PiezoValueError(f"{where}time column {name!r}: expected a unit of time, got {unit!r}")
        t_si = t * factor
        if dt is not None:
            t0 = float(t_si[0]) if np.isfinite(t_si[0]) else 0.0
            return dt, t0, t.size, (_given_dt_notice(raw.source, name, t_si, dt),)
        tb = uniform_time_base(t_si, tolerance, where, name)
        # a piezohybrid file stores its dt exactly; its time column agrees with it
        exact = file_dt is not None and abs(file_dt - tb.step) <= tolerance * file_dt
        return (float(file_dt) if exact else tb.dt), tb.t0, t.size, ()
    if file_dt is not None:
        t0 = 0.0 if file_t0 is None else float(file_t0)
        if dt is not None:
            note = () if dt == file_dt else (
                f"{where}dt = {dt:.6g} s given: used instead of the file's sampling interval {file_dt:.6g} s",)
            return dt, t0, None, note
        return float(file_dt), t0, None, ()
    return dt, 0.0, None, ()


def _collect_columns(source, raw: dict, keys: list[str], n_ref, ref: str | None) -> dict:
    """Selected columns as float64 vectors, checked for equal length and finite samples."""
    where = _where(source)
    cols = {}
    for k in keys:
        v = np.asarray(raw[k], dtype=np.float64)
        if v.ndim > 1:
            raise PiezoValueError(f"{where}column {k!r}: expected a 1-D column, got shape {v.shape} "
                                  "(a trace with a member axis: read it with Trace.load)")
        if v.size == 0:
            raise PiezoValueError(f"{where}column {k!r}: expected samples, got an empty column")
        if n_ref is None:
            n_ref, ref = v.size, f"column {k!r}"
        elif v.size != n_ref:
            raise PiezoValueError(f"{where}column {k!r}: expected {n_ref} samples (as {ref}), got {v.size}")
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise PiezoValueError(f"{where}column {k!r}: expected finite samples, got {float(v[i])!r} at index {i}")
        cols[k] = v
    return cols


def assemble(raw: RawFile, columns=None, time_column=None, dt=None, units=None, *, si=False,
             time_tolerance=DEFAULT_TIME_TOLERANCE) -> Trace:
    """A :class:`Trace` of a file's content with the reader options (module docstring)."""
    source = raw.source
    available = list(raw.columns)
    if not available:
        raise PiezoValueError(f"{_where(source)}expected at least one signal column, got none")
    unit_of = dict(raw.units)
    unit_of.update(_check_units_option(units, available, source))
    if dt is not None:
        dt = require_positive("dt", dt)
    tolerance = check_tolerance(time_tolerance)
    has_file_dt = raw.own and raw.header.get("dt") is not None
    time_key, t_name, t_values, t_unit = _find_time(raw, unit_of, time_column, dt, has_file_dt)
    dt_final, t0, n_time, notices = _time_base(raw, t_name, t_values, t_unit, dt, tolerance)
    data_names = [a for a in available if a != time_key]
    keys = data_names if columns is None else resolve_many(columns, data_names, source)
    if not keys:
        raise PiezoValueError(
            f"{_where(source)}expected at least one signal besides the time column {time_key!r}, got none"
        )
    cols = _collect_columns(source, raw.columns, keys, n_time, None if n_time is None else f"time column {t_name!r}")
    meta = raw.header.get("metadata") if isinstance(raw.header.get("metadata"), dict) else {}
    trace = Trace(cols, {k: unit_of.get(k, "") for k in keys}, dt_final, source, {**meta, **raw.metadata}, t0,
                  notices=notices)
    return trace.to_si() if si else trace


_RAW_READERS = {".csv": csvfile.read, ".txt": csvfile.read, ".mat": matfile.read,
                ".h5": hdf5file.read, ".hdf5": hdf5file.read, ".hdf": hdf5file.read}


def read_raw(path) -> RawFile:
    """The content of a trace file, by its extension (.csv .txt .mat .h5 .hdf5 .hdf)."""
    suffix = Path(path).suffix.lower() if isinstance(path, (str, Path)) else ""
    if suffix not in _RAW_READERS:
        raise PiezoValueError(f"path: expected one of the extensions {sorted(_RAW_READERS)}, got {str(path)!r}")
    return _RAW_READERS[suffix](path)


def read_csv(path, columns=None, time_column=None, dt=None, units=None, *, si=False, delimiter=None,
             time_tolerance=DEFAULT_TIME_TOLERANCE) -> Trace:
    """Read a CSV trace (module docstring for the options; layout in :mod:`piezohybrid.io.csvfile`).

    Parameters
    ----------
    path : str or os.PathLike
        CSV file with one header row.
    columns : list of str, optional
        Columns to keep, in order.
    time_column : str, optional
        Column holding time [its header unit, default s].
    dt : float, optional
        Sampling interval [s]; used instead of a time column (with a notice).
    units : dict, optional
        Column -> unit, overriding the header.
    si : bool
        Convert every column to SI.
    delimiter : str, optional
        Field separator (default: detected from the header among ``,`` ``;`` tab).
    time_tolerance : float
        Accepted jitter of the time column [fraction of its step], in (0, 0.5); default 0.01.
    """
    return assemble(csvfile.read(path, delimiter), columns, time_column, dt, units, si=si,
                    time_tolerance=time_tolerance)


def read_mat(path, columns=None, time_column=None, dt=None, units=None, *, si=False,
             variable: str | None = None, time_tolerance=DEFAULT_TIME_TOLERANCE) -> Trace:
    """Read a MATLAB .mat trace, v5 (scipy) or v7.3 (h5py) (layouts in :mod:`piezohybrid.io.matfile`).

    Parameters
    ----------
    path : str or os.PathLike
        The .mat file.
    columns, time_column, dt, units, si, time_tolerance
        As :func:`read_csv` (dt [s], time_tolerance [fraction of the step]).
    variable : str, optional
        The MATLAB variable to read (needed when the file holds several struct exports).
    """
    raw = matfile.read(path, variable)
    if time_column is not None:
        raw.time = None
    return assemble(raw, columns, time_column, dt, units, si=si, time_tolerance=time_tolerance)


def read_hdf5(path, columns=None, time_column=None, dt=None, units=None, *, si=False,
              time_tolerance=DEFAULT_TIME_TOLERANCE) -> Trace:
    """Read an HDF5 trace: a piezohybrid file, or any HDF5 file's 1-D numeric datasets.

    Parameters
    ----------
    path : str or os.PathLike
        The HDF5 file.
    columns, time_column, dt, units, si, time_tolerance
        As :func:`read_csv` (dt [s], time_tolerance [fraction of the step]).
    """
    raw = hdf5file.read(path)
    if time_column is not None:
        raw.time = None
        raw.header = {k: v for k, v in raw.header.items() if k != "dt"}
    return assemble(raw, columns, time_column, dt, units, si=si, time_tolerance=time_tolerance)


_READERS = {".csv": read_csv, ".txt": read_csv, ".mat": read_mat,
            ".h5": read_hdf5, ".hdf5": read_hdf5, ".hdf": read_hdf5}


def read_trace(path, **options) -> Trace:
    """Read a trace, choosing the reader from the file extension (.csv .txt .mat .h5 .hdf5 .hdf)."""
    suffix = Path(path).suffix.lower()
    if suffix not in _READERS:
        raise PiezoValueError(f"path: expected one of the extensions {sorted(_READERS)}, got {str(path)!r}")
    return _READERS[suffix](path, **options)


def write_csv(trace: Trace, path, *, time_column: str | None = "time") -> Path:
    """Write ``trace`` as CSV at ``path``: :func:`piezohybrid.io.csvfile.write` (its parameters)."""
    return csvfile.write(path, trace, time_column=time_column)


def write_mat(trace: Trace, path, version: str = "5", *, variable: str = "trace") -> Path:
    """Write ``trace`` as a MATLAB .mat file at ``path``: :func:`piezohybrid.io.matfile.write` (its parameters)."""
    return matfile.write(path, trace, version, variable=variable)


def write_hdf5(trace: Trace, path) -> Path:
    """Write ``trace`` as HDF5 at ``path``: :func:`piezohybrid.io.hdf5file.write` (its parameters)."""
    return hdf5file.write(path, trace)


_WRITERS = {".csv": write_csv, ".mat": write_mat, ".h5": write_hdf5, ".hdf5": write_hdf5}


def write_trace(trace: Trace, path, **options) -> Path:
    """Write a trace, choosing the writer from the file extension (.csv .mat .h5 .hdf5)."""
    suffix = Path(path).suffix.lower()
    if suffix not in _WRITERS:
        raise PiezoValueError(f"path: expected one of the extensions {sorted(_WRITERS)}, got {str(path)!r}")
    return _WRITERS[suffix](trace, path, **options)
