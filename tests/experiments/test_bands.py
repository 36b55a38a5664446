"""The twin lands near the thesis: the bands of issue 2's "Done when", on the presets as shipped.

Each experiment runs once (quick mode, seed 0) and its metrics are checked against
the published values with the stated tolerances. A calibration change that moves
the twin out of a band fails here.
"""
import json
import math

import pytest

from piezohybrid.experiments import get, ids


#: Hashes of the presets of every twin built while each experiment ran (see the ``results`` fixture).
BUILT: dict = {}


def _clear_experiment_caches():
    """Empty the functools caches of the experiment modules, so each run builds every twin it uses."""
    import functools
    import sys
    for name, mod in list(sys.modules.items()):
        if name.startswith("piezohybrid.experiments"):
            for obj in vars(mod).values():
                if isinstance(obj, functools._lru_cache_wrapper):
                    obj.cache_clear()


@pytest.fixture(scope="module")
def results():
    """Each experiment's quick run (seed 0), run once; BUILT[eid] records the twins it built, by wrapping
    Twin.__init__ here in the test (independent of the twins the experiment declares)."""
    from piezohybrid.experiments.base import preset_hash
    from piezohybrid.plant.twin import Twin
    cache = {}

    def run(eid):
        if eid not in cache:
            built = set()
            original = Twin.__init__

            def init(self, *args, **kwargs):
                original(self, *args, **kwargs)
                built.add(preset_hash(self.preset.values))
            _clear_experiment_caches()
            Twin.__init__ = init
            try:
                cache[eid] = get(eid).run(quick=True, seed=0)
            finally:
                Twin.__init__ = original
            BUILT[eid] = built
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


def test_hybrid_velocity_removes_at_least_the_thesis_share_of_the_accumulated_error(results):
    """ch4.3 judges the method by what it is for: it cuts error accumulation (eqs 22-25: (k - N - 1)/N
    estimation errors enter d_h(k) instead of all k - 1), so it can remove only the accumulated part of the
    free-run error, MAE alone - one-step MAE, not the one-step part (the model's own error at measured
    feedback and the sensor's). The criterion is therefore the share of that part the best N removes,
    accumulated_removed_pct_f*, computed by the experiment. Threshold, per frequency: the thesis's own
    lower bound on that share. Its Table 1 cuts the total by 27-47 % (REFERENCE.md ch4.3); the accumulated
    part is at most the total (one-step MAE >= 0), so on the rig the method removed at least that cut of
    the accumulated error (params.thesis_accumulated_removed_pct_bounds: 27.3, 39.2, 44.7, 47.0 % at 15,
    20, 50, 75 Hz). A cut of the total cannot be asked of the twin: its model's free-run MAE is within
    1-14 % of its one-step MAE here (quick run: 0.003-0.024 um accumulated over 0.05-0.28 um one-step), so
    the total is mostly what the method cannot remove. The share may pass 100 %: the rebuilt feedback
    (its own estimate N back plus the measured velocity) can beat the measured d(k-1), which carries the
    sensor's quantisation, noise and lag."""
    r = results("ch4-hybrid-velocity")
    m, bounds = r.metrics, r.params["thesis_accumulated_removed_pct_bounds"]
    for f in (15, 20, 50, 75):
        lo, hi = bounds[str(f)]
        assert lo == pytest.approx(r.published[f"improvement_pct_f{f}"], rel=1e-12) and hi == 100.0
        assert lo <= r.published[f"accumulated_removed_pct_f{f}"] <= hi
        # the free run does accumulate error here, so the share is defined
        assert m[f"accumulated_mae_um_f{f}"] > 0.0
        assert m[f"accumulated_mae_um_f{f}"] == pytest.approx(m[f"mae_um_fuzzy_f{f}"] - m[f"onestep_mae_um_f{f}"],
                                                              rel=1e-12)
        assert m[f"accumulated_removed_pct_f{f}"] >= lo, (f, m[f"accumulated_removed_pct_f{f}"], lo)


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


# --- the published blocks against /work/shared/REFERENCE.md's tables, and the metrics' units ---------
# The numbers below are typed from REFERENCE.md ("Published numbers"), not taken from the experiments.

