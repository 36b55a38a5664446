"""Long search over the structure grid against ``identify --auto`` (issue 15, "Done when").

For each data set the record is cut into a fit part and a test part (the end of
the record) that neither search reads. The long search fits every candidate of
``ident.search.default_grid()`` (in the seeded round-robin order of the search
itself) on the whole fit part, scores it by its free-run RMSE on the last 30 %
of the fit part (as the last round of ``ident.search`` does) and, for the
record only, runs it on the test part. It stops launching fits after
``--cap`` seconds, so the table says how much of the grid was covered. Its
chosen structure is the best by validation free-run error; its test free-run
error is the reference of the ratio. Then ``ident.search`` runs on the same
record with the settings of ``identify --auto`` (default budget 120 s, seed 0,
test part = the same end of the record).

Data sets:

* ``wh``: Wiener-Hammerstein chain (ident.benchmarks.wiener_hammerstein), tanh map, output noise;
* ``duffing``: forced Duffing oscillator (ident.benchmarks.duffing), output noise;
* ``ch4``: the twin's ch4 records (experiments/ch4_data.py): chirp, 800 V/s triangle and
  repeating stair to fit, the 20 sin(10 t) V validation record as the test part;
* ``stack``: the ch4 stack twin under voltage drive with blocks of one 1 Hz and four 10 Hz
  cycles of a 20 V sine, three blocks to fit and the fourth to test; sensor noise floor
  = RMS of the sensor record against the true displacement on the test part.

The long search fits the cheap candidates first and all of them (ARX with and without refinement and
operator regressor, the operators alone, fuzzy and Hammerstein without refinement), then the others in the seeded round-robin order of ``ident.search``, so a capped run covers the
cheap classes whole and samples the rest evenly over the maps.

Run one data set and one phase at a time (shared machine)::

    NUMBA_NUM_THREADS=1 PYTHONPATH=src python benchmarks/search_exhaustive.py wh auto
    NUMBA_NUM_THREADS=1 PYTHONPATH=src python benchmarks/search_exhaustive.py wh long --cap 900

``auto`` writes ``benchmarks/search_auto_<set>.json`` (its table, choice and test error); ``long``
writes ``benchmarks/search_exhaustive_<set>.csv`` (the table with test errors, best by validation
first) and ``benchmarks/search_exhaustive_<set>.json`` (summary).
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from piezohybrid.ident import benchmarks as bm
from piezohybrid.ident.search import (FINALISTS, SEARCH_REFINE_ITER, TABLE_COLUMNS, _candidates, _row, _structure,
                                     default_grid, front_window_rmse, held_out_metrics, search)
from piezohybrid.ident.workflow import IdentifyOptions, identify_trace, refine_iterations

HERE = Path(__file__).resolve().parent
VALIDATION = 0.3  # ident.search's default
AUTO_BUDGET_S = 120.0  # identify --auto's default --budget
EXTRA_COLUMNS = ("test_free_run_rmse", "test_free_run_nrmse", "test_one_step_rmse")


def dataset(name: str) -> dict:
    """u, y, dt, the test fraction and (where known) the noise-free output of one data set."""
    if name == "wh":
        r = bm.wiener_hammerstein(2400, seed=0, noise=0.003)
        return {"u": r.u, "y": r.y, "y_true": r.y_true, "dt": r.dt, "test": 0.25, "unit": "V",
                "about": "Wiener-Hammerstein (Chebyshev I 3rd order, tanh at 0.6 V, inverse Chebyshev 3rd order) at "
                         "51.2 kHz, 1 V rms band-limited (10 kHz) Gaussian input, 3 mV output noise, 2400 samples"}
    if name == "duffing":
        r = bm.duffing(2400, seed=0, noise=0.005)
        return {"u": r.u, "y": r.y, "y_true": r.y_true, "dt": r.dt, "test": 0.25, "unit": "m",
                "about": "Duffing x'' + 0.2 x' + x + x^3 = u, RK4 with 10 substeps, dt 0.1 s, 1 m/s^2 rms "
                         "band-limited (0.5 Hz) input, 5 mm output noise, 2400 samples"}
    from piezohybrid.experiments import ch4_data
    from piezohybrid import signals as sg
    twin = ch4_data.ch4_twin()
    if name == "ch4":
        recs = [r for r in ch4_data.training_records(twin, seed=0, duration=0.8)
                if r.name in ("chirp_1_100Hz", "triangle_800Vps", "repeating_stair")]
        recs.append(ch4_data.validation_record(twin, seed=100, duration=0.8))
        return {"u": np.concatenate([r.u for r in recs]), "y": np.concatenate([r.y for r in recs]),
                "y_true": np.concatenate([r.y_true for r in recs]), "dt": ch4_data.TS_MODEL, "test": 0.25,
                "unit": "um",
                "about": "ch4 twin records at 1 ms, 0.8 s each: " + ", ".join(r.name for r in recs)
                         + " (the last is the test part)"}
    if name == "stack":
        ts = ch4_data.TS_SIM
        block = sg.concatenate(sg.sine(1.0, ts, 1.0, 20.0), sg.sine(0.4, ts, 10.0, 20.0))
        volts = sg.concatenate(block, block, block, block)
        r = ch4_data._record(twin, "stack_1Hz_10Hz", volts, seed=300)
        step = 2  # the model rate 2 ms: 500 samples per 1 Hz cycle, 50 per 10 Hz cycle
        return {"u": r.u[::step], "y": r.y[::step], "y_true": r.y_true[::step], "dt": ch4_data.TS_MODEL * step,
                "test": 0.25, "unit": "um",
                "about": "stack twin (ch4 rig, optical sensor 0.09 um) under voltage drive, 20 V sine blocks of "
                         "one 1 Hz and four 10 Hz cycles at 2 ms; 3 blocks fit, the 4th tests"}
    raise SystemExit(f"data set: expected one of wh, duffing, ch4, stack, got {name!r}")


def _f(x):
    return float(x) if x is not None and math.isfinite(x) else None


def long_search(ds: dict, cap_s: float, log) -> tuple[list, dict]:
    """Every candidate of the default grid on the whole fit part, until ``cap_s`` [s] is spent."""
    u, y, dt = ds["u"], ds["y"], ds["dt"]
    n_fit = int(round(u.size * (1.0 - ds["test"])))
    base = IdentifyOptions(threshold=0.01 * float(np.ptp(u[:n_fit])))  # the search's one threshold
    # the cheap classes first and whole (ARX with and without refinement, with and without an operator regressor,
    # the operators alone, fuzzy and Hammerstein without refinement), then the rest in the seeded round-robin
    # order of ident.search, so a capped run covers the cheap classes and samples the others
    cheap = lambda o: o.model in ("arx", "pi", "gpi", "preisach", "boucwen") or (  # noqa: E731
        o.model in ("fuzzy", "hammerstein") and not o.refine)
    cands = sorted(_candidates(default_grid(), base, seed=0), key=lambda o: not cheap(o))
    rows = []
    start = time.perf_counter()
    for i, o in enumerate(cands):
        if time.perf_counter() - start > cap_s:
            break
        row = _row(o)
        row["round"] = 0
        t0 = time.perf_counter()
        try:
            # the refinement iterations of the search's last round (ident.search.SEARCH_REFINE_ITER)
            o = replace(o, holdout=VALIDATION, refine_iter=min(refine_iterations(o), SEARCH_REFINE_ITER))
            model, met = identify_trace(u[:n_fit], y[:n_fit], dt, o)
            row.update(one_step_rmse=_f(met["one_step"]["rmse"]), free_run_rmse=_f(met["free_run"]["rmse"]),
                       free_run_nrmse=_f(met["free_run"]["nrmse"]))
            tm = held_out_metrics(model, u, y, n_fit)  # as ident.search tests its choice
            row.update(test_free_run_rmse=_f(tm["free_run"]["rmse"]), test_free_run_nrmse=_f(tm["free_run"]["nrmse"]),
                       test_one_step_rmse=_f(tm["one_step"]["rmse"]))
        except Exception as exc:  # noqa: BLE001 - a failed fit is a row of the table
            row["error"] = f"{type(exc).__name__}: {str(exc)[:160]}"
        row["fit_s"] = round(time.perf_counter() - t0, 3)
        rows.append(row)
        log(f"[{i + 1}/{len(cands)}] {row['structure']}: val {row['free_run_rmse']} test "
            f"{row.get('test_free_run_rmse')} ({row['fit_s']:.1f} s)")
    covered = {}
    for r in rows:
        covered[r["model"]] = covered.get(r["model"], 0) + 1
    return rows, {"candidates_in_grid": len(cands), "candidates_fitted": len(rows), "per_map": covered,
                  "elapsed_s": round(time.perf_counter() - start, 1)}


def _score(r):
    return r["free_run_rmse"] if r["free_run_rmse"] is not None else math.inf


def write_csv(rows, path: Path) -> None:
    cols = TABLE_COLUMNS + EXTRA_COLUMNS
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(cols)
        for r in sorted(rows, key=_score):
            w.writerow(["" if r.get(c) is None else (format(r[c], ".6g") if isinstance(r[c], float) else r[c])
                        for c in cols])


def read_csv(path: Path) -> list[dict]:
    """The rows of a table written by :func:`write_csv`: numbers as floats, refine as bool, blanks as None."""
    rows = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            row = {}
            for k, v in r.items():
                if v == "":
                    row[k] = None
                elif k in ("refine", "stopped"):
                    row[k] = v == "True"
                else:
                    try:
                        row[k] = float(v) if k not in ("structure", "model", "extrema", "operator", "error") else v
                    except ValueError:
                        row[k] = v
            rows.append(row)
    return rows


def _summary_long(ds, rows, cover) -> dict:
    fitted = [r for r in rows if r["free_run_rmse"] is not None]
    best = min(fitted, key=_score)
    tested = [r for r in rows if r.get("test_free_run_rmse") is not None]
    oracle = min(tested, key=lambda r: r["test_free_run_rmse"])
    out = {**cover, "best": best["structure"], "best_val_free_run_rmse": best["free_run_rmse"],
           "best_test_free_run_rmse": best["test_free_run_rmse"],
           "lowest_test_free_run_rmse": oracle["test_free_run_rmse"], "lowest_test_structure": oracle["structure"]}
    linear = lambda r: r["model"] == "arx" and r.get("operator") in (None, "", "none")  # noqa: E731 - no operator
    for label, keep in (("arx", lambda r: linear(r) and not r["refine"]),
                        ("arx_refined", lambda r: linear(r) and r["refine"])):
        pick = [r for r in fitted if keep(r)]
        if pick:
            b = min(pick, key=_score)
            out[f"best_{label}"] = b["structure"]
            out[f"best_{label}_test_free_run_rmse"] = b["test_free_run_rmse"]
    return out


def _g(x, unit=""):
    return "-" if x is None else f"{x:.4g}{unit}"


def report_lines(names) -> list[str]:
    """Markdown rows: long search (coverage, best, its test error), auto (choice, test error), ratio, floor."""
    out = ["| set | long search: fitted / grid (s) | best (the search's rule) | test RMSE | lowest test RMSE of the table | "
           "auto: candidates (s) | auto's choice | test RMSE | auto / best | noise floor | best ARX test RMSE |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name in names:
        lp, ap = HERE / f"search_exhaustive_{name}.json", HERE / f"search_auto_{name}.json"
        lg = json.loads(lp.read_text()) if lp.exists() else {}
        au = json.loads(ap.read_text()) if ap.exists() else {}
        ls, a = lg.get("long_search", {}), au.get("auto", {})
        unit = " " + (lg or au).get("unit", "")
        ratio = (a["test_free_run_rmse"] / ls["best_test_free_run_rmse"]
                 if a.get("test_free_run_rmse") and ls.get("best_test_free_run_rmse") else None)
        out.append(f"| {name} | {ls.get('candidates_fitted', '-')} / {ls.get('candidates_in_grid', '-')} "
                   f"({ls.get('elapsed_s', '-')}) | {ls.get('best', '-')} | {_g(ls.get('best_test_free_run_rmse'), unit)} | "
                   f"{_g(ls.get('lowest_test_free_run_rmse'), unit)} ({ls.get('lowest_test_structure', '-')}) | "
                   f"{a.get('candidates', '-')} ({a.get('elapsed_s', '-')}) | {a.get('chosen', '-')} | "
                   f"{_g(a.get('test_free_run_rmse'), unit)} | {_g(ratio)} | "
                   f"{_g((lg or au).get('noise_floor_rmse'), unit)} | {_g(ls.get('best_arx_test_free_run_rmse'), unit)} |")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dataset", choices=("wh", "duffing", "ch4", "stack", "all"))
    p.add_argument("phase", choices=("long", "auto", "report", "summary", "finalists"),
                   help="long: the long search; auto: identify --auto's search; report: the markdown table of the "
                        "JSON files written (dataset 'all': every data set); finalists: the long search's best "
                        "FINALISTS by validation on the front window, and its best under the search's rule")
    p.add_argument("--cap", type=float, default=900.0, help="long: seconds (stops launching fits after them)")
    p.add_argument("--budget", type=float, default=AUTO_BUDGET_S, help="auto: search budget [s]")
    p.add_argument("--suffix", default="", help="auto: write search_auto_<set><suffix>.json (e.g. _before)")
    args = p.parse_args(argv)

    def log(line):
        print(line, file=sys.stderr, flush=True)

    if args.phase == "summary":  # the long search's summary again from its CSV table (no fit)
        for name in ["wh", "duffing", "ch4", "stack"] if args.dataset == "all" else [args.dataset]:
            path = HERE / f"search_exhaustive_{name}.json"
            out = json.loads(path.read_text())
            cover = {k: out["long_search"][k] for k in ("candidates_in_grid", "candidates_fitted", "per_map",
                                                        "elapsed_s")}
            rows = read_csv(HERE / f"search_exhaustive_{name}.csv")
            out["long_search"] = _summary_long(None, rows, cover)
            path.write_text(json.dumps(out, indent=1) + "\n")
        return 0
    if args.phase == "finalists":  # the long search's choice under ident.search's rule (its front window)
        for name in ["wh", "duffing", "ch4", "stack"] if args.dataset == "all" else [args.dataset]:
            ds = dataset(name)
            u, y = ds["u"], ds["y"]
            n_fit = int(round(u.size * (1.0 - ds["test"])))
            n_val = int(round(n_fit * VALIDATION))
            base = IdentifyOptions(threshold=0.01 * float(np.ptp(u[:n_fit])))  # the search's one threshold
            opts = {_structure(o): o for o in _candidates(default_grid(), base, seed=0)}
            rows = [r for r in read_csv(HERE / f"search_exhaustive_{name}.csv") if r["free_run_rmse"] is not None]
            finals = sorted(rows, key=_score)[:FINALISTS]
            for r in finals:
                r["front_window_rmse"] = front_window_rmse(opts[r["structure"]], u[:n_fit], y[:n_fit], ds["dt"], n_val)
                log(f"{name}: front window: {r['structure']}: {r['front_window_rmse']:.6g}")
            best = min(finals, key=lambda r: max(_score(r), r["front_window_rmse"]))
            path = HERE / f"search_exhaustive_{name}.json"
            out = json.loads(path.read_text())
            ls = out["long_search"]
            ls["front_window"] = {r["structure"]: _f(r["front_window_rmse"]) for r in finals}
            ls["best_by_validation"], ls["best_by_validation_test_free_run_rmse"] = finals[0]["structure"], \
                finals[0]["test_free_run_rmse"]
            ls["best"], ls["best_val_free_run_rmse"] = best["structure"], best["free_run_rmse"]
            ls["best_test_free_run_rmse"] = best["test_free_run_rmse"]
            path.write_text(json.dumps(out, indent=1) + "\n")
        return 0
    if args.phase == "report":
        print("\n".join(report_lines(["wh", "duffing", "ch4", "stack"] if args.dataset == "all" else [args.dataset])))
        return 0
    ds = dataset(args.dataset)
    u, y = ds["u"], ds["y"]
    n_fit = int(round(u.size * (1.0 - ds["test"])))
    noise_floor = float(np.sqrt(np.mean((y[n_fit:] - ds["y_true"][n_fit:]) ** 2)))
    head = {"dataset": args.dataset, "about": ds["about"], "samples": int(u.size), "fit_samples": n_fit,
            "dt": ds["dt"], "unit": ds["unit"], "fit_output_range": float(np.ptp(y[:n_fit])),
            "test_output_range": float(np.ptp(y[n_fit:])), "noise_floor_rmse": noise_floor}
    log(f"{args.dataset}: {ds['about']}; fit {n_fit} samples, noise floor {noise_floor:.4g} {ds['unit']}")
    if args.phase == "long":
        rows, cover = long_search(ds, args.cap, log)
        write_csv(rows, HERE / f"search_exhaustive_{args.dataset}.csv")
        out = {**head, "long_search": _summary_long(ds, rows, cover)}
        path = HERE / f"search_exhaustive_{args.dataset}.json"
    else:
        t0 = time.perf_counter()
        found = search(u, y, dt=ds["dt"], budget_s=args.budget, test=ds["test"], base=IdentifyOptions(), seed=0,
                       log=lambda line: log("auto: " + line))
        info = found.model.training_["search"]
        out = {**head, "auto": {"budget_s": args.budget, "elapsed_s": round(time.perf_counter() - t0, 1),
                                "chosen": info["chosen"], "candidates": len(found.table), "rounds": info["rounds"],
                                "brackets": info.get("brackets"), "time_caps_s": info.get("time_caps_s"),
                                "stopped": sum(1 for r in found.table if r.get("stopped")),
                                "test_free_run_rmse": _f(found.test["free_run"]["rmse"]) if found.test else None,
                                "table": found.table}}
        path = HERE / f"search_auto_{args.dataset}{args.suffix}.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    log(json.dumps({k: v for k, v in out.get("long_search", out.get("auto", {})).items() if k != "table"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
