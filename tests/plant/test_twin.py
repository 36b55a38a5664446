"""Tests of the digital twin (plant/twin.py) run through the compiled engine.

Independent expectations: the RC charging law, the capacitor-insertion ratio of
ch2 eq 2.13, the DC-feedback charge amplifier of ch2 eqs 2.16-2.18 (derived here
for the full circuit), rate independence of the quasi-static hysteresis, the
leakage decay of a held charge (time constant R_L C and an exact discrete-time
eigenvalue derived here), the tube's quadrant geometry and datasheet gain, the
sensor's second-order low-pass (scipy), the mechanism switches, and the datasheet calibrations
(virgin stroke, axial stroke, resonances), the creep steady state, the ADC clip level behind the
input divider, the averaging window of the current limit and the theta weight's damping bound.
"""
import numpy as np
import pytest
import scipy.signal as sps

from piezohybrid import PlantConfig, Twin, metrics, signals, simulate
from piezohybrid.analysis import baselines
from piezohybrid.drive import DCA, CapacitorInsertion, ChargeAmplifier, VoltageDrive
from piezohybrid.errors import PiezoValueError
from piezohybrid.plant.twin import MECHANISMS, hysteresis_theta

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"


def approx(value, rel=1e-12, abs=0.0):
    """pytest.approx without its default 1e-12 absolute tolerance (SI charges and lengths are tiny)."""
    return pytest.approx(value, rel=rel, abs=abs)


def only(*names):
    """Mechanism flags with only ``names`` switched on."""
    return {m: (m in names) for m in MECHANISMS}


# --------------------------------------------------------------------------- mechanisms and derived values

def test_unknown_mechanism_is_an_error_naming_it():
    with pytest.raises(PiezoValueError, match="hysteris"):
        Twin(STACK, mechanisms={"hysteris": False})
    with pytest.raises(PiezoValueError, match="mechanism"):
        Twin(STACK).with_mechanisms(bogus=True)


def test_with_mechanisms_and_overrides_return_copies_and_keep_each_other():
    base = Twin(STACK, overrides={"sensing.sensing_resistor": 100.0})
    off = base.with_mechanisms(hysteresis=False)
    assert base.mechanisms["hysteresis"] and not off.mechanisms["hysteresis"]
    assert off.value("sensing.sensing_resistor") == 100.0
    again = off.with_overrides({"amplifier.output_resistance": 0.0})
    assert not again.mechanisms["hysteresis"]
    assert again.value("amplifier.output_resistance") == 0.0
    assert off.value("amplifier.output_resistance") == base.value("amplifier.output_resistance")


def test_ideal_capacitor_compiles_to_a_plain_rc():
    twin = Twin(STACK).ideal_capacitor()
    assert not any(twin.mechanisms.values())
    d = twin.derived()
    assert d["c_p"] == d["c_core"] == d["c_free"] == twin.value("actuator.capacitance")
    cp = twin.compile(1e-4)
    assert cp.hk.shape[1] == 0 and np.all(cp.shfrac == 0.0)
    names = cp.network.state_names
    assert names == ["q[0]", "q_int[0]", "x[0]", "xd[0]"]      # no creep branch, static amplifier
    lam = np.linalg.eigvals(cp.network.A)
    r = d["r_series"]
    assert np.min(lam.real) == approx(-1.0 / (r * d["c_free"]), rel=1e-9)


def test_stack_derived_values_are_consistent():
    twin = Twin(STACK)
    d = twin.derived()
    a = twin.preset.values["actuator"]
    # elastic slip elements in series with the core: 1/C = 1/C_core + elastance
    assert 1.0 / (1.0 / d["c_core"] + d["elastance_hysteresis"]) == approx(a["capacitance"], rel=1e-12)
    assert d["c_p"] + d["t_p"] ** 2 / d["stiffness"] == approx(d["c_core"], rel=1e-12)
    assert np.sqrt(d["stiffness"] / d["mass"]) / (2 * np.pi) == approx(a["resonance"], rel=1e-12)
    s = twin.preset.values["sensing"]
    rin = s["protection_resistor"] + s["adc_input_resistance"]
    assert d["r_total"] == approx(1.0 / (1.0 / s["sensing_resistor"] + 1.0 / rin), rel=1e-12)   # ch5 eq 4


# --------------------------------------------------------------------------- RC charging (ideal capacitor)

