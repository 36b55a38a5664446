"""Edge cases of the batch runner's kernels (engine/batch.py, engine/stack8.py): an adversarial review.

Independent expectation: ``kernel="members"`` runs ``loop.closed_loop`` once per member (itself
tested against single ``simulate`` runs); for every batch ``stack8.unsupported`` accepts,
``kernel="stack8"`` must reproduce it bit for bit (every recorded signal, every event count, the
time axis) and leave the prepared batch unchanged. The cases here are the ones the main tests do
not reach: one member, member counts that pad the last block (9, 17) or fill two (16), strides
longer than or not dividing the reference, every signal recorded alone and in odd orders, one
reference row per member, the extreme seeds, members whose electronics and DCA settings differ,
every mechanism switch (kernel choice and note), mechanism mixes that keep one structure inside one
block of 8, current limits reached at different times in different blocks and by every member, long
DAC/ADC/rail saturation, and a member's independence from its block mates. The last tests
check the validation at the public boundary of ``simulate_batch`` (each was a gap this review found).
"""
import numpy as np
import pytest

from piezohybrid import Twin, signals, simulate
from piezohybrid.analysis import baselines
from piezohybrid.drive import DCA, CapacitorInsertion
from piezohybrid.engine import stack8
from piezohybrid.engine.batch import prepare_batch, run_prepared, simulate_batch
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.plant import electronics as el

STACK = "nec-ae0505d44h40"
ALL = el.REC_NAMES
EV = el.EVENT_KINDS.index


@pytest.fixture(scope="module")
def ref(stack):
    # 100 Hz sine about 3 um that starts at 3 um: the initial charge step clips the DAC and the ADC
    return signals.sine(0.006, stack.sample_time, 100.0, 3e-6, offset=3e-6)


@pytest.fixture(scope="module")
def pair(assert_batches_equal):
    """run(members, reference, **kw): (members kernel, stack8 kernel) results, checked identical; both must
    have run the kernel asked for."""
    def run(members, reference, **kw):
        kw.setdefault("reference_kind", "displacement")
        a = simulate_batch(members, reference, kernel="members", **kw)
        b = simulate_batch(members, reference, kernel="stack8", **kw)
        assert (a.kernel, b.kernel) == ("members", "stack8")
        assert_batches_equal(a, b)
        return a, b
    return run


def _single(res, name):
    return res["native_reference"] if name == "reference" else res[name]


def _sweep(stack, n):
    """``n`` members whose sensing resistor, amplifier gain and DCA gain differ."""
    return [(stack.with_overrides({"sensing.sensing_resistor": 35.0 + 7.0 * i, "amplifier.gain": 8.0 + 0.5 * i}),
             DCA(gain_fraction=0.3 + 0.09 * i)) for i in range(n)]


# --- member counts, strides, records, references, seeds -------------------------------------------
def test_one_member_equals_the_members_kernel_and_its_single_run(stack, ref, pair):
    _, b = pair([(stack, DCA())], ref, seed=7, record=ALL)
    assert b.signals["x"].shape == (1, ref.size) and b.rerun == ()
    one = simulate(stack, DCA(), ref, reference_kind="displacement", seed=7)
    for name in ALL:
        np.testing.assert_array_equal(b.signals[name][0], _single(one, name), err_msg=name)
    assert b.events(0) == {e.kind: e.count for e in one.events}


@pytest.mark.parametrize("n_members", [9, 16, 17])
def test_member_counts_that_pad_or_fill_blocks_equal_the_members_kernel(stack, ref, n_members, pair):
    _, b = pair(_sweep(stack, n_members), ref, seed=3, record=ALL)
    assert b.signals["vs_meas"].shape == (n_members, ref.size)
    # the last member (the one copied into the padding lanes) is itself, not a copy of a neighbour
    assert not np.array_equal(b.signals["vs_meas"][-1], b.signals["vs_meas"][-2])


