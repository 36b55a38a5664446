"""Tests of the NARX regressors, the extremum detector and the Normaliser."""
import json

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.regressors import (
    EXT_SIZE,
    NarxSpec,
    Normaliser,
    build_regressors,
    extremum_trace,
    extremum_update,
    normaliser_apply,
    online_state,
    regressor_fill,
    regressor_push,
    regressor_push_input,
    regressor_push_output,
    regressor_state_init,
    stack_exog,
    turning_points,
)


# ---------------------------------------------------------------------------
# Independent references
# ---------------------------------------------------------------------------
def ref_extrema(u, y, h):
    """Plain-Python last-extremum detector written from the definition.

    Returns, after each sample j, (u_ex, y_ex, index, count). A running
    maximum (minimum) becomes a turning point when the input goes more than h
    below (above) it; before a direction is known the first sample stands.
    """
    out = []
    ex = (u[0], y[0], 0)
    count = 0
    mode = None          # None, "up", "down"
    peak = (u[0], y[0], 0)
    out.append((*ex, count))
    for j in range(1, len(u)):
        x = u[j]
        if mode is None:
            if x - peak[0] > h:
                mode, peak = "up", (x, y[j], j)
            elif peak[0] - x > h:
                mode, peak = "down", (x, y[j], j)
        elif mode == "up":
            if x >= peak[0]:
                peak = (x, y[j], j)
            elif peak[0] - x > h:
                ex, count = peak, count + 1
                mode, peak = "down", (x, y[j], j)
        else:
            if x <= peak[0]:
                peak = (x, y[j], j)
            elif x - peak[0] > h:
                ex, count = peak, count + 1
                mode, peak = "up", (x, y[j], j)
        out.append((*ex, count))
    return np.array(out)


def ref_rows(spec, u, y, exog=None):
    """Regressor rows by direct indexing of the definition (ch2 eq 2.9)."""
    exog = exog or {}
    e = max(spec.delay, 1)
    trace = ref_extrema(u, y, spec.extremum_threshold) if spec.uses_extrema else None
    rows = []
    for k in range(spec.first_index, len(u)):
        row = [u[k - spec.delay - i] for i in range(spec.input_lags + 1)]
        row += [y[k - i] for i in range(1, spec.output_lags + 1)]
        if spec.use_u_ext:
            row.append(trace[k - e, 0])
        if spec.use_y_ext:
            row.append(trace[k - e, 1])
        for name, n, d in spec.exog:
            row += [exog[name][k - d - i] for i in range(n + 1)]
        rows.append(row)
    return np.array(rows)


def noisy_triangle(n_periods, period, amp, noise, seed):
    rng = np.random.default_rng(seed)
    k = np.arange(n_periods * period + 1)
    phase = (k % period) / period
    tri = amp * np.where(phase < 0.5, -1 + 4 * phase, 3 - 4 * phase)
    return tri, tri + rng.uniform(-noise, noise, k.size)


# ---------------------------------------------------------------------------
# Specification
# ---------------------------------------------------------------------------
def test_thesis_eq17_spec_names_and_first_index():
    # ch4.2 eq 17: u(t-1..3 ms), y(t-1..3 ms), u_ex, y_ex at Ts = td = 1 ms
    spec = NarxSpec(input_lags=2, output_lags=3, delay=1, use_u_ext=True, use_y_ext=True)
    assert spec.feature_names() == ["u[k-1]", "u[k-2]", "u[k-3]", "y[k-1]", "y[k-2]", "y[k-3]",
                                    "u_ex", "y_ex"]
    assert spec.n_features == 8
    assert spec.first_index == 3


def test_names_with_zero_delay_and_exog():
    spec = NarxSpec(input_lags=1, output_lags=0, delay=0, exog=(("vs", 1), ("q", 0, 2)))
    assert spec.feature_names() == ["u[k]", "u[k-1]", "vs[k]", "vs[k-1]", "q[k-2]"]
    assert spec.exog == (("vs", 1, 0), ("q", 0, 2))
    assert spec.first_index == 2


