"""A small Levenberg-Marquardt solver for nonlinear least squares.

Minimises ``cost(p) = 0.5 * sum(r(p)**2)`` (the same cost convention as
``scipy.optimize.least_squares``) for a residual vector ``r(p)`` of length m and
parameters ``p`` of length n, given the Jacobian ``J = dr/dp`` of shape (m, n).

Each iteration forms the normal equations once, ``A = J^T J`` and ``g = J^T r``,
then solves the damped system

    (A + mu * D) dp = -g

for increasing damping ``mu`` until a step lowers the cost (Marquardt 1963):

* ``damping="marquardt"`` (default): ``D = diag(A)`` (floored at ``1e-12 * max(diag(A))``
  so that a parameter with a zero Jacobian column cannot make the system singular),
  which makes the step invariant to the scaling of each parameter;
* ``damping="levenberg"``: ``D = I``, the form MATLAB's ``trainlm`` uses for networks
  (the batch training of ch6 section 5.2 of the thesis).

A step is accepted only when the cost falls; then ``mu *= mu_decrease``. A rejected step
sets ``mu *= mu_increase`` and re-solves with the same ``A`` and ``g`` (no new Jacobian).
The damped system is solved by a compiled Cholesky factorisation (:func:`~piezohybrid.ident.normal.damped_solve`,
single threaded); should that fail (a numerically indefinite matrix), by ``numpy.linalg.lstsq``.

Iteration ``k`` (1-based) is one Jacobian evaluation plus the trial steps until one is
accepted; it is what neural-network training calls an epoch. The solver stops when

* the gradient is small: ``max|g| <= tol``, or the cost is exactly zero (converged);
* an accepted step lowers the cost by at most ``tol`` times the cost before the step (converged);
* an accepted step is small: ``||dp|| <= tol * (||p|| + tol)`` (converged);
* ``mu`` would exceed ``mu_max``: no step lowers the cost any more (not converged);
* ``max_iter`` iterations were run (not converged);
* ``callback(k, p, cost)`` returned True (not converged; used for early stopping).

Inside :func:`~piezohybrid.ident.fitprogress.fit_time_cap` the first iteration that ends past the
cap raises :class:`~piezohybrid.ident.fitprogress.FitStopped` (the fit is abandoned).

:func:`levenberg_marquardt` takes the residuals and the Jacobian;
:func:`levenberg_marquardt_normal` runs the same iteration on ``A`` and ``g`` that the caller
forms itself (blockwise in compiled code, so a fit on 100,000 samples never holds the m x n
Jacobian): the damped solve only needs the n x n system. Both report each iteration through
an optional ``progress`` callable (:class:`LMProgress`: iteration, cost, elapsed and remaining
time), and print nothing themselves.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple

import numpy as np

from piezohybrid.ident.fitprogress import fit_bar, time_cap_check
from piezohybrid.ident.normal import damped_solve, fit_threads, worker_thread
from piezohybrid.errors import (PiezoTypeError, PiezoValueError, require_choice,
                               require_finite, require_int, require_positive)

__all__ = ["LMResult", "LMProgress", "levenberg_marquardt", "levenberg_marquardt_normal", "lm_progress",
           "DAMPING_MODES", "LM_DEFAULTS"]

DAMPING_MODES = ("marquardt", "levenberg")

_DIAG_FLOOR = 1e-12


class LMProgress(NamedTuple):
    """What a Levenberg-Marquardt run reports after each iteration (``progress`` argument)."""

    iteration: int  #: iterations done [1]
    max_iter: int  #: iteration budget [1]
    cost: float  #: 0.5 * sum(r**2) after this iteration [unit of r squared]
    elapsed_s: float  #: time since the start [s]
    remaining_s: float  #: time left if every remaining iteration costs the mean so far [s] (an upper bound)


@dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    p : numpy.ndarray
        Parameters at the lowest cost found [units of p0].
    cost : float
        ``0.5 * sum(r(p)**2)`` at ``p`` [units of r squared].
    n_iter : int
        Iterations (Jacobian evaluations) completed.
    converged : bool
        True when a convergence test (gradient, cost reduction, step size) stopped it.
    history : numpy.ndarray
        Cost before the first iteration and after each one, length ``n_iter + 1``;
        non-increasing, since only steps that lower the cost are accepted.
    message : str
        Why it stopped.
    mu : float
        Damping at the end [1 for "levenberg", dimensionless for "marquardt"].
    n_fev : int
        Residual evaluations.
    n_jev : int
        Jacobian evaluations.
    """

    p: np.ndarray
    cost: float
    n_iter: int
    converged: bool
    history: np.ndarray
    message: str
    mu: float
    n_fev: int
    n_jev: int


