"""Structure search of a NARX model, scored by free-run error on held-out validation data.

A candidate is one structure: input lags r_u, output lags r_y, delay d, the
last-extremum features (ch4.2 sec 3), the static map (ARX, semi-linear ANN with
its number of sigmoid neurons, Sugeno by subtractive clustering with its
range of influence, with or without ANFIS) and whether the fit is refined for
its output error (:mod:`~piezohybrid.ident.refine`). One-step error does not
rank models by their simulation error (ch4.2 Table 1), so candidates are
ranked by the **free-run** RMSE (ch4.2 eq 16) on a validation part cut from
the end of the fit data. A test part (``test``) is cut off before anything
else and never read by the search.

Strategy: successive halving over a coarse grid. Round 0 fits many candidates
cheaply (on the last fraction 3^-(R-1) of the training part, with fewer ANFIS
epochs and refinement iterations), the best third goes on to the next round
with three times the data, up to the whole training part in round R-1, where the
best two at least are fitted. Round 0 fits at least :data:`MIN_ROUND0_SAMPLES`
samples, so a shorter record has fewer rounds (:func:`data_rounds`; one: every
candidate on the whole part). The candidates are the grid in a seeded order (round robin
over the maps, cheapest first, so a small budget still tries each map), so a search with a
budget in candidates is deterministic for a seed: one halving over them.

A budget in seconds: each fit has a time cap (:func:`time_caps`: round 0's is the budget over
R x :data:`ROUND0_CANDIDATES`, a later round's up to ETA^2 times more, at most a quarter of the
budget); a fit that passes it is stopped (:func:`~piezohybrid.ident.fitprogress.fit_time_cap`:
the LM iterations, ANFIS epochs, clustering blocks and operator residuals check it) and its row says
so (``stopped``). The halving runs in brackets: a bracket's round 0 fits the next candidates of the
list until the time left is what its later rounds are projected to take (the best third's round-0
fit times, times the growth of the data and of the iterations), then the rounds run; time left after
a bracket goes to a new bracket of fresh candidates, until less than one round-0 cap is left. No fit
is launched once the budget is spent, and none runs past the budget plus the largest cap. The
candidates fitted on the whole training part, of every bracket, compete for the choice.

Operator candidates (alone, through an ARX block, as a NARX regressor) are fitted once, on the whole
training part (a hysteresis loop is learnt from whole input cycles); they do not take the places
of the others in the halving and meet them in the final ranking.

Front window: one validation part ranks candidates by the luck of its own stretch of data as much as by their
structure (near-equal scores near the noise floor). The best :data:`FINALISTS` of the candidates fitted on the
whole training part are each fitted once more on the fit part less its first ``validation`` share, and run from
rest on that front window; the choice is the finalist whose worse window (the validation part's score or the
front window's RMSE) is the lowest: a minimax choice over two stretches of time. The model kept is the one fitted
on the training part. With a time budget the halving stops at ``1 - FRONT_WINDOW_SHARE`` of it and the
front-window fits keep to the hard end below; if one could not run, the choice is by the validation part alone
(``front_window.used`` in the metadata says which). On the four records of benchmarks/README.md this rule chose
models at least as good on their test parts as the validation part alone (Duffing: half the error); it was picked
there after two other rules were tried.

Extrapolation: a candidate whose free run on the validation part drives its regressors
outside the range they took on its fit data (:func:`~piezohybrid.ident.validation.extrapolation`)
is asked for values its map was never fitted on, and may hold by luck on this validation
part only; its score is the free-run RMSE times ``1 + EXTRAPOLATION_PENALTY * f``, with f the
fraction of validation samples with any regressor outside, and f is in the table
(column ``extrapolation``).

Every fit goes through :func:`~piezohybrid.ident.workflow.identify_trace`
(fit on the first part of the record it is given, validate on the rest).
"""
from __future__ import annotations

import contextlib
import csv
import io
import math
import time
from dataclasses import dataclass, replace
from itertools import product
from pathlib import Path

