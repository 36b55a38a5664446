"""Chapters 2 and 3 on the stack twin: creep, hysteresis, triangle errors, charge-displacement phase,
SNR of the sensing voltage, voltage drops, DCA bandwidth and the sensing-resistor rule.
"""
from __future__ import annotations

import numpy as np

from .. import metrics as M
from ..analysis import dca as adca
from ..analysis import sensing as asens
from ..drive import DCA, CapacitorInsertion, ChargeAmplifier, VoltageDrive
from .. import signals as sg
from ..engine.runner import simulate
from ..plant.twin import Twin
from .base import ExperimentResult, experiment
from .common import calibrated_run, dca_for, steps, window

STACK = "nec-ae0505d44h40"
UM = 1e6


@experiment("ch2-creep-step", "Creep after a 40 V step, voltage drive vs DCA (ch2 Fig 2.4)")
def creep_step(quick: bool = False, seed: int = 0) -> ExperimentResult:
    twin = Twin(STACK)
    ts = twin.sample_time
    duration = 6.0
    ramp = 2e-3
    t = np.arange(steps(duration, ts)) * ts
    v = 40.0 * np.clip(t / ramp, 0.0, 1.0)
    rv = simulate(twin, VoltageDrive(), v, ts=ts, seed=seed)
    x = rv["x_sensor"]
    final = float(np.mean(x[t >= duration - 0.05]))
    settle = M.settling_time(t[t >= ramp], x[t >= ramp], 0.01, final) + 0.0
    creep_v = (np.interp(5.0, t, x) - np.interp(0.1, t, x)) / final * 100
    # DCA: a charge step to the charge the voltage drive had delivered at 0.1 s
    q_step = float(np.interp(0.1, t, rv["q_delivered"]))
    dca = dca_for(twin, ts, seed)
    rq = simulate(twin, dca, q_step * np.clip(t / ramp, 0.0, 1.0), ts=ts, seed=seed)
    xq = rq["x_sensor"]
    final_q = float(np.mean(xq[t >= duration - 0.05]))
    creep_q = (np.interp(5.0, t, xq) - np.interp(0.1, t, xq)) / final_q * 100
    metrics = {"voltage_final_um": final * UM, "voltage_settle_1pct_s": settle, "voltage_creep_pct": creep_v,
               "dca_final_um": final_q * UM, "dca_creep_pct": creep_q}
    notes = ["'Step' is a 2 ms ramp to 40 V (an ideal step through 55 Ohm would drive V_s beyond the ADC range).",
             "Settling: time after the ramp from which the strain-gauge displacement stays within 1 % of its "
             "mean over the last 50 ms of a 6 s record; creep: change between 0.1 s and 5 s, % of final.",
             "The DCA step is to the charge the voltage drive had delivered at 0.1 s; its displacement change "
             "includes the leakage and the DCA's residual offset drift."]

    def figures():
        from ..report.figures import creep_figure
        return {"creep": creep_figure(t, x, xq)}
    return ExperimentResult("ch2-creep-step", "Creep after a 40 V step", metrics,
                            {"voltage_final_um": 11.5, "voltage_settle_1pct_s": 4.5}, notes,
                            {"ts_s": ts, "duration_s": duration, "ramp_s": ramp}, figures,
                            twins=[twin])


def _loop_runs(twin: Twin, shape: np.ndarray, target: float, ts: float, seed: int, t_an: float):
    rv, _ = calibrated_run(twin, VoltageDrive(), shape, target, ts, seed, t_an)
    rq, _ = calibrated_run(twin, dca_for(twin, ts, seed), shape, target, ts, seed, t_an)
    return rv, rq


