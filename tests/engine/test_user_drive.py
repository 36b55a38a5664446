"""A drive written outside the package runs through ``simulate`` and ``simulate_batch`` like a built-in one.

Two drives defined here and nowhere in ``src/``:

- an open-loop first-order filter of the reference, u[n] = u[n-1] + a (ref - u[n-1]) at the
  amplifier's output: on a static amplifier its output is the closed form ref (1 - (1 - a)^(n+1))
  for a constant ref, exactly;
- an integral controller on the displacement sensor. On the stack with every mechanism off but
  the electromechanical coupling, the plant is linear, x = G v_piezo behind the RC of the sensing
  path. The loop's gain a = G ki Ts per sample is made small against that lag, so the loop is the
  first-order x(t) = r (1 - exp(-G ki t)) to within the lag's share (a few samples out of 1/a), and
  integral action leaves no steady-state error whatever the plant.
"""
import numpy as np
import pytest
from numba import njit

import piezohybrid as ph
from piezohybrid.drive import DRIVES, Drive, layout
from piezohybrid.engine.batch import simulate_batch
from piezohybrid.plant.twin import MECHANISMS

STACK = "nec-ae0505d44h40"


@njit(cache=False, inline="always")
def sensor_i_step(state, params, ref, vs, disp, t, out):
    """Integral control on the sensor: params [0] ki [V/(m s)], [1] Ts [s], [2] amplifier gain [V/V]."""
    state[0] += params[0] * params[1] * (ref - disp)
    out[layout.OUT_DAC] = state[0] / params[2]
    out[layout.OUT_AUX] = state[0]


class SensorI(Drive):
    """The user's drive: its step, its name, its reference unit and how it packs its params."""

    step = sensor_i_step
    name = "test_sensor_i"
    reference_unit = "m"
    aux_unit = "V"
    n_state = 1

    def __init__(self, ki: float):
        self.ki = float(ki)

    def params(self, twin, ts):
        return np.array([self.ki, ts, twin.value("amplifier.gain")])

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x, dtype=float)


@njit(cache=False, inline="always")
def lowpass_step(state, params, ref, vs, disp, t, out):
    """u[n] = u[n-1] + a (ref - u[n-1]) [V at the amplifier]: params [0] a [1], [1] amplifier gain [V/V]."""
    state[0] += params[0] * (ref - state[0])
    out[layout.OUT_DAC] = state[0] / params[1]


class LowPassVoltage(Drive):
    step = lowpass_step
    name = "test_lowpass_voltage"
    reference_unit = "V"
    n_state = 1

    def __init__(self, a: float):
        self.a = float(a)

    def params(self, twin, ts):
        return np.array([self.a, twin.value("amplifier.gain")])


@pytest.fixture(scope="module")
def plant():
    """The stack with the electromechanical coupling only, and its gain G [m per amplifier volt],
    measured by a voltage step once settled."""
    twin = ph.Twin(STACK).with_mechanisms(**{m: m == "coupling" for m in MECHANISMS})
    v = 5.0
    res = ph.simulate(twin, ph.drive.VoltageDrive(), np.full(2000, v), seed=None)
    assert res["x_sensor"][-2] == pytest.approx(res["x_sensor"][-1], rel=1e-12)  # settled
    return twin, res["x_sensor"][-1] / v


def _first_order(r, rate, t):
    """x(t) = r (1 - exp(-rate t)) [m]."""
    return r * (1.0 - np.exp(-rate * t))


def _lag_bound(r, rate, ts):
    """How far the loop's lag moves the trace off the first-order curve [m]: at most 10 samples (the sensing
    path's RC, about 7.6 samples on this stack, and the sensor's one-sample delay) times the peak slope r rate."""
    return 10 * ts * r * rate


def test_the_users_drive_is_registered_by_subclassing():
    assert DRIVES["test_sensor_i"] is SensorI
    assert SensorI.tag().key.startswith(f"{__name__}.sensor_i_step:")


def test_an_open_loop_user_drive_gives_its_closed_form_exactly():
    twin = ph.Twin(STACK).with_mechanisms(**{m: False for m in MECHANISMS})
    a, v, n = 0.05, 30.0, 300
    res = ph.simulate(twin, LowPassVoltage(a), np.full(n, v), seed=None)
    np.testing.assert_allclose(res["v_amp"], v * (1.0 - (1.0 - a) ** np.arange(1, n + 1)), rtol=1e-12, atol=1e-12)


