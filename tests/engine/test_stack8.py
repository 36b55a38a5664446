"""Tests of the vectorised stack/DCA batch kernel (engine/stack8.py) and how the batch runner picks kernels.

Independent expectation: ``kernel="members"`` runs ``loop.closed_loop`` once per member
(tested against its plain-Python form and against single ``simulate`` runs); the stack8
kernel is a separate, branch-free implementation of the same loop for one rig structure
and must reproduce it bit for bit, member by member: every recorded signal at any stride,
every event count, with noise off and on, on member counts that do and do not fill whole
blocks of 8, and through the current limit (members that reach it are handed back to
``closed_loop``). The term lists must reproduce the dense network products exactly.
"""
import numpy as np
import pytest

from piezohybrid import Twin, signals
from piezohybrid.drive import DCA, VoltageDrive
from piezohybrid.engine import batch as batch_mod
from piezohybrid.engine import stack8
from piezohybrid.engine.batch import simulate_batch
from piezohybrid.errors import PiezoValueError
from piezohybrid.plant import electronics as el

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"


def _pair(members, ref, **kw):
    a = simulate_batch(members, ref, kernel="members", **kw)
    b = simulate_batch(members, ref, kernel="stack8", **kw)
    return a, b


@pytest.mark.parametrize("seed", [None, 7])
@pytest.mark.parametrize("stride", [1, 3])
def test_plant_sweep_equals_the_per_member_kernel(stack, seed, stride, assert_batches_equal):
    # 11 members: one whole block and a padded one; Rs, gain and ADC noise differ per member
    members = [(stack.with_overrides({"sensing.sensing_resistor": 40.0 + 5.0 * i, "adc.noise": 1e-3 * (i % 3)}),
                DCA(gain_fraction=0.4 + 0.05 * i)) for i in range(11)]
    ref = signals.sine(0.03, stack.sample_time, 40.0, 4e-6, offset=4e-6)  # starts with a step: clips
    a, b = _pair(members, ref, reference_kind="displacement", seed=seed, record=el.REC_NAMES, stride=stride)
    assert b.kernel == "stack8" and a.kernel == "members"
    assert_batches_equal(a, b)
    assert b.signals["x"].shape == (11, -(-ref.size // stride))
    clips = b.event_counts[:, el.EVENT_KINDS.index("adc_clip")]
    assert clips.max() > 0 and len(set(clips.tolist())) > 1  # per-member event counts, exercised
    if seed is not None:  # two members of identical parameters: only their noise streams differ
        twins = simulate_batch([members[0]] * 2, ref, reference_kind="displacement", seed=seed, kernel="stack8")
        assert not np.array_equal(twins.signals["x_sensor"][0], twins.signals["x_sensor"][1])


def test_members_over_the_current_limit_are_rerun_exactly(stack, assert_batches_equal):
    # a fast large step under a low current limit: the limited members need closed_loop's re-solve
    limits = (0.02, 10.0, 0.05, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0)
    members = [(stack.with_overrides({"amplifier.current_peak_max": p, "amplifier.current_average_max": 0.8 * p}),
                DCA()) for p in limits]
    ts = stack.sample_time
    ref = np.minimum(np.arange(400) * ts / 2e-3, 1.0) * 8e-6
    a, b = _pair(members, ref, reference_kind="displacement", seed=2, record=("x", "current", "v_amp"))
    assert_batches_equal(a, b)
    assert b.rerun == (0, 2)
    limited = b.event_counts[:, el.EVENT_KINDS.index("current_limit")]
    assert limited[0] > 0 and limited[2] > 0 and limited[1] == 0
    assert np.max(np.abs(b.signals["current"][0])) <= 0.02 * (1 + 1e-6)  # the limit held after the re-solve


def test_auto_takes_stack8_and_says_why_not_otherwise(stack):
    ts = stack.sample_time
    ref = signals.sine(0.005, ts, 100.0, 1e-6, offset=1e-6)
    r = simulate_batch([(stack, DCA())] * 3, ref, reference_kind="displacement")
    assert (r.kernel, r.kernel_note) == ("stack8", "")
    v = simulate_batch([(stack, VoltageDrive())] * 3, np.full(100, 10.0))
    assert v.kernel == "members" and "not the DCA" in v.kernel_note
    after = simulate_batch([(stack, DCA(adc_timing="after_update"))] * 2, ref, reference_kind="displacement")
    assert after.kernel == "members" and "after the DAC update" in after.kernel_note
    mixed = [(stack, DCA()), (stack.with_overrides({"controller.substeps": 2}), DCA())]
    m = simulate_batch(mixed, ref, reference_kind="displacement")
    assert m.kernel == "members" and m.kernel_note.startswith("stack8: ")


def test_explicit_stack8_on_a_batch_it_does_not_cover_is_an_error_naming_why(stack):
    tube = Twin(TUBE)
    ts = tube.sample_time
    ref = tube.charge_per_metre * signals.sine(100 * ts, ts, 50.0, 1e-6)
    with pytest.raises(PiezoValueError, match="stack8.*4 electrodes"):
        simulate_batch([(tube, DCA())] * 2, ref, kernel="stack8")
    with pytest.raises(PiezoValueError, match="stack8.*not the DCA"):
        simulate_batch([(stack, VoltageDrive())] * 2, np.full(50, 5.0), kernel="stack8")


def test_a_kernel_numba_cannot_build_falls_back_and_reports_it(stack, monkeypatch):
    monkeypatch.setattr(batch_mod, "_stack8_build", lambda: (None, "LoweringError: simulated"))
    ref = signals.sine(0.005, stack.sample_time, 100.0, 1e-6, offset=1e-6)
    r = simulate_batch([(stack, DCA())] * 2, ref, reference_kind="displacement", seed=None)
    assert r.kernel == "members" and "could not be built" in r.kernel_note and "simulated" in r.kernel_note
    ok = simulate_batch([(stack, DCA())] * 2, ref, reference_kind="displacement", seed=None, kernel="members")
    np.testing.assert_array_equal(r.signals["x_sensor"], ok.signals["x_sensor"])
    with pytest.raises(PiezoValueError, match="could not be built"):
        simulate_batch([(stack, DCA())] * 2, ref, reference_kind="displacement", kernel="stack8")


def test_unsupported_names_each_limit():
    from piezohybrid.drive import DCA, VoltageDrive
    from piezohybrid.plant.kernels import EI_NHYST, EI_NSH, EI_VSRC_STATE, N_EI
    eidx = np.zeros((1, N_EI), dtype=np.int64)
    eidx[0, EI_NHYST], eidx[0, EI_NSH], eidx[0, EI_VSRC_STATE] = 20, 6, 3
    elec = np.zeros((2, el.N_EL))
    elec[:, el.EL_NSUB] = 1.0
    signs = np.ones((2, 1))
    cols = np.array([0, 10])

    def why(**kw):
        args = dict(eidx=eidx, elec=elec, signs=signs, drive=DCA.tag(), nz=7, nu=5, rec_src=cols)
        args.update(kw)
        return stack8.unsupported(**args)

    assert why() is None
    assert "not the DCA" in why(drive=VoltageDrive.tag())
    assert "2 electrodes" in why(eidx=np.vstack([eidx, eidx]))
    e2 = elec.copy(); e2[1, el.EL_NSUB] = 2.0
    assert "sub-step" in why(elec=e2)
    et = elec.copy(); et[1, el.EL_TIMING] = 1.0
    assert "after the DAC update" in why(elec=et)
    e3 = elec.copy(); e3[0, el.EL_CURRENT_MODE] = 1.0
    assert "current source" in why(elec=e3)
    assert "sign" in why(signs=-signs)
    e4 = eidx.copy(); e4[0, EI_VSRC_STATE] = -1
    assert "static" in why(eidx=e4)
    e5 = eidx.copy(); e5[0, EI_NHYST] = 0
    assert "Maxwell-slip" in why(eidx=e5)
    e6 = eidx.copy(); e6[0, EI_NHYST] = stack8.NH_MAX + 1
    assert "Maxwell-slip" in why(eidx=e6)
    e7 = eidx.copy(); e7[0, EI_NSH] = stack8.NSH_MAX + 1
    assert "strain plays" in why(eidx=e7)
    assert "states" in why(nz=stack8.NZ_MAX + 1)
    assert "inputs" in why(nu=stack8.NU_MAX + 1)
    assert why(nz=stack8.NZ_MAX, nu=stack8.NU_MAX) is None
    assert "mechanical mode" in why(rec_src=np.array([el.N_REC_BASE]))


def test_term_lists_reproduce_the_dense_products():
    rng = np.random.default_rng(0)
    nb, nz, nu, ny, W = 3, 7, 5, 5, stack8.W
    PhiT = rng.normal(size=(nb, nz, nz, W))
    GamT = rng.normal(size=(nb, nu, nz, W))
    CrT = rng.normal(size=(nb, nz, ny, W))
    DrT = rng.normal(size=(nb, nu, ny, W))
    PhiT[:, 2] = 0.0                   # state 2 feeds no row in any member: its column is left out
    GamT[:, 1, :4] = 0.0               # input 1 feeds rows 0-3 nowhere: left out of the first row block only
    GamT[1, 3, 5, 2] = 0.0             # a single zero inside a kept column stays (as a +-0 product)
    DrT[:, :, 0] = 0.0
    (net_ptr, net_ix, net_cf, net_rows, out_ptr, out_ix, out_cf, out_rows, vh_ix, vh_cf, i0_ix,
     i0_cf) = stack8.term_lists(PhiT, GamT, CrT, DrT, ivh=1)
    assert 2 not in net_ix.tolist()
    assert (nz + 1) not in net_ix[net_ptr[0]:net_ptr[1]].tolist() and (nz + 1) in net_ix[net_ptr[1]:].tolist()
    assert (nz + 3) in net_ix[net_ptr[1]:].tolist()  # the column with one zero coefficient is kept
    x = rng.normal(size=(nb, nz + nu, W))

    def ascending(A, B, r, xb):  # closed_loop's dense product of row r: from +0.0, z columns then u, in order
        acc = 0.0
        for c in range(A.shape[0]):
            acc += A[c, r] * xb[c]
        for c in range(B.shape[0]):
            acc += B[c, r] * xb[nz + c]
        return acc

    for b in range(nb):
        for j in range(W):
            dense = np.array([ascending(PhiT[b, :, :, j], GamT[b, :, :, j], r, x[b, :, j]) for r in range(nz)])
            got = np.full(nz, np.nan)
            for blk in range(net_rows.shape[0]):
                acc = np.zeros(stack8.RB)  # the kernel's order: the kept columns, ascending, from +0.0
                for k in range(net_ptr[blk], net_ptr[blk + 1]):
                    acc += net_cf[b, k, :, j] * x[b, net_ix[k], j]
                for q, r in enumerate(net_rows[blk]):
                    if r >= 0:
                        got[r] = acc[q]
            np.testing.assert_array_equal(got, dense)  # bit for bit: the left-out terms are all +-0
            y = [ascending(CrT[b, :, :, j], DrT[b, :, :, j], r, x[b, :, j]) for r in range(ny)]
            for blk in range(out_rows.shape[0]):
                acc = np.zeros(stack8.RB)
                for k in range(out_ptr[blk], out_ptr[blk + 1]):
                    acc += out_cf[b, k, :, j] * x[b, out_ix[k], j]
                for q, r in enumerate(out_rows[blk]):
                    if r >= 0:
                        assert acc[q] == y[r]
            np.testing.assert_array_equal(vh_cf[b, :, j], GamT[b, 1, vh_ix, j])
            i0 = 0.0
            for k, c in enumerate(i0_ix):
                i0 += i0_cf[b, k, j] * x[b, c, j]
            assert i0 == y[0]
    assert sorted(out_rows[out_rows >= 0].tolist()) == [0, 1, 3, 4]
    assert all(c < nz for c in i0_ix)  # D's current column is zero: only C's terms remain


@pytest.mark.parametrize("kernel", ["stack8", "members"])
def test_a_prepared_batch_is_not_changed_by_running_it(stack, kernel):
    # 8 members fill one block exactly: the block layout of the (members, 1) DCA state is then a view
    from piezohybrid.engine.batch import prepare_batch, run_prepared
    members = [(stack.with_overrides({"sensing.sensing_resistor": 40.0 + 5.0 * i}), DCA()) for i in range(8)]
    ref = signals.sine(0.01, stack.sample_time, 40.0, 4e-6, offset=4e-6)
    prep = prepare_batch(members, ref, reference_kind="displacement", seed=3)
    before = {k: v.copy() for k, v in prep.arrays.items()}
    rec1, ev1 = run_prepared(prep, kernel)
    for k, v in before.items():
        np.testing.assert_array_equal(prep.arrays[k], v, err_msg=k)
    rec2, ev2 = run_prepared(prep, kernel)
    np.testing.assert_array_equal(rec1, rec2)
    np.testing.assert_array_equal(ev1, ev2)
