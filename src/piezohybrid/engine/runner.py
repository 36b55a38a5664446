"""Run a drive on a twin: validate once, then call the compiled loop; return a SimulationResult.

    >>> from piezohybrid import Twin, drives, simulate, signals
    >>> twin = Twin("nec-ae0505d44h40")
    >>> ref = signals.sine(0.5, twin.sample_time, 10.0, 3e-6)        # metres
    >>> res = simulate(twin, drives.DCA(), ref, reference="displacement")
    >>> res["x"]                                                     # true displacement [m]
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from ..drive.base import Drive
from ..drive.registry import DriveTag
from ..errors import LimitError, PiezoTypeError, PiezoValueError, require_choice, require_int, require_signal
from ..plant import electronics as el
from ..plant.compiled import PlantState
from ..plant.twin import CompiledPlant, Twin
from .loop import Record, closed_loop, scratch_for
from .result import Event, SimulationResult
from .shape import shape_of

_REFERENCE_KINDS = ("native", "displacement")


def _events(ev_count, ev_first, ev_extreme, cp: CompiledPlant) -> list[Event]:
    out = []
    limits = {el.EV_RAIL: cp.elec[el.EL_RAIL_HI], el.EV_AMP_INPUT: cp.elec[el.EL_IN_HI],
              el.EV_DAC_CLIP: cp.elec[el.EL_DAC_RANGE], el.EV_ADC_CLIP: cp.elec[el.EL_ADC_RANGE],
              el.EV_CURRENT_PEAK: cp.elec[el.EL_IPEAK], el.EV_CURRENT_AVG: cp.elec[el.EL_IAVG],
              el.EV_NEAR_RAIL: cp.elec[el.EL_RAIL_HI], el.EV_DRIVE_SAT: cp.elec[el.EL_DAC_RANGE]}
    for k in range(el.N_EV):
        if ev_count[k] == 0:
            continue
        kind = el.EVENT_KINDS[k]
        lim = float(limits[k])
        if k in (el.EV_RAIL, el.EV_NEAR_RAIL) and ev_extreme[k] < 0:
            lim = float(cp.elec[el.EL_RAIL_LO])
        if k == el.EV_AMP_INPUT and ev_extreme[k] < 0:
            lim = float(cp.elec[el.EL_IN_LO])
        out.append(Event(kind=kind, signal=el.EVENT_SIGNALS[k], time_first=float(ev_first[k]),
                         count=int(ev_count[k]), extreme=float(ev_extreme[k]), limit=lim,
                         message=f"{kind}: {int(ev_count[k])} samples from t = {ev_first[k]:.6g} s, "
                                 f"extreme {ev_extreme[k]:.6g} against limit {lim:.6g}"))
    return out


def _check_command(dac: np.ndarray, ev_first: np.ndarray, ev_extreme: np.ndarray, ts: float, drive) -> None:
    """Raise a one-line error when the drive's step returned a command that is not a finite number [V]: a NaN
    passes the DAC as NaN (``dac``, one sample per controller period ``ts`` [s]), an infinity is clipped by
    it and stays the extreme of its DAC-clip event."""
    name = f"{type(drive).__name__} ({getattr(drive, 'name', '?')!r})"
    bad = ~np.isfinite(dac)
    if bad.any():
        k = int(np.argmax(bad))
        raise PiezoValueError(f"drive: expected a finite command [V] from the step of {name}, got {float(dac[k])!r} at "
                              f"t = {k * ts:.6g} s (sample {k})")
    for kind in (el.EV_DAC_CLIP, el.EV_DRIVE_SAT):
        if not math.isfinite(ev_extreme[kind]):
            raise PiezoValueError(f"drive: expected a finite command [V] from the step of {name}, got "
                                  f"{float(ev_extreme[kind])!r} (the DAC clipped it, first at t = "
                                  f"{float(ev_first[kind]):.6g} s)")


def _tag(drive) -> DriveTag:
    if isinstance(drive, DriveTag):
        return drive
    if isinstance(drive, Drive) or (isinstance(drive, type) and issubclass(drive, Drive)):
        if drive.step is None:
            raise PiezoTypeError(f"drive: {type(drive).__name__} has no compiled step (set its class attribute 'step')")
        return drive.tag()
    raise PiezoTypeError(f"drive: expected a Drive or a drive tag, got {type(drive).__name__}")


def loop_arguments(cp: CompiledPlant, st: PlantState, native: np.ndarray, drive, dstate: np.ndarray,
                   dparams: np.ndarray, seed: int, rec: np.ndarray, evc: np.ndarray, evf: np.ndarray,
                   eve: np.ndarray) -> tuple:
    """The arguments of ``closed_loop`` for a compiled plant and its state, scratch space included.

    ``drive`` is a Drive (or its tag). The state arrays are passed, not copied, so a call with
    these arguments updates ``st``, ``dstate``, ``rec`` and the event arrays in place; the tuple
    can be reused for further calls.
    """
    plant = cp.arrays
    record = Record(rec, np.arange(rec.shape[1], dtype=np.int64), 1, evc, evf, eve)
    return (_tag(drive), shape_of(plant.eidx, plant.elec), native, dstate, dparams, plant, st, scratch_for(plant, seed),
            record)


def run_compiled(cp: CompiledPlant, st: PlantState, native: np.ndarray, drive, dstate: np.ndarray,
                 dparams: np.ndarray, seed: int, rec: np.ndarray, evc: np.ndarray, evf: np.ndarray,
                 eve: np.ndarray) -> None:
    """Call the compiled loop with a compiled plant and its state (arrays updated in place)."""
    closed_loop(*loop_arguments(cp, st, native, drive, dstate, dparams, seed, rec, evc, evf, eve))


def simulate(twin: Twin, drive: Drive, reference, *, reference_kind: str = "native", ts: float | None = None,
             seed: int | None = 0, on_limit: str = "record", params: Mapping[str, Any] | None = None,
             compiled: CompiledPlant | None = None) -> SimulationResult:
    """Simulate ``drive`` on ``twin`` following ``reference``.

    Parameters
    ----------
    twin : Twin
    drive : Drive  e.g. ``VoltageDrive()``, ``DCA()``, ``ChargeAmplifier(...)``.
    reference : 1-D array  One sample per controller period. In the drive's
        native unit (volts at the amplifier output for voltage drive, coulombs
        for the DCA, ...) or, with ``reference_kind="displacement"``, metres
        (converted with the twin's charge per metre or the drive's own map).
    ts : float, optional  Controller period [s] (default: the preset's).
    seed : int or None  Noise seed; ``None`` switches every noise source off.
    on_limit : "record" or "raise"  With "raise", a rail, ADC or current-limit
        event raises :class:`LimitError` after the run, naming the first one.
    params : mapping, optional  Extra metadata stored in the result.
    """
    require_choice("reference_kind", reference_kind, _REFERENCE_KINDS)
    require_choice("on_limit", on_limit, ("record", "raise"))
    if not isinstance(twin, Twin):
        raise PiezoTypeError(f"twin: expected a Twin, got {type(twin).__name__}")
    if not isinstance(drive, Drive):
        raise PiezoTypeError(f"drive: expected a Drive, got {type(drive).__name__}")
    _tag(drive)
    ref = require_signal("reference", reference, min_length=2)
    if seed is not None:
        seed = require_int("seed", seed, minimum=0)
        if seed > np.iinfo(np.int64).max:
            raise PiezoValueError(f"seed: expected a value below 2**63, got {seed}")
    cp = compiled if compiled is not None else twin.compile(ts, drive.plant_config())
    ts = cp.ts
    native = drive.reference_from_displacement(twin, ref, ts) if reference_kind == "displacement" else ref
    dparams = drive.params(twin, ts)
    dstate = drive.init_state(dparams)
    st = cp.init_state()
    n_modes = len(cp.mode_names)
    rec = np.zeros((ref.size, el.N_REC_BASE + n_modes), order="F")  # columns become the result's signals
    evc = np.zeros(el.N_EV, dtype=np.int64)
    evf = np.zeros(el.N_EV)
    eve = np.zeros(el.N_EV)
    run_compiled(cp, st, np.ascontiguousarray(native, dtype=np.float64), drive, dstate, dparams,
                 -1 if seed is None else seed, rec, evc, evf, eve)
    _check_command(rec[:, el.REC_DAC], evf, eve, ts, drive)
    events = _events(evc, evf, eve, cp)
    result = _result(rec, ts, twin, drive, cp, events, ref, reference_kind, seed, params)
    if on_limit == "raise":
        hard = [e for e in events if e.kind not in ("near_rail", "drive_saturation")]
        if hard:
            first = min(hard, key=lambda e: e.time_first)
            raise LimitError(f"simulate: {first.message}")
    return result


def _result(rec, ts, twin, drive, cp, events, ref, reference_kind, seed, params) -> SimulationResult:
    n = rec.shape[0]
    time = np.arange(n) * ts
    signals: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    ref_unit = "m" if reference_kind == "displacement" else drive.reference_unit
    for k, name in enumerate(el.REC_NAMES):
        signals[name] = rec[:, k]
        units[name] = el.REC_UNITS[k] or drive.aux_unit
    signals["reference"] = ref.copy()
    units["reference"] = ref_unit
    signals["native_reference"] = rec[:, el.REC_REF]
    units["native_reference"] = drive.reference_unit
    units["drive_aux"] = drive.aux_unit
    for j, mode in enumerate(cp.mode_names):
        if j == 0:
            continue
        signals[mode] = rec[:, el.N_REC_BASE + j]
        units[mode] = "m"
    meta = {"preset": twin.preset.name, "drive": drive.describe(), "ts": ts, "seed": seed,
            "mechanisms": dict(twin.mechanisms), "reference_kind": reference_kind}
    meta.update(dict(params or {}))
    return SimulationResult(time, signals, units, meta, events, dt=ts, copy=False)
