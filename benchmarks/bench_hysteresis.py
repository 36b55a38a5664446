"""Hysteresis operator models on the stack twin under voltage drive: ``python benchmarks/bench_hysteresis.py [--search S]``.

Records (issue 15, "Done when"): the ch4 stack twin (``experiments.ch4_data.ch4_twin``: optical sensor of
0.09 um resolution) under voltage drive, a 20 V sine at 1 Hz for 8 s and at 10 Hz for 2 s, at the models'
Ts = 1 ms. Each model is fitted on the first 75 % of the record (6 and 15 cycles) and scored on the last
25 % (2 and 5 later cycles) by its free run from the start of the record (the operator and the NARX part
simulated over the fit cycles and on, never reset to a measurement): RMSE against the sensor's record y
and against the twin's true displacement y_true [um].

Sensor noise floor on the test cycles: ``floor_sensor`` = RMSE(y - y_clean), where y_clean is the same run
(same seed) with the sensor's noise and quantisation off (``sensor.noise`` = 0, ``sensor.resolution`` = 0):
the part of the record that no model of the actuator can predict (3 nm noise and the ch4 rig's 0.09 um
resolution, about 0.026 um rms). Also shown: RMSE(y - y_true) (y_true, the twin's displacement, is taken one
simulation step apart from the sensor's sample, which at 10 Hz adds about 0.02 um). Each model's error is
given against y (the record), y_clean (the deterministic part) and y_true. A periodic record's quantisation
error repeats from cycle to cycle, so a model can come slightly below the floor on y.

With ``--search S`` the structure search (``ident.search``, default grid with the operator candidates) runs
on each record with a budget of S seconds (fit part = the first 75 %, test = the rest).
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from piezohybrid import signals as sg
from piezohybrid.experiments.ch4_data import STACK, TS_MODEL, TS_SIM, _record, ch4_twin
from piezohybrid.plant.twin import Twin
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.operators import fit_operator_model
from piezohybrid.ident.refine import refine_output_error
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.semilinear import SemiLinearANN

FIT = 0.75


def rmse(e) -> float:
    return float(math.sqrt(float(np.mean(np.square(e)))))


def records():
    """(frequency [Hz], record, the same record without sensor noise and quantisation)."""
    twin = ch4_twin()
    clean = Twin(STACK, {"sensor.resolution": 0.0, "sensor.noise": 0.0})
    out = []
    for f, dur in ((1.0, 8.0), (10.0, 2.0)):
        volts = sg.sine(dur, TS_SIM, f, 20.0)
        out.append((f, _record(twin, f"sine_{f:g}Hz", volts, 7), _record(clean, f"sine_{f:g}Hz", volts, 7)))
    return out


def models(spec):
    """(name, fit function u, y -> model) of every model compared."""
    def arx(u, y):
        return NarxModel(spec, ARX(), dt=TS_MODEL).fit(u, y)

    def arx_ref(u, y):
        return refine_output_error(arx(u, y), u, y).model

    out = [("ARX u2 y3", arx), ("ARX u2 y3 refined", arx_ref)]
    for op in ("pi", "gpi", "preisach", "boucwen"):
        out.append((f"{op} alone", lambda u, y, op=op: fit_operator_model(u, y, operator=op, dt=TS_MODEL)))
    for op in ("pi", "gpi", "preisach", "boucwen"):
        out.append((f"hammerstein {op}", lambda u, y, op=op: fit_operator_model(
            u, y, operator=op, form="hammerstein", spec=spec, dt=TS_MODEL)))
    out.append(("ARX + gpi regressor", lambda u, y: fit_operator_model(
        u, y, operator="gpi", form="regressor", spec=spec, estimator=ARX(), dt=TS_MODEL)))
    out.append(("semilinear(5) + gpi regressor", lambda u, y: fit_operator_model(
        u, y, operator="gpi", form="regressor", spec=spec, estimator=SemiLinearANN(n_sigmoid=5, n_linear=1, seed=0),
        dt=TS_MODEL)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--search", type=float, default=0.0, help="budget of ident.search per record [s] (0: none)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    spec = NarxSpec(input_lags=2, output_lags=3, delay=1)
    report = []
    for f, rec, cl in records():
        u, y, yt, yc = rec.u, rec.y, rec.y_true, cl.y
        n = int(round(FIT * u.size))
        f_sensor, f_true = rmse(y[n:] - yc[n:]), rmse(y[n:] - yt[n:])
        rows = []
        for name, fit in models(spec):
            t0 = time.perf_counter()
            m = fit(u[:n], y[:n])
            fit_s = time.perf_counter() - t0
            p = m.predict(u, y[:m.first_index])
            rows.append({"model": name, "rmse_y": rmse(p[n:] - y[n:]), "rmse_clean": rmse(p[n:] - yc[n:]),
                         "rmse_true": rmse(p[n:] - yt[n:]), "fit_s": round(fit_s, 2)})
        if args.search > 0:
            from piezohybrid.ident.search import search
            t0 = time.perf_counter()
            found = search(u, y, dt=TS_MODEL, budget_s=args.search, test=1.0 - FIT)
            m = found.model
            p = m.predict(u, y[:m.first_index])
            rows.append({"model": f"search ({found.table[0]['structure']})", "rmse_y": rmse(p[n:] - y[n:]),
                         "rmse_clean": rmse(p[n:] - yc[n:]), "rmse_true": rmse(p[n:] - yt[n:]), "fit_s": round(time.perf_counter() - t0, 2),
                         "search_test_rmse": found.test["free_run"]["rmse"] if found.test else None})
        arx = rows[0]["rmse_y"]
        report.append({"freq_hz": f, "n_samples": int(u.size), "n_fit": n, "range_um": float(np.ptp(y)),
                       "floor_sensor_um": f_sensor, "y_minus_true_um": f_true, "models": rows})
        if not args.json:
            print(f"{f:g} Hz sine, 20 V: {u.size} samples, fit {n}, test {u.size - n}; range {np.ptp(y):.3f} um; "
                  f"sensor noise floor RMSE(y - y_clean) {f_sensor:.4f} um; RMSE(y - y_true) {f_true:.4f} um")
            arx_c = rows[0]["rmse_clean"]
            print(f"  {'model':44s} {'RMSE y [um]':>11s} {'/floor':>7s} {'ARX/it':>7s} {'vs clean':>8s} "
                  f"{'ARX/it':>7s} {'vs true':>8s} {'fit s':>6s}")
            for r in rows:
                print(f"  {r['model'][:44]:44s} {r['rmse_y']:11.4f} {r['rmse_y'] / f_sensor:7.2f} "
                      f"{arx / r['rmse_y']:7.2f} {r['rmse_clean']:8.4f} {arx_c / r['rmse_clean']:7.2f} "
                      f"{r['rmse_true']:8.4f} {r['fit_s']:6.1f}")
    if args.json:
        print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
