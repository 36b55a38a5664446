"""DCA loop closed forms (ch3 eqs 4-10) against python-control and hand derivations."""
import math

import control
import numpy as np
import pytest

from piezohybrid.analysis import dca
from piezohybrid.errors import PiezoTypeError, PiezoValueError

C = 3.4e-6      # stack capacitance [F]
R = 100.0       # sensing resistor of ch3 [Ohm]
TS = 1.0 / 40e3  # ch3 sampling [s]
A = math.exp(-TS / (R * C))


def _same_tf(g1, g2, rtol=1e-9):
    """Compare two SISO TFs by normalised numerator and denominator coefficients."""
    n1, d1 = (np.atleast_1d(np.squeeze(x)) for x in control.tfdata(g1))
    n2, d2 = (np.atleast_1d(np.squeeze(x)) for x in control.tfdata(g2))
    n1, n2 = np.trim_zeros(n1, "f") / d1[0], np.trim_zeros(n2, "f") / d2[0]
    d1, d2 = d1 / d1[0], d2 / d2[0]
    assert n1.shape == n2.shape and d1.shape == d2.shape
    np.testing.assert_allclose(n1, n2, rtol=rtol, atol=1e-12 * np.max(np.abs(n2)))
    np.testing.assert_allclose(d1, d2, rtol=rtol, atol=1e-12)
    assert g1.dt == g2.dt


# ----------------------------------------------------------------------------- R_T

def test_total_resistance_ideal_adc_is_rs():
    assert dca.total_resistance(55.0) == 55.0
    assert dca.total_resistance(55.0, rp=1e3) == 55.0


def test_total_resistance_parallel_closed_form():
    rs, rp, radc = 50.0, 1e3, 1e6
    expected = 1.0 / (1.0 / rs + 1.0 / (rp + radc))
    assert dca.total_resistance(rs, rp, radc) == pytest.approx(expected, rel=1e-14)
    # Two equal branches halve the resistance.
    assert dca.total_resistance(100.0, 40.0, 60.0) == pytest.approx(50.0)


@pytest.mark.parametrize("kwargs", [
    {"rs": 0.0}, {"rs": -1.0}, {"rs": math.nan}, {"rs": 10.0, "rp": -1.0},
    {"rs": 10.0, "r_adc": 0.0}, {"rs": 10.0, "r_adc": -math.inf},
])
def test_total_resistance_rejects_bad_values(kwargs):
    with pytest.raises(PiezoValueError):
        dca.total_resistance(**kwargs)


def test_total_resistance_rejects_wrong_type():
    with pytest.raises(PiezoTypeError):
        dca.total_resistance("fifty")


# ----------------------------------------------------------------------------- transfer functions

def test_sensing_tf_is_zoh_discretisation_of_eq6():
    h_s = control.tf([R * C, 0.0], [R * C, 1.0])  # ch3 eq 6
    _same_tf(dca.sensing_tf(C, R, TS), control.c2d(h_s, TS, method="zoh"), rtol=1e-9)


@pytest.mark.parametrize("frac", [0.05, 0.5, 1.0, 1.6])
def test_eq7_with_eq8_in_feedback_reproduces_eq10(frac):
    k = frac * dca.deadbeat_gain(C, R, TS)
    h = dca.sensing_tf(C, R, TS)
    loop = dca.controller_tf(R, TS, k) * h
    cl = control.minreal(control.feedback(loop, 1), verbose=False)
    _same_tf(cl, dca.closed_loop(C, R, TS, k))
    # Same thing written as the thesis's block diagram: V_s/q_d = kH/(1 + kH I), q = I V_s.
    integ = dca.charge_integrator_tf(R, TS)
    vs_over_qd = control.feedback(k * h, integ)
    cl2 = control.minreal(integ * vs_over_qd, verbose=False)
    _same_tf(cl2, dca.closed_loop(C, R, TS, k), rtol=1e-7)


def test_closed_loop_pole_and_dc_gain_match_python_control():
    k = 0.3 * dca.deadbeat_gain(C, R, TS)
    g = dca.closed_loop(C, R, TS, k)
    p = dca.closed_loop_pole(C, R, TS, k)
    assert p == pytest.approx(A - TS * k / R, rel=1e-14)
    np.testing.assert_allclose(g.poles(), [p], rtol=1e-12)
    assert dca.dc_gain(C, R, TS, k) == pytest.approx(float(np.real(control.dcgain(g))), rel=1e-12)
    # Hand form for Ts << R C: DC gain ~ k C / (1 + k C).
    assert dca.dc_gain(C, R, TS, k) == pytest.approx(k * C / (1.0 + k * C), rel=0.05)


def test_deadbeat_gain_puts_pole_at_origin():
    k = dca.deadbeat_gain(C, R, TS)
    assert abs(dca.closed_loop_pole(C, R, TS, k)) < 1e-12
    g = dca.closed_loop(C, R, TS, k)
    assert abs(g.poles()[0]) < 1e-9
    # a / z: flat gain a, DC gain a.
    assert dca.dc_gain(C, R, TS, k) == pytest.approx(A, rel=1e-12)


