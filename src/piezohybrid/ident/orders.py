"""Quick order estimate of a NARX structure from a recording: input lags, output lags and delay.

What ``identify`` uses when no structure option is given (issue 15 item 3). The NARX
regressor of ch2 eq 2.9 (``u[k-d] .. u[k-d-r_u]``, ``y[k-1] .. y[k-r_y]``) is scored for
every (d, r_u, r_y) of a small grid by the **free-run** validation error (ch4.2 eq 16) of
a linear and of a quadratic map of those regressors (constant, linear and all pairwise
products: a polynomial NARX), each fitted by least squares on the first part of the
record and simulated over the last part. A candidate's error is the smaller of the two.
The chosen structure is the one with the **fewest regressors** whose error is within
``tolerance`` of the best one (plus an absolute floor of ``FLOOR`` of the output's
standard deviation, for noise-free data), ties broken by the error: a regressor that is
missing leaves an error no other lag removes, one too many lowers it by little.

Why free run and not one-step: with measurement noise on the output, more output lags
keep lowering the one-step error (they model the noise, ch4.2 Table 1's lesson), while the
free-run error of an over-ordered model stays at the noise level.

The quadratic map is fitted once for the largest regressor set: its Gram matrix holds
every candidate's normal equations as a sub-block, so each candidate is a small solve
and one compiled simulation (:func:`_quadratic_free_run`), not a pass over the data.
The comparison of the linear and the quadratic map at the chosen orders says whether
the recording looks linear (then ARX is the sensible map). The estimate is quick, not
exhaustive: terms that change the free-run error by less than ``tolerance`` are left
out; ``identify --auto`` searches further.

All errors here are on the standardised output (divide by its standard deviation), so
they are fractions of that standard deviation.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.linalg import cho_factor, cho_solve

from ..errors import PiezoValueError, require_in_range, require_int, require_signal

__all__ = ["OrderEstimate", "estimate_orders", "FLOOR", "TOLERANCE", "LINEAR_GAIN"]

#: Relative slack of the validation RMSE over the best candidate's within which fewer regressors win.
TOLERANCE = 0.1
#: Absolute slack, as a fraction of the output's standard deviation (noise-free data reach ~0).
FLOOR = 1e-3
#: The quadratic map must lower the validation RMSE at the chosen orders by more than this share for
#: the recording to count as nonlinear.
LINEAR_GAIN = 0.1
#: Rows used at most (evenly spaced over the record), so a long recording costs no more than this.
MAX_ROWS = 6000
#: Samples of the free run that scores each candidate, at most.
MAX_VALIDATION = 20000
#: A free run beyond this many times the largest |standardised output| counts as diverged.
DIVERGED = 10.0
#: Relative ridge of the normal equations (of the mean diagonal): over-ordered noise-free data are collinear.
RIDGE = 1e-10


@dataclass
class OrderEstimate:
    """Result of :func:`estimate_orders`.

    ``input_lags`` r_u, ``output_lags`` r_y and ``delay`` d [samples] as :class:`NarxSpec`
    counts them; ``rmse`` the quadratic map's free-run validation RMSE at them (inf if it
    diverged), ``linear_rmse`` the linear map's, ``best_rmse`` the lowest of any candidate
    [fractions of the output's std]; ``linear`` whether the quadratic terms lower the error by
    less than :data:`LINEAR_GAIN`; ``n_rows`` the samples of the scoring free run; ``table``
    one ``(d, r_u, r_y, rmse, linear_rmse)`` per candidate; ``tolerance`` the slack used.
    """

    input_lags: int
    output_lags: int
    delay: int
    rmse: float
    best_rmse: float
    linear_rmse: float
    linear: bool
    n_rows: int
    table: list = field(default_factory=list)
    tolerance: float = TOLERANCE

    def reason(self) -> str:
        """One line: what was picked and why."""
        gain = 1.0 - self.rmse / self.linear_rmse if self.linear_rmse > 0 else 0.0
        err = min(self.rmse, self.linear_rmse)
        return (f"input lags {self.input_lags}, output lags {self.output_lags}, delay {self.delay}: the fewest "
                f"regressors whose free-run validation RMSE ({err:.3g} of the output's std) is within "
                f"{self.tolerance:.0%} of the best of {len(self.table)} structures ({self.best_rmse:.3g}); a quadratic "
                f"map lowers the linear one's error there by {max(gain, 0.0):.0%}, so the data look "
                + ("linear" if self.linear else "nonlinear"))


@njit(cache=True)
def _quadratic_free_run(w, pairs, u, y, nu, ny, start, stop, limit):
    """Free-run RMSE over samples ``start..stop-1`` of the quadratic map ``w`` (ch4.2 eq 16).

    ``w`` = [constant, m linear weights, one weight per row of ``pairs``]; the base
    regressors are ``u[k-0..k-nu+1]`` (measured input) and ``y[k-1..k-ny]`` (simulated,
    started from the measured ``y[start-ny..start-1]``). inf once ``|y| > limit`` (diverged).
    """
    m = nu + ny
    ys = y.copy()
    phi = np.empty(m)
    acc = 0.0
    for k in range(start, stop):
        for j in range(nu):
            phi[j] = u[k - j]
        for i in range(ny):
            phi[nu + i] = ys[k - 1 - i]
        f = w[0]
        for j in range(m):
            f += w[1 + j] * phi[j]
        for p in range(pairs.shape[0]):
            f += w[1 + m + p] * phi[pairs[p, 0]] * phi[pairs[p, 1]]
        if not abs(f) <= limit:
            return np.inf
        ys[k] = f
        e = f - y[k]
        acc += e * e
    return np.sqrt(acc / (stop - start))


def _quadratic_pairs(m: int) -> np.ndarray:
    """Index pairs (i, j), i <= j, of the products of ``m`` base regressors."""
    i, j = np.triu_indices(m)
    return np.stack([i, j], axis=1)


def _solve(G: np.ndarray, b: np.ndarray, idx: np.ndarray) -> np.ndarray:
    Gs = G[np.ix_(idx, idx)]
    lam = RIDGE * float(np.trace(Gs)) / idx.size
    Gs[np.diag_indices(idx.size)] += lam
    return cho_solve(cho_factor(Gs, check_finite=False), b[idx], check_finite=False)


def estimate_orders(u, y, *, max_input_lags: int = 7, max_output_lags: int = 8, max_delay: int = 3,
                    input_lags: int | None = None, output_lags: int | None = None, delay: int | None = None,
                    validation: float = 0.3, tolerance: float = TOLERANCE) -> OrderEstimate:
    """Estimate r_u, r_y and d of a NARX model of ``y`` driven by ``u`` (module docstring).

    Parameters
    ----------
    u, y : array_like (n,)
        Input [input units] and output [output units] of one record (the fit part only:
        nothing held out for testing should be passed).
    max_input_lags, max_output_lags, max_delay : int
        Largest r_u, r_y (>= 1) and d searched [samples].
    input_lags, output_lags, delay : int, optional
        Values given by the user: held fixed, only the others are estimated.
    validation : float
        Fraction of the rows at the end that scores the candidates.
    tolerance : float
        Relative slack over the best validation RMSE (:data:`TOLERANCE`).
    """
    u = require_signal("u", u)
    y = require_signal("y", y)
    if y.size != u.size:
        raise PiezoValueError(f"y: expected {u.size} samples (the length of u), got {y.size}")
    if not (np.isfinite(u).all() and np.isfinite(y).all()):
        raise PiezoValueError("u, y: expected finite samples for the order estimate (--clean interpolates)")
    mu = require_int("max_input_lags", max_input_lags, minimum=0)
    my = require_int("max_output_lags", max_output_lags, minimum=1)
    md = require_int("max_delay", max_delay, minimum=0)
    require_in_range("validation", validation, 0.05, 0.9)
    require_in_range("tolerance", tolerance, 0.0, 10.0)
    ds = range(md + 1) if delay is None else [require_int("delay", delay, minimum=0)]
    rus = range(mu + 1) if input_lags is None else [require_int("input_lags", input_lags, minimum=0)]
    rys = range(1, my + 1) if output_lags is None else [require_int("output_lags", output_lags, minimum=0)]
    nu = max(ds) + max(rus) + 1  # base input columns u[k-0] .. u[k-nu+1]
    ny = max(rys)  # base output columns y[k-1] .. y[k-ny]
    first = max(nu - 1, ny)
    n_rows = u.size - first
    if n_rows < 50:
        raise PiezoValueError(f"u: expected at least {first + 50} samples for the order estimate, got {u.size}")
    su, sy = float(np.std(u)), float(np.std(y))
    if su == 0.0 or sy == 0.0:
        raise PiezoValueError(f"{'u' if su == 0.0 else 'y'}: expected a signal that varies, got a constant")
    un, yn = (u - u.mean()) / su, (y - y.mean()) / sy
    k_val = first + int(round(n_rows * (1.0 - validation)))  # the free run scores samples k_val .. stop-1
    stop = min(u.size, k_val + MAX_VALIDATION)
    rows = np.arange(first, k_val)
    if rows.size > MAX_ROWS:
        rows = rows[np.linspace(0, rows.size - 1, MAX_ROWS).astype(np.int64)]
    base = np.column_stack([un[rows - j] for j in range(nu)] + [yn[rows - i] for i in range(1, ny + 1)])
    m = base.shape[1]
    pairs = _quadratic_pairs(m)
    F = np.column_stack([np.ones(rows.size), base, base[:, pairs[:, 0]] * base[:, pairs[:, 1]]])
    G, b = F.T @ F, F.T @ yn[rows]
    limit = DIVERGED * float(np.max(np.abs(yn)))
    table = []
    for d in ds:
        for ru in rus:
            for ry in rys:
                cols = np.zeros(m, bool)
                cols[d:d + ru + 1] = True
                cols[nu:nu + ry] = True
                lin = np.concatenate([[0], 1 + np.flatnonzero(cols)])
                quad = np.concatenate([lin, 1 + m + np.flatnonzero(cols[pairs[:, 0]] & cols[pairs[:, 1]])])
                errs = []
                for idx in (quad, lin):
                    w = np.zeros(F.shape[1])
                    w[idx] = _solve(G, b, idx)
                    errs.append(float(_quadratic_free_run(w, pairs, un, yn, nu, ny, k_val, stop, limit)))
                table.append((d, ru, ry, errs[0], errs[1]))
    best = min(min(r[3], r[4]) for r in table)
    if not np.isfinite(best):
        raise PiezoValueError("u, y: expected a record some linear or quadratic NARX model can simulate, got "
                              "only diverging free runs (give --input-lags, --output-lags and --delay)")
    bound = best * (1.0 + tolerance) + FLOOR
    ok = [r for r in table if min(r[3], r[4]) <= bound]
    d, ru, ry, e_q, e_l = min(ok, key=lambda r: (r[1] + 1 + r[2], min(r[3], r[4]), r[0]))
    linear = not e_q < (1.0 - LINEAR_GAIN) * e_l - FLOOR
    return OrderEstimate(input_lags=ru, output_lags=ry, delay=d, rmse=e_q, best_rmse=best, linear_rmse=e_l,
                         linear=bool(linear), n_rows=int(stop - k_val), table=table, tolerance=float(tolerance))
