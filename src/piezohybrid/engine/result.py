"""The one result type of every piezohybrid simulation.

A :class:`SimulationResult` holds a uniform time base, named signals with their
units, the parameters of the run and the :class:`Event` records of every limit that
was hit (voltage rails, current limits, ADC and DAC clipping, drift warnings), in the
spirit of python-control's ``TimeResponseData``. It plots itself (one axis per unit)
and round-trips exactly through CSV and HDF5; every file is written atomically
(:mod:`piezohybrid.io.atomic`). No pickle.

Conventions
-----------
* ``time`` [s] is 1-D, finite, strictly increasing and uniform: every sample
  interval equals ``dt`` within ``1e-9 * dt`` (plus four ulps of the largest time
  value, the resolution of the stored times themselves). ``dt`` is derived from the
  time base, ``(t[-1] - t[0]) / (n - 1)``, unless it is passed explicitly, in which
  case it is checked against the time base and kept exactly.
* ``duration = n * dt``: the span that ``n`` zero-order-held samples cover, as for
  the generators of :mod:`piezohybrid.engine.signals`.
* Signals are stored as read-only float64 arrays. They may hold NaN or inf (a
  diverged run is still worth looking at); :meth:`SimulationResult.summary` counts
  them and :meth:`SimulationResult.to_dict` writes them as ``null``.
* ``params`` must be JSON-serialisable; numpy scalars and arrays are converted to
  Python numbers and lists, tuples to lists; NaN and inf are refused (use ``None``).
"""
from __future__ import annotations

import copy as _copy
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_int, require_signal
from piezohybrid.io.atomic import atomic_path

__all__ = ["DISPLAY_SCALE", "EVENT_KINDS", "Event", "SimulationResult"]

FORMAT = "piezohybrid.SimulationResult"
FORMAT_VERSION = 1

#: Event kinds the package emits; other non-empty strings are accepted too.
EVENT_KINDS = ("rail", "current_limit", "adc_clip", "dac_clip", "drift_warning")

#: A ``scale`` for :meth:`SimulationResult.plot` that shows metres in um, charge in uC
#: and current in mA (micrometres only at the edges, DESIGN.md).
DISPLAY_SCALE = {"m": (1e6, "um"), "C": (1e6, "uC"), "A": (1e3, "mA")}

_UNIFORM_RTOL = 1e-9
_FORBIDDEN_NAME_CHARS = frozenset(',[]/"\n\r\t')
_FORBIDDEN_UNIT_CHARS = frozenset(',[]"\n\r\t')
_HEADER_COLUMN = re.compile(r"^(?P<name>.+?) \[(?P<unit>[^\[\]]*)\]$")


# --------------------------------------------------------------------------- JSON helpers

def _path_str(path: tuple) -> str:
    return "".join(f"[{p!r}]" for p in path)


def _jsonable(value: Any, field: str, path: tuple = ()) -> Any:
    """Return ``value`` as plain JSON types; raise naming the offending entry."""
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
        return _jsonable(value.tolist(), field, path)
    if isinstance(value, Mapping):
        out = {}
        for key, item in value.items():
            if not isinstance(key, str):
                raise PiezoTypeError(f"{where}: expected str keys, got the key {key!r}")
            out[key] = _jsonable(item, field, path + (key,))
        return out
    if isinstance(value, (list, tuple)):
        return [_jsonable(item, field, path + (i,)) for i, item in enumerate(value)]
    raise PiezoTypeError(
        f"{where}: expected a JSON-serialisable value (None, bool, number, str, list, dict), "
        f"got {type(value).__name__}"
    )


def _dumps(value: Any) -> str:
    """Compact, one-line, strict JSON (floats by repr, so they round-trip exactly)."""
    return json.dumps(value, allow_nan=False, separators=(",", ":"))


