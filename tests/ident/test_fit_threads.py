"""Two threads for the normal equations and the trial steps of a fit (issue 15 item 2). Every result on two
threads must have the bits of one thread, and both must equal the dense products computed by NumPy."""
import math
import multiprocessing as mp
import threading

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.lm import levenberg_marquardt_normal
from piezohybrid.ident.normal import (NormalPipeline, chunk_flush, chunk_store, fit_threads, normal_add_block,
                                      symmetrize)
from piezohybrid.ident.refine import _Problem
from piezohybrid.ident.semilinear import semilinear_gradient, semilinear_normal, unit_flat

from test_fit_speed import _ann_case, _exp_jac, _exp_res, _refine_case


def _rows_producer(J, r):
    """A producer of the rows of J (m, n) with residuals r, in the chunk layout, through chunk_store."""
    pos = {"q": 0}

    def produce(JTs, rs):
        cap = JTs.shape[0] * JTs.shape[2]
        a = pos["q"]
        m = min(cap, J.shape[0] - a)
        tile = np.empty((3, J.shape[1]))  # 3 rows staged: neither a divisor of the block nor of the chunk
        for q in range(m):
            chunk_store(JTs, rs, tile, q, J[a + q], r[a + q])
        chunk_flush(JTs, tile, m)
        pos["q"] = a + m
        return m

    return produce


@pytest.mark.parametrize("m", [1, 7, 40, 80, 81, 200])  # one partial block, chunks ending exactly, past them
@pytest.mark.parametrize("n", [1, 6, 9])
def test_pipeline_equals_the_dense_products_with_the_bits_of_one_thread(m, n):
    rng = np.random.default_rng(m * 10 + n)
    J, r = rng.standard_normal((m, n)), rng.standard_normal(m)
    out = {}
    for threads in (1, 2):
        pipe = NormalPipeline(n, block=8, chunk_blocks=5, threads=threads)  # chunks of 40 rows
        for share in (0.05, 0.5, 0.95):  # any split between the threads
            pipe.share = share
            A, g = pipe.run(_rows_producer(J, r))
            out[(threads, share)] = (A, g)
    A1, g1 = out[(1, 0.05)]
    np.testing.assert_allclose(A1, J.T @ J, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g1, J.T @ r, rtol=1e-12, atol=1e-12)
    for A, g in out.values():
        assert np.array_equal(A, A1) and np.array_equal(g, g1)
    # and the bits of the single-block kernel, block after block
    A0, g0 = np.zeros((n, n)), np.zeros(n)
    for a in range(0, m, 8):
        blk = np.ascontiguousarray(J[a:a + 8].T)
        normal_add_block(blk, r[a:a + 8].copy(), blk.shape[1], A0, g0)
    symmetrize(A0)
    assert np.array_equal(A0, A1) and np.array_equal(g0, g1)


