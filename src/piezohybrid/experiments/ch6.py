"""Chapter 6 on the tube twin: sensorless control by the GDCDE, the ANN and their complementary fusion.

Common settings (stated once, used by every experiment here):

* the tube ``pi-pt130.24`` as the thesis's rig: x+ driven, x- with the inverted signal, y+
  and y- grounded (the twin's electrode signs); the capacitive sensor measures, never feeds
  back; every error is the sensor's displacement against the reference;
* the loop runs at Ts = 10 us (``TS``): the GDCDE loop at Kc = 230 V/um has its corner near
  1.2e5 rad/s at Rs = 20 kOhm (ch6 eq 20), so Ts must stay well below 1.7e-5 s; the ANN runs
  at its own t_d = 1 ms (every 100 loop samples, held in between; ``drive.sensorless``);
* K of the GDCDE (ch6 eq 1) is calibrated as a user would: the least-squares slope of the
  sensor's displacement on the integrated sensing current of a 60 V, 5 Hz voltage-drive sine
  (:func:`charge_gain`; the twin's small-signal 1 / charge_per_metre is 14 % low at +/-6 um
  because the slip elements carry charge without displacement);
* the ANN is the model file of ``ch6_ann`` (trained as ch6 section 5);
* "ann alone" runs at Kc = 5 V/um: with the estimate held for 1 ms, P control on the ANN
  alone has the pole -Kc dx/dV_i = -Kc / volts_per_metre, unstable above 10 V/um (at
  230 V/um the loop hits the rails), so half of that limit is used.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from .. import metrics as M
from ..analysis import tube as atube
from ..drive import CapacitorInsertion, ChargeAmplifier, SensorlessDrive, VoltageDrive
from .. import signals as sg
from ..engine.runner import simulate
from ..plant.twin import Twin
from .base import ExperimentResult, experiment, split_experiment
from .ch6_ann import records, trained_ann
from .common import calibrated_run, window

TUBE = "pi-pt130.24"
TS = 1e-5
KC = 2.3e8                       # V/m, 230 V/um (ch6 eq 15)
ANN_KC_FRACTION = 0.5            # ANN alone: Kc = 0.5 volts_per_metre (module docstring)
AMPLITUDE = 6e-6                 # m, the thesis's +/-6 um
UM = 1e6
LINEAR_PCT = 2.0                 # linearity criterion of ch6-lowest-frequency [% of range]
CA_CS = 78e-9                    # grounded-load charge amplifier's C_s [F] (ch6 voltage-drop table)
CA_CORNER_HZ = 0.2               # its DC-feedback corner 1/(2 pi R2 Cs) = 1/(2 pi R1 Cp) [Hz]
CAPINS_C = 10e-9                 # capacitor insertion [F]
ESTIMATORS = ("fused", "gdcde", "ann")


def tag(f: float) -> str:
    """Frequency tag of a metric name: 0.05 -> 'f0p05', 20 -> 'f20'."""
    return "f" + f"{f:g}".replace(".", "p")


@functools.lru_cache(maxsize=4)
def charge_gain(seed: int = 0, ts: float = TS) -> float:
    """K [m/C] of ch6 eq 1 calibrated on the twin: x_sensor = K q + a + b t, q the integrated V_s / R_T.

    60 V, 5 Hz voltage-drive sine (about +/-6 um), 3 cycles, the last two fitted.
    """
    twin = Twin(TUBE)
    f, cycles = 5.0, 3
    r = simulate(twin, VoltageDrive(), sg.sine(cycles / f, ts, f, 60.0), ts=ts, seed=seed)
    q = np.cumsum(r["vs_meas"]) * ts / twin.derived()["r_total"]
    w = window(r, 1.0 / f)
    a = np.column_stack([q[w], np.ones(w.sum()), r.time[w]])
    return float(np.linalg.lstsq(a, r["x_sensor"][w], rcond=None)[0][0])


def sensorless(estimator: str, twin: Twin, seed: int = 0) -> SensorlessDrive:
    """The ch6 drive with the calibrated K, the model file's ANN and the gains of the module docstring."""
    kc = ANN_KC_FRACTION * twin.volts_per_metre if estimator == "ann" else KC
    model = None if estimator == "gdcde" else trained_ann()
    return SensorlessDrive(estimator, model=model, kc=kc, k=charge_gain(seed))


