"""Hysteresis operators fitted to input/output data, as the piezo literature models them.

Three operator families, each a weighted sum of a *basis* (the outputs of its
elementary operators) plus an offset, ``h[k] = offset + sum_i w_i phi_i[k]``:

* **Prandtl-Ishlinskii** (``"pi"``): play operators of thresholds ``r_i = i R / m``
  (``R`` the input's half range; ``r_0 = 0`` is the linear term), weights ``w_i >= 0``
  (a monotone model, the thesis's ch2 eq 2.6 family). Its play is the plant's
  :func:`~piezohybrid.plant.stages.play`, so it equals :func:`piezohybrid.plant.hysteresis.pi_run`.
* **generalised Prandtl-Ishlinskii** (``"gpi"``, Al Janaideh, Rakheja and Su): the
  same plays driven through asymmetric envelope functions, a loading one
  ``g_l(u)`` on the ascending branch and an unloading one ``g_r(u)`` on the
  descending branch (:func:`~piezohybrid.plant.stages.envelope_play`). Here each
  envelope is a cubic in the normalised input ``x = (u - centre) / span``:
  ``g(u) = u + span (c2 x^2 + c3 x^3)`` (the identity, hence classical PI, when
  ``c2 = c3 = 0``). The four envelope coefficients are fitted by nonlinear least
  squares around an inner non-negative least squares for the weights (variable
  projection).
* **discrete Preisach** (``"preisach"``, ch2 eq 2.8): relays on the triangular grid
  of :func:`~piezohybrid.plant.hysteresis.preisach_grid` over the input range
  (``n (n + 1) / 2`` relays of ``n`` levels), each the plant's
  :func:`~piezohybrid.plant.stages.relay`, and a reversible (linear) term, the input
  itself (the last basis element; it carries the loop's mean slope, so the relays'
  staircase only resolves the hysteretic part); weights ``>= 0`` by non-negative least squares.
* **Bouc-Wen** (``"boucwen"``, exponent 1): ``h`` follows the input increments of
  the normalised input, ``dh = dx - beta |dx| h - gamma dx |h|`` (explicit in the
  increment, so rate independent), and the basis is ``(x, h)``: the output is
  ``a x + b h + offset``. ``beta`` and ``gamma`` are fitted for the free-run
  (output-error) residual by ``scipy.optimize.least_squares``, ``a``, ``b`` and the
  offset by linear least squares inside it (variable projection).

Initial state (a record assumed to start from rest at its first input ``u0``):
plays relaxed at ``u0``, relays demagnetised about ``u0`` (+1 where
``alpha - u0 < u0 - beta``), Bouc-Wen ``h = 0``. A history of the input before
the record (``u_before``) can set the state instead: the state depends on past
inputs only.

Flat parameters (``Operator.params``, float64), read by :func:`operator_basis`::

    [0] code (1 GPI/PI, 2 Preisach, 3 Bouc-Wen)   [1] m, basis size   [2] offset
    [3 : 3+m] weights w_i
    GPI/PI:   [3+m :] centre, span, l2, l3, r2, r3, thresholds r_0..r_{m-1}
    Preisach: [3+m :] alpha_0..alpha_{m-2}, beta_0..beta_{m-2}   (m - 1 relays, then the linear term)
    Bouc-Wen: [3+m :] centre, span, beta, gamma          (m = 2)

State (float64, :func:`state_size`): play outputs (GPI/PI), relay values
(Preisach), or (x_prev, h) (Bouc-Wen).

Units: the input in its units (the ch4 data: V), weights and offset in output
units per basis unit; thresholds, centre and span in input units; the envelope
coefficients, beta and gamma are dimensionless (normalised input).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from piezohybrid.errors import PiezoValueError, require_choice, require_int, require_signal
from piezohybrid.ident.fitprogress import check_time_cap
from piezohybrid.ident.narx import NarxModel
from piezohybrid.plant.hysteresis import preisach_grid
from piezohybrid.plant.stages import envelope_play, relay

__all__ = ["OPERATORS", "OP_CODES", "Operator", "fit_operator", "operator_basis", "operator_run",
           "operator_columns", "operator_init", "state_size", "weights_through", "OperatorModel", "FORMS", "H_NAME",
           "fit_operator_model", "validate_operator_model"]

#: Operator names and their codes in the flat parameters.
OP_CODES = {"pi": 1.0, "gpi": 1.0, "preisach": 2.0, "boucwen": 3.0}
OPERATORS = tuple(OP_CODES)
#: Default basis size: plays of PI/GPI, levels of the Preisach grid (n (n+1)/2 relays).
DEFAULT_SIZE = {"pi": 20, "gpi": 20, "preisach": 20, "boucwen": 2}
MAX_SIZE = {"pi": 500, "gpi": 500, "preisach": 60, "boucwen": 2}
_H = 3  # header: code, m, offset

_OPTS = dict(cache=True, inline="always", _nrt=False, error_model="numpy")


# ---------------------------------------------------------------------------
# Compiled stages
# ---------------------------------------------------------------------------
@njit(**_OPTS)
def cubic_envelope(u, centre, span, c2, c3):
    """An envelope function ``u + span (c2 x^2 + c3 x^3)``, ``x = (u - centre) / span`` [input unit]."""
    x = (u - centre) / span
    return u + span * (c2 * x * x + c3 * x * x * x)


@njit(**_OPTS)
def bouc_wen_increment(h, dx, beta, gamma):
    """Bouc-Wen's internal variable after an input increment ``dx`` (exponent 1, dimensionless)."""
    return h + dx - beta * abs(dx) * h - gamma * dx * abs(h)


