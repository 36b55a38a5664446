"""Health of a recording before a fit and of a fit after it (issue 14): say when a model is garbage.

Data screen (:func:`screen`), per column of a record:

- non-finite samples (NaN, inf) and their stretches;
- outliers: a sample whose residual from the median of its four neighbours (two on each
  side) has a robust z-score ``|0.6745 r / MAD(r)| > OUTLIER_Z`` (the MAD's scale floored at
  ``SCALE_FLOOR`` of the column's range, so a noiseless signal does not make every
  corner an outlier);
- saturated stretches: at least ``SATURATION_RUN`` consecutive samples exactly at the
  column's maximum or minimum (a clipped sensor or a rail).

:func:`clean` replaces outliers and non-finite samples by linear interpolation between
the nearest good samples; saturated stretches are reported but kept (no value can be
invented for a clipped signal).

Fit health (:func:`fit_health`), on the held-out part:

- the free run diverged (not finite) or its largest error exceeds ``DIVERGED_RANGE``
  times the range of the held-out output;
- the held-out input or output leaves the training range by more than ``FAR_OUTSIDE``
  of that range (the lagged values are the regressors: the map extrapolates);
- the free-run RMSE is larger than that of an ARX model with the same lags and delay
  fitted on the same fit part (the baseline of ch4.2; a nonlinear map that does worse
  than the linear one is not worth keeping).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import PiezoValueError

__all__ = ["ScreenReport", "FitHealth", "screen", "clean", "fit_health", "training_ranges",
           "OUTLIER_Z", "SCALE_FLOOR", "SATURATION_RUN", "DIVERGED_RANGE", "FAR_OUTSIDE"]

#: Robust z-score above which a sample is an outlier.
OUTLIER_Z = 10.0
#: Floor of the residual scale, as a fraction of the column's range (of its finite samples).
SCALE_FLOOR = 1e-3
#: Consecutive samples at the column's extreme that make a saturated stretch.
SATURATION_RUN = 10
#: Largest free-run error, in held-out output ranges, above which the free run counts as diverged.
DIVERGED_RANGE = 10.0
#: Excess over the training range, as a fraction of it, above which the held-out data is far outside.
FAR_OUTSIDE = 0.5


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(start, stop)`` of every run of True in ``mask`` (stop exclusive)."""
    if not mask.any():
        return []
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


@dataclass
class ScreenReport:
    """What :func:`screen` found, per column: sample indices and ``(start, stop)`` stretches."""

    nonfinite: dict = field(default_factory=dict)
    outliers: dict = field(default_factory=dict)
    saturated: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not any(v for d in (self.nonfinite, self.outliers, self.saturated) for v in d.values())

    def lines(self) -> list[str]:
        """One line per problem, naming the column and the first samples."""
        out = []
        for name, idx in self.nonfinite.items():
            if idx:
                out.append(f"column {name!r}: {len(idx)} non-finite sample(s), first at {_first(idx)}")
        for name, idx in self.outliers.items():
            if idx:
                out.append(f"column {name!r}: {len(idx)} outlier(s) (robust z-score > {OUTLIER_Z:g}) at "
                           f"{_first(idx)}")
        for name, runs in self.saturated.items():
            if runs:
                out.append(f"column {name!r}: {len(runs)} saturated stretch(es) (>= {SATURATION_RUN} samples at "
                           f"the column's extreme), first at samples {runs[0][0]}..{runs[0][1] - 1}")
        return out


def _first(idx, n: int = 3) -> str:
    return "sample(s) " + ", ".join(str(i) for i in idx[:n]) + (", ..." if len(idx) > n else "")


def _neighbour_median(x: np.ndarray) -> np.ndarray:
    """Median of ``x[k-2], x[k-1], x[k+1], x[k+2]`` for every k (ends extended by point reflection,
    so a straight line has zero residual up to its ends)."""
    p = np.pad(x, 2, mode="reflect", reflect_type="odd") if x.size > 2 else np.pad(x, 2, mode="edge")
    n = x.size
    return np.median(np.stack([p[0:n], p[1:n + 1], p[3:n + 3], p[4:n + 4]]), axis=0)


def _screen_column(x: np.ndarray) -> tuple[list[int], list[int], list[tuple[int, int]]]:
    good = np.isfinite(x)
    nonfinite = np.flatnonzero(~good).tolist()
    if good.sum() < 5:
        return nonfinite, [], []
    filled = _interpolate(x, ~good)
    resid = filled - _neighbour_median(filled)
    mad = float(np.median(np.abs(resid - np.median(resid))))
    lo, hi = float(filled.min()), float(filled.max())
    span = hi - lo
    scale = max(mad / 0.6745, SCALE_FLOOR * span, np.finfo(float).tiny)
    outliers = np.flatnonzero(good & (np.abs(resid) / scale > OUTLIER_Z)).tolist()
    clipped = good & ((x == hi) | (x == lo)) if span > 0 else np.zeros(x.size, bool)
    saturated = [(a, b) for a, b in _runs(clipped) if b - a >= SATURATION_RUN]
    return nonfinite, outliers, saturated


