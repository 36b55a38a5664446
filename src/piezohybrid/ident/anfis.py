"""ANFIS hybrid learning of a first-order Sugeno FIS (Jang 1993; thesis ch4.2 sec 2.2).

Each epoch:

1. with the premises (centres, sigmas) fixed, the consequents are fitted to
   the training data by linear least squares over all rules at once;
2. the training RMSE of that model (and the checking RMSE, if checking data
   are given) is recorded; the epoch with the lowest checking error (or the
   lowest training error without checking data) is kept as ``model_``;
3. the step size is adapted with MATLAB's rule: multiplied by
   ``step_increase`` after four consecutive decreases of the training error,
   by ``step_decrease`` after two consecutive increase-decrease oscillations,
   each rule at most once every four epochs;
4. the premises take one gradient step on E = sum_i (y_hat_i - y_i)^2 of
   length ``step`` in parameter space (Jang's normalised step,
   delta = -step * g / ||g||), with the analytic gradient

       dy_hat/dc_rj     = wbar_r (f_r - y_hat) (x_j - c_rj) / sigma_rj^2
       dy_hat/dsigma_rj = wbar_r (f_r - y_hat) (x_j - c_rj)^2 / sigma_rj^3

   (wbar_r normalised firing strength, f_r rule output), summed over samples
   in a compiled kernel.

Because the step length is absolute, ``initial_step`` is in the units of the
FIS inputs: 0.01 (MATLAB's default) suits inputs normalised to about [-1, 1],
which :class:`SugenoEstimator` inside a :class:`~piezohybrid.ident.narx.NarxModel`
does by default (min-max normalisation).

:class:`SugenoEstimator` is the Sugeno map's estimator for a NARX model: the
initial FIS of subtractive clustering (genfis2), optionally trained by ANFIS.
"""
from __future__ import annotations

import copy
import math
import sys
from typing import Mapping, Sequence

import numpy as np
from numba import njit, prange

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_int, \
    require_model_dict, require_positive, require_signal
from piezohybrid.ident.fitprogress import fit_bar
from piezohybrid.ident.sugeno import (
    SugenoFIS,
    _finite_matrix,
    _solve_lstsq,
    check_rcond,
    consequent_design,
    normalised_weights,
    sugeno_from_subclust,
)

__all__ = ["Anfis", "SugenoEstimator", "SUGENO_KIND", "premise_gradient", "step_size_update"]

#: Code in element 0 of the Sugeno map's flat parameters: ``[3.0, *SugenoFIS.to_array()]``.
SUGENO_KIND = 3.0
_SUGENO_FORMAT_VERSION = 1


@njit(cache=True, parallel=True)
def _premise_grad_kernel(X, C, S, W, F, G_ir, gC, gS):
    """gC[r, j] = sum_i G_ir (x_ij - c_rj) / s_rj^2; gS[r, j] = sum_i G_ir (x_ij - c_rj)^2 / s_rj^3."""
    N, n = X.shape
    R = C.shape[0]
    for r in prange(R):
        for j in range(n):
            gC[r, j] = 0.0
            gS[r, j] = 0.0
        for i in range(N):
            g = G_ir[i, r]
            for j in range(n):
                dx = X[i, j] - C[r, j]
                gC[r, j] += g * dx
                gS[r, j] += g * dx * dx
        for j in range(n):
            s = S[r, j]
            gC[r, j] /= s * s
            gS[r, j] /= s * s * s


def _forward(C, S, Q, X):
    """Normalised weights W (N, R), rule outputs F (N, R) and output y_hat (N,)."""
    W = normalised_weights(C, S, X)
    F = X @ Q[:, :-1].T + Q[:, -1]
    return W, F, np.einsum("ir,ir->i", W, F)


def _gradient(C, S, Q, X, y, W=None):
    if W is None:
        W = normalised_weights(C, S, X)
    F = X @ Q[:, :-1].T + Q[:, -1]
    yhat = np.einsum("ir,ir->i", W, F)
    e = yhat - y
    G = np.ascontiguousarray((2.0 * e)[:, None] * W * (F - yhat[:, None]))
    gC = np.empty_like(C)
    gS = np.empty_like(S)
    _premise_grad_kernel(X, C, S, W, F, G, gC, gS)
    return float(e @ e), gC, gS