@njit(**_OPTS)
def operator_basis(p, state, u, phi):
    """One sample of the operator's elementary outputs into ``phi`` (length m); updates ``state``.

    ``p`` are the flat parameters (module docstring), ``u`` the input [input unit].
    """
    code = p[0]
    m = int(p[1])
    b = _H + m
    if code == 1.0:
        centre, span = p[b], p[b + 1]
        up = cubic_envelope(u, centre, span, p[b + 2], p[b + 3])
        down = cubic_envelope(u, centre, span, p[b + 4], p[b + 5])
        for i in range(m):
            z = envelope_play(up, down, p[b + 6 + i], state[i])
            state[i] = z
            phi[i] = z
    elif code == 2.0:
        nr = m - 1
        for i in range(nr):
            s = relay(u, p[b + i], p[b + nr + i], state[i])
            state[i] = s
            phi[i] = s
        phi[nr] = u
    else:
        x = (u - p[b]) / p[b + 1]
        h = bouc_wen_increment(state[1], x - state[0], p[b + 2], p[b + 3])
        state[0] = x
        state[1] = h
        phi[0] = x
        phi[1] = h


@njit(**_OPTS)
def operator_output(p, phi):
    """``offset + sum_i w_i phi_i`` [output unit]."""
    m = int(p[1])
    y = 0.0
    for i in range(m):
        y += p[_H + i] * phi[i]
    return y + p[2]


@njit(cache=True)
def operator_init(p, state, u0):
    """The rest state at input ``u0`` [input unit] into ``state`` (module docstring)."""
    code = p[0]
    m = int(p[1])
    b = _H + m
    if code == 1.0:
        for i in range(m):
            state[i] = u0
    elif code == 2.0:
        for i in range(m - 1):
            state[i] = 1.0 if p[b + i] - u0 < u0 - p[b + m - 1 + i] else -1.0
        state[m - 1] = u0
    else:
        state[0] = (u0 - p[b]) / p[b + 1]
        state[1] = 0.0


@njit(cache=True)
def operator_run(p, state, u, phi, out):
    """Free run of the operator over ``u`` into ``out`` [output unit], from ``state`` (updated)."""
    for k in range(u.shape[0]):
        operator_basis(p, state, u[k], phi)
        out[k] = operator_output(p, phi)


