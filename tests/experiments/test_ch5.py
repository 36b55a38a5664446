"""The ch5 experiments (issue 12) on quick runs: ids, the issue's metric names, the thesis's published
values (REFERENCE.md, ch5 rows), and the behaviour each experiment is there to show.

Expectations are independent of the code under test: the published numbers are typed from the thesis;
the drift claims are physical (an uncorrected integrator of a 0.5 mV offset reaches the amplifier's
rail within seconds, a corrected one never does); the fusion-weight optimum of the simulation and of
eqs 29-31 are two computations of the same thing. Done-when criteria of the issue the twin does not
yet meet are strict xfails that say by how much.
"""
import json

import numpy as np
import pytest

from piezohybrid.analysis import fusion as afusion
from piezohybrid.experiments import ch5, get, ids

CH5_IDS = ("ch5-drift", "ch5-fusion-weight", "ch5-tracking", "ch5-decaying-triangle")
DRIVES = ("dca", "lpf", "reset", "leaky", "fused")


@pytest.fixture(scope="module")
def fusion():
    return get("ch5-fusion-weight").run(quick=True, seed=0)


@pytest.fixture(scope="module")
def tracking():
    return get("ch5-tracking").run(quick=True, seed=0)


@pytest.fixture(scope="module")
def triangle():
    return get("ch5-decaying-triangle").run(quick=True, seed=0)


@pytest.fixture(scope="module")
def drift():
    return ch5.drift(quick=True, seed=0, duration=15.0)


def _json_safe(res):
    back = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert set(back["metrics"]) == set(res.metrics)
    assert set(res.published) <= set(res.metrics)
    return back


def test_ch5_ids_are_registered_in_thesis_order():
    all_ids = ids()
    assert set(CH5_IDS) <= set(all_ids)
    assert min(all_ids.index(e) for e in CH5_IDS) > max(i for i, e in enumerate(all_ids) if e.startswith("ch4-"))


def test_ch5_fusion_weight_names_and_published_values(fusion):
    m, pub = fusion.metrics, fusion.published
    assert {"w_a_optimal", "mse_optimal_c2", "mse_model_alone_c2", "mse_ratio_model_over_fused"} <= set(m)
    # the thesis's printed values and what eqs 29-31 give with its own statistics (REFERENCE.md, ch5)
    assert pub["w_a_optimal"] == 0.9460 and pub["mse_optimal_c2"] == 4.76e-13
    assert pub["mse_model_alone_c2"] == 1.16e-10 and pub["mse_ratio_model_over_fused"] == 243.0
    assert pub["w_a_optimal_thesis_stats"] == pytest.approx(0.996, abs=5e-4)
    assert pub["mse_optimal_thesis_stats_c2"] == pytest.approx(4.1e-14, rel=0.02)
    assert m["w_a_optimal_thesis_stats"] == pytest.approx(pub["w_a_optimal_thesis_stats"], abs=1e-4)
    grid = np.asarray(fusion.params["w_grid"])
    assert np.asarray(fusion.params["mse_eq_c2"]).shape == grid.shape == np.asarray(fusion.params["mse_sim_c2"]).shape
    _json_safe(fusion)


def test_ch5_fusion_weight_model_alone_is_worse_and_optima_agree(fusion):
    m = fusion.metrics
    assert m["mse_ratio_model_over_fused"] >= 10.0
    assert abs(m["w_a_optimal"] - m["w_a_optimal_simulated_grid"]) <= 0.01
    # eqs 29-31 with the measured statistics: the optimum is a minimum of the same formula
    st = {k: m[f"{k}_{u}"] for k, u in (("mu1", "a"), ("sigma1", "a"), ("mu2", "c"), ("sigma2", "c"))}
    w, mse = afusion.optimal_fusion_weight(ch5.TS, **st)
    assert (w, mse) == pytest.approx((m["w_a_optimal"], m["mse_optimal_c2"]), rel=1e-9)


@pytest.mark.xfail(strict=True, reason="eqs 29-31 assume white, independent errors; the twin's model error "
                   "follows the 10 Hz loop: the simulated MSE departs by 44 % below w_a = 0.999 (quick, seed 0), "
                   "eq 19 on the recorded errors by 13 % (the test below)")
def test_ch5_fusion_weight_simulation_agrees_with_eqs_within_20pct(fusion):
    assert fusion.metrics["mse_eq_vs_sim_max_rel_diff_below_0p999"] <= 0.2


