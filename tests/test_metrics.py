"""Metrics on hand-built signals with known answers."""
import math

import numpy as np
import pytest

from piezohybrid import metrics as m
from piezohybrid.errors import PiezoTypeError, PiezoValueError

DT = 1e-3


def _t(n):
    return np.arange(n) * DT


# ----------------------------------------------------------------------------- sine fits

def test_sine_fit_recovers_parameters_exactly():
    t = _t(2500)
    y = 1.7 * np.sin(2 * np.pi * 3.0 * t + 0.4) - 0.25
    a, p, o = m.sine_fit(y, 3.0, DT)
    assert a == pytest.approx(1.7, rel=1e-12)
    assert p == pytest.approx(0.4, abs=1e-12)
    assert o == pytest.approx(-0.25, abs=1e-12)


def test_sine_fit_non_integer_cycles_and_noise():
    rng = np.random.default_rng(3)
    t = _t(3333)
    y = 0.5 * np.cos(2 * np.pi * 7.3 * t) + rng.normal(0, 0.01, t.size)
    a, p, _ = m.sine_fit(y, 7.3, DT)
    assert a == pytest.approx(0.5, rel=5e-3)
    assert p == pytest.approx(math.pi / 2, abs=5e-3)  # cos = sin(. + pi/2)


def test_phase_lag_and_gain_ratio():
    t = _t(2000)
    u = np.sin(2 * np.pi * 5 * t)
    y = 0.3 * np.sin(2 * np.pi * 5 * t - math.radians(30)) + 2.0
    assert m.phase_lag_deg(u, y, 5.0, DT) == pytest.approx(30.0, abs=1e-9)
    assert m.phase_lag_deg(y, u, 5.0, DT) == pytest.approx(-30.0, abs=1e-9)
    assert m.gain_ratio(u, y, 5.0, DT) == pytest.approx(0.3, rel=1e-12)
    # Wrapping: a 190 degree lag is reported as -170.
    y2 = np.sin(2 * np.pi * 5 * t - math.radians(190))
    assert m.phase_lag_deg(u, y2, 5.0, DT) == pytest.approx(-170.0, abs=1e-9)


def test_sine_fit_bad_inputs():
    y = np.sin(np.arange(100.0))
    with pytest.raises(PiezoValueError, match="freq"):
        m.sine_fit(y, 500.0, DT)  # at Nyquist
    with pytest.raises(PiezoValueError, match="dt"):
        m.sine_fit(y, 1.0, 0.0)
    with pytest.raises(PiezoValueError, match="y"):
        m.sine_fit([1.0, np.nan, 2.0, 3.0], 1.0, DT)
    with pytest.raises(PiezoTypeError, match="y"):
        m.sine_fit(np.ones((3, 3)), 1.0, DT)
    with pytest.raises(PiezoValueError, match="u"):
        m.phase_lag_deg(np.zeros(100), y, 1.0, DT)
    with pytest.raises(PiezoValueError, match="y"):
        m.gain_ratio(y, y[:50], 1.0, DT)


# ----------------------------------------------------------------------------- hysteresis

@pytest.mark.parametrize("phi_deg,cycles", [(5.0, 1), (20.0, 1), (20.0, 4), (45.0, 2)])
def test_hysteresis_of_ellipse_is_sin_phi(phi_deg, cycles):
    # u = sin(wt), y = sin(wt - phi): branches at u are u cos(phi) -+ sqrt(1 - u^2) sin(phi),
    # width 2 sqrt(1 - u^2) sin(phi), largest (2 sin phi) at u = 0; y spans 2.
    phi = math.radians(phi_deg)
    th = np.linspace(0, 2 * np.pi * cycles, 4000 * cycles, endpoint=False) + 0.3
    u, y = np.sin(th), np.sin(th - phi)
    assert m.max_hysteresis_pct(u, y) == pytest.approx(100 * math.sin(phi), rel=2e-3)


def test_hysteresis_of_ellipse_with_a_little_noise():
    rng = np.random.default_rng(11)
    phi = math.radians(10)
    th = np.linspace(0, 6 * np.pi, 12000, endpoint=False)
    u = np.sin(th) + rng.normal(0, 1e-3, th.size)
    y = np.sin(th - phi) + rng.normal(0, 2e-3, th.size)
    assert m.max_hysteresis_pct(u, y) == pytest.approx(100 * math.sin(phi), rel=0.03)