def test_hysteresis_published_block_is_the_reference_and_nm_is_pct_of_the_range(results):
    r = results("ch3-hysteresis-10hz")
    # 1598 nm and 144 nm of an 11.54 um range, 91 % reduction
    assert r.published == pytest.approx({"voltage_max_hysteresis_pct": 13.8475, "dca_max_hysteresis_pct": 1.24783,
                                         "voltage_max_hysteresis_nm": 1598.0, "dca_max_hysteresis_nm": 144.0,
                                         "reduction_pct": 91.0}, rel=1e-4)
    m = r.metrics
    for drive in ("voltage", "dca"):
        # the range is calibrated to 11.54 um within 0.2 % (calibrated_run), so nm = pct / 100 * 11540 nm
        assert m[f"{drive}_max_hysteresis_nm"] == pytest.approx(m[f"{drive}_max_hysteresis_pct"] * 115.4, rel=3e-3)
    assert m["reduction_pct"] == pytest.approx(
        100 * (1 - m["dca_max_hysteresis_nm"] / m["voltage_max_hysteresis_nm"]), abs=0.5)


def test_triangle_errors_published_block_is_the_reference(results):
    table = {4: (3.35, 0.76, 77.15), 8: (5.02, 0.52, 89.54), 20: (7.18, 0.64, 91.14)}
    expected = {}
    for um, (v, d, red) in table.items():
        expected.update({f"voltage_max_error_pct_{um}um": v, f"dca_max_error_pct_{um}um": d,
                         f"reduction_pct_{um}um": red})
    assert results("ch3-triangle-errors").published == expected


def test_creep_published_block_is_the_reference(results):
    assert results("ch2-creep-step").published == {"voltage_final_um": 11.5, "voltage_settle_1pct_s": 4.5}


def test_creep_metrics_follow_their_definition_on_the_same_run(results):
    """voltage_creep_pct: change of the strain-gauge displacement between 0.1 s and 5 s, % of the final value
    (mean of the last 50 ms), recomputed from a plain run of the same 40 V, 2 ms ramp."""
    import numpy as np
    from piezohybrid import Twin, simulate
    from piezohybrid.drive import VoltageDrive
    m = results("ch2-creep-step").metrics
    twin = Twin("nec-ae0505d44h40")
    ts = twin.sample_time
    t = np.arange(int(round(6.0 / ts))) * ts
    x = simulate(twin, VoltageDrive(), 40.0 * np.clip(t / 2e-3, 0.0, 1.0), ts=ts, seed=0)["x_sensor"]
    final = np.mean(x[t >= 5.95])
    assert m["voltage_final_um"] == pytest.approx(final * 1e6, rel=1e-9)
    i01, i5 = int(round(0.1 / ts)), int(round(5.0 / ts))  # both fall on samples
    assert m["voltage_creep_pct"] == pytest.approx((x[i5] - x[i01]) / final * 100, rel=1e-6)


def test_snr_published_block_is_the_reference(results):
    table = {10: (-20.91, -18.94, 3.92, 24.65), 200: (-4.97, 14.34, 34.27, 40.98), 400: (0.15, 19.97, 39.81, 41.29)}
    expected = {f"snr_db_rs{rs}_f{f}": v for rs, row in table.items() for f, v in zip(("0p01", "0p1", "1", "10"), row)}
    assert results("ch3-snr").published == expected


def test_voltage_drop_published_block_is_the_reference(results):
    table = {"0p1": ((2.72, 12), (51.42, 72), (0.01, 0.05)), "1": ((2.41, 11), (52.38, 72), (0.02, 0.1)),
             "10": ((2.48, 11), (53.28, 72), (0.25, 1.2)), "75": ((2.32, 11), (53.53, 72), (1.93, 8.8))}
    expected = {}
    for f, cells in table.items():
        for name, (v, p) in zip(("chargeamp", "capins", "dca"), cells):
            expected[f"drop_v_{name}_f{f}"] = v
            expected[f"drop_pct_{name}_f{f}"] = p
    assert results("ch3-voltage-drop").published == expected


# --- helpers of the experiments on hand-made results (fast) ------------------------------------------
def _result(signals, drive="voltage", dt=0.25):
    import numpy as np
    from piezohybrid.engine.result import SimulationResult
    n = len(next(iter(signals.values())))
    return SimulationResult(np.arange(n) * dt, {k: np.asarray(v, float) for k, v in signals.items()},
                            {k: "V" for k in signals}, params={"drive": {"name": drive}})


def test_window_is_half_open_t0_included_t1_excluded():
    from piezohybrid.experiments.common import window
    res = _result({"v": [0.0] * 6})  # t = 0, 0.25, ..., 1.25 s (exact in binary)
    assert window(res, 0.25, 0.75).tolist() == [False, True, True, False, False, False]
    assert window(res, 0.75).tolist() == [False, False, False, True, True, True]  # to the end, last included
    assert window(res, 0.0).all()


