"""Tests of the sensorless drive of the tube (drive/sensorless; thesis ch6 eqs 2-23).

Stages against hand-worked recursions (eqs 9 and 10), the complementary pair against
its z-domain closed form (sum one), the loop on an ideal capacitor against eq 19/20,
the plant's x-/y electrode wiring, and the in-loop ANN (ident.kernel.step at its own
interval) against NarxModel.predict's free run on the same held voltage samples.
"""
import math

import numpy as np
import pytest
from scipy import signal

import piezohybrid as ph
from piezohybrid.analysis import tube
from piezohybrid.drive import DRIVES, SensorlessDrive
from piezohybrid.drive.layout import N_OUT, OUT_AUX, OUT_DAC, OUT_SAT
from piezohybrid.drive.sensorless import (P_MODEL, S_DANN, S_DHAT, S_MODEL, S_Q, S_VPREV, complementary_blend, filter_weight,
                                          gdcde_charge, p_control, sensorless_init_state, sensorless_params,
                                          sensorless_step)
from piezohybrid.ident import kernel
from piezohybrid import signals as sg
from piezohybrid.engine.runner import simulate
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.semilinear import SemiLinearANN

TUBE = "pi-pt130.24"


@pytest.fixture(scope="module")
def small_model():
    rng = np.random.default_rng(0)
    u = np.concatenate((np.zeros(10), 40 * np.sin(np.arange(590) * 0.02) + rng.normal(size=590)))
    y = np.zeros_like(u)
    for k in range(2, u.size):
        y[k] = 0.6 * y[k - 1] + 0.1 * y[k - 2] + 1e-8 * u[k - 1] + 2e-9 * np.tanh(u[k - 2] / 20)
    spec = NarxSpec(input_lags=2, output_lags=2, delay=1)
    return NarxModel(spec, SemiLinearANN(n_sigmoid=2, max_epochs=3, seed=1), dt=1e-3).fit(u, y), u, y


def packed(model):
    """The model's kernel arrays (params, at-rest state): the independent reference of the drive's ANN stage."""
    return kernel.pack(model)


def run_step(params, state, refs, vss):
    out = np.zeros(N_OUT)
    outs = np.zeros((len(refs), N_OUT))
    states = np.zeros((len(refs), state.size))
    for n, (r, v) in enumerate(zip(refs, vss)):
        sensorless_step(state, params, r, v, 0.0, n * 1e-5, out)
        outs[n] = out
        states[n] = state
    return outs, states


# ----------------------------------------------------------------------------- stages

def test_blend_weights_sum_to_one():
    for a in (0.0, 1e-7, 3.14e-5, 0.3, 1.0):
        # equal inputs pass unchanged at any weight: the weights sum to one exactly
        for d in (1.2345e-6, -7.5e-6, 0.0):
            assert complementary_blend(d, d, a) == d
        assert complementary_blend(2e-6, -1e-6, a) == pytest.approx((1 - a) * 2e-6 + a * -1e-6, rel=1e-15, abs=1e-22)
    assert filter_weight(math.pi, 1e-5) == pytest.approx(1 - math.exp(-math.pi * 1e-5), rel=1e-12)


def test_discrete_pair_sums_to_one():
    ts = 1e-3
    hpf, lpf = tube.complementary_filters_discrete(math.pi, ts)
    s = hpf + lpf
    for f in (1e-3, 0.05, 0.5, 5.0, 100.0):
        z = np.exp(1j * 2 * np.pi * f * ts)
        assert abs(s(z) - 1.0) < 1e-13
        assert abs(hpf(z) + lpf(z) - 1.0) < 1e-13
    # the low-pass is wc / (s + wc) at low frequency, the high-pass s / (s + wc)
    z = np.exp(1j * 2 * np.pi * 0.5 * ts)
    assert abs(lpf(z)) == pytest.approx(1 / math.sqrt(2), rel=2e-3)
    assert abs(lpf(1.0)) == pytest.approx(1.0, rel=1e-14)
    assert abs(hpf(1.0)) < 1e-15


def test_fused_estimate_is_the_complementary_pair_on_the_plain_integral():
    """d_hat of the drive (restart + blend) = W_GDCDE{K Ts sum i} + W_ANN{d_ANN}, the z-domain pair of analysis.tube."""
    rng = np.random.default_rng(3)
    ts, k, rt, wc = 1e-3, 9.0, 2e4, math.pi
    n = 400
    vs = rng.normal(size=n) * 2e-3
    i = vs * (1.0 / rt)
    d_ann = 1e-6 * np.sin(np.arange(n) * 0.05) + rng.normal(size=n) * 1e-8
    a = filter_weight(wc, ts)
    d_hat_prev, q = 0.0, 0.0
    d_hat = np.zeros(n)
    for j in range(n):
        q = gdcde_charge(q, d_hat_prev, vs[j], 0.0, ts, rt, k, True)
        d_hat_prev = d_hat[j] = complementary_blend(k * q, d_ann[j], a)
    hpf, lpf = tube.complementary_filters_discrete(wc, ts)
    integral = k * ts * np.cumsum(i)
    want = (signal.lfilter(hpf.num[0][0], hpf.den[0][0], integral)
            + signal.lfilter(lpf.num[0][0], lpf.den[0][0], d_ann))
    np.testing.assert_allclose(d_hat, want, rtol=0, atol=1e-18)