def _finite_or_none(arr: np.ndarray) -> list:
    """``arr`` as a list with NaN and inf replaced by None (JSON-safe)."""
    out = arr.tolist()
    if not np.isfinite(arr).all():
        out = [v if math.isfinite(v) else None for v in out]
    return out


# --------------------------------------------------------------------------- Event

@dataclass(frozen=True)
class Event:
    """A limit reached during a run (a clamp, a clip, a warning), never hidden.

    Parameters
    ----------
    kind : str
        What happened: one of :data:`EVENT_KINDS` ("rail", "current_limit",
        "adc_clip", "dac_clip", "drift_warning") or another non-empty string.
    signal : str
        Name of the signal that hit the limit (it need not be stored in the result).
    time_first : float
        Time of the first occurrence [s].
    count : int
        Number of samples at which the limit was active; >= 1.
    extreme : float
        Most extreme value the signal asked for or reached [unit of ``signal``].
    limit : float
        The limit that was applied [unit of ``signal``].
    message : str
        Human-readable explanation.
    """

    kind: str
    signal: str
    time_first: float
    count: int
    extreme: float
    limit: float
    message: str = ""

    def __post_init__(self) -> None:
        for name in ("kind", "signal"):
            value = getattr(self, name)
            if not isinstance(value, str):
                raise PiezoTypeError(f"Event.{name}: expected a non-empty str, got {value!r}")
            if not value.strip():
                raise PiezoValueError(f"Event.{name}: expected a non-empty str, got {value!r}")
        if not isinstance(self.message, str):
            raise PiezoTypeError(f"Event.message: expected a str, got {type(self.message).__name__}")
        object.__setattr__(self, "time_first", require_finite("Event.time_first", self.time_first))
        object.__setattr__(self, "count", require_int("Event.count", self.count, minimum=1))
        object.__setattr__(self, "extreme", require_finite("Event.extreme", self.extreme))
        object.__setattr__(self, "limit", require_finite("Event.limit", self.limit))

    def to_dict(self) -> dict:
        """Plain-JSON dict of the fields."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping) -> "Event":
        """Inverse of :meth:`to_dict`; unknown keys are an error naming them."""
        if not isinstance(data, Mapping):
            raise PiezoTypeError(f"event: expected a dict, got {type(data).__name__}")
        fields = set(cls.__dataclass_fields__)
        unknown = sorted(set(data) - fields)
        if unknown:
            raise PiezoValueError(f"event: expected keys among {sorted(fields)}, got unknown keys {unknown}")
        missing = sorted(fields - {"message"} - set(data))
        if missing:
            raise PiezoValueError(f"event: expected the keys {missing}, which are missing from {dict(data)!r}")
        return cls(**data)

    def __str__(self) -> str:
        text = (f"{self.kind} on {self.signal}: first at t = {self.time_first:.6g} s, {self.count} samples, "
                f"extreme {self.extreme:.6g} vs limit {self.limit:.6g}")
        return f"{text} ({self.message})" if self.message else text


# --------------------------------------------------------------------------- validation

def _validate_time(time, dt) -> tuple[np.ndarray, float]:
    """Return (time, dt) after checking that ``time`` [s] is uniform."""
    t = require_signal("time", time, min_length=2)
    n = t.size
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


def _validate_name(name) -> str:
    if not isinstance(name, str):
        raise PiezoTypeError(f"signals: expected str signal names, got {name!r}")
    bad = sorted(set(name) & _FORBIDDEN_NAME_CHARS)
    if not name or name != name.strip() or bad or name in (".", ".."):
        raise PiezoValueError(
            f"signals: expected a non-empty name without surrounding spaces and without any of "
            f"{''.join(sorted(_FORBIDDEN_NAME_CHARS))!r}, got {name!r}"
        )
    if name == "time":
        raise PiezoValueError("signals: expected names other than 'time' (the time base is separate), got 'time'")
    return name


def _validate_signals(signals, n: int, copy: bool) -> dict[str, np.ndarray]:
    if not isinstance(signals, Mapping):
        raise PiezoTypeError(f"signals: expected a dict name -> 1-D array, got {type(signals).__name__}")
    if not signals:
        raise PiezoValueError("signals: expected at least one signal, got an empty dict")
    out: dict[str, np.ndarray] = {}
    for name, value in signals.items():
        _validate_name(name)
        try:
            arr = np.array(value, dtype=np.float64, copy=True if copy else None)
        except (TypeError, ValueError):
            raise PiezoTypeError(
                f"signals[{name!r}]: expected a 1-D array of numbers, got {type(value).__name__}"
            ) from None
        if arr.ndim != 1:
            raise PiezoTypeError(f"signals[{name!r}]: expected a 1-D array, got shape {arr.shape}")
        if arr.size != n:
            raise PiezoValueError(
                f"signals[{name!r}]: expected {n} samples (the length of time), got {arr.size}"
            )
        arr = arr.view()
        arr.flags.writeable = False
        out[name] = arr
    return out


def _validate_unit(field: str, unit) -> str:
    if not isinstance(unit, str):
        raise PiezoTypeError(f"{field}: expected a unit string such as 'V' or 'm' ('' if dimensionless), got {unit!r}")
    bad = sorted(set(unit) & _FORBIDDEN_UNIT_CHARS)
    if bad or unit != unit.strip():
        raise PiezoValueError(
            f"{field}: expected a unit without surrounding spaces and without any of "
            f"{''.join(sorted(_FORBIDDEN_UNIT_CHARS))!r}, got {unit!r}"
        )
    return unit


def _validate_units(units, names) -> dict[str, str]:
    if not isinstance(units, Mapping):
        raise PiezoTypeError(f"units: expected a dict name -> unit string, got {type(units).__name__}")
    missing = [name for name in names if name not in units]
    if missing:
        raise PiezoValueError(f"units: expected a unit for every signal, got none for {missing}")
    extra = sorted(str(k) for k in units if k not in names and not (k == "time" and units[k] == "s"))
    if extra:
        raise PiezoValueError(f"units: expected only the signal names {list(names)}, got units for {extra}")
    return {name: _validate_unit(f"units[{name!r}]", units[name]) for name in names}


def _validate_events(events) -> tuple[Event, ...]:
    if events is None:
        return ()
    if isinstance(events, (str, bytes, Mapping)) or not isinstance(events, Sequence):
        raise PiezoTypeError(f"events: expected a list of Event, got {type(events).__name__}")
    for i, ev in enumerate(events):
        if not isinstance(ev, Event):
            raise PiezoTypeError(f"events[{i}]: expected an Event, got {type(ev).__name__}")
    return tuple(events)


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


# --------------------------------------------------------------------------- the result

class SimulationResult:
    """Time, named signals with units, parameters and events of one run.

    Parameters
    ----------
    time : array_like
        Sample times [s]; 1-D, finite, strictly increasing, uniform, >= 2 samples.
    signals : dict of str to array_like
        Signal name -> 1-D array with as many samples as ``time`` [unit in ``units``].
        Names are non-empty, not ``"time"``, without ``, [ ] / "`` or control characters.
    units : dict of str to str
        Signal name -> unit string (``"V"``, ``"m"``, ``"C"``, ``""`` if dimensionless),
        required for every signal.
    params : dict, optional
        Parameters of the run; JSON-serialisable (numpy values are converted).
    events : list of Event, optional
        Limits reached during the run.
    dt : float, optional
        Sampling interval [s]. Default: derived from ``time``. When given it must
        match ``time`` within 1e-9 relative and is kept exactly (so a runner's ``dt``
        survives unchanged).
    copy : bool
        Copy the signal arrays (default). With ``False`` float64 arrays are stored as
        read-only views, without copying; the caller must then not modify them.
    """

    __slots__ = ("_time", "_dt", "_signals", "_units", "_params", "_events")

    def __init__(self, time, signals, units, params=None, events=None, *, dt=None, copy: bool = True):
        t, self._dt = _validate_time(time, dt)
        if copy and isinstance(time, np.ndarray) and np.shares_memory(t, time):
            t = t.copy()
        t = t.view()
        t.flags.writeable = False
        self._time = t
        self._signals = _validate_signals(signals, t.size, copy)
        self._units = _validate_units(units, tuple(self._signals))
        if params is not None and not isinstance(params, Mapping):
            raise PiezoTypeError(f"params: expected a dict, got {type(params).__name__}")
        self._params = _jsonable(dict(params or {}), "params")
        self._events = _validate_events(events)

    # ----------------------------------------------------------------- access
    @property
    def time(self) -> np.ndarray:
        """Sample times [s] (read-only)."""
        return self._time

    @property
    def names(self) -> tuple[str, ...]:
        """Signal names in insertion order (the time base is not included)."""
        return tuple(self._signals)

    @property
    def signals(self) -> dict[str, np.ndarray]:
        """Name -> read-only signal array (a new dict; the arrays are shared)."""
        return dict(self._signals)

    @property
    def dt(self) -> float:
        """Sampling interval [s]."""
        return self._dt

    @property
    def n_samples(self) -> int:
        """Number of samples."""
        return int(self._time.size)

    @property
    def duration(self) -> float:
        """``n_samples * dt`` [s]: the span the zero-order-held samples cover."""
        return self.n_samples * self._dt

    @property
    def units(self) -> dict[str, str]:
        """Name -> unit string (a copy)."""
        return dict(self._units)

    @property
    def params(self) -> dict:
        """Parameters of the run (a deep copy; plain JSON types)."""
        return _copy.deepcopy(self._params)

    @property
    def events(self) -> tuple[Event, ...]:
        """Events of the run, in the order they were recorded."""
        return self._events

    def has_events(self, kind: str | None = None) -> bool:
        """True if any event (of ``kind``, when given) was recorded."""
        if kind is None:
            return bool(self._events)
        return any(ev.kind == kind for ev in self._events)

    def __getitem__(self, name: str) -> np.ndarray:
        """The signal ``name`` (``"time"`` gives the time base)."""
        if name == "time":
            return self._time
        try:
            return self._signals[name]
        except (KeyError, TypeError):
            available = ", ".join(("time",) + self.names)
            raise KeyError(f"signal {name!r} is not in this result; available: {available}") from None

    def __contains__(self, name) -> bool:
        return name == "time" or name in self._signals

    def __len__(self) -> int:
        return self.n_samples

    def __repr__(self) -> str:
        return (f"SimulationResult(n_samples={self.n_samples}, dt={self._dt!r}, "
                f"names={list(self.names)!r}, events={len(self._events)})")

    # ----------------------------------------------------------------- derived results
    def slice(self, t0: float | None = None, t1: float | None = None) -> "SimulationResult":
        """The samples with ``t0 <= t < t1`` [s] as a new result (half-open window).

        ``None`` means the start or the end of the run. Parameters, ``dt`` and all
        events are kept: an event records only its first occurrence, so whether an
        earlier limit recurred inside the window is unknown and it is not dropped.
        At least two samples must remain.
        """
        t = self._time
        lo = t[0] if t0 is None else require_finite("t0", t0)
        hi = math.inf if t1 is None else require_finite("t1", t1)
        if hi <= lo:
            raise PiezoValueError(f"t1: expected a time after t0 = {lo!r} s, got {hi!r}")
        tol = _UNIFORM_RTOL * self._dt
        mask = (t >= lo - tol) & (t < hi - tol)
        count = int(mask.sum())
        if count < 2:
            raise PiezoValueError(
                f"t0, t1: expected a window holding at least 2 samples of the run "
                f"[{t[0]!r}, {t[-1]!r}] s, got [{lo!r}, {hi!r}) with {count}"
            )
        return SimulationResult(
            t[mask], {name: arr[mask] for name, arr in self._signals.items()}, self._units,
            self._params, list(self._events), dt=self._dt,
        )

    def to_dict(self, include_signals: bool = False) -> dict:
        """A JSON-safe description: time base, units, parameters, events.

        With ``include_signals=True`` it also holds ``"time"`` and ``"signals"`` as
        lists (NaN and inf as ``None``); :meth:`from_dict` reads that back exactly.
        """
        out = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "n_samples": self.n_samples,
            "t0": float(self._time[0]),
            "dt": self._dt,
            "duration": self.duration,
            "names": list(self.names),
            "units": self.units,
            "params": self.params,
            "events": [ev.to_dict() for ev in self._events],
        }
        if include_signals:
            out["time"] = self._time.tolist()
            out["signals"] = {name: _finite_or_none(arr) for name, arr in self._signals.items()}
        return out

    @classmethod
    def from_dict(cls, data: Mapping) -> "SimulationResult":
        """Inverse of ``to_dict(include_signals=True)``."""
        if not isinstance(data, Mapping):
            raise PiezoTypeError(f"data: expected a dict, got {type(data).__name__}")
        _check_format(data.get("format"), data.get("version"), "data")
        for key in ("time", "signals", "units"):
            if key not in data:
                raise PiezoValueError(f"data: expected the key {key!r} (written by to_dict(include_signals=True))")
        signals = {name: np.array([np.nan if v is None else v for v in values], dtype=np.float64)
                   for name, values in data["signals"].items()}
        order = data.get("names", list(signals))
        return cls(data["time"], {name: signals[name] for name in order}, data["units"],
                   data.get("params"), [Event.from_dict(e) for e in data.get("events", [])],
                   dt=data.get("dt"), copy=False)

    def summary(self) -> str:
        """A few lines: time base, each signal's range and unit, the events."""
        lines = [
            f"SimulationResult: {self.n_samples} samples, dt = {self._dt:.6g} s, "
            f"t = {self._time[0]:.6g} .. {self._time[-1]:.6g} s (duration {self.duration:.6g} s)",
        ]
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
        if self._events:
            lines.append(f"  events ({len(self._events)}):")
            lines.extend(f"    {ev}" for ev in self._events)
        else:
            lines.append("  events: none")
        if self._params:
            lines.append(f"  params: {', '.join(self._params)}")
        return "\n".join(lines)

    # ----------------------------------------------------------------- plotting
    def plot(self, names=None, ax=None, scale=None):
        """Plot signals against time, one axis per unit, events marked.

        Uses the object API (``matplotlib.figure.Figure``), never pyplot's global
        state, so it is safe in scripts, servers and tests with any backend.

        Parameters
        ----------
        names : str or sequence of str, optional
            Signals to plot; default all, grouped by unit in order of appearance.
        ax : matplotlib.axes.Axes or sequence of Axes, optional
            Axes to draw on, one per unit group; default a new Figure.
        scale : dict or "display", optional
            Unit -> ``(factor, label)`` applied for display, e.g.
            ``{"m": (1e6, "um")}``; ``"display"`` uses :data:`DISPLAY_SCALE`.

        Returns
        -------
        matplotlib.figure.Figure
            The figure holding the axes. Each event is a dashed vertical line at its
            first time (on its signal's axis if plotted, else on every axis), with
            its limit as a dotted horizontal line on its signal's axis.
        """
        from matplotlib.axes import Axes
        from matplotlib.figure import Figure

        selected = self._select(names)
        factors = _validate_scale(scale)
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

        signal_axis = {}
        for axis, (unit, members) in zip(axes, groups.items()):
            factor, label = factors.get(unit, (1.0, unit))
            for name in members:
                axis.plot(self._time, self._signals[name] * factor, label=name, linewidth=1.0)
                signal_axis[name] = (axis, factor)
            axis.set_ylabel(f"[{label}]" if label else "(dimensionless)")
            axis.grid(True, alpha=0.3)
            axis.legend(loc="upper right", fontsize="small")
        axes[-1].set_xlabel("time [s]")
        self._mark_events(axes, signal_axis)
        return fig

    def _select(self, names) -> list[str]:
        if names is None:
            return list(self.names)
        if isinstance(names, str):
            names = [names]
        if not isinstance(names, Sequence) or not names:
            raise PiezoValueError(f"names: expected a signal name or a non-empty list of them, got {names!r}")
        for name in names:
            if name not in self._signals:
                raise PiezoValueError(f"names: expected signals among {list(self.names)}, got {name!r}")
        return list(dict.fromkeys(names))

    def _mark_events(self, axes, signal_axis) -> None:
        t_lo, t_hi = self._time[0], self._time[-1]
        for ev in self._events:
            if not (t_lo <= ev.time_first <= t_hi):
                continue
            targets = [signal_axis[ev.signal][0]] if ev.signal in signal_axis else axes
            for axis in targets:
                axis.axvline(ev.time_first, color="tab:red", linestyle="--", linewidth=0.8)
                axis.text(ev.time_first, 0.98, f" {ev.kind}", color="tab:red", fontsize="x-small",
                          transform=axis.get_xaxis_transform(), va="top", ha="left")
            if ev.signal in signal_axis:
                axis, factor = signal_axis[ev.signal]
                axis.axhline(ev.limit * factor, color="tab:red", linestyle=":", linewidth=0.8)

    # ----------------------------------------------------------------- files
    def _metadata(self) -> dict:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "dt": self._dt,
            "params": self._params,
            "events": [ev.to_dict() for ev in self._events],
        }

    def to_csv(self, path) -> None:
        """Write a CSV file atomically.

        Leading ``# key: <JSON>`` lines hold the format, ``dt``, ``params`` and
        ``events``; then a header row ``time [s],name [unit],...``; then one row per
        sample, every number as ``%.17g`` so that :meth:`from_csv` restores the
        float64 values exactly.

        Parameters
        ----------
        path : str or os.PathLike
            Target file; parent directories are created.
        """
        header = ",".join(["time [s]"] + [f"{name} [{self._units[name]}]" for name in self.names])
        data = np.column_stack([self._time] + [self._signals[name] for name in self.names])
        with atomic_path(path) as tmp:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                for key, value in self._metadata().items():
                    fh.write(f"# {key}: {_dumps(value)}\n")
                fh.write(header + "\n")
                np.savetxt(fh, data, fmt="%.17g", delimiter=",")

    @classmethod
    def from_csv(cls, path) -> "SimulationResult":
        """Read a file written by :meth:`to_csv`.

        Parameters
        ----------
        path : str or os.PathLike
            The CSV file.
        """
        meta: dict[str, Any] = {}
        with open(path, encoding="utf-8", newline="") as fh:
            line = fh.readline()
            number = 1
            while line.startswith("#"):
                key, sep, value = line[1:].strip().partition(": ")
                if sep:
                    try:
                        meta[key] = json.loads(value)
                    except json.JSONDecodeError as exc:
                        raise PiezoValueError(
                            f"path: expected JSON after '# {key}: ' on line {number} of {str(path)!r}, got {exc}"
                        ) from None
                line = fh.readline()
                number += 1
            _check_format(meta.get("format"), meta.get("version"), f"path {str(path)!r}")
            names, units = _parse_header(line.rstrip("\r\n"), path)
            data = np.loadtxt(fh, delimiter=",", dtype=np.float64, ndmin=2)
        if data.size and data.shape[1] != len(names) + 1:
            raise PiezoValueError(
                f"path: expected {len(names) + 1} columns as in the header of {str(path)!r}, got {data.shape[1]}"
            )
        if data.shape[0] < 2:
            raise PiezoValueError(f"path: expected at least 2 data rows in {str(path)!r}, got {data.shape[0]}")
        signals = {name: data[:, i + 1] for i, name in enumerate(names)}
        events = [Event.from_dict(e) for e in meta.get("events", [])]
        return cls(data[:, 0], signals, units, meta.get("params"), events, dt=meta.get("dt"))

    def to_hdf5(self, path) -> None:
        """Write an HDF5 file atomically (h5py).

        Layout: dataset ``/time`` and one dataset per signal under ``/signals``, each
        with a ``unit`` attribute; root attributes ``format``, ``version``, ``dt``
        and JSON strings ``names`` (the signal order), ``params`` and ``events``.

        Parameters
        ----------
        path : str or os.PathLike
            Target file; parent directories are created.
        """
        import h5py

        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["format"] = FORMAT
                f.attrs["version"] = FORMAT_VERSION
                f.attrs["dt"] = np.float64(self._dt)
                f.attrs["names"] = _dumps(list(self.names))
                f.attrs["params"] = _dumps(self._params)
                f.attrs["events"] = _dumps([ev.to_dict() for ev in self._events])
                f.create_dataset("time", data=self._time).attrs["unit"] = "s"
                group = f.create_group("signals")
                for name in self.names:
                    group.create_dataset(name, data=self._signals[name]).attrs["unit"] = self._units[name]

    @classmethod
    def from_hdf5(cls, path) -> "SimulationResult":
        """Read a file written by :meth:`to_hdf5`.

        Parameters
        ----------
        path : str or os.PathLike
            The HDF5 file.
        """
        import h5py

        with h5py.File(path, "r") as f:
            attrs = f.attrs
            _check_format(_attr_str(attrs.get("format")), attrs.get("version"), f"path {str(path)!r}")
            for key in ("time", "signals"):
                if key not in f:
                    raise PiezoValueError(f"path: expected the dataset or group /{key} in {str(path)!r}")
            group = f["signals"]
            names = json.loads(_attr_str(attrs["names"])) if "names" in attrs else sorted(group)
            signals = {name: np.asarray(group[name][()], dtype=np.float64) for name in names}
            units = {name: _attr_str(group[name].attrs.get("unit", "")) for name in names}
            time = np.asarray(f["time"][()], dtype=np.float64)
            params = json.loads(_attr_str(attrs["params"])) if "params" in attrs else {}
            events = json.loads(_attr_str(attrs["events"])) if "events" in attrs else []
            dt = float(attrs["dt"]) if "dt" in attrs else None
        return cls(time, signals, units, params, [Event.from_dict(e) for e in events], dt=dt, copy=False)


