"""Voltage drops, ch2 baselines, ch5 fusion statistics and ch6 tube loop."""
import dataclasses
import math

import control
import numpy as np
import pytest

from piezohybrid.analysis import baselines, drops, fusion, tube
from piezohybrid.errors import PiezoValueError

C_STACK = 3.4e-6
C_TUBE = 8.5e-9


# ----------------------------------------------------------------------------- drops

def test_dca_drop_phasor_closed_form():
    r, c, f, vp = 55.0, C_STACK, 75.0, 20.0
    x = 2 * math.pi * f * r * c
    d = drops.dca_drop(r, c, f, vp)
    assert d.volts == pytest.approx(x * vp, rel=1e-12)
    assert d.percent == pytest.approx(100 * x / math.sqrt(1 + x * x), rel=1e-12)
    assert d.percent < 100 * d.volts / vp  # the drop is in quadrature: |V_driver| > V_p


@pytest.mark.parametrize("freq,published_pct", [(75.0, 8.8), (10.0, 1.2)])
def test_dca_drop_percent_matches_ch5_table2(freq, published_pct):
    # ch5 Table 2, DCA with Rs = 55 Ohm on the 3.4 uF stack; the percentage does not depend on V_p.
    d = drops.dca_drop(55.0, C_STACK, freq, 20.0)
    assert d.percent == pytest.approx(published_pct, abs=0.05)


def test_series_capacitor_drops():
    d = drops.capacitor_insertion_drop(1e-6, C_STACK, 20.0)
    assert d.volts == pytest.approx(20.0 * C_STACK / 1e-6)
    a = baselines.capacitor_insertion_ratio(1e-6, C_STACK)
    assert d.percent == pytest.approx(100 * (1 - a), rel=1e-12)
    # The charge amplifier's series sensing capacitor obeys the same algebra.
    g = drops.charge_amplifier_drop(30e-6, C_STACK, 20.0)
    assert g.percent == pytest.approx(100 * C_STACK / (30e-6 + C_STACK), rel=1e-12)
    assert g.percent < d.percent  # larger capacitor, smaller drop


