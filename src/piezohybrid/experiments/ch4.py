"""Chapter 4 on the stack twin: fuzzy NARX models of the actuator (ch4.2) and the hybrid velocity method (ch4.3)."""
from __future__ import annotations

import math

import numpy as np

from ..ident.anfis import Anfis
from ..ident.hybrid import HybridVelocity, fit_velocity_gain
from ..ident.narx import NarxModel, SugenoEstimator
from ..ident.regressors import NarxSpec, build_regressors
from ..ident.selection import RCOND_GRID
from ..ident.selection import choose_rcond as select_rcond
from ..ident.sugeno import sugeno_from_subclust
from ..ident.validation import error_vs_horizon
from ..errors import PiezoValueError
from .base import ExperimentResult, experiment, split_experiment
from .ch4_data import ch4_twin, training_records, triangle_record, validation_record

#: (accept, reject) pairs of ch4.2 Table 2 and the rule counts printed there.
TABLE2 = (((0.05, 0.01), 31), ((0.2, 0.05), 24), ((0.5, 0.15), 20), ((0.8, 0.3), 13), ((0.95, 0.5), 10))
#: Fuzzy sets per input printed in Table 2, inputs in the thesis's order.
TABLE2_SETS = {(0.05, 0.01): (20, 20, 22, 22, 24, 20, 5, 8), (0.2, 0.05): (19, 19, 19, 21, 18, 19, 4, 7),
               (0.5, 0.15): (15, 16, 16, 18, 16, 17, 3, 5), (0.8, 0.3): (13, 13, 13, 12, 12, 12, 3, 4),
               (0.95, 0.5): (10, 10, 9, 10, 9, 10, 3, 3)}
#: The thesis's Table 2 column order and the regressor names it corresponds to.
TABLE2_INPUTS = (("u_k3", "u[k-3]"), ("u_k2", "u[k-2]"), ("u_k1", "u[k-1]"), ("y_k3", "y[k-3]"),
                 ("y_k2", "y[k-2]"), ("y_k1", "y[k-1]"), ("u_ex", "u_ex"), ("y_ex", "y_ex"))
EXTREMUM_THRESHOLD_V = 0.2


def _tag(x: float) -> str:
    return f"{x:g}".replace(".", "p")


def eq17_spec() -> NarxSpec:
    """The inputs of ch4.2 eq 17: u(t-1..3 ms), u_ex, y(t-1..3 ms), y_ex at Ts = 1 ms."""
    return NarxSpec(input_lags=2, output_lags=3, delay=1, use_u_ext=True, use_y_ext=True,
                    extremum_threshold=EXTREMUM_THRESHOLD_V)


def _training_rows(spec: NarxSpec, seed: int):
    xs, ts = [], []
    for rec in training_records(seed=seed):
        X, target, _ = build_regressors(spec, rec.u, rec.y)
        xs.append(X)
        ts.append(target)
    return np.vstack(xs), np.concatenate(ts)


@experiment("ch4-fuzzy-rules", "Rules and fuzzy sets per input from subtractive clustering (ch4.2 Table 2)")
def fuzzy_rules(quick: bool = False, seed: int = 0) -> ExperimentResult:
    spec = eq17_spec()
    X, y = _training_rows(spec, seed)
    if quick:
        X, y = X[::2], y[::2]
    names = spec.feature_names()
    metrics, published = {}, {}
    for (acc, rej), n_pub in TABLE2:
        fis = sugeno_from_subclust(X, y, radii=0.5, squash=1.25, accept=acc, reject=rej, input_names=names)
        tag = f"a{_tag(acc)}_r{_tag(rej)}"
        metrics[f"rules_{tag}"] = float(fis.n_rules)
        published[f"rules_{tag}"] = float(n_pub)
        sets = fis.fuzzy_sets_per_input(tol=1e-6)
        for (short, name), n_sets in zip(TABLE2_INPUTS, TABLE2_SETS[(acc, rej)]):
            metrics[f"sets_{short}_{tag}"] = float(sets[name])
            published[f"sets_{short}_{tag}"] = float(n_sets)
    notes = ["Subtractive clustering of the training regressors [X y] of eq 17 (Ts = 1 ms, five training "
             "records of ch4.2 section 3 made on the twin), range of influence 0.5 and squash factor 1.25: the "
             "thesis prints 1.25 and 0.5, which look swapped (MATLAB's defaults are 0.5 and 1.25).",
             f"Extremum threshold {EXTREMUM_THRESHOLD_V} V. A fuzzy set is counted once per input when the "
             "centres and widths of two rules' membership functions coincide (the extrema take few distinct "
             "values, so their rules share sets).",
             "quick mode clusters every second training row."]
    return ExperimentResult("ch4-fuzzy-rules", "Rules and fuzzy sets per input", metrics, published, notes,
                            {"rows": int(X.shape[0]), "inputs": names, "radius": 0.5, "squash": 1.25},
                            twins=[ch4_twin()])


