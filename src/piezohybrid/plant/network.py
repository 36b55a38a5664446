"""Linear part of the twin: electrodes, creep branches, leakage, amplifier and mechanics.

The Goldfarb-Celanovic structure (thesis ch2 eqs 2.3-2.7, Fig 2.10) with the
hysteresis voltage v_h kept as an *input*, so the linear network can be
discretised exactly (zero-order hold) once, outside the loop. Per electrode e:

    v_p   = (q - sum_k q_k - T_e * sum_j M[j, e] x_j) / C_p          [V]
    v_pz  = v_h + v_p                                                [V] terminal voltage
    i     = (v_src - v_pz - q_int / C_ser) / R_ser + i_inj            [A] terminal current
    dq/dt     = i - v_pz / R_L            (core charge; R_L = leakage)
    dq_int/dt = i                         (charge delivered through the sensing element)
    dq_k/dt   = (v_p - q_k / C_k) / R_k   (dielectric-absorption / creep branches)
    dv_src/dt = w_a (G u_cmd - v_src)     (amplifier bandwidth; static if w_a is inf)

and per mechanical mode j:

    m_j x'' + b_j x' + k_j x = sum_e M[j, e] T_e (v_p + sum_k eta_k q_k / C_p + h2 / C_p) + F_ext

where h2 [C] is the strain-hysteresis input (a small second mechanism that charge
drive cannot remove). With eta_k = 1 a creep branch moves charge without
changing the strain at fixed terminal charge; eta_k < 1 lets charge drive creep a little.

Inputs, in order: u_cmd (E) [V at the amplifier input], v_h (E) [V],
h2 (E) [C], i_inj (E) [A], F_ext (J) [N].
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm
from scipy.linalg.lapack import dgebal

from ..errors import PiezoValueError, require_positive

OUTPUT_NAMES = ("i", "v_pz", "v_p", "q", "q_int", "v_src", "v_cser")


@dataclass
class ElectrodeSpec:
    """One electrode's linear electrical parameters (SI units).

    c_p : clamped capacitance [F]; r_leak : leakage resistance [Ohm] (inf: none);
    creep_c, creep_tau, creep_eta : branch capacitances [F], time constants [s]
    and strain efficiencies [1]; t_p : electromechanical ratio [N/V];
    r_series : resistance of the voltage-source path [Ohm] (inf: current source
    only); c_series : capacitance inserted in series [F] (inf: none);
    amp_gain : amplifier gain [V/V]; amp_bandwidth : [Hz] (inf: static).
    Any numeric field (creep tuples entry by entry) may hold a (members,) array:
    one value per member of a sweep (see :func:`build_network`).
    """

    c_p: float
    r_leak: float
    t_p: float
    r_series: float
    amp_gain: float
    amp_bandwidth: float = np.inf
    c_series: float = np.inf
    creep_c: tuple = ()
    creep_tau: tuple = ()
    creep_eta: tuple = ()


@dataclass
class ModeSpec:
    """One mechanical mode: mass [kg], damping [N s/m], stiffness [N/m] (each a number or a (members,) array)."""

    mass: float
    damping: float
    stiffness: float


@dataclass
class Network:
    """Continuous state-space model and the index maps the kernels need.

    A (nz, nz), B (nz, nu), C (n_out, nz), D (n_out, nu); with member-array specs each
    has a leading member axis (see :func:`build_network`).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    n_electrodes: int
    n_modes: int
    state_q: np.ndarray        # state index of each electrode's core charge
    state_vsrc: np.ndarray     # state index of the amplifier output (-1 if static)
    input_cmd: np.ndarray
    input_vh: np.ndarray
    input_h2: np.ndarray
    input_iinj: np.ndarray
    input_fext: np.ndarray
    output_row: dict = field(default_factory=dict)  # (name, electrode) -> row; ("x", j) -> row
    state_names: list = field(default_factory=list)


