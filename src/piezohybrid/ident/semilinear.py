"""The semi-linear neural network of thesis ch6 section 5 (eq 23), trained by Levenberg-Marquardt.

Model (ch6 eq 23)
-----------------
One hidden layer with ``n_linear`` linear neurons and ``n_sigmoid`` sigmoid neurons in
parallel, both fed by the whole (normalised) regressor row ``x``, and one linear output
neuron. With ``x`` the regressor row mapped to [-1, 1] and ``y_n`` the normalised output:

    z_L = W_L x + b_L                      (n_linear linear neurons)
    z_N = W_N x + b_N                      (n_sigmoid sigmoid neurons)
    y_n = R . z_L + S . tanh(z_N) + b      (linear output neuron)

which is eq 23, ``d(k) = R (W_L V + T_L d + b_L) + S N(W_N V + T_N d + b_N) + b``, with the
voltage and displacement weights (W, T) of the thesis gathered into one weight matrix per
neuron type acting on the full regressor row (the row's content, e.g. the lags of
ch6 eq 22, is the regressor module's business).

Activation: the thesis prints the logistic ``N(x) = 1 / (1 + exp(-x))`` (ch6 eq 24); this
module uses the tanh sigmoid. The two give the same family of models, since
``tanh(x) = 2 N(2x) - 1``: a tanh network equals a logistic one with ``W_N`` and ``b_N``
doubled, ``S`` doubled and ``sum(S)`` subtracted from ``b``. tanh is centred on zero,
which suits inputs scaled to [-1, 1] and the Nguyen-Widrow rule (derived for a sigmoid
whose active region is [-1, 1]).

Note that the linear neurons only contribute the linear map ``(R W_L) x + R . b_L``, so
one linear neuron already spans every linear function of x; more add parameters
(redundant directions the Levenberg-Marquardt damping handles), not expressive power.

Normalisation (ch6 section 5.2, as MATLAB's ``mapminmax``), kept with the model:

    x_n,i = x_gain_i (x_i - x_min_i) - 1,   x_gain_i = 2 / (max_i - min_i)  (1 if max = min)
    y     = y_min + y_half (y_n + 1),        y_half = (max(y) - min(y)) / 2  (1 if constant)

Initialisation: the sigmoid layer by Nguyen and Widrow (1990) (:func:`nguyen_widrow`); the
linear-neuron weights and the output weights uniformly in [-0.5, 0.5]; output bias 0.

Training: Levenberg-Marquardt batch training on the normalised mean-square error with the
exact Jacobian, ``damping="levenberg"`` (``mu I``, as MATLAB's ``trainlm``). One LM iteration
is one epoch. The normal equations ``J^T J``, ``J^T r`` are formed in compiled code, 128 rows
of the Jacobian at a time (:func:`semilinear_normal`: :func:`semilinear_gradient`, the one
network kernel, on the unit flat layout of :func:`unit_flat`, a chunk of blocks at a time
through :class:`~piezohybrid.ident.normal.NormalPipeline`), so the (n_samples, n_theta) Jacobian is
never held (:func:`semilinear_jacobian` stays as the dense NumPy reference). With validation
data (or a held-out tail, ``validation_fraction``, or a ``monitor`` such as the NARX model's
free-run error on held-out records), training stops after ``patience`` epochs without a new
best validation error and the best-validation weights are kept (early stopping). ``n_starts``
seeded starts run in parallel threads (the compiled kernels release the GIL).

Training parameter layout ``theta`` (``params_``), float64, with n = n_features, nL =
n_linear, nS = n_sigmoid:

    W_L (nL * n, row j = neuron j) | b_L (nL) | W_N (nS * n, row-major) | b_N (nS) |
    R (nL) | S (nS) | b (1)

Flat layout for :func:`semilinear_eval` (``SemiLinearANN.to_flat()``), float64:

    ====================================  =============================================
    index                                 content
    ====================================  =============================================
    0                                     model kind code, ``SEMILINEAR_KIND`` = 2.0
    1                                     n, number of regressors
    2                                     nL, number of linear hidden neurons
    3                                     nS, number of tanh hidden neurons
    4 .. 4 + n - 1                        x_min [units of the regressors]
    4 + n .. 4 + 2n - 1                   x_gain [1 / units of the regressors]
    4 + 2n                                y_min [unit of y]
    4 + 2n + 1                            y_half [unit of y]
    4 + 2n + 2 ..                         theta, in the training layout above
    ====================================  =============================================

Total length ``4 + 2n + 2 + nL (n + 2) + nS (n + 2) + 1``.
"""
from __future__ import annotations

import contextvars
import copy
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from piezohybrid.errors import (
    PiezoTypeError,
    PiezoValueError,
    require_int,
    require_model_dict,
    require_positive,
)
from piezohybrid.ident.arx import check_matrix, check_target
from piezohybrid.ident.lm import levenberg_marquardt_normal, lm_progress
from piezohybrid.ident.normal import TILE_ROWS, NormalPipeline, chunk_flush, chunk_store