@pytest.mark.parametrize("ts", [1e-5, 1e-4])
def test_voltage_step_charges_the_ideal_capacitor_as_rc(ts):
    twin = Twin(STACK).ideal_capacitor()
    d = twin.derived()
    r, c, v = d["r_series"], d["c_free"], 7.0
    res = simulate(twin, VoltageDrive(), np.full(400, v), ts=ts, seed=None)
    assert not res.events
    t = res.time
    q = c * v * (1.0 - np.exp(-t / (r * c)))
    n = slice(1, None)
    np.testing.assert_allclose(res["q_core"][n], q[n], rtol=1e-9, atol=0)
    np.testing.assert_allclose(res["q_delivered"][n], q[n], rtol=1e-9, atol=0)
    # the recorded current is the one at t_n, just before the update (zero at n = 0)
    i0 = v / r     # the current is a difference (V - q/C)/R: compare to 1e-12 of its initial value
    np.testing.assert_allclose(res["current"][n], i0 * np.exp(-t[n] / (r * c)), rtol=1e-9, atol=1e-12 * i0)
    np.testing.assert_allclose(res["v_piezo"][n], q[n] / c, rtol=1e-9, atol=0)
    assert res["current"][0] == 0.0


# --------------------------------------------------------------------------- capacitor insertion (ch2 eq 2.13)

@pytest.mark.parametrize("c_series", [1e-6, 10e-6])
def test_capacitor_insertion_charge_is_the_series_combination(c_series):
    twin = Twin(STACK).ideal_capacitor()
    cp = twin.derived()["c_free"]
    v = 20.0
    res = simulate(twin, CapacitorInsertion(c_series), np.full(2000, v), ts=1e-4, seed=None)
    ratio = baselines.capacitor_insertion_ratio(c_series, cp)
    assert res["q_core"][-1] == approx(c_series * cp / (c_series + cp) * v, rel=1e-9)
    assert res["q_core"][-1] == approx(cp * ratio * v, rel=1e-9)
    assert res["v_piezo"][-1] == approx(ratio * v, rel=1e-9)


# --------------------------------------------------------------------------- charge amplifier with DC path (ch2 eqs 2.16-2.18)

CS = 10e-6
F_CORNER = 1.0


def _charge_amp_response(twin, drive, f, ts=1e-4):
    n = int((2.0 + 4.0 / f) / ts)
    ref = signals.sine(n * ts, ts, f, 0.5)
    res = simulate(twin, drive, ref, ts=ts, seed=None)
    assert not res.events
    s = slice(int(2.0 / ts), None)       # drop the start-up transient (tau = 0.16 s)
    return ref[s], res["q_core"][s], res["v_piezo"][s]


@pytest.mark.parametrize("f", [0.25, 0.5, 1.0, 2.0, 4.0])
def test_charge_amplifier_with_r1_is_the_eq_2_16_high_pass(f):
    """Only R1 across the piezo: q/V_ref = C_s s / (s + 1/(R1 C_p)), one sample late (backward difference)."""
    twin = Twin(STACK).ideal_capacitor()
    cp = twin.derived()["c_free"]
    r1 = 1.0 / (2 * np.pi * F_CORNER * cp)
    ts = 1e-4
    ref, q, _ = _charge_amp_response(twin, ChargeAmplifier(CS, r1=r1), f, ts)
    s = 2j * np.pi * f
    h = complex(baselines.dc_feedback_charge_amplifier(CS, cp, r1)(s)) * np.exp(-s * ts)
    assert metrics.gain_ratio(ref, q, f, ts) == approx(abs(h), rel=1e-4)
    assert metrics.phase_lag_deg(ref, q, f, ts) == pytest.approx(-np.degrees(np.angle(h)), abs=0.01)
    if f == F_CORNER:
        assert metrics.gain_ratio(ref, q, f, ts) == approx(CS / np.sqrt(2), rel=1e-3)   # the -3 dB corner