def test_simulate_runs_the_users_drive_and_matches_the_closed_form(plant):
    twin, g = plant
    ts, r, n = twin.sample_time, 4e-6, 8000
    ki = 0.002 / (g * ts)  # 500 samples per time constant against a lag of a few samples
    res = ph.simulate(twin, SensorI(ki), np.full(n, r), reference_kind="displacement", seed=None)
    np.testing.assert_allclose(res["x_sensor"], _first_order(r, g * ki, res.time), atol=_lag_bound(r, g * ki, ts))
    assert res["x_sensor"][-1] == pytest.approx(r, rel=1e-6)  # integral action: no steady-state error
    assert res["drive_aux"][-1] == pytest.approx(r / g, rel=1e-6)  # its integrator holds r / G volts
    assert res.events == ()


def test_simulate_batch_runs_the_users_drive_member_by_member(plant):
    twin, g = plant
    ts, r, n = twin.sample_time, 3e-6, 4000
    gains = [a / (g * ts) for a in (0.001, 0.002, 0.004)]
    batch = simulate_batch([(twin, SensorI(ki)) for ki in gains], np.full(n, r), reference_kind="displacement",
                           seed=None, record=("x_sensor", "drive_aux"))
    assert batch.kernel == "members" and "not the DCA" in batch.kernel_note
    for b, ki in enumerate(gains):
        np.testing.assert_allclose(batch.signals["x_sensor"][b], _first_order(r, g * ki, batch.time),
                                   atol=_lag_bound(r, g * ki, ts))
        single = ph.simulate(twin, SensorI(ki), np.full(n, r), reference_kind="displacement", seed=None)
        np.testing.assert_array_equal(batch.signals["x_sensor"][b], single["x_sensor"])
        np.testing.assert_array_equal(batch.signals["drive_aux"][b], single["drive_aux"])


def test_a_step_that_is_not_compiled_is_refused_when_the_class_is_made():
    def plain(state, params, ref, vs, disp, t, out):
        out[0] = ref

    with pytest.raises(ph.PiezoTypeError, match=r"step: expected a numba @njit function"):
        type("Bad", (Drive,), {"step": plain, "name": "test_bad"})
    assert "test_bad" not in DRIVES


@njit(cache=False, inline="always")
def bad_step(state, params, ref, vs, disp, t, out):
    """Returns params[0] (NaN or inf) from sample params[1] on, ref before [V at the DAC]."""
    state[0] += 1.0
    out[layout.OUT_DAC] = params[0] if state[0] > params[1] else ref


class BadCommand(Drive):
    step = bad_step
    name = "test_bad_command"
    reference_unit = "V"
    n_state = 1

    def __init__(self, value: float, after: int):
        self.value, self.after = float(value), int(after)

    def params(self, twin, ts):
        return np.array([self.value, self.after])


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_command_that_is_not_finite_is_a_one_line_error_with_its_time(value):
    twin = ph.Twin(STACK).with_mechanisms(**{m: False for m in MECHANISMS})
    ts = twin.sample_time
    with pytest.raises(ph.PiezoValueError) as info:
        ph.simulate(twin, BadCommand(value, 40), np.full(100, 1.0), seed=None)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("drive: expected a finite command [V] from the step of BadCommand")
    assert repr(value) in msg and f"{40 * ts:.6g} s" in msg        # sample 40 is the first bad one
    members = [(twin, BadCommand(value, 1000)), (twin, BadCommand(value, 40))]
    if np.isnan(value):
        with pytest.raises(ph.PiezoValueError, match=r"member 1: expected finite recorded signals, got nan in 'dac' "
                                                     rf"at t = {40 * ts:.6g} s"):
            simulate_batch(members, np.full(100, 1.0), seed=None, record=("dac", "x"))
    else:  # the batch keeps event counts only: an infinite command is the DAC clip it causes, counted
        batch = simulate_batch(members, np.full(100, 1.0), seed=None, record=("dac",))
        clip = batch.event_kinds.index("dac_clip")
        assert list(batch.event_counts[:, clip]) == [0, 60]
        assert batch.signals["dac"][1, -1] == np.sign(value) * twin.value("dac.range")
    ok = ph.simulate(twin, BadCommand(value, 1000), np.full(100, 1.0), seed=None)   # never reached: no error
    assert np.isfinite(ok["dac"]).all()