__all__ = [
    "SEMILINEAR_KIND",
    "EarlyStopping",
    "SemiLinearANN",
    "nguyen_widrow",
    "semilinear_eval",
    "semilinear_gradient",
    "semilinear_eval_rows",
    "semilinear_forward",
    "semilinear_jacobian",
    "semilinear_cost",
    "semilinear_normal",
    "unit_flat",
]

#: Code in ``params_flat[0]`` that marks a semi-linear ANN flat parameter array.
SEMILINEAR_KIND = 2.0
_FORMAT_VERSION = 1
_HEADER = 4
#: Nguyen-Widrow scale constant (Nguyen and Widrow 1990).
NW_FACTOR = 0.7


# ----------------------------------------------------------------------------- layout

@dataclass(frozen=True)
class _Layout:
    """Slices of the training parameter vector theta."""

    n_in: int
    n_linear: int
    n_sigmoid: int

    @property
    def sizes(self):
        n, nl, ns = self.n_in, self.n_linear, self.n_sigmoid
        return (("W_L", nl * n), ("b_L", nl), ("W_N", ns * n), ("b_N", ns), ("R", nl), ("S", ns), ("b", 1))

    @property
    def size(self) -> int:
        return sum(s for _, s in self.sizes)

    def slices(self) -> dict:
        out, o = {}, 0
        for name, s in self.sizes:
            out[name] = slice(o, o + s)
            o += s
        return out

    def unpack(self, theta: np.ndarray) -> dict:
        sl = self.slices()
        n, nl, ns = self.n_in, self.n_linear, self.n_sigmoid
        return {
            "W_L": theta[sl["W_L"]].reshape(nl, n),
            "b_L": theta[sl["b_L"]],
            "W_N": theta[sl["W_N"]].reshape(ns, n),
            "b_N": theta[sl["b_N"]],
            "R": theta[sl["R"]],
            "S": theta[sl["S"]],
            "b": float(theta[sl["b"]][0]),
        }


def _layout_for(theta: np.ndarray, n_in: int, n_linear: int, n_sigmoid: int) -> _Layout:
    lay = _Layout(n_in, n_linear, n_sigmoid)
    if theta.shape != (lay.size,):
        raise PiezoValueError(
            f"theta: expected {lay.size} parameters for n_in={n_in}, n_linear={n_linear}, "
            f"n_sigmoid={n_sigmoid}, got shape {theta.shape}"
        )
    return lay


def unit_flat(theta: np.ndarray, n_in: int, n_linear: int, n_sigmoid: int) -> np.ndarray:
    """The flat layout of the network on inputs and output already scaled to [-1, 1].

    ``x_min = -1``, ``x_gain = 1``, ``y_min = -1``, ``y_half = 1`` make the flat
    normalisation the identity, so :func:`semilinear_gradient` on it gives ``y_n`` and
    ``d y_n / d theta`` of the training layout (the compiled fit reuses the one network kernel).
    """
    head = np.array([SEMILINEAR_KIND, n_in, n_linear, n_sigmoid], dtype=np.float64)
    return np.concatenate([head, -np.ones(n_in), np.ones(n_in), [-1.0, 1.0], theta])


# ----------------------------------------------------------------------------- functions

def nguyen_widrow(n_inputs: int, n_hidden: int, rng: np.random.Generator):
    """Nguyen-Widrow initial weights and biases of a layer of sigmoid neurons.

    The rule of Nguyen and Widrow (1990) for inputs in [-1, 1]: draw each weight uniformly
    in [-0.5, 0.5], rescale each neuron's weight vector to the norm
    ``beta = 0.7 * n_hidden ** (1 / n_inputs)``, and draw each bias uniformly in
    [-beta, beta]. The active regions of the neurons then tile the input hypercube.
    Used by the thesis for the semi-linear ANN (ch6 section 5.2).

    Parameters
    ----------
    n_inputs : int
        Inputs per neuron [1].
    n_hidden : int
        Sigmoid neurons [1].
    rng : numpy.random.Generator
        Source of randomness.

    Returns
    -------
    W : numpy.ndarray
        (n_hidden, n_inputs) weights [1, inputs normalised].
    b : numpy.ndarray
        (n_hidden,) biases [1].
    """
    n_inputs = require_int("n_inputs", n_inputs, minimum=1)
    n_hidden = require_int("n_hidden", n_hidden, minimum=0)
    if not isinstance(rng, np.random.Generator):
        raise PiezoTypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    beta = NW_FACTOR * n_hidden ** (1.0 / n_inputs)
    W = rng.uniform(-0.5, 0.5, size=(n_hidden, n_inputs))
    norms = np.linalg.norm(W, axis=1)
    norms[norms == 0.0] = 1.0
    W *= (beta / norms)[:, None]
    b = rng.uniform(-beta, beta, size=n_hidden)
    return W, b


