"""Tests of the loop's shape tag (engine/shape.py): the facts a compiled loop is specialised on.

Independent expectation: the loop compiled for a plant's shape (its facts constants) and the
loop compiled for the open shape (every fact read from the arrays at run time) do the same
arithmetic, so their records and events agree bit for bit, on every branch the facts select:
one and several electrodes, one and several sub-steps, voltage and current source, V_s before
and after the DAC update, the current-limit re-solve.
"""
import numpy as np
import pytest

from piezohybrid import Twin, signals, simulate, simulate_batch
from piezohybrid.drive import DCA
from piezohybrid.engine import loop, runner
from piezohybrid.engine.shape import ANY_SHAPE, LoopShape, shape_of
from piezohybrid.errors import PiezoValueError
from piezohybrid.plant import electronics as el
from test_loop import _cases as loop_cases

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"


#: the shape each of the loop tests' cases gets (None: the tube, whose electrode count is checked below)
_EXPECTED = {"stack-dca": LoopShape(1, 1, False, False), "stack-dca-after": LoopShape(1, 1, False, True),
             "stack-voltage-current-limit": LoopShape(1, 1, False, False),
             "stack-chargeamp": LoopShape(1, 1, True, False), "tube-dca": None}


def _cases():
    """test_loop's cases (stack DCA at both timings, the current-limit re-solve, the charge amplifier, the tube)
    with their expected shapes, and the stack with 3 sub-steps."""
    cases = {p.id: p for p in loop_cases()}
    q = cases["stack-dca"].values[2]
    substeps = Twin(STACK, overrides={"controller.substeps": 3})
    return ([pytest.param(*p.values, _EXPECTED[k], id=k) for k, p in cases.items()]
            + [pytest.param(substeps, DCA(), q, LoopShape(1, None, False, False), id="stack-dca-substeps")])


def _run(cp, drive, twin, ref, shape):
    """The loop on a fresh state with ``shape`` in place of the plant's own; (record, events)."""
    dp = drive.params(twin, cp.ts)
    rec = np.zeros((ref.size, el.N_REC_BASE + len(cp.mode_names)), order="F")
    ev = (np.zeros(el.N_EV, np.int64), np.zeros(el.N_EV), np.zeros(el.N_EV))
    args = list(runner.loop_arguments(cp, cp.init_state(), np.ascontiguousarray(ref, dtype=float), drive,
                                      drive.init_state(dp), dp, 3, rec, *ev))
    own = args[1]
    args[1] = shape
    loop.closed_loop(*args)
    return own, rec, ev


@pytest.mark.parametrize("twin, drive, ref, expected", _cases())
def test_fixed_shape_equals_open_shape_bit_for_bit(twin, drive, ref, expected):
    cp = twin.compile(None, drive.plant_config())
    own, rec_fixed, ev_fixed = _run(cp, drive, twin, ref, shape_of(cp.eidx, cp.elec))
    _, rec_open, ev_open = _run(cp, drive, twin, ref, ANY_SHAPE)
    if expected is not None:
        assert own == expected
    else:   # the tube: its electrode count, fixed
        assert own.electrodes == cp.eidx.shape[0] > 1
    assert np.array_equal(rec_fixed, rec_open)
    for a, b in zip(ev_fixed, ev_open):
        assert np.array_equal(a, b)
    assert np.any(rec_fixed[:, el.REC_X] != 0.0)


def test_a_sensing_electrode_other_than_the_first_is_read_from_the_arrays():
    """Every preset senses electrode 0; a plant that senses electrode 2 runs the same with its shape fixed
    (E = 4) as open: the sensing electrode is a constant only where E = 1."""
    twin = Twin(TUBE)
    drive = DCA()
    cp = twin.compile(None, drive.plant_config())
    cp.elec[el.EL_SENSE_E] = 2.0
    ts = cp.ts
    ref = twin.charge_per_metre * signals.sine(300 * ts, ts, 50.0, 3e-6)
    own, rec_fixed, _ = _run(cp, drive, twin, ref, shape_of(cp.eidx, cp.elec))
    _, rec_open, _ = _run(cp, drive, twin, ref, ANY_SHAPE)
    _, rec_first, _ = _run(twin.compile(None, drive.plant_config()), drive, twin, ref, ANY_SHAPE)
    assert own.electrodes == 4
    assert np.array_equal(rec_fixed, rec_open)
    assert not np.array_equal(rec_open[:, el.REC_CURRENT], rec_first[:, el.REC_CURRENT])  # another electrode's current


def test_the_current_limit_case_reaches_the_limit():
    """The limited case above exercises the re-solve branch (else the bit-for-bit check would not cover it)."""
    twin, drive, ref = next(p for p in loop_cases() if p.id == "stack-voltage-current-limit").values
    res = simulate(twin, drive, ref)
    assert any(e.kind.startswith("current") for e in res.events)


def test_simulate_compiles_the_loop_for_the_plants_shape():
    twin = Twin(STACK)
    simulate(twin, DCA(adc_timing="after_update"), np.zeros(50))
    names = [str(sig[1]) for sig in loop.closed_loop.signatures]
    assert "LoopShape(E=1,nsub=1,voltage,after)" in names


def test_batch_members_that_differ_leave_the_fact_open():
    twin = Twin(STACK)
    a = twin.compile(None, DCA().plant_config())
    b = Twin(STACK, overrides={"controller.substeps": 3}).compile(None, DCA().plant_config())
    c = twin.compile(None, DCA(adc_timing="after_update").plant_config())
    same = shape_of(np.stack([a.eidx, a.eidx]), np.stack([a.elec, a.elec]))
    assert same == LoopShape(1, 1, False, False)
    assert shape_of(np.stack([a.eidx, b.eidx]), np.stack([a.elec, b.elec])) == LoopShape(1, None, False, False)
    assert shape_of(np.stack([a.eidx, c.eidx]), np.stack([a.elec, c.elec])) == LoopShape(1, 1, False, None)


def test_batch_of_mixed_timings_equals_single_runs():
    """A batch whose members differ in ADC timing runs the loop with that fact open: each member as alone."""
    twin = Twin(STACK)
    ts = twin.sample_time
    q = twin.charge_per_metre * signals.sine(200 * ts, ts, 200.0, 2e-6, offset=2e-6)
    drives = [DCA(), DCA(adc_timing="after_update")]
    batch = simulate_batch([(twin, d) for d in drives], q, record=("x", "vs_meas"), kernel="members")
    for b, d in enumerate(drives):
        single = simulate(twin, d, q, seed=b)
        assert np.array_equal(batch.signals["x"][b], single["x"])
        assert np.array_equal(batch.signals["vs_meas"][b], single["vs_meas"])


@pytest.mark.parametrize("kwargs, field", [({"electrodes": 0}, "electrodes"), ({"nsub": 1.5}, "nsub"),
                                           ({"electrodes": True}, "electrodes"), ({"current_mode": 1}, "current_mode"),
                                           ({"after_update": "yes"}, "after_update")])
def test_bad_facts_name_the_field(kwargs, field):
    with pytest.raises(PiezoValueError, match=f"^{field}: expected"):
        LoopShape(**kwargs)


def test_shape_names_are_stable():
    assert LoopShape(1, 1, False, True).key() == "E=1,nsub=1,voltage,after"
    assert ANY_SHAPE.key() == "E=any,nsub=any,any-source,any-timing"
    assert LoopShape(4, None, True, None) == LoopShape(4, None, True, None)
    assert LoopShape(4, None, True, None) != LoopShape(4, 1, True, None)
