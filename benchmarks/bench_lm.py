"""Fit speed of the semi-linear ANN NARX model with output-error refinement (issue 15 item 2).

``python benchmarks/bench_lm.py [--sizes 10000,20000,40000,100000] [--before-sizes 10000] [--json OUT]``;
``python benchmarks/bench_lm.py --csv rec.csv [--csv-samples 50000]`` writes the fit record as a CSV
for ``piezohybrid identify`` (benchmarks/README.md, identify through the command line).

Data: a synthetic hysteretic system generated here, seeded: a play-type Prandtl-Ishlinskii
sum (six operators, ``plant.hysteresis.pi_run``) followed by a lightly damped second-order
low-pass (poles 0.9 +/- 0.25j, unit DC gain), with white output noise of 0.01 (the output
spans about 46 units). Input: low-pass filtered Gaussian noise (4th-order Butterworth at
0.02 of Nyquist) with a slow random amplitude envelope, so the loops have every size.
The fit record has N samples; the test record (10,000 samples) comes from another seed and is
never seen by either fit. Errors: free-run RMSE on the test record from sample 50 on
[output units] and the same as % of the test output's range.

Structures: 15 regressors (7 input terms u[k-1..k-7], ``input_lags=6``, and 8 output lags, delay 1) and
20 (10 and 10), 20 tanh
neurons and 1 linear neuron (358 and 463 network weights).

* **before**: the code of a baseline git ref (default ``main``), as ``identify --model semilinear
  --refine`` runs it: ``SemiLinearANN(n_sigmoid=20, n_linear=1, seed=0)`` (200 epochs on every
  row) then ``refine_output_error(model, u, y, max_iter=30)`` (five stages of 30 iterations).
  It runs in a child process on the ref's ``src`` exported by ``git archive`` (so it is the
  baseline's code on the same machine, in the same run).
* **after**: ``ident.fastfit.fit_semilinear(spec, u, y, hidden=20, seed=0)``: the last 20 % of the
  record held out, the one-step fit stopped by the free-run error there, the refinement (one
  multiple-shooting stage, then the free run, at most 12 iterations each) stopped and chosen by
  the same error; normal equations formed blockwise in compiled code.
* **after, 2 starts**: the same with ``n_starts=2`` (two seeded starts in two threads).

Times are wall-clock seconds of one fit (numba kernels compiled beforehand by a small warm-up
fit), on whatever the machine's load is: the load average is recorded with the results.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.signal as ss

HERE = Path(__file__).resolve().parent
TEST_SAMPLES = 10_000
EVAL_START = 50
STRUCTURES = {15: (7, 8), 20: (10, 10)}
HIDDEN = 20


def record(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Input u and output y of the synthetic hysteretic system (module docstring), n samples."""
    from piezohybrid.plant.hysteresis import pi_run

    rng = np.random.default_rng(seed)
    b, a = ss.butter(4, 0.02)
    w = ss.lfilter(b, a, rng.standard_normal(n + 2000))[2000:]
    env = 0.5 + 4.0 * np.abs(ss.lfilter(*ss.butter(2, 0.001), rng.standard_normal(n + 4000))[4000:])
    u = 10.0 * w / np.std(w) * np.clip(env, 0.2, 1.5)
    thresholds = np.array([0.0, 1.0, 2.0, 4.0, 6.0, 9.0])
    weights = np.array([0.6, 0.25, 0.2, 0.15, 0.1, 0.05])
    h = np.empty(n)
    pi_run(u, thresholds, weights, np.zeros(thresholds.size), h)
    den = np.real(np.poly([0.9 + 0.25j, 0.9 - 0.25j]))
    y = ss.lfilter([den.sum()], den, h) + 0.01 * rng.standard_normal(n)
    return u, y


def test_error(model, ut, yt) -> tuple[float, float]:
    """Free-run RMSE on the test record [output units] and as % of its range."""
    e = model.predict(ut, yt)[EVAL_START:] - yt[EVAL_START:]
    rmse = float(np.sqrt(np.mean(e * e))) if np.all(np.isfinite(e)) else float("nan")
    return rmse, 100.0 * rmse / float(np.ptp(yt[EVAL_START:]))


def _spec(n_reg: int):
    from piezohybrid.ident.regressors import NarxSpec

    nu, ny = STRUCTURES[n_reg]
    return NarxSpec(input_lags=nu - 1, output_lags=ny, delay=1)  # nu input terms u[k-1] .. u[k-nu]


def run_before(n: int, n_reg: int) -> dict:
    """The baseline's identify --model semilinear --refine (module docstring), timed."""
    from piezohybrid.ident.narx import NarxModel
    from piezohybrid.ident.refine import refine_output_error
    from piezohybrid.ident.semilinear import SemiLinearANN

    u, y = record(n, 1)
    ut, yt = record(TEST_SAMPLES, 2)
    spec = _spec(n_reg)
    warm = NarxModel(spec, SemiLinearANN(n_sigmoid=HIDDEN, n_linear=1, seed=0, max_epochs=1)).fit(u[:600], y[:600])
    refine_output_error(warm, u[:600], y[:600], max_iter=1, horizons=(5,))
    t0 = time.perf_counter()
    m = NarxModel(spec, SemiLinearANN(n_sigmoid=HIDDEN, n_linear=1, seed=0), dt=1e-3).fit(u, y)
    t1 = time.perf_counter()
    res = refine_output_error(m, u, y, max_iter=30)
    t2 = time.perf_counter()
    rmse, pct = test_error(res.model, ut, yt)
    rmse_fit, _ = test_error(m, ut, yt)
    return {"fit_s": t1 - t0, "refine_s": t2 - t1, "total_s": t2 - t0, "test_rmse": rmse, "test_pct_range": pct,
            "test_rmse_before_refine": rmse_fit, "epochs": int(m.estimator_.n_epochs_),
            "refine_iter": [int(v) for v in res.n_iter]}


