"""Chapter 5 on the stack twin: the DCA's drift and its remedies, the model-based drift correction.

The DCA runs at Ts = 1e-4 s (ch5). The charge model maps the piezo voltage
V_p = V_o - V_s (ch5 section 3, as the DSP computes it) to the charge the DCA
measures, at the loop rate Ts. (The drive also runs a model at a slower
interval M Ts, held between updates; but held at 1 ms the model alone,
w_a = 0, closes the DCA's loop on a charge updated every 10 samples, and with
the DCA's gain, k C = 1.6 > 1 per update, that loop is unstable.) It is trained on the twin as ch5 section 3.1 trains it: triangles of
+/-20 V at +/-80, 800 and 8000 V/s and a 1-100 Hz chirp of +/-20 V, 2 s each,
under voltage drive, the charge integrated from the sensing voltage after the
start-up auto-zero.

Drift sources are preset fields: ``adc.offset`` (on by default), ``adc.offset_drift``
[V/s] and ``adc.bias_current`` [A] (off by default; ``overrides`` of :func:`twin` and of
ch5-drift switch them on), and the piezo's leakage.
"""
from __future__ import annotations

import functools
from typing import Mapping

import numpy as np

from ..analysis import fusion as afusion
from ..drive import DCA, FusedDCA, LeakyDCA, LowPassBiasDCA, ResetDCA, VoltageDrive
from .. import signals as sg
from ..errors import PiezoValueError, require_positive
from ..engine.runner import simulate
from ..plant import electronics as el
from ..plant.twin import Twin
from .base import ExperimentResult, experiment
from .common import auto_zero_offset

STACK = "nec-ae0505d44h40"
UM = 1e6
TS = 1e-4            # ch5: 10 kHz loop
MODEL_DT = 1e-4      # the charge model runs at the loop rate (module docstring)
RANGE = 10e-6        # +/-5 um [m]
CENTRE = 5e-6        # the stack's amplifier reaches -20 V only: the +/-5 um swing sits on a 5 um offset [m]
TRAIN_AMPLITUDE = 20.0   # [V]
TRAIN_CENTRE = 15.0      # [V]: covers -5..35 V, the piezo voltages of 0..10 um under the DCA
TRAIN_SLOPES = (80.0, 800.0, 8000.0)   # [V/s]
TRAIN_SEGMENT = 2.0      # [s]
LPF_CUTOFF = 0.5         # [Hz]
LEAKY_EPS = np.pi        # [1/s] (corner 0.5 Hz, the LPF's)


def twin(overrides: Mapping | None = None) -> Twin:
    """The stack twin with its drift sources (``adc.offset`` from the preset; ``overrides`` add or change fields)."""
    return Twin(STACK, dict(overrides or {}))


# ---------------------------------------------------------------------------
# the charge model (ch5 section 3.1)
# ---------------------------------------------------------------------------
def _ramp_to(level: float, ts: float, duration: float = 0.1) -> np.ndarray:
    n = max(int(round(duration / ts)), 2)
    return level * 0.5 * (1.0 - np.cos(np.pi * np.arange(n) / n))


def training_signal(ts: float) -> tuple[np.ndarray, list[slice]]:
    """Amplifier voltage [V] of the training run and the slice of each 2 s record.

    Each record (three slope triangles, then the chirp) is +/-20 V about 15 V and
    is preceded by a 0.1 s raised-cosine ramp from 0 V to the centre; the
    twin rests at 0 V between records for 0.2 s.
    """
    parts, slices, n = [], [], 0
    records = [sg.slope_triangle(TRAIN_SEGMENT, ts, s, TRAIN_AMPLITUDE, offset=TRAIN_CENTRE) for s in TRAIN_SLOPES]
    records.append(sg.chirp(TRAIN_SEGMENT, ts, 1.0, 100.0, TRAIN_AMPLITUDE, offset=TRAIN_CENTRE))
    for rec in records:
        ramp = _ramp_to(TRAIN_CENTRE, ts)
        rest = np.zeros(int(round(0.2 / ts)))
        parts += [rest, ramp, rec, ramp[::-1]]
        start = n + rest.size + ramp.size
        slices.append(slice(start, start + rec.size))
        n += rest.size + 2 * ramp.size + rec.size
    return np.concatenate(parts), slices


def dsp_records(res, ts: float, offset: float, every: int, gain: float,
                r_t: float) -> tuple[np.ndarray, np.ndarray]:
    """What the DSP knows of a run, at the model rate: V_p = V_o[k-1] - V_s[k] [V] and its measured charge [C].

    V_o is the amplifier output commanded (DAC times gain), V_s the ADC's
    sensing voltage; the charge is (Ts / R_T) sum (V_s - offset) (ch5 eq 5).
    Every ``every``-th loop sample is kept, as the drive feeds its model.
    """
    vs = res["vs_meas"]
    v_o = gain * np.concatenate(([0.0], res["dac"][:-1]))
    vp = v_o - vs
    q = np.cumsum(vs - offset) * ts / r_t
    return vp[::every], q[::every]