def _play(u, r):
    """Play (backlash) operator of half-width r, started at y = u[0] + r (on the periodic loop
    when u starts at its minimum)."""
    y = np.empty_like(u)
    yk = u[0] + r
    for i, x in enumerate(u):
        yk = min(max(yk, x - r), x + r)
        y[i] = yk
    return y


def test_hysteresis_of_parallelogram_loop():
    # Triangle u in [-1, 1] through a play operator: rising branch max(u - r, -1 + r),
    # falling branch min(u + r, 1 - r); widest gap 2r, y spans 2 - 2r.
    r = 0.1
    ramp = np.linspace(-1, 1, 2001)
    u = np.concatenate([ramp, ramp[::-1][1:], ramp[1:], ramp[::-1][1:]])
    y = _play(u, r)
    assert m.max_hysteresis_pct(u, y) == pytest.approx(100 * 2 * r / (2 - 2 * r), rel=1e-3)


def test_single_valued_curve_has_no_hysteresis():
    th = np.linspace(0, 4 * np.pi, 8000)
    u = np.sin(th)
    assert m.max_hysteresis_pct(u, u ** 3 + 0.2 * u) < 0.05


def test_hysteresis_grid_spans_only_the_overlap_of_the_branches():
    """u rises from -1 to 1 and falls back only to 0.8: the branches overlap on [0.8, 1] only.

    Rising y = u, falling y = u + (1 - u)/2: the width (1 - u)/2 is largest, 0.1, at the end of the
    overlap u = 0.8; y spans 2, so 5 %. The 100-bin grid over the overlap (bins of 0.002) resolves it
    to within half a bin of u (0.0005 in width, 0.025 %).
    """
    up = np.linspace(-1.0, 1.0, 20001)
    down = np.linspace(1.0, 0.8, 2001)[1:]
    u = np.concatenate((up, down))
    y = np.concatenate((up, down + 0.5 * (1.0 - down)))
    assert m.max_hysteresis_pct(u, y) == pytest.approx(5.0, abs=0.03)


def test_hysteresis_needs_a_loop():
    u = np.linspace(0, 1, 100)
    with pytest.raises(PiezoValueError, match="u"):
        m.max_hysteresis_pct(u, u ** 2)
    with pytest.raises(PiezoValueError, match="y"):
        m.max_hysteresis_pct(np.sin(np.linspace(0, 7, 100)), np.ones(100))
    with pytest.raises(PiezoValueError, match="n_grid"):
        m.max_hysteresis_pct(np.sin(np.linspace(0, 7, 100)), np.cos(np.linspace(0, 7, 100)), n_grid=1)


# ----------------------------------------------------------------------------- tracking errors

def test_max_abs_error_none_and_affine():
    ref = np.concatenate([np.linspace(0, 4, 401), np.linspace(4, 0, 401)[1:]])
    bump = np.zeros_like(ref)
    bump[200] = 0.1
    assert m.max_abs_error_pct(ref, ref + bump, fit="none") == pytest.approx(100 * 0.1 / 4)
    # A pure gain and offset is calibrated away.
    assert m.max_abs_error_pct(ref, 3 * ref + 2, fit="affine") < 1e-10
    # An error orthogonal to [ref, 1] leaves the fit at g = 3, o = 2 exactly.
    rng = np.random.default_rng(5)
    e = rng.normal(0, 0.05, ref.size)
    basis = np.column_stack([ref, np.ones_like(ref)])
    e -= basis @ np.linalg.lstsq(basis, e, rcond=None)[0]
    got = m.max_abs_error_pct(ref, 3 * ref + 2 + e, fit="affine")
    assert got == pytest.approx(100 * np.max(np.abs(e)) / (3 * 4), rel=1e-9)


def test_error_measures_on_hand_values():
    ref = np.array([0.0, 1.0, 2.0, 3.0])
    act = np.array([0.0, 1.5, 1.0, 3.0])
    assert m.mae(ref, act) == pytest.approx((0.5 + 1.0) / 4)
    assert m.rmse(ref, act) == pytest.approx(math.sqrt((0.25 + 1.0) / 4))
    assert m.nrmse(ref, act) == pytest.approx(math.sqrt((0.25 + 1.0) / 4) / 3)
    assert m.max_error(ref, act) == pytest.approx(1.0)