import numpy as np

from ..errors import PiezoValueError, require_in_range, require_int, require_positive, require_signal
from .fitprogress import FitStopped, fit_time_cap
from .narx import NarxModel
from .operators import OPERATORS, OperatorModel, validate_operator_model
from .validation import validate
from .workflow import IdentifyOptions, identify_trace, refine_iterations

__all__ = ["search", "SearchResult", "held_out_metrics", "default_grid", "table_csv", "write_table", "table_lines",
           "TABLE_COLUMNS"]

#: Columns of the search table (errors in output units, fit time in seconds over all its rounds; ``round``: the
#: round whose data the last fit used, R-1 for the whole training part; ``stopped``: that fit passed its time cap;
#: ``bracket``: the bracket of the halving it ran in; ``front_window_rmse``: a finalist's free-run RMSE on the front
#: window, module docstring).
TABLE_COLUMNS = ("structure", "model", "input_lags", "output_lags", "delay", "extrema", "hidden", "radius",
                 "refine", "one_step_rmse", "free_run_rmse", "free_run_nrmse", "extrapolation", "fit_s", "round",
                 "error", "operator", "stopped", "bracket", "front_window_rmse")
#: Weight of the extrapolation fraction in a candidate's score (module docstring).
EXTRAPOLATION_PENALTY = 1.0
#: Default number of candidates of a search without a budget.
DEFAULT_CANDIDATES = 27
#: Successive halving keeps the best 1/ETA of each round, which fits ETA times the data of the round before.
ETA = 3
#: Round 0 fits at least this many samples of the training part: on round 0's ninth of a 2400-sample record
#: (140-190 samples) the eventual winners of the long searches diverged or their clustering failed (the WH
#: winner, a refined semi-linear ANN, scored a free-run RMSE of 1e50 V there; the stack's, a refined fuzzy model,
#: 4028 um one step), so records too short for this many in round 0 get fewer rounds.
MIN_ROUND0_SAMPLES = 400
#: Rounds at most (round 0 on a ninth of the training part).
MAX_ROUNDS = 3
#: A time budget caps each candidate's round-0 fit at the budget / (rounds x this), so round 0 tries at least this
#: many candidates before one slow fit could spend its share (a 20-neuron ANN fit of 35-137 s used to end round 0
#: after 4-11 candidates).
ROUND0_CANDIDATES = 10
#: No candidate's cap exceeds this share of the time budget (a later round's fit on more data gets a larger cap).
MAX_CAP_SHARE = 0.25
#: Refinement iterations per stage of a candidate, at most (scaled by its share of the data in the early rounds):
#: half of a semi-linear ``identify``'s default (workflow.SEMILINEAR_REFINE_ITER), for the search ranks hundreds of
#: structures within its budget and a refined fit is its costliest candidate; the other maps' 30 are kept.
SEARCH_REFINE_ITER = 80
#: The best this many by the validation part are scored on the front window before the choice (module docstring).
FINALISTS = 5
#: Share of a time budget the halving leaves for the finalists' front-window fits.
FRONT_WINDOW_SHARE = 0.15


def default_grid() -> dict:
    """The coarse grid searched by default: lags, delay, extrema, maps with their sizes, refinement."""
    return {
        "input_lags": (1, 2, 4, 7),
        "output_lags": (1, 2, 4, 8),
        "delay": (1, 2),
        "extrema": ("none", "u"),
        # hysteresis operators (ident.operators: alone, through an ARX block, as a NARX regressor) come early in
        # the round robin: their fits take a second or two, so a time budget spent on the slower maps still
        # tries them (with them after the Sugeno maps, a 120 s search of the twin's 1 Hz record never reached one)
        "maps": (("arx", {}), ("hammerstein", {"operator": "gpi"}), ("gpi", {}), ("arx", {"operator": "gpi"}),
                 ("semilinear", {"hidden": 5}), ("hammerstein", {"operator": "boucwen"}), ("preisach", {}),
                 ("boucwen", {}), ("semilinear", {"hidden": 10}), ("semilinear", {"hidden": 20}),
                 ("fuzzy", {"radius": 0.3}), ("fuzzy", {"radius": 0.6}), ("anfis", {"radius": 0.5}),
                 ("semilinear", {"hidden": 5, "operator": "gpi"})),
        "refine": (False, True),
    }


