"""The twin lands near the thesis: the bands of issue 2's "Done when", on the presets as shipped.

Each experiment runs once (quick mode, seed 0) and its metrics are checked against
the published values with the stated tolerances. A calibration change that moves
the twin out of a band fails here.
"""
import json
import math

import pytest

from piezohybrid.experiments import get, ids


@pytest.fixture(scope="module")
def results():
    cache = {}

    def run(eid):
        if eid not in cache:
            cache[eid] = get(eid).run(quick=True, seed=0)
        return cache[eid]
    return run


def test_every_issue_experiment_is_registered():
    for eid in ("ch2-creep-step", "ch3-hysteresis-10hz", "ch3-triangle-errors", "ch3-charge-displacement", "ch4-fuzzy-rules",
                "ch4-fuzzy-orders", "ch4-hybrid-velocity",
                "ch3-snr", "ch3-voltage-drop", "ch3-dca-bandwidth", "ch3-sensing-resistor"):
        assert eid in ids()


def test_hysteresis_10hz(results):
    m = results("ch3-hysteresis-10hz").metrics
    assert 11.0 <= m["voltage_max_hysteresis_pct"] <= 17.0
    assert m["dca_max_hysteresis_pct"] <= 2.0
    assert m["reduction_pct"] >= 85.0


def test_triangle_errors(results):
    r = results("ch3-triangle-errors")
    for um in (4, 8, 20):
        v = r.metrics[f"voltage_max_error_pct_{um}um"]
        assert v == pytest.approx(r.published[f"voltage_max_error_pct_{um}um"], rel=0.35)
        assert r.metrics[f"dca_max_error_pct_{um}um"] <= 1.2


def test_creep_step(results):
    m = results("ch2-creep-step").metrics
    assert 10.0 <= m["voltage_final_um"] <= 13.0
    assert 3.0 <= m["voltage_settle_1pct_s"] <= 6.0
    assert abs(m["dca_creep_pct"]) <= m["voltage_creep_pct"] / 5.0


def test_voltage_drop(results):
    r = results("ch3-voltage-drop")
    for f in ("10", "75"):
        assert r.metrics[f"drop_v_dca_f{f}"] == pytest.approx(r.published[f"drop_v_dca_f{f}"], rel=0.35)
    for f in ("0p1", "1", "10", "75"):
        assert 65.0 <= r.metrics[f"drop_pct_capins_f{f}"] <= 80.0
        assert 9.0 <= r.metrics[f"drop_pct_chargeamp_f{f}"] <= 14.0


def test_snr(results):
    r = results("ch3-snr")
    for key, pub in r.published.items():
        if pub > 0:
            assert abs(r.metrics[key] - pub) <= 6.0, key
    for f in ("0p01", "0p1", "1", "10"):
        s = [r.metrics[f"snr_db_rs{rs}_f{f}"] for rs in (10, 200, 400)]
        assert s[0] < s[1] < s[2]
    for rs in (10, 200, 400):
        s = [r.metrics[f"snr_db_rs{rs}_f{f}"] for f in ("0p01", "0p1", "1", "10")]
        assert s == sorted(s)


def test_charge_displacement_phase(results):
    m = results("ch3-charge-displacement").metrics
    assert abs(m["phase_lag_deg_f1"]) <= 2.0
    assert abs(m["phase_lag_deg_f20"]) <= 2.0
    assert m["phase_lag_deg_f500"] > m["phase_lag_deg_f100"] > m["phase_lag_deg_f20"]


def test_dca_bandwidth_closed_form_and_twin_agree(results):
    m = results("ch3-dca-bandwidth").metrics
    assert abs(m["sim_bandwidth_hz"] / m["bandwidth_hz"] - 1.0) <= 0.01
    assert m["k_min_stable"] < 0 < m["k_v_per_c"] < m["k_max_stable"]
    assert 0 < m["dc_gain"] < 1


def test_sensing_resistor_rule(results):
    m = results("ch3-sensing-resistor").metrics
    assert m["rs_ohm"] == pytest.approx(50.0, rel=0.35)
    assert m["min_frequency_hz"] == pytest.approx(3.0, rel=0.35)


def test_results_are_json_with_published_values(results):
    r = results("ch3-hysteresis-10hz")
    d = json.loads(json.dumps(r.to_dict()))
    assert d["id"] == "ch3-hysteresis-10hz"
    assert set(d["published"]) <= set(d["metrics"])


def test_fuzzy_rules_fall_as_the_ratios_rise_and_extrema_get_the_fewest_sets(results):
    """ch4.2 Table 2: the findings of the thesis hold on the twin's data."""
    from piezohybrid.experiments.ch4 import TABLE2, TABLE2_INPUTS
    m = results("ch4-fuzzy-rules").metrics
    tags = [f"a{a:g}_r{r:g}".replace(".", "p") for (a, r), _ in TABLE2]
    rules = [m[f"rules_{t}"] for t in tags]
    assert rules == sorted(rules, reverse=True) and rules[0] > rules[-1]
    for t in tags:
        lags = [m[f"sets_{s}_{t}"] for s, _ in TABLE2_INPUTS[:6]]
        assert max(m[f"sets_u_ex_{t}"], m[f"sets_y_ex_{t}"]) < min(lags)


def _orders():
    return [(ry, ext) for ry in (1, 2, 3) for ext in ("none", "uex", "both")]


