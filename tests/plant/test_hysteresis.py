"""Tests of the rate-independent hysteresis operators (plant/hysteresis.py)."""
import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.plant import hysteresis as h
from piezohybrid.plant.hysteresis import (
    MaxwellSlip,
    Preisach,
    PrandtlIshlinskii,
    fit_prandtl_ishlinskii,
    maxwell_slip_commit,
    maxwell_slip_run,
    maxwell_slip_trial,
    pi_run,
    pi_step,
    play_step,
    preisach_grid,
    preisach_run,
    preisach_step,
    preisach_weights,
    stop_step,
)


# ---------------------------------------------------------------------------
# helpers (independent references)
# ---------------------------------------------------------------------------


def random_walk(rng, n, scale=1.0, start=0.0):
    return start + np.concatenate(([0.0], np.cumsum(rng.normal(scale=scale, size=n - 1))))


def path_from_turning_points(points, per_segment):
    """Piecewise-linear path through ``points``; ``per_segment`` samples per segment (int or list).

    Returns the signal and the indices of the turning points in it.
    """
    if np.isscalar(per_segment):
        per_segment = [per_segment] * (len(points) - 1)
    pieces, idx, pos = [np.array([points[0]])], [0], 0
    for a, b, m in zip(points[:-1], points[1:], per_segment):
        seg = a + (b - a) * np.arange(1, m + 1) / m
        seg[-1] = b
        pieces.append(seg)
        pos += m
        idx.append(pos)
    return np.concatenate(pieces), np.array(idx)


def subdivide(x, m):
    """Insert m-1 points on the segment between consecutive samples (original samples kept exactly)."""
    out = np.empty((x.size - 1) * m + 1)
    out[::m] = x
    for j in range(1, m):
        out[j::m][: x.size - 1] = x[:-1] + (x[1:] - x[:-1]) * (j / m)
    return out


def play_reference(x, r, y0):
    """Play operator written directly from its definition (pure Python)."""
    y, out = y0, []
    for xi in x:
        y = min(xi + r, max(xi - r, y))
        out.append(y)
    return np.array(out)


def example_pi(offset=0.0, rest=0.0):
    r = np.array([0.0, 0.4, 1.0, 1.7, 2.5, 4.0])
    w = np.array([0.25, 0.6, 0.3, 0.2, 0.15, 0.1])
    return PrandtlIshlinskii(r, w, 0.8, offset=offset, rest_input=rest)


def example_maxwell():
    k = np.array([2.0e7, 1.5e7, 1.0e7, 0.6e7, 0.3e7])  # [V/C]
    f = np.array([1.0, 3.0, 5.0, 6.0, 6.0])  # [V]
    return MaxwellSlip(k, f)


def example_preisach(n=12):
    return Preisach.from_density(lambda a, b: 1.0 + 0.5 * (a - b), 0.0, 10.0, n)


# ---------------------------------------------------------------------------
# play and stop
# ---------------------------------------------------------------------------


def test_play_hand_worked_sequence():
    x = [0.0, 2.0, 3.0, 2.5, 1.0, -1.0, 0.0]
    expected = [0.0, 1.0, 2.0, 2.0, 2.0, 0.0, 0.0]
    y, got = 0.0, []
    for xi in x:
        y = play_step(xi, 1.0, y)
        got.append(y)
    assert got == expected


def test_stop_hand_worked_sequence():
    x = [0.5, 2.0, 1.5, -1.0, -0.5]
    expected = [0.5, 1.0, 0.5, -1.0, -0.5]
    y, xp, got = 0.0, 0.0, []
    for xi in x:
        y = stop_step(xi, xp, 1.0, y)
        xp = xi
        got.append(y)
    assert got == expected


def test_play_zero_threshold_is_identity():
    rng = np.random.default_rng(1)
    x = rng.normal(size=50)
    y = 3.0
    for xi in x:
        y = play_step(xi, 0.0, y)
        assert y == xi


def test_stop_equals_input_minus_play():
    rng = np.random.default_rng(2)
    x = random_walk(rng, 2000)
    r = 0.7
    p, s, xp = 0.0, 0.0, 0.0
    for xi in x:
        p = play_step(xi, r, p)
        s = stop_step(xi, xp, r, s)
        xp = xi
        assert s == pytest.approx(xi - p, abs=1e-12)


# ---------------------------------------------------------------------------
# rate independence
# ---------------------------------------------------------------------------


OPERATORS = {
    "pi": lambda: example_pi(offset=0.2),
    "maxwell": example_maxwell,
    "preisach": example_preisach,
}
SCALE = {"pi": 1.0, "maxwell": 1.0e-6, "preisach": 1.0}


@pytest.mark.parametrize("name", sorted(OPERATORS))
def test_rate_independence_subdivided_path(name):
    rng = np.random.default_rng(3)
    scale = SCALE[name]
    x = scale * np.clip(random_walk(rng, 400, 1.2, 5.0), 0.0, 10.0)
    y_slow = OPERATORS[name]().apply(subdivide(x, 7))
    y_fast = OPERATORS[name]().apply(x)
    np.testing.assert_allclose(y_slow[::7], y_fast, rtol=0, atol=1e-12 * np.abs(y_fast).max())