def test_restart_recursion_by_hand(small_model):
    """Eq 10: q(k) = Ts i(k-1) + d_hat(k-1) / K, through the whole step function, three samples by hand."""
    ts, k, rt, a = 1e-5, 8.0, 2e4, 0.25
    pm, sm = packed(small_model[0])                  # d_ANN(k) = kernel.step(pm, sm, V_p(k)), decimation 1
    p = sensorless_params(1e7, k, rt, ts, 50.0, -math.log(1 - a) / ts, "fused", -180, 180, model=pm)
    assert p[6] == pytest.approx(a, rel=1e-12)
    st = sensorless_init_state(p)
    vs = [0.4, -0.2, 0.1]
    refs = [1e-6, 1e-6, 2e-6]
    outs, states = run_step(p, st, refs, vs)
    d_prev, v_prev = 0.0, 0.0
    for n in range(3):
        q = ts * vs[n] / rt + d_prev / k                  # eq 10
        d_g = k * q
        d_a = kernel.step(pm, sm, v_prev - vs[n])         # V_p = V_i(n-1) - V_s(n), decimation 1
        d_hat = (1 - a) * d_g + a * d_a
        v = 1e7 * (refs[n] - d_hat)                       # eq 15
        assert states[n, S_Q] == pytest.approx(q, rel=1e-12)
        assert states[n, S_DANN] == pytest.approx(d_a, rel=1e-12)
        assert outs[n, OUT_AUX] == pytest.approx(d_hat, rel=1e-12)
        assert outs[n, OUT_DAC] == pytest.approx(v / 50.0, rel=1e-9)
        d_prev, v_prev = d_hat, v


def test_gdcde_alone_integrates_eq9_and_carries_the_bias():
    """Eq 9 with no restart: q(k) = q(k-1) + Ts i(k-1); a constant V_bias ramps the estimate (eq 3)."""
    ts, k, rt = 1e-4, 8.0, 2e4
    p = sensorless_params(1e6, k, rt, ts, 50.0, math.pi, "gdcde", -180, 180)
    st = sensorless_init_state(p)
    n = 50
    outs, states = run_step(p, st, np.zeros(n), np.full(n, 1e-3))
    np.testing.assert_allclose(outs[:, OUT_AUX], k * ts * 1e-3 / rt * np.arange(1, n + 1), rtol=1e-12)
    # an offset estimate removes it
    p2 = sensorless_params(1e6, k, rt, ts, 50.0, math.pi, "gdcde", -180, 180, offset=1e-3)
    outs2, _ = run_step(p2, sensorless_init_state(p2), np.zeros(n), np.full(n, 1e-3))
    assert np.all(outs2[:, OUT_AUX] == 0.0)


def test_p_control_clips_and_flags():
    assert p_control(1e-6, 0.0, 2.3e8, -180.0, 180.0) == (180.0, 1.0)
    v, sat = p_control(1e-7, 0.5e-7, 2.3e8, -180.0, 180.0)
    assert v == pytest.approx(11.5, rel=1e-12) and sat == 0.0
    assert p_control(-1e-6, 0.0, 2.3e8, -180.0, 180.0) == (-180.0, 1.0)


def test_ann_holds_between_updates(small_model):
    """The ANN runs every M loop samples on V_p of that sample and its output is held in between."""
    ts, m = 1e-5, 4
    pm, sm = packed(small_model[0])
    p = sensorless_params(1e6, 8.0, 2e4, ts, 50.0, math.pi, "ann", -180, 180, model=pm, decim=m)
    st = sensorless_init_state(p)
    n = 12
    vs = np.zeros(n)
    refs = np.full(n, 1e-6)
    outs, states = run_step(p, st, refs, vs)
    d, v_prev, held = 0.0, 0.0, []
    for j in range(n):
        if j % m == 0:
            d = kernel.step(pm, sm, v_prev - vs[j])
        held.append(d)
        v_prev = 1e6 * (refs[j] - d)
    np.testing.assert_array_equal(outs[:, OUT_AUX], held)
    assert len(set(outs[:4, OUT_AUX])) == 1 and outs[4, OUT_AUX] != outs[3, OUT_AUX]


def test_registered_by_its_step():
    """Subclassing registered the drive under its name with its own step (the loops inline it)."""
    assert DRIVES["sensorless"] is SensorlessDrive
    assert SensorlessDrive.step is sensorless_step
    assert "sensorless_step" in SensorlessDrive.tag().key


# ----------------------------------------------------------------------------- the in-loop ANN

