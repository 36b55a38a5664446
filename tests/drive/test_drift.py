"""The drift remedies' step functions against closed forms, the reset's crossing logic and ch5 eq 19."""
import numpy as np
import pytest

from piezohybrid.analysis import drift as adrift
from piezohybrid.analysis import fusion as afusion
from piezohybrid.drive import ChargeMap, FusedDCA
from piezohybrid.drive import drift as D
from piezohybrid.drive import drift_model as DM
from piezohybrid.drive.dca import dca_params
from piezohybrid.errors import PiezoValueError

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


def test_charge_model_step_matches_independent_free_run():
    cm = ChargeMap((1.2, -0.3), (2e-6, -1e-6, 0.5e-6), 1e-7, TS)
    u = np.sin(np.linspace(0, 20, 500)) * 10 + 3
    blk = cm.block()
    p = np.concatenate(([0.0] * 4, blk))
    st = np.concatenate(([0.0] * 2, DM.charge_model_state(blk, u[0])))
    y = np.array([DM.charge_model_step(p, 4, st, 2, uk) for uk in u])
    np.testing.assert_allclose(y, cm.simulate(u), rtol=1e-12)


def _fused(w, every=1, model=None):
    model = model or ChargeMap((), (1.0,), 0.0, TS * every)   # q_model = u: the test sets V_p
    blk = model.block()
    p = DM.fused_params(_dca(), w, blk, every, -1e9, 1e9)
    st = DM.fused_init_state(p, DM.charge_model_state(blk, 0.0))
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
    cm = ChargeMap((0.5,), (1.0,), 0.0, 3 * TS)
    p, st = _fused(0.5, every=3, model=cm)
    out = np.zeros(5)
    u = np.arange(1.0, 10.0)
    held = []
    for k, uk in enumerate(u):
        st[DM.F_S_VO] = uk           # V_s = 0: V_p = uk
        DM.fused_step(st, p, 0.0, 0.0, 0.0, 0.0, out)
        held.append(st[DM.F_S_QM])
    expected = np.repeat(cm.simulate(u[::3] * 1.0)[:3], 3)
    # the model starts at rest at 0 V, not at u[0]: rebuild from rest
    y, ys = 0.0, []
    for uk in u[::3]:
        y = 0.5 * y + uk
        ys.append(y)
    np.testing.assert_allclose(held, np.repeat(ys, 3))
    assert expected.shape == (9,)


def test_fused_clamps_to_the_amplifier_reach():
    blk = ChargeMap((), (0.0,), 0.0, TS).block()
    p = DM.fused_params(_dca(), 1.0, blk, 1, -20.0, 120.0)
    st = DM.fused_init_state(p, DM.charge_model_state(blk))
    out = np.zeros(5)
    DM.fused_step(st, p, 1.0, 0.0, 0.0, 0.0, out)
    assert out[0] == pytest.approx(12.0) and out[4] == 1.0 and st[DM.F_S_VO] == 120.0


def test_fused_refuses_a_model_at_another_interval():
    from piezohybrid import Twin
    d = FusedDCA(ChargeMap((), (1e-6,), 0.0, 1.5e-4), 0.9)
    with pytest.raises(PiezoValueError, match="model.dt"):
        d.params(Twin("nec-ae0505d44h40"), 1e-4)
    with pytest.raises(PiezoValueError, match="w_a"):
        FusedDCA(ChargeMap((), (1e-6,), 0.0, 1e-4), 1.5)


def test_each_remedy_is_registered_with_its_own_step():
    from piezohybrid.drive import DRIVES, LeakyDCA, LowPassBiasDCA, ResetDCA
    from piezohybrid.drive.dca import dca_step
    expected = {LowPassBiasDCA: D.lpf_step, ResetDCA: D.reset_step, LeakyDCA: D.leaky_step,
                FusedDCA: DM.fused_step}
    for cls, step in expected.items():
        assert cls.step is step and DRIVES[cls.name] is cls, cls
    keys = {cls.tag().key for cls in expected} | {DRIVES["dca"].tag().key}
    assert len(keys) == 5 and DRIVES["dca"].step is dca_step
