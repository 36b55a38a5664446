"""Tests of the twin's linear network (plant/network.py): matrices, DC gains, resonances, exact ZOH.

Independent expectations: the network equations written out by hand for an RC
electrode, the quasi-static (DC) charge and displacement of the Goldfarb-Celanovic
structure with creep branches (thesis ch2 eqs 2.3-2.7), the open- and short-circuit
mechanical resonances, scipy's and python-control's zero-order-hold discretisation,
and the ZOH semigroup identities.
"""
import control
import numpy as np
import pytest
import scipy.signal as sps
from scipy.linalg import expm

from piezohybrid import PlantConfig, Twin
from piezohybrid.errors import PiezoValueError
from piezohybrid.plant.network import ElectrodeSpec, ModeSpec, build_network, discretize_zoh

STACK = "nec-ae0505d44h40"
TUBE = "pi-pt130.24"


def approx(value, rel=1e-12, abs=0.0):
    """pytest.approx without its default 1e-12 absolute tolerance (SI charges and lengths are tiny)."""
    return pytest.approx(value, rel=rel, abs=abs)


def _inputs(net, e=0):
    """Column indices of (u_cmd, v_h, h2, i_inj) of electrode e."""
    return net.input_cmd[e], net.input_vh[e], net.input_h2[e], net.input_iinj[e]


def _dc_state(net, u):
    """Quasi-static state for a constant input ``u``: solve A z = -B u without the q_int integrators.

    The delivered-charge states q_int are pure integrators of the current (their
    columns of A are zero without a series capacitor), so they are dropped.
    """
    keep = [i for i, n in enumerate(net.state_names) if not n.startswith("q_int")]
    assert np.all(net.A[:, [i for i in range(net.A.shape[0]) if i not in keep]] == 0.0)
    A = net.A[np.ix_(keep, keep)]
    B = net.B[keep]
    zr = np.linalg.solve(A, -B @ u)
    z = np.zeros(net.A.shape[0])
    z[keep] = zr
    return z


def _out(net, z, u, name, e=0):
    row = net.output_row[(name, e)]
    return float(net.C[row] @ z + net.D[row] @ u)


# --------------------------------------------------------------------------- hand-written RC electrode

def test_rc_electrode_matrices_match_hand_derivation():
    c, r, g = 2e-6, 100.0, 10.0
    net = build_network([ElectrodeSpec(c_p=c, r_leak=np.inf, t_p=0.0, r_series=r, amp_gain=g)], [],
                        np.zeros((0, 1)))
    iq, iqi = net.state_q[0], 1
    icmd, ivh, ih2, iinj = _inputs(net)
    # dq/dt = (G u - q/C - v_h)/R + i_inj, and the same for the delivered charge
    for row in (iq, iqi):
        assert net.A[row, iq] == approx(-1.0 / (r * c), rel=1e-15)
        assert net.A[row, iqi] == 0.0
        assert net.B[row, icmd] == approx(g / r, rel=1e-15)
        assert net.B[row, ivh] == approx(-1.0 / r, rel=1e-15)
        assert net.B[row, ih2] == 0.0
        assert net.B[row, iinj] == 1.0
    # outputs: i, v_pz = q/C + v_h, v_src = G u (static amplifier)
    ri, rv, rs = net.output_row[("i", 0)], net.output_row[("v_pz", 0)], net.output_row[("v_src", 0)]
    assert net.C[ri, iq] == approx(-1.0 / (r * c)) and net.D[ri, icmd] == approx(g / r)
    assert net.C[rv, iq] == approx(1.0 / c) and net.D[rv, ivh] == 1.0
    assert np.all(net.C[rs] == 0.0) and net.D[rs, icmd] == g
    assert net.state_vsrc[0] == -1


def test_leakage_and_amplifier_bandwidth_rows():
    c, r, rl, g, bw = 1e-6, 50.0, 5e6, 10.0, 8e3
    net = build_network([ElectrodeSpec(c_p=c, r_leak=rl, t_p=0.0, r_series=r, amp_gain=g, amp_bandwidth=bw)],
                        [], np.zeros((0, 1)))
    iq, iv = net.state_q[0], net.state_vsrc[0]
    icmd = net.input_cmd[0]
    wa = 2 * np.pi * bw
    assert iv >= 0
    # core charge loses v_pz / R_L, the delivered charge does not
    assert net.A[iq, iq] == approx(-1.0 / (r * c) - 1.0 / (rl * c), rel=1e-14)
    assert net.A[1, iq] == approx(-1.0 / (r * c), rel=1e-14)
    assert net.A[iq, iv] == approx(1.0 / r) and net.B[iq, icmd] == 0.0
    # first-order amplifier dv/dt = w_a (G u - v)
    assert net.A[iv, iv] == approx(-wa) and net.B[iv, icmd] == approx(wa * g)