@pytest.mark.parametrize("m", [1, 10])
def test_in_loop_ann_equals_the_models_free_run(small_model, m):
    """The drive's ANN (kernel.step every M loop samples, held between) = NarxModel.predict's free run on the
    held voltage samples V_p(jM) = V_i(jM - 1) - V_s(jM), from rest (zero history)."""
    model = small_model[0]
    twin = ph.Twin(TUBE)
    ts = 1e-3 / m
    p = SensorlessDrive("ann", model=model, kc=2e7).params(twin, ts)
    assert p[8] == m
    rng = np.random.default_rng(5)
    n = 60 * m
    vs = 0.05 * np.sin(np.arange(n) * 0.3 / m) + 1e-3 * rng.normal(size=n)
    refs = 1e-6 * np.sin(np.arange(n) * 0.05 / m)
    outs, states = run_step(p, sensorless_init_state(p), refs, vs)
    v_prev = np.concatenate(([0.0], states[:-1, S_VPREV]))
    held_v = (v_prev - vs)[::m]
    first = model.spec.first_index
    want = model.predict(np.concatenate((np.zeros(first), held_v)))[first:]
    np.testing.assert_allclose(outs[::m, OUT_AUX], want, rtol=1e-12, atol=1e-22)
    np.testing.assert_array_equal(outs[:, OUT_AUX], np.repeat(outs[::m, OUT_AUX], m))
    assert np.ptp(want) > 1e-8


def test_drive_class_validation(small_model):
    model = small_model[0]
    twin = ph.Twin(TUBE)
    with pytest.raises(PiezoValueError, match="estimator"):
        SensorlessDrive("kalman")
    with pytest.raises(PiezoValueError, match="model"):
        SensorlessDrive("fused")
    with pytest.raises(PiezoTypeError, match="model"):
        SensorlessDrive("ann", model=object())
    with pytest.raises(PiezoValueError, match=r"model.dt: expected a whole multiple of the loop period Ts = 0.0003 s, got 0.001 s"):
        SensorlessDrive("fused", model=model).params(twin, 3e-4)
    with pytest.raises(PiezoValueError, match="model.dt"):
        SensorlessDrive("fused", model=model).params(twin, 2e-3)
    p = SensorlessDrive("fused", model=model).params(twin, 1e-5)
    assert p[8] == 100 and p.size > P_MODEL
    assert SensorlessDrive("gdcde").params(twin, 1e-5).size == P_MODEL


# ----------------------------------------------------------------------------- the loop on the twin

def ideal_tube(rs=50e3):
    return ph.Twin(TUBE, {"sensing.sensing_resistor": rs, "amplifier.output_resistance": 0.0,
                          "sensing.adc_input_resistance": 1e15}).ideal_capacitor()


def test_inverted_x_minus_and_grounded_y():
    """x+ gets V_i, x- gets -V_i, y+ and y- are grounded: x = g (V+ - V-) = 2 g V_i, y = 0."""
    twin = ideal_tube()
    cp = twin.compile(1e-5)
    np.testing.assert_array_equal(cp.signs, [1.0, -1.0, 0.0, 0.0])
    drive = SensorlessDrive("gdcde", kc=2e6)
    ref = np.full(20000, 2e-6)    # 0.2 s: the 1.2 kHz bending mode (zeta 0.015) has rung down
    r = simulate(twin, drive, ref, ts=1e-5, seed=None)
    g = twin.derived()["deflection_gain"]
    v = r["v_amp"][-1]
    assert v > 0
    # 1 %: the mechanical rows keep the electrical stiffening T_p^2 / C_p of two electrodes (0.6 %);
    # x- not inverted would give x = 0, x- open or grounded half of it
    assert r["x"][-1] == pytest.approx(2 * g * r["v_piezo"][-1], rel=0.01)
    assert r["x"][-1] > 0
    assert abs(r["y"][-1]) < 1e-15


@pytest.mark.parametrize("kc", [2e7, 4e7])
def test_loop_dc_gain_and_corner_against_eq19(kc):
    """Step of d_r on an ideal 8.5 nF electrode through 50 kOhm: d_hat(inf)/d_r and the time constant of eq 19/20."""
    twin = ideal_tube()
    ts = 2e-7
    drive = SensorlessDrive("gdcde", kc=kc)
    c = twin.derived()["c_free"]
    k = drive.charge_gain(twin)
    corner = tube.loop_corner_rad_s(50e3, c, kc, k)
    tau = 1.0 / corner
    n = int(round(20 * tau / ts))
    step = 0.2e-6                     # V_s starts at Kc d_r = 4 or 8 V, inside the ADC's 10 V
    r = simulate(twin, drive, np.full(n, step), ts=ts, seed=None)
    assert len(r.events) == 0
    dc = tube.loop_dc_gain(50e3, c, kc, k)
    assert dc == pytest.approx(drive.dc_gain(twin), rel=1e-12)
    d = r["drive_aux"]
    # 5e-4: the sampled (rectangle-rule) integral of the first fast samples sets where the loop settles
    assert d[-1] / step == pytest.approx(dc, rel=5e-4)
    # time constant from the 63.2 % crossing of the step response
    t63 = np.interp(1 - math.exp(-1), d / d[-1], r.time)
    assert t63 == pytest.approx(tau, rel=0.02)
