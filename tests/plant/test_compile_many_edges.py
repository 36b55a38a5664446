"""Edge cases of compiling many twins at once (plant/twin.compile_many, network.build_network and
discretize_zoh with member arrays): an adversarial review.

Independent expectation: plant b of ``compile_many(twins, ts, config)`` equals
``twins[b].compile(ts, config)`` bit for bit (a one-twin compile takes the scalar path through
``build_network``; a sweep takes the stacked member-array path), for lists that mix sample times
(ts None), repeat one twin object, mix the tube without coupling with the stack, put a creep-off
twin amid creep-on ones, change sub-steps and hysteresis element counts, use a parallel resistor,
and for a seeded random sweep of the physical parameters. A network built from (members,) arrays
in every spec field, or in some fields only, equals each member's scalar build; the ZOH of a
member stack equals each member's own. Plants must be independent: writing into one member's
arrays must leave every other member as its own compile has it. The index-map test checks
that each member owns its network's index arrays, output-row map and state names (a gap this
review found: they were the group's, shared by every member).
"""
import copy

import numpy as np
import pytest

from piezohybrid import PlantConfig, Twin
from piezohybrid.plant.network import build_network, discretize_zoh
from piezohybrid.plant.twin import compile_many

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"
FIELDS = ("PhiT", "GamT", "CrT", "DrT", "CiT", "DiT", "eidx", "signs", "hk", "hf", "hmax", "htheta", "shr", "shw",
          "shfrac", "isens", "elec", "phis", "gams")
INDEX_MAPS = ("state_q", "state_vsrc", "input_cmd", "input_vh", "input_h2", "input_iinj", "input_fext")


@pytest.fixture(scope="module")
def stack():
    return Twin(STACK)


@pytest.fixture(scope="module")
def tube():
    return Twin(TUBE)


def _assert_same_plant(a, b, label):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        assert np.shape(x) == np.shape(y) and x.dtype == y.dtype, f"{label}: {f}"
        np.testing.assert_array_equal(x, y, err_msg=f"{label}: {f}")
    for f in "ABCD":
        np.testing.assert_array_equal(getattr(a.network, f), getattr(b.network, f), err_msg=f"{label}: network {f}")
    for f in INDEX_MAPS:
        np.testing.assert_array_equal(getattr(a.network, f), getattr(b.network, f), err_msg=f"{label}: {f}")
    assert a.network.output_row == b.network.output_row, label
    assert a.network.state_names == b.network.state_names, label
    assert (a.ts, a.mode_names) == (b.ts, b.mode_names), label


def _check(twins, ts, config=None):
    plants = compile_many(twins, ts, config)
    assert len(plants) == len(twins)
    for b, (twin, cp) in enumerate(zip(twins, plants)):
        _assert_same_plant(cp, twin.compile(ts, config), f"member {b}")
    return plants


# --- compile_many on mixed lists ------------------------------------------------------------------
def test_sample_times_differ_and_ts_is_none(stack):
    slow = stack.with_overrides({"controller.sample_rate": 20e3})
    twins = [stack, slow, stack.with_overrides({"sensing.sensing_resistor": 70.0}),
             slow.with_overrides({"sensing.sensing_resistor": 30.0}), slow]
    plants = _check(twins, None)
    assert [cp.ts for cp in plants] == [1 / 40e3, 1 / 20e3, 1 / 40e3, 1 / 20e3, 1 / 20e3]
    assert [cp.elec[0] for cp in plants] == [cp.ts for cp in plants]  # EL_TS: each its own period
    assert not np.array_equal(plants[0].PhiT, plants[4].PhiT)


def test_the_same_twin_object_repeated(stack):
    other = stack.with_overrides({"actuator.capacitance": 3.0e-6})
    plants = _check([stack, other, stack, stack], 2.5e-5)
    assert plants[0] is not plants[2] and plants[2] is not plants[3]
    _assert_same_plant(plants[0], plants[3], "repeats")


@pytest.mark.parametrize("config", [None, PlantConfig(r_parallel=2e5)], ids=["plain", "r_parallel"])
def test_the_tube_without_coupling_mixed_with_the_stack(stack, tube, config):
    loose = tube.with_mechanisms(coupling=False)
    twins = [loose, stack, tube, loose.with_overrides({"actuator.capacitance": 6e-9}),
             stack.with_mechanisms(coupling=False), loose]
    plants = _check(twins, 2.5e-5, config)
    assert plants[0].eidx.shape[0] == 4 and plants[1].eidx.shape[0] == 1
    assert not np.array_equal(plants[0].PhiT, plants[2].PhiT)  # coupling off is its own network


def test_a_creep_off_twin_amid_creep_on_twins(stack):
    off = stack.with_mechanisms(creep=False)
    twins = [stack, stack.with_overrides({"actuator.damping_ratio": 0.05}), off,
             stack.with_overrides({"sensing.sensing_resistor": 90.0}), off.with_overrides({"actuator.capacitance": 3e-6})]
    plants = _check(twins, None)
    assert plants[2].PhiT.shape[0] == plants[0].PhiT.shape[0] - 2  # two creep branches fewer


