"""Tests of the first-order Sugeno FIS, genfis2-style construction and NARX simulation."""
import json
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.anfis import SugenoEstimator
from piezohybrid.ident.kernel import pack_params, step_exog
from piezohybrid.ident.narx import NarxModel
from piezohybrid.ident.regressors import NarxSpec, Normaliser, build_regressors, extremum_trace
from piezohybrid.ident.subclust import subclust
from piezohybrid.ident.sugeno import (
    SugenoFIS,
    sugeno_eval,
    sugeno_from_subclust,
    sugeno_gradient,
)


def fis_model(spec, fis, xn=None, yn=None, dt=None):
    """A Sugeno NarxModel around a given FIS (the FIS in normalised units when normalisers are given)."""
    return NarxModel.from_fitted(spec, SugenoEstimator.from_fis(fis), xn, yn, dt)

# a 2-input, 2-rule FIS (ch4.2 Fig 2)
C2 = np.array([[0.0, 1.0], [2.0, -1.0]])
S2 = np.array([[1.0, 0.5], [0.8, 2.0]])
Q2 = np.array([[1.0, 2.0, 3.0], [-0.5, 0.25, 1.0]])


def direct(x1, x2):
    """ch4.2 eqs 6-9 written out for the 2-rule case."""
    def g(x, c, s):
        return math.exp(-((x - c) ** 2) / (2 * s * s))
    w1 = g(x1, 0.0, 1.0) * g(x2, 1.0, 0.5)
    w2 = g(x1, 2.0, 0.8) * g(x2, -1.0, 2.0)
    f1 = 1.0 * x1 + 2.0 * x2 + 3.0
    f2 = -0.5 * x1 + 0.25 * x2 + 1.0
    return (w1 * f1 + w2 * f2) / (w1 + w2)


POINTS = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, -1.0], [-0.7, 2.3], [0.3, -0.4]])


def test_two_rule_hand_case():
    fis = SugenoFIS(C2, S2, Q2)
    expect = [direct(*p) for p in POINTS]
    np.testing.assert_allclose(fis.predict(POINTS), expect, rtol=1e-14)
    params = fis.to_array()
    for p, e in zip(POINTS, expect):
        assert sugeno_eval(params, p) == pytest.approx(e, rel=1e-14)
        assert sugeno_eval.py_func(params, p) == pytest.approx(e, rel=1e-14)


def test_flat_layout():
    p = SugenoFIS(C2, S2, Q2).to_array()
    np.testing.assert_array_equal(p, [2, 2, 0, 1, 2, -1, 1, 0.5, 0.8, 2, 1, 2, 3, -0.5, 0.25, 1])
    again = SugenoFIS.from_array(p)
    np.testing.assert_array_equal(again.to_array(), p)


def test_far_from_all_rules_is_finite_and_nearest_rule():
    fis = SugenoFIS(C2, S2, Q2)
    x = np.array([[200.0, -300.0]])           # every weight underflows in a direct evaluation
    y = fis.predict(x)[0]
    assert math.isfinite(y)
    # rule 2 has the larger log firing strength there, so it takes over
    np.testing.assert_allclose(y, -0.5 * 200 + 0.25 * -300 + 1.0)
    assert sugeno_eval(fis.to_array(), x[0]) == pytest.approx(y)


def test_single_rule_is_its_linear_consequent():
    fis = SugenoFIS([[0.3, 0.1, -2]], [1, 2, 3], [[1, 2, 3, 4]])
    X = np.random.default_rng(0).normal(size=(20, 3))
    np.testing.assert_allclose(fis.predict(X), X @ [1, 2, 3] + 4, rtol=1e-13)


def test_fit_consequents_against_numpy_lstsq():
    rng = np.random.default_rng(1)
    X = rng.uniform(-1, 1, (300, 2))
    y = np.sin(2 * X[:, 0]) * X[:, 1] + rng.normal(0, 0.01, 300)
    fis = SugenoFIS(C2 / 2, S2, None).fit_consequents(X, y)
    # independent design: columns wbar_r * [x1, x2, 1], built from the direct formula
    w = np.array([[math.exp(-sum((x[j] - C2[r, j] / 2) ** 2 / (2 * S2[r, j] ** 2) for j in range(2)))
                   for r in range(2)] for x in X])
    wbar = w / w.sum(1, keepdims=True)
    A = np.column_stack([wbar[:, r:r + 1] * np.column_stack((X, np.ones(300))) for r in range(2)])
    theta, *_ = np.linalg.lstsq(A, y, rcond=None)
    np.testing.assert_allclose(fis.consequents.ravel(), theta, rtol=1e-9, atol=1e-11)


