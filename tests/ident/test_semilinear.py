"""Semi-linear ANN (ch6 eq 23): Nguyen-Widrow rule, analytic Jacobian, early stopping, kernel, files."""
import json
import math

import numpy as np
import pytest
from numba import njit

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.semilinear import (
    SEMILINEAR_KIND,
    EarlyStopping,
    SemiLinearANN,
    nguyen_widrow,
    semilinear_eval,
    semilinear_eval_rows,
    semilinear_forward,
    semilinear_jacobian,
)


# ----------------------------------------------------------------------------- toy system

def simulate(u):
    """A smooth nonlinear NARX system: saturating input path plus a bump, second-order output."""
    y = np.zeros_like(u)
    for k in range(2, u.size):
        y[k] = (0.6 * y[k - 1] - 0.1 * y[k - 2] + 0.5 * np.tanh(2.0 * u[k - 1])
                + 0.2 * u[k - 2] * np.exp(-u[k - 2] ** 2))
    return y


def lagged(u, y):
    return np.column_stack([u[1:-1], u[:-2], y[1:-1], y[:-2]]), y[2:]


@pytest.fixture(scope="module")
def toy():
    k = np.arange(1500)
    u = 1.5 * np.sin(0.013 * k) + 0.5 * np.sin(0.071 * k)
    kv = np.arange(600)
    uv = 1.4 * np.sin(0.021 * kv) + 0.4 * np.sin(0.05 * kv)
    y, yv = simulate(u), simulate(uv)
    X, t = lagged(u, y)
    Xv, tv = lagged(uv, yv)
    return X, t, Xv, tv, uv, yv


@pytest.fixture(scope="module")
def fitted(toy):
    X, t, Xv, tv, *_ = toy
    return SemiLinearANN(n_sigmoid=5, n_linear=1, max_epochs=100, seed=0).fit(X, t, Xv, tv)


@njit(cache=False)
def _free_run(p, u, y0, y1):
    """Free run through semilinear_eval, one sample at a time inside a compiled loop."""
    y = np.empty(u.size)
    y[0], y[1] = y0, y1
    phi = np.empty(4)
    for k in range(2, u.size):
        phi[0], phi[1], phi[2], phi[3] = u[k - 1], u[k - 2], y[k - 1], y[k - 2]
        y[k] = semilinear_eval(p, phi)
    return y


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


# ----------------------------------------------------------------------------- Nguyen-Widrow

@pytest.mark.parametrize("n_in, n_hidden", [(1, 4), (3, 5), (15, 10), (4, 1)])
def test_nguyen_widrow_norms_and_biases_follow_the_rule(n_in, n_hidden):
    beta = 0.7 * n_hidden ** (1.0 / n_in)
    W, b = nguyen_widrow(n_in, n_hidden, np.random.default_rng(5))
    assert W.shape == (n_hidden, n_in) and b.shape == (n_hidden,)
    np.testing.assert_allclose(np.linalg.norm(W, axis=1), beta, rtol=1e-12)
    assert np.all(np.abs(b) <= beta)


def test_nguyen_widrow_is_seeded_and_random():
    W1, b1 = nguyen_widrow(3, 50, np.random.default_rng(1))
    W2, b2 = nguyen_widrow(3, 50, np.random.default_rng(1))
    W3, _ = nguyen_widrow(3, 50, np.random.default_rng(2))
    np.testing.assert_array_equal(W1, W2)
    np.testing.assert_array_equal(b1, b2)
    assert not np.array_equal(W1, W3)
    beta = 0.7 * 50 ** (1 / 3)
    # biases are spread over [-beta, beta] (uniform: mean ~0, spread ~beta/sqrt(3))
    assert abs(b1.mean()) < 0.3 * beta
    assert 0.4 * beta < b1.std() < 0.75 * beta
    # directions are not all alike: both signs in every input column
    assert np.all((W1 > 0).any(axis=0)) and np.all((W1 < 0).any(axis=0))


def test_fit_with_zero_epochs_keeps_the_nguyen_widrow_initial_layer(toy):
    X, t, *_ = toy
    m = SemiLinearANN(n_sigmoid=6, n_linear=1, max_epochs=0, seed=3).fit(X, t)
    W_N = m.weights_["W_N"]
    np.testing.assert_allclose(np.linalg.norm(W_N, axis=1), 0.7 * 6 ** (1 / 4), rtol=1e-12)
    assert m.n_epochs_ == 0 and m.train_error_.size == 1


