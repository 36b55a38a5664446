"""Tests of the excitation signal generators against closed forms and hand-worked cases."""
import math

import numpy as np
import pytest
from scipy import signal as sps

from piezohybrid import signals as sig
from piezohybrid.errors import PiezoTypeError, PiezoValueError


# --------------------------------------------------------------------------- time base

@pytest.mark.parametrize("duration, dt, n", [(2.0, 1e-3, 2000), (1.0, 0.3, 3), (0.1, 0.1, 1), (1.0, 1 / 3, 3)])
def test_time_vector_length_and_values(duration, dt, n):
    t = sig.time_vector(duration, dt)
    assert t.dtype == np.float64
    assert t.shape == (n,)
    np.testing.assert_array_equal(t, np.arange(n) * dt)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"duration": 1.0, "dt": 0.0}, "dt"),
        ({"duration": 1.0, "dt": -1e-3}, "dt"),
        ({"duration": 1.0, "dt": float("nan")}, "dt"),
        ({"duration": float("inf"), "dt": 1e-3}, "duration"),
        ({"duration": 0.0, "dt": 1e-3}, "duration"),
        ({"duration": 1e-4, "dt": 1e-3}, "duration"),
    ],
)
def test_time_base_validation_names_the_field(kwargs, field):
    with pytest.raises(PiezoValueError, match=field):
        sig.time_vector(**kwargs)


def test_every_generator_has_the_same_length():
    n = 1234
    duration, dt = n * 1e-4, 1e-4
    outputs = [
        sig.time_vector(duration, dt),
        sig.sine(duration, dt, 10.0, 1.0),
        sig.triangle(duration, dt, 10.0, 1.0),
        sig.slope_triangle(duration, dt, 80.0, 20.0),
        sig.chirp(duration, dt, 1.0, 100.0, 1.0),
        sig.chirp(duration, dt, 1.0, 100.0, 1.0, method="logarithmic"),
        sig.repeating_stair(duration, dt, 1.0, 5, 0.01),
        sig.decaying_triangle(duration, dt, 5.0, 1.0, 0.05),
        sig.step(duration, dt, 1.0, 0.01),
        *sig.raster(duration, dt, 20.0, 1.0, 1.0),
    ]
    for out in outputs:
        assert out.shape == (n,) and out.dtype == np.float64


# --------------------------------------------------------------------------- sine, triangle

def test_sine_matches_closed_form():
    dt = 1e-3
    t = np.arange(2000) * dt
    x = sig.sine(2.0, dt, 10 / (2 * math.pi), 20.0, offset=1.0, phase=0.3)
    np.testing.assert_allclose(x, 1.0 + 20.0 * np.sin(10.0 * t + 0.3), rtol=0, atol=1e-12)


def test_triangle_matches_arcsin_of_sine_reference():
    dt = 1e-4
    t = np.arange(5000) * dt
    f, a, c, ph = 7.0, 3.0, -0.5, 0.9
    ref = c + a * (2 / math.pi) * np.arcsin(np.sin(2 * math.pi * f * t + ph))
    x = sig.triangle(0.5, dt, f, a, offset=c, phase=ph)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9)


def test_triangle_starts_at_offset_rises_and_peaks_at_offset_plus_amplitude():
    dt, f, a, c = 1e-3, 2.0, 5.0, 1.0
    x = sig.triangle(1.0, dt, f, a, offset=c)
    assert x[0] == pytest.approx(c, abs=1e-12)
    assert x[1] > x[0]
    # peaks at t = 1/(4f) = 0.125 s (sample 125), troughs at 3/(4f) = 0.375 s (sample 375)
    assert x.max() == pytest.approx(c + a, abs=1e-12)
    assert x.min() == pytest.approx(c - a, abs=1e-12)
    assert int(np.argmax(x)) == 125 and int(np.argmin(x)) == 375
    # period 1/f = 500 samples
    np.testing.assert_allclose(x[500:], x[:500], atol=1e-12)