@pytest.mark.parametrize("stride", [7, 199, 200, 201, 10_000])
def test_strides_that_do_not_divide_or_exceed_the_reference(stack, stride, pair):
    ref = signals.sine(0.005, stack.sample_time, 100.0, 3e-6, offset=3e-6)  # 200 samples
    members = _sweep(stack, 3)
    full = simulate_batch(members, ref, reference_kind="displacement", seed=5, record=ALL, kernel="members")
    _, b = pair(members, ref, seed=5, record=ALL, stride=stride)
    rows = -(-ref.size // stride)
    assert b.time.shape == (rows,)
    np.testing.assert_allclose(b.time, np.arange(rows) * stride * stack.sample_time, rtol=1e-12, atol=0.0)
    for name in ALL:
        np.testing.assert_array_equal(b.signals[name], full.signals[name][:, ::stride], err_msg=name)
    np.testing.assert_array_equal(b.event_counts, full.event_counts)  # every sample still counted


def test_every_signal_alone_and_in_unusual_orders(stack):
    ref = signals.sine(0.005, stack.sample_time, 100.0, 3e-6, offset=3e-6)
    members = _sweep(stack, 3)
    full = simulate_batch(members, ref, reference_kind="displacement", seed=9, record=ALL, kernel="members")
    orders = [(name,) for name in ALL] + [ALL[::-1], ("x", "dac", "x"), ("v_sense_element", "reference"), ()]
    for record in orders:
        b = simulate_batch(members, ref, reference_kind="displacement", seed=9, record=record, kernel="stack8")
        assert list(b.signals) == list(dict.fromkeys(record))
        for name in record:
            np.testing.assert_array_equal(b.signals[name], full.signals[name], err_msg=f"{record}: {name}")
        np.testing.assert_array_equal(b.event_counts, full.event_counts)


def test_one_reference_row_per_member(stack, pair):
    ts = stack.sample_time
    base = signals.sine(0.005, ts, 100.0, 1.0, offset=0.0)
    rows = np.stack([a * base + o for a, o in ((3e-6, 3e-6), (-2e-6, 0.0), (6e-6, 1e-6), (0.0, 0.0), (1e-6, -1e-6),
                                               (4e-6, 4e-6), (2e-6, 0.0), (5e-6, 2e-6), (8e-6, 0.0))])
    members = [(stack, DCA())] * rows.shape[0]
    _, b = pair(members, rows, seed=21, record=ALL)
    for m in (0, 3, 8):  # first, a zero row, the padded block's only member
        one = simulate(stack, DCA(), rows[m], reference_kind="displacement", seed=21 + m)
        for name in ALL:
            np.testing.assert_array_equal(b.signals[name][m], _single(one, name), err_msg=f"member {m}: {name}")
    assert not np.array_equal(b.signals["x"][0], b.signals["x"][2])


def test_seed_none_and_the_largest_seeds(stack, ref, pair):
    members = _sweep(stack, 9)
    quiet, _ = pair(members, ref, seed=None, record=ALL)
    top = np.iinfo(np.int64).max
    loud, b = pair(members, ref, seed=top - len(members) + 1, record=ALL)  # member 8 uses seed 2**63 - 1
    one = simulate(members[8][0], members[8][1], ref, reference_kind="displacement", seed=top)
    np.testing.assert_array_equal(b.signals["vs_meas"][8], one["vs_meas"])
    assert not np.array_equal(quiet.signals["vs_meas"][8], loud.signals["vs_meas"][8])
    with pytest.raises(PiezoValueError, match="seed"):
        simulate_batch(members, ref, reference_kind="displacement", seed=top - len(members) + 2, kernel="stack8")


def test_members_whose_electronics_and_dca_settings_differ(stack, ref, pair):
    settings = [
        ({"adc.bits": 8, "dac.bits": 16}, DCA()),
        ({"adc.bits": 0, "dac.bits": 0}, DCA(gain_fraction=0.8)),                  # no quantisation at all
        ({"adc.bits": 24, "dac.bits": 6, "sensor.noise": 0.0}, DCA(offset=0.5)),
        ({"adc.noise": 0.0, "amplifier.output_noise": 0.0, "sensor.noise": 0.0}, DCA(q0=2e-7)),  # quiet member
        ({"adc.noise": 0.02, "amplifier.output_noise": 1.0}, DCA(gain_fraction=1.9)),
        ({"sensing.sensing_resistor": 150.0, "amplifier.gain": 15.0}, DCA(offset=-0.2, q0=-1e-7)),
        ({"adc.offset": 0.0, "sensor.resolution": 0.0}, DCA(k=2e5)),
        ({"adc.range": 2.0, "dac.range": 5.0}, DCA()),
        ({"sensing.sensing_resistor": 20.0}, DCA(gain_fraction=0.2)),
    ]
    members = [(stack.with_overrides(o), d) for o, d in settings]
    _, b = pair(members, ref, seed=13, record=ALL)
    x = b.signals["vs_meas"]
    assert len({x[m].tobytes() for m in range(len(members))}) == len(members)  # nine different runs
    assert b.event_counts[7, EV("adc_clip")] > b.event_counts[0, EV("adc_clip")]  # the narrow ADC clips more


# --- mechanisms: which kernel runs and why --------------------------------------------------------
@pytest.mark.parametrize("mechanism, reason", [
    ("hysteresis", "0 Maxwell-slip elements"),
    ("amplifier_dynamics", "the amplifier is static"),
    ("creep", None), ("strain_hysteresis", None), ("leakage", None), ("coupling", None), ("noise", None),
    ("quantization", None), ("offset", None), ("sensor_dynamics", None),
])
def test_each_mechanism_switch_picks_the_kernel_and_says_why(stack, ref, mechanism, reason, assert_batches_equal):
    twin = stack.with_mechanisms(**{mechanism: False})
    members = [(twin, DCA(gain_fraction=g)) for g in (0.5, 1.0, 1.5)]
    kw = dict(reference_kind="displacement", seed=4, record=ALL)
    auto = simulate_batch(members, ref, **kw)
    ref_run = simulate_batch(members, ref, kernel="members", **kw)
    assert_batches_equal(ref_run, auto)
    if reason is None:
        assert (auto.kernel, auto.kernel_note) == ("stack8", "")
    else:
        assert auto.kernel == "members" and auto.kernel_note.startswith(f"stack8: {reason}")
        with pytest.raises(PiezoValueError, match=f"'stack8' does not cover this batch: {reason}"):
            simulate_batch(members, ref, kernel="stack8", **kw)


@pytest.mark.parametrize("override, reason", [
    ({"actuator.hysteresis_elements": 33}, "33 Maxwell-slip elements"),
    ({"actuator.creep_capacitance_fraction": [0.03, 0.065, 0.02, 0.01],
      "actuator.creep_time_constant": [0.3, 4.0, 0.01, 0.001],
      "actuator.creep_strain_efficiency": [0.97, 0.97, 0.97, 0.97]}, "9 states"),
])
def test_structures_just_past_the_kernels_limits_fall_back_to_members(stack, ref, override, reason):
    members = [(stack.with_overrides(override), DCA())] * 2
    auto = simulate_batch(members, ref, reference_kind="displacement", seed=1)
    assert auto.kernel == "members" and reason in auto.kernel_note
    with pytest.raises(PiezoValueError, match=reason):
        simulate_batch(members, ref, reference_kind="displacement", seed=1, kernel="stack8")


def test_limits_at_the_kernels_bounds_are_taken_and_exact(stack, ref, pair):
    # 32 slip elements (NH_MAX) and three creep branches (8 states, NZ_MAX) in one batch each
    for override in ({"actuator.hysteresis_elements": 32}, {"actuator.hysteresis_elements": 1},
                     {"actuator.creep_capacitance_fraction": [0.03, 0.065, 0.02],
                      "actuator.creep_time_constant": [0.3, 4.0, 0.01],
                      "actuator.creep_strain_efficiency": [0.97, 0.97, 0.9]}):
        members = [(stack.with_overrides(override), DCA(gain_fraction=g)) for g in (0.5, 1.5)]
        pair(members, ref, seed=2, record=ALL)
        cp = members[0][0].compile()
        assert cp.hk.shape[1] in (stack8.NH_MAX, 1) or cp.PhiT.shape[0] == stack8.NZ_MAX  # at a bound indeed


def test_mechanism_mixes_of_one_structure_share_a_block_exactly(stack, ref, pair):
    # coupling, noise, quantisation, offset, sensor dynamics and leakage off keep the index table: these
    # members run side by side in one block of 8, whose term lists are the union of their sparsity
    twins = [stack] + [stack.with_mechanisms(**{m: False}) for m in ("coupling", "noise", "quantization", "offset",
                                                                     "sensor_dynamics", "leakage")]
    members = [(t, DCA()) for t in twins]
    _, b = pair(members, ref, seed=3, record=ALL)
    for m, twin in enumerate(twins):
        one = simulate(twin, DCA(), ref, reference_kind="displacement", seed=3 + m)
        for name in ALL:
            np.testing.assert_array_equal(b.signals[name][m], _single(one, name), err_msg=f"{m}: {name}")
    mixed = simulate_batch(members + [(stack.with_mechanisms(strain_hysteresis=False), DCA())], ref,
                           reference_kind="displacement", seed=3)
    assert mixed.kernel == "members" and "index tables differ" in mixed.kernel_note and mixed.kernel_note.startswith("stack8: ")


def test_a_member_does_not_depend_on_its_block_mates(stack, ref):
    target = (stack.with_overrides({"sensing.sensing_resistor": 62.0}), DCA(gain_fraction=1.2))
    alone = simulate_batch([target], ref, reference_kind="displacement", seed=40 + 5, record=ALL, kernel="stack8")
    mates = _sweep(stack, 5) + [target] + [(stack.with_mechanisms(coupling=False), DCA())] * 4
    crowd = simulate_batch(mates, ref, reference_kind="displacement", seed=40, record=ALL, kernel="stack8")
    for name in ALL:
        np.testing.assert_array_equal(crowd.signals[name][5], alone.signals[name][0], err_msg=name)
    np.testing.assert_array_equal(crowd.event_counts[5], alone.event_counts[0])


# --- current limit, saturation ---------------------------------------------------------------------
def _limited(stack, limits):
    return [(stack.with_overrides({"amplifier.current_peak_max": p,
                                   "amplifier.current_average_max": min(0.22, 0.8 * p)}), DCA()) for p in limits]


def test_current_limits_reached_at_different_times_in_different_blocks(stack, pair):
    n = 400
    ref = 25e-6 * (np.arange(n) / n) ** 3  # the current grows as t^2: lower limits are met earlier
    limits = [2.0] * 17
    limits[3], limits[9], limits[16] = 0.03, 0.06, 0.12  # blocks 0, 1 and the padded block 2
    _, b = pair(_limited(stack, limits), ref, seed=4, record=("current", "x", "v_amp", "dac"))
    assert b.rerun == (3, 9, 16)
    first = []
    for m in (3, 9, 16):
        c = np.abs(b.signals["current"][m])
        assert c.max() <= limits[m] * (1 + 1e-6)
        first.append(int(np.flatnonzero(c >= 0.999 * limits[m])[0]))
    assert first == sorted(first) and len(set(first)) == 3  # three different times
    assert b.event_counts[0, EV("current_limit")] == 0


def test_every_member_over_the_current_limit(stack, pair):
    step = np.full(300, 4e-6)
    limits = np.linspace(0.02, 0.3, 9)
    for seed in (None, 6):
        _, b = pair(_limited(stack, limits), step, seed=seed, record=ALL, stride=4)
        assert b.rerun == tuple(range(9))
        assert np.all(b.event_counts[:, EV("current_limit")] > 0)


def test_long_saturation_of_the_dac_adc_rails_and_amplifier_input(stack, pair):
    ref = np.concatenate([np.full(300, 60e-6), np.full(300, -20e-6), np.full(200, 5e-6)])
    rails = ((60.0, -5.0), (120.0, -20.0), (90.0, -1.0))
    members = [(stack.with_overrides({"amplifier.rail_high": hi, "amplifier.rail_low": lo,
                                      "sensing.sensing_resistor": rs}), DCA())
               for (hi, lo), rs in zip(rails, (40.0, 200.0, 1000.0))]
    _, b = pair(members, ref, seed=8, record=ALL)
    totals = b.event_counts.sum(axis=0)
    for kind in ("rail", "amp_input_clip", "dac_clip", "adc_clip", "near_rail"):
        assert totals[EV(kind)] > 100, kind
    assert np.max(b.signals["v_amp"][0]) <= 60.0 and np.min(b.signals["v_amp"][2]) >= -1.0


@pytest.mark.parametrize("n_members", [1, 16])
def test_prepared_batch_is_unchanged_with_reruns_and_runs_repeat(stack, n_members):
    step = np.full(200, 4e-6)
    limits = [0.05 if m % 5 == 0 else 2.0 for m in range(n_members)]
    members = [(t.with_overrides({"sensing.sensing_resistor": 40.0 + m}), d)
               for m, (t, d) in enumerate(_limited(stack, limits))]
    prep = prepare_batch(members, step, reference_kind="displacement", seed=3, record=ALL)
    before = {k: v.copy() for k, v in prep.arrays.items()}
    rec1, ev1, info = run_prepared(prep, "stack8", with_info=True)
    assert info["kernel"] == "stack8" and info["rerun"] == tuple(range(0, n_members, 5))
    for k, v in before.items():
        np.testing.assert_array_equal(prep.arrays[k], v, err_msg=k)
    rec2, ev2 = run_prepared(prep, "members")
    rec3, ev3 = run_prepared(prep, "stack8")
    for rec, ev in ((rec2, ev2), (rec3, ev3)):
        np.testing.assert_array_equal(rec, rec1)
        np.testing.assert_array_equal(ev, ev1)


# --- validation at the public boundary (each was a gap this review found) ---------------------------
def test_a_misspelt_reference_kind_is_an_error(stack, ref):
    with pytest.raises(PiezoValueError, match="reference_kind"):
        simulate_batch([(stack, DCA())] * 2, ref, reference_kind="Displacement")


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_two_dimensional_reference_with_a_non_finite_sample_is_an_error(stack, ref, bad):
    rows = np.stack([ref, ref])
    rows[1, 5] = bad
    with pytest.raises(PiezoValueError, match="reference"):
        simulate_batch([(stack, DCA())] * 2, rows, reference_kind="displacement")


@pytest.mark.parametrize("n", [0, 1])
def test_a_two_dimensional_reference_shorter_than_two_samples_is_an_error(stack, n):
    with pytest.raises(PiezoValueError, match="reference"):
        simulate_batch([(stack, DCA())] * 2, np.zeros((2, n)))
    with pytest.raises(PiezoValueError, match="reference"):  # as the 1-D case is
        simulate_batch([(stack, DCA())] * 2, np.zeros(n))


def test_a_member_pair_in_the_wrong_order_is_a_type_error_naming_the_member(stack):
    with pytest.raises(PiezoTypeError, match=r"members\[0\]"):
        simulate_batch([(DCA(), stack)], np.zeros(50))


def test_a_bare_string_record_is_a_type_error_saying_how_to_write_it(stack):
    with pytest.raises(PiezoTypeError, match=r"record.*\('x_sensor',\)"):
        simulate_batch([(stack, DCA())] * 2, np.zeros(50), record="x_sensor")


# --------------------------------------------------------------------------- one-step current limit; series capacitors

def test_a_current_limit_crossed_in_one_step_only_is_re_solved(stack, pair):
    """The limit just below the peak of the unlimited step response: one step over the limit is enough for
    stack8 to hand the member to closed_loop."""
    ref = np.concatenate([np.zeros(20), np.full(200, 1e-6)])
    free = simulate(stack, DCA(), ref, reference_kind="displacement", seed=None)
    peak = float(np.max(np.abs(free["current"])))
    tight = stack.with_overrides({"amplifier.current_peak_max": 0.999 * peak})
    _, b = pair([(stack, DCA()), (tight, DCA())], ref, seed=None, record=("current", "x"))
    assert b.rerun == (1,)
    assert np.max(np.abs(b.signals["current"][1])) <= 0.999 * peak * (1 + 1e-6)
    np.testing.assert_array_equal(b.signals["current"][0], free["current"])
    assert b.event_counts[0, EV("current_limit")] == 0 < b.event_counts[1, EV("current_limit")]


def test_members_of_one_twin_with_different_series_capacitors_get_their_own_plants():
    """One Twin object behind two capacitor insertions: each member settles at its own series charge
    C_s C_p / (C_s + C_p) V (ch2 eq 2.13) and equals its single run."""
    twin = Twin(STACK).ideal_capacitor()
    cp = twin.derived()["c_free"]
    v = 20.0
    ref = np.full(2000, v)
    drives = [CapacitorInsertion(1e-6), CapacitorInsertion(10e-6)]
    res = simulate_batch([(twin, d) for d in drives], ref, ts=1e-4, seed=None, record=("q_core",), kernel="members")
    for b, d in enumerate(drives):
        cs = d.c_series
        assert res.signals["q_core"][b][-1] == pytest.approx(cs * cp / (cs + cp) * v, rel=1e-9)
        assert res.signals["q_core"][b][-1] == pytest.approx(cp * baselines.capacitor_insertion_ratio(cs, cp) * v,
                                                             rel=1e-9)
        single = simulate(twin, d, ref, ts=1e-4, seed=None)
        np.testing.assert_array_equal(res.signals["q_core"][b], single["q_core"])


@pytest.mark.parametrize("kernel", ["stack8", "members"])
def test_a_prepared_batch_whose_row_count_was_changed_is_refused(stack, ref, kernel):
    # the kernels write every record row without bounds checks: a wrong row count must stop before them
    prep = prepare_batch([(stack, DCA())] * 2, ref[:101], stride=4)
    assert prep.rows == 26
    for rows in (25, 27):
        prep.rows = rows
        with pytest.raises(PiezoValueError, match=r"prep\.rows: expected 26 rows for 101 samples at stride 4"):
            run_prepared(prep, kernel)
    prep.rows, prep.stride = 26, 0
    with pytest.raises(PiezoValueError, match=r"prep\.stride"):
        run_prepared(prep, kernel)
