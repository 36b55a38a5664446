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
from piezohybrid.ident.regressors import build_regressors, stack_exog

__all__ = ["prediction_metrics", "validate", "validate_records", "kstep_predict", "error_vs_horizon",
           "regressor_ranges", "extrapolation", "METRICS", "RANGES_KEY"]

#: Names of the metrics in the dictionaries of :func:`prediction_metrics`.
METRICS = ("mae", "rmse", "nrmse", "max_error")
#: Key of ``NarxModel.training_`` (and of the model file's "training") holding :func:`regressor_ranges`.
RANGES_KEY = "regressor_ranges"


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
        ``{"one_step": {...}, "free_run": {...}, "n_samples": int, "first_index": int,
        "extrapolation": {...} or None}``, each error dict as :func:`prediction_metrics`
        (over samples ``first_index..n-1``, ``n_samples`` of them); ``extrapolation`` is
        :func:`extrapolation` of the free run against the model's training ranges
        (``training_[RANGES_KEY]``), None when the model holds none (fitted or saved before
        they were recorded) or the free run diverged.
    """
    m, u, y, first = _signals(model, u, y, exog)
    one = m.predict(u, y, exog=exog, steps_ahead=1)
    free = m.predict(u, y, exog=exog, steps_ahead=None)
    ranges = (getattr(m, "training_", None) or {}).get(RANGES_KEY)
    out = {
        "one_step": prediction_metrics(y, one, first),
        "free_run": prediction_metrics(y, free, first),
        "n_samples": int(u.size - first),
        "first_index": int(first),
        "extrapolation": None,
    }
    if ranges is not None and out["free_run"]["diverged_at"] is None:
        out["extrapolation"] = extrapolation(m, u, free, ranges, exog)
    return out


def validate_records(model, us, ys, exogs=None) -> list[dict]:
    """:func:`validate` on each of several held-out records (lists of arrays; one dict per record)."""
    if not isinstance(us, (list, tuple)) or not isinstance(ys, (list, tuple)):
        raise PiezoTypeError(f"us, ys: expected lists of records, got {type(us).__name__} and {type(ys).__name__}")
    if len(us) != len(ys) or not us:
        raise PiezoValueError(f"ys: expected {len(us)} records (one per record of us, at least one), got {len(ys)}")
    exs = [None] * len(us) if exogs is None else list(exogs)
    if len(exs) != len(us):
        raise PiezoValueError(f"exogs: expected {len(us)} mappings (one per record), got {len(exs)}")
    out = []
    for i, (u, y, e) in enumerate(zip(us, ys, exs)):
        try:
            out.append(validate(model, u, y, e))
        except (PiezoValueError, PiezoTypeError) as exc:
            raise type(exc)(f"record {i}: {exc}") from None
    return out


def regressor_ranges(spec, u, y, exog: Mapping | None = None) -> dict:
    """Smallest and largest value of each regressor over the one-step rows of a fit record.

    Parameters
    ----------
    spec : NarxSpec
        The model's regressor definition.
    u, y : array_like (n,)
        The measured fit data [input units], [output units] (one record, or a list of records:
        the range is over all of them).
    exog : mapping, optional
        Exogenous signals of ``spec``.

    Returns
    -------
    dict
        ``{"features": [names], "min": [...], "max": [...]}`` [each feature's units], JSON-safe,
        as identify stores it in ``training_[RANGES_KEY]`` and the model file.
    """
    us = list(u) if isinstance(u, (list, tuple)) else [u]
    ys = list(y) if isinstance(y, (list, tuple)) else [y]
    exs = list(exog) if isinstance(exog, (list, tuple)) else [exog] * len(us)
    X = np.vstack([build_regressors(spec, uu, yy, ee)[0] for uu, yy, ee in zip(us, ys, exs)])
    return {"features": list(spec.feature_names()), "min": X.min(axis=0).tolist(), "max": X.max(axis=0).tolist()}


def _check_ranges(ranges, names) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(ranges, Mapping) or not all(k in ranges for k in ("features", "min", "max")):
        raise PiezoValueError(f"ranges: expected a mapping with features, min and max, got {ranges!r}")
    if list(ranges["features"]) != list(names):
        raise PiezoValueError(f"ranges: expected the features {list(names)}, got {list(ranges['features'])}")
    lo = np.asarray(ranges["min"], dtype=np.float64)
    hi = np.asarray(ranges["max"], dtype=np.float64)
    if lo.shape != (len(names),) or hi.shape != (len(names),) or np.any(lo > hi):
        raise PiezoValueError(f"ranges: expected {len(names)} minima each <= its maximum, got {ranges!r}")
    return lo, hi


def extrapolation(model, u, prediction, ranges=None, exog: Mapping | None = None) -> dict:
    """Share of the free run's samples whose regressors leave the training range (the map extrapolates).

    The free-run regressor of sample k holds the measured inputs and the model's own
    outputs ``prediction[k-1], ...`` (ch4.2 eq 16); a value beyond the range seen in
    training asks the static map for a value it was never fitted on.

    Parameters
    ----------
    model : NarxModel
        The fitted model.
    u : array_like (n,)
        The input of the run [input units].
    prediction : array_like (n,)
        Its free run [output units] (finite), as :meth:`NarxModel.predict` returns it.
    ranges : dict, optional
        :func:`regressor_ranges` of the fit data; default ``model.training_[RANGES_KEY]``.
    exog : mapping, optional
        Exogenous signals.

    Returns
    -------
    dict
        ``{"per_feature": {name: fraction}, "overall": fraction, "n_samples": int}``:
        the fraction of the predicted samples (``first_index..n-1``) with that regressor
        outside its training range, and with any regressor outside [fractions in 0..1].
    """
    m = fitted_model(model)
    if ranges is None:
        ranges = (getattr(m, "training_", None) or {}).get(RANGES_KEY)
        if ranges is None:
            raise PiezoValueError("ranges: expected the training ranges (the model holds none), got None")
    names = m.spec.feature_names()
    lo, hi = _check_ranges(ranges, names)
    X, _, _ = build_regressors(m.spec, u, prediction, exog)
    outside = (X < lo) | (X > hi)
    return {"per_feature": {n: float(f) for n, f in zip(names, outside.mean(axis=0))},
            "overall": float(outside.any(axis=1).mean()), "n_samples": int(X.shape[0])}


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
