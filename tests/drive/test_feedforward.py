"""Tests of the inverse Prandtl-Ishlinskii feedforward drive (drive/feedforward.py)."""
import numpy as np
import pytest

from piezohybrid.drive.feedforward import (
    HEADER_SIZE,
    InversePIFeedforward,
    inverse_pi_init_state,
    inverse_pi_params,
    inverse_pi_run,
    inverse_pi_step,
)
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.plant.hysteresis import PrandtlIshlinskii


def plant_model(offset=0.0, rest=0.0):
    """A PI "plant" from volts to metres (about 10 um over 100 V)."""
    r = np.array([0.0, 5.0, 12.0, 20.0, 30.0, 42.0])  # [V]
    w = np.array([4.0e-8, 2.0e-8, 1.5e-8, 1.0e-8, 0.8e-8, 0.5e-8])  # [m/V]
    return PrandtlIshlinskii(r, w, 3.0e-8, offset=offset, rest_input=rest)


def desired_trajectory(n=4000):
    """Decaying sines with a drift: nested loops in metres."""
    t = np.linspace(0.0, 1.0, n)
    return 5e-6 + 4e-6 * np.sin(2 * np.pi * 7 * t) * np.exp(-2 * t) + 1e-6 * np.sin(2 * np.pi * 31 * t)


def test_tracking_on_pi_plant_is_exact():
    for offset, rest in [(0.0, 0.0), (2e-7, 0.0), (-1e-7, 15.0)]:
        model = plant_model(offset, rest)
        ff = InversePIFeedforward(model)
        d = desired_trajectory()
        d = d - d[0] + model.step(rest)  # start at the plant's rest output
        model.reset()
        u = ff.run(d)
        y = model.apply(u)
        err = np.max(np.abs(y - d)) / np.ptp(d)
        assert err < 1e-12
        # the command is really hysteretic, not a rescaled copy of d
        slope = np.polyfit(d, u, 1)
        assert np.max(np.abs(np.polyval(slope, d) - u)) > 0.5  # [V]


def test_gain_and_offset_of_the_desired_output():
    model = plant_model()
    gain, offset = 1.0e6, 3.0  # desired in micrometres with a 3 um offset
    ff = InversePIFeedforward(model, gain=gain, offset=offset)
    d = offset + gain * desired_trajectory()
    d = d - d[0] + offset  # model output at rest is 0 -> desired at rest is the offset
    u = ff.run(d)
    y = gain * model.apply(u) + offset
    assert np.max(np.abs(y - d)) / np.ptp(d) < 1e-12


def test_params_layout_and_init_state():
    model = plant_model(offset=1e-7, rest=2.0)
    p = inverse_pi_params(model, gain=2.0, offset=0.5)
    inv = model.inverse()
    n = inv.n_operators
    assert p.dtype == np.float64 and p.ndim == 1 and p.size == HEADER_SIZE + 2 * n
    assert p[0] == n and p[1] == 0.5 and p[2] == 0.5
    assert p[3] == inv.w0 and p[4] == inv.offset and p[5] == inv.rest_input
    np.testing.assert_array_equal(p[HEADER_SIZE:HEADER_SIZE + n], inv.thresholds)
    np.testing.assert_array_equal(p[HEADER_SIZE + n:], inv.weights)
    np.testing.assert_array_equal(inverse_pi_init_state(p), np.full(n, inv.rest_input))


def test_step_equals_inverse_model_and_run_continues():
    model = plant_model()
    ff = InversePIFeedforward(model)
    d = desired_trajectory(600)
    inv = model.inverse()
    expected = inv.apply(d)
    state = ff.init_state()
    stepped = np.array([inverse_pi_step(state, ff.params, x) for x in d])
    np.testing.assert_allclose(stepped, expected, rtol=1e-14, atol=1e-12)
    st = ff.init_state()
    parts = np.concatenate((ff.run(d[:250], st), ff.run(d[250:], st)))
    np.testing.assert_array_equal(parts, ff.run(d))