@njit(cache=True)
def operator_columns(p, state, u, cols):
    """The basis over ``u``: ``cols[k, i] = phi_i[k]`` (the fit's design matrix), from ``state`` (updated)."""
    phi = np.empty(cols.shape[1])
    for k in range(u.shape[0]):
        operator_basis(p, state, u[k], phi)
        cols[k, :] = phi


def state_size(p) -> int:
    """Length of the operator's state for the flat parameters ``p``."""
    return int(p[1])


# ---------------------------------------------------------------------------
# The operator object
# ---------------------------------------------------------------------------
class Operator:
    """A fitted hysteresis operator: its name and flat parameters (module docstring).

    Build one with :func:`fit_operator` or :meth:`from_dict`.
    """

    def __init__(self, kind: str, params) -> None:
        require_choice("operator", kind, OPERATORS)
        p = np.ascontiguousarray(params, dtype=np.float64)
        if p.ndim != 1 or p.size < _H + 1 or p[0] != OP_CODES[kind] or not np.all(np.isfinite(p)):
            raise PiezoValueError(f"operator.params: expected finite flat parameters of a {kind!r} operator "
                                  f"(code {OP_CODES[kind]}), got {p.size} values starting {p[:2].tolist()}")
        m = int(p[1])
        need = _H + m + {"pi": 6 + m, "gpi": 6 + m, "preisach": 2 * (m - 1), "boucwen": 4}[kind]
        if m < 1 + (kind == "preisach") or p.size != need:
            raise PiezoValueError(f"operator.params: expected {need} values for a {kind!r} operator of {m} "
                                  f"elements, got {p.size}")
        self.kind = kind
        self.params = p

    @property
    def n_basis(self) -> int:
        """Number of elementary operators (basis size)."""
        return int(self.params[1])

    @property
    def weights(self) -> np.ndarray:
        """Weights of the basis (copy) [output unit / basis unit]."""
        return self.params[_H:_H + self.n_basis].copy()

    @property
    def offset(self) -> float:
        """Output offset [output unit]."""
        return float(self.params[2])

    def _state(self, u: np.ndarray, u_before) -> np.ndarray:
        state = np.empty(state_size(self.params))
        if u_before is not None and np.size(u_before):
            ub = require_signal("u_before", u_before)
            operator_init(self.params, state, float(ub[0]))
            operator_run(self.params, state, ub, np.empty(self.n_basis), np.empty(ub.size))
        else:
            operator_init(self.params, state, float(u[0]))
        return state

    def run(self, u, u_before=None) -> np.ndarray:
        """Free-run output [output unit] for the input ``u`` [input unit] (compiled, :func:`operator_run`).

        ``u_before``: input samples before ``u`` that set the state (default: at rest at ``u[0]``).
        """
        u = require_signal("u", u)
        out = np.empty(u.size)
        operator_run(self.params, self._state(u, u_before), u, np.empty(self.n_basis), out)
        return out

    def columns(self, u, u_before=None) -> np.ndarray:
        """The basis over ``u``, shape (n, m) [basis units] (:func:`operator_columns`)."""
        u = require_signal("u", u)
        cols = np.empty((u.size, self.n_basis))
        operator_columns(self.params, self._state(u, u_before), u, cols)
        return cols

    def with_weights(self, weights, offset: float) -> "Operator":
        """A copy with other weights and offset."""
        p = self.params.copy()
        p[_H:_H + self.n_basis] = weights
        p[2] = offset
        return Operator(self.kind, p)

    def to_dict(self) -> dict:
        """JSON-safe description (the parameters go to the model file's NPZ as ``operator.params``)."""
        return {"kind": self.kind, "n_basis": self.n_basis}

    @classmethod
    def from_dict(cls, d: dict, params) -> "Operator":
        """Inverse of :meth:`to_dict` with the flat parameters ``params``."""
        if not isinstance(d, dict) or "kind" not in d:
            raise PiezoValueError(f"operator: expected an object with 'kind', got {d!r}")
        op = cls(d["kind"], params)
        if d.get("n_basis", op.n_basis) != op.n_basis:
            raise PiezoValueError(f"operator.n_basis: expected {op.n_basis} (the parameters'), got {d['n_basis']!r}")
        return op

    def __repr__(self) -> str:
        return f"Operator({self.kind!r}, n_basis={self.n_basis})"


