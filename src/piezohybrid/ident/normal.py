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

Two threads (:class:`NormalPipeline`): a pass fills chunks of blocks; while the calling thread
fills the next chunk, a worker thread adds the rows of the current one to the first row pairs of
the triangle and the caller adds them to the rest once its chunk is filled. Each entry of A is
still summed by one thread, block by block in row order, so the result has the bits of one
thread. On the 40,000-sample benchmark fit (358 weights) filling a chunk takes about two thirds
of the time adding it does (benchmarks/README.md, "Two threads for the normal equations").
"""
from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from numba import njit

from piezohybrid.errors import PiezoValueError

__all__ = ["normal_add_block", "normal_add_chunk", "symmetrize", "damped_solve", "NormalPipeline", "fit_threads", "worker_thread",
           "chunk_store", "chunk_flush", "CHUNK_BLOCKS", "TILE_ROWS",
           "MIN_SHARED_WORK"]

#: Blocks per chunk of a :class:`NormalPipeline` (32 blocks of 128 rows: 4096 rows, 11.7 MB at 358 parameters).
CHUNK_BLOCKS = 32
#: Rows a producer stages before writing them into a chunk (:func:`chunk_store`).
TILE_ROWS = 8
#: Passes of fewer rows x parameters^2 run on one thread (one-step passes, chunks of an eighth of the rows:
#: 600 rows of 43 parameters took 0.30 ms on one thread and 0.43 ms on two; 1,800 rows of 133, 2.75 and 2.42 ms).
MIN_SHARED_WORK = 5e6


@njit(cache=True, nogil=True, fastmath=True)
def normal_add_pairs(JT, r, m, A, g, lo, hi, with_g):
    """Add the first ``m`` block rows to the row pairs ``lo..hi-1`` of the upper triangle of ``A = J^T J``
    (pair k: rows 2k and 2k + 1), and to ``g = J^T r`` if ``with_g``; arguments as :func:`normal_add_block`.

    Every entry is summed over the block in the same order whichever pairs a call covers, so
    splitting the pairs between threads gives the bits of one call over all of them.
    """
    P = JT.shape[0]
    if with_g:
        for i in range(P):
            s = 0.0
            for b in range(m):
                s += JT[i, b] * r[b]
            g[i] += s
    # 2 x 4 tiles of the upper triangle: each loaded row serves 4 (or 2) sums
    for k in range(lo, hi):
        i = 2 * k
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
    normal_add_pairs(JT, r, m, A, g, 0, (JT.shape[0] + 1) // 2, True)


@njit(cache=True, nogil=True, fastmath=True)
def normal_add_chunk(JTs, rs, m, A, g, lo, hi, with_g):
    """Add the first ``m`` rows of a chunk of blocks (``JTs`` (n_blocks, n, B), ``rs`` (n_blocks, B): row q in
    block q // B, column q % B) block by block to the row pairs ``lo..hi-1`` of A and, if ``with_g``, to g
    (:func:`normal_add_pairs`)."""
    B = JTs.shape[2]
    for blk in range((m + B - 1) // B):
        normal_add_pairs(JTs[blk], rs[blk], min(B, m - blk * B), A, g, lo, hi, with_g)


@njit(cache=True, nogil=True)
def _tile_out(JT, tile, c0, n_rows):
    """Rows 0..n_rows-1 of ``tile`` into the columns ``c0..c0+n_rows-1`` of the block ``JT`` (transposed)."""
    for c in range(JT.shape[0]):
        for v in range(n_rows):
            JT[c, c0 + v] = tile[v, c]


@njit(cache=True, nogil=True)
def chunk_store(JTs, rs, tile, q, row, r):
    """Row ``q`` of a chunk (``row`` (n,) of J and its residual ``r``) in the layout of :func:`normal_add_chunk`.

    The rows are staged in ``tile`` (W, n) and written to ``JTs`` W at a time, each parameter's W
    entries one contiguous run (one row at a time, each of the n stores lands in another cache line);
    :func:`chunk_flush` writes what is staged when a chunk ends.
    """
    B = JTs.shape[2]
    blk = q // B
    col = q - blk * B
    w = col % tile.shape[0]
    for c in range(row.shape[0]):
        tile[w, c] = row[c]
    rs[blk, col] = r
    if w == tile.shape[0] - 1 or col == B - 1:
        _tile_out(JTs[blk], tile, col - w, w + 1)


@njit(cache=True, nogil=True)
def chunk_flush(JTs, tile, m):
    """Write the rows :func:`chunk_store` still holds in ``tile`` once a chunk has its ``m`` rows."""
    B = JTs.shape[2]
    col = m % B
    w = col % tile.shape[0]
    if w > 0:
        _tile_out(JTs[m // B], tile, col - w, w)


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


# ----------------------------------------------------------------------------- two threads
_POOL: dict = {}


def fit_threads() -> int:
    """Threads a fit's normal equations use: the environment's ``PIEZOHYBRID_FIT_THREADS`` if set, else 2 when
    this process may run on two cores or more, else 1 (:class:`NormalPipeline` uses at most two)."""
    env = os.environ.get("PIEZOHYBRID_FIT_THREADS")
    if env is not None:
        if not env.strip().isdigit() or int(env) < 1:
            raise PiezoValueError(f"PIEZOHYBRID_FIT_THREADS: expected a whole number >= 1, got {env!r}")
        return min(int(env), 2)
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        cores = os.cpu_count() or 1
    return 2 if cores >= 2 else 1


def worker_thread() -> ThreadPoolExecutor:
    """The one worker thread of this process that a fit's second thread runs on (:class:`NormalPipeline`, the
    parallel trials of :func:`~piezohybrid.ident.lm.levenberg_marquardt_normal`); a forked child makes its own,
    for its parent's thread is not in it."""
    pid = os.getpid()
    if _POOL.get("pid") != pid:
        _POOL["pool"] = ThreadPoolExecutor(max_workers=1, thread_name_prefix="piezohybrid-normal")
        _POOL["pid"] = pid
    return _POOL["pool"]