#: Cost rank of the maps for the round-robin order (fit time grows along it; semi-linear by its hidden size).
#: An operator alone is one cheap fit (NNLS or a few-parameter least squares, a second or two), as cheap as
#: an ARX; through an ARX block it is refitted jointly (tens of seconds), still cheaper than the Sugeno maps.
MAP_COST = {"arx": 0, "pi": 0, "gpi": 0, "preisach": 0, "boucwen": 0, "hammerstein": 1, "fuzzy": 2, "anfis": 3,
            "semilinear": 4}


def _map_cost(model: str, extra: dict) -> tuple:
    return MAP_COST.get(model, len(MAP_COST)), int(extra.get("hidden", 0)), -float(extra.get("radius", 0.0))


def _candidates(grid: dict, base: IdentifyOptions, seed: int) -> list[IdentifyOptions]:
    """The grid's structures in a seeded order: shuffled within each map, then round robin over the maps, the
    cheapest map first (:data:`MAP_COST`)."""
    for key in ("input_lags", "output_lags", "delay", "extrema", "maps", "refine"):
        if key not in grid or len(grid[key]) == 0:
            raise PiezoValueError(f"grid: expected a non-empty entry {key!r}, got {grid.get(key)!r}")
    rng = np.random.default_rng(seed)
    per_map = []
    for model, extra in grid["maps"]:
        combos = list(product(grid["input_lags"], grid["output_lags"], grid["delay"], grid["extrema"],
                              grid["refine"]))
        if model in OPERATORS:  # an operator alone has no lags, delay, extrema or refinement: one candidate
            combos = combos[:1]
        order = rng.permutation(len(combos))
        opts = []
        for i in order:
            ru, ry, d, ext, ref = combos[int(i)]
            o = replace(base, model=model, input_lags=int(ru), output_lags=int(ry), delay=int(d), extrema=ext,
                        refine=bool(ref), rcond=None, **extra)
            o.validate()
            opts.append(o)
        per_map.append((_map_cost(model, extra), len(per_map), opts))
    # round robin over the maps, cheapest first: a semi-linear ANN of 20 neurons costs 50-140 s even on round 0's
    # ninth of a 2400-sample record (this shared 2-core machine), more than round 0's share of a 120 s budget, so
    # in the grid's order (ARX, then the ANNs) the fuzzy and ANFIS maps were never tried
    per_map = [opts for _, _, opts in sorted(per_map, key=lambda t: (t[0], t[1]))]
    out = []
    for i in range(max(len(p) for p in per_map)):
        out += [p[i] for p in per_map if i < len(p)]
    return out


def data_rounds(n_train: int) -> int:
    """Rounds of the halving for a training part of ``n_train`` samples: round 0 fits 3^-(R-1) of it, at least
    :data:`MIN_ROUND0_SAMPLES` samples, and R <= :data:`MAX_ROUNDS` (1: every candidate on the whole part)."""
    r = 1
    while r < MAX_ROUNDS and n_train >= MIN_ROUND0_SAMPLES * ETA ** r:
        r += 1
    return r


def time_caps(budget_s: float, rounds: int) -> list[float]:
    """Time cap [s] of one candidate's fit in each round of a search with a time budget of ``budget_s`` [s].

    Round 0: ``budget_s / (rounds * ROUND0_CANDIDATES)`` (each round's share of the budget over at least
    :data:`ROUND0_CANDIDATES` fits). Each round after multiplies it by ETA^2 (ETA times the data, and the ANFIS
    epochs and refinement iterations grow with the data too), up to :data:`MAX_CAP_SHARE` of the budget.
    """
    c0 = budget_s / (rounds * ROUND0_CANDIDATES)
    top = max(c0, MAX_CAP_SHARE * budget_s)
    return [min(top, c0 * float(ETA) ** (2 * r)) for r in range(rounds)]