def test_fit_consequents_ill_conditioned_design():
    # two nearly identical rules: rank-deficient design, the SVD fallback still fits
    rng = np.random.default_rng(2)
    X = rng.uniform(-1, 1, (200, 1))
    y = 3 * X[:, 0] + 1
    fis = SugenoFIS([[0.0], [1e-9]], [[1.0], [1.0]]).fit_consequents(X, y)
    np.testing.assert_allclose(fis.predict(X), y, atol=1e-9)


def test_exactly_representable_target_recovers_consequents():
    rng = np.random.default_rng(3)
    X = rng.uniform(-2, 3, (400, 2))
    true = SugenoFIS(C2, S2, Q2)
    fis = SugenoFIS(C2, S2).fit_consequents(X, true.predict(X))
    np.testing.assert_allclose(fis.consequents, Q2, atol=1e-9)


def test_from_subclust_follows_genfis2():
    rng = np.random.default_rng(4)
    X = rng.uniform(-1, 1, (200, 2))
    y = X[:, 0] ** 2 - X[:, 1]
    fis = sugeno_from_subclust(X, y, radii=0.5, input_names=["a", "b"], output_name="z")
    C, s = subclust(np.column_stack((X, y)), 0.5)
    assert fis.n_rules == len(C)
    np.testing.assert_array_equal(fis.centres, C[:, :2])
    np.testing.assert_array_equal(fis.sigmas, np.tile(s[:2], (len(C), 1)))
    lsq = SugenoFIS(C[:, :2], s[:2]).fit_consequents(X, y)
    np.testing.assert_allclose(fis.consequents, lsq.consequents)
    # rule count falls as accept and reject rise
    counts = [sugeno_from_subclust(X, y, 0.3, accept=a, reject=r).n_rules
              for a, r in [(0.05, 0.01), (0.5, 0.15), (0.95, 0.5)]]
    assert counts[0] >= counts[1] >= counts[2] and counts[0] > counts[2]


def test_fuzzy_sets_per_input():
    C = [[0.0, 1.0], [0.0, 2.0], [1.0, 3.0], [1.0 + 1e-9, 4.0]]
    S = [[0.5, 1.0], [0.5, 1.0], [0.5, 1.0], [0.5, 1.0]]
    fis = SugenoFIS(C, S, input_names=["u_ex", "y[k-1]"])
    assert fis.fuzzy_sets_per_input() == {"u_ex": 2, "y[k-1]": 4}
    assert fis.fuzzy_sets_per_input(tol=0.0) == {"u_ex": 3, "y[k-1]": 4}
    # transitive merging: 1.0 ~ 1.9 ~ 2.8 at tol 1.0 * sigma
    assert fis.fuzzy_sets_per_input(tol=2.0) == {"u_ex": 1, "y[k-1]": 1}
    # equal centres but different widths are different sets
    fis2 = SugenoFIS([[0.0], [0.0]], [[0.5], [0.7]])
    assert fis2.fuzzy_sets_per_input() == {"x1": 2}
    with pytest.raises(PiezoValueError, match="tol"):
        fis.fuzzy_sets_per_input(-1)


def test_rules_are_readable():
    lines = SugenoFIS(C2, S2, Q2, ["u[k-1]", "u_ex"], "y").rules()
    assert len(lines) == 2
    assert lines[0] == ("rule 1: IF u[k-1] is G(c=0, s=1) AND u_ex is G(c=1, s=0.5) "
                        "THEN y = 1*u[k-1] + 2*u_ex + 3")


def test_dict_round_trip_through_json():
    fis = SugenoFIS(C2, S2, Q2, ["a", "b"], "q")
    again = SugenoFIS.from_dict(json.loads(json.dumps(fis.to_dict())))
    np.testing.assert_array_equal(again.predict(POINTS), fis.predict(POINTS))
    assert again.input_names == ["a", "b"] and again.output_name == "q"


