"""Tests of the hybrid velocity method (ch4.3 eq 21)."""
import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.anfis import Anfis
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.hybrid import HybridVelocity, fit_velocity_gain, hybrid_params, hybrid_step
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import NarxSpec

DT = 1e-3                 # [s]
GAIN = 1.4e-3             # K / Rs [m / (V s)]: 0.07 m/C over 50 Ohm
n = 600


def drive(seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    return 20.0 * (2.0 * np.abs(((t / 40.0) % 2.0) - 1.0) - 1.0) + 0.2 * rng.normal(size=n)   # [V]


def arx_model(spec, coef, intercept=0.0, dt=DT):
    est = ARX.from_dict({"model": "ARX", "format_version": 1,
                         "hyperparameters": {"ridge": 0.0, "fit_intercept": True},
                         "n_features_in": len(coef), "coef": list(coef), "intercept": intercept})
    return NarxModel.from_fitted(spec, est, dt=dt)


def simulate(model, u):
    """Exact output of a known model (free run from zeros) [m]."""
    return model.predict(u, np.zeros(u.size))


def sensing_voltage(y):
    """V_s whose increments are exactly the output's: y[k] - y[k-1] = GAIN * DT * vs[k] [V]."""
    vs = np.empty_like(y)
    vs[0] = 0.37                                   # never used (eq 21 sums samples >= 1)
    vs[1:] = np.diff(y) / (GAIN * DT)
    return vs


# a second-order exact model: u[k-1], u[k-2], y[k-1], y[k-2]
SPEC2 = NarxSpec(input_lags=1, output_lags=2, delay=1)
COEF2 = [2e-8, 1e-8, 1.3, -0.42]
# third order, with lags before the anchor for small N
SPEC3 = NarxSpec(input_lags=0, output_lags=3, delay=1)
COEF3 = [3e-8, 1.2, -0.3, -0.05]
# an integrating first-order toy: y[k] = y[k-1] + b (u[k-1] - u[k-2]) (displacement follows the voltage)
SPEC1 = NarxSpec(input_lags=1, output_lags=1, delay=1)
B = 2.5e-7                                        # [m/V]


def test_n1_is_the_plain_free_run_bit_for_bit():
    u = drive()
    m = NarxModel(NarxSpec(input_lags=2, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True),
                  SugenoEstimator(radii=0.6, anfis=Anfis(n_epochs=3)), dt=DT)
    y = simulate(arx_model(SPEC2, COEF2), u)
    m.fit(u, y)
    vs = np.random.default_rng(1).normal(size=n)
    np.testing.assert_array_equal(HybridVelocity(m, 1, GAIN).predict(u, vs, y), m.predict(u, y))
    a = arx_model(SPEC2, COEF2, 1e-9)
    np.testing.assert_array_equal(HybridVelocity(a, 1, GAIN).predict(u, vs, y), a.predict(u, y))


@pytest.mark.parametrize("N", [1, 2, 3, 5, 8, 40])
def test_exact_model_and_exact_velocity_reproduce_y_for_any_n(N):
    u = drive(2)
    model = arx_model(SPEC2, COEF2)
    y = simulate(model, u)
    vs = sensing_voltage(y)
    got = HybridVelocity(model, N, GAIN).predict(u, vs, y)
    np.testing.assert_allclose(got, y, rtol=0, atol=1e-9 * np.abs(y).max())


def test_biased_model_free_run_drifts_hybrid_error_is_bounded_by_n():
    u = drive(3)
    exact = arx_model(SPEC1, [B, -B, 1.0])
    y = simulate(exact, u)
    vs = sensing_voltage(y)
    eps = 1e-9                                       # model bias per sample [m]
    biased = arx_model(SPEC1, [B, -B, 1.0], eps)
    first = SPEC1.first_index
    k = np.arange(first, n)
    free = biased.predict(u, y)
    np.testing.assert_allclose(free[first:] - y[first:], eps * (k - first + 1), rtol=1e-6)   # linear drift
    maes = []
    for N in (1, 2, 3, 4, 6, 8):
        h = HybridVelocity(biased, N, GAIN).predict(u, vs, y)
        # e(k) = e(k-N) + eps: one model error per N samples (ch4.3 eqs 22-25)
        np.testing.assert_allclose(h[first:] - y[first:], eps * ((k - first) // N + 1), rtol=1e-6)
        maes.append(np.mean(np.abs(h - y)[first:]))
    np.testing.assert_array_equal(HybridVelocity(biased, 1, GAIN).predict(u, vs, y), free)
    # with an exact velocity the error falls as N grows: nothing but the model error accumulates
    assert np.all(np.diff(maes) < 0), maes
    assert maes[-1] < maes[0] / 6


def test_sensing_bias_makes_the_error_grow_with_n():
    u = drive(4)
    exact = arx_model(SPEC1, [B, -B, 1.0])
    y = simulate(exact, u)
    vbias = 0.02                                     # V_bias of ch4.3 eq 20 [V]
    vs = sensing_voltage(y) + vbias
    first = SPEC1.first_index
    maes = [np.mean(np.abs(HybridVelocity(exact, N, GAIN).predict(u, vs, y) - y)[first:]) for N in range(1, 7)]
    assert maes[0] < 1e-9 * np.abs(y).max()            # the plain exact model ignores V_s
    assert np.all(np.diff(maes) > 0), maes               # the other side of the trade-off (ch4.3 sec 3)
    # closed form for N = 3: e(k) = e(k-3) + 2 GAIN DT vbias once the window is full
    h = HybridVelocity(exact, 3, GAIN).predict(u, vs, y)
    e = h - y
    kk = np.arange(first + 3, n)
    np.testing.assert_allclose(e[kk] - e[kk - 3], 2 * GAIN * DT * vbias, rtol=1e-6)


def plain_hybrid(model, u, vs, y0, N, gain, dt):
    """Eq 21 for every output lag from the common anchor d^(k-N), written out per sample (the oracle)."""
    spec = model.spec
    first, ry, d, nu = spec.first_index, spec.output_lags, spec.delay, spec.input_lags + 1
    dh = np.zeros(u.size)
    dh[:first] = y0[:first]
    for k in range(first, u.size):
        row = [u[k - d - i] for i in range(nu)]
        a = max(k - N, 0)
        for i in range(1, ry + 1):
            if k - i <= a:
                row.append(dh[k - i])
            else:
                row.append(dh[a] + gain * dt * sum(vs[a + 1:k - i + 1]))
        dh[k] = model.predict_regressors(np.array([row]))[0]
    return dh


@pytest.mark.parametrize("N, order", [(2, 2), (3, 2), (6, 2), (2, 3), (3, 3), (4, 3)])
def test_kernel_matches_a_plain_python_version_of_eq_21(N, order):
    u = drive(5)
    spec, coef = (SPEC2, COEF2) if order == 2 else (SPEC3, COEF3)
    model = arx_model(spec, coef, 3e-9)
    y = simulate(arx_model(spec, coef), u)
    vs = np.random.default_rng(N).normal(size=n)
    got = HybridVelocity(model, N, GAIN).predict(u, vs, y)
    np.testing.assert_allclose(got, plain_hybrid(model, u, vs, y, N, GAIN, DT), rtol=1e-12,
                               atol=1e-12 * np.abs(got).max())


def test_step_function_streams_the_prediction():
    u = drive(6)
    model = arx_model(SPEC2, COEF2, 1e-9)
    y = simulate(arx_model(SPEC2, COEF2), u)
    vs = sensing_voltage(y) + 0.01
    hv = HybridVelocity(model, 4, GAIN)
    first = hv.first_index
    state, hstate = hv.init_state(u[:first], y[:first], vs[:first])
    params, hpar = hv.kernel_args()
    got = [hybrid_step(params, state, hstate, hpar, u[k], vs[k], np.zeros(0))
           for k in range(first, n)]
    np.testing.assert_array_equal(got, hv.predict(u, vs, y)[first:])
    np.testing.assert_array_equal(hpar, [4.0, GAIN * DT, 4.0, 3.0])
    np.testing.assert_array_equal(hybrid_params(0, 1, GAIN, DT), [1.0, GAIN * DT, 1.0, 1.0])


def test_fit_velocity_gain_recovers_k_over_rs():
    u = drive(7)
    y = simulate(arx_model(SPEC2, COEF2), u)
    vs = sensing_voltage(y)
    for w in (1, 3, 7):
        assert fit_velocity_gain(vs, y, DT, window=w) == pytest.approx(GAIN, rel=1e-12)
    rng = np.random.default_rng(8)
    noisy = vs + 0.01 * np.std(vs) * rng.normal(size=n)
    assert fit_velocity_gain(noisy, y, DT) == pytest.approx(GAIN, rel=1e-3)
    # units: the same recording at half the sampling interval has V_s twice as large per increment
    assert fit_velocity_gain(2 * vs, y, DT / 4) == pytest.approx(2 * GAIN, rel=1e-12)


def test_bad_inputs():
    u = drive()
    model = arx_model(SPEC2, COEF2)
    y = simulate(model, u)
    vs = sensing_voltage(y)
    with pytest.raises(PiezoValueError, match="n: expected an integer >= 1"):
        HybridVelocity(model, 0, GAIN)
    with pytest.raises(PiezoTypeError, match="n"):
        HybridVelocity(model, 2.5, GAIN)
    with pytest.raises(PiezoValueError, match="velocity_gain"):
        HybridVelocity(model, 2, float("nan"))
    with pytest.raises(PiezoValueError, match="model has no dt"):
        HybridVelocity(arx_model(SPEC2, COEF2, dt=None), 2, GAIN)
    with pytest.raises(PiezoValueError, match="0.001"):
        HybridVelocity(model, 2, GAIN, dt=1e-4)
    with pytest.raises(PiezoTypeError, match="model"):
        HybridVelocity(ARX(), 2, GAIN)
    hv = HybridVelocity(arx_model(SPEC2, COEF2, dt=None), 2, GAIN, dt=DT)
    assert hv.dt == DT
    with pytest.raises(PiezoValueError, match="vs: expected 600"):
        hv.predict(u, vs[:-1], y)
    with pytest.raises(PiezoValueError, match="y0: expected at least 2"):
        hv.predict(u, vs, y[:1])
    with pytest.raises(PiezoValueError, match="y0: expected at most"):
        hv.predict(u[:10], vs[:10], y)
    with pytest.raises(PiezoTypeError, match="y0"):
        hv.predict(u, vs, y[:, None])
    with pytest.raises(PiezoValueError, match="finite"):
        hv.predict(u, np.where(np.arange(n) == 5, np.nan, vs), y)
    with pytest.raises(PiezoValueError, match="u: expected at least 3"):
        hv.predict(u[:2], vs[:2], y[:2])
    with pytest.raises(PiezoValueError, match="vs_hist"):
        hv.init_state(u[:2], y[:2], vs[:3])
    with pytest.raises(PiezoValueError, match="dt"):
        fit_velocity_gain(vs, y, 0.0)
    with pytest.raises(PiezoValueError, match="length of vs"):
        fit_velocity_gain(vs, y[:-1], DT)
    with pytest.raises(PiezoValueError, match="window"):
        fit_velocity_gain(vs, y, DT, window=0)
    with pytest.raises(PiezoValueError, match="window"):
        fit_velocity_gain(vs[:5], y[:5], DT, window=5)
    with pytest.raises(PiezoValueError, match="all zeros"):
        fit_velocity_gain(np.zeros(n), y, DT)