def test_chunk_store_writes_every_row_transposed_for_any_block_and_tile():
    rng = np.random.default_rng(3)
    J, r = rng.standard_normal((37, 5)), rng.standard_normal(37)
    for B, W in ((8, 3), (13, 4), (4, 8), (1, 2)):
        n_blocks = -(-37 // B)
        JTs, rs = np.full((n_blocks, 5, B), np.nan), np.full((n_blocks, B), np.nan)
        tile = np.empty((W, 5))
        for q in range(37):
            chunk_store(JTs, rs, tile, q, J[q], r[q])
        chunk_flush(JTs, tile, 37)
        for q in range(37):
            assert np.array_equal(JTs[q // B, :, q % B], J[q]) and rs[q // B, q % B] == r[q], (B, W, q)


def test_sensitivity_normal_on_two_threads_has_the_bits_of_one():
    m, u, y = _refine_case()
    # two records, so a pass crosses a record boundary inside a chunk
    prob = _Problem(m, [u[:500], u[500:]], [y[:500], y[500:]], None, None, None)
    for horizon in (0, 7):
        A1, g1, c1 = prob.sensitivity_normal(prob.params0, horizon, block=16, threads=1)
        A2, g2, c2 = prob.sensitivity_normal(prob.params0, horizon, block=16, threads=2)
        assert np.array_equal(A1, A2) and np.array_equal(g1, g2) and c1 == c2
        J = prob.sensitivity_jacobian(prob.params0, horizon)
        res = prob.residuals(prob.params0, horizon)
        np.testing.assert_allclose(A1, J.T @ J, rtol=1e-12, atol=1e-12 * np.abs(J.T @ J).max())
        np.testing.assert_allclose(g1, J.T @ res, rtol=1e-12, atol=1e-12 * np.abs(J.T @ res).max())
        assert c1 == pytest.approx(0.5 * res @ res, rel=1e-12)


def test_one_step_normal_equations_on_two_threads_have_the_bits_of_one():
    X, t, theta, nl, ns = _ann_case(N=5000)
    flat = unit_flat(theta, X.shape[1], nl, ns)
    P = theta.size
    out = []
    for threads in (1, 2):
        A, g = np.empty((P, P)), np.empty(P)
        cost = semilinear_normal(flat, X, t, A, g, 64, NormalPipeline(P, 64, chunk_blocks=4, threads=threads))
        out.append((A, g, cost))
    assert all(np.array_equal(a, b) for a, b in zip(out[0][:2], out[1][:2])) and out[0][2] == out[1][2]
    J = np.empty((X.shape[0], P))
    f = np.array([semilinear_gradient(flat, X[k], np.empty(X.shape[1]), J[k]) for k in range(X.shape[0])])
    np.testing.assert_allclose(out[0][0], J.T @ J, rtol=1e-11, atol=1e-11 * np.abs(J.T @ J).max())
    assert out[0][2] == pytest.approx(0.5 * (f - t) @ (f - t), rel=1e-12)


# -- trial steps two at a time -------------------------------------------------------------------------

def _fit(parallel, p0, mu0):
    return levenberg_marquardt_normal(lambda p: 0.5 * float(_exp_res(p) @ _exp_res(p)),
                                      lambda p: (_exp_jac(p).T @ _exp_jac(p), _exp_jac(p).T @ _exp_res(p)), p0,
                                      mu0=mu0, parallel_trials=parallel)


@pytest.mark.parametrize("p0, mu0", [([1.0, 0.5, 0.0], 1e-3), ([10.0, 5.0, -3.0], 1e-6), ([2.0, 1.0, 0.4], 1e3)])
def test_parallel_trials_take_the_steps_of_one_trial_at_a_time(monkeypatch, p0, mu0):
    monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", "2")
    a, b = _fit(False, p0, mu0), _fit(True, p0, mu0)
    assert a.n_iter == b.n_iter > 2
    np.testing.assert_array_equal(a.history, b.history)
    np.testing.assert_array_equal(a.p, b.p)
    assert a.mu == b.mu and b.n_fev >= a.n_fev
    assert b.n_fev > a.n_fev  # the trials ahead were evaluated (so both kinds of iteration were met)


def test_parallel_trials_on_one_thread_are_the_sequential_ones(monkeypatch):
    monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", "1")
    a, b = _fit(False, [1.0, 0.5, 0.0], 1e-3), _fit(True, [1.0, 0.5, 0.0], 1e-3)
    assert a.n_fev == b.n_fev and np.array_equal(a.p, b.p)
    with pytest.raises(PiezoTypeError, match="parallel_trials: expected True or False, got 'yes'"):
        levenberg_marquardt_normal(lambda p: 1.0, lambda p: (np.eye(1), np.ones(1)), [1.0], parallel_trials="yes")


def test_fit_threads_reads_the_environment(monkeypatch):
    monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", "1")
    assert fit_threads() == 1
    monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", "8")
    assert fit_threads() == 2  # at most two
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", bad)
        with pytest.raises(PiezoValueError, match=f"PIEZOHYBRID_FIT_THREADS: expected a whole number >= 1, got '{bad}'"):
            fit_threads()
    with pytest.raises(PiezoValueError, match="threads: expected 1 or 2, got 3"):
        NormalPipeline(4, 8, threads=3)


def _child(conn):
    J = np.arange(60.0).reshape(20, 3) / 7.0
    A, _ = NormalPipeline(3, 4, chunk_blocks=2, threads=2).run(_rows_producer(J, np.ones(20)))
    conn.send(float(A[0, 0]))


def test_a_forked_child_gets_its_own_worker_thread():
    """The parent's worker thread is not in a forked child: the child must start its own, not wait forever."""
    J = np.arange(60.0).reshape(20, 3) / 7.0
    NormalPipeline(3, 4, chunk_blocks=2, threads=2).run(_rows_producer(J, np.ones(20)))  # the parent's worker
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=_child, args=(child,))
    proc.start()
    proc.join(120)
    if proc.is_alive():
        proc.kill()
        pytest.fail("the forked child's pipeline did not finish")
    assert proc.exitcode == 0 and math.isclose(parent.recv(), float((J[:, 0] ** 2).sum()), rel_tol=1e-12)


def _main_thread_only(cost):
    """A cost that fails when called from any thread but the main one (the trial evaluated ahead)."""
    def fn(p):
        if threading.current_thread() is not threading.main_thread():
            raise RuntimeError("trial ahead")
        return cost(p)
    return fn


def test_an_error_of_a_trial_ahead_is_raised_only_if_that_trial_is_reached(monkeypatch):
    monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", "2")
    cost = lambda p: 0.5 * float(p @ p)  # noqa: E731
    # exact normal equations: every first trial lowers the cost, the trial ahead is never needed
    exact = lambda p: (np.eye(1), p.copy())  # noqa: E731
    a = levenberg_marquardt_normal(cost, exact, [3.0], max_iter=6)
    b = levenberg_marquardt_normal(_main_thread_only(cost), exact, [3.0], max_iter=6, parallel_trials=True)
    np.testing.assert_array_equal(a.history, b.history)
    # a curvature 100 times too small: the first trials overshoot and are rejected, the trial ahead is needed
    flat = lambda p: (0.01 * np.eye(1), p.copy())  # noqa: E731
    assert levenberg_marquardt_normal(cost, flat, [3.0], max_iter=3).n_fev > 4
    with pytest.raises(RuntimeError, match="trial ahead"):
        levenberg_marquardt_normal(_main_thread_only(cost), flat, [3.0], max_iter=3, parallel_trials=True)


def test_pipeline_sizes_its_chunks_and_threads_from_the_pass(monkeypatch):
    monkeypatch.setenv("PIEZOHYBRID_FIT_THREADS", "2")
    small, large = NormalPipeline(4, 8, rows=100), NormalPipeline(300, 128, rows=32000)
    assert small.threads == 1 and small.capacity == 2 * 8  # ceil(100 / 64) blocks; too little work to share
    assert large.threads == 2 and large.capacity == 32 * 128  # an eighth of the rows, at most CHUNK_BLOCKS blocks
    assert NormalPipeline(300, 128, rows=3000).capacity == 3 * 128
    assert NormalPipeline(4, 8, rows=100, threads=2).threads == 2  # an explicit count is kept
