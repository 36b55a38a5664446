"""Speed of the compiled loop against its peers, measured side by side in one run.

- compiled: the full stack twin under the DCA at 40 kHz (every mechanism on), the
  kernel alone and ``simulate`` end to end, and beside them the hand-written loop of
  ``bench.hand_loop`` (the same arithmetic for this one rig, equal to the engine bit for
  bit): the speed a hand-written numba loop of this model reaches on this machine;
- plain Python: the same step functions with numba switched off
  (``NUMBA_DISABLE_JIT=1`` in a child process), a short run;
- python-control: ``control.input_output_response`` of a discrete-time
  ``NonlinearIOSystem`` whose update function runs one sample of the same loop.
  The peer, as a python-control user has it, runs the loop's step functions as
  plain Python inside python-control (``NUMBA_DISABLE_JIT=1`` in a child
  process); the target is judged on it. The same system with the compiled step
  inside is reported beside it (``python_control_overhead_us_per_step``): what
  python-control's own machinery costs per step, a bound no update function can
  beat;
- batch: 256 parameter sets in one call (``simulate_batch``) against single
  ``simulate`` calls, per member-step, over 0.2 s (8000 samples: two periods of
  the 10 Hz reference): a plant sweep (256 sensing resistors, every member
  compiles its own plant) with each batch kernel ("stack8", the default for this
  rig, "members") on one core and on all, end to end and for the
  simulation alone (``run_prepared`` on a prepared batch against ``run_compiled``
  on plants compiled beforehand, one recorded signal each: the per-member set-up,
  mostly ``Twin.compile``, left out; it is reported as ``batch_setup_ms_per_member``),
  and a controller sweep (256 DCA gains on one twin, one compiled plant). The
  targets: at least 3x on one core, end to end and for the simulation alone, and
  faster still on all cores (end to end);
- cold start: a fresh process that imports the package and runs a short simulation
  with the kernels already cached;
- fused drive (issue 12): the model-based drift correction of ch5 with a semi-linear ANN
  charge model in the loop (``ident.kernel.step``, 4 tanh and 1 linear neuron over
  V_p[k..k-2], q[k-1..k-2]) against the plain DCA on the same twin at Ts = 1e-4 s, kernel
  time per step; the target: at most twice the DCA's.
Timings are never asserted in tests; the targets are reported as met or missed.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

#: Rounds in which the compiled loop, plain Python and python-control are timed in turns.
ROUNDS = 3

TARGETS = {"compiled_vs_python": 150.0, "compiled_vs_control_per_step": 500.0,
           "engine_kernel_vs_handwritten_loop": 1.2, "user_drive_vs_builtin": 1.2,
           "batch_vs_single_per_member_step": 3.0, "batch_all_cores_vs_one_core": 1.0, "cold_start_s": 2.0,
           "fused_vs_dca_per_step": 2.0}
#: targets met when the measured ratio is at most the goal (the others: at least the goal)
AT_MOST = ("engine_kernel_vs_handwritten_loop", "user_drive_vs_builtin", "cold_start_s", "fused_vs_dca_per_step")
#: Batch kernels the bench times (``engine.batch``); "auto" takes the first that covers the batch.
BATCH_KERNELS = ("stack8", "members")

_CHILD = r"""
import json, sys, time
import numpy as np
import piezohybrid as ph
from piezohybrid.engine.runner import simulate
n = int(sys.argv[1])
tw = ph.Twin("nec-ae0505d44h40")
ref = 1e-5 * (1 - np.cos(2 * np.pi * 10.0 * np.arange(n) * tw.sample_time)) / 2
t = time.perf_counter()
simulate(tw, ph.drive.DCA(offset=0.0), ref, reference_kind="displacement")
print(json.dumps({"seconds": time.perf_counter() - t, "steps": n}))
"""


def _stack_case(duration: float):
    import piezohybrid as ph
    twin = ph.Twin("nec-ae0505d44h40")
    ts = twin.sample_time
    n = int(round(duration / ts))
    # a 10 Hz raised cosine from rest, 0-10 um: starting at mid-stroke would be a 5 um step, which drives
    # the sensing voltage past the ADC range (an adc_clip event) and leaves the DCA's estimate off
    ref = 1e-5 * (1 - np.cos(2 * np.pi * 10.0 * np.arange(n) * ts)) / 2
    return twin, ph.drive.DCA(offset=0.0), ref, ts


def bench_compiled(duration: float) -> dict[str, float]:
    """Kernel-only and end-to-end time per step of the full stack twin under the DCA [s].

    The engine's kernel and the hand-written loop of ``bench.hand_loop`` (the same arithmetic,
    specialised to this rig) run in turns, three times each, and the best of each is kept.
    """
    from .hand_loop import run_stack_dca, supported
    from ..engine.runner import run_compiled, simulate
    from ..plant import electronics as el
    twin, drive, ref, ts = _stack_case(duration)
    simulate(twin, drive, ref[:100], reference_kind="displacement")  # compile or load the cache
    cp = twin.compile(ts, drive.plant_config())
    if not supported(cp, drive):
        raise RuntimeError("bench: the hand-written loop no longer covers the bench's stack twin")
    native = drive.reference_from_displacement(twin, ref)
    rec = np.zeros((ref.size, el.N_REC_BASE + 1), order="F")
    rec_hand = np.zeros((ref.size, el.N_REC_BASE + 1))
    best = hand = np.inf
    for rep in range(4):  # the first round compiles or loads the hand-written loop
        st = cp.init_state()
        dp = drive.params(twin, ts)
        t0 = time.perf_counter()
        run_compiled(cp, st, native, drive, drive.init_state(dp), dp, 0, rec, np.zeros(el.N_EV, np.int64),
                     np.zeros(el.N_EV), np.zeros(el.N_EV))  # records every signal, as simulate does
        best = min(best, time.perf_counter() - t0)
        st = cp.init_state()
        t0 = time.perf_counter()
        run_stack_dca(cp, st, native, drive.init_state(dp), dp, 0, rec_hand, np.zeros(el.N_EV, np.int64))
        if rep > 0:
            hand = min(hand, time.perf_counter() - t0)
    if not np.array_equal(rec, rec_hand):
        raise RuntimeError("bench: the hand-written loop and the engine disagree")
    e2e = np.inf
    for _ in range(2):  # the first run also pays the operating system for fresh result memory
        t0 = time.perf_counter()
        simulate(twin, drive, ref, reference_kind="displacement", compiled=cp)
        e2e = min(e2e, time.perf_counter() - t0)
    return {"kernel_s_per_step": best / ref.size, "simulate_s_per_step": e2e / ref.size,
            "handwritten_s_per_step": hand / ref.size, "simulated_s": ref.size * ts}


def bench_user_drive(duration: float) -> dict[str, float]:
    """Kernel time per step of a user-registered drive and of the built-in DCA it copies [s], in turns."""
    from ..engine.runner import run_compiled
    from ..plant import electronics as el
    twin, drive, ref, ts = _stack_case(duration)
    from .user_drive import UserDCA
    user = UserDCA(offset=0.0)
    cp = twin.compile(ts, drive.plant_config())
    native = drive.reference_from_displacement(twin, ref)
    best = {"builtin": np.inf, "user": np.inf}
    recs = {}
    for rep in range(4):  # the first round compiles or loads both loops
        for key, d in (("builtin", drive), ("user", user)):
            rec = np.zeros((ref.size, el.N_REC_BASE + 1), order="F")
            dp = d.params(twin, ts)
            t0 = time.perf_counter()
            run_compiled(cp, cp.init_state(), native, d, d.init_state(dp), dp, 0, rec,
                         np.zeros(el.N_EV, np.int64), np.zeros(el.N_EV), np.zeros(el.N_EV))
            if rep > 0:
                best[key] = min(best[key], time.perf_counter() - t0)
            recs[key] = rec
    if not np.array_equal(recs["builtin"], recs["user"]):
        raise RuntimeError("bench: the user-registered DCA and the built-in DCA disagree")
    return {"builtin_s_per_step": best["builtin"] / ref.size, "user_s_per_step": best["user"] / ref.size}


def bench_python(steps: int) -> float:
    """Seconds per step of the same loop as plain Python (numba disabled in a child process)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", _CHILD, str(steps)], env=env, capture_output=True, text=True,
                         check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    return r["seconds"] / r["steps"]


