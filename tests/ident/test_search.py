"""ident.search: successive-halving structure search scored by free-run error on held-out validation data."""
import numpy as np
import pytest

from piezohybrid.ident.modelfile import load_model, save_model
from piezohybrid.ident.search import search, table_csv

DT = 1e-3


def _arx22(n=1500, seed=1):
    """ARX(2,2) with equation noise: y[k] = 1.2 y[k-1] - 0.5 y[k-2] + 0.4 u[k-1] + 0.2 u[k-2] + e[k].

    Returns u, y and the noise-free free run of the true system (the best a model can do in free run).
    """
    rng = np.random.default_rng(seed)
    u = np.convolve(rng.standard_normal(n), np.ones(5) / 5, "same")
    e = 0.02 * rng.standard_normal(n)
    y, clean = np.zeros(n), np.zeros(n)
    for k in range(2, n):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.4 * u[k - 1] + 0.2 * u[k - 2] + e[k]
        clean[k] = 1.2 * clean[k - 1] - 0.5 * clean[k - 2] + 0.4 * u[k - 1] + 0.2 * u[k - 2]
    return u, y, clean


def _hammerstein(n=1500, seed=2):
    """Static tanh(2u) then the linear y[k] = 1.5 y[k-1] - 0.7 y[k-2] + 0.2 v[k-1], plus output noise."""
    rng = np.random.default_rng(seed)
    u = np.convolve(rng.uniform(-1.5, 1.5, n), np.ones(4) / 4, "same")
    v = np.tanh(2.0 * u)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.5 * y[k - 1] - 0.7 * y[k - 2] + 0.2 * v[k - 1]
    return u, y + 0.002 * rng.standard_normal(n)


ARX_GRID = {"input_lags": (0, 1, 3), "output_lags": (1, 2, 4), "delay": (1, 2), "extrema": ("none",),
            "maps": (("arx", {}),), "refine": (False,)}


def test_search_reaches_the_true_systems_free_run_error_on_arx22():
    u, y, clean = _arx22()
    r = search(u, y, dt=DT, max_candidates=9, test=0.3, grid=ARX_GRID, seed=0)
    n_fit = int(round(u.size * 0.7))
    true_rmse = float(np.sqrt(np.mean((y[n_fit:] - clean[n_fit:]) ** 2)))
    # the true system's free run misses only the noise; the chosen model may not do much worse
    assert r.test["free_run"]["rmse"] <= 1.3 * true_rmse
    assert r.options.delay == 1 and r.options.output_lags >= 2 and r.options.input_lags >= 1


def test_search_prefers_a_nonlinear_map_on_a_hammerstein_system():
    u, y = _hammerstein()
    grid = {"input_lags": (1, 2), "output_lags": (2, 3), "delay": (1,), "extrema": ("none",),
            "maps": (("arx", {}), ("semilinear", {"hidden": 5})), "refine": (False,)}
    r = search(u, y, dt=DT, max_candidates=8, test=0.3, grid=grid, seed=0)
    assert r.options.model == "semilinear"
    best_arx = min(row["free_run_rmse"] for row in r.table if row["model"] == "arx")
    chosen = r.table[0]
    assert chosen["structure"] == r.model.training_["search"]["chosen"]
    assert chosen["free_run_rmse"] < 0.5 * best_arx


def test_a_budget_in_candidates_is_honoured_exactly_and_the_search_is_deterministic():
    u, y, _ = _arx22(n=800)
    r1 = search(u, y, dt=DT, max_candidates=5, grid=ARX_GRID, seed=3)
    r2 = search(u, y, dt=DT, max_candidates=5, grid=ARX_GRID, seed=3)
    assert len(r1.table) == 5
    assert len({row["structure"] for row in r1.table}) == 5
    assert [row["structure"] for row in r1.table] == [row["structure"] for row in r2.table]
    # 5 candidates: round 0 all, round 1 the best 2, round 2 (the whole training part) both of them
    assert sorted(row["round"] for row in r1.table) == [0, 0, 0, 2, 2]