def charge_amplifier(twin: Twin) -> ChargeAmplifier:
    """DC-feedback grounded-load charge amplifier: C_s = 78 nF, R2 C_s = R1 C_p, corner CA_CORNER_HZ."""
    r2 = 1.0 / (2 * math.pi * CA_CORNER_HZ * CA_CS)
    r1 = r2 * CA_CS / twin.derived()["c_free"]
    return ChargeAmplifier(CA_CS, r2=r2, r1=r1)


def _drive(system: str, twin: Twin, seed: int):
    if system == "open":
        return VoltageDrive()
    if system == "chargeamp":
        return charge_amplifier(twin)
    return sensorless(system, twin, seed)


def _run(system: str, shape: str, f: float, cycles: float, seed: int, twin: Twin | None = None, ts: float = TS):
    """One run of ``system`` on a +/-6 um sine or triangle at ``f`` [Hz] from rest; (result, analysis mask)."""
    twin = Twin(TUBE) if twin is None else twin
    make = sg.sine if shape == "sine" else sg.triangle
    x = make(cycles / f, ts, f, AMPLITUDE)
    r = simulate(twin, _drive(system, twin, seed), x, reference_kind="displacement", ts=ts, seed=seed)
    t0 = (cycles - 1) / f if cycles >= 2 else (cycles - math.floor(cycles)) / f
    return r, window(r, t0)


def mae_pct(r, m) -> float:
    """Mean absolute error of the sensor against the reference over the range of the reference [%]."""
    ref = r["reference"][m]
    return float(np.mean(np.abs(r["x_sensor"][m] - ref)) / np.ptp(ref) * 100)


# ----------------------------------------------------------------------------- voltage drop

@experiment("ch6-voltage-drop", "Voltage lost on the sensing element at +/-6 um: charge amplifier, capacitor "
                                "insertion, GDCDE (ch6 table)")
def voltage_drop(quick: bool = False, seed: int = 0) -> ExperimentResult:
    twin = Twin(TUBE)
    cycles = 3 if quick else 5
    out = {}
    drives = {"chargeamp": charge_amplifier(twin), "capins": CapacitorInsertion(CAPINS_C),
              "gdcde": sensorless("gdcde", twin, seed)}
    for f in (5.0, 10.0, 20.0, 50.0):
        shape = sg.sine(cycles / f, TS, f, AMPLITUDE)
        for name, drive in drives.items():
            r, _ = calibrated_run(twin, drive, shape, 2 * AMPLITUDE, TS, seed, (cycles - 2) / f)
            m = window(r, (cycles - 2) / f)
            if name == "chargeamp":
                drop = r["native_reference"][m]          # the voltage across C_s equals V_ref (ideal op-amp)
            elif name == "capins":
                drop = r["v_amp"][m] - r["v_piezo"][m]
            else:
                drop = r["vs"][m]
            v_drop = float(np.ptp(drop) / 2)
            v_out = float(np.ptp(r["v_amp"][m]) / 2) if name != "chargeamp" else v_drop + float(np.ptp(r["v_piezo"][m]) / 2)
            out[f"drop_v_{name}_{tag(f)}"] = v_drop
            out[f"drop_pct_{name}_{tag(f)}"] = v_drop / v_out * 100
    pub_v = {"chargeamp": (26.0, 14.9, 10.4, 8.83), "capins": (82.5,) * 4,
             "gdcde": (0.4147, 0.8294, 1.6588, 4.1469)}
    pub_p = {"chargeamp": (30.0, 19.0, 14.0, 12.8), "capins": (57.0,) * 4, "gdcde": (0.69, 1.36, 2.69, 6.01)}
    published = {}
    for name in pub_v:
        for j, f in enumerate((5.0, 10.0, 20.0, 50.0)):
            published[f"drop_v_{name}_{tag(f)}"] = pub_v[name][j]
            published[f"drop_pct_{name}_{tag(f)}"] = pub_p[name][j]
    notes = ["Each drive's amplitude is scaled until the capacitive sensor's range is 12 um (+/-6 um); drop = half "
             "the peak-to-peak voltage over the last 2 cycles across C_s (= V_ref), the 10 nF capacitor or R_s "
             "(the GDCDE's V_s, fused drive at Rs = 20 kOhm); % of the amplifier output amplitude (the charge "
             "amplifier's output is V_p + V_Cs).",
             f"The charge amplifier: C_s = 78 nF, R2 C_s = R1 C_p with a {CA_CORNER_HZ} Hz DC-feedback corner; above "
             "the corner its drop is q/C_s, flat in frequency. The thesis's drops rise below 20 Hz (26 V at 5 Hz), "
             "which its own numbers put near a 14 Hz corner of the DC path: the twin follows it at 20 and 50 Hz only.",
             "The GDCDE's drop grows with frequency (i = C dV/dt): the tube's electrode capacitance sets it."]
    return ExperimentResult("ch6-voltage-drop", "Voltage drop on the sensing element", out, published, notes,
                            {"ts_s": TS, "cycles": cycles, "range_um": 2 * AMPLITUDE * UM, "c_sense_f": CA_CS,
                             "c_series_f": CAPINS_C}, twins=[twin])