def control_system(steps: int):
    """The stack twin under the DCA as a python-control discrete-time ``NonlinearIOSystem``.

    Returns ``(system, t, reference, x0)``: the system, its time vector [s], the DCA's
    charge reference [C] of the bench's 10 Hz sine and the initial state vector. The
    state vector is the loop's state (z, u, sliders, plays, sensor, drive state) flattened;
    its first entry is the first network state. The update function runs one sample of ``closed_loop``: compiled code in this
    process, plain Python in a process started with ``NUMBA_DISABLE_JIT=1`` (see
    :func:`bench_control_python`). Its constant arguments and scratch arrays are
    built once, so a step costs python-control's machinery, the copy of the state
    between python-control's flat vector and the loop's arrays, and one sample of the loop.
    Noise is off (a one-sample call would reseed the generator every step).
    """
    import control
    from ..engine.loop import closed_loop
    from ..engine.runner import loop_arguments
    from ..plant import electronics as el
    twin, drive, ref, ts = _stack_case(steps * 2.5e-5)
    cp = twin.compile(ts, drive.plant_config())
    st = cp.init_state()
    dp = drive.params(twin, ts)
    ds = drive.init_state(dp)
    parts = [st["z"], st["u"], st["hs"], st["shs"], st["xs"], ds]
    sizes = np.cumsum([0] + [p.size for p in parts])
    sample = np.zeros(1)
    args = loop_arguments(cp, st, sample, drive, ds, dp, -1, np.zeros((1, el.N_REC_BASE + 1), order="F"),
                          np.zeros(el.N_EV, np.int64), np.zeros(el.N_EV), np.zeros(el.N_EV))

    def updfcn(t, x, u, params):
        x = np.asarray(x, dtype=float)
        for i, arr in enumerate(parts):
            arr.reshape(-1)[:] = x[sizes[i]:sizes[i + 1]]
        sample[0] = float(u[0])
        closed_loop(*args)  # one sample, on the arrays in parts
        return np.concatenate([arr.reshape(-1) for arr in parts])

    def outfcn(t, x, u, params):
        return x[:1]

    sys_ = control.NonlinearIOSystem(updfcn, outfcn, inputs=1, outputs=1, states=int(sizes[-1]), dt=ts)
    native = drive.reference_from_displacement(twin, ref)
    x0 = np.concatenate([p.reshape(-1) for p in parts])
    return sys_, np.arange(native.size) * ts, native, x0