@pytest.mark.parametrize("name", sorted(OPERATORS))
def test_rate_independence_different_speeds(name):
    scale = SCALE[name]
    points = scale * np.array([0.0, 9.0, 2.0, 7.0, 4.0, 8.5, 1.0, 5.0, 3.0, 10.0, 0.5])
    rng = np.random.default_rng(4)
    x1, i1 = path_from_turning_points(points, 5)
    x2, i2 = path_from_turning_points(points, list(rng.integers(20, 300, size=points.size - 1)))
    y1 = OPERATORS[name]().apply(x1)
    y2 = OPERATORS[name]().apply(x2)
    np.testing.assert_allclose(y1[i1], y2[i2], rtol=0, atol=1e-12 * np.abs(y1).max())
    # and the output is not trivially constant
    assert np.ptp(y1) > 0


def test_pi_output_depends_on_history_not_only_input():
    pi = example_pi()
    x, idx = path_from_turning_points([0.0, 6.0, 0.0], 6)
    y = pi.apply(x)
    up = y[3]      # u = 3 on the way up
    down = y[9]    # u = 3 on the way down
    assert x[3] == x[9] == 3.0
    assert down > up  # a hysteresis loop, not a function of u


# ---------------------------------------------------------------------------
# Prandtl-Ishlinskii
# ---------------------------------------------------------------------------


def test_pi_matches_play_reference_sum():
    rng = np.random.default_rng(5)
    pi = example_pi(offset=-0.4, rest=0.3)
    u = random_walk(rng, 500, 0.8, 0.3)
    expected = pi.w0 * u + pi.offset
    for r, w in zip(pi.thresholds, pi.weights):
        expected = expected + w * play_reference(u, r, 0.3)
    np.testing.assert_allclose(pi.apply(u), expected, rtol=1e-13, atol=1e-13)


def test_pi_initial_loading_curve_closed_form():
    pi = example_pi()
    s = np.linspace(0.0, 6.0, 61)
    y = pi.apply(s)
    phi = pi.w0 * s + sum(w * np.maximum(s - r, 0.0) for r, w in zip(pi.thresholds, pi.weights))
    np.testing.assert_allclose(y, phi, rtol=1e-13, atol=1e-13)


def test_pi_apply_continues_and_step_agrees():
    rng = np.random.default_rng(6)
    u = random_walk(rng, 300)
    whole = example_pi().apply(u)
    pi = example_pi()
    parts = np.concatenate((pi.apply(u[:100]), pi.apply(u[100:])))
    np.testing.assert_array_equal(parts, whole)
    pi.reset()
    stepped = np.array([pi.step(v) for v in u])
    np.testing.assert_array_equal(stepped, whole)


def test_pi_state_is_copy_and_reset_restores_virgin():
    pi = example_pi(rest=0.5)
    np.testing.assert_array_equal(pi.state, np.full(pi.n_operators, 0.5))
    pi.apply([3.0, -2.0])
    st = pi.state
    st[:] = 99.0
    assert not np.any(pi.state == 99.0)
    pi.reset()
    np.testing.assert_array_equal(pi.state, np.full(pi.n_operators, 0.5))
    pi.state = np.arange(pi.n_operators, dtype=float)
    np.testing.assert_array_equal(pi.state, np.arange(pi.n_operators))


def test_pi_inverse_exact_random_walks():
    rng = np.random.default_rng(7)
    for offset, rest in [(0.0, 0.0), (0.37, 0.0), (-1.2, 2.5)]:
        pi = example_pi(offset=offset, rest=rest)
        inv = pi.inverse()
        for _ in range(3):
            pi.reset()
            inv.reset()
            u = random_walk(rng, 3000, rng.uniform(0.05, 2.0), rest)
            u_back = inv.apply(pi.apply(u))
            np.testing.assert_allclose(u_back, u, rtol=0, atol=2e-14 * np.abs(u).max() + 1e-15)


def test_pi_inverse_exact_nested_loops():
    pi = example_pi()
    inv = pi.inverse()
    # nested minor loops of decreasing then increasing size
    points = [0.0, 10.0, 1.0, 9.0, 2.0, 8.0, 3.0, 7.0, 6.5, 7.5, 2.5, 9.5, 0.5, 10.0, -3.0]
    u, _ = path_from_turning_points(points, 17)
    u_back = inv.apply(pi.apply(u))
    np.testing.assert_allclose(u_back, u, rtol=0, atol=1e-13)


def test_pi_inverse_of_inverse_returns_parameters():
    pi = example_pi(offset=0.4, rest=-1.0)
    back = pi.inverse().inverse()
    # the zero-threshold operator is merged into the linear term
    assert back.w0 == pytest.approx(pi.w0 + pi.weights[0], rel=1e-14)
    np.testing.assert_allclose(back.thresholds, pi.thresholds[1:], rtol=1e-14)
    np.testing.assert_allclose(back.weights, pi.weights[1:], rtol=1e-13)
    assert back.offset == pytest.approx(0.4, rel=1e-13)
    assert back.rest_input == pytest.approx(-1.0, rel=1e-13)