@pytest.mark.parametrize("f", [0.25, 1.0, 4.0])
def test_matched_dc_feedback_charge_amplifier(f):
    """R1 C_p = R2 C_s: the full circuit gives q/V_ref = C_s (s + 1/(R2 C_s)) / (s + 1/(R1 C_p)) = C_s,
    the sum of the eq 2.16 high-pass (charge through C_s) and its complementary low-pass (through R2).
    """
    twin = Twin(STACK).ideal_capacitor()
    cp = twin.derived()["c_free"]
    r1 = 1.0 / (2 * np.pi * F_CORNER * cp)
    r2 = r1 * cp / CS
    ts = 1e-4
    ref, q_both, _ = _charge_amp_response(twin, ChargeAmplifier(CS, r2=r2, r1=r1), f, ts)
    _, q_cap, _ = _charge_amp_response(twin, ChargeAmplifier(CS, r1=r1), f, ts)
    s = 2j * np.pi * f
    wc = baselines.dc_feedback_corner(cp, r1)
    low = (1.0 / r2) / (s + wc)
    # the discrete drive: C_s dV/dt by backward difference (one sample late), V/R2 held (half a sample)
    h = (CS * s * np.exp(-s * ts) + np.exp(-s * ts / 2) / r2) / (s + wc)
    assert metrics.gain_ratio(ref, q_both, f, ts) == approx(CS, rel=1e-3)                 # flat C_s
    assert metrics.gain_ratio(ref, q_both, f, ts) == approx(abs(h), rel=1e-4)
    assert metrics.phase_lag_deg(ref, q_both, f, ts) == pytest.approx(-np.degrees(np.angle(h)), abs=0.01)
    assert metrics.gain_ratio(ref, q_both - q_cap, f, ts) == approx(abs(low), rel=1e-4)
    hp = complex(baselines.dc_feedback_charge_amplifier(CS, cp, r1)(s))
    assert abs(hp) + 1e-12 < CS and abs(hp + low) == approx(CS, rel=1e-12)   # the two paths add to C_s


def test_dc_feedback_charge_amplifier_is_a_voltage_amplifier_at_dc():
    """Well below the corner V_p = (R1/R2) V_ref (ch2 eq 2.18)."""
    twin = Twin(STACK).ideal_capacitor()
    cp = twin.derived()["c_free"]
    r1 = 1.0 / (2 * np.pi * F_CORNER * cp)
    r2 = r1 * cp / CS
    ref = np.ones(20000)
    ref[0] = 0.0
    res = simulate(twin, ChargeAmplifier(CS, r2=r2, r1=r1), ref, ts=1e-4, seed=None)
    assert res["v_piezo"][-1] == approx(baselines.dc_feedback_low_frequency_gain(r1, r2), rel=1e-6)


def test_current_source_drive_keeps_the_hysteresis_voltage_with_negligible_leakage():
    """Sanity check of the terminal voltage under a current source: with R_L = 1e15 Ohm the
    Maxwell-slip voltage appears in v_piezo, so v-vs-q is a loop."""
    twin = Twin(STACK, overrides={"actuator.leakage_resistance": 1e15}).with_mechanisms(
        creep=False, strain_hysteresis=False, noise=False, quantization=False)
    ref = signals.triangle(2.0, 1e-4, 1.0, 4.0, offset=4.0, phase=-np.pi / 2)
    res = simulate(twin, ChargeAmplifier(10e-6), ref, ts=1e-4, seed=None)
    assert metrics.max_hysteresis_pct(res["q_core"], res["v_piezo"]) > 3.0


def test_current_source_drive_keeps_the_hysteresis_voltage_without_leakage():
    """Without any leakage path the charge no longer depends on v_h, but the terminal voltage must
    still include it: the result must equal the R_L = 1e15 Ohm case."""
    ref = signals.triangle(2.0, 1e-4, 1.0, 4.0, offset=4.0, phase=-np.pi / 2)
    out = []
    for ov, mech in (({"actuator.leakage_resistance": 1e15}, {}), ({}, {"leakage": False})):
        twin = Twin(STACK, overrides=ov).with_mechanisms(creep=False, strain_hysteresis=False, noise=False,
                                                        quantization=False, **mech)
        out.append(simulate(twin, ChargeAmplifier(10e-6), ref, ts=1e-4, seed=None)["v_piezo"])
    np.testing.assert_allclose(out[1], out[0], rtol=0, atol=1e-6 * np.ptp(out[0]))


# --------------------------------------------------------------------------- rate independence

