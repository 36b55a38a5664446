"""The python-control peer of the bench runs the same loop as the engine (no timings here)."""
import numpy as np
import pytest

control = pytest.importorskip("control")

from piezohybrid import bench  # noqa: E402
from piezohybrid.engine.runner import run_compiled  # noqa: E402
from piezohybrid.plant import electronics as el  # noqa: E402


def test_python_control_peer_follows_the_engine_trajectory():
    steps = 120
    sys_, t, native, x0 = bench.control_system(steps)
    resp = control.input_output_response(sys_, t, native, x0, return_x=True)
    twin, drive, _, ts = bench._stack_case(steps * 2.5e-5)
    cp = twin.compile(ts, drive.plant_config())
    st = cp.init_state()
    dp = drive.params(twin, ts)
    ds = drive.init_state(dp)
    rec = np.zeros((steps, el.N_REC_BASE + 1), order="F")
    z_hist = []
    for k in range(steps):  # one sample at a time, as the peer's update function does
        run_compiled(cp, st, native[k:k + 1], drive, ds, dp, -1, rec[k:k + 1],
                     np.zeros(el.N_EV, np.int64), np.zeros(el.N_EV), np.zeros(el.N_EV))
        z_hist.append(st["z"].copy())
    nz = cp.PhiT.shape[0]
    x = np.asarray(resp.states)  # (n_states, steps): the state at t_k, before sample k
    got = x[:nz, 1:]
    want = np.array(z_hist[:-1]).T
    scale = np.max(np.abs(want), axis=1, keepdims=True) + 1e-30
    assert np.max(np.abs(got - want) / scale) < 1e-9
    # and one call over the whole reference (the engine's own path) ends in the same state
    st1 = cp.init_state()
    run_compiled(cp, st1, native, drive, drive.init_state(dp), dp, -1, rec, np.zeros(el.N_EV, np.int64),
                 np.zeros(el.N_EV), np.zeros(el.N_EV))
    np.testing.assert_allclose(x[:nz, -1], z_hist[-2], rtol=1e-9, atol=1e-12 * scale.max())
    np.testing.assert_allclose(st1["z"], z_hist[-1], rtol=1e-7, atol=1e-9 * scale.max())
    # the loop moved: the charge followed the reference by a measurable amount
    assert np.ptp(want[0]) > 0.0


def test_the_plain_python_peer_runs_the_same_loop_as_the_engine():
    # bench_python runs simulate with NUMBA_DISABLE_JIT=1 in a child process: the drives must register and
    # the loop must run as plain Python there, and give the compiled run's trajectory
    import json
    import os
    import subprocess
    import sys

    import numpy as np

    import piezohybrid as ph
    code = ("import json, numpy as np, piezohybrid as ph\n"
            "tw = ph.Twin('nec-ae0505d44h40')\n"
            "ref = 1e-5 * (1 - np.cos(2 * np.pi * 10.0 * np.arange(120) * tw.sample_time)) / 2\n"
            "r = ph.simulate(tw, ph.drive.DCA(offset=0.0), ref, reference_kind='displacement')\n"
            "print(json.dumps(r['x'].tolist()))\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=600)
    x_py = np.array(json.loads(out.stdout))
    tw = ph.Twin("nec-ae0505d44h40")
    ref = 1e-5 * (1 - np.cos(2 * np.pi * 10.0 * np.arange(120) * tw.sample_time)) / 2
    x = ph.simulate(tw, ph.drive.DCA(offset=0.0), ref, reference_kind="displacement")["x"]
    np.testing.assert_allclose(x_py, x, rtol=1e-9, atol=1e-15)
