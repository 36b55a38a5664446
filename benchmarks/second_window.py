"""A second validation window for the long search's best candidates (issue 15, the Duffing criterion).

For the best ``top`` rows of ``search_exhaustive_<set>.csv`` (by the validation part, the last 30 % of the fit
part), fit the candidate again on the first 50 % of the fit part and score its free run on the next 20 %
(the training part's last two sevenths), with the search's refinement iterations. Prints both scores, their
mean and the test error, and which candidate each rule chooses (the validation part alone, the mean of
both windows, the worse of them). With ``--front`` the second window is the
first 30 % of the fit part instead, scored from rest after a fit on the rest of the fit part (95 % of it fitted)::

    NUMBA_NUM_THREADS=1 PYTHONPATH=src python benchmarks/second_window.py duffing 12 [--front]
"""
from __future__ import annotations

import csv
import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from piezohybrid.ident.search import SEARCH_REFINE_ITER, _candidates, _structure, default_grid, front_window_rmse
from piezohybrid.ident.workflow import IdentifyOptions, identify_trace, refine_iterations

sys.path.insert(0, str(Path(__file__).resolve().parent))
from search_exhaustive import HERE, dataset  # noqa: E402


def main(name: str, top: int, front: bool = False) -> None:
    ds = dataset(name)
    u, y, dt = ds["u"], ds["y"], ds["dt"]
    n_fit = int(round(u.size * (1.0 - ds["test"])))
    base = IdentifyOptions(threshold=0.01 * float(np.ptp(u[:n_fit])))  # the search's one threshold
    cands = {_structure(o): o for o in _candidates(default_grid(), base, seed=0)}
    with open(HERE / f"search_exhaustive_{name}.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    n2 = int(round(0.7 * n_fit))
    out = []
    for r in rows[:top]:
        o = cands[r["structure"]]
        o = replace(o, holdout=0.2 / 0.7, refine_iter=min(refine_iterations(o), SEARCH_REFINE_ITER))
        try:
            if front:  # the search's own front window (ident.search.front_window_rmse)
                v2 = front_window_rmse(o, u[:n_fit], y[:n_fit], dt, int(round(0.3 * n_fit)))
            else:
                _, met = identify_trace(u[:n2], y[:n2], dt, o)
                v2 = met["free_run"]["rmse"]
        except Exception:  # noqa: BLE001 - a failed fit scores inf
            v2 = math.inf
        v1, te = float(r["free_run_rmse"]), float(r["test_free_run_rmse"])
        out.append((r["structure"], v1, v2, te))
        print(f"{r['structure'][:50]:50s} window 1 {v1:.5g}  window 2 {v2:.5g}  mean {(v1 + v2) / 2:.5g}  "
              f"test {te:.5g}", flush=True)
    one = min(out, key=lambda t: t[1])
    two = min(out, key=lambda t: (t[1] + t[2]) / 2)
    worst = min(out, key=lambda t: max(t[1], t[2]))
    print(f"by the validation part: {one[0]} (test {one[3]:.5g})")
    print(f"by the mean of both windows: {two[0]} (test {two[3]:.5g})")
    print(f"by the worse of both windows: {worst[0]} (test {worst[3]:.5g})")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 12, "--front" in sys.argv[3:])
