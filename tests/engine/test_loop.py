"""Tests of the compiled closed loop (engine/loop.py) through simulate().

Independent expectations: ch3 eq 10 (analysis.dca.closed_loop, simulated with
python-control) for the DCA on an ideal capacitor at both ADC timings (the
before-update form, eq 10 with k -> a k, and the delivered/measured charge
ratios are derived in the docstrings below); the compiled loop against its own
plain-Python form (numba's ``.py_func``); sub-step convergence; continuation of
a run; and charge-drive linearity (x linear in the core charge, hysteresis on
the charge side only).
"""
import control
import numpy as np
import pytest

from piezohybrid import Twin, metrics, signals, simulate
from piezohybrid.analysis import dca as adca
from piezohybrid.drive import DCA, CapacitorInsertion, ChargeAmplifier, VoltageDrive
from piezohybrid.engine import loop, runner
from piezohybrid.plant import electronics as el
from piezohybrid.plant.twin import MECHANISMS

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"
TS40K = 1.0 / 40e3
IDEAL_SENSING = {"sensing.sensing_resistor": 100.0, "sensing.protection_resistor": 0.0,
                 "sensing.adc_input_resistance": 1e15}


def approx(value, rel=1e-12, abs=0.0):
    """pytest.approx without its default 1e-12 absolute tolerance (SI charges and lengths are tiny)."""
    return pytest.approx(value, rel=rel, abs=abs)


def _charge_reference(n, ts):
    """Steps and a 200 Hz sine [C]; small enough that no ADC, DAC or current limit is reached."""
    t = np.arange(n) * ts
    q = np.zeros(n)
    q[100:] = 3e-6
    q[800:] = 5e-6
    q[1300:] = 2e-6
    return q + 1e-6 * np.sin(2 * np.pi * 200.0 * t)


# --------------------------------------------------------------------------- DCA on an ideal capacitor: ch3 eq 10

def _dca_on_ideal_capacitor(timing, overrides, n=2000, ts=TS40K):
    twin = Twin(STACK, overrides=overrides).ideal_capacitor()
    drive = DCA(adc_timing=timing, gain_fraction=0.5)
    q = _charge_reference(n, ts)
    res = simulate(twin, drive, q, ts=ts, seed=None)
    assert not res.events
    return twin, drive, q, res


def _eq10(c, r, ts, k, q):
    g = adca.closed_loop(c, r, ts, k)
    return control.forced_response(g, T=np.arange(q.size) * ts, U=q).outputs


@pytest.mark.parametrize("timing", ["after_update", "before_update"])
def test_dca_measured_charge_follows_ch3_eq10(timing):
    """after_update: V_s is sampled just after the DAC update, q_m(n+1) = (a - b) q_m(n) + b q_d(n), eq 10.

    before_update: the sample taken just before the update is a times the post-update current
    (i(t_n-) = a i(t_(n-1)+) on an RC), so the loop is eq 10 with k replaced by a k.
    """
    ov = {**IDEAL_SENSING, "amplifier.output_resistance": 0.0}
    twin, drive, q, res = _dca_on_ideal_capacitor(timing, ov)
    d = twin.derived()
    c, r, ts = d["c_free"], d["r_total"], TS40K
    k = drive.gain(twin, ts)
    a = adca.pole_coefficient(c, r, ts)
    y = _eq10(c, r, ts, k if timing == "after_update" else a * k, q)
    m = res["drive_aux"]
    assert np.max(np.abs(m - y)) <= 1e-9 * np.max(np.abs(y))
    # the other timing's formula is clearly wrong, so the check can fail
    y_other = _eq10(c, r, ts, a * k if timing == "after_update" else k, q)
    assert np.max(np.abs(m - y_other)) > 1e-3 * np.max(np.abs(y))


