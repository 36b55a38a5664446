"""Tests of the free-run stability tools: box clamping, output-error refinement, ARX poles."""
import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import NarxSpec, build_regressors
from piezohybrid.ident.domain import DomainClampedNarx, regressor_box
from piezohybrid.ident.kernel import PAR_MAP, pack_params
from piezohybrid.ident.poles import arx_poles
from piezohybrid.ident.refine import _Problem, refinable_indices, refine_output_error, simulation_residuals

SPEC1 = NarxSpec(input_lags=0, output_lags=1, delay=1)   # features u[k-1], y[k-1]
SPEC2 = NarxSpec(input_lags=0, output_lags=2, delay=1)   # u[k-1], y[k-1], y[k-2]


def _arx_model(spec, coef, intercept=0.0):
    est = ARX()
    est.coef_ = np.asarray(coef, dtype=np.float64)
    est.intercept_ = float(intercept)
    est.n_features_in_ = len(coef)
    est.train_rmse_ = 0.0
    return NarxModel.from_fitted(spec, est, dt=1e-3)


def _oe_data(n=400, seed=0, noise=0.0):
    """y0[k] = 0.8 y0[k-1] + 0.5 u[k-1] (an output-error system), y = y0 + white noise."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1, 1, n // 10), 10)
    y0 = np.zeros(n)
    for k in range(1, n):
        y0[k] = 0.8 * y0[k - 1] + 0.5 * u[k - 1]
    return u, y0, y0 + noise * rng.standard_normal(n)


def test_arx_poles_closed_form():
    # y[k] = 1.5 y[k-1] - 0.56 y[k-2] + ...: z^2 - 1.5 z + 0.56 = (z - 0.8)(z - 0.7)
    m = _arx_model(SPEC2, [0.3, 1.5, -0.56])
    assert np.allclose(np.sort(arx_poles(m).real), [0.7, 0.8])
    assert np.allclose(arx_poles(m).imag, 0.0)


def test_arx_poles_in_physical_units_with_normalisation():
    u, _, y = _oe_data(noise=0.01)
    raw = NarxModel(SPEC2, ARX(), normalise=None).fit(u, y)
    z = NarxModel(SPEC2, ARX(), normalise="zscore").fit(u, y)
    assert np.allclose(np.sort_complex(arx_poles(raw)), np.sort_complex(arx_poles(z)), atol=1e-8)


def test_empty_box_equals_model_and_inside_box_changes_nothing():
    u, _, y = _oe_data(noise=0.01)
    m = NarxModel(SPEC2, ARX()).fit(u, y)
    big = DomainClampedNarx(m, np.full(3, -1e9), np.full(3, 1e9))
    for h in (None, 1, 7):
        assert np.array_equal(big.predict(u, y, steps_ahead=h), m.predict(u, y, steps_ahead=h))


def test_degenerate_box_gives_map_at_the_point():
    m = _arx_model(SPEC1, [0.5, 0.8], intercept=0.1)
    p = np.array([0.3, -0.2])
    cl = DomainClampedNarx(m, p, p)
    out = cl.predict(np.linspace(-5, 5, 50), np.zeros(50))
    assert np.allclose(out[1:], 0.1 + 0.5 * 0.3 + 0.8 * -0.2)


def test_clamping_bounds_an_unstable_free_run():
    m = _arx_model(SPEC1, [0.5, 1.5])                # pole 1.5: the plain free run explodes
    u, y0, _ = _oe_data()
    free = m.predict(u, y0)
    assert not np.all(np.abs(free) < 1e6)
    lo, hi = regressor_box(m, u, y0)
    assert np.allclose(lo, [u[:-1].min(), y0[:-1].min()]) and np.allclose(hi, [u[:-1].max(), y0[:-1].max()])
    out = DomainClampedNarx(m, lo, hi).predict(u, y0)
    bound = 0.5 * np.abs(u).max() + 1.5 * np.abs(y0).max()
    assert np.all(np.abs(out) <= bound + 1e-12)


def test_regressor_box_margin():
    u, y0, _ = _oe_data()
    m = _arx_model(SPEC1, [0.5, 0.8])
    lo, hi = regressor_box(m, u, y0)
    lo2, hi2 = regressor_box(m, [u, u], [y0, y0], margin=0.1)
    assert np.allclose(lo2, lo - 0.1 * (hi - lo)) and np.allclose(hi2, hi + 0.1 * (hi - lo))


def test_fd_jacobian_of_one_step_arx_is_the_regressor_matrix():
    u, _, y = _oe_data(noise=0.05)
    m = NarxModel(SPEC2, ARX()).fit(u, y)
    prob = _Problem(m, [u], [y], None, None, None)
    idx = refinable_indices(m)
    r0 = prob.residuals(prob.params0, 1)
    X, t, _ = build_regressors(SPEC2, u, y)
    assert np.allclose(r0, m.predict_regressors(X) - t)
    J = prob.jacobian(prob.params0, idx, r0, 1, 1e-6)
    assert np.allclose(J, np.c_[np.ones(len(t)), X], atol=1e-6)


def test_refinement_removes_equation_error_bias():
    # noisy outputs bias the one-step (equation-error) fit; the output-error fit is consistent
    u, y0, y = _oe_data(n=2000, noise=0.1, seed=1)
    m = NarxModel(SPEC1, ARX()).fit(u, y)
    res = refine_output_error(m, u, y, horizons=(None,))
    w0 = m.estimator_.coef_
    w1 = res.model.estimator_.coef_
    assert abs(w1[1] - 0.8) < abs(w0[1] - 0.8)
    assert abs(w1[1] - 0.8) < 0.02 and abs(w1[0] - 0.5) < 0.03
    assert res.free_run_rmse_after <= res.free_run_rmse_before
    assert np.allclose(simulation_residuals(res.model, u, y) @ simulation_residuals(res.model, u, y) / (y.size - 1),
                       res.free_run_rmse_after ** 2)
    assert m.estimator_.coef_ is w0  # input model unchanged


def test_refinement_starts_from_a_diverging_model():
    u, y0, _ = _oe_data(n=600)
    m = _arx_model(SPEC1, [0.5, 1.3])
    skipped = refine_output_error(m, u, y0, horizons=(None,))
    assert skipped.n_iter == (0,) and "skipped" in skipped.messages[0]
    res = refine_output_error(m, u, y0, horizons=(3, 20, None), max_iter=50)
    assert np.isfinite(res.rmse_start[0])
    assert np.allclose(res.model.estimator_.coef_, [0.5, 0.8], atol=1e-4)
    assert np.abs(arx_poles(res.model)).max() < 1.0
    assert res.free_run_rmse_after < 1e-4


def test_refinable_indices_of_a_sugeno_map_are_its_consequents():
    u, _, y = _oe_data(noise=0.01)
    m = NarxModel(SPEC1, SugenoEstimator(radii=0.5)).fit(u, y)
    flat = pack_params(m)
    idx = refinable_indices(m)
    assert np.array_equal(flat[idx], m.estimator_.model_.consequents.ravel())
    assert np.array_equal(idx, int(flat[PAR_MAP]) + m.estimator_.refinable_indices())
    res = refine_output_error(m, u, y, horizons=(None,), max_iter=3)
    assert np.array_equal(res.model.estimator_.model_.centres, m.estimator_.model_.centres)
    assert res.free_run_rmse_after <= res.free_run_rmse_before


def test_bad_inputs():
    u, y0, _ = _oe_data()
    m = _arx_model(SPEC1, [0.5, 0.8])
    with pytest.raises(PiezoTypeError, match="model"):
        refine_output_error(ARX(), u, y0)
    with pytest.raises(PiezoValueError, match="unfitted"):
        regressor_box(NarxModel(SPEC1, ARX()), u, y0)
    with pytest.raises(PiezoValueError, match="horizons"):
        refine_output_error(m, u, y0, horizons=())
    with pytest.raises(PiezoValueError, match="horizons"):
        refine_output_error(m, u, y0, horizons=(0,))
    with pytest.raises(PiezoValueError, match="lo"):
        DomainClampedNarx(m, [0.0], [1.0])
    with pytest.raises(PiezoValueError, match="lo <= hi"):
        DomainClampedNarx(m, [1.0, 1.0], [0.0, 2.0])
    with pytest.raises(PiezoValueError, match="margin"):
        regressor_box(m, u, y0, margin=-0.1)
    with pytest.raises(PiezoValueError, match="records"):
        refine_output_error(m, [u, u], [y0])
    with pytest.raises(PiezoTypeError, match="ARX"):
        arx_poles(NarxModel(SPEC1, SugenoEstimator()).fit(u, y0 + 0.01 * np.sin(np.arange(u.size))))


# -- forward-sensitivity Jacobian ------------------------------------------------------------------

def _hyst_data(n=500, seed=3):
    """A well-damped nonlinear first-order system driven by bounded ramps, two records."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        u = np.clip(np.cumsum(rng.choice([-1.0, 1.0], n // 25).repeat(25) * 0.04), -1.0, 1.0)
        y = np.zeros(n)
        for k in range(1, n):
            y[k] = 0.7 * y[k - 1] + 0.3 * np.tanh(2.0 * u[k - 1])
        out.append((u, y + 0.002 * rng.standard_normal(n)))
    return [o[0] for o in out], [o[1] for o in out]


