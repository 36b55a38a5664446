"""Levenberg-Marquardt solver: known minima, cross-check against scipy, stopping rules, bad input."""
import numpy as np
import pytest
from scipy.optimize import least_squares

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.lm import LMResult, levenberg_marquardt


def rosen_res(p):
    return np.array([10.0 * (p[1] - p[0] ** 2), 1.0 - p[0]])


def rosen_jac(p):
    return np.array([[-20.0 * p[0], 10.0], [-1.0, 0.0]])


T = np.linspace(0.0, 4.0, 60)
P_TRUE = np.array([2.5, 1.3, 0.5])
NOISE = 0.02 * np.random.default_rng(7).standard_normal(T.size)


def exp_model(p):
    return p[0] * np.exp(-p[1] * T) + p[2]


def exp_jac(p):
    e = np.exp(-p[1] * T)
    return np.column_stack([e, -p[0] * T * e, np.ones_like(T)])


@pytest.mark.parametrize("damping", ["marquardt", "levenberg"])
def test_rosenbrock_reaches_the_known_minimum(damping):
    res = levenberg_marquardt(rosen_res, rosen_jac, [-1.2, 1.0], damping=damping)
    assert isinstance(res, LMResult)
    assert res.converged
    np.testing.assert_allclose(res.p, [1.0, 1.0], atol=1e-9)
    assert res.cost < 1e-18
    ref = least_squares(rosen_res, [-1.2, 1.0], jac=rosen_jac, method="lm")
    np.testing.assert_allclose(res.p, ref.x, atol=1e-8)


@pytest.mark.parametrize("damping", ["marquardt", "levenberg"])
def test_exponential_fit_noise_free_recovers_parameters(damping):
    y = exp_model(P_TRUE)
    res = levenberg_marquardt(lambda p: exp_model(p) - y, exp_jac, [1.0, 0.5, 0.0], damping=damping)
    assert res.converged
    np.testing.assert_allclose(res.p, P_TRUE, rtol=1e-8)