def test_first_index_counts_extremum_lag():
    # with d = 0 the detector lags one sample, so one history sample is needed
    assert NarxSpec(input_lags=0, output_lags=0, delay=0).first_index == 0
    assert NarxSpec(input_lags=0, output_lags=0, delay=0, use_u_ext=True).first_index == 1


def test_to_arrays_header():
    spec = NarxSpec(input_lags=2, output_lags=3, delay=1, use_u_ext=True, exog=(("vs", 1),))
    ispec, fspec = spec.to_arrays()
    assert ispec.dtype == np.int64 and fspec.dtype == np.float64
    n_u, r_y, d, ue, ye, nex, nf, e, lu, ly, off_ext, off_u, off_y, off_phi, size = ispec[:15]
    assert (n_u, r_y, d, ue, ye, nex, nf, e) == (3, 3, 1, 1, 0, 1, 9, 1)
    assert (lu, ly) == (4, 3)
    assert off_ext == 1 and off_u == 1 + EXT_SIZE and off_y == off_u + lu
    n_terms, dx, lx, offx = ispec[15:19]
    assert (n_terms, dx, lx, offx) == (2, 1, 3, off_y + ly)
    assert off_phi == offx + lx and size == off_phi + nf


def test_spec_dict_round_trip_through_json():
    spec = NarxSpec(input_lags=1, output_lags=2, delay=2, use_y_ext=True, exog=(("vs", 2),),
                    extremum_threshold=0.3)
    again = NarxSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec


@pytest.mark.parametrize("kwargs, field", [
    ({"input_lags": -1}, "input_lags"),
    ({"output_lags": 1.5}, "output_lags"),
    ({"delay": -2}, "delay"),
    ({"use_u_ext": 1}, "use_u_ext"),
    ({"extremum_threshold": -0.1}, "extremum_threshold"),
    ({"extremum_threshold": float("nan")}, "extremum_threshold"),
    ({"exog": (("u", 1),)}, "exog[0].name"),
    ({"exog": (("vs", 1), ("vs", 0))}, "exog[1].name"),
    ({"exog": (("2bad", 1),)}, "exog[0].name"),
    ({"exog": (("vs", -1),)}, "exog[0].n_lags"),
    ({"exog": (("vs",),)}, "exog[0]"),
    ({"exog": "vs"}, "exog"),
])
def test_bad_spec(kwargs, field):
    with pytest.raises((PiezoValueError, PiezoTypeError), match=field.replace("[", r"\[").replace("]", r"\]")):
        NarxSpec(**kwargs)


def test_spec_from_dict_errors():
    d = NarxSpec().to_dict()
    with pytest.raises(PiezoValueError, match="schema"):
        NarxSpec.from_dict({**d, "schema": 99})
    with pytest.raises(PiezoValueError, match="feature_names"):
        NarxSpec.from_dict({**d, "feature_names": ["u[k-1]"]})
    bad = dict(d)
    del bad["delay"]
    with pytest.raises(PiezoValueError, match="delay"):
        NarxSpec.from_dict(bad)
    with pytest.raises(PiezoTypeError):
        NarxSpec.from_dict([1, 2])


# ---------------------------------------------------------------------------
# Regressor matrix
# ---------------------------------------------------------------------------
SPECS = [
    NarxSpec(input_lags=2, output_lags=3, delay=1),
    NarxSpec(input_lags=0, output_lags=1, delay=0),
    NarxSpec(input_lags=1, output_lags=0, delay=3, use_u_ext=True),
    NarxSpec(input_lags=2, output_lags=3, delay=1, use_u_ext=True, use_y_ext=True),
    NarxSpec(input_lags=1, output_lags=2, delay=0, use_u_ext=True, use_y_ext=True, extremum_threshold=0.4),
    NarxSpec(input_lags=1, output_lags=1, delay=2, use_y_ext=True, exog=(("vs", 2), ("q", 0, 0))),
]


