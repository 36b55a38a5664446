"""The one time-series type of piezohybrid: :class:`Trace`.

A trace is a uniform time base (``time`` [s], or ``dt`` [s] and ``t0`` [s]) and named float64
signals with units, in the spirit of python-control's ``TimeResponseData``. Signals are 1-D
``(samples,)``, or with a leading member axis ``(members, samples)`` when the trace holds
many runs on one time base (``member_axis=True``; a batch of simulations). A trace plots
itself (one axis per unit) and reads and writes CSV, HDF5 and MATLAB .mat through the one
reader and writer of each format (:mod:`piezohybrid.io.csvfile`, :mod:`~piezohybrid.io.hdf5file`,
:mod:`~piezohybrid.io.matfile`).

The simulation results (``engine.result.SimulationResult``: trace + events + parameters, and
``BatchResult``: trace with a member axis + event counts) are subclasses. A subclass states
its own invariants by class attributes: strict signal names, read-only arrays, whether NaN is
allowed, whether every signal needs a unit.

File layout (format version 2), the same for every type, ``format`` naming the type
(``"piezohybrid.Trace"``, ``"piezohybrid.SimulationResult"``, ``"piezohybrid.BatchResult"``):

* CSV: leading lines ``# key: <JSON>`` (``format``, ``version``, ``dt``, ``t0``, ``members`` with
  a member axis, then the type's entries: ``metadata`` of a trace, ``params`` and ``events`` of a
  simulation result); a header row ``time [s],name [unit],...`` (``name`` alone when
  dimensionless); every number with 17 significant digits (exact round trip). With a member
  axis the columns are ``name@b`` for member b.
* HDF5: root attributes ``format``, ``version``, ``dt``, ``t0``, ``names`` (JSON list), ``members``
  and the type's entries as JSON text; dataset ``/time`` [s]; one dataset per signal in group
  ``/signals`` (``(samples,)`` or ``(members, samples)``) with attributes ``name`` and ``unit``.
* MATLAB: the ControlDesk capture layout (``S.X.Data`` time, ``S.Y(i).Name``, ``.Data``, ``.Unit``)
  and ``S.Metadata``, a JSON text holding the trace's metadata and, under ``"piezohybrid"``, the
  header entries above.

Files of format version 1 (the earlier ``SimulationResult`` and ``io.traces.Trace`` layouts) are
read by the same readers.
"""
from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_positive, require_signal
from piezohybrid.io import units as _units

__all__ = ["FORMAT_VERSION", "MEMBER_SEPARATOR", "SignalNotFoundError", "Trace", "DISPLAY_SCALE"]

FORMAT_PREFIX = "piezohybrid."
#: Version of the file layouts written now (1: the layouts before the time-series types merged).
FORMAT_VERSION = 2
#: Separator of a member's column name in CSV and MAT files: ``x_sensor@3`` is member 3 of ``x_sensor``.
MEMBER_SEPARATOR = "@"

#: A ``scale`` for :meth:`Trace.plot` that shows metres in um, charge in uC and current in mA.
DISPLAY_SCALE = {"m": (1e6, "um"), "C": (1e6, "uC"), "A": (1e3, "mA")}

_UNIFORM_RTOL = 1e-9
_FORBIDDEN_NAME_CHARS = frozenset(',[]/"\n\r\t')
_FORBIDDEN_UNIT_CHARS = frozenset(',[]"\n\r\t')