def build_network(electrodes: list[ElectrodeSpec], modes: list[ModeSpec], coupling: np.ndarray) -> Network:
    """Assemble A, B, C, D of the linear network (see module docstring).

    ``coupling`` is the (n_modes, n_electrodes) matrix M. Every numeric field of
    the specs may instead hold an array of shape (members,): the network of each
    member of a parameter sweep, assembled at once. A, B, C, D then have a leading
    member axis, and member b equals the network of the specs' values at b bit for
    bit (the same elementwise operations in the same order). Which fields are
    finite (leakage, series resistor and capacitor, amplifier bandwidth) and the
    creep branch counts are structure and must agree across members.
    """
    E, J = len(electrodes), len(modes)
    M = np.asarray(coupling, dtype=float)
    if M.shape != (J, E):
        raise PiezoValueError(f"coupling: expected shape {(J, E)}, got {M.shape}")
    nb = _members(electrodes, modes)
    names: list[str] = []
    sq, sqi, sk, sv = [], [], [], []
    for e, el in enumerate(electrodes):
        _check_electrode(e, el)
        sq.append(len(names)); names.append(f"q[{e}]")
        sqi.append(len(names)); names.append(f"q_int[{e}]")
        sk.append([]);
        for k in range(len(el.creep_c)):
            sk[e].append(len(names)); names.append(f"q_creep{k}[{e}]")
        if _finite(f"electrode {e} amp_bandwidth", el.amp_bandwidth):
            sv.append(len(names)); names.append(f"v_src[{e}]")
        else:
            sv.append(-1)
    sx, sxd = [], []
    for j in range(J):
        sx.append(len(names)); names.append(f"x[{j}]")
        sxd.append(len(names)); names.append(f"xd[{j}]")
    nz = len(names)
    u_cmd = np.arange(E); u_vh = E + np.arange(E); u_h2 = 2 * E + np.arange(E)
    u_iinj = 3 * E + np.arange(E); u_fext = 4 * E + np.arange(J)
    nu = 4 * E + J
    n = nz + nu
    eye = np.eye(n)

    def unit(i):  # a (1, n) row: broadcasts against the (members, 1) parameters
        return eye[i:i + 1]

    lead = (nb,) if nb else (1,)
    A = np.zeros(lead + (nz, nz)); B = np.zeros(lead + (nz, nu))
    rows: dict = {}
    out_forms: list[np.ndarray] = []
    vp_forms = []
    for e, el in enumerate(electrodes):
        c_p, t_p = _col(el.c_p), _col(el.t_p)
        vp = unit(sq[e])
        for k in sk[e]:
            vp = vp - unit(k)
        for j in range(J):
            vp = vp - t_p * M[j, e] * unit(sx[j])
        vp = vp / c_p
        vp_forms.append(vp)
        vpz = vp + unit(nz + u_vh[e])
        vsrc = unit(sv[e]) if sv[e] >= 0 else _col(el.amp_gain) * unit(nz + u_cmd[e])
        g_ser = 1.0 / _col(el.r_series) if _finite(f"electrode {e} r_series", el.r_series) else 0.0
        vcser = (unit(sqi[e]) / _col(el.c_series) if _finite(f"electrode {e} c_series", el.c_series)
                 else np.zeros((1, n)))
        i_form = g_ser * (vsrc - vpz - vcser) + unit(nz + u_iinj[e])
        g_leak = 1.0 / _col(el.r_leak) if _finite(f"electrode {e} r_leak", el.r_leak) else 0.0
        _set(A, B, nz, sq[e], i_form - g_leak * vpz)
        _set(A, B, nz, sqi[e], i_form)
        for k, idx in enumerate(sk[e]):
            ck = _col(el.creep_c[k]); rk = _col(el.creep_tau[k]) / ck
            _set(A, B, nz, idx, (vp - unit(idx) / ck) / rk)
        if sv[e] >= 0:
            wa = 2 * np.pi * _col(el.amp_bandwidth)
            _set(A, B, nz, sv[e], wa * (_col(el.amp_gain) * unit(nz + u_cmd[e]) - unit(sv[e])))
        for name, form in (("i", i_form), ("v_pz", vpz), ("v_p", vp), ("q", unit(sq[e])),
                           ("q_int", unit(sqi[e])), ("v_src", vsrc), ("v_cser", vcser)):
            rows[(name, e)] = len(out_forms); out_forms.append(form)
    for j, md in enumerate(modes):
        _positive(f"mode {j} mass", md.mass)
        _positive(f"mode {j} stiffness", md.stiffness)
        force = unit(nz + u_fext[j])
        for e, el in enumerate(electrodes):
            if M[j, e] == 0.0:
                continue
            c_p = _col(el.c_p)
            f_e = vp_forms[e] + unit(nz + u_h2[e]) / c_p
            for k, idx in enumerate(sk[e]):
                f_e = f_e + _col(el.creep_eta[k]) * unit(idx) / c_p
            force = force + M[j, e] * _col(el.t_p) * f_e
        _set(A, B, nz, sx[j], unit(sxd[j]))
        _set(A, B, nz, sxd[j], (force - _col(md.stiffness) * unit(sx[j]) - _col(md.damping) * unit(sxd[j]))
             / _col(md.mass))
        rows[("x", j)] = len(out_forms); out_forms.append(unit(sx[j]))
    if nb:
        F = np.stack([np.broadcast_to(f, lead + (n,)) for f in out_forms], axis=1)  # (members, outputs, n)
    else:
        A, B, F = A[0], B[0], np.concatenate(out_forms)
    return Network(A, B, np.ascontiguousarray(F[..., :nz]), np.ascontiguousarray(F[..., nz:]), E, J, np.array(sq),
                   np.array(sv), u_cmd, u_vh, u_h2, u_iinj, u_fext, rows, names)


