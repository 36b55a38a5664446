"""The one HDF5 reader and writer of piezohybrid, for every trace type (h5py).

Layout (written, format version 2): root attributes ``format`` (``"piezohybrid.<type>"``),
``version``, ``dt`` [s] (absent if unknown), ``t0`` [s], ``members`` (with a member axis),
``names`` (JSON list: the signal order) and the type's entries as JSON text (``metadata``;
``params`` and ``events``; ...); dataset ``/time`` [s] with ``unit = "s"``; one dataset per
signal in group ``/signals``, keyed by the name with ``%`` and ``/`` escaped (``%25``, ``%2F``)
and attributes ``name`` and ``unit``; ``(samples,)`` or ``(members, samples)``.

Read: that layout; the two version-1 layouts (``SimulationResult``: attributes ``format``,
``version``, ``dt``, ``names``, ``params``, ``events``, ``/time``, ``/signals/<name>``; ``Trace``:
attributes ``piezohybrid_format = "trace"``, ``format_version``, ``dt``, ``t0``, ``metadata``,
``column_order``); and any other HDF5 file, whose 1-D numeric datasets are columns named by
their path, with a ``unit`` (or ``units``) attribute if present.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.io.atomic import atomic_path
from piezohybrid.io.raw import RawFile, check_file
from piezohybrid.io.trace import Trace, dumps

__all__ = ["read", "write"]

_SCALARS = ("format", "version", "dt", "t0", "members")
_LEGACY_TRACE_FORMAT = "trace"
_LEGACY_TRACE_VERSION = 1


def _key(name: str) -> str:
    key = name.replace("%", "%25").replace("/", "%2F")
    return "%2E" + key[1:] if key.startswith(".") else key


def attr_text(node, name: str, default: str = "") -> str:
    """An HDF5 attribute as str (h5py may return bytes or arrays of them for fixed-length strings)."""
    v = node.attrs.get(name, default)
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.ndarray):
        return "".join(v.astype(str).ravel()) if v.dtype.kind in "SU" else default
    return str(v)


def write(path, trace: Trace) -> Path:
    """Write ``trace`` (any trace type) as HDF5, atomically; returns the path.

    Parameters
    ----------
    path : str or os.PathLike
        Destination; parent directories are created.
    trace : Trace
        The trace to write.
    """
    if not isinstance(trace, Trace):
        raise PiezoTypeError(f"trace: expected a Trace, got {type(trace).__name__}")
    head = trace.file_header()
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for key, value in head.items():
                if key in _SCALARS:
                    if value is not None:
                        f.attrs[key] = np.float64(value) if key in ("dt", "t0") else value
                else:
                    f.attrs[key] = dumps(value)
            f.attrs["names"] = dumps(trace.names if isinstance(trace.names, list) else list(trace.names))
            f.create_dataset("time", data=trace.time).attrs["unit"] = "s"
            group = f.create_group("signals")
            units = trace.units
            for name, values in trace.signals.items():
                ds = group.create_dataset(_key(name), data=values)
                ds.attrs["name"] = name
                ds.attrs["unit"] = units[name]
    return Path(path)


def _damaged(p: Path, exc) -> PiezoValueError:
    return PiezoValueError(f"{p}: expected a complete piezohybrid trace file, got a damaged one: {exc!r}")


def _read_own(f, p: Path, fmt: str) -> RawFile:
    try:
        header = {"format": fmt, "version": int(f.attrs["version"])}
        for key in ("dt", "t0", "members"):
            if key in f.attrs:
                header[key] = int(f.attrs[key]) if key == "members" else float(f.attrs[key])
        for key in f.attrs:
            if key not in _SCALARS:
                header[key] = json.loads(attr_text(f, key))
        if "signals" not in f:
            raise PiezoValueError(f"path: expected the dataset or group /signals in {str(p)!r}")
        group = f["signals"]
        by_name = {attr_text(group[k], "name", k): k for k in group}
        order = header.get("names") or sorted(by_name)
        columns, units = {}, {}
        for name in order:
            ds = group[by_name[name]]
            columns[name] = np.asarray(ds[()], dtype=np.float64)
            units[name] = attr_text(ds, "unit", "")
        time = np.asarray(f["time"][()], dtype=np.float64) if "time" in f else None
    except (KeyError, ValueError, TypeError) as exc:
        if isinstance(exc, PiezoValueError):
            raise
        raise _damaged(p, exc) from None
    if time is None and "dt" not in header:
        raise PiezoValueError(f"path: expected the dataset or group /time in {str(p)!r}")
    return RawFile(p.name, columns, units, header, {"format": "hdf5"}, time=time)


def _read_legacy_trace(f, p: Path) -> RawFile:
    version = int(f.attrs.get("format_version", -1))
    if version != _LEGACY_TRACE_VERSION:
        raise PiezoValueError(f"{p}: format_version: expected {_LEGACY_TRACE_VERSION}, got {version}")
    try:
        order = json.loads(attr_text(f, "column_order", "[]"))
        meta = json.loads(attr_text(f, "metadata", "{}"))
        header = {"format": Trace.file_format(), "version": 1, "dt": float(f.attrs["dt"]),
                  "t0": float(f.attrs["t0"]), "metadata": meta if isinstance(meta, dict) else {}}
        g = f["signals"]
        columns, units = {}, {}
        for key in order:
            ds = g[key]
            name = attr_text(ds, "name", key)
            columns[name] = np.asarray(ds[()], dtype=np.float64)
            units[name] = attr_text(ds, "unit", "")
    except (KeyError, ValueError, TypeError) as exc:
        raise _damaged(p, exc) from None
    return RawFile(p.name, columns, units, header, {"format": "hdf5"})


def _read_generic(f, p: Path) -> RawFile:
    columns, units = {}, {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and obj.dtype.kind in "iuf":
            a = np.asarray(obj[()])
            if a.size >= 2 and sum(s > 1 for s in a.shape) == 1:
                columns[name] = a.astype(np.float64).ravel()
                units[name] = attr_text(obj, "unit", "") or attr_text(obj, "units", "")

    f.visititems(visit)
    return RawFile(p.name, columns, units, {}, {"format": "hdf5"})


def read(path) -> RawFile:
    """Read an HDF5 file into a :class:`~piezohybrid.io.raw.RawFile` (layouts in the module docstring).

    Parameters
    ----------
    path : str or os.PathLike
        The HDF5 file.
    """
    p = check_file(path)
    if not h5py.is_hdf5(p):
        raise PiezoValueError(f"{p}: expected an HDF5 file, got a file without the HDF5 signature")
    try:
        with h5py.File(p, "r") as f:
            fmt = attr_text(f, "format")
            if fmt.startswith("piezohybrid."):
                return _read_own(f, p, fmt)
            if attr_text(f, "piezohybrid_format") == _LEGACY_TRACE_FORMAT:
                return _read_legacy_trace(f, p)
            return _read_generic(f, p)
    except OSError as exc:
        raise PiezoValueError(f"{p}: expected a readable HDF5 file, could not read it: {exc}") from exc