@experiment("ch3-hysteresis-10hz", "Hysteresis at 10 Hz, 11.54 um range, voltage drive vs DCA (ch3 Fig 4)")
def hysteresis_10hz(quick: bool = False, seed: int = 0) -> ExperimentResult:
    twin = Twin(STACK)
    ts = twin.sample_time
    rng = 11.54e-6
    f = 10.0
    cycles = 3 if quick else 5
    shape = sg.sine(cycles / f, ts, f, rng / 2, offset=rng / 2, phase=-np.pi / 2)
    t_an = (cycles - 2) / f
    rv, rq = _loop_runs(twin, shape, rng, ts, seed, t_an)
    out = {}
    for name, r in (("voltage", rv), ("dca", rq)):
        m = window(r, t_an)
        h = M.max_hysteresis_pct(r["reference"][m], r["x_sensor"][m])
        out[f"{name}_max_hysteresis_pct"] = h
        out[f"{name}_max_hysteresis_nm"] = h / 100 * float(np.ptp(r["x_sensor"][m])) * 1e9
    out["reduction_pct"] = (1 - out["dca_max_hysteresis_pct"] / out["voltage_max_hysteresis_pct"]) * 100
    published = {"voltage_max_hysteresis_pct": 1598 / 11540 * 100, "dca_max_hysteresis_pct": 144 / 11540 * 100,
                 "voltage_max_hysteresis_nm": 1598.0, "dca_max_hysteresis_nm": 144.0, "reduction_pct": 91.0}
    notes = ["Hysteresis: the largest vertical gap between the rising and falling branches of the strain-gauge "
             "displacement against the reference, % of the displacement range, over the last 2 cycles.",
             "Each drive's amplitude is scaled until the measured range is 11.54 um; the sine runs from 0 to the "
             "range (positive voltages, as the E-865's -20 V rail allows)."]

    def figures():
        from ..report.figures import loops_figure
        mv, mq = window(rv, t_an), window(rq, t_an)
        return {"loops": loops_figure([(rv["v_amp"][mv], rv["x_sensor"][mv], "voltage drive", "V"),
                                        (rq["reference"][mq], rq["x_sensor"][mq], "DCA", "m")])}
    return ExperimentResult("ch3-hysteresis-10hz", "Hysteresis at 10 Hz", out, published, notes,
                            {"freq_hz": f, "range_um": rng * UM, "cycles": cycles, "ts_s": ts}, figures,
                            twins=[twin])


@experiment("ch3-triangle-errors", "Maximum error for 5 Hz triangles of 4, 8, 20 um (ch3 Table 1)")
def triangle_errors(quick: bool = False, seed: int = 0) -> ExperimentResult:
    twin = Twin(STACK)
    ts = twin.sample_time
    f = 5.0
    cycles = 3 if quick else 4
    t_an = (cycles - 2) / f
    out, traces = {}, {}
    for um in (4, 8, 20):
        rng = um * 1e-6
        shape = sg.triangle(cycles / f, ts, f, rng / 2, offset=rng / 2, phase=-np.pi / 2)
        rv, rq = _loop_runs(twin, shape, rng, ts, seed, t_an)
        for name, r in (("voltage", rv), ("dca", rq)):
            m = window(r, t_an)
            out[f"{name}_max_error_pct_{um}um"] = M.max_abs_error_pct(r["reference"][m], r["x_sensor"][m], "affine")
            traces[(name, um)] = (r.time[m], r["reference"][m], r["x_sensor"][m])
        out[f"reduction_pct_{um}um"] = (1 - out[f"dca_max_error_pct_{um}um"] / out[f"voltage_max_error_pct_{um}um"]) * 100
    published = {"voltage_max_error_pct_4um": 3.35, "voltage_max_error_pct_8um": 5.02,
                 "voltage_max_error_pct_20um": 7.18, "dca_max_error_pct_4um": 0.76, "dca_max_error_pct_8um": 0.52,
                 "dca_max_error_pct_20um": 0.64, "reduction_pct_4um": 77.15, "reduction_pct_8um": 89.54,
                 "reduction_pct_20um": 91.14}
    notes = ["Error: the strain-gauge displacement minus the least-squares affine map of the reference "
             "(a calibrated gain and offset), largest absolute value over the last 2 cycles, % of the range.",
             "Triangles run from 0 to the range; amplitudes are scaled until the measured range matches."]

    def figures():
        from ..report.figures import triangle_figure
        return {"triangles": triangle_figure(traces)}
    return ExperimentResult("ch3-triangle-errors", "Triangle tracking errors", out, published, notes,
                            {"freq_hz": f, "cycles": cycles, "ts_s": ts}, figures, twins=[twin])