# ---------------------------------------------------------------------------
# Model selection shared by the two model experiments
# ---------------------------------------------------------------------------
ANFIS_EPOCHS = 20


def choose_rcond(spec: NarxSpec, records, accept: float = 0.5, reject: float = 0.15,
                 grid=RCOND_GRID) -> tuple[float | None, dict]:
    """The consequent cutoff by leave-one-record-out free-run RMSE over the training ``records`` [um].

    :func:`piezohybrid.ident.selection.choose_rcond` on the records' u and y: only
    training records are used, the validation data stay unseen.
    """
    return select_rcond(spec, [r.u for r in records], [r.y for r in records], records[0].dt,
                        radius=0.5, squash=1.25, accept=accept, reject=reject, grid=grid)


def _fit_fuzzy(spec: NarxSpec, records, rcond, accept=0.5, reject=0.15, epochs=ANFIS_EPOCHS, check=None):
    """genfis2 + ANFIS on ``records``; ``check`` (a Record) picks the best epoch by one-step checking error."""
    est = SugenoEstimator(radii=0.5, squash=1.25, accept=accept, reject=reject, anfis=Anfis(n_epochs=epochs),
                          rcond=rcond)
    kw = {} if check is None else {"u_val": check.u, "y_val": check.y}
    return NarxModel(spec, est, dt=records[0].dt).fit([r.u for r in records], [r.y for r in records], **kw)


# ---------------------------------------------------------------------------
# ch4.2 Table 1: output orders and extrema
# ---------------------------------------------------------------------------
#: ch4.2 Table 1: (simulation, one-step) errors [um] by output order and extrema.
TABLE1 = {(1, "none"): (2.2227, 0.0837), (1, "uex"): (0.2184, 0.0222), (1, "both"): (0.2421, 0.0290),
          (2, "none"): (8.0331, 0.0339), (2, "uex"): (0.1145, 0.0185), (2, "both"): (0.1866, 0.0292),
          (3, "none"): (1.2911, 0.0362), (3, "uex"): (0.1747, 0.0194), (3, "both"): (0.1025, 0.0259)}


#: Prediction horizons of the error-accumulation picture [samples]; 2000 covers the whole validation record.
HORIZONS = (1, 2, 5, 10, 20, 50, 100, 200, 500, 2000)


def orders_spec(ry: int, extrema: str) -> NarxSpec:
    """eq 14 (and eq 17 with its extrema): u(t-1..3 ms), y(t-1..ry ms) and the chosen extrema."""
    return NarxSpec(input_lags=2, output_lags=ry, delay=1, use_u_ext=extrema != "none", use_y_ext=extrema == "both",
                    extremum_threshold=EXTREMUM_THRESHOLD_V)


def _rmse(p: np.ndarray, y: np.ndarray, first: int) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        r = float(np.sqrt(np.mean((p[first:] - y[first:]) ** 2)))
    return r if np.isfinite(r) else math.inf


def orders_parts(quick: bool = False) -> list[str]:
    """The parts of ch4-fuzzy-orders: one per structure of Table 1, 'ry{r_y}_{extrema}', in table order."""
    return [f"ry{ry}_{ext}" for ry, ext in TABLE1]