# ---------------------------------------------------------------------------
# Fitting
# ---------------------------------------------------------------------------
def _solve_weights(A, y, nonneg: bool, mask=None):
    """Weights ``>= 0`` (or free) and a free offset for ``y ~ A w + c`` by (non-negative) least squares.

    ``mask`` (rows used) defaults to all. Returns (w, c, residual vector over all rows).
    """
    Am = A if mask is None else A[mask]
    ym = y if mask is None else y[mask]
    a_mean = Am.mean(axis=0)
    y_mean = float(ym.mean())
    Ac = Am - a_mean
    yc = ym - y_mean
    if nonneg:
        from scipy.optimize import nnls  # here, not at import: scipy.optimize is slow to import
        w, _ = nnls(Ac, yc, maxiter=50 * max(A.shape[1], 10))
    else:
        w = np.linalg.lstsq(Ac, yc, rcond=None)[0]
    c = y_mean - float(a_mean @ w)
    return w, c, A @ w + c - y


def _skeleton(kind: str, u: np.ndarray, size: int) -> np.ndarray:
    """Flat parameters with zero weights: thresholds, grid or normalisation from the input's range."""
    lo, hi = float(u.min()), float(u.max())
    if hi <= lo:
        raise PiezoValueError(f"u: expected a varying input to fit a hysteresis operator, got constant {lo!r}")
    centre, span = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if kind in ("pi", "gpi"):
        m = size
        r = span * np.arange(m) / m  # as plant.hysteresis.fit_prandtl_ishlinskii
        block = np.concatenate(([centre, span, 0.0, 0.0, 0.0, 0.0], r))
    elif kind == "preisach":
        pad = 1e-9 * span  # the extremes switch their relays
        alpha, beta = preisach_grid(lo - pad, hi + pad, size)
        m = alpha.size + 1
        block = np.concatenate((alpha, beta))
    else:
        m = 2
        block = np.array([centre, span, 0.5, 0.0])
    return np.concatenate(([OP_CODES[kind], float(m), 0.0], np.zeros(m), block))


def _weights_fit(op: Operator, u, y, mask=None, u_before=None):
    """Refit the weights and offset of ``op`` for ``y ~ basis w + c``; return (op, residual over all rows)."""
    w, c, res = _solve_weights(op.columns(u, u_before), y, op.kind != "boucwen", mask)
    return op.with_weights(w, c), res


