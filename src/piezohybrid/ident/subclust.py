"""Subtractive clustering (Chiu 1994) with the semantics of MATLAB's ``subclust``.

Thesis ch4.2 eqs 10-13: every data point gets a potential (density)

    P_i = sum_j exp(-4 ||(x_i - x_j) / r_a||^2)            (eq 10 with (r_a/2)^2)

computed in the unit hyperbox (each dimension mapped from [min, max] onto
[0, 1] and clipped to it), with a range of influence r_a per dimension. The
point of highest potential P1 is the first centre; after each accepted centre c
with potential P* every potential is reduced by

    P* exp(-4 ||(x - c) / r_b||^2),   r_b = squash * r_a      (eqs 12-13)

and clipped at 0. The next candidate (highest remaining potential P) is

- accepted if P / P1 > accept;
- the end of the search if P / P1 <= reject;
- in between, accepted only if d_min / r_a + P / P1 >= 1, where d_min / r_a is
  the radius-scaled distance to the nearest centre found so far; otherwise
  its potential is set to 0 and the next candidate is tried.

Each centre is a data point (mapped back to the data's units); the Gaussian
widths are sigma = r_a (max - min) / sqrt(8) per dimension, shared by all
clusters. (The thesis prints r_b as the "squash factor"; MATLAB and this module
use squash as the multiplier of r_a.)

The potentials cost O(n^2 m) time but O(n m) memory: a compiled kernel runs the
double sum across cores without forming the n x n distance matrix, so 20,000
points are fine. Each pair's term is computed once and serves both points; terms
with 4 ||dx/r_a||^2 > 745 are exactly 0 in float64 and are skipped. The
potentials of the last few point sets are remembered, so fits of the same rows
and radii (other ratios, other consequent cutoffs) do not repeat the double sum.
"""
from __future__ import annotations

import collections
import hashlib
import math

import numpy as np
from numba import njit, prange

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_positive

__all__ = ["subclust", "unit_hyperbox", "potentials"]

_EXP_UNDERFLOW = 745.2  # exp(-x) == 0.0 in float64 for x above this


#: Rows and columns per tile of the potentials' double sum (:func:`_potentials_kernel`).
_TILE = 128


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _pair_term(Z, i, j):
    """exp(-4 ||z_i - z_j||^2) of two radius-scaled points (0 where it underflows) [dimensionless].

    The same number for (i, j) and (j, i), bit for bit: z_ik - z_jk is the exact negative of
    z_jk - z_ik in floating point, so the squares, their sum over k and the exponential agree.
    """
    d2 = 0.0
    for k in range(Z.shape[1]):
        t = Z[i, k] - Z[j, k]
        d2 += t * t
    a = 4.0 * d2
    return math.exp(-a) if a < _EXP_UNDERFLOW else 0.0


@njit(cache=True, parallel=True)
def _potential_tiles(Z, I0, I1, S):
    """The row tiles I0..I1-1 of the potentials' tiled double sum (ch4.2 eq 10) into ``S`` (tiles, n).

    Each pair's term is computed once (:func:`_pair_term`) and added to both points' sums. The points
    are cut into tiles of ``_TILE``; ``S[J, i]`` is the sum of row i's terms over the columns of tile J,
    taken in ascending column order whether the tile is visited by row (J >= I) or by column (J > I, the
    terms of tile (I, J) summed down its columns). Row tile I writes only row I of ``S`` and the columns
    of tile I, so any split of the tiles into calls gives the same bits. Row tiles run across cores.
    """
    n = Z.shape[0]
    B = _TILE
    nb = (n + B - 1) // B
    for I in prange(I0, I1):
        i0 = I * B
        i1 = min(i0 + B, n)
        for i in range(i0, i1):  # the diagonal tile, both halves: a row's terms in ascending column order
            s = 0.0
            for j in range(i0, i1):
                s += _pair_term(Z, i, j)
            S[I, i] = s
        for J in range(I + 1, nb):
            j0 = J * B
            j1 = min(j0 + B, n)
            for i in range(i0, i1):
                s = 0.0
                for j in range(j0, j1):
                    e = _pair_term(Z, i, j)
                    s += e
                    S[I, j] += e  # row j's sum over tile I, rows i in ascending order
                S[J, i] = s


@njit(cache=True)
def _sum_tiles(S):
    """P_i = the tiles' sums of row i in ascending tile order (a fixed sequence: equal points, equal P)."""
    nb, n = S.shape
    P = np.empty(n)
    for i in range(n):
        s = 0.0
        for J in range(nb):
            s += S[J, i]
        P[i] = s
    return P


#: Point-pair evaluations of the potentials per progress step (about a second of the kernel on one core).
PAIRS_PER_STEP = 200_000_000