def orders_part(key: str, quick: bool = False, seed: int = 0) -> dict:
    """One structure of ch4.2 Table 1 (``key`` of :func:`orders_parts`): the cutoff chosen on the training
    records, the fitted model's free-run and one-step RMSE on the validation record [um], its rule count,
    the error-accumulation curve and the free run itself [um]."""
    table = {f"ry{ry}_{ext}": (ry, ext) for ry, ext in TABLE1}
    if key not in table:
        raise PiezoValueError(f"part: expected one of {list(table)}, got {key!r}")
    ry, ext = table[key]
    train = training_records(seed=seed)
    val = validation_record(seed=seed + 100)
    spec = orders_spec(ry, ext)
    rc, scores = choose_rcond(spec, train)
    m = _fit_fuzzy(spec, train, rc, epochs=5 if quick else ANFIS_EPOCHS, check=val)
    f = m.first_index
    free = m.predict(val.u, val.y, steps_ahead=None)
    # the error-accumulation picture: predictions reset to the measurement every h samples
    curve = error_vs_horizon(m, val.u, val.y, HORIZONS, mode="reset", metric="rmse")
    return {"sim": _rmse(free, val.y, f), "onestep": _rmse(m.predict(val.u, val.y, steps_ahead=1), val.y, f),
            "rcond": rc, "scores": scores, "rules": int(m.estimator_.model_.n_rules), "free": free,
            "curve": [float(v) if np.isfinite(v) else None for v in curve]}


@split_experiment("ch4-fuzzy-orders", "Free-run and one-step errors by output order, with and without extrema "
                  "(ch4.2 Table 1)", orders_parts, orders_part)
def fuzzy_orders(parts: dict, quick: bool = False, seed: int = 0) -> ExperimentResult:
    """ch4.2 Table 1 from the nine structures of :func:`orders_part` (one part each)."""
    val = validation_record(seed=seed + 100)
    epochs = 5 if quick else ANFIS_EPOCHS
    metrics, published = {}, {}
    params = {"rcond": {}, "rcond_cv_rmse_um": {}, "rules": {}, "horizons": list(HORIZONS),
              "rmse_um_vs_horizon": {}}
    runs: dict[int, dict[str, np.ndarray]] = {}
    for (ry, ext), (sim_pub, one_pub) in TABLE1.items():
        tag = f"ry{ry}_{ext}"
        part = parts[tag]
        runs.setdefault(ry, {})[ext] = part["free"]
        metrics[f"sim_error_um_{tag}"] = part["sim"]
        metrics[f"onestep_error_um_{tag}"] = part["onestep"]
        published[f"sim_error_um_{tag}"] = sim_pub
        published[f"onestep_error_um_{tag}"] = one_pub
        params["rcond"][tag] = part["rcond"]
        params["rcond_cv_rmse_um"][tag] = part["scores"]
        params["rules"][tag] = part["rules"]
        params["rmse_um_vs_horizon"][tag] = part["curve"]
    for ry in (1, 2, 3):
        none = metrics[f"sim_error_um_ry{ry}_none"]
        for ext in ("uex", "both"):
            metrics[f"sim_ratio_none_over_{ext}_ry{ry}"] = none / metrics[f"sim_error_um_ry{ry}_{ext}"]
            published[f"sim_ratio_none_over_{ext}_ry{ry}"] = (TABLE1[(ry, "none")][0] / TABLE1[(ry, ext)][0])
    notes = ["Error metric: RMSE over the 2 s validation record 20 sin(10 t) V (2000 samples at Ts = 1 ms), in um. "
             "The thesis calls its numbers 'errors' without naming the metric; MATLAB's anfis reports RMSE, and "
             "its one-step errors sit at the RMSE of its 0.09 um sensor resolution, so RMSE is the likely one.",
             "Model: genfis2 (radius 0.5, squash 1.25, accept 0.5, reject 0.15) on the five training records, "
             f"then {epochs} ANFIS epochs, the epoch with the lowest one-step checking error on the validation "
             "record kept. A diverging free run is reported as inf (null in JSON).",
             "The consequent least squares are truncated at the singular-value cutoff rcond chosen by "
             "leave-one-record-out free-run RMSE on the training records (params.rcond, scores in "
             "params.rcond_cv_rmse_um); plain least squares puts large opposite coefficients on the nearly "
             "collinear input lags, which one-step data do not determine and a free run amplifies.",
             "sim_ratio_none_over_* is the free-run error without extrema over that with them (the thesis's "
             "finding: extrema lower the free-run error).",
             "params.rmse_um_vs_horizon: RMSE of the prediction reset to the measurement every h samples "
             "(params.horizons; h = 1 is one-step, 2000 the free run), the error-accumulation picture."]
    if quick:
        notes.append("quick mode: 5 ANFIS epochs.")

    def figures():
        from ..report.figures import free_run_figure, horizon_figure
        panels = {f"r_y = {ry}": {f"free run, {ext}": p for ext, p in runs[ry].items()} for ry in runs}
        curves = {tag: [math.nan if v is None else v for v in c] for tag, c in params["rmse_um_vs_horizon"].items()}
        return {"free_runs": free_run_figure(val.y, panels, val.dt, "validation 20 sin(10 t) V"),
                "error_vs_horizon": horizon_figure(HORIZONS, curves, "validation 20 sin(10 t) V: error "
                                                   "accumulation (reset every h samples)")}
    return ExperimentResult("ch4-fuzzy-orders", "Output orders and extrema (ch4.2 Table 1)", metrics, published,
                            notes, params, figures, twins=[ch4_twin()])