def _members(electrodes, modes) -> int:
    """The member count of specs whose fields hold arrays (0 if every field is a number)."""
    sizes: dict = {}  # member count -> the first field that has it
    labelled = [(f"electrode {e}", s) for e, s in enumerate(electrodes)] + [(f"mode {j}", s) for j, s in enumerate(modes)]
    for label, spec in labelled:
        for name, v in vars(spec).items():
            for k, x in enumerate(v if isinstance(v, tuple) else (v,)):
                if not isinstance(x, np.ndarray) or x.ndim == 0:
                    continue
                field = f"{label} {name}" + (f"[{k}]" if isinstance(v, tuple) else "")
                if x.ndim > 1:
                    raise PiezoValueError(f"{field}: expected a number or a (members,) array, got shape {x.shape}")
                sizes.setdefault(len(x), field)
    if len(sizes) > 1:
        (n0, f0), (n1, f1) = list(sizes.items())[:2]
        raise PiezoValueError(f"{f1}: expected {n0} members (as {f0}), got {n1}")
    return next(iter(sizes)) if sizes else 0


def _col(v) -> np.ndarray | float:
    """A spec value as a (members, 1) column (a number stays a number)."""
    return v.astype(float).reshape(-1, 1) if isinstance(v, np.ndarray) and v.ndim else v


def _finite(name: str, v) -> bool:
    """Whether a structural value is finite; member arrays must agree (all finite or all inf)."""
    if not isinstance(v, np.ndarray):
        return math.isfinite(v)
    f = np.isfinite(v)
    if f.ndim and f.any() != f.all():
        raise PiezoValueError(f"{name}: expected finite for every member or for none (a batch shares one "
                              f"structure), got inf at members {np.flatnonzero(~f).tolist()}")
    return bool(np.all(f))


def _positive(name: str, v, allow_inf: bool = False) -> None:
    """``require_positive`` for a number or for each member of an array (naming the first bad member)."""
    if not isinstance(v, np.ndarray) or v.ndim == 0:
        require_positive(name, v, allow_inf=allow_inf)
        return
    x = np.asarray(v, dtype=float)
    ok = (x > 0) & (np.isfinite(x) | (allow_inf & (x == np.inf)))
    if not ok.all():
        b = int(np.flatnonzero(~ok)[0])
        require_positive(f"{name} (member {b})", x[b], allow_inf=allow_inf)  # raises, naming the member