def test_pi_inverse_thresholds_closed_form():
    r = np.array([1.0, 2.0, 4.0])
    w = np.array([0.5, -0.25, 1.0])
    pi = PrandtlIshlinskii(r, w, 2.0)
    inv = pi.inverse()
    # r'_j = w0 r_j + sum_{i<j} w_i (r_j - r_i)
    expected_r = [2.0 * 1.0, 2.0 * 2.0 + 0.5 * 1.0, 2.0 * 4.0 + 0.5 * 3.0 - 0.25 * 2.0]
    np.testing.assert_allclose(inv.thresholds, expected_r, rtol=1e-15)
    g = np.array([2.0, 2.5, 2.25, 3.25])
    np.testing.assert_allclose(pi.initial_loading_slopes(), g, rtol=1e-15)
    assert inv.w0 == pytest.approx(0.5, rel=1e-15)
    np.testing.assert_allclose(inv.weights, np.diff(1.0 / g), rtol=1e-14)


def test_pi_inverse_rejects_non_invertible():
    with pytest.raises(PiezoValueError, match="weights"):
        PrandtlIshlinskii([1.0, 2.0], [-1.0, 0.5], 1.0).inverse()
    with pytest.raises(PiezoValueError, match="weights"):
        PrandtlIshlinskii([1.0], [1.0], 0.0).inverse()


def test_pi_without_operators_is_linear():
    pi = PrandtlIshlinskii([], [], 2.0, offset=1.0)
    np.testing.assert_allclose(pi.apply([0.0, 1.0, -3.0]), [1.0, 3.0, -5.0])
    inv = pi.inverse()
    assert inv.n_operators == 0
    np.testing.assert_allclose(inv.apply([1.0, 3.0, -5.0]), [0.0, 1.0, -3.0])


# ---------------------------------------------------------------------------
# identification
# ---------------------------------------------------------------------------


def test_fit_recovers_known_weights_default_thresholds():
    rng = np.random.default_rng(8)
    u = np.clip(random_walk(rng, 4000, 0.6), -5.0, 5.0)
    u = np.concatenate((u, path_from_turning_points([u[-1], -6.0, 6.0, -6.0], 50)[0][1:]))
    half = 0.5 * (u.max() - u.min())
    n = 8
    r = half * np.arange(n) / n
    w_true = rng.uniform(0.05, 1.0, n)
    true = PrandtlIshlinskii(r, w_true, 0.0, offset=0.75)
    y = true.apply(u)
    fit = fit_prandtl_ishlinskii(u, y, n_operators=n)
    np.testing.assert_allclose(fit.thresholds, r, rtol=1e-15)
    np.testing.assert_allclose(fit.weights, w_true, rtol=1e-9, atol=1e-10)
    assert fit.w0 == 0.0
    assert fit.offset == pytest.approx(0.75, abs=1e-9)
    assert fit.rest_input == u[0]
    np.testing.assert_allclose(fit.apply(u), y, atol=1e-9)


def test_fit_recovers_w0_and_offset_from_rest_start():
    rng = np.random.default_rng(9)
    u0 = 2.0
    r = np.array([0.5, 1.0, 2.0, 3.0])
    w_true = np.array([0.4, 0.2, 0.3, 0.1])
    true = PrandtlIshlinskii(r, w_true, 1.3, offset=-0.2, rest_input=u0)
    u, _ = path_from_turning_points([u0, 10.0, -6.0, 7.0, -2.0, 4.0, 1.0, 9.0], 40)
    u = np.concatenate((u, random_walk(rng, 500, 0.5, u[-1])[1:]))
    y = true.apply(u)
    fit = fit_prandtl_ishlinskii(u, y, thresholds=r)
    assert fit.w0 == pytest.approx(1.3, rel=1e-9)
    np.testing.assert_allclose(fit.weights, w_true, rtol=1e-8)
    assert fit.offset == pytest.approx(-0.2, abs=1e-9)
    assert fit.rest_input == u0
    np.testing.assert_allclose(fit.apply(u), y, rtol=0, atol=1e-9)


def test_fit_without_offset_and_noise_tolerance():
    rng = np.random.default_rng(10)
    r = np.array([0.0, 1.0, 2.0])
    w_true = np.array([1.0, 0.5, 0.25])
    u, _ = path_from_turning_points([0.0, 8.0, -8.0, 8.0, -8.0], 200)
    y_clean = PrandtlIshlinskii(r, w_true, 0.0).apply(u)
    y = y_clean + rng.normal(scale=1e-3, size=u.size)
    fit = fit_prandtl_ishlinskii(u, y, thresholds=r, offset=False)
    assert fit.offset == 0.0
    np.testing.assert_allclose(fit.weights, w_true, atol=5e-3)


def test_fit_weights_are_non_negative():
    rng = np.random.default_rng(11)
    u = random_walk(rng, 2000)
    y = -0.5 * u + rng.normal(scale=0.1, size=u.size)  # a negative slope cannot be fitted
    fit = fit_prandtl_ishlinskii(u, y, n_operators=5)
    assert np.all(fit.weights >= 0) and fit.w0 >= 0


# ---------------------------------------------------------------------------
# Maxwell slip
# ---------------------------------------------------------------------------


