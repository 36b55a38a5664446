"""The results of piezohybrid simulations, on the one trace type (:class:`piezohybrid.io.trace.Trace`).

* :class:`SimulationResult`: one run. A trace (a uniform time base, named signals with units)
  plus the parameters of the run and the :class:`Event` records of every limit that was hit
  (voltage rails, current limits, ADC and DAC clipping, drift warnings).
* :class:`BatchResult`: many runs on one time base (``engine.batch.simulate_batch``). A trace
  with a leading member axis (``signals[name]`` has shape ``(members, rows)``) plus each
  member's event counts and which kernel ran.

Both plot themselves (one axis per unit; a simulation result marks its events) and round-trip
exactly through CSV, HDF5 and MATLAB .mat, by the one reader and writer of each format in
:mod:`piezohybrid.io` (layouts in :mod:`piezohybrid.io.trace`); every file is written atomically.
Files of format version 1 (written before the types were merged) load. No pickle.

Conventions
-----------
* ``time`` [s] is 1-D, finite, strictly increasing and uniform: every sample interval equals
  ``dt`` within ``1e-9 * dt`` (plus four ulps of the largest time value, the resolution of the
  stored times themselves). ``dt`` is derived from the time base, ``(t[-1] - t[0]) / (n - 1)``,
  unless it is passed explicitly, in which case it is checked against the time base and kept
  exactly.
* ``duration = n * dt``: the span that ``n`` zero-order-held samples cover, as for the
  generators of :mod:`piezohybrid.signals`.
* Signals are stored as read-only float64 arrays. They may hold NaN or inf (a diverged run is
  still worth looking at); :meth:`SimulationResult.summary` counts them and
  :meth:`SimulationResult.to_dict` writes them as ``null``.
* ``params`` must be JSON-serialisable; numpy scalars and arrays are converted to Python
  numbers and lists, tuples to lists; NaN and inf are refused (use ``None``).
"""
from __future__ import annotations

import copy as _copy
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_int
from piezohybrid.io.raw import check_format
from piezohybrid.io.trace import DISPLAY_SCALE, FORMAT_PREFIX, FORMAT_VERSION, Trace, jsonable
from piezohybrid.io.trace import _UNIFORM_RTOL as UNIFORM_RTOL
from piezohybrid.plant import electronics as _el

__all__ = ["DISPLAY_SCALE", "EVENT_KINDS", "BatchResult", "Event", "SimulationResult"]

FORMAT = FORMAT_PREFIX + "SimulationResult"

#: Event kinds the package emits; other non-empty strings are accepted too.
EVENT_KINDS = ("rail", "current_limit", "adc_clip", "dac_clip", "drift_warning")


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

def _validate_events(events) -> tuple[Event, ...]:
    if events is None:
        return ()
    if isinstance(events, (str, bytes, Mapping)) or not isinstance(events, Sequence):
        raise PiezoTypeError(f"events: expected a list of Event, got {type(events).__name__}")
    for i, ev in enumerate(events):
        if not isinstance(ev, Event):
            raise PiezoTypeError(f"events[{i}]: expected an Event, got {type(ev).__name__}")
    return tuple(events)



# --------------------------------------------------------------------------- SimulationResult

