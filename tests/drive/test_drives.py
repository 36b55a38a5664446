"""Tests of the drive step functions (drive/voltage, dca, charge_amp, pid, dispatch) and the drive classes (base).

Step functions are checked against hand-worked samples and closed forms (ch3
eqs 5 and 8 for the DCA, ch2 eqs 2.15-2.18 for the charge amplifier), against
their plain-Python form (``.py_func``) and against the integer dispatcher.
"""
import json
import math

import numpy as np
import pytest
from numba import njit

import piezohybrid as ph
from piezohybrid.drive import (DCA, CapacitorInsertion, ChargeAmplifier, Comstock, InversePIDrive, PIDDrive,
                               VoltageDrive, layout)
from piezohybrid.drive.charge_amp import (CA_S_Q, CO_S_MODE, CO_S_T, charge_amp_params, charge_amp_step,
                                          comstock_params, comstock_step)
from piezohybrid.drive.dca import dca_init_state, dca_params, dca_step
from piezohybrid.drive.registry import drive_step, drive_tag
from piezohybrid.drive.feedforward import inverse_pi_drive_step
from piezohybrid.drive.feedforward import inverse_pi_init_state, inverse_pi_params, inverse_pi_step
from piezohybrid.drive.layout import N_OUT, OUT_AUX, OUT_DAC, OUT_IINJ, OUT_VSENSE
from piezohybrid.drive.pid import S_D, S_I, pid_params, pid_step
from piezohybrid.drive.voltage import voltage_params, voltage_step
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.plant.hysteresis import PrandtlIshlinskii
from piezohybrid.plant.twin import PlantConfig

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"


def run(step, state, params, refs, vss=None, disps=None, ts=1e-4):
    """Call ``step`` over sample sequences; returns the (n, N_OUT) outputs and the per-sample states."""
    n = len(refs)
    vss = np.zeros(n) if vss is None else vss
    disps = np.zeros(n) if disps is None else disps
    outs = np.zeros((n, N_OUT))
    states = np.zeros((n, state.size))
    out = np.zeros(N_OUT)
    for k in range(n):
        step(state, params, float(refs[k]), float(vss[k]), float(disps[k]), k * ts, out)
        outs[k] = out
        states[k] = state
    return outs, states


def pi_model():
    r = np.array([0.0, 5.0, 12.0, 20.0, 30.0])  # [V]
    w = np.array([4e-8, 2e-8, 1.5e-8, 1e-8, 0.5e-8])  # [m/V]
    return PrandtlIshlinskii(r, w, 3e-8)


# ----------------------------------------------------------------------------- voltage drive

def test_voltage_step():
    p = voltage_params(10.0)
    assert p.tolist() == [10.0]
    outs, _ = run(voltage_step, np.zeros(1), p, [0.0, 25.0, -7.5], vss=[1.0, 2.0, 3.0], disps=[1e-6, 2e-6, 3e-6])
    assert outs[:, OUT_DAC].tolist() == [0.0, 2.5, -0.75]
    assert outs[:, OUT_AUX].tolist() == [0.0, 25.0, -7.5]
    assert not outs[:, OUT_IINJ].any() and not outs[:, OUT_VSENSE].any()


# ----------------------------------------------------------------------------- DCA (ch3 eqs 5 and 8)

def test_dca_step_hand_samples():
    # k = 1000 V/C, R_T = 50 Ohm, Ts = 0.5 s, G = 10, offset 0.1 V, q0 = 0.02 C
    p = dca_params(1000.0, 50.0, 0.5, 10.0, offset=0.1, q0=0.02)
    assert p.tolist() == [1000.0, 50.0, 0.5, 10.0, 0.1, 0.02]
    s = dca_init_state(p)
    assert s.tolist() == [0.02]
    refs = [0.05, 0.05, 0.0, 0.04]
    vss = [1.1, -0.9, 0.1, 2.6]
    outs, states = run(dca_step, s, p, refs, vss)
    # q_m[n] = q_m[n-1] + Ts (V_s - offset) / R_T (eq 5), integrated before the output
    q = [0.02 + 0.5 * 1.0 / 50, 0.03 - 0.5 * 1.0 / 50, 0.02 + 0.0, 0.02 + 0.5 * 2.5 / 50]
    assert states[:, 0] == pytest.approx(q, rel=1e-14)
    # V_o = k (q_d - q_m) (eq 8), the DAC gets V_o / G
    v_o = [1000.0 * (r - qm) for r, qm in zip(refs, q)]
    assert outs[:, OUT_DAC] == pytest.approx([v / 10.0 for v in v_o], rel=1e-12)
    assert outs[:, OUT_AUX] == pytest.approx(q, rel=1e-14)
    assert outs[:, OUT_VSENSE].tolist() == vss
    assert not outs[:, OUT_IINJ].any()
    # written out: q_m = 0.03, 0.02, 0.02, 0.045 -> V_o = 20, 30, -20, -5 V
    assert outs[:, OUT_DAC] == pytest.approx([2.0, 3.0, -2.0, -0.5], rel=1e-12)