def test_triangle_slope_is_four_amplitude_frequency():
    dt, f, a = 1e-3, 2.0, 5.0
    d = np.diff(sig.triangle(1.0, dt, f, a)) / dt
    # corners at multiples of 125 samples fall on samples, so every difference is a pure slope
    np.testing.assert_allclose(np.abs(d), 4 * a * f, rtol=1e-9)


@pytest.mark.parametrize("gen", [sig.sine, sig.triangle])
def test_periodic_generators_reject_bad_arguments(gen):
    with pytest.raises(PiezoValueError, match="freq.*Nyquist"):
        gen(1.0, 1e-3, 500.0, 1.0)
    with pytest.raises(PiezoValueError, match="freq"):
        gen(1.0, 1e-3, 0.0, 1.0)
    with pytest.raises(PiezoValueError, match="amplitude"):
        gen(1.0, 1e-3, 1.0, -1.0)
    with pytest.raises(PiezoValueError, match="offset"):
        gen(1.0, 1e-3, 1.0, 1.0, offset=float("nan"))
    with pytest.raises(PiezoValueError, match="phase"):
        gen(1.0, 1e-3, 1.0, 1.0, phase=float("inf"))
    with pytest.raises(PiezoTypeError, match="amplitude"):
        gen(1.0, 1e-3, 1.0, "big")


# --------------------------------------------------------------------------- slope triangle

@pytest.mark.parametrize("slope, dt", [(80.0, 1e-3), (800.0, 1e-3), (8000.0, 1e-4)])
def test_slope_triangle_derivative_is_plus_minus_slope(slope, dt):
    # the thesis's +/-20 V training triangles (ch4.2), 2 s each; corners fall on samples
    x = sig.slope_triangle(2.0, dt, slope, 20.0)
    d = np.diff(x) / dt
    np.testing.assert_allclose(np.abs(d), slope, rtol=1e-8)
    assert np.any(d > 0) and np.any(d < 0)
    assert x.max() == pytest.approx(20.0, abs=1e-9)
    assert x.min() == pytest.approx(-20.0, abs=1e-9)
    assert x[0] == 0.0 and x[1] > 0.0


def test_slope_triangle_period_follows_from_slope_and_amplitude():
    # 8000 V/s between +/-20 V: 4*20/8000 = 10 ms period = 100 Hz
    dt = 1e-5
    x = sig.slope_triangle(0.05, dt, 8000.0, 20.0)
    np.testing.assert_allclose(x, sig.triangle(0.05, dt, 100.0, 20.0), atol=1e-12)
    np.testing.assert_allclose(x[1000:2000], x[:1000], atol=1e-9)


def test_slope_triangle_off_grid_corners_never_exceed_the_slope():
    dt = 1e-3  # 8000 V/s at 20 V: corners every 2.5 ms, between samples
    x = sig.slope_triangle(2.0, dt, 8000.0, 20.0)
    assert np.all(np.abs(np.diff(x)) <= 8000.0 * dt * (1 + 1e-9))
    assert np.all(np.abs(x) <= 20.0 + 1e-12)


def test_slope_triangle_validation():
    with pytest.raises(PiezoValueError, match="slope"):
        sig.slope_triangle(1.0, 1e-3, 0.0, 20.0)
    with pytest.raises(PiezoValueError, match="amplitude"):
        sig.slope_triangle(1.0, 1e-3, 80.0, 0.0)
    with pytest.raises(PiezoValueError, match="slope.*Nyquist"):
        sig.slope_triangle(1.0, 1e-3, 40_000.0, 20.0)  # 500 Hz at dt = 1 ms


# --------------------------------------------------------------------------- chirp

@pytest.mark.parametrize("method", ["linear", "logarithmic"])
def test_chirp_matches_scipy(method):
    dt, duration = 1e-4, 2.0
    t = np.arange(20000) * dt
    x = sig.chirp(duration, dt, 1.0, 100.0, 20.0, offset=0.5, method=method)
    ref = 0.5 + 20.0 * sps.chirp(t, f0=1.0, t1=duration, f1=100.0, method=method, phi=-90)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-7)


