"""First-order Sugeno fuzzy models built from subtractive clusters (as genfis2).

Thesis ch4.2 eqs 6-9: rule r has one Gaussian membership function per input,

    mu_rj(x_j) = exp(-(x_j - c_rj)^2 / (2 sigma_rj^2)),

its firing strength is the product (AND) w_r = prod_j mu_rj(x_j), its output is
linear, f_r = a_r . x + b_r (eq 8), and the model output is the weighted
average y = sum_r w_r f_r / sum_r w_r (eq 9). :func:`sugeno_from_subclust`
builds one rule per cluster of the joint input-output data (the input part of
each centre, the input sigmas of :func:`~piezohybrid.ident.subclust.subclust`)
and fits all consequents at once by least squares, as MATLAB's genfis2 did.

Evaluation subtracts the largest log firing strength before exponentiating, so
the normalised weights w_r / sum w are exact where every w_r would underflow
(far outside the data the nearest rule takes over; MATLAB instead returns the
middle of the output range with a warning).

Flat parameter layout (``SugenoFIS.to_array()``, used by :func:`sugeno_eval`),
with n inputs and R rules::

    [0]                               n_inputs
    [1]                               n_rules
    [2 : 2+R*n]                       centres c[r, j], rule-major (row r = rule r)
    [2+R*n : 2+2*R*n]                 sigmas sigma[r, j], rule-major
    [2+2*R*n : 2+2*R*n+R*(n+1)]       consequents [a_r1 .. a_rn, b_r] per rule

:func:`sugeno_eval` is the compiled evaluation the NARX step runs
(:mod:`piezohybrid.ident.kernel`, map code 3 with the layout behind the code),
:func:`sugeno_gradient` its derivatives for output-error refinement; the batch
kernels below evaluate many rows at once for fitting. The estimator that fits
a FIS to NARX regressors (clustering, then optionally ANFIS) is
:class:`piezohybrid.ident.anfis.SugenoEstimator`.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np
import scipy.linalg
from numba import njit, prange

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import (PiezoTypeError, PiezoValueError, require_all_finite, require_array, require_finite,
                                 require_int, require_signal)
from piezohybrid.ident.subclust import subclust

__all__ = [
    "SugenoFIS",
    "sugeno_from_subclust",
    "sugeno_eval",
    "sugeno_gradient",
    "normalised_weights",
    "consequent_design",
]

_SCHEMA = 1


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def sugeno_offsets(params):
    """Sizes and offsets of the flat FIS layout: (n, R, centres, sigmas, consequents)."""
    n = int(params[0])
    nr = int(params[1])
    return n, nr, 2, 2 + nr * n, 2 + 2 * nr * n


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def sugeno_eval(params, phi):
    """Output of the FIS with flat ``params`` at the input vector ``phi`` (ch4.2 eq 9).

    Parameters
    ----------
    params : float64[:]
        Flat layout of the module docstring.
    phi : float64[:]
        Input vector of length n_inputs [model input units].

    Returns
    -------
    float
        sum_r w_r f_r / sum_r w_r [model output units]. No allocation.
    """
    n, nr, oc, os_, oq = sugeno_offsets(params)
    zmax = -np.inf
    tot = 0.0
    num = 0.0
    for r in range(nr):
        z = 0.0
        f = params[oq + r * (n + 1) + n]
        for j in range(n):
            x = phi[j]
            t = (x - params[oc + r * n + j]) / params[os_ + r * n + j]
            z -= 0.5 * t * t
            f += params[oq + r * (n + 1) + j] * x
        if z > zmax:
            s = math.exp(zmax - z)
            tot = tot * s + 1.0
            num = num * s + f
            zmax = z
        else:
            w = math.exp(z - zmax)
            tot += w
            num += w * f
    return num / tot


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def sugeno_gradient(params, phi, dfdphi, dfdq):
    """Value of the FIS at ``phi`` (ch4.2 eq 9), d f / d phi into ``dfdphi``, d f / d theta into ``dfdq``.

    theta are the consequents rule by rule, each [q_r1 .. q_rn, q_r0]
    (:meth:`~piezohybrid.ident.anfis.SugenoEstimator.refinable_indices`). With normalised firing strengths wb_r
    and rule outputs f_r: d f / d phi_j = sum_r wb_r (q_rj + a_rj (f_r - f)),
    a_rj = -(phi_j - c_rj) / s_rj^2, and d f / d q_rj = wb_r phi_j (wb_r for the
    constant). ``params`` is the flat layout of the module docstring; ``dfdq``
    (length R (n+1)) doubles as scratch. No allocation.
    """
    n, nr, oc, os_, oq = sugeno_offsets(params)
    zmax = -np.inf
    for r in range(nr):
        z = 0.0
        for j in range(n):
            t = (phi[j] - params[oc + r * n + j]) / params[os_ + r * n + j]
            z -= 0.5 * t * t
        dfdq[r * (n + 1)] = z  # scratch: the log firing strength
        if z > zmax:
            zmax = z
    tot = 0.0
    for r in range(nr):
        w = math.exp(dfdq[r * (n + 1)] - zmax)
        dfdq[r * (n + 1)] = w
        tot += w
    fbar = 0.0
    for r in range(nr):
        wb = dfdq[r * (n + 1)] / tot
        fr = params[oq + r * (n + 1) + n]
        for j in range(n):
            fr += params[oq + r * (n + 1) + j] * phi[j]
        fbar += wb * fr
        dfdq[r * (n + 1)] = wb
        dfdq[r * (n + 1) + n] = fr  # scratch: the rule output
    for j in range(n):
        dfdphi[j] = 0.0
    for r in range(nr):
        wb = dfdq[r * (n + 1)]
        fr = dfdq[r * (n + 1) + n]
        for j in range(n):
            sg = params[os_ + r * n + j]
            a = -(phi[j] - params[oc + r * n + j]) / (sg * sg)
            dfdphi[j] += wb * (params[oq + r * (n + 1) + j] + a * (fr - fbar))
        for j in range(n):
            dfdq[r * (n + 1) + j] = wb * phi[j]
        dfdq[r * (n + 1) + n] = wb
    return fbar


@njit(cache=True, parallel=True)
def _weights_kernel(C, S, X, W):
    N, n = X.shape
    R = C.shape[0]
    for i in prange(N):
        zmax = -np.inf
        for r in range(R):
            z = 0.0
            for j in range(n):
                t = (X[i, j] - C[r, j]) / S[r, j]
                z -= 0.5 * t * t
            W[i, r] = z
            if z > zmax:
                zmax = z
        tot = 0.0
        for r in range(R):
            w = math.exp(W[i, r] - zmax)
            W[i, r] = w
            tot += w
        for r in range(R):
            W[i, r] /= tot


@njit(cache=True, parallel=True)
def _predict_kernel(W, Q, X, out):
    N, n = X.shape
    R = W.shape[1]
    for i in prange(N):
        acc = 0.0
        for r in range(R):
            f = Q[r, n]
            for j in range(n):
                f += Q[r, j] * X[i, j]
            acc += W[i, r] * f
        out[i] = acc


def normalised_weights(centres: np.ndarray, sigmas: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Normalised firing strengths w_r / sum w (N, R) of Gaussian product rules [dimensionless].

    ``centres`` and ``sigmas`` are (R, n) [input units], ``X`` is (N, n).
    """
    W = np.empty((X.shape[0], centres.shape[0]))
    _weights_kernel(np.ascontiguousarray(centres), np.ascontiguousarray(sigmas), np.ascontiguousarray(X), W)
    return W