def semilinear_forward(theta: np.ndarray, Xn: np.ndarray, n_linear: int, n_sigmoid: int):
    """Normalised network output for every row of the normalised regressors ``Xn``.

    Parameters
    ----------
    theta : numpy.ndarray
        Parameters in the training layout (module docstring).
    Xn : numpy.ndarray
        (n_samples, n_in) regressors scaled to [-1, 1] [1].
    n_linear, n_sigmoid : int
        Hidden neurons of each kind [1].

    Returns
    -------
    y_n : numpy.ndarray
        (n_samples,) normalised outputs [1].
    z_L : numpy.ndarray
        (n_samples, n_linear) linear-neuron outputs [1].
    h : numpy.ndarray
        (n_samples, n_sigmoid) tanh-neuron outputs [1].
    """
    lay = _layout_for(theta, Xn.shape[1], n_linear, n_sigmoid)
    P = lay.unpack(theta)
    z_L = Xn @ P["W_L"].T + P["b_L"]
    h = np.tanh(Xn @ P["W_N"].T + P["b_N"])
    y_n = z_L @ P["R"] + h @ P["S"] + P["b"]
    return y_n, z_L, h


def semilinear_jacobian(theta: np.ndarray, Xn: np.ndarray, n_linear: int, n_sigmoid: int,
                        z_L: np.ndarray | None = None, h: np.ndarray | None = None) -> np.ndarray:
    """Analytic Jacobian d y_n / d theta, shape (n_samples, len(theta)).

    ``dy/dW_L[j,i] = R_j x_i``, ``dy/db_L[j] = R_j``, ``dy/dW_N[j,i] = S_j (1 - h_j^2) x_i``,
    ``dy/db_N[j] = S_j (1 - h_j^2)``, ``dy/dR_j = z_L,j``, ``dy/dS_j = h_j``, ``dy/db = 1``.

    Parameters
    ----------
    theta, Xn, n_linear, n_sigmoid
        As :func:`semilinear_forward`.
    z_L, h : numpy.ndarray, optional
        The hidden outputs from :func:`semilinear_forward` at the same theta (recomputed
        when not given).
    """
    if z_L is None or h is None:
        _, z_L, h = semilinear_forward(theta, Xn, n_linear, n_sigmoid)
    lay = _layout_for(theta, Xn.shape[1], n_linear, n_sigmoid)
    P = lay.unpack(theta)
    sl = lay.slices()
    N, n = Xn.shape
    J = np.empty((N, lay.size))
    J[:, sl["W_L"]] = (P["R"][None, :, None] * Xn[:, None, :]).reshape(N, n_linear * n)
    J[:, sl["b_L"]] = P["R"][None, :]
    dh = (1.0 - h * h) * P["S"][None, :]
    J[:, sl["W_N"]] = (dh[:, :, None] * Xn[:, None, :]).reshape(N, n_sigmoid * n)
    J[:, sl["b_N"]] = dh
    J[:, sl["R"]] = z_L
    J[:, sl["S"]] = h
    J[:, sl["b"]] = 1.0
    return J


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def semilinear_offsets(params_flat):
    """Sizes and offsets of the flat layout: (n, nl, ns, xm, xg, yo, wl, bl, wn, bn, r, s, b)."""
    n = int(params_flat[1])
    nl = int(params_flat[2])
    ns = int(params_flat[3])
    xm = 4
    xg = 4 + n
    yo = 4 + 2 * n
    wl = yo + 2
    bl = wl + nl * n
    wn = bl + nl
    bn = wn + ns * n
    r = bn + ns
    s = r + nl
    b = s + ns
    return n, nl, ns, xm, xg, yo, wl, bl, wn, bn, r, s, b


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def semilinear_gradient(params_flat, phi, dfdphi, dfdq):
    """Network output for one raw regressor row and, if asked, its derivatives (ch6 eq 23).

    With x_i = g_i (phi_i - m_i) - 1, linear neurons z_j = bl_j + wl_j . x and
    sigmoid neurons t_j = tanh(bn_j + wn_j . x), the output is
    y0 + y1 (b + sum_j r_j z_j + sum_j s_j t_j + 1).

    Parameters
    ----------
    params_flat : numpy.ndarray
        Flat parameters in the module's layout (``SemiLinearANN.to_flat()``).
    phi : numpy.ndarray
        Regressor row of length n, in the units seen at fit [units of the regressors].
    dfdphi : numpy.ndarray
        d f / d phi is written here (length n) [unit of y / units of the regressors];
        a length-0 array skips every derivative (then this is the plain evaluation).
    dfdq : numpy.ndarray
        d f / d theta, theta the network weights in the flat order
        [wl, bl, wn, bn, r, s, b] (:meth:`SemiLinearANN.refinable_indices`).

    Returns
    -------
    float
        Output [unit of y]. No validation, no allocation (hot-loop kernel).
    """
    n, nl, ns, xm, xg, yo, wl, bl, wn, bn, r, s, b = semilinear_offsets(params_flat)
    grad = dfdq.shape[0] > 0
    y1 = params_flat[yo + 1]
    # theta offsets (relative to wl)
    q_bl = nl * n
    q_wn = q_bl + nl
    q_bn = q_wn + ns * n
    q_r = q_bn + ns
    q_s = q_r + nl
    q_b = q_s + ns
    if grad:
        for i in range(n):
            dfdphi[i] = 0.0
    acc = params_flat[b]
    for j in range(nl):
        z = params_flat[bl + j]
        for i in range(n):
            xi = params_flat[xg + i] * (phi[i] - params_flat[xm + i]) - 1.0
            z += params_flat[wl + j * n + i] * xi
        rj = params_flat[r + j]
        acc += rj * z
        if grad:
            for i in range(n):
                xi = params_flat[xg + i] * (phi[i] - params_flat[xm + i]) - 1.0
                dfdq[j * n + i] = y1 * rj * xi
                dfdphi[i] += y1 * rj * params_flat[wl + j * n + i] * params_flat[xg + i]
            dfdq[q_bl + j] = y1 * rj
            dfdq[q_r + j] = y1 * z
    for j in range(ns):
        z = params_flat[bn + j]
        for i in range(n):
            xi = params_flat[xg + i] * (phi[i] - params_flat[xm + i]) - 1.0
            z += params_flat[wn + j * n + i] * xi
        t = math.tanh(z)
        acc += params_flat[s + j] * t
        if grad:
            dz = y1 * params_flat[s + j] * (1.0 - t * t)
            for i in range(n):
                xi = params_flat[xg + i] * (phi[i] - params_flat[xm + i]) - 1.0
                dfdq[q_wn + j * n + i] = dz * xi
                dfdphi[i] += dz * params_flat[wn + j * n + i] * params_flat[xg + i]
            dfdq[q_bn + j] = dz
            dfdq[q_s + j] = y1 * t
    if grad:
        dfdq[q_b] = y1
    return params_flat[yo] + y1 * (acc + 1.0)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def semilinear_eval(params_flat, phi):
    """One network output for one raw regressor row (normalisation included) [unit of y].

    :func:`semilinear_gradient` without derivatives (the one written evaluation of the network).
    """
    return semilinear_gradient(params_flat, phi, phi[0:0], phi[0:0])