def _capped(cap):
    """The time cap of one fit (:func:`~piezohybrid.ident.fitprogress.fit_time_cap`), or no cap for None."""
    return contextlib.nullcontext() if cap is None else fit_time_cap(cap)


def _whole_cycles(o: IdentifyOptions) -> bool:
    """True for the operator candidates fitted on the whole training part in every round: an operator alone or
    through an ARX block (cheap fits; a hysteresis loop is learnt from whole input cycles, and a ninth of a slow
    record holds less than one: the twin's 1 Hz sine fitted on 470 samples scored 0.40 um against 0.027 um)."""
    return o.model in OPERATORS or o.model == "hammerstein" or (o.model == "arx" and o.operator != "none")


def _structure(o: IdentifyOptions) -> str:
    if o.model in OPERATORS:
        return f"{o.model} operator alone"
    size = {"semilinear": f"(h={o.hidden})", "fuzzy": f"(r={o.radius:g})", "anfis": f"(r={o.radius:g})",
            "hammerstein": f"({o.operator})"}
    op = f" +{o.operator}" if o.operator != "none" and o.model != "hammerstein" else ""
    return (f"{o.model}{size.get(o.model, '')}{op} u{o.input_lags} y{o.output_lags} d{o.delay} ext={o.extrema}"
            + (" refine" if o.refine else ""))


def _row(o: IdentifyOptions) -> dict:
    sized = o.model in ("fuzzy", "anfis")
    return {"structure": _structure(o), "model": o.model, "input_lags": o.input_lags, "output_lags": o.output_lags,
            "delay": o.delay, "extrema": o.extrema, "hidden": o.hidden if o.model == "semilinear" else None,
            "radius": o.radius if sized else None, "refine": o.refine, "one_step_rmse": None,
            "free_run_rmse": None, "free_run_nrmse": None, "extrapolation": None, "fit_s": 0.0, "round": 0,
            "error": None, "operator": o.model if o.model in OPERATORS else (None if o.operator == "none" else o.operator),
            "stopped": False, "bracket": 0, "front_window_rmse": None}


def front_window_rmse(o: IdentifyOptions, u, y, dt: float, n_window: int) -> float:
    """Free-run RMSE [output units] of candidate ``o`` on the front window ``u[:n_window]`` of a fit part ``u``,
    ``y``, from rest, fitted on the rest of the fit part (its last 5 % held out by ``identify_trace``) with the
    search's refinement iterations; inf where the fit fails or the run is not finite."""
    o = replace(o, holdout=0.05, refine_iter=max(3, min(refine_iterations(o), SEARCH_REFINE_ITER)))
    try:
        model, _ = identify_trace(u[n_window:], y[n_window:], dt, o)
        if isinstance(model, OperatorModel):
            met = validate_operator_model(model, u[:n_window], y[:n_window])
        else:
            met = validate(model, u[:n_window], y[:n_window])
        r = float(met["free_run"]["rmse"])
    except (PiezoValueError, ArithmeticError, np.linalg.LinAlgError, ValueError, FitStopped):
        return math.inf
    return r if math.isfinite(r) else math.inf


def _finite_or_none(x):
    return float(x) if x is not None and math.isfinite(x) else None


@dataclass
class SearchResult:
    """Outcome of :func:`search`.

    ``model`` is the best candidate fitted on the whole training part,
    ``options`` its settings, ``table`` one row per candidate (columns
    :data:`TABLE_COLUMNS`; errors on the validation part [output units], None
    where a fit failed or diverged) sorted by round reached and free-run error,
    and ``test`` the :func:`~piezohybrid.ident.validation.validate` metrics of
    the model on the test part (None without a finite test part).
    """

    model: NarxModel
    options: IdentifyOptions
    table: list
    test: dict | None