# ----------------------------------------------------------------------------- loop corner

@experiment("ch6-loop-corner", "Corner of the GDCDE displacement loop, ch6 eq 20, closed form and on the twin")
def loop_corner(quick: bool = False, seed: int = 0) -> ExperimentResult:
    c, rs = 8.5e-9, 50e3
    corner = atube.loop_corner_rad_s(rs, c)
    # the twin's loop: GDCDE alone on the ideal 8.5 nF electrode through 50 kOhm (ideal amplifier and ADC)
    twin = Twin(TUBE, {"sensing.sensing_resistor": rs, "amplifier.output_resistance": 0.0,
                       "sensing.adc_input_resistance": 1e15}).ideal_capacitor()
    kc = 2e7
    drive = SensorlessDrive("gdcde", kc=kc)
    k = drive.charge_gain(twin)
    closed = atube.loop_corner_rad_s(twin.derived()["r_total"], twin.derived()["c_free"], kc, k)
    ts = 2e-7
    n = int(round(20 / closed / ts))
    step = 0.2e-6
    r = simulate(twin, drive, np.full(n, step), ts=ts, seed=None)
    d = r["drive_aux"]
    t63 = float(np.interp(1 - math.exp(-1), d / d[-1], r.time))
    x = r["x"]
    t63x = float(np.interp(1 - math.exp(-1), x / x[-1], r.time))
    out = {"corner_rad_s": corner, "corner_hz": corner / (2 * math.pi), "twin_closed_form_rad_s": closed,
           "twin_corner_rad_s": 1.0 / t63, "twin_corner_x_rad_s": 1.0 / t63x,
           "twin_corner_error_pct": (1.0 / t63 / closed - 1) * 100}
    notes = ["corner_rad_s: eq 20 at Kc = 0, 1/(Rs C) with C = 8.5 nF and Rs = 50 kOhm; the thesis's 2352 is rad/s "
             "(its text calls it a frequency; 374.5 Hz).",
             f"Twin: GDCDE alone at Kc = {kc:g} V/m on the ideal-capacitor tube (8.5 nF, Rs = 50 kOhm, no output "
             "or ADC input resistance), Ts = 0.2 us; corner = 1 / (time to 63.2 % of the estimate's step response), "
             "against eq 20 (1 + Kc K C) / (R_T C) with the twin's R_T, C and K."]
    return ExperimentResult("ch6-loop-corner", "GDCDE loop corner", out,
                            {"corner_rad_s": 2352.0, "corner_hz": 374.5}, notes,
                            {"c_f": c, "rs_ohm": rs, "kc_v_per_m": kc, "ts_s": ts}, twins=[twin])


# ----------------------------------------------------------------------------- lowest frequency

def linear(r, m) -> float:
    """Largest deviation of the sensor's displacement from its best straight line in the reference [% of range]."""
    return M.max_abs_error_pct(r["reference"][m], r["x_sensor"][m], "affine")


LOWEST_SYSTEMS = ("chargeamp", "gdcde", "ann", "fused")


def _lowest_grid(quick: bool) -> tuple:
    """The frequencies searched downwards [Hz] and the cycles run at each."""
    grid = (5.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05) if quick else \
        (10.0, 5.0, 2.0, 1.0, 0.5, 0.2, 0.1, 0.05, 0.04, 0.02, 0.01)
    return grid, (1.5 if quick else 2.5)


def lowest_part(system: str, quick: bool = False, seed: int = 0) -> dict:
    """One system's search of the grid, downwards: its lowest passing frequency [Hz] (NaN if none) and the
    deviation at each frequency run [% of range] (a part of ch6-lowest-frequency; the systems are independent)."""
    grid, cycles = _lowest_grid(quick)
    twin = Twin(TUBE)
    lowest, dev = math.nan, {}
    for f in grid:
        r, m = _run(system, "sine", f, cycles, seed, twin)
        e = linear(r, m)
        dev[f"linear_dev_pct_{system}_{tag(f)}"] = e
        if e > LINEAR_PCT:
            if not math.isnan(lowest):
                break                # the first failure below a pass ends the search
            continue
        lowest = f
    return {"lowest": lowest, "dev": dev}