def fit_operator(kind: str, u, y, size: int | None = None, *, mask=None, max_nfev: int = 60) -> Operator:
    """Fit an operator of family ``kind`` to a record, output ``y`` from input ``u``.

    Parameters
    ----------
    kind : {"pi", "gpi", "preisach", "boucwen"}
        Operator family (module docstring).
    u, y : array_like (n,)
        Input [input units] and output [output units]; the record starts at rest.
    size : int, optional
        Plays (PI, GPI) or Preisach levels (default :data:`DEFAULT_SIZE`); ignored by Bouc-Wen.
    mask : bool array (n,), optional
        Samples that enter the residual (default all; the operator still runs over every sample).
    max_nfev : int
        Residual evaluations of the nonlinear fit (GPI envelopes, Bouc-Wen beta and gamma).

    Returns
    -------
    Operator
        Fitted operator; its free run is :meth:`Operator.run`.
    """
    require_choice("operator", kind, OPERATORS)
    u = require_signal("u", u, min_length=4)
    y = require_signal("y", y, min_length=4)
    if y.size != u.size:
        raise PiezoValueError(f"y: expected {u.size} samples (the length of u), got {y.size}")
    size = DEFAULT_SIZE[kind] if size is None or kind == "boucwen" else require_int("operator_size", size, minimum=1)
    if size > MAX_SIZE[kind]:
        raise PiezoValueError(f"operator_size: expected at most {MAX_SIZE[kind]} for {kind!r}, got {size}")
    max_nfev = require_int("max_nfev", max_nfev, minimum=1)
    op = Operator(kind, _skeleton(kind, u, size))
    n_w = op.n_basis + 1
    if (u.size if mask is None else int(np.count_nonzero(mask))) < n_w + 2:
        raise PiezoValueError(f"u: expected at least {n_w + 2} fitted samples for {n_w} weights, got {u.size}")
    m = op.n_basis
    b = _H + m
    if kind in ("pi", "preisach"):
        return _weights_fit(op, u, y, mask=mask)[0]
    from scipy.optimize import least_squares

    def with_nl(q):
        p = op.params.copy()
        if kind == "gpi":
            p[b + 2:b + 6] = q
        else:
            p[b + 2:b + 4] = q
        return Operator(kind, p)

    def resid(q):
        check_time_cap()  # a capped fit (ident.fitprogress.fit_time_cap) stops between residuals
        r = _weights_fit(with_nl(q), u, y, mask=mask)[1]
        r = r if mask is None else r[mask]
        return r if np.all(np.isfinite(r)) else np.full(r.size, 1e6 * (1.0 + float(np.ptp(y))))

    if kind == "gpi":
        starts = [np.zeros(4)]
        bounds = (-np.full(4, 0.45), np.full(4, 0.45))  # the envelopes stay increasing on |x| <= 1
    else:
        starts = [np.array([bb, gg]) for bb in (0.2, 1.0, 4.0) for gg in (-0.5, 0.0, 0.5)]
        bounds = (np.array([0.0, -20.0]), np.array([40.0, 20.0]))
        # the few starts are ranked by their residual before one is refined
        scores = [float(resid(s) @ resid(s)) for s in starts]
        starts = [starts[int(np.argmin(scores))]]
    best = least_squares(resid, starts[0], bounds=bounds, max_nfev=max_nfev, x_scale=0.1, diff_step=1e-4)
    return _weights_fit(with_nl(best.x), u, y, mask=mask)[0]


def weights_through(op: Operator, u, y, linear, mask=None, u_before=None) -> Operator:
    """Refit ``op``'s weights for ``y ~ linear(h)`` where ``linear`` is an affine free-run map of h.

    ``linear(h)`` returns the free-run output of a linear dynamic block driven by ``h``
    (n,) [output units]; with ``L(h) = linear(h) - linear(0)`` linear in h, the output
    ``linear(0) + sum_i w_i L(phi_i) + c L(1)`` is linear in the weights and the offset,
    which are then fitted jointly with the block (the Hammerstein form's joint step).
    """
    u = require_signal("u", u)
    cols = op.columns(u, u_before)
    z = np.zeros(u.size)
    y0 = linear(z)
    A = np.empty((u.size, cols.shape[1] + 1))
    for i in range(cols.shape[1]):
        check_time_cap()  # one free run per basis column: a capped fit stops between them
        A[:, i] = linear(np.ascontiguousarray(cols[:, i])) - y0
    A[:, -1] = linear(np.ones(u.size)) - y0
    target = y - y0
    rows = slice(None) if mask is None else mask
    if not np.all(np.isfinite(A[rows])):
        return op
    nonneg = op.kind != "boucwen"
    Am, tm = A[rows], target[rows]
    if nonneg:
        from scipy.optimize import lsq_linear
        lb = np.concatenate((np.zeros(cols.shape[1]), [-np.inf]))
        sol = lsq_linear(Am, tm, bounds=(lb, np.full(lb.size, np.inf)), method="bvls", lsmr_tol="auto")
        w = sol.x
    else:
        w = np.linalg.lstsq(Am, tm, rcond=None)[0]
    if not np.all(np.isfinite(w)):
        return op
    return op.with_weights(w[:-1], float(w[-1]))


