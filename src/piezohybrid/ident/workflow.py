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
from .semilinear import SemiLinearANN, _Layout
from .refine import refine_output_error
from .sugeno import check_rcond
from .validation import RANGES_KEY, regressor_ranges, validate

from .operators import OPERATORS, fit_operator_model, validate_operator_model

#: NARX maps.
MAPS = ("arx", "semilinear", "anfis", "fuzzy")
#: Every ``model`` choice: the NARX maps, each operator alone, and "hammerstein" (an operator through an ARX block).
MODELS = MAPS + OPERATORS + ("hammerstein",)
EXTREMA = ("none", "u", "both")
#: Folds of the fit data for ``rcond="auto"``.
AUTO_RCOND_FOLDS = 3
#: Upper bounds of the options, checked before anything is built from them.
MAX_LAGS = 1000
MAX_EPOCHS = 100_000
MAX_HIDDEN = 1000
#: Semi-linear ANN: tail of the fit part held out from its fit, whose free-run error (ch4.2 eq 16) stops
#: and chooses the one-step epochs and the refinement (:func:`~piezohybrid.ident.fastfit.fit_semilinear`).
EARLY_STOP = 0.2
#: Semi-linear ANN: at most this many one-step epochs (the work budget below lowers it for large fits).
SEMILINEAR_MAX_EPOCHS = 200
#: Semi-linear ANN: work budget of the one-step fit, rows x weights^2 summed over its epochs (each epoch forms
#: J^T J, about rows x weights^2 / 2 multiply-adds). 2e11 allows 200 epochs up to about 8,000 rows of 358 weights
#: (15 regressors, 20 tanh neurons), 48 at 32,000 rows; in time (benchmarks/README.md) about 0.7 s per epoch at
#: 32,000 rows, so a fit of 40,000 samples stays near half a minute whether or not early stopping ends it.
SEMILINEAR_WORK = 2e11
#: ... but never fewer epochs than this.
SEMILINEAR_MIN_EPOCHS = 20
#: Refinement iterations per stage when ``refine_iter`` is not given: refine_output_error's five stages
#: (the other maps, and the semi-linear fit without early stopping) and the semi-linear fit's two stages (each
#: ends sooner when the held-out free run stops improving). On 40,000 samples with 15 regressors and 20 neurons
#: (benchmarks/README.md, quiet 2-core machine, two fit threads) 80, 140 and 160 gave held-out free-run RMSE
#: 0.181, 0.172, 0.171 (the whole-part fit: 0.172); 160 is the fewest that matches the whole-part fit there,
#: and stays under a minute.
REFINE_ITER = 30
SEMILINEAR_REFINE_ITER = 160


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
    refine_iter: int | None = None  # LM iterations of each refinement stage (None: refine_iterations; the search
    # shortens them)
    operator: str = "none"  # hysteresis operator: the "hammerstein" model's, or an extra regressor of a NARX map
    operator_size: int | None = None  # plays (pi, gpi) or Preisach levels (ident.operators.DEFAULT_SIZE)
    # semilinear: tail of the fit part whose free run stops the fit and the refinement (0: every fit-part sample,
    # SemiLinearANN's 200 epochs and refine_output_error's five stages, as before early stopping)
    early_stop: float = EARLY_STOP
    max_epochs: int | None = None  # semilinear: one-step epoch budget (None: semilinear_epochs, from the fit's size)

    def validate(self) -> None:
        require_choice("model", self.model, MODELS)
        require_choice("extrema", self.extrema, EXTREMA)
        for name, top in (("input_lags", MAX_LAGS), ("output_lags", MAX_LAGS), ("delay", MAX_LAGS),
                          ("epochs", MAX_EPOCHS), ("hidden", MAX_HIDDEN), ("refine_iter", MAX_EPOCHS),
                          ("max_epochs", MAX_EPOCHS)):
            value = getattr(self, name)
            if value is None and name in ("refine_iter", "max_epochs"):
                continue
            require_int(name, value, minimum=1 if name in ("hidden", "refine_iter", "max_epochs") else 0)
            if value > top:
                raise PiezoValueError(f"{name}: expected an integer <= {top}, got {value!r}")
        require_in_range("holdout", self.holdout, 0.05, 0.9)
        require_in_range("early_stop", self.early_stop, 0.0, 0.5)
        if 0.0 < self.early_stop < 0.05:
            raise PiezoValueError(f"early_stop: expected 0 (off) or a fraction in [0.05, 0.5], got {self.early_stop!r}")
        require_positive("radius", self.radius)
        if not isinstance(self.refine, bool):
            raise PiezoValueError(f"refine: expected True or False, got {self.refine!r}")
        require_choice("operator", self.operator, ("none",) + OPERATORS)
        if self.model in OPERATORS and self.operator not in ("none", self.model):
            raise PiezoValueError(f"operator: expected 'none' or {self.model!r} for the model {self.model!r}, "
                                  f"got {self.operator!r}")
        if self.model == "hammerstein" and self.operator == "none":
            raise PiezoValueError(f"operator: expected one of {OPERATORS} for the hammerstein model, got 'none'")
        if self.operator_size is not None:
            require_int("operator_size", self.operator_size, minimum=1)
        if self.rcond is not None and self.operator != "none":
            raise PiezoValueError(f"rcond: applies to the anfis and fuzzy models without an operator, "
                                  f"got operator {self.operator!r}")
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
        return SemiLinearANN(n_sigmoid=opts.hidden, n_linear=1, seed=opts.seed,
                             max_epochs=SEMILINEAR_MAX_EPOCHS if opts.max_epochs is None else opts.max_epochs)
    anfis = Anfis(n_epochs=opts.epochs) if opts.model == "anfis" and opts.epochs > 0 else None
    return SugenoEstimator(radii=opts.radius, accept=opts.accept, reject=opts.reject, anfis=anfis, rcond=rcond)


