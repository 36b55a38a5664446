"""Tests of the NARX model type over ARX, semi-linear ANN and Sugeno/ANFIS maps."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.anfis import Anfis
from piezohybrid.ident.kernel import map_eval, narx_run, pack_params, step_exog
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.narx import (
    KIND_CODES,
    fitted_model,
    NarxModel,
    SugenoEstimator,
)
from piezohybrid.ident.regressors import NarxSpec, Normaliser, build_regressors, extremum_trace
from piezohybrid.ident.semilinear import SemiLinearANN
from piezohybrid.ident.sugeno import SugenoFIS

N = 700


def excitation(n=N, seed=0):
    """Triangle-like input with two rates and a little noise [V]."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    tri = 2.0 * np.abs(((t / 90.0) % 2.0) - 1.0) - 1.0
    return 20.0 * tri * (0.6 + 0.4 * np.sin(t / 170.0)) + 0.3 * rng.normal(size=n)


def nonlinear_system(u):
    """A stable nonlinear NARX system (an exact 'plant' for the fits)."""
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 0.55 * y[k - 1] + 0.25 * y[k - 2] + 0.04 * u[k - 1] + 0.3 * np.tanh(u[k - 2] / 8.0)
    return y


SPEC = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True)


def estimators():
    return [
        ARX(),
        SemiLinearANN(n_sigmoid=3, n_linear=1, max_epochs=25, seed=3),
        SugenoEstimator(radii=0.6, anfis=Anfis(n_epochs=4)),
    ]


@pytest.fixture(scope="module")
def data():
    u = excitation()
    return u, nonlinear_system(u)


@pytest.fixture(scope="module")
def fitted(data):
    u, y = data
    return {m.kind_: m for m in (NarxModel(SPEC, e, dt=1e-3).fit(u[:500], y[:500], u_val=u[500:], y_val=y[500:])
                                 for e in estimators())}


def plain_free_run(model, u, y0):
    """Free run written with numpy lags and the estimator's own predict (the oracle; no u_ex/y_ex kernels)."""
    spec = model.spec
    first = spec.first_index
    d, nu, ry = spec.delay, spec.input_lags + 1, spec.output_lags
    e = max(d, 1)
    uex = extremum_trace(u, None, spec.extremum_threshold).u_ex
    yh = np.zeros(u.size)
    yh[:first] = y0[:first]
    for k in range(first, u.size):
        row = [u[k - d - i] for i in range(nu)] + [yh[k - i] for i in range(1, ry + 1)]
        if spec.use_u_ext:
            row.append(uex[k - e])
        xn = model.x_normaliser_.transform(np.array([row]))
        yn = model.estimator_.predict(xn)
        yh[k] = model.y_normaliser_.inverse_transform(yn)[0]
    return yh


# ---------------------------------------------------------------------------
# The map kernels agree with the estimators
# ---------------------------------------------------------------------------
def test_kind_codes_and_flat_params(fitted):
    for kind, code in KIND_CODES.items():
        assert fitted[kind].estimator_.to_flat()[0] == code
    assert KIND_CODES == {"arx": 1.0, "semilinear": 2.0, "sugeno": 3.0}
    flat = fitted["sugeno"].estimator_.to_flat()
    np.testing.assert_array_equal(flat[1:], fitted["sugeno"].estimator_.model_.to_array())
    bad = flat.copy()
    bad[0] = 9.0
    assert math.isnan(map_eval(bad, np.zeros(SPEC.n_features)))


