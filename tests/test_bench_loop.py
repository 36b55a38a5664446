"""The bench's hand-written stack/DCA loop equals the engine bit for bit (the bench relies on it)."""
import numpy as np
import pytest

import piezohybrid as ph
from piezohybrid.bench.hand_loop import run_stack_dca, supported
from piezohybrid.engine.runner import run_compiled
from piezohybrid.plant import electronics as el

STACK = "nec-ae0505d44h40"


def _both(twin, drive, ref_m, seed):
    ts = twin.sample_time
    cp = twin.compile(ts, drive.plant_config())
    assert supported(cp, drive)
    native = drive.reference_from_displacement(twin, ref_m)
    n = native.size
    dp = drive.params(twin, ts)
    st_e = cp.init_state()
    rec_e = np.zeros((n, el.N_REC_BASE + 1), order="F")
    ev_e = np.zeros(el.N_EV, np.int64)
    run_compiled(cp, st_e, native, drive, drive.init_state(dp), dp, seed, rec_e, ev_e, np.zeros(el.N_EV),
                 np.zeros(el.N_EV))
    st_h = cp.init_state()
    rec_h = np.zeros((n, el.N_REC_BASE + 1))
    ev_h = np.zeros(el.N_EV, np.int64)
    run_stack_dca(cp, st_h, native, drive.init_state(dp), dp, seed, rec_h, ev_h)
    return rec_e, rec_h, ev_e, ev_h, st_e, st_h


@pytest.mark.parametrize("seed", [0, 7, -1])
def test_hand_written_loop_equals_the_engine(seed):
    twin = ph.Twin(STACK)
    ts = twin.sample_time
    t = np.arange(4000) * ts
    ref = 5e-6 * (1 + np.sin(2 * np.pi * 20.0 * t))
    rec_e, rec_h, ev_e, ev_h, st_e, st_h = _both(twin, ph.drive.DCA(offset=0.0), ref, seed)
    assert np.array_equal(rec_e, rec_h)
    for key in ("z", "u", "hs", "shs", "xs"):
        assert np.array_equal(st_e[key], st_h[key]), key
    assert np.ptp(rec_e[:, el.REC_X]) > 5e-6  # the loop followed the reference


def test_hand_written_loop_counts_the_engines_clamps():
    # a reference below the stroke's zero drives the amplifier input into its -2 V limit
    twin = ph.Twin(STACK)
    t = np.arange(3000) * twin.sample_time
    ref = 6e-6 * np.sin(2 * np.pi * 30.0 * t) - 2e-6
    rec_e, rec_h, ev_e, ev_h, *_ = _both(twin, ph.drive.DCA(offset=0.0), ref, 1)
    assert ev_e[el.EV_AMP_INPUT] > 0
    for kind in (el.EV_ADC_CLIP, el.EV_DAC_CLIP, el.EV_AMP_INPUT, el.EV_RAIL, el.EV_NEAR_RAIL):
        assert ev_e[kind] == ev_h[kind], kind
    assert np.array_equal(rec_e, rec_h)


def test_supported_only_for_the_stack_under_the_dca():
    stack = ph.Twin(STACK)
    cp = stack.compile(stack.sample_time, ph.drive.DCA().plant_config())
    assert not supported(cp, ph.drive.VoltageDrive())
    late = ph.drive.DCA(adc_timing="after_update")
    assert not supported(stack.compile(stack.sample_time, late.plant_config()), late)
    tube = ph.Twin("pi-pt130.24")
    assert not supported(tube.compile(tube.sample_time, ph.drive.DCA().plant_config()), ph.drive.DCA())