# --------------------------------------------------------------------------- quasi-static structure

@pytest.mark.parametrize("creep", [False, True])
def test_dc_charge_and_displacement_follow_goldfarb_celanovic(creep):
    """At DC (i = 0): v_p = V, q_k = C_k V, k x = T (V + sum eta_k q_k / C_p), q = C_p V + sum q_k + T x."""
    cp, t, k, m, b, g = 3e-6, 5.0, 2e7, 4e-4, 3.0, 10.0
    cc, ct, ce = ((0.1 * cp, 0.2 * cp), (0.3, 3.0), (0.9, 0.6)) if creep else ((), (), ())
    el = ElectrodeSpec(c_p=cp, r_leak=np.inf, t_p=t, r_series=50.0, amp_gain=g, creep_c=cc, creep_tau=ct,
                       creep_eta=ce)
    net = build_network([el], [ModeSpec(m, b, k)], np.ones((1, 1)))
    u = np.zeros(net.B.shape[1])
    u_cmd = 4.0
    u[net.input_cmd[0]] = u_cmd
    z = _dc_state(net, u)
    v = g * u_cmd
    x_expect = t * v * (1.0 + sum(e * c / cp for e, c in zip(ce, cc))) / k
    q_expect = cp * v + sum(cc) * v + t * x_expect
    assert _out(net, z, u, "x") == approx(x_expect, rel=1e-10)
    assert _out(net, z, u, "q") == approx(q_expect, rel=1e-10)
    assert _out(net, z, u, "v_p") == approx(v, rel=1e-10)
    assert _out(net, z, u, "i") == approx(0.0, abs=1e-12 * v / 50.0)


def test_leakage_divides_the_dc_voltage():
    """With R_L the DC current V/(R + R_L) flows and v_pz = V R_L/(R + R_L)."""
    r, rl, g = 1e3, 1e5, 10.0
    net = build_network([ElectrodeSpec(c_p=1e-6, r_leak=rl, t_p=0.0, r_series=r, amp_gain=g)], [],
                        np.zeros((0, 1)))
    u = np.zeros(net.B.shape[1])
    u[net.input_cmd[0]] = 1.0
    z = _dc_state(net, u)
    assert _out(net, z, u, "v_pz") == approx(g * rl / (r + rl), rel=1e-12)
    assert _out(net, z, u, "i") == approx(g / (r + rl), rel=1e-12)


def test_leakage_is_across_the_terminals_including_the_hysteresis_voltage():
    """R_L is across the electrode (dq/dt = i - v_pz / R_L), so at DC the divider R, R_L sets v_pz whatever
    the slip voltage v_h: v_pz = V R_L/(R + R_L), i = V/(R + R_L), and v_p = v_pz - v_h carries the rest."""
    r, rl, g, vh = 1e3, 1e5, 10.0, 3.0
    net = build_network([ElectrodeSpec(c_p=1e-6, r_leak=rl, t_p=0.0, r_series=r, amp_gain=g)], [],
                        np.zeros((0, 1)))
    u = np.zeros(net.B.shape[1])
    u[net.input_cmd[0]] = 1.0
    u[net.input_vh[0]] = vh
    z = _dc_state(net, u)
    assert _out(net, z, u, "v_pz") == approx(g * rl / (r + rl), rel=1e-12)
    assert _out(net, z, u, "i") == approx(g / (r + rl), rel=1e-12)
    assert _out(net, z, u, "v_p") == approx(g * rl / (r + rl) - vh, rel=1e-12)


