"""One NARX model type over every static map: ARX, the semi-linear ANN and Sugeno/ANFIS.

A :class:`NarxModel` composes

* a regressor definition :class:`~piezohybrid.ident.regressors.NarxSpec`
  (lags, delay, the last-extremum features u_ex, y_ex of ch4.2 eqs 4-5, extra
  exogenous signals such as the sensing voltage);
* a regressor normaliser and an output normaliser (affine, kept with the model);
* a static map ``y_n = F(x_n)`` fitted on the normalised one-step regressors:
  :class:`~piezohybrid.ident.arx.ARX` (the linear baseline),
  :class:`~piezohybrid.ident.semilinear.SemiLinearANN` (ch6 eq 23) or
  :class:`SugenoEstimator` (subtractive clustering + optional ANFIS, ch4.2);
* the sampling interval ``dt`` [s] of the data it was fitted on.

Prediction modes (ch4.2 sec 4.2, eqs 15-16), one compiled code path
--------------------------------------------------------------------
``predict(u, y, steps_ahead=None)`` is the free-run simulation (eq 16): the
model's own past outputs are fed back, only ``y[:first_index]`` (the initial
conditions) is read. ``steps_ahead=1`` is one-step prediction (eq 15): the
regressor holds measured outputs. ``steps_ahead=h`` resets the simulated state
to the measured history every h samples (samples first, first + h, ...), so the
prediction of sample ``first + m h + j`` is a (j+1)-step-ahead prediction.
All three run :func:`~piezohybrid.ident.kernel.narx_run` on the packed model
(:func:`~piezohybrid.ident.kernel.pack`), which calls the one compiled NARX step
of :mod:`piezohybrid.ident.kernel` once per sample; a drive's compiled loop calls
:func:`~piezohybrid.ident.kernel.step` directly (``model.pack()``).

Flat map parameters (``estimator_.to_flat()``), dispatched by the code in
element 0 by :func:`~piezohybrid.ident.kernel.map_eval`:

=====  ==================  ============================================
 code  map                 layout
=====  ==================  ============================================
 1.0   ARX                 ``ARX.to_flat()`` (arx module docstring)
 2.0   semi-linear ANN     ``SemiLinearANN.to_flat()`` (semilinear module)
 3.0   Sugeno FIS          ``[3.0, *SugenoFIS.to_array()]`` (sugeno module)
=====  ==================  ============================================

Each map's module holds its fit, its compiled evaluation and its gradient:
:mod:`~piezohybrid.ident.arx`, :mod:`~piezohybrid.ident.semilinear`,
:mod:`~piezohybrid.ident.sugeno` (the FIS) with
:mod:`~piezohybrid.ident.anfis` (its estimator and the ANFIS trainer).

Normaliser arrays: ``xnorm = Normaliser.to_array()`` =
``[n, scale_0..scale_{n-1}, offset_0..offset_{n-1}]`` (x_n = x * scale + offset),
``ynorm = [1, scale, offset]`` (y_n = y * scale + offset, so
y = (y_n - offset) / scale).
"""
from __future__ import annotations

import copy
import math
from typing import Mapping

import numpy as np

import piezohybrid
from piezohybrid.errors import (
    PiezoTypeError,
    PiezoValueError,
    require_int,
    require_positive,
    require_signal,
)
from piezohybrid.ident.anfis import SUGENO_KIND, SugenoEstimator
from piezohybrid.ident.arx import ARX, ARX_KIND
from piezohybrid.ident.kernel import narx_run, pack, pack_params
from piezohybrid.ident.regressors import (
    NarxSpec,
    Normaliser,
    build_regressors,
    online_state,
    stack_exog,
)
from piezohybrid.ident.semilinear import SEMILINEAR_KIND, SemiLinearANN

__all__ = [
    "fitted_model",
    "record_lists",
    "SUGENO_KIND",
    "KIND_CODES",
    "SIGNAL_KEYS",
    "SugenoEstimator",
    "NarxModel",
]