def consequent_design(W: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Least-squares design matrix A (N, R (n+1)) with y = A theta.

    Column ``r (n+1) + j`` is wbar_r x_j and column ``r (n+1) + n`` is wbar_r,
    so theta reshaped to (R, n+1) holds the consequents [a_r, b_r].
    """
    N, R = W.shape
    Xt = np.concatenate((X, np.ones((N, 1))), axis=1)
    return (W[:, :, None] * Xt[:, None, :]).reshape(N, R * (X.shape[1] + 1))


_NORMAL_EQ_MIN_RATIO = 1e-5  # min/max diagonal of the Cholesky factor for the fast path


def check_rcond(rcond) -> float | None:
    """Validate a singular-value cutoff: None, or a number in (0, 1) [relative to the largest]."""
    if rcond is None:
        return None
    r = require_finite("rcond", rcond)
    if not 0.0 < r < 1.0:
        raise PiezoValueError(f"rcond: expected None or a number in (0, 1), got {rcond!r}")
    return r


def _solve_lstsq(A: np.ndarray, y: np.ndarray, rcond: float | None = None) -> np.ndarray:
    """Least-squares solution of A theta = y.

    Fast path: normal equations on unit-norm columns, solved by Cholesky
    (about 5-10x faster than an SVD for tall design matrices). If the
    factorisation fails or the factor's diagonal spread shows a condition
    number of A above about 1e5, the minimum-norm SVD solution (LAPACK gelsd)
    is returned instead, so ill-conditioned designs lose no accuracy.

    ``rcond`` (None or in (0, 1)) truncates the SVD of the column-normalised
    design: directions whose singular value is below ``rcond`` times the
    largest are dropped (truncated-SVD regularisation). With first-order
    consequents on lagged inputs the columns are nearly collinear (u[k-1],
    u[k-2], u[k-3] of a constant-rate ramp differ by a constant), and the
    exact solution puts large opposite coefficients on those directions, which
    one-step data do not determine but a free run amplifies. None keeps every
    direction above machine precision (plain least squares).
    """
    norms = np.sqrt(np.einsum("ij,ij->j", A, A))
    if np.all(norms > 0):
        As = A / norms
        G = As.T @ As
        try:
            L = np.linalg.cholesky(G)
        except np.linalg.LinAlgError:
            L = None
        if L is not None:
            d = np.abs(np.diag(L))
            # diag(L) bounds the singular values from both sides only loosely: with a cutoff, take the fast path
            # only when even the squared spread is far above it
            floor = _NORMAL_EQ_MIN_RATIO if rcond is None else max(_NORMAL_EQ_MIN_RATIO, math.sqrt(rcond))
            if d.min() > floor * d.max():
                z = scipy.linalg.solve_triangular(L, As.T @ y, lower=True, check_finite=False)
                return scipy.linalg.solve_triangular(L.T, z, lower=False, check_finite=False) / norms
    if rcond is None:
        theta, *_ = scipy.linalg.lstsq(A, y, lapack_driver="gelsd", check_finite=False)
        return theta
    safe = np.where(norms > 0, norms, 1.0)
    theta, *_ = scipy.linalg.lstsq(A / safe, y, cond=rcond, lapack_driver="gelsd", check_finite=False)
    return theta / safe


# ---------------------------------------------------------------------------
# The FIS
# ---------------------------------------------------------------------------
class SugenoFIS:
    """First-order Sugeno FIS with Gaussian MFs and product AND (ch4.2 eqs 6-9).

    Parameters
    ----------
    centres : array_like (R, n)
        Membership-function centres c_rj [input units].
    sigmas : array_like (R, n) or (n,)
        Widths sigma_rj > 0 [input units]; a vector is shared by all rules
        (as subclust returns it).
    consequents : array_like (R, n+1), optional
        Rows [a_r1 .. a_rn, b_r] [output units per input unit, output units];
        zeros if omitted (fit them with :meth:`fit_consequents`).
    input_names : sequence of str, optional
        Names of the inputs (default x1..xn), e.g. ``NarxSpec.feature_names()``.
    output_name : str
        Name of the output.
    """

    def __init__(self, centres, sigmas, consequents=None, input_names: Sequence[str] | None = None,
                 output_name: str = "y") -> None:
        C = _finite_matrix("centres", centres)
        R, n = C.shape
        if R < 1 or n < 1:
            raise PiezoValueError(f"centres: expected at least 1 rule and 1 input, got shape {C.shape}")
        S = np.asarray(sigmas, dtype=np.float64)
        if S.ndim == 1 and S.size == n:
            S = np.broadcast_to(S, (R, n))
        if S.shape != (R, n):
            raise PiezoValueError(f"sigmas: expected shape ({R}, {n}) or ({n},), got {np.shape(sigmas)}")
        S = _finite_matrix("sigmas", S)
        if np.any(S <= 0):
            i, j = np.argwhere(S <= 0)[0]
            raise PiezoValueError(f"sigmas: expected values > 0 [input units], got {S[i, j]!r} at rule {i}, input {j}")
        Q = np.zeros((R, n + 1)) if consequents is None else _finite_matrix("consequents", consequents)
        if Q.shape != (R, n + 1):
            raise PiezoValueError(f"consequents: expected shape ({R}, {n + 1}), got {Q.shape}")
        names = [f"x{j + 1}" for j in range(n)] if input_names is None else [str(s) for s in input_names]
        if len(names) != n:
            raise PiezoValueError(f"input_names: expected {n} names, got {len(names)}")
        self.centres = np.ascontiguousarray(C.copy())
        self.sigmas = np.ascontiguousarray(S.copy())
        self.consequents = np.ascontiguousarray(Q.copy())
        self.input_names = names
        self.output_name = str(output_name)

    # -- shape ---------------------------------------------------------------
    @property
    def n_inputs(self) -> int:
        """Number of inputs n."""
        return self.centres.shape[1]

    @property
    def n_rules(self) -> int:
        """Number of rules R."""
        return self.centres.shape[0]

    def copy(self) -> "SugenoFIS":
        """Independent copy."""
        return SugenoFIS(self.centres, self.sigmas, self.consequents, self.input_names, self.output_name)

    # -- evaluation ------------------------------------------------------------
    def _inputs(self, X) -> np.ndarray:
        A = _finite_matrix("X", X)
        if A.shape[1] != self.n_inputs:
            raise PiezoValueError(f"X: expected {self.n_inputs} columns (inputs), got {A.shape[1]}")
        return np.ascontiguousarray(A)

    def weights(self, X) -> np.ndarray:
        """Normalised firing strengths (N, R) at the rows of X [dimensionless]."""
        return normalised_weights(self.centres, self.sigmas, self._inputs(X))

    def predict(self, X) -> np.ndarray:
        """Model output at each row of X (N, n) [output units]."""
        A = self._inputs(X)
        out = np.empty(A.shape[0])
        _predict_kernel(normalised_weights(self.centres, self.sigmas, A), self.consequents, A, out)
        return out

    @shared_params
    def fit_consequents(self, X, y, rcond: float | None = None) -> "SugenoFIS":
        """Fit all consequents at once by linear least squares, premises fixed.

        Parameters
        ----------
        {X, y}

        Returns
        -------
        SugenoFIS
            self, with ``consequents`` replaced by the minimum-norm solution of
            ``min ||A theta - y||`` (:func:`consequent_design`).
        """
        A = self._inputs(X)
        t = require_signal("y", y)
        if t.size != A.shape[0]:
            raise PiezoValueError(f"y: expected {A.shape[0]} samples (the rows of X), got {t.size}")
        D = consequent_design(normalised_weights(self.centres, self.sigmas, A), A)
        self.consequents = np.ascontiguousarray(
            _solve_lstsq(D, t, check_rcond(rcond)).reshape(self.n_rules, self.n_inputs + 1))
        return self

    # -- flat form ---------------------------------------------------------------
    def to_array(self) -> np.ndarray:
        """Flat parameters for :func:`sugeno_eval` (layout in the module docstring)."""
        return np.concatenate(([float(self.n_inputs), float(self.n_rules)], self.centres.ravel(),
                               self.sigmas.ravel(), self.consequents.ravel()))

    @classmethod
    def from_array(cls, params, input_names=None, output_name: str = "y") -> "SugenoFIS":
        """Inverse of :meth:`to_array`."""
        p = np.asarray(params, dtype=np.float64)
        if p.ndim != 1 or p.size < 2:
            raise PiezoValueError(f"params: expected a flat array with a header [n, R], got shape {p.shape}")
        n, R = int(p[0]), int(p[1])
        if n < 1 or R < 1 or p.size != 2 + 2 * R * n + R * (n + 1):
            raise PiezoValueError(
                f"params: expected {2 + 2 * R * n + R * (n + 1)} values for n={n}, R={R}, got {p.size}")
        C = p[2:2 + R * n].reshape(R, n)
        S = p[2 + R * n:2 + 2 * R * n].reshape(R, n)
        Q = p[2 + 2 * R * n:].reshape(R, n + 1)
        return cls(C, S, Q, input_names, output_name)

    # -- inspection ------------------------------------------------------------------
    def fuzzy_sets_per_input(self, tol: float = 1e-6) -> dict[str, int]:
        """Number of distinct membership functions on each input (ch4.2 Table 2).

        Two membership functions of one input are the same fuzzy set when
        their centres and their sigmas both differ by at most ``tol`` times
        the larger of the two sigmas; merging is transitive.

        Parameters
        ----------
        tol : float
            Merge tolerance [fraction of the MF width, >= 0].

        Returns
        -------
        dict
            input name -> number of distinct fuzzy sets, in input order.
        """
        t = require_finite("tol", tol)
        if t < 0:
            raise PiezoValueError(f"tol: expected a value >= 0 [fraction of sigma], got {t!r}")
        out = {}
        for j, name in enumerate(self.input_names):
            out[name] = _count_distinct(self.centres[:, j], self.sigmas[:, j], t)
        return out

    def rules(self, digits: int = 4) -> list[str]:
        """Readable rules: ``IF x1 is G(c, s) AND ... THEN y = a1*x1 + ... + b``."""
        digits = require_int("digits", digits, minimum=1)
        g = f".{digits}g"
        lines = []
        for r in range(self.n_rules):
            ants = " AND ".join(
                f"{nm} is G(c={self.centres[r, j]:{g}}, s={self.sigmas[r, j]:{g}})"
                for j, nm in enumerate(self.input_names))
            terms = " + ".join(f"{self.consequents[r, j]:{g}}*{nm}" for j, nm in enumerate(self.input_names))
            lines.append(f"rule {r + 1}: IF {ants} THEN {self.output_name} = {terms} + "
                         f"{self.consequents[r, -1]:{g}}")
        return lines

    # -- files ---------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-safe description (arrays as nested lists)."""
        return {
            "kind": "sugeno1",
            "schema": _SCHEMA,
            "input_names": list(self.input_names),
            "output_name": self.output_name,
            "centres": self.centres.tolist(),
            "sigmas": self.sigmas.tolist(),
            "consequents": self.consequents.tolist(),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> "SugenoFIS":
        """Inverse of :meth:`to_dict`; raises on a wrong kind, schema or shape."""
        if not isinstance(data, Mapping):
            raise PiezoTypeError(f"SugenoFIS: expected a mapping, got {type(data).__name__}")
        if data.get("kind") != "sugeno1":
            raise PiezoValueError(f"SugenoFIS.kind: expected 'sugeno1', got {data.get('kind')!r}")
        if data.get("schema") != _SCHEMA:
            raise PiezoValueError(f"SugenoFIS.schema: expected {_SCHEMA}, got {data.get('schema')!r}")
        try:
            return cls(data["centres"], data["sigmas"], data["consequents"], data.get("input_names"),
                       data.get("output_name", "y"))
        except KeyError as exc:
            raise PiezoValueError(f"SugenoFIS: missing field {exc.args[0]!r}") from None

    def __repr__(self) -> str:
        return f"SugenoFIS(n_inputs={self.n_inputs}, n_rules={self.n_rules})"


def _count_distinct(c: np.ndarray, s: np.ndarray, tol: float) -> int:
    R = c.size
    parent = list(range(R))

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a in range(R):
        for b in range(a + 1, R):
            lim = tol * max(s[a], s[b])
            if abs(c[a] - c[b]) <= lim and abs(s[a] - s[b]) <= lim:
                parent[find(a)] = find(b)
    return len({find(a) for a in range(R)})


def _finite_matrix(name, X) -> np.ndarray:
    return require_all_finite(name, require_array(name, X, 2))


@shared_params
def sugeno_from_subclust(X, y, radii=0.5, squash: float = 1.25, accept: float = 0.5, reject: float = 0.15,
                         x_bounds=None, input_names: Sequence[str] | None = None,
                         output_name: str = "y", rcond: float | None = None) -> SugenoFIS:
    """Initial FIS from subtractive clustering of the joint data [X y] (genfis2).

    Parameters
    ----------
    {X, y}
    radii : float or array_like (n+1,)
        Range of influence per dimension of [X y] [fraction of the hyperbox side].
    squash, accept, reject : float
        As :func:`~piezohybrid.ident.subclust.subclust` [dimensionless].
    x_bounds : array_like (2, n+1), optional
        Hyperbox bounds of [X y] [data units].
    input_names, output_name : optional
        Names for inspection.
    rcond : float, optional
        Singular-value cutoff of the consequent least squares [relative, in (0, 1)]
        (see :func:`_solve_lstsq`); None is plain least squares.

    Returns
    -------
    SugenoFIS
        One rule per cluster: centres and sigmas from the input part of the
        clusters, consequents by least squares over all rules.
    """
    A = _finite_matrix("X", X)
    t = require_signal("y", y)
    if t.size != A.shape[0]:
        raise PiezoValueError(f"y: expected {A.shape[0]} samples (the rows of X), got {t.size}")
    from .fitprogress import fit_bar
    with fit_bar(2, "fuzzy fit") as bar:  # silent unless the command line asked for progress
        bar.start(f"subtractive clustering of {A.shape[0]} points")
        centres, sigmas = subclust(np.column_stack((A, t)), radii, x_bounds, squash, accept, reject)
        bar.step(f"{centres.shape[0]} clusters")
        n = A.shape[1]
        fis = SugenoFIS(centres[:, :n], sigmas[:n], None, input_names, output_name)
        fis = fis.fit_consequents(A, t, rcond)
        bar.step(f"consequents of {centres.shape[0]} rules")
    return fis