def test_error_measure_bad_inputs():
    with pytest.raises(PiezoValueError, match="reference"):
        m.nrmse(np.ones(5), np.arange(5.0))
    with pytest.raises(PiezoValueError, match="fit"):
        m.max_abs_error_pct(np.arange(5.0), np.arange(5.0), fit="quadratic")
    with pytest.raises(PiezoValueError, match="actual"):
        m.mae(np.arange(5.0), np.arange(4.0))
    with pytest.raises(PiezoValueError, match="actual"):
        m.max_abs_error_pct(np.arange(5.0), np.ones(5))


# ----------------------------------------------------------------------------- settling

def test_settling_time_of_first_order_step():
    tau, dt = 0.5, 1e-4
    t = np.arange(0, 10, dt) + 2.0  # measured from t[0]
    y = 11.5e-6 * (1 - np.exp(-(t - 2.0) / tau))
    ts = m.settling_time(t, y, tol_frac=0.01, final=11.5e-6)
    assert ts == pytest.approx(tau * math.log(100), abs=2 * dt)
    # Default final = last sample (within 5e-9 of the true final here): nearly the same.
    assert m.settling_time(t, y, tol_frac=0.01) == pytest.approx(tau * math.log(100), abs=1e-3)


def test_settling_time_edge_cases():
    t = np.arange(10.0)
    assert m.settling_time(t, np.ones(10)) == 0.0
    y = np.array([0, 0.5, 0.9, 1.2, 0.97, 1.02, 1.0, 1.0, 1.0, 1.0])
    assert m.settling_time(t, y, tol_frac=0.05) == pytest.approx(4.0)  # last outside is y[3]
    assert math.isnan(m.settling_time(t, y, tol_frac=0.05, final=2.0))
    with pytest.raises(PiezoValueError, match="final"):
        m.settling_time(t, np.zeros(10))
    with pytest.raises(PiezoValueError, match="t"):
        m.settling_time(t[::-1], y)
    with pytest.raises(PiezoValueError, match="tol_frac"):
        m.settling_time(t, y, tol_frac=0.0)


def test_settling_time_band_edge_counts_as_inside():
    # |y - final| <= tol |final| is inside: 1.25 and 0.75 lie exactly on the edge of the 25 % band of 1.0
    t = np.arange(6.0)
    y = np.array([0.0, 0.5, 1.25, 0.75, 1.0, 1.0])
    assert m.settling_time(t, y, tol_frac=0.25) == 2.0
    assert m.settling_time(t, y, tol_frac=0.25, final=1.0) == 2.0


# ----------------------------------------------------------------------------- SNR / SINAD

def test_snr_and_sinad_of_sine_plus_white_noise():
    rng = np.random.default_rng(2024)
    n, f, sigma = 40000, 17.0, 0.1
    t = _t(n)
    clean = np.sin(2 * np.pi * f * t) + 0.3
    x = clean + rng.normal(0, sigma, n)
    expected = 10 * math.log10(0.5 / sigma ** 2)  # 16.99 dB
    assert m.sinad_db(x, f, DT) == pytest.approx(expected, abs=0.1)
    assert m.snr_db(x, f, DT) == pytest.approx(expected, abs=0.1)


def test_snr_excludes_harmonics_and_sinad_includes_them():
    rng = np.random.default_rng(9)
    n, f, sigma, h2 = 40000, 11.0, 0.05, 0.2
    t = _t(n)
    x = np.sin(2 * np.pi * f * t) + h2 * np.sin(2 * np.pi * 2 * f * t + 1.0) + rng.normal(0, sigma, n)
    assert m.snr_db(x, f, DT) == pytest.approx(10 * math.log10(0.5 / sigma ** 2), abs=0.1)
    assert m.sinad_db(x, f, DT) == pytest.approx(10 * math.log10(0.5 / (sigma ** 2 + h2 ** 2 / 2)), abs=0.1)
    assert m.snr_db(x, f, DT, n_harmonics=0) == pytest.approx(m.sinad_db(x, f, DT), abs=1e-12)


def test_snr_of_pure_sine_is_infinite_or_huge():
    t = _t(1000)
    assert m.sinad_db(np.sin(2 * np.pi * 10 * t), 10.0, DT) > 250.0


def test_snr_bad_inputs():
    x = np.sin(np.arange(100.0))
    with pytest.raises(PiezoValueError, match="n_harmonics"):
        m.snr_db(x, 1.0, DT, n_harmonics=-1)
    with pytest.raises(PiezoTypeError, match="n_harmonics"):
        m.snr_db(x, 1.0, DT, n_harmonics=2.5)
    with pytest.raises(PiezoValueError, match="x"):
        m.sinad_db(x[:3], 1.0, DT)
