"""Closed-loop behaviour of the literature baselines on the stack twin (piezohybrid.simulate, Ts = 0.1 ms).

- displacement-feedback PID: tracking against open-loop voltage drive, and anti-windup recovery;
- inverse Prandtl-Ishlinskii feedforward identified from a voltage-drive run of the twin;
- Comstock's periodic reset against the plain charge amplifier with an op-amp bias current;
- capacitor insertion: hysteresis reduction and voltage demand against ch2 eq 2.13.

Every figure compared is measured on the twin (a model of the rig, not the rig).
"""
import math

import numpy as np
import pytest

import piezohybrid as ph
from piezohybrid import metrics, signals
from piezohybrid.drive import CapacitorInsertion, ChargeAmplifier, Comstock, InversePIDrive, PIDDrive, VoltageDrive
from piezohybrid.plant.hysteresis import fit_prandtl_ishlinskii

TS = 1e-4  # controller period [s]
KP, KI = 1e6, 3e9  # PID gains [V/m], [V/(m s)]: integral crossover near 140 Hz on the ~0.29 um/V stack


@pytest.fixture(scope="module")
def twin():
    return ph.Twin("nec-ae0505d44h40")


def kinds(res):
    return {e.kind for e in res.events}


def recovery_time(err, start, tol, ts=TS):
    """Time after sample ``start`` until |err| stays below ``tol`` [s]."""
    bad = np.flatnonzero(np.abs(err[start:]) > tol)
    return 0.0 if bad.size == 0 else (int(bad[-1]) + 1) * ts


# ----------------------------------------------------------------------------- PID

def test_pid_tracks_a_1hz_sine_far_better_than_voltage_drive(twin):
    # 1 Hz sine of 5 um amplitude between 0 and 10 um, starting at rest
    ref = signals.sine(2.0, TS, 1.0, 5e-6, offset=5e-6, phase=-math.pi / 2)
    steady = slice(ref.size // 2, None)  # the second cycle
    pid = ph.simulate(twin, PIDDrive(kp=KP, ki=KI), ref, reference_kind="displacement", ts=TS)
    volt = ph.simulate(twin, VoltageDrive(), ref, reference_kind="displacement", ts=TS)
    e_pid = metrics.max_abs_error_pct(ref[steady], pid["x_sensor"][steady], fit="none")
    e_volt = metrics.max_abs_error_pct(ref[steady], volt["x_sensor"][steady], fit="none")
    assert e_pid < 2.0            # measured about 0.6 % (lag of the integral loop at 1 Hz)
    assert e_pid < 0.1 * e_volt   # voltage drive: about 26 % (gain, creep and hysteresis)
    # the sensor is what the loop sees; the true displacement follows too
    assert metrics.max_abs_error_pct(ref[steady], pid["x"][steady], fit="none") < 2.0
    assert "rail" not in kinds(pid) and "dac_clip" not in kinds(pid)


def test_pid_anti_windup_recovers_quickly_after_saturation(twin):
    n_back = 3000
    ref = signals.concatenate(np.full(1000, 5e-6), np.full(n_back - 1000, 60e-6), np.full(5000, 5e-6))
    # 60 um is out of reach: the DAC (+/-10 V) times the gain 10 limits the stack to about 29 um
    aw = ph.simulate(twin, PIDDrive(kp=KP, ki=KI), ref, reference_kind="displacement", ts=TS)
    wide = ph.simulate(twin, PIDDrive(kp=KP, ki=KI, u_min=-1e5, u_max=1e5), ref, reference_kind="displacement",
                       ts=TS)
    for res in (aw, wide):
        assert kinds(res) & {"dac_clip", "drive_saturation"}  # the saturation is reported
        assert res["x_sensor"][1000:n_back].max() < 35e-6
    # the integrator (drive_aux) of the anti-windup PID stays within the rails; the wide one winds up
    assert aw["drive_aux"].max() <= PIDDrive.reach(twin)[1]
    assert wide["drive_aux"].max() > 50 * twin.value("amplifier.rail_high")
    t_aw = recovery_time(ref - aw["x_sensor"], n_back, 0.1e-6)
    t_wide = recovery_time(ref - wide["x_sensor"], n_back, 0.1e-6)
    assert t_aw < 0.02      # measured about 6 ms
    assert t_wide > 0.1     # measured about 0.24 s: the wound-up integrator must discharge first
    assert t_wide > 10 * t_aw
    # both settle in the end
    assert np.abs(ref - aw["x_sensor"])[-500:].max() < 0.1e-6
    assert np.abs(ref - wide["x_sensor"])[-500:].max() < 0.1e-6


def test_pid_default_limits_do_not_wind_up_beyond_the_reachable_output(twin):
    ref = signals.concatenate(np.full(1000, 5e-6), np.full(2000, 60e-6))
    res = ph.simulate(twin, PIDDrive(kp=0.0, ki=KI), ref, reference_kind="displacement", ts=TS)
    reach = min(twin.value("amplifier.rail_high"),
                twin.value("amplifier.gain") * min(twin.value("dac.range"), twin.value("amplifier.input_high")))
    assert res["drive_aux"].max() <= reach * (1 + 1e-9)


# ----------------------------------------------------------------------------- inverse Prandtl-Ishlinskii feedforward

@pytest.fixture(scope="module")
def identified(twin):
    """A PI model identified from a voltage-drive run: 5 Hz triangles from 0 V of 80, 60, 40 and 20 V peak."""
    segs = [signals.triangle(0.4, TS, 5.0, a, offset=a, phase=-math.pi / 2) for a in (40.0, 30.0, 20.0, 10.0)]
    v = signals.concatenate(*segs)
    res = ph.simulate(twin, VoltageDrive(), v, ts=TS)
    u, y = res["reference"], res["x_sensor"]   # commanded amplifier voltage [V], sensor displacement [m]
    model = fit_prandtl_ishlinskii(u, y, 12)
    gain = float(u @ y / (u @ u))               # best linear gain through the origin [m/V]
    return model, gain, u, y


def test_identified_pi_model_reproduces_the_identification_run(identified):
    model, gain, u, y = identified
    model.reset()
    fit = model.apply(u)
    lin = gain * u
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))  # noqa: E731
    assert rms(fit - y) < 0.15e-6                   # measured about 80 nm on a 23 um range
    assert rms(fit - y) < 0.3 * rms(lin - y)        # the hysteresis model explains what the line cannot
    assert model.initial_loading_slopes().min() > 0  # invertible


