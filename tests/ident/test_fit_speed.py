"""Fit speed (issue 15 item 2): compiled Jacobians, blockwise normal equations, early stopping on the
free run, seeded multi-start, progress reports. Each expectation is independent of the kernel it checks:
central differences, the dense J^T J, a scripted validation curve, a second run with the same seed."""
import io
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.fastfit import fit_semilinear, free_run_monitor
from piezohybrid.ident.lm import LMProgress, levenberg_marquardt, levenberg_marquardt_normal, lm_progress
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.normal import damped_solve, normal_add_block, symmetrize
from piezohybrid.ident.refine import _Problem, refinable_indices, refine_output_error, simulation_residuals
from piezohybrid.ident.regressors import NarxSpec, build_regressors
from piezohybrid.ident.semilinear import (SemiLinearANN, semilinear_cost, semilinear_eval_rows, semilinear_gradient,
                                          semilinear_normal, unit_flat)


def _hyst(n=900, seed=0):
    """A play operator (backlash 0.2) followed by a first-order lag, driven by smoothed random steps."""
    rng = np.random.default_rng(seed)
    u = np.convolve(np.repeat(rng.uniform(-1, 1, n // 30 + 1), 30), np.ones(5) / 5, "same")[:n]
    z, y = 0.0, np.zeros(n)
    for k in range(1, n):
        z = min(u[k - 1] + 0.2, max(u[k - 1] - 0.2, z))
        y[k] = 0.7 * y[k - 1] + 0.3 * z
    return u, y + 0.002 * rng.standard_normal(n)


SPEC = NarxSpec(input_lags=2, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.05)


# -- blockwise normal equations ------------------------------------------------------------------

@pytest.mark.parametrize("P, m", [(1, 1), (5, 7), (11, 3), (12, 16), (9, 16)])
def test_block_normal_equations_equal_the_dense_products(P, m):
    """Upper triangle in 2 x 4 tiles, any size (odd, not a multiple of 4, a partly used block)."""
    rng = np.random.default_rng(P * 100 + m)
    B = 16
    JT = rng.standard_normal((P, B))
    r = rng.standard_normal(B)
    A0, g0 = rng.standard_normal((P, P)), rng.standard_normal(P)
    A0 = A0 + A0.T
    A, g = A0.copy(), g0.copy()
    normal_add_block(JT, r, m, A, g)
    symmetrize(A)
    J = JT[:, :m].T
    np.testing.assert_allclose(A, np.triu(A0) + np.triu(A0, 1).T + J.T @ J, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g, g0 + J.T @ r[:m], rtol=1e-12, atol=1e-12)


def test_damped_solve_equals_a_dense_solve():
    rng = np.random.default_rng(4)
    J = rng.standard_normal((40, 9))
    A, g = J.T @ J, rng.standard_normal(9)
    d = np.diag(A).copy()
    step, L = np.empty(9), np.empty((9, 9))
    assert damped_solve(A, g, 0.3, d, L, step)
    np.testing.assert_allclose(step, np.linalg.solve(A + 0.3 * np.diag(d), -g), rtol=1e-12)
    # an indefinite system is refused (the caller falls back to lstsq)
    assert not damped_solve(-A, g, 0.0, d, L, step)


def _ann_case(n_in=4, nl=1, ns=3, N=300, seed=2):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (N, n_in))
    t = np.tanh(X @ rng.standard_normal(n_in)) + 0.1 * rng.standard_normal(N)
    theta = rng.normal(0.0, 0.7, (nl + ns) * (n_in + 2) + 1)
    return X, t, theta, nl, ns


def test_compiled_ann_jacobian_equals_central_differences():
    X, t, theta, nl, ns = _ann_case()
    flat = unit_flat(theta, X.shape[1], nl, ns)
    off = flat.size - theta.size
    J = np.empty((X.shape[0], theta.size))
    for k in range(X.shape[0]):
        semilinear_gradient(flat, X[k], np.empty(X.shape[1]), J[k])
    Jf = np.empty_like(J)
    for c in range(theta.size):
        h = 1e-6 * max(abs(theta[c]), 1.0)
        fp, fm = flat.copy(), flat.copy()
        fp[off + c] += h
        fm[off + c] -= h
        Jf[:, c] = (semilinear_eval_rows(fp, X, np.empty(X.shape[0]))
                    - semilinear_eval_rows(fm, X, np.empty(X.shape[0]))) / (2 * h)
    np.testing.assert_allclose(J, Jf, rtol=1e-6, atol=1e-9 * np.abs(Jf).max())


def test_ann_blockwise_normal_equations_equal_the_dense_jacobian():
    X, t, theta, nl, ns = _ann_case()
    flat = unit_flat(theta, X.shape[1], nl, ns)
    J = np.empty((X.shape[0], theta.size))
    f = np.empty(X.shape[0])
    for k in range(X.shape[0]):
        f[k] = semilinear_gradient(flat, X[k], np.empty(X.shape[1]), J[k])
    r = f - t
    P = theta.size
    A, g = np.empty((P, P)), np.empty(P)
    cost = semilinear_normal(flat, X, t, A, g, 64)  # 4 full blocks and a partial one
    np.testing.assert_allclose(A, J.T @ J, rtol=1e-12, atol=1e-12 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-12, atol=1e-12 * np.abs(J.T @ r).max())
    assert cost == pytest.approx(0.5 * r @ r, rel=1e-12)
    assert semilinear_cost(flat, X, t) == pytest.approx(0.5 * r @ r, rel=1e-12)


# -- refinement: sensitivities through the free run, blockwise ------------------------------------

def _refine_case(seed=0):
    u, y = _hyst(seed=seed)
    m = NarxModel(SPEC, SemiLinearANN(n_sigmoid=3, n_linear=1, max_epochs=15, seed=0)).fit(u, y)
    return m, u, y


@pytest.mark.parametrize("horizon", [0, 7])
def test_refinement_jacobian_equals_central_differences(horizon):
    m, u, y = _refine_case()
    prob = _Problem(m, u, y, None, None, None)
    idx = refinable_indices(m)
    p0 = prob.params0
    Jf = np.empty((prob.n_res, idx.size))

    def central(i, h):
        pp, pm = p0.copy(), p0.copy()
        pp[i] += h
        pm[i] -= h
        return (prob.residuals(pp, horizon) - prob.residuals(pm, horizon)) / (2 * h)

    for c, i in enumerate(idx):
        # Richardson's extrapolation of two central differences: error O(h^4) (the free run's
        # sensitivities reach 400 here, where a plain central difference is off by 1e-6 relative)
        h = 1e-5 * max(abs(p0[i]), 1.0)
        Jf[:, c] = (4.0 * central(i, h / 2) - central(i, h)) / 3.0
    Js = prob.sensitivity_jacobian(p0, horizon)
    np.testing.assert_allclose(Js, Jf, rtol=1e-6, atol=1e-8 * np.abs(Jf).max())


@pytest.mark.parametrize("horizon", [0, 7])
def test_refinement_blockwise_normal_equations_equal_the_dense_jacobian(horizon):
    m, u, y = _refine_case()
    prob = _Problem(m, u, y, None, None, None)
    J = prob.sensitivity_jacobian(prob.params0, horizon)
    r = prob.residuals(prob.params0, horizon)
    A, g, cost = prob.sensitivity_normal(prob.params0, horizon, block=50)
    np.testing.assert_allclose(A, J.T @ J, rtol=1e-12, atol=1e-12 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(g, J.T @ r, rtol=1e-12, atol=1e-12 * np.abs(J.T @ r).max())
    assert cost == pytest.approx(0.5 * r @ r, rel=1e-12)


# -- LM on caller-formed normal equations -----------------------------------------------------------

T = np.linspace(0.0, 4.0, 60)
Y_EXP = 2.5 * np.exp(-1.3 * T) + 0.5 + 0.02 * np.random.default_rng(7).standard_normal(T.size)


def _exp_res(p):
    return p[0] * np.exp(-p[1] * T) + p[2] - Y_EXP


def _exp_jac(p):
    e = np.exp(-p[1] * T)
    return np.column_stack([e, -p[0] * T * e, np.ones_like(T)])


def test_normal_form_takes_the_same_steps_as_the_residual_form():
    a = levenberg_marquardt(_exp_res, _exp_jac, [1.0, 0.5, 0.0])
    b = levenberg_marquardt_normal(lambda p: 0.5 * float(_exp_res(p) @ _exp_res(p)),
                                   lambda p: (_exp_jac(p).T @ _exp_jac(p), _exp_jac(p).T @ _exp_res(p)),
                                   [1.0, 0.5, 0.0])
    assert a.n_iter == b.n_iter and a.n_fev == b.n_fev
    np.testing.assert_array_equal(a.history, b.history)
    np.testing.assert_array_equal(a.p, b.p)
    with pytest.raises(PiezoValueError, match=r"normal_fn: expected A of shape \(3, 3\)"):
        levenberg_marquardt_normal(lambda p: 1.0, lambda p: (np.eye(2), np.ones(2)), [1.0, 0.5, 0.0])
    with pytest.raises(PiezoValueError, match="cost_fn: expected a finite cost at p0"):
        levenberg_marquardt_normal(lambda p: math.inf, lambda p: (np.eye(3), np.ones(3)), [1.0, 0.5, 0.0])


# -- early stopping keeps the best validation parameters ----------------------------------------

def test_ann_early_stopping_keeps_the_best_monitored_weights():
    X, t, *_ = _ann_case(N=400)
    seen = []
    curve = [5.0, 4.0, 3.0, 2.5, 2.7, 2.9, 3.1, 3.3, 3.5, 3.6, 3.7]  # best at epoch 3, then worse

    def monitor(flat):
        seen.append(flat.copy())
        return curve[len(seen) - 1]

    m = SemiLinearANN(n_sigmoid=3, n_linear=1, max_epochs=50, patience=4, seed=1).fit(X, t, monitor=monitor)
    assert m.best_epoch_ == 3 and m.n_epochs_ == 7 and "patience" in m.stop_reason_
    np.testing.assert_array_equal(m.to_flat(), seen[3])
    np.testing.assert_array_equal(m.val_error_, curve[:8])


def test_ann_held_out_tail_is_never_trained_on():
    """validation_fraction: the tail rows steer early stopping only; changing them leaves epoch 1 unchanged."""
    X, t, *_ = _ann_case(N=400)
    a = SemiLinearANN(n_sigmoid=3, max_epochs=1, seed=1, validation_fraction=0.25).fit(X, t)
    t2 = t.copy()
    t2[300:] = t[300:][::-1]  # the held-out rows only, reordered (the same values: the same scaling)
    b = SemiLinearANN(n_sigmoid=3, max_epochs=1, seed=1, validation_fraction=0.25).fit(X, t2)
    np.testing.assert_array_equal(a.train_error_, b.train_error_)
    assert a.val_error_[0] != b.val_error_[0]


def test_refinement_keeps_the_parameters_of_the_best_validation_free_run():
    m, u, y = _refine_case(seed=1)
    uv, yv = _hyst(n=400, seed=9)
    res = refine_output_error(m, u, y, horizons=(5, None), max_iter=8, patience=2, u_val=uv, y_val=yv)
    hist = np.asarray(res.val_history)
    # the validation free run gets worse after its best here, so keeping the last iterate would be wrong
    assert hist.size >= 2 and hist[-1] > hist.min()
    assert res.val_rmse_after == min(res.val_rmse_before, hist.min())
    assert any(msg.startswith("validation: 2 iterations without a better free-run error") for msg in res.messages)
    # the kept model's own free run on the validation record is that error (independent simulation)
    r = simulation_residuals(res.model, uv, yv)
    assert math.sqrt(float(r @ r) / r.size) == pytest.approx(res.val_rmse_after, rel=1e-12)


def test_fit_semilinear_refined_free_run_is_not_worse_on_the_held_out_tail():
    u, y = _hyst(n=1500, seed=3)
    r = fit_semilinear(SPEC, u, y, hidden=4, seed=0, max_epochs=30, validation=0.25)
    assert r.refinement is not None
    assert r.val_rmse_refined <= r.val_rmse_fit
    # the model's free run on the held-out tail is the reported error
    cut = 1500 - int(round(0.25 * 1500))
    mon = free_run_monitor(r.model, u[cut:], y[cut:])
    assert mon(r.model.estimator_.to_flat()) == pytest.approx(r.val_rmse_refined, rel=1e-12)


# -- determinism and multi-start --------------------------------------------------------------------

def test_fits_are_deterministic_for_a_seed_and_multistart_keeps_the_best_start():
    u, y = _hyst(n=1200, seed=5)
    kw = dict(hidden=3, max_epochs=12, validation=0.25, refine_iter=3)
    a = fit_semilinear(SPEC, u, y, seed=4, n_starts=2, **kw)
    b = fit_semilinear(SPEC, u, y, seed=4, n_starts=2, **kw)
    np.testing.assert_array_equal(a.model.estimator_.to_flat(), b.model.estimator_.to_flat())
    c = fit_semilinear(SPEC, u, y, seed=5, n_starts=2, **kw)
    assert not np.array_equal(a.model.estimator_.to_flat(), c.model.estimator_.to_flat())
    # the first of two starts is the single-start fit (drawn first from the same seed); the kept one is the best
    single = fit_semilinear(SPEC, u, y, seed=4, n_starts=1, refine=False, **kw)
    est = a.model.estimator_
    assert est.start_scores_[0] == single.val_rmse_fit
    assert est.best_start_ == int(np.argmin(est.start_scores_))
    assert a.val_rmse_fit == est.start_scores_.min()


# -- progress ---------------------------------------------------------------------------------------

def test_progress_reports_each_iteration_and_never_on_stdout(capsys):
    X, t, *_ = _ann_case(N=200)
    got = []
    SemiLinearANN(n_sigmoid=2, max_epochs=4, seed=0).fit(X, t, progress=got.append)
    assert [p.iteration for p in got] == list(range(1, len(got) + 1)) and len(got) >= 1
    assert all(isinstance(p, LMProgress) and p.max_iter == 4 and p.remaining_s >= 0 for p in got)
    SemiLinearANN(n_sigmoid=2, max_epochs=3, seed=0).fit(X, t, progress="lines")
    out = capsys.readouterr()
    assert out.out == "" and out.err.count("semilinear fit: [") >= 1 and "s left" in out.err
    SemiLinearANN(n_sigmoid=2, max_epochs=3, seed=0).fit(X, t, progress="quiet")
    SemiLinearANN(n_sigmoid=2, max_epochs=3, seed=0).fit(X, t)
    assert capsys.readouterr() == ("", "")
    m, u, y = _refine_case()
    steps = []
    refine_output_error(m, u, y, horizons=(5, None), max_iter=3, progress=steps.append)
    assert [p.iteration for p in steps] == list(range(1, len(steps) + 1))
    assert all(p.max_iter == 6 for p in steps)


def test_lm_progress_modes(capsys):
    rep, close = lm_progress(None, "x", 3)  # a library call: silent
    assert rep is None
    close()
    from piezohybrid.ident.fitprogress import fit_progress
    X, t, *_ = _ann_case(N=200)
    with fit_progress("lines"):  # what the command line sets around identify's fit
        SemiLinearANN(n_sigmoid=2, max_epochs=2, seed=0).fit(X, t)
    out = capsys.readouterr()
    assert out.out == "" and "semilinear fit: [1/2]" in out.err
    with pytest.raises(PiezoValueError, match="progress"):
        lm_progress("loud", "x", 3)


# -- bad input ----------------------------------------------------------------------------------------

def test_bad_options_name_the_field():
    X, t, *_ = _ann_case(N=100)
    for kw, field in ((dict(n_starts=0), "n_starts"), (dict(validation_fraction=0.95), "validation_fraction"),
                      (dict(validation_fraction="x"), "validation_fraction")):
        with pytest.raises((PiezoValueError, PiezoTypeError), match=field):
            SemiLinearANN(**kw).fit(X, t)
    with pytest.raises(PiezoTypeError, match="monitor"):
        SemiLinearANN(max_epochs=1).fit(X, t, monitor=3)
    m, u, y = _refine_case()
    with pytest.raises(PiezoValueError, match="validation"):
        refine_output_error(m, u, y, validation=0.95)
    with pytest.raises(PiezoValueError, match="validation: expected 0 with explicit"):
        refine_output_error(m, u, y, validation=0.2, u_val=u, y_val=y)
    with pytest.raises(PiezoValueError, match="u_val, y_val"):
        refine_output_error(m, u, y, u_val=u)
    with pytest.raises(PiezoValueError, match="validation"):
        fit_semilinear(SPEC, u, y, validation=0.0)
    with pytest.raises(PiezoValueError, match="record 0"):
        fit_semilinear(SPEC, u[:40], y[:40])
    X2, t2, _ = build_regressors(SPEC, u, y)
    assert X2.shape[1] == SPEC.n_features


def test_the_normal_form_takes_the_residual_forms_options_and_defaults_by_keyword():
    import inspect
    from piezohybrid.ident.lm import LM_DEFAULTS
    sig = inspect.signature(levenberg_marquardt).parameters
    assert {k: sig[k].default for k in LM_DEFAULTS} == LM_DEFAULTS
    cost = lambda p: 0.5 * float(_exp_res(p) @ _exp_res(p))  # noqa: E731
    normal = lambda p: (_exp_jac(p).T @ _exp_jac(p), _exp_jac(p).T @ _exp_res(p))  # noqa: E731
    a = levenberg_marquardt(_exp_res, _exp_jac, [1.0, 0.5, 0.0], max_iter=3, damping="levenberg", mu0=0.5)
    b = levenberg_marquardt_normal(cost, normal, [1.0, 0.5, 0.0], max_iter=3, damping="levenberg", mu0=0.5)
    assert a.n_iter == b.n_iter == 3
    np.testing.assert_array_equal(a.p, b.p)
    with pytest.raises(PiezoTypeError, match="max_iters: expected one of the options max_iter, mu0"):
        levenberg_marquardt_normal(cost, normal, [1.0, 0.5, 0.0], max_iters=3)
    with pytest.raises(PiezoValueError, match="mu_decrease: expected a value in"):
        levenberg_marquardt_normal(cost, normal, [1.0, 0.5, 0.0], mu_decrease=2.0)