def test_maxwell_trial_commit_consistency():
    rng = np.random.default_rng(12)
    ms = example_maxwell()
    k, f = ms.stiffness, ms.breakaway
    s = np.zeros(k.size)
    for q in random_walk(rng, 2000, 3e-7):
        s_before = s.copy()
        v_trial, _ = maxwell_slip_trial(q, k, f, s)
        np.testing.assert_array_equal(s, s_before)  # trial does not move sliders
        v = maxwell_slip_commit(q, k, f, s)
        assert v == v_trial
        assert maxwell_slip_trial(q, k, f, s)[0] == pytest.approx(v, abs=1e-12)
        assert np.all(np.abs(k * (q - s)) <= f * (1 + 1e-12))  # every element within its limit


def test_maxwell_slope_against_finite_differences():
    rng = np.random.default_rng(13)
    ms = example_maxwell()
    k, f = ms.stiffness, ms.breakaway
    s = np.zeros(k.size)
    checked = 0
    for q in random_walk(rng, 600, 3e-7):
        maxwell_slip_commit(q, k, f, s)
        qt = q + rng.normal(scale=3e-7)
        dq = 1e-12
        kinks = np.concatenate((s + f / k, s - f / k))
        if np.min(np.abs(kinks - qt)) < 10 * dq:
            continue
        v, slope = maxwell_slip_trial(qt, k, f, s)
        vp, _ = maxwell_slip_trial(qt + dq, k, f, s)
        vm, _ = maxwell_slip_trial(qt - dq, k, f, s)
        assert slope == pytest.approx((vp - vm) / (2 * dq), rel=1e-5, abs=1e-3)
        checked += 1
    assert checked > 500


def test_maxwell_slope_is_elastic_sum_after_reversal_and_zero_when_all_slip():
    ms = example_maxwell()
    k, f = ms.stiffness, ms.breakaway
    s = np.zeros(k.size)
    q_big = 10 * np.max(f / k)
    maxwell_slip_commit(q_big, k, f, s)
    v, slope = maxwell_slip_trial(q_big * 1.01, k, f, s)
    assert slope == 0.0 and v == pytest.approx(f.sum())  # all slip: saturated at sum f
    v, slope = maxwell_slip_trial(q_big * 0.9999, k, f, s)
    assert slope == pytest.approx(k.sum())  # just after reversal all are elastic


def test_maxwell_slope_at_exactly_the_breakaway_point_is_the_slipping_sides():
    """Hand-worked, exact in binary: k = (2, 4) V/C, f = (1, 1) V, sliders at rest.

    At q = 0.25 C element 2 sits exactly at its breakaway voltage (4 * 0.25 = 1 V): it
    contributes f = 1 V and, as documented, the slope of the slipping side (0); element 1
    is elastic (0.5 V, slope 2). At q = 0.5 C both are at or past breakaway.
    """
    k, f, s = np.array([2.0, 4.0]), np.array([1.0, 1.0]), np.zeros(2)
    assert maxwell_slip_trial(0.25, k, f, s) == (1.5, 2.0)
    assert maxwell_slip_trial(-0.25, k, f, s) == (-1.5, 2.0)
    assert maxwell_slip_trial(0.5, k, f, s) == (2.0, 0.0)
    assert maxwell_slip_trial(-0.5, k, f, s) == (-2.0, 0.0)
    assert MaxwellSlip(k, f).trial(0.25) == (1.5, 2.0)
    # the slope is the one-sided derivative going on into slip (outward from the elastic range)
    dq = 2.0 ** -20
    assert (maxwell_slip_trial(0.25 + dq, k, f, s)[0] - 1.5) / dq == 2.0


def test_maxwell_equals_stop_and_play_pi():
    rng = np.random.default_rng(14)
    ms = example_maxwell()
    q = random_walk(rng, 3000, 2e-7)
    v = ms.apply(q)
    # stop-type PI: v = sum k_i stop_{f_i/k_i}[q]
    r = ms.slip_thresholds
    v_stop = np.zeros_like(q)
    y = np.zeros(r.size)
    qp = 0.0
    for j, qj in enumerate(q):
        for i in range(r.size):
            y[i] = stop_step(qj, qp, r[i], y[i])
        qp = qj
        v_stop[j] = np.dot(ms.stiffness, y)
    np.testing.assert_allclose(v, v_stop, rtol=0, atol=1e-9 * ms.breakaway.sum())
    # play-type PI with w0 = sum k, weights -k
    pi = MaxwellSlip(ms.stiffness, ms.breakaway).to_prandtl_ishlinskii()
    np.testing.assert_allclose(pi.apply(q), v, rtol=0, atol=1e-9 * ms.breakaway.sum())
    # slider positions are the play outputs
    order = np.argsort(r, kind="stable")
    np.testing.assert_allclose(pi.state, ms.state[order], rtol=0, atol=1e-18)


def test_maxwell_to_pi_carries_the_state_of_unsorted_elements():
    """Elements not in threshold order (f/k = 4e-7, 1e-7, 6e-7, 3e-7 C): after a path has moved the
    sliders, the converted PI model must continue the same operator (same output on the rest of the path)."""
    rng = np.random.default_rng(21)
    k = np.array([1.0e7, 3.0e7, 0.5e7, 2.0e7])
    f = np.array([4.0, 3.0, 3.0, 6.0])
    assert np.any(np.diff(f / k) < 0)
    ms = MaxwellSlip(k, f)
    q = random_walk(rng, 2000, 1e-7)
    ms.apply(q[:1000])
    assert np.any(ms.state != 0.0)
    pi = ms.to_prandtl_ishlinskii()
    np.testing.assert_allclose(pi.apply(q[1000:]), ms.apply(q[1000:]), rtol=0, atol=1e-9 * f.sum())