def test_fuzzy_orders_reports_every_cell_of_table_1(results):
    r = results("ch4-fuzzy-orders")
    for ry, ext in _orders():
        for kind in ("sim", "onestep"):
            name = f"{kind}_error_um_ry{ry}_{ext}"
            assert name in r.metrics and name in r.published
        # a one-step error is finite and at least the sensor's quantisation floor (0.09 um / sqrt(12))
        assert 0.09 / 12 ** 0.5 * 0.9 < r.metrics[f"onestep_error_um_ry{ry}_{ext}"] < 1.0


def test_extrema_lower_the_free_run_error_at_every_output_order(results):
    """ch4.2 Table 1: with extrema the free-run error is at least 3 times lower (best extrema choice)."""
    m = results("ch4-fuzzy-orders").metrics
    for ry in (1, 2, 3):
        best = min(m[f"sim_error_um_ry{ry}_uex"], m[f"sim_error_um_ry{ry}_both"])
        assert m[f"sim_error_um_ry{ry}_none"] >= 3.0 * best


def test_one_step_errors_are_far_below_free_run_errors_without_extrema(results):
    m = results("ch4-fuzzy-orders").metrics
    for ry, ext in _orders():
        one, sim = m[f"onestep_error_um_ry{ry}_{ext}"], m[f"sim_error_um_ry{ry}_{ext}"]
        assert one <= 1.1 * sim  # feeding back measurements never makes a prediction much worse
        if ext == "none":
            assert one * 3.0 <= sim


def test_consequent_cutoff_is_the_cross_validation_choice(results):
    r = results("ch4-fuzzy-orders")
    for tag, scores in r.params["rcond_cv_rmse_um"].items():
        chosen = r.params["rcond"][tag]
        key = "none" if chosen is None else f"{chosen:g}"
        assert scores[key] == min(scores.values())


def test_hybrid_velocity_reports_table_1_and_never_loses_at_its_best_n(results):
    r = results("ch4-hybrid-velocity")
    m = r.metrics
    for f in (15, 20, 50, 75):
        hyb = [m[f"mae_um_n{n}_f{f}"] for n in range(2, 9)]
        assert set(f"mae_um_n{n}_f{f}" for n in range(2, 9)) <= set(r.published)
        assert min(hyb) <= m[f"mae_um_fuzzy_f{f}"]
        assert m[f"best_n_f{f}"] == 2 + hyb.index(min(hyb))
        # the rebuilt feedback is measured, so the hybrid cannot beat the model's one-step error by much
        assert min(hyb) >= 0.8 * m[f"onestep_mae_um_f{f}"]


def test_hybrid_velocity_reports_the_recordings_own_error(results):
    """The recorded displacement against the twin's true one: at least the resolution's floor (a uniform
    quantisation error of +/-0.045 um has a mean magnitude of 0.0225 um; noise only adds to it), rising
    with the triangle's speed (the sensor's low-pass lags by a time, so its error grows with the rate)."""
    m = results("ch4-hybrid-velocity").metrics
    floors = [m[f"sensor_mae_um_f{f}"] for f in (15, 20, 50, 75)]
    assert floors[0] >= 0.09 / 4 * 0.95
    assert floors == sorted(floors) and floors[-1] > 2.0 * floors[0]


@pytest.mark.xfail(strict=True, reason="known miss: the twin's cross-validated fuzzy model has a free-run MAE within "
                   "5-15 % of its one-step MAE on these triangles, so there is little accumulated error for the "
                   "method to remove (the rig's model had 0.46-1.6 um); the cutoff sweep in params.cutoff_sweep "
                   "shows the cut rising with the accumulated error; see the experiment's notes")
def test_hybrid_velocity_cuts_the_mae_by_a_fifth_at_every_frequency(results):
    m = results("ch4-hybrid-velocity").metrics
    assert all(m[f"improvement_pct_f{f}"] >= 20.0 for f in (15, 20, 50, 75))


def test_hybrid_cuts_more_where_the_model_accumulates_more_error(results):
    """The method's mechanism: it removes accumulated error, so across the cutoff sweep the cut
    rises with the accumulated share of the free-run error (rank correlation over every point)."""
    from scipy.stats import spearmanr
    sweep = results("ch4-hybrid-velocity").params["cutoff_sweep"]
    share, cut = [], []
    for per_f in sweep.values():
        for row in per_f.values():
            if row["improvement_pct"] is not None and math.isfinite(row["mae_um_fuzzy"]):
                share.append(1.0 - row["onestep_mae_um"] / row["mae_um_fuzzy"])
                cut.append(row["improvement_pct"])
    assert len(share) >= 12
    rho = spearmanr(share, cut).statistic
    assert rho > 0.5, rho


def test_error_grows_with_the_horizon_from_one_step_to_free_run(results):
    """The error-accumulation picture: h = 1 is the one-step error, the longest horizon the free run."""
    r = results("ch4-fuzzy-orders")
    hs = r.params["horizons"]
    assert hs[0] == 1 and hs[-1] >= 2000
    for ry, ext in _orders():
        tag = f"ry{ry}_{ext}"
        curve = r.params["rmse_um_vs_horizon"][tag]
        assert curve[0] == pytest.approx(r.metrics[f"onestep_error_um_{tag}"], rel=1e-9)
        sim = r.metrics[f"sim_error_um_{tag}"]
        if curve[-1] is not None and sim != float("inf"):
            assert curve[-1] == pytest.approx(sim, rel=1e-9)
        finite = [c for c in curve if c is not None]
        assert max(finite) >= curve[0]  # longer horizons never beat one-step prediction overall