# ----------------------------------------------------------------------------- Jacobian

@pytest.mark.parametrize("n_linear, n_sigmoid", [(2, 3), (0, 4), (1, 0)])
def test_analytic_jacobian_matches_central_differences(n_linear, n_sigmoid):
    rng = np.random.default_rng(11)
    n_in, N = 3, 25
    Xn = rng.uniform(-1.0, 1.0, (N, n_in))
    size = (n_linear + n_sigmoid) * (n_in + 2) + 1
    theta = rng.normal(0.0, 0.8, size)
    J = semilinear_jacobian(theta, Xn, n_linear, n_sigmoid)
    assert J.shape == (N, size)
    h = 1e-6
    J_fd = np.empty_like(J)
    for j in range(size):
        e = np.zeros(size)
        e[j] = h
        J_fd[:, j] = (semilinear_forward(theta + e, Xn, n_linear, n_sigmoid)[0]
                      - semilinear_forward(theta - e, Xn, n_linear, n_sigmoid)[0]) / (2 * h)
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-8)


def test_forward_matches_eq_23_written_out():
    """y = R.(W_L x + b_L) + S.tanh(W_N x + b_N) + b, one sample by hand."""
    n_in, nl, ns = 2, 1, 2
    W_L, b_L = np.array([[0.3, -0.2]]), np.array([0.1])
    W_N, b_N = np.array([[1.0, 0.5], [-0.4, 0.2]]), np.array([0.05, -0.3])
    R, S, b = np.array([0.7]), np.array([1.5, -0.8]), 0.25
    theta = np.concatenate([W_L.ravel(), b_L, W_N.ravel(), b_N, R, S, [b]])
    x = np.array([[0.4, -0.6]])
    expected = (R[0] * (0.3 * 0.4 - 0.2 * -0.6 + 0.1)
                + 1.5 * math.tanh(1.0 * 0.4 + 0.5 * -0.6 + 0.05)
                - 0.8 * math.tanh(-0.4 * 0.4 + 0.2 * -0.6 - 0.3) + 0.25)
    assert semilinear_forward(theta, x, nl, ns)[0][0] == pytest.approx(expected, rel=1e-14)


# ----------------------------------------------------------------------------- early stopping

def test_early_stopping_on_a_hand_sequence():
    es = EarlyStopping(patience=3)
    values = [5.0, 4.0, 3.0, 3.5, 3.0, 3.1, 4.0]   # 3.0 at epoch 4 is not strictly better
    stops = [es.update(k, v, np.array([float(k)])) for k, v in enumerate(values)]
    assert stops == [False, False, False, False, False, True, True]
    assert es.best_epoch == 2 and es.best_value == 3.0
    np.testing.assert_array_equal(es.best_params, [2.0])


def test_early_stopping_keeps_the_best_validation_epoch():
    rng = np.random.default_rng(3)
    X = rng.uniform(-1.0, 1.0, (40, 2))
    y = np.sin(2.0 * X[:, 0]) * X[:, 1] + 0.2 * rng.standard_normal(40)
    Xv = rng.uniform(-1.0, 1.0, (200, 2))
    yv = np.sin(2.0 * Xv[:, 0]) * Xv[:, 1] + 0.2 * rng.standard_normal(200)
    m = SemiLinearANN(n_sigmoid=15, n_linear=1, patience=5, max_epochs=300, seed=0).fit(X, y, Xv, yv)
    # 46 parameters on 40 noisy samples: it overfits, so the validation error turns up
    assert m.stop_reason_.startswith("patience")
    assert m.n_epochs_ == m.best_epoch_ + 5
    assert m.val_error_.size == m.train_error_.size == m.n_epochs_ + 1
    assert m.best_epoch_ == int(np.argmin(m.val_error_))
    assert m.val_error_[-1] > m.val_error_[m.best_epoch_]
    # the kept weights are those of the best epoch: their validation RMSE is the recorded minimum
    assert rmse(m.predict(Xv), yv) == pytest.approx(m.val_error_.min(), rel=1e-10)
    # while training went on lowering the training error
    assert m.train_error_[-1] < m.train_error_[m.best_epoch_]


def test_training_error_never_rises(fitted):
    assert np.all(np.diff(fitted.train_error_) <= 0)
    assert fitted.train_error_[-1] < 1e-2 * fitted.train_error_[0]


# ----------------------------------------------------------------------------- accuracy

