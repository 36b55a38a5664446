"""The drift remedies' step functions against closed forms, the reset's crossing logic and ch5 eq 19."""
import numpy as np
import pytest

from piezohybrid.analysis import drift as adrift
from piezohybrid.analysis import fusion as afusion
from piezohybrid.drive import FusedDCA
from piezohybrid.drive import drift as D
from piezohybrid.drive import drift_model as DM
from piezohybrid.drive.dca import dca_params
from piezohybrid.errors import PiezoValueError
from piezohybrid.ident import NarxModel, NarxSpec, kernel
from piezohybrid.ident.arx import ARX

TS = 1e-4
RT = 55.0
K = 8e5
G = 10.0


def _dca():
    return dca_params(K, RT, TS, G)


def _run(step, state, params, refs, vss):
    out = np.zeros(5)
    qs, dacs = [], []
    for r, v in zip(refs, vss):
        step(state, params, r, v, 0.0, 0.0, out)
        qs.append(out[3])
        dacs.append(out[0])
    return np.array(qs), np.array(dacs)


def test_lpf_constant_offset_matches_closed_form():
    v0, fc, n = 1e-3, 2.0, 20000
    p = D.lpf_params(_dca(), fc)
    a = 1.0 - np.exp(-2 * np.pi * fc * TS)
    q, _ = _run(D.lpf_step, D.lpf_init_state(p), p, np.zeros(n), np.full(n, v0))
    k = np.arange(1, n + 1)
    expected = TS * v0 / RT * (1 - a) * (1 - (1 - a) ** k) / a
    np.testing.assert_allclose(q, expected, rtol=1e-9, atol=1e-18)
    assert q[-1] == pytest.approx(adrift.lpf_offset_charge(v0, RT, TS, fc), rel=1e-6)
    # a plain integrator would have ramped to n Ts v0 / R_T
    assert q[-1] < 0.1 * n * TS * v0 / RT


def test_leaky_constant_offset_matches_closed_form():
    v0, eps, n = -2e-3, 5.0, 20000
    p = D.leaky_params(_dca(), eps)
    a = np.exp(-eps * TS)
    q, _ = _run(D.leaky_step, np.array([0.0]), p, np.zeros(n), np.full(n, v0))
    k = np.arange(1, n + 1)
    np.testing.assert_allclose(q, TS * v0 / RT * (1 - a ** k) / (1 - a), rtol=1e-9)
    assert q[-1] == pytest.approx(adrift.leaky_offset_charge(v0, RT, TS, eps), rel=1e-4)


def test_lpf_and_leaky_command_is_the_dca_law():
    p = D.leaky_params(_dca(), 1.0)
    q, dac = _run(D.leaky_step, np.array([0.0]), p, [2e-6, 3e-6], [0.01, 0.02])
    np.testing.assert_allclose(dac, K * (np.array([2e-6, 3e-6]) - q) / G, rtol=1e-12)


def test_reset_crossing_logic():
    level, g = 1e-6, 0.9
    p = D.reset_params(_dca(), level, g)
    st = D.reset_init_state(p)
    refs = np.array([0.0, 0.5, 1.5, 2.0, 1.5, 1.0, 0.5, 0.5, 1.0, 1.0, 1.2]) * 1e-6
    vs = np.full(refs.size, 1e-3)
    inc = TS * 1e-3 / RT
    q, _ = _run(D.reset_step, st, p, refs, vs)
    # crossings: 0.5 -> 1.5 (sample 2), 1.5 -> 1.0 lands on the level (5), 1.0 -> 0.5 leaves it (not a crossing),
    # 0.5 -> 1.0 lands again (8); 1.0 -> 1.0 and 1.0 -> 1.2 are not crossings
    resets = {2, 5, 8}
    expected = np.empty(refs.size)
    acc = 0.0
    for k in range(refs.size):
        acc = g * refs[k - 1] if k in resets else acc + inc
        expected[k] = acc
    np.testing.assert_allclose(q, expected, rtol=1e-12)
    assert st[D.R_S_COUNT] == 3