def test_drop_signal_pairs_the_held_output_with_the_next_terminal_voltage():
    """Row n of v_amp is held over [t_n, t_n+1), v_piezo is the voltage at t_n: drop[n] = v_amp[n-1] - v_piezo[n]."""
    from piezohybrid.experiments.ch3 import drop_signal
    res = _result({"v_amp": [1.0, 3.0, 6.0, 10.0], "v_piezo": [0.0, 0.5, 2.0, 5.0], "v_sense_element": [9.0] * 4})
    assert drop_signal(res).tolist() == [0.5, 0.5, 1.0, 1.0]
    ca = _result({"v_amp": [1.0, 3.0], "v_piezo": [0.0, 0.5], "v_sense_element": [0.25, -0.5]}, drive="charge_amplifier")
    assert drop_signal(ca).tolist() == [0.25, -0.5]  # a current-source drive: the sensing capacitor's voltage


# --- chapter 4: the published tables against REFERENCE.md, the aggregation on stub models (fast) ------
#: REFERENCE.md, ch4.2 Table 1: (simulation, one-step) errors [um] by r_y and extrema.
REF_TABLE1 = {1: ((2.2227, 0.0837), (0.2184, 0.0222), (0.2421, 0.0290)),
              2: ((8.0331, 0.0339), (0.1145, 0.0185), (0.1866, 0.0292)),
              3: ((1.2911, 0.0362), (0.1747, 0.0194), (0.1025, 0.0259))}
#: REFERENCE.md, ch4.3 Table 1: MAE [um], fuzzy alone then N = 2..8.
REF_HYBRID = {15: (0.6242, 0.5102, 0.4774, 0.4601, 0.4549, 0.4588, 0.4541, 0.4677),
              20: (0.4586, 0.3151, 0.2787, 0.2818, 0.3360, 0.3170, 0.3589, 0.3900),
              50: (0.6824, 0.5260, 0.5213, 0.5332, 0.4349, 0.4528, 0.3777, 0.6854),
              75: (1.6075, 1.0656, 1.0219, 1.1294, 1.1741, 1.1046, 0.8524, 1.7515)}
EXTS = ("none", "uex", "both")


def test_ch4_tables_are_the_reference():
    from piezohybrid.experiments import ch4
    assert ch4.TABLE1 == {(ry, ext): cell for ry, row in REF_TABLE1.items() for ext, cell in zip(EXTS, row)}
    assert ch4.HYBRID_TABLE == REF_HYBRID
    # rules vs (accept, reject): 31 (0.05, 0.01), 24 (0.2, 0.05), 20 (0.5, 0.15), 13 (0.8, 0.3), 10 (0.95, 0.5)
    assert ch4.TABLE2 == (((0.05, 0.01), 31), ((0.2, 0.05), 24), ((0.5, 0.15), 20), ((0.8, 0.3), 13),
                          ((0.95, 0.5), 10))
    for sets in ch4.TABLE2_SETS.values():  # the extrema get the fewest fuzzy sets (3-8)
        assert all(3 <= s <= 8 for s in sets[6:]) and min(sets[:6]) > max(sets[6:])


def test_ch4_model_inputs_are_the_thesis_regressors():
    from piezohybrid.experiments import ch4
    u3 = ["u[k-1]", "u[k-2]", "u[k-3]"]
    # ch4.3 eq 26: V_P(k-1..k-3), V_Pext, d(k-1)
    assert ch4.eq26_spec().feature_names() == u3 + ["y[k-1]", "u_ex"]
    # ch4.2 eq 17: u(k-1..3), y(k-1..3), u_ex, y_ex
    assert ch4.eq17_spec().feature_names() == u3 + ["y[k-1]", "y[k-2]", "y[k-3]", "u_ex", "y_ex"]
    for ry in (1, 2, 3):
        ys = [f"y[k-{i}]" for i in range(1, ry + 1)]
        assert ch4.orders_spec(ry, "none").feature_names() == u3 + ys
        assert ch4.orders_spec(ry, "uex").feature_names() == u3 + ys + ["u_ex"]
        assert ch4.orders_spec(ry, "both").feature_names() == u3 + ys + ["u_ex", "y_ex"]


