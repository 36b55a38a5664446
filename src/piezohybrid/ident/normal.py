"""Normal equations of a least-squares fit, added up block by block in compiled code.

A Levenberg-Marquardt iteration (:mod:`piezohybrid.ident.lm`) needs ``A = J^T J`` and
``g = J^T r`` only, never the (m, n) Jacobian J itself. The fits of this package (the
semi-linear ANN's one-step fit, ch6 section 5.2, and the output-error refinement of
:mod:`piezohybrid.ident.refine`) fill a block of B rows of J at a time, stored transposed
(``JT``, shape (n, B): each parameter's block column contiguous), and add it here:

    A += JT[:, :m] JT[:, :m]^T      (upper triangle only, i <= j)
    g += JT[:, :m] r[:m]

so memory stays n (n + B) numbers for any m (100,000 samples and more). :func:`symmetrize`
copies the upper triangle to the lower once per iteration.

Why not BLAS: the package's BLAS may run several threads, and on a machine whose cores are
shared those threads wait on each other (measured here: a 10,000 x 358 ``J.T @ J`` took 0.6 s
with the default threads against 0.07 s with one); a single-threaded compiled loop over the
upper triangle, 2 x 4 entries at a time, does not depend on that and is deterministic
(the same sums in the same order on every machine and thread count).
"""
from __future__ import annotations

import math

from numba import njit

__all__ = ["normal_add_block", "symmetrize", "damped_solve"]


@njit(cache=True, nogil=True, fastmath=True)
def normal_add_block(JT, r, m, A, g):
    """Add the first ``m`` block rows to the upper triangle of ``A = J^T J`` and to ``g = J^T r``.

    Parameters
    ----------
    JT : float64[n, B]
        The block of the Jacobian, transposed: ``JT[c, b] = d r_b / d p_c``
        [unit of r / unit of p_c]; columns ``m..B-1`` are ignored.
    r : float64[B]
        The block's residuals [unit of r].
    m : int
        Rows of the block in use, ``m <= B``.
    A : float64[n, n]
        Updated in place on and above the diagonal [unit of r squared / (p_i p_j)].
    g : float64[n]
        Updated in place [unit of r squared / unit of p].
    """
    P = JT.shape[0]
    for i in range(P):
        s = 0.0
        for b in range(m):
            s += JT[i, b] * r[b]
        g[i] += s
    # 2 x 4 tiles of the upper triangle: each loaded row serves 4 (or 2) sums
    for i in range(0, P, 2):
        i1 = min(i + 1, P - 1)
        j = i
        while j < P:
            j1 = min(j + 1, P - 1)
            j2 = min(j + 2, P - 1)
            j3 = min(j + 3, P - 1)
            a0 = a1 = a2 = a3 = 0.0
            c0 = c1 = c2 = c3 = 0.0
            for b in range(m):
                x = JT[i, b]
                z = JT[i1, b]
                y0 = JT[j, b]
                y1 = JT[j1, b]
                y2 = JT[j2, b]
                y3 = JT[j3, b]
                a0 += x * y0
                a1 += x * y1
                a2 += x * y2
                a3 += x * y3
                c0 += z * y0
                c1 += z * y1
                c2 += z * y2
                c3 += z * y3
            # a clamped index repeats the previous column: add each entry once
            A[i, j] += a0
            if j1 > j:
                A[i, j1] += a1
            if j2 > j1:
                A[i, j2] += a2
            if j3 > j2:
                A[i, j3] += a3
            if i1 > i:
                if j >= i1:
                    A[i1, j] += c0
                if j1 > j and j1 >= i1:
                    A[i1, j1] += c1
                if j2 > j1 and j2 >= i1:
                    A[i1, j2] += c2
                if j3 > j2 and j3 >= i1:
                    A[i1, j3] += c3
            j += 4


@njit(cache=True, nogil=True)
def symmetrize(A):
    """Copy the upper triangle of the square ``A`` to its lower triangle, in place."""
    n = A.shape[0]
    for i in range(n):
        for j in range(i + 1, n):
            A[j, i] = A[i, j]


@njit(cache=True, nogil=True)
def damped_solve(A, g, mu, d, L, step):
    """Solve ``(A + mu diag(d)) step = -g`` by a Cholesky factorisation; False if not positive definite.

    The damped system of a Levenberg-Marquardt iteration (:mod:`piezohybrid.ident.lm`), single
    threaded (module docstring). Only the lower triangle of ``A`` is read.

    Parameters
    ----------
    A : float64[n, n]
        Symmetric ``J^T J``.
    g : float64[n]
        ``J^T r``.
    mu : float
        Damping [1].
    d : float64[n]
        Damping diagonal (``diag(A)`` floored, or ones).
    L : float64[n, n]
        Scratch: the Cholesky factor on return (lower triangle).
    step : float64[n]
        The solution, written in place [units of p].
    """
    n = A.shape[0]
    for j in range(n):
        s = A[j, j] + mu * d[j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        ljj = math.sqrt(s)
        L[j, j] = ljj
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj
    for i in range(n):
        s = -g[i]
        for k in range(i):
            s -= L[i, k] * step[k]
        step[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = step[i]
        for k in range(i + 1, n):
            s -= L[k, i] * step[k]
        step[i] = s / L[i, i]
    return True