@shared_params
def premise_gradient(fis: SugenoFIS, X, y) -> tuple[float, np.ndarray, np.ndarray]:
    """Squared error and its gradient with respect to the premises, consequents fixed.

    Parameters
    ----------
    fis : SugenoFIS
        Model [input units].
    {X, y}

    Returns
    -------
    E : float
        sum_i (y_hat_i - y_i)^2 [output units^2].
    dE_dc : ndarray (R, n)
        Gradient with respect to the centres [output units^2 / input unit].
    dE_dsigma : ndarray (R, n)
        Gradient with respect to the sigmas [output units^2 / input unit].
    """
    A, t = _check_xy(X, y, fis.n_inputs, "X", "y")
    return _gradient(fis.centres, fis.sigmas, fis.consequents, A, t)


def step_size_update(errors: Sequence[float], step: float, last_decrease: int, last_increase: int,
                     increase: float, decrease: float) -> tuple[float, int, int]:
    """MATLAB's ANFIS step-size rule after the error of epoch ``len(errors) - 1``.

    Decrease (x ``decrease``) after two consecutive up-down oscillations
    (e[c-4] < e[c-3] > e[c-2] < e[c-1] > e[c]); otherwise increase
    (x ``increase``) after four consecutive reductions; each rule fires at
    most once every four epochs.

    Returns the new ``(step, last_decrease, last_increase)`` (epoch indices).
    """
    c = len(errors) - 1
    if c < 4:
        return step, last_decrease, last_increase
    e = errors
    if (c - last_decrease >= 4 and e[c] < e[c - 1] and e[c - 1] > e[c - 2] and e[c - 2] < e[c - 3]
            and e[c - 3] > e[c - 4]):
        return step * decrease, c, last_increase
    if (c - last_increase >= 4 and e[c] < e[c - 1] < e[c - 2] < e[c - 3] < e[c - 4]):
        return step * increase, last_decrease, c
    return step, last_decrease, last_increase


def _check_xy(X, y, n_inputs, xname, yname):
    A = np.ascontiguousarray(_finite_matrix(xname, X))
    if A.shape[1] != n_inputs:
        raise PiezoValueError(f"{xname}: expected {n_inputs} columns (the FIS inputs), got {A.shape[1]}")
    t = require_signal(yname, y)
    if t.size != A.shape[0]:
        raise PiezoValueError(f"{yname}: expected {A.shape[0]} samples (the rows of {xname}), got {t.size}")
    return A, t