PROGRESS_MODES = ("auto", "bar", "lines", "quiet")


def lm_progress(progress, what: str, total: int):
    """``(report, close)`` for a ``progress`` argument of a fit: None, a callable or a mode name.

    None: the mode the command line set around the fit
    (:func:`~piezohybrid.ident.fitprogress.fit_progress`; quiet for a library call, so
    nothing is reported). A callable is called with each :class:`LMProgress` as it is. A mode
    of :class:`~piezohybrid.report.progress.Progress` ("auto": a tqdm bar on a terminal, a line
    per iteration otherwise; "bar"; "lines"; "quiet") reports on stderr, never on stdout, one
    step per iteration with the cost and the time left (an upper bound: early stopping may end
    the fit before ``total`` iterations [1]). Call ``close()`` when the fit ends.
    """
    if callable(progress):
        return progress, lambda: None
    if progress is None:
        bar = fit_bar(max(int(total), 1), what)
        if bar.mode == "quiet":
            return None, bar.close
    else:
        from piezohybrid.report.progress import Progress

        bar = Progress(max(int(total), 1), what, require_choice("progress", progress, PROGRESS_MODES))

    def report(info: LMProgress) -> None:
        bar.step(f"iteration {info.iteration}: cost {info.cost:.4g}, at most {info.remaining_s:.0f} s left")

    return report, bar.close


def _as_params(p0) -> np.ndarray:
    try:
        p = np.array(p0, dtype=np.float64)
    except (TypeError, ValueError):
        raise PiezoTypeError(f"p0: expected a 1-D array of numbers, got {p0!r}") from None
    if p.ndim != 1 or p.size == 0:
        raise PiezoTypeError(f"p0: expected a non-empty 1-D array, got shape {p.shape}")
    bad = ~np.isfinite(p)
    if bad.any():
        i = int(np.argmax(bad))
        raise PiezoValueError(f"p0: expected finite values, got {float(p[i])!r} at index {i}")
    return p


def _eval_residual(residual_fn, p: np.ndarray, m_expected: int | None) -> np.ndarray:
    r = np.asarray(residual_fn(p), dtype=np.float64)
    if r.ndim != 1 or r.size == 0:
        raise PiezoValueError(f"residual_fn: expected a non-empty 1-D array, got shape {r.shape}")
    if m_expected is not None and r.size != m_expected:
        raise PiezoValueError(
            f"residual_fn: expected {m_expected} residuals (as at p0), got {r.size}"
        )
    return r


def _eval_jacobian(jacobian_fn, p: np.ndarray, m: int) -> np.ndarray:
    J = np.asarray(jacobian_fn(p), dtype=np.float64)
    if J.shape != (m, p.size):
        raise PiezoValueError(
            f"jacobian_fn: expected shape ({m}, {p.size}) (residuals, parameters), got {J.shape}"
        )
    bad = ~np.isfinite(J)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise PiezoValueError(
            f"jacobian_fn: expected finite entries, got {float(J[i, j])!r} at row {i}, column {j}"
        )
    return J


def _damping_diagonal(A: np.ndarray, damping: str) -> np.ndarray:
    if damping == "levenberg":
        return np.ones(A.shape[0])
    d = np.diag(A).copy()
    dmax = float(d.max()) if d.size else 0.0
    floor = _DIAG_FLOOR * dmax if dmax > 0.0 else 1.0
    return np.maximum(d, floor)


