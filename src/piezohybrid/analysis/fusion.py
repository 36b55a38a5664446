"""Error statistics and optimal weight of the model-based drift correction (ch5).

The fused charge is ``q_opt[k] = w_a q_DCA[k] + (1 - w_a) q_model[k]`` with
``q_DCA[k] = q_opt[k-1] + Ts (I_s[k] + e_Is[k])`` (ch5 eqs 12-13). With a
current error of mean mu1, standard deviation sigma1 [A] and a model error of
mean mu2, standard deviation sigma2 [C], the steady-state error of q_opt has
(ch5 eqs 25-31, for 0 <= w_a < 1)::

    mean     = (Ts w_a mu1 + (1 - w_a) mu2) / (1 - w_a)                    (29)
    variance = (Ts^2 w_a^2 sigma1^2 + (1 - w_a)^2 sigma2^2) / (1 - w_a^2)  (30)
    MSE      = mean^2 + variance                                           (31)

The thesis's numbers versus the equations
-----------------------------------------
With the statistics stated in ch5 section 4.3 (mu1 = -0.00041 A,
sigma1 = 8.023e-5 A, mu2 = 1e-5 C, sigma2 = 4e-6 C, Ts = 1e-4 s),
:func:`optimal_fusion_weight` gives **w_a = 0.995917** and
**MSE = 4.0565e-14 C^2**; the model alone (w_a = 0) has
MSE = mu2^2 + sigma2^2 = 1.16e-10 C^2, a reduction by a factor of about 2860.
The thesis prints w_a = 0.9460 and MSE = 4.76e-13 C^2 (factor 243), and its
eq 32 does not follow from eqs 29-31: its constant 1.68e-15 is
(Ts * 4.1e-4)^2, i.e. (Ts mu1)^2 rather than (Ts sigma1)^2 = 6.44e-17, and
its sigma2^2 term is printed as 1e-5 instead of 1.6e-11. Minimising eq 32 as
printed (:func:`printed_eq32_mse`) gives w_a = 0.99919 and MSE = 5.7e-9 C^2,
which matches neither. At the printed w_a = 0.9460, eqs 29-31 give
MSE = 8.66e-11 C^2. The printed optimum therefore cannot be reproduced from
the printed statistics; this module reports what the equations give.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from piezohybrid.errors import PiezoValueError, require_finite, require_positive

__all__ = [
    "fusion_error_stats",
    "optimal_fusion_weight",
    "printed_eq32_mse",
    "THESIS_CH5_STATS",
    "THESIS_CH5_PRINTED",
]

_W_MAX = 1.0 - 1e-12  # largest w_a searched; w_a = 1 is the pure, drifting integrator


def _validate_stats(ts, mu1, sigma1, mu2, sigma2):
    ts = require_positive("ts", ts)
    mu1 = require_finite("mu1", mu1)
    sigma1 = require_positive("sigma1", sigma1, allow_zero=True)
    mu2 = require_finite("mu2", mu2)
    sigma2 = require_positive("sigma2", sigma2, allow_zero=True)
    return ts, mu1, sigma1, mu2, sigma2


def _stats(w: float, ts: float, mu1: float, sigma1: float, mu2: float, sigma2: float) -> tuple[float, float, float]:
    mean = (ts * w * mu1 + (1.0 - w) * mu2) / (1.0 - w)
    var = (ts * ts * w * w * sigma1 * sigma1 + (1.0 - w) ** 2 * sigma2 * sigma2) / (1.0 - w * w)
    return mean, var, mean * mean + var


def fusion_error_stats(w_a: float, ts: float, mu1: float, sigma1: float, mu2: float,
                       sigma2: float) -> tuple[float, float, float]:
    """Steady-state mean, variance and MSE of the fused charge error (ch5 eqs 29-31).

    Parameters
    ----------
    w_a : float
        Weight of the DCA integrator [-], in [0, 1); w_a = 1 diverges (drift).
    ts : float
        Sampling interval [s].
    mu1 : float
        Mean of the current measurement error [A].
    sigma1 : float
        Standard deviation of the current measurement error [A], >= 0.
    mu2 : float
        Mean of the model's charge error [C].
    sigma2 : float
        Standard deviation of the model's charge error [C], >= 0.

    Returns
    -------
    (mean, variance, mse) : tuple of float
        Mean [C], variance [C^2] and mean square error [C^2].
    """
    w_a = require_finite("w_a", w_a)
    if not (0.0 <= w_a < 1.0):
        raise PiezoValueError(f"w_a: expected a value in [0, 1) (w_a = 1 drifts), got {w_a!r}")
    ts, mu1, sigma1, mu2, sigma2 = _validate_stats(ts, mu1, sigma1, mu2, sigma2)
    return _stats(w_a, ts, mu1, sigma1, mu2, sigma2)


def optimal_fusion_weight(ts: float, mu1: float, sigma1: float, mu2: float, sigma2: float) -> tuple[float, float]:
    """Weight w_a in [0, 1) that minimises the MSE of ch5 eq 31.

    The MSE is first evaluated on a grid that is linear on [0, 0.99] and
    logarithmic in (1 - w_a) from 1e-2 to 1e-12 (the optimum usually sits very
    close to 1), and then refined by bounded scalar minimisation
    (``scipy.optimize.minimize_scalar(method="bounded")``) between the two grid
    neighbours of the best grid point, so that a second local minimum cannot
    capture the search.

    Parameters
    ----------
    ts : float
        Sampling interval [s].
    mu1 : float
        Mean of the current measurement error [A].
    sigma1 : float
        Standard deviation of the current measurement error [A].
    mu2 : float
        Mean of the model's charge error [C].
    sigma2 : float
        Standard deviation of the model's charge error [C].

    Returns
    -------
    (w_a, mse) : tuple of float
        Optimal weight [-] and its MSE [C^2]. If the MSE only falls towards
        w_a = 1 (no current error at all), w_a is close to 1 - 1e-12.
    """
    ts, mu1, sigma1, mu2, sigma2 = _validate_stats(ts, mu1, sigma1, mu2, sigma2)
    grid = np.concatenate([np.linspace(0.0, 0.99, 100), 1.0 - np.logspace(-2, -12, 400)[1:]])
    mse = np.array([_stats(w, ts, mu1, sigma1, mu2, sigma2)[2] for w in grid])
    i = int(np.argmin(mse))
    lo = grid[max(i - 1, 0)]
    hi = grid[min(i + 1, grid.size - 1)]
    best_w, best_mse = float(grid[i]), float(mse[i])
    if hi > lo:
        res = minimize_scalar(lambda w: _stats(w, ts, mu1, sigma1, mu2, sigma2)[2],
                              bounds=(lo, min(hi, _W_MAX)), method="bounded",
                              options={"xatol": 1e-14 + 1e-9 * (hi - lo)})
        if res.fun <= best_mse:
            best_w, best_mse = float(res.x), float(res.fun)
    return best_w, best_mse


def printed_eq32_mse(w_a: float) -> float:
    """ch5 eq 32 exactly as printed in the thesis, for comparison only [C^2].

    ``((-4.1e-8 w + 1e-5 (1 - w))^2 / (1 - w)^2
    + (1.68e-15 w^2 + 1e-5 (1 - w)^2) / (1 - w^2))``. It does not follow from
    eqs 29-31 with the stated statistics (see the module docstring); use
    :func:`fusion_error_stats` for the real value.

    Parameters
    ----------
    w_a : float
        Weight of the DCA integrator [-], in [0, 1).

    Returns
    -------
    float
        The printed expression's value [C^2 as labelled by the thesis].
    """
    w = require_finite("w_a", w_a)
    if not (0.0 <= w < 1.0):
        raise PiezoValueError(f"w_a: expected a value in [0, 1), got {w!r}")
    mean_term = (-4.1e-8 * w + 1e-5 * (1.0 - w)) ** 2 / (1.0 - w) ** 2
    var_term = (1.68e-15 * w * w + 1e-5 * (1.0 - w) ** 2) / (1.0 - w * w)
    return mean_term + var_term


# Stated statistics of ch5 section 4.3, for experiments and tests.
THESIS_CH5_STATS = {"ts": 1e-4, "mu1": -0.00041, "sigma1": 8.023e-5, "mu2": 1e-5, "sigma2": 4e-6}
THESIS_CH5_PRINTED = {"w_a": 0.9460, "mse": 4.76e-13, "mse_model_alone": 1.16e-10}