def test_the_test_part_is_never_read_by_the_search():
    u, y, _ = _arx22(n=1000)
    n_fit = int(round(u.size * 0.7))
    u[n_fit:] = np.nan
    y[n_fit:] = np.nan
    r = search(u, y, dt=DT, max_candidates=4, test=0.3, grid=ARX_GRID)
    assert r.test is None  # nothing finite to report on
    assert np.isfinite(r.table[0]["free_run_rmse"])


def test_the_table_is_kept_in_the_saved_model(tmp_path):
    u, y, _ = _arx22(n=800)
    r = search(u, y, dt=DT, max_candidates=3, grid=ARX_GRID)
    save_model(r.model, tmp_path / "m")
    back = load_model(tmp_path / "m").training_["search"]
    assert back["chosen"] == r.table[0]["structure"]
    assert [row["structure"] for row in back["table"]] == [row["structure"] for row in r.table]
    assert back["table"][0]["free_run_rmse"] == pytest.approx(r.table[0]["free_run_rmse"])
    lines = table_csv(r.table).splitlines()
    assert len(lines) == 4 and lines[0].startswith("structure,model,")


def test_bad_budgets_are_named():
    u, y, _ = _arx22(n=400)
    with pytest.raises(ValueError, match="max_candidates"):
        search(u, y, dt=DT, max_candidates=0, grid=ARX_GRID)
    with pytest.raises(ValueError, match="budget_s"):
        search(u, y, dt=DT, budget_s=-1.0, grid=ARX_GRID)


def test_each_round_keeps_the_best_third_by_free_run_error_not_one_step():
    import re
    rng = np.random.default_rng(1)
    u, _, clean = _arx22()
    y = clean + 0.05 * rng.standard_normal(u.size)  # output noise: one-step and free-run rank differently
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    lines = []
    search(u, y, dt=DT, max_candidates=27, test=0.3, grid=grid, log=lines.append)
    pat = re.compile(r"round (\d+): (.+): one-step RMSE (\S+), free-run RMSE (\S+) \(")
    fits = [pat.match(x).groups() for x in lines]
    r0 = [(s, float(o), float(f)) for r, s, o, f in fits if r == "0"]
    promoted = {s for r, s, o, f in fits if r == "1"}
    assert len(r0) == 27 and len(promoted) == 9
    by_free = {s for s, o, f in sorted(r0, key=lambda t: t[2])[:9]}
    by_one = {s for s, o, f in sorted(r0, key=lambda t: t[1])[:9]}
    assert by_free != by_one  # the data tells the two rules apart
    assert promoted == by_free


def test_a_spent_time_budget_stops_the_search_and_refits_the_best_on_the_whole_training_part():
    u, y, clean = _arx22()
    r = search(u, y, dt=DT, budget_s=1e-9, test=0.3, grid=ARX_GRID)
    # every fit outlasts 1 ns: round 0 fits one candidate on a ninth of the data, then it is refitted on all
    assert len(r.table) == 1 and r.table[0]["round"] == 1
    n_fit = int(round(u.size * 0.7))
    n_train = n_fit - int(round(n_fit * 0.3))
    assert r.model.training_["n_samples"] == n_train


def test_a_search_where_no_candidate_fits_names_the_first_error():
    u, y, _ = _arx22(n=200)
    grid = dict(ARX_GRID, input_lags=(60,), output_lags=(60,))  # longer than the training part
    with pytest.raises(ValueError, match=r"search: expected at least one candidate to fit, got 2 failures; "
                                         r"first error: data: expected at least"):
        search(u, y, dt=DT, max_candidates=2, grid=grid)