@pytest.mark.parametrize("kind", ["arx", "semilinear", "sugeno"])
def test_eval_kernel_matches_estimator_predict_on_rows(fitted, data, kind):
    m = fitted[kind]
    u, y = data
    X, _, _ = build_regressors(SPEC, u, y)
    Xn = m.x_normaliser_.transform(X)
    ref = m.estimator_.predict(Xn)
    params = m.estimator_.to_flat()
    got = np.array([map_eval(params, np.ascontiguousarray(row)) for row in Xn])
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    got_py = np.array([map_eval.py_func(params, np.ascontiguousarray(row)) for row in Xn[:20]])
    np.testing.assert_allclose(got_py, ref[:20], rtol=1e-12, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("kind", ["arx", "semilinear", "sugeno"])
def test_one_step_equals_estimator_predict_on_the_regressor_matrix(fitted, data, kind):
    m = fitted[kind]
    u, y = data
    X, t, first = build_regressors(SPEC, u, y)
    one = m.predict(u, y, steps_ahead=1)
    ref = m.predict_regressors(X)
    np.testing.assert_allclose(one[first:], ref, rtol=1e-12, atol=1e-12 * np.abs(y).max())
    np.testing.assert_array_equal(one[:first], y[:first])


@pytest.mark.parametrize("kind", ["arx", "semilinear", "sugeno"])
def test_free_run_kernel_equals_a_plain_python_loop(fitted, data, kind):
    m = fitted[kind]
    u, y = data
    free = m.predict(u, y)
    np.testing.assert_allclose(free, plain_free_run(m, u, y), rtol=1e-11, atol=1e-11 * np.abs(y).max())


def test_fits_are_accurate_on_a_nonlinear_system(fitted, data):
    u, y = data
    span = np.ptp(y)
    for kind, m in fitted.items():
        one = m.predict(u, y, steps_ahead=1)
        assert np.sqrt(np.mean((one - y)[500:] ** 2)) < 0.05 * span, kind
    # the nonlinear maps beat the linear baseline one step ahead
    e = {k: np.sqrt(np.mean((m.predict(u, y, steps_ahead=1) - y)[500:] ** 2)) for k, m in fitted.items()}
    assert e["semilinear"] < e["arx"] and e["sugeno"] < e["arx"]


def test_training_metadata(fitted):
    tr = fitted["sugeno"].training_
    assert tr["n_records"] == 1 and tr["n_samples"] == 500 and tr["n_rows"] == 500 - SPEC.first_index
    assert tr["n_val_samples"] == 200 and tr["normalise"] == "minmax"
    assert tr["onestep_rmse_val"] > 0 and tr["n_rules"] == fitted["sugeno"].estimator_.model_.n_rules
    assert np.all(np.isfinite(fitted["sugeno"].estimator_.anfis_.check_error_))
    assert fitted["arx"].training_["normalise"] is None
    assert "stop_reason" in fitted["semilinear"].training_


# ---------------------------------------------------------------------------
# Exact models: one-step equals free run
# ---------------------------------------------------------------------------
def generate_from(model, u, y0):
    """Data generated by a known model with a per-sample oracle loop (estimator predict)."""
    return plain_free_run(model, u, y0)


def known_sugeno():
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1, use_u_ext=True)
    C = np.array([[-0.5, -0.5, -0.3, 0.0], [0.6, 0.5, 0.4, 0.2]])
    S = np.full((2, 4), 0.8)
    Q = np.array([[0.1, 0.05, 0.7, 0.1, 0.0], [0.2, -0.05, 0.6, 0.05, 0.1]])
    est = SugenoEstimator()
    est.model_ = SugenoFIS(C, S, Q, spec.feature_names())
    est.anfis_ = None
    est.n_features_in_ = 4
    est.train_rmse_ = 0.0
    xn = Normaliser(scale_=np.array([0.05, 0.05, 0.5, 0.05]), offset_=np.zeros(4))
    yn = Normaliser(scale_=np.array([0.5]), offset_=np.array([0.1]))
    return NarxModel.from_fitted(spec, est, xn, yn, dt=1e-3, normalise="minmax")


def known_semilinear(data):
    u, y = data
    ann = SemiLinearANN(n_sigmoid=2, n_linear=1, max_epochs=3, seed=1).fit(*build_regressors(SPEC, u, y)[:2])
    return NarxModel.from_fitted(SPEC, ann, dt=1e-3)


def known_arx():
    ann = ARX.from_dict({"model": "ARX", "format_version": 1, "hyperparameters": {"ridge": 0.0, "fit_intercept": True},
                         "n_features_in": 5, "coef": [0.03, 0.01, 0.7, 0.2, 0.002], "intercept": 0.05})
    return NarxModel.from_fitted(SPEC, ann, dt=1e-3)


@pytest.mark.parametrize("which", ["arx", "semilinear", "sugeno"])
def test_exact_model_one_step_equals_free_run(data, which):
    u = data[0]
    model = {"arx": known_arx, "sugeno": known_sugeno, "semilinear": lambda: known_semilinear(data)}[which]()
    y = generate_from(model, u, np.zeros(u.size))
    one = model.predict(u, y, steps_ahead=1)
    free = model.predict(u, y)
    tol = 1e-12 * np.abs(y).max()
    np.testing.assert_allclose(one, y, rtol=0, atol=tol)
    np.testing.assert_allclose(free, y, rtol=0, atol=tol)
    np.testing.assert_allclose(model.predict(u, y, steps_ahead=7), y, rtol=0, atol=tol)


