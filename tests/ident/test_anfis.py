"""Tests of ANFIS hybrid learning and the fuzzy NARX pipeline."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.anfis import Anfis, SugenoEstimator, premise_gradient, step_size_update
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec, build_regressors
from piezohybrid.ident.sugeno import SugenoFIS, sugeno_from_subclust


def naive_epoch(C, S, X, y, step):
    """One hybrid-learning epoch written per sample in plain Python (the oracle)."""
    R, n = C.shape

    def weights(x):
        w = [math.prod(math.exp(-(x[j] - C[r, j]) ** 2 / (2 * S[r, j] ** 2)) for j in range(n)) for r in range(R)]
        t = sum(w)
        return [v / t for v in w]

    rows = []
    for x in X:
        wb = weights(x)
        rows.append([wb[r] * v for r in range(R) for v in list(x) + [1.0]])
    theta, *_ = np.linalg.lstsq(np.array(rows), y, rcond=None)
    Q = theta.reshape(R, n + 1)
    gC = np.zeros_like(C)
    gS = np.zeros_like(S)
    sse = 0.0
    for x, t in zip(X, y):
        wb = weights(x)
        f = [sum(Q[r, j] * x[j] for j in range(n)) + Q[r, n] for r in range(R)]
        yh = sum(wb[r] * f[r] for r in range(R))
        e = yh - t
        sse += e * e
        for r in range(R):
            for j in range(n):
                d = x[j] - C[r, j]
                g = 2 * e * wb[r] * (f[r] - yh)
                gC[r, j] += g * d / S[r, j] ** 2
                gS[r, j] += g * d * d / S[r, j] ** 3
    norm = math.sqrt((gC ** 2).sum() + (gS ** 2).sum())
    return Q, math.sqrt(sse / len(y)), C - step * gC / norm, S - step * gS / norm


def smooth_data(n=300, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 2))
    return X, np.sin(np.pi * X[:, 0]) * np.cos(0.5 * np.pi * X[:, 1])


TRUE = SugenoFIS([[-0.5, 0.0], [0.6, 0.3]], [[0.4, 0.7], [0.5, 0.6]], [[1.0, -2.0, 0.5], [-1.5, 0.5, 2.0]])


# ---------------------------------------------------------------------------
# Gradient and step size
# ---------------------------------------------------------------------------
def test_gradient_matches_finite_differences():
    X, y = smooth_data(120, seed=1)
    fis = sugeno_from_subclust(X, y, 0.5)
    fis.centres = fis.centres + np.random.default_rng(2).normal(0, 0.05, fis.centres.shape)
    E, gC, gS = premise_gradient(fis, X, y)

    def sse(C, S):
        return float(np.sum((SugenoFIS(C, S, fis.consequents).predict(X) - y) ** 2))

    assert E == pytest.approx(sse(fis.centres, fis.sigmas), rel=1e-13)
    h = 1e-6
    for r in range(fis.n_rules):
        for j in range(2):
            dC = np.zeros_like(fis.centres)
            dC[r, j] = h
            fd = (sse(fis.centres + dC, fis.sigmas) - sse(fis.centres - dC, fis.sigmas)) / (2 * h)
            assert gC[r, j] == pytest.approx(fd, rel=1e-5, abs=1e-7)
            fd = (sse(fis.centres, fis.sigmas + dC) - sse(fis.centres, fis.sigmas - dC)) / (2 * h)
            assert gS[r, j] == pytest.approx(fd, rel=1e-5, abs=1e-7)


def test_step_size_rule():
    inc, dec = 1.1, 0.9
    # four consecutive decreases: increase at epoch 4, not again before epoch 8
    e = [5, 4, 3, 2, 1, 0.5, 0.4, 0.3, 0.2]
    step, ld, li = 1.0, 0, 0
    history = []
    for c in range(len(e)):
        step, ld, li = step_size_update(e[:c + 1], step, ld, li, inc, dec)
        history.append(step)
    assert history == pytest.approx([1, 1, 1, 1, 1.1, 1.1, 1.1, 1.1, 1.21])
    # up-down-up-down: decrease
    assert step_size_update([1, 2, 1, 2, 1], 1.0, 0, 0, inc, dec) == (pytest.approx(0.9), 4, 0)
    # down-up-down-up-down is not the oscillation pattern
    assert step_size_update([2, 1, 2, 1, 2], 1.0, 0, 0, inc, dec)[0] == 1.0
    # a recent decrease blocks another one
    assert step_size_update([1, 2, 1, 2, 1, 2, 1], 1.0, 4, 0, inc, dec)[0] == 1.0
    assert step_size_update([1, 2, 1, 2, 1, 2, 1, 2, 1], 1.0, 4, 0, inc, dec)[0] == pytest.approx(0.9)


# ---------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------
def test_two_epochs_match_naive_reference():
    X, y = smooth_data(80, seed=3)
    init = sugeno_from_subclust(X, y, 0.6)
    an = Anfis(n_epochs=2, initial_step=0.05).fit(X, y, init=init)
    Q0, e0, C1, S1 = naive_epoch(init.centres, init.sigmas, X, y, 0.05)
    Q1, e1, _, _ = naive_epoch(C1, S1, X, y, 0.05)
    np.testing.assert_allclose(an.train_error_, [e0, e1], rtol=1e-9)
    assert an.best_epoch_ == int(np.argmin([e0, e1]))
    best = (init.centres, init.sigmas, Q0) if an.best_epoch_ == 0 else (C1, S1, Q1)
    np.testing.assert_allclose(an.model_.centres, best[0], rtol=1e-12)
    np.testing.assert_allclose(an.model_.sigmas, best[1], rtol=1e-12)
    np.testing.assert_allclose(an.model_.consequents, best[2], rtol=1e-7, atol=1e-9)


def test_sigma_floor_is_min_sigma_ratio_times_the_initial_sigma():
    # documented: min_sigma_ratio is the floor of each sigma as a fraction of its initial value.
    # A long step (0.3 in parameter space) with a floor of 0.9 sigma_0 clips some widths.
    X, y = smooth_data(80, seed=3)
    init = sugeno_from_subclust(X, y, 0.6)
    step, ratio = 0.3, 0.9
    an = Anfis(n_epochs=2, initial_step=step, min_sigma_ratio=ratio).fit(X, y, init=init)
    Q0, e0, C1, S1_raw = naive_epoch(init.centres, init.sigmas, X, y, step)
    floor = ratio * init.sigmas
    assert np.any(S1_raw < floor) and np.any(S1_raw > floor)    # the floor is active for some widths only
    S1 = np.maximum(S1_raw, floor)
    Q1, e1, _, _ = naive_epoch(C1, S1, X, y, step)
    _, e1_raw, _, _ = naive_epoch(C1, S1_raw, X, y, step)
    assert abs(e1 - e1_raw) > 1e-6 * e1                            # the two are distinguishable
    np.testing.assert_allclose(an.train_error_, [e0, e1], rtol=1e-9)
    if an.best_epoch_ == 1:
        np.testing.assert_allclose(an.model_.sigmas, S1, rtol=1e-12)


def test_reduces_training_error_on_smooth_function():
    X, y = smooth_data(400, seed=4)
    init = sugeno_from_subclust(X, y, 0.5)
    an = Anfis(n_epochs=60).fit(X, y, init=init)
    assert an.train_error_.min() < 0.7 * an.train_error_[0]
    assert an.model_.predict(X) == pytest.approx(an.predict(X))
    rmse = np.sqrt(np.mean((an.predict(X) - y) ** 2))
    assert rmse == pytest.approx(an.train_error_[an.best_epoch_], rel=1e-9)
    # the initial model is not modified
    np.testing.assert_array_equal(init.centres, sugeno_from_subclust(X, y, 0.5).centres)


def test_recovers_exactly_representable_target():
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (400, 2))
    y = TRUE.predict(X)
    init = SugenoFIS(TRUE.centres + [[0.08, -0.06], [-0.05, 0.07]], TRUE.sigmas * 1.15)
    an = Anfis(n_epochs=300, initial_step=0.02).fit(X, y, init=init)
    assert an.train_error_[an.best_epoch_] < 1e-3 * an.train_error_[0]
    # the function is recovered (the premises are not identifiable: with two rules the
    # normalised weights depend on the difference of the rules' quadratic exponents only)
    Xt = rng.uniform(-1, 1, (200, 2))
    assert np.sqrt(np.mean((an.predict(Xt) - TRUE.predict(Xt)) ** 2)) < 1e-3 * np.std(y)
    # at the true premises the least-squares step alone is exact
    exact = Anfis(n_epochs=1).fit(X, y, init=SugenoFIS(TRUE.centres, TRUE.sigmas))
    assert exact.train_error_[0] < 1e-12
    np.testing.assert_allclose(exact.model_.consequents, TRUE.consequents, atol=1e-10)


def test_best_epoch_follows_checking_error():
    X, y = smooth_data(200, seed=6)
    Xc, yc = smooth_data(100, seed=7)
    yc = yc + 0.3 * Xc[:, 0]                              # a checking set that disagrees
    an = Anfis(n_epochs=25).fit(X, y, Xc, yc, init=sugeno_from_subclust(X, y, 0.5))
    assert an.best_epoch_ == int(np.argmin(an.check_error_))
    np.testing.assert_allclose(np.sqrt(np.mean((an.predict(Xc) - yc) ** 2)), an.check_error_.min(), rtol=1e-9)
    assert an.train_error_.shape == an.check_error_.shape == an.step_size_.shape == (25,)
    assert an.n_epochs_run_ == 25


def test_no_checking_data_gives_nan_check_error_and_tol_stops():
    X, y = smooth_data(100, seed=8)
    an = Anfis(n_epochs=50, tol=1e9).fit(X, y, init=sugeno_from_subclust(X, y, 0.5))
    assert an.n_epochs_run_ == 1 and np.isnan(an.check_error_[0]) and an.best_epoch_ == 0


def test_hyperparameters_unchanged_and_default_init():
    X, y = smooth_data(100, seed=9)
    an = Anfis(n_epochs=3, initial_step=0.02)
    an.fit(X, y)
    assert (an.n_epochs, an.initial_step, an.step_increase, an.step_decrease) == (3, 0.02, 1.1, 0.9)
    assert an.model_.n_rules == sugeno_from_subclust(X, y, 0.5).n_rules


def test_verbose_progress_to_stderr(capsys):
    X, y = smooth_data(60, seed=10)
    Anfis(n_epochs=5, verbose=True, report_every=2).fit(X, y, X, y)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert out == ""
    assert len(lines) == 3 and lines[0].startswith("anfis: epoch 1/5") and "check RMSE" in lines[0]
    Anfis(n_epochs=3).fit(X, y)
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_epochs=0), "n_epochs"),
    (dict(initial_step=0.0), "initial_step"),
    (dict(step_increase=1.0), "step_increase"),
    (dict(step_decrease=1.0), "step_decrease"),
    (dict(tol=-1.0), "tol"),
    (dict(report_every=0), "report_every"),
    (dict(min_sigma_ratio=0.0), "min_sigma_ratio"),
])
def test_bad_hyperparameters_raise_at_fit(kwargs, match):
    X, y = smooth_data(30)
    an = Anfis(**kwargs)                                  # construction never validates
    with pytest.raises(PiezoValueError, match=match):
        an.fit(X, y)


def test_bad_fit_inputs():
    X, y = smooth_data(30)
    init = sugeno_from_subclust(X, y, 0.5)
    with pytest.raises(PiezoValueError, match="both or neither"):
        Anfis().fit(X, y, X_check=X, init=init)
    with pytest.raises(PiezoTypeError, match="init"):
        Anfis().fit(X, y, init="fis")
    with pytest.raises(PiezoValueError, match="X: expected 2 columns"):
        Anfis().fit(np.zeros((30, 3)), y, init=init)
    with pytest.raises(PiezoValueError, match="y: expected 30"):
        Anfis().fit(X, y[:-1], init=init)
    with pytest.raises(PiezoValueError, match="X_check: expected 2 columns"):
        Anfis().fit(X, y, np.zeros((5, 1)), np.zeros(5), init=init)
    with pytest.raises(PiezoValueError, match="not fitted"):
        Anfis().predict(X)


# ---------------------------------------------------------------------------
# NARX pipeline
# ---------------------------------------------------------------------------
def plant(u):
    y = np.zeros(u.size)
    for k in range(1, u.size):
        y[k] = 0.6 * y[k - 1] + 0.4 * np.tanh(u[k - 1])
    return y


def test_sugeno_narx_model_on_segments():
    rng = np.random.default_rng(11)
    us = [np.repeat(rng.uniform(-2, 2, 30), 10), np.sin(np.arange(300) * 0.05) * 2]
    ys = [plant(u) for u in us]
    spec = NarxSpec(input_lags=0, output_lags=1, delay=1)
    model = NarxModel(spec, SugenoEstimator(radii=0.5, anfis=Anfis(n_epochs=10)), dt=1e-3).fit(
        us, ys, u_val=us[1], y_val=ys[1])
    an = model.estimator_.anfis_
    assert model.dt == 1e-3 and model.normalise == "auto" and model.training_["normalise"] == "minmax"
    assert model.estimator_.model_.input_names == ["u[k-1]", "y[k-1]"]
    # regressors never span two records: rows = sum of per-record rows
    X0, _, _ = build_regressors(spec, us[0], ys[0])
    X1, _, _ = build_regressors(spec, us[1], ys[1])
    assert X0.shape[0] + X1.shape[0] == 598 == model.training_["n_rows"]
    # the model is in normalised units and a good one-step predictor
    one = model.predict(us[1], ys[1], steps_ahead=1)
    assert np.sqrt(np.mean((one - ys[1]) ** 2)) < 0.02 * np.ptp(ys[1])
    assert an.check_error_.shape == (10,)
    free = model.predict(us[1], ys[1][:1])
    assert np.sqrt(np.mean((free - ys[1]) ** 2)) < 0.1 * np.ptp(ys[1])


def test_sugeno_narx_model_without_training_or_normalisation():
    u = np.sin(np.arange(400) * 0.03) * 2
    y = plant(u)
    spec = NarxSpec(input_lags=0, output_lags=1, delay=1)
    model = NarxModel(spec, SugenoEstimator(), normalise=None).fit(u, y)
    assert model.estimator_.anfis_ is None
    np.testing.assert_array_equal(model.x_normaliser_.scale_, [1.0, 1.0])
    X, t, _ = build_regressors(spec, u, y)
    ref = sugeno_from_subclust(X, t, 0.5)
    np.testing.assert_allclose(model.estimator_.model_.centres, ref.centres)


def test_sugeno_narx_model_errors():
    u = np.zeros(50)
    spec = NarxSpec(input_lags=0, output_lags=1, delay=1)
    est = SugenoEstimator()
    with pytest.raises(PiezoValueError, match="records"):
        NarxModel(spec, est).fit([u, u], [u])
    with pytest.raises(PiezoValueError, match="record 1: u: expected at least 2"):
        NarxModel(spec, est).fit([u, u[:1]], [u, u[:1]])
    with pytest.raises(PiezoValueError, match="normalise"):
        NarxModel(spec, est, normalise="robust")
    with pytest.raises(PiezoTypeError, match="spec"):
        NarxModel(None, est)
    with pytest.raises(PiezoTypeError, match="anfis"):
        NarxModel(spec, SugenoEstimator(anfis="x")).fit(np.sin(np.arange(50.0)), np.cos(np.arange(50.0)))
    with pytest.raises(PiezoValueError, match="dt"):
        NarxModel(spec, est, dt=0.0)
