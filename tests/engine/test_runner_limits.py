"""Tests of limits, events and bad input at the simulate() boundary (engine/runner.py, engine/loop.py).

Every clamp (rails, amplifier input, DAC, ADC, peak and average current) must be
enforced on the signal it limits and recorded as an event; on_limit="raise"
turns a hard event into a LimitError naming it; a DCA whose ADC offset is not
estimated drifts toward a rail and says so; bad input gets an error naming the field.
"""
import numpy as np
import pytest

from piezohybrid import LimitError, PlantConfig, Twin, signals, simulate
from piezohybrid.drive import DCA, PIDDrive, VoltageDrive
from piezohybrid.errors import PiezoTypeError, PiezoValueError

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"
TS40K = 1.0 / 40e3
LOW_CURRENT = {"amplifier.current_peak_max": 0.05, "amplifier.current_average_max": 0.04}


def kinds(res):
    return {e.kind for e in res.events}


def event(res, kind):
    return next(e for e in res.events if e.kind == kind)


# --------------------------------------------------------------------------- rails

def test_tube_voltage_beyond_the_rails_is_clamped_and_reported():
    twin = Twin(TUBE)
    ts = twin.sample_time
    v = signals.sine(0.1, ts, 10.0, 220.0)
    res = simulate(twin, VoltageDrive(), v, seed=None)
    assert "rail" in kinds(res)
    rail = event(res, "rail")
    assert rail.limit in (180.0, -180.0) and abs(rail.extreme) > 200.0
    assert np.max(np.abs(res["v_amp"])) <= 180.0
    assert np.max(res["v_amp"]) == pytest.approx(180.0, rel=1e-9)
    # and within the rails nothing is clamped
    quiet = simulate(twin, VoltageDrive(), signals.sine(0.1, ts, 10.0, 150.0), seed=None)
    assert not ({"rail", "amp_input_clip", "dac_clip"} & kinds(quiet))


@pytest.mark.parametrize("dynamics", [True, False])
def test_stack_rail_is_enforced_with_and_without_amplifier_dynamics(dynamics):
    twin = Twin(STACK, overrides={"amplifier.rail_high": 80.0}).with_mechanisms(amplifier_dynamics=dynamics)
    v = signals.sine(0.1, 1e-4, 10.0, 45.0, offset=50.0)
    res = simulate(twin, VoltageDrive(), v, ts=1e-4, seed=None)
    assert "rail" in kinds(res) and "near_rail" in kinds(res)
    assert np.max(res["v_amp"]) <= 80.0
    assert event(res, "rail").limit == 80.0


def test_dac_range_caps_the_stack_amplifier_below_its_rail():
    """DS1104 DAC +/-10 V times gain 10: the stack amplifier never sees more than 100 V from the DAC."""
    twin = Twin(STACK)
    v = signals.sine(0.1, 1e-4, 10.0, 60.0, offset=50.0)
    res = simulate(twin, VoltageDrive(), v, ts=1e-4, seed=None)
    assert "dac_clip" in kinds(res)
    assert np.max(np.abs(res["dac"])) <= twin.value("dac.range")
    assert np.max(res["v_amp"]) <= twin.value("dac.range") * twin.value("amplifier.gain") + 1e-9
    assert event(res, "dac_clip").extreme == pytest.approx(11.0, rel=1e-9)     # 110 V / gain 10


# --------------------------------------------------------------------------- ADC