def _timed(fn, *args) -> float:
    t0 = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t0


class NormalPipeline:
    """``A = J^T J`` and ``g = J^T r`` of rows that a producer fills a chunk at a time, on one or two threads.

    Parameters
    ----------
    n : int
        Parameters (columns of J).
    block : int
        Rows per block (:func:`normal_add_block`); a chunk is ``chunk_blocks`` blocks.
    chunk_blocks : int, optional
        Blocks per chunk; default: about an eighth of ``rows``, at most :data:`CHUNK_BLOCKS`.
    threads : int, optional
        1 or 2 (default :func:`fit_threads`, or 1 for a pass of fewer than :data:`MIN_SHARED_WORK`
        rows x n^2). The result does not depend on it (module docstring).
    rows : int, optional
        Rows of a pass, if known (sizes the chunks).

    :meth:`run` calls ``produce(JTs, rs)``, which writes the next rows of J (``JTs`` (chunk_blocks, n, block),
    transposed per block, as :func:`normal_add_chunk` reads them) and their residuals (``rs``) and returns how
    many it wrote: a full chunk, except at the end of the pass. With two threads the worker's share of each
    chunk's row pairs follows the times of the pass before, so the producer and the worker finish together.
    """

    def __init__(self, n: int, block: int, chunk_blocks: int | None = None, threads: int | None = None,
                 rows: int | None = None):
        self.n, self.block = int(n), int(block)
        if threads is not None and int(threads) not in (1, 2):
            raise PiezoValueError(f"threads: expected 1 or 2, got {threads!r}")
        if threads is None:
            # a pass too small to share: the threads' hand-overs would cost more than they save
            small = rows is not None and float(rows) * self.n * self.n < MIN_SHARED_WORK
            threads = 1 if small else fit_threads()
        self.threads = int(threads)
        if chunk_blocks is None:  # about 8 chunks a pass, so filling and adding overlap, at most CHUNK_BLOCKS
            chunk_blocks = CHUNK_BLOCKS if rows is None else min(CHUNK_BLOCKS, max(1, -(-int(rows) // (8 * block))))
        shape = (int(chunk_blocks), self.n, self.block)
        self.bufs = [(np.empty(shape), np.empty(shape[::2])) for _ in range(self.threads)]
        self.capacity = shape[0] * self.block
        self.n_pairs = (self.n + 1) // 2
        # pair k adds the tiles of rows 2k, 2k + 1 from the diagonal on: work n - 2k
        self._work = np.cumsum(np.maximum(self.n - 2.0 * np.arange(self.n_pairs), 1.0))
        #: the worker's share of a chunk's pair work (adapted after each pass)
        self.share = 0.75

    def _split(self, share: float) -> int:
        """The first row pair of the caller's part when the worker takes ``share`` of the pair work."""
        return int(np.searchsorted(self._work, share * self._work[-1]))

    def run(self, produce) -> tuple:
        """The upper triangle copied down (:func:`symmetrize`): ``(A, g)`` of every row ``produce`` writes."""
        A = np.zeros((self.n, self.n))
        g = np.zeros(self.n)
        if self.threads == 1:
            JTs, rs = self.bufs[0]
            while True:
                m = produce(JTs, rs)
                if m > 0:
                    normal_add_chunk(JTs, rs, m, A, g, 0, self.n_pairs, True)
                if m < self.capacity:
                    break
        else:
            self._run_two(produce, A, g)
        symmetrize(A)
        return A, g

    def _run_two(self, produce, A, g) -> None:
        pool = worker_thread()
        cur = 0
        m = produce(*self.bufs[0])
        t_prod = t_main = t_work = 0.0
        while m > 0:
            JTs, rs = self.bufs[cur]
            # the last chunk (no chunk to fill meanwhile) is shared half and half
            split = self._split(self.share if m == self.capacity else 0.5)
            fut = pool.submit(_timed, normal_add_chunk, JTs, rs, m, A, g, 0, split, False)
            try:
                t0 = time.perf_counter()
                m_next = produce(*self.bufs[1 - cur]) if m == self.capacity else 0
                t1 = time.perf_counter()
                normal_add_chunk(JTs, rs, m, A, g, split, self.n_pairs, True)
                t2 = time.perf_counter()
            finally:
                t_w = fut.result()  # the worker is done with this chunk before its buffer is refilled
            if m_next > 0:  # a chunk filled while this one was added: the times the balance is made of
                t_prod, t_main, t_work = t_prod + t1 - t0, t_main + t2 - t1, t_work + t_w
            cur, m = 1 - cur, m_next
        total = t_main + t_work
        if t_prod > 0.0 and total > 0.0:
            # balance: worker share x total = producer + (1 - share) x total
            self.share = float(min(0.95, max(0.05, 0.5 * self.share + 0.25 * (total + t_prod) / total)))