def _arx(a, b, dt=TS, n=400, seed=0):
    """A fitted ARX NarxModel of y[k] = sum a_i y[k-i] + sum b_j u[k-j] (exact data, no normaliser), V in, C out."""
    rng = np.random.default_rng(seed)
    u = rng.normal(0.0, 1.0, n)
    y = np.zeros(n)
    for k in range(n):
        y[k] = sum(bj * u[k - j] for j, bj in enumerate(b) if k - j >= 0) \
            + sum(ai * y[k - 1 - i] for i, ai in enumerate(a) if k - 1 - i >= 0)
    spec = NarxSpec(input_lags=len(b) - 1, output_lags=len(a), delay=0)
    model = NarxModel(spec, ARX(fit_intercept=False), dt=dt, normalise=None).fit(u, y)
    return model.set_signals("v_piezo", "V", "charge", "C")


def _fused(w, every=1, model=None):
    model = model or _arx((), (1.0,), TS * every)   # q_model = u: the test sets V_p
    pp, ps = kernel.pack(model)
    p = DM.fused_params(_dca(), w, pp, every, -1e9, 1e9)
    st = DM.fused_init_state(p, ps)
    return p, st


def _inject(w, e_i, e_m, i_true):
    """Drive fused_step with V_s = R_T (I + e_I) and a model that returns q_actual + e_m; returns e_qopt."""
    p, st = _fused(w)
    out = np.zeros(5)
    q_act = np.cumsum(i_true) * TS
    err = np.empty(e_i.size)
    for k in range(e_i.size):
        vs = RT * (i_true[k] + e_i[k])
        st[DM.F_S_VO] = q_act[k] + e_m[k] + vs        # so that V_p = V_o - V_s = q_actual + e_m
        DM.fused_step(st, p, 0.0, vs, 0.0, 0.0, out)
        err[k] = out[3] - q_act[k]
    return err


def test_fused_error_follows_eq19_exactly():
    rng = np.random.default_rng(1)
    n, w = 3000, 0.98
    e_i = rng.normal(1e-5, 3e-4, n)
    e_m = rng.normal(-1e-5, 4e-6, n)
    i_true = 1e-3 * np.sin(np.arange(n) * 0.01)
    err = _inject(w, e_i, e_m, i_true)
    ref = np.empty(n)
    prev = 0.0
    for k in range(n):
        prev = w * prev + w * TS * e_i[k] + (1 - w) * e_m[k]     # ch5 eq 19
        ref[k] = prev
    np.testing.assert_allclose(err, ref, rtol=1e-7, atol=1e-15)


def test_fused_error_statistics_match_eqs_29_30():
    rng = np.random.default_rng(2)
    n, w = 120000, 0.995
    mu1, s1, mu2, s2 = 2e-5, 3e-4, -1e-5, 4e-6
    err = _inject(w, rng.normal(mu1, s1, n), rng.normal(mu2, s2, n), np.zeros(n))[5000:]
    mean, var, _ = afusion.fusion_error_stats(w, TS, mu1, s1, mu2, s2)
    assert np.mean(err) == pytest.approx(mean, rel=0.03)
    assert np.var(err) == pytest.approx(var, rel=0.2)


def test_fused_weight_optimum_agrees_with_optimal_fusion_weight():
    rng = np.random.default_rng(3)
    mu1, s1, mu2, s2 = 1e-4, 1e-3, 2e-6, 5e-6
    w_opt, _ = afusion.optimal_fusion_weight(TS, mu1, s1, mu2, s2)
    grid = np.array([w_opt - 0.03, w_opt - 0.01, w_opt, min(w_opt + 0.005, 0.9995)])
    n = 40000
    e_i, e_m = rng.normal(mu1, s1, n), rng.normal(mu2, s2, n)
    mse = [np.mean(_inject(w, e_i, e_m, np.zeros(n))[4000:] ** 2) for w in grid]
    assert int(np.argmin(mse)) == 2


def test_fused_model_held_between_updates():
    p, st = _fused(0.5, every=3, model=_arx((0.5,), (1.0,), 3 * TS))
    out = np.zeros(5)
    u = np.arange(1.0, 10.0)
    held = []
    for uk in u:
        st[DM.F_S_VO] = uk           # V_s = 0: V_p = uk
        DM.fused_step(st, p, 0.0, 0.0, 0.0, 0.0, out)
        held.append(st[DM.F_S_QM])
    y, ys = 0.0, []                  # the model from rest, updated at samples 0, 3, 6
    for uk in u[::3]:
        y = 0.5 * y + uk
        ys.append(y)
    np.testing.assert_allclose(held, np.repeat(ys, 3), rtol=1e-9)