@pytest.mark.parametrize("timing", ["after_update", "before_update"])
def test_dca_delivered_charge_is_the_measured_charge_times_rc_factor(timing):
    """Over each sample the RC current decays from i(t_n+) to a i(t_n+), delivering R C (1 - a) i(t_n+);
    the DSP adds Ts i(t_n+) (after update) or Ts a i(t_n+) (before update). So
    q_delivered = q_measured C R (1 - a)/Ts, divided by a for the before-update timing."""
    ov = {**IDEAL_SENSING, "amplifier.output_resistance": 0.0}
    twin, _, _, res = _dca_on_ideal_capacitor(timing, ov)
    d = twin.derived()
    c, r = d["c_free"], d["r_series"]
    a = np.exp(-TS40K / (r * c))
    factor = c * r * (1 - a) / TS40K / (1.0 if timing == "after_update" else a)
    m, qd = res["drive_aux"], res["q_delivered"]
    assert np.max(np.abs(qd - factor * m)) <= 1e-9 * np.max(np.abs(qd))
    assert abs(factor - 1.0) > 0.02          # the factor is not trivially 1 here
    # no leakage on the ideal capacitor: every delivered coulomb stays on the core
    np.testing.assert_allclose(res["q_core"], qd, rtol=1e-9, atol=1e-12 * np.max(np.abs(qd)))


@pytest.mark.parametrize("timing", ["after_update", "before_update"])
def test_dca_eq10_resistance_is_the_whole_series_path(timing):
    """With the preset's amplifier output resistance R_o the RC is (R_T + R_o) C: eq 10 holds exactly with
    R = R_T + R_o in a and b (the integrator still divides by R_T), and not with R_T alone."""
    twin, drive, q, res = _dca_on_ideal_capacitor(timing, dict(IDEAL_SENSING))
    d = twin.derived()
    assert d["r_series"] > d["r_total"]
    c, ts = d["c_free"], TS40K
    k = drive.gain(twin, ts)
    m = res["drive_aux"]
    errs = {}
    for name, r in (("series", d["r_series"]), ("r_total", d["r_total"])):
        a = np.exp(-ts / (r * c))
        y = _eq10(c, r, ts, k if timing == "after_update" else a * k, q)
        errs[name] = np.max(np.abs(m - y)) / np.max(np.abs(y))
    assert errs["series"] <= 1e-9
    assert errs["r_total"] > 1e-4


# --------------------------------------------------------------------------- compiled == plain Python

def _run_both(monkeypatch, twin, drive, ref, seed, ts=None):
    """simulate() with the compiled loop, then with numba's plain-Python ``closed_loop.py_func`` patched in."""
    fast = simulate(twin, drive, ref, ts=ts, seed=seed)
    calls = []

    def plain(*args, **kwargs):
        calls.append(1)
        return loop.closed_loop.py_func(*args, **kwargs)

    with monkeypatch.context() as mp:
        mp.setattr(runner, "closed_loop", plain)
        slow = simulate(twin, drive, ref, ts=ts, seed=seed)
    assert calls == [1]          # the plain-Python loop really ran
    return fast, slow


def _assert_same_signals(fast, slow):
    """Equal to 1e-12 of each signal's scale (y and z of the tube, rounding-level zeros, on the scale of x)."""
    assert fast.names == slow.names
    for name in fast.names:
        scale = np.max(np.abs(fast["x" if name in ("y", "z") else name]))
        np.testing.assert_allclose(slow[name], fast[name], rtol=1e-12, atol=1e-12 * scale, err_msg=name)


def _cases():
    stack = Twin(STACK)
    ts = stack.sample_time
    n = 240
    q = stack.charge_per_metre * signals.sine(n * ts, ts, 200.0, 3e-6, offset=3e-6)   # starts with a step
    limited = Twin(STACK, overrides={"amplifier.current_peak_max": 0.05, "amplifier.current_average_max": 0.04})
    tube = Twin(TUBE)
    tts = tube.sample_time
    return [
        pytest.param(stack, DCA(), q, id="stack-dca"),
        pytest.param(stack, DCA(adc_timing="after_update"), q, id="stack-dca-after"),
        pytest.param(limited, VoltageDrive(), np.linspace(0.0, 90.0, n), id="stack-voltage-current-limit"),
        pytest.param(stack, ChargeAmplifier(10e-6, r2=1e5, r1=1e5), np.linspace(0.0, 2.0, n), id="stack-chargeamp"),
        pytest.param(tube, DCA(), tube.charge_per_metre * signals.sine(n * tts, tts, 50.0, 3e-6), id="tube-dca"),
    ]


