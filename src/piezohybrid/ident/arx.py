"""Linear ARX model: the plain linear-in-parameters baseline on a regressor matrix.

The model is

    y_hat = c + sum_i w_i phi_i

for a regressor row ``phi`` (lagged inputs and outputs, built by the regressor module;
the thesis's NARX structure ch6 eq 22 with F linear). The weights minimise

    sum_k (y_k - c - X_k w)^2 + ridge * ||w||^2

(the intercept ``c`` is not penalised). With ``ridge = 0`` the solution is
``numpy.linalg.lstsq`` on ``[X, 1]`` (the minimum-norm solution if X is rank deficient);
with ``ridge > 0`` it solves the centred ridge normal equations. The ridge penalty acts on
the raw coefficients, so its effect depends on the units of the regressor columns.

Flat parameter layout for :func:`arx_eval` (``ARX.to_flat()``), float64:

    ====================  ===================================================
    index                 content
    ====================  ===================================================
    0                     model kind code, ``ARX_KIND`` = 1.0
    1                     n, number of regressors (as a float)
    2                     intercept c [unit of y]
    3 .. 3 + n - 1        weights w_0 .. w_{n-1} [unit of y / unit of phi_i]
    ====================  ===================================================
"""
from __future__ import annotations

import copy
import math

import numpy as np
from numba import njit

from piezohybrid.errors import (PiezoTypeError, PiezoValueError, require_all_finite, require_array, require_model_dict,
                                 require_positive)

__all__ = ["ARX", "ARX_KIND", "arx_eval", "arx_gradient", "arx_eval_rows", "arx_refinable"]

#: Code in ``params_flat[0]`` that marks an ARX flat parameter array.
ARX_KIND = 1.0
_FORMAT_VERSION = 1
_HEADER = 3


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def arx_eval(params_flat, phi):
    """One ARX output ``c + w . phi`` for one regressor row.

    Parameters
    ----------
    params_flat : numpy.ndarray
        Flat parameters in the module's layout (``ARX.to_flat()``).
    phi : numpy.ndarray
        Regressor row of length n [units of the regressors].

    Returns
    -------
    float
        Model output [unit of y]. No validation (hot-loop kernel).
    """
    n = int(params_flat[1])
    acc = params_flat[2]
    for i in range(n):
        acc += params_flat[_HEADER + i] * phi[i]
    return acc


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def arx_gradient(params_flat, phi, dfdphi, dfdq):
    """Value ``c + w . phi``, d f / d phi (= w) into ``dfdphi`` and d f / d theta into ``dfdq``.

    theta is the intercept then the weights (``params_flat[2:]``, :func:`arx_refinable`):
    d f / d c = 1, d f / d w_j = phi_j. No allocation.
    """
    n = int(params_flat[1])
    acc = params_flat[2]
    dfdq[0] = 1.0
    for j in range(n):
        w = params_flat[_HEADER + j]
        acc += w * phi[j]
        dfdphi[j] = w
        dfdq[1 + j] = phi[j]
    return acc


def arx_refinable(params_flat: np.ndarray) -> np.ndarray:
    """Indices into the flat layout of the parameters :func:`arx_gradient` differentiates (c, then w)."""
    return np.arange(2, params_flat.size)


@njit(cache=True)
def arx_eval_rows(params_flat, X, out):
    """Apply :func:`arx_eval` to every row of ``X`` (n_samples, n) into ``out``."""
    for k in range(X.shape[0]):
        out[k] = arx_eval(params_flat, X[k])
    return out


def check_matrix(name: str, X, n_features: int | None = None) -> np.ndarray:
    """Return ``X`` as a finite 2-D C-contiguous float64 array (shared by the estimators).

    Parameters
    ----------
    name : str
        Argument name used in errors.
    X : array_like
        Matrix (n_samples, n_features) [units of the regressors].
    n_features : int, optional
        Required column count (the count seen at fit).
    """
    A = require_array(name, X, 2, shape_hint=" (n_samples, n_features)")
    if A.shape[0] == 0 or A.shape[1] == 0:
        raise PiezoValueError(f"{name}: expected at least one sample and one feature, got shape {A.shape}")
    if n_features is not None and A.shape[1] != n_features:
        raise PiezoValueError(
            f"{name}: expected {n_features} features (as at fit), got {A.shape[1]}"
        )
    return np.ascontiguousarray(require_all_finite(name, A))


def check_target(name: str, y, n_samples: int) -> np.ndarray:
    """Return ``y`` as a finite 1-D float64 array of ``n_samples`` values [unit of y]."""
    if np.ndim(y) == 2 and np.shape(y)[1] == 1:  # a column vector is accepted
        y = np.asarray(y)[:, 0]
    v = require_array(name, y, 1)
    if v.size != n_samples:
        raise PiezoValueError(f"{name}: expected {n_samples} values (one per row of X), got {v.size}")
    return np.ascontiguousarray(require_all_finite(name, v))


