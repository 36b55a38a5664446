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
which :func:`fit_sugeno_narx` does by default.
"""
from __future__ import annotations

import sys
from typing import Mapping, Sequence

import numpy as np
from numba import njit, prange

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_choice, require_finite, require_int, \
    require_positive, require_signal
from piezohybrid.ident.regressors import NarxSpec, Normaliser, build_regressors
from piezohybrid.ident.sugeno import (
    SugenoFIS,
    SugenoNarx,
    _finite_matrix,
    _solve_lstsq,
    check_rcond,
    consequent_design,
    normalised_weights,
    sugeno_from_subclust,
)

__all__ = ["Anfis", "premise_gradient", "fit_sugeno_narx", "step_size_update"]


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


def premise_gradient(fis: SugenoFIS, X, y) -> tuple[float, np.ndarray, np.ndarray]:
    """Squared error and its gradient with respect to the premises, consequents fixed.

    Parameters
    ----------
    fis : SugenoFIS
        Model [input units].
    X : array_like (N, n)
        Inputs [input units].
    y : array_like (N,)
        Targets [output units].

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
# NARX pipeline
# ---------------------------------------------------------------------------
def _segments(name, value) -> list:
    """A signal or a list of signals (records) as a list of arrays (validated later)."""
    if isinstance(value, (list, tuple)) and value and all(np.ndim(v) == 1 for v in value):
        return list(value)
    if np.ndim(value) != 1:
        raise PiezoTypeError(
            f"{name}: expected a 1-D array or a list of 1-D arrays (records), got shape {np.shape(value)}")
    return [value]


def _stack_regressors(spec, u, y, exog, label):
    us, ys = _segments(f"{label}u", u), _segments(f"{label}y", y)
    if len(us) != len(ys):
        raise PiezoValueError(f"{label}y: expected {len(us)} segments (as {label}u), got {len(ys)}")
    if exog is None or isinstance(exog, Mapping):
        exs = [exog] * len(us) if len(us) == 1 or exog is None else None
        if exs is None:
            raise PiezoValueError(f"{label}exog: expected one mapping per segment ({len(us)}), got one mapping")
    else:
        exs = list(exog)
        if len(exs) != len(us):
            raise PiezoValueError(f"{label}exog: expected {len(us)} mappings (one per segment), got {len(exs)}")
    Xs, ts = [], []
    for i, (uu, yy, ee) in enumerate(zip(us, ys, exs)):
        try:
            X, tt, _ = build_regressors(spec, uu, yy, ee)
        except (PiezoValueError, PiezoTypeError) as exc:
            raise type(exc)(f"{label}segment {i}: {exc}") from None
        Xs.append(X)
        ts.append(tt)
    return np.vstack(Xs), np.concatenate(ts)


def fit_sugeno_narx(spec: NarxSpec, u, y, exog=None, *, radii=0.5, squash: float = 1.25, accept: float = 0.5,
                    reject: float = 0.15, anfis: Anfis | None = None, normalise: str | None = "minmax",
                    check: tuple | None = None, dt: float | None = None) -> tuple[SugenoNarx, Anfis | None]:
    """Fit a fuzzy NARX model: regressors, normalisation, subtractive clustering, ANFIS.

    Parameters
    ----------
    spec : NarxSpec
        Regressor definition.
    u, y : array_like or list of array_like
        Training input and output [signal units]; a list gives separate
        records (regressors never span two records).
    exog : mapping or list of mappings, optional
        Exogenous signals per record [their units].
    radii, squash, accept, reject :
        Subtractive clustering of the normalised [X y] (ch4.2 eqs 10-13).
    anfis : Anfis, optional
        Trainer; without it the clustering model (genfis2) is returned.
    normalise : {"minmax", "zscore", None}
        Scaling of regressors and output kept with the model.
    check : tuple (u, y[, exog]), optional
        Checking records for the ANFIS best-epoch choice (one-step error).
    dt : float, optional
        Sampling interval [s], stored with the model.

    Returns
    -------
    (SugenoNarx, Anfis or None)
        The model and the fitted trainer (for its error curves).
    """
    if not isinstance(spec, NarxSpec):
        raise PiezoTypeError(f"spec: expected a NarxSpec, got {type(spec).__name__}")
    if normalise is not None:
        require_choice("normalise", normalise, ("minmax", "zscore"))
    if dt is not None:
        dt = require_positive("dt", dt)
    X, t = _stack_regressors(spec, u, y, exog, "")
    if normalise is None:
        xn = Normaliser(scale_=np.ones(X.shape[1]), offset_=np.zeros(X.shape[1]))
        yn = Normaliser(scale_=np.ones(1), offset_=np.zeros(1))
    else:
        xn = Normaliser(normalise).fit(X)
        yn = Normaliser(normalise).fit(t)
    Xn, tn = xn.transform(X), yn.transform(t)
    names = spec.feature_names()
    fis = sugeno_from_subclust(Xn, tn, radii, squash, accept, reject, input_names=names)
    if anfis is not None:
        if not isinstance(anfis, Anfis):
            raise PiezoTypeError(f"anfis: expected an Anfis, got {type(anfis).__name__}")
        if check is not None:
            if not isinstance(check, (tuple, list)) or len(check) not in (2, 3):
                raise PiezoTypeError("check: expected a tuple (u, y) or (u, y, exog)")
            Xc, tc = _stack_regressors(spec, check[0], check[1], check[2] if len(check) == 3 else None, "check ")
            anfis.fit(Xn, tn, xn.transform(Xc), yn.transform(tc), init=fis)
        else:
            anfis.fit(Xn, tn, init=fis)
        fis = anfis.model_
    return SugenoNarx(spec, fis, xn, yn, dt), anfis