def test_fis_errors():
    with pytest.raises(PiezoValueError, match=r"sigmas.*rule 1, input 0"):
        SugenoFIS(C2, [[1, 1], [0, 1]])
    with pytest.raises(PiezoValueError, match="sigmas"):
        SugenoFIS(C2, [1, 1, 1])
    with pytest.raises(PiezoValueError, match="consequents"):
        SugenoFIS(C2, S2, np.zeros((2, 2)))
    with pytest.raises(PiezoValueError, match=r"centres.*row 0, column 1"):
        SugenoFIS([[0, np.nan]], [1, 1])
    with pytest.raises(PiezoValueError, match="input_names"):
        SugenoFIS(C2, S2, input_names=["a"])
    fis = SugenoFIS(C2, S2, Q2)
    with pytest.raises(PiezoValueError, match="expected 2 columns"):
        fis.predict(np.zeros((3, 3)))
    with pytest.raises(PiezoValueError, match=r"X: .*row 1, column 0"):
        fis.predict(np.array([[0, 0], [np.inf, 0]]))
    with pytest.raises(PiezoValueError, match="y: expected 5"):
        fis.fit_consequents(POINTS, np.zeros(4))
    with pytest.raises(PiezoValueError, match="kind"):
        SugenoFIS.from_dict({"kind": "mamdani"})
    with pytest.raises(PiezoValueError, match="schema"):
        SugenoFIS.from_dict({**fis.to_dict(), "schema": 7})
    with pytest.raises(PiezoValueError, match="params"):
        SugenoFIS.from_array([2, 2, 0.0])


# ---------------------------------------------------------------------------
# NARX simulation
# ---------------------------------------------------------------------------
SPEC = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.05)
THETA = np.array([0.2, -0.1, 0.6, -0.15, 0.1, 0.2])


def exact_linear_system(n, seed):
    """y[k] = theta . phi[k] + b, simulated with an independent regressor construction."""
    rng = np.random.default_rng(seed)
    u = 4 * np.sin(np.arange(n) * 0.05) + rng.normal(0, 0.02, n)
    y = np.zeros(n)
    for k in range(SPEC.first_index, n):
        tr = extremum_trace(u[:k], y[:k], 0.05)       # detector has seen samples 0..k-1 (d = 1)
        phi = [u[k - 1], u[k - 2], y[k - 1], y[k - 2], tr.u_ex[-1], tr.y_ex[-1]]
        y[k] = THETA @ phi + 0.3
    return u, y


def linear_model(normalised):
    fis = SugenoFIS([[0.0] * 6], [[1.0] * 6], [list(THETA) + [0.3]], SPEC.feature_names())
    if not normalised:
        return fis_model(SPEC, fis)
    # the same linear function expressed in normalised units
    xn = Normaliser(scale_=np.array([2.0, 0.5, 1.0, 4.0, 0.25, 3.0]), offset_=np.arange(6) * 0.1)
    yn = Normaliser(scale_=np.array([0.5]), offset_=np.array([-0.2]))
    a = THETA / xn.scale_ * yn.scale_[0]
    b = (0.3 - THETA @ (xn.offset_ / xn.scale_)) * yn.scale_[0] + yn.offset_[0]
    fis_n = SugenoFIS([[0.0] * 6], [[1.0] * 6], [list(a) + [b]], SPEC.feature_names())
    return fis_model(SPEC, fis_n, xn, yn)


@pytest.mark.parametrize("normalised", [False, True])
def test_exact_model_free_run_equals_one_step_equals_truth(normalised):
    u, y = exact_linear_system(600, seed=5)
    model = linear_model(normalised)
    assert SPEC.first_index == 2
    free = model.predict(u, y[:2])
    one = model.predict(u, y, steps_ahead=1)
    ten = model.predict(u, y, steps_ahead=10)
    np.testing.assert_allclose(one, y, atol=1e-11)
    np.testing.assert_allclose(free, y, atol=1e-11)
    np.testing.assert_allclose(ten, y, atol=1e-11)


def multi_rule_model(seed=6):
    rng = np.random.default_rng(seed)
    n = 800
    u = np.cumsum(rng.normal(0, 0.3, n))
    y = np.tanh(np.convolve(u, [0.3, 0.3, 0.2], "same") / 3)
    X, t, _ = build_regressors(SPEC, u, y)
    xn, yn = Normaliser().fit(X), Normaliser().fit(t)
    fis = sugeno_from_subclust(xn.transform(X), yn.transform(t), 0.6)
    return fis_model(SPEC, fis, xn, yn, dt=1e-3), u, y


