"""Identification benchmark against peers: ``python benchmarks/bench_ident.py [--quick] [--json]``.

Measures, in one run and on the same data, piezohybrid's NARX models (ARX, the
subtractive-clustering Sugeno FIS, ANFIS with plain and with cross-validated consequent
least squares (``ident.selection.choose_rcond``, its search counted in the fit time), the semi-linear
ANN of ch6 eq 23)
against the optional peers sysidentpy (polynomial NARX, FROLS structure
selection) and anfis-toolbox (ANFISRegressor, Jang hybrid trainer):

* fit time [s] (best of a few repeats within a time budget, numba kernels
  compiled beforehand by a warm-up fit);
* free-run time per sample [us], each model's own free-run simulation on the
  validation record (ours also on a 100 000-sample input: the kernel cost);
* free-run NRMSE on held-out data (RMSE / range of the measured output [-],
  ``piezohybrid.metrics.nrmse``), over the samples from ``EVAL_START`` on.
  A free run is reported as ``diverged`` (no NRMSE) when it is not finite or
  leaves the output range by more than 100 ranges.

Data sets: the stack twin's chapter-4 records (training: five 2 s
excitations, validation 20 sin(10 t) V; u [V], y [um], Ts = 1 ms) and a smooth
synthetic NARX system (seeded). Peers that are not installed are skipped with a
message. Every ratio in the report comes from numbers measured in this run.

What is matched for the ANFIS comparison: anfis-toolbox gets the same
normalised regressor rows and targets as our ANFIS, and the same initial FIS
(our subtractive-clustering rules given as per-input Gaussian MFs, with the
explicit rule list (r, r, ..., r) so rule r uses the r-th MF of every input:
R rules, not a grid partition), and the same number of full-batch hybrid
epochs (least-squares consequents + a premise gradient step). The step rules
differ: ours is MATLAB's normalised step with the x1.1 / x0.9 rule, the
toolbox's HybridTrainer a fixed learning rate (its default 0.01) on the MSE
gradient; the toolbox keeps the last epoch, ours the best training epoch.
The toolbox has no free-run simulator, so its free run is a Python loop that
builds each regressor with piezohybrid's online regressor kernels and calls
``ANFISRegressor.predict`` once per sample.
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
import warnings

import numpy as np

import piezohybrid
from piezohybrid.experiments.ch4_data import training_records, validation_record
from piezohybrid.ident.anfis import Anfis
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import (
    NarxSpec,
    build_regressors,
    extremum_trace,
    online_state,
    regressor_fill,
    regressor_push_input,
    regressor_push_output,
)
from piezohybrid.ident.selection import choose_rcond
from piezohybrid.ident.semilinear import SemiLinearANN
from piezohybrid.metrics import nrmse as _nrmse

EVAL_START = 10          # samples excluded from every NRMSE (initial conditions) [samples]
DIVERGE_RANGES = 100.0   # a free run further than this many output ranges away is "diverged"
LONG_RUN = 100_000       # samples of the long free run that measures our kernel cost
TS = 1e-3                # sampling interval of both data sets [s]


# ----------------------------------------------------------------------------- settings
def settings(quick: bool) -> dict:
    """Benchmark settings of the quick and the full run."""
    return {
        "anfis_epochs": 5 if quick else 30,
        "semilinear_epochs": 30 if quick else 200,
        "semilinear_sigmoid": 7,
        "radii": 0.5, "accept": 0.5, "reject": 0.15,
        "sysidentpy_degrees": [2] if quick else [2, 3],
        "sysidentpy_n_info_values": 20,
        "repeats": 2 if quick else 3,
        "time_budget_s": 5.0 if quick else 30.0,
        "synthetic_train": 2 * (1500 if quick else 3000),
        "synthetic_val": 2000,
    }


# ----------------------------------------------------------------------------- data
def ch4_dataset() -> dict:
    """The twin's ch4 records: u [V], y [um], Ts = 1 ms."""
    tr = training_records()
    va = validation_record()
    return {"name": "ch4-stack-twin", "u": [r.u for r in tr], "y": [r.y for r in tr],
            "uv": va.u, "yv": va.y, "units": "u [V], y [um]",
            "train": [r.name for r in tr], "validation": va.name}


