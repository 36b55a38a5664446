"""ident.search: successive-halving structure search scored by free-run error on held-out validation data."""
from dataclasses import replace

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
    u, y, _ = _arx22(n=3000)
    r1 = search(u, y, dt=DT, max_candidates=5, grid=ARX_GRID, seed=3)
    r2 = search(u, y, dt=DT, max_candidates=5, grid=ARX_GRID, seed=3)
    assert len(r1.table) == 5
    assert len({row["structure"] for row in r1.table}) == 5
    assert [row["structure"] for row in r1.table] == [row["structure"] for row in r2.table]
    # 5 candidates, a training part of 2100 samples (two rounds: 700 samples, then all): round 0 all, the last
    # round (the whole training part) the best two
    assert sorted(row["round"] for row in r1.table) == [0, 0, 0, 1, 1]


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
    u, _, clean = _arx22(n=3000)  # two rounds: round 0 on a third of the 1470 training samples
    y = clean + 0.05 * rng.standard_normal(u.size)  # output noise: one-step and free-run rank differently
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    from piezohybrid.ident.search import EXTRAPOLATION_PENALTY
    lines = []
    search(u, y, dt=DT, max_candidates=27, test=0.3, grid=grid, log=lines.append, front_window=False)
    pat = re.compile(r"round (\d+): (.+): one-step RMSE (\S+), free-run RMSE (\S+) \([^)]*\)"
                     r"(?:, outside the training range (\S+))?$")
    fits = [pat.match(x).groups() for x in lines]
    # the score: the free-run RMSE with the extrapolation penalty (its own test below)
    r0 = [(s, float(o), float(f) * (1.0 + EXTRAPOLATION_PENALTY * float(e or 0.0))) for r, s, o, f, e in fits
          if r == "0"]
    promoted = {s for r, s, o, f, e in fits if r == "1"}
    assert len(r0) == 27 and len(promoted) == 9
    by_free = {s for s, o, f in sorted(r0, key=lambda t: t[2])[:9]}
    by_one = {s for s, o, f in sorted(r0, key=lambda t: t[1])[:9]}
    assert by_free != by_one  # the data tells the two rules apart
    assert promoted == by_free


def test_a_spent_time_budget_stops_the_search_and_refits_the_best_on_the_whole_training_part():
    u, y, clean = _arx22(n=3000)  # two rounds: round 0 on a third of the 1470 training samples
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
    u, _, clean = _arx22()  # 1050 training samples: one round, every candidate on all of them
    u[-450:] *= 1.8  # the validation part (last 30 % of the fit part) drives the models beyond their fit data
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.4 * u[k - 1] + 0.2 * u[k - 2]
    y = y + 0.05 * rng.standard_normal(u.size)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    lines = []
    r = search(u, y, dt=DT, max_candidates=27, grid=grid, log=lines.append, front_window=False)
    pat = re.compile(r"round (\d+): (.+): one-step RMSE \S+, free-run RMSE (\S+) \(.*\), outside the training "
                     r"range (\S+)$")
    fits = [pat.match(x).groups() for x in lines]
    r0 = [(s, float(f), float(e)) for rnd, s, f, e in fits if rnd == "0"]
    assert len(r0) == 27 and all(0.0 < e <= 1.0 for _, _, e in r0)
    by_score = [s for s, f, e in sorted(r0, key=lambda t: t[1] * (1.0 + EXTRAPOLATION_PENALTY * t[2]))]
    assert [row["structure"] for row in r.table] == by_score  # the table and the choice follow the score
    assert by_score[0] != min(r0, key=lambda t: t[1])[0]  # the penalty changed the choice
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
    u, y, _ = _arx22(n=8000)  # 3920 training samples: three rounds, round 0 on a ninth (436 samples)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    search(u, y, dt=DT, max_candidates=27, test=0.3, grid=grid, front_window=False,
           log=lambda line: rounds.append(int(line.split(":")[0].split()[1])))
    # 27 candidates: 27 -> 9 -> 3, the data growing by 3 per round up to the whole training part in round 2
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


# --- scheduling: the round-0 minimum, the time cap, the budget (stub fits on a fake clock, no timings) ---


class _FakeClock:
    """time.perf_counter plus an offset that stub fits advance instead of sleeping [s]."""

    def __init__(self, monkeypatch):
        import time
        self.real = time.perf_counter
        self.offset = 0.0
        monkeypatch.setattr(time, "perf_counter", lambda: self.real() + self.offset)

    def now(self):
        return self.real() + self.offset

    def sleep(self, s):
        self.offset += s


class _StubModel:
    first_index = 0

    def __init__(self):
        self.training_ = {}