def test_inverse_pi_feedforward_halves_the_error_of_linear_voltage_drive(twin, identified):
    """5 Hz triangle 0..10 um; error over the last two cycles.

    Two metrics, both reported: ``fit="affine"`` (gain and offset calibrated away, the
    non-linearity left) is the primary one; ``fit="none"`` after removing the mean
    offset of the error (creep between identification and use moves the operating point).
    """
    model, gain, _, _ = identified
    model.reset()
    xref = signals.triangle(0.6, TS, 5.0, 5e-6, offset=5e-6, phase=-math.pi / 2)
    steady = slice(int(0.2 / TS), None)
    inv = ph.simulate(twin, InversePIDrive(model), xref, reference_kind="displacement", ts=TS)
    lin = ph.simulate(twin, VoltageDrive(), xref / gain, ts=TS)
    xr = xref[steady]
    err = {}
    for name, res in (("inverse_pi", inv), ("linear", lin)):
        x = res["x_sensor"][steady]
        err[name] = (metrics.max_abs_error_pct(xr, x, fit="affine"),
                     metrics.max_abs_error_pct(xr, x - np.mean(x - xr), fit="none"))
        assert not kinds(res) - {"near_rail"}
    assert err["inverse_pi"][0] * 2 <= err["linear"][0]   # measured about 1.0 % against 5.1 %
    assert err["inverse_pi"][1] * 2 <= err["linear"][1]   # measured about 1.2 % against 17 %
    assert err["inverse_pi"][0] < 2.0
    # the command is the inverse model's voltage: hysteretic, not a scaled copy of the reference
    v = inv["drive_aux"][steady]
    c = np.polyfit(xr, v, 1)
    assert np.max(np.abs(np.polyval(c, xr) - v)) > 0.5  # [V]


# ----------------------------------------------------------------------------- Comstock against a plain charge amp