@pytest.mark.parametrize("twin, drive, ref", _cases())
def test_compiled_loop_equals_its_plain_python_form_without_noise(monkeypatch, twin, drive, ref):
    fast, slow = _run_both(monkeypatch, twin, drive, ref, seed=None)
    _assert_same_signals(fast, slow)
    assert [(e.kind, e.count, e.time_first) for e in fast.events] == \
           [(e.kind, e.count, e.time_first) for e in slow.events]
    for a, b in zip(fast.events, slow.events):
        assert b.extreme == approx(a.extreme, rel=1e-12)


def test_compiled_loop_equals_plain_python_with_noise(monkeypatch):
    """The generator state is passed in explicitly, so even the noisy run is reproduced."""
    twin = Twin(STACK)
    ts = twin.sample_time
    q = twin.charge_per_metre * signals.sine(200 * ts, ts, 200.0, 3e-6)
    fast, slow = _run_both(monkeypatch, twin, DCA(), q, seed=7)
    _assert_same_signals(fast, slow)
    other = simulate(twin, DCA(), q, seed=8)
    assert not np.array_equal(other["vs_meas"], fast["vs_meas"])          # the seed matters


def test_seed_none_switches_every_noise_source_off():
    twin = Twin(STACK)
    v = signals.sine(0.01, TS40K, 100.0, 20.0, offset=30.0)
    a = simulate(twin, VoltageDrive(), v, seed=None)
    b = simulate(twin.with_mechanisms(noise=False), VoltageDrive(), v, seed=3)
    for name in ("x", "vs_meas", "x_sensor", "current"):
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# --------------------------------------------------------------------------- continuation of a run

def _run_in_parts(twin, drive, ref, parts):
    ts = twin.sample_time
    cp = twin.compile(ts, drive.plant_config())
    dp = drive.params(twin, cp.ts)
    ds = drive.init_state(dp)
    st = cp.init_state()
    recs = []
    for part in np.array_split(ref, parts):
        rec = np.zeros((part.size, el.N_REC_BASE + len(cp.mode_names)))
        evc, evf, eve = np.zeros(el.N_EV, dtype=np.int64), np.zeros(el.N_EV), np.zeros(el.N_EV)
        runner.run_compiled(cp, st, np.ascontiguousarray(part), drive, ds, dp, -1, rec, evc, evf, eve)
        recs.append(rec)
    return np.vstack(recs)


def test_a_run_can_be_continued_before_update_timing():
    twin = Twin(STACK)
    ts = twin.sample_time
    q = twin.charge_per_metre * signals.sine(0.05, ts, 50.0, 3e-6, offset=3e-6, phase=-np.pi / 2)
    np.testing.assert_array_equal(_run_in_parts(twin, DCA(), q, 2), _run_in_parts(twin, DCA(), q, 1))