def _fd_and_sensitivity(model, us, ys, horizon, box=None):
    lo, hi = (None, None) if box is None else box
    prob = _Problem(model, us, ys, None, lo, hi)
    idx = refinable_indices(model, box)
    # reference: central differences (second order), independent of the kernels under test
    p0 = prob.params0
    Jf = np.empty((prob.n_res, idx.size))
    for c, i in enumerate(idx):
        h = 1e-6 * max(abs(p0[i]), 1.0)  # the difference error falls as h^2: 2e-8 of max |J| here
        pp, pm = p0.copy(), p0.copy()
        pp[i] += h
        pm[i] -= h
        Jf[:, c] = (prob.residuals(pp, horizon) - prob.residuals(pm, horizon)) / (2 * h)
    Js = prob.sensitivity_jacobian(p0, horizon)
    return Jf, Js


def _estimator(kind):
    from piezohybrid.ident.semilinear import SemiLinearANN
    return {"arx": ARX(), "sugeno": SugenoEstimator(radii=0.6),
            "semilinear": SemiLinearANN(n_sigmoid=3, n_linear=1, max_epochs=20, seed=0)}[kind]


@pytest.mark.parametrize("kind", ["arx", "sugeno", "semilinear"])
@pytest.mark.parametrize("horizon", [0, 7])
def test_sensitivity_jacobian_equals_finite_differences(kind, horizon):
    us, ys = _hyst_data()
    spec = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True, extremum_threshold=0.05)
    est = _estimator(kind)
    m = NarxModel(spec, est).fit(us, ys)
    Jf, Js = _fd_and_sensitivity(m, us, ys, horizon)
    assert Js.shape == Jf.shape and np.abs(Js).max() > 0
    np.testing.assert_allclose(Js, Jf, rtol=1e-5, atol=1e-7 * np.abs(Jf).max())