def test_fit_on_a_smooth_nonlinear_narx_system(toy, fitted):
    X, t, Xv, tv, uv, yv = toy
    arx = ARX().fit(X, t)
    ann_one_step = rmse(fitted.predict(Xv), tv)
    arx_one_step = rmse(arx.predict(Xv), tv)
    assert ann_one_step < 1e-3 * np.std(tv)
    assert ann_one_step < 0.2 * arx_one_step
    # free run (ch6 eq 27) through the compiled kernel, sample by sample
    free = _free_run(fitted.to_flat(), uv, yv[0], yv[1])
    free_arx = np.empty_like(yv)
    free_arx[:2] = yv[:2]
    for k in range(2, yv.size):
        free_arx[k] = arx.intercept_ + arx.coef_ @ [uv[k - 1], uv[k - 2], free_arx[k - 1], free_arx[k - 2]]
    assert rmse(free, yv) < 5e-3 * np.std(yv)
    assert rmse(free, yv) < 0.05 * rmse(free_arx, yv)


def test_linear_only_network_recovers_a_linear_system():
    u = np.random.default_rng(4).uniform(-1.0, 1.0, 300)
    y = np.zeros_like(u)
    for k in range(2, u.size):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + 0.8 * u[k - 1] + 0.3 * u[k - 2] + 0.05
    X, t = lagged(u, y)
    m = SemiLinearANN(n_sigmoid=0, n_linear=1, max_epochs=200, seed=1).fit(X, t)
    np.testing.assert_allclose(m.predict(X), ARX().fit(X, t).predict(X), atol=1e-7)


# ----------------------------------------------------------------------------- kernel and layout

def test_kernel_matches_predict(toy, fitted):
    X, t, Xv, *_ = toy
    p = fitted.to_flat()
    n, nl, ns = 4, 1, 5
    assert p[0] == SEMILINEAR_KIND and (p[1], p[2], p[3]) == (n, nl, ns)
    assert p.size == 4 + 2 * n + 2 + (nl + ns) * (n + 2) + 1
    np.testing.assert_array_equal(p[4:4 + n], fitted.x_min_)
    np.testing.assert_array_equal(p[4 + n:4 + 2 * n], fitted.x_gain_)
    assert (p[4 + 2 * n], p[5 + 2 * n]) == (fitted.y_min_, fitted.y_half_)
    np.testing.assert_array_equal(p[6 + 2 * n:], fitted.params_)
    ref = fitted.predict(Xv)
    out = semilinear_eval_rows(p, Xv, np.empty(Xv.shape[0]))
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-13)
    assert semilinear_eval.py_func(p, Xv[10]) == pytest.approx(out[10], rel=1e-13)


def test_normalisation_maps_training_data_to_unit_range(toy, fitted):
    X, t, *_ = toy
    Xn = fitted.x_gain_ * (X - fitted.x_min_) - 1.0
    np.testing.assert_allclose(Xn.min(axis=0), -1.0, atol=1e-12)
    np.testing.assert_allclose(Xn.max(axis=0), 1.0, atol=1e-12)
    assert fitted.y_min_ == t.min()
    assert fitted.y_half_ == pytest.approx((t.max() - t.min()) / 2)


def test_constant_column_does_not_break_normalisation():
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-1, 1, 100), np.full(100, 3.0)])
    y = np.tanh(X[:, 0])
    m = SemiLinearANN(n_sigmoid=2, max_epochs=30, seed=0).fit(X, y)
    assert m.x_gain_[1] == 1.0
    assert np.all(np.isfinite(m.predict(X)))
    assert rmse(m.predict(X), y) < 1e-3


# ----------------------------------------------------------------------------- conventions

def test_hyperparameters_unchanged_and_seed_reproducible(toy):
    X, t, *_ = toy
    m1 = SemiLinearANN(n_sigmoid=3, max_epochs=5, seed=7)
    m1.fit(X, t)
    assert (m1.n_sigmoid, m1.n_linear, m1.max_epochs, m1.patience, m1.mu0, m1.seed) == (3, 1, 5, 10, 1e-3, 7)
    m2 = SemiLinearANN(n_sigmoid=3, max_epochs=5, seed=7).fit(X, t)
    np.testing.assert_array_equal(m1.params_, m2.params_)
    m3 = SemiLinearANN(n_sigmoid=3, max_epochs=5, seed=8).fit(X, t)
    assert not np.array_equal(m1.params_, m3.params_)
    assert m1.val_error_.size == 0 and m1.best_epoch_ == m1.n_epochs_


