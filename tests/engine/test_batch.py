"""Tests of the batch runner (engine/batch.py) against single runs of ``simulate``.

Independent expectation: member b of ``simulate_batch(members, ref, seed=s)`` is
exactly the single run ``simulate(twin_b, drive_b, ref, seed=s + b)`` (same
compiled loop, same per-run noise stream), signal by signal and event count by
event count; ``stride`` k keeps rows 0, k, 2k, ... of the full record.
"""
import numpy as np
import pytest

from piezohybrid import Twin, signals, simulate
from piezohybrid.drive import DCA, VoltageDrive
from piezohybrid.engine.batch import simulate_batch
from piezohybrid.engine.result import BatchResult
from piezohybrid.errors import PiezoValueError
from piezohybrid.plant import electronics as el

STACK = "nec-ae0505d44h40"
RS = (40.0, 55.0, 70.0, 85.0)
SEED = 11


@pytest.fixture(scope="module")
def base():
    return Twin(STACK)


@pytest.fixture(scope="module")
def ref(base):
    # 100 Hz sine about 3 um that starts at 3 um: the initial charge step clips the DAC and the ADC,
    # by an amount that depends on Rs (so the members' event counts differ).
    return signals.sine(0.02, base.sample_time, 100.0, 3e-6, offset=3e-6)


@pytest.fixture(scope="module")
def members(base):
    return [(base.with_overrides({"sensing.sensing_resistor": rs}), DCA()) for rs in RS]


@pytest.fixture(scope="module")
def batch(members, ref):
    return simulate_batch(members, ref, reference_kind="displacement", seed=SEED, record=el.REC_NAMES)


@pytest.fixture(scope="module")
def singles(members, ref):
    return [simulate(t, d, ref, reference_kind="displacement", seed=SEED + b) for b, (t, d) in enumerate(members)]


def _single_signal(res, name):
    # simulate() replaces "reference" by the user's (displacement) reference; the loop's column is native_reference
    return res["native_reference"] if name == "reference" else res[name]


def test_every_member_equals_its_single_run_exactly(batch, singles, ref):
    assert isinstance(batch, BatchResult)
    assert set(batch.signals) == set(el.REC_NAMES)
    for name in el.REC_NAMES:
        assert batch.signals[name].shape == (len(RS), ref.size)
        for b, single in enumerate(singles):
            np.testing.assert_array_equal(batch.signals[name][b], _single_signal(single, name),
                                          err_msg=f"member {b}, signal {name}")
    np.testing.assert_array_equal(batch.time, singles[0].time)