@split_experiment("ch6-lowest-frequency", "Lowest frequency of linear operation: charge amplifier, GDCDE, ANN, "
                  "fused", lambda quick: LOWEST_SYSTEMS, lowest_part)
def lowest_frequency(parts: dict, quick: bool = False, seed: int = 0) -> ExperimentResult:
    """The lowest linear frequency of each system from its part (:func:`lowest_part`)."""
    grid, cycles = _lowest_grid(quick)
    twin = Twin(TUBE)
    out, dev = {}, {}
    for system in LOWEST_SYSTEMS:
        out[f"lowest_hz_{system}"] = parts[system]["lowest"]
        dev.update(parts[system]["dev"])
    out.update(dev)
    literature = {"fleming_moheimani_2004": 2.0, "yi_veillette_2005": 1.0, "fleming_moheimani_2005": 0.8,
                  "ru_2008": 1.0}
    published = {"lowest_hz_chargeamp": literature["fleming_moheimani_2005"], "lowest_hz_fused": 0.04}
    notes = [f"Criterion: the largest deviation of the sensor's displacement from its least-squares straight line "
             f"in the reference, over the last cycle, at most {LINEAR_PCT} % of range; +/-6 um sines from rest, "
             f"{cycles} cycles; the grid is searched downwards from {grid[0]:g} Hz and stops at the first failure "
             f"below the first pass (lowest_hz is the last pass, NaN if none passes; a system failing at the top, like "
             f"the ANN alone at 5 Hz, keeps searching down).",
             f"chargeamp: the DC-feedback grounded-load charge amplifier, C_s = 78 nF, corner {CA_CORNER_HZ} Hz; "
             "the literature's lowest linear frequencies (Fleming & Moheimani 2004: 2 Hz, Yi & Veillette 2005: 1 Hz, "
             "Fleming & Moheimani 2005: 0.8 Hz, Ru et al. 2008: 1 Hz) are in params['literature_lowest_hz']; "
             "'published' puts the grounded-load circuit's (Fleming & Moheimani 2005) beside chargeamp and the "
             "thesis's 0.04 Hz beside fused.",
             "linear_dev_pct_<system>_f<f>: the deviation at each frequency run."]
    return ExperimentResult("ch6-lowest-frequency", "Lowest frequency of linear operation", out, published, notes,
                            {"grid_hz": list(grid), "cycles": cycles, "criterion_pct": LINEAR_PCT, "ts_s": TS,
                             "literature_lowest_hz": literature}, twins=[twin])


# ----------------------------------------------------------------------------- tracking

FREQS = (0.05, 0.1, 0.5, 1.0, 5.0, 10.0, 20.0, 50.0)


def _tracking_shapes(quick: bool) -> tuple:
    return ("sine",) if quick else ("sine", "triangle")


def tracking_part(shape: str, quick: bool = False, seed: int = 0) -> dict:
    """Every system at every frequency of :data:`FREQS` for one reference shape (a part of ch6-tracking): the
    MAE [% of range] and, for sines, the traces, the open loop's gain and phase and the 5 Hz loops of the figures."""
    twin = Twin(TUBE)
    suffix = "" if shape == "sine" else "_tri"
    out, traces, loops, bode = {}, {}, {}, {}
    for f in FREQS:
        cycles = (1 if f <= 0.1 else 2) if quick else (2 if f < 1 else 4)
        for system in ESTIMATORS + ("open",):
            r, m = _run(system, shape, f, cycles, seed, twin)
            out[f"mae_pct_{system}_{tag(f)}{suffix}"] = mae_pct(r, m)
            if shape == "sine":
                traces[(system, f)] = (r.time[m], r["reference"][m], r["x_sensor"][m])
                if system == "open":
                    bode[f] = (M.gain_ratio(r["v_amp"][m], r["x_sensor"][m], f, TS),
                               M.phase_lag_deg(r["v_amp"][m], r["x_sensor"][m], f, TS))
                if f == 5.0 and system in ("open", "fused"):
                    loops[system] = (r["v_amp"][m], r["reference"][m], r["x_sensor"][m])
    return {"out": out, "traces": traces, "loops": loops, "bode": bode}