def rmse(e) -> float:
    """Root mean square of ``e``."""
    e = np.asarray(e, dtype=float)
    return float(math.sqrt(float(e @ e) / e.size))


# ---------------------------------------------------------------------------
# The model: an operator alone, in series with a linear block, or as a NARX regressor
# ---------------------------------------------------------------------------
#: Name of the operator's output among the NARX model's exogenous signals.
H_NAME = "h"
#: Forms of an operator model.
FORMS = ("alone", "hammerstein", "regressor")


class OperatorModel(NarxModel):
    """A hysteresis operator (``operator_``) whose output ``h`` is a regressor of a NARX model.

    ``form_`` is ``"alone"`` (y = h: the NARX map is the identity on h[k]),
    ``"hammerstein"`` (an ARX linear block on lags of h, u and y, fitted jointly
    with the operator's weights: rate-dependent Hammerstein form) or
    ``"regressor"`` (h appended to the regressors of any NARX map). The operator
    runs over the whole input first (compiled), then the NARX free run
    (compiled) reads h as an exogenous signal: no Python call per sample.
    Everything else (spec, map, normalisers, training metadata) is the NARX model's.
    """

    @classmethod
    def wrap(cls, narx, operator: Operator, form: str) -> "OperatorModel":
        """The operator model of a fitted NARX model whose spec has the exogenous signal ``h``."""
        require_choice("form", form, FORMS)
        if not isinstance(operator, Operator):
            raise PiezoValueError(f"operator: expected an Operator, got {type(operator).__name__}")
        if H_NAME not in narx.spec.exog_names:
            raise PiezoValueError(f"spec.exog: expected the operator output {H_NAME!r}, "
                                  f"got {list(narx.spec.exog_names)}")
        out = cls.__new__(cls)
        out.__dict__.update(narx.__dict__)
        out.operator_ = operator
        out.form_ = form
        return out

    def narx(self):
        """The inner NARX model (a plain NarxModel sharing the fitted map)."""
        plain = NarxModel.__new__(NarxModel)
        plain.__dict__.update({k: v for k, v in self.__dict__.items() if k not in ("operator_", "form_")})
        return plain

    def operator_exog(self, u, exog=None, u_before=None) -> dict:
        """The exogenous signals of the NARX model: the given ones and h, the operator's output over u."""
        out = {} if exog is None else dict(exog)
        if H_NAME in out:
            raise PiezoValueError(f"exog: expected no signal named {H_NAME!r} (the operator's output), got one")
        out[H_NAME] = self.operator_.run(u, u_before)
        return out

    def fit(self, u, y, exog=None, u_val=None, y_val=None, exog_val=None):
        """Refit the NARX map with the operator fixed (NarxModel.fit with h among the signals)."""
        ex = self.operator_exog(require_signal("u", u), exog)
        exv = None if u_val is None else self.operator_exog(require_signal("u_val", u_val), exog_val)
        NarxModel.fit(self, u, y, ex, u_val, y_val, exv)
        return self

    def predict(self, u, y=None, exog=None, steps_ahead=None, u_before=None):
        """NarxModel.predict with h computed from ``u`` (``u_before``: inputs before ``u`` that set
        the operator's state; default at rest at ``u[0]``)."""
        u = require_signal("u", u)
        return NarxModel.predict(self, u, y, self.operator_exog(u, exog, u_before), steps_ahead)

    def __repr__(self) -> str:
        return f"OperatorModel({self.operator_.kind!r}, form={self.form_!r}, kind={self.kind_!r})"


def _identity_arx():
    """The ARX map y = h[k] (weights 0 on u[k], 1 on h[k], no intercept): an operator alone."""
    from piezohybrid.ident.arx import ARX
    return ARX.from_dict({"model": "ARX", "format_version": 1,
                          "hyperparameters": {"ridge": 0.0, "fit_intercept": True},
                          "n_features_in": 2, "coef": [0.0, 1.0], "intercept": 0.0, "train_rmse": 0.0})