def _loop_discrepancy(twin, ts=1e-4):
    """Max |x_0.5Hz(v) - x_1Hz(v)| on the same v samples, as a fraction of the range of x."""
    xs = {}
    for f in (0.5, 1.0):
        ref = signals.triangle(2.0 / f, ts, f, 45.0, offset=45.0, phase=-np.pi / 2)
        res = simulate(twin, VoltageDrive(), ref, ts=ts, seed=None)
        assert not res.events
        xs[f] = (ref, res["x"])
    (r05, x05), (r1, x1) = xs[0.5], xs[1.0]
    np.testing.assert_allclose(r05[::2], r1, rtol=0, atol=1e-12)
    return float(np.max(np.abs(x05[::2] - x1)) / np.ptp(x1)), x1, r1


def test_quasi_static_hysteresis_is_rate_independent():
    quiet = dict(creep=False, leakage=False, amplifier_dynamics=False, noise=False, quantization=False)
    twin = Twin(STACK).with_mechanisms(**quiet)
    gap, x, v = _loop_discrepancy(twin)
    assert gap < 0.005
    assert metrics.max_hysteresis_pct(v, x) > 5.0            # there is a loop to compare
    # creep is rate dependent: switching it on must widen the gap (the check can fail)
    gap_creep, _, _ = _loop_discrepancy(twin.with_mechanisms(creep=True))
    assert gap_creep > 3 * gap


@pytest.mark.parametrize("ts", [1e-5, 1e-3])  # theta = 1/2 (trapezoidal) and a stiff step (theta > 1/2)
def test_voltage_ramp_from_rest_settles_on_the_virgin_curve_of_the_slip_elements(ts):
    """Static equilibrium after a monotonic ramp from the virgin state to V, then a hold.

    No current flows, so V = v_h + v_p; the mechanics is at rest, k x = T v_p, so the core
    charge q = C_p v_p + T x = (C_p + T^2/k) v_p. The sliders never reversed, so
    v_h = H(q) = sum_i clip(k_i q, -f_i, f_i). The root of q = C_core (V - H(q)) is found
    here by bisection (brentq), and x = T (V - H(q)) / k.
    """
    from scipy.optimize import brentq
    quiet = dict(creep=False, leakage=False, amplifier_dynamics=False, noise=False, quantization=False,
                 strain_hysteresis=False)
    twin = Twin(STACK).with_mechanisms(**quiet)
    d = twin.derived()
    cp = twin.compile(ts)
    k, f = cp.hk[0], cp.hf[0]
    assert k.size > 1
    v = 60.0
    ramp = v * np.arange(1, int(round(0.02 / ts)) + 1) * ts / 0.02
    ref = np.concatenate((ramp, np.full(int(round(0.01 / ts)), v)))
    res = simulate(twin, VoltageDrive(), ref, ts=ts, seed=None)
    assert not res.events
    c_core = d["c_p"] + d["t_p"] ** 2 / d["stiffness"]

    def hyst(q):
        return float(np.sum(np.clip(k * q, -f, f)))

    q = brentq(lambda q: q - c_core * (v - hyst(q)), 0.0, c_core * v, xtol=1e-20, rtol=1e-15)
    assert hyst(q) > 0.2 * v                              # the slip voltage is a large part of V here
    assert res["q_core"][-1] == approx(q, rel=1e-9)
    assert res["v_piezo"][-1] == approx(v, rel=1e-9)
    assert res["x"][-1] == approx(d["t_p"] * (v - hyst(q)) / d["stiffness"], rel=1e-9)


def test_dac_rounds_the_command_to_the_nearest_lsb():
    """The DAC holds the multiple of its LSB 2 range / 2^bits nearest to the command ref / G."""
    twin = Twin(STACK)
    lsb = 2 * twin.value("dac.range") / 2 ** twin.value("dac.bits")
    gain = twin.value("amplifier.gain")
    codes = np.array([3.3, 3.7, -3.3, -3.7, 100.45, -100.55, 0.2, -0.2, 7.0])
    res = simulate(twin, VoltageDrive(), codes * lsb * gain, ts=1e-4, seed=None)
    np.testing.assert_array_equal(res["dac"] / lsb, [3, 4, -3, -4, 100, -101, 0, 0, 7])


# --------------------------------------------------------------------------- leakage (ch2 eq 2.10)

def _held_charge_decay(twin, drive, ts, duration, q0=20e-6):
    t = signals.time_vector(duration, ts)
    qd = np.where(t < 0.1, q0 * t / 0.1, q0)
    res = simulate(twin, drive, qd, ts=ts, seed=None)
    assert not res.events
    m = t > 0.3
    slope = np.polyfit(t[m], np.log(res["q_core"][m]), 1)[0]
    return -1.0 / slope