def held_out_metrics(model, u, y, n_fit: int) -> dict | None:
    """The metrics of ``model`` on the test part ``u[n_fit:]``, ``y[n_fit:]`` of a record, its lags (and an
    operator's state, which follows from the inputs before the part) taken from the samples before it;
    None when there is no test part or it is not finite."""
    if n_fit >= u.size:
        return None
    ut, yt = u[n_fit:], y[n_fit:]
    if not (np.isfinite(ut).all() and np.isfinite(yt).all() and ut.size > model.first_index):
        return None
    k = n_fit - model.first_index
    if isinstance(model, OperatorModel):
        return validate_operator_model(model, u[k:], y[k:], u_before=u[:k])
    return validate(model, u[k:], y[k:])


def search(us, ys, *, dt: float, budget_s: float | None = None, max_candidates: int | None = None,
           test: float = 0.0, validation: float = 0.3, grid: dict | None = None,
           base: IdentifyOptions | None = None, seed: int = 0, log=None, front_window: bool = True) -> SearchResult:
    """Search the NARX structure of one record by successive halving (module docstring).

    Parameters
    ----------
    us, ys : array_like (n,)
        Input [input units] and output [output units] of one record.
    dt : float
        Sampling interval [s].
    budget_s : float, optional
        Time budget [s] (module docstring: brackets of the halving, each fit capped,
        no fit launched once it is spent, none running past it plus the largest cap).
        If no candidate reached the whole training part in it, the best of the
        highest round reached is refitted on it (within the same hard end).
    max_candidates : int, optional
        Number of structures tried (rows of the table), exactly, unless the
        grid has fewer. Default: 27 without a time budget, the whole grid
        with one.
    test : float
        Fraction at the end of the record kept as the test part: never read by
        the search, only by the final report of the chosen model (0: none).
    validation : float
        Fraction at the end of the remaining fit data that scores the candidates.
    grid : dict, optional
        Grid as :func:`default_grid` returns.
    base : IdentifyOptions, optional
        Settings not searched (accept, reject, threshold, seed, epochs, refine_iter).
    seed : int
        Seed of the candidate order.
    front_window : bool
        Choose among the finalists by the worse of the validation part and the front window (module
        docstring); False: by the validation part alone, the whole budget for the halving.
    log : callable, optional
        Called with one line per finished fit: ``round R: <structure>: one-step RMSE x, free-run RMSE y (t s),
        outside the training range f`` (f: the extrapolation share, module docstring), or
        ``round R: <structure>: fit: stopped at its time cap of c s (after t s)``.
    """
    u_all = np.asarray(us, dtype=float)
    y_all = np.asarray(ys, dtype=float)
    if u_all.ndim != 1 or y_all.shape != u_all.shape:
        raise PiezoValueError(f"ys: expected a 1-D record as long as us {u_all.shape}, got shape {y_all.shape}")
    require_positive("dt", dt)
    if test != 0.0:
        require_in_range("test", test, 0.05, 0.9)
    require_in_range("validation", validation, 0.05, 0.9)
    if budget_s is not None:
        require_positive("budget_s", budget_s)
    n_fit = int(round(u_all.size * (1.0 - test)))
    u = require_signal("us (fit part)", u_all[:n_fit])
    y = require_signal("ys (fit part)", y_all[:n_fit])
    base = IdentifyOptions() if base is None else base
    if base.threshold is None:  # one extremum threshold for every sub-record of the search
        base = replace(base, threshold=0.01 * float(np.ptp(u)))
    cands = _candidates(default_grid() if grid is None else grid, base, seed)
    if max_candidates is not None:
        require_int("max_candidates", max_candidates, minimum=1)
        cands = cands[:max_candidates]
    elif budget_s is None:
        cands = cands[:DEFAULT_CANDIDATES]
    n_val = int(round(n_fit * validation))
    n_train = n_fit - n_val
    rows = [_row(o) for o in cands]
    scores = [math.inf] * len(cands)
    models: list = [None] * len(cands)
    start = time.perf_counter()

    def n_rounds(n):
        r = 1
        while n > 1:
            n = -(-n // ETA)
            r += 1
        return r

    # rounds of the halving: as many as the training part allows with round 0 on MIN_ROUND0_SAMPLES or more (a
    # candidate budget: no more than halving its candidates down to one takes)
    levels = data_rounds(n_train) if budget_s is not None else min(data_rounds(n_train), n_rounds(len(cands)))
    # the holdout of a sub-record at most 0.85 (IdentifyOptions accepts up to 0.9)
    f0 = min(1.0, max(float(ETA) ** -(levels - 1), n_val * (1.0 / 0.85 - 1.0) / n_train))

    def fraction(rnd):
        """Fraction of the training part fitted in round ``rnd``: three times the round before, 1 in the last."""
        return 1.0 if rnd >= levels - 1 else min(1.0, f0 * float(ETA) ** rnd)

    caps = None if budget_s is None else time_caps(budget_s, levels)
    # no fit runs past this: the budget plus the largest cap (a fit launched just before the budget is spent)
    hard_end = None if budget_s is None else start + budget_s + caps[-1]
    # the halving's part of the budget: the rest is for the finalists' front window
    halving_s = None if budget_s is None else budget_s * (1.0 - (FRONT_WINDOW_SHARE if front_window else 0.0))
    full = [False] * len(cands)  # fitted on the whole training part
    bracket_of = [0] * len(cands)

    def fit(i, rnd, frac):
        if _whole_cycles(cands[i]):
            frac = 1.0
        full[i] = frac >= 1.0
        k0 = n_train - int(round(n_train * frac))
        o = cands[i]
        o = replace(o, holdout=n_val / (n_fit - k0), epochs=max(2, int(round(o.epochs * frac))),
                    refine_iter=max(3, int(round(min(refine_iterations(o), SEARCH_REFINE_ITER) * frac))))
        # the time cap of the round whose data it fits (the last round's for a fit on the whole training part),
        # never past the hard end
        cap = None if caps is None else max(1e-3, min(caps[levels - 1 if full[i] else rnd],
                                                      hard_end - time.perf_counter()))
        t0 = time.perf_counter()
        try:
            with _capped(cap):
                model, met = identify_trace(u[k0:], y[k0:], dt, o)
            fr = met["free_run"]["rmse"]
            ext = met.get("extrapolation")
            outside = None if ext is None else ext["overall"]
            score = fr * (1.0 + EXTRAPOLATION_PENALTY * (outside or 0.0)) if math.isfinite(fr) else math.inf
            rows[i].update(one_step_rmse=_finite_or_none(met["one_step"]["rmse"]), free_run_rmse=_finite_or_none(fr),
                           free_run_nrmse=_finite_or_none(met["free_run"]["nrmse"]), extrapolation=outside,
                           error=None, stopped=False)
        except (PiezoValueError, ArithmeticError, np.linalg.LinAlgError, ValueError, FitStopped) as exc:
            model, score = None, math.inf
            rows[i].update(one_step_rmse=None, free_run_rmse=None, free_run_nrmse=None, extrapolation=None,
                           error=str(exc)[:200], stopped=isinstance(exc, FitStopped))
        rows[i]["fit_s"] = round(rows[i]["fit_s"] + time.perf_counter() - t0, 4)
        rows[i]["round"] = levels - 1 if full[i] else rnd  # the round whose data it was fitted on
        rows[i]["bracket"] = bracket_of[i]
        scores[i], models[i] = score, model
        if log is not None:
            os_, fr = rows[i]["one_step_rmse"], rows[i]["free_run_rmse"]
            ext = rows[i]["extrapolation"]
            if rows[i]["stopped"]:
                log(f"round {rows[i]['round']}: {rows[i]['structure']}: {rows[i]['error']}")
                return
            log(f"round {rows[i]['round']}: {rows[i]['structure']}: one-step RMSE "
                f"{'failed' if os_ is None else format(os_, '.6g')}"
                f", free-run RMSE {'failed' if fr is None else format(fr, '.6g')} ({rows[i]['fit_s']:.2f} s)"
                + ("" if ext is None else f", outside the training range {ext:.6g}"))

    def promoted(group, rnd):
        """The candidates of ``group`` (fitted on part of the data) that go on to round ``rnd``: the best third by
        score, in the last round at least two (a ranking made on part of the data can turn over at the full
        length: a refined ARX of the WH benchmark had validation RMSE 0.06 on a third, 0.36 on all of it); a
        failed or stopped fit never goes on."""
        ok = sorted((i for i in group if models[i] is not None), key=lambda i: (scores[i], i))
        n_keep = -(-len(ok) // ETA)
        if rnd == levels - 1:
            n_keep = max(n_keep, min(2, len(ok)))
        return ok[:n_keep]

    def growth(i, rnd):
        """Cost of candidate i's fit in round ``rnd`` over its fit in round 0: the data grows by fraction(rnd) /
        fraction(0), and so do the ANFIS epochs and the refinement iterations (``fit`` scales them)."""
        g = fraction(rnd) / fraction(0)
        return g * g if cands[i].refine or cands[i].model == "anfis" else g

    def projected(group):
        """Time [s] the later rounds of a bracket whose round 0 is ``group`` would take (each fit at most its cap)."""
        keep, total = [i for i in group if not full[i]], 0.0
        for rnd in range(1, levels):
            keep = promoted(keep, rnd)
            total += sum(min(caps[rnd], rows[i]["fit_s"] * growth(i, rnd)) for i in keep)
        return total

    def spent():
        return time.perf_counter() - start

    # Successive halving in brackets. A bracket's round 0 fits the next candidates of the list on fraction(0) of the
    # training part; with a time budget it stops when the remaining time is what its later rounds would take
    # (projected), so the budget is spread over the rounds and used whole: a bracket that ends early leaves its
    # time to the next bracket of fresh candidates. Each later round refits the best third on three times the
    # data. The candidates fitted on the whole training part, in any bracket or round, are ranked together.
    nxt, bracket = 0, 0
    while nxt < len(cands):
        if budget_s is not None and nxt > 0 and halving_s - spent() < caps[0]:
            break  # no time for a round-0 fit within its cap: the budget is used
        group = []
        while nxt < len(cands):
            if budget_s is not None and group and (spent() >= halving_s or spent() + projected(group) > halving_s):
                break
            bracket_of[nxt] = bracket
            fit(nxt, 0, fraction(0))
            group.append(nxt)
            nxt += 1
        alive = [i for i in group if not full[i]]
        for rnd in range(1, levels):
            done = []
            for i in promoted(alive, rnd):
                if budget_s is not None and spent() >= halving_s:
                    break
                fit(i, rnd, fraction(rnd))
                done.append(i)
            alive = [i for i in done if not full[i]]
        bracket += 1
    n_tried = nxt
    if n_tried < len(cands):  # a time budget cut the list: the table holds what was tried
        rows, cands, scores, models = rows[:n_tried], cands[:n_tried], scores[:n_tried], models[:n_tried]
    pool = [i for i in range(n_tried) if full[i] and models[i] is not None]
    fitted = [i for i in range(n_tried) if models[i] is not None]
    if not pool and fitted:  # the budget ran out before any candidate reached the whole training part
        best = min(fitted, key=lambda i: (-rows[i]["round"], scores[i], i))
        fit(best, levels - 1, 1.0)
        pool = [best] if models[best] is not None else []
        fitted = [i for i in range(n_tried) if models[i] is not None]
    finalists = sorted(pool, key=lambda i: (scores[i], i))[:FINALISTS] if front_window and len(pool) > 1 else []
    front: dict = {}
    for i in finalists:  # each scored on the front window; none launched past the hard end
        left = None if hard_end is None else hard_end - time.perf_counter()
        if left is not None and left < 1e-3:
            break
        t0 = time.perf_counter()
        with _capped(None if caps is None else min(caps[levels - 1], left)):
            front[i] = front_window_rmse(cands[i], u, y, dt, n_val)
        rows[i]["front_window_rmse"] = _finite_or_none(front[i])
        rows[i]["fit_s"] = round(rows[i]["fit_s"] + time.perf_counter() - t0, 4)
        if log is not None:
            v = rows[i]["front_window_rmse"]
            log(f"front window: {rows[i]['structure']}: free-run RMSE {'failed' if v is None else format(v, '.6g')}")
    used = bool(finalists) and len(front) == len(finalists)
    if used:  # the worse of the two windows: a score lucky on one stretch of data does not win
        best = min(finalists, key=lambda i: (max(scores[i], front[i]), i))
    elif pool:
        best = min(pool, key=lambda i: (scores[i], i))
    elif fitted:  # its refit failed: the best fitted candidate of the highest round instead
        best = min(fitted, key=lambda i: (-rows[i]["round"], scores[i], i))
    else:
        raise PiezoValueError(f"search: expected at least one candidate to fit, got {len(rows)} failures; "
                              f"first error: {rows[0]['error']}")
    order = sorted(range(len(rows)), key=lambda i: (-rows[i]["round"], scores[i], i))
    table = [rows[i] for i in order]
    model = models[best]
    test_metrics = held_out_metrics(model, u_all, y_all, n_fit)
    model.training_["search"] = {
        "chosen": rows[best]["structure"], "table": table, "rounds": levels, "brackets": bracket, "seed": seed,
        "time_caps_s": None if caps is None else [round(c, 4) for c in caps],
        "budget_s": budget_s, "max_candidates": max_candidates, "validation": validation, "test": test,
        "front_window": {"finalists": [rows[i]["structure"] for i in finalists], "used": used},
        "elapsed_s": round(time.perf_counter() - start, 3),
    }
    return SearchResult(model=model, options=cands[best], table=table, test=test_metrics)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return format(v, ".6g")
    return str(v)


def table_csv(table) -> str:
    """The search table as CSV text (header :data:`TABLE_COLUMNS`)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(TABLE_COLUMNS)
    for row in table:
        w.writerow([_cell(row.get(c)) for c in TABLE_COLUMNS])
    return buf.getvalue()


def write_table(table, path) -> Path:
    """Write the search table as CSV to ``path`` (replaced atomically)."""
    from ..io.atomic import atomic_write_text
    return atomic_write_text(Path(path), table_csv(table))


def table_lines(table, unit: str = "") -> list[str]:
    """The search table as aligned text lines (validation errors in ``unit``)."""
    width = max([len("structure")] + [len(r["structure"]) for r in table])
    out = [f"{'structure':{width}s}  {'one-step RMSE':>13s}  {'free-run RMSE':>13s}  {'front window':>12s}  "
           f"{'outside':>7s}  {'fit s':>7s}  round"]
    for r in table:
        one = "failed" if r["one_step_rmse"] is None else format(r["one_step_rmse"], ".4g")
        free = ("stopped" if r.get("stopped") else "failed" if r.get("error") else "diverged") \
            if r["free_run_rmse"] is None else format(r["free_run_rmse"], ".4g")
        one = "stopped" if r.get("stopped") else one
        ext = "-" if r.get("extrapolation") is None else f"{r['extrapolation']:.1%}"
        front = "-" if r.get("front_window_rmse") is None else format(r["front_window_rmse"], ".4g")
        out.append(f"{r['structure']:{width}s}  {one:>13s}  {free:>13s}  {front:>12s}  {ext:>7s}  {r['fit_s']:7.2f}  "
                   f"{r['round']:5d}")
    out[0] += f"   (RMSE in {unit}; " if unit else "   ("
    out[0] += "front window: a finalist's free run on the fit part's first 30 %, the choice by the worse of its two; "
    out[0] += "outside: share of the free run with a regressor beyond its training range"
    out[0] += "; stopped: the fit passed its time cap)" if any(r.get("stopped") for r in table) else ")"
    return out