def fit_operator_model(u, y, *, operator: str, form: str = "alone", spec=None, estimator=None,
                       dt: float | None = None, size: int | None = None, refine: bool = False,
                       refine_iter: int = 30, joint_iter: int = 1) -> OperatorModel:
    """Fit an operator model (module docstring) to one record that starts at rest.

    Parameters
    ----------
    u, y : array_like (n,)
        Input [input units] and output [output units].
    operator : {"pi", "gpi", "preisach", "boucwen"}
        Operator family.
    form : {"alone", "hammerstein", "regressor"}
        ``"alone"``: y = h. ``"hammerstein"``: h through an ARX block on the lags of
        ``spec`` (h gets the input's lags and delay), two stages (operator for y, then
        the block by one-step least squares and output-error refinement) followed by
        ``joint_iter`` joint rounds (the operator's weights for the chain's free-run
        output through the block, :func:`weights_through`, then the block again).
        ``"regressor"``: h appended to the regressors of ``estimator``'s NARX map
        (two stages; ``refine`` as for any NARX model).
    spec : NarxSpec, optional
        Lags of the NARX part (forms other than "alone").
    estimator : ARX, SemiLinearANN or SugenoEstimator, optional
        The map of the "regressor" form (the "hammerstein" form is ARX).
    dt : float, optional
        Sampling interval [s].
    size : int, optional
        Plays or Preisach levels (:data:`DEFAULT_SIZE`).
    refine, refine_iter : bool, int
        Output-error refinement of the NARX map (:func:`~piezohybrid.ident.refine.refine_output_error`).
    joint_iter : int
        Joint rounds of the Hammerstein form.
    """
    from dataclasses import replace

    from piezohybrid.ident.arx import ARX
    from piezohybrid.ident.refine import refine_output_error
    from piezohybrid.ident.regressors import NarxSpec

    require_choice("form", form, FORMS)
    u = require_signal("u", u, min_length=4)
    y = require_signal("y", y, min_length=4)
    op = fit_operator(operator, u, y, size)
    training = {"operator": operator, "operator_form": form, "operator_size": op.n_basis,
                "operator_fit_rmse": rmse(op.run(u) - y)}
    if form == "alone":
        spec0 = NarxSpec(input_lags=0, output_lags=0, delay=0, exog=((H_NAME, 0, 0),))
        narx = NarxModel.from_fitted(spec0, _identity_arx(), dt=dt, normalise=None, training=training)
        return OperatorModel.wrap(narx, op, form)
    if spec is None:
        raise PiezoValueError(f"spec: expected a NarxSpec for the {form!r} form, got None")
    spec2 = replace(spec, exog=tuple(spec.exog) + ((H_NAME, spec.input_lags, spec.delay),))
    if form == "hammerstein":
        estimator = ARX()
    elif estimator is None:
        raise PiezoValueError("estimator: expected the NARX map of the 'regressor' form, got None")

    def fit_block(op):
        ex = {H_NAME: op.run(u)}
        narx = NarxModel(spec2, estimator, dt=dt).fit(u, y, ex)
        if refine or form == "hammerstein":
            narx = refine_output_error(narx, u, y, ex, max_iter=refine_iter).model
        return narx

    if form == "hammerstein":
        first = spec2.first_index
        op, narx = _joint_block(op, u, y, spec2, dt)
        for _ in range(joint_iter):
            narx = refine_output_error(narx, u, y, {H_NAME: op.run(u)}, max_iter=refine_iter).model

            def linear(hh, block=narx):
                return block.predict(u, y[:first], exog={H_NAME: hh})

            mask = np.zeros(u.size, dtype=bool)
            mask[first:] = True
            op = weights_through(op, u, y, linear, mask=mask)
    else:
        narx = fit_block(op)
    narx.training_.update(training)
    return OperatorModel.wrap(narx, op, form)