class Anfis:
    """ANFIS hybrid learning (least squares + gradient), scikit-learn style.

    Parameters
    ----------
    n_epochs : int
        Maximum number of epochs (>= 1).
    initial_step : float
        Initial gradient step length [FIS input units, > 0].
    step_increase : float
        Step multiplier after four consecutive error decreases [> 1].
    step_decrease : float
        Step multiplier after two consecutive oscillations [in (0, 1)].
    tol : float
        Stop once the training RMSE is <= tol [output units, >= 0].
    verbose : bool
        Print a progress line to stderr every ``report_every`` epochs.
    report_every : int
        Epochs between progress lines (>= 1).
    min_sigma_ratio : float
        Floor of each sigma as a fraction of its initial value, keeping the
        widths positive [dimensionless, in (0, 1)].
    rcond : float, optional
        Singular-value cutoff of the consequent least squares each epoch
        [relative, in (0, 1)]; None is plain least squares (see
        ``sugeno._solve_lstsq``).

    Attributes (after fit)
    ----------------------
    model_ : SugenoFIS
        Model of the best epoch (lowest checking RMSE, or training RMSE
        without checking data).
    best_epoch_ : int
        Its epoch index (0-based).
    train_error_ : ndarray
        Training RMSE per epoch [output units].
    check_error_ : ndarray
        Checking RMSE per epoch [output units] (NaN without checking data).
    step_size_ : ndarray
        Step length used for the premise update after each epoch.
    n_epochs_run_ : int
        Epochs actually run.
    """

    def __init__(self, n_epochs: int = 100, initial_step: float = 0.01, step_increase: float = 1.1,
                 step_decrease: float = 0.9, tol: float = 0.0, verbose: bool = False, report_every: int = 10,
                 min_sigma_ratio: float = 1e-3, rcond: float | None = None) -> None:
        self.n_epochs = n_epochs
        self.rcond = rcond
        self.initial_step = initial_step
        self.step_increase = step_increase
        self.step_decrease = step_decrease
        self.tol = tol
        self.verbose = verbose
        self.report_every = report_every
        self.min_sigma_ratio = min_sigma_ratio

    def _validated(self):
        n_epochs = require_int("n_epochs", self.n_epochs, minimum=1)
        step = require_positive("initial_step", self.initial_step)
        inc = require_finite("step_increase", self.step_increase)
        if inc <= 1.0:
            raise PiezoValueError(f"step_increase: expected a value > 1, got {inc!r}")
        dec = require_finite("step_decrease", self.step_decrease)
        if not 0.0 < dec < 1.0:
            raise PiezoValueError(f"step_decrease: expected a value in (0, 1), got {dec!r}")
        tol = require_positive("tol", self.tol, allow_zero=True)
        every = require_int("report_every", self.report_every, minimum=1)
        ratio = require_finite("min_sigma_ratio", self.min_sigma_ratio)
        if not 0.0 < ratio < 1.0:
            raise PiezoValueError(f"min_sigma_ratio: expected a value in (0, 1), got {ratio!r}")
        check_rcond(self.rcond)
        return n_epochs, step, inc, dec, tol, every, ratio

    def fit(self, X, y, X_check=None, y_check=None, init: SugenoFIS | None = None) -> "Anfis":
        """Train from the initial FIS ``init`` (default: subtractive clustering, radius 0.5).

        Parameters
        ----------
        X : array_like (N, n)
            Training inputs [FIS input units].
        y : array_like (N,)
            Training targets [output units].
        X_check, y_check : array_like, optional
            Checking data (both or neither) for the best-epoch choice.
        init : SugenoFIS, optional
            Initial model; not modified.

        Returns
        -------
        Anfis
            self.
        """
        n_epochs, step, inc, dec, tol, every, ratio = self._validated()
        if init is None:
            A0 = _finite_matrix("X", X)
            init = sugeno_from_subclust(A0, y, rcond=self.rcond)
        if not isinstance(init, SugenoFIS):
            raise PiezoTypeError(f"init: expected a SugenoFIS, got {type(init).__name__}")
        A, t = _check_xy(X, y, init.n_inputs, "X", "y")
        if (X_check is None) != (y_check is None):
            raise PiezoValueError("X_check, y_check: expected both or neither")
        has_check = X_check is not None
        if has_check:
            Ac, tc = _check_xy(X_check, y_check, init.n_inputs, "X_check", "y_check")

        C = init.centres.copy()
        S = init.sigmas.copy()
        s_floor = ratio * S
        train, check, steps = [], [], []
        best_score, best = np.inf, None
        last_dec = last_inc = 0
        with fit_bar(n_epochs, "anfis epochs") as bar:  # silent unless the command line asked for progress
            for epoch in range(n_epochs):
                W = normalised_weights(C, S, A)
                Q = np.ascontiguousarray(_solve_lstsq(consequent_design(W, A), t, self.rcond).reshape(C.shape[0], -1))
                E, gC, gS = _gradient(C, S, Q, A, t, W)
                rmse = float(np.sqrt(E / t.size))
                train.append(rmse)
                if has_check:
                    _, _, yc = _forward(C, S, Q, Ac)
                    crmse = float(np.sqrt(np.mean((yc - tc) ** 2)))
                else:
                    crmse = np.nan
                check.append(crmse)
                score = crmse if has_check else rmse
                if score < best_score:
                    best_score, best = score, (epoch, C.copy(), S.copy(), Q.copy())
                step, last_dec, last_inc = step_size_update(train, step, last_dec, last_inc, inc, dec)
                steps.append(step)
                if self.verbose and (epoch % every == 0 or epoch == n_epochs - 1):
                    msg = f"anfis: epoch {epoch + 1}/{n_epochs}  train RMSE {rmse:.6g}"
                    if has_check:
                        msg += f"  check RMSE {crmse:.6g}"
                    print(msg + f"  step {step:.4g}", file=sys.stderr, flush=True)
                bar.step(f"epoch {epoch + 1}: train RMSE {rmse:.4g}"
                         + (f", check RMSE {crmse:.4g}" if has_check else ""))
                if rmse <= tol:
                    break
                norm = float(np.sqrt(np.sum(gC * gC) + np.sum(gS * gS)))
                if norm > 0.0 and epoch < n_epochs - 1:
                    C -= (step / norm) * gC
                    S = np.maximum(S - (step / norm) * gS, s_floor)

        epoch, Cb, Sb, Qb = best
        self.model_ = SugenoFIS(Cb, Sb, Qb, init.input_names, init.output_name)
        self.best_epoch_ = epoch
        self.train_error_ = np.asarray(train)
        self.check_error_ = np.asarray(check)
        self.step_size_ = np.asarray(steps)
        self.n_epochs_run_ = len(train)
        return self

    def predict(self, X) -> np.ndarray:
        """Output of the best model at the rows of X [output units]."""
        if not hasattr(self, "model_"):
            raise PiezoValueError("Anfis: not fitted; call fit(X, y) first")
        return self.model_.predict(X)


