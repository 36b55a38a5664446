"""The quick order estimate of identify (ident.orders): true orders of known systems, held options, errors."""
import numpy as np
import pytest

from piezohybrid.errors import PiezoValueError
from piezohybrid.ident.orders import estimate_orders

N = 4000


def _arx(u):
    """y[k] = 1.2 y[k-1] - 0.5 y[k-2] + 0.8 u[k-2] + 0.4 u[k-3]: r_y 2, d 2, r_u 1 (u[k-2], u[k-3])."""
    y = np.zeros(u.size)
    for k in range(3, u.size):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.8 * u[k - 2] + 0.4 * u[k - 3]
    return y


def _narx(u):
    """y[k] = 0.5 y[k-1] - 0.2 y[k-3] + tanh(u[k-1]) + 0.3 u[k-2] y[k-1]: r_y 3, d 1, r_u 1."""
    y = np.zeros(u.size)
    for k in range(3, u.size):
        y[k] = 0.5 * y[k - 1] - 0.2 * y[k - 3] + np.tanh(u[k - 1]) + 0.3 * u[k - 2] * y[k - 1]
    return y


@pytest.mark.parametrize("system, true, linear", [(_arx, (1, 2, 2), True), (_narx, (1, 3, 1), False)])
@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_the_estimate_returns_the_true_orders(system, true, linear, noise):
    rng = np.random.default_rng(3)
    u = rng.uniform(-1.0, 1.0, N)
    y = system(u)
    y = y + noise * np.std(y) * rng.standard_normal(N)  # output (measurement) noise
    est = estimate_orders(u, y)
    assert (est.input_lags, est.output_lags, est.delay) == true
    assert est.linear is linear
    assert len(est.table) == 4 * 8 * 8  # d 0..3, r_u 0..7, r_y 1..8
    assert "input lags %d, output lags %d, delay %d" % true in est.reason()
    if noise == 0.0 and linear:
        assert est.rmse < 1e-6  # the linear map at the true orders is the system: its free run is exact


def test_given_orders_are_held_and_only_the_others_estimated():
    rng = np.random.default_rng(4)
    u = rng.uniform(-1.0, 1.0, N)
    y = _arx(u)
    est = estimate_orders(u, y, delay=1)
    # with d = 1 the input terms must reach u[k-3]: r_u = 2 (u[k-1], u[k-2], u[k-3])
    assert (est.delay, est.input_lags, est.output_lags) == (1, 2, 2)
    assert {r[0] for r in est.table} == {1}
    est = estimate_orders(u, y, input_lags=3, output_lags=2)
    assert {(r[1], r[2]) for r in est.table} == {(3, 2)}


def test_bad_records_are_refused_in_one_line():
    with pytest.raises(PiezoValueError, match="y: expected a signal that varies"):
        estimate_orders(np.arange(500.0), np.ones(500))
    with pytest.raises(PiezoValueError, match="expected at least 60 samples"):
        estimate_orders(np.arange(40.0), np.arange(40.0))
    with pytest.raises(PiezoValueError, match="finite"):
        estimate_orders(np.r_[np.nan, np.arange(499.0)], np.arange(500.0))


def test_identify_default_structure_reads_only_the_fit_part():
    from piezohybrid.ident.workflow import default_structure
    rng = np.random.default_rng(5)
    u = rng.uniform(-1.0, 1.0, 3000)
    y = _narx(u)
    chosen, reason = default_structure(u, y, 0.3)
    assert chosen == {"model": "anfis", "input_lags": 1, "output_lags": 3, "delay": 1}
    assert "nonlinear" in reason and "map anfis" in reason
    y_bad = y.copy()
    y_bad[2100:] = rng.standard_normal(900) * 100.0  # the held-out last 30 %: garbage, never read
    assert default_structure(u, y_bad, 0.3) == (chosen, reason)
    chosen, reason = default_structure(u, y, 0.3, model="semilinear", delay=1)
    assert chosen["model"] == "semilinear" and "given: model, delay" in reason