def _trial(cost_fn, p, A, g, mu, d):
    """A trial step at damping ``mu``: (step, p + step, its cost, inf where not finite)."""
    step = _solve_damped(A, g, mu, d)
    p_new = p + step
    cost_new = float(cost_fn(p_new))
    return step, p_new, cost_new if math.isfinite(cost_new) else np.inf


def _trial_or_error(cost_fn, p, A, g, mu, d):
    """:func:`_trial`, or the exception it raised (a trial evaluated ahead that may never be needed)."""
    try:
        return _trial(cost_fn, p, A, g, mu, d)
    except Exception as exc:  # noqa: BLE001 - handed to the caller, raised if the trial is reached
        return exc


def _solve_damped(A: np.ndarray, g: np.ndarray, mu: float, d: np.ndarray) -> np.ndarray:
    """Solve ``(A + mu diag(d)) dp = -g`` (compiled Cholesky, falling back to lstsq)."""
    A = np.ascontiguousarray(A)
    n = A.shape[0]
    step = np.empty(n)
    if damped_solve(A, np.ascontiguousarray(g), float(mu), np.ascontiguousarray(d), np.zeros((n, n)), step) \
            and np.all(np.isfinite(step)):
        return step
    M = A + np.diag(mu * d)
    return np.linalg.lstsq(M, -g, rcond=None)[0]


#: The options of both forms and their defaults (:func:`levenberg_marquardt` spells them out).
LM_DEFAULTS = {"max_iter": 200, "mu0": 1e-3, "mu_increase": 10.0, "mu_decrease": 0.1, "tol": 1e-10,
               "callback": None, "mu_max": 1e10, "damping": "marquardt", "progress": None}


def _validate_options(max_iter, mu0, mu_increase, mu_decrease, tol, callback, mu_max, damping):
    max_iter = require_int("max_iter", max_iter, minimum=0)
    mu0 = require_positive("mu0", mu0)
    mu_increase = require_finite("mu_increase", mu_increase)
    if mu_increase <= 1.0:
        raise PiezoValueError(f"mu_increase: expected a value > 1, got {mu_increase!r}")
    mu_decrease = require_finite("mu_decrease", mu_decrease)
    if not 0.0 < mu_decrease < 1.0:
        raise PiezoValueError(f"mu_decrease: expected a value in (0, 1), got {mu_decrease!r}")
    tol = require_positive("tol", tol, allow_zero=True)
    mu_max = require_positive("mu_max", mu_max)
    if mu_max < mu0:
        raise PiezoValueError(f"mu_max: expected a value >= mu0 = {mu0!r}, got {mu_max!r}")
    if callback is not None and not callable(callback):
        raise PiezoTypeError(f"callback: expected a callable or None, got {callback!r}")
    damping = require_choice("damping", damping, DAMPING_MODES)
    return max_iter, mu0, mu_increase, mu_decrease, tol, mu_max, damping