# ---------------------------------------------------------------------------
# ch4.3 Table 1: the hybrid velocity method
# ---------------------------------------------------------------------------
#: ch4.3 Table 1: MAE [um] of the fuzzy model alone and hybrid N = 2..8, by triangle frequency [Hz].
HYBRID_TABLE = {15: (0.6242, 0.5102, 0.4774, 0.4601, 0.4549, 0.4588, 0.4541, 0.4677),
                20: (0.4586, 0.3151, 0.2787, 0.2818, 0.3360, 0.3170, 0.3589, 0.3900),
                50: (0.6824, 0.5260, 0.5213, 0.5332, 0.4349, 0.4528, 0.3777, 0.6854),
                75: (1.6075, 1.0656, 1.0219, 1.1294, 1.1741, 1.1046, 0.8524, 1.7515)}
HYBRID_N = tuple(range(2, 9))
#: (accept, reject) for about the 25 rules of ch4.3 section 4 (Table 2's second pair).
HYBRID_RATIOS = (0.2, 0.05)


def eq26_spec() -> NarxSpec:
    """ch4.3 eq 26: V_P(k-1..k-3), V_Pext and d(k-1)."""
    return NarxSpec(input_lags=2, output_lags=1, delay=1, use_u_ext=True, use_y_ext=False,
                    extremum_threshold=EXTREMUM_THRESHOLD_V)


def _mae(p: np.ndarray, y: np.ndarray, first: int) -> float:
    with np.errstate(over="ignore", invalid="ignore"):
        r = float(np.mean(np.abs(p[first:] - y[first:])))
    return r if np.isfinite(r) else math.inf


#: Noise realisations of the hybrid experiment (training and test records re-made with each seed).
HYBRID_REALISATIONS = 5


#: Cutoffs of the diagnostic sweep (the search grid without plain least squares, which diverges here).
SWEEP_RCONDS = tuple(rc for rc in RCOND_GRID if rc is not None)


def _hybrid_maes(model, tests: dict, gain: float, first: int) -> dict:
    """Per frequency [Hz]: MAE [um] of ``model`` alone, of the hybrid for each N of ``HYBRID_N``, one-step."""
    out = {}
    for f, rec in tests.items():
        alone = _mae(model.predict(rec.u, rec.y, steps_ahead=None), rec.y, first)
        hyb = [_mae(HybridVelocity(model, n, gain, rec.dt).predict(rec.u, rec.vs, rec.y), rec.y, first)
               for n in HYBRID_N]
        one = _mae(model.predict(rec.u, rec.y, steps_ahead=1), rec.y, first)
        out[f] = (alone, hyb, one)
    return out