def test_exponential_fit_with_noise_matches_scipy_lm():
    y = exp_model(P_TRUE) + NOISE
    res = levenberg_marquardt(lambda p: exp_model(p) - y, exp_jac, [1.0, 0.5, 0.0])
    ref = least_squares(lambda p: exp_model(p) - y, [1.0, 0.5, 0.0], jac=exp_jac, method="lm",
                        xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert res.converged
    np.testing.assert_allclose(res.p, ref.x, rtol=1e-7)
    assert res.cost == pytest.approx(ref.cost, rel=1e-10)
    # the cost is 0.5 * sum(r^2), as scipy's
    r = exp_model(res.p) - y
    assert res.cost == pytest.approx(0.5 * float(r @ r), rel=1e-12)
    # at a least-squares minimum the gradient J^T r vanishes
    assert np.max(np.abs(exp_jac(res.p).T @ r)) < 1e-7


def test_history_is_non_increasing_and_has_one_entry_per_iteration():
    res = levenberg_marquardt(rosen_res, rosen_jac, [-1.2, 1.0])
    assert res.history.size == res.n_iter + 1
    assert res.history[0] == pytest.approx(0.5 * np.sum(rosen_res(np.array([-1.2, 1.0])) ** 2))
    assert np.all(np.diff(res.history) < 0)
    assert res.history[-1] == res.cost
    # one Jacobian per iteration, plus the one whose gradient test ended the run
    assert "gradient" in res.message
    assert res.n_jev == res.n_iter + 1
    assert res.n_fev >= res.n_iter + 1


def test_max_iter_stops_without_convergence():
    res = levenberg_marquardt(rosen_res, rosen_jac, [-1.2, 1.0], max_iter=3)
    assert res.n_iter == 3
    assert not res.converged
    assert "max_iter" in res.message


def test_callback_sees_each_iteration_and_can_stop():
    seen = []

    def cb(k, p, cost):
        seen.append((k, p.copy(), cost))
        return k == 4

    res = levenberg_marquardt(rosen_res, rosen_jac, [-1.2, 1.0], callback=cb)
    assert [s[0] for s in seen] == [1, 2, 3, 4]
    assert res.n_iter == 4 and not res.converged
    np.testing.assert_array_equal(seen[-1][1], res.p)
    assert seen[-1][2] == res.cost
    assert "callback" in res.message


def test_start_at_exact_minimum_converges_immediately():
    res = levenberg_marquardt(rosen_res, rosen_jac, [1.0, 1.0])
    assert res.converged and res.n_iter == 0 and res.cost == 0.0


def test_mu_max_reached_when_no_step_can_lower_the_cost():
    # a wrong Jacobian (sign flipped) points every step uphill: mu grows until mu_max
    res = levenberg_marquardt(rosen_res, lambda p: -rosen_jac(p), [-1.2, 1.0], mu_max=1e6)
    assert not res.converged
    assert res.n_iter == 0
    assert "mu_max" in res.message
    np.testing.assert_array_equal(res.p, [-1.2, 1.0])


def test_a_step_of_equal_cost_is_not_accepted():
    # "A step is accepted only when the cost falls": on a plateau (a residual that does not
    # depend on p, with a Jacobian that claims it does) every trial step has exactly the
    # cost of p0, so none may be taken; the solver must end at mu_max, not converged.
    res = levenberg_marquardt(lambda p: np.array([1.0, -2.0]), lambda p: np.array([[1.0], [1.0]]), [0.3],
                              mu_max=1e3)
    assert not res.converged
    assert res.n_iter == 0
    assert "mu_max" in res.message
    np.testing.assert_array_equal(res.p, [0.3])
    np.testing.assert_array_equal(res.history, [2.5])
    # mu0 = 1e-3 times 10 per rejected step: 1e-3 .. 1e3 are tried, 7 trials after p0
    assert res.n_fev == 1 + 7


def test_rank_deficient_problem_is_solved():
    # two parameters enter only through their sum: J^T J is singular, the damping copes
    x = np.linspace(0.0, 1.0, 20)
    y = 3.0 * x
    res = levenberg_marquardt(lambda p: (p[0] + p[1]) * x - y,
                              lambda p: np.column_stack([x, x]), [0.0, 0.0])
    assert res.p[0] + res.p[1] == pytest.approx(3.0, rel=1e-9)


@pytest.mark.parametrize(
    "kwargs, exc, field",
    [
        ({"max_iter": -1}, PiezoValueError, "max_iter"),
        ({"max_iter": 2.5}, PiezoTypeError, "max_iter"),
        ({"mu0": 0.0}, PiezoValueError, "mu0"),
        ({"mu_increase": 1.0}, PiezoValueError, "mu_increase"),
        ({"mu_decrease": 1.0}, PiezoValueError, "mu_decrease"),
        ({"tol": -1.0}, PiezoValueError, "tol"),
        ({"callback": 3}, PiezoTypeError, "callback"),
        ({"damping": "foo"}, PiezoValueError, "damping"),
        ({"mu_max": 1e-6}, PiezoValueError, "mu_max"),
    ],
)
def test_bad_options_name_the_field(kwargs, exc, field):
    with pytest.raises(exc, match=field):
        levenberg_marquardt(rosen_res, rosen_jac, [-1.2, 1.0], **kwargs)


def test_bad_p0_and_callables_are_reported():
    with pytest.raises(PiezoValueError, match=r"p0.*nan.*index 1"):
        levenberg_marquardt(rosen_res, rosen_jac, [0.0, np.nan])
    with pytest.raises(PiezoTypeError, match="p0"):
        levenberg_marquardt(rosen_res, rosen_jac, [[1.0, 2.0]])
    with pytest.raises(PiezoValueError, match=r"jacobian_fn: expected shape \(2, 2\)"):
        levenberg_marquardt(rosen_res, lambda p: np.ones((2, 3)), [0.0, 0.0])
    with pytest.raises(PiezoValueError, match="jacobian_fn: expected finite"):
        levenberg_marquardt(rosen_res, lambda p: np.full((2, 2), np.inf), [0.0, 0.0])
    with pytest.raises(PiezoValueError, match="residual_fn: expected finite residuals at p0"):
        levenberg_marquardt(lambda p: np.array([np.nan, 1.0]), rosen_jac, [0.0, 0.0])