def _dca_leak_tau(r, c, rl, ts, k):
    """Exact slow time constant of the DCA (before-update timing) holding charge on C || R_L behind R.

    Per sample: m_n = m_(n-1) + Ts i(t_n-), i(t_n-) = (V_(n-1) - q_n/C)/R, V_n = -k m_n (q_d constant
    removed), and q_(n+1) = alpha q_n + gamma V_n, the exact ZOH of dq/dt = V/R - q/(R_p C), 1/R_p = 1/R + 1/R_L.
    """
    rp = 1.0 / (1.0 / r + 1.0 / rl)
    al = np.exp(-ts / (rp * c))
    ga = (1.0 - al) * rp * c / r
    M = np.array([[al + ga * k * ts / (r * c), -ga * k * (1.0 - ts * k / r)],
                  [-ts / (r * c), 1.0 - ts * k / r]])
    lam = np.linalg.eigvals(M)
    lam = lam[np.argmax(np.abs(lam))].real
    return -ts / np.log(lam)


def test_dca_held_charge_decays_with_r_leak_c():
    rl = 5e6
    twin = Twin(STACK, overrides={"actuator.leakage_resistance": rl}).with_mechanisms(**only("leakage"))
    c = twin.derived()["c_free"]
    tau = _held_charge_decay(twin, DCA(), twin.sample_time, 1.5)
    assert tau == approx(rl * c, rel=0.05)


@pytest.mark.parametrize("rs", [55.0, 1000.0])
def test_dca_held_charge_decay_matches_the_exact_discrete_loop(rs):
    """At 10 kHz and Rs = 55 Ohm the DCA's finite loop gain slows the decay well beyond R_L C (~1.37x)."""
    rl, ts = 5e6, 1e-4
    twin = Twin(STACK, overrides={"actuator.leakage_resistance": rl, "sensing.sensing_resistor": rs}
                ).with_mechanisms(**only("leakage"))
    d = twin.derived()
    drive = DCA()
    tau = _held_charge_decay(twin, drive, ts, 2.0)
    assert tau == approx(_dca_leak_tau(d["r_series"], d["c_free"], rl, ts, drive.gain(twin, ts)), rel=1e-6)


# --------------------------------------------------------------------------- tube