# ---------------------------------------------------------------------------
# The Sugeno map estimator (subtractive clustering + optional ANFIS)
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
        # the hyperparameters as given (checked at fit); the clustering's, then the trainer's
        self.radii, self.squash, self.accept, self.reject = radii, squash, accept, reject
        self.anfis, self.rcond = anfis, rcond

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

    @classmethod
    def from_fis(cls, fis: SugenoFIS) -> "SugenoEstimator":
        """A fitted estimator holding ``fis`` (a hand-built or separately fitted FIS); no trainer history."""
        if not isinstance(fis, SugenoFIS):
            raise PiezoTypeError(f"fis: expected a SugenoFIS, got {type(fis).__name__}")
        est = cls()
        est.model_ = fis
        est.anfis_ = None
        est.n_features_in_ = fis.n_inputs
        est.train_rmse_ = math.nan
        return est

    def fitted_fis(self) -> SugenoFIS:
        """The fitted FIS; a one-line error for an estimator not fitted yet."""
        if not hasattr(self, "model_"):
            raise PiezoValueError("SugenoEstimator: expected a fitted model (call fit first), got an unfitted one")
        return self.model_

    def predict(self, X) -> np.ndarray:
        """FIS output at the rows of X [output units]."""
        return self.fitted_fis().predict(X)

    def to_flat(self) -> np.ndarray:
        """Flat parameters ``[3.0, *SugenoFIS.to_array()]`` for :func:`~piezohybrid.ident.kernel.map_eval`."""
        return np.concatenate(([SUGENO_KIND], self.fitted_fis().to_array()))

    def refinable_indices(self) -> np.ndarray:
        """Indices into :meth:`to_flat` of the consequents (:func:`~piezohybrid.ident.sugeno.sugeno_gradient`'s
        ``dfdq``); the premises are kept, so the rule partition of clustering and ANFIS is unchanged."""
        flat = self.to_flat()
        return np.arange(flat.size - self.model_.consequents.size, flat.size)

    def with_flat(self, flat) -> "SugenoEstimator":
        """A fitted copy whose FIS is the flat parameters ``flat`` (``[3.0, *SugenoFIS.to_array()]``)."""
        fis = self.fitted_fis()
        out = copy.deepcopy(self)
        out.model_ = SugenoFIS.from_array(np.asarray(flat)[1:], fis.input_names, fis.output_name)
        return out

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
        fis = self.fitted_fis()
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
            "fis": fis.to_dict(),
            "anfis_history": history,
            "train_rmse": float(self.train_rmse_),
        }

    @classmethod
    def from_dict(cls, d: Mapping) -> "SugenoEstimator":
        """Rebuild a fitted estimator from :meth:`to_dict` output."""
        require_model_dict(d, "SugenoEstimator", _SUGENO_FORMAT_VERSION)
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
