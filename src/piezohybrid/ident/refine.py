"""Output-error refinement of a NARX map: minimise its simulation error on training records.

A NARX map fitted one step ahead (series-parallel, ch4.2 eq 15) is only asked
to be right where measured output lags are fed in; in free run (ch4.2 eq 16)
its own outputs are fed back. :func:`refine_output_error` refines the map's
linear-in-output parameters (ARX weights, semi-linear ANN weights, Sugeno
consequents: each estimator's ``refinable_indices()``) by Levenberg-Marquardt
(:func:`~piezohybrid.ident.lm.levenberg_marquardt`) to minimise the sum of
squared free-run errors over the training records, which is the criterion the
model is used under (ch4.2 sec 4.2). The simulation horizon is lengthened in
stages (reset to the measured outputs every h samples, h = 5, 20, ... then free
run), so a one-step fit whose free run diverges is a valid starting point
(multiple shooting).

The Jacobian comes from forward sensitivities carried along the prediction in
one compiled pass (:func:`_sensitivity_rows`, a chunk of rows at a time: the NARX step of
:mod:`piezohybrid.ident.kernel` with the map's gradient,
:func:`~piezohybrid.ident.kernel.map_gradient`, in place of the map), or by
forward differences, one compiled simulation per parameter (parallel over
parameters).

Units: every signal in the units the model was fitted in (the ch4 data: u in
V, y in um); errors in output units.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping, NamedTuple, Sequence

import numpy as np
from numba import njit, prange

from piezohybrid.errors import PiezoValueError, require_choice, require_int, require_positive
from piezohybrid.ident.kernel import (PAR_BOX, PAR_FSPEC, PAR_MAP, PAR_SPEC, PAR_STATE_SIZE, PAR_XNORM, PAR_YNORM,
                                      box_clip, map_gradient, measured_history, measured_push, narx_regressor,
                                      narx_run, pack_params)
from piezohybrid.ident.lm import LMProgress, levenberg_marquardt_normal, lm_progress
from piezohybrid.ident.normal import TILE_ROWS, NormalPipeline, chunk_flush, chunk_store
from piezohybrid.ident.narx import NarxModel, fitted_model, record_lists
from piezohybrid.ident.regressors import build_regressors, normaliser_apply, regressor_push_output, stack_exog

__all__ = [
    "DEFAULT_HORIZONS",
    "RefineResult",
    "refinable_indices",
    "refine_output_error",
    "simulation_residuals",
    "split_tails",
]

DEFAULT_HORIZONS = (5, 20, 100, 500, None)
#: Rows of the Jacobian per block of the normal equations (:mod:`~piezohybrid.ident.normal`).
NORMAL_BLOCK = 128


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _residuals_kernel(params, U, Y, E, starts, first, horizon, scratch, res):
    """Simulation errors of all records of the packed model, concatenated: res = (prediction - y)[first:]."""
    j = 0
    for i in range(starts.shape[0] - 1):
        a, b = starts[i], starts[i + 1]
        narx_run(params, U[a:b], Y[a:b], E[a:b], first, horizon, scratch[a:b])
        for k in range(a + first, b):
            res[j] = scratch[k] - Y[k]
            j += 1


@njit(cache=True, parallel=True)
def _fd_jacobian_kernel(params, idx, steps, r0, U, Y, E, starts, first, horizon, J):
    """Forward-difference Jacobian d res / d params[idx[c]] into the columns of J."""
    for c in prange(idx.shape[0]):
        p = params.copy()
        p[idx[c]] += steps[c]
        scratch = np.empty(U.shape[0])
        col = np.empty(r0.shape[0])
        _residuals_kernel(p, U, Y, E, starts, first, horizon, scratch, col)
        for m in range(r0.shape[0]):
            J[m, c] = (col[m] - r0[m]) / steps[c]


class SensitivityData(NamedTuple):
    """The records of a refinement as one sensitivity pass reads them: ``U``, ``Y`` (n,), ``E`` (n, n_exog)
    concatenated, record r at ``starts[r]:starts[r + 1]``, ``first`` initial samples each [their units],
    the reset interval ``horizon`` [samples] (0: free run)."""

    U: np.ndarray
    Y: np.ndarray
    E: np.ndarray
    starts: np.ndarray
    first: int
    horizon: int


class SensitivityState(NamedTuple):
    """Where a sensitivity pass stands between two chunks of rows (:func:`_sensitivity_rows`).

    ``pos`` int64 (4,): record, next sample, head of the output ring, whether the record has started;
    ``cost`` (1,): sum of squared residuals so far [output units squared]; ``S`` (ly, P): the
    sensitivities of the output ring; ``s_cand``, ``s_yex``, ``snew``, ``dfdq`` (P,); ``dfdphi``,
    ``inside`` (n_features,); ``sim``, ``true_state`` (state size,): the simulated and measured NARX states;
    ``tile`` (TILE_ROWS, P): the rows :func:`~piezohybrid.ident.normal.chunk_store` stages.
    """

    pos: np.ndarray
    cost: np.ndarray
    S: np.ndarray
    s_cand: np.ndarray
    s_yex: np.ndarray
    snew: np.ndarray
    dfdq: np.ndarray
    dfdphi: np.ndarray
    inside: np.ndarray
    sim: np.ndarray
    true_state: np.ndarray
    tile: np.ndarray


@njit(cache=True, nogil=True)
def _sensitivity_rows(params, data, st, JTs, rs):
    """The next rows of d res / d theta of :func:`_residuals_kernel` by forward sensitivities (every map).

    Writes up to ``JTs.shape[0] * JTs.shape[2]`` rows: row q of the chunk, transposed, in
    ``JTs[q // B, :, q % B]`` and its residual in ``rs[q // B, q % B]`` (B = ``JTs.shape[2]``), as
    :func:`~piezohybrid.ident.normal.normal_add_chunk` reads them; continues the pass where ``st``
    (:class:`SensitivityState`) stands and returns the rows written (fewer only at its end).

    Along the prediction the sensitivity of every fed-back output is carried:
    d y^(k) / d theta = (d f / d theta + sum_i d f / d phi_i * scale_i * S_i) / a,
    over the regressor entries i that hold a predicted output (the output lags,
    and y_ex, the output at the last input extremum), with S_i their
    sensitivities, ``scale_i`` their normalisation (zero where the packed box
    clips them) and ``a`` the output normalisation. The extremum detector's
    decisions depend on the input alone, so y_ex only copies a past output: its
    sensitivity is copied with it (the candidate's when the detector takes a new
    candidate, the candidate's when it confirms a turning point). A reset to the
    measured outputs (``horizon``) zeroes every carried sensitivity.
    """
    ispec = params[int(params[PAR_SPEC]):]
    fspec = params[int(params[PAR_FSPEC]):]
    xnorm = params[int(params[PAR_XNORM]):]
    ynorm = params[int(params[PAR_YNORM]):]
    box = params[int(params[PAR_BOX]):]
    m = params[int(params[PAR_MAP]):]
    n_u = int(ispec[0])
    ry = int(ispec[1])
    use_uex = int(ispec[3]) != 0
    use_yex = int(ispec[4]) != 0
    e = int(ispec[7])
    ly = int(ispec[9])
    off_ext = int(ispec[10])
    j_yex = n_u + ry + (1 if use_uex else 0)
    U, Y, E, starts, first, horizon = data.U, data.Y, data.E, data.starts, data.first, data.horizon
    S, s_cand, s_yex, snew, dfdq = st.S, st.s_cand, st.s_yex, st.snew, st.dfdq
    dfdphi, inside, sim, true_state = st.dfdphi, st.inside, st.sim, st.true_state
    P = snew.shape[0]
    cap = JTs.shape[0] * JTs.shape[2]
    rec, k, head = st.pos[0], st.pos[1], st.pos[2]
    cost = st.cost[0]
    nb = 0
    while rec < starts.shape[0] - 1 and nb < cap:
        a0, b0 = starts[rec], starts[rec + 1]
        if st.pos[3] == 0:  # the record starts: its measured initial samples, no sensitivity yet
            true_state[:] = measured_history(params, U[a0:b0], Y[a0:b0], E[a0:b0], first)
            sim[:] = true_state
            S[:, :] = 0.0
            s_cand[:] = 0.0
            s_yex[:] = 0.0
            k = a0 + first
            st.pos[3] = 1
        while k < b0 and nb < cap:
            if horizon > 0 and (k - a0 - first) % horizon == 0:
                sim[:] = true_state
                S[:, :] = 0.0
                s_cand[:] = 0.0
                s_yex[:] = 0.0
            phi = narx_regressor(params, sim, U[k], E[k])
            box_clip(box, phi, inside)
            normaliser_apply(xnorm, phi)
            f = map_gradient(m, phi, dfdphi, dfdq)
            y = (f - ynorm[2]) / ynorm[1]
            g_yex = dfdphi[j_yex] * xnorm[1 + j_yex] * inside[j_yex] if use_yex else 0.0
            for c in range(P):
                snew[c] = dfdq[c] + g_yex * s_yex[c]
            for i in range(ry):
                jp = n_u + i
                w = dfdphi[jp] * xnorm[1 + jp] * inside[jp]
                Si = S[(head + i) % ly]
                for c in range(P):
                    snew[c] += w * Si[c]
            for c in range(P):
                snew[c] /= ynorm[1]
            # the output buffer is a ring: the new output becomes lag 0, the oldest row is reused
            head = (head + ly - 1) % ly
            r = y - Y[k]
            cost += r * r
            for c in range(P):
                S[head, c] = snew[c]
            chunk_store(JTs, rs, st.tile, nb, snew, r)
            nb += 1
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
                    s_yex[:] = S[(head + e - 1) % ly]
                    s_cand[:] = S[(head + e - 1) % ly]
                elif ext[4] != cand_at:
                    s_cand[:] = S[(head + e - 1) % ly]
            if horizon > 0:
                measured_push(params, true_state, U[k], Y[k], E[k])
            k += 1
        if k >= b0:
            rec += 1
            st.pos[3] = 0
    chunk_flush(JTs, st.tile, nb)
    st.pos[0], st.pos[1], st.pos[2] = rec, k, head
    st.cost[0] = cost
    return nb


# ---------------------------------------------------------------------------
# Python boundary
# ---------------------------------------------------------------------------
def refinable_indices(model: NarxModel, box=None) -> np.ndarray:
    """Indices into the packed model ``pack_params(model, box)`` that refinement adjusts.

    The map's own ``estimator_.refinable_indices()`` (ARX: intercept and
    weights; semi-linear ANN: all network weights, its input/output scaling
    kept; Sugeno: the consequents, premises kept so the rule partition of
    subtractive clustering and ANFIS is unchanged), shifted to the map block,
    which a box ``(lo, hi)`` moves back by its 2 n_features bounds.
    """
    model = fitted_model(model)
    return int(pack_params(model, box)[PAR_MAP]) + model.estimator_.refinable_indices()


def _with_flat(model: NarxModel, packed: np.ndarray) -> NarxModel:
    """A new fitted NarxModel equal to ``model`` with the map of the packed parameters ``packed``."""
    off = int(packed[PAR_MAP])
    est = model.estimator_.with_flat(packed[off:])
    return NarxModel.from_fitted(model.spec, est, model.x_normaliser_, model.y_normaliser_, model.dt,
                                 model.normalise, model.training_)


class _Problem:
    """Concatenated records and kernel arguments of one refinement."""

    def __init__(self, model: NarxModel, u, y, exog, lo, hi):
        us, ys, es = record_lists(u, y, exog)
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
        self.params0 = pack_params(model, None if lo is None else (lo, hi))
        self.n_theta = int(model.estimator_.refinable_indices().size)
        self._pipe = None  # (block, threads), NormalPipeline: its buffers and thread balance kept between passes

    def residuals(self, flat: np.ndarray, horizon: int) -> np.ndarray:
        """The simulation errors at the packed parameters ``flat`` (safe to call from two threads at once)."""
        res = np.empty(self.n_res)
        _residuals_kernel(flat, self.U, self.Y, self.E, self.starts, self.first, horizon, np.empty(self.U.size), res)
        return res

    def _pass(self, flat, horizon):
        """A sensitivity pass at the packed parameters ``flat``: ``produce(JTs, rs)`` for a chunk at a time, and
        its state (:class:`SensitivityState`, holding the pass's cost when it is done)."""
        P, ly = self.n_theta, int(flat[int(flat[PAR_SPEC]) + 9])
        nf, ns = int(flat[int(flat[PAR_SPEC]) + 6]), int(flat[PAR_STATE_SIZE])
        st = SensitivityState(np.zeros(4, dtype=np.int64), np.zeros(1), np.zeros((ly, P)), np.zeros(P), np.zeros(P),
                              np.empty(P), np.empty(P), np.empty(nf), np.ones(nf), np.zeros(ns), np.zeros(ns),
                              np.empty((TILE_ROWS, P)))
        data = SensitivityData(self.U, self.Y, self.E, self.starts, int(self.first), int(horizon))
        return (lambda JTs, rs: _sensitivity_rows(flat, data, st, JTs, rs)), st

    def sensitivity_jacobian(self, flat, horizon):
        """d res / d theta by forward sensitivities (every map), the dense (n_res, n_theta) matrix."""
        produce, _ = self._pass(flat, horizon)
        JTs, rs = np.zeros((1, self.n_theta, max(self.n_res, 1))), np.zeros((1, max(self.n_res, 1)))
        produce(JTs, rs)
        return np.ascontiguousarray(JTs[0, :, :self.n_res].T)

    def sensitivity_normal(self, flat, horizon, block=NORMAL_BLOCK, threads=None):
        """``(A, g, cost)``: J^T J, J^T res and 0.5 sum res^2 by forward sensitivities, formed blockwise
        (:class:`~piezohybrid.ident.normal.NormalPipeline`: on one or two threads, the same bits)."""
        key = (int(block), threads)
        if self._pipe is None or self._pipe[0] != key:
            self._pipe = (key, NormalPipeline(self.n_theta, block, threads=threads, rows=self.n_res))
        produce, st = self._pass(flat, horizon)
        A, g = self._pipe[1].run(produce)
        return A, g, 0.5 * float(st.cost[0])

    def jacobian(self, flat, idx, r0, horizon, rel_step):
        steps = rel_step * np.maximum(np.abs(flat[idx]), 1.0)
        J = np.empty((r0.size, idx.size))
        _fd_jacobian_kernel(flat, idx, steps, r0, self.U, self.Y, self.E, self.starts, self.first, horizon, J)
        bad = ~np.all(np.isfinite(J), axis=0)
        if bad.any():
            # the forward perturbation left the stable region: try the backward one, else freeze the
            # parameter for this iteration (zero column: LM's damping floor keeps the system regular)
            cols = np.flatnonzero(bad)
            Jb = np.empty((r0.size, cols.size))
            _fd_jacobian_kernel(flat, idx[cols], -steps[cols], r0, self.U, self.Y, self.E, self.starts, self.first,
                                horizon, Jb)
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
    model = fitted_model(model)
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
    val_rmse_before, val_rmse_after : float
        Free-run RMSE on the held-out tails (``validation > 0``) at the start and of
        the kept parameters [output units]; NaN without validation.
    val_history : tuple of float
        Validation free-run RMSE after each iteration of every stage, in order [output units].
    """

    model: NarxModel
    horizons: tuple
    rmse_start: tuple
    rmse_end: tuple
    n_iter: tuple
    messages: tuple
    free_run_rmse_before: float
    free_run_rmse_after: float
    val_rmse_before: float = math.nan
    val_rmse_after: float = math.nan
    val_history: tuple = ()


def _rmse(r: np.ndarray) -> float:
    if not np.all(np.isfinite(r)):
        return math.nan
    with np.errstate(over="ignore"):
        return float(math.sqrt(float(r @ r) / r.size))


def split_tails(first_index: int, u, y, exog, validation: float):
    """Each record cut into a head (fit) and its last ``validation`` fraction (free-run validation).

    Returns ``(us, ys, exogs), (us_val, ys_val, exogs_val)``, lists of records (exogs None
    when ``exog`` is None). Each part needs ``first_index + 10`` samples [samples].
    """
    us, ys, es = record_lists(u, y, exog)
    need = int(first_index) + 10
    heads, tails = ([], [], []), ([], [], [])
    for i, (uu, yy, ee) in enumerate(zip(us, ys, es)):
        n = len(uu)
        cut = n - int(round(validation * n))
        if cut < need or n - cut < need:
            raise PiezoValueError(f"validation: expected at least {need} samples in the fit and the held-out part of "
                                  f"record {i}, got {cut} and {n - cut} of {n}")
        part = (lambda a, b: {k: np.asarray(v)[a:b] for k, v in ee.items()}) if isinstance(ee, Mapping) else None
        for dst, (a_, b_) in ((heads, (0, cut)), (tails, (cut, n))):
            dst[0].append(np.asarray(uu)[a_:b_])
            dst[1].append(np.asarray(yy)[a_:b_])
            dst[2].append(part(a_, b_) if part is not None else ee)
    exog_h = None if exog is None else heads[2]
    exog_t = None if exog is None else tails[2]
    return (heads[0], heads[1], exog_h), (tails[0], tails[1], exog_t)


def refine_output_error(model: NarxModel, u, y, exog=None, *, horizons: Sequence = DEFAULT_HORIZONS,
                        max_iter: int = 30, rel_step: float = 1e-6, tol: float = 1e-8, box=None,
                        jacobian: str = "auto", validation: float = 0.0, patience: int = 5,
                        progress=None, u_val=None, y_val=None, exog_val=None) -> RefineResult:
    """Refine a fitted NARX map by minimising its simulation error on training records.

    Stage s minimises ``0.5 * sum (yhat_h - y)^2`` over the records, where
    ``yhat_h`` is the prediction reset to the measured outputs every
    ``horizons[s]`` samples (None: the free run, ch4.2 eq 16), by
    Levenberg-Marquardt over :func:`refinable_indices`, starting from the
    previous stage's result. A stage whose start has diverged (simulation
    RMSE not finite or above 1000 times the standard deviation of the
    measured outputs) is skipped, so a shorter horizon must come first; a
    stage that does not lower its cost leaves the parameters as they were.

    The sensitivity Jacobian is never held: each iteration forms ``J^T J`` and
    ``J^T r`` blockwise in the compiled sensitivity pass and solves the damped
    n x n system (:func:`~piezohybrid.ident.lm.levenberg_marquardt_normal`).

    Early stopping (``validation > 0``): the last ``validation`` fraction of each
    record is held out; after every iteration the free-run RMSE on those tails is
    measured, a stage ends after ``patience`` iterations without a new best, and
    the parameters with the best validation free-run error over all stages
    (the start included) are kept.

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
        (:func:`~piezohybrid.ident.domain.regressor_box`), e.g. to refine a
        :class:`~piezohybrid.ident.domain.DomainClampedNarx`.
    jacobian : {"auto", "sensitivity", "fd"}
        ``"sensitivity"``: exact derivatives by forward sensitivities in one
        compiled pass (every map kind), normal equations formed blockwise;
        ``"fd"``: forward differences, one simulation per parameter (any map);
        ``"auto"``: sensitivities where they apply, else differences.
    validation : float
        Fraction of each record held out for early stopping on the free-run
        error, in [0, 0.9) (0: none, every sample is fitted) [1].
    patience : int
        Iterations without a better validation error before a stage ends [1].
    progress : callable, str or None
        Per-iteration report (iteration over all stages, cost, time left):
        a callable given a :class:`~piezohybrid.ident.lm.LMProgress`, or a mode of
        :class:`~piezohybrid.report.progress.Progress` ("auto", "bar", "lines",
        "quiet"; on stderr); None (default) reports nothing.
    u_val, y_val, exog_val : array_like or list, optional
        Validation records given explicitly (both u_val and y_val, with
        ``validation = 0``) in place of the held-out tails [as u, y, exog].

    Returns
    -------
    RefineResult
    """
    model = fitted_model(model)
    max_iter = require_int("max_iter", max_iter, minimum=1)
    rel_step = require_positive("rel_step", rel_step)
    tol = require_positive("tol", tol)
    patience = require_int("patience", patience, minimum=1)
    if isinstance(validation, bool) or not isinstance(validation, (int, float, np.floating)) \
            or not 0.0 <= float(validation) < 0.9:
        raise PiezoValueError(f"validation: expected a number in [0, 0.9), got {validation!r}")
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
    val = None
    if (u_val is None) != (y_val is None):
        raise PiezoValueError("u_val, y_val: expected both or neither")
    if u_val is not None:
        if validation > 0.0:
            raise PiezoValueError(f"validation: expected 0 with explicit u_val, y_val, got {validation!r}")
        val = _Problem(model, u_val, y_val, exog_val, lo, hi)
    elif validation > 0.0:
        (u, y, exog), (uv, yv, ev) = split_tails(model.spec.first_index, u, y, exog, float(validation))
        val = _Problem(model, uv, yv, ev, lo, hi)
    prob = _Problem(model, u, y, exog, lo, hi)
    use_sens = jacobian != "fd"
    flat = prob.params0.copy()
    idx = int(flat[PAR_MAP]) + model.estimator_.refinable_indices()  # the map block of the boxed pack
    diverged = 1e3 * max(float(np.std(prob.Y)), np.finfo(float).tiny)
    before = _rmse(prob.residuals(flat, 0))

    def val_rmse(full):
        r = _rmse(val.residuals(full, 0))
        return r if math.isfinite(r) else math.inf

    best = {"v": val_rmse(flat) if val is not None else math.nan, "p": flat[idx].copy()}
    val_before = best["v"]
    val_hist: list[float] = []
    total = max_iter * len(hs)
    report, close = lm_progress(progress, "refinement", total)
    done = {"iters": 0, "t0": time.perf_counter()}
    r_start, r_end, iters, msgs = [], [], [], []
    try:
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

            def cost_fn(p, horizon=horizon):
                full = flat.copy()
                full[idx] = p
                r = prob.residuals(full, horizon)
                if not np.all(np.abs(r) < 1e150):
                    return math.inf
                return 0.5 * float(r @ r)

            def normal_fn(p, horizon=horizon):
                full = flat.copy()
                full[idx] = p
                if use_sens:
                    A, g, _ = prob.sensitivity_normal(full, horizon)
                    return A, g
                r = prob.residuals(full, horizon)
                J = prob.jacobian(full, idx, r, horizon, rel_step)
                return J.T @ J, J.T @ r

            stage = {"wait": 0}

            def callback(k, p, cost):
                if val is None:
                    return False
                full = flat.copy()
                full[idx] = p
                v = val_rmse(full)
                val_hist.append(v)
                if v < best["v"]:
                    best["v"], best["p"] = v, p.copy()
                    stage["wait"] = 0
                    return False
                stage["wait"] += 1
                return stage["wait"] >= patience

            def stage_report(info: LMProgress, offset=done["iters"]):
                if report is None:
                    return
                k = offset + info.iteration
                el = time.perf_counter() - done["t0"]
                report(LMProgress(k, total, info.cost, el, el / k * (total - k)))

            res = levenberg_marquardt_normal(cost_fn, normal_fn, flat[idx], max_iter=max_iter, tol=tol,
                                             callback=callback, progress=stage_report, parallel_trials=use_sens)
            done["iters"] += int(res.n_iter)
            flat[idx] = res.p
            r_start.append(c0)
            r_end.append(_rmse(prob.residuals(flat, horizon)))
            iters.append(int(res.n_iter))
            msgs.append(f"validation: {patience} iterations without a better free-run error" if
                        res.message.startswith("stopped by callback") else res.message)
    finally:
        close()
    if val is not None:
        flat[idx] = best["p"]
    refined = _with_flat(model, flat)
    after = _rmse(prob.residuals(flat, 0))
    return RefineResult(refined, tuple(hs), tuple(r_start), tuple(r_end), tuple(iters), tuple(msgs), before, after,
                        val_before, best["v"] if val is not None else math.nan, tuple(val_hist))