@pytest.mark.parametrize("spec", SPECS)
def test_build_regressors_matches_direct_indexing(spec):
    rng = np.random.default_rng(3)
    n = 300
    u = np.cumsum(rng.normal(size=n))
    y = np.cumsum(rng.normal(size=n))
    exog = {name: rng.normal(size=n) for name in spec.exog_names} or None
    X, target, first = build_regressors(spec, u, y, exog)
    assert first == spec.first_index
    assert X.shape == (n - first, spec.n_features)
    np.testing.assert_array_equal(target, y[first:])
    np.testing.assert_array_equal(X, ref_rows(spec, u, y, exog))


@pytest.mark.parametrize("spec", SPECS)
def test_online_regressor_equals_one_step_rows(spec):
    """The free-run kernels fed the true outputs give the one-step rows, from any history length."""
    rng = np.random.default_rng(4)
    n = 200
    u = np.cumsum(rng.normal(size=n))
    y = np.cumsum(rng.normal(size=n))
    exog = {name: rng.normal(size=n) for name in spec.exog_names} or None
    ex = stack_exog(spec, exog, n)
    X, _, first = build_regressors(spec, u, y, exog)
    ispec, fspec = spec.to_arrays()
    for m in (first, first + 17):
        state = regressor_state_init(ispec, fspec, u[:m], y[:m], ex[:m])
        rows = []
        phi = np.empty(spec.n_features)
        for k in range(m, n):
            regressor_push_input(state, ispec, fspec, u[k], ex[k])
            regressor_fill(state, ispec, fspec, phi)
            rows.append(phi.copy())
            regressor_push_output(state, ispec, fspec, y[k])
        np.testing.assert_array_equal(np.array(rows), X[m - first:])


def test_online_state_wrapper_equals_kernel_and_push():
    spec = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True, exog=(("vs", 1),))
    rng = np.random.default_rng(5)
    u, y, vs = rng.normal(size=(3, 10))
    ispec, fspec = spec.to_arrays()
    a = online_state(spec, u, y, {"vs": vs})
    b = np.zeros(ispec[14])
    for k in range(10):
        regressor_push(b, ispec, fspec, u[k], y[k], np.array([vs[k]]))
    np.testing.assert_array_equal(a, b)
    assert a[0] == 10.0


def test_kernels_match_python_functions():
    spec = NarxSpec(input_lags=2, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.2)
    rng = np.random.default_rng(6)
    u, y = np.cumsum(rng.normal(size=(2, 50)), axis=1)
    ispec, fspec = spec.to_arrays()
    ex = np.zeros((50, 0))
    a = regressor_state_init(ispec, fspec, u, y, ex)
    b = np.zeros(ispec[14])
    for k in range(50):
        regressor_push_input.py_func(b, ispec, fspec, u[k], ex[k])
        regressor_push_output.py_func(b, ispec, fspec, y[k])
    np.testing.assert_array_equal(a, b)


