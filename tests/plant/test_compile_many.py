"""Tests of compiling many twins at once (plant/twin.compile_many, network.build_network with member arrays).

Independent expectation: each member's plant equals the twin's own ``compile`` bit for bit
(the single compile is the one-member case, but the sweep goes through the stacked
member-array assembly, a different path through numpy), for sweeps that change the
electrical network, the actuator and the mechanics, for the tube with and without
coupling, and for lists that mix structures (grouped, each still its own plant). The
member-array network must equal the network of each member's numbers built alone.
"""
import copy

import numpy as np
import pytest

from piezohybrid import PlantConfig, Twin
from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.plant.network import build_network, discretize_zoh
from piezohybrid.plant.twin import compile_many

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"
FIELDS = ("PhiT", "GamT", "CrT", "DrT", "CiT", "DiT", "eidx", "signs", "hk", "hf", "hmax", "htheta", "shr", "shw",
          "shfrac", "isens", "elec", "phis", "gams")


def _assert_same_plant(a, b, label):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f"{label}: {f}")
    for f in "ABCD":
        np.testing.assert_array_equal(getattr(a.network, f), getattr(b.network, f), err_msg=f"{label}: network {f}")
    assert a.network.state_names == b.network.state_names and a.ts == b.ts and a.mode_names == b.mode_names


@pytest.mark.parametrize("cfg", [PlantConfig(), PlantConfig(source="current"), PlantConfig(c_series=1e-6)],
                         ids=["voltage", "current", "c_series"])
def test_stack_sweeps_equal_each_twins_own_compile(cfg):
    base = Twin(STACK)
    twins = [base.with_overrides({"sensing.sensing_resistor": rs, "actuator.capacitance": c,
                                  "actuator.damping_ratio": z})
             for rs, c, z in ((40.0, 3.4e-6, 0.05), (80.0, 3.0e-6, 0.08), (120.0, 3.8e-6, 0.03))]
    plants = compile_many(twins, None, cfg)
    for b, (twin, cp) in enumerate(zip(twins, plants)):
        _assert_same_plant(cp, twin.compile(None, cfg), f"member {b}")
    assert not np.array_equal(plants[0].PhiT, plants[1].PhiT)  # the members really differ


@pytest.mark.parametrize("coupling", [True, False])
def test_tube_sweep_equals_each_twins_own_compile(coupling):
    base = Twin(TUBE).with_mechanisms(coupling=coupling)
    twins = [base.with_overrides({"actuator.capacitance": c}) for c in (5e-9, 6e-9, 7e-9)]
    for b, (twin, cp) in enumerate(zip(twins, compile_many(twins, 2.5e-5))):
        _assert_same_plant(cp, twin.compile(2.5e-5), f"tube member {b}")


def test_mixed_structures_are_grouped_and_each_member_is_its_own_plant():
    s = Twin(STACK)
    twins = [s, s.with_mechanisms(creep=False), Twin(TUBE), s.with_overrides({"sensing.sensing_resistor": 70.0}),
             s.with_mechanisms(amplifier_dynamics=False), s]
    plants = compile_many(twins, 2.5e-5)
    for b, (twin, cp) in enumerate(zip(twins, plants)):
        _assert_same_plant(cp, twin.compile(2.5e-5), f"member {b}")
    assert plants[1].PhiT.shape[0] < plants[0].PhiT.shape[0]  # creep off: fewer states
    assert plants[2].eidx.shape[0] == 4


def _scaled(elec, modes, k):
    """Copies of the specs with c_p, r_series, the creep time constants and the mass scaled by ``k``
    (a number, or an array: one member per entry)."""
    e, m = copy.deepcopy(elec), copy.deepcopy(modes)
    e[0].c_p = elec[0].c_p * k
    e[0].r_series = elec[0].r_series / k
    e[0].creep_tau = tuple(t * k for t in elec[0].creep_tau)
    m[0].mass = modes[0].mass * k
    return e, m


def test_member_array_network_equals_each_members_own_network():
    s = Twin(STACK)
    elec, modes, M, _ = s.electrode_specs(PlantConfig())
    scales = np.array([1.0, 1.3, 0.7])
    net = build_network(*_scaled(elec, modes, scales), M)
    assert net.A.shape[0] == 3
    for b, k in enumerate(scales):
        ref = build_network(*_scaled(elec, modes, float(k)), M)
        for f in "ABCD":
            np.testing.assert_array_equal(getattr(net, f)[b], getattr(ref, f), err_msg=f"member {b} {f}")


def test_member_arrays_that_disagree_in_structure_or_length_or_value_are_errors():
    s = Twin(STACK)
    elec, modes, M, _ = s.electrode_specs(PlantConfig())
    e1 = copy.deepcopy(elec)
    e1[0].r_leak = np.array([1e9, np.inf])
    with pytest.raises(PiezoValueError,
                       match=r"r_leak: expected finite for every member or for none.*inf at members \[1\]"):
        build_network(e1, modes, M)
    e2 = copy.deepcopy(elec)
    e2[0].c_p = np.array([1e-6, 2e-6])
    e2[0].t_p = np.array([1.0, 2.0, 3.0])
    with pytest.raises(PiezoValueError, match=r"t_p: expected 2 members \(as electrode 0 c_p\), got 3"):
        build_network(e2, modes, M)
    e3 = copy.deepcopy(elec)
    e3[0].c_p = np.array([1e-6, -2e-6])
    with pytest.raises(PiezoValueError, match=r"c_p \(member 1\)"):
        build_network(e3, modes, M)
    e4 = copy.deepcopy(elec)
    e4[0].c_p = np.ones((2, 2))
    with pytest.raises(PiezoValueError,
                       match=r"electrode 0 c_p: expected a number or a \(members,\) array, got shape \(2, 2\)"):
        build_network(e4, modes, M)


def test_compile_many_rejects_a_bad_configuration_and_period():
    with pytest.raises(PiezoValueError, match="source"):
        compile_many([Twin(STACK)], None, PlantConfig(source="charge"))
    with pytest.raises(PiezoValueError, match="ts"):
        compile_many([Twin(STACK)], -1.0)


def test_bad_twins_member_signs_shapes_and_entries_are_errors_naming_them():
    s = Twin(STACK)
    with pytest.raises(PiezoTypeError, match=r"twins\[1\]: expected a Twin, got str"):
        compile_many([s, "nec"])
    elec, modes, M, _ = s.electrode_specs(PlantConfig())
    e1 = copy.deepcopy(elec)
    e1[0].t_p = np.array([1.0, -2.0])
    with pytest.raises(PiezoValueError, match=r"electrode 0 t_p \(member 1\): expected a value >= 0, got -2.0"):
        build_network(e1, modes, M)
    net = build_network(elec, modes, M)
    with pytest.raises(PiezoValueError, match=r"A, B: expected shapes"):
        discretize_zoh(net.A[None], net.B, 1e-5)
    A = net.A.copy()
    A[2, 3] = np.nan
    with pytest.raises(PiezoValueError, match=r"network A\[2, 3\]: expected a finite entry, got nan"):
        discretize_zoh(A, net.B, 1e-5)