def test_ch5_drift_plain_dca_rails_and_the_fused_drive_does_not(drift):
    m = drift.metrics
    for d in DRIVES:
        assert {f"drift_um_per_min_{d}", f"time_to_rail_s_{d}", f"mae_pct_{d}"} <= set(m), d
    # 0.5 mV on R_T = 55 Ohm integrates 9 uA: the charge of the stack's range in a few seconds
    assert m["time_to_rail_s_dca"] is not None and m["time_to_rail_s_dca"] < 15.0
    for d in ("reset", "fused", "lpf", "leaky"):
        assert m[f"time_to_rail_s_{d}"] is None, d
    assert abs(m["drift_um_per_min_fused"]) < 0.1 * abs(m["drift_um_per_min_dca"])
    assert m["mae_pct_fused"] < m["mae_pct_dca"]
    back = _json_safe(drift)
    assert back["metrics"]["time_to_rail_s_fused"] is None


def test_ch5_tracking_names_and_fused_beats_the_model_at_1_and_100hz(tracking):
    m = tracking.metrics
    for f in ("f1", "f10", "f100"):
        assert {f"mae_pct_model_{f}", f"mae_pct_fused_{f}"} <= set(m), f
    assert m["mae_pct_fused_f1"] < m["mae_pct_model_f1"]
    assert m["mae_pct_fused_f100"] < m["mae_pct_model_f100"]
    _json_safe(tracking)


def test_ch5_tracking_100hz_floor_of_any_charge_drive(tracking):
    # a charge drive controls charge, not strain: the plain DCA on the offset-free twin measures the
    # charge-to-displacement error, and the fused drive (a charge drive too) does not go below it
    m = tracking.metrics
    assert m["mae_pct_dca_no_offset_f100"] > 1.5
    assert m["mae_pct_fused_f100"] >= 0.95 * m["mae_pct_dca_no_offset_f100"]


@pytest.mark.xfail(strict=True, reason="fused MAE 2.8/2.2/5.3 % at 1/10/100 Hz (quick, seed 0); at 100 Hz the "
                   "plain DCA without any ADC offset already makes 5.2 % (the twin's charge-to-strain phase lag), "
                   "a floor no charge drive goes below")
def test_ch5_tracking_fused_within_1p5pct_at_every_frequency(tracking):
    assert all(tracking.metrics[f"mae_pct_fused_{f}"] <= 1.5 for f in ("f1", "f10", "f100"))


def test_ch5_decaying_triangle_names_and_first_second(triangle):
    m = triangle.metrics
    assert {"mae_pct_dca_only", "mae_pct_model_only", "mae_pct_fused", "final_offset_um_dca_only",
            "final_offset_um_fused"} <= set(m)
    assert m["mae_pct_first_1s_fused"] <= m["mae_pct_first_1s_dca_only"]
    # the DCA alone drifts with the offset; the fused drive stays near the reference
    assert abs(m["final_offset_um_fused"]) < abs(m["final_offset_um_dca_only"])
    _json_safe(triangle)


@pytest.mark.xfail(strict=True, reason="the model alone is better than the fused drive after the first second "
                   "on the twin (quick, seed 0: whole-run MAE 2.40 % fused vs 1.55 % model; final offset -0.215 vs "
                   "-0.012 um): the fused drive keeps the DCA's integrated ADC offset, leaked over Ts / (1 - w_a) "
                   "= 0.9 s, and eqs 29-31 (white errors) put w_a near 1")
def test_ch5_decaying_triangle_fused_better_than_model_throughout(triangle):
    assert triangle.metrics["fused_better_than_model_every_second"] == 1.0


def test_ch5_eq19_on_white_errors_matches_eqs_29_31():
    # eq 19 run on white errors of known statistics has the stationary MSE eqs 29-31 give in closed form
    rng = np.random.default_rng(1)
    n, st = 400_000, {"mu1": 2e-5, "sigma1": 3e-4, "mu2": -1e-6, "sigma2": 4e-6}
    e_i = rng.normal(st["mu1"], st["sigma1"], n)
    e_m = rng.normal(st["mu2"], st["sigma2"], n)
    keep = np.arange(n) >= n // 2
    for w in (0.5, 0.99, 0.999):
        mse = afusion.fusion_error_stats(w, ch5.TS, **st)[2]
        assert ch5.eq19_mse(w, ch5.TS, e_i, e_m, keep) == pytest.approx(mse, rel=0.03), w


def test_ch5_fusion_weight_eq19_on_recorded_errors_follows_the_simulation(fusion):
    # the gap of eqs 29-31 is the errors' colour: eq 19 on the twin's recorded errors follows the simulation
    m = fusion.metrics
    assert m["mse_eq19_recorded_vs_sim_max_rel_diff_below_0p999"] <= 0.2
    assert m["mse_eq19_recorded_vs_sim_max_rel_diff_below_0p999"] < m["mse_eq_vs_sim_max_rel_diff_below_0p999"]