def test_stability_boundary_is_exact():
    k_min, k_max = dca.stable_gain_range(C, R, TS)
    assert k_min < 0.0 < dca.deadbeat_gain(C, R, TS) < k_max
    assert k_min == pytest.approx((A - 1.0) * R / TS)
    assert k_max == pytest.approx((A + 1.0) * R / TS)
    for edge in (k_min, k_max):
        inside = edge * (1.0 - 1e-9)
        outside = edge * (1.0 + 1e-9)
        assert abs(dca.closed_loop(C, R, TS, inside).poles()[0]) < 1.0
        assert abs(dca.closed_loop(C, R, TS, outside).poles()[0]) > 1.0
        assert abs(dca.closed_loop(C, R, TS, edge).poles()[0]) == pytest.approx(1.0, abs=1e-12)


def test_frequency_response_matches_python_control_evaluation():
    k = 0.4 * dca.deadbeat_gain(C, R, TS)
    f = np.array([0.0, 10.0, 1e3, 5e3, 1e4, 2e4])
    gain_db, phase_deg = dca.frequency_response(C, R, TS, k, f)
    h = dca.closed_loop(C, R, TS, k)(np.exp(1j * 2 * np.pi * f * TS))
    np.testing.assert_allclose(gain_db, 20 * np.log10(np.abs(h)), atol=1e-10)
    np.testing.assert_allclose(phase_deg, np.degrees(np.angle(h)), atol=1e-10)
    assert gain_db[0] == pytest.approx(20 * math.log10(dca.dc_gain(C, R, TS, k)), abs=1e-12)


def test_phase_at_quarter_sampling_rate_is_bounded_for_every_stable_gain():
    # Documents why the ch3 claim "~0 phase up to 10 kHz at fs = 40 kHz" cannot follow from eq 10.
    k_min, k_max = dca.stable_gain_range(C, R, TS)
    for k in np.linspace(k_min, k_max, 203)[1:-1]:
        if k == 0.0:
            continue
        _, ph = dca.frequency_response(C, R, TS, k, [10e3])
        if k > 0:
            assert -135.0 < ph[0] < -45.0
        else:  # negative b adds 180 degrees
            assert 45.0 < ph[0] < 135.0


@pytest.mark.parametrize("frac", [0.02, 0.2, 0.7])
def test_bandwidth_matches_analytic_inverse(frac):
    k = frac * dca.deadbeat_gain(C, R, TS)
    p = dca.closed_loop_pole(C, R, TS, k)
    g2 = 10 ** (-3.0 / 10.0)
    # |H(w)|^2 / |H(0)|^2 = (1 - p)^2 / (1 - 2 p cos w + p^2) = g2  ->  cos w
    cos_w = (1 + p * p - (1 - p) ** 2 / g2) / (2 * p)
    expected = math.acos(cos_w) / (2 * math.pi * TS)
    bw = dca.bandwidth_hz(C, R, TS, k)
    assert bw == pytest.approx(expected, rel=1e-9)
    gain_db, _ = dca.frequency_response(C, R, TS, k, [0.0, bw])
    assert gain_db[1] - gain_db[0] == pytest.approx(-3.0, abs=1e-9)


def test_bandwidth_nan_when_gain_never_drops():
    kd = dca.deadbeat_gain(C, R, TS)
    assert math.isnan(dca.bandwidth_hz(C, R, TS, kd))        # flat a / z
    assert math.isnan(dca.bandwidth_hz(C, R, TS, 1.5 * kd))  # pole < 0: gain rises


def test_bandwidth_rejects_unstable_or_zero_gain():
    _, k_max = dca.stable_gain_range(C, R, TS)
    with pytest.raises(PiezoValueError, match="k"):
        dca.bandwidth_hz(C, R, TS, 1.01 * k_max)
    with pytest.raises(PiezoValueError, match="k"):
        dca.bandwidth_hz(C, R, TS, 0.0)
    with pytest.raises(PiezoValueError, match="dbdrop"):
        dca.bandwidth_hz(C, R, TS, 1e5, dbdrop=3.0)


def test_frequency_response_rejects_frequencies_above_nyquist():
    with pytest.raises(PiezoValueError, match="freqs_hz"):
        dca.frequency_response(C, R, TS, 1e5, [1.0, 30e3])
    with pytest.raises(PiezoValueError, match="freqs_hz"):
        dca.frequency_response(C, R, TS, 1e5, [-1.0])
    with pytest.raises(PiezoValueError, match="freqs_hz"):
        dca.frequency_response(C, R, TS, 1e5, [math.nan])


@pytest.mark.parametrize("fn,args", [
    (dca.closed_loop, (0.0, R, TS, 1.0)),
    (dca.closed_loop, (C, -R, TS, 1.0)),
    (dca.closed_loop, (C, R, 0.0, 1.0)),
    (dca.closed_loop, (C, R, TS, math.inf)),
    (dca.sensing_tf, (C, R, math.nan)),
    (dca.stable_gain_range, (-C, R, TS)),
    (dca.deadbeat_gain, (C, 0.0, TS)),
    (dca.controller_tf, (R, TS, math.nan)),
])
def test_bad_inputs_raise(fn, args):
    with pytest.raises(PiezoValueError):
        fn(*args)