#: Model kind name -> flat kind code.
KIND_CODES = {"arx": ARX_KIND, "semilinear": SEMILINEAR_KIND, "sugeno": SUGENO_KIND}
#: Keys of ``NarxModel.training_`` that name the model's signals (:attr:`NarxModel.signals`).
SIGNAL_KEYS = ("input_name", "input_unit", "output_name", "output_unit")
_NORMALISE = ("auto", "minmax", "zscore", None)


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------
def _kind_of(estimator) -> str:
    if isinstance(estimator, ARX):
        return "arx"
    if isinstance(estimator, SemiLinearANN):
        return "semilinear"
    if isinstance(estimator, SugenoEstimator):
        return "sugeno"
    raise PiezoTypeError(
        f"estimator: expected an ARX, SemiLinearANN or SugenoEstimator, got {type(estimator).__name__}")


def _identity(n: int) -> Normaliser:
    return Normaliser(scale_=np.ones(n), offset_=np.zeros(n))


def _records(name: str, value) -> list:
    """A signal or a list/tuple of signals (records) as a list of arrays."""
    if isinstance(value, (list, tuple)) and value and all(np.ndim(v) == 1 for v in value):
        return list(value)
    if np.ndim(value) != 1:
        raise PiezoTypeError(
            f"{name}: expected a 1-D array or a list of 1-D arrays (records), got shape {np.shape(value)}")
    return [value]


def _stack(spec: NarxSpec, u, y, exog, label: str):
    """Regressor rows and targets of one or several records (never spanning two records)."""
    us, ys = _records(f"{label}u", u), _records(f"{label}y", y)
    if len(us) != len(ys):
        raise PiezoValueError(f"{label}y: expected {len(us)} records (as {label}u), got {len(ys)}")
    if exog is None or isinstance(exog, Mapping):
        if exog is not None and len(us) > 1:
            raise PiezoValueError(f"{label}exog: expected one mapping per record ({len(us)}), got one mapping")
        exs = [exog] * len(us)
    else:
        exs = list(exog)
        if len(exs) != len(us):
            raise PiezoValueError(f"{label}exog: expected {len(us)} mappings (one per record), got {len(exs)}")
    Xs, ts, n = [], [], 0
    for i, (uu, yy, ee) in enumerate(zip(us, ys, exs)):
        try:
            X, t, _ = build_regressors(spec, uu, yy, ee)
        except (PiezoValueError, PiezoTypeError) as exc:
            where = f"{label}record {i}: " if len(us) > 1 else (label if label else "")
            raise type(exc)(f"{where}{exc}") from None
        Xs.append(X)
        ts.append(t)
        n += len(uu)
    return np.vstack(Xs), np.concatenate(ts), len(us), n


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    e = np.asarray(a) - np.asarray(b)
    return float(math.sqrt(float(e @ e) / e.size))


