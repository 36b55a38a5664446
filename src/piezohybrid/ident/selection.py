"""Choosing the consequent cutoff of a Sugeno NARX model by free-run cross-validation.

First-order consequents on lagged inputs have nearly collinear columns (the
lags of a constant-rate ramp differ by a constant), so plain least squares may
put large opposite coefficients on directions one-step data do not determine;
a free run then amplifies them. ``SugenoEstimator(rcond=...)`` truncates those
directions (see ``sugeno._solve_lstsq``). :func:`choose_rcond` picks the cutoff
whose models run free best on records they were not fitted to: for each record
left out, the clustering model (genfis2) is built once on the others, its
consequents are refitted with every candidate cutoff, and each version runs
free on the record left out. A fold's RMSE is capped at that record's output
range, so a diverging run counts as a bad run rather than an infinite one; the
score of a cutoff is the mean over the folds [output units].

ANFIS training is not part of the search (it would multiply the cost by the
epochs); the chosen cutoff is then used for the final fit, ANFIS included.
"""
from __future__ import annotations

import copy
import math
from typing import Sequence

import numpy as np

from ..errors import PiezoTypeError, PiezoValueError, require_int, require_positive, require_signal
from .narx import NarxModel, SugenoEstimator
from .regressors import NarxSpec, build_regressors
from .sugeno import check_rcond

#: Candidate cutoffs [relative singular value]; None is plain least squares.
RCOND_GRID = (None, 1e-4, 1e-3, 1e-2, 1e-1)


def free_run_rmse(model, u: np.ndarray, y: np.ndarray) -> float:
    """Free-run RMSE of ``model`` over one record [output units], capped at the record's output range.

    A run that diverges (non-finite, or further off than the range) scores the range.
    """
    p = model.predict(u, y, steps_ahead=None)
    f = model.first_index
    cap = float(np.ptp(y))
    with np.errstate(over="ignore", invalid="ignore"):
        r = float(np.sqrt(np.mean((p[f:] - y[f:]) ** 2)))
    return min(r, cap) if math.isfinite(r) else cap


def split_record(u, y, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Cut one record into ``n`` contiguous parts of (nearly) equal length, for cross-validation."""
    uu = require_signal("u", u)
    yy = require_signal("y", y)
    if uu.size != yy.size:
        raise PiezoValueError(f"y: expected {uu.size} samples (the length of u), got {yy.size}")
    n = require_int("n", n, minimum=2)
    edges = np.linspace(0, uu.size, n + 1).round().astype(int)
    return ([uu[a:b] for a, b in zip(edges[:-1], edges[1:])],
            [yy[a:b] for a, b in zip(edges[:-1], edges[1:])])


def choose_rcond(spec: NarxSpec, u_records: Sequence, y_records: Sequence, dt: float | None = None, *,
                 radius: float = 0.5, squash: float = 1.25, accept: float = 0.5, reject: float = 0.15,
                 grid: Sequence = RCOND_GRID) -> tuple[float | None, dict[str, float]]:
    """The cutoff of ``grid`` with the lowest leave-one-record-out free-run RMSE (module docstring).

    Parameters
    ----------
    spec : NarxSpec
        Regressors of the model.
    u_records, y_records : sequence of array_like
        At least two training records: input [input units] and output [output units].
    dt : float, optional
        Sampling interval [s] (kept with the models; not used in the search).
    radius, squash, accept, reject : float
        Subtractive-clustering settings of the Sugeno model [dimensionless].
    grid : sequence of (float in (0, 1) or None)
        Candidate cutoffs [relative singular value].

    Returns
    -------
    (rcond, scores)
        The chosen cutoff and the score of every candidate [output units], keyed
        ``"none"`` or the cutoff printed with ``:g``.
    """
    if not isinstance(spec, NarxSpec):
        raise PiezoTypeError(f"spec: expected a NarxSpec, got {type(spec).__name__}")
    us, ys = list(u_records), list(y_records)
    if len(us) < 2 or len(us) != len(ys):
        raise PiezoValueError(f"u_records, y_records: expected two or more records of each, equally many, "
                              f"got {len(us)} and {len(ys)}")
    grid = tuple(grid)
    if not grid:
        raise PiezoValueError("grid: expected at least one candidate cutoff, got none")
    for rc in grid:
        check_rcond(rc)
    if dt is not None:
        require_positive("dt", dt)
    us = [require_signal(f"u_records[{i}]", u) for i, u in enumerate(us)]
    ys = [require_signal(f"y_records[{i}]", y) for i, y in enumerate(ys)]
    errs = np.zeros((len(grid), len(us)))
    for i in range(len(us)):
        rest_u = [u for j, u in enumerate(us) if j != i]
        rest_y = [y for j, y in enumerate(ys) if j != i]
        est = SugenoEstimator(radii=radius, squash=squash, accept=accept, reject=reject)
        base = NarxModel(spec, est, dt=dt).fit(rest_u, rest_y)
        rows = [build_regressors(spec, u, y) for u, y in zip(rest_u, rest_y)]
        Xn = base.x_normaliser_.transform(np.vstack([x for x, _, _ in rows]))
        tn = base.y_normaliser_.transform(np.concatenate([t for _, t, _ in rows]))
        for g, rc in enumerate(grid):
            m = copy.deepcopy(base)
            m.estimator_.model_.fit_consequents(Xn, tn, rc)
            errs[g, i] = free_run_rmse(m, us[i], ys[i])
    score = errs.mean(axis=1)
    scores = {("none" if rc is None else f"{rc:g}"): float(v) for rc, v in zip(grid, score)}
    return grid[int(np.argmin(score))], scores