@experiment("ch3-charge-displacement", "Displacement against charge at 1, 20, 100, 500 Hz under the DCA (ch3 Figs 6-7)")
def charge_displacement(quick: bool = False, seed: int = 0) -> ExperimentResult:
    twin = Twin(STACK)
    ts = twin.sample_time
    dca = dca_for(twin, ts, seed)
    out, loops = {}, {}
    for f in (1, 20, 100, 500):
        cycles = 2 if f == 1 else (4 if quick else 6)
        shape = sg.sine(cycles / f, ts, f, 1e-6, offset=1e-6, phase=-np.pi / 2)
        r = simulate(twin, dca, shape, reference_kind="displacement", ts=ts, seed=seed)
        m = window(r, (cycles - 1) / f if f > 1 else 1.0)
        q = r["drive_aux"][m]
        out[f"phase_lag_deg_f{f}"] = M.phase_lag_deg(q, r["x_sensor"][m], f, ts)
        out[f"actuator_phase_lag_deg_f{f}"] = M.phase_lag_deg(r["q_delivered"][m], r["x"][m], f, ts)
        loops[f] = (q, r["x_sensor"][m])
    notes = ["Phase of the strain-gauge displacement behind the DCA's measured charge (sine fits). "
             "actuator_phase_lag_* is the twin's true displacement behind the true delivered charge: "
             "in the twin most of the lag above 100 Hz comes from the strain-gauge conditioner's 2 kHz "
             "bandwidth and the amplifier, little from the actuator (34 kHz resonance); the thesis attributes "
             "it to the actuator (Goldfarb & Celanovic).", "Drive: +/-1 um sines about 1 um."]

    def figures():
        from ..report.figures import xy_figure
        return {"loops": xy_figure(loops, "measured charge [C]", "displacement [m]")}
    return ExperimentResult("ch3-charge-displacement", "Charge-displacement phase", out, {}, notes,
                            {"ts_s": ts}, figures, twins=[twin])


@experiment("ch3-snr", "SNR of the sensing voltage for Rs = 10, 200, 400 Ohm (ch5 Table 1, ch3 Fig 8)")
def snr(quick: bool = False, seed: int = 0) -> ExperimentResult:
    base = Twin(STACK)
    ts = 1e-4
    out = {}
    twins = []
    for rs in (10, 200, 400):
        twin = base.with_overrides({"sensing.sensing_resistor": float(rs)})
        twins.append(twin)
        for f in (0.01, 0.1, 1.0, 10.0):
            cycles = 1 if (quick or f < 0.1) else 2
            settle = max(np.ceil(8.0 * f) / f, 1.0 / f)  # whole periods, at least 8 s for the creep branches
            shape = sg.sine(settle + cycles / f, ts, f, 5e-6, offset=5e-6, phase=-np.pi / 2)
            r = simulate(twin, VoltageDrive(), shape, reference_kind="displacement", ts=ts, seed=seed)
            vs = r["vs_meas"][window(r, settle)]
            key = f"rs{rs}_f{_fname(f)}"
            out[f"snr_db_{key}"] = M.snr_db(vs, f, ts, n_harmonics=10)
            out[f"sinad_db_{key}"] = M.sinad_db(vs, f, ts)
    published = {"snr_db_rs10_f0p01": -20.91, "snr_db_rs10_f0p1": -18.94, "snr_db_rs10_f1": 3.92,
                 "snr_db_rs10_f10": 24.65, "snr_db_rs200_f0p01": -4.97, "snr_db_rs200_f0p1": 14.34,
                 "snr_db_rs200_f1": 34.27, "snr_db_rs200_f10": 40.98, "snr_db_rs400_f0p01": 0.15,
                 "snr_db_rs400_f0p1": 19.97, "snr_db_rs400_f1": 39.81, "snr_db_rs400_f10": 41.29}
    notes = ["SNR: power of the fitted fundamental of the ADC's V_s over the power of the rest, harmonics 2-11 "
             "excluded, at Ts = 0.1 ms, +/-5 um voltage-drive sines starting at rest (0 um, zero slope), whole periods."]
    return ExperimentResult("ch3-snr", "SNR of the sensing voltage", out, published, notes, {"ts_s": ts},
                            twins=[base, *twins])