def test_one_step_equals_model_on_regressor_matrix():
    model, u, y = multi_rule_model()
    assert model.estimator_.model_.n_rules > 1
    X, _, first = build_regressors(SPEC, u, y)
    one = model.predict(u, y, steps_ahead=1)
    np.testing.assert_allclose(one[first:], model.predict_regressors(X), rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(one[:first], y[:first])


def test_horizon_longer_than_record_is_free_run():
    model, u, y = multi_rule_model()
    np.testing.assert_array_equal(model.predict(u, y, steps_ahead=10 ** 6), model.predict(u, y))


def test_n_step_resets_to_measured_history():
    model, u, y = multi_rule_model()
    h = 7
    pred = model.predict(u, y, steps_ahead=h)
    first = SPEC.first_index
    k0 = first + 3 * h                          # a block start: free run from measured data
    state = model.init_state(u[:k0], y[:k0])
    params = pack_params(model)
    free_from_k0 = [step_exog(params, state, u[k], np.zeros(0)) for k in range(k0, k0 + h)]
    np.testing.assert_allclose(pred[k0:k0 + h], free_from_k0, rtol=1e-13, atol=1e-14)
    # between resets it runs on its own outputs, so it differs from one-step prediction
    assert np.max(np.abs(pred - model.predict(u, y, steps_ahead=1))) > 1e-6


def test_step_kernel_one_sample_at_a_time_equals_free_run():
    model, u, y = multi_rule_model()
    first = SPEC.first_index
    free = model.predict(u, y[:first])
    state = model.init_state(u[:first], y[:first])
    params = pack_params(model)
    ex = np.zeros(0)
    out = [step_exog(params, state, u[k], ex) for k in range(first, u.size)]
    np.testing.assert_array_equal(out, free[first:])


def test_narx_errors():
    model, u, y = multi_rule_model()
    with pytest.raises(PiezoValueError, match="estimator: expected a map of 6 inputs"):
        fis_model(SPEC, SugenoFIS(C2, S2, Q2))
    with pytest.raises(PiezoTypeError, match="spec"):
        fis_model("spec", model.estimator_.model_)
    with pytest.raises(PiezoTypeError, match="fis: expected a SugenoFIS"):
        SugenoEstimator.from_fis(C2)
    with pytest.raises(PiezoValueError, match=r"y: expected at least 2 initial"):
        model.predict(u, y[:1])
    with pytest.raises(PiezoValueError, match=r"y: expected 800 samples"):
        model.predict(u, y[:-1], steps_ahead=1)
    with pytest.raises(PiezoValueError, match="steps_ahead"):
        model.predict(u, y, steps_ahead=0)
    with pytest.raises(PiezoValueError, match=r"u: .*index 4"):
        model.predict(np.where(np.arange(800) == 4, np.nan, u), y)
    with pytest.raises(PiezoValueError, match="u: expected at least 3"):
        model.predict(u[:2], y[:2])
    with pytest.raises(PiezoValueError, match="x_normaliser"):
        fis_model(SPEC, model.estimator_.model_, Normaliser().fit(np.zeros((3, 2))))


# -- truncated least squares (rcond) -------------------------------------------------------------

def _collinear_lags(n=400, seed=4):
    """Three lags of a constant-rate ramp plus a tiny wiggle: u[k-1], u[k-2], u[k-3] nearly collinear."""
    rng = np.random.default_rng(seed)
    base = np.linspace(-1.0, 1.0, n)
    wig = 1e-4 * rng.standard_normal((n, 3))
    X = np.column_stack((base, base - 0.01, base - 0.02)) + wig
    y = 2.0 * X[:, 0] + rng.normal(0.0, 1e-3, n)
    return X, y


def test_rcond_matches_a_truncated_svd_written_out():
    X, y = _collinear_lags()
    fis = SugenoFIS([[0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]]).fit_consequents(X, y, rcond=1e-3)
    # one rule: the design is [x, 1]; truncated SVD of the column-normalised design, by numpy
    A = np.column_stack((X, np.ones(len(y))))
    norms = np.linalg.norm(A, axis=0)
    U, s, Vt = np.linalg.svd(A / norms, full_matrices=False)
    keep = s > 1e-3 * s[0]
    theta = (Vt[keep].T @ ((U[:, keep].T @ y) / s[keep])) / norms
    np.testing.assert_allclose(fis.consequents.ravel(), theta, rtol=1e-8, atol=1e-10)
    assert keep.sum() < keep.size  # the cutoff really dropped a direction


def test_rcond_shrinks_the_undetermined_directions_and_keeps_the_fit():
    X, y = _collinear_lags()
    plain = SugenoFIS([[0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]]).fit_consequents(X, y)
    cut = SugenoFIS([[0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]]).fit_consequents(X, y, rcond=1e-2)
    # the cut solution spreads the slope over the three lags (minimum norm in the kept subspace)
    assert np.linalg.norm(cut.consequents[0, :3]) < 0.6 * np.linalg.norm(plain.consequents[0, :3])
    np.testing.assert_allclose(cut.consequents[0, :3], 2.0 / 3.0, rtol=0.02)
    rms = lambda f: float(np.sqrt(np.mean((f.predict(X) - y) ** 2)))  # noqa: E731
    assert rms(cut) < 2.0 * rms(plain) + 1e-3  # the data barely see the dropped direction
    # the second-difference direction (1, -2, 1) amplifies into a free run: the cut model barely responds to it
    d = np.array([[1.0, -2.0, 1.0]]) * 0.05
    x0 = X[200:201]
    assert abs(float(cut.predict(x0 + d)[0] - cut.predict(x0)[0])) < \
        0.1 * abs(float(plain.predict(x0 + d)[0] - plain.predict(x0)[0]))


def test_rcond_small_equals_plain_least_squares_on_a_well_posed_design():
    rng = np.random.default_rng(5)
    X = rng.uniform(-1, 1, (300, 2))
    y = np.sin(2 * X[:, 0]) * X[:, 1]
    a = SugenoFIS(C2 / 2, S2, None).fit_consequents(X, y)
    b = SugenoFIS(C2 / 2, S2, None).fit_consequents(X, y, rcond=1e-10)
    np.testing.assert_allclose(a.consequents, b.consequents, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("bad", [0.0, 1.0, -1e-3, float("nan"), "x"])
def test_rcond_errors_name_the_field(bad):
    X, y = _collinear_lags(50)
    with pytest.raises((PiezoValueError, PiezoTypeError), match="rcond"):
        SugenoFIS([[0.0, 0.0, 0.0]], [[1.0, 1.0, 1.0]]).fit_consequents(X, y, rcond=bad)


def test_rcond_reaches_genfis2_anfis_and_the_model_file():
    from piezohybrid.ident.anfis import Anfis
    from piezohybrid.ident.narx import SugenoEstimator
    X, y = _collinear_lags(300)
    est = SugenoEstimator(radii=0.8, anfis=Anfis(n_epochs=2), rcond=1e-2).fit(X, y)
    assert est.anfis_.rcond == 1e-2
    ref = sugeno_from_subclust(X, y, 0.8, rcond=1e-2)
    direct_cut = SugenoFIS(ref.centres, ref.sigmas).fit_consequents(X, y, rcond=1e-2)
    np.testing.assert_allclose(ref.consequents, direct_cut.consequents)
    back = SugenoEstimator.from_dict(json.loads(json.dumps(est.to_dict())))
    assert back.rcond == 1e-2 and back.hyperparameters()["rcond"] == 1e-2
    with pytest.raises(PiezoValueError, match="rcond"):
        SugenoEstimator(rcond=2.0).fit(X, y)
    with pytest.raises(PiezoValueError, match="rcond"):
        Anfis(rcond=0.0).fit(X, y)


def test_gradient_matches_finite_differences_and_the_evaluation():
    """sugeno_gradient: its value is sugeno_eval's; d f / d phi and d f / d q against central differences."""
    fis = SugenoFIS(C2, S2, Q2)
    p = fis.to_array()
    phi = np.array([0.7, -0.2])
    dfdphi, dfdq = np.empty(2), np.empty(6)
    f = sugeno_gradient(p, phi, dfdphi, dfdq)
    assert f == pytest.approx(sugeno_eval(p, phi), rel=1e-14)
    h = 1e-6
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        num = (sugeno_eval(p, phi + e) - sugeno_eval(p, phi - e)) / (2 * h)
        assert dfdphi[j] == pytest.approx(num, rel=1e-7)
    oq = p.size - 6
    for c in range(6):
        a, b = p.copy(), p.copy()
        a[oq + c] += h
        b[oq + c] -= h
        assert dfdq[c] == pytest.approx((sugeno_eval(a, phi) - sugeno_eval(b, phi)) / (2 * h), rel=1e-7)
