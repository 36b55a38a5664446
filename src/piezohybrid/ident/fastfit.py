"""The semi-linear ANN NARX model fitted for its free run, with early stopping on held-out tails.

:func:`fit_semilinear` runs, on records of input u and output y:

1. the last ``validation`` fraction of each record is held out (never fitted);
2. the semi-linear ANN (ch6 eq 23, :class:`~piezohybrid.ident.semilinear.SemiLinearANN`)
   is trained one step ahead (series-parallel, ch4.2 eq 15) by Levenberg-Marquardt on
   the rest, and stopped by the **free-run** error (ch4.2 eq 16) on the held-out tails:
   after ``patience`` epochs without a better free run the best epoch's weights are kept;
   ``n_starts`` starts (seeded, in parallel threads) compete on the same error;
3. with ``refine``, the output-error refinement (:func:`~piezohybrid.ident.refine.refine_output_error`)
   continues from there, stopped and chosen by the same held-out free-run error.

Both fits form their normal equations blockwise in compiled code
(:mod:`~piezohybrid.ident.normal`), so memory and time grow linearly in the samples.
Units: u, y in the record's units; errors in output units.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from piezohybrid.errors import PiezoValueError, require_in_range, require_int
from piezohybrid.ident.kernel import PAR_MAP, pack_params
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.refine import (RefineResult, _Problem, _residuals_kernel,
                                      refine_output_error, split_tails)
from piezohybrid.ident.regressors import NarxSpec, build_regressors

__all__ = ["FAST_HORIZONS", "FitResult", "fit_semilinear", "free_run_monitor"]

#: Refinement stages of :func:`fit_semilinear`: one multiple-shooting stage (reset every 20
#: samples), then the free run. On the benchmark's hysteretic system (benchmarks/README.md,
#: 40,000 samples, 15 regressors) two stages of at most 12 iterations reached the held-out
#: free-run error of refine_output_error's five stages of 30 (0.226 against 0.222-0.226) in
#: half the time.
FAST_HORIZONS = (20, None)


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit_semilinear`.

    Attributes
    ----------
    model : NarxModel
        The fitted (and refined) model.
    val_rmse_fit, val_rmse_refined : float
        Free-run RMSE on the held-out tails after the one-step fit and after the
        refinement (NaN without refinement) [output units].
    fit_s, refine_s : float
        Wall time of each part [s].
    n_epochs, best_epoch : int
        Epochs run and epoch kept by the one-step fit [1].
    refinement : RefineResult or None
        The refinement's own result.
    """

    model: NarxModel
    val_rmse_fit: float
    val_rmse_refined: float
    fit_s: float
    refine_s: float
    n_epochs: int
    best_epoch: int
    refinement: RefineResult | None


def free_run_monitor(model: NarxModel, u_val, y_val, exog_val=None):
    """``monitor(flat) -> free-run RMSE`` on the records ``u_val, y_val`` of ``model`` with the map ``flat``.

    ``flat`` is a semi-linear ANN flat parameter array of the model's map layout
    (:meth:`~piezohybrid.ident.semilinear.SemiLinearANN.to_flat`); the monitor may be called
    from several threads at once (each call has its own buffers). inf when the free run
    is not finite [output units].
    """
    prob = _Problem(model, u_val, y_val, exog_val, None, None)
    packed = prob.params0
    off = int(packed[PAR_MAP])

    def monitor(flat) -> float:
        p = packed.copy()
        if flat.size != p.size - off:
            raise PiezoValueError(f"flat: expected {p.size - off} map parameters, got {flat.size}")
        p[off:] = flat
        res = np.empty(prob.n_res)
        _residuals_kernel(p, prob.U, prob.Y, prob.E, prob.starts, prob.first, 0, np.empty(prob.U.size), res)
        if not np.all(np.isfinite(res)):
            return math.inf
        with np.errstate(over="ignore"):
            v = float(math.sqrt(float(res @ res) / res.size))
        return v if math.isfinite(v) else math.inf

    return monitor