def _stub_score(o, n):
    """A fixed pseudo-random free-run RMSE of a structure, a little better on more data."""
    import zlib
    from piezohybrid.ident.search import _structure
    r = np.random.default_rng(zlib.crc32(_structure(o).encode())).uniform(1.0, 2.0)
    return r * (1.0 + 100.0 / n)


def test_round_0_fits_at_least_the_minimum_of_samples_and_short_records_get_fewer_rounds(monkeypatch):
    import piezohybrid.ident.search as sr
    assert sr.MIN_ROUND0_SAMPLES == 400 and sr.ETA == 3
    # rounds R: round 0 fits 3^-(R-1) of the training part, never fewer than 400 samples, R <= 3
    assert [sr.data_rounds(n) for n in (100, 1199, 1200, 3599, 3600, 10 ** 6)] == [1, 1, 2, 2, 3, 3]
    sizes = []

    def stub(u, y, dt, o):
        sizes.append((np.asarray(u).size, o.holdout))
        return _StubModel(), {"free_run": {"rmse": _stub_score(o, u.size), "nrmse": 0.1}, "one_step": {"rmse": 0.1}}

    monkeypatch.setattr(sr, "identify_trace", stub)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    for n, rounds in ((1400, 1), (2100, 2)):  # training parts of 980 and 1470 samples (validation 0.3)
        sizes.clear()
        u, y, _ = _arx22(n=n)
        r = search(u, y, dt=DT, max_candidates=27, grid=grid, front_window=False)
        n_fit = n
        n_val = int(round(n_fit * 0.3))
        trained = sorted({size - n_val for size, _ in sizes})
        # 980 samples: the old ninth (109 samples) is below the minimum, so one round on all of them;
        # 1470: round 0 on a third (490 samples), then all of them
        assert trained == ([n_fit - n_val] if rounds == 1 else [round((n_fit - n_val) / 3), n_fit - n_val])
        assert min(trained) >= sr.MIN_ROUND0_SAMPLES
        assert r.model.training_["search"]["rounds"] == rounds
        assert all(abs(size * h - n_val) < 1 for size, h in sizes)  # the same validation part in every fit


def test_a_fit_past_its_time_cap_is_stopped_and_recorded_and_the_search_goes_on(monkeypatch):
    import piezohybrid.ident.search as sr
    from piezohybrid.ident.lm import levenberg_marquardt_normal
    clock = _FakeClock(monkeypatch)
    real = sr.identify_trace
    iterations = []

    def stub(u, y, dt, o):
        if o.input_lags != 3:
            clock.sleep(0.5)
            return real(u, y, dt, o)
        # the slow candidate: a real LM run of 200 iterations, each one taking 1 s of the fake clock (no progress
        # argument: the cap reaches it through ident.fitprogress, as it reaches the package's fits)
        count = [0]

        def cost(p):
            return 0.5 * float(p @ p) + 1.0

        def normal(p):
            clock.sleep(1.0)
            count[0] += 1
            return np.eye(p.size), 1e-3 * p  # a thousandth of the Newton step: never converges on its own

        try:
            levenberg_marquardt_normal(cost, normal, np.ones(3), max_iter=200, tol=0.0)
        finally:
            iterations.append(count[0])
        raise AssertionError("the slow fit was not stopped")

    monkeypatch.setattr(sr, "identify_trace", stub)
    u, y, _ = _arx22()  # 735 training samples: one round
    r = search(u, y, dt=DT, budget_s=100.0, test=0.3, grid=ARX_GRID)
    cap = r.model.training_["search"]["time_caps_s"][0]
    assert cap == pytest.approx(100.0 / sr.ROUND0_CANDIDATES)  # one round: the budget over 10 round-0 fits
    slow = [row for row in r.table if row["input_lags"] == 3]
    assert len(slow) == 6 and len(iterations) == 6  # every structure of the grid fits within the budget
    for row in slow:
        assert row["stopped"] and "time cap" in row["error"] and row["free_run_rmse"] is None
    # each stopped after its cap plus at most one step of 1 s (the cap checks once an iteration)
    assert all(cap <= k <= cap + 1 for k in iterations)
    assert r.options.input_lags != 3 and not r.table[0]["stopped"]
    assert "stopped" in sr.table_csv(r.table).splitlines()[0]