def test_voltage_drop_is_frozen():
    d = drops.dca_drop(50.0, C_STACK, 1.0, 10.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        d.volts = 0.0


@pytest.mark.parametrize("fn,args", [
    (drops.dca_drop, (0.0, C_STACK, 1.0, 1.0)),
    (drops.dca_drop, (50.0, C_STACK, 0.0, 1.0)),
    (drops.capacitor_insertion_drop, (1e-6, -C_STACK, 1.0)),
    (drops.charge_amplifier_drop, (1e-6, C_STACK, math.nan)),
])
def test_drop_bad_inputs(fn, args):
    with pytest.raises(PiezoValueError):
        fn(*args)


# ----------------------------------------------------------------------------- baselines

def test_capacitor_insertion_ratio():
    assert baselines.capacitor_insertion_ratio(1e-6, 1e-6) == pytest.approx(0.5)
    assert baselines.capacitor_insertion_ratio(1e-6, C_STACK) == pytest.approx(1 / 4.4)


def test_dc_feedback_charge_amplifier_tf():
    cs, cp, r1 = 30e-6, C_STACK, 1e6
    g = baselines.dc_feedback_charge_amplifier(cs, cp, r1)
    wc = baselines.dc_feedback_corner(cp, r1)
    assert wc == pytest.approx(1 / (r1 * cp))
    np.testing.assert_allclose(g.poles(), [-wc], rtol=1e-12)
    assert abs(g(1j * 1e6 * wc)) == pytest.approx(cs, rel=1e-6)         # high-frequency gain C_s
    assert abs(g(1j * wc)) == pytest.approx(cs / math.sqrt(2), rel=1e-12)  # -3 dB at the corner
    assert abs(g(0.0)) == 0.0                                            # no DC charge gain


def test_dc_feedback_low_frequency_gain():
    assert baselines.dc_feedback_low_frequency_gain(2e6, 1e5) == pytest.approx(20.0)


def test_leakage_highpass():
    fc = baselines.leakage_highpass_corner_hz(5e6, C_STACK)
    assert fc == pytest.approx(1 / (2 * math.pi * 5e6 * C_STACK))
    assert 9e-3 < fc < 9.6e-3
    g = baselines.leakage_highpass_tf(5e6, C_STACK)
    assert abs(g(2j * math.pi * fc)) == pytest.approx(1 / math.sqrt(2), rel=1e-12)


def test_baselines_bad_inputs():
    with pytest.raises(PiezoValueError):
        baselines.dc_feedback_corner(C_STACK, 0.0)
    with pytest.raises(PiezoValueError):
        baselines.leakage_highpass_corner_hz(-1.0, C_STACK)


# ----------------------------------------------------------------------------- fusion

STATS = fusion.THESIS_CH5_STATS


def test_fusion_model_alone_matches_thesis():
    mean, var, mse = fusion.fusion_error_stats(0.0, **STATS)
    assert mean == pytest.approx(STATS["mu2"])
    assert var == pytest.approx(STATS["sigma2"] ** 2)
    assert mse == pytest.approx(fusion.THESIS_CH5_PRINTED["mse_model_alone"], rel=1e-3)


def test_fusion_stats_match_monte_carlo_of_eq19():
    # Simulate e[k] = w e[k-1] + w Ts eI[k] + (1 - w) em[k] (ch5 eq 19) with Gaussian errors.
    w, ts, mu1, s1, mu2, s2 = 0.8, 1e-2, 0.3, 0.5, -0.01, 0.02
    rng = np.random.default_rng(7)
    n = 200_000
    ei = rng.normal(mu1, s1, n)
    em = rng.normal(mu2, s2, n)
    drive = w * ts * ei + (1 - w) * em
    e = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc = w * acc + drive[i]
        e[i] = acc
    e = e[1000:]
    mean, var, mse = fusion.fusion_error_stats(w, ts, mu1, s1, mu2, s2)
    assert np.mean(e) == pytest.approx(mean, rel=0.02)
    assert np.var(e) == pytest.approx(var, rel=0.03)
    assert np.mean(e ** 2) == pytest.approx(mse, rel=0.03)


def test_optimal_weight_with_thesis_statistics():
    w, mse = fusion.optimal_fusion_weight(**STATS)
    assert w == pytest.approx(0.995917, abs=2e-6)
    assert mse == pytest.approx(4.0565e-14, rel=1e-3)
    # The printed optimum (0.9460, 4.76e-13) is not the minimum of eqs 29-31.
    assert fusion.fusion_error_stats(0.9460, **STATS)[2] > 100 * mse


def test_optimal_weight_beats_a_fine_grid():
    grid = np.concatenate([np.linspace(0, 0.999, 20001), 1 - np.logspace(-3, -9, 20001)])
    for stats in (STATS, dict(ts=1e-3, mu1=0.0, sigma1=1e-3, mu2=0.0, sigma2=1e-6),
                  dict(ts=1e-3, mu1=2e-3, sigma1=1e-4, mu2=5e-6, sigma2=1e-6)):
        w, mse = fusion.optimal_fusion_weight(**stats)
        best = min(fusion.fusion_error_stats(g, **stats)[2] for g in grid)
        assert mse <= best * (1 + 1e-9)
        assert mse == pytest.approx(fusion.fusion_error_stats(w, **stats)[2], rel=1e-12)


def test_printed_eq32_is_not_eqs_29_31():
    w = 0.9
    assert fusion.printed_eq32_mse(w) != pytest.approx(fusion.fusion_error_stats(w, **STATS)[2], rel=0.1)


def test_fusion_bad_inputs():
    with pytest.raises(PiezoValueError, match="w_a"):
        fusion.fusion_error_stats(1.0, **STATS)
    with pytest.raises(PiezoValueError, match="w_a"):
        fusion.fusion_error_stats(-0.1, **STATS)
    with pytest.raises(PiezoValueError, match="sigma1"):
        fusion.optimal_fusion_weight(1e-4, 0.0, -1.0, 0.0, 1.0)
    with pytest.raises(PiezoValueError, match="ts"):
        fusion.optimal_fusion_weight(0.0, 0.0, 1.0, 0.0, 1.0)


# ----------------------------------------------------------------------------- tube

def test_loop_corner_thesis_value():
    wc = tube.loop_corner_rad_s(50e3, C_TUBE)
    assert wc == pytest.approx(2352.94, abs=0.01)
    assert wc / (2 * math.pi) == pytest.approx(374.5, abs=0.05)


def test_gdcde_loop_tf_pole_and_dc_gain():
    rs, kc, k = 20e3, 2.3e8, 1.2e-3  # Kc = 230 V/um; K [m/C]
    g = tube.gdcde_loop_tf(rs, C_TUBE, kc, k)
    np.testing.assert_allclose(g.poles(), [-tube.loop_corner_rad_s(rs, C_TUBE, kc, k)], rtol=1e-12)
    x = kc * k * C_TUBE
    assert float(np.real(control.dcgain(g))) == pytest.approx(x / (1 + x), rel=1e-12)
    # ch6 eq 18 rearranged: ((Rs C s + 1)/(K C) + Kc) d = Kc d_r at an arbitrary s.
    s = 3j * 1e3
    lhs = ((rs * C_TUBE * s + 1) / (k * C_TUBE) + kc) * g(s)
    assert abs(lhs - kc) < 1e-9 * kc


def test_complementary_filters_sum_to_one():
    hpf, lpf = tube.complementary_filters(tube.THESIS_WC_RAD_S)
    total = control.minreal(hpf + lpf, verbose=False)
    assert total.poles().size == 0
    assert float(np.real(control.dcgain(total))) == pytest.approx(1.0)
    w = np.logspace(-3, 3, 25)
    np.testing.assert_allclose(hpf(1j * w) + lpf(1j * w), 1.0, atol=1e-12)
    assert abs(lpf(0.0)) == pytest.approx(1.0) and abs(hpf(0.0)) == 0.0
    assert abs(hpf(1j * math.pi)) == pytest.approx(1 / math.sqrt(2))


def test_tube_bad_inputs():
    with pytest.raises(PiezoValueError, match="rs"):
        tube.loop_corner_rad_s(0.0, C_TUBE)
    with pytest.raises(PiezoValueError, match="kc"):
        tube.gdcde_loop_tf(50e3, C_TUBE, -1.0, 1.0)
    with pytest.raises(PiezoValueError, match="wc"):
        tube.complementary_filters(0.0)


def test_tube_negative_charge_gain_is_rejected():
    """K [m/C] >= 0 like Kc: a negative gain would flip the loop's feedback sign."""
    with pytest.raises(PiezoValueError, match=r"^k: "):
        tube.loop_corner_rad_s(50e3, C_TUBE, 2.3e8, -1e-3)
    with pytest.raises(PiezoValueError, match=r"^k: "):
        tube.gdcde_loop_tf(50e3, C_TUBE, 2.3e8, -1e-3)
    assert tube.loop_corner_rad_s(50e3, C_TUBE, 2.3e8, 0.0) == pytest.approx(1 / (50e3 * C_TUBE))