def _tube_voltage_run(twin, f=1.0, amp=60.0, seed=None):
    ts = twin.sample_time
    v = signals.sine(3.0, ts, f, amp)
    res = simulate(twin, VoltageDrive(), v, seed=seed)
    s = slice(v.size // 3, None)
    return v[s], res, s, ts


def test_tube_antisymmetric_drive_deflects_x_only():
    twin = Twin(TUBE)
    v, res, s, ts = _tube_voltage_run(twin)
    x, y, z = res["x"][s], res["y"][s], res["z"][s]
    assert np.ptp(x) > 5e-6
    assert np.max(np.abs(y)) < 1e-9 * np.ptp(x)
    assert np.max(np.abs(z)) < 1e-6 * np.ptp(x)
    _, noisy, _, _ = _tube_voltage_run(twin, seed=3)    # independent amplifier noise per quadrant
    assert np.max(np.abs(noisy["y"])) < 1e-3 * np.ptp(noisy["x"])
    assert np.max(np.abs(noisy["z"])) < 1e-3 * np.ptp(noisy["x"])


def test_tube_quasi_static_gain_is_the_datasheet_value():
    """0.05 um per volt of (V+ - V-) (10 um at 200 V); x+ gets +v, x- gets -v."""
    twin = Twin(TUBE).with_mechanisms(hysteresis=False, creep=False, strain_hysteresis=False)
    v, res, s, ts = _tube_voltage_run(twin)
    g = metrics.gain_ratio(2 * v, res["x"][s], 1.0, ts)
    assert g == approx(0.05e-6, rel=0.01)


def test_full_tube_quasi_static_gain_is_near_the_datasheet_value():
    v, res, s, ts = _tube_voltage_run(Twin(TUBE))
    assert metrics.gain_ratio(2 * v, res["x"][s], 1.0, ts) == approx(0.05e-6, rel=0.10)


def _dca_dc_gain(r, c, ts, k):
    """Steady-state true charge / desired charge of the DCA (before-update timing) on an RC (derived here).

    With a = exp(-Ts/(R C)) and beta = R C (1 - a)/Ts the true charge is beta/a times the measured one,
    and at rest V = q/C = k (q_d - q_m): q/q_d = beta k C / (a k C + beta).
    """
    a = np.exp(-ts / (r * c))
    beta = r * c * (1.0 - a) / ts
    return beta * k * c / (a * k * c + beta)


def test_tube_dca_displacement_follows_charge_per_metre():
    """Static amplifier, so that the in-sample current is the RC exponential the closed form assumes."""
    twin = Twin(TUBE).with_mechanisms(hysteresis=False, creep=False, strain_hysteresis=False, noise=False,
                                      quantization=False, offset=False, amplifier_dynamics=False)
    ts = twin.sample_time
    xr = signals.sine(3.0, ts, 1.0, 3e-6)
    drive = DCA()
    res = simulate(twin, drive, xr, reference_kind="displacement", seed=None)
    assert not res.events
    s = slice(xr.size // 3, None)
    x = res["x"][s]
    # x follows the x+ core charge through charge_per_metre ...
    assert metrics.gain_ratio(res["q_core"][s], x, 1.0, ts) == approx(1.0 / twin.charge_per_metre, rel=0.005)
    # ... and the reference through the DCA's DC gain
    d = twin.derived()
    dc = _dca_dc_gain(d["r_series"], d["c_free"], ts, drive.gain(twin, ts))
    assert metrics.gain_ratio(res["native_reference"][s], res["q_core"][s], 1.0, ts) == approx(dc, rel=0.002)
    assert drive.dc_gain(twin, ts) == approx(dc, rel=1e-12)
    # the displacement reference is divided by that DC gain, so the deflection is the one asked for
    assert metrics.gain_ratio(xr[s], x, 1.0, ts) == approx(1.0, rel=0.005)
    assert np.max(np.abs(res["y"])) < 1e-9 * np.ptp(x)


def test_tube_dca_gives_the_requested_deflection():
    twin = Twin(TUBE).with_mechanisms(hysteresis=False, creep=False, strain_hysteresis=False, noise=False)
    ts = twin.sample_time
    xr = signals.sine(3.0, ts, 1.0, 3e-6)
    res = simulate(twin, DCA(), xr, reference_kind="displacement", seed=None)
    s = slice(xr.size // 3, None)
    assert metrics.gain_ratio(xr[s], res["x"][s], 1.0, ts) == approx(1.0, rel=0.10)


# --------------------------------------------------------------------------- displacement sensor

def test_sensor_is_the_second_order_low_pass_of_the_preset():
    twin = Twin(STACK).with_mechanisms(noise=False, quantization=False)
    ts = 1e-4
    v = signals.sine(0.05, ts, 500.0, 30.0, offset=40.0)
    res = simulate(twin, VoltageDrive(), v, ts=ts, seed=None)
    w = 2 * np.pi * twin.value("sensor.bandwidth")
    A = np.array([[0.0, 1.0], [-w * w, -2 * np.sqrt(0.5) * w]])
    B = np.array([[0.0], [w * w]])
    ad, bd, cd, dd, _ = sps.cont2discrete((A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1))), ts, method="zoh")
    _, y, _ = sps.dlsim((ad, bd, cd, dd, ts), res["x"])
    np.testing.assert_allclose(res["x_sensor"], y[:, 0], rtol=0, atol=1e-9 * np.ptp(res["x"]))
    # and it does lag the true displacement (a test that could fail)
    assert np.max(np.abs(res["x_sensor"] - res["x"])) > 1e-3 * np.ptp(res["x"])


def test_sensor_dynamics_off_is_a_one_sample_delay():
    twin = Twin(STACK).with_mechanisms(noise=False, quantization=False, sensor_dynamics=False)
    v = signals.sine(0.02, 1e-4, 500.0, 30.0, offset=40.0)
    res = simulate(twin, VoltageDrive(), v, ts=1e-4, seed=None)
    np.testing.assert_array_equal(res["x_sensor"][1:], res["x"][:-1])


# --------------------------------------------------------------------------- configuration errors

def test_plant_config_with_unknown_source_or_timing_is_rejected_at_compile():
    twin = Twin(STACK)
    with pytest.raises(PiezoValueError, match="source"):
        twin.compile(1e-4, PlantConfig(source="charge"))
    with pytest.raises(PiezoValueError, match="adc_timing"):
        twin.compile(1e-4, PlantConfig(adc_timing="later"))


# --------------------------------------------------------------------------- calibrations and closed forms

@pytest.mark.parametrize("topology", ["low_side", "high_side"])
def test_adc_clip_level_in_sensed_volts_includes_the_input_divider(topology):
    """The ADC sees V_s R_in/(R_p + R_in) (low side) or V_s (high side), times the channel gain, clipped at
    its range; the reading is referred back to V_s, so it saturates at range (R_p + R_in)/(R_in g)."""
    ov = {"sensing.topology": topology, "sensing.channel_gain": 2.0, "sensing.protection_resistor": 100e3}
    twin = Twin(STACK, overrides=ov).ideal_capacitor()
    s = twin.preset.values["sensing"]
    adc_range = twin.value("adc.range")
    div = s["adc_input_resistance"] / (s["protection_resistor"] + s["adc_input_resistance"])
    if topology == "high_side":
        div = 1.0
    res = simulate(twin, VoltageDrive(), np.full(50, 40.0), ts=1e-4, seed=None)
    clip = next(e for e in res.events if e.kind == "adc_clip")
    assert np.max(res["vs"]) > 1.5 * adc_range / (div * 2.0)           # the true V_s is well beyond the clip level
    assert np.max(res["vs_meas"]) == approx(adc_range / (div * 2.0), rel=1e-12)
    assert clip.count >= 1


def test_parallel_resistor_of_a_charge_amplifier_adds_to_the_leakage():
    """R1 across the piezo and R_L in parallel: at DC V_p = (R1 || R_L) / R2 V_ref (ch2 eq 2.18 with the leak)."""
    cp = Twin(STACK).ideal_capacitor().derived()["c_free"]
    r1 = 1.0 / (2 * np.pi * 1.0 * cp)
    cs = 10e-6
    r2 = r1 * cp / cs
    twin = Twin(STACK, overrides={"actuator.leakage_resistance": r1}).with_mechanisms(**only("leakage"))
    ref = np.ones(20000)
    ref[0] = 0.0
    res = simulate(twin, ChargeAmplifier(cs, r2=r2, r1=r1), ref, ts=1e-4, seed=None)
    assert res["v_piezo"][-1] == approx(0.5 * r1 / r2, rel=1e-6)


def test_creep_branches_are_fractions_of_the_clamped_capacitance_at_steady_state():
    """Held voltage V (coupling and creep only, fast creep): every branch charges to C_k v_p with
    C_k = f_k C_p, so q = V (C_p (1 + sum f) + T_p^2/k (1 + sum eta f)) and x = T_p V (1 + sum eta f)/k."""
    twin = Twin(STACK, overrides={"actuator.creep_time_constant": [1e-3, 2e-3]}).with_mechanisms(
        **only("creep", "coupling"))
    d = twin.derived()
    a = twin.preset.values["actuator"]
    f = np.array(a["creep_capacitance_fraction"])
    eta = np.array(a["creep_strain_efficiency"])
    v = 20.0
    res = simulate(twin, VoltageDrive(), np.full(4000, v), ts=1e-4, seed=None)
    cp, tp, k = d["c_p"], d["t_p"], d["stiffness"]
    assert d["c_free"] - cp > 0.05 * cp               # the coupling makes C_p differ from C
    q = v * (cp * (1 + f.sum()) + tp ** 2 / k * (1 + (eta * f).sum()))
    assert res["q_core"][-1] == approx(q, rel=1e-6)
    assert res["x"][-1] == approx(tp * v * (1 + (eta * f).sum()) / k, rel=1e-6)


@pytest.mark.parametrize("preset", [STACK, TUBE])
def test_mode_resonances_and_damping_are_the_datasheet_values(preset):
    twin = Twin(preset)
    a = twin.preset.values["actuator"]
    _, modes, _, names = twin.electrode_specs(PlantConfig())
    want = {"x": a.get("resonance", a.get("bending_resonance")), "y": a.get("bending_resonance"),
            "z": a.get("axial_resonance")}
    for mode, name in zip(modes, names):
        assert np.sqrt(mode.stiffness / mode.mass) / (2 * np.pi) == approx(want[name], rel=1e-12)
        assert mode.damping / (2 * np.sqrt(mode.stiffness * mode.mass)) == approx(a["damping_ratio"], rel=1e-12)


def _static_displacement(cp, u_cmd):
    """DC displacement of every mode for a held amplifier input per electrode (A x + B u = 0)."""
    net = cp.network
    u = np.zeros(net.B.shape[1])
    u[net.input_cmd] = u_cmd
    xs = np.linalg.lstsq(net.A, -net.B @ u, rcond=None)[0]
    return np.array([net.C[net.output_row[("x", j)]] @ xs + net.D[net.output_row[("x", j)]] @ u
                     for j in range(len(cp.mode_names))])


def test_tube_uniform_voltage_on_all_quadrants_gives_the_datasheet_axial_stroke():
    twin = Twin(TUBE).with_mechanisms(hysteresis=False, creep=False, strain_hysteresis=False, leakage=False)
    a = twin.preset.values["actuator"]
    g = twin.value("amplifier.gain")
    cp = twin.compile(1e-4)
    v = 10.0
    x, y, z = _static_displacement(cp, np.full(4, v / g))
    assert abs(z) == approx(a["axial_stroke_at_rated_voltage"] / a["rated_voltage"] * v, rel=1e-5)
    assert abs(x) < 1e-5 * abs(z) and abs(y) < 1e-5 * abs(z)
    x, y, z = _static_displacement(cp, np.array([v, -v, 0.0, 0.0]) / g)
    assert x == approx(a["xy_deflection_at_rated_voltage"] / a["rated_voltage"] * 2 * v, rel=1e-5)


def test_stack_virgin_stroke_at_rated_voltage_is_the_datasheet_value():
    """The calibration of k: the quasi-static virgin curve reaches the datasheet stroke at rated voltage."""
    reach = {"dac.range": 20.0, "amplifier.input_high": 20.0, "amplifier.rail_high": 200.0}   # 150 V is above the rig's
    twin = Twin(STACK, overrides=reach).with_mechanisms(creep=False, strain_hysteresis=False, leakage=False,
                                                        amplifier_dynamics=False, noise=False, quantization=False,
                                                        offset=False)
    a = twin.preset.values["actuator"]
    ts = 1e-4
    vr = a["rated_voltage"]
    t = signals.time_vector(0.3, ts)
    v = np.minimum(t / 0.2, 1.0) * vr
    res = simulate(twin, VoltageDrive(), v, ts=ts, seed=None)
    assert not [e for e in res.events if e.kind != "near_rail"]
    assert res["x"][-1] == approx(a["stroke_at_rated_voltage"], rel=1e-4)


@pytest.mark.parametrize("substeps", [1, 4])
def test_average_current_window_is_in_seconds_whatever_the_substeps(substeps):
    """A constant current I above the average limit: the exponential average (window tau) passes the limit
    at t = -tau ln(1 - I_avg/I), whatever the plant's sub-steps."""
    tau, i_avg, i = 1e-3, 0.03, 0.05
    twin = Twin(STACK, overrides={"amplifier.current_average_window": tau, "amplifier.current_average_max": i_avg,
                                  "amplifier.current_peak_max": 0.1, "controller.substeps": substeps}
                ).ideal_capacitor()
    ts, cs = 1e-4, 10e-6
    ref = signals.time_vector(0.004, ts) * i / cs
    res = simulate(twin, ChargeAmplifier(cs), ref, ts=ts, seed=None)
    ev = next(e for e in res.events if e.kind == "current_average_limit")
    # the current flows from t = Ts (backward difference of the ramp); the limit acts from the next sample on
    t_cross = ts - tau * np.log(1 - i_avg / i)
    assert t_cross <= ev.time_first <= t_cross + ts * (1 + 1e-9)


@pytest.mark.parametrize("x", [1e-3, 0.05, 0.2, 1.0, 10.0, 1e3])
@pytest.mark.parametrize("damping", [0.05, 0.2])
def test_hysteresis_theta_is_the_smallest_weight_that_damps_the_parasitic_mode(x, damping):
    th = hysteresis_theta(x, 1.0, damping)
    assert 0.5 <= th <= 1.0
    mode = (1 - th) * x / (1 + th * x)
    assert mode <= damping * (1 + 1e-12)
    if th > 0.5:                                        # not smaller: the bound is met with equality
        assert mode == approx(damping, rel=1e-12)
    else:
        assert 0.5 * x / (1 + 0.5 * x) <= damping * (1 + 1e-12)
    assert hysteresis_theta(-x, 1.0, damping) == th