def test_arx_fitted_to_an_exact_arx_system_is_exact():
    u = excitation(400, seed=5)
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 1.2 * y[k - 1] - 0.4 * y[k - 2] + 0.02 * u[k - 1] - 0.01 * u[k - 2] + 0.003
    spec = NarxSpec(input_lags=1, output_lags=2, delay=1)
    m = NarxModel(spec, ARX(), dt=1e-3).fit(u, y)
    np.testing.assert_allclose(m.estimator_.coef_, [0.02, -0.01, 1.2, -0.4], rtol=1e-9)
    tol = 1e-9 * np.abs(y).max()
    np.testing.assert_allclose(m.predict(u, y), y, atol=tol)
    np.testing.assert_allclose(m.predict(u, y, steps_ahead=1), y, atol=tol)


# ---------------------------------------------------------------------------
# Prediction modes
# ---------------------------------------------------------------------------
def test_steps_ahead_limits_and_reset_semantics(fitted, data):
    u, y = data
    m = fitted["sugeno"]
    first = SPEC.first_index
    one = m.predict(u, y, steps_ahead=1)
    free = m.predict(u, y)
    np.testing.assert_array_equal(m.predict(u, y, steps_ahead=u.size), free)
    np.testing.assert_array_equal(m.predict(u, y, steps_ahead=u.size - first), free)
    h = 5
    p5 = m.predict(u, y, steps_ahead=h)
    starts = np.arange(first, u.size, h)
    np.testing.assert_array_equal(p5[starts], one[starts])         # a reset sample is a one-step prediction
    assert not np.array_equal(p5, one)
    # inside a block it is the free run started from the measured history at the block start
    s = starts[3]
    params = pack_params(m)
    state = m.init_state(u[:s], y[:s])               # the measured history up to the block start
    sub = [step_exog(params, state, u[k], np.zeros(0)) for k in range(s, s + h)]
    np.testing.assert_array_equal(p5[s:s + h], sub)


def test_free_run_reads_only_the_initial_conditions(fitted, data):
    u, y = data
    m = fitted["arx"]
    first = SPEC.first_index
    ref = m.predict(u, y)
    y2 = y.copy()
    y2[first:] = np.nan                                # never read
    np.testing.assert_array_equal(m.predict(u, y2), ref)
    np.testing.assert_array_equal(m.predict(u, y[:first]), ref)
    np.testing.assert_array_equal(m.predict(u), m.predict(u, np.zeros(first)))


def test_narx_step_streams_the_free_run(fitted, data):
    u, y = data
    for m in fitted.values():
        first = m.first_index
        params = pack_params(m)
        state = m.init_state(u[:first], y[:first])
        ex = np.zeros(0)
        got = [step_exog(params, state, u[k], ex) for k in range(first, u.size)]
        np.testing.assert_array_equal(got, m.predict(u, y)[first:])


def test_narx_step_is_callable_from_an_nrt_free_compiled_loop(fitted, data):
    from numba import njit

    @njit(_nrt=False, error_model="numpy")
    def engine_like_loop(params, state, u, ex, out):
        for k in range(u.shape[0]):
            out[k] = step_exog(params, state, u[k], ex)

    u, y = data
    m = fitted["sugeno"]
    first = m.first_index
    out = np.empty(u.size - first)
    engine_like_loop(pack_params(m), m.init_state(u[:first], y[:first]), u[first:], np.zeros(0), out)
    np.testing.assert_array_equal(out, m.predict(u, y)[first:])


def test_narx_run_py_func_equals_compiled(fitted, data):
    u, y = data
    m = fitted["semilinear"]
    params = pack_params(m)
    ex = np.zeros((u.size, 0))
    a, b = np.empty(u.size), np.empty(u.size)
    narx_run(params, u, y, ex, m.first_index, 3, a)
    narx_run.py_func(params, u, y, ex, m.first_index, 3, b)
    np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)


def test_exogenous_signal(data):
    u, y = data
    rng = np.random.default_rng(2)
    vs = np.gradient(y) + 0.01 * rng.normal(size=u.size)
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1, exog=(("vs", 1),))
    m = NarxModel(spec, ARX(), dt=1e-3).fit(u, y, exog={"vs": vs})
    X, _, first = build_regressors(spec, u, y, {"vs": vs})
    np.testing.assert_allclose(m.predict(u, y, exog={"vs": vs}, steps_ahead=1)[first:], m.predict_regressors(X),
                               rtol=1e-12, atol=1e-12 * np.abs(y).max())
    assert spec.feature_names()[-2:] == ["vs[k-1]", "vs[k-2]"]
    with pytest.raises(PiezoTypeError, match="exog"):
        m.predict(u, y)


