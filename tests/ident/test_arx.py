"""Linear ARX baseline: lstsq equality, exact recovery of a difference equation, kernel, files."""
import json

import numpy as np
import pytest
from numba import njit

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.arx import ARX, ARX_KIND, arx_eval, arx_eval_rows

A1, A2, B1, B2, C = 1.2, -0.5, 0.8, 0.3, 0.05


def simulate(u):
    """y[k] = A1 y[k-1] + A2 y[k-2] + B1 u[k-1] + B2 u[k-2] + C (stable: poles |z| = 0.71)."""
    y = np.zeros_like(u)
    for k in range(2, u.size):
        y[k] = A1 * y[k - 1] + A2 * y[k - 2] + B1 * u[k - 1] + B2 * u[k - 2] + C
    return y


def lagged(u, y):
    """Columns u[k-1], u[k-2], y[k-1], y[k-2] for k = 2 .. n-1, and the target y[k]."""
    X = np.column_stack([u[1:-1], u[:-2], y[1:-1], y[:-2]])
    return X, y[2:]


@pytest.fixture(scope="module")
def data():
    u = np.random.default_rng(0).uniform(-1.0, 1.0, 400)
    y = simulate(u)
    return u, y


def test_exact_recovery_of_a_known_difference_equation(data):
    u, y = data
    X, t = lagged(u, y)
    m = ARX().fit(X, t)
    np.testing.assert_allclose(m.coef_, [B1, B2, A1, A2], atol=1e-10)
    assert m.intercept_ == pytest.approx(C, abs=1e-10)
    assert m.train_rmse_ < 1e-12


def test_ols_equals_numpy_lstsq_on_noisy_data():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((200, 5))
    y = X @ np.array([1.0, -2.0, 0.5, 0.0, 3.0]) + 0.7 + 0.1 * rng.standard_normal(200)
    m = ARX().fit(X, y)
    ref = np.linalg.lstsq(np.column_stack([X, np.ones(200)]), y, rcond=None)[0]
    np.testing.assert_allclose(m.coef_, ref[:5], rtol=1e-10, atol=1e-12)
    assert m.intercept_ == pytest.approx(ref[5], rel=1e-10)
    np.testing.assert_allclose(m.predict(X), np.column_stack([X, np.ones(200)]) @ ref, rtol=1e-10)


def test_ridge_equals_augmented_least_squares():
    rng = np.random.default_rng(2)
    X = rng.standard_normal((100, 3)) + 2.0
    y = X @ np.array([1.0, 2.0, -1.0]) + 4.0 + 0.2 * rng.standard_normal(100)
    lam = 5.0
    m = ARX(ridge=lam).fit(X, y)
    # independent formulation: unpenalised intercept column, sqrt(lam) rows for the weights only
    A = np.vstack([np.column_stack([X, np.ones(100)]), np.column_stack([np.sqrt(lam) * np.eye(3), np.zeros(3)])])
    b = np.concatenate([y, np.zeros(3)])
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    np.testing.assert_allclose(m.coef_, ref[:3], rtol=1e-10)
    assert m.intercept_ == pytest.approx(ref[3], rel=1e-10)
    # the penalty shrinks the weights
    assert np.linalg.norm(m.coef_) < np.linalg.norm(ARX().fit(X, y).coef_)


def test_no_intercept_option():
    rng = np.random.default_rng(3)
    X = rng.standard_normal((50, 2))
    y = X @ np.array([2.0, -1.0]) + 1.0
    m = ARX(fit_intercept=False).fit(X, y)
    ref = np.linalg.lstsq(X, y, rcond=None)[0]
    np.testing.assert_allclose(m.coef_, ref, rtol=1e-12)
    assert m.intercept_ == 0.0


def test_fit_leaves_hyperparameters_alone(data):
    u, y = data
    m = ARX(ridge=0.0)
    m.fit(*lagged(u, y))
    assert m.ridge == 0.0 and m.fit_intercept is True