def test_fast_step_clips_the_adc_and_a_slow_ramp_does_not():
    twin = Twin(STACK).with_mechanisms(noise=False)
    ts = 1e-4
    res = simulate(twin, VoltageDrive(), signals.step(0.01, ts, 40.0, 0.001), ts=ts, seed=None)
    assert "adc_clip" in kinds(res)
    d = twin.derived()
    full_scale = twin.value("adc.range") / d["adc_gain"]       # largest V_s the ADC can report [V]
    assert np.max(np.abs(res["vs"])) > 1.5 * full_scale
    assert np.max(np.abs(res["vs_meas"])) <= full_scale * (1 + 1e-12)
    ramp = np.minimum(signals.time_vector(0.2, ts) * 400.0, 40.0)        # 400 V/s
    slow = simulate(twin, VoltageDrive(), ramp, ts=ts, seed=None)
    assert "adc_clip" not in kinds(slow)
    assert np.max(np.abs(slow["vs_meas"] - slow["vs"])) < 1e-3 * full_scale


# --------------------------------------------------------------------------- current limits

def test_peak_current_limit_is_enforced_and_reported():
    twin = Twin(STACK, overrides=LOW_CURRENT).with_mechanisms(hysteresis=False)
    res = simulate(twin, VoltageDrive(), signals.step(0.02, TS40K, 30.0, 0.001), seed=None)
    assert "current_limit" in kinds(res)
    assert event(res, "current_limit").extreme > 0.05
    assert np.max(np.abs(res["current"])) <= 0.05 * (1 + 1e-9)
    assert res["v_piezo"][-1] == pytest.approx(30.0, rel=1e-3)     # it still gets there, only slower
    free = simulate(twin.with_overrides({"amplifier.current_peak_max": 2.0, "amplifier.current_average_max": 0.22}),
                    VoltageDrive(), signals.step(0.02, TS40K, 30.0, 0.001), seed=None)
    assert np.max(np.abs(free["current"])) > 0.2                         # the limit did something


def test_peak_current_limit_holds_on_the_full_stack():
    twin = Twin(STACK, overrides=LOW_CURRENT)
    res = simulate(twin, VoltageDrive(), signals.step(0.02, TS40K, 30.0, 0.001), seed=None)
    assert np.max(np.abs(res["current"])) <= 0.05 * (1 + 1e-6)


def _rc_increment_residual(res, twin, ts):
    """On an ideal RC with a static amplifier, each interval delivers C (v_amp - v_piezo)(1 - a)."""
    d = twin.derived()
    r, c = d["r_series"], d["c_free"]
    a = np.exp(-ts / (r * c))
    dq = np.diff(res["q_delivered"])
    pred = c * (res["v_amp"] - res["v_piezo"])[:-1] * (1 - a)
    return np.max(np.abs(dq - pred)) / np.max(np.abs(dq))


def test_recorded_amplifier_voltage_is_the_applied_one_without_limiting():
    twin = Twin(STACK).ideal_capacitor()
    res = simulate(twin, VoltageDrive(), signals.step(0.01, TS40K, 5.0, 0.001), seed=None)
    assert not res.events
    assert _rc_increment_residual(res, twin, TS40K) < 1e-9


def test_recorded_amplifier_voltage_is_the_applied_one_under_current_limiting():
    twin = Twin(STACK, overrides=LOW_CURRENT).ideal_capacitor()
    res = simulate(twin, VoltageDrive(), signals.step(0.01, TS40K, 5.0, 0.001), seed=None)
    assert "current_limit" in kinds(res)
    assert _rc_increment_residual(res, twin, TS40K) < 1e-6


def test_after_update_dca_measures_the_limited_current():
    twin = Twin(STACK, overrides={**LOW_CURRENT, "sensing.sensing_resistor": 100.0,
                                  "sensing.protection_resistor": 0.0, "sensing.adc_input_resistance": 1e15,
                                  "amplifier.output_resistance": 0.0}).ideal_capacitor()
    res = simulate(twin, DCA(adc_timing="after_update", gain_fraction=0.5), signals.step(0.01, TS40K, 4e-6, 0.001),
                   seed=None)
    assert "current_limit" in kinds(res)
    d = twin.derived()
    r, c = d["r_series"], d["c_free"]
    a = np.exp(-TS40K / (r * c))
    m, qd = res["drive_aux"], res["q_delivered"]
    # without limiting this holds to 1e-14 (tests/engine/test_loop.py)
    assert np.max(np.abs(qd - m * c * r * (1 - a) / TS40K)) < 1e-3 * np.max(np.abs(qd))