def test_maxwell_from_pi_equivalent():
    r = np.array([1e-7, 3e-7, 6e-7])  # [C]
    w = np.array([2e7, 1e7, 5e6])  # [V/C]
    ms = MaxwellSlip.from_pi_equivalent(r, w)
    np.testing.assert_allclose(ms.stiffness, w)
    np.testing.assert_allclose(ms.breakaway, w * r)
    np.testing.assert_allclose(ms.slip_thresholds, r, rtol=1e-15)
    q, _ = path_from_turning_points([0.0, 1e-6, -1e-6, 5e-7], 30)
    v = ms.apply(q)
    assert v[30] == pytest.approx(np.sum(w * r))  # saturated at +sum f after a large excursion
    assert v[60] == pytest.approx(-np.sum(w * r))


def test_maxwell_state_reset_and_step():
    ms = example_maxwell()
    q = np.array([1e-6, -2e-7, 4e-7])
    whole = ms.apply(q)
    assert np.any(ms.state != 0)
    ms.reset()
    np.testing.assert_array_equal(ms.state, 0.0)
    np.testing.assert_array_equal([ms.step(x) for x in q], whole)
    st = ms.state
    ms.reset()
    ms.state = st
    np.testing.assert_array_equal(ms.state, st)
    v, dv = ms.trial(0.0)
    assert np.isfinite(v) and dv >= 0


# ---------------------------------------------------------------------------
# Preisach
# ---------------------------------------------------------------------------


def test_preisach_grid_layout():
    alpha, beta = preisach_grid(0.0, 4.0, 4)
    assert alpha.size == beta.size == 10
    assert np.all(alpha >= beta)
    np.testing.assert_allclose(np.unique(alpha), [0.5, 1.5, 2.5, 3.5])
    assert np.sum(alpha == beta) == 4


def test_preisach_weights_integrate_density():
    u_min, u_max, n = -2.0, 6.0, 16
    w = preisach_weights(lambda a, b: np.full_like(a, 3.0), u_min, u_max, n)
    assert w.sum() == pytest.approx(3.0 * (u_max - u_min) ** 2 / 2)
    # linear density: midpoint rule on full cells is exact; diagonal half cells use their centre
    w_lin = preisach_weights(lambda a, b: a - b, u_min, u_max, n)
    d = (u_max - u_min) / n
    exact = (u_max - u_min) ** 3 / 6  # integral of (a - b) over the triangle
    assert w_lin.sum() == pytest.approx(exact - n * d ** 3 / 6, rel=1e-12)


def test_preisach_saturation_outputs():
    p = example_preisach()
    total = p.weights.sum()
    assert p.output() == pytest.approx(-total)
    assert p.apply([10.0])[0] == pytest.approx(total)
    assert p.apply([0.0])[0] == pytest.approx(-total)


def test_preisach_return_point_memory():
    p = example_preisach(20)
    main, _ = path_from_turning_points([0.0, 8.0, 3.0], 10)
    p.apply(main)
    y_start = p.output()
    state_start = p.state
    minor, _ = path_from_turning_points([3.0, 6.3, 4.1, 5.2, 3.0], 9)
    y_minor = p.apply(minor[1:])
    assert np.ptp(y_minor) > 0
    assert y_minor[-1] == y_start  # exact return
    np.testing.assert_array_equal(p.state, state_start)


def test_preisach_wiping_out():
    grid = dict(u_min=0.0, u_max=10.0, n=20)
    history_a, _ = path_from_turning_points([0.0, 9.0, 1.0, 6.0, 3.0, 5.0, 4.0, 7.0], 11)
    history_b, _ = path_from_turning_points([0.0, 9.0, 1.0, 7.0], 11)
    pa = Preisach.from_density(lambda a, b: np.exp(-(a - b) / 4), **grid)
    pb = Preisach.from_density(lambda a, b: np.exp(-(a - b) / 4), **grid)
    pa.apply(history_a)
    pb.apply(history_b)
    # going up to 7 erased the (6,3) and (5,4) minor loops
    np.testing.assert_array_equal(pa.state, pb.state)
    tail, _ = path_from_turning_points([7.0, 2.0, 8.0], 13)
    np.testing.assert_array_equal(pa.apply(tail), pb.apply(tail))
    # a smaller excursion does not erase: stopping at 5.5 keeps the (6, 3) memory
    pc = Preisach.from_density(lambda a, b: np.exp(-(a - b) / 4), **grid)
    pd = Preisach.from_density(lambda a, b: np.exp(-(a - b) / 4), **grid)
    pc.apply(path_from_turning_points([0.0, 9.0, 1.0, 6.0, 3.0, 5.5], 11)[0])
    pd.apply(path_from_turning_points([0.0, 9.0, 1.0, 5.5], 11)[0])
    assert not np.array_equal(pc.state, pd.state)


