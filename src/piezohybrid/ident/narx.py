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
All three run :func:`narx_run`, which calls :func:`narx_step` once per sample;
the engine's compiled loops (model-based drift correction, ch5) call
:func:`narx_step` directly.

Flat map parameters (``NarxModel.kernel_args()[0]``), dispatched by the code in
element 0 by :func:`narx_eval`:

=====  ==================  ============================================
 code  map                 layout
=====  ==================  ============================================
 1.0   ARX                 ``ARX.to_flat()`` (arx module docstring)
 2.0   semi-linear ANN     ``SemiLinearANN.to_flat()`` (semilinear module)
 3.0   Sugeno FIS          ``[3.0, *SugenoFIS.to_array()]`` (sugeno module)
=====  ==================  ============================================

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
from numba import njit

import piezohybrid
from piezohybrid.errors import (
    PiezoTypeError,
    PiezoValueError,
    require_finite,
    require_int,
    require_positive,
    require_signal,
)
from piezohybrid.ident.anfis import Anfis
from piezohybrid.ident.arx import ARX, ARX_KIND, arx_eval
from piezohybrid.ident.regressors import (
    NarxSpec,
    Normaliser,
    build_regressors,
    normaliser_apply,
    online_state,
    regressor_fill,
    regressor_push,
    regressor_push_input,
    regressor_push_output,
    stack_exog,
)
from piezohybrid.ident.semilinear import SEMILINEAR_KIND, SemiLinearANN, semilinear_eval
from piezohybrid.ident.sugeno import SugenoFIS, SugenoNarx, check_rcond, sugeno_eval, sugeno_from_subclust

__all__ = [
    "SUGENO_KIND",
    "KIND_CODES",
    "SugenoEstimator",
    "NarxModel",
    "as_narx_model",
    "narx_eval",
    "narx_step",
    "narx_run",
]

#: Code in ``params[0]`` that marks a Sugeno map: ``[3.0, *SugenoFIS.to_array()]``.
SUGENO_KIND = 3.0
#: Model kind name -> flat kind code.
KIND_CODES = {"arx": ARX_KIND, "semilinear": SEMILINEAR_KIND, "sugeno": SUGENO_KIND}
_SUGENO_FORMAT_VERSION = 1
_NORMALISE = ("auto", "minmax", "zscore", None)


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True)
def narx_eval(params, phi):
    """Output of the static map with flat ``params`` at the regressor ``phi``.

    Parameters
    ----------
    params : float64[:]
        Flat map parameters; element 0 is the kind code (module docstring).
    phi : float64[:]
        Normalised regressor [model input units].

    Returns
    -------
    float
        Normalised output [model output units]; NaN for an unknown kind code.
        No validation, no allocation (hot-loop kernel).
    """
    kind = params[0]
    if kind == 1.0:
        return arx_eval(params, phi)
    if kind == 2.0:
        return semilinear_eval(params, phi)
    if kind == 3.0:
        return sugeno_eval(params[1:], phi)
    return np.nan


#: An empty training box: the box kernels then do not clip (the plain :func:`narx_step`).
NO_BOX = np.zeros(0)


@njit(cache=True)
def narx_step_box(params, xnorm, ynorm, lo, hi, state, ispec, fspec, u_k, exog_k):
    """One free-run sample (as :func:`~piezohybrid.ident.narx.narx_step`) with the regressor clipped to [lo, hi].

    Parameters
    ----------
    params, xnorm, ynorm : float64[:]
        Flat map and normaliser parameters (``NarxModel.kernel_args()``).
    lo, hi : float64[n_features] or float64[0]
        Box of the physical regressor [feature units]; empty arrays disable
        the clipping (then this is exactly ``narx_step``).
    state : float64[:]
        Online regressor state, updated in place.
    ispec, fspec : arrays
        ``NarxSpec.to_arrays()``.
    u_k : float
        Input of sample k [input units].
    exog_k : float64[n_exog]
        Exogenous samples of sample k [their units].

    Returns
    -------
    float
        Predicted y[k] [output units], pushed as the output history. No allocation.
    """
    regressor_push_input(state, ispec, fspec, u_k, exog_k)
    off = ispec[13]
    nf = ispec[6]
    phi = state[off:off + nf]
    regressor_fill(state, ispec, fspec, phi)
    if lo.shape[0] == nf:
        for j in range(nf):
            if phi[j] < lo[j]:
                phi[j] = lo[j]
            elif phi[j] > hi[j]:
                phi[j] = hi[j]
    normaliser_apply(xnorm, phi)
    y = (narx_eval(params, phi) - ynorm[2]) / ynorm[1]
    regressor_push_output(state, ispec, fspec, y)
    return y


