"""Free-run stability of NARX models: domain clamping, output-error refinement, ARX poles.

A NARX map fitted one step ahead (series-parallel, ch4.2 eq 15) is only asked
to be right where measured output lags are fed in. In free run (ch4.2 eq 16)
its own outputs are fed back, so two things that the one-step fit never sees
decide whether the simulation stays bounded:

* the *dynamics of the output recursion*: for an ARX map, the roots of
  ``z^r_y - a_1 z^(r_y-1) - ... - a_r_y`` (``a_i`` the weights of ``y[k-i]``)
  must lie inside the unit circle (:func:`arx_poles`);
* the *domain* of the map: outside the box of its training regressors a
  Sugeno map is extrapolated by the consequent of the nearest rule and an ANN
  by its linear neurons, with nothing to bound them.

This module provides, for any :class:`~piezohybrid.ident.narx.NarxModel`:

* :func:`regressor_box`: the per-feature range [lo, hi] of the one-step
  regressors of the training records (the model's domain);
* :func:`narx_run_box` / :func:`narx_step_box`: the compiled prediction loop
  of :func:`~piezohybrid.ident.narx.narx_run` with every regressor clipped to
  that box before the map is evaluated (a property of the model's domain: the
  map is never evaluated where it has no data); and the
  :class:`DomainClampedNarx` wrapper with the ``predict`` API of NarxModel;
* :func:`refine_output_error`: simulation-error (output-error) refinement.
  After the one-step fit the map's linear-in-output parameters (ARX weights,
  semi-linear ANN weights, Sugeno consequents) are refined by
  Levenberg-Marquardt (:func:`~piezohybrid.ident.lm.levenberg_marquardt`)
  to minimise the sum of squared free-run errors over the training records,
  which is the criterion the model is used under (ch4.2 sec 4.2). The
  simulation horizon is lengthened in stages (reset to the measured outputs
  every h samples, h = 5, 20, ... then free run), so a one-step fit whose
  free run diverges is a valid starting point (multiple shooting).
  The Jacobian comes from forward sensitivities carried along the
  prediction in one compiled pass (every map kind), or by
  forward differences, one compiled simulation per parameter (parallel over
  parameters), for the other maps.

Units: every signal in the units the model was fitted in (the ch4 data: u in
V, y in um); the box in those units; errors in output units.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from numba import njit, prange

from piezohybrid.errors import (PiezoTypeError, PiezoValueError, require_choice, require_finite, require_int,
                               require_positive)
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.lm import levenberg_marquardt
from piezohybrid.ident.narx import NarxModel, SugenoEstimator, narx_run_box, narx_step_box
from piezohybrid.ident.regressors import (build_regressors, normaliser_apply, regressor_fill, regressor_push,
                                         regressor_push_input, regressor_push_output, stack_exog)
from piezohybrid.ident.semilinear import SemiLinearANN, semilinear_offsets
from piezohybrid.ident.sugeno import SugenoFIS, sugeno_offsets

__all__ = [
    "arx_poles",
    "regressor_box",
    "narx_step_box",
    "narx_run_box",
    "DomainClampedNarx",
    "RefineResult",
    "refinable_indices",
    "refine_output_error",
    "simulation_residuals",
]

DEFAULT_HORIZONS = (5, 20, 100, 500, None)


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True)
def _residuals_kernel(params, xnorm, ynorm, lo, hi, ispec, fspec, U, Y, E, starts, first, horizon, scratch, res):
    """Simulation errors of all records, concatenated: res = (prediction - y)[first:] per record."""
    j = 0
    for i in range(starts.shape[0] - 1):
        a, b = starts[i], starts[i + 1]
        narx_run_box(params, xnorm, ynorm, lo, hi, ispec, fspec, U[a:b], Y[a:b], E[a:b], first, horizon,
                     scratch[a:b])
        for k in range(a + first, b):
            res[j] = scratch[k] - Y[k]
            j += 1


@njit(cache=True, parallel=True)
def _fd_jacobian_kernel(params, idx, steps, r0, xnorm, ynorm, lo, hi, ispec, fspec, U, Y, E, starts, first,
                        horizon, J):
    """Forward-difference Jacobian d res / d params[idx[c]] into the columns of J."""
    for c in prange(idx.shape[0]):
        p = params.copy()
        p[idx[c]] += steps[c]
        scratch = np.empty(U.shape[0])
        col = np.empty(r0.shape[0])
        _residuals_kernel(p, xnorm, ynorm, lo, hi, ispec, fspec, U, Y, E, starts, first, horizon, scratch, col)
        for m in range(r0.shape[0]):
            J[m, c] = (col[m] - r0[m]) / steps[c]


@njit(cache=True, inline="always")
def _semilinear_gradient(params, phi, dfdphi, dfdq):
    """Value, d f / d phi and d f / d theta of the semi-linear ANN (ch6 eq 23), theta = its network weights.

    With x_i = g_i (phi_i - m_i) - 1, linear neurons z_j = bl_j + wl_j . x and
    sigmoid neurons t_j = tanh(bn_j + wn_j . x), the output is
    y0 + y1 (b + sum_j r_j z_j + sum_j s_j t_j + 1); theta in the flat order
    [wl, bl, wn, bn, r, s, b] (``SemiLinearANN.to_flat()``).
    """
    n, nl, ns, xm, xg, yo, wl, bl, wn, bn, r, s, b = semilinear_offsets(params)
    y1 = params[yo + 1]
    # theta offsets (relative to wl)
    q_bl = nl * n
    q_wn = q_bl + nl
    q_bn = q_wn + ns * n
    q_r = q_bn + ns
    q_s = q_r + nl
    q_b = q_s + ns
    for i in range(n):
        dfdphi[i] = 0.0
    acc = params[b]
    for j in range(nl):
        z = params[bl + j]
        for i in range(n):
            z += params[wl + j * n + i] * (params[xg + i] * (phi[i] - params[xm + i]) - 1.0)
        acc += params[r + j] * z
        rj = params[r + j]
        for i in range(n):
            xi = params[xg + i] * (phi[i] - params[xm + i]) - 1.0
            dfdq[j * n + i] = y1 * rj * xi
            dfdphi[i] += y1 * rj * params[wl + j * n + i] * params[xg + i]
        dfdq[q_bl + j] = y1 * rj
        dfdq[q_r + j] = y1 * z
    for j in range(ns):
        z = params[bn + j]
        for i in range(n):
            z += params[wn + j * n + i] * (params[xg + i] * (phi[i] - params[xm + i]) - 1.0)
        t = math.tanh(z)
        acc += params[s + j] * t
        dz = y1 * params[s + j] * (1.0 - t * t)
        for i in range(n):
            xi = params[xg + i] * (phi[i] - params[xm + i]) - 1.0
            dfdq[q_wn + j * n + i] = dz * xi
            dfdphi[i] += dz * params[wn + j * n + i] * params[xg + i]
        dfdq[q_bn + j] = dz
        dfdq[q_s + j] = y1 * t
    dfdq[q_b] = y1
    return params[yo] + y1 * (acc + 1.0)


@njit(cache=True, inline="always")
def _map_gradient(params, phi, dfdphi, dfdq):
    """Value f(phi) of an ARX or Sugeno map, d f / d phi into ``dfdphi`` and d f / d theta into ``dfdq``.

    theta are the refinable parameters of :func:`refinable_indices`: ARX the
    intercept then the weights; Sugeno the consequents rule by rule, each
    [q_r1 .. q_rn, q_r0]. For the Sugeno map (ch4.2 eq 9) with normalised
    firing strengths wb_r and rule outputs f_r:
    d f / d phi_j = sum_r wb_r (q_rj + a_rj (f_r - f)), a_rj = -(phi_j - c_rj) / s_rj^2,
    and d f / d q_rj = wb_r phi_j (wb_r for the constant).
    """
    nf = phi.shape[0]
    if params[0] == 2.0:
        return _semilinear_gradient(params, phi, dfdphi, dfdq)
    if params[0] == 1.0:  # ARX: f = c + w . phi
        acc = params[2]
        dfdq[0] = 1.0
        for j in range(nf):
            w = params[3 + j]
            acc += w * phi[j]
            dfdphi[j] = w
            dfdq[1 + j] = phi[j]
        return acc
    fis = params[1:]  # the FIS layout behind the kind code
    n, nr, oc, os_, oq = sugeno_offsets(fis)
    zmax = -np.inf
    for r in range(nr):
        z = 0.0
        for j in range(n):
            t = (phi[j] - fis[oc + r * n + j]) / fis[os_ + r * n + j]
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
        fr = fis[oq + r * (n + 1) + n]
        for j in range(n):
            fr += fis[oq + r * (n + 1) + j] * phi[j]
        fbar += wb * fr
        dfdq[r * (n + 1)] = wb
        dfdq[r * (n + 1) + n] = fr  # scratch: the rule output
    for j in range(n):
        dfdphi[j] = 0.0
    for r in range(nr):
        wb = dfdq[r * (n + 1)]
        fr = dfdq[r * (n + 1) + n]
        for j in range(n):
            sg = fis[os_ + r * n + j]
            a = -(phi[j] - fis[oc + r * n + j]) / (sg * sg)
            dfdphi[j] += wb * (fis[oq + r * (n + 1) + j] + a * (fr - fbar))
        for j in range(n):
            dfdq[r * (n + 1) + j] = wb * phi[j]
        dfdq[r * (n + 1) + n] = wb
    return fbar


@njit(cache=True)
def _sensitivity_jacobian_kernel(params, xnorm, ynorm, lo, hi, ispec, fspec, U, Y, E, starts, first, horizon, J):
    """d res / d theta of :func:`_residuals_kernel` by forward sensitivities, one pass (ARX, Sugeno or ANN map).

    Along the prediction the sensitivity of every fed-back output is carried:
    d y^(k) / d theta = (d f / d theta + sum_i d f / d phi_i * scale_i * S_i) / a,
    over the regressor entries i that hold a predicted output (the output lags,
    and y_ex, the output at the last input extremum), with S_i their
    sensitivities, ``scale_i`` their normalisation (zero where the training box
    clips them) and ``a`` the output normalisation. The extremum detector's
    decisions depend on the input alone, so y_ex only copies a past output: its
    sensitivity is copied with it (the candidate's when the detector takes a new
    candidate, the candidate's when it confirms a turning point). A reset to the
    measured outputs (``horizon``) zeroes every carried sensitivity.
    """
    n_u = ispec[0]
    ry = ispec[1]
    use_uex = ispec[3] != 0
    use_yex = ispec[4] != 0
    nf = ispec[6]
    e = ispec[7]
    ly = ispec[9]
    off_ext = ispec[10]
    off = ispec[13]
    j_yex = n_u + ry + (1 if use_uex else 0)
    P = J.shape[1]
    S = np.zeros((ly, P))  # sensitivities of the output buffer, newest first
    s_cand = np.zeros(P)
    s_yex = np.zeros(P)
    snew = np.empty(P)
    dfdphi = np.empty(nf)
    dfdq = np.empty(P)
    clip = np.ones(nf)
    has_box = lo.shape[0] == nf
    row = 0
    for rec in range(starts.shape[0] - 1):
        a0, b0 = starts[rec], starts[rec + 1]
        true_state = np.zeros(ispec[14])
        for k in range(a0, a0 + first):
            regressor_push(true_state, ispec, fspec, U[k], Y[k], E[k])
        sim = true_state.copy()
        S[:, :] = 0.0
        s_cand[:] = 0.0
        s_yex[:] = 0.0
        for k in range(a0 + first, b0):
            if horizon > 0 and (k - a0 - first) % horizon == 0:
                sim[:] = true_state
                S[:, :] = 0.0
                s_cand[:] = 0.0
                s_yex[:] = 0.0
            regressor_push_input(sim, ispec, fspec, U[k], E[k])
            phi = sim[off:off + nf]
            regressor_fill(sim, ispec, fspec, phi)
            for j in range(nf):
                clip[j] = 1.0
                if has_box:
                    if phi[j] < lo[j]:
                        phi[j] = lo[j]
                        clip[j] = 0.0
                    elif phi[j] > hi[j]:
                        phi[j] = hi[j]
                        clip[j] = 0.0
            normaliser_apply(xnorm, phi)
            f = _map_gradient(params, phi, dfdphi, dfdq)
            y = (f - ynorm[2]) / ynorm[1]
            g_yex = dfdphi[j_yex] * xnorm[1 + j_yex] * clip[j_yex] if use_yex else 0.0
            for c in range(P):
                g = dfdq[c] + g_yex * s_yex[c]
                for i in range(ry):
                    jp = n_u + i
                    g += dfdphi[jp] * xnorm[1 + jp] * clip[jp] * S[i, c]
                snew[c] = g / ynorm[1]
            for i in range(ly - 1, 0, -1):
                for c in range(P):
                    S[i, c] = S[i - 1, c]
            for c in range(P):
                S[0, c] = snew[c]
                J[row, c] = snew[c]
            row += 1
            ext = sim[off_ext:off_ext + 10]
            was_started = ext[0]
            cand_at = ext[4]
            n_conf = ext[8]
            regressor_push_output(sim, ispec, fspec, y)
            if use_yex and sim[0] >= e:
                # the detector was fed the output of lag e - 1: follow what it copied
                if ext[8] != n_conf:
                    s_yex[:] = s_cand
                if was_started == 0.0:
                    s_yex[:] = S[e - 1]
                    s_cand[:] = S[e - 1]
                elif ext[4] != cand_at:
                    s_cand[:] = S[e - 1]
            if horizon > 0:
                regressor_push(true_state, ispec, fspec, U[k], Y[k], E[k])


# ---------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------
def _require_model(model) -> NarxModel:
    if not isinstance(model, NarxModel):
        raise PiezoTypeError(f"model: expected a fitted NarxModel, got {type(model).__name__}")
    if not model.is_fitted:
        raise PiezoValueError("model: expected a fitted NarxModel (call fit first), got an unfitted one")
    return model


def _records(name_u: str, u, y, exog):
    """Lists of float64 records from one record or a list of records."""
    us = list(u) if isinstance(u, (list, tuple)) else [u]
    ys = list(y) if isinstance(y, (list, tuple)) else [y]
    if len(us) != len(ys):
        raise PiezoValueError(f"y: expected {len(us)} records (one per record of {name_u}), got {len(ys)}")
    if exog is None:
        es = [None] * len(us)
    elif isinstance(exog, Mapping):
        es = [exog]
    else:
        es = list(exog)
    if len(es) != len(us):
        raise PiezoValueError(f"exog: expected {len(us)} mappings (one per record), got {len(es)}")
    return us, ys, es


def arx_poles(model: NarxModel) -> np.ndarray:
    """Poles of the output recursion of a fitted ARX NarxModel [dimensionless, z-plane].

    The physical weight of ``y[k-i]`` is ``a_i = w_i * xscale_i / yscale``
    (normalisers included); the poles are the roots of
    ``z^r - a_1 z^(r-1) - ... - a_r``. Empty for r_y = 0. The free run is
    stable (for bounded u and extrema) iff every pole has modulus < 1.
    """
    model = _require_model(model)
    if not isinstance(model.estimator_, ARX):
        raise PiezoTypeError(f"model.estimator_: expected an ARX map, got {type(model.estimator_).__name__}")
    names = model.spec.feature_names()
    r = model.spec.output_lags
    if r == 0:
        return np.zeros(0, dtype=complex)
    cols = [names.index(f"y[k-{i}]") for i in range(1, r + 1)]
    w = model.estimator_.coef_[cols]
    a = w * model.x_normaliser_.scale_[cols] / model.y_normaliser_.scale_[0]
    return np.roots(np.concatenate(([1.0], -a)))


def regressor_box(model: NarxModel, u, y, exog=None, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature range of the one-step regressors of records (the map's training domain).

    Parameters
    ----------
    model : NarxModel
        Fitted model (its spec defines the regressor).
    u, y : array_like or list of array_like
        The training records [input units], [output units].
    exog : mapping or list of mappings, optional
        Exogenous signals per record [their units].
    margin : float
        Widening of each side as a fraction of the feature's span [dimensionless, >= 0].

    Returns
    -------
    lo, hi : ndarray (n_features,)
        Box corners [feature units].
    """
    model = _require_model(model)
    m = require_finite("margin", margin)
    if m < 0:
        raise PiezoValueError(f"margin: expected a value >= 0 [fraction of the span], got {m!r}")
    us, ys, es = _records("u", u, y, exog)
    X = np.vstack([build_regressors(model.spec, uu, yy, ee)[0] for uu, yy, ee in zip(us, ys, es)])
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = hi - lo
    return lo - m * span, hi + m * span


# ---------------------------------------------------------------------------
# Domain-clamped model
# ---------------------------------------------------------------------------
class DomainClampedNarx:
    """A fitted NarxModel whose map is only evaluated inside a regressor box.

    Each regressor (lags, extrema, exogenous terms) is clipped to [lo, hi]
    before the map, in one-step and in free-run prediction alike; inside the
    box the output equals the model's exactly.

    Parameters
    ----------
    model : NarxModel
        Fitted model (not modified).
    lo, hi : array_like (n_features,)
        Box [feature units], ``lo <= hi``; usually :func:`regressor_box` of
        the training records (:meth:`from_training`).
    """

    def __init__(self, model: NarxModel, lo, hi) -> None:
        self.model = _require_model(model)
        nf = model.spec.n_features
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        for name, a in (("lo", lo), ("hi", hi)):
            if a.shape != (nf,) or not np.all(np.isfinite(a)):
                raise PiezoValueError(f"{name}: expected {nf} finite values (one per feature), got shape {a.shape}")
        if np.any(lo > hi):
            j = int(np.argmax(lo > hi))
            raise PiezoValueError(f"lo, hi: expected lo <= hi, got lo={lo[j]!r} > hi={hi[j]!r} at feature {j}")
        self.lo, self.hi = lo, hi

    @classmethod
    def from_training(cls, model: NarxModel, u, y, exog=None, margin: float = 0.0) -> "DomainClampedNarx":
        """Clamp to the box of the training records' regressors (:func:`regressor_box`)."""
        lo, hi = regressor_box(model, u, y, exog, margin)
        return cls(model, lo, hi)

    @property
    def first_index(self) -> int:
        """Initial-condition samples [samples]."""
        return self.model.first_index

    def kernel_args(self) -> tuple:
        """``(params, xnorm, ynorm, lo, hi, ispec, fspec)`` for :func:`narx_step_box` / :func:`narx_run_box`."""
        params, xn, yn, ispec, fspec = self.model.kernel_args()
        return params, xn, yn, self.lo, self.hi, ispec, fspec

    def predict(self, u, y=None, exog: Mapping | None = None, steps_ahead: int | None = None) -> np.ndarray:
        """As :meth:`NarxModel.predict` [output units], with the regressor clipped to the box."""
        u, y, ex, first, horizon = self.model._prepare(u, y, exog, steps_ahead)
        out = np.empty(u.size)
        params, xn, yn, lo, hi, ispec, fspec = self.kernel_args()
        narx_run_box(params, xn, yn, lo, hi, ispec, fspec, u, y, ex, first, horizon, out)
        return out


# ---------------------------------------------------------------------------
# Output-error refinement
# ---------------------------------------------------------------------------
def refinable_indices(model: NarxModel) -> np.ndarray:
    """Indices into ``model.kernel_args()[0]`` that :func:`refine_output_error` adjusts.

    ARX: intercept and weights; semi-linear ANN: all network weights (its
    input/output scaling is kept); Sugeno: the consequents (premises kept,
    so the rule partition of subtractive clustering and ANFIS is unchanged).
    """
    model = _require_model(model)
    flat = model.estimator_.to_flat()
    est = model.estimator_
    if isinstance(est, ARX):
        return np.arange(2, flat.size)
    if isinstance(est, SemiLinearANN):
        return np.arange(flat.size - est.params_.size, flat.size)
    if isinstance(est, SugenoEstimator):
        fis = est.model_
        return np.arange(flat.size - fis.consequents.size, flat.size)
    raise PiezoTypeError(f"model.estimator_: expected ARX, SemiLinearANN or SugenoEstimator, got {type(est).__name__}")


def _with_flat(model: NarxModel, flat: np.ndarray) -> NarxModel:
    """A new fitted NarxModel equal to ``model`` with the map's flat parameters replaced."""
    est = copy.deepcopy(model.estimator_)
    if isinstance(est, ARX):
        est.intercept_ = float(flat[2])
        est.coef_ = flat[3:].copy()
    elif isinstance(est, SemiLinearANN):
        est.params_ = flat[flat.size - est.params_.size:].copy()
    else:
        est.model_ = SugenoFIS.from_array(flat[1:], est.model_.input_names, est.model_.output_name)
    return NarxModel.from_fitted(model.spec, est, model.x_normaliser_, model.y_normaliser_, model.dt,
                                 model.normalise, model.training_)


class _Problem:
    """Concatenated records and kernel arguments of one refinement."""

    def __init__(self, model: NarxModel, u, y, exog, lo, hi):
        us, ys, es = _records("u", u, y, exog)
        first = model.spec.first_index
        Us, Ys, Es, starts = [], [], [], [0]
        for i, (uu, yy, ee) in enumerate(zip(us, ys, es)):
            X, t, _ = build_regressors(model.spec, uu, yy, ee)  # validates lengths, orders, finiteness
            uu = np.asarray(uu, dtype=np.float64)
            Us.append(uu)
            Ys.append(np.asarray(yy, dtype=np.float64))
            Es.append(stack_exog(model.spec, ee, uu.size))
            starts.append(starts[-1] + uu.size)
        self.U = np.ascontiguousarray(np.concatenate(Us))
        self.Y = np.ascontiguousarray(np.concatenate(Ys))
        self.E = np.ascontiguousarray(np.vstack(Es))
        self.starts = np.asarray(starts, dtype=np.int64)
        self.first = first
        self.n_res = int(self.U.size - first * (len(starts) - 1))
        params, self.xn, self.yn, self.ispec, self.fspec = model.kernel_args()
        self.params0 = params.copy()
        self.lo = np.zeros(0) if lo is None else np.ascontiguousarray(lo, dtype=np.float64)
        self.hi = np.zeros(0) if hi is None else np.ascontiguousarray(hi, dtype=np.float64)
        self.scratch = np.empty(self.U.size)
        self.n_theta = int(refinable_indices(model).size)
        self.analytic = isinstance(model.estimator_, (ARX, SugenoEstimator, SemiLinearANN))

    def residuals(self, flat: np.ndarray, horizon: int) -> np.ndarray:
        res = np.empty(self.n_res)
        _residuals_kernel(flat, self.xn, self.yn, self.lo, self.hi, self.ispec, self.fspec, self.U, self.Y,
                          self.E, self.starts, self.first, horizon, self.scratch, res)
        return res

    def sensitivity_jacobian(self, flat, horizon):
        """d res / d theta by forward sensitivities (ARX, Sugeno or semi-linear ANN map)."""
        J = np.zeros((self.n_res, self.n_theta))
        _sensitivity_jacobian_kernel(flat, self.xn, self.yn, self.lo, self.hi, self.ispec, self.fspec, self.U,
                                     self.Y, self.E, self.starts, self.first, horizon, J)
        return J

    def jacobian(self, flat, idx, r0, horizon, rel_step):
        steps = rel_step * np.maximum(np.abs(flat[idx]), 1.0)
        J = np.empty((r0.size, idx.size))
        _fd_jacobian_kernel(flat, idx, steps, r0, self.xn, self.yn, self.lo, self.hi, self.ispec, self.fspec,
                            self.U, self.Y, self.E, self.starts, self.first, horizon, J)
        bad = ~np.all(np.isfinite(J), axis=0)
        if bad.any():
            # the forward perturbation left the stable region: try the backward one, else freeze the
            # parameter for this iteration (zero column: LM's damping floor keeps the system regular)
            cols = np.flatnonzero(bad)
            Jb = np.empty((r0.size, cols.size))
            _fd_jacobian_kernel(flat, idx[cols], -steps[cols], r0, self.xn, self.yn, self.lo, self.hi, self.ispec,
                                self.fspec, self.U, self.Y, self.E, self.starts, self.first, horizon, Jb)
            ok = np.all(np.isfinite(Jb), axis=0)
            Jb[:, ~ok] = 0.0
            J[:, cols] = Jb
        return J


def simulation_residuals(model: NarxModel, u, y, exog=None, steps_ahead: int | None = None, box=None) -> np.ndarray:
    """Prediction errors (prediction - y)[first_index:] of all records, concatenated [output units].

    Parameters
    ----------
    model : NarxModel
        Fitted model.
    u, y : array_like or list of array_like
        Records [input units], [output units].
    exog : mapping or list, optional
        Exogenous signals per record [their units].
    steps_ahead : int or None
        None free run, h >= 1 reset to the measured outputs every h samples.
    box : (lo, hi), optional
        Clip the regressor to this box [feature units].
    """
    model = _require_model(model)
    lo, hi = (None, None) if box is None else box
    prob = _Problem(model, u, y, exog, lo, hi)
    h = 0 if steps_ahead is None else require_int("steps_ahead", steps_ahead, minimum=1)
    return prob.residuals(prob.params0, h)


@dataclass(frozen=True)
class RefineResult:
    """Outcome of :func:`refine_output_error`.

    Attributes
    ----------
    model : NarxModel
        The refined model (a new object; the input model is unchanged).
    horizons : tuple
        Simulation horizon of each stage [samples] (None = free run).
    rmse_start, rmse_end : tuple of float
        Training simulation RMSE at each stage's start and end [output units]
        (NaN where not finite; rmse_end NaN for a skipped stage).
    n_iter : tuple of int
        LM iterations per stage.
    messages : tuple of str
        LM stop reason per stage.
    free_run_rmse_before, free_run_rmse_after : float
        Free-run RMSE on the training records before and after [output units]
        (inf or NaN when the simulation diverged).
    """

    model: NarxModel
    horizons: tuple
    rmse_start: tuple
    rmse_end: tuple
    n_iter: tuple
    messages: tuple
    free_run_rmse_before: float
    free_run_rmse_after: float


def _rmse(r: np.ndarray) -> float:
    if not np.all(np.isfinite(r)):
        return math.nan
    with np.errstate(over="ignore"):
        return float(math.sqrt(float(r @ r) / r.size))


def refine_output_error(model: NarxModel, u, y, exog=None, *, horizons: Sequence = DEFAULT_HORIZONS,
                        max_iter: int = 30, rel_step: float = 1e-6, tol: float = 1e-8, box=None,
                        jacobian: str = "auto") -> RefineResult:
    """Refine a fitted NARX map by minimising its simulation error on training records.

    Stage s minimises ``0.5 * sum (yhat_h - y)^2`` over the records, where
    ``yhat_h`` is the prediction reset to the measured outputs every
    ``horizons[s]`` samples (None: the free run, ch4.2 eq 16), by
    Levenberg-Marquardt over :func:`refinable_indices`, starting from the
    previous stage's result. A stage whose start has diverged (simulation
    RMSE not finite or above 1000 times the standard deviation of the
    measured outputs) is skipped, so a shorter horizon must come first; a
    stage that does not lower its cost leaves the parameters as they were.

    Parameters
    ----------
    model : NarxModel
        Fitted (one-step) model; not modified.
    u, y : array_like or list of array_like
        Training records [input units], [output units].
    exog : mapping or list, optional
        Exogenous signals per record [their units].
    horizons : sequence of int or None
        Horizon per stage [samples], each >= 1 or None (free run).
    max_iter : int
        LM iterations per stage [1].
    rel_step : float
        Forward-difference step relative to max(|p|, 1) [dimensionless, > 0].
    tol : float
        LM tolerance (:func:`~piezohybrid.ident.lm.levenberg_marquardt`) [1].
    box : (lo, hi), optional
        Simulate with the regressor clipped to this box [feature units]
        (:func:`regressor_box`), e.g. to refine a :class:`DomainClampedNarx`.
    jacobian : {"auto", "sensitivity", "fd"}
        ``"sensitivity"``: exact derivatives by forward sensitivities in one
        compiled pass (every map kind);
        ``"fd"``: forward differences, one simulation per parameter (any map);
        ``"auto"``: sensitivities where they apply, else differences.

    Returns
    -------
    RefineResult
    """
    model = _require_model(model)
    max_iter = require_int("max_iter", max_iter, minimum=1)
    rel_step = require_positive("rel_step", rel_step)
    tol = require_positive("tol", tol)
    hs = list(horizons) if isinstance(horizons, (list, tuple)) else None
    if not hs:
        raise PiezoValueError(f"horizons: expected a non-empty sequence of ints >= 1 or None, got {horizons!r}")
    hs = [None if h is None else require_int("horizons[i]", h, minimum=1) for h in hs]
    lo, hi = (None, None) if box is None else box
    if box is not None:
        nf = model.spec.n_features
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        if lo.shape != (nf,) or hi.shape != (nf,) or np.any(lo > hi) or not np.all(np.isfinite(lo + hi)):
            raise PiezoValueError(f"box: expected (lo, hi) of {nf} finite values each with lo <= hi")
    require_choice("jacobian", jacobian, ("auto", "sensitivity", "fd"))
    prob = _Problem(model, u, y, exog, lo, hi)
    if jacobian == "sensitivity" and not prob.analytic:
        raise PiezoValueError("jacobian: 'sensitivity' needs an ARX, Sugeno or semi-linear ANN map, got "
                              f"a {type(model.estimator_).__name__} map")
    use_sens = prob.analytic and jacobian != "fd"
    idx = refinable_indices(model)
    flat = prob.params0.copy()
    diverged = 1e3 * max(float(np.std(prob.Y)), np.finfo(float).tiny)
    before = _rmse(prob.residuals(flat, 0))
    r_start, r_end, iters, msgs = [], [], [], []
    for h in hs:
        horizon = 0 if h is None else h
        r0 = prob.residuals(flat, horizon)
        c0 = _rmse(r0)
        if not math.isfinite(c0) or c0 > diverged:
            r_start.append(c0 if math.isfinite(c0) else math.nan)
            r_end.append(math.nan)
            iters.append(0)
            msgs.append("skipped: simulation not finite at the stage start")
            continue

        def residual(p, horizon=horizon):
            full = flat.copy()
            full[idx] = p
            r = prob.residuals(full, horizon)
            return r if np.all(np.abs(r) < 1e150) else np.full(r.size, np.inf)

        def jac(p, horizon=horizon):
            full = flat.copy()
            full[idx] = p
            if use_sens:
                return prob.sensitivity_jacobian(full, horizon)
            r = prob.residuals(full, horizon)
            return prob.jacobian(full, idx, r, horizon, rel_step)

        res = levenberg_marquardt(residual, jac, flat[idx], max_iter=max_iter, tol=tol)
        flat[idx] = res.p
        r_start.append(c0)
        r_end.append(_rmse(prob.residuals(flat, horizon)))
        iters.append(int(res.n_iter))
        msgs.append(res.message)
    refined = _with_flat(model, flat)
    after = _rmse(prob.residuals(flat, 0))
    return RefineResult(refined, tuple(hs), tuple(r_start), tuple(r_end), tuple(iters), tuple(msgs), before, after)