def drop_signal(r) -> np.ndarray:
    """Voltage across everything between the amplifier and the piezo at each sample instant [V].

    Row n of ``v_amp`` is the output held over [t_n, t_n+1) and ``v_piezo`` the
    terminal voltage at t_n, so the drop at t_n is v_amp[n-1] - v_piezo[n]
    (comparing the same row would add one sample's change of the drive, 13 % of
    the DCA's drop at 75 Hz and 40 kHz). For a current-source drive it is the
    voltage across its sensing capacitor.
    """
    if r.params["drive"]["name"] in ("charge_amplifier", "comstock"):
        return np.asarray(r["v_sense_element"], dtype=float)
    v = np.asarray(r["v_amp"], dtype=float)
    out = np.empty_like(v)
    out[1:] = v[:-1] - r["v_piezo"][1:]
    out[0] = out[1]
    return out


def _fname(f: float) -> str:
    return (f"{f:g}").replace(".", "p")


@experiment("ch3-voltage-drop", "Voltage drop at +/-5 um: charge amplifier, capacitor insertion, DCA (ch3 Table 2)")
def voltage_drop(quick: bool = False, seed: int = 0) -> ExperimentResult:
    base = Twin(STACK)
    dca_twin = base.with_overrides({"sensing.sensing_resistor": 50.0})
    out = {}
    for f in (0.1, 1.0, 10.0, 75.0):
        ts = 1e-4 if f < 10 else base.sample_time
        cycles = 2
        shape = sg.sine(cycles / f, ts, f, 5e-6, offset=5e-6, phase=-np.pi / 2)
        runs = {"dca": simulate(dca_twin, dca_for(dca_twin, ts, seed), shape, reference_kind="displacement",
                                ts=ts, seed=seed),
                "capins": simulate(base, CapacitorInsertion(1e-6), shape, reference_kind="displacement", ts=ts,
                                   seed=seed),
                "chargeamp": simulate(base, ChargeAmplifier(30e-6), shape, reference_kind="displacement", ts=ts,
                                      seed=seed)}
        fn = _fname(f)
        for name, r in runs.items():
            m = window(r, (cycles - 1) / f)
            drop = drop_signal(r)[m]
            swing = r["v_amp"][m]
            vd = float(np.max(np.abs(drop - np.mean(drop))))
            out[f"drop_v_{name}_f{fn}"] = vd
            out[f"drop_pct_{name}_f{fn}"] = vd / float(np.max(np.abs(swing - np.mean(swing)))) * 100
    published = {}
    for f, ca, ci, dc in ((0.1, (2.72, 12), (51.42, 72), (0.01, 0.05)), (1.0, (2.41, 11), (52.38, 72), (0.02, 0.1)),
                          (10.0, (2.48, 11), (53.28, 72), (0.25, 1.2)), (75.0, (2.32, 11), (53.53, 72), (1.93, 8.8))):
        fn = _fname(f)
        for name, (v, p) in (("chargeamp", ca), ("capins", ci), ("dca", dc)):
            published[f"drop_v_{name}_f{fn}"] = v
            published[f"drop_pct_{name}_f{fn}"] = p
    notes = ["Drop: the largest AC part of the voltage between the amplifier and the piezo over the last period "
             "(sensing resistor, inserted capacitor, or sensing capacitor; see drop_signal), % of the AC "
             "amplitude of the amplifier output; the DC part (the offset a unipolar drive needs) is left out. "
             "+/-5 um sines about 5 um, from rest. DCA with Rs = 50 Ohm (ch3; ch5 prints 55 Ohm).",
             "Charge amplifier: ideal op-amp, Cs = 30 uF; capacitor insertion: 1 uF in series."]
    return ExperimentResult("ch3-voltage-drop", "Voltage drop", out, published, notes, {}, twins=[base, dca_twin])