def test_average_current_limit_is_enforced_and_reported():
    twin = Twin(STACK, overrides={"amplifier.current_peak_max": 0.5, "amplifier.current_average_max": 0.1}
                ).with_mechanisms(hysteresis=False)
    ts = TS40K
    res = simulate(twin, VoltageDrive(), signals.sine(0.5, ts, 300.0, 40.0, offset=50.0), seed=None)
    assert "current_average_limit" in kinds(res)
    i = np.abs(res["current"])
    late = i[int(0.3 / ts):]                               # after a few averaging windows (0.1 s)
    assert np.mean(late) <= 0.1 * 1.01
    assert np.max(i) <= 0.5 * (1 + 1e-9)
    unlimited = simulate(twin.with_overrides({"amplifier.current_peak_max": 2.0, "amplifier.current_average_max": 2.0}),
                         VoltageDrive(), signals.sine(0.5, ts, 300.0, 40.0, offset=50.0), seed=None)
    assert np.mean(np.abs(unlimited["current"])[int(0.3 / ts):]) > 0.12     # the limit did something


# --------------------------------------------------------------------------- on_limit="raise"

def test_on_limit_raise_names_the_event():
    twin = Twin(STACK)
    step = signals.step(0.01, 1e-4, 40.0, 0.001)
    with pytest.raises(LimitError, match="adc_clip"):
        simulate(twin, VoltageDrive(), step, ts=1e-4, on_limit="raise")
    tube = Twin(TUBE)
    with pytest.raises(LimitError, match="rail"):
        simulate(tube, VoltageDrive(), signals.sine(0.1, tube.sample_time, 10.0, 220.0), on_limit="raise")
    limited = Twin(STACK, overrides=LOW_CURRENT).with_mechanisms(hysteresis=False)
    with pytest.raises(LimitError, match="current_limit"):
        simulate(limited, VoltageDrive(), signals.step(0.02, TS40K, 30.0, 0.001), seed=None, on_limit="raise")


def test_near_rail_alone_does_not_raise():
    tube = Twin(TUBE)
    res = simulate(tube, VoltageDrive(), signals.sine(0.1, tube.sample_time, 10.0, 175.0), seed=None,
                   on_limit="raise")
    assert kinds(res) == {"near_rail"}


# --------------------------------------------------------------------------- DCA drift from an ADC offset

def test_dca_with_unestimated_adc_offset_drifts_to_a_rail_and_says_so():
    offset = 0.05
    twin = Twin(STACK, overrides={"adc.offset": offset})
    ts = 1e-4
    q = np.full(5000, 2e-6 * twin.charge_per_metre)
    res = simulate(twin, DCA(), q, ts=ts, seed=None)
    k = kinds(res)
    assert "near_rail" in k
    assert {"rail", "amp_input_clip"} & k                       # the amplifier output saturated
    assert res["v_amp"][-1] == pytest.approx(twin.value("amplifier.rail_low"), abs=0.5)
    assert res["q_core"][-1] < 0.0 < q[0]                       # the true charge ran away from the target
    with pytest.raises(LimitError):
        simulate(twin, DCA(), q, ts=ts, seed=None, on_limit="raise")
    # with the offset estimated (auto-zero) the same drive holds its charge and stays clear of the rails
    good = simulate(twin, DCA(offset=offset), q, ts=ts, seed=None)
    assert "near_rail" not in kinds(good)
    assert res["drive_aux"][-1] > good["drive_aux"][-1] > 0.0 and good["q_core"][-1] > 0.0


# --------------------------------------------------------------------------- bad input

@pytest.fixture(scope="module")
def twin():
    return Twin(STACK)