# --------------------------------------------------------------------------- file helpers

def _attr_str(value) -> str:
    """An HDF5 string attribute as str (h5py may return bytes for fixed-length strings)."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    return value if isinstance(value, str) else str(value)


def _check_format(fmt, version, where: str) -> None:
    if fmt != FORMAT:
        raise PiezoValueError(f"{where}: expected a {FORMAT} file (format {FORMAT!r}), got format {fmt!r}")
    try:
        v = int(version)
    except (TypeError, ValueError):
        raise PiezoValueError(f"{where}: expected an integer format version, got {version!r}") from None
    if v > FORMAT_VERSION:
        raise PiezoValueError(
            f"{where}: expected format version <= {FORMAT_VERSION} (this piezohybrid), got {v}; upgrade piezohybrid"
        )


def _parse_header(line: str, path) -> tuple[list[str], dict[str, str]]:
    columns = line.split(",")
    if not columns or columns[0] != "time [s]":
        raise PiezoValueError(
            f"path: expected a header row starting with 'time [s]' in {str(path)!r}, got {line[:80]!r}"
        )
    names, units = [], {}
    for column in columns[1:]:
        match = _HEADER_COLUMN.match(column)
        if match is None:
            raise PiezoValueError(f"path: expected header columns 'name [unit]' in {str(path)!r}, got {column!r}")
        names.append(match["name"])
        units[match["name"]] = match["unit"]
    return names, units