def _set(A, B, nz, row, form):
    A[:, row, :] = form[:, :nz]
    B[:, row, :] = form[:, nz:]


def _check_electrode(e: int, el: ElectrodeSpec) -> None:
    _positive(f"electrode {e} c_p", el.c_p)
    _positive(f"electrode {e} r_leak", el.r_leak, allow_inf=True)
    _positive(f"electrode {e} r_series", el.r_series, allow_inf=True)
    _positive(f"electrode {e} c_series", el.c_series, allow_inf=True)
    _positive(f"electrode {e} amp_gain", el.amp_gain)
    _positive(f"electrode {e} amp_bandwidth", el.amp_bandwidth, allow_inf=True)
    t_p = np.atleast_1d(np.asarray(el.t_p, dtype=float))
    if np.any(t_p < 0):
        b = int(np.flatnonzero(t_p < 0)[0])
        member = f" (member {b})" if np.ndim(el.t_p) else ""
        raise PiezoValueError(f"electrode {e} t_p{member}: expected a value >= 0, got {t_p[b]}")
    n = {len(el.creep_c), len(el.creep_tau), len(el.creep_eta)}
    if len(n) != 1:
        raise PiezoValueError(f"electrode {e} creep branches: expected equal lengths, got {n}")
    for k, (c, tau) in enumerate(zip(el.creep_c, el.creep_tau)):
        _positive(f"electrode {e} creep_c[{k}]", c)
        _positive(f"electrode {e} creep_tau[{k}]", tau)
    if not _finite(f"electrode {e} r_series", el.r_series) and _finite(f"electrode {e} c_series", el.c_series):
        raise PiezoValueError(f"electrode {e} c_series: a series capacitor needs a voltage source (finite r_series)")


def discretize_zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation over ``h`` [s]: returns (Phi, Gamma).

    The exponential of the augmented matrix [[A h, B h], [0, 0]] is taken after
    a diagonal balancing (the network mixes coulombs, volts and metres, so its
    entries span twenty decades); balancing is a similarity transform and does
    not change the result, only the cost and accuracy of ``expm``. The balancing is
    LAPACK's dgebal (scaling only), called directly: ``scipy.linalg.matrix_balance``
    returns the same matrix and scale from it, with 13 us more of wrapping per call.
    ``A`` (members, nz, nz) and ``B`` (members, nz, nu) give each member's pair, the
    same as one call per member.
    """
    require_positive("h", h)
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    if A.ndim not in (2, 3) or B.ndim != A.ndim or A.shape[:-1] != B.shape[:-1] or A.shape[-1] != A.shape[-2]:
        raise PiezoValueError(f"A, B: expected shapes (nz, nz) and (nz, nu), or both with a leading member axis, "
                              f"got {A.shape} and {B.shape}")
    if A.ndim == 3:
        pairs = [discretize_zoh(a, b, h) for a, b in zip(A, B)]
        if len(pairs) == 1:
            return pairs[0][0][None], pairs[0][1][None]
        return np.stack([p for p, _ in pairs]), np.stack([g for _, g in pairs])
    nz, nu = B.shape
    aug = np.zeros((nz + nu, nz + nu))
    aug[:nz, :nz] = A * h
    aug[:nz, nz:] = B * h
    if not np.all(np.isfinite(aug)):
        r, c = np.argwhere(~np.isfinite(aug))[0]
        which = f"A[{r}, {c}]" if c < nz else f"B[{r}, {c - nz}]"
        raise PiezoValueError(f"network {which}: expected a finite entry, got {aug[r, c] / h} "
                              "(check the electrode and mode parameters)")
    bal, _, _, scale, info = dgebal(aug, scale=1, permute=0)
    if info != 0:
        raise PiezoValueError(f"network: balancing failed (LAPACK dgebal info {info})")
    ex = expm(bal) * scale[:, None] / scale[None, :]
    return np.ascontiguousarray(ex[:nz, :nz]), np.ascontiguousarray(ex[:nz, nz:])