def test_twin_stack_charge_per_metre_is_the_network_dc_ratio():
    """The twin's small-signal charge per metre equals q/x of its own network at DC (no creep or leakage)."""
    twin = Twin(STACK).with_mechanisms(creep=False, leakage=False)
    electrodes, modes, M, _ = twin.electrode_specs(PlantConfig())
    net = build_network(electrodes, modes, M)
    u = np.zeros(net.B.shape[1])
    u[net.input_cmd[0]] = 1.0
    z = _dc_state(net, u)
    ratio = _out(net, z, u, "q") / _out(net, z, u, "x")
    assert ratio == approx(twin.charge_per_metre, rel=1e-9)
    # and q/V at DC is the core capacitance C_p + T^2/k
    assert _out(net, z, u, "q") / (twin.value("amplifier.gain")) == approx(twin.derived()["c_core"], rel=1e-9)


def test_tube_dc_deflections_from_quadrant_voltages():
    """Tube: x = g (V_x+ - V_x-), y = g (V_y+ - V_y-), z = -0.25 g_z sum V (no creep or leakage, static amplifier)."""
    twin = Twin(TUBE).with_mechanisms(creep=False, leakage=False, amplifier_dynamics=False)
    electrodes, modes, M, names = twin.electrode_specs(PlantConfig())
    net = build_network(electrodes, modes, M)
    gain_amp = twin.value("amplifier.gain")
    g_datasheet = twin.value("actuator.xy_deflection_at_rated_voltage") / twin.value("actuator.rated_voltage")
    d = twin.derived()
    g = d["t_p"] / d["stiffness"]  # the network's linear gain: the datasheet gain corrected for the slip voltage
    assert g > g_datasheet
    gz = twin.value("actuator.axial_stroke_at_rated_voltage") / twin.value("actuator.rated_voltage")
    volts = np.array([30.0, -10.0, 5.0, 20.0])
    u = np.zeros(net.B.shape[1])
    u[net.input_cmd] = volts / gain_amp
    z = _dc_state(net, u)
    x, y, zz = (float(net.C[net.output_row[("x", j)]] @ z) for j in range(3))
    assert names == ["x", "y", "z"]
    assert x == approx(g * (volts[0] - volts[1]), rel=1e-9)
    assert y == approx(g * (volts[2] - volts[3]), rel=1e-9)
    assert zz == approx(-0.25 * gz * volts.sum(), rel=1e-9)


# --------------------------------------------------------------------------- mechanics

def _mechanical_eigs(net):
    lam = np.linalg.eigvals(net.A)
    return lam[np.abs(lam.imag) > 0]


def test_open_circuit_resonance_is_stiffened_by_the_coupling():
    """Current source (no R): omega^2 = (k + T^2/C_p)/m, real part -b/(2m)."""
    cp, t, k, m, b = 3.4e-6, 5.7, 1.7e7, 3.8e-4, 3.3
    el = ElectrodeSpec(c_p=cp, r_leak=np.inf, t_p=t, r_series=np.inf, amp_gain=10.0)
    lam = _mechanical_eigs(build_network([el], [ModeSpec(m, b, k)], np.ones((1, 1))))
    assert lam.size == 2
    assert np.abs(lam[0]) ** 2 == approx((k + t * t / cp) / m, rel=1e-10)
    assert lam[0].real == approx(-b / (2 * m), rel=1e-10)


def test_stack_short_circuit_resonance_is_the_preset_34_khz():
    """A stiff voltage source (R -> 0) leaves the mechanical resonance sqrt(k/m) of the preset."""
    twin = Twin(STACK).with_mechanisms(creep=False, amplifier_dynamics=False)
    electrodes, modes, M, _ = twin.electrode_specs(PlantConfig())
    electrodes[0].r_series = 1e-7
    lam = _mechanical_eigs(build_network(electrodes, modes, M))
    f = np.abs(lam[0]) / (2 * np.pi)
    assert f == approx(twin.value("actuator.resonance"), rel=1e-6)
    zeta = -lam[0].real / np.abs(lam[0])
    assert zeta == approx(twin.value("actuator.damping_ratio"), rel=1e-5)


# --------------------------------------------------------------------------- zero-order hold

def _networks():
    out = []
    for name in (STACK, TUBE):
        for cfg in (PlantConfig(), PlantConfig(source="current"), PlantConfig(c_series=1e-6, r_parallel=1e6)):
            electrodes, modes, M, _ = Twin(name).electrode_specs(cfg)
            out.append(pytest.param(build_network(electrodes, modes, M), id=f"{name}-{cfg.source}-{cfg.c_series}"))
    return out


