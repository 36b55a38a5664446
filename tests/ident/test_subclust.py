"""Tests of subtractive clustering (MATLAB subclust semantics, ch4.2 eqs 10-13)."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.subclust import potentials, subclust

E = math.exp


def ref_subclust(X, radii, bounds=None, squash=1.25, accept=0.5, reject=0.15):
    """Plain-Python transcription of the algorithm as described in Chiu (1994)."""
    X = np.asarray(X, float)
    n, m = X.shape
    r = np.broadcast_to(np.asarray(radii, float), (m,))
    lo, hi = (X.min(0), X.max(0)) if bounds is None else (np.asarray(bounds[0], float), np.asarray(bounds[1], float))
    Z = [[min(max((X[i, k] - lo[k]) / (hi[k] - lo[k]), 0.0), 1.0) for k in range(m)] for i in range(n)]

    def dist2(a, b, rad):
        return sum(((a[k] - b[k]) / rad[k]) ** 2 for k in range(m))

    P = [sum(E(-4 * dist2(Z[i], Z[j], r)) for j in range(n)) for i in range(n)]
    rb = [squash * v for v in r]
    ref = max(P)
    centres = []
    while True:
        best = max(P)
        if best <= 0:
            break
        i = P.index(best)
        ratio = best / ref
        if ratio > accept or (ratio > reject and (not centres or
                                                  ratio + math.sqrt(min(dist2(Z[i], c, r) for c in centres)) >= 1)):
            c = list(Z[i])
            centres.append(c)
            P = [max(P[j] - best * E(-4 * dist2(c, Z[j], rb)), 0.0) for j in range(n)]
        elif ratio > reject:
            P[i] = 0.0
        else:
            break
    C = np.array(centres) * (hi - lo) + lo
    return C, r * (hi - lo) / math.sqrt(8)


# ---------------------------------------------------------------------------
# Hand-worked cases (1-D, unit box given by x_bounds = [0, 1], r_a = 0.5, r_b = 0.625)
# Group A: na points at 0; group B: nb points at b.
#   P_A = na + nb exp(-16 b^2),  P_B = nb + na exp(-16 b^2)
#   after the first centre (A): P_B' = P_B - P_A exp(-10.24 b^2),  ratio = P_B' / P_A
#   distance test: ratio + 2 b >= 1
# ---------------------------------------------------------------------------
BOX = [[0.0], [1.0]]


def two_groups(na, nb, b):
    return np.array([0.0] * na + [b] * nb)[:, None]


def hand_ratio(na, nb, b):
    pa = na + nb * E(-16 * b * b)
    pb = nb + na * E(-16 * b * b)
    return (pb - pa * E(-10.24 * b * b)) / pa


def test_potentials_closed_form():
    X = two_groups(4, 2, 0.4)
    P = potentials(X, 0.5, BOX)
    np.testing.assert_allclose(P[:4], 4 + 2 * E(-16 * 0.16), rtol=1e-14)
    np.testing.assert_allclose(P[4:], 2 + 4 * E(-16 * 0.16), rtol=1e-14)


def test_distance_test_accepts_far_grey_zone_point():
    r = hand_ratio(4, 2, 0.4)
    assert 0.15 < r < 0.5 and r + 0.8 >= 1          # grey zone, far enough: accept
    C, s = subclust(two_groups(4, 2, 0.4), 0.5, BOX)
    np.testing.assert_allclose(C, [[0.0], [0.4]], atol=1e-15)
    np.testing.assert_allclose(s, [0.5 / math.sqrt(8)])


def test_distance_test_rejects_near_grey_zone_point():
    r = hand_ratio(4, 2, 0.25)
    assert 0.15 < r < 0.5 and r + 0.5 < 1           # grey zone, too close: reject
    C, _ = subclust(two_groups(4, 2, 0.25), 0.5, BOX)
    np.testing.assert_allclose(C, [[0.0]])


def test_ratio_above_accept_is_accepted_without_distance_test():
    r = hand_ratio(5, 4, 0.2)
    assert 0.25 < r < 0.3 and r + 0.4 < 1          # the distance test alone would reject it
    C, _ = subclust(two_groups(5, 4, 0.2), 0.5, BOX, accept=0.25, reject=0.1)
    np.testing.assert_allclose(C, [[0.0], [0.2]], atol=1e-15)
    C, _ = subclust(two_groups(5, 4, 0.2), 0.5, BOX, accept=0.3, reject=0.1)
    np.testing.assert_allclose(C, [[0.0]])


def test_ratio_below_reject_stops():
    r = hand_ratio(10, 1, 0.9)
    assert r < 0.15
    C, _ = subclust(two_groups(10, 1, 0.9), 0.5, BOX)
    np.testing.assert_allclose(C, [[0.0]])
    # a lower reject ratio lets the distance test accept it
    C, _ = subclust(two_groups(10, 1, 0.9), 0.5, BOX, reject=0.05)
    np.testing.assert_allclose(C, [[0.0], [0.9]], atol=1e-15)


def test_accept_boundary_moves_with_accept_ratio():
    # same data: with accept below the ratio the point is accepted by the ratio test,
    # with reject above the ratio it ends the search
    r = hand_ratio(4, 2, 0.25)
    assert len(subclust(two_groups(4, 2, 0.25), 0.5, BOX, accept=r - 0.01, reject=0.1)[0]) == 2
    assert len(subclust(two_groups(4, 2, 0.25), 0.5, BOX, accept=0.9, reject=r + 0.01)[0]) == 1


def test_ratio_equal_to_reject_ends_the_search():
    # "the end of the search if P / P1 <= reject": the boundary itself stops.
    # Three points at 0 and one at 1, r_a = 0.05 (r_b = 0.0625): 4 (1 / 0.05)^2 = 1600 and
    # 4 (1 / 0.0625)^2 = 1024 are both beyond float64 underflow of exp, so the groups do not
    # interact at all: P_A = 3, P_B = 1, and the first centre (A) zeroes P_A exactly. The
    # next candidate has P / P1 = 1 / 3 exactly and is far (distance test 1/3 + 20 >= 1).
    X = np.array([[0.0], [0.0], [0.0], [1.0]])
    np.testing.assert_array_equal(potentials(X, 0.05), [3.0, 3.0, 3.0, 1.0])
    C, _ = subclust(X, 0.05, reject=1.0 / 3.0)
    np.testing.assert_array_equal(C, [[0.0]])
    # just below the boundary the grey zone applies and the far point is a centre
    C, _ = subclust(X, 0.05, reject=np.nextafter(1.0 / 3.0, 0.0))
    np.testing.assert_array_equal(C, [[0.0], [1.0]])


def test_centres_in_data_units_and_sigma_from_range():
    X = two_groups(4, 2, 0.4) * 10 - 3               # data on [-3, 1]
    C, s = subclust(X, 0.5)
    np.testing.assert_allclose(C, [[-3.0], [1.0]], atol=1e-14)
    np.testing.assert_allclose(s, [0.5 * 4 / math.sqrt(8)])


# ---------------------------------------------------------------------------
# Radii, bounds, reference cross-checks
# ---------------------------------------------------------------------------
def test_radius_vector_equals_scalar_and_matters_per_dimension():
    rng = np.random.default_rng(1)
    a = rng.normal([0, 0], 0.02, (30, 2))
    b = rng.normal([1, 0], 0.02, (30, 2))
    X = np.vstack((a, b, [[0.5, 1.0]]))
    C1, s1 = subclust(X, 0.3)
    C2, s2 = subclust(X, [0.3, 0.3])
    np.testing.assert_array_equal(C1, C2)
    np.testing.assert_array_equal(s1, s2)
    # a wide radius along dimension 0 merges the two groups into one cluster's reach
    C_wide, s_wide = subclust(X[:60], [3.0, 0.3], x_bounds=[[0, -1], [1, 1]])
    C_narrow, _ = subclust(X[:60], [0.3, 0.3], x_bounds=[[0, -1], [1, 1]])
    assert len(C_wide) == 1 and len(C_narrow) == 2
    np.testing.assert_allclose(s_wide, [3.0 / math.sqrt(8), 0.3 * 2 / math.sqrt(8)])


def test_bounds_default_equals_data_range_and_scale_clusters():
    rng = np.random.default_rng(2)
    X = rng.uniform(0, 1, (80, 2))
    lo, hi = X.min(0), X.max(0)
    C1, s1 = subclust(X, 0.4)
    C2, s2 = subclust(X, 0.4, x_bounds=[lo, hi])
    np.testing.assert_allclose(C1, C2, atol=1e-14)
    np.testing.assert_allclose(s1, s2)
    # a box ten times wider shrinks the data in normalised units: fewer clusters
    C3, s3 = subclust(X, 0.4, x_bounds=[[0, 0], [10, 10]])
    assert len(C3) < len(C1)
    np.testing.assert_allclose(s3, [0.4 * 10 / math.sqrt(8)] * 2)


def test_points_outside_bounds_are_clipped():
    X = np.array([[-1.0], [-1.0], [-1.0], [0.5]])
    C, _ = subclust(X, 0.5, x_bounds=BOX)
    assert C[0, 0] == 0.0                            # the group at -1 sits on the box edge


@pytest.mark.parametrize("params", [
    dict(radii=0.5), dict(radii=0.3, squash=1.0), dict(radii=[0.2, 0.6, 0.4], accept=0.8, reject=0.3),
    dict(radii=0.25, accept=0.3, reject=0.05),
])
def test_matches_reference_transcription(params):
    rng = np.random.default_rng(3)
    X = np.vstack([rng.normal(c, 0.1, (25, 3)) for c in ([0, 0, 0], [1, 0.5, 0], [0.3, 1, 1])])
    kw = dict(params)
    radii = kw.pop("radii")
    C, s = subclust(X, radii, **kw)
    Cr, sr = ref_subclust(X, radii, **kw)
    np.testing.assert_allclose(C, Cr, atol=1e-12)
    np.testing.assert_allclose(s, sr)


def test_potentials_match_broadcast_reference():
    rng = np.random.default_rng(4)
    X = rng.normal(size=(400, 3))
    r = np.array([0.3, 0.5, 0.7])
    Z = (X - X.min(0)) / (X.max(0) - X.min(0)) / r
    d2 = ((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1)
    np.testing.assert_allclose(potentials(X, r), np.exp(-4 * d2).sum(1), rtol=1e-12)


def test_twenty_thousand_points():
    rng = np.random.default_rng(5)
    centres = np.array([[0, 0], [3, 0], [0, 3], [3, 3]])
    X = np.vstack([rng.normal(c, 0.2, (5000, 2)) for c in centres])
    C, s = subclust(X, 0.3)
    # each true group gets a centre within a few widths of it
    for c in centres:
        assert np.min(np.linalg.norm(C - c, axis=1)) < 0.3


def test_constant_dimension_gives_finite_sigma():
    X = np.column_stack((np.linspace(0, 1, 20), np.full(20, 5.0)))
    C, s = subclust(X, 0.5)
    assert np.all(np.isfinite(C)) and np.all(s > 0)
    np.testing.assert_allclose(C[:, 1], 5.0)


# ---------------------------------------------------------------------------
# Bad inputs
# ---------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, err, match", [
    (dict(radii=0.0), PiezoValueError, "radii"),
    (dict(radii=[0.5, 0.5, 0.5]), PiezoValueError, "radii"),
    (dict(radii=np.nan), PiezoValueError, "radii"),
    (dict(radii=0.5, squash=0.0), PiezoValueError, "squash"),
    (dict(radii=0.5, accept=1.5), PiezoValueError, "accept"),
    (dict(radii=0.5, accept=0.3, reject=0.4), PiezoValueError, "reject"),
    (dict(radii=0.5, reject=-0.1), PiezoValueError, "reject"),
    (dict(radii=0.5, x_bounds=[[0, 0]]), PiezoValueError, "x_bounds"),
    (dict(radii=0.5, x_bounds=[[0, 1], [1, 1]]), PiezoValueError, r"x_bounds.*dimension 1"),
    (dict(radii=0.5, x_bounds=[[0, np.inf], [1, 2]]), PiezoValueError, "x_bounds"),
])
def test_bad_parameters(kwargs, err, match):
    X = np.random.default_rng(0).normal(size=(10, 2))
    with pytest.raises(err, match=match):
        subclust(X, **kwargs)


def test_bad_data():
    X = np.zeros((5, 2))
    X[3, 1] = np.nan
    with pytest.raises(PiezoValueError, match=r"row 3, column 1"):
        subclust(X, 0.5)
    with pytest.raises(PiezoTypeError, match="data"):
        subclust(np.zeros((2, 2, 2)), 0.5)
    with pytest.raises(PiezoValueError, match="data"):
        subclust(np.zeros((0, 2)), 0.5)


def test_potentials_in_blocks_equal_one_pass_and_report_each_block(monkeypatch, capsys):
    from piezohybrid.ident import subclust as sc
    from piezohybrid.ident.fitprogress import fit_progress
    rng = np.random.default_rng(6)
    X = rng.normal(size=(401, 3))
    r = np.array([0.3, 0.5, 0.7])
    Z = (X - X.min(0)) / (X.max(0) - X.min(0)) / r
    d2 = ((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1)
    reference = np.exp(-4 * d2).sum(1)
    whole = potentials(X, r)
    assert capsys.readouterr().err == ""  # a library call is silent
    monkeypatch.setattr(sc, "PAIRS_PER_STEP", sc._TILE * 401 * 3)  # one row tile a step: 4 steps, the last of 17 rows
    monkeypatch.setattr(sc, "_MEMO", sc.collections.OrderedDict())  # computed again, not remembered
    with fit_progress("lines"):
        blocks = potentials(X, r)
    np.testing.assert_array_equal(blocks, whole)
    np.testing.assert_allclose(blocks, reference, rtol=1e-12)
    lines = capsys.readouterr().err.splitlines()
    B = sc._TILE
    assert [x.split(" (")[0] for x in lines] == [
        f"subtractive clustering: [{i + 1}/4] potentials of points {B * i}..{min(400, B * i + B - 1)} of 401"
        for i in range(4)]
    monkeypatch.setattr(sc, "_MEMO", sc.collections.OrderedDict())
    with fit_progress("quiet"):
        potentials(X, r)
    assert capsys.readouterr().err == ""


def test_equal_points_get_equal_potentials_and_tiles_match_the_direct_sum():
    """Each pair's term is computed once and serves both points (tiled sums): points that are equal get
    exactly equal potentials wherever they sit among the tiles, and every potential is the direct double sum."""
    from piezohybrid.ident import subclust as sc
    rng = np.random.default_rng(8)
    n = 3 * sc._TILE + 17  # a partial last tile
    X = rng.uniform(size=(n, 4))
    for a, b in ((0, 5), (3, sc._TILE + 2), (10, n - 1), (sc._TILE - 1, sc._TILE)):
        X[b] = X[a]
    P = potentials(X, 0.4)
    for a, b in ((0, 5), (3, sc._TILE + 2), (10, n - 1), (sc._TILE - 1, sc._TILE)):
        assert P[a] == P[b]
    Z = (X - X.min(0)) / (X.max(0) - X.min(0)) / 0.4
    d2 = ((Z[:, None, :] - Z[None, :, :]) ** 2).sum(-1)
    np.testing.assert_allclose(P, np.exp(-4 * d2).sum(1), rtol=1e-13)


def test_potentials_of_the_same_points_are_remembered_and_each_caller_gets_its_own_copy(monkeypatch):
    from piezohybrid.ident import subclust as sc
    calls = []
    kernel = sc._potentials_kernel
    monkeypatch.setattr(sc, "_potentials_kernel", lambda Z: calls.append(Z.shape) or kernel(Z))
    monkeypatch.setattr(sc, "_MEMO", sc.collections.OrderedDict())
    X = np.random.default_rng(9).normal(size=(50, 3))
    first = potentials(X, 0.5)
    first[:] = -1.0  # a caller's change does not reach the next caller
    again = potentials(X, 0.5)
    assert calls == [(50, 3)] and np.all(again > 0)
    C1, _ = subclust(X, 0.5, accept=0.5, reject=0.15)
    C2, _ = subclust(X, 0.5, accept=0.9, reject=0.5)  # other ratios, same points: the same potentials
    assert calls == [(50, 3)] and len(C2) <= len(C1)
    potentials(X, 0.6)  # other radii: other points in the scaled box
    X2 = X.copy()
    X2[7, 1] = np.nextafter(X2[7, 1], 1.0)  # one bit of one coordinate
    potentials(X2, 0.5)
    assert calls == [(50, 3)] * 3
    rng = np.random.default_rng(10)
    for k in range(sc._MEMO_SIZE + 2):
        potentials(rng.normal(size=(20 + k, 3)), 0.5)
    assert len(sc._MEMO) == sc._MEMO_SIZE  # bounded: the oldest point sets are forgotten