def _levels(n: int, rng: np.random.Generator) -> np.ndarray:
    """Random levels in [-2, 2] held for 5-30 samples, then a 3-sample moving average."""
    u = np.empty(n)
    k = 0
    while k < n:
        m = int(rng.integers(5, 31))
        u[k:k + m] = rng.uniform(-2.0, 2.0)
        k += m
    return np.convolve(u, np.ones(3) / 3.0, mode="same")


def _narx_system(u: np.ndarray) -> np.ndarray:
    """y[k] = 0.5 y[k-1] - 0.2 y[k-2] + 0.6 tanh(u[k-1] + 0.3 y[k-1]) + 0.1 u[k-2] (smooth, stable)."""
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 0.5 * y[k - 1] - 0.2 * y[k - 2] + 0.6 * math.tanh(u[k - 1] + 0.3 * y[k - 1]) + 0.1 * u[k - 2]
    return y


def synthetic_dataset(n_train: int, n_val: int, seed: int = 7, noise: float = 0.002) -> dict:
    """A smooth synthetic NARX system with output measurement noise (std ``noise``), two training records."""
    rng = np.random.default_rng(seed)
    us, ys = [], []
    for _ in range(2):
        u = _levels(n_train // 2, rng)
        us.append(u)
        ys.append(_narx_system(u) + noise * rng.standard_normal(u.size))
    uv = _levels(n_val, rng)
    yv = _narx_system(uv) + noise * rng.standard_normal(uv.size)
    return {"name": "synthetic-narx", "u": us, "y": ys, "uv": uv, "yv": yv, "units": "dimensionless",
            "train": ["levels_0", "levels_1"], "validation": "levels_val"}


# ----------------------------------------------------------------------------- helpers
def best_time(fn, repeats: int, budget: float):
    """Run ``fn`` up to ``repeats`` times (at least once, stop when ``budget`` [s] is spent): (min time, last result)."""
    best, out, spent = math.inf, None, 0.0
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        out = fn()
        dt = time.perf_counter() - t0
        best, spent = min(best, dt), spent + dt
        if spent >= budget:
            break
    return best, out


def score(y: np.ndarray, p: np.ndarray) -> dict:
    """Free-run NRMSE [-] over y[EVAL_START:], or a diverged status."""
    ref, pred = np.asarray(y[EVAL_START:], float), np.asarray(p, float).ravel()[EVAL_START:]
    span = float(np.ptp(ref))
    if not np.all(np.isfinite(pred)):
        return {"nrmse": None, "status": f"diverged (non-finite from sample {EVAL_START + int(np.argmax(~np.isfinite(pred)))})"}
    if np.max(np.abs(pred - ref.mean())) > DIVERGE_RANGES * span:
        return {"nrmse": None, "status": f"diverged (|y| > {DIVERGE_RANGES:g} output ranges)"}
    return {"nrmse": float(_nrmse(ref, pred)), "status": "ok"}


def row(dataset, family, model, regressors, fit_s, run_us, sc, spec_label=None, **extra) -> dict:
    d = {"dataset": dataset, "family": family, "model": model, "regressors": regressors,
         "spec": regressors if spec_label is None else spec_label,
         "fit_s": fit_s, "freerun_us_per_sample": run_us, **sc}
    d.update(extra)
    return d


def error_row(dataset, family, model, regressors, exc, spec_label=None) -> dict:
    return row(dataset, family, model, regressors, None, None,
               {"nrmse": None, "status": f"error: {type(exc).__name__}: {exc}"}, spec_label)


def stacked(spec, model, us, ys):
    """Normalised one-step rows and targets exactly as ``model.fit`` saw them."""
    parts = [build_regressors(spec, u, y) for u, y in zip(us, ys)]
    X = np.vstack([p[0] for p in parts])
    t = np.concatenate([p[1] for p in parts])
    return model.x_normaliser_.transform(X), model.y_normaliser_.transform(t)


# ----------------------------------------------------------------------------- ours
def our_estimators(cfg: dict) -> dict:
    """Factories ``make(spec, us, ys)`` of our models (the data are used by the cross-validated cutoff only)."""
    def sugeno(anfis=None, rcond=None):
        return SugenoEstimator(radii=cfg["radii"], accept=cfg["accept"], reject=cfg["reject"], anfis=anfis,
                               rcond=rcond)

    def anfis_cv(spec, us, ys):
        rc, _ = choose_rcond(spec, us, ys, radius=cfg["radii"], accept=cfg["accept"], reject=cfg["reject"])
        return sugeno(Anfis(n_epochs=cfg["anfis_epochs"]), rc)
    return {
        "arx": lambda spec, us, ys: ARX(),
        "fuzzy (subclust)": lambda spec, us, ys: sugeno(),
        "anfis": lambda spec, us, ys: sugeno(Anfis(n_epochs=cfg["anfis_epochs"])),
        "anfis, cutoff by CV": anfis_cv,
        "semilinear": lambda spec, us, ys: SemiLinearANN(n_sigmoid=cfg["semilinear_sigmoid"], n_linear=1,
                                                         max_epochs=cfg["semilinear_epochs"], seed=0),
    }


def bench_ours(ds, spec, label, cfg, rows, fitted):
    """Fit, time and score each of our models on one regressor spec."""
    uv, yv = ds["uv"], ds["yv"]
    long_u = np.resize(uv, LONG_RUN)
    long_y = np.resize(yv, LONG_RUN)
    for name, make in our_estimators(cfg).items():
        try:
            wu = [ds["u"][0][:400], ds["u"][0][400:800]]
            wy = [ds["y"][0][:400], ds["y"][0][400:800]]
            NarxModel(spec, make(spec, wu, wy), dt=TS).fit(wu, wy)  # warm-up (numba load/compile)
            fit_s, m = best_time(lambda: NarxModel(spec, make(spec, ds["u"], ds["y"]), dt=TS).fit(ds["u"], ds["y"]),
                                 cfg["repeats"], cfg["time_budget_s"])
            m.predict(uv, yv)
            run_s, p = best_time(lambda: m.predict(uv, yv), 5, 1.0)
            long_s, _ = best_time(lambda: m.predict(long_u, long_y), 3, 2.0)
            extra = {"freerun_long_us_per_sample": 1e6 * long_s / LONG_RUN}
            if "n_rules" in m.training_:
                extra["n_rules"] = m.training_["n_rules"]
            rows.append(row(ds["name"], "piezohybrid", name, label, fit_s, 1e6 * run_s / uv.size,
                            score(yv, p), **extra))
            fitted[(label, name)] = m
        except Exception as exc:  # a failure is a result of the benchmark, not a crash
            rows.append(error_row(ds["name"], "piezohybrid", name, label, exc))


def bench_anfis_training(ds, spec, label, cfg, fitted):
    """Our ANFIS training alone (no clustering) on the rows and init the toolbox also gets: (seconds, init, Xn, tn)."""
    base = fitted.get((label, "fuzzy (subclust)"))
    if base is None:
        return None
    Xn, tn = stacked(spec, base, ds["u"], ds["y"])
    fis0 = base.estimator_.model_
    t, _ = best_time(lambda: Anfis(n_epochs=cfg["anfis_epochs"]).fit(Xn, tn, init=fis0),
                     cfg["repeats"], cfg["time_budget_s"])
    return {"train_s": t, "fis0": fis0, "Xn": Xn, "tn": tn, "base": base}


# ----------------------------------------------------------------------------- peers
def peer_status() -> dict:
    out = {}
    for mod in ("sysidentpy", "anfis_toolbox"):
        try:
            m = __import__(mod)
            out[mod] = {"available": True, "version": getattr(m, "__version__", "?")}
        except ImportError as exc:
            out[mod] = {"available": False, "message": f"{mod} not installed ({exc}); skipped. "
                                                       f"Install with: pip install {mod.replace('_', '-')}"}
    return out


def bench_sysidentpy(ds, spec, label, cfg, rows, with_uex: bool):
    """Polynomial NARX by FROLS (AIC order selection, least squares) on the spec's plain lags.

    sysidentpy takes one record, so the training records are concatenated (a
    few regressor rows straddle the joins). ``with_uex`` adds our u_ex (a
    function of the input only) as a second input with lag 1.
    """
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    u, y = np.concatenate(ds["u"]), np.concatenate(ds["y"])
    xlag = list(range(spec.delay, spec.delay + spec.input_lags + 1))
    X, Xv = u[:, None], ds["uv"][:, None]
    if with_uex:
        thr = spec.extremum_threshold
        uex = np.concatenate([extremum_trace(a, None, thr).u_ex for a in ds["u"]])
        X = np.column_stack([u, uex])
        Xv = np.column_stack([ds["uv"], extremum_trace(ds["uv"], None, thr).u_ex])
        xlag = [xlag, [1]]
    yv = ds["yv"]
    regs = f"lags u{spec.input_lags + 1} y{spec.output_lags}" + (" + u_ex (input-only)" if with_uex else "")
    for deg in cfg["sysidentpy_degrees"]:
        name = f"FROLS poly deg {deg}" + (" + u_ex input" if with_uex else "")
        try:
            def make():
                return FROLS(order_selection=True, n_info_values=cfg["sysidentpy_n_info_values"],
                             ylag=spec.output_lags, xlag=xlag, info_criteria="aic", estimator=LeastSquares(),
                             basis_function=Polynomial(degree=deg), model_type="NARMAX")

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit_s, m = best_time(lambda: make().fit(X=X, y=y[:, None]), cfg["repeats"], cfg["time_budget_s"])
                run_s, p = best_time(lambda: m.predict(X=Xv, y=yv[:m.max_lag, None]), 3, 2.0)
            rows.append(row(ds["name"], "sysidentpy", name, regs, fit_s, 1e6 * run_s / yv.size,
                            score(yv, np.asarray(p).ravel()), label, n_terms=int(len(m.final_model))))
        except Exception as exc:
            rows.append(error_row(ds["name"], "sysidentpy", name, regs, exc, label))


def toolbox_free_run(reg, spec, base, u, y) -> np.ndarray:
    """Free run of an ANFISRegressor: our online regressor + one toolbox predict per sample."""
    ispec, fspec = spec.to_arrays()
    first = spec.first_index
    state = online_state(spec, u[:first], y[:first])
    off, nf = int(ispec[13]), int(ispec[6])
    xs, xo = base.x_normaliser_.scale_, base.x_normaliser_.offset_
    ys_, yo = float(base.y_normaliser_.scale_[0]), float(base.y_normaliser_.offset_[0])
    no_exog = np.zeros(0)
    out = np.array(y, dtype=float)
    for k in range(first, u.size):
        regressor_push_input(state, ispec, fspec, u[k], no_exog)
        phi = state[off:off + nf]
        regressor_fill(state, ispec, fspec, phi)
        with np.errstate(all="ignore"):
            yk = (float(reg.predict((phi * xs + xo)[None, :])[0]) - yo) / ys_
        out[k] = yk
        regressor_push_output(state, ispec, fspec, yk)
        if not math.isfinite(yk):
            out[k:] = np.nan
            break
    return out


def bench_toolbox(ds, spec, label, cfg, rows, ours_train):
    """anfis-toolbox with our clustering rules as its initial FIS (matched rule count), same rows and epochs."""
    from anfis_toolbox import ANFISRegressor
    from anfis_toolbox.membership import GaussianMF

    fis0, Xn, tn, base = ours_train["fis0"], ours_train["Xn"], ours_train["tn"], ours_train["base"]
    R, n = fis0.centres.shape

    def make():
        mfs = {j: [GaussianMF(float(fis0.centres[r, j]), float(fis0.sigmas[r, j])) for r in range(R)]
               for j in range(n)}
        return ANFISRegressor(inputs_config=mfs, rules=[(r,) * n for r in range(R)], optimizer="hybrid",
                              epochs=cfg["anfis_epochs"], learning_rate=0.01, verbose=False)

    name = f"ANFISRegressor hybrid, {R} rules (our clusters)"
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit_s, reg = best_time(lambda: make().fit(Xn, tn), cfg["repeats"], cfg["time_budget_s"])
        assert reg.model_.n_rules == R
        t0 = time.perf_counter()
        p = toolbox_free_run(reg, spec, base, ds["uv"], ds["yv"])
        run_s = time.perf_counter() - t0
        rows.append(row(ds["name"], "anfis-toolbox", name, label, fit_s, 1e6 * run_s / ds["uv"].size,
                        score(ds["yv"], p), n_rules=int(R), train_s_ours_same_rows=ours_train["train_s"],
                        anfis_train_speedup=fit_s / ours_train["train_s"]))
    except Exception as exc:
        rows.append(error_row(ds["name"], "anfis-toolbox", name, label, exc))


# ----------------------------------------------------------------------------- run
def specs_for(ds_name: str) -> list:
    if ds_name == "ch4-stack-twin":
        thr = 0.4  # 1 % of the 40 V input span [V]
        return [("lags u3 y3", NarxSpec(input_lags=2, output_lags=3, delay=1)),
                ("lags u3 y3 + u_ex, y_ex (ch4.2 eq 17)",
                 NarxSpec(input_lags=2, output_lags=3, delay=1, use_u_ext=True, use_y_ext=True,
                          extremum_threshold=thr))]
    return [("lags u2 y2", NarxSpec(input_lags=1, output_lags=2, delay=1))]


def summarise(rows: list) -> dict:
    """Ratios between numbers of this run, per data set."""
    out = {}
    for ds in sorted({r["dataset"] for r in rows}):
        rs = [r for r in rows if r["dataset"] == ds]
        ours = [r for r in rs if r["family"] == "piezohybrid"]
        peers = [r for r in rs if r["family"] != "piezohybrid"]
        ok = lambda lst: [r for r in lst if r["nrmse"] is not None]
        best_o = min(ok(ours), key=lambda r: r["nrmse"], default=None)
        best_p = min(ok(peers), key=lambda r: r["nrmse"], default=None)
        tb = [r for r in peers if r["family"] == "anfis-toolbox" and r.get("anfis_train_speedup")]
        long_runs = [r["freerun_long_us_per_sample"] for r in ours if r.get("freerun_long_us_per_sample")]
        s = {
            "best_ours": best_o and {"model": best_o["model"], "regressors": best_o["regressors"],
                                     "nrmse": best_o["nrmse"]},
            "best_peer": best_p and {"model": best_p["model"], "regressors": best_p["regressors"],
                                     "nrmse": best_p["nrmse"]},
            "nrmse_ratio_best_ours_over_best_peer": (best_o["nrmse"] / best_p["nrmse"]) if best_o and best_p else None,
            "anfis_train_speedup_vs_toolbox": {r["regressors"]: r["anfis_train_speedup"] for r in tb},
            "max_freerun_us_per_sample_ours_long": max(long_runs) if long_runs else None,
            "freerun_speedup_vs_peers": {},
        }
        for p in peers:
            same = [o for o in ours if o["spec"] == p["spec"] and o["freerun_us_per_sample"]]
            if p["freerun_us_per_sample"] and same:
                fastest = min(o["freerun_us_per_sample"] for o in same)
                s["freerun_speedup_vs_peers"][f"{p['model']} [{p['spec']}]"] = p["freerun_us_per_sample"] / fastest
        out[ds] = s
    return out


def targets(summary: dict) -> dict:
    """The issue's targets, judged on the ch4 data (and shown for the synthetic set)."""
    out = {}
    for ds, s in summary.items():
        sp = list(s["anfis_train_speedup_vs_toolbox"].values())
        out[ds] = {
            "anfis_train_10x_faster_than_toolbox": (min(sp) >= 10.0) if sp else None,
            "freerun_under_1us_per_sample_all_ours": (s["max_freerun_us_per_sample_ours_long"] < 1.0)
            if s["max_freerun_us_per_sample_ours_long"] is not None else None,
            "accuracy_at_least_best_peer": (s["nrmse_ratio_best_ours_over_best_peer"] <= 1.0)
            if s["nrmse_ratio_best_ours_over_best_peer"] is not None else None,
        }
    return out


def run(quick: bool = False, log=sys.stderr) -> dict:
    cfg = settings(quick)
    peers = peer_status()
    for mod, st in peers.items():
        if not st["available"]:
            print(st["message"], file=log, flush=True)
    rows = []
    t_start = time.perf_counter()
    datasets = [ch4_dataset(), synthetic_dataset(cfg["synthetic_train"], cfg["synthetic_val"])]
    for ds in datasets:
        fitted = {}
        for label, spec in specs_for(ds["name"]):
            print(f"[{ds['name']}] {label}: piezohybrid models", file=log, flush=True)
            bench_ours(ds, spec, label, cfg, rows, fitted)
            ours_train = bench_anfis_training(ds, spec, label, cfg, fitted)
            if peers["sysidentpy"]["available"]:
                print(f"[{ds['name']}] {label}: sysidentpy", file=log, flush=True)
                # sysidentpy cannot take y_ex (it needs the simulated output): plain lags on the plain
                # spec, and plain lags + u_ex (a function of the input alone) beside the extrema spec
                bench_sysidentpy(ds, spec, label, cfg, rows, with_uex=spec.use_u_ext)
            if peers["anfis_toolbox"]["available"] and ours_train is not None:
                print(f"[{ds['name']}] {label}: anfis-toolbox", file=log, flush=True)
                bench_toolbox(ds, spec, label, cfg, rows, ours_train)
    summary = summarise(rows)
    return {
        "benchmark": "ident", "mode": "quick" if quick else "full",
        "settings": cfg, "eval_start": EVAL_START, "peers": peers,
        "environment": {"python": platform.python_version(), "numpy": np.__version__,
                        "piezohybrid": piezohybrid.__version__, "machine": platform.machine()},
        "datasets": {d["name"]: {"units": d["units"], "train": d["train"], "validation": d["validation"],
                                 "n_train": int(sum(a.size for a in d["u"])), "n_val": int(d["uv"].size)}
                     for d in datasets},
        "rows": rows, "summary": summary, "targets": targets(summary),
        "wall_s": time.perf_counter() - t_start,
    }


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def print_table(rep: dict, out=sys.stdout) -> None:
    hdr = f"{'model':<46} {'regressors':<40} {'fit [s]':>8} {'run [us/s]':>10} {'long':>6} {'NRMSE':>9}  status"
    for ds in rep["datasets"]:
        print(f"\n== {ds} ({rep['datasets'][ds]['units']}; train {rep['datasets'][ds]['n_train']}, "
              f"validation {rep['datasets'][ds]['n_val']} samples) ==", file=out)
        print(hdr, file=out)
        for r in (r for r in rep["rows"] if r["dataset"] == ds):
            name = f"{r['family']}: {r['model']}"
            if r.get("n_rules"):
                name += f" [{r['n_rules']}r]" if "rules" not in r["model"] else ""
            if r.get("n_terms"):
                name += f" [{r['n_terms']} terms]"
            print(f"{name:<46} {r['regressors']:<40} {_fmt(r['fit_s'], '8.3f')} "
                  f"{_fmt(r['freerun_us_per_sample'], '10.2f')} {_fmt(r.get('freerun_long_us_per_sample'), '6.3f')} "
                  f"{_fmt(r['nrmse'], '9.5f')}  {r['status']}", file=out)
        s = rep["summary"][ds]
        for k, v in s["anfis_train_speedup_vs_toolbox"].items():
            print(f"  ANFIS training speed-up vs anfis-toolbox [{k}]: {v:.1f}x", file=out)
        for k, v in s["freerun_speedup_vs_peers"].items():
            print(f"  free-run speed-up (our fastest, same regressors) vs {k}: {v:.1f}x", file=out)
        if s["nrmse_ratio_best_ours_over_best_peer"] is not None:
            print(f"  best ours {s['best_ours']['model']} [{s['best_ours']['regressors']}] NRMSE "
                  f"{s['best_ours']['nrmse']:.5f}; best peer {s['best_peer']['model']} "
                  f"[{s['best_peer']['regressors']}] {s['best_peer']['nrmse']:.5f}; ratio "
                  f"{s['nrmse_ratio_best_ours_over_best_peer']:.3f}", file=out)
        print(f"  targets: {rep['targets'][ds]}", file=out)
    print(f"\n('long': our free run on {LONG_RUN} samples [us/sample]; wall time {rep['wall_s']:.1f} s)", file=out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer epochs, degrees and repeats (about a minute)")
    ap.add_argument("--json", action="store_true", help="print the JSON report after the table")
    args = ap.parse_args(argv)
    rep = run(quick=args.quick)
    print_table(rep)
    if args.json:
        print(json.dumps(rep, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