def _hybrid_realisation(seed: int, epochs: int, sweep: bool = False) -> dict:
    """One realisation: fit eq 26 on the three ch4.3 training triangles, run every test triangle.

    Returns the fitted model's summary and, per frequency [Hz], the MAE [um] of the
    model alone, of the hybrid for each N of ``HYBRID_N`` and of one-step prediction.
    With ``sweep``, the same for a model fitted at every cutoff of ``SWEEP_RCONDS``
    (key ``"sweep"``, by cutoff printed with ``:g``).
    """
    # ch4.3 section 4: the model is fitted to +/-20 V triangles at 1, 10 and 100 Hz, 2 s each
    train = training_records(seed=seed)[:3]
    tests = {f: triangle_record(float(f), seed=seed + 200 + f) for f in HYBRID_TABLE}
    spec = eq26_spec()
    acc, rej = HYBRID_RATIOS
    rc, scores = choose_rcond(spec, train, acc, rej)
    model = _fit_fuzzy(spec, train, rc, acc, rej, epochs=epochs)
    # K / Rs from the training records by least squares (eq 17 with eq 12), in um / (V s)
    gain = float(np.mean([fit_velocity_gain(r.vs, r.y, r.dt) for r in train]))
    first = max(spec.first_index, max(HYBRID_N))
    out = {"rules": int(model.estimator_.model_.n_rules), "rcond": rc, "rcond_cv_rmse_um": scores,
           "velocity_gain_um_per_v_s": gain, "first_sample": first, "mae": _hybrid_maes(model, tests, gain, first),
           "sensor_mae": {f: _mae(rec.y_true, rec.y, first) for f, rec in tests.items()}}
    if sweep:
        out["sweep"] = {f"{c:g}": (out["mae"] if c == rc else
                                   _hybrid_maes(_fit_fuzzy(spec, train, c, acc, rej, epochs=epochs), tests, gain,
                                                first))
                        for c in SWEEP_RCONDS}
    return out


def _removed_share(alone: float, hybrid: float, onestep: float) -> tuple[float, float]:
    """``(accumulated, removed_pct)``: the error accumulation adds to the one-step MAE [um] (alone - onestep),
    and the share of it the hybrid removes [%], 100 (alone - hybrid) / accumulated; NaN where nothing
    accumulated (accumulated <= 0) or the free run diverged."""
    acc = alone - onestep
    if not (math.isfinite(alone) and math.isfinite(hybrid) and acc > 0.0):
        return (acc if math.isfinite(acc) else math.nan), math.nan
    return acc, 100.0 * (alone - hybrid) / acc


def _sweep_table(sweep: dict) -> dict:
    """The sweep per cutoff and frequency: MAE alone, best hybrid, best N, one-step [um], cut [%]."""
    table = {}
    for tag, maes in sweep.items():
        table[tag] = {}
        for f, (alone, hyb, one) in maes.items():
            k = int(np.argmin(hyb))
            table[tag][str(f)] = {"mae_um_fuzzy": alone, "mae_um_best_hybrid": hyb[k], "best_n": HYBRID_N[k],
                                  "onestep_mae_um": one,
                                  "improvement_pct": 100.0 * (1.0 - hyb[k] / alone) if math.isfinite(alone) else None}
    return table


def hybrid_parts(quick: bool = False) -> list[str]:
    """The parts of ch4-hybrid-velocity: one per noise realisation, 'r0', 'r1', ... (r0 carries the sweep)."""
    return [f"r{i}" for i in range(1 if quick else HYBRID_REALISATIONS)]


def hybrid_part(key: str, quick: bool = False, seed: int = 0) -> dict:
    """Realisation i (``key`` 'r{i}' of :func:`hybrid_parts`): :func:`_hybrid_realisation` with the seed
    seed + 1000 i, the cutoff sweep in the first."""
    keys = hybrid_parts(quick)
    if key not in keys:
        raise PiezoValueError(f"part: expected one of {keys}, got {key!r}")
    i = keys.index(key)
    return _hybrid_realisation(seed + 1000 * i, 5 if quick else ANFIS_EPOCHS, sweep=(i == 0))


