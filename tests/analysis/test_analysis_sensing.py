"""Sensing voltage, sensing-resistor rule and SNR (ch3 sections 3.4, 3.6; ch5 section 4.5)."""
import math

import pytest

from piezohybrid.analysis import sensing
from piezohybrid.analysis.dca import total_resistance
from piezohybrid.errors import PiezoValueError

Q_PER_M = 3.4e-6 / 0.28e-6  # stack: 3.4 uF at 0.28 um/V [C/m]


def test_sensing_voltage_closed_form():
    # 1 um amplitude at 10 Hz, 1 C/m, 100 Ohm: I = 2 pi 10 * 1e-6 A, V = 100 I.
    v = sensing.sensing_voltage_amplitude(100.0, 10.0, 1e-6, 1.0)
    assert v == pytest.approx(100.0 * 2 * math.pi * 10.0 * 1e-6, rel=1e-14)
    # Linear in every factor.
    assert sensing.sensing_voltage_amplitude(200.0, 10.0, 1e-6, 1.0) == pytest.approx(2 * v)
    assert sensing.sensing_voltage_amplitude(100.0, 30.0, 1e-6, 1.0) == pytest.approx(3 * v)


def test_thesis_rule_25um_100hz_gives_about_50_ohm():
    rs = sensing.choose_sensing_resistor(25e-6, 100.0, Q_PER_M, 10.0)
    assert rs == pytest.approx(10.0 / (2 * math.pi * 100.0 * 25e-6 * Q_PER_M), rel=1e-12)
    assert 45.0 < rs < 55.0  # "R_s should be set to 50 Ohm" (ch3 section 3.6)
    # At that Rs the peak sensing voltage is exactly the ADC limit.
    assert sensing.sensing_voltage_amplitude(rs, 100.0, 25e-6, Q_PER_M) == pytest.approx(10.0, rel=1e-12)


def test_choose_resistor_accounts_for_adc_loading():
    rp, radc = 1e3, 200.0
    rs = sensing.choose_sensing_resistor(25e-6, 100.0, Q_PER_M, 10.0, rp=rp, r_adc=radc)
    rt = total_resistance(rs, rp, radc)
    assert sensing.sensing_voltage_amplitude(rt, 100.0, 25e-6, Q_PER_M) == pytest.approx(10.0, rel=1e-10)
    ideal = sensing.choose_sensing_resistor(25e-6, 100.0, Q_PER_M, 10.0)
    assert rs > ideal  # a loaded sensing node needs a larger Rs for the same V_s


def test_choose_resistor_unbounded_when_adc_branch_is_small():
    # Branch rp + r_adc = 30 Ohm < the 52 Ohm limit: no Rs can saturate the ADC.
    assert sensing.choose_sensing_resistor(25e-6, 100.0, Q_PER_M, 10.0, rp=10.0, r_adc=20.0) == math.inf


def test_choose_resistor_unbounded_when_adc_branch_equals_the_limit():
    # With the ADC branch exactly at the limit R_T = v_adc_max / (2 pi f Q' D), R_T = Rs || branch stays
    # below it for every finite Rs and reaches it only as Rs -> inf: the answer is the open resistor.
    v_max = 2.0 * math.pi * 50.0
    limit = v_max / (2.0 * math.pi * 1.0 * 1.0 * 1.0)   # f = 1 Hz, D = 1 m, Q' = 1 C/m
    assert sensing.sensing_voltage_amplitude(limit, 1.0, 1.0, 1.0) == v_max
    assert sensing.choose_sensing_resistor(1.0, 1.0, 1.0, v_max, rp=0.0, r_adc=limit) == math.inf
    assert sensing.choose_sensing_resistor(1.0, 1.0, 1.0, v_max, rp=0.0, r_adc=2.0 * limit) == pytest.approx(
        2.0 * limit, rel=1e-12)   # Rs || 2L = L  =>  Rs = 2L


def test_snr_closed_form_and_20db_per_decade():
    noise = 1e-3
    s1 = sensing.snr_db(50.0, 1.0, 5e-6, Q_PER_M, noise)
    v = 50.0 * 2 * math.pi * 1.0 * 5e-6 * Q_PER_M
    assert s1 == pytest.approx(20 * math.log10(v / math.sqrt(2) / noise), abs=1e-12)
    assert sensing.snr_db(50.0, 10.0, 5e-6, Q_PER_M, noise) - s1 == pytest.approx(20.0, abs=1e-10)
    assert sensing.snr_db(100.0, 1.0, 5e-6, Q_PER_M, noise) - s1 == pytest.approx(20 * math.log10(2), abs=1e-10)


def test_min_frequency_inverts_snr():
    noise = 1.28e-3
    f = sensing.min_frequency_for_snr(50.0, 30.0, 5e-6, Q_PER_M, noise)
    assert sensing.snr_db(50.0, f, 5e-6, Q_PER_M, noise) == pytest.approx(30.0, abs=1e-10)
    # With about 1.3 mV rms of noise, the thesis's 50 Ohm / 30 dB / +-5 um example lands near 3 Hz.
    assert 2.5 < f < 3.5


def test_min_frequency_with_adc_loading_round_trip():
    f = sensing.min_frequency_for_snr(200.0, 20.0, 5e-6, Q_PER_M, 1e-3, rp=100.0, r_adc=1e3)
    assert sensing.snr_db(200.0, f, 5e-6, Q_PER_M, 1e-3, rp=100.0, r_adc=1e3) == pytest.approx(20.0, abs=1e-10)


@pytest.mark.parametrize("fn,args", [
    (sensing.sensing_voltage_amplitude, (0.0, 10.0, 1e-6, 1.0)),
    (sensing.sensing_voltage_amplitude, (10.0, -1.0, 1e-6, 1.0)),
    (sensing.sensing_voltage_amplitude, (10.0, 1.0, math.nan, 1.0)),
    (sensing.choose_sensing_resistor, (25e-6, 100.0, Q_PER_M, 0.0)),
    (sensing.choose_sensing_resistor, (25e-6, 100.0, -Q_PER_M, 10.0)),
    (sensing.snr_db, (50.0, 1.0, 5e-6, Q_PER_M, 0.0)),
    (sensing.min_frequency_for_snr, (50.0, math.inf, 5e-6, Q_PER_M, 1e-3)),
])
def test_bad_inputs_raise(fn, args):
    with pytest.raises(PiezoValueError):
        fn(*args)