def test_kernels_match_py_func():
    rng = np.random.default_rng(0)
    model = PrandtlIshlinskii(np.sort(rng.uniform(0, 3, 7)), rng.uniform(0.1, 1, 7), 0.5, offset=0.2)
    p = inverse_pi_params(model, gain=1.7, offset=-0.3)
    d = np.cumsum(rng.normal(size=500))
    s1, s2 = inverse_pi_init_state(p), inverse_pi_init_state(p)
    for x in d[:100]:
        assert inverse_pi_step(s1, p, x) == pytest.approx(inverse_pi_step.py_func(s2, p, x), rel=1e-15, abs=1e-15)
    np.testing.assert_array_equal(s1, s2)
    o1, o2 = np.empty(d.size), np.empty(d.size)
    inverse_pi_run(s1, p, d, o1)
    inverse_pi_run.py_func(s2, p, d, o2)
    np.testing.assert_allclose(o1, o2, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(s1, s2)


def test_from_data_fits_and_inverts_synthetic_plant():
    model = plant_model(offset=1e-7)
    t = np.linspace(0, 1, 3000)
    u = 50 * (1 - np.cos(2 * np.pi * 3 * t)) * (0.4 + 0.6 * t)  # starts at 0 V, growing loops
    y = model.apply(u)
    half = 0.5 * np.ptp(u)
    ff = InversePIFeedforward.from_data(u, y, thresholds=model.thresholds)
    # the r = 0 operator is the linear term: the fit puts w0 + w_1 on it
    assert ff.model.w0 == 0.0
    assert ff.model.weights[0] == pytest.approx(model.w0 + model.weights[0], rel=1e-7)
    np.testing.assert_allclose(ff.model.weights[1:], model.weights[1:], rtol=1e-7)
    assert ff.model.offset == pytest.approx(1e-7, rel=1e-6)
    assert half > model.thresholds[-1]
    d = desired_trajectory()
    d = d - d[0] + ff.model.step(0.0)
    ff.model.reset()
    model.reset()
    c = ff.run(d)
    assert np.max(np.abs(model.apply(c) - d)) / np.ptp(d) < 1e-7


def test_inverse_pi_beats_linear_compensation_on_mismatched_thresholds():
    # plant thresholds not on the fitted grid: the fit is approximate
    true = PrandtlIshlinskii([0.0, 7.0, 19.0, 33.0], [3e-8, 2e-8, 1.5e-8, 1e-8], 2e-8)
    t = np.linspace(0, 1, 4000)
    u = 50 * (1 - np.cos(2 * np.pi * 4 * t)) * np.minimum(1.0, 0.3 + t)
    y = true.apply(u)
    ff = InversePIFeedforward.from_data(u, y, n_operators=12)
    d = 0.5 * (y.max() + y.min()) + 0.4 * np.ptp(y) * np.sin(2 * np.pi * 5 * t + 1.0)
    true.reset()
    err_pi = np.max(np.abs(true.apply(ff.run(d)) - d))
    lin = np.polyfit(y, u, 1)
    true.reset()
    err_lin = np.max(np.abs(true.apply(np.polyval(lin, d)) - d))
    assert err_pi < 0.1 * err_lin


def test_bad_input():
    model = plant_model()
    with pytest.raises(PiezoTypeError, match="pi_model"):
        inverse_pi_params("model")
    with pytest.raises(PiezoValueError, match="gain"):
        inverse_pi_params(model, gain=0.0)
    with pytest.raises(PiezoValueError, match="gain"):
        InversePIFeedforward(model, gain=np.nan)
    with pytest.raises(PiezoValueError, match="offset"):
        inverse_pi_params(model, offset=np.inf)
    with pytest.raises(PiezoValueError, match="weights"):
        InversePIFeedforward(PrandtlIshlinskii([1.0, 2.0], [-1.0, -0.5], 1.0))
    with pytest.raises(PiezoValueError, match="params"):
        inverse_pi_init_state(np.zeros(3))
    with pytest.raises(PiezoValueError, match="params"):
        inverse_pi_init_state(np.array([2.0, 1, 0, 1, 0, 0, 1.0]))
    with pytest.raises(PiezoValueError, match="params"):
        inverse_pi_init_state(np.array([0.5, 1, 0, 1, 0, 0]))
    ff = InversePIFeedforward(model)
    with pytest.raises(PiezoValueError, match="desired"):
        ff.run([0.0, np.nan])
    with pytest.raises(PiezoTypeError, match="state"):
        ff.run([0.0, 1.0], state=np.zeros(2))
    with pytest.raises(PiezoTypeError, match="state"):
        ff.run([0.0, 1.0], state=[0.0] * model.inverse().n_operators)
    with pytest.raises(PiezoValueError, match="state"):
        ff.run([0.0, 1.0], state=np.full(model.inverse().n_operators, np.nan))
    with pytest.raises(PiezoValueError, match="u"):
        InversePIFeedforward.from_data(np.ones(100), np.ones(100))