@njit(cache=True)
def semilinear_eval_rows(params_flat, X, out):
    """Apply :func:`semilinear_eval` to every row of ``X`` (n_samples, n) into ``out``."""
    for k in range(X.shape[0]):
        out[k] = semilinear_eval(params_flat, X[k])
    return out


#: Rows per block of :func:`semilinear_normal` (the block's Jacobian is NORMAL_BLOCK x n_theta).
NORMAL_BLOCK = 128


@njit(cache=True, nogil=True)
def semilinear_cost(params_flat, X, t):
    """``0.5 * sum((f(X_k) - t_k)^2)`` over the rows of X [unit of y squared]; inf if not finite."""
    c = 0.0
    for k in range(X.shape[0]):
        r = semilinear_eval(params_flat, X[k]) - t[k]
        c += r * r
    if not math.isfinite(c):
        return math.inf
    return 0.5 * c


class OneStepPass(NamedTuple):
    """Where a pass over the rows of the one-step Jacobian stands between chunks (:func:`semilinear_rows`):
    ``pos`` int64 (1,) the next row, ``cost`` (1,) the sum of squared residuals so far [unit of y squared],
    ``dfdphi`` (n_features,) and ``dfdq`` (n_theta,) scratch, ``tile`` (TILE_ROWS, n_theta) the rows
    :func:`~piezohybrid.ident.normal.chunk_store` stages."""

    pos: np.ndarray
    cost: np.ndarray
    dfdphi: np.ndarray
    dfdq: np.ndarray
    tile: np.ndarray


@njit(cache=True, nogil=True)
def semilinear_rows(params_flat, X, t, st, JTs, rs):
    """The next rows of the one-step fit's Jacobian and residuals, in the chunk layout of
    :func:`~piezohybrid.ident.normal.normal_add_chunk` (row q: ``JTs[q // B, :, q % B]``, ``rs[q // B, q % B]``).

    ``r_k = f(X_k) - t_k`` and ``J_kc = d f(X_k) / d theta_c`` (theta the network weights,
    :func:`semilinear_gradient`'s ``dfdq``) [unit of y per unit of theta]. Continues from ``st``
    (:class:`OneStepPass`); returns the rows written (fewer than the chunk holds only at the end).
    """
    B = JTs.shape[2]
    a = st.pos[0]
    m = min(JTs.shape[0] * B, X.shape[0] - a)
    cost = st.cost[0]
    for q in range(m):
        r = semilinear_gradient(params_flat, X[a + q], st.dfdphi, st.dfdq) - t[a + q]
        cost += r * r
        chunk_store(JTs, rs, st.tile, q, st.dfdq, r)
    chunk_flush(JTs, st.tile, m)
    st.pos[0] = a + m
    st.cost[0] = cost
    return m


def semilinear_normal(params_flat, X, t, A, g, block, pipeline: NormalPipeline | None = None) -> float:
    """Normal equations of the one-step fit, blockwise: ``A = J^T J``, ``g = J^T r`` written in place; returns
    the cost ``0.5 sum r^2`` [unit of y squared].

    The Jacobian (:func:`semilinear_rows`) is formed and added ``block`` rows at a time
    (:class:`~piezohybrid.ident.normal.NormalPipeline`, one given to keep its buffers between calls, on one or
    two threads with the same bits), so the full (n_samples, n_theta) matrix is never held.
    """
    pipe = NormalPipeline(A.shape[0], block, rows=X.shape[0]) if pipeline is None else pipeline
    st = OneStepPass(np.zeros(1, dtype=np.int64), np.zeros(1), np.empty(X.shape[1]), np.empty(A.shape[0]),
                     np.empty((TILE_ROWS, A.shape[0])))
    An, gn = pipe.run(lambda JTs, rs: semilinear_rows(params_flat, X, t, st, JTs, rs))
    A[:, :] = An
    g[:] = gn
    return 0.5 * float(st.cost[0])