def bench_control(steps: int) -> float:
    """Seconds per step of python-control's input_output_response on the loop of :func:`control_system`."""
    import control
    sys_, t, native, x0 = control_system(steps)
    control.input_output_response(sys_, t[:10], native[:10], x0)
    t0 = time.perf_counter()
    control.input_output_response(sys_, t, native, x0)
    return (time.perf_counter() - t0) / native.size


def bench_control_python(steps: int) -> float:
    """Seconds per step of python-control running the loop's plain-Python step functions (child process)."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    code = f"import json; from piezohybrid.bench import bench_control; print(json.dumps(bench_control({int(steps)})))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(json.loads(out.stdout.strip().splitlines()[-1]))


def _best(fn, repeats: int = 3) -> float:
    """Best wall time of ``repeats`` calls of ``fn`` [s] (the machine may be shared)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_batch(members: int, steps: int) -> dict[str, float]:
    """Per member-step cost of one batch call against single simulate calls [s].

    End to end (plant compile per member included) for each batch kernel on one
    thread and on all, and the single runs; then the simulation alone (a prepared
    batch against single runs on plants compiled beforehand, each recording one
    signal), and the batch's set-up (``prepare_batch``) per member [s].
    """
    import numba

    import piezohybrid as ph
    from ..engine.batch import prepare_batch, run_prepared, simulate_batch
    from ..engine.runner import run_compiled
    from ..plant import electronics as el
    twin, drive, _, ts = _stack_case(steps * 2.5e-5)
    ref = 1e-5 * (1 - np.cos(2 * np.pi * 10.0 * np.arange(steps) * ts)) / 2
    pairs = [(twin.with_overrides({"sensing.sensing_resistor": 45.0 + 20.0 * i / members}), drive)
             for i in range(members)]
    for kernel in BATCH_KERNELS:
        simulate_batch(pairs[:2], ref[:50], reference_kind="displacement", kernel=kernel)
    n_threads = numba.get_num_threads()
    prep = prepare_batch(pairs, ref, reference_kind="displacement")
    n_single = min(members, 32)
    # the simulation alone: run_compiled on plants compiled beforehand, as the batch's run_prepared
    cases = []
    for tw, dr in pairs[:n_single]:
        cp = tw.compile(ts, dr.plant_config())
        cases.append((cp, dr, dr.params(tw, ts), dr.reference_from_displacement(tw, ref, ts)))
    rec = np.zeros((steps, 1), order="F")  # one recorded signal, as the batch records x_sensor only

    def singles_sim():
        for cp, dr, dp, native in cases:
            run_compiled(cp, cp.init_state(), native, dr, dr.init_state(dp), dp, 0, rec,
                         np.zeros(el.N_EV, np.int64), np.zeros(el.N_EV), np.zeros(el.N_EV))

    def on_threads(threads, fn):
        def run():
            numba.set_num_threads(threads)
            try:
                fn()
            finally:
                numba.set_num_threads(n_threads)
        return run

    # a controller sweep: one twin, 256 DCA gains (the plant is compiled once for all members)
    gains = [(twin, ph.drive.DCA(offset=0.0, gain_fraction=0.5 + 1.0 * i / members)) for i in range(members)]
    B, S = members * steps, n_single * steps
    timed = {"batch_setup_s_per_member": (lambda: prepare_batch(pairs, ref, reference_kind="displacement"), members),
             "single_s_per_member_step": (lambda: [ph.simulate(tw, dr, ref, reference_kind="displacement")
                                                   for tw, dr in pairs[:n_single]], S),
             "single_sim_s_per_member_step": (singles_sim, S),
             "batch_gain_sweep_s_per_member_step": (lambda: simulate_batch(gains, ref, reference_kind="displacement"), B),
             "single_gain_sweep_s_per_member_step": (lambda: [ph.simulate(tw, dr, ref, reference_kind="displacement")
                                                              for tw, dr in gains[:n_single]], S)}
    for threads in sorted({1, n_threads}):
        for kernel in BATCH_KERNELS:
            timed[f"batch_{kernel}_{threads}_threads_s_per_member_step"] = (on_threads(
                threads, lambda k=kernel: simulate_batch(pairs, ref, reference_kind="displacement", kernel=k)), B)
            timed[f"batch_{kernel}_{threads}_threads_sim_s_per_member_step"] = (on_threads(
                threads, lambda k=kernel: run_prepared(prep, k)), B)
    # every measurement once per round, in turns, each keeping its best: the machine's speed drifts over
    # seconds, and a ratio of two minima taken in different seconds would carry that drift
    best = dict.fromkeys(timed, np.inf)
    for _ in range(ROUNDS):
        for key, (fn, _) in timed.items():
            t0 = time.perf_counter()
            fn()
            best[key] = min(best[key], time.perf_counter() - t0)
    return {key: best[key] / per for key, (_, per) in timed.items()}


