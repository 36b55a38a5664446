"""What a format reader hands on: the columns, units and header of one file, before any type is built.

Every reader (:mod:`~piezohybrid.io.csvfile`, :mod:`~piezohybrid.io.hdf5file`,
:mod:`~piezohybrid.io.matfile`) returns a :class:`RawFile`. The lab-recording readers of
:mod:`piezohybrid.io.traces` turn it into a :class:`~piezohybrid.io.trace.Trace` with their
selection, time-base and unit options; a result type's ``from_csv``/``from_hdf5`` turns a file
of its own format into that type (:meth:`RawFile.own_parts`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError

__all__ = ["RawFile", "check_file", "check_format"]


def check_file(path) -> Path:
    """``path`` as a Path of an existing, non-empty file; else the error that says which."""
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
        raise PiezoTypeError(f"path: expected a str or os.PathLike, got {path!r}")
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: expected an existing file, got no such file")
    if p.stat().st_size == 0:
        raise PiezoValueError(f"{p}: expected data, got an empty file")
    return p


def check_format(got, version, fmt: str, version_max: int, where: str) -> int:
    """``version`` as an int; an error unless ``got`` is the format ``fmt`` and ``version <= version_max``.

    Parameters
    ----------
    got, version
        The ``format`` and ``version`` entries of a file's header (or of a result's dict).
    fmt : str
        The format expected (``"piezohybrid.SimulationResult"``).
    version_max : int
        The newest format version this piezohybrid reads.
    where : str
        What is read, for the message (``"path 'run.csv'"``, ``"data"``).
    """
    if got != fmt:
        raise PiezoValueError(f"{where}: expected a {fmt} file (format {fmt!r}), got format {got!r}")
    try:
        v = int(version)
    except (TypeError, ValueError):
        raise PiezoValueError(f"{where}: expected an integer format version, got {version!r}") from None
    if v > version_max:
        raise PiezoValueError(
            f"{where}: expected format version <= {version_max} (this piezohybrid), got {v}; upgrade piezohybrid"
        )
    return v


@dataclass
class RawFile:
    """One file's content.

    Attributes
    ----------
    source : str
        The file name (for messages and ``Trace.source``).
    columns : dict of str to numpy.ndarray
        Every column in file order, 1-D (a member axis is flattened as ``name@b``; HDF5 keeps 2-D).
    units : dict of str to str
        Column -> unit as the file gives it.
    header : dict
        The piezohybrid header (``format``, ``version``, ``dt``, ``t0``, ``members``, the type's entries);
        empty for a file written by another program.
    metadata : dict
        What a trace read from the file carries as metadata (the file format, the MATLAB layout, ...).
    time_key : str or None
        The column that holds the time of a piezohybrid file (``"time"``), or None.
    time : numpy.ndarray or None
        Time [s] that is not one of the columns (a MATLAB struct's ``X.Data``, an HDF5 ``/time``).
    time_name, time_unit : str
        Name and unit of ``time``.
    """

    source: str
    columns: dict
    units: dict
    header: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    time_key: str | None = None
    time: np.ndarray | None = None
    time_name: str = "time"
    time_unit: str = "s"

    @property
    def own(self) -> bool:
        """True for a file that a piezohybrid writer wrote (it has a header with a format)."""
        return isinstance(self.header.get("format"), str) and self.header["format"].startswith("piezohybrid.")

    def require_format(self, fmt: str, version_max: int, where: str) -> int:
        """The file's format version; an error unless the file is of format ``fmt``, version <= ``version_max``."""
        return check_format(self.header.get("format"), self.header.get("version"), fmt, version_max, where)

    def own_parts(self, where: str, separator: str):
        """``(time or None, signals, units, member_axis)`` of a piezohybrid file: the time column taken out,
        member columns ``name@b`` stacked into ``(members, samples)`` arrays when the header has ``members``."""
        cols = dict(self.columns)
        units = dict(self.units)
        time = self.time
        if self.time_key is not None:
            if self.time_key not in cols:
                raise PiezoValueError(f"{where}: expected a time column {self.time_key!r}, got the columns {list(cols)}")
            time = cols.pop(self.time_key)
            units.pop(self.time_key, None)
        members = self.header.get("members")
        if members is None:
            return time, cols, units, False
        b_count = int(members)
        signals, sig_units = {}, {}
        for name, values in cols.items():
            values = np.asarray(values)
            if values.ndim == 2:
                signals[name], sig_units[name] = values, units.get(name, "")
                continue
            base, sep, index = name.rpartition(separator)
            if not sep or not index.isdigit():
                raise PiezoValueError(f"{where}: expected member columns 'name{separator}b', got {name!r}")
            signals.setdefault(base, {})[int(index)] = values
            sig_units[base] = units.get(name, "")
        out = {}
        for base, parts in signals.items():
            if isinstance(parts, np.ndarray):
                out[base] = parts
                continue
            if sorted(parts) != list(range(b_count)):
                raise PiezoValueError(
                    f"{where}: expected the columns {base}{separator}0 .. {base}{separator}{b_count - 1}, "
                    f"got members {sorted(parts)}"
                )
            out[base] = np.stack([parts[b] for b in range(b_count)])
        return time, out, sig_units, True