class _Rec:
    def __init__(self, y):
        import numpy as np
        self.y = np.asarray(y, float)
        self.u = np.zeros_like(self.y)
        self.vs = np.zeros_like(self.y)
        self.y_true = self.y.copy()
        self.dt = 1e-3


class _StubModel:
    """A 'fitted' model whose predictions are the measurement plus a known offset per spec.

    Free run: offset 0.5 r_y (no extrema), 0.1 r_y (u_ex), 0.2 r_y (both); one step: 0.05 r_y.
    The first ``first_index`` samples are off by 100 (initial conditions, never scored).
    """
    first_index = 3

    def __init__(self, spec):
        from types import SimpleNamespace
        self.spec = spec
        self.estimator_ = SimpleNamespace(model_=SimpleNamespace(n_rules=7))

    def predict(self, u, y, steps_ahead=None):
        s = self.spec
        ext = "both" if s.use_y_ext else ("uex" if s.use_u_ext else "none")
        d = (0.05 if steps_ahead == 1 else {"none": 0.5, "uex": 0.1, "both": 0.2}[ext]) * s.output_lags
        p = y + d
        p[:self.first_index] += 100.0
        return p


def test_fuzzy_orders_scores_and_published_block_on_stub_models(monkeypatch):
    """RMSE of a constant offset d is d; the published block is REFERENCE.md's Table 1 and its ratios."""
    import numpy as np
    from piezohybrid.experiments import ch4
    val = _Rec(np.sin(np.arange(50) * 0.3))
    monkeypatch.setattr(ch4, "training_records", lambda seed=0: [_Rec(np.ones(20))])
    monkeypatch.setattr(ch4, "validation_record", lambda seed=100: val)
    monkeypatch.setattr(ch4, "choose_rcond", lambda spec, train, *a, **k: (None, {"none": 1.0}))
    monkeypatch.setattr(ch4, "_fit_fuzzy", lambda spec, train, rc, *a, **k: _StubModel(spec))
    monkeypatch.setattr(ch4, "error_vs_horizon", lambda m, u, y, hs, **k: [1.0] * len(hs))
    r = ch4.fuzzy_orders(quick=True, seed=0)
    off = {"none": 0.5, "uex": 0.1, "both": 0.2}
    for ry, row in REF_TABLE1.items():
        for ext, (sim_pub, one_pub) in zip(EXTS, row):
            tag = f"ry{ry}_{ext}"
            assert r.metrics[f"sim_error_um_{tag}"] == pytest.approx(off[ext] * ry, rel=1e-9)
            assert r.metrics[f"onestep_error_um_{tag}"] == pytest.approx(0.05 * ry, rel=1e-9)
            assert r.published[f"sim_error_um_{tag}"] == sim_pub
            assert r.published[f"onestep_error_um_{tag}"] == one_pub
        for k, ext in ((1, "uex"), (2, "both")):
            name = f"sim_ratio_none_over_{ext}_ry{ry}"
            assert r.metrics[name] == pytest.approx(0.5 / off[ext], rel=1e-9)
            assert r.published[name] == pytest.approx(row[0][0] / row[k][0], rel=1e-12)
    assert set(r.published) <= set(r.metrics)