def refine_iterations(opts: IdentifyOptions, early_stopped: bool | None = None) -> int:
    """LM iterations per refinement stage: ``opts.refine_iter``, or when None :data:`SEMILINEAR_REFINE_ITER`
    for a semi-linear fit with early stopping (``early_stopped``; default: as the options ask) and
    :data:`REFINE_ITER` for every other fit [1]."""
    if opts.refine_iter is not None:
        return int(opts.refine_iter)
    if early_stopped is None:
        early_stopped = opts.model == "semilinear" and opts.operator == "none" and opts.early_stop > 0.0
    return SEMILINEAR_REFINE_ITER if early_stopped else REFINE_ITER


def semilinear_epochs(n_rows: int, n_weights: int, cap: int = SEMILINEAR_MAX_EPOCHS) -> int:
    """One-step epochs a semi-linear fit of ``n_rows`` rows and ``n_weights`` weights may run: the
    :data:`SEMILINEAR_WORK` budget over rows x weights^2, within [:data:`SEMILINEAR_MIN_EPOCHS`, ``cap``] [1]."""
    by_work = int(SEMILINEAR_WORK // (max(int(n_rows), 1) * float(n_weights) ** 2))
    return min(int(cap), max(SEMILINEAR_MIN_EPOCHS, by_work))


def _tail_fits(first_index: int, n: int, fraction: float) -> bool:
    """True when a record of ``n`` samples leaves ``first_index + 10`` samples both before and in its last
    ``fraction`` (what :func:`~piezohybrid.ident.refine.split_tails` needs)."""
    cut = n - int(round(fraction * n))
    return min(cut, n - cut) >= first_index + 10


def _fit_semilinear(spec: NarxSpec, u: np.ndarray, y: np.ndarray, dt: float, opts: IdentifyOptions) -> NarxModel:
    """The semi-linear ANN of the options fitted on the fit part u, y, stopped by the free run of its tail.

    :func:`~piezohybrid.ident.fastfit.fit_semilinear`: the last ``opts.early_stop`` of u, y is held out;
    the one-step fit (at most ``opts.max_epochs`` epochs, or :func:`semilinear_epochs` of its size) keeps
    the epoch of the best free run there (patience 10); the refinement (reset every 20 samples, then the
    free run; :func:`refine_iterations` per stage) keeps the iterate of the best free run there (patience 5).
    """
    from .fastfit import FAST_HORIZONS, fit_semilinear
    n_rows = u.size - int(round(opts.early_stop * u.size)) - spec.first_index
    epochs = opts.max_epochs if opts.max_epochs is not None else \
        semilinear_epochs(n_rows, _Layout(spec.n_features, 1, opts.hidden).size)
    res = fit_semilinear(spec, u, y, hidden=opts.hidden, n_linear=1, dt=dt, seed=opts.seed,
                         validation=opts.early_stop, max_epochs=epochs, refine=opts.refine,
                         refine_iter=refine_iterations(opts, True), horizons=FAST_HORIZONS)
    res.model.training_["max_epochs"] = int(epochs)
    return res.model


def identify_trace(u: np.ndarray, y: np.ndarray, dt: float, opts: IdentifyOptions) -> tuple[NarxModel, dict]:
    """Fit on the first (1 - holdout) of the record, validate on the rest.

    ``opts.model`` an operator (``pi``, ``gpi``, ``preisach``, ``boucwen``), ``hammerstein``, or a NARX
    map with ``opts.operator`` set fits an :class:`~piezohybrid.ident.operators.OperatorModel`
    (:func:`~piezohybrid.ident.operators.fit_operator_model`); its held-out metrics run the operator from
    the state the fit part's inputs leave (:func:`~piezohybrid.ident.operators.validate_operator_model`).

    The semi-linear ANN (``opts.early_stop > 0``, the default) is fitted on the fit part less its tail and
    stopped by the free-run error on that tail (:func:`_fit_semilinear`, with its refinement); the held-out
    part stays unseen until validation.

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
    n_fit = fit_length(u.size, opts.holdout)
    threshold = opts.threshold
    if threshold is None:  # from the fit part: the held-out part is not read before validation
        threshold = 0.01 * float(np.ptp(u[:n_fit]))
    spec = NarxSpec(input_lags=opts.input_lags, output_lags=opts.output_lags, delay=opts.delay,
                    use_u_ext=opts.extrema in ("u", "both"), use_y_ext=opts.extrema == "both",
                    extremum_threshold=threshold)
    need = spec.first_index + 10
    if n_fit < need or u.size - n_fit < need:
        raise PiezoValueError(f"data: expected at least {need} samples in both the fit and the held-out part "
                              f"(holdout {opts.holdout}), got {n_fit} and {u.size - n_fit}")
    if opts.model in OPERATORS or opts.operator != "none":
        kind = opts.model if opts.model in OPERATORS else opts.operator
        form = "alone" if opts.model in OPERATORS else ("hammerstein" if opts.model == "hammerstein" else "regressor")
        est = None if form != "regressor" else make_estimator(opts)
        model = fit_operator_model(u[:n_fit], y[:n_fit], operator=kind, form=form, spec=spec, estimator=est, dt=dt,
                                   size=opts.operator_size, refine=opts.refine,
                                   refine_iter=refine_iterations(opts, False))
        # the operator's state at the held-out part follows from the inputs before it
        metrics = validate_operator_model(model, u[n_fit:], y[n_fit:], u_before=u[:n_fit])
        return model, metrics
    rcond = opts.rcond
    if rcond == "auto":
        # three contiguous parts of the fit data, each left out in turn (the held-out part stays unseen)
        us, ys = split_record(u[:n_fit], y[:n_fit], AUTO_RCOND_FOLDS)
        if min(p.size for p in us) < need:
            raise PiezoValueError(f"rcond: 'auto' needs at least {need * AUTO_RCOND_FOLDS} samples in the fit part, "
                                  f"got {n_fit}")
        rcond, _ = choose_rcond(spec, us, ys, dt, radius=opts.radius, accept=opts.accept, reject=opts.reject)
    if opts.model == "semilinear" and opts.early_stop > 0.0 and _tail_fits(spec.first_index, n_fit, opts.early_stop):
        model = _fit_semilinear(spec, u[:n_fit], y[:n_fit], dt, opts)
    else:  # every fit-part sample, no early stopping (a semi-linear fit part too short for a tail too)
        model = NarxModel(spec, make_estimator(opts, rcond), dt=dt).fit(u[:n_fit], y[:n_fit])
    if opts.refine and "refined" not in model.training_:
        res = refine_output_error(model, u[:n_fit], y[:n_fit], max_iter=refine_iterations(opts, False))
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
