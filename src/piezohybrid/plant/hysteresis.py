"""Rate-independent hysteresis operators of the digital twin.

Four operators, each as numba kernels on flat float64 arrays (no allocation
per call) plus a thin validating class:

* the play (backlash) and stop (elastic-plastic) operators,
* the Prandtl-Ishlinskii (PI) model in play form,
  ``y = w0*u + sum_i w_i * play_{r_i}[u] + offset``, with its exact inverse
  and a non-negative least-squares identification,
* the Maxwell-slip model (elasto-slide elements in parallel, Goldfarb and
  Celanovic 1997; the "Maxwell resistive capacitor" of ch2 eqs 2.3-2.5) that
  gives the twin's hysteresis voltage ``v_h = H(q)`` on the charge ``q``,
* the discrete Preisach model (ch2 eq 2.8, Figs 2.8-2.9): weighted relays on
  a triangular grid ``alpha >= beta``.

All operators are rate independent: the output path depends on the input
path only, never on how fast it is traversed.

Units: the operators are generic. The PI and Preisach models map an input in
"input units" (for the twin: volts [V]) to an output in "output units"
(metres [m]); the Maxwell-slip model maps charge [C] to voltage [V].

Relation between the Maxwell-slip and PI models
-----------------------------------------------
An elasto-slide element with stiffness ``k`` [V/C] and breakaway voltage
``f`` [V] has its slider at ``s = play_{f/k}[q]`` and its voltage
``k*(q - s) = k * stop_{f/k}[q]``. Hence a Maxwell-slip model is exactly a
stop-type PI model with thresholds ``r_i = f_i/k_i`` and weights ``k_i``, and
equally a play-type PI model with ``w0 = sum_i k_i`` and weights ``-k_i``
(see :meth:`MaxwellSlip.from_pi_equivalent` and
:meth:`MaxwellSlip.to_prandtl_ishlinskii`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
from numba import njit

from piezohybrid.plant.stages import play, relay, slip_element
from piezohybrid.errors import (PiezoTypeError, PiezoValueError, require_choice,
                               require_finite, require_int, require_positive, require_signal)

__all__ = [
    "play_step",
    "stop_step",
    "pi_step",
    "pi_run",
    "maxwell_slip_trial",
    "maxwell_slip_commit",
    "maxwell_slip_run",
    "preisach_step",
    "preisach_run",
    "preisach_grid",
    "preisach_weights",
    "PrandtlIshlinskii",
    "MaxwellSlip",
    "Preisach",
    "fit_prandtl_ishlinskii",
]


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------


@njit(cache=True)
def play_step(x, r, y_prev):
    """One step of the play (backlash) operator.

    ``y = min(x + r, max(x - r, y_prev))``: the output stays put while the
    input moves inside the band ``[y - r, y + r]`` and is dragged along at
    its edges.

    Parameters
    ----------
    x : float  Input [input unit].
    r : float  Threshold (half-width of the backlash band), ``r >= 0`` [input unit].
    y_prev : float  Previous output [input unit].

    Returns
    -------
    float  New output [input unit].
    """
    return play(x, r, y_prev)


@njit(cache=True)
def stop_step(x, x_prev, r, y_prev):
    """One step of the stop (elastic-plastic) operator.

    ``y = clip(y_prev + x - x_prev, -r, r)``. From consistent initial states,
    ``stop_r[x] = x - play_r[x]``.

    Parameters
    ----------
    x : float  Input [input unit].
    x_prev : float  Previous input [input unit].
    r : float  Threshold (saturation level), ``r >= 0`` [input unit].
    y_prev : float  Previous output [input unit].

    Returns
    -------
    float  New output [input unit].
    """
    y = y_prev + (x - x_prev)
    if y > r:
        return r
    if y < -r:
        return -r
    return y


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def pi_step(u, thresholds, weights, state):
    """One step of a play-type Prandtl-Ishlinskii sum, ``y = sum_i w_i play_{r_i}[u]``.

    The linear term ``w0*u`` of the PI model is the operator with ``r = 0``
    (its play output is ``u`` itself); :class:`PrandtlIshlinskii` passes
    ``thresholds = [0, r_1, ...]`` and ``weights = [w0, w_1, ...]``.

    Parameters
    ----------
    u : float  Input [input unit].
    thresholds : ndarray  Play thresholds ``r_i >= 0``, shape (n,) [input unit].
    weights : ndarray  Weights ``w_i``, shape (n,) [output unit / input unit].
    state : ndarray  Play outputs, shape (n,), updated in place [input unit].

    Returns
    -------
    float  Output [output unit].
    """
    y = 0.0
    for i in range(thresholds.shape[0]):
        z = play(u, thresholds[i], state[i])
        state[i] = z
        y += weights[i] * z
    return y


@njit(cache=True)
def pi_run(u, thresholds, weights, state, out):
    """Run :func:`pi_step` over a whole signal.

    Parameters
    ----------
    u : ndarray  Input signal, shape (N,) [input unit].
    thresholds, weights, state : ndarray  As in :func:`pi_step`; ``state`` is
        updated in place and holds the final play outputs on return.
    out : ndarray  Output signal, shape (N,), written in place [output unit].
    """
    for k in range(u.shape[0]):
        out[k] = pi_step(u[k], thresholds, weights, state)


@njit(cache=True)
def maxwell_slip_trial(q, k, f, s):
    """Total Maxwell-slip voltage and its slope at charge ``q``, without moving the sliders.

    Element ``i`` contributes ``clip(k_i*(q - s_i), -f_i, f_i)``. The slope is
    the sum of ``k_i`` over the elements that stay elastic at ``q``
    (``|k_i*(q - s_i)| < f_i``); elements at or past their breakaway voltage
    slip and contribute no slope. At exactly a breakaway point the function
    has a kink and the slope returned is the slipping side's.

    Parameters
    ----------
    q : float  Charge [C].
    k : ndarray  Element stiffnesses ``k_i > 0``, shape (n,) [V/C].
    f : ndarray  Breakaway voltages ``f_i >= 0``, shape (n,) [V].
    s : ndarray  Slider positions, shape (n,), not modified [C].

    Returns
    -------
    (float, float)  Voltage [V] and slope dv/dq [V/C].
    """
    # the trial of :func:`maxwell_slip_trial_next` with its slider positions discarded
    # (not for the hot loop: it allocates ``f / k`` and the scratch positions)
    return maxwell_slip_trial_next(q, k, f, f / k, s, np.empty_like(s))


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def maxwell_slip_trial_next(q, k, f, fk, s, s_next):
    """As :func:`maxwell_slip_trial`, and write the slider positions a commit at ``q`` would leave.

    ``fk`` holds ``f / k`` element by element [C] (the slider offset of a slipping
    element, precomputed so the hot loop divides nothing). ``s`` is not modified;
    ``s_next`` (same shape) receives the new positions, so accepting the trial is
    a copy of ``s_next`` into ``s`` instead of a second pass.

    Returns
    -------
    (float, float)  Voltage [V] and slope dv/dq [V/C].
    """
    v = 0.0
    dv = 0.0
    for i in range(k.shape[0]):
        vi, dvi, s_next[i] = slip_element(q, k[i], s[i], f[i], fk[i])
        v += vi
        dv += dvi
    return v, dv


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def maxwell_slip_commit(q, k, f, s):
    """Move the Maxwell-slip sliders to charge ``q`` and return the total voltage.

    A slider whose element would exceed its breakaway voltage moves until the
    element voltage equals ``+-f_i`` (``s_i = q -+ f_i/k_i``).

    Parameters
    ----------
    q : float  Charge [C].
    k : ndarray  Element stiffnesses ``k_i > 0``, shape (n,) [V/C].
    f : ndarray  Breakaway voltages ``f_i >= 0``, shape (n,) [V].
    s : ndarray  Slider positions, shape (n,), updated in place [C].

    Returns
    -------
    float  Voltage [V] (equal to ``maxwell_slip_trial(q, k, f, s)[0]`` before the call).
    """
    v = 0.0
    for i in range(k.shape[0]):
        vi, _, s[i] = slip_element(q, k[i], s[i], f[i], f[i] / k[i])
        v += vi
    return v


@njit(cache=True)
def maxwell_slip_run(q, k, f, s, out):
    """Run :func:`maxwell_slip_commit` over a charge signal.

    Parameters
    ----------
    q : ndarray  Charge signal, shape (N,) [C].
    k, f, s : ndarray  As in :func:`maxwell_slip_commit`; ``s`` is updated in place.
    out : ndarray  Voltage signal, shape (N,), written in place [V].
    """
    for j in range(q.shape[0]):
        out[j] = maxwell_slip_commit(q[j], k, f, s)


def maxwell_slip_virgin_series(v: float, c: float, k: np.ndarray, f: np.ndarray) -> tuple[float, float]:
    """Charge and slip voltage on the virgin curve of a capacitor in series with Maxwell-slip elements.

    Solves ``q = c (v - H(q))`` with ``H(q) = sum_i clip(k_i q, -f_i, f_i)`` (sliders at rest, a
    quasi-static ramp from 0 to ``v``), exactly: H is piecewise linear, the elements saturate in
    the order of their thresholds f_i / k_i, and on the segment where the first m have saturated
    q = c (v - F_m) / (1 + c K_m) (F_m: their breakaway voltages, K_m: the elastance of the rest).

    v : terminal voltage [V]; c : series capacitance [F] (> 0); k : element elastances [V/C] (> 0);
    f : breakaway voltages [V] (>= 0). Returns (q [C], H(q) [V]).
    """
    c = require_positive("c", c)
    v = require_finite("v", v)
    k = np.asarray(k, dtype=float)
    f = np.asarray(f, dtype=float)
    if k.ndim != 1 or f.shape != k.shape:
        raise PiezoValueError(f"k, f: expected two 1-D arrays of one length, got shapes {k.shape} and {f.shape}")
    _require_positive_all("k", k)
    _require_positive_all("f", f, allow_zero=True)
    if k.size == 0 or v == 0.0:
        q = c * v
        return q, 0.0
    s = 1.0 if v > 0 else -1.0
    va = abs(v)
    order = np.argsort(f / k, kind="stable")
    ks, fs = k[order], f[order]
    thr = fs / ks
    F = np.concatenate(([0.0], np.cumsum(fs)))             # saturated breakaway voltage, first m elements
    K = ks.sum() - np.concatenate(([0.0], np.cumsum(ks)))  # elastance of the elastic rest
    K[-1] = 0.0
    # g(q) = q + c H(q) - c v rises with q; the solution's segment m is the count of thresholds with g <= 0
    g_thr = thr + c * (F[:-1] + thr * K[:-1]) - c * va
    m = int(np.searchsorted(g_thr, 0.0, side="right"))
    q = c * (va - F[m]) / (1.0 + c * K[m])
    return s * q, s * (F[m] + q * K[m])


@njit(cache=True)
def preisach_step(u, alpha, beta, weights, relay_state):
    """One step of the discrete Preisach model (ch2 eq 2.8 as a sum of relays, Fig 2.9).

    Relay ``gamma_{alpha,beta}`` takes the value +1 when ``u >= alpha``, -1
    when ``u <= beta`` and keeps its value otherwise (``alpha >= beta``; the
    +1 test is made first). The output is ``sum_i mu_i * gamma_i``.

    Parameters
    ----------
    u : float  Input [input unit].
    alpha : ndarray  Switch-up thresholds, shape (n,) [input unit].
    beta : ndarray  Switch-down thresholds, ``beta <= alpha``, shape (n,) [input unit].
    weights : ndarray  Relay weights ``mu_i``, shape (n,) [output unit].
    relay_state : ndarray  Relay values (+1.0 or -1.0), shape (n,), updated in place.

    Returns
    -------
    float  Output [output unit].
    """
    y = 0.0
    for i in range(alpha.shape[0]):
        relay_state[i] = relay(u, alpha[i], beta[i], relay_state[i])
        y += weights[i] * relay_state[i]
    return y


@njit(cache=True)
def preisach_run(u, alpha, beta, weights, relay_state, out):
    """Run :func:`preisach_step` over a whole signal.

    Parameters
    ----------
    u : ndarray  Input signal, shape (N,) [input unit].
    alpha, beta, weights, relay_state : ndarray  As in :func:`preisach_step`.
    out : ndarray  Output signal, shape (N,), written in place [output unit].
    """
    for k in range(u.shape[0]):
        out[k] = preisach_step(u[k], alpha, beta, weights, relay_state)


@njit(cache=True)
def _play_columns(u, thresholds, z0, out):
    """Play outputs of every threshold for a signal: ``out[k, i] = play_{r_i}[u](k)``.

    Each operator starts from ``z0`` [input unit]. ``out`` has shape (N, n).
    """
    for i in range(thresholds.shape[0]):
        z = z0
        r = thresholds[i]
        for k in range(u.shape[0]):
            z = play_step(u[k], r, z)
            out[k, i] = z


# ---------------------------------------------------------------------------
# Validation helpers (public boundary only)
# ---------------------------------------------------------------------------


def _vector(name: str, value, *, min_length: int = 1) -> np.ndarray:
    """A 1-D finite float64 copy of ``value`` (error names ``name``)."""
    return require_signal(name, value, min_length=min_length).copy()


def _same_length(name_a: str, a: np.ndarray, name_b: str, b: np.ndarray) -> None:
    if a.shape != b.shape:
        raise PiezoValueError(
            f"{name_b}: expected the same length as {name_a} ({a.size}), got {b.size}"
        )


def _require_sorted_nonnegative(name: str, arr: np.ndarray) -> None:
    if np.any(arr < 0):
        i = int(np.argmax(arr < 0))
        raise PiezoValueError(f"{name}: expected values >= 0, got {arr[i]!r} at index {i}")
    if arr.size > 1 and np.any(np.diff(arr) < 0):
        i = int(np.argmax(np.diff(arr) < 0)) + 1
        raise PiezoValueError(
            f"{name}: expected ascending values, got {arr[i]!r} at index {i} after {arr[i - 1]!r}"
        )


def _require_positive_all(name: str, arr: np.ndarray, *, allow_zero: bool = False) -> None:
    bad = arr < 0 if allow_zero else arr <= 0
    if np.any(bad):
        i = int(np.argmax(bad))
        rel = ">= 0" if allow_zero else "> 0"
        raise PiezoValueError(f"{name}: expected values {rel}, got {float(arr[i])!r} at index {i}")


def _state_vector(name: str, value, size: int) -> np.ndarray:
    arr = require_signal(name, value, min_length=0)
    if arr.size != size:
        raise PiezoValueError(f"{name}: expected {size} values, got {arr.size}")
    return arr


# ---------------------------------------------------------------------------
# Prandtl-Ishlinskii
# ---------------------------------------------------------------------------


def _copy_property(attr: str, doc: str, first: int = 0) -> property:
    """Read-only property returning a copy of the array ``self.<attr>[first:]``."""
    return property(lambda self: getattr(self, attr)[first:].copy(), doc=doc)


def _value_property(attr: str, doc: str) -> property:
    """Read-only property returning ``self.<attr>`` (a float parameter)."""
    return property(lambda self: getattr(self, attr), doc=doc)


class PrandtlIshlinskii:
    """Play-type Prandtl-Ishlinskii model ``y = w0*u + sum_i w_i play_{r_i}[u] + offset``.

    The virgin state has every play output equal to ``rest_input`` (the
    operators are relaxed at that input level; default 0), so the output
    there is ``(w0 + sum w_i)*rest_input + offset``. :meth:`reset` returns to
    it. Weights may be negative (a Maxwell-slip model in play form has
    negative weights); :meth:`inverse` needs positive cumulative slopes.

    Parameters
    ----------
    thresholds : array_like  Play thresholds ``r_i``, ascending, ``>= 0``, shape (n,), n may be 0 [input unit].
    weights : array_like  Weights ``w_i``, finite, shape (n,) [output unit / input unit].
    w0 : float  Weight of the linear term [output unit / input unit].
    offset : float  Output offset [output unit].
    rest_input : float  Input level at which the operators are relaxed in the virgin state [input unit].
    """

    def __init__(self, thresholds, weights, w0: float = 0.0, *, offset: float = 0.0,
                 rest_input: float = 0.0):
        r = _vector("thresholds", thresholds, min_length=0)
        w = _vector("weights", weights, min_length=0)
        _same_length("thresholds", r, "weights", w)
        _require_sorted_nonnegative("thresholds", r)
        self._w0 = require_finite("w0", w0)
        self._offset = require_finite("offset", offset)
        self._rest = require_finite("rest_input", rest_input)
        # kernel arrays: the linear term is the r = 0 operator in slot 0
        self._thr = np.concatenate(([0.0], r))
        self._w = np.concatenate(([self._w0], w))
        self._z = np.empty(r.size + 1)
        self.reset()

    # -- read-only parameters
    thresholds = _copy_property("_thr", "Play thresholds [input unit] (copy).", first=1)
    weights = _copy_property("_w", "Operator weights [output unit / input unit] (copy).", first=1)
    w0 = _value_property("_w0", "Linear weight [output unit / input unit].")
    offset = _value_property("_offset", "Output offset [output unit].")
    rest_input = _value_property("_rest", "Input level of the virgin (relaxed) state [input unit].")

    @property
    def n_operators(self) -> int:
        """Number of play operators (without the linear term)."""
        return self._thr.size - 1

    # -- state
    def reset(self) -> None:
        """Return to the virgin state: every play output equal to ``rest_input``."""
        self._z[:] = self._rest

    @property
    def state(self) -> np.ndarray:
        """Play outputs, shape (n,) [input unit] (copy); assignable."""
        return self._z[1:].copy()

    @state.setter
    def state(self, value) -> None:
        self._z[1:] = _state_vector("state", value, self.n_operators)

    def step(self, u: float) -> float:
        """Advance one sample (convenience, not for hot loops).

        Parameters
        ----------
        u : float  Input [input unit].

        Returns
        -------
        float  Output [output unit].
        """
        u = require_finite("u", u)
        return pi_step(u, self._thr, self._w, self._z) + self._offset

    def apply(self, u) -> np.ndarray:
        """Output for an input signal, continuing from the current state.

        Parameters
        ----------
        u : array_like  Input signal, shape (N,) [input unit].

        Returns
        -------
        ndarray  Output signal, shape (N,) [output unit].
        """
        u = require_signal("u", u)
        out = np.empty_like(u)
        pi_run(u, self._thr, self._w, self._z, out)
        out += self._offset
        return out

    # -- inversion
    def _canonical(self) -> tuple[float, np.ndarray, np.ndarray]:
        """Linear gain with the zero-threshold operators merged in, and the positive thresholds/weights."""
        r = self._thr[1:]
        w = self._w[1:]
        zero = r == 0.0
        return self._w0 + float(w[zero].sum()), r[~zero], w[~zero]

    def initial_loading_slopes(self) -> np.ndarray:
        """Slopes of the initial loading curve, ``g_j = w0 + sum_{i<=j} w_i`` [output unit / input unit].

        ``g_0`` is the slope below the first positive threshold, ``g_j`` the
        slope between the j-th and (j+1)-th positive thresholds (zero
        thresholds are merged into the linear term).
        """
        a0, _, w = self._canonical()
        return a0 + np.concatenate(([0.0], np.cumsum(w)))

    def inverse(self) -> "PrandtlIshlinskii":
        """The exact inverse operator, itself a play-type PI model.

        Inverse of the initial loading curve (Krejci and Kuhnen 2001): inverse
        thresholds ``r'_j = w0*r_j + sum_{i<j} w_i (r_j - r_i)``, inverse
        weights ``w'_0 = 1/g_0`` and ``w'_j = 1/g_j - 1/g_{j-1}`` from the
        cumulative slopes ``g_j`` (:meth:`initial_loading_slopes`). With an
        offset ``c`` and rest input ``a``, the inverse has rest input
        ``y_rest = g_n*a + c`` and offset ``-c/g_n``. The composition
        ``inverse()(forward(u)) == u`` holds exactly when both start from their
        virgin states.

        Returns
        -------
        PrandtlIshlinskii  Maps output units to input units.

        Raises
        ------
        PiezoValueError  If a cumulative slope is not > 0 (not invertible).
        """
        a0, r, w = self._canonical()
        g = self.initial_loading_slopes()
        if np.any(g <= 0):
            j = int(np.argmax(g <= 0))
            raise PiezoValueError(
                "weights: the inverse needs every cumulative slope w0 + sum(w_i, i<=j) > 0, "
                f"got {g[j]!r} for j={j} (slopes {g.tolist()})"
            )
        # breakpoints of the loading curve: phi(r_j) = sum_{i<j} g_i (r_{i+1} - r_i), r_0 = 0
        r_ext = np.concatenate(([0.0], r))
        r_inv = np.cumsum(g[:-1] * np.diff(r_ext))
        inv_g = 1.0 / g
        w_inv = np.diff(inv_g)
        g_n = float(g[-1])
        y_rest = g_n * self._rest + self._offset
        return PrandtlIshlinskii(
            r_inv, w_inv, float(inv_g[0]), offset=-self._offset / g_n, rest_input=y_rest
        )

    def __repr__(self) -> str:
        return (f"PrandtlIshlinskii(n_operators={self.n_operators}, w0={self._w0!r}, "
                f"offset={self._offset!r}, rest_input={self._rest!r})")


def fit_prandtl_ishlinskii(u, y, n_operators: int = 10, thresholds=None, *,
                           offset: bool = True) -> PrandtlIshlinskii:
    """Identify a play-type PI model from an input/output record by non-negative least squares.

    What is fitted: the weights (``w0`` and ``w_i``, all ``>= 0``, so the model
    is monotone and, when the linear gain is > 0, invertible) and, if
    ``offset`` is true, an unconstrained output offset. The thresholds are
    fixed: by default ``r_i = i*R/n`` for ``i = 0..n-1`` with
    ``R = (max u - min u)/2``, i.e. spread over ``[0, R)``. The operators
    start relaxed at the first sample (play outputs equal to ``u[0]``), i.e.
    the record is assumed to begin from rest; the returned model has
    ``rest_input = u[0]`` so that ``model.apply(u)`` reproduces the fitted
    values. When the thresholds contain 0 that operator is the linear term
    (its column equals ``u``), ``w0`` is not fitted separately and is 0.

    Parameters
    ----------
    u : array_like  Input record, shape (N,) [input unit].
    y : array_like  Output record, shape (N,) [output unit].
    n_operators : int  Number of play operators when ``thresholds`` is None.
    thresholds : array_like or None  Ascending thresholds ``>= 0`` [input unit].
    offset : bool  Fit an output offset [output unit] as well.

    Returns
    -------
    PrandtlIshlinskii  The fitted model, in its virgin state.
    """
    u = require_signal("u", u, min_length=2)
    y = require_signal("y", y, min_length=2)
    _same_length("u", u, "y", y)
    if thresholds is None:
        n = require_int("n_operators", n_operators, minimum=1)
        half_range = 0.5 * (float(u.max()) - float(u.min()))
        if half_range <= 0:
            raise PiezoValueError(f"u: expected a varying input to fit hysteresis, got constant {u[0]!r}")
        r = half_range * np.arange(n) / n
    else:
        r = _vector("thresholds", thresholds)
        _require_sorted_nonnegative("thresholds", r)
    has_zero = bool(r[0] == 0.0)
    n_cols = r.size + (0 if has_zero else 1)
    if u.size < n_cols + int(offset):
        raise PiezoValueError(
            f"u: expected at least {n_cols + int(offset)} samples for {n_cols} weights, got {u.size}"
        )
    plays = np.empty((u.size, r.size))
    _play_columns(u, r, float(u[0]), plays)
    a = plays if has_zero else np.column_stack((u, plays))
    b = y
    if offset:
        a_mean = a.mean(axis=0)
        y_mean = float(y.mean())
        a = a - a_mean
        b = y - y_mean
    from scipy.optimize import nnls  # here, not at import: scipy.optimize is a third of the package's import time
    coef, _ = nnls(a, b, maxiter=50 * n_cols)
    c = float(y_mean - a_mean @ coef) if offset else 0.0
    if has_zero:
        w0, w = 0.0, coef
    else:
        w0, w = float(coef[0]), coef[1:]
    return PrandtlIshlinskii(r, w, w0, offset=c, rest_input=float(u[0]))


# ---------------------------------------------------------------------------
# Maxwell slip
# ---------------------------------------------------------------------------


class MaxwellSlip:
    """Maxwell-slip (elasto-slide elements in parallel) hysteresis voltage ``v_h = H(q)``.

    Goldfarb and Celanovic's MRC element (ch2 eqs 2.3-2.5, Fig 2.7): element
    ``i`` is a spring ``k_i`` [V/C] in series with a massless slider that
    breaks away at ``f_i`` [V]; its voltage ``k_i*(q - s_i)`` is held within
    ``[-f_i, f_i]``. The virgin state has every slider at ``s_i = 0`` (all
    springs relaxed at zero charge); :meth:`reset` returns to it.

    Parameters
    ----------
    stiffness : array_like  Element stiffnesses ``k_i > 0``, shape (n,) [V/C].
    breakaway : array_like  Breakaway voltages ``f_i > 0``, shape (n,) [V].
    """

    def __init__(self, stiffness, breakaway):
        self._k = _vector("stiffness", stiffness)
        self._f = _vector("breakaway", breakaway)
        _same_length("stiffness", self._k, "breakaway", self._f)
        _require_positive_all("stiffness", self._k)
        _require_positive_all("breakaway", self._f)
        self._s = np.zeros_like(self._k)

    @classmethod
    def from_pi_equivalent(cls, thresholds, weights) -> "MaxwellSlip":
        """The Maxwell-slip model equal to the stop-type PI model ``v = sum_i w_i stop_{r_i}[q]``.

        ``k_i = w_i`` and ``f_i = w_i*r_i`` (slider ``s_i = play_{r_i}[q]``).

        Parameters
        ----------
        thresholds : array_like  Stop thresholds ``r_i > 0`` [C].
        weights : array_like  Stop weights ``w_i > 0`` [V/C].
        """
        r = _vector("thresholds", thresholds)
        w = _vector("weights", weights)
        _same_length("thresholds", r, "weights", w)
        _require_positive_all("thresholds", r)
        _require_positive_all("weights", w)
        return cls(w, w * r)

    stiffness = _copy_property("_k", "Element stiffnesses [V/C] (copy).")
    breakaway = _copy_property("_f", "Breakaway voltages [V] (copy).")

    @property
    def slip_thresholds(self) -> np.ndarray:
        """Charge half-widths ``f_i/k_i`` of the elements' elastic ranges [C]."""
        return self._f / self._k

    @property
    def n_elements(self) -> int:
        """Number of elements."""
        return self._k.size

    def to_prandtl_ishlinskii(self) -> PrandtlIshlinskii:
        """The equal play-type PI model: ``w0 = sum k_i``, weights ``-k_i``, thresholds ``f_i/k_i``.

        The PI model's play outputs are the slider positions, so the current
        state is carried over.
        """
        order = np.argsort(self.slip_thresholds, kind="stable")
        pi = PrandtlIshlinskii(self.slip_thresholds[order], -self._k[order], float(self._k.sum()))
        pi.state = self._s[order]
        return pi

    def reset(self) -> None:
        """Return to the virgin state: every slider at 0 C."""
        self._s[:] = 0.0

    @property
    def state(self) -> np.ndarray:
        """Slider positions, shape (n,) [C] (copy); assignable."""
        return self._s.copy()

    @state.setter
    def state(self, value) -> None:
        self._s[:] = _state_vector("state", value, self.n_elements)

    def trial(self, q: float) -> tuple[float, float]:
        """Voltage [V] and slope [V/C] at charge ``q`` [C] without changing the state."""
        q = require_finite("q", q)
        return maxwell_slip_trial(q, self._k, self._f, self._s)

    def step(self, q: float) -> float:
        """Advance to charge ``q`` [C] and return the voltage [V] (convenience, not for hot loops)."""
        q = require_finite("q", q)
        return maxwell_slip_commit(q, self._k, self._f, self._s)

    def apply(self, q) -> np.ndarray:
        """Voltage signal [V] for a charge signal ``q`` [C], continuing from the current state."""
        q = require_signal("q", q)
        out = np.empty_like(q)
        maxwell_slip_run(q, self._k, self._f, self._s, out)
        return out

    def __repr__(self) -> str:
        return f"MaxwellSlip(n_elements={self.n_elements})"


