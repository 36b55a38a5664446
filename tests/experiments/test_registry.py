"""Tests of the experiment registry and the result type (experiments/base.py).

Expectations: the ids of issue 2, unique and in thesis order; clear errors for
unknown and duplicate ids; ``ExperimentResult.to_dict`` is strict JSON (no NaN,
no numpy scalars) whatever the metrics hold; every experiment's published
values are named like its metrics (quick runs of the cheap experiments only).
"""
import json
import math
import re

import numpy as np
import pytest

from piezohybrid.errors import PiezoValueError
from piezohybrid.experiments import REGISTRY, Experiment, ExperimentResult, experiment, get, ids

ISSUE_IDS = ("ch2-creep-step", "ch3-hysteresis-10hz", "ch3-triangle-errors", "ch3-charge-displacement",
             "ch3-snr", "ch3-voltage-drop", "ch3-dca-bandwidth", "ch3-sensing-resistor")
CHEAP = ("ch3-sensing-resistor", "ch3-dca-bandwidth", "ch3-charge-displacement")


@pytest.fixture(scope="module")
def cheap_results():
    return {eid: get(eid).run(quick=True, seed=0) for eid in CHEAP}


def test_ids_unique_complete_and_in_thesis_order():
    all_ids = ids()
    assert len(all_ids) == len(set(all_ids))
    assert set(ISSUE_IDS) <= set(all_ids)
    chapters = [int(re.match(r"ch(\d+)-", eid).group(1)) for eid in all_ids]
    assert chapters == sorted(chapters)
    assert all_ids.index("ch2-creep-step") < min(all_ids.index(e) for e in all_ids if e.startswith("ch3-"))
    for eid in all_ids:
        assert re.fullmatch(r"ch\d+-[a-z0-9-]+", eid), eid  # lower case, 'p' for a decimal point, no dots
        assert REGISTRY[eid].id == eid and REGISTRY[eid].title


def test_get_returns_the_registered_experiment():
    for eid in ids():
        exp = get(eid)
        assert isinstance(exp, Experiment) and exp.id == eid


@pytest.mark.parametrize("bad", ["ch3-nope", "", "CH3-SNR", None])
def test_get_unknown_id_lists_valid_ids(bad):
    with pytest.raises(PiezoValueError) as info:
        get(bad)
    msg = str(info.value)
    assert repr(bad) in msg
    for eid in ids():
        assert eid in msg


def test_registering_an_id_twice_is_an_error():
    existing = ids()[0]
    before = dict(REGISTRY)
    with pytest.raises(PiezoValueError, match=existing):
        experiment(existing, "duplicate")(lambda quick=False, seed=0: None)
    assert REGISTRY == before and REGISTRY[existing].title != "duplicate"


def test_to_dict_is_strict_json_with_nan_metrics():
    res = ExperimentResult("x-test", "t", {"a": float("nan"), "b": np.float64(np.inf), "c": np.float32("nan"),
                                           "d": np.float64(2.5), "e": 3},
                           published={"a": 1.0, "d": -np.inf}, notes=["n"],
                           params={"n": np.int64(4), "flag": np.bool_(True), "nested": {"v": [np.nan, 1.0]},
                                   "pair": (np.float64(1.5), float("-inf"))},
                           figures=lambda: {})
    d = res.to_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["id"] == "x-test" and back["title"] == "t" and back["notes"] == ["n"]
    assert back["metrics"] == {"a": None, "b": None, "c": None, "d": 2.5, "e": 3}
    assert back["published"] == {"a": 1.0, "d": None}
    assert back["params"] == {"n": 4, "flag": True, "nested": {"v": [None, 1.0]}, "pair": [1.5, None]}
    assert "figures" not in back
    assert "twin" in back["source"]
    assert res.metrics["a"] != res.metrics["a"]  # to_dict does not modify the result itself


def test_to_dict_converts_numpy_arrays():
    res = ExperimentResult("x-test", "t", {"a": 1.0}, params={"freqs_hz": np.array([1.0, np.nan, 3.0])})
    back = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert back["params"]["freqs_hz"] == [1.0, None, 3.0]


@pytest.mark.parametrize("eid", CHEAP)
def test_cheap_results_published_keys_are_metrics_and_json_safe(cheap_results, eid):
    res = cheap_results[eid]
    assert res.id == eid
    assert set(res.published) <= set(res.metrics)
    assert res.metrics and all(isinstance(k, str) for k in res.metrics)
    back = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert set(back["metrics"]) == set(res.metrics)
    for k, v in res.metrics.items():
        assert back["metrics"][k] == (float(v) if math.isfinite(v) else None)
    assert back["published"] == {k: float(v) for k, v in res.published.items()}


def test_cheap_results_have_the_issue_metric_names(cheap_results):
    assert {"rs_ohm", "min_frequency_hz"} <= set(cheap_results["ch3-sensing-resistor"].metrics)
    assert {"gain_db_f10000", "phase_deg_f10000", "dc_gain", "k_max_stable", "sim_bandwidth_hz"} <= set(
        cheap_results["ch3-dca-bandwidth"].metrics)
    assert {"phase_lag_deg_f1", "phase_lag_deg_f20", "phase_lag_deg_f100", "phase_lag_deg_f500"} <= set(
        cheap_results["ch3-charge-displacement"].metrics)


def test_runs_are_deterministic_for_a_seed():
    a = get("ch3-charge-displacement").run(quick=True, seed=3).metrics
    b = get("ch3-charge-displacement").run(quick=True, seed=3).metrics
    c = get("ch3-charge-displacement").run(quick=True, seed=4).metrics
    assert a == b
    assert a != c  # the seed reaches the twin's noise
