"""Tests of one-step / free-run validation and the error-against-horizon picture."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.kernel import pack_params, step_exog
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.validation import error_vs_horizon, kstep_predict, prediction_metrics, validate

SPEC = NarxSpec(input_lags=1, output_lags=2, delay=1)


def arx_system(n, noise, seed):
    """y[k] = 1.5 y[k-1] - 0.56 y[k-2] + 0.1 u[k-1] + 0.05 u[k-2] + e[k] (poles 0.8, 0.7): equation noise."""
    rng = np.random.default_rng(seed)
    u = np.sign(np.sin(np.arange(n) / 23.0)) + 0.5 * rng.normal(size=n)
    e = noise * rng.normal(size=n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.5 * y[k - 1] - 0.56 * y[k - 2] + 0.1 * u[k - 1] + 0.05 * u[k - 2] + e[k]
    return u, y


@pytest.fixture(scope="module")
def noisy():
    u, y = arx_system(1600, 0.02, seed=1)
    m = NarxModel(SPEC, ARX(), dt=1e-3).fit(u[:800], y[:800])
    return m, u[800:], y[800:]


def test_prediction_metrics_hand_case():
    ref = np.array([5.0, 0.0, 1.0, 2.0, 3.0])
    pred = np.array([-9.0, 0.0, 1.0, 4.0, 2.0])     # sample 0 skipped; errors 0, 0, 2, -1
    got = prediction_metrics(ref, pred, first=1)
    assert got["mae"] == pytest.approx(0.75)
    assert got["rmse"] == pytest.approx(math.sqrt(5.0 / 4.0))
    assert got["max_error"] == pytest.approx(2.0)
    assert got["nrmse"] == pytest.approx(math.sqrt(5.0 / 4.0) / 3.0)
    assert math.isnan(prediction_metrics(np.ones(3), np.zeros(3))["nrmse"])


def test_validate_reports_both_modes(noisy):
    m, u, y = noisy
    res = validate(m, u, y)
    first = SPEC.first_index
    assert res["first_index"] == first and res["n_samples"] == u.size - first
    one = m.predict(u, y, steps_ahead=1)
    free = m.predict(u, y)
    assert res["one_step"] == prediction_metrics(y, one, first)
    assert res["free_run"] == prediction_metrics(y, free, first)
    # equation noise 0.02: the one-step error is about the noise, the free run accumulates it
    assert res["one_step"]["rmse"] == pytest.approx(0.02, rel=0.15)
    assert res["free_run"]["rmse"] > 3 * res["one_step"]["rmse"]
    for key in ("mae", "rmse", "nrmse", "max_error"):
        assert res["one_step"][key] > 0


def test_validate_exact_model_has_zero_error():
    u, y = arx_system(300, 0.0, seed=2)
    m = NarxModel(SPEC, ARX()).fit(u, y)
    res = validate(m, u, y)
    scale = np.abs(y).max()
    for mode in ("one_step", "free_run"):
        assert res[mode]["max_error"] < 1e-10 * scale


def brute_kstep(model, u, y, h):
    """h-step-ahead prediction, one simulation per sample (the oracle)."""
    first = model.first_index
    params = pack_params(model)
    out = y.copy()
    for k in range(first, u.size):
        s = max(k - h + 1, first)
        state = model.init_state(u[:s], y[:s])
        for j in range(s, k + 1):
            v = step_exog(params, state, u[j], np.zeros(0))
        out[k] = v
    return out


def test_kstep_against_a_brute_force_oracle(noisy):
    m, u, y = noisy
    u, y = u[:150], y[:150]
    for h in (2, 3, 7):
        np.testing.assert_array_equal(kstep_predict(m, u, y, h), brute_kstep(m, u, y, h))


def test_kstep_limits_are_one_step_and_free_run(noisy):
    m, u, y = noisy
    np.testing.assert_array_equal(kstep_predict(m, u, y, 1), m.predict(u, y, steps_ahead=1))
    free = m.predict(u, y)
    np.testing.assert_array_equal(kstep_predict(m, u, y, u.size), free)
    np.testing.assert_array_equal(kstep_predict(m, u, y, u.size - SPEC.first_index), free)
    # one sample short of the free run: every sample but the last is still the free run's
    p = kstep_predict(m, u, y, u.size - SPEC.first_index - 1)
    np.testing.assert_array_equal(p[:-1], free[:-1])


def test_error_grows_with_the_horizon_on_a_noisy_system(noisy):
    m, u, y = noisy
    hs = [1, 2, 3, 4, 6, u.size]           # growth region, then the plateau (free run)
    err = error_vs_horizon(m, u, y, hs)
    assert np.all(np.diff(err) >= 0), err
    assert err[-1] > 3 * err[0]
    first = SPEC.first_index
    assert err[0] == prediction_metrics(y, m.predict(u, y, steps_ahead=1), first)["rmse"]
    assert err[-1] == prediction_metrics(y, m.predict(u, y), first)["rmse"]
    reset = error_vs_horizon(m, u, y, hs, mode="reset")
    assert np.all(np.diff(reset) >= 0), reset
    assert reset[0] == err[0] and reset[-1] == err[-1]
    assert np.all(reset[1:-1] <= err[1:-1])          # a reset block mixes 1..h-step errors
    mae = error_vs_horizon(m, u, y, 4, metric="mae")
    assert mae.shape == (1,) and mae[0] == prediction_metrics(y, kstep_predict(m, u, y, 4), first)["mae"]


def test_works_with_sugeno_models():
    u, y = arx_system(600, 0.01, seed=3)
    m = NarxModel(SPEC, SugenoEstimator(radii=0.7)).fit(u[:400], y[:400])
    a = validate(m, u[400:], y[400:])
    assert a["free_run"]["rmse"] >= a["one_step"]["rmse"] > 0.0
    e = error_vs_horizon(m, u[400:], y[400:], [1, 200])
    assert e[0] == pytest.approx(a["one_step"]["rmse"], rel=1e-12)
    assert e[1] == pytest.approx(a["free_run"]["rmse"], rel=1e-12)


def test_bad_inputs(noisy):
    m, u, y = noisy
    with pytest.raises(PiezoTypeError, match="model"):
        validate(ARX(), u, y)
    with pytest.raises(PiezoValueError, match="length of u"):
        validate(m, u, y[:-1])
    with pytest.raises(PiezoValueError, match="at least 3 samples"):
        validate(m, u[:2], y[:2])
    with pytest.raises(PiezoValueError, match="finite"):
        validate(m, u, np.where(np.arange(y.size) == 3, np.inf, y))
    with pytest.raises(PiezoValueError, match="horizon"):
        kstep_predict(m, u, y, 0)
    with pytest.raises(PiezoTypeError, match="horizons"):
        error_vs_horizon(m, u, y, [])
    with pytest.raises(PiezoTypeError, match=r"horizons\[1\]"):
        error_vs_horizon(m, u, y, [1, 2.5])
    with pytest.raises(PiezoValueError, match=r"horizons\[0\]"):
        error_vs_horizon(m, u, y, [0])
    with pytest.raises(PiezoValueError, match="mode"):
        error_vs_horizon(m, u, y, [1], mode="block")
    with pytest.raises(PiezoValueError, match="metric"):
        error_vs_horizon(m, u, y, [1], metric="r2")
    with pytest.raises(PiezoValueError, match="prediction"):
        prediction_metrics(y, y[:-1])
    with pytest.raises(PiezoValueError, match="first"):
        prediction_metrics(y, y, first=y.size)