def test_sensitivity_jacobian_with_the_training_box_clip():
    us, ys = _hyst_data()
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1)
    m = NarxModel(spec, SugenoEstimator(radii=0.6)).fit(us, ys)
    lo, hi = regressor_box(m, us, ys)
    # a box narrower than the data in the output lag, so that the clip is active on part of the run
    mid = 0.5 * (lo + hi)
    lo2, hi2 = lo.copy(), hi.copy()
    lo2[2], hi2[2] = mid[2] - 0.2 * (hi[2] - lo[2]), mid[2] + 0.2 * (hi[2] - lo[2])
    Jf, Js = _fd_and_sensitivity(m, us, ys, 0, (lo2, hi2))
    np.testing.assert_allclose(Js, Jf, rtol=1e-5, atol=1e-7 * np.abs(Jf).max())


def test_refinement_with_sensitivities_reaches_what_differences_reach():
    us, ys = _hyst_data(seed=5)
    spec = NarxSpec(input_lags=1, output_lags=2, delay=1)
    m = NarxModel(spec, SugenoEstimator(radii=0.6)).fit(us, ys)
    a = refine_output_error(m, us, ys, horizons=(20, None), max_iter=8, jacobian="sensitivity")
    b = refine_output_error(m, us, ys, horizons=(20, None), max_iter=8, jacobian="fd")
    assert a.free_run_rmse_after <= a.free_run_rmse_before
    # exact derivatives reach at least what forward differences reach
    assert a.free_run_rmse_after <= 1.05 * b.free_run_rmse_after


