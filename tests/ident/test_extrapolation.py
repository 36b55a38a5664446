"""Training ranges of the regressors and the extrapolation share of a free run (issue 15 item 5)."""
import json

import numpy as np
import pytest

from piezohybrid.errors import PiezoValueError
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.modelfile import ModelFileError, load_model, save_model
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.validation import (RANGES_KEY, extrapolation, regressor_ranges, validate,
                                          validate_records)
from piezohybrid.ident.workflow import IdentifyOptions, identify_trace


def _system(u):
    """y[k] = 0.5 y[k-1] + u[k-1] (d 1, r_u 0, r_y 1)."""
    y = np.zeros(u.size)
    for k in range(1, u.size):
        y[k] = 0.5 * y[k - 1] + u[k - 1]
    return y


def _model(u, y):
    spec = NarxSpec(input_lags=0, output_lags=1, delay=1)
    m = NarxModel(spec, ARX(), dt=1e-3).fit(u, y)
    m.training_[RANGES_KEY] = regressor_ranges(spec, u, y)
    return m


def test_ranges_are_the_min_and_max_of_each_regressor_column():
    rng = np.random.default_rng(0)
    u = rng.uniform(-1.0, 1.0, 300)
    y = _system(u)
    r = regressor_ranges(NarxSpec(input_lags=0, output_lags=1, delay=1), u, y)
    assert r["features"] == ["u[k-1]", "y[k-1]"]
    # the rows are k = 1 .. n-1: u[k-1] and y[k-1] over samples 0 .. n-2
    assert r["min"] == [u[:-1].min(), y[:-1].min()] and r["max"] == [u[:-1].max(), y[:-1].max()]


def test_the_extrapolation_share_equals_a_hand_count():
    rng = np.random.default_rng(1)
    u_fit = rng.uniform(-1.0, 1.0, 2000)
    m = _model(u_fit, _system(u_fit))
    lo_u, hi_u = m.training_[RANGES_KEY]["min"][0], m.training_[RANGES_KEY]["max"][0]
    # test input: the training range, and exactly 60 of its 400 samples (15 %) at 1.5 x its extremes, 30 on either side
    u = rng.uniform(lo_u, hi_u, 400)
    beyond = rng.choice(np.arange(399), 60, replace=False)  # u[399] is in no regressor (it drives y[400])
    u[beyond[:30]] = 1.5 * hi_u
    u[beyond[30:]] = 1.5 * lo_u
    y = _system(u) + 0.3 * rng.standard_normal(u.size)  # measured with noise: the free run differs from one-step
    ext = extrapolation(m, u, m.predict(u, y))
    # hand count: the free run of y[k] = 0.5 y[k-1] + u[k-1] from the measured y[0], simulated here, then its
    # regressor rows k = 1..399
    ys = np.zeros(u.size)
    ys[0] = y[0]
    for k in range(1, u.size):
        ys[k] = 0.5 * ys[k - 1] + u[k - 1]
    lo_y, hi_y = m.training_[RANGES_KEY]["min"][1], m.training_[RANGES_KEY]["max"][1]
    out_u = (u[:-1] < lo_u) | (u[:-1] > hi_u)
    out_y = (ys[:-1] < lo_y) | (ys[:-1] > hi_y)
    assert (ys[:-1] < lo_y).sum() > 0 and (ys[:-1] > hi_y).sum() > 0  # the output leaves on both sides
    assert out_u.sum() == 60
    assert ext["n_samples"] == 399
    assert ext["per_feature"]["u[k-1]"] == pytest.approx(60 / 399, abs=1e-12)
    assert ext["per_feature"]["y[k-1]"] == pytest.approx(out_y.mean(), abs=1e-12)
    assert ext["overall"] == pytest.approx((out_u | out_y).mean(), abs=1e-12)
    assert out_y.sum() > 0 and (out_u | out_y).sum() > 60  # the output leaves its range too, after some inputs
    # validate carries the same numbers; inside the training range there is none
    assert validate(m, u, y)["extrapolation"] == ext
    inside = rng.uniform(0.5 * lo_u, 0.5 * hi_u, 400)
    assert validate(m, inside, _system(inside))["extrapolation"]["overall"] == 0.0


def test_identify_trace_stores_the_ranges_of_its_fit_part():
    rng = np.random.default_rng(2)
    u = rng.uniform(-1.0, 1.0, 1000)
    u[900:] *= 3.0  # the held-out part (last 30 %) reaches beyond the fit part
    y = _system(u)
    model, met = identify_trace(u, y, 1e-3, IdentifyOptions(model="arx", input_lags=0, output_lags=1, delay=1))
    r = model.training_[RANGES_KEY]
    assert r == regressor_ranges(model.spec, u[:700], y[:700])
    assert met["extrapolation"]["overall"] > 0.0
    assert met["extrapolation"] == extrapolation(model, u[700:], model.predict(u[700:], y[700:]))


def test_validate_records_validates_each_record():
    rng = np.random.default_rng(3)
    u_fit = rng.uniform(-1.0, 1.0, 500)
    m = _model(u_fit, _system(u_fit))
    us = [rng.uniform(-1.0, 1.0, n) for n in (200, 300)]
    ys = [_system(u) + 0.01 * rng.standard_normal(u.size) for u in us]
    res = validate_records(m, us, ys)
    assert [r["n_samples"] for r in res] == [199, 299]
    for r, u, y in zip(res, us, ys):
        free = m.predict(u, y[:1])
        assert r["free_run"]["rmse"] == pytest.approx(np.sqrt(np.mean((free[1:] - y[1:]) ** 2)), rel=1e-12)
    with pytest.raises(PiezoValueError, match="record 1: y: expected 300 samples"):
        validate_records(m, us, [ys[0], ys[1][:-1]])
    with pytest.raises(PiezoValueError, match="ys: expected 2 records"):
        validate_records(m, us, ys[:1])


def test_the_ranges_travel_in_the_model_file_and_older_files_load_without_them(tmp_path):
    rng = np.random.default_rng(4)
    u = rng.uniform(-1.0, 1.0, 500)
    m = _model(u, _system(u))
    jpath, _ = save_model(m, tmp_path / "m")
    back = load_model(tmp_path / "m")
    assert back.training_[RANGES_KEY] == m.training_[RANGES_KEY]
    assert validate(back, u, _system(u))["extrapolation"] == validate(m, u, _system(u))["extrapolation"]
    # a file of an earlier version has no ranges: it loads, and validate says there is no check (None)
    doc = json.loads(jpath.read_text())
    del doc["training"][RANGES_KEY]
    jpath.write_text(json.dumps(doc))
    old = load_model(tmp_path / "m")
    assert RANGES_KEY not in old.training_ and validate(old, u, _system(u))["extrapolation"] is None
    with pytest.raises(PiezoValueError, match="the model holds none"):
        extrapolation(old, u, old.predict(u, _system(u)))
    # damaged ranges are refused with the field named
    doc["training"][RANGES_KEY] = {"features": ["u[k-1]", "y[k-1]"], "min": [0.0], "max": [1.0, 2.0]}
    jpath.write_text(json.dumps(doc))
    with pytest.raises(ModelFileError, match=r"'training'.regressor_ranges: expected 2 minima"):
        load_model(tmp_path / "m")