def test_exact_linear_narx_one_step_equals_free_run():
    """A model fed its own exact outputs sees exactly the one-step regressors."""
    spec = NarxSpec(input_lags=1, output_lags=2, delay=1, use_u_ext=True, use_y_ext=True, extremum_threshold=0.1)
    theta = np.array([0.3, -0.1, 0.5, -0.2, 0.05, 0.1])
    rng = np.random.default_rng(7)
    n = 400
    u = np.sin(np.arange(n) * 0.07) * 5 + rng.normal(0, 0.02, n)
    # the system itself, simulated with the reference regressors
    y = np.zeros(n)
    y[:spec.first_index] = rng.normal(size=spec.first_index)
    for k in range(spec.first_index, n):
        y[k] = ref_rows(spec, u[:k + 1], y[:k + 1])[-1] @ theta
    ispec, fspec = spec.to_arrays()
    state = online_state(spec, u[:spec.first_index], y[:spec.first_index])
    phi = np.empty(spec.n_features)
    sim = np.empty(n - spec.first_index)
    for i, k in enumerate(range(spec.first_index, n)):
        regressor_push_input(state, ispec, fspec, u[k], np.zeros(0))
        regressor_fill(state, ispec, fspec, phi)
        sim[i] = phi @ theta
        regressor_push_output(state, ispec, fspec, sim[i])
    X, target, _ = build_regressors(spec, u, y)
    np.testing.assert_allclose(sim, target, rtol=0, atol=1e-12)
    np.testing.assert_allclose(X @ theta, target, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------
# Extremum detector
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("h", [0.0, 0.3, 1.5])
def test_extremum_detector_matches_reference(h):
    rng = np.random.default_rng(8)
    u = np.cumsum(rng.normal(size=500))
    u[100:110] = u[99]              # a plateau
    y = rng.normal(size=500)
    tr = extremum_trace(u, y, h)
    ref = ref_extrema(u, y, h)
    np.testing.assert_array_equal(tr.u_ex, ref[:, 0])
    np.testing.assert_array_equal(tr.y_ex, ref[:, 1])
    np.testing.assert_array_equal(tr.index, ref[:, 2].astype(int))
    np.testing.assert_array_equal(tr.count, ref[:, 3].astype(int))


def test_extremum_update_py_func_agrees():
    rng = np.random.default_rng(9)
    u, y = rng.normal(size=(2, 200))
    a, b = np.zeros(EXT_SIZE), np.zeros(EXT_SIZE)
    for k in range(200):
        extremum_update(a, u[k], y[k], 0.5)
        extremum_update.py_func(b, u[k], y[k], 0.5)
        np.testing.assert_array_equal(a, b)


def test_noisy_triangles_with_threshold():
    # slope 0.08 per sample, noise +/-0.1: the noise reverses the input often
    amp, period, noise = 20.0, 1000, 0.1
    slope = 4 * amp / period
    _, u = noisy_triangle(6, period, amp, noise, seed=10)
    y = 0.25 * u + 3.0              # the output "at that instant" is tracked too
    tr = extremum_trace(u, y, threshold=5 * noise)
    # the record starts at a minimum (k = 0) and has apexes every half period; the
    # final minimum at k = 6000 ends the record unconfirmed, so 11 are confirmed
    apexes = (period // 2) * np.arange(1, 12)
    idx = turning_points(u, threshold=5 * noise)
    assert idx.size == 11
    assert np.all(np.abs(idx - apexes) <= np.ceil(2 * noise / slope) + 1)
    values = u[idx]
    assert np.all(np.abs(np.abs(values) - amp) <= noise)
    assert np.all(np.sign(values) == np.where(np.arange(11) % 2 == 0, 1, -1))
    # u_ex and y_ex take the values at the turning instants
    changed = np.flatnonzero(np.diff(tr.count, prepend=0) > 0)
    np.testing.assert_array_equal(tr.u_ex[changed], values)
    np.testing.assert_array_equal(tr.y_ex[changed], y[idx])
    # each is confirmed once the input has come back by more than the threshold
    assert np.all(values * (values - u[changed]) > 5 * noise * np.abs(values))


def test_noisy_triangles_without_threshold_give_false_extrema():
    _, u = noisy_triangle(6, 1000, 20.0, 0.1, seed=10)
    assert turning_points(u, threshold=0.0).size > 100


def test_clean_triangle_exact_extrema():
    clean, _ = noisy_triangle(3, 40, 2.0, 0.0, seed=0)
    idx = turning_points(clean)
    np.testing.assert_array_equal(idx, [20, 40, 60, 80, 100])
    np.testing.assert_array_equal(clean[idx], [2, -2, 2, -2, 2])


def test_first_sample_is_initial_extremum():
    u = np.array([1.0, 1.1, 1.05, 2.0, 3.0])
    tr = extremum_trace(u, 10 * u, threshold=0.2)
    np.testing.assert_array_equal(tr.u_ex, [1.0] * 5)
    np.testing.assert_array_equal(tr.y_ex, [10.0] * 5)
    np.testing.assert_array_equal(tr.count, [0] * 5)


def test_equal_extreme_values_keep_the_latest_instant():
    # documented: "Among equal extreme values the latest instant is kept" (a flat top, a flat bottom)
    u = np.array([0.0, 1.0, 2.0, 2.0, 1.0, 0.0, 0.0, 1.0])
    y = 10.0 * np.arange(u.size)
    np.testing.assert_array_equal(turning_points(u), [3, 6])
    tr = extremum_trace(u, y)
    np.testing.assert_array_equal(tr.index, [0, 0, 0, 0, 3, 3, 3, 6])
    np.testing.assert_array_equal(tr.y_ex, [0.0, 0.0, 0.0, 0.0, 30.0, 30.0, 30.0, 60.0])
    # mirror image: the flat bottom first
    np.testing.assert_array_equal(turning_points(-u), [3, 6])


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_moving_back_by_exactly_the_threshold_confirms_nothing(sign):
    # documented: a turning point needs the input to move back by MORE than the threshold.
    # All values are exact in binary, so the equality case is exact.
    h = 0.5
    u = sign * np.array([2.0, 1.0, 0.0, 0.5, 0.75])   # back by exactly h at j = 3, by 0.75 at j = 4
    tr = extremum_trace(u, threshold=h)
    np.testing.assert_array_equal(tr.count, [0, 0, 0, 0, 1])
    np.testing.assert_array_equal(tr.index, [0, 0, 0, 0, 2])
    # before a direction is known: a move of exactly h from the first sample sets none, so
    # 0.5 is no running extremum and coming back from it confirms nothing
    v = sign * np.array([0.0, 0.5, -0.25, -0.75])
    tr = extremum_trace(v, threshold=h)
    np.testing.assert_array_equal(tr.count, [0, 0, 0, 0])
    np.testing.assert_array_equal(tr.u_ex, [0.0] * 4)


# ---------------------------------------------------------------------------
# Bad inputs
# ---------------------------------------------------------------------------
def test_too_few_samples_names_counts():
    spec = NarxSpec(input_lags=2, output_lags=3, delay=1)
    with pytest.raises(PiezoValueError, match=r"at least 4 samples.*got 3"):
        build_regressors(spec, np.zeros(3), np.zeros(3))


def test_mismatched_lengths():
    spec = NarxSpec()
    with pytest.raises(PiezoValueError, match=r"y: expected 10 samples .*got 9"):
        build_regressors(spec, np.zeros(10), np.zeros(9))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_named_with_index(bad):
    spec = NarxSpec()
    u = np.zeros(20)
    y = np.zeros(20)
    y[7] = bad
    with pytest.raises(PiezoValueError, match=r"y: .*index 7"):
        build_regressors(spec, u, y)
    u[3] = bad
    with pytest.raises(PiezoValueError, match=r"u: .*index 3"):
        build_regressors(spec, u, np.zeros(20))


def test_exog_errors():
    spec = NarxSpec(exog=(("vs", 1),))
    u = np.zeros(20)
    with pytest.raises(PiezoTypeError, match="exog"):
        build_regressors(spec, u, u)
    with pytest.raises(PiezoValueError, match="exog"):
        build_regressors(spec, u, u, {"vs": u, "other": u})
    with pytest.raises(PiezoValueError, match=r"exog\['vs'\]: expected 20 samples"):
        build_regressors(spec, u, u, {"vs": np.zeros(19)})
    bad = np.zeros(20)
    bad[5] = np.nan
    with pytest.raises(PiezoValueError, match=r"exog\['vs'\].*index 5"):
        build_regressors(spec, u, u, {"vs": bad})
    with pytest.raises(PiezoValueError, match="no exogenous"):
        build_regressors(NarxSpec(), u, u, {"vs": u})


def test_other_bad_inputs():
    with pytest.raises(PiezoTypeError, match="spec"):
        build_regressors("not a spec", np.zeros(10), np.zeros(10))
    with pytest.raises(PiezoTypeError, match="u"):
        build_regressors(NarxSpec(), np.zeros((10, 2)), np.zeros(10))
    with pytest.raises(PiezoValueError, match=r"u_hist: expected at least 3"):
        online_state(NarxSpec(input_lags=2, output_lags=3), np.zeros(2), np.zeros(2))
    with pytest.raises(PiezoValueError, match="y_hist"):
        online_state(NarxSpec(), np.zeros(5), np.zeros(4))
    with pytest.raises(PiezoValueError, match="threshold"):
        extremum_trace(np.zeros(5), threshold=-1.0)
    with pytest.raises(PiezoValueError, match="y: expected 5"):
        extremum_trace(np.zeros(5), np.zeros(4))


# ---------------------------------------------------------------------------
# Normaliser
# ---------------------------------------------------------------------------
def test_minmax_maps_to_unit_interval():
    rng = np.random.default_rng(11)
    X = rng.normal(size=(100, 3)) * [1, 10, 100] + [0, 5, -50]
    Xn = Normaliser("minmax").fit(X).transform(X)
    np.testing.assert_allclose(Xn.min(axis=0), -1, atol=1e-14)
    np.testing.assert_allclose(Xn.max(axis=0), 1, atol=1e-14)


def test_zscore_and_inverse():
    rng = np.random.default_rng(12)
    X = rng.normal(size=(200, 2)) * [3, 0.1] + [1, 2]
    nm = Normaliser("zscore").fit(X)
    Xn = nm.transform(X)
    np.testing.assert_allclose(Xn.mean(axis=0), 0, atol=1e-12)
    np.testing.assert_allclose(Xn.std(axis=0), 1, atol=1e-12)
    np.testing.assert_allclose(nm.inverse_transform(Xn), X, rtol=1e-13)


def test_constant_feature_and_1d():
    nm = Normaliser().fit(np.array([[2.0, 1.0], [2.0, 3.0]]))
    np.testing.assert_array_equal(nm.transform(np.array([[2.0, 1.0]])), [[0.0, -1.0]])
    y = np.array([1.0, 2.0, 3.0])
    ny = Normaliser().fit(y)
    np.testing.assert_allclose(ny.transform(y), [-1, 0, 1])
    assert ny.transform(y).shape == (3,)


def test_normaliser_flat_kernel_and_dict():
    rng = np.random.default_rng(13)
    X = rng.normal(size=(50, 4))
    nm = Normaliser().fit(X)
    row = X[7].copy()
    normaliser_apply(nm.to_array(), row)
    np.testing.assert_allclose(row, nm.transform(X)[7], rtol=1e-15)
    again = Normaliser.from_dict(json.loads(json.dumps(nm.to_dict())))
    np.testing.assert_array_equal(again.transform(X), nm.transform(X))


def test_normaliser_errors():
    with pytest.raises(PiezoValueError, match="method"):
        Normaliser("robust")
    with pytest.raises(PiezoValueError, match="not fitted"):
        Normaliser().transform(np.zeros((2, 2)))
    nm = Normaliser().fit(np.zeros((3, 2)))
    with pytest.raises(PiezoValueError, match="expected 2 features"):
        nm.transform(np.zeros((3, 3)))
    with pytest.raises(PiezoValueError, match=r"row 1, column 0"):
        Normaliser().fit(np.array([[0.0], [np.nan]]))
    with pytest.raises(PiezoValueError, match="scale"):
        Normaliser.from_dict({"method": "minmax", "scale": [0.0], "offset": [1.0]})
    with pytest.raises(PiezoValueError, match="missing"):
        Normaliser.from_dict({"method": "minmax"})
