"""ident.benchmarks: the Wiener-Hammerstein and Duffing generators against closed forms and invariants."""
import numpy as np
import pytest
from scipy import linalg, signal

from piezohybrid.errors import PiezoValueError
from piezohybrid.ident.benchmarks import (WH_FS, band_limited_noise, duffing, duffing_rk4, filter_df2t,
                                          wh_filters, wiener_hammerstein)
from piezohybrid.ident.search import search


def test_filter_stage_equals_scipy_lfilter():
    rng = np.random.default_rng(0)
    (b1, a1), _ = wh_filters()
    x = rng.standard_normal(500)
    assert np.allclose(filter_df2t(b1, a1, x), signal.lfilter(b1, a1, x), rtol=0, atol=1e-12)


def test_wh_filters_have_the_published_orders_ripple_and_stop_band():
    (b1, a1), (b2, a2) = wh_filters()
    assert a1.size == 4 and a2.size == 4  # third order each
    f, h1 = signal.freqz(b1, a1, worN=np.array([10.0, 4400.0]), fs=WH_FS)
    assert abs(h1[0]) == pytest.approx(1.0, abs=1e-4)  # odd order: unit gain at DC
    assert 20 * np.log10(abs(h1[1])) == pytest.approx(-0.5, abs=1e-3)  # pass-band edge at the ripple
    _, h2 = signal.freqz(b2, a2, worN=np.linspace(5000.0, 25000.0, 200), fs=WH_FS)
    assert 20 * np.log10(np.abs(h2)).max() <= -40.0 + 1e-6  # stop band from 5 kHz


def test_wh_with_identity_nonlinearity_is_the_product_of_its_filters():
    rec = wiener_hammerstein(2000, seed=3, noise=0.0, nonlinearity="identity")
    (b1, a1), (b2, a2) = wh_filters()
    expect = signal.lfilter(np.convolve(b1, b2), np.convolve(a1, a2), rec.u)
    assert np.allclose(rec.y_true, expect, rtol=0, atol=1e-10)
    assert np.array_equal(rec.y, rec.y_true)


def test_wh_steady_state_is_g2_of_f_of_g1_dc():
    (b1, a1), (b2, a2) = wh_filters()
    g1, g2 = b1.sum() / a1.sum(), b2.sum() / a2.sum()
    u = np.full(4000, 0.8)
    from piezohybrid.ident.benchmarks import _static_map
    for kind, expect in (("tanh", 0.6 * np.tanh(0.8 * g1 / 0.6)), ("diode", 0.6 * np.tanh(0.8 * g1 / 0.6))):
        y = filter_df2t(b2, a2, _static_map(filter_df2t(b1, a1, u), kind, 0.6))
        assert y[-1] == pytest.approx(g2 * expect, rel=1e-9)
    y = filter_df2t(b2, a2, _static_map(filter_df2t(b1, a1, -u), "diode", 0.6))
    assert y[-1] == pytest.approx(-g2 * g1 * 0.8, rel=1e-9)  # the diode passes negative values unchanged


def test_wh_record_is_seeded_and_its_noise_has_the_stated_level():
    r1 = wiener_hammerstein(20000, seed=5, noise=0.01)
    r2 = wiener_hammerstein(20000, seed=5, noise=0.01)
    r3 = wiener_hammerstein(20000, seed=6, noise=0.01)
    assert np.array_equal(r1.y, r2.y) and not np.array_equal(r1.u, r3.u)
    assert np.std(r1.y - r1.y_true) == pytest.approx(0.01, rel=0.03)
    assert np.sqrt(np.mean(r1.u ** 2)) == pytest.approx(1.0, rel=1e-12)
    assert np.abs(r1.y_true).max() > 0.5  # the saturation is reached


def _linear_oscillator_zoh(u, dt, d, a):
    """Exact sampled solution of x'' + d x' + a x = u with u held over each sample (matrix exponential)."""
    m = np.zeros((3, 3))
    m[0, 1] = 1.0
    m[1, 0], m[1, 1], m[1, 2] = -a, -d, 1.0
    phi = linalg.expm(m * dt)
    ad, bd = phi[:2, :2], phi[:2, 2]
    s = np.zeros(2)
    xs = np.empty(u.size)
    for k in range(u.size):
        xs[k] = s[0]
        s = ad @ s + bd * u[k]
    return xs