class SimulationResult(Trace):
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

    kind = "SimulationResult"
    _container = "signals"
    _strict_names = True
    _read_only = True
    _allow_nonfinite = True
    _units_required = True
    _min_samples = 2

    def __init__(self, time, signals, units, params=None, events=None, *, dt=None, copy: bool = True):
        super().__init__(signals, units, dt, time=time, copy=copy)
        if params is not None and not isinstance(params, Mapping):
            raise PiezoTypeError(f"params: expected a dict, got {type(params).__name__}")
        self._params = jsonable(dict(params or {}), "params")
        self._events = _validate_events(events)

    @property
    def names(self) -> tuple[str, ...]:
        """Signal names in insertion order (the time base is not included)."""
        return tuple(self._signals)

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
        tol = UNIFORM_RTOL * self._dt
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
        check_format(data.get("format"), data.get("version"), FORMAT, FORMAT_VERSION, "data")
        for key in ("time", "signals", "units"):
            if key not in data:
                raise PiezoValueError(f"data: expected the key {key!r} (written by to_dict(include_signals=True))")
        signals = {name: np.array([np.nan if v is None else v for v in values], dtype=np.float64)
                   for name, values in data["signals"].items()}
        order = data.get("names", list(signals))
        return cls(data["time"], {name: signals[name] for name in order}, data["units"],
                   data.get("params"), [Event.from_dict(e) for e in data.get("events", [])],
                   dt=data.get("dt"), copy=False)

    def _summary_extra(self) -> list[str]:
        lines = []
        if self._events:
            lines.append(f"  events ({len(self._events)}):")
            lines.extend(f"    {ev}" for ev in self._events)
        else:
            lines.append("  events: none")
        if self._params:
            lines.append(f"  params: {', '.join(self._params)}")
        return lines

    def _mark(self, axes, signal_axis) -> None:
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
    def _file_entries(self) -> dict:
        return {"params": self._params, "events": [ev.to_dict() for ev in self._events]}

    @classmethod
    def _from_parts(cls, header, time, signals, units, member_axis, source, file_metadata):
        if time is None:
            raise PiezoValueError(f"path: expected a header row starting with 'time [s]' (the time of every "
                                  f"sample) in {source!r}, got a file without it")
        events = header.get("events") or []
        if not isinstance(events, list):
            raise PiezoValueError(f"path {source!r}: events: expected a list of event dicts, got {events!r}")
        return cls(time, signals, units, header.get("params"), [Event.from_dict(e) for e in events],
                   dt=header.get("dt"), copy=False)

    def to_csv(self, path) -> None:
        """Write a CSV file atomically.

        Leading ``# key: <JSON>`` lines hold the format, ``version``, ``dt``, ``t0``, ``params``
        and ``events``; then a header row ``time [s],name [unit],...``; then one row per
        sample, every number as ``%.17g`` so that :meth:`from_csv` restores the float64
        values exactly (layout in :mod:`piezohybrid.io.trace`).

        Parameters
        ----------
        path : str or os.PathLike
            Target file; parent directories are created.
        """
        super().to_csv(path)

    def to_hdf5(self, path) -> None:
        """Write an HDF5 file atomically (h5py).

        Layout: dataset ``/time`` and one dataset per signal under ``/signals``, each
        with ``name`` and ``unit`` attributes; root attributes ``format``, ``version``, ``dt``,
        ``t0`` and JSON strings ``names`` (the signal order), ``params`` and ``events``.

        Parameters
        ----------
        path : str or os.PathLike
            Target file; parent directories are created.
        """
        super().to_hdf5(path)


# --------------------------------------------------------------------------- BatchResult

#: Units of the signals a batch records (``plant.electronics.REC_NAMES``); "" where the unit is the drive's.
BATCH_UNITS = dict(zip(_el.REC_NAMES, _el.REC_UNITS))