def test_preisach_demagnetised_state_matches_decaying_input():
    p = example_preisach(10)
    center = 5.0
    amps = np.arange(5.2, 0.0, -0.05)
    u = np.ravel(np.column_stack((center + amps, center - amps)))  # ends on a down half cycle
    p.apply(u)
    q = example_preisach(10)
    q.reset("demagnetised", center=center)
    np.testing.assert_array_equal(p.state, q.state)
    # default centre is the middle of the grid
    r = example_preisach(10)
    r.reset("demagnetised")
    np.testing.assert_array_equal(r.state, q.state)
    r.reset("positive")
    assert np.all(r.state == 1.0)


def test_preisach_relay_switches_at_exactly_its_thresholds():
    """Hand-worked: u >= alpha sets +1 (tested first), u <= beta sets -1, in between the relay holds.

    Relay 0 sits on the diagonal (alpha = beta = 1), relay 1 at (alpha, beta) = (2, 0); start at -1.
    """
    alpha, beta, w = np.array([1.0, 2.0]), np.array([1.0, 0.0]), np.array([1.0, 10.0])
    state = np.array([-1.0, -1.0])
    expected = [(1.0, [1.0, -1.0]), (2.0, [1.0, 1.0]), (1.0, [1.0, 1.0]), (0.5, [-1.0, 1.0]),
                (0.0, [-1.0, -1.0]), (1.0, [1.0, -1.0])]
    for u, relays in expected:
        y = preisach_step(u, alpha, beta, w, state)
        assert state.tolist() == relays
        assert y == float(np.dot(w, relays))


def test_preisach_matches_plain_reference_and_step():
    rng = np.random.default_rng(15)
    p = example_preisach(8)
    u = np.clip(random_walk(rng, 500, 1.0, 5.0), -1.0, 11.0)
    y = p.apply(u)
    relay = -np.ones(p.n_relays)
    ref = []
    for v in u:
        relay = np.where(v >= p.alpha, 1.0, np.where(v <= p.beta, -1.0, relay))
        ref.append(np.dot(p.weights, relay))
    np.testing.assert_allclose(y, ref, rtol=1e-13, atol=1e-12)
    p.reset()
    np.testing.assert_allclose([p.step(v) for v in u], y, rtol=0, atol=0)


def test_preisach_offset_and_state_setter():
    p = Preisach([1.0, 2.0], [0.0, -1.0], [1.0, 2.0], offset=10.0)
    assert p.output() == 7.0
    p.state = [1.0, -1.0]
    assert p.output() == 9.0
    assert p.step(5.0) == 13.0


# ---------------------------------------------------------------------------
# numba kernels against their plain-Python versions
# ---------------------------------------------------------------------------


def test_scalar_kernels_match_py_func():
    rng = np.random.default_rng(16)
    for _ in range(500):
        x, xp, y = rng.normal(size=3) * 3
        r = abs(rng.normal())
        assert play_step(x, r, y) == play_step.py_func(x, r, y)
        assert stop_step(x, xp, r, y) == stop_step.py_func(x, xp, r, y)


def test_pi_kernels_match_py_func():
    rng = np.random.default_rng(17)
    thr = np.sort(np.abs(rng.normal(size=9)))
    w = rng.normal(size=9)
    u = random_walk(rng, 400)
    s1, s2 = np.zeros(9), np.zeros(9)
    for v in u[:50]:
        assert pi_step(v, thr, w, s1) == pytest.approx(pi_step.py_func(v, thr, w, s2), rel=1e-15, abs=1e-15)
    np.testing.assert_array_equal(s1, s2)
    o1, o2 = np.empty(u.size), np.empty(u.size)
    pi_run(u, thr, w, s1, o1)
    pi_run.py_func(u, thr, w, s2, o2)
    np.testing.assert_allclose(o1, o2, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(s1, s2)


def test_maxwell_kernels_match_py_func():
    rng = np.random.default_rng(18)
    k = rng.uniform(1e6, 1e8, 7)
    f = rng.uniform(0.5, 5.0, 7)
    q = random_walk(rng, 400, 1e-7)
    s1, s2 = np.zeros(7), np.zeros(7)
    for x in q[:100]:
        assert maxwell_slip_trial(x, k, f, s1) == pytest.approx(maxwell_slip_trial.py_func(x, k, f, s2))
        assert maxwell_slip_commit(x, k, f, s1) == pytest.approx(maxwell_slip_commit.py_func(x, k, f, s2), abs=1e-12)
        np.testing.assert_allclose(s1, s2, rtol=1e-15, atol=0)
    o1, o2 = np.empty(q.size), np.empty(q.size)
    maxwell_slip_run(q, k, f, s1, o1)
    maxwell_slip_run.py_func(q, k, f, s2, o2)
    np.testing.assert_allclose(o1, o2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s1, s2, rtol=1e-14, atol=0)


def test_preisach_kernels_match_py_func():
    rng = np.random.default_rng(19)
    alpha, beta = preisach_grid(-1.0, 1.0, 9)
    w = rng.uniform(0, 1, alpha.size)
    u = np.clip(random_walk(rng, 300, 0.3), -1.2, 1.2)
    r1, r2 = -np.ones(alpha.size), -np.ones(alpha.size)
    for v in u[:50]:
        assert preisach_step(v, alpha, beta, w, r1) == pytest.approx(
            preisach_step.py_func(v, alpha, beta, w, r2), rel=1e-15)
    np.testing.assert_array_equal(r1, r2)
    o1, o2 = np.empty(u.size), np.empty(u.size)
    preisach_run(u, alpha, beta, w, r1, o1)
    preisach_run.py_func(u, alpha, beta, w, r2, o2)
    np.testing.assert_allclose(o1, o2, rtol=1e-14)
    np.testing.assert_array_equal(r1, r2)


def test_play_columns_kernel_matches_py_func():
    rng = np.random.default_rng(20)
    u = random_walk(rng, 200)
    thr = np.array([0.0, 0.5, 1.5])
    a, b = np.empty((200, 3)), np.empty((200, 3))
    h._play_columns(u, thr, 0.2, a)
    h._play_columns.py_func(u, thr, 0.2, b)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, 1], play_reference(u, 0.5, 0.2))