def run_after(n: int, n_reg: int, n_starts: int = 1) -> dict:
    from piezohybrid.ident.fastfit import fit_semilinear

    u, y = record(n, 1)
    ut, yt = record(TEST_SAMPLES, 2)
    spec = _spec(n_reg)
    fit_semilinear(spec, u[:1200], y[:1200], hidden=HIDDEN, max_epochs=1, refine_iter=1, n_starts=n_starts)
    t0 = time.perf_counter()
    r = fit_semilinear(spec, u, y, hidden=HIDDEN, seed=0, dt=1e-3, n_starts=n_starts)
    total = time.perf_counter() - t0
    rmse, pct = test_error(r.model, ut, yt)
    return {"fit_s": r.fit_s, "refine_s": r.refine_s, "total_s": total, "test_rmse": rmse, "test_pct_range": pct,
            "epochs": r.n_epochs, "best_epoch": r.best_epoch, "refine_iter": list(r.refinement.n_iter),
            "val_rmse_fit": r.val_rmse_fit, "val_rmse_refined": r.val_rmse_refined}


def _before_child(ref: str, n: int, n_reg: int) -> dict:
    """run_before in a child process on the ``src`` of git ref ``ref``."""
    with tempfile.TemporaryDirectory() as tmp:
        root = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=HERE, check=True, capture_output=True,
                              text=True).stdout.strip()
        arch = subprocess.run(["git", "archive", ref, "src"], cwd=root, check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", tmp], input=arch, check=True)
        env = dict(os.environ, PYTHONPATH=str(Path(tmp) / "src"))
        code = (f"import json, sys; sys.path.insert(0, {str(HERE)!r}); import bench_lm; "
                f"print(json.dumps(bench_lm.run_before({n}, {n_reg})))")
        out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
        return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10000,20000,40000,100000")
    ap.add_argument("--regressors", default="15,20")
    ap.add_argument("--before-sizes", default="10000", help="sizes the baseline also runs (it takes minutes each)")
    ap.add_argument("--before-ref", default="main")
    ap.add_argument("--starts-at", default="40000", help="sizes also fitted with n_starts=2 (15 regressors)")
    ap.add_argument("--json", default=None, help="write the results here as they come")
    ap.add_argument("--csv", default=None, help="only write the fit record (seed 1) of --csv-samples samples to this "
                    "CSV (columns time [s], u, y; dt 1 ms) for the identify command, and exit")
    ap.add_argument("--csv-samples", type=int, default=50_000)
    args = ap.parse_args(argv)
    if args.csv:
        u, y = record(args.csv_samples, 1)
        t = 1e-3 * np.arange(u.size)
        np.savetxt(args.csv, np.column_stack([t, u, y]), delimiter=",", header="time,u,y", comments="", fmt="%.10g")
        return 0
    sizes = [int(v) for v in args.sizes.split(",") if v]
    regs = [int(v) for v in args.regressors.split(",") if v]
    before_sizes = {int(v) for v in args.before_sizes.split(",") if v}
    starts_at = {int(v) for v in args.starts_at.split(",") if v}
    rev = subprocess.run(["git", "rev-parse", "--short", args.before_ref], cwd=HERE, capture_output=True,
                         text=True).stdout.strip()
    out = {"load_average_start": os.getloadavg(), "cpu_count": os.cpu_count(), "before_ref": f"{args.before_ref} "
           f"({rev})", "numba_threads": os.environ.get("NUMBA_NUM_THREADS"), "rows": []}

    def emit(row):
        out["rows"].append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)
        if args.json:
            Path(args.json).write_text(json.dumps(out, indent=1))

    for n_reg in regs:
        for n in sizes:
            emit({"variant": "after", "samples": n, "regressors": n_reg, **run_after(n, n_reg),
                  "load": os.getloadavg()[0]})
            if n_reg == 15 and n in starts_at:
                emit({"variant": "after, 2 starts", "samples": n, "regressors": n_reg, **run_after(n, n_reg, 2),
                      "load": os.getloadavg()[0]})
    for n_reg in regs:
        for n in sizes:
            if n in before_sizes:
                emit({"variant": "before", "samples": n, "regressors": n_reg, **_before_child(args.before_ref, n, n_reg),
                      "load": os.getloadavg()[0]})
    out["load_average_end"] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    print("| variant | samples | regressors | fit s | refine s | total s | test free-run RMSE | % of range |")
    print("|---|---|---|---|---|---|---|---|")
    for r in out["rows"]:
        print(f"| {r['variant']} | {r['samples']} | {r['regressors']} | {r['fit_s']:.1f} | {r['refine_s']:.1f} | "
              f"{r['total_s']:.1f} | {r['test_rmse']:.4f} | {r['test_pct_range']:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
