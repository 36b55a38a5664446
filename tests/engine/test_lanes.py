"""Tests of the member-innermost batch kernel (engine/lanes.py) against the per-member kernel.

Independent expectation: ``kernel="members"`` runs ``loop.closed_loop`` (itself
tested against its plain-Python form and against single ``simulate`` runs) once
per member; the lanes kernel is a separate implementation of the same loop that
must reproduce it bit for bit, member by member, with noise off and on (each
member its own stream), on member counts that do and do not fill whole blocks,
through every branch of the loop: DCA before and after the DAC update, a
current-limited voltage drive (the masked re-solve), a current-source drive
(charge amplifier), the four-electrode tube; event counts per member included.
"""
import numpy as np
import pytest

from piezohybrid import Twin, signals
from piezohybrid.drive import DCA, ChargeAmplifier, VoltageDrive
from piezohybrid.engine import lanes
from piezohybrid.engine.batch import simulate_batch
from piezohybrid.errors import PiezoValueError
from piezohybrid.plant import electronics as el

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"


def _both(members, ref, **kw):
    a = simulate_batch(members, ref, kernel="members", record=el.REC_NAMES, **kw)
    b = simulate_batch(members, ref, kernel="lanes", record=el.REC_NAMES, **kw)
    return a, b


def _assert_identical(a, b):
    for name in el.REC_NAMES:
        np.testing.assert_array_equal(b.signals[name], a.signals[name], err_msg=name)
    np.testing.assert_array_equal(b.event_counts, a.event_counts)


@pytest.fixture(scope="module")
def stack():
    return Twin(STACK)


@pytest.mark.parametrize("seed", [None, 3])
@pytest.mark.parametrize("timing", ["before_update", "after_update"])
def test_dca_plant_sweep_equals_the_per_member_kernel(stack, seed, timing):
    ts = stack.sample_time
    ref = signals.sine(0.01, ts, 100.0, 3e-6, offset=3e-6)          # starts with a step: ADC and DAC clip
    rs = np.linspace(40.0, 90.0, 11)                                 # 11 members: one full block and a padded one
    members = [(stack.with_overrides({"sensing.sensing_resistor": r}), DCA(adc_timing=timing)) for r in rs]
    a, b = _both(members, ref, reference_kind="displacement", seed=seed)
    _assert_identical(a, b)
    counts = [b.events(m).get("adc_clip", 0) for m in range(len(rs))]
    assert counts[0] > 0 and len(set(counts)) > 1                    # the events really are per member
    assert not np.array_equal(b.signals["vs_meas"][0], b.signals["vs_meas"][-1])


def test_current_limited_voltage_drive_equals_the_per_member_kernel(stack):
    ts = stack.sample_time
    v = np.linspace(0.0, 90.0, 300)
    members = [(stack.with_overrides({"amplifier.current_peak_max": p, "amplifier.current_average_max": 0.8 * p}),
                VoltageDrive()) for p in (0.03, 0.05, 0.08, 10.0)]
    a, b = _both(members, v, seed=1)
    _assert_identical(a, b)
    limited = [b.events(m).get("current_limit", 0) for m in range(len(members))]
    assert limited[0] > 0 and limited[-1] == 0                       # the re-solve ran for some members only
    assert b.time[1] == pytest.approx(ts)


def test_current_source_drive_equals_the_per_member_kernel(stack):
    members = [(stack, ChargeAmplifier(c, r2=1e5, r1=1e5)) for c in (5e-6, 10e-6, 20e-6)]
    a, b = _both(members, np.linspace(0.0, 2.0, 300), seed=2)
    _assert_identical(a, b)


def test_tube_with_four_electrodes_equals_the_per_member_kernel():
    tube = Twin(TUBE)
    ts = tube.sample_time
    members = [(tube, DCA(gain_fraction=g)) for g in (0.3, 0.6, 0.9)]
    ref = tube.charge_per_metre * signals.sine(300 * ts, ts, 50.0, 3e-6)
    a, b = _both(members, ref, seed=4)
    _assert_identical(a, b)


def test_block_layout_round_trip():
    a = np.arange(2 * lanes.LANES * 3 * 5, dtype=float).reshape(2 * lanes.LANES, 3, 5)
    inner = lanes.to_lanes(a, True)
    assert inner.shape == (2, 3, 5, lanes.LANES)
    assert inner[1, 2, 4, 3] == a[lanes.LANES + 3, 2, 4]
    np.testing.assert_array_equal(lanes.from_lanes(inner), a)
    major = lanes.to_lanes(a, False)
    assert major.shape == (2, lanes.LANES, 3, 5)
    assert major[1, 3, 2, 4] == a[lanes.LANES + 3, 2, 4]


def test_non_uniform_structure_falls_back_or_is_an_error_with_lanes(stack):
    ts = stack.sample_time
    ref = signals.sine(0.005, ts, 100.0, 1e-6, offset=1e-6)
    members = [(stack, DCA()), (stack.with_overrides({"controller.substeps": 2}), DCA())]
    auto = simulate_batch(members, ref, reference_kind="displacement", seed=None, record=("x",))
    per = simulate_batch(members, ref, reference_kind="displacement", seed=None, record=("x",), kernel="members")
    np.testing.assert_array_equal(auto.signals["x"], per.signals["x"])
    with pytest.raises(PiezoValueError, match="kernel"):
        simulate_batch(members, ref, reference_kind="displacement", kernel="lanes")
    with pytest.raises(PiezoValueError, match="kernel"):
        simulate_batch(members, ref, kernel="vector")