# ---------------------------------------------------------------------------
# The model
# ---------------------------------------------------------------------------
class NarxModel:
    """A NARX model: regressor spec + normalisation + a static map + dt (ch4.2 eq 14, ch6 eq 22).

    Parameters
    ----------
    spec : NarxSpec
        Regressor definition (lags, delay, extrema, exogenous signals).
    estimator : ARX, SemiLinearANN or SugenoEstimator
        The static map and its hyperparameters; never modified by
        :meth:`fit` (a fitted copy is kept as ``estimator_``).
    dt : float, optional
        Sampling interval of the data [s], kept with the model (model files,
        the hybrid velocity method).
    normalise : {"auto", "minmax", "zscore", None}
        Scaling of regressors and output before the map. ``"auto"``:
        ``"minmax"`` for the Sugeno map (subtractive clustering and the ANFIS
        step size assume inputs of order 1), none for ARX (scale invariant)
        and the semi-linear ANN (it min-max scales internally, ch6 sec 5.2).

    Attributes (after fit)
    ----------------------
    estimator_ : fitted copy of ``estimator``
    x_normaliser_, y_normaliser_ : Normaliser
        Fitted scalings (identity when not normalising).
    kind_ : str
        ``"arx"``, ``"semilinear"`` or ``"sugeno"``.
    training_ : dict
        JSON-safe training metadata (record and row counts, one-step RMSE on
        training and validation rows [output units], trainer history summary).
    """

    def __init__(self, spec: NarxSpec, estimator, dt: float | None = None, normalise: str | None = "auto") -> None:
        self.spec = spec
        self.estimator = estimator
        self.dt = dt
        self.normalise = normalise
        self._validate_hyper()

    # -- validation ------------------------------------------------------------
    def _validate_hyper(self) -> None:
        if not isinstance(self.spec, NarxSpec):
            raise PiezoTypeError(f"spec: expected a NarxSpec, got {type(self.spec).__name__}")
        _kind_of(self.estimator)
        if self.dt is not None:
            require_positive("dt", self.dt)
        if self.normalise not in _NORMALISE:
            raise PiezoValueError(
                f"normalise: expected one of 'auto', 'minmax', 'zscore' or None, got {self.normalise!r}")

    def _method(self) -> str | None:
        if self.normalise == "auto":
            return "minmax" if isinstance(self.estimator, SugenoEstimator) else None
        return self.normalise

    def _check_fitted(self) -> None:
        if not hasattr(self, "estimator_"):
            raise PiezoValueError("NarxModel: expected a fitted model (call fit first), got an unfitted one")

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` (or :meth:`from_fitted`) has set the learned attributes."""
        return hasattr(self, "estimator_")

    @property
    def first_index(self) -> int:
        """Initial-condition samples a prediction needs (``spec.first_index``) [samples]."""
        return self.spec.first_index

    # -- fitting -----------------------------------------------------------------
    def fit(self, u, y, exog=None, u_val=None, y_val=None, exog_val=None) -> "NarxModel":
        """Fit the map on the one-step (series-parallel) regressors of measured data.

        Parameters
        ----------
        u, y : array_like or list of array_like
            Training input [input units] and output [output units]; a list
            gives separate records (regressors never span two records).
        exog : mapping name -> array_like, or a list of them, optional
            Exogenous signals of ``spec`` per record [their units].
        u_val, y_val : array_like or list, optional
            Validation records (both or neither): ANFIS checking data
            (best epoch), early stopping of the semi-linear ANN; for ARX only
            the validation RMSE is recorded.
        exog_val : mapping or list, optional
            Exogenous signals of the validation records.

        Returns
        -------
        NarxModel
            self.
        """
        self._validate_hyper()
        if (u_val is None) != (y_val is None):
            raise PiezoValueError("u_val, y_val: expected both or neither")
        X, t, n_rec, n_samp = _stack(self.spec, u, y, exog, "")
        has_val = u_val is not None
        if has_val:
            Xv, tv, n_rec_v, n_samp_v = _stack(self.spec, u_val, y_val, exog_val, "validation ")
        method = self._method()
        if method is None:
            xn, yn = _identity(X.shape[1]), _identity(1)
        else:
            xn, yn = Normaliser(method).fit(X), Normaliser(method).fit(t)
        Xn, tn = xn.transform(X), yn.transform(t)
        Xvn = xn.transform(Xv) if has_val else None
        tvn = yn.transform(tv) if has_val else None
        est = copy.deepcopy(self.estimator)
        if isinstance(est, ARX):
            est.fit(Xn, tn)
        elif isinstance(est, SemiLinearANN):
            est.fit(Xn, tn, Xvn, tvn)
        else:
            est.fit(Xn, tn, Xvn, tvn, input_names=self.spec.feature_names())
        self.estimator_ = est
        self.x_normaliser_ = xn
        self.y_normaliser_ = yn
        self.kind_ = _kind_of(est)
        training = {
            "n_records": n_rec,
            "n_samples": n_samp,
            "n_rows": int(X.shape[0]),
            "onestep_rmse_train": _rmse(self.predict_regressors(X), t),
            "n_val_records": n_rec_v if has_val else 0,
            "n_val_samples": n_samp_v if has_val else 0,
            "onestep_rmse_val": _rmse(self.predict_regressors(Xv), tv) if has_val else None,
            "normalise": method,
            "piezohybrid_version": piezohybrid.__version__,
        }
        training.update(_trainer_summary(est))
        self.training_ = training
        return self

    @classmethod
    def from_fitted(cls, spec: NarxSpec, estimator, x_normaliser: Normaliser | None = None,
                    y_normaliser: Normaliser | None = None, dt: float | None = None,
                    normalise: str | None = None, training: dict | None = None) -> "NarxModel":
        """A model from an already fitted map (model files, hand-built or converted models).

        Parameters
        ----------
        spec : NarxSpec
            Regressor definition; its feature count must match the map's.
        estimator : fitted ARX, SemiLinearANN or SugenoEstimator
            The map; kept as ``estimator_`` (and as the hyperparameter object).
        x_normaliser, y_normaliser : Normaliser, optional
            Fitted scalings (identity if omitted).
        dt : float, optional
            Sampling interval [s].
        normalise : {"auto", "minmax", "zscore", None}
            The setting a refit would use.
        training : dict, optional
            Training metadata (JSON-safe).
        """
        model = cls(spec, estimator, dt, normalise)
        kind = _kind_of(estimator)
        try:
            flat = estimator.to_flat()
        except PiezoValueError:
            raise PiezoValueError(f"estimator: expected a fitted {type(estimator).__name__}, got an unfitted one") \
                from None
        nf = spec.n_features
        if estimator.n_features_in_ != nf:
            raise PiezoValueError(
                f"estimator: expected a map of {nf} inputs (the spec's features), got {estimator.n_features_in_}")
        xn = _identity(nf) if x_normaliser is None else x_normaliser
        yn = _identity(1) if y_normaliser is None else y_normaliser
        for name, nz, size in (("x_normaliser", xn, nf), ("y_normaliser", yn, 1)):
            if not isinstance(nz, Normaliser):
                raise PiezoTypeError(f"{name}: expected a Normaliser, got {type(nz).__name__}")
            if nz.scale_ is None or nz.scale_.size != size:
                raise PiezoValueError(f"{name}: expected a fitted normaliser of {size} features")
        if not np.all(np.isfinite(flat)):
            raise PiezoValueError("estimator: expected finite parameters")
        model.estimator_ = estimator
        model.x_normaliser_ = xn
        model.y_normaliser_ = yn
        model.kind_ = kind
        model.training_ = dict(training) if training else {}
        return model

    # -- prediction ----------------------------------------------------------------
    def pack(self, u_hist=None, y_hist=None, box=None) -> tuple[np.ndarray, np.ndarray]:
        """``(params, state)`` for the compiled step :func:`piezohybrid.ident.kernel.step` (:func:`~piezohybrid.ident.kernel.pack`)."""
        self._check_fitted()
        return pack(self, u_hist, y_hist, box)

    @property
    def signals(self) -> dict:
        """Names and units of the model's input and output (``SIGNAL_KEYS``; None where unknown)."""
        t = getattr(self, "training_", {}) or {}
        return {k: t.get(k) for k in SIGNAL_KEYS}

    def set_signals(self, input_name: str | None = None, input_unit: str | None = None,
                    output_name: str | None = None, output_unit: str | None = None) -> "NarxModel":
        """Record the names and units of the input and output (kept in ``training_`` and in model files)."""
        self._check_fitted()
        for key, value in zip(SIGNAL_KEYS, (input_name, input_unit, output_name, output_unit)):
            if value is not None and not isinstance(value, str):
                raise PiezoTypeError(f"{key}: expected a str or None, got {value!r}")
            self.training_[key] = value
        return self

    def predict_regressors(self, X) -> np.ndarray:
        """Output of the map (with normalisation) at physical regressor rows X (N, n_features) [output units]."""
        self._check_fitted()
        yn = self.estimator_.predict(self.x_normaliser_.transform(X))
        return self.y_normaliser_.inverse_transform(yn)

    def _prepare(self, u, y, exog, steps_ahead):
        self._check_fitted()
        u = require_signal("u", u)
        first = self.spec.first_index
        if u.size < first + 1:
            raise PiezoValueError(
                f"u: expected at least {first + 1} samples for the spec's orders (first_index {first}), got {u.size}")
        if steps_ahead is None:
            horizon = 0
            if y is None:
                y = np.zeros(u.size)
            else:
                y = np.asarray(y, dtype=np.float64)
                if y.ndim != 1:
                    raise PiezoTypeError(f"y: expected a 1-D array, got shape {y.shape}")
                if y.size < first:
                    raise PiezoValueError(
                        f"y: expected at least {first} initial samples (first_index), got {y.size}")
                if y.size > u.size:
                    raise PiezoValueError(f"y: expected at most {u.size} samples (the length of u), got {y.size}")
                head = require_signal("y[:first_index]", y[:first], min_length=0) if first else np.zeros(0)
                y = np.concatenate((head, np.zeros(u.size - first)))
        else:
            horizon = require_int("steps_ahead", steps_ahead, minimum=1)
            if y is None:
                raise PiezoValueError("y: expected the measured output for steps_ahead >= 1, got None")
            y = require_signal("y", y)
            if y.size != u.size:
                raise PiezoValueError(f"y: expected {u.size} samples (the length of u), got {y.size}")
        ex = stack_exog(self.spec, exog, u.size)
        return u, y, ex, first, horizon

    def predict(self, u, y=None, exog: Mapping | None = None, steps_ahead: int | None = None) -> np.ndarray:
        """Predict the output signal (compiled, :func:`~piezohybrid.ident.kernel.narx_run`).

        Parameters
        ----------
        u : array_like (n,)
            Input [input units].
        y : array_like, optional
            Measured output [output units]. Free run: only ``y[:first_index]``
            (the initial conditions) is read, ``y`` may be that short, and
            ``None`` means zero initial conditions. ``steps_ahead >= 1``:
            n samples, required.
        exog : mapping name -> array_like, optional
            Exogenous signals of the spec [their units].
        steps_ahead : int or None
            None: free-run simulation (ch4.2 eq 16); 1: one-step prediction
            (eq 15); h > 1: reset to the measured outputs every h samples.

        Returns
        -------
        ndarray (n,)
            Prediction [output units]; the first ``first_index`` entries are the
            initial conditions.
        """
        u, y, ex, first, horizon = self._prepare(u, y, exog, steps_ahead)
        out = np.empty(u.size)
        narx_run(pack_params(self), u, y, ex, first, horizon, out)
        return out

    def init_state(self, u_hist, y_hist, exog_hist: Mapping | None = None) -> np.ndarray:
        """Online regressor state after a measured history, for :func:`~piezohybrid.ident.kernel.step`.

        Parameters
        ----------
        u_hist, y_hist : array_like
            At least ``first_index`` samples of input and output [signal units].
        exog_hist : mapping, optional
            Exogenous history [their units].
        """
        return online_state(self.spec, u_hist, y_hist, exog_hist)

    def __repr__(self) -> str:
        state = f"kind={self.kind_!r}" if self.is_fitted else "unfitted"
        return f"NarxModel({state}, features={self.spec.feature_names()}, dt={self.dt!r})"


def _trainer_summary(est) -> dict:
    """JSON-safe summary of the trainer's history (best epoch, epochs run, stop reason)."""
    if isinstance(est, SemiLinearANN):
        return {"best_epoch": int(est.best_epoch_), "n_epochs": int(est.n_epochs_),
                "stop_reason": str(est.stop_reason_)}
    if isinstance(est, SugenoEstimator):
        out = {"n_rules": int(est.model_.n_rules)}
        if est.anfis_ is not None:
            out.update(best_epoch=int(est.anfis_.best_epoch_), n_epochs=int(est.anfis_.n_epochs_run_))
        return out
    return {}


def fitted_model(model) -> NarxModel:
    """``model`` itself if it is a fitted :class:`NarxModel`; else a one-line error naming it."""
    if not isinstance(model, NarxModel):
        raise PiezoTypeError(f"model: expected a fitted NarxModel, got {type(model).__name__}")
    if not model.is_fitted:
        raise PiezoValueError("model: expected a fitted NarxModel (call fit first), got an unfitted one")
    return model


def record_lists(u, y, exog) -> tuple[list, list, list]:
    """Lists of records ``(us, ys, exogs)`` from one record or lists of records (lengths checked)."""
    us = list(u) if isinstance(u, (list, tuple)) else [u]
    ys = list(y) if isinstance(y, (list, tuple)) else [y]
    if len(us) != len(ys):
        raise PiezoValueError(f"y: expected {len(us)} records (one per record of u), got {len(ys)}")
    if exog is None:
        es = [None] * len(us)
    elif isinstance(exog, Mapping):
        es = [exog]
    else:
        es = list(exog)
    if len(es) != len(us):
        raise PiezoValueError(f"exog: expected {len(us)} mappings (one per record), got {len(es)}")
    return us, ys, es
