"""identify's semi-linear fit (issue 15, fit speed): early stopping and the refinement chosen by the free run
on a tail of the fit part, bounded epochs, determinism, and a held-out part the fit never reads.

Independent expectations: the free run of the returned model computed again by ``NarxModel.predict`` on
the tail, the minimum of the monitored sequences, a closed-form epoch budget, a second run with the same
seed, and a record whose held-out part is replaced by garbage."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoValueError
from piezohybrid.ident.search import search
from piezohybrid.ident.workflow import (SEMILINEAR_MIN_EPOCHS, SEMILINEAR_REFINE_ITER, SEMILINEAR_WORK,
                                        IdentifyOptions, fit_length, identify_trace, refine_iterations,
                                        semilinear_epochs)
from piezohybrid.plant.hysteresis import pi_run

DT = 1e-3
HOLDOUT = 0.3
EARLY_STOP = 0.2


def _record(n=1500, seed=1):
    """Three play operators (thresholds 0, 0.3, 0.6) summed and low-passed (pole 0.8), driven by smoothed noise,
    with output noise 0.005 (the output spans about 3)."""
    rng = np.random.default_rng(seed)
    w = np.convolve(rng.standard_normal(n + 40), np.ones(20) / 20, "same")[20:n + 20]
    u = 1.5 * w / np.std(w)
    h = np.empty(n)
    pi_run(u, np.array([0.0, 0.3, 0.6]), np.array([0.6, 0.3, 0.2]), np.zeros(3), h)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.8 * y[k - 1] + 0.2 * h[k - 1]
    return u, y + 0.005 * rng.standard_normal(n)


def _opts(**kw):
    base = dict(model="semilinear", input_lags=2, output_lags=2, delay=1, hidden=4, holdout=HOLDOUT, seed=0)
    base.update(kw)
    return IdentifyOptions(**base)


def _tail(u, y):
    """The tail of the fit part that stops the fit: the last EARLY_STOP of the first 1 - HOLDOUT."""
    n_fit = fit_length(u.size, HOLDOUT)
    cut = n_fit - int(round(EARLY_STOP * n_fit))
    return u[cut:n_fit], y[cut:n_fit]


def _free_run_rmse(model, u, y):
    k = model.spec.first_index
    e = model.predict(u, y)[k:] - y[k:]
    return float(np.sqrt(np.mean(e * e)))


@pytest.fixture(scope="module")
def record():
    return _record()


@pytest.fixture(scope="module")
def refined(record):
    u, y = record
    return identify_trace(u, y, DT, _opts(refine=True))


def test_the_one_step_fit_keeps_the_epoch_of_the_best_free_run_on_the_fit_parts_tail(record):
    u, y = record
    model, _ = identify_trace(u, y, DT, _opts())
    est = model.estimator_
    val = est.val_error_
    assert val.size == est.n_epochs_ + 1                        # one monitored value per epoch (and the start)
    assert est.best_epoch_ == int(np.argmin(val))
    assert "patience" in est.stop_reason_ and est.n_epochs_ - est.best_epoch_ == 10
    assert val[est.best_epoch_] < val[-1]                       # a later epoch was worse: stopping mattered
    # the kept weights are those whose free run on the tail is the monitored minimum
    ut, yt = _tail(u, y)
    assert _free_run_rmse(model, ut, yt) == pytest.approx(val[est.best_epoch_], rel=1e-9)


def test_the_refinement_keeps_the_iterate_of_the_best_free_run_on_the_same_tail(record, refined):
    u, y = record
    model, _ = refined
    ref = model.training_["refined"]
    hist = [ref["val_free_run_rmse_before"]] + ref["val_history"]
    assert len(ref["val_history"]) == sum(ref["n_iter"]) > 0
    assert ref["horizons"] == [20, None]
    assert all(k <= SEMILINEAR_REFINE_ITER for k in ref["n_iter"])
    best = min(hist)
    assert best < ref["val_free_run_rmse_before"]               # the refinement helped on the tail ...
    assert best < hist[-1]                                      # ... and a later iterate was worse
    ut, yt = _tail(u, y)
    assert _free_run_rmse(model, ut, yt) == pytest.approx(best, rel=1e-9)
    assert ref["val_free_run_rmse_after"] == pytest.approx(best, rel=1e-12)
    # the one-step start of the refinement was the best monitored epoch
    est = model.estimator_
    assert ref["val_free_run_rmse_before"] == pytest.approx(est.val_error_[est.best_epoch_], rel=1e-9)


def test_fits_are_deterministic_for_a_seed(record, refined):
    u, y = record
    again, met = identify_trace(u, y, DT, _opts(refine=True))
    np.testing.assert_array_equal(again.estimator_.to_flat(), refined[0].estimator_.to_flat())
    assert met == refined[1]
    other, _ = identify_trace(u, y, DT, _opts(refine=True, seed=1))
    assert not np.array_equal(other.estimator_.to_flat(), refined[0].estimator_.to_flat())


def test_the_held_out_part_is_never_read_by_the_fit(record, refined):
    u, y = record
    n_fit = fit_length(u.size, HOLDOUT)
    rng = np.random.default_rng(7)
    ug, yg = u.copy(), y.copy()
    ug[n_fit:] = rng.uniform(-50.0, 50.0, u.size - n_fit)      # garbage, finite (validate runs on it)
    yg[n_fit:] = rng.uniform(-1e3, 1e3, u.size - n_fit)
    model, met = identify_trace(ug, yg, DT, _opts(refine=True))
    np.testing.assert_array_equal(model.estimator_.to_flat(), refined[0].estimator_.to_flat())
    assert model.spec.extremum_threshold == refined[0].spec.extremum_threshold
    assert met["free_run"]["rmse"] > 10.0 * refined[1]["free_run"]["rmse"]   # the garbage is what it validates on


def test_early_stop_zero_fits_every_fit_part_sample_as_before(record):
    u, y = record
    model, _ = identify_trace(u, y, DT, _opts(early_stop=0.0, max_epochs=7))
    est = model.estimator_
    assert est.val_error_.size == 0 and est.n_epochs_ == 7
    assert model.training_["n_rows"] == fit_length(u.size, HOLDOUT) - model.spec.first_index
    assert refine_iterations(_opts(early_stop=0.0)) == 30 == refine_iterations(_opts(model="arx"))
    assert refine_iterations(_opts()) == SEMILINEAR_REFINE_ITER
    assert refine_iterations(_opts(refine_iter=4)) == 4


def test_max_epochs_bounds_the_early_stopped_fit(record):
    u, y = record
    model, _ = identify_trace(u, y, DT, _opts(max_epochs=3))
    est = model.estimator_
    assert est.n_epochs_ == 3 and est.val_error_.size == 4
    assert model.training_["max_epochs"] == 3


def test_the_epoch_budget_follows_rows_times_weights_squared():
    # 358 weights: 15 regressors, 20 tanh neurons, 1 linear neuron
    assert semilinear_epochs(32_000, 358) == math.floor(SEMILINEAR_WORK / (32_000 * 358 ** 2)) == 48
    assert semilinear_epochs(1_000, 358) == 200                            # the cap
    assert semilinear_epochs(10 ** 7, 358) == SEMILINEAR_MIN_EPOCHS        # the floor
    assert semilinear_epochs(10 ** 7, 358, cap=5) == 5


def test_a_fit_part_too_short_for_a_tail_is_fitted_whole():
    u, y = _record(n=60)
    model, _ = identify_trace(u, y, DT, _opts(max_epochs=4))    # 42 fit samples: no 13 + 13 split
    assert model.estimator_.val_error_.size == 0
    assert model.training_["n_rows"] == fit_length(60, HOLDOUT) - model.spec.first_index


def test_the_searchs_semilinear_candidates_are_early_stopped(record):
    u, y = record
    grid = {"input_lags": (2,), "output_lags": (2,), "delay": (1,), "extrema": ("none",),
            "maps": (("semilinear", {"hidden": 4}),), "refine": (True,)}
    r = search(u, y, dt=DT, max_candidates=1, test=HOLDOUT, grid=grid, seed=0)
    est = r.model.estimator_
    assert est.val_error_.size == est.n_epochs_ + 1 and est.best_epoch_ == int(np.argmin(est.val_error_))
    assert "val_history" in r.model.training_["refined"]


@pytest.mark.parametrize("field, value, match", [
    ("early_stop", 0.01, r"early_stop: expected 0 \(off\) or a fraction in \[0.05, 0.5\], got 0.01"),
    ("early_stop", 0.7, r"early_stop: expected a value in \[0.0, 0.5\], got 0.7"),
    ("max_epochs", 0, r"max_epochs: expected an integer >= 1, got 0"),
    ("refine_iter", 0, r"refine_iter: expected an integer >= 1, got 0"),
])
def test_bad_options_name_the_field(field, value, match):
    with pytest.raises(PiezoValueError, match=match):
        _opts(**{field: value}).validate()