def screen(columns: dict) -> ScreenReport:
    """Screen every column of ``{name: 1-D array}`` for non-finite, outlying and saturated samples."""
    rep = ScreenReport()
    for name, values in columns.items():
        x = np.asarray(values, dtype=np.float64)
        if x.ndim != 1:
            raise PiezoValueError(f"{name}: expected a 1-D column, got shape {x.shape}")
        rep.nonfinite[name], rep.outliers[name], rep.saturated[name] = _screen_column(x)
    return rep


def _interpolate(x: np.ndarray, bad: np.ndarray) -> np.ndarray:
    """``x`` with the ``bad`` samples replaced by linear interpolation of the good ones (ends held)."""
    if not bad.any():
        return x.copy()
    k = np.arange(x.size)
    out = x.copy()
    out[bad] = np.interp(k[bad], k[~bad], x[~bad])
    return out


def clean(columns: dict, report: ScreenReport | None = None) -> tuple[dict, ScreenReport]:
    """Columns with their outliers and non-finite samples interpolated; returns them and the screen used."""
    rep = screen(columns) if report is None else report
    out = {}
    for name, values in columns.items():
        x = np.asarray(values, dtype=np.float64)
        bad = np.zeros(x.size, bool)
        bad[rep.nonfinite.get(name, [])] = True
        bad[rep.outliers.get(name, [])] = True
        if bad.all():
            raise PiezoValueError(f"{name}: expected some good samples to interpolate from, got none")
        out[name] = _interpolate(x, bad)
    return out, rep


@dataclass
class FitHealth:
    """Problems of a fit (empty if healthy) and the numbers behind them."""

    problems: list = field(default_factory=list)
    details: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


def _excess(train: np.ndarray, held: np.ndarray) -> float:
    """How far ``held`` leaves the range of ``train``, as a fraction of that range."""
    return _excess_of_range(float(np.min(train)), float(np.max(train)), held)


def training_ranges(u, y) -> dict:
    """``{"input": [min, max], "output": [min, max]}`` of a fit part, as identify stores it in the model."""
    return {"input": [float(np.min(u)), float(np.max(u))], "output": [float(np.min(y)), float(np.max(y))]}


def _excess_of_range(lo: float, hi: float, held: np.ndarray) -> float:
    span = hi - lo
    over = max(0.0, float(np.max(held)) - hi, lo - float(np.min(held)))
    if span <= 0.0:
        return float("inf") if over > 0.0 else 0.0
    return over / span


def fit_health(model, u, y, n_fit: int, metrics: dict, ranges: dict | None = None) -> FitHealth:
    """Check a fitted model on its held-out part ``u[n_fit:]``, ``y[n_fit:]`` (module docstring).

    Parameters
    ----------
    model : NarxModel
        The fitted model (fitted on the first ``n_fit`` samples).
    u, y : array_like (n,)
        The whole record [input units], [output units].
    n_fit : int
        Samples of the fit part.
    metrics : dict
        :func:`~piezohybrid.ident.validation.validate` of the model on the held-out part.
    ranges : dict, optional
        The model's training ranges (:func:`training_ranges`); when given, the whole record is
        compared with them (a record the model was not fitted on), else the held-out part is
        compared with the fit part.
    """
    from .arx import ARX
    from .narx import NarxModel
    from .regressors import NarxSpec
    from .validation import validate

    u = np.asarray(u, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    h = FitHealth()
    free = metrics["free_run"]
    span = float(np.ptp(y[n_fit:]))
    if free.get("diverged_at") is not None:
        h.problems.append(f"the held-out free run diverged at sample {free['diverged_at']}")
    elif span > 0 and free["max_error"] > DIVERGED_RANGE * span:
        h.problems.append(f"the held-out free run diverged: its largest error is {free['max_error'] / span:.3g} "
                          f"times the output's range")
    h.details["free_run_max_error_ranges"] = free["max_error"] / span if span > 0 else None
    for name, x in (("input", u), ("output", y)):
        if ranges is not None and name in ranges:
            ex = _excess_of_range(float(ranges[name][0]), float(ranges[name][1]), x)
        else:
            ex = _excess(x[:n_fit], x[n_fit:])
        h.details[f"{name}_outside_training_range"] = ex
        if ex > FAR_OUTSIDE:
            part = "recorded" if ranges is not None and name in ranges else "held-out"
            h.problems.append(f"the {part} {name} leaves the training range by {ex:.3g} times that range "
                              "(the model extrapolates)")
    spec = model.spec
    if model.kind_ != "arx":
        base_spec = NarxSpec(input_lags=spec.input_lags, output_lags=spec.output_lags, delay=spec.delay)
        try:
            base = NarxModel(base_spec, ARX(), dt=model.dt).fit(u[:n_fit], y[:n_fit])
            base_rmse = validate(base, u[n_fit:], y[n_fit:])["free_run"]["rmse"]
        except (PiezoValueError, np.linalg.LinAlgError):
            base_rmse = float("nan")
        h.details["arx_free_run_rmse"] = base_rmse
        if np.isfinite(base_rmse) and free["rmse"] > base_rmse:
            h.problems.append(f"the held-out free-run RMSE {free['rmse']:.4g} is worse than the ARX baseline's "
                              f"{base_rmse:.4g} (same lags, same data)")
    return h