@pytest.mark.parametrize("method, f0, f1", [("linear", 1.0, 100.0), ("linear", 100.0, 0.0),
                                            ("logarithmic", 1.0, 100.0), ("logarithmic", 200.0, 2.0)])
def test_chirp_is_phase_continuous(method, f0, f1):
    dt, a = 1e-3, 20.0
    x = sig.chirp(2.0, dt, f0, f1, a, method=method)
    # |x'| <= 2*pi*f_max*a, so one sample can move at most that much times dt
    max_step = 2 * math.pi * max(f0, f1) * a * dt
    assert np.max(np.abs(np.diff(x))) <= max_step * (1 + 1e-9)
    assert np.max(np.abs(x)) <= a + 1e-12


def test_linear_chirp_instantaneous_frequency_from_zero_crossings():
    dt, duration, f0, f1 = 1e-5, 1.0, 5.0, 50.0
    x = sig.chirp(duration, dt, f0, f1, 1.0)
    t = np.arange(x.size) * dt
    crossings = np.nonzero(np.diff(np.signbit(x)))[0]
    # linear interpolation of the crossing times
    tc = t[crossings] - x[crossings] * dt / (x[crossings + 1] - x[crossings])
    tm = 0.5 * (tc[1:] + tc[:-1])
    f_est = 0.5 / np.diff(tc)  # two crossings per period
    np.testing.assert_allclose(f_est, f0 + (f1 - f0) * tm / duration, rtol=2e-3)


def test_logarithmic_chirp_with_equal_ends_is_a_sine():
    x = sig.chirp(1.0, 1e-3, 10.0, 10.0, 2.0, method="logarithmic")
    np.testing.assert_allclose(x, sig.sine(1.0, 1e-3, 10.0, 2.0), atol=1e-12)


def test_chirp_validation():
    with pytest.raises(PiezoValueError, match="method"):
        sig.chirp(1.0, 1e-3, 1.0, 10.0, 1.0, method="quadratic")
    with pytest.raises(PiezoValueError, match="f1.*Nyquist"):
        sig.chirp(1.0, 1e-3, 1.0, 600.0, 1.0)
    with pytest.raises(PiezoValueError, match="f0"):
        sig.chirp(1.0, 1e-3, 0.0, 10.0, 1.0, method="logarithmic")
    with pytest.raises(PiezoValueError, match="f0"):
        sig.chirp(1.0, 1e-3, -1.0, 10.0, 1.0)


# --------------------------------------------------------------------------- stair

def test_repeating_stair_levels_and_sequence():
    dt, level = 1e-3, 0.01  # 10 samples per level
    x = sig.repeating_stair(0.25, dt, 20.0, 5, level, offset=1.0)
    levels = 1.0 + np.array([-20.0, -10.0, 0.0, 10.0, 20.0])
    held = x.reshape(-1, 10)
    # each level is held for exactly 10 samples
    assert np.all(held == held[:, :1])
    # up 0..4, down 3..1, repeat (period 2*(5-1) = 8 levels)
    expected_index = [0, 1, 2, 3, 4, 3, 2, 1, 0, 1, 2, 3, 4, 3, 2, 1, 0, 1, 2, 3, 4, 3, 2, 1, 0]
    np.testing.assert_array_equal(held[:, 0], levels[expected_index])
    np.testing.assert_array_equal(np.unique(x), levels)


def test_repeating_stair_with_two_levels_is_a_square_wave():
    x = sig.repeating_stair(0.04, 1e-3, 1.0, 2, 0.01)
    np.testing.assert_array_equal(x, np.repeat([-1.0, 1.0, -1.0, 1.0], 10))


def test_repeating_stair_level_change_not_lost_to_rounding():
    # 10 samples per level at dt = 1 ms; in floats 290 * 0.001 / 0.01 = 28.999999999999996,
    # so a plain floor would start level 29 one sample late
    assert math.floor(290 * 0.001 / 0.01) == 28
    x = sig.repeating_stair(0.6, 1e-3, 1.0, 3, 0.01)
    np.testing.assert_array_equal(x, np.repeat(np.tile([-1.0, 0.0, 1.0, 0.0], 15), 10))