# ---------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(thresholds=[-0.1, 1.0], weights=[1.0, 1.0]), "thresholds"),
        (dict(thresholds=[1.0, 0.5], weights=[1.0, 1.0]), "thresholds"),
        (dict(thresholds=[0.5, np.nan], weights=[1.0, 1.0]), "thresholds"),
        (dict(thresholds=[0.5, 1.0], weights=[1.0, np.inf]), "weights"),
        (dict(thresholds=[0.5, 1.0], weights=[1.0]), "weights"),
        (dict(thresholds=[[0.5, 1.0]], weights=[1.0, 1.0]), "thresholds"),
        (dict(thresholds=[0.5], weights=[1.0], w0=np.nan), "w0"),
        (dict(thresholds=[0.5], weights=[1.0], offset=np.inf), "offset"),
        (dict(thresholds=[0.5], weights=[1.0], rest_input="a"), "rest_input"),
    ],
)
def test_pi_bad_input(kwargs, field):
    with pytest.raises((PiezoValueError, PiezoTypeError), match=field):
        PrandtlIshlinskii(**kwargs)


def test_pi_bad_runtime_input():
    pi = example_pi()
    with pytest.raises(PiezoValueError, match="u"):
        pi.apply([0.0, np.nan])
    with pytest.raises(PiezoTypeError, match="u"):
        pi.apply(np.zeros((2, 2)))
    with pytest.raises(PiezoValueError, match="u"):
        pi.step(np.inf)
    with pytest.raises(PiezoValueError, match="state"):
        pi.state = [0.0]


@pytest.mark.parametrize(
    "k, f, field",
    [
        ([1e7, 0.0], [1.0, 1.0], "stiffness"),
        ([1e7, -1e7], [1.0, 1.0], "stiffness"),
        ([1e7, 1e7], [1.0, 0.0], "breakaway"),
        ([1e7, 1e7], [1.0], "breakaway"),
        ([1e7, np.nan], [1.0, 1.0], "stiffness"),
        ([], [], "stiffness"),
    ],
)
def test_maxwell_bad_input(k, f, field):
    with pytest.raises((PiezoValueError, PiezoTypeError), match=field):
        MaxwellSlip(k, f)


def test_maxwell_bad_runtime_and_equivalent_input():
    ms = example_maxwell()
    with pytest.raises(PiezoValueError, match="q"):
        ms.apply([0.0, np.inf])
    with pytest.raises(PiezoValueError, match="q"):
        ms.step(np.nan)
    with pytest.raises(PiezoValueError, match="q"):
        ms.trial(np.nan)
    with pytest.raises(PiezoValueError, match="state"):
        ms.state = np.zeros(2)
    with pytest.raises(PiezoValueError, match="thresholds"):
        MaxwellSlip.from_pi_equivalent([0.0, 1e-7], [1e7, 1e7])
    with pytest.raises(PiezoValueError, match="weights"):
        MaxwellSlip.from_pi_equivalent([1e-7, 2e-7], [1e7, -1e7])


def test_preisach_bad_input():
    with pytest.raises(PiezoValueError, match="beta"):
        Preisach([1.0, 2.0], [0.0, 2.5], [1.0, 1.0])
    with pytest.raises(PiezoValueError, match="beta"):
        Preisach([1.0, 2.0], [0.0], [1.0, 1.0])
    with pytest.raises(PiezoValueError, match="weights"):
        Preisach([1.0, 2.0], [0.0, 1.0], [1.0, np.nan])
    with pytest.raises(PiezoValueError, match="offset"):
        Preisach([1.0], [0.0], [1.0], offset=np.nan)
    p = Preisach([1.0, 2.0], [0.0, 1.0], [1.0, 1.0])
    with pytest.raises(PiezoValueError, match="mode"):
        p.reset("virgin")
    with pytest.raises(PiezoValueError, match="center"):
        p.reset("demagnetised", center=np.nan)
    with pytest.raises(PiezoValueError, match="state"):
        p.state = [1.0, 0.0]
    with pytest.raises(PiezoValueError, match="state"):
        p.state = [1.0]
    with pytest.raises(PiezoValueError, match="u"):
        p.step(np.nan)
    with pytest.raises(PiezoValueError, match="u_max"):
        preisach_grid(1.0, 1.0, 4)
    with pytest.raises(PiezoValueError, match="n"):
        preisach_grid(0.0, 1.0, 0)
    with pytest.raises(PiezoTypeError, match="n"):
        preisach_grid(0.0, 1.0, 2.5)
    with pytest.raises(PiezoTypeError, match="density"):
        preisach_weights(3.0, 0.0, 1.0, 4)
    with pytest.raises(PiezoValueError, match="density"):
        preisach_weights(lambda a, b: np.where(a > b, 1.0, np.nan), 0.0, 1.0, 4)