def test_fused_clamps_to_the_amplifier_reach():
    pp, ps = kernel.pack(_arx((), (1.0,)))
    p = DM.fused_params(_dca(), 1.0, pp, 1, -20.0, 120.0)
    st = DM.fused_init_state(p, ps)
    out = np.zeros(5)
    DM.fused_step(st, p, 1.0, 0.0, 0.0, 0.0, out)
    assert out[0] == pytest.approx(12.0) and out[4] == 1.0 and st[DM.F_S_VO] == 120.0


def test_fused_refuses_a_model_at_another_interval_or_of_other_signals():
    from piezohybrid import Twin
    d = FusedDCA(_arx((), (1.0,), 1.5e-4), 0.9)
    with pytest.raises(PiezoValueError, match="model.dt"):
        d.params(Twin("nec-ae0505d44h40"), 1e-4)
    with pytest.raises(PiezoValueError, match="w_a"):
        FusedDCA(_arx((), (1.0,)), 1.5)
    with pytest.raises(PiezoValueError, match="model.input_unit"):
        FusedDCA(_arx((), (1.0,)).set_signals("current", "A", "charge", "C"), 0.9)
    with pytest.raises(PiezoValueError, match="model.output_unit"):
        FusedDCA(_arx((), (1.0,)).set_signals("v_piezo", "V", "x", "m"), 0.9)


def test_each_remedy_is_registered_with_its_own_step():
    from piezohybrid.drive import DRIVES, LeakyDCA, LowPassBiasDCA, ResetDCA
    from piezohybrid.drive.dca import dca_step
    expected = {LowPassBiasDCA: D.lpf_step, ResetDCA: D.reset_step, LeakyDCA: D.leaky_step,
                FusedDCA: DM.fused_step}
    for cls, step in expected.items():
        assert cls.step is step and DRIVES[cls.name] is cls, cls
    keys = {cls.tag().key for cls in expected} | {DRIVES["dca"].tag().key}
    assert len(keys) == 5 and DRIVES["dca"].step is dca_step


@pytest.fixture(scope="module")
def charge_models():
    """An ARX and a semi-linear ANN charge model (V_p -> measured charge) fitted on a short twin chirp."""
    from piezohybrid import Twin
    from piezohybrid.drive import VoltageDrive
    from piezohybrid import signals as sg
    from piezohybrid.engine.runner import simulate
    from piezohybrid.experiments.ch5 import dsp_records
    from piezohybrid.ident.semilinear import SemiLinearANN
    tw = Twin("nec-ae0505d44h40").with_mechanisms(quantization=False)
    v = sg.chirp(0.6, TS, 1.0, 100.0, 20.0, offset=15.0)
    res = simulate(tw, VoltageDrive(), v, ts=TS, seed=None)
    vp, q = dsp_records(res, TS, 0.0, 1, tw.value("amplifier.gain"), tw.derived()["r_total"])
    spec = NarxSpec(input_lags=2, output_lags=2, delay=0)
    models = {"arx": NarxModel(spec, ARX(), dt=TS).fit(vp, q),
              "semilinear": NarxModel(spec, SemiLinearANN(n_sigmoid=3, max_epochs=15, seed=0), dt=TS).fit(vp, q)}
    return tw, {k: m.set_signals("v_piezo", "V", "charge", "C") for k, m in models.items()}


@pytest.mark.parametrize("kind", ["arx", "semilinear"])
def test_in_loop_model_is_the_models_own_free_run(charge_models, kind):
    """With w_a = 0 the drive's charge is its model's: on the twin it equals NarxModel.predict's free run
    (from rest) on the piezo voltage the DSP computed, V_p[k] = G dac[k-1] - V_s[k]."""
    from piezohybrid import signals as sg
    from piezohybrid.engine.runner import simulate
    from piezohybrid.experiments.ch5 import dsp_records
    tw, models = charge_models
    model = models[kind]
    d = FusedDCA(model, 0.0)
    x = sg.sine(0.15, TS, 10.0, 2.5e-6, offset=2.5e-6, phase=-np.pi / 2)
    res = simulate(tw, d, d.reference_from_displacement(tw, x, TS), ts=TS, seed=None)
    vp, _ = dsp_records(res, TS, 0.0, 1, tw.value("amplifier.gain"), tw.derived()["r_total"])
    first = model.spec.first_index
    free = model.predict(np.concatenate((np.zeros(first), vp)))[first:]
    assert np.ptp(free) > 1e-7        # the model moved (charge of a few um)
    np.testing.assert_allclose(res["drive_aux"], free, rtol=1e-9, atol=1e-15)