class SignalNotFoundError(PiezoValueError, KeyError):
    """A signal name that is not in the trace (a ValueError and a KeyError)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


# --------------------------------------------------------------------------- JSON helpers

def _path_str(path: tuple) -> str:
    return "".join(f"[{p!r}]" for p in path)


def jsonable(value: Any, field: str, path: tuple = ()) -> Any:
    """Return ``value`` as plain JSON types; raise naming the offending entry (``field['a'][1]``)."""
    where = f"{field}{_path_str(path)}"
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if not math.isfinite(v):
            raise PiezoValueError(f"{where}: expected a finite number (JSON has no NaN or inf; use None), got {v!r}")
        return v
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist(), field, path)
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise PiezoTypeError(f"{where}: expected str keys, got the key {key!r}")
            out[key] = jsonable(item, field, path + (key,))
        return out
    if isinstance(value, (list, tuple)):
        return [jsonable(item, field, path + (i,)) for i, item in enumerate(value)]
    raise PiezoTypeError(
        f"{where}: expected a JSON-serialisable value (None, bool, number, str, list, dict), "
        f"got {type(value).__name__}"
    )


def dumps(value: Any) -> str:
    """Compact, one-line, strict JSON (floats by repr, so they round-trip exactly)."""
    return json.dumps(value, allow_nan=False, separators=(",", ":"))


# --------------------------------------------------------------------------- name resolution

def _where(source) -> str:
    return f"{source}: " if source else ""


def short_name(name: str) -> str:
    """Last path component of a ControlDesk/Simulink signal path, without quotes."""
    last = re.split(r"[/\\]", name)[-1]
    return last.strip().strip('"').strip()


def resolve(name, available: list[str], source, what: str) -> str:
    """``name`` itself, or the one available name whose last path component it is; else an error."""
    if not isinstance(name, str):
        raise PiezoTypeError(f"{_where(source)}{what}: expected a column name (str), got {name!r}")
    if name in available:
        return name
    matches = [a for a in available if short_name(a) == name]
    if len(matches) == 1:
        return matches[0]
    if len(matches) > 1:
        raise PiezoValueError(f"{_where(source)}{what} {name!r}: expected a unique name, got several matches {matches}")
    raise SignalNotFoundError(
        f"{_where(source)}{what} {name!r}: expected one of the available columns {available}, got no such column"
    )


def resolve_many(names, available: list[str], source) -> list[str]:
    """Every name of ``names`` resolved (:func:`resolve`), each once, at least one."""
    if isinstance(names, str) or not hasattr(names, "__iter__"):
        raise PiezoTypeError(f"{_where(source)}columns: expected a list of names, got {names!r}")
    keys = [resolve(n, available, source, "column") for n in names]
    if not keys:
        raise PiezoValueError(f"{_where(source)}columns: expected at least one name, got an empty list")
    dup = [k for i, k in enumerate(keys) if k in keys[:i]]
    if dup:
        raise PiezoValueError(f"{_where(source)}columns: expected each column once, got {dup[0]!r} twice")
    return keys


# --------------------------------------------------------------------------- validation

def validate_time(time, dt, min_samples: int = 2) -> tuple[np.ndarray, float | None]:
    """``(time, dt)`` after checking that ``time`` [s] is uniform within 1e-9 of ``dt`` (plus float resolution).

    ``dt`` None is derived, ``(t[-1] - t[0]) / (n - 1)``; a given ``dt`` [s] is checked and kept
    exactly. With a single sample (``min_samples=1``) ``dt`` stays as given (None if not given).
    """
    t = require_signal("time", time, min_length=min_samples)
    n = t.size
    if n < 2:
        return t, (None if dt is None else require_positive("dt", dt))
    steps = np.diff(t)
    if (steps <= 0).any():
        i = int(np.argmax(steps <= 0))
        raise PiezoValueError(
            f"time: expected strictly increasing samples, got time[{i + 1}] = {t[i + 1]!r} "
            f"<= time[{i}] = {t[i]!r}"
        )
    dt_fit = (t[-1] - t[0]) / (n - 1)
    if dt is None:
        dt = dt_fit
    else:
        dt = require_finite("dt", dt)
        if abs(dt - dt_fit) > _UNIFORM_RTOL * abs(dt):
            raise PiezoValueError(
                f"dt: expected the sampling interval of time, {dt_fit!r} s (within {_UNIFORM_RTOL:g} relative), "
                f"got {dt!r}"
            )
    tol = _UNIFORM_RTOL * dt + 4.0 * np.finfo(np.float64).eps * max(abs(t[0]), abs(t[-1]))
    deviation = np.abs(steps - dt)
    i = int(np.argmax(deviation))
    if deviation[i] > tol:
        raise PiezoValueError(
            f"time: expected uniform sampling (every interval within {_UNIFORM_RTOL:g} relative of "
            f"dt = {dt!r} s), got the interval time[{i + 1}] - time[{i}] = {steps[i]!r} s"
        )
    return t, float(dt)


def _validate_unit_text(field: str, unit) -> str:
    if not isinstance(unit, str):
        raise PiezoTypeError(f"{field}: expected a unit string such as 'V' or 'm' ('' if dimensionless), got {unit!r}")
    bad = sorted(set(unit) & _FORBIDDEN_UNIT_CHARS)
    if bad or unit != unit.strip():
        raise PiezoValueError(
            f"{field}: expected a unit without surrounding spaces and without any of "
            f"{''.join(sorted(_FORBIDDEN_UNIT_CHARS))!r}, got {unit!r}"
        )
    return unit


def _validate_scale(scale) -> dict[str, tuple[float, str]]:
    if scale is None:
        return {}
    if isinstance(scale, str):
        if scale != "display":
            raise PiezoValueError(f"scale: expected None, 'display' or a dict unit -> (factor, label), got {scale!r}")
        scale = DISPLAY_SCALE
    if not isinstance(scale, Mapping):
        raise PiezoTypeError(f"scale: expected a dict unit -> (factor, label), got {type(scale).__name__}")
    out = {}
    for unit, entry in scale.items():
        if not (isinstance(entry, (tuple, list)) and len(entry) == 2 and isinstance(entry[1], str)):
            raise PiezoTypeError(f"scale[{unit!r}]: expected a pair (factor, label), got {entry!r}")
        factor = require_finite(f"scale[{unit!r}] factor", entry[0])
        if factor == 0.0:
            raise PiezoValueError(f"scale[{unit!r}] factor: expected a non-zero number, got 0.0")
        out[unit] = (factor, entry[1])
    return out


# --------------------------------------------------------------------------- the trace

class Trace:
    """Named signals with units on a uniform time base, optionally for many members.

    Parameters
    ----------
    signals : dict of str to array_like
        Signal name -> samples [in ``units[name]``]: 1-D, all of one length, or with
        ``member_axis=True`` 2-D ``(members, samples)``, all of one shape.
    units : dict of str to str, optional
        Signal name -> unit (``"V"``, ``"mV"``, ``"m"``, ``""`` if dimensionless or unknown);
        missing names get ``""``.
    dt : float, optional
        Sampling interval [s]. Required without ``time``; with ``time`` it must match it
        within 1e-9 relative and is kept exactly.
    source : str, optional
        Name of the file the trace was read from.
    metadata : dict, optional
        Free information; JSON-safe values are kept by every file format.
    t0 : float
        Time of the first sample [s] (without ``time``).
    time : array_like, optional
        Sample times [s]: 1-D, finite, strictly increasing and uniform (every interval
        within 1e-9 of ``dt``, plus the resolution of the stored times). Kept as given.
    member_axis : bool
        The signals have a leading member axis.
    copy : bool
        Copy the arrays (default); with False, float64 arrays are used as they are.
    notices : sequence of str
        What a reader wants the user to know (a given ``dt`` used instead of a time column);
        not written to files.
    """

    #: type name in files ("piezohybrid." + this)
    kind = "Trace"
    _container = "columns"
    _allow_empty = False  # a trace with no signals (only a time base): a batch that records events only
    _strict_names = False
    _read_only = False
    _allow_nonfinite = False
    _units_required = False
    _min_samples = 1

    def __init__(self, signals, units=None, dt=None, source=None, metadata=None, t0=0.0, *, time=None,
                 member_axis: bool = False, copy: bool = True, notices=()):
        where = _where(source)
        self._source = None if source is None else str(source)
        self._member_axis = bool(member_axis)
        if time is not None:
            t, dt_v = validate_time(time, dt, self._min_samples)
            if copy and isinstance(time, np.ndarray) and np.shares_memory(t, time):
                t = t.copy()
            t = t.view()
            t.flags.writeable = False
            self._time, self._dt, self._t0 = t, dt_v, float(t[0])
            n_ref, ref_text = t.size, "the length of time"
        else:
            self._dt = require_positive("dt", dt)
            t0 = float(t0) if isinstance(t0, (int, float, np.integer, np.floating)) else t0
            if not isinstance(t0, float) or not math.isfinite(t0):
                raise PiezoValueError(f"{where}t0: expected a finite start time [s], got {t0!r}")
            self._time, self._t0 = None, t0
            n_ref, ref_text = None, None
        self._signals = self._validate_signals(signals, n_ref, ref_text, copy, where)
        self._units = self._validate_units(units, where)
        if metadata is None:
            metadata = {}
        if not isinstance(metadata, dict):
            raise PiezoTypeError(f"{where}metadata: expected a dict, got {type(metadata).__name__}")
        self.metadata = dict(metadata)
        if isinstance(notices, str):
            notices = (notices,)
        self._notices = tuple(str(n) for n in notices)

    # ----------------------------------------------------------------- validation
    def _label(self, name: str) -> str:
        return f"column {name!r}" if self._container == "columns" else f"{self._container}[{name!r}]"

    def _check_name(self, name, where: str) -> str:
        c = self._container
        if not isinstance(name, str) or not name:
            if self._strict_names and isinstance(name, str):
                raise PiezoValueError(f"{where}{c}: expected a non-empty name, got {name!r}")
            raise PiezoTypeError(f"{where}{c}: expected non-empty str names, got {name!r}")
        if self._strict_names:
            bad = sorted(set(name) & _FORBIDDEN_NAME_CHARS)
            if name != name.strip() or bad or name in (".", ".."):
                raise PiezoValueError(
                    f"{where}{c}: expected a non-empty name without surrounding spaces and without any of "
                    f"{''.join(sorted(_FORBIDDEN_NAME_CHARS))!r}, got {name!r}"
                )
            if name == "time":
                raise PiezoValueError(f"{where}{c}: expected names other than 'time' (the time base is separate), "
                                      "got 'time'")
        return name

    def _validate_signals(self, signals, n_ref, ref_text, copy, where) -> dict[str, np.ndarray]:
        c = self._container
        if not isinstance(signals, Mapping):
            raise PiezoTypeError(f"{where}{c}: expected a dict of name -> 1-D array, got {type(signals).__name__}")
        if not signals and not self._allow_empty:
            raise PiezoValueError(f"{where}{c}: expected a non-empty dict of name -> 1-D array, got an empty one")
        ndim = 2 if self._member_axis else 1
        out: dict[str, np.ndarray] = {}
        shape_ref = None
        for name, value in signals.items():
            self._check_name(name, where)
            label = self._label(name)
            try:
                arr = np.array(value, dtype=np.float64, copy=True if copy else None)
            except (TypeError, ValueError):
                raise PiezoTypeError(f"{where}{label}: expected a 1-D array of numbers, got {type(value).__name__}") \
                    from None
            if arr.ndim != ndim:
                want = "a 2-D array (members, samples)" if self._member_axis else \
                    "a 1-D array (member_axis=True for (members, samples))"
                raise PiezoTypeError(f"{where}{label}: expected {want}, got shape {arr.shape}")
            n = arr.shape[-1]
            if n == 0:
                raise PiezoValueError(f"{where}{label}: expected at least one sample, got none")
            if n_ref is None:
                n_ref, ref_text = n, f"as {label}"
            if n != n_ref:
                raise PiezoValueError(f"{where}{label}: expected {n_ref} samples ({ref_text}), got {n}")
            if shape_ref is None:
                shape_ref, first = arr.shape, label
            elif arr.shape != shape_ref:
                raise PiezoValueError(f"{where}{label}: expected the shape {shape_ref} (as {first}), got {arr.shape}")
            if not self._allow_nonfinite:
                bad = ~np.isfinite(arr)
                if bad.any():
                    i = int(np.argmax(bad.ravel()))
                    idx = np.unravel_index(i, arr.shape)
                    at = f"index {idx[-1]}" + (f" of member {idx[0]}" if self._member_axis else "")
                    raise PiezoValueError(f"{where}{label}: expected finite samples, got {float(arr.flat[i])!r} at {at}")
            if self._read_only:
                arr = arr.view()
                arr.flags.writeable = False
            out[name] = arr
        return out

    def _validate_units(self, units, where) -> dict[str, str]:
        names = tuple(self._signals)
        if units is None:
            if self._units_required:
                raise PiezoTypeError(f"{where}units: expected a dict name -> unit string, got None")
            units = {}
        if not isinstance(units, Mapping):
            raise PiezoTypeError(f"{where}units: expected a dict name -> unit string, got {type(units).__name__}")
        if self._units_required:
            missing = [name for name in names if name not in units]
            if missing:
                raise PiezoValueError(f"{where}units: expected a unit for every signal, got none for {missing}")
            extra = sorted(str(k) for k in units if k not in names and not (k == "time" and units[k] == "s"))
            if extra:
                raise PiezoValueError(f"{where}units: expected only the signal names {list(names)}, got units for {extra}")
            return {name: _validate_unit_text(f"{where}units[{name!r}]", units[name]) for name in names}
        for name, unit in units.items():
            if name not in self._signals:
                raise PiezoValueError(
                    f"{where}units: expected units of existing columns {list(names)}, got one for {name!r}"
                )
            if not isinstance(unit, str):
                raise PiezoTypeError(f"{where}units[{name!r}]: expected a str, got {unit!r}")
        return {name: units.get(name, "").strip() for name in names}

    # ----------------------------------------------------------------- access
    @property
    def names(self) -> list[str]:
        """Signal names in order (the time base is not included)."""
        return list(self._signals)

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """Name -> signal array (a new dict; the arrays are shared)."""
        return dict(self._signals)

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The signals (the name of :attr:`signals` for a recording's columns)."""
        return dict(self._signals)

    @property
    def units(self) -> dict[str, str]:
        """Name -> unit string (a copy)."""
        return dict(self._units)

    @property
    def dt(self) -> float | None:
        """Sampling interval [s] (None only for a single sample given without it)."""
        return self._dt

    @property
    def t0(self) -> float:
        """Time of the first sample [s]."""
        return self._t0

    @property
    def source(self) -> str | None:
        """Name of the file the trace was read from, if any."""
        return self._source

    @property
    def notices(self) -> tuple[str, ...]:
        """What the reader wants the user to know (e.g. a given dt used instead of the time column)."""
        return self._notices

    @property
    def member_axis(self) -> bool:
        """True if the signals have a leading member axis."""
        return self._member_axis

    @property
    def n_members(self) -> int | None:
        """Number of members (None without a member axis)."""
        if not self._member_axis:
            return None
        if not self._signals:  # only with _allow_empty; the subclass knows its members
            return self._empty_members()
        return int(next(iter(self._signals.values())).shape[0])

    @property
    def n_samples(self) -> int:
        """Number of samples (per member)."""
        if not self._signals:  # only with _allow_empty, which needs a time base
            return int(self._time.shape[0])
        return int(next(iter(self._signals.values())).shape[-1])

    @property
    def duration(self) -> float:
        """``n_samples * dt`` [s]: the span that the zero-order-held samples cover."""
        return self.n_samples * self._dt if self._dt is not None else 0.0

    @property
    def time(self) -> np.ndarray:
        """Sample times [s] (read-only): as given, or ``t0 + k dt``."""
        if self._time is None:
            t = self._t0 + self._dt * np.arange(self.n_samples)
            t.flags.writeable = False
            self._time = t
        return self._time

    def __len__(self) -> int:
        return self.n_samples

    def __contains__(self, name) -> bool:
        return name in self._signals or name == "time"

    def __getitem__(self, name: str) -> np.ndarray:
        """The signal ``name`` (or the one whose last path component it is); ``"time"`` the time base."""
        if isinstance(name, str) and name in self._signals:
            return self._signals[name]
        if name == "time":
            return self.time
        return self._signals[self._resolve(name)]

    def _resolve(self, name) -> str:
        try:
            return resolve(name, list(self._signals), self._source, self._label_word())
        except SignalNotFoundError as exc:
            raise SignalNotFoundError(f"{exc} (or 'time' for the time base)") from None

    def _label_word(self) -> str:
        return "column" if self._container == "columns" else "signal"

    def unit(self, name: str) -> str:
        """Unit of signal ``name``."""
        if name == "time" and name not in self._signals:
            return "s"
        return self._units[self._resolve(name)]

    def __repr__(self) -> str:
        members = f", members={self.n_members}" if self._member_axis else ""
        return f"{type(self).__name__}(n_samples={self.n_samples}, dt={self._dt!r}{members}, names={self.names!r})"

    # ----------------------------------------------------------------- derived traces
    def _replace(self, signals, units, **changes) -> "Trace":
        """A plain :class:`Trace` on this time base with other signals (subclass state is not carried)."""
        kwargs = dict(source=self._source, metadata=self.metadata, member_axis=self._member_axis,
                      notices=self._notices)
        kwargs.update(changes)
        if self._time is not None:
            return Trace(signals, units, self._dt, time=self._time, **kwargs)
        return Trace(signals, units, self._dt, t0=self._t0, **kwargs)

    def select(self, names) -> "Trace":
        """A trace with only ``names`` (in that order)."""
        keys = resolve_many(names, list(self._signals), self._source)
        return self._replace({k: self._signals[k] for k in keys}, {k: self._units[k] for k in keys})

    def to_si(self) -> "Trace":
        """A trace with every signal converted to SI (:func:`piezohybrid.io.units.to_si`)."""
        cols, units = {}, {}
        for name, values in self._signals.items():
            try:
                factor, si = _units.lookup(self._units[name])
            except PiezoValueError as exc:
                raise PiezoValueError(f"{_where(self._source)}{self._label(name)}: {exc}") from None
            cols[name], units[name] = values * factor, si
        return self._replace(cols, units)

    def member(self, b: int) -> "Trace":
        """Member ``b`` as a trace without a member axis."""
        if not self._member_axis:
            raise PiezoValueError("member: expected a trace with a member axis, got one without")
        n = self.n_members
        if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not -n <= b < n:
            raise PiezoValueError(f"member: expected an index in [0, {n}), got {b!r}")
        return self._replace({k: v[b] for k, v in self._signals.items()}, self._units, member_axis=False)

    @classmethod
    def from_result(cls, result, columns=None) -> "Trace":
        """A plain trace of a simulation result (its ``params`` go to ``metadata["params"]``).

        Signals holding NaN or inf are refused.

        Parameters
        ----------
        result : SimulationResult
            Any object with ``signals``, ``units``, ``dt``, ``time`` and ``params``.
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
        keys = list(signals) if columns is None else resolve_many(columns, list(signals), None)
        return Trace({k: signals[k] for k in keys}, {k: units.get(k, "") for k in keys}, dt,
                     None, {"format": "simulation", "params": params}, t0)

    # ----------------------------------------------------------------- summary and plot
    def summary(self) -> str:
        """A few lines: time base, each signal's range and unit."""
        t = self.time
        dt = "unknown" if self._dt is None else f"{self._dt:.6g} s"
        members = f" x {self.n_members} members" if self._member_axis else ""
        lines = [f"{type(self).__name__}: {self.n_samples} samples{members}, dt = {dt}, "
                 f"t = {t[0]:.6g} .. {t[-1]:.6g} s (duration {self.duration:.6g} s)"]
        for name, arr in self._signals.items():
            finite = np.isfinite(arr)
            unit = self._units[name]
            if finite.any():
                text = f"  {name} [{unit}]: min {arr[finite].min():.6g}, max {arr[finite].max():.6g}"
            else:
                text = f"  {name} [{unit}]: no finite samples"
            bad = int(arr.size - finite.sum())
            if bad:
                text += f", {bad} non-finite samples"
            lines.append(text)
        lines.extend(self._summary_extra())
        return "\n".join(lines)

    def _summary_extra(self) -> list[str]:
        return []

    def _select(self, names) -> list[str]:
        if names is None:
            return list(self._signals)
        if isinstance(names, str):
            names = [names]
        if not isinstance(names, Sequence) or not names:
            raise PiezoValueError(f"names: expected a signal name or a non-empty list of them, got {names!r}")
        for name in names:
            if name not in self._signals:
                raise PiezoValueError(f"names: expected signals among {list(self._signals)}, got {name!r}")
        return list(dict.fromkeys(names))

    def plot(self, names=None, ax=None, scale=None, members=None):
        """Plot signals against time, one axis per unit (and the type's marks, e.g. events).

        Uses the object API (``matplotlib.figure.Figure``), never pyplot's global state, so it
        is safe in scripts, servers and tests with any backend.

        Parameters
        ----------
        names : str or sequence of str, optional
            Signals to plot; default all, grouped by unit in order of appearance.
        ax : matplotlib.axes.Axes or sequence of Axes, optional
            Axes to draw on, one per unit group; default a new Figure.
        scale : dict or "display", optional
            Unit -> ``(factor, label)`` applied for display, e.g. ``{"m": (1e6, "um")}``;
            ``"display"`` uses :data:`DISPLAY_SCALE`.
        members : int or sequence of int, optional
            With a member axis: the members to draw (default all), one line each, in the
            signal's colour; the legend names the signal once.

        Returns
        -------
        matplotlib.figure.Figure
            The figure holding the axes.
        """
        from matplotlib.axes import Axes
        from matplotlib.figure import Figure

        selected = self._select(names)
        factors = _validate_scale(scale)
        rows = self._members_to_plot(members)
        groups: dict[str, list[str]] = {}
        for name in selected:
            groups.setdefault(self._units[name], []).append(name)
        if ax is None:
            fig = Figure(figsize=(8.0, 0.6 + 2.2 * len(groups)), layout="constrained")
            axes = list(fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0])
        else:
            if isinstance(ax, Axes):
                axes = [ax]
            elif isinstance(ax, (Sequence, np.ndarray)):
                axes = list(np.ravel(np.asarray(ax, dtype=object)))
            else:
                axes = None
            if not axes or not all(isinstance(a, Axes) for a in axes):
                raise PiezoTypeError(f"ax: expected a matplotlib Axes or a sequence of Axes, got {type(ax).__name__}")
            if len(axes) != len(groups):
                raise PiezoValueError(
                    f"ax: expected {len(groups)} axes (one per unit group {list(groups)}), got {len(axes)}"
                )
            fig = axes[0].figure
        t = self.time
        signal_axis = {}
        for axis, (unit, group) in zip(axes, groups.items()):
            factor, label = factors.get(unit, (1.0, unit))
            for name in group:
                values = self._signals[name]
                if rows is None:
                    axis.plot(t, values * factor, label=name, linewidth=1.0)
                else:
                    line = None
                    for j, b in enumerate(rows):
                        kw = {"color": line.get_color()} if line is not None else {}
                        (drawn,) = axis.plot(t, values[b] * factor, linewidth=0.8, alpha=0.7,
                                             label=f"{name} ({len(rows)} members)" if j == 0 else "_nolegend_", **kw)
                        line = line or drawn
                signal_axis[name] = (axis, factor)
            axis.set_ylabel(f"[{label}]" if label else "(dimensionless)")
            axis.grid(True, alpha=0.3)
            axis.legend(loc="upper right", fontsize="small")
        axes[-1].set_xlabel("time [s]")
        self._mark(axes, signal_axis)
        return fig

    def _members_to_plot(self, members):
        if not self._member_axis:
            if members is not None:
                raise PiezoValueError(f"members: expected None for a trace without a member axis, got {members!r}")
            return None
        n = self.n_members
        if members is None:
            return list(range(n))
        picked = [members] if isinstance(members, (int, np.integer)) else list(members)
        for b in picked:
            if isinstance(b, bool) or not isinstance(b, (int, np.integer)) or not 0 <= b < n:
                raise PiezoValueError(f"members: expected member indices in [0, {n}), got {b!r}")
        if not picked:
            raise PiezoValueError("members: expected at least one member index, got none")
        return picked

    def _mark(self, axes, signal_axis) -> None:
        """Draw the type's marks on the axes (events of a simulation result); nothing here."""

    # ----------------------------------------------------------------- files
    def _file_entries(self) -> dict:
        """The type's own JSON-safe header entries of a file (besides format, version, dt, t0, members)."""
        try:
            return {"metadata": jsonable(self.metadata, "metadata")}
        except (PiezoTypeError, PiezoValueError) as exc:
            raise PiezoValueError(f"trace.metadata: expected JSON-safe values, got an error: {exc}") from None

    def file_header(self) -> dict:
        """Every header entry a file of this trace holds (format, version, dt, t0, members, the type's)."""
        head = {"format": FORMAT_PREFIX + self.kind, "version": FORMAT_VERSION, "dt": self._dt,
                "t0": float(self.time[0])}
        if self._member_axis:
            head["members"] = self.n_members
        head.update(self._file_entries())
        return head

    def flat_columns(self) -> tuple[list[str], list[str], list[np.ndarray]]:
        """``(names, units, 1-D arrays)`` of the signals, one per member (``name@b``) with a member axis."""
        names, units, arrays = [], [], []
        for name, values in self._signals.items():
            if self._member_axis:
                for b in range(values.shape[0]):
                    names.append(f"{name}{MEMBER_SEPARATOR}{b}")
                    units.append(self._units[name])
                    arrays.append(values[b])
            else:
                names.append(name)
                units.append(self._units[name])
                arrays.append(values)
        return names, units, arrays

    def to_csv(self, path, *, time_column: str | None = "time"):
        """Write a CSV file atomically (layout in the module docstring).

        Parameters
        ----------
        path : str or os.PathLike
            Target file; parent directories are created.
        time_column : str or None
            Name of the time column written first [s]; None writes no time column.
        """
        from piezohybrid.io import csvfile
        return csvfile.write(path, self, time_column=time_column)

    def to_hdf5(self, path):
        """Write an HDF5 file atomically (layout in the module docstring).

        Parameters
        ----------
        path : str or os.PathLike
            Target file; parent directories are created.
        """
        from piezohybrid.io import hdf5file
        return hdf5file.write(path, self)

    def to_mat(self, path, version: str = "5", *, variable: str = "trace"):
        """Write a MATLAB .mat file (ControlDesk layout), v5 or v7.3, atomically.

        Parameters
        ----------
        path : str or os.PathLike
            Target file.
        version : {"5", "7.3"}
            MAT-file version.
        variable : str
            MATLAB variable name of the struct.
        """
        from piezohybrid.io import matfile
        return matfile.write(path, self, version=version, variable=variable)

    def write(self, path, **options):
        """Write by the file extension: .csv, .h5/.hdf5, .mat."""
        from piezohybrid.io.traces import write_trace
        return write_trace(self, path, **options)

    @classmethod
    def file_format(cls) -> str:
        """The ``format`` entry of this type's files (``"piezohybrid.Trace"``)."""
        return FORMAT_PREFIX + cls.kind

    @classmethod
    def from_raw(cls, raw, where: str | None = None) -> "Trace":
        """This type from a file of its own format (``raw``: a :class:`piezohybrid.io.raw.RawFile`)."""
        where = where or f"path {raw.source!r}"
        raw.require_format(cls.file_format(), FORMAT_VERSION, where)
        time, signals, units, member_axis = raw.own_parts(where, MEMBER_SEPARATOR)
        return cls._from_parts(raw.header, time, signals, units, member_axis, raw.source, raw.metadata)

    @classmethod
    def _from_parts(cls, header, time, signals, units, member_axis, source, file_metadata) -> "Trace":
        meta = header.get("metadata") if isinstance(header.get("metadata"), dict) else {}
        meta = {**meta, **file_metadata}
        if time is not None and np.size(time) >= 2:
            return cls(signals, units, header.get("dt"), source, meta, time=time, member_axis=member_axis,
                       copy=False)
        t0 = header.get("t0")
        return cls(signals, units, header.get("dt"), source, meta, 0.0 if t0 is None else t0,
                   member_axis=member_axis, copy=False)

    @classmethod
    def _from_any(cls, raw) -> "Trace":
        if cls is Trace and not (raw.own and raw.header.get("format") == cls.file_format()):
            from piezohybrid.io.traces import assemble
            return assemble(raw)
        return cls.from_raw(raw)

    @classmethod
    def load(cls, path) -> "Trace":
        """Read a file of this type's own format by its extension (.csv, .h5/.hdf5/.hdf, .mat).

        A plain :class:`Trace` also reads any other recording, as
        :func:`piezohybrid.io.traces.read_trace` does with its default options.
        """
        from piezohybrid.io.traces import read_raw
        return cls._from_any(read_raw(path))

    @classmethod
    def from_csv(cls, path) -> "Trace":
        """Read the CSV file ``path`` written by :meth:`to_csv` (a plain trace reads any CSV recording)."""
        from piezohybrid.io import csvfile
        return cls._from_any(csvfile.read(path))

    @classmethod
    def from_hdf5(cls, path) -> "Trace":
        """Read the HDF5 file ``path`` written by :meth:`to_hdf5` (a plain trace reads any HDF5 recording)."""
        from piezohybrid.io import hdf5file
        return cls._from_any(hdf5file.read(path))

    @classmethod
    def from_mat(cls, path, variable: str | None = None) -> "Trace":
        """Read the .mat file ``path`` written by :meth:`to_mat` (a plain trace reads any MATLAB recording);
        ``variable`` names the MATLAB variable when the file holds several struct exports."""
        from piezohybrid.io import matfile
        return cls._from_any(matfile.read(path, variable))