def levenberg_marquardt(
    residual_fn: Callable[[np.ndarray], np.ndarray],
    jacobian_fn: Callable[[np.ndarray], np.ndarray],
    p0,
    max_iter: int = 200,
    mu0: float = 1e-3,
    mu_increase: float = 10.0,
    mu_decrease: float = 0.1,
    tol: float = 1e-10,
    callback: Callable[[int, np.ndarray, float], bool | None] | None = None,
    *,
    mu_max: float = 1e10,
    damping: str = "marquardt",
    progress: Callable[[LMProgress], None] | None = None,
) -> LMResult:
    """Minimise ``0.5 * sum(residual_fn(p)**2)`` by Levenberg-Marquardt.

    Parameters
    ----------
    residual_fn : callable
        ``residual_fn(p) -> r``, a 1-D array of m residuals [any unit]. Its length must
        not change between calls. Non-finite residuals at a trial point reject the step.
    jacobian_fn : callable
        ``jacobian_fn(p) -> J``, the (m, n) matrix ``dr_i/dp_j`` [unit of r / unit of p].
        Always called at a point where ``residual_fn`` was just called.
    p0 : array_like
        Start parameters, 1-D of length n [any unit].
    max_iter : int
        Maximum iterations (Jacobian evaluations) [1].
    mu0 : float
        Initial damping [1].
    mu_increase : float
        Factor (> 1) applied to ``mu`` after a rejected step [1].
    mu_decrease : float
        Factor in (0, 1) applied to ``mu`` after an accepted step [1].
    tol : float
        Tolerance of the gradient, relative-cost-reduction and step tests (module
        docstring) [1].
    callback : callable, optional
        ``callback(k, p, cost)`` after each iteration k (1-based) with the current
        parameters (a copy) and cost; return True to stop.
    mu_max : float
        Largest damping tried before giving up [1].
    damping : {"marquardt", "levenberg"}
        Damping matrix ``diag(J^T J)`` or the identity.
    progress : callable, optional
        ``progress(LMProgress)`` after each iteration (iteration, cost, elapsed and
        estimated remaining time); None reports nothing.

    Returns
    -------
    LMResult
    """
    state = {"r": None, "m": None}

    def cost_fn(p):
        r = _eval_residual(residual_fn, p, state["m"])
        if state["m"] is None:
            bad = ~np.isfinite(r)
            if bad.any():
                i = int(np.argmax(bad))
                raise PiezoValueError(
                    f"residual_fn: expected finite residuals at p0, got {float(r[i])!r} at index {i}")
            state["m"] = r.size
        state["r"] = r
        return 0.5 * float(r @ r) if np.all(np.isfinite(r)) else np.inf

    def normal_fn(p):
        # called right after cost_fn(p) at an accepted point: state["r"] is r(p)
        J = _eval_jacobian(jacobian_fn, p, state["m"])
        return J.T @ J, J.T @ state["r"]

    return levenberg_marquardt_normal(cost_fn, normal_fn, p0, max_iter=max_iter, mu0=mu0, mu_increase=mu_increase,
                                      mu_decrease=mu_decrease, tol=tol, callback=callback, mu_max=mu_max,
                                      damping=damping, progress=progress)