# ----------------------------------------------------------------------------- early stopping

class EarlyStopping:
    """Track the best validation error; say when ``patience`` epochs passed without a new best.

    Parameters
    ----------
    patience : int
        Epochs without a strictly lower validation error before stopping [1].
    """

    def __init__(self, patience: int):
        self.patience = require_int("patience", patience, minimum=1)
        self.best_value = math.inf
        self.best_epoch = -1
        self.best_params: np.ndarray | None = None
        self.wait = 0

    def update(self, epoch: int, value: float, params: np.ndarray) -> bool:
        """Record epoch ``epoch``'s validation error ``value``; return True to stop."""
        if value < self.best_value:
            self.best_value = float(value)
            self.best_epoch = int(epoch)
            self.best_params = np.array(params, dtype=np.float64, copy=True)
            self.wait = 0
        else:
            self.wait += 1
        return self.wait >= self.patience


def _train(theta0, Xn, yn, val_fn, nl, ns, max_epochs, patience, mu0, y_half, progress):
    """One Levenberg-Marquardt training run from theta0 on normalised rows (compiled normal equations).

    ``val_fn(theta)``: the validation error of theta [unit of y] for early stopping, or None.
    Returns the kept parameters (best validation epoch, or the last one), the RMSE histories
    [unit of y], the kept and the last epoch and the stop reason.
    """
    n = Xn.shape[1]
    has_val = val_fn is not None
    nq = theta0.size
    flat = unit_flat(theta0, n, nl, ns)
    off = flat.size - nq
    A = np.empty((nq, nq))
    g = np.empty(nq)

    def at(theta):
        flat[off:] = theta
        return flat

    def cost_fn(theta):
        f = flat.copy()  # its own copy: two trial steps may run at once (parallel_trials)
        f[off:] = theta
        return semilinear_cost(f, Xn, yn)

    pipe = NormalPipeline(nq, NORMAL_BLOCK, rows=Xn.shape[0])

    def normal_fn(theta):
        semilinear_normal(at(theta), Xn, yn, A, g, NORMAL_BLOCK, pipe)
        return A, g

    def val_rmse(theta):
        v = float(val_fn(theta))
        return v if math.isfinite(v) else math.inf

    n_train = Xn.shape[0]
    train_err = [y_half * math.sqrt(2.0 * cost_fn(theta0) / n_train)]
    val_err: list[float] = []
    stopper = EarlyStopping(patience) if has_val else None
    if has_val:
        val_err.append(val_rmse(theta0))
        stopper.update(0, val_err[0], theta0)
    stopped = {"patience": False}

    def callback(k, theta, cost):
        train_err.append(y_half * math.sqrt(2.0 * cost / n_train))
        if not has_val:
            return False
        val_err.append(val_rmse(theta))
        if stopper.update(k, val_err[-1], theta):
            stopped["patience"] = True
            return True
        return False

    res = levenberg_marquardt_normal(cost_fn, normal_fn, theta0, max_iter=max_epochs, mu0=mu0,
                                     callback=callback, damping="levenberg", progress=progress, parallel_trials=True)
    return {
        "params": stopper.best_params if has_val else res.p,
        "best_epoch": stopper.best_epoch if has_val else res.n_iter,
        "n_epochs": res.n_iter,
        "stop_reason": (f"patience: {patience} epochs without a better validation error" if stopped["patience"]
                        else res.message),
        "train_error": np.asarray(train_err),
        "val_error": np.asarray(val_err),
    }


def _run_starts(train_one, starts: list) -> list:
    """``train_one(i, theta0)`` for every start; several starts run in threads (the kernels release the GIL).

    Each start depends on its own initial weights only, so the results do not depend on the
    order the threads finish in. Each thread runs in a copy of the caller's context, so a time cap
    around the fit (:func:`~piezohybrid.ident.fitprogress.fit_time_cap`) stops every start.
    """
    if len(starts) == 1:
        return [train_one(0, starts[0])]
    workers = min(len(starts), os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(contextvars.copy_context().run, train_one, i, th) for i, th in enumerate(starts)]
        return [f.result() for f in futures]


# ----------------------------------------------------------------------------- estimator

def _minmax(A: np.ndarray):
    lo = A.min(axis=0)
    span = A.max(axis=0) - lo
    return lo, span


def _make_rng(seed) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng(require_int("seed", seed, minimum=0))