def test_dca_step_integrates_a_constant_current():
    """A constant current I gives V_s = R_T I; after n samples q_m = q0 + n Ts I exactly (ch3 eq 5)."""
    r_t, ts, cur = 55.0, 2.5e-5, 3e-3
    p = dca_params(2e5, r_t, ts, 10.0)
    s = dca_init_state(p)
    n = 400
    outs, states = run(dca_step, s, p, np.full(n, 1e-6), np.full(n, r_t * cur), ts=ts)
    q = ts * cur * np.arange(1, n + 1)
    assert states[:, 0] == pytest.approx(q, rel=1e-12)
    assert outs[:, OUT_DAC] == pytest.approx(2e5 * (1e-6 - q) / 10.0, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("kw, field", [
    (dict(k=-1.0), "k"), (dict(k=0.0), "k"), (dict(r_total=0.0), "r_total"), (dict(ts=-1e-4), "ts"),
    (dict(amp_gain=0.0), "amp_gain"), (dict(offset=math.nan), "offset"), (dict(q0=math.inf), "q0"),
])
def test_dca_params_validation(kw, field):
    args = dict(k=1e5, r_total=50.0, ts=1e-4, amp_gain=10.0)
    args.update(kw)
    with pytest.raises(PiezoValueError, match=rf"^{field}:"):
        dca_params(**args)


# ----------------------------------------------------------------------------- charge amplifier (ch2 eqs 2.15-2.18)

def test_charge_amp_step_hand_samples():
    # C_s = 2 F, R_2 = 4 Ohm, i_bias = 0.1 A, Ts = 0.5 s
    p = charge_amp_params(2.0, 0.5, r2=4.0, i_bias=0.1)
    assert p.tolist() == [2.0, 0.25, 0.1, 0.5]
    refs = [1.0, 1.0, 0.0, -2.0]
    outs, states = run(charge_amp_step, np.zeros(2), p, refs)
    # i = C_s dV_ref/dt + V_ref / R_2 - i_bias
    i = [2.0 * 1.0 / 0.5 + 0.25 - 0.1, 0.0 + 0.25 - 0.1, 2.0 * (-1.0) / 0.5 - 0.1, 2.0 * (-2.0) / 0.5 - 0.5 - 0.1]
    assert outs[:, OUT_IINJ] == pytest.approx(i, rel=1e-14)
    q = np.cumsum(np.array(i) * 0.5)
    assert outs[:, OUT_AUX] == pytest.approx(q, rel=1e-14)
    assert states[:, CA_S_Q] == pytest.approx(q, rel=1e-14)
    assert outs[:, OUT_VSENSE].tolist() == refs  # V across C_s equals V_ref
    assert not outs[:, OUT_DAC].any()


def test_charge_amp_without_dc_path_delivers_cs_vref_minus_bias_drift():
    cs, ts, ib = 30e-6, 1e-4, 1e-8
    p = charge_amp_params(cs, ts, i_bias=ib)
    assert p[1] == 0.0  # no DC path: 1/R_2 = 0
    rng = np.random.default_rng(1)
    refs = np.cumsum(rng.normal(0.0, 0.05, 500))
    outs, _ = run(charge_amp_step, np.zeros(2), p, refs, ts=ts)
    n = np.arange(1, refs.size + 1)
    assert outs[:, OUT_AUX] == pytest.approx(cs * refs - ib * n * ts, rel=1e-9, abs=1e-16)


@pytest.mark.parametrize("kw, field", [
    (dict(c_sense=0.0), "c_sense"), (dict(c_sense=-1e-6), "c_sense"), (dict(ts=0.0), "ts"),
    (dict(r2=-1.0), "r2"), (dict(r2=0.0), "r2"), (dict(i_bias=math.nan), "i_bias"),
])
def test_charge_amp_params_validation(kw, field):
    args = dict(c_sense=1e-6, ts=1e-4)
    args.update(kw)
    with pytest.raises(PiezoValueError, match=rf"^{field}:"):
        charge_amp_params(**args)


# ----------------------------------------------------------------------------- Comstock's periodic reset

def test_comstock_step_hand_trace():
    """C_s = 2, i_bias = 0.1, Ts = 0.25, period 1.0 (4 samples), t_init 0.5 (2 samples), tau = Ts."""
    p = comstock_params(2.0, 0.25, 1.0, 0.5, i_bias=0.1, tau=0.25)
    assert p.tolist() == [2.0, 0.1, 0.25, 1.0, 0.5, 0.25]
    s = np.zeros(4)
    outs, states = run(comstock_step, s, p, np.ones(9), ts=0.25)
    e = math.exp(-1.0)
    q1 = 0.25 * (2.0 * 1.0 / 0.25 - 0.1)         # step of V_ref from 0 to 1
    q4 = q1 - 3 * 0.25 * 0.1                      # then only the bias current
    q5, q6 = q4 * e, q4 * e * e                   # initialisation: discharge with tau
    q7 = q6 + q1                                  # charge mode resumes from V_ref = 0
    q9 = q7 - 2 * 0.25 * 0.1
    expected_q = [q1, q1 - 0.025, q1 - 0.05, q4, q5, q6, q7, q7 - 0.025, q9]
    assert outs[:, OUT_AUX] == pytest.approx(expected_q, rel=1e-13)
    assert outs[:, OUT_IINJ] == pytest.approx(np.diff(np.concatenate(([0.0], expected_q))) / 0.25, rel=1e-12)
    # mode: 4 charge samples (the 4th switches), 2 initialisation samples, then charge again
    assert states[:, CO_S_MODE].tolist() == [0, 0, 0, 1, 1, 0, 0, 0, 0]
    assert outs[:, OUT_VSENSE].tolist() == [1, 1, 1, 1, 0, 0, 1, 1, 1]
    assert states[:, CO_S_T] == pytest.approx([0.25, 0.5, 0.75, 0.0, 0.25, 0.0, 0.25, 0.5, 0.75])
    assert not outs[:, OUT_DAC].any()


def test_comstock_resets_on_its_period_and_bounds_the_bias_drift():
    cs, ts, ib = 1e-6, 1e-3, 2e-9
    period, t_init = 0.25, 0.025
    p = comstock_params(cs, ts, period, t_init, i_bias=ib)
    assert p[5] == pytest.approx(t_init / 5.0)  # default discharge time constant
    n = 3000
    outs, states = run(comstock_step, np.zeros(4), p, np.zeros(n), ts=ts)
    mode = states[:, CO_S_MODE]
    starts = np.flatnonzero(np.diff(mode) == 1.0) + 1   # first sample in initialisation
    ends = np.flatnonzero(np.diff(mode) == -1.0) + 1    # first sample back in charge mode
    assert starts.size >= 10
    cycle = np.diff(starts)
    # one cycle = period + t_init, to within one sample of accumulated rounding of the phase timer
    assert np.all(np.abs(cycle - round((period + t_init) / ts)) <= 1)
    assert np.all(np.abs(ends[: starts.size] - starts[: ends.size] - round(t_init / ts)) <= 1)
    q = outs[:, OUT_AUX]
    # charge mode: q falls by i_bias Ts per sample; initialisation: q decays toward 0
    charge = (mode == 0.0)[1:] & (mode == 0.0)[:-1]
    assert np.diff(q)[charge] == pytest.approx(-ib * ts, rel=1e-9)
    # drift never exceeds i_bias * period (a plain charge amplifier would reach i_bias * n * Ts)
    assert np.abs(q).max() <= ib * (period + 2 * ts)
    # initialisation: each sample multiplies the charge by exp(-Ts / tau), tau = t_init / 5
    init = (mode == 1.0)[1:] & (mode == 1.0)[:-1]
    assert (q[1:][init] / q[:-1][init]) == pytest.approx(math.exp(-ts / (t_init / 5.0)), rel=1e-9)
    for a, b in zip(starts, ends):
        assert abs(q[b - 1]) <= abs(q[a - 1]) * math.exp(-4.5)  # about e^-5 left after t_init


@pytest.mark.parametrize("kw, field", [
    (dict(period=0.0), "period"), (dict(t_init=-0.1), "t_init"), (dict(t_init=1.0), "t_init"),
    (dict(t_init=2.0), "t_init"), (dict(tau=0.0), "tau"), (dict(c_sense=0.0), "c_sense"),
])
def test_comstock_params_validation(kw, field):
    args = dict(c_sense=1e-6, ts=1e-4, period=1.0, t_init=0.1)
    args.update(kw)
    with pytest.raises(PiezoValueError, match=rf"^{field}:"):
        comstock_params(**args)


# ----------------------------------------------------------------------------- PID with anti-windup

def test_pid_hand_samples():
    # kp 2, ki 3, kd 0.5, Ts 0.5, limits +/-100, G = 10, t_filter 0.5 -> a = Ts/(tf+Ts) = 0.5
    p = pid_params(2.0, 3.0, 0.5, 0.5, -100.0, 100.0, 10.0, t_filter=0.5)
    outs, states = run(pid_step, np.zeros(3), p, [1.0, 1.0], disps=[0.0, 0.5], ts=0.5)
    # sample 1: e = 1, de/dt = 2, D = 1, I = 1.5, u = 2 + 1.5 + 0.5 = 4
    # sample 2: e = 0.5, de/dt = -1, D = 0, I = 2.25, u = 1 + 2.25 + 0 = 3.25
    assert outs[:, OUT_DAC] == pytest.approx([0.4, 0.325], rel=1e-14)
    assert outs[:, OUT_AUX] == pytest.approx([1.5, 2.25], rel=1e-14)
    assert states[:, S_D] == pytest.approx([1.0, 0.0], abs=1e-15)
    assert not outs[:, OUT_IINJ].any() and not outs[:, OUT_VSENSE].any()


def test_pid_proportional_only_and_clamping():
    p = pid_params(3e6, 0.0, 0.0, 1e-4, -20.0, 120.0, 10.0)
    assert p[6] == pytest.approx(1e-3)  # default derivative filter 10 Ts
    e = np.array([0.0, 1e-6, 5e-6, 39e-6, 41e-6, -6e-6, -7e-6])
    outs, states = run(pid_step, np.zeros(3), p, e + 2e-6, disps=np.full(e.size, 2e-6))
    u = np.clip(3e6 * e, -20.0, 120.0)
    assert outs[:, OUT_DAC] * 10.0 == pytest.approx(u, rel=1e-9, abs=1e-12)
    assert not states[:, S_I].any()


def test_pid_integral_accumulates():
    ki, ts, e = 2e8, 1e-4, 3e-7
    p = pid_params(0.0, ki, 0.0, ts, -1e3, 1e3, 10.0)
    outs, states = run(pid_step, np.zeros(3), p, np.full(50, e))
    expected = ki * ts * e * np.arange(1, 51)
    assert states[:, S_I] == pytest.approx(expected, rel=1e-12)
    assert outs[:, OUT_DAC] * 10.0 == pytest.approx(expected, rel=1e-12)


def test_pid_derivative_filter_on_a_ramp():
    """e = c n Ts: the filtered derivative is c (1 - (1 - a)^n), a = Ts / (t_filter + Ts)."""
    kd, ts, tf, c = 4.0, 1e-3, 4e-3, 2.5
    p = pid_params(0.0, 0.0, kd, ts, -1e3, 1e3, 1.0, t_filter=tf)
    n = np.arange(60)
    outs, states = run(pid_step, np.zeros(3), p, c * n * ts, ts=ts)
    a = ts / (tf + ts)
    d = c * (1.0 - (1.0 - a) ** n)
    assert states[:, S_D] == pytest.approx(d, rel=1e-10, abs=1e-12)
    assert outs[:, OUT_DAC] == pytest.approx(kd * d, rel=1e-10, abs=1e-12)


def test_pid_integrator_holds_only_when_saturated_in_the_direction_of_the_error():
    p = pid_params(1.0, 10.0, 0.0, 0.01, -1.0, 1.0, 1.0)
    out = np.zeros(N_OUT)
    # saturated high, error positive: hold
    s = np.array([0.5, 2.0, 0.0])
    pid_step(s, p, 2.0, 0.0, 0.0, 0.0, out)
    assert s[S_I] == 0.5 and out[OUT_DAC] == 1.0
    # saturated high, error negative: integrate (unwind)
    s = np.array([5.0, -0.1, 0.0])
    pid_step(s, p, -0.1, 0.0, 0.0, 0.0, out)
    assert s[S_I] == pytest.approx(5.0 - 10.0 * 0.01 * 0.1) and out[OUT_DAC] == 1.0
    # saturated low, error negative: hold
    s = np.array([-0.5, -2.0, 0.0])
    pid_step(s, p, -2.0, 0.0, 0.0, 0.0, out)
    assert s[S_I] == -0.5 and out[OUT_DAC] == -1.0
    # saturated low, error positive: integrate
    s = np.array([-5.0, 0.1, 0.0])
    pid_step(s, p, 0.1, 0.0, 0.0, 0.0, out)
    assert s[S_I] == pytest.approx(-5.0 + 0.01) and out[OUT_DAC] == -1.0
    # not saturated: integrate
    s = np.array([0.2, 0.1, 0.0])
    pid_step(s, p, 0.1, 0.0, 0.0, 0.0, out)
    assert s[S_I] == pytest.approx(0.21) and out[OUT_DAC] == pytest.approx(0.31)


def naive_pid(kp, ki, kd, ts, u_min, u_max, tf):
    """A PID without anti-windup (the integrator always integrates), written for the test."""
    st = {"i": 0.0, "e": 0.0, "d": 0.0}
    a = ts / (tf + ts)

    def step(ref, meas):
        e = ref - meas
        st["d"] += a * ((e - st["e"]) / ts - st["d"])
        st["e"] = e
        st["i"] += ki * ts * e
        u = kp * e + st["i"] + kd * st["d"]
        return min(max(u, u_min), u_max), st["i"]

    return step


def closed_loop_with_first_order_plant(controller, refs, ts, tau=0.02, gain=1.0):
    """x' = (gain u - x) / tau, exact ZOH; returns displacement, command and integrator per sample."""
    phi = math.exp(-ts / tau)
    x = 0.0
    xs, us, integ = [], [], []
    for r in refs:
        u, i = controller(r, x)
        xs.append(x)
        us.append(u)
        integ.append(i)
        x = phi * x + (1.0 - phi) * gain * u
    return np.array(xs), np.array(us), np.array(integ)


def recovery_samples(x, ref, start, tol):
    bad = np.flatnonzero(np.abs(x[start:] - ref[start:]) > tol)
    return 0 if bad.size == 0 else int(bad[-1]) + 1


def test_anti_windup_against_a_pid_without_it():
    kp, ki, kd, ts, lo, hi, tf = 0.5, 40.0, 0.0, 1e-3, -1.0, 1.0, 1e-2
    refs = np.concatenate((np.full(100, 0.5), np.full(1000, 2.0), np.full(1500, 0.5)))  # 2.0 is out of reach
    p = pid_params(kp, ki, kd, ts, lo, hi, 1.0, t_filter=tf)
    s = np.zeros(3)
    out = np.zeros(N_OUT)

    def with_aw(r, m):
        pid_step(s, p, r, 0.0, m, 0.0, out)
        return out[OUT_DAC], out[OUT_AUX]

    x_aw, u_aw, i_aw = closed_loop_with_first_order_plant(with_aw, refs, ts)
    x_nv, u_nv, i_nv = closed_loop_with_first_order_plant(naive_pid(kp, ki, kd, ts, lo, hi, tf), refs, ts)
    # both saturate while the reference is out of reach
    assert u_aw[300:1100].min() == hi and u_nv[300:1100].min() == hi
    # the integrator of the anti-windup PID stays inside the output range; the naive one winds up
    assert np.abs(i_aw).max() <= hi
    assert i_nv.max() > 20 * hi
    # after the reference comes back, the anti-windup PID recovers much sooner
    rec_aw = recovery_samples(x_aw, refs, 1100, 0.02)
    rec_nv = recovery_samples(x_nv, refs, 1100, 0.02)
    assert rec_aw < 150
    assert rec_nv > 5 * rec_aw


def test_pid_equals_the_plain_pid_when_it_never_saturates():
    """Cross-check of the re-implementation: with limits out of reach both are the same PID."""
    kp, ki, kd, ts, tf = 0.7, 30.0, 0.01, 1e-3, 5e-3
    p = pid_params(kp, ki, kd, ts, -1e9, 1e9, 2.0, t_filter=tf)
    naive = naive_pid(kp, ki, kd, ts, -1e9, 1e9, tf)
    rng = np.random.default_rng(3)
    s = np.zeros(3)
    out = np.zeros(N_OUT)
    for _ in range(300):
        r, m = rng.normal(), rng.normal()
        pid_step(s, p, r, 0.0, m, 0.0, out)
        u, i = naive(r, m)
        assert out[OUT_DAC] * 2.0 == pytest.approx(u, rel=1e-12, abs=1e-12)
        assert out[OUT_AUX] == pytest.approx(i, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("kw, field", [
    (dict(kp=-1.0), "kp"), (dict(ki=-1.0), "ki"), (dict(kd=-1e-3), "kd"), (dict(kp=math.nan), "kp"),
    (dict(u_min=5.0, u_max=1.0), "u_min"), (dict(u_min=1.0, u_max=1.0), "u_min"), (dict(ts=0.0), "ts"),
    (dict(t_filter=0.0), "t_filter"), (dict(amp_gain=-10.0), "amp_gain"),
])
def test_pid_params_validation(kw, field):
    args = dict(kp=1.0, ki=1.0, kd=0.0, ts=1e-4, u_min=-1.0, u_max=1.0, amp_gain=10.0)
    args.update(kw)
    with pytest.raises(PiezoValueError, match=rf"^{field}:"):
        pid_params(**args)


def test_pid_params_are_float64_or_reject_strings():
    try:
        p = pid_params("1e6", 0.0, 0.0, 1e-4, -1.0, 1.0, 10.0)
    except PiezoTypeError:
        return
    assert p.dtype == np.float64


# ----------------------------------------------------------------------------- dispatcher and py_func

def kernel_cases():
    """(kind, step, params, fresh-state factory) for every built-in drive."""
    model = pi_model()
    packed = inverse_pi_params(model)
    return [
        ("voltage", voltage_step, voltage_params(10.0), lambda p: np.zeros(1)),
        ("dca", dca_step, dca_params(2e5, 55.0, 1e-4, 10.0, 1e-3, 1e-7), lambda p: dca_init_state(p)),
        ("charge_amp", charge_amp_step, charge_amp_params(30e-6, 1e-4, 1e6, 1e-8), lambda p: np.zeros(2)),
        ("comstock", comstock_step, comstock_params(30e-6, 1e-4, 0.005, 0.001, 1e-8), lambda p: np.zeros(4)),
        ("pid", pid_step, pid_params(1e6, 3e9, 10.0, 1e-4, -20.0, 120.0, 10.0), lambda p: np.zeros(3)),
        ("inverse_pi", inverse_pi_drive_step, np.concatenate(([10.0], packed)), lambda p: inverse_pi_init_state(p[1:])),
    ]


def random_inputs(n, seed):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 1e-6, n) * 10, rng.normal(0, 0.1, n), rng.normal(0, 5e-6, n)


def test_every_builtin_drive_is_registered_with_its_own_step():
    from piezohybrid.drive import DRIVES
    from piezohybrid.drive.feedforward import inverse_pi_drive_step
    expected = {VoltageDrive: voltage_step, CapacitorInsertion: voltage_step, DCA: dca_step,
                ChargeAmplifier: charge_amp_step, Comstock: comstock_step, PIDDrive: pid_step,
                InversePIDrive: inverse_pi_drive_step}
    for cls, step in expected.items():
        assert cls.step is step, cls
        assert DRIVES[cls.name] is cls or issubclass(cls, DRIVES[cls.name]), cls
    keys = {cls.tag().key for cls in expected}
    assert len(keys) == 6  # capacitor insertion is the voltage drive's step on another plant
    assert CapacitorInsertion.tag().key == VoltageDrive.tag().key


@njit
def _call_through_tag(tag, state, params, ref, vs, disp, t, out):
    drive_step(tag, state, params, ref, vs, disp, t, out)


@pytest.mark.parametrize("case", range(6))
def test_the_registry_calls_each_step_function(case):
    kind, step, params, fresh = kernel_cases()[case]
    tag = drive_tag(step)
    refs, vss, disps = random_inputs(200, case)
    if kind == "inverse_pi":
        refs = 20e-6 * np.sin(np.linspace(0, 12, 200)) * np.linspace(1, 0.2, 200)
    s1, s2 = fresh(params), fresh(params)
    o1, o2 = np.zeros(N_OUT), np.zeros(N_OUT)
    for k in range(refs.size):
        t = k * 1e-4
        _call_through_tag(tag, s1, params, refs[k], vss[k], disps[k], t, o1)
        if kind == "inverse_pi":
            v = inverse_pi_step(s2, params[1:], refs[k])
            o2[:4] = (v / params[0], 0.0, 0.0, v)
        else:
            step(s2, params, refs[k], vss[k], disps[k], t, o2)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(s1, s2)
    assert np.any(o1 != 0.0)


def test_a_step_that_is_not_compiled_is_refused():
    with pytest.raises(PiezoTypeError, match="step"):
        drive_tag(voltage_step.py_func)


@pytest.mark.parametrize("case", range(6))
def test_kernels_equal_their_py_func(case):
    kind, step, params, fresh = kernel_cases()[case]
    refs, vss, disps = random_inputs(300, 10 + case)
    if kind == "inverse_pi":
        refs = 20e-6 * np.sin(np.linspace(0, 12, 300))
        s1, s2 = fresh(params), fresh(params)
        for r in refs:
            a = inverse_pi_step(s1, params[1:], r)
            b = inverse_pi_step.py_func(s2, params[1:], r)
            assert a == pytest.approx(b, rel=1e-14, abs=1e-18)
        np.testing.assert_allclose(s1, s2, rtol=1e-14, atol=1e-20)
        return
    s1, s2 = fresh(params), fresh(params)
    o1, o2 = np.zeros(N_OUT), np.zeros(N_OUT)
    for k in range(refs.size):
        step(s1, params, refs[k], vss[k], disps[k], k * 1e-4, o1)
        step.py_func(s2, params, refs[k], vss[k], disps[k], k * 1e-4, o2)
        np.testing.assert_allclose(o1, o2, rtol=1e-13, atol=1e-18)
        np.testing.assert_allclose(s1, s2, rtol=1e-13, atol=1e-18)


# ----------------------------------------------------------------------------- drive classes

@pytest.fixture(scope="module")
def stack():
    return ph.Twin(STACK)


@pytest.mark.parametrize("make, exc, field", [
    (lambda: DCA(k=-1.0), PiezoValueError, "k"),
    (lambda: DCA(k=0.0), PiezoValueError, "k"),
    (lambda: DCA(gain_fraction=0.0), PiezoValueError, "gain_fraction"),
    (lambda: DCA(gain_fraction=-0.5), PiezoValueError, "gain_fraction"),
    (lambda: DCA(offset=math.nan), PiezoValueError, "offset"),
    (lambda: DCA(adc_timing="middle"), PiezoValueError, "adc_timing"),
    (lambda: DCA(q0=math.inf), PiezoValueError, "q0"),
    (lambda: DCA(k="fast"), PiezoTypeError, "k"),
    (lambda: CapacitorInsertion(0.0), PiezoValueError, "c_series"),
    (lambda: CapacitorInsertion(-1e-6), PiezoValueError, "c_series"),
    (lambda: ChargeAmplifier(0.0), PiezoValueError, "c_sense"),
    (lambda: ChargeAmplifier(30e-6, r2=-1.0), PiezoValueError, "r2"),
    (lambda: ChargeAmplifier(30e-6, r1=0.0), PiezoValueError, "r1"),
    (lambda: ChargeAmplifier(30e-6, i_bias=math.nan), PiezoValueError, "i_bias"),
    (lambda: Comstock(30e-6, period=0.1, t_init=0.1), PiezoValueError, "t_init"),
    (lambda: Comstock(30e-6, period=0.1, t_init=0.5), PiezoValueError, "t_init"),
    (lambda: Comstock(30e-6, period=0.0), PiezoValueError, "period"),
    (lambda: Comstock(30e-6, t_init=-0.01), PiezoValueError, "t_init"),
    (lambda: PIDDrive(kp=-1.0), PiezoValueError, "kp"),
    (lambda: PIDDrive(kp=1.0, ki=-1.0), PiezoValueError, "ki"),
    (lambda: PIDDrive(kp=1.0, kd=-1.0), PiezoValueError, "kd"),
    (lambda: PIDDrive(kp=math.inf), PiezoValueError, "kp"),
    (lambda: PIDDrive(kp=1.0, u_min=5.0, u_max=1.0), PiezoValueError, "u_min"),
    (lambda: PIDDrive(kp=1.0, t_filter=0.0), PiezoValueError, "t_filter"),
    (lambda: InversePIDrive("model"), PiezoTypeError, "model"),
])
def test_drive_validation_names_the_field(make, exc, field):
    with pytest.raises(exc, match=rf"^{field}:"):
        make()


def test_pid_drive_with_only_u_min_uses_the_rail_as_u_max(stack):
    d = PIDDrive(kp=1e6, u_min=2.0)
    assert d.params(stack, 1e-4)[4:6].tolist() == [2.0, PIDDrive.reach(stack)[1]]


@pytest.mark.parametrize("name", [STACK, TUBE])
@pytest.mark.parametrize("ts", [1e-4, 2.5e-5])
@pytest.mark.parametrize("fraction", [1.5, 0.8])
def test_dca_gain_formula(name, ts, fraction):
    twin = ph.Twin(name)
    rs = twin.value("sensing.sensing_resistor")
    r_in = twin.value("sensing.protection_resistor") + twin.value("sensing.adc_input_resistance")
    r_t = rs * r_in / (rs + r_in)              # ch5 eq 4: R_T = R_s || (R_p + R_inputADC)
    c = twin.value("actuator.capacitance")
    expected = fraction * math.exp(-ts / (r_t * c)) * r_t / ts
    d = DCA(gain_fraction=fraction)
    assert d.gain(twin, ts) == pytest.approx(expected, rel=1e-12)
    p = d.params(twin, ts)
    assert p == pytest.approx([expected, r_t, ts, twin.value("amplifier.gain"), 0.0, 0.0], rel=1e-12)
    assert DCA(k=1234.5).gain(twin, ts) == 1234.5
    q = DCA(k=1234.5, offset=2e-3, q0=-3e-9)
    assert q.params(twin, ts).tolist()[3:] == [twin.value("amplifier.gain"), 2e-3, -3e-9]
    assert q.init_state(q.params(twin, ts)).tolist() == [-3e-9]


def all_drives():
    return [VoltageDrive(), CapacitorInsertion(1e-6), DCA(), DCA(k=2e5, adc_timing="after_update", offset=1e-4),
            ChargeAmplifier(30e-6), ChargeAmplifier(30e-6, r2=1e6, r1=2e6, i_bias=1e-9, grounded_load=False),
            Comstock(30e-6, period=0.5, t_init=0.02, i_bias=1e-9),
            PIDDrive(kp=1e6, ki=3e9), PIDDrive(kp=np.float64(2.0), ki=np.int64(3), u_min=-10.0, u_max=50.0,
                                                t_filter=1e-3),
            InversePIDrive(pi_model())]


@pytest.mark.parametrize("i", range(10))
def test_describe_is_json(i):
    d = all_drives()[i]
    desc = d.describe()
    text = json.dumps(desc, allow_nan=False)
    back = json.loads(text)
    assert back["name"] == d.name
    public = {k for k in vars(d) if not k.startswith("_")}
    assert public <= set(back)


def test_describe_records_the_settings():
    assert DCA(gain_fraction=0.7).describe()["gain_fraction"] == 0.7
    ca = ChargeAmplifier(30e-6, r1=2e6).describe()
    assert ca["c_sense"] == 30e-6 and ca["r1"] == 2e6 and ca["r2"] == "inf"
    assert InversePIDrive(pi_model()).describe()["model"] == {"n_operators": 5}
    assert CapacitorInsertion(2e-6).describe() == {"name": "capacitor_insertion", "c_series": 2e-6}


def test_plant_configs():
    assert VoltageDrive().plant_config() == PlantConfig()
    ci = CapacitorInsertion(1e-6).plant_config()
    assert ci.source == "voltage" and ci.c_series == 1e-6 and ci.r_parallel == np.inf
    ca = ChargeAmplifier(30e-6).plant_config()
    assert ca.source == "current" and ca.r_parallel == np.inf and ca.c_series == np.inf
    assert ChargeAmplifier(30e-6, r1=1e6).plant_config().r_parallel == 1e6
    co = Comstock(30e-6).plant_config()
    assert co.source == "current" and co.c_series == np.inf
    assert DCA(adc_timing="after_update").plant_config().adc_timing == "after_update"
    assert DCA().plant_config().source == "voltage"
    assert PIDDrive(kp=1.0).plant_config() == PlantConfig()


def test_class_params_and_reference_maps(stack):
    ts = 1e-4
    g = stack.value("amplifier.gain")
    x = np.array([0.0, 1e-6, -2e-6])
    assert VoltageDrive().params(stack, ts).tolist() == [g]
    vpm = stack.value("actuator.rated_voltage") / stack.value("actuator.stroke_at_rated_voltage")
    assert VoltageDrive().reference_from_displacement(stack, x) == pytest.approx(x * vpm, rel=1e-12)
    c = stack.value("actuator.capacitance")
    assert CapacitorInsertion(1e-6).reference_from_displacement(stack, x) == pytest.approx(
        x * vpm * (1e-6 + c) / 1e-6, rel=1e-12)
    assert DCA().reference_from_displacement(stack, x) == pytest.approx(
        x * stack.charge_per_metre / DCA().dc_gain(stack, stack.sample_time), rel=1e-12)
    ca = ChargeAmplifier(30e-6, r2=1e6, i_bias=1e-9)
    np.testing.assert_array_equal(ca.params(stack, ts), charge_amp_params(30e-6, ts, 1e6, 1e-9))
    assert ca.reference_from_displacement(stack, x) == pytest.approx(x * stack.charge_per_metre / 30e-6, rel=1e-12)
    co = Comstock(30e-6, period=0.5, t_init=0.02, i_bias=1e-9)
    np.testing.assert_array_equal(co.params(stack, ts), comstock_params(30e-6, ts, 0.5, 0.02, 1e-9))
    pid = PIDDrive(kp=1e6, ki=3e9, kd=1.0)
    np.testing.assert_array_equal(
        pid.params(stack, ts),
        [1e6, 3e9, 1.0, ts, *PIDDrive.reach(stack), 10 * ts, g])
    np.testing.assert_array_equal(pid.reference_from_displacement(stack, x), x)
    inv = InversePIDrive(pi_model())
    p = inv.params(stack, ts)
    np.testing.assert_array_equal(p, np.concatenate(([g], inverse_pi_params(pi_model()))))
    np.testing.assert_array_equal(inv.init_state(p), inverse_pi_init_state(p[1:]))


def test_inverse_pi_identified_on_the_twin_beats_linear_voltage_drive():
    """identify_inverse_pi fits the PI on the twin's own voltage-drive data (ch2 section 2.3.2)."""
    import piezohybrid as ph
    from piezohybrid import metrics as M
    from piezohybrid.drive import InversePIDrive
    twin = ph.Twin("nec-ae0505d44h40")
    from piezohybrid.engine.feedforward import identify_inverse_pi
    drive = identify_inverse_pi(twin, amplitude=60.0)
    ts = 1e-4
    xr = ph.signals.triangle(0.6, ts, 5.0, 4e-6, offset=4e-6, phase=-np.pi / 2)
    ff = ph.simulate(twin, drive, xr, reference_kind="displacement", ts=ts)
    lin = ph.simulate(twin, ph.drive.VoltageDrive(), xr, reference_kind="displacement", ts=ts)
    m = ff.time >= 0.2
    e_ff = M.max_abs_error_pct(xr[m], ff["x_sensor"][m], fit="affine")
    e_lin = M.max_abs_error_pct(xr[m], lin["x_sensor"][m], fit="affine")
    assert e_ff < 0.5 * e_lin


# --------------------------------------------------------------------------- DCA stability boundary and PID reach

def test_dca_gain_at_the_eq10_stability_limit_is_rejected_and_just_below_accepted():
    twin = ph.Twin(STACK)
    ts = twin.sample_time
    d = twin.derived()
    a = np.exp(-ts / (d["r_total"] * d["c_free"]))
    k_max = (1 + a) * d["r_total"] / ts                 # ch3 eq 10: the loop pole reaches -1
    with pytest.raises(PiezoValueError, match="stability limit"):
        DCA(k=k_max).params(twin, ts)
    DCA(k=k_max * (1 - 1e-9)).params(twin, ts)


def test_pid_reach_is_the_tightest_of_rails_dac_and_amplifier_input():
    # stack: rails -20/120 V, DAC +/-10 V and input -2/12 V times gain 10
    assert PIDDrive.reach(ph.Twin(STACK)) == (-20.0, 100.0)
    assert PIDDrive.reach(ph.Twin(STACK, overrides={"amplifier.rail_low": -200.0, "amplifier.input_low": -20.0})) == (
        -100.0, 100.0)
    assert PIDDrive.reach(ph.Twin(STACK, overrides={"amplifier.input_low": -1.0})) == (-10.0, 100.0)
    # tube: rails +/-180 V, DAC +/-10 V and input +/-5 V times gain 50
    assert PIDDrive.reach(ph.Twin(TUBE)) == (-180.0, 180.0)


@pytest.mark.parametrize("preset", ["nec-ae0505d44h40", "pi-pt130.24"])
@pytest.mark.parametrize("timing", ["before_update", "after_update"])
def test_dca_dc_gain_is_the_steady_state_of_the_twin(preset, timing):
    # on an ideal capacitor the loop settles on q = dc_gain * q_desired; the series path includes the
    # amplifier's output resistance, which eq 10's R_T leaves out (a 0.05-0.3 % difference here)
    twin = ph.Twin(preset).ideal_capacitor()
    d = twin.derived()
    assert d["r_series"] > d["r_total"]
    ts, q_d = 1e-4, 1e-7
    dr = DCA(adc_timing=timing)
    ref = q_d * np.minimum(np.arange(4000) / 1000.0, 1.0)  # a ramp: a step would clip the ADC
    res = ph.simulate(twin, dr, ref, ts=ts, seed=None)
    assert len(res.events) == 0
    assert res["q_core"][-1] / q_d == pytest.approx(dr.dc_gain(twin, ts), rel=1e-9)