def charge_training_data(tw: Twin, ts: float = TS, seed: int = 0, model_dt: float = MODEL_DT):
    """The training records (u = V_p [V], y = measured charge [C]) at ``model_dt`` [s] from one voltage-drive run."""
    v, slices = training_signal(ts)
    offset = auto_zero_offset(tw, ts, seed)
    res = simulate(tw, VoltageDrive(), v, ts=ts, seed=seed)
    every = int(round(model_dt / ts))
    vp_all, q_all = dsp_records(res, ts, offset, 1, tw.value("amplifier.gain"), tw.derived()["r_total"])
    us, ys = [], []
    for s in slices:
        us.append(vp_all[s][::every].copy())
        ys.append(q_all[s][::every].copy())
    return us, ys, res


MAP_KINDS = ("arx", "semilinear", "sugeno")


def _estimator(kind: str, seed: int):
    from ..ident.arx import ARX
    from ..ident.narx import SugenoEstimator
    from ..ident.semilinear import SemiLinearANN
    if kind == "arx":
        return ARX()
    if kind == "semilinear":
        return SemiLinearANN(n_sigmoid=4, n_linear=1, max_epochs=60, seed=seed)
    if kind == "sugeno":
        return SugenoEstimator(radii=0.5)
    raise PiezoValueError(f"kind: expected one of {MAP_KINDS}, got {kind!r}")


def train_charge_model(tw: Twin, ts: float = TS, seed: int = 0, model_dt: float = MODEL_DT,
                       input_lags: int = 2, output_lags: int = 2, kind: str = "arx",
                       use_u_ext: bool = False, use_y_ext: bool = False, extremum_threshold: float = 0.5):
    """Fit the NARX charge model (ch5 section 3.1) on the twin; returns the fitted NarxModel (V_p [V] -> q [C]).

    Regressors V_p[k..k-input_lags] and q[k-1..k-output_lags]: the present and
    past piezo voltages and the model's own past charge (ch5 section 3.1). ``kind``
    names the map: "arx", "semilinear" (ANN of ch6 eq 23) or "sugeno" (fuzzy). ``use_u_ext`` /
    ``use_y_ext`` add the last-extremum features of V_p and q (ch4.2 eqs 4-5) with a turning-point band
    of ``extremum_threshold`` [V].
    """
    from ..ident.narx import NarxModel
    from ..ident.regressors import NarxSpec
    us, ys, _ = charge_training_data(tw, ts, seed, model_dt)
    spec = NarxSpec(input_lags=input_lags, output_lags=output_lags, delay=0, use_u_ext=use_u_ext,
                    use_y_ext=use_y_ext, extremum_threshold=extremum_threshold)
    model = NarxModel(spec, _estimator(kind, seed), dt=model_dt).fit(us, ys)
    model.set_signals("v_piezo", "V", "charge", "C")
    model.training_["source"] = "twin ch5 section 3.1 training run"
    return model


@functools.lru_cache(maxsize=4)
def _cached_model(seed: int, kind: str = "arx"):
    return train_charge_model(twin(), TS, seed, kind=kind)


def free_run(model, u: np.ndarray) -> np.ndarray:
    """The model's free run over ``u`` [V] from rest (zero history), as the drive runs it [C]."""
    first = model.spec.first_index
    return model.predict(np.concatenate((np.zeros(first), np.asarray(u, dtype=float))))[first:]


# ---------------------------------------------------------------------------
# long runs: recorded at a stride, few signals
# ---------------------------------------------------------------------------
LONG_SIGNALS = ("reference", "x_sensor", "v_amp", "drive_aux", "q_delivered", "dac", "vs_meas")


