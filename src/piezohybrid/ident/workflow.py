"""Identification from a recorded trace, as the ``identify`` and ``predict`` commands run it.

Works on any single-input single-output record, at any sampling interval and in
any units: the model keeps the trace's column names, units and dt, so a later
prediction can check them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PiezoValueError, require_choice, require_in_range, require_int, require_positive
from .anfis import Anfis
from .arx import ARX
from .narx import NarxModel, SugenoEstimator
from .regressors import NarxSpec
from .selection import choose_rcond, split_record
from .semilinear import SemiLinearANN
from .refine import refine_output_error
from .sugeno import check_rcond
from .validation import RANGES_KEY, regressor_ranges, validate

MODELS = ("arx", "semilinear", "anfis", "fuzzy")
EXTREMA = ("none", "u", "both")
#: Folds of the fit data for ``rcond="auto"``.
AUTO_RCOND_FOLDS = 3
#: Upper bounds of the options, checked before anything is built from them.
MAX_LAGS = 1000
MAX_EPOCHS = 100_000
MAX_HIDDEN = 1000


@dataclass
class IdentifyOptions:
    """Settings of :func:`identify_trace` (units of the trace's columns)."""

    model: str = "anfis"
    input_lags: int = 2
    output_lags: int = 3
    delay: int = 1
    extrema: str = "none"
    threshold: float | None = None
    holdout: float = 0.3
    radius: float = 0.5
    accept: float = 0.5
    reject: float = 0.15
    epochs: int = 30
    hidden: int = 7
    seed: int = 0
    rcond: float | str | None = None  # consequent cutoff of the fuzzy models: None, a number in (0, 1), or "auto"
    refine: bool = False  # output-error refinement of the fitted map on the fit data (refine.refine_output_error)
    refine_iter: int = 30  # Levenberg-Marquardt iterations of each refinement stage (ident.search shortens them)

    def validate(self) -> None:
        require_choice("model", self.model, MODELS)
        require_choice("extrema", self.extrema, EXTREMA)
        for name, top in (("input_lags", MAX_LAGS), ("output_lags", MAX_LAGS), ("delay", MAX_LAGS),
                          ("epochs", MAX_EPOCHS), ("hidden", MAX_HIDDEN), ("refine_iter", MAX_EPOCHS)):
            value = getattr(self, name)
            require_int(name, value, minimum=1 if name in ("hidden", "refine_iter") else 0)
            if value > top:
                raise PiezoValueError(f"{name}: expected an integer <= {top}, got {value!r}")
        require_in_range("holdout", self.holdout, 0.05, 0.9)
        require_positive("radius", self.radius)
        if not isinstance(self.refine, bool):
            raise PiezoValueError(f"refine: expected True or False, got {self.refine!r}")
        if self.rcond is not None:
            if self.model not in ("anfis", "fuzzy"):
                raise PiezoValueError(f"rcond: applies to the anfis and fuzzy models, got model {self.model!r}")
            if self.rcond != "auto":
                if isinstance(self.rcond, str):
                    raise PiezoValueError(f"rcond: expected None, 'auto' or a number in (0, 1), got {self.rcond!r}")
                check_rcond(self.rcond)


def fit_length(n: int, holdout: float) -> int:
    """Samples of the fit part of a record of ``n`` samples with ``holdout`` kept for validation."""
    return int(round(n * (1.0 - holdout)))


def make_estimator(opts: IdentifyOptions, rcond: float | None = None):
    """The static map the options name (ARX, semi-linear ANN, or Sugeno by clustering with/without ANFIS).

    ``rcond`` is the consequent cutoff of the Sugeno models (a number, not "auto").
    """
    if opts.model == "arx":
        return ARX()
    if opts.model == "semilinear":
        return SemiLinearANN(n_sigmoid=opts.hidden, n_linear=1, seed=opts.seed)
    anfis = Anfis(n_epochs=opts.epochs) if opts.model == "anfis" and opts.epochs > 0 else None
    return SugenoEstimator(radii=opts.radius, accept=opts.accept, reject=opts.reject, anfis=anfis, rcond=rcond)


def identify_trace(u: np.ndarray, y: np.ndarray, dt: float, opts: IdentifyOptions) -> tuple[NarxModel, dict]:
    """Fit on the first (1 - holdout) of the record, validate on the rest.

    With ``opts.refine`` the one-step fit is then refined for its free-run error
    on the fit part (:func:`~piezohybrid.ident.refine.refine_output_error`); the
    held-out metrics show whether that carries over.

    Returns the fitted model and the :func:`~piezohybrid.ident.validation.validate` metrics
    on the held-out part [output units] (with the share of its free run outside the training
    range of the regressors, which the model keeps in ``training_["regressor_ranges"]``).
    """
    opts.validate()
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    threshold = opts.threshold
    if threshold is None:
        threshold = 0.01 * float(np.ptp(u))
    spec = NarxSpec(input_lags=opts.input_lags, output_lags=opts.output_lags, delay=opts.delay,
                    use_u_ext=opts.extrema in ("u", "both"), use_y_ext=opts.extrema == "both",
                    extremum_threshold=threshold)
    n_fit = fit_length(u.size, opts.holdout)
    need = spec.first_index + 10
    if n_fit < need or u.size - n_fit < need:
        raise PiezoValueError(f"data: expected at least {need} samples in both the fit and the held-out part "
                              f"(holdout {opts.holdout}), got {n_fit} and {u.size - n_fit}")
    rcond = opts.rcond
    if rcond == "auto":
        # three contiguous parts of the fit data, each left out in turn (the held-out part stays unseen)
        us, ys = split_record(u[:n_fit], y[:n_fit], AUTO_RCOND_FOLDS)
        if min(p.size for p in us) < need:
            raise PiezoValueError(f"rcond: 'auto' needs at least {need * AUTO_RCOND_FOLDS} samples in the fit part, "
                                  f"got {n_fit}")
        rcond, _ = choose_rcond(spec, us, ys, dt, radius=opts.radius, accept=opts.accept, reject=opts.reject)
    model = NarxModel(spec, make_estimator(opts, rcond), dt=dt).fit(u[:n_fit], y[:n_fit])
    if opts.refine:
        res = refine_output_error(model, u[:n_fit], y[:n_fit], max_iter=opts.refine_iter)
        model = res.model
        model.training_["refined"] = {"free_run_rmse_before": res.free_run_rmse_before,
                                      "free_run_rmse_after": res.free_run_rmse_after,
                                      "horizons": [h for h in res.horizons], "n_iter": list(res.n_iter)}
    model.training_["rcond"] = rcond
    # the regressors' range on the fit data, kept in the model (file) for the extrapolation check of validate
    model.training_[RANGES_KEY] = regressor_ranges(spec, u[:n_fit], y[:n_fit])
    metrics = validate(model, u[n_fit:], y[n_fit:])
    return model, metrics


#: The map ``identify`` uses when none is given and the order estimate finds the data nonlinear (ch4.2's ANFIS).
DEFAULT_NONLINEAR_MODEL = "anfis"


def default_structure(u: np.ndarray, y: np.ndarray, holdout: float, *, model: str | None = None,
                      input_lags: int | None = None, output_lags: int | None = None,
                      delay: int | None = None) -> tuple[dict, str]:
    """The structure ``identify`` uses for the options not given: lags and delay from a quick order estimate.

    :func:`~piezohybrid.ident.orders.estimate_orders` on the fit part only (the first
    ``1 - holdout`` of the record: the held-out part stays unseen), with the given values
    held. The map, when not given: ARX if the estimate finds the record linear (a quadratic
    map does not lower the free-run error by 10 %), else :data:`DEFAULT_NONLINEAR_MODEL`.

    Returns ``({"model", "input_lags", "output_lags", "delay"}, reason)``: the settings and one
    line saying which were picked and why.
    """
    from .orders import estimate_orders
    n_fit = fit_length(np.asarray(u).size, holdout)
    est = estimate_orders(np.asarray(u, dtype=float)[:n_fit], np.asarray(y, dtype=float)[:n_fit],
                          input_lags=input_lags, output_lags=output_lags, delay=delay)
    chosen = {"model": model or ("arx" if est.linear else DEFAULT_NONLINEAR_MODEL),
              "input_lags": est.input_lags, "output_lags": est.output_lags, "delay": est.delay}
    given = [name for name, v in (("model", model), ("input lags", input_lags), ("output lags", output_lags),
                                  ("delay", delay)) if v is not None]
    reason = f"structure from the data (first {1 - holdout:.0%} of the record): " + est.reason()
    if model is None:
        reason += f"; map {chosen['model']}" + (" (linear data)" if est.linear else " (nonlinear data)")
    if given:
        reason += f"; given: {', '.join(given)}"
    return chosen, reason