def test_records_are_not_joined(data):
    u, y = data
    spec = NarxSpec(input_lags=1, output_lags=2, delay=1)
    m = NarxModel(spec, ARX()).fit([u[:300], u[300:]], [y[:300], y[300:]])
    X1, t1, _ = build_regressors(spec, u[:300], y[:300])
    X2, t2, _ = build_regressors(spec, u[300:], y[300:])
    A = np.column_stack((np.vstack((X1, X2)), np.ones(len(t1) + len(t2))))
    theta = np.linalg.lstsq(A, np.concatenate((t1, t2)), rcond=None)[0]
    np.testing.assert_allclose(m.estimator_.coef_, theta[:-1], rtol=1e-8, atol=1e-12)
    assert m.training_["n_records"] == 2 and m.training_["n_rows"] == len(t1) + len(t2)


def test_fit_leaves_the_estimator_alone(data):
    u, y = data
    est = SugenoEstimator(radii=0.6)
    m = NarxModel(SPEC, est).fit(u, y)
    assert not hasattr(est, "model_") and est.radii == 0.6
    assert m.estimator_ is not est and m.estimator is est


# ---------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------
def test_bad_construction():
    with pytest.raises(PiezoTypeError, match="spec"):
        NarxModel("spec", ARX())
    with pytest.raises(PiezoTypeError, match="estimator"):
        NarxModel(SPEC, object())
    with pytest.raises(PiezoValueError, match="dt"):
        NarxModel(SPEC, ARX(), dt=0.0)
    with pytest.raises(PiezoValueError, match="normalise"):
        NarxModel(SPEC, ARX(), normalise="l2")
    with pytest.raises(PiezoValueError, match="radii"):
        NarxModel(SPEC, SugenoEstimator(radii=-1.0)).fit(excitation(100), np.zeros(100))
    with pytest.raises(PiezoTypeError, match="anfis"):
        NarxModel(SPEC, SugenoEstimator(anfis="yes")).fit(excitation(100), np.zeros(100))
    with pytest.raises(PiezoValueError, match="fitted"):
        NarxModel.from_fitted(SPEC, ARX())
    ann = ARX().fit(np.random.default_rng(0).normal(size=(20, 3)), np.arange(20.0))
    with pytest.raises(PiezoValueError, match="5 inputs"):
        NarxModel.from_fitted(SPEC, ann)
    with pytest.raises(PiezoTypeError, match="x_normaliser"):
        NarxModel.from_fitted(NarxSpec(input_lags=0, output_lags=2, delay=1), ann, x_normaliser="id")
    with pytest.raises(PiezoTypeError, match="model"):
        fitted_model(ARX())
    with pytest.raises(PiezoValueError, match="unfitted"):
        fitted_model(NarxModel(SPEC, ARX()))


def test_bad_fit_and_predict_inputs(fitted, data):
    u, y = data
    m = fitted["arx"]
    with pytest.raises(PiezoValueError, match="fitted"):
        NarxModel(SPEC, ARX()).predict(u, y)
    with pytest.raises(PiezoValueError, match="u_val, y_val"):
        NarxModel(SPEC, ARX()).fit(u, y, u_val=u)
    with pytest.raises(PiezoValueError, match="y: expected 700 samples"):
        NarxModel(SPEC, ARX()).fit(u, y[:-1])
    with pytest.raises(PiezoValueError, match="records"):
        NarxModel(SPEC, ARX()).fit([u, u], [y])
    with pytest.raises(PiezoValueError, match="validation"):
        NarxModel(SPEC, ARX()).fit(u, y, u_val=u[:2], y_val=y[:2])
    with pytest.raises(PiezoTypeError, match="u"):
        NarxModel(SPEC, ARX()).fit(np.ones((3, 3)), y)
    with pytest.raises(PiezoValueError, match="finite"):
        m.predict(np.where(np.arange(u.size) == 9, np.nan, u), y)
    with pytest.raises(PiezoValueError, match="at least 3 samples"):
        m.predict(u[:2], y[:2])
    with pytest.raises(PiezoValueError, match="steps_ahead"):
        m.predict(u, y, steps_ahead=0)
    with pytest.raises(PiezoTypeError, match="steps_ahead"):
        m.predict(u, y, steps_ahead=1.5)
    with pytest.raises(PiezoValueError, match="y: expected the measured output"):
        m.predict(u, None, steps_ahead=1)
    with pytest.raises(PiezoValueError, match="length of u"):
        m.predict(u, y[:-1], steps_ahead=1)
    with pytest.raises(PiezoValueError, match="initial samples"):
        m.predict(u, y[:1])
    with pytest.raises(PiezoValueError, match="at most"):
        m.predict(u[:100], y)
    with pytest.raises(PiezoTypeError, match="1-D"):
        m.predict(u, y[:, None])
    with pytest.raises(PiezoValueError, match="finite"):
        m.predict(u, np.array([np.nan, 0.0, 0.0]))
