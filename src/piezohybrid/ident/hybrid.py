"""The hybrid velocity method (thesis ch4.3, eqs 12-21) for any NARX model and any N.

A NARX model run in free run feeds its own estimates back, so every
estimation error enters all later estimates (error accumulation, ch4.3
eqs 6-11). The hybrid method replaces the fed-back displacement by the
estimate N samples back plus the displacement increments measured through
the sensing voltage (ch4.3 eq 21)::

    d~(k-1) = d^(k-N) + (K Ts / Rs) * sum_{j=1}^{N-1} V_s(k-j)

The velocity is v = K i_p = (K / Rs) V_s (ch4.3 eq 17) and each increment is
the backward difference d(m) - d(m-1) = Ts v(m) (eq 12), so the sum covers the
increments of samples k-N+1 ... k-1.

Several output lags (the thesis's remark after eq 21: "equivalents for
d(k-2), d(k-3) ... using earlier estimated values"): every fed-back lag
y[k-i] that is more recent than the anchor d^(k-N) is rebuilt from that one
anchor and the measured increments::

    d~(k-i) = d^(k-N) + velocity_gain * Ts * sum_{m=k-N+1}^{k-i} V_s(m)   (i < N)
    d~(k-i) = d^(k-i)                                                   (i >= N)

so the differences between the lags (the recent motion) come from V_s alone
and only the common level carries a model error. Rebuilding each lag from its
own anchor d^(k-i-N+1) instead would give the error recursion
e(k) = sum_i a_i e(k-i-N+1) for a linear model with output coefficients a_i,
which is unstable for ordinary second-order models (a = [1.3, -0.42], N = 2:
z^3 - 1.3 z + 0.42 has the root z = -1.276), whereas the common anchor
gives e(k) = (sum_{i<N} a_i) e(k-N) + sum_{i>=N} a_i e(k-i).

Conventions
-----------
* ``velocity_gain`` is **K / Rs in output units per (V_s unit x second)**:
  the rate of change of the output per unit of sensing voltage. For the stack
  in SI units, K [m/C] / Rs [Ohm] gives m/(V s). The per-sample factor of
  eq 21 is ``velocity_gain * dt`` = K Ts / Rs [output unit per V_s unit], with
  dt the model's sampling interval. :func:`fit_velocity_gain` estimates it by
  least squares from a recording.
* **N = 1 is the plain model**: the window is empty and d~(k-i) = d^(k-i),
  so the prediction is the model's free run, bit for bit. N counts samples:
  d^(k-N) is the model's own estimate N samples back (eq 21).
* d^ are the hybrid's own outputs (what the model returns each sample); the
  measured initial conditions y[:first_index] stand for d^ before the first
  prediction. Near the start, where k-N < 0, the anchor is sample 0 (the
  measured y[0]) and the window starts at sample 1; this keeps every N's
  prediction starting at the same sample.
* Only the output-lag regressors y[k-1..k-r_y] are replaced. The feature y_ex
  (output at the last input extremum) keeps coming from the model's estimates;
  a model without output lags is unaffected (the thesis's ch4.3 model has
  d(k-1) only).
* V_s(k) itself is not used for the estimate of sample k (eq 21 sums j >= 1),
  so the method is causal.

Flat layouts
------------
``hpar`` (float64): ``[N, velocity_gain * dt, LD, LV]`` with LD = max(N, r_y)
and LV = max(N - 1, 1) the lengths of the two history buffers.

``hstate`` (float64, length 1 + LD + LV)::

    [0]              number of samples pushed so far (k when predicting y[k])
    [1 : 1+LD]       d^(k-1), d^(k-2), ...   (newest first)
    [1+LD : 1+LD+LV] V_s(k-1), V_s(k-2), ... (newest first)
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from numba import njit

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_int, require_positive, \
    require_signal
from piezohybrid.ident.kernel import PAR_FSPEC, PAR_SPEC, PAR_STATE_SIZE, narx_output, narx_regressor, \
    pack_params
from piezohybrid.ident.narx import fitted_model
from piezohybrid.ident.regressors import online_state, regressor_push, stack_exog

__all__ = [
    "HybridVelocity",
    "fit_velocity_gain",
    "hybrid_params",
    "hybrid_state_init",
    "hybrid_push",
    "hybrid_regressors",
    "hybrid_step",
    "hybrid_run",
]


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def hybrid_push(hstate, hpar, y_k, vs_k):
    """Push the output estimate y[k] [output units] and the sensing voltage V_s(k) [V_s units]."""
    ld = int(hpar[2])
    lv = int(hpar[3])
    od = 1
    ov = 1 + ld
    for i in range(ld - 1, 0, -1):
        hstate[od + i] = hstate[od + i - 1]
    hstate[od] = y_k
    for i in range(lv - 1, 0, -1):
        hstate[ov + i] = hstate[ov + i - 1]
    hstate[ov] = vs_k
    hstate[0] += 1.0


@njit(cache=True)
def hybrid_state_init(hpar, y_hist, vs_hist):
    """New hybrid history after the measured samples 0..m-1 (outputs [output units], V_s [V_s units])."""
    hstate = np.zeros(1 + int(hpar[2]) + int(hpar[3]))
    for k in range(y_hist.shape[0]):
        hybrid_push(hstate, hpar, y_hist[k], vs_hist[k])
    return hstate


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def hybrid_regressors(params, phi, hstate, hpar):
    """The regressor hook of ch4.3 eq 21: rebuild the output lags of ``phi`` from the anchor and V_s.

    Between the two halves of the NARX step (:func:`~piezohybrid.ident.kernel.narx_regressor`
    and :func:`~piezohybrid.ident.kernel.narx_output`): lags at or before the anchor d^(k-N)
    take the estimates, the more recent ones the anchor plus the measured increments
    (module docstring). ``params`` is the packed model, ``phi`` its physical regressor.
    """
    ispec = params[int(params[PAR_SPEC]):]
    n_u = int(ispec[0])
    r_y = int(ispec[1])
    nh = int(hpar[0])
    g = hpar[1]
    od = 1
    ov = 1 + int(hpar[2])
    count = int(hstate[0])
    if r_y > 0:                         # then count >= first_index >= r_y >= 1
        ia = nh - 1                     # d^(k-1-ia) = d^(k-N), the anchor
        if ia > count - 1:
            ia = count - 1              # sample 0 near the start
        for i in range(ia, r_y):        # lags at or before the anchor: the estimates
            phi[n_u + i] = hstate[od + i]
        anchor = hstate[od + ia]
        s = 0.0
        for j in range(ia - 1, -1, -1):  # V_s(k-1-j), j = ia-1 .. 0: samples k-N+1 .. k-1
            s += hstate[ov + j]
            if j < r_y:                 # lag i = j + 1 gets the samples k-N+1 .. k-i
                phi[n_u + j] = anchor + g * s


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def hybrid_step(params, state, hstate, hpar, u_k, vs_k, exog_k):
    """One sample of the hybrid velocity method (ch4.3 eq 21) around a packed NARX model.

    Parameters
    ----------
    params : float64[:]
        The packed model (:func:`~piezohybrid.ident.kernel.pack`).
    state : float64[:]
        The model's packed regressor state; updated.
    hstate : float64[:]
        Hybrid history (module docstring); updated.
    hpar : float64[4]
        ``[N, velocity_gain * dt, LD, LV]`` (:func:`hybrid_params`).
    u_k : float
        Input of sample k [input units].
    vs_k : float
        Sensing voltage of sample k [V_s units]; enters later samples only.
    exog_k : float64[n_exog]
        The model's exogenous samples of sample k [their units].

    Returns
    -------
    float
        The estimate d^(k) [output units]. No allocation.
    """
    phi = narx_regressor(params, state, u_k, exog_k)
    hybrid_regressors(params, phi, hstate, hpar)
    y = narx_output(params, state, phi)
    hybrid_push(hstate, hpar, y, vs_k)
    return y


@njit(cache=True)
def hybrid_run(params, hpar, u, vs, y, exog, first, out):
    """Hybrid estimate of a whole signal; ``y[:first]`` are the initial conditions (copied to ``out``)."""
    n = u.shape[0]
    ispec = params[int(params[PAR_SPEC]):]
    fspec = params[int(params[PAR_FSPEC]):]
    state = np.zeros(int(params[PAR_STATE_SIZE]))
    hstate = np.zeros(1 + int(hpar[2]) + int(hpar[3]))
    for k in range(first):
        regressor_push(state, ispec, fspec, u[k], y[k], exog[k])
        hybrid_push(hstate, hpar, y[k], vs[k])
        out[k] = y[k]
    for k in range(first, n):
        out[k] = hybrid_step(params, state, hstate, hpar, u[k], vs[k], exog[k])


# ---------------------------------------------------------------------------
# Python boundary
# ---------------------------------------------------------------------------
def hybrid_params(output_lags: int, n: int, velocity_gain: float, dt: float) -> np.ndarray:
    """The flat ``hpar`` array ``[N, velocity_gain * dt, LD, LV]`` (module docstring).

    Parameters
    ----------
    output_lags : int
        r_y of the model's spec [samples].
    n : int
        N >= 1 [samples].
    velocity_gain : float
        K / Rs [output unit per (V_s unit s)].
    dt : float
        Sampling interval [s].
    """
    r_y = require_int("output_lags", output_lags, minimum=0)
    n = require_int("n", n, minimum=1)
    g = require_finite("velocity_gain", velocity_gain)
    dt = require_positive("dt", dt)
    return np.array([float(n), g * dt, float(max(n, r_y)), float(max(n - 1, 1))])


def fit_velocity_gain(vs, y, dt: float, window: int = 1) -> float:
    """Least-squares K / Rs from a recording of the sensing voltage and the output.

    Fits ``y[k] - y[k-w] = g * dt * sum_{m=k-w+1}^{k} vs[m]`` over all k >= w
    (ch4.3 eqs 12-21 with the backward-difference increments), so that the
    increments the hybrid method adds are matched best; ``window = N - 1``
    fits exactly the windows a hybrid of that N uses. No intercept: the
    thesis neglects V_bias (eq 21).

    Parameters
    ----------
    vs : array_like
        Sensing voltage [V_s units].
    y : array_like
        Measured output, same length [output units].
    dt : float
        Sampling interval [s].
    window : int
        Increment length w >= 1 [samples].

    Returns
    -------
    float
        velocity_gain g [output unit per (V_s unit s)].
    """
    vs = require_signal("vs", vs, min_length=2)
    y = require_signal("y", y, min_length=2)
    if y.size != vs.size:
        raise PiezoValueError(f"y: expected {vs.size} samples (the length of vs), got {y.size}")
    dt = require_positive("dt", dt)
    w = require_int("window", window, minimum=1)
    if w >= vs.size:
        raise PiezoValueError(f"window: expected fewer samples than the signals ({vs.size}), got {w}")
    c = np.concatenate(([0.0], np.cumsum(vs)))
    s = (c[w + 1:] - c[1:-w]) * dt          # dt * sum vs[k-w+1..k], k = w..n-1
    dy = y[w:] - y[:-w]
    den = float(s @ s)
    if den == 0.0:
        raise PiezoValueError("vs: expected a sensing voltage that is not zero throughout, got all zeros")
    return float(s @ dy) / den


class HybridVelocity:
    """The hybrid velocity method around a fitted NARX model (ch4.3 eq 21).

    Parameters
    ----------
    model : NarxModel
        Fitted model mapping the input (e.g. the piezo voltage) to the output
        (displacement or charge); its fed-back output lags are replaced.
    n : int
        N >= 1: the estimate N samples back is the anchor; N = 1 is the plain
        model (free run) [samples].
    velocity_gain : float
        K / Rs, the output's rate of change per unit of sensing voltage
        [output unit per (V_s unit s)]; the per-sample factor is
        ``velocity_gain * dt`` = K Ts / Rs.
    dt : float, optional
        Sampling interval [s]; defaults to the model's ``dt``. Given both and
        different, it is an error.
    """

    def __init__(self, model, n: int, velocity_gain: float, dt: float | None = None) -> None:
        self.model = fitted_model(model)
        self.n = require_int("n", n, minimum=1)
        self.velocity_gain = require_finite("velocity_gain", velocity_gain)
        mdt = self.model.dt
        if dt is None:
            if mdt is None:
                raise PiezoValueError("dt: expected the sampling interval [s] (the model has no dt), got None")
            dt = mdt
        dt = require_positive("dt", dt)
        if mdt is not None and not math.isclose(dt, mdt, rel_tol=1e-9, abs_tol=0.0):
            raise PiezoValueError(f"dt: expected the model's sampling interval {mdt!r} s, got {dt!r} s")
        self.dt = float(dt)

    @property
    def first_index(self) -> int:
        """Initial-condition samples, as the model's [samples]."""
        return self.model.spec.first_index

    def kernel_args(self) -> tuple:
        """``(params, hpar)``: the packed model and the hybrid's parameters, for :func:`hybrid_step` / :func:`hybrid_run`."""
        hpar = hybrid_params(self.model.spec.output_lags, self.n, self.velocity_gain, self.dt)
        return pack_params(self.model), hpar

    def predict(self, u, vs, y0=None, exog: Mapping | None = None) -> np.ndarray:
        """Hybrid estimate of the output signal (compiled, :func:`hybrid_run`).

        Parameters
        ----------
        u : array_like (n,)
            Model input [input units].
        vs : array_like (n,)
            Sensing voltage [V_s units].
        y0 : array_like, optional
            Initial conditions [output units]: at least ``first_index``
            samples (a full measured output may be given; only
            ``y0[:first_index]`` is read); ``None`` means zeros.
        exog : mapping name -> array_like, optional
            The model's own exogenous signals [their units].

        Returns
        -------
        ndarray (n,)
            Estimate [output units]; the first ``first_index`` entries are ``y0``.
        """
        u = require_signal("u", u)
        vs = require_signal("vs", vs)
        if vs.size != u.size:
            raise PiezoValueError(f"vs: expected {u.size} samples (the length of u), got {vs.size}")
        first = self.first_index
        if u.size < first + 1:
            raise PiezoValueError(
                f"u: expected at least {first + 1} samples for the model's orders (first_index {first}), "
                f"got {u.size}")
        y = np.zeros(u.size)
        if y0 is not None:
            y0 = np.asarray(y0, dtype=np.float64)
            if y0.ndim != 1:
                raise PiezoTypeError(f"y0: expected a 1-D array, got shape {y0.shape}")
            if y0.size < first:
                raise PiezoValueError(f"y0: expected at least {first} initial samples (first_index), got {y0.size}")
            if y0.size > u.size:
                raise PiezoValueError(f"y0: expected at most {u.size} samples (the length of u), got {y0.size}")
            if first:
                y[:first] = require_signal("y0[:first_index]", y0[:first])
        ex = stack_exog(self.model.spec, exog, u.size)
        out = np.empty(u.size)
        params, hpar = self.kernel_args()
        hybrid_run(params, hpar, u, vs, y, ex, first, out)
        return out

    def init_state(self, u_hist, y_hist, vs_hist, exog_hist: Mapping | None = None) -> tuple:
        """``(state, hstate)`` after a measured history, for :func:`hybrid_step`.

        Parameters
        ----------
        u_hist, y_hist, vs_hist : array_like
            At least ``first_index`` samples of input [input units], output
            [output units] and sensing voltage [V_s units].
        exog_hist : mapping, optional
            The model's exogenous history [their units].
        """
        state = online_state(self.model.spec, u_hist, y_hist, exog_hist)
        y = np.asarray(y_hist, dtype=np.float64)
        v = np.asarray(vs_hist, dtype=np.float64)
        if v.ndim != 1 or v.size != y.size:
            raise PiezoValueError(f"vs_hist: expected {y.size} samples (the length of y_hist), got shape {v.shape}")
        if v.size:
            v = require_signal("vs_hist", v)
        hpar = self.kernel_args()[1]
        return state, hybrid_state_init(hpar, np.ascontiguousarray(y), np.ascontiguousarray(v))

    def __repr__(self) -> str:
        return f"HybridVelocity(n={self.n}, velocity_gain={self.velocity_gain!r}, dt={self.dt!r}, model={self.model!r})"