def test_sub_steps_and_hysteresis_shapes_mixed(stack):
    twins = [stack, stack.with_overrides({"controller.substeps": 3}),
             stack.with_overrides({"actuator.hysteresis_elements": 5}),
             stack.with_overrides({"actuator.strain_hysteresis_fraction": 0.0}),
             stack.with_mechanisms(strain_hysteresis=False), stack.with_overrides({"actuator.hysteresis_max_breakaway": 0.0}),
             stack.with_overrides({"controller.substeps": 3, "sensing.sensing_resistor": 30.0})]
    plants = _check(twins, None)
    assert [cp.hk.shape[1] for cp in plants] == [20, 20, 5, 20, 20, 0, 20]
    assert plants[1].elec[1] == 3.0 and plants[0].elec[1] == 1.0  # EL_NSUB


@pytest.mark.parametrize("config", [PlantConfig(r_parallel=1e5), PlantConfig(source="current", r_parallel=1e5),
                                    PlantConfig(c_series=2e-6, r_parallel=1e6, adc_timing="after_update")],
                         ids=["voltage", "current", "c_series"])
def test_configurations_with_a_parallel_resistor(stack, tube, config):
    twins = [stack, stack.with_mechanisms(leakage=False), stack.with_overrides({"sensing.sensing_resistor": 90.0}),
             tube, tube.with_mechanisms(leakage=False), stack.with_mechanisms(leakage=False)]
    plants = _check(twins, None, config)
    # leakage off: the parallel resistor R alone is across the electrode; it adds -1 / (R C_p) to dq/dt's q term
    bare = PlantConfig(source=config.source, c_series=config.c_series, adc_timing=config.adc_timing)
    q = plants[1].network.state_q[0]
    extra = plants[1].network.A[q, q] - twins[1].compile(None, bare).network.A[q, q]
    assert extra == pytest.approx(-1.0 / (config.r_parallel * twins[1].derived()["c_p"]), rel=1e-9)


def test_a_seeded_random_sweep_of_the_physical_parameters(stack, tube):
    rng = np.random.default_rng(5)

    def draw():
        return {"actuator.capacitance": rng.uniform(2e-6, 5e-6), "actuator.blocking_force": rng.uniform(600, 1000),
                "actuator.resonance": rng.uniform(2e4, 5e4), "actuator.damping_ratio": rng.uniform(0.01, 0.1),
                "actuator.leakage_resistance": rng.uniform(1e8, 1e10),
                "actuator.hysteresis_elastance_fraction": rng.uniform(0.1, 0.6),
                "actuator.hysteresis_max_breakaway": rng.uniform(0.5, 5.0),
                "actuator.creep_capacitance_fraction": list(rng.uniform(0.01, 0.1, 2)),
                "actuator.creep_time_constant": list(rng.uniform(0.01, 5.0, 2)),
                "actuator.creep_strain_efficiency": list(rng.uniform(0.8, 1.0, 2)),
                "amplifier.gain": rng.uniform(5.0, 20.0), "amplifier.bandwidth": rng.uniform(1e3, 1e5),
                "amplifier.output_resistance": rng.uniform(0.1, 5.0),
                "sensing.sensing_resistor": rng.uniform(10.0, 200.0),
                "sensing.protection_resistor": rng.uniform(1.0, 20.0), "sensor.bandwidth": rng.uniform(1e3, 2e4)}

    twins = [stack.with_overrides(draw()) for _ in range(6)]
    _check(twins + [tube, tube.with_overrides({"actuator.capacitance": 4e-9})], 2.5e-5)
    _check(twins, None, PlantConfig(source="current", r_parallel=3e5))


def test_an_empty_list_and_a_tuple(stack):
    assert compile_many([], None) == []
    plants = compile_many((stack, stack.with_overrides({"sensing.sensing_resistor": 70.0})), None)
    _assert_same_plant(plants[0], stack.compile(None), "tuple member 0")


# --- independence of the members' arrays -----------------------------------------------------------
def test_writing_into_one_members_arrays_leaves_the_others_alone(stack):
    twins = [stack, stack.with_overrides({"sensing.sensing_resistor": 70.0}), stack]
    plants = compile_many(twins, None)
    for f in FIELDS:
        for a, b in ((0, 1), (0, 2), (1, 2)):
            assert not np.shares_memory(getattr(plants[a], f), getattr(plants[b], f)), f
    for f in "ABCD":
        assert not np.shares_memory(getattr(plants[0].network, f), getattr(plants[2].network, f)), f
    for f in FIELDS:
        getattr(plants[0], f)[...] = 7
    for f in "ABCD":
        getattr(plants[0].network, f)[...] = 7.0
    for b in (1, 2):
        _assert_same_plant(plants[b], twins[b].compile(None), f"member {b} after writing into member 0")