def _rel(a, b):
    """Largest entry-wise difference, relative to the largest entry of each column of b."""
    scale = np.maximum(np.abs(b).max(axis=0), 1e-300)
    return float((np.abs(a - b) / scale).max())


@pytest.mark.parametrize("net", _networks())
@pytest.mark.parametrize("h", [2.5e-5, 1e-4])
def test_zoh_equals_scipy_and_python_control(net, h):
    phi, gam = discretize_zoh(net.A, net.B, h)
    ad, bd, _, _, _ = sps.cont2discrete((net.A, net.B, net.C, net.D), h, method="zoh")
    sysd = control.c2d(control.ss(net.A, net.B, net.C, net.D), h, method="zoh")
    assert _rel(phi, ad) < 1e-12 and _rel(gam, bd) < 1e-12
    assert _rel(phi, sysd.A) < 1e-12 and _rel(gam, sysd.B) < 1e-12


@pytest.mark.parametrize("net", _networks()[:3])
def test_zoh_semigroup_identities(net):
    """Phi(2h) = Phi(h)^2 and Gamma(2h) = Phi(h) Gamma(h) + Gamma(h) (exact ZOH)."""
    h = 2.5e-5
    phi, gam = discretize_zoh(net.A, net.B, h)
    phi2, gam2 = discretize_zoh(net.A, net.B, 2 * h)
    assert _rel(phi @ phi, phi2) < 1e-9
    assert _rel(phi @ gam + gam, gam2) < 1e-9
    np.testing.assert_allclose(phi, expm(net.A * h), rtol=0, atol=1e-12 * np.abs(phi).max())


def test_zoh_scalar_closed_form():
    tau, h = 3e-4, 1e-4
    phi, gam = discretize_zoh(np.array([[-1 / tau]]), np.array([[1 / tau]]), h)
    assert phi[0, 0] == approx(np.exp(-h / tau), rel=1e-15)
    assert gam[0, 0] == approx(1 - np.exp(-h / tau), rel=1e-13)
    assert phi.flags.c_contiguous and gam.flags.c_contiguous


# --------------------------------------------------------------------------- bad input

def _el(**kw):
    base = dict(c_p=1e-6, r_leak=np.inf, t_p=1.0, r_series=50.0, amp_gain=10.0)
    base.update(kw)
    return ElectrodeSpec(**base)


@pytest.mark.parametrize("kwargs, field", [
    ({"c_p": 0.0}, "c_p"),
    ({"c_p": -1e-6}, "c_p"),
    ({"r_leak": -1.0}, "r_leak"),
    ({"r_series": 0.0}, "r_series"),
    ({"amp_gain": float("nan")}, "amp_gain"),
    ({"amp_bandwidth": -5.0}, "amp_bandwidth"),
    ({"t_p": -0.1}, "t_p"),
    ({"creep_c": (1e-7,), "creep_tau": (), "creep_eta": ()}, "creep"),
    ({"creep_c": (0.0,), "creep_tau": (1.0,), "creep_eta": (1.0,)}, "creep_c"),
    ({"creep_c": (1e-7,), "creep_tau": (-1.0,), "creep_eta": (1.0,)}, "creep_tau"),
    ({"r_series": np.inf, "c_series": 1e-6}, "c_series"),
])
def test_bad_electrode_names_the_field(kwargs, field):
    with pytest.raises(PiezoValueError, match=field):
        build_network([_el(**kwargs)], [ModeSpec(1e-3, 1.0, 1e6)], np.ones((1, 1)))


def test_bad_mode_and_coupling_shape():
    with pytest.raises(PiezoValueError, match="mass"):
        build_network([_el()], [ModeSpec(0.0, 1.0, 1e6)], np.ones((1, 1)))
    with pytest.raises(PiezoValueError, match="stiffness"):
        build_network([_el()], [ModeSpec(1e-3, 1.0, -1e6)], np.ones((1, 1)))
    with pytest.raises(PiezoValueError, match="coupling"):
        build_network([_el()], [ModeSpec(1e-3, 1.0, 1e6)], np.ones((2, 1)))


@pytest.mark.parametrize("h", [0.0, -1e-4, float("nan")])
def test_zoh_rejects_bad_step(h):
    with pytest.raises(PiezoValueError, match="h"):
        discretize_zoh(np.eye(1), np.eye(1), h)
