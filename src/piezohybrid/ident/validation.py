"""Validation of NARX models: one-step prediction, free-run simulation, error against horizon.

Thesis ch4.2 sec 4.2: a model is validated by **one-step prediction** (every
regressor holds measured values, eq 15) and by **simulation** (the model's own
past outputs fed back, eq 16). Because simulation errors feed back, they
accumulate; a small one-step error does not imply a small simulation error
(ch4.2 Table 1). :func:`error_vs_horizon` draws the picture in between: the
RMSE of the h-step-ahead prediction for each horizon h, from h = 1 (one-step)
to h >= n - first_index (free run).

h-step-ahead prediction (:func:`kstep_predict`): the prediction of sample k
starts from the measured history up to sample k - h and simulates the h
samples k-h+1 .. k with the model's own outputs fed back (MATLAB's
``predict(sys, data, K)`` semantics). Samples closer than h to the first
predicted sample start at ``first_index`` instead, so for
h >= n - first_index the result is exactly the free run. (``predict(...,
steps_ahead=h)`` instead resets every h samples, mixing 1..h-step errors;
``mode="reset"`` of :func:`error_vs_horizon` uses that.)

Every metric is computed over the predicted samples k >= first_index only
(the first samples are initial conditions) and is in the output's units,
except NRMSE (RMSE divided by the range max - min of the measured output over
those samples, a fraction).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np
from numba import njit

from piezohybrid import metrics
from piezohybrid._docstrings import shared_params
from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_choice, require_int, require_signal
from piezohybrid.ident.kernel import measured_history, measured_push, pack_params, step_exog
from piezohybrid.ident.narx import fitted_model
from piezohybrid.ident.regressors import stack_exog

__all__ = ["prediction_metrics", "validate", "kstep_predict", "error_vs_horizon", "METRICS"]

#: Names of the metrics in the dictionaries of :func:`prediction_metrics`.
METRICS = ("mae", "rmse", "nrmse", "max_error")


@njit(cache=True)
def _kstep_kernel(params, u, y, exog, first, h, out):
    """Sliding h-step-ahead prediction (module docstring) of the packed model ``params`` into ``out``."""
    n = u.shape[0]
    true_state = measured_history(params, u, y, exog, first)
    out[:first] = y[:first]
    sim = np.empty_like(true_state)
    for s in range(first, n):
        # true_state holds the measured samples 0..s-1; simulate s .. s+h-1
        if s == first or s + h - 1 < n:
            sim[:] = true_state
            for j in range(h):
                k = s + j
                if k >= n:
                    break
                yk = step_exog(params, sim, u[k], exog[k])
                if s == first or j == h - 1:
                    out[k] = yk
        measured_push(params, true_state, u[s], y[s], exog[s])


def _signals(model, u, y, exog):
    m = fitted_model(model)
    u = require_signal("u", u)
    y = require_signal("y", y)
    if y.size != u.size:
        raise PiezoValueError(f"y: expected {u.size} samples (the length of u), got {y.size}")
    first = m.spec.first_index
    if u.size < first + 1:
        raise PiezoValueError(
            f"u: expected at least {first + 1} samples for the model's orders (first_index {first}), got {u.size}")
    return m, u, y, first


def prediction_metrics(reference, prediction, first: int = 0) -> dict:
    """MAE, RMSE, NRMSE and max error of ``prediction`` against ``reference`` from sample ``first`` on.

    Parameters
    ----------
    reference : array_like
        Measured output [output units].
    prediction : array_like
        Predicted output, same length [output units].
    first : int
        First sample compared [samples] (the initial conditions are skipped).

    Returns
    -------
    dict
        ``mae``, ``rmse``, ``max_error`` [output units] and ``nrmse`` (RMSE /
        (max - min) of the reference over the compared samples [fraction]; NaN
        for a constant reference), and ``diverged_at``: the first sample index
        where the prediction is not finite (a free run that blew up; the error
        metrics are then inf), or None.
    """
    ref = require_signal("reference", reference)
    pred = np.asarray(prediction, dtype=np.float64)
    if pred.ndim != 1:
        raise PiezoValueError(f"prediction: expected a 1-D array, got shape {pred.shape}")
    if pred.size != ref.size:
        raise PiezoValueError(f"prediction: expected {ref.size} samples (the length of reference), got {pred.size}")
    first = require_int("first", first, minimum=0)
    if first >= ref.size:
        raise PiezoValueError(f"first: expected a sample index below {ref.size}, got {first}")
    r, p = ref[first:], pred[first:]
    span = float(r.max() - r.min())
    bad = ~np.isfinite(p)
    if bad.any():
        inf = float("inf")
        return {"mae": inf, "rmse": inf, "nrmse": inf, "max_error": inf,
                "diverged_at": int(first + np.argmax(bad))}
    rmse = metrics.rmse(r, p)
    return {
        "mae": metrics.mae(r, p),
        "rmse": rmse,
        "nrmse": rmse / span if span > 0.0 else float("nan"),
        "max_error": metrics.max_error(r, p),
        "diverged_at": None,
    }


@shared_params
def validate(model, u, y, exog: Mapping | None = None) -> dict:
    """One-step and free-run validation of a fitted model on measured data (ch4.2 sec 4.2).

    Parameters
    ----------
    {model}
    u, y : array_like (n,)
        Measured input [input units] and output [output units]; the free run
        reads only ``y[:first_index]`` as initial conditions.
    exog : mapping name -> array_like, optional
        The model's exogenous signals [their units].

    Returns
    -------
    dict
        ``{"one_step": {...}, "free_run": {...}, "n_samples": int, "first_index": int}``,
        each inner dict as :func:`prediction_metrics` (over samples
        ``first_index..n-1``, ``n_samples`` of them).
    """
    m, u, y, first = _signals(model, u, y, exog)
    one = m.predict(u, y, exog=exog, steps_ahead=1)
    free = m.predict(u, y, exog=exog, steps_ahead=None)
    return {
        "one_step": prediction_metrics(y, one, first),
        "free_run": prediction_metrics(y, free, first),
        "n_samples": int(u.size - first),
        "first_index": int(first),
    }


@shared_params
def kstep_predict(model, u, y, horizon: int, exog: Mapping | None = None) -> np.ndarray:
    """h-step-ahead prediction: each sample predicted from the measurements h samples back.

    Parameters
    ----------
    {model}
    {u, y}
    horizon : int
        h >= 1 [samples]; 1 is one-step prediction, h >= n - first_index the
        free run (module docstring).
    {exog}

    Returns
    -------
    ndarray (n,)
        Prediction [output units]; the first ``first_index`` entries are ``y``.
    """
    m, u, y, first = _signals(model, u, y, exog)
    h = require_int("horizon", horizon, minimum=1)
    ex = stack_exog(m.spec, exog, u.size)
    out = np.empty(u.size)
    if h >= u.size - first:
        return m.predict(u, y, exog=exog, steps_ahead=None)
    _kstep_kernel(pack_params(m), u, y, ex, first, h, out)
    return out


@shared_params
def error_vs_horizon(model, u, y, horizons, exog: Mapping | None = None, mode: str = "sliding",
                     metric: str = "rmse") -> np.ndarray:
    """Error of h-step-ahead prediction for each horizon: the error-accumulation picture.

    Parameters
    ----------
    {model}
    {u, y}
    horizons : int or sequence of int
        Horizons h >= 1 [samples]; h = 1 is one-step, h >= n - first_index
        (e.g. ``len(u)``) the free run.
    {exog}
    mode : {"sliding", "reset"}
        ``"sliding"``: true h-step-ahead prediction (:func:`kstep_predict`);
        ``"reset"``: ``predict(..., steps_ahead=h)`` (reset to measurements
        every h samples).
    metric : {"mae", "rmse", "nrmse", "max_error"}
        Which error (:func:`prediction_metrics`).

    Returns
    -------
    ndarray (len(horizons),)
        The error per horizon [output units; a fraction for nrmse].
    """
    require_choice("mode", mode, ("sliding", "reset"))
    require_choice("metric", metric, METRICS)
    hs = np.atleast_1d(np.asarray(horizons))
    if hs.ndim != 1 or hs.size == 0:
        raise PiezoTypeError(f"horizons: expected an integer or a non-empty 1-D sequence of integers, got {horizons!r}")
    hs = [require_int(f"horizons[{i}]", v.item() if hasattr(v, "item") else v, minimum=1) for i, v in enumerate(hs)]
    m, u, y, first = _signals(model, u, y, exog)
    out = np.empty(len(hs))
    for i, h in enumerate(hs):
        if mode == "sliding":
            pred = kstep_predict(m, u, y, h, exog)
        else:
            pred = m.predict(u, y, exog=exog, steps_ahead=min(h, u.size))
        out[i] = prediction_metrics(y, pred, first)[metric]
    return out