def test_comstock_drifts_much_less_than_a_charge_amplifier_without_dc_path(twin):
    cs, ib, period = 30e-6, 1e-8, 0.5   # 30 uF sensing capacitor, 10 nA op-amp bias current
    ref = np.zeros(int(3.0 / TS))       # V_ref = 0: any delivered charge is drift
    plain = ph.simulate(twin, ChargeAmplifier(cs, i_bias=ib), ref, ts=TS)
    reset = ph.simulate(twin, Comstock(cs, period=period, t_init=0.02, i_bias=ib), ref, ts=TS)
    q_plain, q_reset = plain["q_delivered"], reset["q_delivered"]
    t = np.arange(ref.size) * TS
    # plain: the bias current integrates without bound, q = -i_bias t
    assert q_plain == pytest.approx(-ib * t, rel=1e-6, abs=1e-15)
    # Comstock: reset every period, the drift never exceeds i_bias * period
    assert np.abs(q_reset).max() <= 1.01 * ib * period
    last = t >= 2.0
    assert np.abs(q_plain[-1]) > 5 * np.abs(q_reset[last]).max()
    # and so does the displacement
    assert np.abs(plain["x"][-1]) > 5 * np.abs(reset["x"][last]).max()
    assert not kinds(plain) and not kinds(reset)


# ----------------------------------------------------------------------------- capacitor insertion (ch2 eqs 2.11-2.13)

@pytest.fixture(scope="module")
def voltage_10hz(twin):
    vref = signals.sine(0.3, TS, 10.0, 10.0, offset=10.0, phase=-math.pi / 2)  # 0..20 V at 10 Hz
    return vref, ph.simulate(twin, VoltageDrive(), vref, ts=TS)


@pytest.mark.parametrize("c_series", [1e-6, 3.4e-6, 10e-6])
def test_capacitor_insertion_reduces_hysteresis_by_eq_2_13(twin, voltage_10hz, c_series):
    vref, volt = voltage_10hz
    cp = twin.value("actuator.capacitance")
    a = c_series / (c_series + cp)         # ch2 eq 2.13
    steady = slice(int(0.1 / TS), None)
    # the amplifier needs (C_s + C_p) / C_s times the voltage for the same displacement
    ci = ph.simulate(twin, CapacitorInsertion(c_series), vref / a, ts=TS)
    assert not kinds(ci) - {"near_rail"}
    h_v = metrics.max_hysteresis_pct(vref[steady], volt["x_sensor"][steady])
    h_c = metrics.max_hysteresis_pct(vref[steady], ci["x_sensor"][steady])
    assert h_v > 5.0
    # measured h_c / h_v: 0.32 (a = 0.23), 0.54 (0.50), 0.76 (0.75): roughly a, never much below it
    assert 0.9 * a <= h_c / h_v <= 1.45 * a
    x_v = np.ptp(volt["x_sensor"][steady])
    x_c = np.ptp(ci["x_sensor"][steady])
    assert x_c == pytest.approx(x_v, rel=0.1)      # measured 0.92-0.97
    assert np.ptp(ci["v_amp"][steady]) == pytest.approx(np.ptp(volt["v_amp"][steady]) / a, rel=1e-3)
    # the series capacitor divides the amplifier voltage: the piezo sees about the voltage-drive voltage
    # (measured 7 % less at 1 uF: the hysteretic piezo takes more charge than its small-signal 3.4 uF)
    assert np.ptp(ci["v_piezo"][steady]) == pytest.approx(np.ptp(volt["v_piezo"][steady]), rel=0.1)


def test_capacitor_insertion_with_the_same_voltage_divides_it(twin, voltage_10hz):
    vref, volt = voltage_10hz
    cp = twin.value("actuator.capacitance")
    steady = slice(int(0.1 / TS), None)
    ratios = []
    for c_series in (1e-6, 3.4e-6, 10e-6):
        a = c_series / (c_series + cp)
        ci = ph.simulate(twin, CapacitorInsertion(c_series), vref, ts=TS)
        r_v = np.ptp(ci["v_piezo"][steady]) / np.ptp(volt["v_piezo"][steady])
        r_x = np.ptp(ci["x_sensor"][steady]) / np.ptp(volt["x_sensor"][steady])
        assert r_v == pytest.approx(a, rel=0.05)   # capacitive divider C_s / (C_s + C_p)
        assert r_x == pytest.approx(a, rel=0.15)
        ratios.append(r_x)
    assert ratios == sorted(ratios)
    # the displacement reference is converted with the same ratio
    x = 3e-6 * np.ones(10)
    ci = ph.simulate(twin, CapacitorInsertion(1e-6), x, reference_kind="displacement", ts=TS)
    assert ci["native_reference"] == pytest.approx(x * twin.volts_per_metre * (1e-6 + cp) / 1e-6, rel=1e-12)