def fit_semilinear(spec: NarxSpec, u, y, *, hidden: int = 20, n_linear: int = 1, dt: float | None = None,
                   seed: int = 0, n_starts: int = 1, validation: float = 0.2, max_epochs: int = 200,
                   patience: int = 10, refine: bool = True, refine_iter: int = 12, refine_patience: int = 5,
                   horizons: Sequence = FAST_HORIZONS, progress=None) -> FitResult:
    """Fit a semi-linear ANN NARX model for its free run (module docstring).

    Parameters
    ----------
    spec : NarxSpec
        Regressors (lags, delay, extrema; no exogenous signals).
    u, y : array_like or list of array_like
        Fit records [input units], [output units].
    hidden : int
        Tanh neurons [1].
    n_linear : int
        Linear neurons [1].
    dt : float, optional
        Sampling interval kept with the model [s].
    seed : int
        Seed of the initial weights; the result is the same for the same seed [1].
    n_starts : int
        Starts of the one-step fit, in parallel threads; the best held-out free run is kept [1].
    validation : float
        Fraction of each record held out for early stopping, in (0, 0.9) [1].
    max_epochs, patience : int
        One-step fit: epoch budget and epochs without a better held-out free run [1].
    refine : bool
        Refine for the output error afterwards.
    refine_iter, refine_patience : int
        Refinement: iterations per stage and iterations without a better held-out free run [1].
    horizons : sequence of int or None
        Refinement stages (:func:`~piezohybrid.ident.refine.refine_output_error`).
    progress : callable, str or None
        Passed to both fits (:func:`~piezohybrid.ident.lm.lm_progress`): None reports nothing.

    Returns
    -------
    FitResult
    """
    from piezohybrid.ident.semilinear import SemiLinearANN

    if not isinstance(spec, NarxSpec):
        raise PiezoValueError(f"spec: expected a NarxSpec, got {type(spec).__name__}")
    if spec.exog:
        raise PiezoValueError(f"spec.exog: expected no exogenous signals, got {list(spec.exog_names)}")
    validation = require_in_range("validation", validation, 0.0, 0.9)
    if validation <= 0.0:
        raise PiezoValueError(f"validation: expected a fraction > 0 (the held-out tails), got {validation!r}")
    seed = require_int("seed", seed, minimum=0)
    if not isinstance(refine, bool):
        raise PiezoValueError(f"refine: expected True or False, got {refine!r}")
    (us, ys, _), (uv, yv, _) = split_tails(spec.first_index, u, y, None, validation)
    est = SemiLinearANN(n_sigmoid=hidden, n_linear=n_linear, max_epochs=max_epochs, patience=patience, seed=seed,
                        n_starts=n_starts)
    t0 = time.perf_counter()
    # the model's container (regressor and output scalings, training metadata) from a fit of zero epochs
    shell = NarxModel(spec, SemiLinearANN(n_sigmoid=hidden, n_linear=n_linear, max_epochs=0, seed=seed),
                      dt=dt).fit(us, ys)
    rows = [build_regressors(spec, a, b)[:2] for a, b in zip(us, ys)]
    X = np.vstack([r[0] for r in rows])
    t = np.concatenate([r[1] for r in rows])
    monitor = free_run_monitor(shell, uv, yv)
    est.fit(shell.x_normaliser_.transform(X), shell.y_normaliser_.transform(t), progress=progress,
            monitor=monitor)
    training = dict(shell.training_)
    training.update({"n_epochs": int(est.n_epochs_), "best_epoch": int(est.best_epoch_),
                     "stop_reason": est.stop_reason_, "validation": validation,
                     "val_free_run_rmse": float(est.val_error_[est.best_epoch_]), "n_starts": int(n_starts)})
    model = NarxModel.from_fitted(spec, est, shell.x_normaliser_, shell.y_normaliser_, dt, shell.normalise, training)
    e = model.predict_regressors(X) - t
    model.training_["onestep_rmse_train"] = float(math.sqrt(float(e @ e) / e.size))
    t1 = time.perf_counter()
    val_fit = float(est.val_error_[est.best_epoch_])
    res = None
    val_ref = math.nan
    if refine:
        res = refine_output_error(model, us, ys, max_iter=refine_iter, horizons=horizons, patience=refine_patience,
                                  u_val=uv, y_val=yv, progress=progress)
        model = res.model
        val_ref = float(res.val_rmse_after)
        model.training_["refined"] = {"free_run_rmse_before": res.free_run_rmse_before,
                                      "free_run_rmse_after": res.free_run_rmse_after,
                                      "val_free_run_rmse_before": res.val_rmse_before,
                                      "val_free_run_rmse_after": res.val_rmse_after,
                                      "horizons": list(res.horizons), "n_iter": list(res.n_iter),
                                      "val_history": [float(v) for v in res.val_history]}
    t2 = time.perf_counter()
    return FitResult(model, val_fit, val_ref, t1 - t0, t2 - t1, int(est.n_epochs_), int(est.best_epoch_), res)