@pytest.mark.parametrize("growth", [1, 2])
def test_a_time_budget_is_used_whole_and_overrun_by_no_more_than_one_cap(monkeypatch, growth):
    import piezohybrid.ident.search as sr
    from piezohybrid.ident.fitprogress import check_time_cap
    clock = _FakeClock(monkeypatch)
    budget = 120.0
    launches = []  # per fit: fake start time, structure, samples given
    scores = {}  # round-0 score of each structure that fitted on part of the data
    t0 = clock.now()

    def stub(u, y, dt, o):
        n = np.asarray(u).size
        s = sr._structure(o)
        launches.append((clock.now() - t0, s, n))
        if o.model == "semilinear" and o.hidden == 20:  # a slow map: 60 steps of 1 s
            for _ in range(60):
                clock.sleep(1.0)
                check_time_cap()
        # 1.5 s on the whole training part (3 s refined), 3^growth times less on a third: the search projects a
        # promotion's cost as 3 times (9 refined), so with growth 2 the later rounds run longer than planned
        clock.sleep(1.5 * ((n - 540) / 1260) ** growth * (2.0 if o.refine else 1.0))
        if n < 1800:
            scores[s] = _stub_score(o, n)
        return _StubModel(), {"free_run": {"rmse": _stub_score(o, n), "nrmse": 0.1}, "one_step": {"rmse": 0.1}}

    monkeypatch.setattr(sr, "identify_trace", stub)
    u = np.random.default_rng(0).standard_normal(1800)  # the stub never reads the data
    r = search(u, u.copy(), dt=DT, budget_s=budget, front_window=False)  # 1260 training samples: two rounds
    elapsed = clock.now() - t0
    info = r.model.training_["search"]
    caps = info["time_caps_s"]
    assert info["rounds"] == 2 and caps == pytest.approx([6.0, 30.0])  # 120 s / (2 x 10), then x 9, at most 30 s
    assert budget - caps[0] <= elapsed <= budget + caps[-1]  # the budget used, overrun by at most one cap
    assert all(t < budget for t, _, _ in launches)  # no fit launched once it is spent
    stopped = [row for row in r.table if row["stopped"]]
    assert stopped and all(row["hidden"] == 20 for row in stopped)
    assert all(row["fit_s"] <= caps[row["round"]] + 1.0 + 1e-6 for row in stopped)
    # the operator candidates are fitted once, on the whole training part, and never refitted
    whole = [row["structure"] for row in r.table if sr._whole_cycles(r_opts(row))]
    assert whole and all([s for _, s, _ in launches].count(s) == 1 for s in whole)
    assert all(n == 1800 for _, s, n in launches if s in whole)
    # successive halving in brackets: round 1 refits the best third (at least two) of its bracket's round 0
    if growth == 1:  # the first bracket's halving left time to a bracket of fresh candidates
        assert info["brackets"] >= 2
    bracket = {row["structure"]: row["bracket"] for row in r.table}
    again = {s for _, s, n in launches if n == 1800 and s not in whole}
    for b in range(info["brackets"]):
        r0 = sorted((s for s in scores if bracket[s] == b), key=lambda s: scores[s])
        best = r0[:max(-(-len(r0) // 3), min(2, len(r0)))]
        promoted = [s for s in r0 if s in again]
        if b < info["brackets"] - 1:
            assert promoted == best
        else:  # the last may be cut by the budget: the best first
            assert promoted == best[:len(promoted)]
    assert r.table[0]["round"] == 1 and r.table[0]["structure"] == info["chosen"]
    assert r.table[0]["free_run_rmse"] == min(row["free_run_rmse"] for row in r.table if row["round"] == 1
                                              and row["free_run_rmse"] is not None)


def r_opts(row):
    """The options of a table row (the fields _whole_cycles reads)."""
    from piezohybrid.ident.workflow import IdentifyOptions
    model = row["model"]
    op = row["operator"] if row["operator"] and model not in ("pi", "gpi", "preisach", "boucwen") else "none"
    return IdentifyOptions(model=model, operator=op)


@pytest.mark.parametrize("opts", [
    dict(model="semilinear", hidden=3), dict(model="semilinear", hidden=3, refine=True),
    dict(model="anfis", radius=0.5), dict(model="fuzzy", radius=0.5), dict(model="arx", refine=True),
    dict(model="gpi"), dict(model="hammerstein", operator="preisach", operator_size=5),
    dict(model="arx", operator="gpi", refine=True),
], ids=lambda o: "-".join(str(v) for v in o.values()))
def test_every_fit_of_the_grid_stops_inside_a_spent_time_cap(opts):
    from piezohybrid.ident.fitprogress import FitStopped, fit_time_cap
    from piezohybrid.ident.workflow import IdentifyOptions, identify_trace
    u, y = _hammerstein(n=600)
    o = IdentifyOptions(input_lags=2, output_lags=2, **opts)
    identify_trace(u, y, DT, o)  # fits without a cap
    with pytest.raises(FitStopped, match=r"^fit: stopped at its time cap of 1e-09 s"):
        with fit_time_cap(1e-9):  # passed at the first step of any fit (an LM iteration, an epoch, a block)
            identify_trace(u, y, DT, o)


def test_a_time_cap_stops_every_start_of_a_multistart_fit():
    import itertools

    from piezohybrid.ident.fitprogress import FitStopped, fit_time_cap
    from piezohybrid.ident.semilinear import SemiLinearANN
    rng = np.random.default_rng(0)
    X = rng.standard_normal((300, 3))
    t = np.tanh(X @ np.array([1.0, -0.5, 0.2]))
    ticks = itertools.count(1)
    calls = []

    def monitor(params):  # a validation error that keeps falling: no start stops early by itself
        calls.append(1)
        return 1.0 / next(ticks)

    with fit_time_cap(1e-9):
        with pytest.raises(FitStopped):
            SemiLinearANN(n_sigmoid=3, n_linear=1, seed=0, n_starts=2, max_epochs=50).fit(X, t, monitor=monitor)
    # each start: its initial weights are monitored, then the cap stops it at the end of its first epoch (a start
    # the cap missed would monitor its 50 epochs too)
    assert len(calls) == 2


def test_the_choice_is_the_finalist_whose_worse_window_is_lowest():
    """The best FINALISTS by the validation part are refitted on the fit part less its front window and run on it
    from rest; the chosen one has the lowest max(validation score, front-window RMSE). Recomputed here by hand."""
    import piezohybrid.ident.search as sr
    from piezohybrid.ident.validation import validate
    from piezohybrid.ident.workflow import IdentifyOptions, identify_trace
    rng = np.random.default_rng(3)
    u, _, clean = _arx22(n=2000)
    y = clean + 0.05 * rng.standard_normal(u.size)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    lines = []
    r = search(u, y, dt=DT, max_candidates=12, test=0.3, grid=grid, log=lines.append)
    info = r.model.training_["search"]
    full = [row for row in r.table if row["round"] == info["rounds"] - 1 and row["free_run_rmse"] is not None]
    finalists = [row["structure"] for row in full[:sr.FINALISTS]]
    assert info["front_window"] == {"finalists": finalists, "used": True} and len(finalists) == sr.FINALISTS
    assert sum(line.startswith("front window: ") for line in lines) == sr.FINALISTS
    n_fit = int(round(u.size * 0.7))
    n_val = int(round(n_fit * 0.3))
    base = IdentifyOptions(threshold=0.01 * float(np.ptp(u[:n_fit])))
    opts = {sr._structure(o): o for o in sr._candidates(grid, base, 0)}
    worse = {}
    for row in full[:sr.FINALISTS]:
        o = opts[row["structure"]]
        model, _ = identify_trace(u[n_val:n_fit], y[n_val:n_fit], DT, replace(o, holdout=0.05))
        front = validate(model, u[:n_val], y[:n_val])["free_run"]["rmse"]
        assert row["front_window_rmse"] == pytest.approx(front, rel=1e-12)
        score = row["free_run_rmse"] * (1.0 + sr.EXTRAPOLATION_PENALTY * (row["extrapolation"] or 0.0))
        worse[row["structure"]] = max(score, front)
    assert info["chosen"] == min(worse, key=worse.get)
    assert all(row["front_window_rmse"] is None for row in r.table if row["structure"] not in finalists)
    # off: the best by the validation part, as before
    r0 = search(u, y, dt=DT, max_candidates=12, test=0.3, grid=grid, front_window=False)
    assert r0.model.training_["search"]["chosen"] == full[0]["structure"]
    assert r0.model.training_["search"]["front_window"] == {"finalists": [], "used": False}


def test_without_time_for_the_front_window_the_choice_is_by_the_validation_part():
    u, y, _ = _arx22(n=3000)
    r = search(u, y, dt=DT, budget_s=1e-9, test=0.3, grid=ARX_GRID)
    assert r.model.training_["search"]["front_window"]["used"] is False


def test_the_worse_window_decides_not_the_better_one_nor_the_validation_part_alone(monkeypatch):
    """Front-window values set by hand so that the three rules choose three different finalists."""
    import piezohybrid.ident.search as sr
    u, y, _ = _arx22(n=2000)
    grid = dict(ARX_GRID, input_lags=(0, 1, 3, 7), output_lags=(1, 2, 4, 8))
    plain = search(u, y, dt=DT, max_candidates=12, test=0.3, grid=grid, front_window=False)
    ranked = [row for row in plain.table if row["free_run_rmse"] is not None][:3]
    s2 = ranked[1]["free_run_rmse"]
    front = {ranked[0]["structure"]: 10.0 * s2, ranked[1]["structure"]: s2, ranked[2]["structure"]: 0.0}
    monkeypatch.setattr(sr, "front_window_rmse", lambda o, u, y, dt, n: front.get(sr._structure(o), 1e3))
    r = search(u, y, dt=DT, max_candidates=12, test=0.3, grid=grid)
    # validation alone: the first; the better window: the third (0); the worse window: the second
    assert r.model.training_["search"]["chosen"] == ranked[1]["structure"]