def levenberg_marquardt_normal(
    cost_fn: Callable[[np.ndarray], float],
    normal_fn: Callable[[np.ndarray], tuple],
    p0,
    **options,
) -> LMResult:
    """Levenberg-Marquardt on the normal equations a caller forms itself (e.g. blockwise, compiled).

    The same iteration as :func:`levenberg_marquardt` (module docstring), for problems whose
    m x n Jacobian is too large to hold: the caller returns ``A = J^T J`` and ``g = J^T r``
    at a point, never J.

    Parameters
    ----------
    cost_fn : callable
        ``cost_fn(p) -> 0.5 * sum(r(p)**2)`` [unit of r squared]; inf (or NaN) for a point
        where the residuals are not finite (the step is rejected). Must be finite at p0.
    normal_fn : callable
        ``normal_fn(p) -> (A, g)``, the (n, n) matrix ``J^T J`` and the (n,) vector
        ``J^T r`` at p [unit of r squared / units of p squared, unit of r squared / unit of p].
        Always called at a point where ``cost_fn`` was just called (the last accepted one).
    p0
        As :func:`levenberg_marquardt`.
    **options
        ``max_iter``, ``mu0``, ``mu_increase``, ``mu_decrease``, ``tol``, ``callback``, ``mu_max``,
        ``damping``, ``progress``, by keyword, with the meanings and defaults of
        :func:`levenberg_marquardt`; and ``parallel_trials`` (default False): with two fit threads
        (:func:`~piezohybrid.ident.normal.fit_threads`) each trial step is evaluated beside the one a
        rejection would try next (damping times ``mu_increase``), on the worker thread. The steps taken
        and the result are those of one trial at a time; ``n_fev`` counts both. ``cost_fn`` must then be
        safe to call from two threads at once (no shared scratch).

    Returns
    -------
    LMResult
    """
    parallel = options.pop("parallel_trials", False)
    if not isinstance(parallel, bool):
        raise PiezoTypeError(f"parallel_trials: expected True or False, got {parallel!r}")
    unknown = sorted(set(options) - set(LM_DEFAULTS))
    if unknown:
        raise PiezoTypeError(f"{unknown[0]}: expected one of the options {', '.join(LM_DEFAULTS)}, "
                             "parallel_trials, got an unknown option")
    opts = {**LM_DEFAULTS, **options}
    pool = worker_thread() if parallel and fit_threads() > 1 else None
    max_iter, mu0, mu_increase, mu_decrease, tol, mu_max, damping = _validate_options(
        opts["max_iter"], opts["mu0"], opts["mu_increase"], opts["mu_decrease"], opts["tol"], opts["callback"],
        opts["mu_max"], opts["damping"])
    callback, progress = opts["callback"], opts["progress"]
    if progress is not None and not callable(progress):
        raise PiezoTypeError(f"progress: expected a callable or None, got {progress!r}")
    p = _as_params(p0)
    cost = float(cost_fn(p))
    if not math.isfinite(cost):
        raise PiezoValueError(f"cost_fn: expected a finite cost at p0, got {cost!r}")
    n = p.size
    t0 = time.perf_counter()
    time_cap = time_cap_check()  # None outside ident.fitprogress.fit_time_cap
    history = [cost]
    mu = mu0
    n_fev, n_jev = 1, 0
    converged = False
    message = f"max_iter = {max_iter} iterations reached"
    n_iter = 0
    for k in range(1, max_iter + 1):
        if cost == 0.0:
            converged, message = True, "cost is zero"
            break
        A, g = normal_fn(p)
        A = np.asarray(A, dtype=np.float64)
        g = np.asarray(g, dtype=np.float64)
        if A.shape != (n, n) or g.shape != (n,):
            raise PiezoValueError(f"normal_fn: expected A of shape ({n}, {n}) and g of shape ({n},), "
                                  f"got {A.shape} and {g.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(g))):
            raise PiezoValueError("normal_fn: expected finite J^T J and J^T r, got a non-finite entry")
        n_jev += 1
        if float(np.max(np.abs(g))) <= tol:
            converged, message = True, f"gradient max|J^T r| <= tol = {tol!r}"
            break
        d = _damping_diagonal(A, damping)
        accepted = False
        while mu <= mu_max:
            if pool is not None and mu * mu_increase <= mu_max:
                # the trial a rejection would take next, on the worker meanwhile (the same steps either way)
                ahead = pool.submit(_trial_or_error, cost_fn, p, A, g, mu * mu_increase, d)
                try:
                    step, p_new, cost_new = _trial(cost_fn, p, A, g, mu, d)
                finally:
                    nxt = ahead.result()
                n_fev += 2
                if cost_new < cost:
                    accepted = True
                    break
                mu *= mu_increase
                if isinstance(nxt, BaseException):  # raised only now that one trial at a time would reach it
                    raise nxt
                step, p_new, cost_new = nxt
            else:
                step, p_new, cost_new = _trial(cost_fn, p, A, g, mu, d)
                n_fev += 1
            if cost_new < cost:
                accepted = True
                break
            mu *= mu_increase
        if not accepted:
            message = f"no step lowers the cost with mu <= mu_max = {mu_max!r}"
            break
        reduction = cost - cost_new
        step_norm = float(np.linalg.norm(step))
        p_norm = float(np.linalg.norm(p))
        p, cost = p_new, cost_new
        mu = max(mu * mu_decrease, np.finfo(float).tiny)
        n_iter = k
        history.append(cost)
        if progress is not None:
            elapsed = time.perf_counter() - t0
            progress(LMProgress(k, max_iter, cost, elapsed, elapsed / k * (max_iter - k)))
        if time_cap is not None:
            time_cap()
        if callback is not None and callback(k, p.copy(), cost):
            message = f"stopped by callback at iteration {k}"
            break
        if reduction <= tol * (cost + reduction):
            converged, message = True, f"relative cost reduction <= tol = {tol!r}"
            break
        if step_norm <= tol * (p_norm + tol):
            converged, message = True, f"step norm <= tol * (|p| + tol), tol = {tol!r}"
            break
    return LMResult(
        p=p,
        cost=cost,
        n_iter=n_iter,
        converged=converged,
        history=np.asarray(history),
        message=message,
        mu=float(mu),
        n_fev=n_fev,
        n_jev=n_jev,
    )