def _pole_filter(poles, d, x):
    """``x`` through ``A(1) q^-d / A(q)``, ``A(q) = prod (1 - p q^-1)``, started at rest at ``x[0]`` (columns)."""
    from scipy.signal import lfilter, lfilter_zi
    a = np.array([1.0])
    for p in poles:
        a = np.convolve(a, [1.0, -p])
    b = np.zeros(d + 1)
    b[d] = a.sum()
    zi = lfilter_zi(b, a)
    return lfilter(b, a, x, axis=0, zi=zi[:, None] * x[:1])[0]


def _joint_block(op: Operator, u, y, spec, dt):
    """The Hammerstein form's joint fit: real poles of the block ``A(1) q^-d / A(q)`` (output error,
    ``scipy.optimize.least_squares``) around the operator's weights for the filtered basis (inner least
    squares, non-negative for PI, GPI and Preisach). Returns the operator and the block as an ARX NARX model
    (weights on the spec's y lags and the first h lag, zero elsewhere)."""
    from scipy.optimize import least_squares

    from piezohybrid.ident.arx import ARX

    r_y, d = spec.output_lags, spec.delay
    cols = op.columns(u)
    nonneg = op.kind != "boucwen"

    def solve(theta):
        # the block has unit static gain and starts at rest, so the operator's offset passes it unchanged
        return _solve_weights(_pole_filter(np.tanh(theta), d, cols), y, nonneg)

    def resid(theta):
        check_time_cap()  # a capped fit (ident.fitprogress.fit_time_cap) stops between residuals
        r = solve(theta)[2]
        return r if np.all(np.isfinite(r)) else np.full(r.size, 1e6)

    if r_y == 0:
        w, c, _ = _solve_weights(cols[:, :-1], y, nonneg)
        poles = np.zeros(0)
    else:
        starts = [np.arctanh(np.full(r_y, p)) for p in (0.3, 0.9, 0.99)]
        best = min(starts, key=lambda t: float(resid(t) @ resid(t)))
        sol = least_squares(resid, best, max_nfev=40 * r_y, x_scale=1.0, diff_step=1e-6)
        w, c, _ = solve(sol.x)
        poles = np.tanh(sol.x)
    a = np.array([1.0])
    for p in poles:
        a = np.convolve(a, [1.0, -p])
    names = spec.feature_names()
    coef = np.zeros(len(names))
    for i in range(1, r_y + 1):
        coef[names.index(f"y[k-{i}]")] = -a[i]
    coef[names.index(f"{H_NAME}[k]" if d == 0 else f"{H_NAME}[k-{d}]")] = a.sum()
    est = ARX.from_dict({"model": "ARX", "format_version": 1, "hyperparameters": {"ridge": 0.0, "fit_intercept": True},
                         "n_features_in": len(names), "coef": coef.tolist(), "intercept": 0.0, "train_rmse": 0.0})
    return op.with_weights(w, c), NarxModel.from_fitted(spec, est, dt=dt, normalise=None, training={})


def validate_operator_model(model: OperatorModel, u, y, u_before=None) -> dict:
    """:func:`~piezohybrid.ident.validation.validate` of an operator model whose state is set by the
    inputs ``u_before`` that precede the record (the operator's state depends on past inputs only)."""
    from piezohybrid.ident.validation import prediction_metrics

    u = require_signal("u", u)
    y = require_signal("y", y)
    if y.size != u.size:
        raise PiezoValueError(f"y: expected {u.size} samples (the length of u), got {y.size}")
    first = model.first_index
    one = model.predict(u, y, steps_ahead=1, u_before=u_before)
    free = model.predict(u, y, u_before=u_before)
    return {"one_step": prediction_metrics(y, one, first), "free_run": prediction_metrics(y, free, first),
            "n_samples": int(u.size - first), "first_index": int(first)}