def test_inside_one_plant_the_current_rows_are_copies(stack):
    cp = compile_many([stack, stack], None)[1]
    assert not np.shares_memory(cp.CiT, cp.CrT) and not np.shares_memory(cp.DiT, cp.DrT)
    assert not np.shares_memory(cp.CrT, cp.network.C) and not np.shares_memory(cp.PhiT, cp.network.A)
    for f in ("PhiT", "GamT", "CrT", "DrT", "CiT", "DiT"):
        assert getattr(cp, f).flags["C_CONTIGUOUS"], f


def test_the_members_network_index_maps_are_their_own(stack):
    twins = [stack, stack.with_overrides({"sensing.sensing_resistor": 70.0})]
    plants = compile_many(twins, None)
    fresh = twins[1].compile(None)
    plants[0].network.state_q[0] += 1
    plants[0].network.output_row[("i", 0)] = -1
    plants[0].network.state_names.append("extra")
    _assert_same_plant(plants[1], fresh, "member 1 after changing member 0's index maps")


# --- build_network and discretize_zoh with member arrays ------------------------------------------
def _perturbed(elec, modes, rng):
    """Copies of the specs with every finite nonzero number (creep tuples included) scaled at random."""
    es, ms = copy.deepcopy(elec), copy.deepcopy(modes)
    for spec in es + ms:
        for f, v in vars(spec).items():
            if isinstance(v, tuple):
                setattr(spec, f, tuple(x * rng.uniform(0.5, 2.0) for x in v))
            elif np.isfinite(v) and v != 0:
                setattr(spec, f, v * rng.uniform(0.5, 2.0))
    return es, ms


def _stacked(members, fields=None):
    """One spec list whose fields (all, or only ``fields``) hold (members,) arrays; others keep member 0's."""
    es0, ms0 = copy.deepcopy(members[0][0]), copy.deepcopy(members[0][1])
    for which, specs in ((0, es0), (1, ms0)):
        for i, spec in enumerate(specs):
            for f, v in vars(spec).items():
                if fields is not None and f not in fields:
                    continue
                vals = [m[which][i].__dict__[f] for m in members]
                if isinstance(v, tuple):
                    setattr(spec, f, tuple(np.array([x[k] for x in vals]) for k in range(len(v))))
                else:
                    setattr(spec, f, np.array(vals, dtype=float))
    return es0, ms0


@pytest.mark.parametrize("case", ["stack", "stack_c_series", "tube", "static_current"])
@pytest.mark.parametrize("n_members", [1, 3])
def test_member_arrays_in_every_field_equal_each_members_scalar_build(stack, tube, case, n_members):
    twin, cfg = {"stack": (stack, PlantConfig()), "stack_c_series": (stack, PlantConfig(c_series=1e-6, r_parallel=1e5)),
                 "tube": (tube, PlantConfig()),
                 "static_current": (stack.with_mechanisms(amplifier_dynamics=False, leakage=False, creep=False),
                                    PlantConfig(source="current"))}[case]
    elec, modes, M, _ = twin.electrode_specs(cfg)
    rng = np.random.default_rng(n_members)
    members = [_perturbed(elec, modes, rng) for _ in range(n_members)]
    net = build_network(*_stacked(members), M)
    assert net.A.shape[0] == n_members and net.C.ndim == 3
    Phi, Gam = discretize_zoh(net.A, net.B, 2.5e-5)
    for b, (es, ms) in enumerate(members):
        one = build_network(es, ms, M)
        for f in "ABCD":
            np.testing.assert_array_equal(getattr(net, f)[b], getattr(one, f), err_msg=f"member {b} {f}")
        P1, G1 = discretize_zoh(one.A, one.B, 2.5e-5)
        np.testing.assert_array_equal(Phi[b], P1, err_msg=f"member {b} Phi")
        np.testing.assert_array_equal(Gam[b], G1, err_msg=f"member {b} Gamma")
    assert one.output_row == net.output_row and one.state_names == net.state_names


def test_member_arrays_in_some_fields_only(stack):
    elec, modes, M, _ = stack.electrode_specs(PlantConfig())
    rng = np.random.default_rng(8)
    members = [_perturbed(elec, modes, rng) for _ in range(3)]
    swept = ("c_p", "creep_tau", "mass")
    net = build_network(*_stacked(members, swept), M)
    for b, (es, ms) in enumerate(members):
        # member b: its own swept fields, member 0's everything else
        e0, m0 = copy.deepcopy(members[0][0]), copy.deepcopy(members[0][1])
        e0[0].c_p, e0[0].creep_tau, m0[0].mass = es[0].c_p, es[0].creep_tau, ms[0].mass
        one = build_network(e0, m0, M)
        for f in "ABCD":
            np.testing.assert_array_equal(getattr(net, f)[b], getattr(one, f), err_msg=f"member {b} {f}")