def _ridge_solve(X: np.ndarray, y: np.ndarray, ridge: float, fit_intercept: bool):
    if fit_intercept:
        x_mean = X.mean(axis=0)
        y_mean = float(y.mean())
        Xc, yc = X - x_mean, y - y_mean
    else:
        x_mean = np.zeros(X.shape[1])
        y_mean = 0.0
        Xc, yc = X, y
    if ridge == 0.0:
        w = np.linalg.lstsq(Xc, yc, rcond=None)[0]
    else:
        A = Xc.T @ Xc + ridge * np.eye(X.shape[1])
        w = np.linalg.solve(A, Xc.T @ yc)
    c = y_mean - float(x_mean @ w) if fit_intercept else 0.0
    return w, c


class ARX:
    """Linear ARX model ``y = c + w . phi`` fitted by (ridge) least squares.

    Parameters
    ----------
    ridge : float
        Ridge penalty on the weights, >= 0 [unit of y^2 / unit of phi^2]; 0 is ordinary
        least squares.
    fit_intercept : bool
        Fit the constant c (else c = 0).

    Attributes
    ----------
    coef_ : numpy.ndarray
        Weights w, one per regressor column [unit of y / unit of phi_i].
    intercept_ : float
        Constant c [unit of y].
    n_features_in_ : int
        Number of regressor columns seen at fit.
    train_rmse_ : float
        Root-mean-square one-step error on the training data [unit of y].
    """

    def __init__(self, ridge: float = 0.0, fit_intercept: bool = True):
        self.ridge = ridge
        self.fit_intercept = fit_intercept

    def _check_hyper(self) -> tuple[float, bool]:
        ridge = require_positive("ridge", self.ridge, allow_zero=True)
        if not isinstance(self.fit_intercept, (bool, np.bool_)):
            raise PiezoTypeError(f"fit_intercept: expected a bool, got {self.fit_intercept!r}")
        return ridge, bool(self.fit_intercept)

    def fit(self, X, y) -> "ARX":
        """Fit the weights to regressor matrix X (n_samples, n_features) and target y.

        Parameters
        ----------
        X : array_like
            Regressors [their own units].
        y : array_like
            Target, one value per row of X [unit of y].
        """
        ridge, fit_intercept = self._check_hyper()
        X = check_matrix("X", X)
        y = check_target("y", y, X.shape[0])
        w, c = _ridge_solve(X, y, ridge, fit_intercept)
        self.coef_ = w
        self.intercept_ = float(c)
        self.n_features_in_ = X.shape[1]
        resid = X @ w + c - y
        self.train_rmse_ = float(math.sqrt(float(resid @ resid) / resid.size))
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "coef_"):
            raise PiezoValueError("ARX: expected a fitted model (call fit or from_dict first), got an unfitted one")

    def predict(self, X) -> np.ndarray:
        """One output per row of X [unit of y] (one-step prediction on given regressors)."""
        self._check_fitted()
        X = check_matrix("X", X, self.n_features_in_)
        return X @ self.coef_ + self.intercept_

    def to_flat(self) -> np.ndarray:
        """Flat float64 parameters for :func:`arx_eval` (layout in the module docstring)."""
        self._check_fitted()
        n = self.n_features_in_
        p = np.empty(_HEADER + n)
        p[0] = ARX_KIND
        p[1] = float(n)
        p[2] = self.intercept_
        p[_HEADER:] = self.coef_
        return p

    def refinable_indices(self) -> np.ndarray:
        """Indices into :meth:`to_flat` of the intercept and the weights (:func:`arx_gradient`'s ``dfdq``)."""
        return arx_refinable(self.to_flat())

    def with_flat(self, flat) -> "ARX":
        """A fitted copy with the intercept and weights of the flat parameters ``flat`` (same layout)."""
        self._check_fitted()
        out = copy.deepcopy(self)
        out.intercept_ = float(flat[2])
        out.coef_ = np.array(flat[_HEADER:_HEADER + self.n_features_in_], dtype=np.float64)
        return out

    def to_dict(self) -> dict:
        """JSON-safe description: hyperparameters and fitted values (no arrays, no NaN)."""
        self._check_fitted()
        ridge, fit_intercept = self._check_hyper()
        return {
            "model": "ARX",
            "format_version": _FORMAT_VERSION,
            "hyperparameters": {"ridge": ridge, "fit_intercept": fit_intercept},
            "n_features_in": int(self.n_features_in_),
            "coef": [float(v) for v in self.coef_],
            "intercept": float(self.intercept_),
            "train_rmse": float(self.train_rmse_),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "ARX":
        """Rebuild a fitted model from :meth:`to_dict` output."""
        require_model_dict(d, "ARX", _FORMAT_VERSION)
        try:
            hyper = d["hyperparameters"]
            model = cls(ridge=hyper["ridge"], fit_intercept=hyper["fit_intercept"])
            n = int(d["n_features_in"])
            coef = np.asarray(d["coef"], dtype=np.float64)
            intercept = float(d["intercept"])
            train_rmse = float(d.get("train_rmse", math.nan))
        except (KeyError, TypeError, ValueError) as exc:
            raise PiezoValueError(f"d: expected a complete ARX description, got an error reading it: {exc!r}") from None
        if coef.shape != (n,) or not np.all(np.isfinite(coef)) or not math.isfinite(intercept):
            raise PiezoValueError(
                f"d['coef']: expected {n} finite weights and a finite intercept, got shape {coef.shape}"
            )
        model._check_hyper()
        model.coef_ = coef
        model.intercept_ = intercept
        model.n_features_in_ = n
        model.train_rmse_ = train_rmse
        return model