def test_repeating_stair_validation():
    with pytest.raises(PiezoValueError, match="n_levels"):
        sig.repeating_stair(1.0, 1e-3, 1.0, 1, 0.1)
    with pytest.raises(PiezoTypeError, match="n_levels"):
        sig.repeating_stair(1.0, 1e-3, 1.0, 2.5, 0.1)
    with pytest.raises(PiezoValueError, match="level_duration"):
        sig.repeating_stair(1.0, 1e-3, 1.0, 3, 1e-4)
    with pytest.raises(PiezoValueError, match="amplitude"):
        sig.repeating_stair(1.0, 1e-3, float("nan"), 3, 0.1)


# --------------------------------------------------------------------------- decaying triangle

def test_decaying_triangle_envelope():
    dt, f, a, tau = 1e-4, 5.0, 2.0, 0.3
    x = sig.decaying_triangle(1.0, dt, f, a, tau, offset=0.5)
    t = np.arange(x.size) * dt
    envelope = a * np.exp(-t / tau)
    assert np.all(np.abs(x - 0.5) <= envelope + 1e-12)
    # at the crests t = (2k + 1)/(4f) the signal touches the envelope, alternating sign
    k = np.arange(8)
    crest = np.rint((2 * k + 1) / (4 * f) / dt).astype(int)
    np.testing.assert_allclose(x[crest] - 0.5, (-1.0) ** k * a * np.exp(-t[crest] / tau), rtol=1e-9)
    # with an infinite-like decay time it is the plain triangle
    np.testing.assert_allclose(sig.decaying_triangle(1.0, dt, f, a, 1e12), sig.triangle(1.0, dt, f, a), atol=1e-9)


def test_decaying_triangle_validation():
    with pytest.raises(PiezoValueError, match="decay_time"):
        sig.decaying_triangle(1.0, 1e-3, 5.0, 1.0, 0.0)
    with pytest.raises(PiezoValueError, match="freq"):
        sig.decaying_triangle(1.0, 1e-3, 600.0, 1.0, 1.0)


# --------------------------------------------------------------------------- step

def test_step_switches_at_the_first_sample_at_or_after_t_step():
    x = sig.step(1.0, 0.1, 40.0, t_step=0.3, offset=-1.0)
    np.testing.assert_array_equal(x, [-1.0] * 3 + [39.0] * 7)
    # in floats 3 * 0.3 = 0.8999999999999999 < 0.9: the step still starts at sample 3
    assert 3 * 0.3 < 0.9
    np.testing.assert_array_equal(sig.step(3.0, 0.3, 1.0, t_step=0.9), [0.0] * 3 + [1.0] * 7)
    y = sig.step(1.0, 0.1, -2.0, t_step=0.25)
    np.testing.assert_array_equal(y, [0.0] * 3 + [-2.0] * 7)
    np.testing.assert_array_equal(sig.step(1.0, 0.1, 5.0), np.full(10, 5.0))
    np.testing.assert_array_equal(sig.step(1.0, 0.1, 5.0, t_step=1.0), np.zeros(10))


def test_step_validation():
    with pytest.raises(PiezoValueError, match="t_step"):
        sig.step(1.0, 0.1, 1.0, t_step=1.5)
    with pytest.raises(PiezoValueError, match="t_step"):
        sig.step(1.0, 0.1, 1.0, t_step=-0.1)
    with pytest.raises(PiezoValueError, match="amplitude"):
        sig.step(1.0, 0.1, float("inf"))


# --------------------------------------------------------------------------- raster

def test_raster_ramp():
    dt, f = 1e-3, 5.0  # one line = half period = 0.1 s = 100 samples
    x, y = sig.raster(1.0, dt, f, 10.0, 4.0)  # default n_lines = 10
    t = np.arange(x.size) * dt
    # x: a triangle starting at -x_amplitude, at +x_amplitude after one line
    assert x[0] == pytest.approx(-10.0) and x[100] == pytest.approx(10.0) and x[200] == pytest.approx(-10.0)
    np.testing.assert_allclose(np.abs(np.diff(x)) / dt, 4 * 10.0 * f, rtol=1e-9)
    # y: a linear ramp from -4 to +4 over the 10 lines, 0.8 per line
    np.testing.assert_allclose(y, -4.0 + 8.0 * t / 1.0, atol=1e-12)
    np.testing.assert_allclose(y[100] - y[0], 0.8, atol=1e-12)


