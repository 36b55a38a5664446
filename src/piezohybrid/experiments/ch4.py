"""Chapter 4 on the stack twin: fuzzy NARX models of the actuator (ch4.2) and the hybrid velocity method (ch4.3)."""
from __future__ import annotations

import numpy as np

from ..ident.regressors import NarxSpec, build_regressors
from ..ident.sugeno import sugeno_from_subclust
from .base import ExperimentResult, experiment
from .ch4_data import training_records

#: (accept, reject) pairs of ch4.2 Table 2 and the rule counts printed there.
TABLE2 = (((0.05, 0.01), 31), ((0.2, 0.05), 24), ((0.5, 0.15), 20), ((0.8, 0.3), 13), ((0.95, 0.5), 10))
#: Fuzzy sets per input printed in Table 2, inputs in the thesis's order.
TABLE2_SETS = {(0.05, 0.01): (20, 20, 22, 22, 24, 20, 5, 8), (0.2, 0.05): (19, 19, 19, 21, 18, 19, 4, 7),
               (0.5, 0.15): (15, 16, 16, 18, 16, 17, 3, 5), (0.8, 0.3): (13, 13, 13, 12, 12, 12, 3, 4),
               (0.95, 0.5): (10, 10, 9, 10, 9, 10, 3, 3)}
#: The thesis's Table 2 column order and the regressor names it corresponds to.
TABLE2_INPUTS = (("u_k3", "u[k-3]"), ("u_k2", "u[k-2]"), ("u_k1", "u[k-1]"), ("y_k3", "y[k-3]"),
                 ("y_k2", "y[k-2]"), ("y_k1", "y[k-1]"), ("u_ex", "u_ex"), ("y_ex", "y_ex"))
EXTREMUM_THRESHOLD_V = 0.2


def _tag(x: float) -> str:
    return f"{x:g}".replace(".", "p")


def eq17_spec() -> NarxSpec:
    """The inputs of ch4.2 eq 17: u(t-1..3 ms), u_ex, y(t-1..3 ms), y_ex at Ts = 1 ms."""
    return NarxSpec(input_lags=2, output_lags=3, delay=1, use_u_ext=True, use_y_ext=True,
                    extremum_threshold=EXTREMUM_THRESHOLD_V)


def _training_rows(spec: NarxSpec, seed: int):
    xs, ts = [], []
    for rec in training_records(seed=seed):
        X, target, _ = build_regressors(spec, rec.u, rec.y)
        xs.append(X)
        ts.append(target)
    return np.vstack(xs), np.concatenate(ts)


@experiment("ch4-fuzzy-rules", "Rules and fuzzy sets per input from subtractive clustering (ch4.2 Table 2)")
def fuzzy_rules(quick: bool = False, seed: int = 0) -> ExperimentResult:
    spec = eq17_spec()
    X, y = _training_rows(spec, seed)
    if quick:
        X, y = X[::2], y[::2]
    names = spec.feature_names()
    metrics, published = {}, {}
    for (acc, rej), n_pub in TABLE2:
        fis = sugeno_from_subclust(X, y, radii=0.5, squash=1.25, accept=acc, reject=rej, input_names=names)
        tag = f"a{_tag(acc)}_r{_tag(rej)}"
        metrics[f"rules_{tag}"] = float(fis.n_rules)
        published[f"rules_{tag}"] = float(n_pub)
        sets = fis.fuzzy_sets_per_input(tol=1e-6)
        for (short, name), n_sets in zip(TABLE2_INPUTS, TABLE2_SETS[(acc, rej)]):
            metrics[f"sets_{short}_{tag}"] = float(sets[name])
            published[f"sets_{short}_{tag}"] = float(n_sets)
    notes = ["Subtractive clustering of the training regressors [X y] of eq 17 (Ts = 1 ms, five training "
             "records of ch4.2 section 3 made on the twin), range of influence 0.5 and squash factor 1.25: the "
             "thesis prints 1.25 and 0.5, which look swapped (MATLAB's defaults are 0.5 and 1.25).",
             f"Extremum threshold {EXTREMUM_THRESHOLD_V} V. A fuzzy set is counted once per input when the "
             "centres and widths of two rules' membership functions coincide (the extrema take few distinct "
             "values, so their rules share sets).",
             "quick mode clusters every second training row."]
    return ExperimentResult("ch4-fuzzy-rules", "Rules and fuzzy sets per input", metrics, published, notes,
                            {"rows": int(X.shape[0]), "inputs": names, "radius": 0.5, "squash": 1.25})