class SemiLinearANN:
    """Semi-linear ANN (ch6 eq 23): linear and tanh hidden neurons in parallel, linear output.

    Parameters
    ----------
    n_sigmoid : int
        Tanh hidden neurons, >= 0 [1].
    n_linear : int
        Linear hidden neurons, >= 0 (n_sigmoid + n_linear >= 1) [1].
    max_epochs : int
        Maximum Levenberg-Marquardt iterations [1].
    patience : int
        Epochs without a better validation error before stopping (used only with
        validation data) [1].
    mu0 : float
        Initial Levenberg-Marquardt damping [1].
    seed : int, numpy.random.Generator or None
        Randomness of the initial weights.
    n_starts : int
        Independent starts (initial weights drawn one after the other from ``seed``), run
        in parallel threads; the one with the lowest validation error (training error
        without validation data) is kept. Deterministic for a given integer seed [1].
    validation_fraction : float
        Without validation data, the last fraction of the rows is held out for early
        stopping (0: train on every row, no early stopping) [1].

    Attributes
    ----------
    params_ : numpy.ndarray
        Trained parameters in the training layout (module docstring).
    n_features_in_ : int
        Regressor columns seen at fit.
    n_linear_, n_sigmoid_ : int
        Hidden neurons of each kind at fit [1].
    x_min_, x_gain_ : numpy.ndarray
        Input normalisation [units of the regressors], [1 / units of the regressors].
    y_min_, y_half_ : float
        Output normalisation [unit of y].
    train_error_ : numpy.ndarray
        RMSE on the training data per epoch, index 0 = initial weights [unit of y].
    val_error_ : numpy.ndarray
        RMSE on the validation data per epoch (empty without validation data) [unit of y].
    best_epoch_ : int
        Epoch whose weights were kept (best validation, or the last epoch) [1].
    n_epochs_ : int
        Epochs run [1].
    stop_reason_ : str
        Why training stopped.
    best_start_ : int
        Index of the start kept [1].
    start_scores_ : numpy.ndarray
        Validation (or training) RMSE of each start's kept weights [unit of y].
    """

    def __init__(self, n_sigmoid: int = 5, n_linear: int = 1, max_epochs: int = 200,
                 patience: int = 10, mu0: float = 1e-3, seed=None, *, n_starts: int = 1,
                 validation_fraction: float = 0.0):
        self.n_sigmoid = n_sigmoid
        self.n_linear = n_linear
        self.max_epochs = max_epochs
        self.patience = patience
        self.mu0 = mu0
        self.seed = seed
        self.n_starts = n_starts
        self.validation_fraction = validation_fraction

    # -- validation helpers
    def _check_hyper(self):
        ns = require_int("n_sigmoid", self.n_sigmoid, minimum=0)
        nl = require_int("n_linear", self.n_linear, minimum=0)
        if ns + nl < 1:
            raise PiezoValueError(
                f"n_sigmoid + n_linear: expected at least one hidden neuron, got {ns} + {nl}"
            )
        max_epochs = require_int("max_epochs", self.max_epochs, minimum=0)
        patience = require_int("patience", self.patience, minimum=1)
        mu0 = require_positive("mu0", self.mu0)
        if not (self.seed is None or isinstance(self.seed, np.random.Generator)):
            require_int("seed", self.seed, minimum=0)
        require_int("n_starts", self.n_starts, minimum=1)
        vf = self.validation_fraction
        if isinstance(vf, bool) or not isinstance(vf, (int, float, np.floating)) or not 0.0 <= float(vf) < 0.9:
            raise PiezoValueError(f"validation_fraction: expected a number in [0, 0.9), got {vf!r}")
        return ns, nl, max_epochs, patience, mu0

    def _check_fitted(self):
        if not hasattr(self, "params_"):
            raise PiezoValueError(
                "SemiLinearANN: expected a fitted model (call fit or from_dict first), got an unfitted one"
            )

    def _normalise(self, X: np.ndarray) -> np.ndarray:
        return self.x_gain_ * (X - self.x_min_) - 1.0

    # -- fitting
    def fit(self, X, y, X_val=None, y_val=None, *, progress=None, monitor=None) -> "SemiLinearANN":
        """Train on regressors X (n_samples, n_features) and target y.

        Parameters
        ----------
        X : array_like
            Training regressors [their own units].
        y : array_like
            Training target [unit of y].
        X_val, y_val : array_like, optional
            Validation data for early stopping (both or neither) [same units]. Without them
            and with ``validation_fraction > 0``, the last rows of X, y are held out instead.
        progress : callable, str or None
            Per-epoch report: a callable given a :class:`~piezohybrid.ident.lm.LMProgress`,
            or a mode of :class:`~piezohybrid.report.progress.Progress` ("auto", "bar",
            "lines", "quiet"; on stderr); None (default) reports nothing. With several
            starts, the first start reports.
        monitor : callable, optional
            ``monitor(flat) -> error`` [unit of y], the validation error of the network
            whose flat parameters (:meth:`to_flat` layout) are ``flat``, for early
            stopping in place of the one-step error on validation rows (e.g. the free-run
            error of the NARX model on held-out records, :mod:`~piezohybrid.ident.fastfit`).
            Called from several threads at once when ``n_starts > 1``.
        """
        ns, nl, max_epochs, patience, mu0 = self._check_hyper()
        X = check_matrix("X", X)
        y = check_target("y", y, X.shape[0])
        if (X_val is None) != (y_val is None):
            raise PiezoValueError(
                "X_val, y_val: expected both or neither, got "
                f"X_val={'None' if X_val is None else 'an array'}, y_val={'None' if y_val is None else 'an array'}"
            )
        has_val = X_val is not None
        if has_val:
            X_val = check_matrix("X_val", X_val, X.shape[1])
            y_val = check_target("y_val", y_val, X_val.shape[0])

        n = X.shape[1]
        self._fit_normalisation(X, y)
        self.n_features_in_ = n
        self.n_linear_, self.n_sigmoid_ = nl, ns
        Xn = np.ascontiguousarray(self._normalise(X))
        yn = np.ascontiguousarray((y - self.y_min_) / self.y_half_ - 1.0)
        n_tail = int(round(float(self.validation_fraction) * X.shape[0])) if not has_val else 0
        if n_tail > 0:
            if X.shape[0] - n_tail < 2:
                raise PiezoValueError(f"validation_fraction: expected at least 2 training rows left, got "
                                      f"{X.shape[0] - n_tail} of {X.shape[0]}")
            Xn_val, yn_val = Xn[-n_tail:], yn[-n_tail:]
            Xn, yn = Xn[:-n_tail], yn[:-n_tail]
            has_val = True
        elif has_val:
            Xn_val = np.ascontiguousarray(self._normalise(X_val))
            yn_val = np.ascontiguousarray((y_val - self.y_min_) / self.y_half_ - 1.0)
        else:
            Xn_val = yn_val = None

        if monitor is not None and not callable(monitor):
            raise PiezoTypeError(f"monitor: expected a callable or None, got {monitor!r}")
        head = np.concatenate([[SEMILINEAR_KIND, n, nl, ns], self.x_min_, self.x_gain_, [self.y_min_, self.y_half_]])
        if monitor is not None:
            def val_fn(theta):
                return monitor(np.concatenate([head, theta]))
        elif has_val:
            def val_fn(theta):
                c = semilinear_cost(unit_flat(theta, n, nl, ns), Xn_val, yn_val)
                return self.y_half_ * math.sqrt(2.0 * c / Xn_val.shape[0]) if math.isfinite(c) else math.inf
        else:
            val_fn = None
        has_val = val_fn is not None
        rng = _make_rng(self.seed)
        starts = [self._initial_theta(n, nl, ns, rng) for _ in range(self.n_starts)]
        report, close = lm_progress(progress, "semilinear fit", max_epochs)
        try:
            runs = _run_starts(lambda i, th: _train(th, Xn, yn, val_fn, nl, ns, max_epochs, patience,
                                                    mu0, self.y_half_, report if i == 0 else None), starts)
        finally:
            close()
        # the start with the lowest validation error (training error without validation); ties: lowest index
        scores = [r["val_error"][r["best_epoch"]] if has_val else r["train_error"][-1] for r in runs]
        best = int(np.argmin(np.where(np.isfinite(scores), scores, np.inf)))
        run = runs[best]
        self.params_ = run["params"]
        self.best_epoch_ = run["best_epoch"]
        self.n_epochs_ = run["n_epochs"]
        self.stop_reason_ = run["stop_reason"]
        self.train_error_ = run["train_error"]
        self.val_error_ = run["val_error"]
        self.best_start_ = best
        self.start_scores_ = np.asarray(scores, dtype=np.float64)
        return self

    def _fit_normalisation(self, X: np.ndarray, y: np.ndarray) -> None:
        """Min-max scaling of each regressor and of the target to [-1, 1] (module docstring)."""
        x_min, x_span = _minmax(X)
        self.x_min_ = x_min
        self.x_gain_ = np.where(x_span > 0.0, 2.0 / np.where(x_span > 0.0, x_span, 1.0), 1.0)
        y_span = float(y.max() - y.min())
        self.y_min_ = float(y.min())
        self.y_half_ = y_span / 2.0 if y_span > 0.0 else 1.0

    def _initial_theta(self, n: int, nl: int, ns: int, rng: np.random.Generator) -> np.ndarray:
        lay = _Layout(n, nl, ns)
        sl = lay.slices()
        theta = np.zeros(lay.size)
        W_N, b_N = nguyen_widrow(n, ns, rng)
        theta[sl["W_N"]] = W_N.ravel()
        theta[sl["b_N"]] = b_N
        theta[sl["W_L"]] = rng.uniform(-0.5, 0.5, size=nl * n)
        theta[sl["b_L"]] = rng.uniform(-0.5, 0.5, size=nl)
        theta[sl["R"]] = rng.uniform(-0.5, 0.5, size=nl)
        theta[sl["S"]] = rng.uniform(-0.5, 0.5, size=ns)
        theta[sl["b"]] = 0.0
        return theta

    # -- prediction
    def predict(self, X) -> np.ndarray:
        """Outputs for the regressor rows of X [unit of y] (one-step prediction)."""
        self._check_fitted()
        X = check_matrix("X", X, self.n_features_in_)
        return semilinear_eval_rows(self.to_flat(), X, np.empty(X.shape[0]))

    @property
    def weights_(self) -> dict:
        """The trained weights by name (W_L, b_L, W_N, b_N, R, S, b), normalised units [1]."""
        self._check_fitted()
        return _Layout(self.n_features_in_, self.n_linear_, self.n_sigmoid_).unpack(self.params_.copy())

    def to_flat(self) -> np.ndarray:
        """Flat float64 parameters for :func:`semilinear_eval` (layout in the module docstring)."""
        self._check_fitted()
        n = self.n_features_in_
        head = np.array([SEMILINEAR_KIND, n, self.n_linear_, self.n_sigmoid_], dtype=np.float64)
        return np.concatenate([head, self.x_min_, self.x_gain_, [self.y_min_, self.y_half_], self.params_])

    def refinable_indices(self) -> np.ndarray:
        """Indices into :meth:`to_flat` of the network weights theta (:func:`semilinear_gradient`'s ``dfdq``).

        The input/output scaling is not among them.
        """
        flat = self.to_flat()
        return np.arange(flat.size - self.params_.size, flat.size)

    def with_flat(self, flat) -> "SemiLinearANN":
        """A fitted copy whose network weights are those of the flat parameters ``flat`` (same layout)."""
        out = copy.deepcopy(self)
        out.params_ = np.array(flat[len(flat) - self.params_.size:], dtype=np.float64)
        return out

    # -- serialisation
    def to_dict(self) -> dict:
        """JSON-safe description: hyperparameters, normalisation, weights, training history."""
        self._check_fitted()
        ns, nl, max_epochs, patience, mu0 = self._check_hyper()
        seed = self.seed if (self.seed is None or isinstance(self.seed, (int, np.integer))) else None
        return {
            "model": "SemiLinearANN",
            "format_version": _FORMAT_VERSION,
            "hyperparameters": {
                "n_sigmoid": ns, "n_linear": nl, "max_epochs": max_epochs,
                "patience": patience, "mu0": mu0, "seed": None if seed is None else int(seed),
                # written only when not the default, so files of default fits stay readable by older versions
                **({"n_starts": int(self.n_starts)} if self.n_starts != 1 else {}),
                **({"validation_fraction": float(self.validation_fraction)} if self.validation_fraction else {}),
            },
            "activation": "tanh",
            "n_features_in": int(self.n_features_in_),
            "n_linear_fitted": int(self.n_linear_),
            "n_sigmoid_fitted": int(self.n_sigmoid_),
            "x_min": [float(v) for v in self.x_min_],
            "x_gain": [float(v) for v in self.x_gain_],
            "y_min": float(self.y_min_),
            "y_half": float(self.y_half_),
            "params": [float(v) for v in self.params_],
            "train_error": [float(v) for v in self.train_error_],
            "val_error": [float(v) for v in self.val_error_],
            "best_epoch": int(self.best_epoch_),
            "n_epochs": int(self.n_epochs_),
            "stop_reason": str(self.stop_reason_),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "SemiLinearANN":
        """Rebuild a fitted model from :meth:`to_dict` output."""
        require_model_dict(d, "SemiLinearANN", _FORMAT_VERSION)
        if d.get("activation", "tanh") != "tanh":
            raise PiezoValueError(f"d['activation']: expected 'tanh', got {d.get('activation')!r}")
        try:
            model = cls(**d["hyperparameters"])
            model._check_hyper()
            n = int(d["n_features_in"])
            nl, ns = int(d["n_linear_fitted"]), int(d["n_sigmoid_fitted"])
            if n < 1 or nl < 0 or ns < 0:
                raise ValueError(f"negative sizes n={n}, n_linear={nl}, n_sigmoid={ns}")
            arrays = {k: np.asarray(d[k], dtype=np.float64) for k in ("x_min", "x_gain", "params")}
            y_min, y_half = float(d["y_min"]), float(d["y_half"])
            train_error = np.asarray(d.get("train_error", []), dtype=np.float64)
            val_error = np.asarray(d.get("val_error", []), dtype=np.float64)
            best_epoch, n_epochs = int(d.get("best_epoch", 0)), int(d.get("n_epochs", 0))
            stop_reason = str(d.get("stop_reason", ""))
        except (KeyError, TypeError, ValueError) as exc:
            raise PiezoValueError(
                f"d: expected a complete SemiLinearANN description, got an error reading it: {exc!r}"
            ) from None
        expected = {"x_min": (n,), "x_gain": (n,), "params": (_Layout(n, nl, ns).size,)}
        for k, shape in expected.items():
            if arrays[k].shape != shape or not np.all(np.isfinite(arrays[k])):
                raise PiezoValueError(
                    f"d['{k}']: expected {shape[0]} finite values, got shape {arrays[k].shape}"
                )
        if not (math.isfinite(y_min) and math.isfinite(y_half) and y_half > 0.0):
            raise PiezoValueError(f"d['y_min'], d['y_half']: expected finite values, y_half > 0, got {y_min!r}, {y_half!r}")
        model.n_features_in_ = n
        model.n_linear_, model.n_sigmoid_ = nl, ns
        model.x_min_, model.x_gain_, model.params_ = arrays["x_min"], arrays["x_gain"], arrays["params"]
        model.y_min_, model.y_half_ = y_min, y_half
        model.train_error_, model.val_error_ = train_error, val_error
        model.best_epoch_, model.n_epochs_, model.stop_reason_ = best_epoch, n_epochs, stop_reason
        return model