def test_a_run_can_be_continued_after_update_timing():
    twin = Twin(STACK)
    ts = twin.sample_time
    q = twin.charge_per_metre * signals.sine(0.05, ts, 50.0, 3e-6, offset=3e-6, phase=-np.pi / 2)
    drive = DCA(adc_timing="after_update")
    whole, parts = _run_in_parts(twin, drive, q, 1), _run_in_parts(twin, drive, q, 2)
    np.testing.assert_allclose(parts, whole, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- sub-step convergence

def _x_with_substeps(drive, ref, n_sub, kind="native"):
    twin = Twin(STACK, overrides={"controller.substeps": n_sub})
    return simulate(twin, drive, ref, reference_kind=kind, seed=None)["x"]


def test_voltage_drive_is_converged_in_substeps():
    v = signals.sine(0.2, TS40K, 10.0, 40.0, offset=40.0, phase=-np.pi / 2)
    x1, x8 = _x_with_substeps(VoltageDrive(), v, 1), _x_with_substeps(VoltageDrive(), v, 8)
    assert np.max(np.abs(x1 - x8)) < 0.005 * np.ptp(x8)


def test_dca_is_converged_in_substeps():
    xr = signals.sine(0.2, TS40K, 10.0, 4e-6, offset=4e-6, phase=-np.pi / 2)
    x1 = _x_with_substeps(DCA(), xr, 1, "displacement")
    x32 = _x_with_substeps(DCA(), xr, 32, "displacement")
    assert np.max(np.abs(x1 - x32)) < 0.005 * np.ptp(x32)


def test_dca_substep_error_is_small_at_one_substep():
    """The trapezoidal v_h makes one sub-step (the preset default) converged to 0.1 % of range under the DCA
    (the first-order scheme it replaced was 1.9 % off)."""
    xr = signals.sine(0.2, TS40K, 10.0, 4e-6, offset=4e-6, phase=-np.pi / 2)
    ref = _x_with_substeps(DCA(), xr, 32, "displacement")
    err1 = np.max(np.abs(_x_with_substeps(DCA(), xr, 1, "displacement") - ref))
    assert err1 < 1e-3 * np.ptp(ref)


# --------------------------------------------------------------------------- charge-drive linearity

def test_dca_removes_most_of_the_hysteresis_of_the_full_stack():
    twin = Twin(STACK)
    ts = twin.sample_time
    n = int(0.3 / ts)
    xr = 5.77e-6 * (1.0 - np.cos(2 * np.pi * 10.0 * np.arange(n) * ts))     # 10 Hz, 11.54 um range
    h = {}
    for drive in (VoltageDrive(), DCA()):
        res = simulate(twin, drive, xr, reference_kind="displacement", seed=1)
        s = slice(n // 3, None)
        h[drive.name] = metrics.max_hysteresis_pct(res["native_reference"][s], res["x"][s])
    assert h["voltage"] > 5.0
    assert h["dca"] < 0.25 * h["voltage"]


def _hysteresis_only_twin():
    return Twin(STACK).with_mechanisms(**{m: m in ("hysteresis", "coupling") for m in MECHANISMS})


@pytest.mark.parametrize("drive, amp", [
    (VoltageDrive(), 40.0),
    (DCA(), 5e-6),
    (CapacitorInsertion(10e-6), 50.0),
    (ChargeAmplifier(10e-6), 5.0),
], ids=["voltage", "dca", "capins", "chargeamp"])
def test_displacement_is_linear_in_core_charge_when_only_hysteresis_is_on(drive, amp):
    """Hysteresis sits on the charge side (v = v_h(q) + v_p): x is linear in q whatever the drive.

    x = q / charge_per_metre - tau dq/dt: the only departure is the mechanics' lag (tau = b/k_eff for a
    smooth charge, a little more when ZOH voltage steps ring the 34 kHz mode), fitted here; what is left
    (any hysteresis between q and x) must be below 1e-6 of the range.
    """
    twin = _hysteresis_only_twin()
    ts = 1e-4
    ref = amp * (1.0 - np.cos(2 * np.pi * 0.5 * signals.time_vector(2.0, ts)))
    kind = "displacement" if isinstance(drive, DCA) else "native"
    res = simulate(twin, drive, ref, reference_kind=kind, ts=ts, seed=None)
    assert not res.events
    x, q = res["x"], res["q_core"]
    dq = np.gradient(q, ts)
    basis = np.column_stack([q, dq])[5:]
    (slope, lag), *_ = np.linalg.lstsq(basis, x[5:], rcond=None)
    assert np.max(np.abs(x[5:] - basis @ [slope, lag])) < 1e-6 * np.ptp(x)
    assert slope * twin.charge_per_metre == approx(1.0, rel=1e-6)
    assert 0.0 < -lag * twin.charge_per_metre < 2e-6          # a lag of about a microsecond at most
    assert np.max(np.abs(x - q / twin.charge_per_metre)) < 5e-6 * np.ptp(x)
    if isinstance(drive, VoltageDrive):
        assert metrics.max_hysteresis_pct(ref, x) > 5.0     # while x against the voltage is a wide loop