# ---------------------------------------------------------------------------
# Preisach
# ---------------------------------------------------------------------------


def preisach_grid(u_min: float, u_max: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Relay thresholds on an ``n``-level triangular grid over ``[u_min, u_max]``.

    The Preisach triangle ``u_min <= beta <= alpha <= u_max`` is cut into
    square cells of side ``d = (u_max - u_min)/n``; each relay sits at a cell
    centre ``alpha = u_min + (i + 1/2) d``, ``beta = u_min + (j + 1/2) d`` for
    ``0 <= j <= i < n`` (the ``i == j`` relays are the half cells on the
    diagonal). There are ``n(n+1)/2`` relays, ordered by ``i`` then ``j``.

    Parameters
    ----------
    u_min : float  Lower end of the input range [input unit].
    u_max : float  Upper end of the input range, ``> u_min`` [input unit].
    n : int  Number of levels, ``>= 1``.

    Returns
    -------
    (ndarray, ndarray)  ``alpha`` and ``beta`` [input unit].
    """
    lo = require_finite("u_min", u_min)
    hi = require_finite("u_max", u_max)
    if hi <= lo:
        raise PiezoValueError(f"u_max: expected a value > u_min ({lo!r}), got {hi!r}")
    n = require_int("n", n, minimum=1)
    i, j = np.tril_indices(n)
    d = (hi - lo) / n
    return lo + (i + 0.5) * d, lo + (j + 0.5) * d


def preisach_weights(density: Callable, u_min: float, u_max: float, n: int) -> np.ndarray:
    """Relay weights from a Preisach density, ``mu_i = density(alpha_i, beta_i) * area_i``.

    Discretises ch2 eq 2.8 on :func:`preisach_grid` (same order): full cells
    have area ``d**2``, diagonal half cells ``d**2/2``.

    Parameters
    ----------
    density : callable  ``density(alpha, beta) -> array``, vectorised over arrays
        [output unit / input unit**2].
    u_min, u_max, n : see :func:`preisach_grid`.

    Returns
    -------
    ndarray  Weights [output unit].
    """
    if not callable(density):
        raise PiezoTypeError(f"density: expected a callable density(alpha, beta), got {density!r}")
    alpha, beta = preisach_grid(u_min, u_max, n)
    values = np.broadcast_to(np.asarray(density(alpha, beta), dtype=np.float64), alpha.shape)
    values = require_signal("density", values)
    d = (float(u_max) - float(u_min)) / int(n)
    area = np.where(alpha == beta, 0.5 * d * d, d * d)
    return values * area


class Preisach:
    """Discrete Preisach model ``y = sum_i mu_i gamma_{alpha_i,beta_i}[u] + offset`` (ch2 eq 2.8).

    Relays take the values +1/-1 (see :func:`preisach_step`). The initial
    state, and the default of :meth:`reset`, is negative saturation (every
    relay -1), the state after the input has been at or below ``min(beta)``:
    an actuator resting at its lowest voltage. :meth:`reset` can also give
    the positive saturation or the demagnetised state.

    Parameters
    ----------
    alpha : array_like  Switch-up thresholds, shape (n,) [input unit].
    beta : array_like  Switch-down thresholds, ``beta_i <= alpha_i``, shape (n,) [input unit].
    weights : array_like  Relay weights ``mu_i``, shape (n,) [output unit].
    offset : float  Output offset [output unit].
    """

    _MODES = ("negative", "positive", "demagnetised")

    def __init__(self, alpha, beta, weights, *, offset: float = 0.0):
        self._alpha = _vector("alpha", alpha)
        self._beta = _vector("beta", beta)
        self._mu = _vector("weights", weights)
        _same_length("alpha", self._alpha, "beta", self._beta)
        _same_length("alpha", self._alpha, "weights", self._mu)
        bad = self._beta > self._alpha
        if np.any(bad):
            i = int(np.argmax(bad))
            raise PiezoValueError(
                f"beta: expected beta <= alpha, got beta={self._beta[i]!r} > alpha={self._alpha[i]!r} at index {i}"
            )
        self._offset = require_finite("offset", offset)
        self._relay = np.empty_like(self._alpha)
        self.reset()

    @classmethod
    def from_density(cls, density: Callable, u_min: float, u_max: float, n: int, *,
                     offset: float = 0.0) -> "Preisach":
        """Preisach model on an ``n``-level grid with weights from ``density`` (see :func:`preisach_weights`)."""
        alpha, beta = preisach_grid(u_min, u_max, n)
        return cls(alpha, beta, preisach_weights(density, u_min, u_max, n), offset=offset)

    alpha = _copy_property("_alpha", "Switch-up thresholds [input unit] (copy).")
    beta = _copy_property("_beta", "Switch-down thresholds [input unit] (copy).")
    weights = _copy_property("_mu", "Relay weights [output unit] (copy).")
    offset = _value_property("_offset", "Output offset [output unit].")

    @property
    def n_relays(self) -> int:
        """Number of relays."""
        return self._alpha.size

    def reset(self, mode: str = "negative", center: float | None = None) -> None:
        """Set the relays to a reference state.

        Parameters
        ----------
        mode : str  ``"negative"`` (all -1, default), ``"positive"`` (all +1) or
            ``"demagnetised"``: the state left by an alternating input of
            slowly decaying amplitude about ``center`` whose last half cycle
            goes down, i.e. +1 where ``alpha - center < center - beta``, else -1.
        center : float or None  Centre of the demagnetising input [input unit];
            default ``(min(beta) + max(alpha))/2``.
        """
        require_choice("mode", mode, self._MODES)
        if mode == "negative":
            self._relay[:] = -1.0
        elif mode == "positive":
            self._relay[:] = 1.0
        else:
            c = (0.5 * (float(self._beta.min()) + float(self._alpha.max())) if center is None
                 else require_finite("center", center))
            self._relay[:] = np.where(self._alpha - c < c - self._beta, 1.0, -1.0)

    @property
    def state(self) -> np.ndarray:
        """Relay values (+1.0/-1.0), shape (n,) (copy); assignable."""
        return self._relay.copy()

    @state.setter
    def state(self, value) -> None:
        arr = _state_vector("state", value, self.n_relays)
        bad = np.abs(arr) != 1.0
        if np.any(bad):
            i = int(np.argmax(bad))
            raise PiezoValueError(f"state: expected relay values +1 or -1, got {arr[i]!r} at index {i}")
        self._relay[:] = arr

    def output(self) -> float:
        """Output of the current relay state [output unit]."""
        return float(self._mu @ self._relay) + self._offset

    def step(self, u: float) -> float:
        """Advance one sample with input ``u`` [input unit]; return the output [output unit]."""
        u = require_finite("u", u)
        return preisach_step(u, self._alpha, self._beta, self._mu, self._relay) + self._offset

    def apply(self, u) -> np.ndarray:
        """Output signal [output unit] for an input signal ``u`` [input unit], continuing from the current state."""
        u = require_signal("u", u)
        out = np.empty_like(u)
        preisach_run(u, self._alpha, self._beta, self._mu, self._relay, out)
        out += self._offset
        return out

    def __repr__(self) -> str:
        return f"Preisach(n_relays={self.n_relays}, offset={self._offset!r})"