def bench_cold_start() -> float:
    """Wall time of a fresh process that imports piezohybrid and runs 1000 cached steps [s]."""
    subprocess.run([sys.executable, "-c", _CHILD, "1000"], capture_output=True, text=True, check=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", _CHILD, "1000"], capture_output=True, text=True, check=True)
    return time.perf_counter() - t0


def bench_fused(duration: float, repeats: int = 3) -> dict[str, float]:
    """Kernel time per step [s] of the fused DCA (semi-linear charge model in the loop) and of the plain DCA.

    The model is fitted on a 0.5 s chirp under voltage drive, 40 epochs: enough to stay bounded in the
    loop (a model fitted for 5 epochs diverges there, and NaN arithmetic doubles the step's cost); its
    structure sets the timing. Both drives follow the ch5 10 Hz sine on the stack twin at Ts = 1e-4 s.
    """
    from ..drive import DCA, FusedDCA, VoltageDrive
    from .. import signals as sg
    from ..engine.runner import run_compiled, simulate
    from ..ident.narx import NarxModel
    from ..ident.regressors import NarxSpec
    from ..ident.semilinear import SemiLinearANN
    from ..plant import electronics as el
    from ..plant.twin import Twin
    ts = 1e-4
    twin = Twin("nec-ae0505d44h40")
    v = sg.chirp(0.5, ts, 1.0, 100.0, 20.0, offset=15.0)
    res = simulate(twin, VoltageDrive(), v, ts=ts, seed=None)
    vp = twin.value("amplifier.gain") * np.concatenate(([0.0], res["dac"][:-1])) - res["vs_meas"]
    q = np.cumsum(res["vs_meas"]) * ts / twin.derived()["r_total"]
    model = NarxModel(NarxSpec(input_lags=2, output_lags=2, delay=0),
                      SemiLinearANN(n_sigmoid=4, n_linear=1, max_epochs=40, seed=0), dt=ts).fit(vp, q)
    model.set_signals("v_piezo", "V", "charge", "C")
    x = sg.sine(duration, ts, 10.0, 5e-6, offset=5e-6, phase=-np.pi / 2)
    out = {}
    for name, drive in (("dca", DCA()), ("fused", FusedDCA(model, 0.999))):
        native = drive.reference_from_displacement(twin, x, ts)
        cp = twin.compile(ts, drive.plant_config())
        simulate(twin, drive, native[:100], ts=ts, compiled=cp)  # compile or load the cache
        rec = np.zeros((x.size, el.N_REC_BASE + len(cp.mode_names)), order="F")
        best = np.inf
        for _ in range(repeats):
            st = cp.init_state()
            dp = drive.params(twin, ts)
            t0 = time.perf_counter()
            run_compiled(cp, st, native, drive, drive.init_state(dp), dp, 0, rec, np.zeros(el.N_EV, np.int64),
                         np.zeros(el.N_EV), np.zeros(el.N_EV))
            best = min(best, time.perf_counter() - t0)
        out[f"{name}_s_per_step"] = best / x.size
    return out


#: Steps of :func:`run_bench` as its progress counts them: the first compiled run, four measurements in
#: each of the ROUNDS rounds, then the user drive, the batch, the fused drive and the cold start.
BENCH_STEPS = 1 + 4 * ROUNDS + 4


def run_bench(quick: bool = False, progress=None) -> dict:
    """All measurements, their ratios, and whether each target is met.

    ``progress``: None (nothing), a mode of :class:`piezohybrid.report.progress.Progress` ("auto", "bar",
    "lines", "quiet") or an object with ``step(label)``: one step per measurement (``BENCH_STEPS``), on
    stderr, between the timed runs (never inside one).
    """
    import numba

    from ..report.progress import Progress
    own = isinstance(progress, str)
    bar = Progress(BENCH_STEPS, "bench", progress) if own else progress

    def done(label: str) -> None:
        if bar is not None:
            bar.step(label)
    try:
        # the machine may be shared and its speed drifts over seconds: the compiled loop and its
        # peers are measured in turns, three rounds, and each keeps its best
        comp = bench_compiled(1.0 if quick else 10.0)
        done("compiled loop and hand-written loop")
        py = ctl = ctl_overhead = np.inf
        for r in range(1, ROUNDS + 1):
            again = bench_compiled(0.25 if quick else 1.0)
            comp = {k: min(v, again[k]) if k != "simulated_s" else v for k, v in comp.items()}
            done(f"round {r}/{ROUNDS}: compiled loop")
            py = min(py, bench_python(500 if quick else 2000))
            done(f"round {r}/{ROUNDS}: plain Python")
            ctl = min(ctl, bench_control_python(100 if quick else 500))
            done(f"round {r}/{ROUNDS}: python-control, plain-Python update")
            ctl_overhead = min(ctl_overhead, bench_control(200 if quick else 1000))
            done(f"round {r}/{ROUNDS}: python-control, compiled update")
        user = bench_user_drive(0.25 if quick else 1.0)
        done("user-registered drive")
        batch = bench_batch(64 if quick else 256, 400 if quick else 8000)
        done("batch")
        fused = bench_fused(0.5 if quick else 2.0)
        done("fused drive")
        cold = bench_cold_start()
        done("cold start")
    finally:
        if own:
            bar.close()
    k = comp["kernel_s_per_step"]
    e2e_step = comp["simulate_s_per_step"]
    # the ratios compare like with like: plain Python and python-control are timed end to end
    # (simulate, input_output_response), so they are set against the compiled simulate end to end
    res = {"compiled_kernel_ns_per_step": k * 1e9, "compiled_simulate_ns_per_step": e2e_step * 1e9,
           "plain_python_us_per_step": py * 1e6, "python_control_us_per_step": ctl * 1e6,
           "python_control_overhead_us_per_step": ctl_overhead * 1e6,
           "compiled_vs_python": py / e2e_step, "compiled_vs_control_per_step": ctl / e2e_step,
           "compiled_kernel_vs_python": py / k, "compiled_kernel_vs_control_per_step": ctl / k,
           "compiled_vs_control_overhead_per_step": ctl_overhead / e2e_step,
           "real_time_factor": 2.5e-5 / comp["simulate_s_per_step"],
           "real_time_factor_kernel": 2.5e-5 / k,
           "handwritten_loop_ns_per_step": comp["handwritten_s_per_step"] * 1e9,
           "real_time_factor_handwritten_loop": 2.5e-5 / comp["handwritten_s_per_step"],
           "engine_kernel_vs_handwritten_loop": k / comp["handwritten_s_per_step"],
           "user_drive_ns_per_step": user["user_s_per_step"] * 1e9,
           "builtin_drive_ns_per_step": user["builtin_s_per_step"] * 1e9,
           "user_drive_vs_builtin": user["user_s_per_step"] / user["builtin_s_per_step"],
           **{f"{key.replace('_s_per_member_step', '')}_ns_per_member_step": v * 1e9 for key, v in batch.items()
              if key.endswith("_s_per_member_step")},
           "batch_setup_ms_per_member": batch["batch_setup_s_per_member"] * 1e3,
           "cold_start_s": cold,
           "fused_semilinear_ns_per_step": fused["fused_s_per_step"] * 1e9,
           "dca_ch5_ns_per_step": fused["dca_s_per_step"] * 1e9,
           "fused_vs_dca_per_step": fused["fused_s_per_step"] / fused["dca_s_per_step"]}
    n_all = numba.get_num_threads()  # bench_batch times one thread and this many

    def best_kernel(threads: int, sim: bool) -> float:
        tag = "_sim_s_per_member_step" if sim else "_s_per_member_step"
        return min(batch[f"batch_{kern}_{threads}_threads{tag}"] for kern in BATCH_KERNELS)
    # the targets are on one core; all cores (n_all numba threads) must be faster still
    res["batch_vs_single_per_member_step"] = batch["single_s_per_member_step"] / best_kernel(1, False)
    res["batch_vs_single_simulation_only_per_member_step"] = batch["single_sim_s_per_member_step"] / best_kernel(1, True)
    res["batch_vs_single_all_cores_per_member_step"] = batch["single_s_per_member_step"] / best_kernel(n_all, False)
    res["batch_vs_single_simulation_only_all_cores"] = batch["single_sim_s_per_member_step"] / best_kernel(n_all, True)
    res["batch_all_cores_vs_one_core"] = best_kernel(1, False) / best_kernel(n_all, False)
    res["batch_vs_single_gain_sweep"] = (batch["single_gain_sweep_s_per_member_step"]
                                         / batch["batch_gain_sweep_s_per_member_step"])
    # the 3x target counts as met only if both the end-to-end and the simulation-only ratio on one core reach it
    res["batch_vs_single_target_ratio"] = min(res["batch_vs_single_per_member_step"],
                                              res["batch_vs_single_simulation_only_per_member_step"])
    checked = {"batch_vs_single_per_member_step": "batch_vs_single_target_ratio"}
    targets = {name: (res[checked.get(name, name)] >= goal if name not in AT_MOST else res[name] <= goal)
               for name, goal in TARGETS.items()}
    # "faster still on all cores" is strict, and cannot be judged with one thread (None: not measurable)
    targets["batch_all_cores_vs_one_core"] = (None if n_all == 1 else
                                              res["batch_all_cores_vs_one_core"] > TARGETS["batch_all_cores_vs_one_core"])
    return {"results": res, "targets": targets, "goals": TARGETS,
            "setup": {"model": "nec-ae0505d44h40, every mechanism on, DCA, 40 kHz", "quick": quick,
                      "cpu_count": os.cpu_count(), "batch_members": 64 if quick else 256,
                      "batch_steps": 400 if quick else 8000}}