class BatchResult(Trace):
    """Recorded signals of every member of a batch: ``signals[name]`` has shape (members, rows).

    Files (``write``/``load``, ``to_csv``/``from_csv``, ``to_hdf5``/``from_hdf5``, ``to_mat``/``from_mat``)
    keep the member axis. CSV is wide: one row per recorded time, ``time [s]`` first, then one column
    per signal and member, ``name@b [unit]`` for member ``b`` (``x_sensor@0 [m],x_sensor@1 [m],...``),
    the header lines holding ``members``, ``event_kinds``, ``event_counts``, ``kernel``, ``kernel_note``
    and ``rerun``. HDF5 stores each signal as one ``(members, rows)`` dataset; MAT has a signal
    ``name@b`` per member (layouts in :mod:`piezohybrid.io.trace`).

    Parameters
    ----------
    time : array_like
        Times of the recorded rows [s] (uniform; one row is allowed).
    signals : dict of str to array_like
        Signal name -> ``(members, rows)`` array [unit in ``units``].
    event_counts : array_like of int
        ``(members, len(event_kinds))``: samples at which each kind of limit was active.
    event_kinds : sequence of str
        Names of the event count columns (``plant.electronics.EVENT_KINDS``).
    kernel : str
        The kernel that ran: "stack8" or "members".
    kernel_note : str
        Why auto did not take a faster kernel ("" if it took the fastest).
    rerun : tuple of int
        Members the stack8 kernel handed to ``closed_loop`` (current limit reached).
    units : dict of str to str, optional
        Signal name -> unit; default the unit of each recorded quantity (:data:`BATCH_UNITS`:
        "" for ``reference`` and ``drive_aux``, whose unit is the drive's).
    dt : float, optional
        Interval of the rows [s] (needed only if there is a single row).
    copy : bool
        Copy the arrays (default False: the batch's arrays are kept as read-only views).
    """

    kind = "BatchResult"
    _container = "signals"
    _strict_names = True
    _read_only = True
    _allow_nonfinite = True
    _allow_empty = True  # record=() keeps the event counts only
    _units_required = True
    _min_samples = 1

    def __init__(self, time, signals, event_counts, event_kinds, kernel: str = "members", kernel_note: str = "",
                 rerun: tuple = (), *, units=None, dt=None, copy: bool = False):
        if units is None and isinstance(signals, Mapping):
            units = {name: BATCH_UNITS.get(name, "") for name in signals}
        self._counts_in = event_counts
        super().__init__(signals, units, dt, time=time, member_axis=True, copy=copy)
        kinds = tuple(event_kinds)
        if not all(isinstance(k, str) and k for k in kinds):
            raise PiezoTypeError(f"event_kinds: expected non-empty str kinds, got {kinds!r}")
        counts = np.asarray(event_counts)
        if counts.dtype.kind not in "iu" or counts.shape != (self.n_members, len(kinds)):
            raise PiezoValueError(f"event_counts: expected integers of shape ({self.n_members}, {len(kinds)}) "
                                  f"(members, event kinds), got {counts.dtype} of shape {counts.shape}")
        self.event_counts = counts
        self.event_kinds = kinds
        self.kernel = str(kernel)
        self.kernel_note = str(kernel_note)
        self.rerun = tuple(int(b) for b in rerun)

    def _empty_members(self) -> int:
        """The member count of a batch that recorded no signal: the rows of its event counts."""
        return int(np.asarray(self._counts_in).shape[0]) if hasattr(self, "_counts_in") else 0

    def events(self, member: int) -> dict[str, int]:
        """Event counts of one member by kind (kinds with no event left out)."""
        return {k: int(c) for k, c in zip(self.event_kinds, self.event_counts[member]) if c}

    def __repr__(self) -> str:
        return (f"BatchResult(members={self.n_members}, n_samples={self.n_samples}, dt={self._dt!r}, "
                f"names={self.names!r}, kernel={self.kernel!r})")

    def _summary_extra(self) -> list[str]:
        totals = {k: int(c) for k, c in zip(self.event_kinds, self.event_counts.sum(axis=0)) if c}
        lines = [f"  kernel: {self.kernel}" + (f" ({self.kernel_note})" if self.kernel_note else "")]
        lines.append(f"  event counts over all members: {totals or 'none'}")
        return lines

    def _file_entries(self) -> dict:
        return {"event_kinds": list(self.event_kinds), "event_counts": self.event_counts.tolist(),
                "kernel": self.kernel, "kernel_note": self.kernel_note, "rerun": list(self.rerun)}

    @classmethod
    def _from_parts(cls, header, time, signals, units, member_axis, source, file_metadata):
        if time is None:
            raise PiezoValueError(f"path: expected a header row starting with 'time [s]' in {source!r}")
        if not member_axis:
            raise PiezoValueError(f"path {source!r}: members: expected the number of members in the header, got none")
        counts = np.asarray(header.get("event_counts", []), dtype=np.int64).reshape(-1, len(header.get("event_kinds", [])))
        return cls(time, signals, counts, header.get("event_kinds", ()), header.get("kernel", "members"),
                   header.get("kernel_note", ""), tuple(header.get("rerun", ())), units=units, dt=header.get("dt"),
                   copy=False)