@experiment("ch3-dca-bandwidth", "DCA closed loop of ch3 eq 10 at 3.4 uF, 100 Ohm, 40 kHz, and on the twin")
def dca_bandwidth(quick: bool = False, seed: int = 0) -> ExperimentResult:
    c, r, ts = 3.4e-6, 100.0, 1 / 40e3
    twin = Twin(STACK, {"sensing.sensing_resistor": r, "sensing.protection_resistor": 0.0,
                        "sensing.adc_input_resistance": 1e15, "amplifier.output_resistance": 0.0,
                        "actuator.capacitance": c}).ideal_capacitor()
    drive = DCA(adc_timing="after_update", gain_fraction=0.5)
    k = drive.gain(twin, ts)
    g, p = adca.frequency_response(c, r, ts, k, [10e3])
    bw = adca.bandwidth_hz(c, r, ts, k)
    k_min, k_max = adca.stable_gain_range(c, r, ts)
    dc = adca.dc_gain(c, r, ts, k)
    sim_bw, sim_pts = _sim_bandwidth(twin, drive, ts, bw, quick)
    out = {"gain_db_f10000": float(g[0]), "phase_deg_f10000": float(p[0]), "dc_gain": dc, "k_v_per_c": k,
           "k_min_stable": k_min, "k_max_stable": k_max, "bandwidth_hz": bw, "sim_bandwidth_hz": sim_bw,
           "sim_vs_closed_form_pct": (sim_bw / bw - 1) * 100}
    notes = ["k is half the deadbeat gain a R_T/Ts (the thesis does not give its k; with k above the deadbeat "
             "gain the pole is negative and the gain rises toward Nyquist, so there is no -3 dB bandwidth).",
             "The thesis's '0 dB and ~0 phase up to 10 kHz' cannot hold for eq 10: at fs/4 the phase of any "
             "stable first-order loop lies between -45 and -135 degrees (see phase_deg_f10000).",
             "sim_bandwidth_hz: -3 dB (relative to low frequency) of the twin's delivered charge against the "
             "desired charge, twin reduced to an ideal 3.4 uF capacitor, ideal converters, ADC sampled just "
             "after the DAC update (the timing eqs 7-8 assume)."]
    return ExperimentResult("ch3-dca-bandwidth", "DCA bandwidth", out, {}, notes,
                            {"c_f": c, "rs_ohm": r, "ts_s": ts, "sim_points": sim_pts}, twins=[twin])


def _sim_gain(twin, drive, ts, f) -> float:
    cycles = 20
    n = max(steps(cycles / f, ts), 200)
    t = np.arange(n) * ts
    q = 1e-6 * np.sin(2 * np.pi * f * t)
    r = simulate(twin, drive, q, ts=ts, seed=None)
    m = t >= t[-1] / 2
    return M.gain_ratio(q[m], r["q_delivered"][m], f, ts)


def _sim_bandwidth(twin, drive, ts, guess, quick):
    g0 = _sim_gain(twin, drive, ts, 10.0)
    target = g0 / np.sqrt(2) if False else g0 * 10 ** (-3 / 20)
    lo, hi = guess * 0.5, min(guess * 1.5, 0.49 / ts)
    pts = []
    for _ in range(12 if quick else 20):
        mid = np.sqrt(lo * hi)
        gm = _sim_gain(twin, drive, ts, mid)
        pts.append([mid, gm / g0])
        if gm > target:
            lo = mid
        else:
            hi = mid
    return float(np.sqrt(lo * hi)), pts


@experiment("ch3-sensing-resistor", "Choosing the sensing resistor: 25 um at 100 Hz, 30 dB (ch3 section 3.6)")
def sensing_resistor(quick: bool = False, seed: int = 0) -> ExperimentResult:
    twin = Twin(STACK)
    a = twin.preset.values["actuator"]
    cpm = a["capacitance"] * a["rated_voltage"] / a["stroke_at_rated_voltage"]
    s = twin.preset.values["sensing"]
    rs = asens.choose_sensing_resistor(25e-6, 100.0, cpm, twin.value("adc.range"), s["protection_resistor"],
                                       s["adc_input_resistance"])
    noise = twin.value("adc.noise")
    fmin = asens.min_frequency_for_snr(rs, 30.0, 5e-6, cpm, noise)
    out = {"rs_ohm": rs, "min_frequency_hz": fmin, "charge_per_metre_c_per_m": cpm, "adc_noise_v": noise}
    notes = ["Largest Rs whose peak V_s = R_T 2 pi f q stays inside +/-10 V for a 25 um amplitude at 100 Hz, "
             "with the datasheet's small-signal charge per metre (3.4 uF x 150 V / 42 um).",
             "Lowest frequency at which a +/-5 um sine gives 30 dB on V_s against the preset's ADC noise."]
    return ExperimentResult("ch3-sensing-resistor", "Sensing resistor rule", out,
                            {"rs_ohm": 50.0, "min_frequency_hz": 3.0}, notes, {}, twins=[twin])