def long_run(tw: Twin, drive, native: np.ndarray, ts: float, seed: int, stride: int = 1,
             signals=LONG_SIGNALS) -> tuple[dict, list]:
    """Run ``drive`` on ``tw`` over the native reference, recording ``signals`` every ``stride`` samples.

    Returns ({name: array}, events). For runs of millions of samples, where a
    full record of every signal would not fit in memory.
    """
    from ..engine.loop import Record, closed_loop, scratch_for
    from ..engine.shape import shape_of
    from ..engine.runner import _events
    cp = tw.compile(ts, drive.plant_config())
    dparams = drive.params(tw, cp.ts)
    dstate = drive.init_state(dparams)
    st = cp.init_state()
    n = native.size
    rows = (n + stride - 1) // stride
    src = np.array([el.REC_NAMES.index(s) for s in signals], dtype=np.int64)
    rec = np.zeros((rows, src.size), order="F")
    evc = np.zeros(el.N_EV, dtype=np.int64)
    evf = np.zeros(el.N_EV)
    eve = np.zeros(el.N_EV)
    record = Record(rec, src, stride, evc, evf, eve)
    closed_loop(drive.tag(), shape_of(cp.eidx, cp.elec), np.ascontiguousarray(native, dtype=np.float64), dstate, dparams,
                cp.arrays, st, scratch_for(cp.arrays, -1 if seed is None else seed), record)
    out = {s: rec[:, k] for k, s in enumerate(signals)}
    out["time"] = np.arange(rows) * ts * stride
    return out, _events(evc, evf, eve, cp)


def time_to_rail(events) -> float | None:
    """Time of the first amplifier-rail event [s], or None."""
    for e in events:
        if e.kind == "rail":
            return e.time_first
    return None


# ---------------------------------------------------------------------------
# references and error measures
# ---------------------------------------------------------------------------
def displacement_calibration(tw: Twin, ts: float = TS, seed: int = 0) -> tuple[float, float]:
    """Affine map of the DCA's displacement reference, (gain, offset [m]), from a 10 Hz sine with the ADC offset off.

    The DCA's charge reference is the twin's small-signal charge per metre; at
    0-10 um the twin's charge-to-strain map is not through the origin at that
    slope (hysteresis elements slip, creep branches hold charge). Like an
    experimenter calibrating charge against the strain gauge once, the
    reference x_ref is sent as gain x_ref + offset so the DCA's 10 Hz sine lands
    on range and mean; the same map serves every drive and frequency.
    """
    quiet = tw.with_mechanisms(offset=False)
    ref = sg.sine(2.0, ts, 10.0, RANGE / 2, offset=CENTRE, phase=-np.pi / 2)
    res = simulate(quiet, DCA(), ref, reference_kind="displacement", ts=ts, seed=seed)
    m = res.time >= 1.0
    x, r = res["x_sensor"][m], ref[m]
    g = float(np.ptp(r) / np.ptp(x))
    off = float(np.mean(r) - g * np.mean(x))
    return g, off


def native(drive, tw: Twin, x_ref: np.ndarray, ts: float, cal: tuple[float, float]) -> np.ndarray:
    """The drive's charge reference [C] for displacement ``x_ref`` [m] through the calibration ``cal``."""
    return drive.reference_from_displacement(tw, cal[0] * x_ref + cal[1], ts)


def mae_pct(ref: np.ndarray, x: np.ndarray, span: float = RANGE) -> float:
    """Mean absolute error as % of the displacement range ``span`` [m]."""
    return float(np.mean(np.abs(x - ref)) / span * 100.0)