def test_hybrid_velocity_aggregates_realisations_by_median_and_publishes_table_1(monkeypatch):
    """Five stub realisations, one an outlier: every metric is the median over them (hand-worked), and the
    published block is REFERENCE.md's ch4.3 Table 1 with its best N and cut."""
    from piezohybrid.experiments import ch4
    base = [0.9, 0.8, 0.7, 0.6, 0.65, 0.75, 0.85]  # best at N = 5
    shift = [0.0, 0.01, 0.02, 0.03, 5.0]            # median shift 0.02; the last realisation is an outlier
    alone = [1.0, 1.1, 1.2, 1.3, 9.0]               # median 1.2
    calls = []

    def fake(seed, epochs, sweep=False):
        i = len(calls)
        calls.append((seed, sweep))
        mae = {f: (alone[i] * f / 15, [(b + shift[i]) * f / 15 for b in base], 0.4 + shift[i]) for f in REF_HYBRID}
        out = {"rules": 25, "rcond": None, "rcond_cv_rmse_um": {}, "velocity_gain_um_per_v_s": 1.0,
               "first_sample": 8, "mae": mae, "sensor_mae": {f: 0.03 * (i + 1) for f in REF_HYBRID}}
        if sweep:
            out["sweep"] = {"0.01": mae}
        return out
    monkeypatch.setattr(ch4, "_hybrid_realisation", fake)
    r = ch4.hybrid_velocity(quick=False, seed=3)
    assert calls == [(3 + 1000 * i, i == 0) for i in range(5)]
    m, p = r.metrics, r.published
    for f, pub in REF_HYBRID.items():
        s = f / 15
        assert m[f"mae_um_fuzzy_f{f}"] == pytest.approx(1.2 * s, rel=1e-12)
        for n, b in zip(range(2, 9), base):
            assert m[f"mae_um_n{n}_f{f}"] == pytest.approx((b + 0.02) * s, rel=1e-12)
        assert m[f"best_n_f{f}"] == 5.0
        assert m[f"improvement_pct_f{f}"] == pytest.approx(100 * (1 - 0.62 / 1.2), rel=1e-12)
        assert m[f"onestep_mae_um_f{f}"] == pytest.approx(0.42, rel=1e-12)
        assert m[f"sensor_mae_um_f{f}"] == pytest.approx(0.09, rel=1e-12)
        assert p[f"mae_um_fuzzy_f{f}"] == pub[0]
        assert [p[f"mae_um_n{n}_f{f}"] for n in range(2, 9)] == list(pub[1:])
    # best N and cut of the thesis's table, worked by hand from REFERENCE.md
    assert [p[f"best_n_f{f}"] for f in (15, 20, 50, 75)] == [7.0, 3.0, 7.0, 7.0]
    cuts = [p[f"improvement_pct_f{f}"] for f in (15, 20, 50, 75)]
    assert cuts == pytest.approx([27.2509, 39.2281, 44.6512, 46.9736], abs=1e-3)  # "improvement 27-47 %"
    # the share of the accumulated error removed, from the medians: alone 1.2 s, best hybrid 0.62 s, one-step 0.42
    for f, pub in REF_HYBRID.items():
        s = f / 15
        assert m[f"accumulated_mae_um_f{f}"] == pytest.approx(1.2 * s - 0.42, rel=1e-12)
        assert m[f"accumulated_removed_pct_f{f}"] == pytest.approx(100 * 0.58 * s / (1.2 * s - 0.42), rel=1e-12)
        # the thesis's share with the twin's one-step MAE (0.42) in place of the rig's
        assert p[f"accumulated_removed_pct_f{f}"] == pytest.approx(100 * (pub[0] - min(pub[1:])) / (pub[0] - 0.42),
                                                                   rel=1e-12)
        assert r.params["thesis_accumulated_removed_pct_bounds"][str(f)] == [p[f"improvement_pct_f{f}"], 100.0]
    assert m["accumulated_removed_pct_f15"] == pytest.approx(74.3590, abs=1e-4)   # 58 / 78, by hand
    # each realisation's own share: realisation 0 has alone 1.0, best 0.6, one-step 0.4 at 15 Hz
    assert r.params["accumulated_removed_pct_per_realisation"]["15"][0] == pytest.approx(100 * 0.4 / 0.6, rel=1e-12)
    assert set(p) <= set(m)


# --- the bands as data (experiments/bands.py): the quick run lands in every band declared for it -------
def _band_ids():
    from piezohybrid.experiments.bands import BANDS
    return sorted(BANDS)


@pytest.mark.parametrize("eid", _band_ids())
def test_quick_run_lands_in_every_declared_band(results, eid):
    """Each band the package declares with quick=True holds on the quick run (seed 0); the check is written
    here from the band's ends, not with bands.verdict."""
    from piezohybrid.experiments.bands import BANDS
    r = results(eid)
    for name, band in BANDS[eid].items():
        assert name in r.metrics, (eid, name)  # a band names a metric the experiment reports
        if not band.quick or (band.lo is None and band.hi is None):
            continue
        v = r.metrics[name]
        lo = -math.inf if band.lo is None else band.lo
        hi = math.inf if band.hi is None else band.hi
        assert lo <= v <= hi, (eid, name, v, band.text(), band.reason)


@pytest.mark.parametrize("eid", ids())
def test_the_twins_an_experiment_declares_are_the_twins_it_built(results, eid):
    """The presets the report hashes come from the twins a result declares (ExperimentResult.twins): they are
    exactly the presets (as used, overrides included) of the twins built during the run."""
    from piezohybrid.experiments.base import preset_hash, preset_hashes
    r = results(eid)
    declared = preset_hashes(r.twins)
    assert declared, eid
    assert set(declared.values()) == BUILT[eid] == {preset_hash(t.preset.values) for t in r.twins}, eid
