"""Data screen and fit health (issue 14 item 6): outliers, non-finite and saturated samples, poor fits."""
import numpy as np
import pytest

from piezohybrid.ident.arx import ARX
from piezohybrid.ident.health import (DIVERGED_RANGE, SATURATION_RUN, clean, fit_health, screen)
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.semilinear import SemiLinearANN
from piezohybrid.ident.validation import validate


def _sine(n=2000, noise=0.0, seed=0):
    k = np.arange(n)
    return np.sin(2 * np.pi * k / 400) + noise * np.random.default_rng(seed).standard_normal(n)


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_clean_signals_pass_the_screen(noise):
    tri = np.abs(((np.arange(3000) / 300.0) % 2) - 1)  # corners, and exact repeats of its extremes only once
    fast = np.sin(2 * np.pi * 5e-3 * np.arange(1500)) + 0.3 * np.sin(2 * np.pi * 23e-3 * np.arange(1500))
    rep = screen({"sine": _sine(noise=noise), "tri": tri, "fast": fast + noise})  # fast: steep at both ends
    assert rep.ok, rep.lines()


def test_one_huge_cell_is_an_outlier_and_clean_interpolates_it():
    x = _sine(noise=0.01)
    x[700] = 1e300
    rep = screen({"u": x})
    assert rep.outliers["u"] == [700] and not rep.ok
    assert "column 'u': 1 outlier(s)" in rep.lines()[0] and "700" in rep.lines()[0]
    fixed, _ = clean({"u": x}, rep)
    assert fixed["u"][700] == pytest.approx(0.5 * (x[699] + x[701]), rel=1e-12)
    np.testing.assert_array_equal(np.delete(fixed["u"], 700), np.delete(x, 700))


def test_spike_of_a_few_percent_on_a_noisy_signal_is_found():
    x = _sine(noise=0.002, seed=3)
    x[1234] += 0.2   # 10 % of the range, 100 noise sigmas
    assert screen({"y": x}).outliers["y"] == [1234]


def test_nonfinite_samples_are_reported_and_interpolated():
    x = _sine()
    x[[10, 11, 500]] = [np.nan, np.inf, -np.inf]
    rep = screen({"y": x})
    assert rep.nonfinite["y"] == [10, 11, 500]
    fixed, _ = clean({"y": x})
    assert np.isfinite(fixed["y"]).all()
    np.testing.assert_allclose(fixed["y"][10:12], np.interp([10, 11], [9, 12], x[[9, 12]]), rtol=1e-12)


def test_saturated_stretch_is_found_and_kept():
    x = np.clip(1.2 * _sine(), -2.0, 1.0)   # clipped at the top, not at the bottom
    rep = screen({"x": x})
    runs = rep.saturated["x"]
    top = np.flatnonzero(x == 1.0)
    assert len(runs) == 5 and runs[0] == (int(top[0]), int(top[0]) + (runs[0][1] - runs[0][0]))
    assert all(b - a >= SATURATION_RUN for a, b in runs)
    fixed, _ = clean({"x": x}, rep)
    np.testing.assert_array_equal(fixed["x"], x)


def _linear_record(n=1200, amp_late=1.0):
    rng = np.random.default_rng(5)
    u = np.convolve(rng.standard_normal(n), np.ones(5) / 5, mode="same")
    u[int(0.7 * n):] *= amp_late
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.7 * y[k - 1] + 0.5 * u[k - 1]
    return u, y


def _fit(u, y, n_fit, est=None):
    m = NarxModel(NarxSpec(input_lags=0, output_lags=1, delay=1), est or ARX(), dt=1e-3).fit(u[:n_fit], y[:n_fit])
    return m, validate(m, u[n_fit:], y[n_fit:])


def test_a_good_fit_is_healthy():
    u, y = _linear_record()
    m, met = _fit(u, y, 840)
    h = fit_health(m, u, y, 840, met)
    assert h.ok, h.problems
    assert h.details["input_outside_training_range"] < 0.5


def test_held_out_data_far_outside_the_training_range_is_flagged():
    u, y = _linear_record(amp_late=4.0)
    m, met = _fit(u, y, 840)
    h = fit_health(m, u, y, 840, met)
    assert any("held-out input leaves the training range" in p for p in h.problems)
    assert any("held-out output" in p for p in h.problems)


def test_diverged_free_run_is_flagged():
    u, y = _linear_record()
    m, met = _fit(u, y, 840)
    span = np.ptp(y[840:])
    bad = {**met, "free_run": {**met["free_run"], "diverged_at": 17}}
    assert "diverged at sample 17" in fit_health(m, u, y, 840, bad).problems[0]
    far = {**met, "free_run": {**met["free_run"], "max_error": 1.01 * DIVERGED_RANGE * span}}
    assert "times the output's range" in fit_health(m, u, y, 840, far).problems[0]
    near = {**met, "free_run": {**met["free_run"], "max_error": 0.99 * DIVERGED_RANGE * span}}
    assert fit_health(m, u, y, 840, near).ok


def test_worse_than_the_arx_baseline_is_flagged():
    u, y = _linear_record()
    m, met = _fit(u, y, 840, SemiLinearANN(n_sigmoid=1, n_linear=1, seed=0))
    base_model, base = _fit(u, y, 840)
    h = fit_health(m, u, y, 840, met)
    assert h.details["arx_free_run_rmse"] == pytest.approx(base["free_run"]["rmse"], rel=1e-12)
    worse = {**met, "free_run": {**met["free_run"], "rmse": 1.5 * base["free_run"]["rmse"]}}
    better = {**met, "free_run": {**met["free_run"], "rmse": 0.5 * base["free_run"]["rmse"]}}
    assert any("worse than the ARX baseline" in p for p in fit_health(m, u, y, 840, worse).problems)
    assert not any("ARX" in p for p in fit_health(m, u, y, 840, better).problems)