@split_experiment("ch6-tracking", "Tracking +/-6 um sines and triangles closed on the GDCDE, the ANN, the fusion; "
                  "open loop", _tracking_shapes, tracking_part)
def tracking(parts: dict, quick: bool = False, seed: int = 0) -> ExperimentResult:
    """ch6 section 5.3 tracking from one part per reference shape (:func:`tracking_part`)."""
    twin = Twin(TUBE)
    shapes = _tracking_shapes(quick)
    out, traces, loops, bode = {}, {}, {}, {}
    for shape in shapes:
        out.update(parts[shape]["out"])
        traces.update(parts[shape]["traces"])
        loops.update(parts[shape]["loops"])
        bode.update(parts[shape]["bode"])
    fused = [out[f"mae_pct_fused_{tag(f)}"] for f in FREQS]
    out["mae_pct_fused_min"] = float(min(fused))
    out["mae_pct_fused_max"] = float(max(fused))
    notes = ["MAE: mean |sensor displacement - reference| over the last cycle (the whole record for a single "
             "cycle), % of the reference's range; +/-6 um from rest. mae_pct_<estimator>_f<f> are sines, the "
             "suffix _tri triangles (full run only); 'open' is the voltage drive at the small-signal gain.",
             "The thesis gives only the band: 0.5 % to 2 % across its frequencies (published min and max of the fused "
             "system).",
             "ANN alone at Kc = 5 V/um (module docstring); GDCDE alone and fused at 230 V/um; Ts = 10 us."]

    def figures():
        from ..report.figures import frequency_response_figure, loops_figure, tracking_figure
        fs = sorted(bode)
        return {"tracking": tracking_figure(traces),
                "loops_5hz": loops_figure([(loops["open"][0], loops["open"][2], "open loop, 5 Hz", "V"),
                                           (loops["fused"][0], loops["fused"][2], "fused, 5 Hz: against V_amp", "V"),
                                           (loops["fused"][1], loops["fused"][2], "fused, 5 Hz", "m")]),
                "open_loop_response": frequency_response_figure(fs, [bode[f][0] for f in fs], [bode[f][1] for f in fs],
                                                                "Open-loop tube: x_sensor / V_amp (twin)")}
    return ExperimentResult("ch6-tracking", "Sensorless tracking", out,
                            {"mae_pct_fused_min": 0.5, "mae_pct_fused_max": 2.0}, notes,
                            {"freqs_hz": list(FREQS), "shapes": list(shapes), "ts_s": TS, "kc_v_per_m": KC,
                             "ann_kc_v_per_m": ANN_KC_FRACTION * twin.volts_per_metre,
                             "k_m_per_c": charge_gain(seed)}, figures, twins=[twin])


# ----------------------------------------------------------------------------- the ANN

@experiment("ch6-ann", "Training and validation errors of the ANN of ch6 section 5 (one-step and free run)")
def ann_errors(quick: bool = False, seed: int = 0) -> ExperimentResult:
    model = trained_ann()
    train, val = records(seed)
    first = model.spec.first_index
    out = {}
    for name, recs in (("train", train), ("val", [val])):
        for mode in ("onestep", "freerun"):
            err, rng = [], []
            for rec in recs:
                p = model.predict(rec.u, rec.y, steps_ahead=1) if mode == "onestep" else model.predict(rec.u, rec.y[:first])
                err.append(np.abs(p[first:] - rec.y[first:]))
                rng.append(np.ptp(rec.y))
            e = float(np.mean(np.concatenate(err)))
            out[f"{name}_{mode}_mae_um"] = e * UM
            out[f"{name}_{mode}_mae_pct"] = float(np.mean([np.mean(a) / g for a, g in zip(err, rng)]) * 100)
    notes = ["The model of the model file experiments/models/ch6-ann (ch6_ann.train_and_save: semi-linear ANN, "
             "5 sigmoid + 1 linear neurons, r_v = r_d = 7, t_d = 1 ms, LM), evaluated on records made afresh with "
             "this seed: 20, 40, 60 V triangles at 0.1 and 0.5 Hz, 10 s; 40 V at 0.5 Hz is the validation record.",
             "MAE over each record after the first_index samples; % is of each record's range, averaged over records."]
    return ExperimentResult("ch6-ann", "ANN training and validation errors", out, {}, notes,
                            {"hidden": 5, "input_lags": 7, "output_lags": 7, "delay": 1, "dt_s": model.dt},
                            twins=[Twin(TUBE)])  # the records of ch6_ann.records are made on the tube as shipped