def test_candidates_report_their_extrapolation_and_are_ranked_with_its_penalty():
    import re

    from piezohybrid.ident.search import EXTRAPOLATION_PENALTY, table_lines
    from piezohybrid.ident.validation import extrapolation
    rng = np.random.default_rng(2)
    u, _, clean = _arx22()
    u[-450:] *= 1.8  # the validation part (last 30 % of the fit part) drives the models beyond their fit data
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.4 * u[k - 1] + 0.2 * u[k - 2]
    y = y + 0.05 * rng.standard_normal(u.size)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    lines = []
    r = search(u, y, dt=DT, max_candidates=27, grid=grid, log=lines.append)
    pat = re.compile(r"round (\d+): (.+): one-step RMSE \S+, free-run RMSE (\S+) \(.*\), outside the training "
                     r"range (\S+)$")
    fits = [pat.match(x).groups() for x in lines]
    r0 = [(s, float(f), float(e)) for rnd, s, f, e in fits if rnd == "0"]
    assert len(r0) == 27 and all(0.0 < e <= 1.0 for _, _, e in r0)
    promoted = {s for rnd, s, f, e in fits if rnd == "1"}
    by_score = {s for s, f, e in sorted(r0, key=lambda t: t[1] * (1.0 + EXTRAPOLATION_PENALTY * t[2]))[:9]}
    assert promoted == by_score
    assert by_score != {s for s, f, e in sorted(r0, key=lambda t: t[1])[:9]}  # the penalty changed the ranking
    # the chosen model's row holds its own extrapolation share on the validation part
    n_val = int(round(u.size * 0.3))
    chosen = r.table[0]
    ext = extrapolation(r.model, u[-n_val:], r.model.predict(u[-n_val:], y[-n_val:]))
    assert chosen["extrapolation"] == pytest.approx(ext["overall"])
    assert "outside" in table_lines(r.table)[0] and "extrapolation" in table_csv(r.table).splitlines()[0]


def test_each_round_fits_three_times_the_data_of_the_one_before_up_to_the_whole_training_part(monkeypatch):
    import piezohybrid.ident.search as sr
    real = sr.identify_trace
    sizes, rounds = [], []  # per fit, in order: the samples it was given and the round its log line names

    def spy(u, y, dt, o):
        sizes.append(np.asarray(u).size)
        return real(u, y, dt, o)

    monkeypatch.setattr(sr, "identify_trace", spy)
    u, y, _ = _arx22(n=3000)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    search(u, y, dt=DT, max_candidates=27, test=0.3, grid=grid,
           log=lambda line: rounds.append(int(line.split(":")[0].split()[1])))
    # 27 candidates: the schedule 27 -> 9 -> 3 -> 1 floored rounds 0 and 1 at a ninth of the data each;
    # the data grows by 3 per round instead, up to the whole training part in round 2 (the best third of 9)
    per_round = {}
    for n, rnd in zip(sizes, rounds, strict=True):
        per_round.setdefault(rnd, set()).add(n)
    assert sorted(per_round) == [0, 1, 2] and all(len(v) == 1 for v in per_round.values())
    s0, s1, s2 = (min(per_round[i]) for i in (0, 1, 2))
    n_fit = int(round(u.size * 0.7))
    n_val = int(round(n_fit * 0.3))
    assert s2 == n_fit  # the whole training part and the validation part after it
    assert (s1 - n_val) == pytest.approx(3 * (s0 - n_val), abs=2)
    assert rounds.count(0) == 27 and rounds.count(1) == 9 and rounds.count(2) == 3


def test_the_round_robin_tries_the_cheapest_maps_first():
    from piezohybrid.ident.search import _candidates, default_grid
    from piezohybrid.ident.workflow import IdentifyOptions
    grid = default_grid()
    first = [(o.model, o.operator, o.hidden if o.model == "semilinear" else o.radius if o.model in ("fuzzy", "anfis")
              else None) for o in _candidates(grid, IdentifyOptions(), seed=0)[:len(grid["maps"])]]
    # ARX and the operators alone (one cheap fit each), the operators through an ARX block, fuzzy with the wider
    # then the narrower clusters, ANFIS, then the ANNs by size: a time budget spent by the first 20-neuron fit
    # has tried every cheaper map
    assert first == [("arx", "none", None), ("gpi", "none", None), ("arx", "gpi", None), ("preisach", "none", None),
                     ("boucwen", "none", None), ("hammerstein", "gpi", None), ("hammerstein", "boucwen", None),
                     ("fuzzy", "none", 0.6), ("fuzzy", "none", 0.3), ("anfis", "none", 0.5),
                     ("semilinear", "none", 5), ("semilinear", "gpi", 5), ("semilinear", "none", 10),
                     ("semilinear", "none", 20)]