def test_fit_bad_input():
    u = np.linspace(0, 1, 50)
    with pytest.raises(PiezoValueError, match="y"):
        fit_prandtl_ishlinskii(u, u[:-1])
    with pytest.raises(PiezoValueError, match="u"):
        fit_prandtl_ishlinskii(np.ones(50), u)
    with pytest.raises(PiezoValueError, match="u"):
        fit_prandtl_ishlinskii(u[:5], u[:5], n_operators=10)
    with pytest.raises(PiezoValueError, match="n_operators"):
        fit_prandtl_ishlinskii(u, u, n_operators=0)
    with pytest.raises(PiezoValueError, match="thresholds"):
        fit_prandtl_ishlinskii(u, u, thresholds=[0.5, 0.1])
    with pytest.raises(PiezoValueError, match="thresholds"):
        fit_prandtl_ishlinskii(u, u, thresholds=[])
    with pytest.raises(PiezoValueError, match="y"):
        fit_prandtl_ishlinskii(u, np.full(50, np.nan))


# --------------------------------------------------------------------------- virgin curve of C in series with Maxwell slip

def _virgin_bisection(v, c, k, f):
    """Independent reference: bisection of q - c (v - sum clip(k q, -f, f)) = 0 to adjacent floats."""
    lo, hi = min(0.0, c * v), max(0.0, c * v)
    for _ in range(2000):
        q = 0.5 * (lo + hi)
        if q <= lo or q >= hi:
            break
        if q - c * (v - np.clip(k * q, -f, f).sum()) > 0:
            hi = q
        else:
            lo = q
    q = 0.5 * (lo + hi)
    return q, float(np.clip(k * q, -f, f).sum())


@pytest.mark.parametrize("v", [-150.0, -3.0, 0.0, 0.5, 7.0, 40.0, 120.0, 1e4])
def test_virgin_series_solution_matches_bisection_and_the_slip_operator(v):
    rng = np.random.default_rng(5)
    n = 12
    k = rng.uniform(1e4, 1e6, n)
    f = rng.uniform(0.5, 6.0, n)
    c = 3.6e-6
    q, vh = h.maxwell_slip_virgin_series(v, c, k, f)
    qb, vhb = _virgin_bisection(v, c, k, f)
    assert q == pytest.approx(qb, rel=1e-12, abs=1e-30)
    assert vh == pytest.approx(vhb, rel=1e-12, abs=1e-15)
    assert q == pytest.approx(c * (v - vh), rel=1e-12, abs=1e-30)  # the series equation holds
    # the operator itself, ramped from rest to q, ends at the same slip voltage
    s = np.zeros(n)
    out = np.zeros(200)
    h.maxwell_slip_run(np.linspace(0.0, q, 200), k, f, s, out)
    assert out[-1] == pytest.approx(vh, rel=1e-12, abs=1e-15)


def test_virgin_series_limits_all_elastic_all_saturated_and_odd():
    k = np.array([2e5, 5e5, 1e6])
    f = np.array([1.0, 2.0, 3.0])
    c = 1e-6
    # small v: every element elastic, q = c v / (1 + c sum k)
    v = 1e-3
    q, vh = h.maxwell_slip_virgin_series(v, c, k, f)
    assert q == pytest.approx(c * v / (1 + c * k.sum()), rel=1e-14)
    # large v: every element saturated, H = sum f
    q, vh = h.maxwell_slip_virgin_series(1e3, c, k, f)
    assert vh == pytest.approx(f.sum(), rel=1e-14) and q == pytest.approx(c * (1e3 - f.sum()), rel=1e-14)
    qn, vhn = h.maxwell_slip_virgin_series(-1e3, c, k, f)
    assert (qn, vhn) == (-q, -vh)
    assert h.maxwell_slip_virgin_series(5.0, c, np.zeros(0), np.zeros(0)) == (5.0 * c, 0.0)


def test_virgin_series_rejects_bad_capacitance_elements_and_voltage():
    k, f = np.array([1e5, 2e5]), np.array([1.0, 2.0])
    with pytest.raises(PiezoValueError, match="c"):
        h.maxwell_slip_virgin_series(1.0, -1e-6, k, f)
    with pytest.raises(PiezoValueError, match="v"):
        h.maxwell_slip_virgin_series(np.nan, 1e-6, k, f)
    with pytest.raises(PiezoValueError, match=r"k: expected values > 0, got -1.0 at index 1"):
        h.maxwell_slip_virgin_series(1.0, 1e-6, np.array([1e5, -1.0]), f)
    with pytest.raises(PiezoValueError, match=r"f: expected values >= 0"):
        h.maxwell_slip_virgin_series(1.0, 1e-6, k, np.array([1.0, -2.0]))
    with pytest.raises(PiezoValueError, match=r"k, f: expected two 1-D arrays of one length"):
        h.maxwell_slip_virgin_series(1.0, 1e-6, k, f[:1])
