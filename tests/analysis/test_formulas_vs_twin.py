"""Each design formula checked against the simulated twin (issue 2, item 6)."""
import numpy as np
import pytest

import piezohybrid as ph
from piezohybrid import metrics
from piezohybrid.analysis import drops, sensing
from piezohybrid import signals
from piezohybrid.experiments.ch3 import drop_signal

STACK = "nec-ae0505d44h40"


def _ideal(rs, **over):
    o = {"sensing.sensing_resistor": rs, "sensing.protection_resistor": 0.0,
         "sensing.adc_input_resistance": 1e15, "amplifier.output_resistance": 0.0}
    o.update(over)
    return ph.Twin(STACK, o).ideal_capacitor()


def test_dca_voltage_drop_formula_matches_the_twin():
    """analysis.drops.dca_drop: peak V_s = R_T 2 pi f C V on a capacitor driven by a sine."""
    rs, f, v = 50.0, 75.0, 20.0
    twin = _ideal(rs)
    ts = 1e-5
    ref = signals.sine(4 / f, ts, f, v)
    res = ph.simulate(twin, ph.drive.VoltageDrive(), ref, ts=ts, seed=None)
    m = res.time >= 2 / f
    measured = np.max(np.abs(drop_signal(res)[m]))
    c = twin.derived()["c_free"]
    expected = drops.dca_drop(rs, c, f, np.max(np.abs(res["v_piezo"][m]))).volts
    # the drop at the sample instants is the end-of-interval RC current (see the SNR test below)
    x = ts / (rs * c)
    assert measured == pytest.approx(expected * x * np.exp(-x) / (1.0 - np.exp(-x)), rel=0.005)


def test_capacitor_insertion_drop_formula_matches_the_twin():
    twin = _ideal(1e-3)
    ts = 1e-4
    ref = signals.sine(0.5, ts, 10.0, 50.0)
    res = ph.simulate(twin, ph.drive.CapacitorInsertion(1e-6), ref, ts=ts, seed=None)
    m = res.time >= 0.2
    vp = np.max(np.abs(res["v_piezo"][m]))
    d = drops.capacitor_insertion_drop(1e-6, twin.derived()["c_free"], vp)
    assert np.max(np.abs(drop_signal(res)[m])) == pytest.approx(d.volts, rel=0.005)


def test_charge_amplifier_drop_formula_matches_the_twin():
    twin = _ideal(1e-3)
    ts = 1e-4
    ref = signals.sine(0.5, ts, 10.0, 2.0)
    res = ph.simulate(twin, ph.drive.ChargeAmplifier(30e-6), ref, ts=ts, seed=None)
    m = res.time >= 0.2
    vp = np.max(np.abs(res["v_piezo"][m]))
    d = drops.charge_amplifier_drop(30e-6, twin.derived()["c_free"], vp)
    assert np.max(np.abs(drop_signal(res)[m])) == pytest.approx(d.volts, rel=0.01)


def test_snr_formula_matches_the_twin_with_adc_noise_only():
    """analysis.sensing.snr_db with the preset's ADC noise, against the SNR of the twin's sampled V_s.

    The ADC samples V_s at the end of each zero-order-hold interval, where the RC
    current of a staircase drive has decayed: the sampled amplitude is the
    continuous one times x e^-x / (1 - e^-x), x = Ts / (R C) (sum of the decaying
    pulses), which the closed form of ch3 does not include; the test applies it.
    """
    rs, f, amp = 200.0, 1.0, 5e-6
    twin = ph.Twin(STACK, {"sensing.sensing_resistor": rs}).with_mechanisms(
        hysteresis=False, creep=False, strain_hysteresis=False, quantization=False, offset=False,
        amplifier_dynamics=False)
    twin = twin.with_overrides({"amplifier.output_noise": 0.0})
    ts = 1e-4
    ref = signals.sine(4.0, ts, f, amp, offset=amp, phase=-np.pi / 2)
    res = ph.simulate(twin, ph.drive.VoltageDrive(), ref, reference_kind="displacement", ts=ts, seed=3)
    m = res.time >= 2.0
    x_amp = metrics.sine_fit(res["x"][m], f, ts)[0]
    d = twin.derived()
    expected = sensing.snr_db(rs, f, x_amp, d["charge_per_metre"], twin.value("adc.noise"),
                              rp=twin.value("sensing.protection_resistor"),
                              r_adc=twin.value("sensing.adc_input_resistance"))
    x = ts / (d["r_series"] * d["c_free"])
    sampling = x * np.exp(-x) / (1.0 - np.exp(-x))
    assert metrics.snr_db(res["vs_meas"][m], f, ts) == pytest.approx(expected + 20 * np.log10(sampling), abs=0.3)


def test_chosen_sensing_resistor_keeps_the_adc_in_range_and_a_larger_one_clips():
    """ch3 section 3.6: the largest Rs for 25 um at 100 Hz; 1.5 times that clips the ADC on the twin."""
    base = ph.Twin(STACK).with_mechanisms(hysteresis=False, creep=False, strain_hysteresis=False)
    d = base.derived()
    s = base.preset.values["sensing"]
    rs = sensing.choose_sensing_resistor(12.5e-6, 100.0, d["charge_per_metre"], base.value("adc.range"),
                                         s["protection_resistor"], s["adc_input_resistance"])
    ts = 1e-5
    ref = signals.sine(0.03, ts, 100.0, 12.5e-6, offset=12.5e-6, phase=-np.pi / 2)
    kinds = []
    for r in (0.9 * rs, 1.5 * rs):
        twin = base.with_overrides({"sensing.sensing_resistor": r})
        res = ph.simulate(twin, ph.drive.VoltageDrive(), ref * twin.volts_per_metre / base.volts_per_metre,
                          reference_kind="displacement", ts=ts, seed=None)
        kinds.append({e.kind for e in res.events})
    assert "adc_clip" not in kinds[0]
    assert "adc_clip" in kinds[1]