def _triangle_data(n=480):
    """Triangles of changing amplitude (turning points every 20-40 samples) into a play-like system."""
    out = []
    for shift in (0.0, 0.3):
        k = np.arange(n)
        amp = 0.5 + 0.4 * np.sin(2 * np.pi * k / n + shift)
        u = amp * (2.0 * np.abs(((k / 30.0 + shift) % 2.0) - 1.0) - 1.0)
        y = np.zeros(n)
        for i in range(1, n):
            y[i] = 0.6 * y[i - 1] + 0.4 * np.tanh(1.5 * u[i - 1]) + 0.1 * (u[i - 1] - u[max(i - 2, 0)])
        out.append((u, y))
    return [o[0] for o in out], [o[1] for o in out]


@pytest.mark.parametrize("kind", ["arx", "sugeno", "semilinear"])
@pytest.mark.parametrize("horizon", [0, 9])
def test_sensitivity_jacobian_through_the_output_extremum(kind, horizon):
    """y_ex copies a past predicted output: its sensitivity is carried with it (eq 17 models)."""
    us, ys = _triangle_data()
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.05)
    est = _estimator(kind)
    m = NarxModel(spec, est).fit(us, ys)
    Jf, Js = _fd_and_sensitivity(m, us, ys, horizon)
    np.testing.assert_allclose(Js, Jf, rtol=1e-5, atol=1e-7 * np.abs(Jf).max())
    # the y_ex path matters: dropping it (a model without y_ex sensitivity) would not match
    X, _, _ = build_regressors(spec, us[0], ys[0])
    assert np.ptp(X[:, -1]) > 0


def test_refinable_ann_parameters_are_the_network_weights_after_the_scalings():
    us, ys = _hyst_data()
    spec = NarxSpec(input_lags=1, output_lags=1, delay=1)
    m = NarxModel(spec, _estimator("semilinear")).fit(us, ys)
    n = spec.n_features
    idx = m.estimator_.refinable_indices()
    assert idx[0] == 6 + 2 * n and idx[-1] == m.estimator_.to_flat().size - 1  # [wl, bl, wn, bn, r, s, b]
    packed = pack_params(m)
    np.testing.assert_array_equal(packed[refinable_indices(m)], m.estimator_.params_)


def test_jacobian_choice_is_checked():
    us, ys = _hyst_data()
    m = NarxModel(NarxSpec(input_lags=1, output_lags=1, delay=1), ARX()).fit(us, ys)
    with pytest.raises(PiezoValueError, match="jacobian"):
        refine_output_error(m, us, ys, horizons=(None,), jacobian="exact")
    a = refine_output_error(m, us, ys, horizons=(None,), max_iter=3, jacobian="fd")
    b = refine_output_error(m, us, ys, horizons=(None,), max_iter=3)
    assert np.isfinite(a.free_run_rmse_after) and np.isfinite(b.free_run_rmse_after)


def test_refinement_in_a_box_adjusts_the_consequents_only():
    """The box block moves the map back in the packed model: the refined indices follow it."""
    u, _, y = _oe_data(noise=0.01)
    m = NarxModel(SPEC1, SugenoEstimator(radii=0.5)).fit(u, y)
    box = regressor_box(m, u, y)
    idx = refinable_indices(m, box)
    assert np.array_equal(pack_params(m, box)[idx], m.estimator_.model_.consequents.ravel())
    assert idx[0] == refinable_indices(m)[0] + 2 * SPEC1.n_features
    res = refine_output_error(m, u, y, horizons=(None,), max_iter=3, box=box)
    fis, fis0 = res.model.estimator_.model_, m.estimator_.model_
    assert np.array_equal(fis.centres, fis0.centres) and np.array_equal(fis.sigmas, fis0.sigmas)
    assert not np.array_equal(fis.consequents, fis0.consequents)
    assert res.free_run_rmse_after <= res.free_run_rmse_before