def slow_error(time: np.ndarray, ref: np.ndarray, x: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """The slow component of the displacement error: its mean over each whole period ``period`` [s]; (t [s], e [m])."""
    dt = time[1] - time[0]
    n = max(int(round(period / dt)), 1)
    m = (time.size // n) * n
    e = (x[:m] - ref[:m]).reshape(-1, n).mean(axis=1)
    t = time[:m].reshape(-1, n).mean(axis=1)
    return t, e


def drift_slope(t: np.ndarray, e: np.ndarray, t_stop: float | None) -> float:
    """Least-squares slope of the slow error e [m] against t [s] after 1 s and before ``t_stop`` [um/min]."""
    m = (t >= 1.0) & (t < (np.inf if t_stop is None else t_stop))
    if np.count_nonzero(m) < 3:
        return float("nan")
    return float(np.polyfit(t[m], e[m], 1)[0] * UM * 60.0)


# ---------------------------------------------------------------------------
# error statistics of ch5 section 4.3 and the fusion weight
# ---------------------------------------------------------------------------
def error_sequences(tw: Twin, cm, ts: float = TS, seed: int = 0,
                    duration: float = 2.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time [s], current error e_i [A] and model error e_m [C] per loop sample under a 10 Hz triangle.

    The plain DCA (no offset correction) runs a 10 Hz triangle over 0-10 um.
    Current error: the DSP's current V_s / R_T minus the true mean current of
    the sample, (q[k] - q[k-1]) / Ts with q the delivered charge (0 at k = 0).
    Model error: the model's free run on the V_p the DSP computes, minus q.
    """
    cal = displacement_calibration(tw, ts, seed)
    dca = DCA()
    x = sg.triangle(duration, ts, 10.0, RANGE / 2, offset=CENTRE, phase=-np.pi / 2)
    res = simulate(tw, dca, native(dca, tw, x, ts, cal), ts=ts, seed=seed)
    r_t = tw.derived()["r_total"]
    every = int(round(cm.dt / ts))
    vp, _ = dsp_records(res, ts, 0.0, 1, tw.value("amplifier.gain"), r_t)
    q = res["q_delivered"]
    e_i = np.concatenate(([0.0], res["vs_meas"][1:] / r_t - np.diff(q) / ts))
    qm = np.repeat(free_run(cm, vp[::every]), every)[:q.size]
    return res.time, e_i, qm - q


def error_statistics(tw: Twin, cm, ts: float = TS, seed: int = 0, duration: float = 2.0,
                     t_skip: float = 0.5) -> dict:
    """mu1, sigma1 [A] of the current error and mu2, sigma2 [C] of the model error (:func:`error_sequences`)
    over the samples after ``t_skip`` [s]."""
    t, e_i, e_m = error_sequences(tw, cm, ts, seed, duration)
    m = t >= t_skip
    m[0] = False
    return {"mu1": float(np.mean(e_i[m])), "sigma1": float(np.std(e_i[m])),
            "mu2": float(np.mean(e_m[m])), "sigma2": float(np.std(e_m[m])), "ts": ts}


def eq19_mse(w_a: float, ts: float, e_i: np.ndarray, e_m: np.ndarray, keep: np.ndarray) -> float:
    """MSE [C^2] of ch5 eq 19's error recursion e[k] = w_a (e[k-1] + Ts e_i[k]) + (1 - w_a) e_m[k] run on
    recorded error sequences (their colour kept, unlike eqs 29-31), over the samples ``keep``."""
    from scipy.signal import lfilter
    e = lfilter([1.0], [1.0, -w_a], w_a * ts * e_i + (1.0 - w_a) * e_m)
    return float(np.mean(e[keep] ** 2))


@functools.lru_cache(maxsize=4)
def _fusion_setup(seed: int) -> tuple:
    tw = twin()
    cm = _cached_model(seed)
    stats = error_statistics(tw, cm, TS, seed)
    w, mse = afusion.optimal_fusion_weight(**stats)
    return cm, stats, w, mse


W_GRID = (0.0, 0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.998, 0.999, 0.9995, 0.9999)


def simulated_mse(tw: Twin, cm, w_a: float, ts: float, seed: int, duration: float,
                  cal: tuple[float, float]) -> float:
    """MSE [C^2] of the fused charge against the delivered charge, 10 Hz triangle, over the second half of the run."""
    d = FusedDCA(cm, w_a)
    x = sg.triangle(duration, ts, 10.0, RANGE / 2, offset=CENTRE, phase=-np.pi / 2)
    res = simulate(tw, d, native(d, tw, x, ts, cal), ts=ts, seed=seed)
    m = res.time >= duration / 2
    e = res["drive_aux"][m] - res["q_delivered"][m]
    return float(np.mean(e * e))


@experiment("ch5-fusion-weight", "Optimal fusion weight from the error statistics, eqs 29-31 vs simulation "
            "(ch5 section 4.3, Fig 6)")
def fusion_weight(quick: bool = False, seed: int = 0) -> ExperimentResult:
    tw = twin()
    cm, stats, w_opt, mse_opt = _fusion_setup(seed)
    cal = displacement_calibration(tw, TS, seed)
    duration = 2.0 if quick else 4.0
    grid = np.array(W_GRID)
    mse_eq = np.array([afusion.fusion_error_stats(w, **stats)[2] for w in grid])
    mse_sim = np.array([simulated_mse(tw, cm, w, TS, seed, duration, cal) for w in grid])
    w_sim = float(grid[int(np.argmin(mse_sim))])
    mse_sim_opt = simulated_mse(tw, cm, w_opt, TS, seed, duration, cal)
    model_alone = float(stats["mu2"] ** 2 + stats["sigma2"] ** 2)
    below = grid < 0.999
    rel = np.abs(mse_sim[below] / mse_eq[below] - 1.0)
    # the same eq 19 on the twin's recorded (coloured) errors: where it follows the simulation and eqs 29-31
    # do not, the gap is the errors' colour, not the drive
    t_e, e_i, e_m = error_sequences(tw, cm, TS, seed, duration)
    mse_rec = np.array([eq19_mse(w, TS, e_i, e_m, t_e >= duration / 2) for w in grid])
    rel_rec = np.abs(mse_sim[below] / mse_rec[below] - 1.0)
    th = afusion.THESIS_CH5_STATS
    w_th, mse_th = afusion.optimal_fusion_weight(**th)
    metrics = {"mu1_a": stats["mu1"], "sigma1_a": stats["sigma1"], "mu2_c": stats["mu2"], "sigma2_c": stats["sigma2"],
               "w_a_optimal": w_opt, "mse_optimal_c2": mse_opt, "mse_optimal_simulated_c2": mse_sim_opt,
               "mse_model_alone_c2": model_alone, "mse_ratio_model_over_fused": model_alone / mse_opt,
               "w_a_optimal_simulated_grid": w_sim, "mse_eq_vs_sim_max_rel_diff_below_0p999": float(np.max(rel)),
               "mse_eq19_recorded_vs_sim_max_rel_diff_below_0p999": float(np.max(rel_rec)),
               "w_a_optimal_thesis_stats": w_th, "mse_optimal_thesis_stats_c2": mse_th}
    published = {"w_a_optimal": afusion.THESIS_CH5_PRINTED["w_a"], "mse_optimal_c2": afusion.THESIS_CH5_PRINTED["mse"],
                 "mse_model_alone_c2": afusion.THESIS_CH5_PRINTED["mse_model_alone"],
                 "mse_ratio_model_over_fused": 243.0, "w_a_optimal_thesis_stats": 0.9959,
                 "mse_optimal_thesis_stats_c2": 4.06e-14,
                 "mu1_a": th["mu1"], "sigma1_a": th["sigma1"], "mu2_c": th["mu2"], "sigma2_c": th["sigma2"]}
    notes = [
        "Statistics measured on the twin under a 10 Hz triangle of 0-10 um driven by the plain DCA at Ts = 1e-4 s "
        "(ch5 section 4.3): current error = (V_s / R_T) minus the true mean current of each sample (ADC offset, "
        "noise, quantisation and the rectangle rule of the integrator); model error = the charge model's free run "
        "on V_p = V_o - V_s minus the delivered charge.",
        "The thesis prints w_a = 0.9460 and MSE 4.76e-13 C^2, which do not follow from its own eqs 29-31 with its "
        "own statistics (eq 32's constant 1.68e-15 is (Ts mu1)^2, not (Ts sigma1)^2; its sigma2^2 term is printed "
        "as 1e-5): eqs 29-31 with the printed statistics give w_a_optimal_thesis_stats and "
        "mse_optimal_thesis_stats_c2 (0.9959, 4.06e-14).",
        "Eqs 29-31 assume white, independent errors; the model error of the twin is periodic (it follows the "
        "10 Hz loop), so the simulated MSE (the fused charge of the closed loop against the delivered charge, "
        "second half of each run) departs from the formula where the model's share (1 - w_a) is large: eq 19's "
        "low-pass (1 - w_a) / (1 - w_a z^-1) averages a white error down but passes a 10 Hz one whole while its "
        "corner (1 - w_a) / (2 pi Ts) is above 10 Hz (w_a below about 0.994). mse_eq19_recorded_c2 runs eq 19 on "
        "the recorded errors of the plain DCA's run (their colour kept): it follows the simulation within "
        f"{100 * float(np.max(rel_rec)):.0f} % below w_a = 0.999, where eqs 29-31 miss by {100 * float(np.max(rel)):.0f} %. "
        "Meeting 20 % with eqs 29-31 themselves would need a model error that is white (an error made of noise, "
        "not of the model's unmodelled hysteresis and creep).",
        "The twin's current error is dominated by the preset's 0.5 mV ADC offset (mu1 about 0.5 mV / R_T = 9 uA); "
        "the thesis's mu1 = -0.41 mA would be a 22 mV error on 55 Ohm."]
    params = {"w_grid": grid, "mse_eq_c2": mse_eq, "mse_sim_c2": mse_sim, "mse_eq19_recorded_c2": mse_rec, "duration_s": duration, "ts_s": TS,
              "model": FusedDCA(cm, w_opt).describe()["model"]}

    def figures():
        from ..report.figures import fusion_mse_figure
        return {"fusion_mse": fusion_mse_figure(grid, mse_eq, mse_sim, w_opt)}
    return ExperimentResult("ch5-fusion-weight", "Optimal fusion weight", metrics, published, notes, params, figures,
                            twins=[tw])


# ---------------------------------------------------------------------------
# ch5-drift: the plain DCA and every remedy over a long run
# ---------------------------------------------------------------------------
DRIFT_DRIVES = ("dca", "lpf", "reset", "leaky", "fused")


def drift_drives(tw: Twin, cal: tuple[float, float], w_a: float, cm) -> dict:
    """The five drives of ch5-drift; the reset level is the reference's mid-level charge."""
    mid = DCA().reference_from_displacement(tw, np.array([cal[0] * CENTRE + cal[1]]), TS)[0]
    return {"dca": DCA(), "lpf": LowPassBiasDCA(LPF_CUTOFF), "reset": ResetDCA(mid), "leaky": LeakyDCA(LEAKY_EPS),
            "fused": FusedDCA(cm, w_a)}


@experiment("ch5-drift", "Drift of the DCA with the ADC offset on, and its removal, 10 Hz sine of +/-5 um "
            "(ch5 section 4.3, Fig 5)")
def drift(quick: bool = False, seed: int = 0, overrides: Mapping | None = None,
          duration: float | None = None) -> ExperimentResult:
    """``overrides``: preset fields of the drift sources (e.g. ``{"adc.offset_drift": 1e-7}`` [V/s],
    ``{"adc.bias_current": 1e-9}`` [A]); ``duration`` [s] replaces the run's 600 s (120 s with ``quick``)."""
    tw = twin(overrides)
    cm, stats, w_opt, _ = _fusion_setup(seed)
    cal = displacement_calibration(tw, TS, seed)
    if duration is None:
        duration = 120.0 if quick else 600.0
    duration = require_positive("duration", duration)
    stride = 10
    x = sg.sine(duration, TS, 10.0, RANGE / 2, offset=CENTRE, phase=-np.pi / 2)
    metrics, traces = {}, {}
    for name, d in drift_drives(tw, cal, w_opt, cm).items():
        rec, events = long_run(tw, d, native(d, tw, x, TS, cal), TS, seed, stride)
        t = rec["time"]
        xr = x[::stride][:t.size]
        t_rail = time_to_rail(events)
        ts_, es = slow_error(t, xr, rec["x_sensor"], 0.1)
        metrics[f"drift_um_per_min_{name}"] = drift_slope(ts_, es, t_rail)
        metrics[f"time_to_rail_s_{name}"] = t_rail
        last = t >= duration - 10.0
        metrics[f"mae_pct_{name}"] = mae_pct(xr[last], rec["x_sensor"][last])
        metrics[f"max_slow_error_um_{name}"] = float(np.max(np.abs(es)) * UM)
        k = max(t.size // 4000, 1)
        traces[name] = (t[::k], rec["x_sensor"][::k], ts_, es)
    metrics["drift_pct_range_per_min_fused"] = abs(metrics["drift_um_per_min_fused"]) / (RANGE * UM) * 100.0
    notes = [
        "A 10 Hz sine of +/-5 um on a 5 um offset (the stack's amplifier reaches only -20 V, so a sine centred "
        "on 0 um meets the low rail under charge drive), Ts = 1e-4 s; every drive integrates the raw ADC sample "
        "with the preset's 0.5 mV residual offset (no auto-zero).",
        "drift_um_per_min: slope of the error's mean over each 0.1 s period (its slow component) from 1 s to the "
        "first rail event (or the end); time_to_rail_s: first amplifier-rail event (null if never); mae_pct: "
        "mean |x_sensor - x_ref| over the last 10 s, % of the 10 um range.",
        f"LPF bias estimator f_c = {LPF_CUTOFF} Hz and leaky integrator eps = {LEAKY_EPS:.4g} 1/s both remove the "
        "offset, and with it every component of the reference below their corner: the 5 um mean of the "
        "reference is a 0 Hz component, so they lose it (a constant error, no drift; analysis.drift).",
        "Integrator reset: the measured charge is set to the loop's DC gain times the reference at every crossing "
        "of the reference's mid-level (20 per second); the drift between resets is below |V_0| T / R_T.",
        f"Fused: model-based drift correction with w_a = {w_opt:.6g} from eqs 29-31 with the twin's statistics "
        "(ch5-fusion-weight).",
        "The reference is calibrated once (gain and offset against the strain gauge of an offset-free DCA run at "
        "10 Hz), the same for every drive.",
        "Further drift sources are preset fields, off by default: adc.offset_drift [V/s] (a slow drift of the "
        "offset) and adc.bias_current [A] (through the resistance the ADC input sees); pass them as 'overrides'.",
        "ch5 gives no numbers for this run (its Fig 5 shows the DCA's drift and states that the model-based "
        "correction removes it completely): nothing is published."]
    params = {"duration_s": duration, "ts_s": TS, "record_stride": stride, "w_a": w_opt,
              "lpf_cutoff_hz": LPF_CUTOFF, "leaky_eps_per_s": LEAKY_EPS, "calibration": list(cal),
              "adc_offset_v": tw.value("adc.offset"), "adc_offset_drift_v_per_s": tw.value("adc.offset_drift"),
              "adc_bias_current_a": tw.value("adc.bias_current")}

    def figures():
        from ..report.figures import drift_figure
        return {"drift": drift_figure(traces, x_range=RANGE)}
    # the charge model is trained on the twin as shipped (_fusion_setup), whatever the overrides
    return ExperimentResult("ch5-drift", "Drift and its removal", metrics, {}, notes, params, figures,
                            twins=[tw, twin()])


# ---------------------------------------------------------------------------
# ch5-tracking: model alone vs fused at 1, 10, 100 Hz
# ---------------------------------------------------------------------------
TRACK = ((1.0, 6.0, 3.0), (10.0, 3.0, 1.0), (100.0, 1.0, 0.5))   # (f [Hz], duration [s], analysed tail [s])


@experiment("ch5-tracking", "Tracking at 1, 10 and 100 Hz, model alone vs model-based drift correction "
            "(ch5 section 4.7, Fig 9)")
def tracking(quick: bool = False, seed: int = 0) -> ExperimentResult:
    tw = twin()
    cm, _, w_opt, _ = _fusion_setup(seed)
    cal = displacement_calibration(tw, TS, seed)
    # the same twin without the ADC offset: the plain DCA there shows the twin's own charge-to-displacement
    # error (hysteresis-free charge drive, phase lag), a floor no charge drive goes below
    tw0 = twin({"adc.offset": 0.0})
    cal0 = displacement_calibration(tw0, TS, seed)
    metrics, traces = {}, {}
    for f, dur, tail in TRACK:
        if quick:
            dur, tail = dur / 2, tail / 2
        key = f"f{f:g}".replace(".", "p")
        x = sg.sine(dur, TS, f, RANGE / 2, offset=CENTRE, phase=-np.pi / 2)
        traces[key] = {"t": None}
        for name, d in (("model", FusedDCA(cm, 0.0)), ("fused", FusedDCA(cm, w_opt)), ("dca", DCA())):
            res = simulate(tw, d, native(d, tw, x, TS, cal), ts=TS, seed=seed)
            m = res.time >= dur - tail
            metrics[f"mae_pct_{name}_{key}"] = mae_pct(x[m], res["x_sensor"][m])
            traces[key]["t"] = res.time[m]
            traces[key]["ref"] = x[m]
            traces[key][name] = res["x_sensor"][m]
        d = DCA()
        res = simulate(tw0, d, native(d, tw0, x, TS, cal0), ts=TS, seed=seed)
        m = res.time >= dur - tail
        metrics[f"mae_pct_dca_no_offset_{key}"] = mae_pct(x[m], res["x_sensor"][m])
    floor = {k: metrics[f"mae_pct_dca_no_offset_{k}"] for k in ("f1", "f10", "f100")}
    notes = [
        "Sines of +/-5 um on a 5 um offset; MAE over the last whole periods, % of the 10 um range. model: the "
        "drive with w_a = 0 (the loop closed on the model's charge); fused: w_a from eqs 29-31 "
        f"({w_opt:.6g}); dca: the plain DCA with the same offset, for reference.",
        "The charge model is an ARX map of V_p[k..k-2] and q[k-1..k-2] trained as ch5 section 3.1 "
        "(not the thesis's non-linear NARX): it misses the charge's hysteresis and its slow creep, so the model "
        "alone is poorest at 1 Hz.",
        "At 100 Hz the twin's charge-to-displacement phase lag (ch5 Fig 8) is an error no charge drive removes: "
        "dca_no_offset (the plain DCA on the twin with adc.offset = 0, so without drift) measures it, "
        f"{floor['f1']:.2f} / {floor['f10']:.2f} / {floor['f100']:.2f} % at 1 / 10 / 100 Hz; where it exceeds "
        "1.5 % the fused drive (a charge drive too) cannot reach 1.5 %. Closing that needs a displacement-side "
        "correction (the ch6 hybrid), not a better charge model.",
        "Tried for the charge model (seed 0, quick sines): an ARX with 4 lags each is worse at 1 Hz "
        "(fused 4.9 %, model 13.4 %); the semi-linear ANN (4 tanh + 1 linear, 60 epochs) is far worse in the "
        "closed loop (model alone 38-47 % at 1 and 10 Hz); an ARX with the last-extremum features of V_p and q "
        "(train_charge_model(use_u_ext=True, use_y_ext=True)) reaches fused 1.26 % at 1 Hz (model alone 3.14 %, "
        "2.5x) but fused 2.53 % at 10 Hz (model alone 1.49 %) and 5.37 % at 100 Hz, and with V_p's extremum "
        "only 2.53 / 2.12 / 5.27 %. No model tried meets 1.5 % at 10 Hz either: there the fused drive "
        "carries the DCA's integrated ADC offset (see ch5-decaying-triangle), so the 2-lag ARX is kept. "
        "The in-loop model period M Ts does not help either: M = 2 gives fused 2.77 / 2.17 / 5.27 % (model alone "
        "5.49 / 3.54 / 5.86 %), M = 10 fused 3.31 / 2.48 / 5.26 % with the model-alone loop unstable "
        "(37-70 %, see the module docstring)."]

    def figures():
        from ..report.figures import drift_tracking_figure
        return {"tracking": drift_tracking_figure(traces)}
    return ExperimentResult("ch5-tracking", "Tracking at 1, 10 and 100 Hz", metrics, {}, notes,
                            {"ts_s": TS, "w_a": w_opt, "calibration": list(cal)}, figures, twins=[tw, tw0])


# ---------------------------------------------------------------------------
# ch5-decaying-triangle (Fig 10)
# ---------------------------------------------------------------------------
@experiment("ch5-decaying-triangle", "Decaying 5 Hz triangle: DCA alone, model alone, fused (ch5 Fig 10)")
def decaying_triangle(quick: bool = False, seed: int = 0) -> ExperimentResult:
    tw = twin()
    cm, _, w_opt, _ = _fusion_setup(seed)
    cal = displacement_calibration(tw, TS, seed)
    duration = 5.0 if quick else 10.0
    decay = duration / 4
    x = sg.decaying_triangle(duration, TS, 5.0, RANGE / 2, decay, offset=CENTRE)
    x = np.concatenate((_ramp_to(CENTRE, TS, 0.1), x))
    t0 = 0.1
    metrics, runs = {}, {}
    for name, w in (("dca_only", 1.0), ("model_only", 0.0), ("fused", w_opt)):
        d = FusedDCA(cm, w)
        res = simulate(tw, d, native(d, tw, x, TS, cal), ts=TS, seed=seed)
        t = res.time - t0
        m = t >= 0
        metrics[f"mae_pct_{name}"] = mae_pct(x[m], res["x_sensor"][m])
        first = (t >= 0) & (t < 1.0)
        metrics[f"mae_pct_first_1s_{name}"] = mae_pct(x[first], res["x_sensor"][first])
        tail = t >= duration - 0.5
        metrics[f"final_offset_um_{name}"] = float(np.mean(res["x_sensor"][tail] - x[tail]) * UM)
        per_s = [mae_pct(x[(t >= a) & (t < a + 1)], res["x_sensor"][(t >= a) & (t < a + 1)])
                 for a in range(int(duration))]
        metrics[f"mae_pct_worst_1s_{name}"] = float(max(per_s))
        runs[name] = (t[m], res["x_sensor"][m], per_s)
        ref_m = x[m]
    fused_s, model_s = runs["fused"][2], runs["model_only"][2]
    metrics["fused_better_than_model_every_second"] = float(all(a < b for a, b in zip(fused_s, model_s)))
    notes = [
        f"A 5 Hz triangle of +/-5 um about 5 um whose amplitude decays as exp(-t / {decay:g} s) over {duration:g} s, "
        "after a 0.1 s ramp to 5 um; dca_only is w_a = 1 (the plain DCA, drifting with the 0.5 mV ADC offset), "
        f"model_only w_a = 0, fused w_a = {w_opt:.6g} (eqs 29-31).",
        "mae_pct over the whole run (% of the initial 10 um range), mae_pct_first_1s over the first second; "
        "final_offset_um the mean error over the last 0.5 s; fused_better_than_model_every_second is 1 when the "
        "fused MAE is below the model's in every 1 s window.",
        "MAE per 1 s window, fused: " + " / ".join(f"{v:.2f}" for v in fused_s) + " %; model alone: "
        + " / ".join(f"{v:.2f}" for v in model_s) + " %. Where the model alone wins, the fused drive carries "
        f"the DCA's integrated ADC offset: eq 19 leaks it with the time constant Ts / (1 - w_a) = "
        f"{TS / max(1.0 - w_opt, 1e-300):.3g} s, leaving a standing offset (final_offset_um_fused "
        f"{metrics['final_offset_um_fused']:.3f} um against {metrics['final_offset_um_model_only']:.3f} um for the "
        "model alone) that the shrinking triangle no longer hides. A smaller w_a would shed it faster, but "
        "eqs 29-31, which treat the model error as white, put the optimum near 1; removing the offset before "
        "integration (the start-up auto-zero the training run applies) or a model error statistic that is not white "
        "would close it."]

    def figures():
        from ..report.figures import decaying_triangle_figure
        return {"decaying_triangle": decaying_triangle_figure(runs, ref_m)}
    return ExperimentResult("ch5-decaying-triangle", "Decaying triangle", metrics, {}, notes,
                            {"ts_s": TS, "w_a": w_opt, "duration_s": duration, "decay_s": decay,
                             "calibration": list(cal)}, figures, twins=[tw])