def test_members_really_differ(batch):
    x = batch.signals["vs_meas"]
    for b in range(1, len(RS)):
        assert not np.array_equal(x[0], x[b])
    # V_s scales with Rs: its peak grows with the member's sensing resistor
    peaks = [np.max(np.abs(x[b][len(x[b]) // 2:])) for b in range(len(RS))]
    assert peaks == sorted(peaks)


def test_event_counts_per_member_match_single_runs(batch, singles):
    assert batch.event_counts.shape == (len(RS), el.N_EV)
    assert batch.event_kinds == el.EVENT_KINDS
    for b, single in enumerate(singles):
        assert batch.events(b) == {e.kind: e.count for e in single.events}
    counts = [batch.events(b).get("adc_clip", 0) for b in range(len(RS))]
    assert counts[0] > 0
    assert len(set(counts)) > 1  # the counts are per member, not shared


def test_stride_keeps_every_kth_sample(members, ref, batch, base):
    k = 3
    rec = ("x_sensor", "v_amp", "q_delivered")
    br = simulate_batch(members, ref, reference_kind="displacement", seed=SEED, record=rec, stride=k)
    rows = -(-ref.size // k)
    assert br.time.shape == (rows,)
    np.testing.assert_allclose(br.time, np.arange(rows) * k * base.sample_time, rtol=1e-12)
    for name in rec:
        assert br.signals[name].shape == (len(RS), rows)
        np.testing.assert_array_equal(br.signals[name], batch.signals[name][:, ::k])
    np.testing.assert_array_equal(br.event_counts, batch.event_counts)  # events still counted on every sample


def test_member_seeds_are_seed_plus_index(base, ref):
    members = [(base, VoltageDrive())] * 3
    v = np.full(ref.size, 20.0)
    br = simulate_batch(members, v, seed=5, record=("vs_meas", "x_sensor"))
    for b in range(3):
        single = simulate(base, VoltageDrive(), v, seed=5 + b)
        np.testing.assert_array_equal(br.signals["x_sensor"][b], single["x_sensor"])
        np.testing.assert_array_equal(br.signals["vs_meas"][b], single["vs_meas"])
    assert not np.array_equal(br.signals["x_sensor"][0], br.signals["x_sensor"][1])


def test_seed_none_gives_identical_noise_free_members(base, ref):
    members = [(base, DCA())] * 3
    br = simulate_batch(members, ref, reference_kind="displacement", seed=None, record=("x_sensor", "vs_meas"))
    single = simulate(base, DCA(), ref, reference_kind="displacement", seed=None)
    for b in range(3):
        np.testing.assert_array_equal(br.signals["x_sensor"][b], single["x_sensor"])
        np.testing.assert_array_equal(br.signals["vs_meas"][b], single["vs_meas"])
    noisy = simulate(base, DCA(), ref, reference_kind="displacement", seed=0)
    assert not np.array_equal(noisy["x_sensor"], single["x_sensor"])


def test_two_dimensional_reference_one_row_per_member(base):
    ts = base.sample_time
    n = 400
    rows = np.stack([np.full(n, 5.0), np.full(n, 15.0)])
    members = [(base, VoltageDrive()), (base, VoltageDrive())]
    br = simulate_batch(members, rows, seed=None, record=("v_amp", "x"))
    for b in range(2):
        single = simulate(base, VoltageDrive(), rows[b], seed=None)
        np.testing.assert_array_equal(br.signals["x"][b], single["x"])
    assert br.time[1] == pytest.approx(ts)


# --- errors -------------------------------------------------------------------------------------
def test_members_of_different_structure_are_an_error_naming_the_member(base, ref):
    off = base.with_mechanisms(hysteresis=False)
    with pytest.raises(PiezoValueError, match=r"members\[1\]"):
        simulate_batch([(base, DCA()), (off, DCA())], ref, reference_kind="displacement")
    with pytest.raises(PiezoValueError, match=r"members\[2\]"):
        simulate_batch([(off, DCA()), (off, DCA()), (base, DCA())], ref, reference_kind="displacement")
    with pytest.raises(PiezoValueError, match=r"members\[1\]"):
        simulate_batch([(base, DCA()), (base, VoltageDrive())], ref, reference_kind="displacement")
    with pytest.raises(PiezoValueError, match=r"members\[1\]"):
        simulate_batch([(base, VoltageDrive()), (Twin("pi-pt130.24"), VoltageDrive())], np.zeros(100))


def test_empty_members_unknown_record_and_bad_reference_shape(members, ref):
    with pytest.raises(PiezoValueError, match="members"):
        simulate_batch([], ref)
    with pytest.raises(PiezoValueError, match="nope"):
        simulate_batch(members, ref, record=("x_sensor", "nope"))
    with pytest.raises(PiezoValueError, match="reference"):
        simulate_batch(members, np.zeros((len(members) - 1, 50)))
    with pytest.raises(PiezoValueError, match="reference"):
        simulate_batch(members, np.zeros((len(members), 5, 5)))
    with pytest.raises(PiezoValueError, match="reference"):
        simulate_batch(members, np.array([1.0]))
    with pytest.raises(PiezoValueError, match="stride"):
        simulate_batch(members, ref, stride=0)
    with pytest.raises(PiezoValueError, match="seed"):
        simulate_batch(members, ref, seed=-1)


def test_members_with_different_sample_rates_share_one_time_axis(base):
    ref = signals.sine(0.005, base.sample_time, 100.0, 1e-6, offset=1e-6)
    slow = base.with_overrides({"controller.sample_rate": 20e3})
    try:
        br = simulate_batch([(base, DCA()), (slow, DCA())], ref, reference_kind="displacement", seed=None,
                            record=("x",))
    except PiezoValueError as exc:  # rejecting the batch is an acceptable fix
        assert "members[1]" in str(exc)
        return
    at_common_ts = simulate(slow, DCA(), ref, reference_kind="displacement", seed=None, ts=base.sample_time)
    np.testing.assert_array_equal(br.signals["x"][1], at_common_ts["x"])


def test_member_seeds_near_the_int64_limit_are_rejected_or_noisy(base):
    v = np.full(300, 20.0)
    members = [(base, VoltageDrive())] * 3
    try:
        br = simulate_batch(members, v, seed=2**63 - 2, record=("vs_meas",))
    except PiezoValueError as exc:
        assert "seed" in str(exc)
        return
    quiet = simulate(base, VoltageDrive(), v, seed=None)
    assert not np.array_equal(br.signals["vs_meas"][2], quiet["vs_meas"])