def test_raster_ramp_with_fewer_lines_holds_at_the_top():
    x, y = sig.raster(1.0, 1e-3, 5.0, 1.0, 2.0, n_lines=4)
    np.testing.assert_allclose(y[:400], -2.0 + 4.0 * np.arange(400) / 400, atol=1e-12)
    np.testing.assert_array_equal(y[400:], 2.0)


def test_raster_default_line_count_is_not_lost_to_rounding():
    # 0.3 s of 0.1 s lines is 3 complete lines, although 0.3 / 0.1 == 2.9999999999999996 in floating point
    assert 0.3 / (0.5 / 5.0) < 3.0
    x, y = sig.raster(0.3, 1e-3, 5.0, 1.0, 2.0)
    t = np.arange(300) * 1e-3
    np.testing.assert_allclose(y, -2.0 + 4.0 * t / 0.3, atol=1e-12)   # a ramp over all 3 lines, no hold
    x3, y3 = sig.raster(0.3, 1e-3, 5.0, 1.0, 2.0, n_lines=3)
    np.testing.assert_array_equal(y, y3)


def test_raster_stair():
    x, y = sig.raster(1.0, 1e-3, 5.0, 1.0, 3.0, y_shape="stair")  # 10 lines
    held = y.reshape(10, 100)
    assert np.all(held == held[:, :1])
    np.testing.assert_allclose(held[:, 0], np.linspace(-3.0, 3.0, 10), atol=1e-12)
    # the line changes at the x turning points
    turning = np.nonzero(np.diff(np.sign(np.diff(x))))[0] + 1
    np.testing.assert_array_equal(turning, np.arange(100, 1000, 100))


def test_raster_validation():
    with pytest.raises(PiezoValueError, match="n_lines"):
        sig.raster(1.0, 1e-3, 5.0, 1.0, 1.0, n_lines=0)
    with pytest.raises(PiezoValueError, match="n_lines"):
        sig.raster(1.0, 1e-3, 5.0, 1.0, 1.0, n_lines=1, y_shape="stair")
    with pytest.raises(PiezoValueError, match="y_shape"):
        sig.raster(1.0, 1e-3, 5.0, 1.0, 1.0, y_shape="spiral")
    with pytest.raises(PiezoValueError, match="line_freq"):
        sig.raster(1.0, 1e-3, 500.0, 1.0, 1.0)
    with pytest.raises(PiezoValueError, match="y_amplitude"):
        sig.raster(1.0, 1e-3, 5.0, 1.0, -1.0)


# --------------------------------------------------------------------------- concatenate

def test_concatenate_training_set():
    # the ch4.2 training set: three slope triangles, a stair and a chirp, 2 s each at 1 ms
    dt = 1e-3
    parts = [sig.slope_triangle(2.0, dt, s, 20.0) for s in (80.0, 800.0, 8000.0)]
    parts += [sig.repeating_stair(2.0, dt, 20.0, 5, 0.1), sig.chirp(2.0, dt, 1.0, 100.0, 20.0)]
    u = sig.concatenate(*parts)
    assert u.shape == (10000,)
    for i, p in enumerate(parts):
        np.testing.assert_array_equal(u[2000 * i: 2000 * (i + 1)], p)


def test_concatenate_validation():
    with pytest.raises(PiezoValueError, match="segments"):
        sig.concatenate()
    with pytest.raises(PiezoValueError, match=r"segments\[1\]"):
        sig.concatenate([1.0, 2.0], [np.nan])
    with pytest.raises(PiezoTypeError, match=r"segments\[0\]"):
        sig.concatenate(np.zeros((2, 2)))