@split_experiment("ch4-hybrid-velocity", "The hybrid velocity method against the fuzzy model alone (ch4.3 Table 1)",
                  hybrid_parts, hybrid_part)
def hybrid_velocity(parts: dict, quick: bool = False, seed: int = 0) -> ExperimentResult:
    """ch4.3 Table 1: medians over the realisations of :func:`hybrid_part` (one part each)."""
    n_real = len(parts)
    epochs = 5 if quick else ANFIS_EPOCHS
    runs = list(parts.values())
    metrics, published = {}, {}
    cuts, shares, thesis_bounds = {}, {}, {}
    for f, pub in HYBRID_TABLE.items():
        alone = np.array([r["mae"][f][0] for r in runs])
        hyb = np.array([r["mae"][f][1] for r in runs])  # (realisations, N)
        one = np.array([r["mae"][f][2] for r in runs])
        med = np.median(hyb, axis=0)
        metrics[f"mae_um_fuzzy_f{f}"] = float(np.median(alone))
        published[f"mae_um_fuzzy_f{f}"] = pub[0]
        for n, v, p in zip(HYBRID_N, med, pub[1:]):
            metrics[f"mae_um_n{n}_f{f}"] = float(v)
            published[f"mae_um_n{n}_f{f}"] = p
        k = int(np.argmin(med))
        metrics[f"best_n_f{f}"] = float(HYBRID_N[k])
        published[f"best_n_f{f}"] = float(HYBRID_N[int(np.argmin(pub[1:]))])
        metrics[f"improvement_pct_f{f}"] = 100.0 * (1.0 - med[k] / metrics[f"mae_um_fuzzy_f{f}"])
        published[f"improvement_pct_f{f}"] = 100.0 * (1.0 - min(pub[1:]) / pub[0])
        metrics[f"onestep_mae_um_f{f}"] = float(np.median(one))
        metrics[f"sensor_mae_um_f{f}"] = float(np.median([r["sensor_mae"][f] for r in runs]))
        # the accumulated error (free run minus one-step) and the share of it the best N removes
        metrics[f"accumulated_mae_um_f{f}"], metrics[f"accumulated_removed_pct_f{f}"] = _removed_share(
            metrics[f"mae_um_fuzzy_f{f}"], float(med[k]), metrics[f"onestep_mae_um_f{f}"])
        # the thesis's share, with the twin's one-step MAE standing in for the rig's (the thesis gives none)
        published[f"accumulated_removed_pct_f{f}"] = _removed_share(pub[0], min(pub[1:]),
                                                                    metrics[f"onestep_mae_um_f{f}"])[1]
        thesis_bounds[f] = [published[f"improvement_pct_f{f}"], 100.0]
        # each realisation's own best-N cut, to show the spread
        cuts[f] = [float(100.0 * (1.0 - h.min() / a)) for h, a in zip(hyb, alone)]
        shares[f] = [_removed_share(a, float(h.min()), o)[1] for h, a, o in zip(hyb, alone, one)]
    first = runs[0]["first_sample"]
    notes = ["Error metric: MAE over 1 s (1000 samples at Ts = 1 ms) of +/-20 V triangles, in um, as the thesis "
             f"states; the first {first} samples (the longest window) are left out of every column alike.",
             f"Each number is the median over {n_real} noise realisation(s): training and test records re-made "
             "with seeds seed + 1000 i, the model refitted each time. params.improvement_pct_per_realisation "
             "gives each realisation's own best-N cut; the model's quality, and with it the cut, varies between "
             "realisations.",
             f"Model eq 26 (V_P(k-1..k-3), V_Pext, d(k-1)) fitted to the 1, 10 and 100 Hz triangles of ch4.3 "
             f"section 4: genfis2 (radius 0.5, squash 1.25, accept {HYBRID_RATIOS[0]}, reject "
             f"{HYBRID_RATIOS[1]}) and {epochs} ANFIS epochs; consequent cutoff rcond by "
             "leave-one-record-out free-run RMSE on the training records.",
             "Velocity gain K/Rs by least squares of the displacement increments on the summed sensing voltage "
             "of the training records (fit_velocity_gain); the hybrid replaces d(k-1) by d^(k-N) plus the scaled "
             "sum of V_s(k-N+1..k-1) (eq 21).",
             "onestep_mae_um_* is the model's one-step MAE: a hybrid with exact increments cannot do much "
             "better than it, so where the free run is not worse than one-step prediction the method has "
             "nothing to remove.",
             "sensor_mae_um_* is the recorded displacement's own MAE against the twin's true displacement over "
             "the same samples (0.09 um resolution, noise and the sensor's low-pass lag): the part of every "
             "column's error that lies in the measurement the errors are taken against, which neither the model "
             "nor the method can remove.",
             "accumulated_removed_pct_* judges the method as ch4.3 argues for it: by the share of the "
             "accumulated error it removes, 100 (MAE alone - best hybrid MAE) / (MAE alone - one-step MAE), with "
             "accumulated_mae_um_* = MAE alone - one-step MAE (what error accumulation adds; null where the free run "
             "is not worse than one-step prediction). The thesis gives no one-step MAE for its ch4.3 model: its "
             "published share uses the twin's one-step MAE in its place (the one-step error is mostly the "
             "sensor's, which the twin models); params.thesis_accumulated_removed_pct_bounds gives the bounds "
             "that need no one-step MAE: at least the thesis's cut (one-step MAE 0) and at most 100 % (the "
             "hybrid not below one-step prediction). On the twin the share can pass 100 %: its best hybrid "
             "can fall below the one-step MAE, its rebuilt feedback (its own estimate N back plus the sensing "
             "voltage's increments) being closer to the true displacement than the measured d(k-1), which "
             "carries the sensor's quantisation, noise and lag; the accumulated error it is a share of is "
             "small (accumulated_mae_um_*).",
             "params.cutoff_sweep (first realisation) refits the model at every cutoff of "
             f"{list(SWEEP_RCONDS)} and repeats the table for each: the less regularised models carry more "
             "accumulated error (mae_um_fuzzy above onestep_mae_um), and there the method cuts more; the figure "
             "cut_vs_accumulated_error plots the cut against the accumulated share of the error "
             "(1 - one-step MAE / free-run MAE)."]
    if quick:
        notes.append("quick mode: one realisation, 5 ANFIS epochs.")
    params = {"realisations": n_real, "rules": [r["rules"] for r in runs], "rcond": [r["rcond"] for r in runs],
              "velocity_gain_um_per_v_s": [r["velocity_gain_um_per_v_s"] for r in runs], "first_sample": first,
              "improvement_pct_per_realisation": {str(f): c for f, c in cuts.items()},
              "accumulated_removed_pct_per_realisation": {str(f): v for f, v in shares.items()},
              "thesis_accumulated_removed_pct_bounds": {str(f): b for f, b in thesis_bounds.items()},
              "cutoff_sweep": _sweep_table(runs[0]["sweep"])}

    def figures():
        from ..report.figures import hybrid_figure, hybrid_sweep_figure
        published_cuts = {f: published[f"improvement_pct_f{f}"] for f in HYBRID_TABLE}
        twin = {f: (metrics[f"mae_um_fuzzy_f{f}"], [metrics[f"mae_um_n{n}_f{f}"] for n in HYBRID_N])
                for f in HYBRID_TABLE}
        pub = {f: (v[0], list(v[1:])) for f, v in HYBRID_TABLE.items()}
        return {"mae_vs_n": hybrid_figure(HYBRID_N, twin, pub),
                "cut_vs_accumulated_error": hybrid_sweep_figure(params["cutoff_sweep"], published_cuts)}
    return ExperimentResult("ch4-hybrid-velocity", "Hybrid velocity method (ch4.3 Table 1)", metrics, published,
                            notes, params, figures, twins=[ch4_twin()])