@pytest.mark.parametrize("reference, exc, field", [
    (np.array([0.0, np.nan, 1.0]), PiezoValueError, "reference"),
    (np.array([np.inf, 0.0]), PiezoValueError, "reference"),
    (np.zeros((10, 2)), PiezoTypeError, "reference"),
    (np.zeros(1), PiezoValueError, "reference"),
    ("abc", PiezoTypeError, "reference"),
])
def test_bad_reference_names_the_field(twin, reference, exc, field):
    with pytest.raises(exc, match=field):
        simulate(twin, VoltageDrive(), reference)


@pytest.mark.parametrize("kwargs, exc, field", [
    ({"reference_kind": "charge"}, PiezoValueError, "reference_kind"),
    ({"seed": -1}, PiezoValueError, "seed"),
    ({"seed": 1.5}, PiezoTypeError, "seed"),
    ({"on_limit": "warn"}, PiezoValueError, "on_limit"),
    ({"ts": 0.0}, PiezoValueError, "ts"),
    ({"ts": float("nan")}, PiezoValueError, "ts"),
])
def test_bad_options_name_the_field(twin, kwargs, exc, field):
    with pytest.raises(exc, match=field):
        simulate(twin, VoltageDrive(), np.zeros(10), **kwargs)


def test_non_twin_and_non_drive_are_rejected_naming_the_field(twin):
    with pytest.raises((PiezoValueError, PiezoTypeError), match="twin"):
        simulate("nec-ae0505d44h40", VoltageDrive(), np.zeros(10))
    with pytest.raises((PiezoValueError, PiezoTypeError), match="drive"):
        simulate(twin, "voltage", np.zeros(10))


def test_non_twin_is_a_type_error(twin):
    with pytest.raises(PiezoTypeError, match="twin"):
        simulate(object(), VoltageDrive(), np.zeros(10))


def test_unknown_mechanism_and_plant_source_name_the_field(twin):
    with pytest.raises(PiezoValueError, match="mechanism"):
        Twin(STACK, mechanisms={"hysterisis": False})
    with pytest.raises(PiezoValueError, match="source"):
        twin.compile(1e-4, PlantConfig(source="charge"))


def test_unknown_override_and_preset_name_the_field():
    with pytest.raises(PiezoValueError, match="gainz"):
        Twin(STACK, overrides={"amplifier.gainz": 3.0})
    with pytest.raises(PiezoValueError, match="preset"):
        Twin("no-such-rig")
    with pytest.raises(PiezoValueError, match="adc_timing"):
        DCA(adc_timing="whenever")


# --------------------------------------------------------------------------- low-side limits; soft events on raise

def test_low_rail_and_low_input_events_report_the_low_limits():
    twin = Twin(STACK, overrides={"amplifier.rail_low": -10.0}).with_mechanisms(hysteresis=False)
    v = signals.sine(0.05, 1e-4, 20.0, 40.0, offset=-10.0)       # down to -50 V asked
    res = simulate(twin, VoltageDrive(), v, ts=1e-4, seed=None)
    rail = event(res, "rail")
    assert rail.limit == -10.0 and rail.extreme < -10.0
    assert np.min(res["v_amp"]) == pytest.approx(-10.0, rel=1e-12)
    inp = event(res, "amp_input_clip")
    assert inp.limit == -2.0 and inp.extreme < -2.0


def test_drive_saturation_alone_does_not_raise():
    twin = Twin(STACK).with_mechanisms(noise=False, quantization=False)
    t = signals.time_vector(0.06, 1e-4)
    ref = np.minimum(t / 0.04, 1.0) * 20e-6        # slow enough for the ADC; asks for more than 30 V at the end
    res = simulate(twin, PIDDrive(kp=1e7, u_max=30.0), ref, ts=1e-4, seed=None, on_limit="raise")
    assert "drive_saturation" in kinds(res)
    assert kinds(res) <= {"drive_saturation", "near_rail"}
    assert np.max(res["v_amp"]) == pytest.approx(30.0, rel=1e-9)