def test_dict_round_trip_is_json_safe(toy, fitted):
    X, t, Xv, *_ = toy
    d = json.loads(json.dumps(fitted.to_dict(), allow_nan=False))
    m = SemiLinearANN.from_dict(d)
    np.testing.assert_array_equal(m.predict(Xv), fitted.predict(Xv))
    np.testing.assert_array_equal(m.to_flat(), fitted.to_flat())
    np.testing.assert_array_equal(m.val_error_, fitted.val_error_)
    assert m.best_epoch_ == fitted.best_epoch_ and m.seed == 0


def test_bad_inputs(toy, fitted):
    X, t, Xv, tv, *_ = toy
    cases = [
        ({"n_sigmoid": -1}, PiezoValueError, "n_sigmoid"),
        ({"n_sigmoid": 0, "n_linear": 0}, PiezoValueError, "at least one hidden neuron"),
        ({"patience": 0}, PiezoValueError, "patience"),
        ({"mu0": 0.0}, PiezoValueError, "mu0"),
        ({"max_epochs": 1.5}, PiezoTypeError, "max_epochs"),
        ({"seed": "a"}, PiezoTypeError, "seed"),
    ]
    for kwargs, exc, field in cases:
        with pytest.raises(exc, match=field):
            SemiLinearANN(**kwargs).fit(X, t)
    with pytest.raises(PiezoValueError, match="X_val, y_val: expected both or neither"):
        SemiLinearANN().fit(X, t, X_val=Xv)
    with pytest.raises(PiezoValueError, match="X_val: expected 4 features"):
        SemiLinearANN().fit(X, t, Xv[:, :3], tv)
    with pytest.raises(PiezoValueError, match=r"y_val: expected finite.*index 2"):
        SemiLinearANN().fit(X, t, Xv, np.where(np.arange(tv.size) == 2, np.nan, tv))
    with pytest.raises(PiezoValueError, match="unfitted"):
        SemiLinearANN().predict(X)
    with pytest.raises(PiezoValueError, match="expected 4 features"):
        fitted.predict(X[:, :2])
    d = fitted.to_dict()
    with pytest.raises(PiezoValueError, match="format_version"):
        SemiLinearANN.from_dict({**d, "format_version": 2})
    with pytest.raises(PiezoValueError, match="params"):
        SemiLinearANN.from_dict({**d, "params": d["params"][:-1]})
    with pytest.raises(PiezoValueError, match="activation"):
        SemiLinearANN.from_dict({**d, "activation": "logistic"})
    with pytest.raises(PiezoValueError, match="complete SemiLinearANN"):
        SemiLinearANN.from_dict({k: v for k, v in d.items() if k != "x_min"})
    with pytest.raises(PiezoTypeError, match="rng"):
        nguyen_widrow(2, 3, rng=42)


def test_gradient_is_the_evaluation_and_its_derivatives(fitted, toy):
    """semilinear_gradient: value equal to semilinear_eval bit for bit, d f / d phi and d f / d theta
    against central differences of semilinear_eval."""
    from piezohybrid.ident.semilinear import semilinear_gradient
    p = fitted.to_flat()
    idx = fitted.refinable_indices()
    phi = np.ascontiguousarray(toy[0][5], dtype=float) if isinstance(toy, tuple) else None
    n = fitted.n_features_in_
    if phi is None or phi.size != n:
        phi = np.linspace(-0.3, 0.4, n)
    dfdphi, dfdq = np.empty(n), np.empty(idx.size)
    f = semilinear_gradient(p, phi, dfdphi, dfdq)
    assert f == semilinear_eval(p, phi)
    h = 1e-6
    for j in range(n):
        e = np.zeros(n)
        e[j] = h * max(1.0, abs(phi[j]))
        num = (semilinear_eval(p, phi + e) - semilinear_eval(p, phi - e)) / (2 * e[j])
        assert dfdphi[j] == pytest.approx(num, rel=1e-6, abs=1e-9 * abs(f))
    for c, i in enumerate(idx):
        a, b = p.copy(), p.copy()
        a[i] += h
        b[i] -= h
        assert dfdq[c] == pytest.approx((semilinear_eval(a, phi) - semilinear_eval(b, phi)) / (2 * h),
                                        rel=1e-6, abs=1e-9 * abs(f))