@njit(cache=True)
def narx_run_box(params, xnorm, ynorm, lo, hi, ispec, fspec, u, y, exog, first, horizon, out):
    """Whole-signal prediction (as :func:`~piezohybrid.ident.narx.narx_run`) with box clipping.

    Parameters
    ----------
    params, xnorm, ynorm, lo, hi, ispec, fspec : arrays
        As :func:`narx_step_box`.
    u, y : float64[n]
        Input [input units] and measured output [output units] (only
        ``y[:first]`` is read in free run).
    exog : float64[n, n_exog]
        Exogenous signals [their units].
    first : int
        Initial-condition samples [samples].
    horizon : int
        0 free run; h >= 1 reset the simulated state to the measured history
        every h samples.
    out : float64[n]
        Prediction [output units], written in place.
    """
    n = u.shape[0]
    true_state = np.zeros(ispec[14])
    for k in range(first):
        regressor_push(true_state, ispec, fspec, u[k], y[k], exog[k])
        out[k] = y[k]
    sim = true_state.copy()
    for k in range(first, n):
        if horizon > 0 and (k - first) % horizon == 0:
            sim[:] = true_state
        out[k] = narx_step_box(params, xnorm, ynorm, lo, hi, sim, ispec, fspec, u[k], exog[k])
        if horizon > 0:
            regressor_push(true_state, ispec, fspec, u[k], y[k], exog[k])


@njit(cache=True)
def narx_step(params, xnorm, ynorm, state, ispec, fspec, u_k, exog_k):
    """One sample of a NARX model: push u[k], predict y[k], feed the prediction back.

    Parameters
    ----------
    params : float64[:]
        Flat map parameters (:func:`narx_eval`).
    xnorm : float64[:]
        Regressor normaliser, ``Normaliser.to_array()``.
    ynorm : float64[:]
        Output normaliser ``[1, scale, offset]``.
    state : float64[:]
        Online regressor state (regressors module layout), e.g. from
        :meth:`NarxModel.init_state`; updated in place.
    ispec, fspec : arrays
        ``NarxSpec.to_arrays()``.
    u_k : float
        Input of sample k [input units].
    exog_k : float64[n_exog]
        Exogenous samples of sample k [their units] (length 0 without exog).

    Returns
    -------
    float
        Predicted y[k] [output units]; it is pushed as the output history, so
        calling this every sample is the free-run simulation (ch4.2 eq 16).
        For one-step or n-step prediction over a signal use :func:`narx_run`
        with a horizon (it keeps a second state fed with measured outputs).
    """
    return narx_step_box(params, xnorm, ynorm, NO_BOX, NO_BOX, state, ispec, fspec, u_k, exog_k)


@njit(cache=True)
def narx_run(params, xnorm, ynorm, ispec, fspec, u, y, exog, first, horizon, out):
    """Predict a whole signal: free run (horizon 0), one-step (1) or reset every h (h).

    Parameters
    ----------
    params, xnorm, ynorm, ispec, fspec : arrays
        As :func:`narx_step`.
    u : float64[n]
        Input [input units].
    y : float64[n]
        Measured output [output units]; only ``y[:first]`` is read when
        ``horizon`` is 0.
    exog : float64[n, n_exog]
        Exogenous signals [their units].
    first : int
        Number of initial-condition samples (``spec.first_index``); ``out``
        copies ``y`` there.
    horizon : int
        0 free run; h >= 1: the simulated state is reset to the measured
        history at samples first, first + h, first + 2h, ...
    out : float64[n]
        Prediction [output units], written in place.
    """
    narx_run_box(params, xnorm, ynorm, NO_BOX, NO_BOX, ispec, fspec, u, y, exog, first, horizon, out)