def test_kernel_matches_predict_and_py_func(data):
    u, y = data
    X, t = lagged(u, y)
    m = ARX().fit(X, t)
    p = m.to_flat()
    assert p[0] == ARX_KIND and p[1] == 4 and p[2] == m.intercept_
    np.testing.assert_array_equal(p[3:], m.coef_)
    ref = m.predict(X)
    out = arx_eval_rows(p, X, np.empty(X.shape[0]))
    np.testing.assert_allclose(out, ref, rtol=1e-13, atol=1e-14)
    assert arx_eval(p, X[7]) == pytest.approx(arx_eval.py_func(p, X[7]), rel=1e-15)


@njit(cache=False)
def _free_run(p, u, y0, y1):
    """Free-run simulation through arx_eval, one sample at a time in a compiled loop."""
    y = np.empty(u.size)
    y[0], y[1] = y0, y1
    phi = np.empty(4)
    for k in range(2, u.size):
        phi[0], phi[1], phi[2], phi[3] = u[k - 1], u[k - 2], y[k - 1], y[k - 2]
        y[k] = arx_eval(p, phi)
    return y


def test_exact_model_free_run_equals_the_true_system(data):
    u, y = data
    m = ARX().fit(*lagged(u, y))
    u2 = np.sin(np.arange(300) * 0.05)
    y2 = simulate(u2)
    sim = _free_run(m.to_flat(), u2, y2[0], y2[1])
    np.testing.assert_allclose(sim, y2, atol=1e-8)


def test_with_the_regressor_module_if_present(data):
    regressors = pytest.importorskip("piezohybrid.ident.regressors")
    u, y = data
    spec = regressors.NarxSpec(input_lags=1, output_lags=2, delay=1)
    X, t, first = regressors.build_regressors(spec, u, y)
    m = ARX().fit(X, t)
    coef = dict(zip(spec.feature_names(), m.coef_))
    assert coef["u[k-1]"] == pytest.approx(B1, abs=1e-9)
    assert coef["u[k-2]"] == pytest.approx(B2, abs=1e-9)
    assert coef["y[k-1]"] == pytest.approx(A1, abs=1e-9)
    assert coef["y[k-2]"] == pytest.approx(A2, abs=1e-9)


def test_dict_round_trip_is_json_safe(data):
    u, y = data
    X, t = lagged(u, y)
    m = ARX(ridge=0.1).fit(X, t)
    d = json.loads(json.dumps(m.to_dict(), allow_nan=False))
    m2 = ARX.from_dict(d)
    assert m2.ridge == 0.1
    np.testing.assert_array_equal(m2.predict(X), m.predict(X))
    np.testing.assert_array_equal(m2.to_flat(), m.to_flat())


def test_bad_inputs():
    X = np.ones((10, 2))
    with pytest.raises(PiezoValueError, match="ridge"):
        ARX(ridge=-1.0).fit(X, np.ones(10))
    with pytest.raises(PiezoTypeError, match="fit_intercept"):
        ARX(fit_intercept="yes").fit(X, np.ones(10))
    with pytest.raises(PiezoTypeError, match="X: expected a 2-D"):
        ARX().fit(np.ones(10), np.ones(10))
    with pytest.raises(PiezoValueError, match=r"y: expected 10 values"):
        ARX().fit(X, np.ones(9))
    bad = X.copy()
    bad[3, 1] = np.inf
    with pytest.raises(PiezoValueError, match=r"X: expected finite.*row 3, column 1"):
        ARX().fit(bad, np.ones(10))
    with pytest.raises(PiezoValueError, match=r"y: expected finite.*index 4"):
        ARX().fit(X, np.where(np.arange(10) == 4, np.nan, 1.0))
    with pytest.raises(PiezoValueError, match="unfitted"):
        ARX().predict(X)
    m = ARX().fit(X + np.arange(10)[:, None], np.arange(10.0))
    with pytest.raises(PiezoValueError, match="expected 2 features"):
        m.predict(np.ones((3, 3)))
    d = m.to_dict()
    with pytest.raises(PiezoValueError, match="format_version"):
        ARX.from_dict({**d, "format_version": 99})
    with pytest.raises(PiezoValueError, match="model"):
        ARX.from_dict({**d, "model": "SemiLinearANN"})
    with pytest.raises(PiezoValueError, match="coef"):
        ARX.from_dict({**d, "coef": [1.0]})
    with pytest.raises(PiezoValueError, match="complete ARX"):
        ARX.from_dict({k: v for k, v in d.items() if k != "intercept"})