def _potentials_kernel(Z: np.ndarray) -> np.ndarray:
    """P_i = sum_j exp(-4 ||z_i - z_j||^2) for radius-scaled points Z (n, m) (ch4.2 eq 10), in steps of
    whole row tiles that report progress (``ident.fitprogress``: silent unless the command line asked).

    The result does not depend on the number of threads or on the steps (:func:`_potential_tiles`).
    """
    from .fitprogress import fit_bar
    n, m = Z.shape
    nb = (n + _TILE - 1) // _TILE
    S = np.zeros((nb, n))
    per_step = max(1, PAIRS_PER_STEP // max(n * max(m, 1) * _TILE, 1))  # row tiles per step
    steps = -(-nb // per_step)
    with fit_bar(steps, "subtractive clustering") as bar:
        for I0 in range(0, nb, per_step):
            I1 = min(nb, I0 + per_step)
            _potential_tiles(Z, I0, I1, S)
            bar.step(f"potentials of points {I0 * _TILE}..{min(n, I1 * _TILE) - 1} of {n}")
    return _sum_tiles(S)


#: Potentials of the last few point sets, by a digest of their radius-scaled coordinates (:func:`_potentials`).
_MEMO: "collections.OrderedDict[bytes, np.ndarray]" = collections.OrderedDict()
_MEMO_SIZE = 4


def _potentials(Z: np.ndarray) -> np.ndarray:
    """:func:`_potentials_kernel` of ``Z`` (n, m), remembered for the last ``_MEMO_SIZE`` point sets.

    Fits that cluster the same rows with the same radii (several accept/reject ratios, several consequent
    cutoffs of one model) get the potentials computed once; the key is a digest of Z's shape and bytes,
    so only bit-identical inputs share them. The caller receives its own copy (the selection lowers it).
    """
    Z = np.ascontiguousarray(Z, dtype=np.float64)
    h = hashlib.blake2b(np.asarray(Z.shape, dtype=np.int64).tobytes(), digest_size=32)
    h.update(Z.view(np.uint8))
    key = h.digest()
    P = _MEMO.get(key)
    if P is None:
        P = _potentials_kernel(Z)
        _MEMO[key] = P
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.popitem(last=False)
    else:
        _MEMO.move_to_end(key)
    return P.copy()


@njit(cache=True)
def _argmax(P):
    best = 0
    v = P[0]
    for i in range(1, P.shape[0]):
        if P[i] > v:
            v = P[i]
            best = i
    return best


@njit(cache=True)
def _select_kernel(Xn, P, inv_ra, inv_rb, accept, reject):
    """Centre selection loop; returns the row indices of the centres in order."""
    n, m = Xn.shape
    chosen = np.empty(n, dtype=np.int64)
    nc = 0
    idx = _argmax(P)
    ref = P[idx]
    pmax = ref
    while pmax > 0.0:
        ratio = pmax / ref
        take = 0
        if ratio > accept:
            take = 1
        elif ratio > reject:
            if nc == 0:
                take = 1
            else:
                dmin2 = -1.0
                for c in range(nc):
                    d2 = 0.0
                    for k in range(m):
                        t = (Xn[idx, k] - Xn[chosen[c], k]) * inv_ra[k]
                        d2 += t * t
                    if dmin2 < 0.0 or d2 < dmin2:
                        dmin2 = d2
                take = 1 if ratio + math.sqrt(dmin2) >= 1.0 else 2
        else:
            break
        if take == 1:
            chosen[nc] = idx
            nc += 1
            for i in range(n):
                d2 = 0.0
                for k in range(m):
                    t = (Xn[idx, k] - Xn[i, k]) * inv_rb[k]
                    d2 += t * t
                a = 4.0 * d2
                if a < _EXP_UNDERFLOW:
                    p = P[i] - pmax * math.exp(-a)
                    P[i] = p if p > 0.0 else 0.0
        else:
            P[idx] = 0.0
        idx = _argmax(P)
        pmax = P[idx]
    return chosen[:nc].copy()


def _as_data(data) -> np.ndarray:
    try:
        X = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError):
        raise PiezoTypeError(f"data: expected a 2-D array of numbers, got {type(data).__name__}") from None
    if X.ndim == 1:
        X = X[:, None]
    if X.ndim != 2:
        raise PiezoTypeError(f"data: expected a 2-D array (n_points, n_dims), got shape {X.shape}")
    if X.shape[0] < 1 or X.shape[1] < 1:
        raise PiezoValueError(f"data: expected at least 1 point and 1 dimension, got shape {X.shape}")
    bad = ~np.isfinite(X)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise PiezoValueError(f"data: expected finite values, got {X[i, j]!r} at row {i}, column {j}")
    return np.ascontiguousarray(X)


def _as_radii(radii, m: int) -> np.ndarray:
    r = np.asarray(radii, dtype=np.float64)
    if r.ndim == 0:
        r = np.full(m, float(r))
    if r.ndim != 1 or r.size != m:
        raise PiezoValueError(f"radii: expected a scalar or {m} values (one per dimension), got shape {r.shape}")
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise PiezoValueError(f"radii: expected finite values > 0 [unit-hyperbox units], got {r.tolist()}")
    return r


def unit_hyperbox(X: np.ndarray, x_bounds=None) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds used to map each dimension onto [0, 1] [data units].

    Parameters
    ----------
    X : ndarray (n, m)
        Data [data units].
    x_bounds : array_like (2, m), optional
        Row 0 the minima, row 1 the maxima; default the data's own range. A
        dimension of zero data range is widened by 1e-4 (1 + |x|) on each side
        (MATLAB's historic code divides by zero there); such a constant input
        carries no information and is better left out of the model.
    """
    m = X.shape[1]
    if x_bounds is None:
        lo, hi = X.min(axis=0), X.max(axis=0)
        flat = hi <= lo
        pad = 1e-4 * (1.0 + np.abs(lo))
        lo = np.where(flat, lo - pad, lo)
        hi = np.where(flat, hi + pad, hi)
        return lo, hi
    b = np.asarray(x_bounds, dtype=np.float64)
    if b.shape != (2, m):
        raise PiezoValueError(f"x_bounds: expected shape (2, {m}) (minima row, maxima row), got {b.shape}")
    if not np.all(np.isfinite(b)):
        raise PiezoValueError(f"x_bounds: expected finite values, got {b.tolist()}")
    bad = np.flatnonzero(b[1] <= b[0])
    if bad.size:
        j = int(bad[0])
        raise PiezoValueError(
            f"x_bounds: expected max > min in every dimension, got min {b[0, j]!r} and max {b[1, j]!r} "
            f"in dimension {j}")
    return b[0].copy(), b[1].copy()


def potentials(data, radii, x_bounds=None) -> np.ndarray:
    """Initial potentials P_i of every point (ch4.2 eq 10) [dimensionless, >= 1].

    Parameters
    ----------
    data : array_like (n, m)
        Points [data units].
    radii : float or array_like (m,)
        Range of influence r_a per dimension [fraction of the hyperbox side].
    x_bounds : array_like (2, m), optional
        Hyperbox bounds [data units], see :func:`unit_hyperbox`.
    """
    X = _as_data(data)
    r = _as_radii(radii, X.shape[1])
    lo, hi = unit_hyperbox(X, x_bounds)
    Xn = np.clip((X - lo) / (hi - lo), 0.0, 1.0)
    return _potentials(Xn / r)


def subclust(data, radii, x_bounds=None, squash: float = 1.25, accept: float = 0.5,
             reject: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    """Cluster centres by subtractive clustering (Chiu 1994; ch4.2 eqs 10-13).

    Parameters
    ----------
    data : array_like (n, m)
        One point per row [data units].
    radii : float or array_like (m,)
        Range of influence r_a in each dimension, as a fraction of the unit
        hyperbox side [dimensionless, > 0]; a scalar applies to all dimensions.
    x_bounds : array_like (2, m), optional
        Minima (row 0) and maxima (row 1) that map the data onto the unit
        hyperbox [data units]; default the data's range. Points outside are
        clipped onto the box.
    squash : float
        r_b = squash * r_a, the neighbourhood within which an accepted centre
        lowers the potentials [dimensionless, > 0].
    accept : float
        Accept ratio: a candidate with P / P1 > accept is a centre
        [dimensionless, in [0, 1]].
    reject : float
        Reject ratio: the search ends when P / P1 <= reject; between reject and
        accept the distance test decides [dimensionless, 0 <= reject <= accept].

    Returns
    -------
    centres : ndarray (n_clusters, m)
        Cluster centres, in the order found [data units].
    sigmas : ndarray (m,)
        Gaussian widths r_a (max - min) / sqrt(8), shared by all clusters
        [data units].
    """
    X = _as_data(data)
    m = X.shape[1]
    r = _as_radii(radii, m)
    sq = require_positive("squash", squash)
    acc = require_finite("accept", accept)
    rej = require_finite("reject", reject)
    if not 0.0 <= acc <= 1.0:
        raise PiezoValueError(f"accept: expected a ratio in [0, 1], got {acc!r}")
    if not 0.0 <= rej <= acc:
        raise PiezoValueError(f"reject: expected a ratio in [0, accept={acc!r}], got {rej!r}")
    lo, hi = unit_hyperbox(X, x_bounds)
    span = hi - lo
    Xn = np.ascontiguousarray(np.clip((X - lo) / span, 0.0, 1.0))
    P = _potentials(Xn / r)
    idx = _select_kernel(Xn, P, 1.0 / r, 1.0 / (sq * r), acc, rej)
    centres = Xn[idx] * span + lo
    sigmas = r * span / math.sqrt(8.0)
    return centres, sigmas