# ---------------------------------------------------------------------------
# Sugeno estimator (subtractive clustering + optional ANFIS)
# ---------------------------------------------------------------------------
class SugenoEstimator:
    """First-order Sugeno map from subtractive clustering, optionally ANFIS-trained (ch4.2).

    The initial FIS is genfis2's (one rule per cluster of the joint data
    [X y], consequents by least squares); with ``anfis`` it is then trained
    by ANFIS hybrid learning, keeping the best epoch (lowest checking error
    when validation data are given).

    Parameters
    ----------
    radii : float or sequence of float
        Range of influence per dimension of [X y] [fraction of the hyperbox
        side, > 0] (ch4.2 eq 10).
    squash : float
        r_b = squash * r_a [dimensionless, > 0] (ch4.2 eqs 12-13).
    accept, reject : float
        Accept and reject ratios [dimensionless, 0 <= reject <= accept <= 1].
    anfis : Anfis, optional
        ANFIS trainer settings; ``None`` keeps the clustering model.
    rcond : float, optional
        Singular-value cutoff of the consequent least squares [relative, in
        (0, 1)], for the clustering model and every ANFIS epoch (it overrides
        the trainer's own); None is plain least squares.

    Attributes (after fit)
    ----------------------
    model_ : SugenoFIS
        The fitted FIS [normalised units when the NARX model normalises].
    anfis_ : Anfis or None
        The fitted trainer (error curves ``train_error_``, ``check_error_``).
    n_features_in_ : int
        Inputs seen at fit.
    train_rmse_ : float
        One-step RMSE on the training rows [target units].
    """

    def __init__(self, radii=0.5, squash: float = 1.25, accept: float = 0.5, reject: float = 0.15,
                 anfis: Anfis | None = None, rcond: float | None = None) -> None:
        self.radii = radii
        self.rcond = rcond
        self.squash = squash
        self.accept = accept
        self.reject = reject
        self.anfis = anfis

    def _check_hyper(self):
        r = np.asarray(self.radii, dtype=np.float64)
        if r.ndim > 1 or r.size < 1 or not np.all(np.isfinite(r)) or np.any(r <= 0):
            raise PiezoValueError(f"radii: expected a number > 0 or a vector of numbers > 0, got {self.radii!r}")
        require_positive("squash", self.squash)
        require_finite("accept", self.accept)
        require_finite("reject", self.reject)
        if self.anfis is not None and not isinstance(self.anfis, Anfis):
            raise PiezoTypeError(f"anfis: expected an Anfis or None, got {type(self.anfis).__name__}")
        check_rcond(self.rcond)

    def fit(self, X, y, X_val=None, y_val=None, input_names=None) -> "SugenoEstimator":
        """Cluster, build and (optionally) train the FIS on rows X (N, n) and targets y (N,).

        Parameters
        ----------
        X, y : array_like
            Training inputs [input units] and targets [output units].
        X_val, y_val : array_like, optional
            Checking data for the ANFIS best-epoch choice (both or neither).
        input_names : sequence of str, optional
            Names of the inputs, for inspection (``NarxSpec.feature_names()``).
        """
        self._check_hyper()
        if (X_val is None) != (y_val is None):
            raise PiezoValueError("X_val, y_val: expected both or neither")
        radii = self.radii if np.ndim(self.radii) == 0 else np.asarray(self.radii, dtype=np.float64)
        fis = sugeno_from_subclust(X, y, radii, self.squash, self.accept, self.reject, input_names=input_names,
                                   rcond=self.rcond)
        trainer = None
        if self.anfis is not None:
            trainer = copy.deepcopy(self.anfis)
            trainer.rcond = self.rcond
            trainer.fit(X, y, X_val, y_val, init=fis)
            fis = trainer.model_
        self.model_ = fis
        self.anfis_ = trainer
        self.n_features_in_ = fis.n_inputs
        e = fis.predict(X) - np.asarray(y, dtype=np.float64)
        self.train_rmse_ = float(math.sqrt(float(e @ e) / e.size))
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "model_"):
            raise PiezoValueError("SugenoEstimator: expected a fitted model (call fit first), got an unfitted one")

    def predict(self, X) -> np.ndarray:
        """FIS output at the rows of X [output units]."""
        self._check_fitted()
        return self.model_.predict(X)

    def to_flat(self) -> np.ndarray:
        """Flat parameters ``[3.0, *SugenoFIS.to_array()]`` for :func:`narx_eval`."""
        self._check_fitted()
        return np.concatenate(([SUGENO_KIND], self.model_.to_array()))

    def hyperparameters(self) -> dict:
        """JSON-safe hyperparameters (the ANFIS settings as a dict or None)."""
        self._check_hyper()
        radii = float(self.radii) if np.ndim(self.radii) == 0 else [float(v) for v in np.ravel(self.radii)]
        a = self.anfis
        anfis = None if a is None else {
            "n_epochs": a.n_epochs, "initial_step": a.initial_step, "step_increase": a.step_increase,
            "step_decrease": a.step_decrease, "tol": a.tol, "verbose": bool(a.verbose),
            "report_every": a.report_every, "min_sigma_ratio": a.min_sigma_ratio,
        }
        rcond = None if self.rcond is None else float(self.rcond)
        return {"radii": radii, "squash": float(self.squash), "accept": float(self.accept),
                "reject": float(self.reject), "anfis": anfis, "rcond": rcond}

    def to_dict(self) -> dict:
        """JSON-safe description: hyperparameters, the FIS and the ANFIS history."""
        self._check_fitted()
        t = self.anfis_
        history = None if t is None else {
            "train_error": [float(v) for v in t.train_error_],
            "check_error": [float(v) for v in t.check_error_],
            "step_size": [float(v) for v in t.step_size_],
            "best_epoch": int(t.best_epoch_),
            "n_epochs_run": int(t.n_epochs_run_),
        }
        return {
            "model": "SugenoEstimator",
            "format_version": _SUGENO_FORMAT_VERSION,
            "hyperparameters": self.hyperparameters(),
            "fis": self.model_.to_dict(),
            "anfis_history": history,
            "train_rmse": float(self.train_rmse_),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "SugenoEstimator":
        """Rebuild a fitted estimator from :meth:`to_dict` output."""
        if not isinstance(d, Mapping):
            raise PiezoTypeError(f"d: expected a dict from SugenoEstimator.to_dict(), got {type(d).__name__}")
        if d.get("model") != "SugenoEstimator":
            raise PiezoValueError(f"d['model']: expected 'SugenoEstimator', got {d.get('model')!r}")
        if d.get("format_version") != _SUGENO_FORMAT_VERSION:
            raise PiezoValueError(
                f"d['format_version']: expected {_SUGENO_FORMAT_VERSION}, got {d.get('format_version')!r}")
        try:
            h = d["hyperparameters"]
            anfis = None if h["anfis"] is None else Anfis(**h["anfis"])
            est = cls(h["radii"], h["squash"], h["accept"], h["reject"], anfis, h.get("rcond"))
            est._check_hyper()
            fis = SugenoFIS.from_dict(d["fis"])
            hist = d.get("anfis_history")
            train_rmse = math.nan if d.get("train_rmse") is None else float(d["train_rmse"])
        except (KeyError, TypeError) as exc:
            raise PiezoValueError(
                f"d: expected a complete SugenoEstimator description, got an error reading it: {exc!r}") from None
        est.model_ = fis
        est.n_features_in_ = fis.n_inputs
        est.train_rmse_ = train_rmse
        est.anfis_ = None
        if hist is not None and anfis is not None:
            t = copy.deepcopy(anfis)
            t.model_ = fis
            t.train_error_ = np.asarray(hist["train_error"], dtype=np.float64)
            t.check_error_ = np.asarray(hist["check_error"], dtype=np.float64)
            t.step_size_ = np.asarray(hist["step_size"], dtype=np.float64)
            t.best_epoch_ = int(hist["best_epoch"])
            t.n_epochs_run_ = int(hist["n_epochs_run"])
            est.anfis_ = t
        return est

    def __repr__(self) -> str:
        return (f"SugenoEstimator(radii={self.radii!r}, squash={self.squash!r}, accept={self.accept!r}, "
                f"reject={self.reject!r}, anfis={self.anfis!r}, rcond={self.rcond!r})")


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


def _is_identity(nz: Normaliser) -> bool:
    return bool(np.all(nz.scale_ == 1.0) and np.all(nz.offset_ == 0.0))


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
    def kernel_args(self) -> tuple:
        """``(params, xnorm, ynorm, ispec, fspec)`` flat arrays for :func:`narx_step` / :func:`narx_run`."""
        self._check_fitted()
        ispec, fspec = self.spec.to_arrays()
        return (np.ascontiguousarray(self.estimator_.to_flat()), self.x_normaliser_.to_array(),
                self.y_normaliser_.to_array(), ispec, fspec)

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
        """Predict the output signal (compiled, :func:`narx_run`).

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
        params, xn, yn, ispec, fspec = self.kernel_args()
        narx_run(params, xn, yn, ispec, fspec, u, y, ex, first, horizon, out)
        return out

    def init_state(self, u_hist, y_hist, exog_hist: Mapping | None = None) -> np.ndarray:
        """Online regressor state after a measured history, for :func:`narx_step`.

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


def as_narx_model(model) -> NarxModel:
    """A fitted :class:`NarxModel` from a NarxModel (returned as is) or a :class:`SugenoNarx`.

    A ``SugenoNarx`` (from ``fit_sugeno_narx``) becomes a Sugeno NarxModel
    with the same spec, FIS, normalisers and dt, so it predicts identically.
    """
    if isinstance(model, NarxModel):
        model._check_fitted()
        return model
    if isinstance(model, SugenoNarx):
        est = SugenoEstimator()
        est.model_ = model.fis
        est.anfis_ = None
        est.n_features_in_ = model.fis.n_inputs
        est.train_rmse_ = math.nan
        norm = None if _is_identity(model.x_normaliser) else model.x_normaliser.method
        return NarxModel.from_fitted(model.spec, est, model.x_normaliser, model.y_normaliser, model.dt, norm)
    raise PiezoTypeError(f"model: expected a NarxModel or SugenoNarx, got {type(model).__name__}")