def test_duffing_with_b_zero_is_the_linear_oscillators_exact_discrete_solution():
    rng = np.random.default_rng(1)
    u = band_limited_noise(800, 0.1, 0.5, 1.0, rng)
    exact = _linear_oscillator_zoh(u, 0.1, 0.2, 1.0)
    x10, _ = duffing_rk4(u, 0.1, 10, 0.2, 1.0, 0.0, 0.0, 0.0)
    x20, _ = duffing_rk4(u, 0.1, 20, 0.2, 1.0, 0.0, 0.0, 0.0)
    e10 = np.abs(x10 - exact).max()
    e20 = np.abs(x20 - exact).max()
    assert e10 < 1e-7 * np.abs(exact).max()
    assert 12.0 < e10 / e20 < 20.0  # fourth order: halving the step divides the error by about 16


def test_duffing_conserves_energy_without_damping_and_loses_it_with():
    u = np.zeros(2000)
    a, b = 1.0, 2.0
    x, v = duffing_rk4(u, 0.05, 10, 0.0, a, b, 1.5, 0.0)
    energy = 0.5 * v ** 2 + 0.5 * a * x ** 2 + 0.25 * b * x ** 4
    assert np.abs(energy - energy[0]).max() < 1e-8 * energy[0]
    x, v = duffing_rk4(u, 0.05, 10, 0.3, a, b, 1.5, 0.0)
    energy = 0.5 * v ** 2 + 0.5 * a * x ** 2 + 0.25 * b * x ** 4
    assert np.all(np.diff(energy) < 0.0)  # dE/dt = -d v^2


def test_duffing_settles_at_the_root_of_the_static_balance():
    u = np.full(3000, 3.0)
    x, v = duffing_rk4(u, 0.1, 10, 0.5, 1.0, 2.0, 0.0, 0.0)
    root = np.roots([2.0, 0.0, 1.0, -3.0])
    root = float(root[np.abs(root.imag) < 1e-12].real[0])  # a x + b x^3 = u: one real root for a, b > 0
    assert x[-1] == pytest.approx(root, rel=1e-9) and abs(v[-1]) < 1e-9


def test_duffing_record_is_seeded_and_noisy():
    r1 = duffing(5000, seed=2, noise=0.01)
    r2 = duffing(5000, seed=2, noise=0.01)
    assert np.array_equal(r1.y, r2.y)
    assert np.std(r1.y - r1.y_true) == pytest.approx(0.01, rel=0.05)
    # the cubic term matters: the record differs from the linear oscillator's response to the same input
    lin, _ = duffing_rk4(r1.u, r1.dt, 10, 0.2, 1.0, 0.0, 0.0, 0.0)
    assert np.sqrt(np.mean((lin - r1.y_true) ** 2)) > 0.2 * np.std(r1.y_true)


def test_bad_generator_settings_name_the_field():
    with pytest.raises(PiezoValueError, match="nonlinearity"):
        wiener_hammerstein(100, nonlinearity="cubic")
    with pytest.raises(PiezoValueError, match="substeps"):
        duffing(100, substeps=0)
    with pytest.raises(PiezoValueError, match="bandwidth"):
        duffing(100, bandwidth=6.0)


def test_a_small_search_on_a_short_wh_record_beats_linear_arx():
    rec = wiener_hammerstein(2400, seed=0, noise=0.003)
    # two candidates: both reach the whole training part (the last round keeps two), ranked by validation free run
    grid = {"input_lags": (7,), "output_lags": (2,), "delay": (1,), "extrema": ("none",),
            "maps": (("arx", {}), ("semilinear", {"hidden": 5})), "refine": (True,)}
    r = search(rec.u, rec.y, dt=rec.dt, max_candidates=2, test=0.25, grid=grid, seed=0)
    # the linear ARX of the same lags, least squares as ARX is fitted (no output-error refinement)
    arx = search(rec.u, rec.y, dt=rec.dt, max_candidates=1, test=0.25,
                 grid={**grid, "maps": (("arx", {}),), "refine": (False,)}, seed=0)
    assert r.options.model == "semilinear" and r.options.refine
    # the saturation is what a linear model misses: on the test part neither search saw, the refined
    # semi-linear ANN's free run is clearly closer to the measured output
    assert r.test["free_run"]["rmse"] < 0.7 * arx.test["free_run"]["rmse"]
