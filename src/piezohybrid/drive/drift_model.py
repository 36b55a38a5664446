"""Model-based drift correction of the DCA (thesis ch5 eqs 12-13): a charge model fused with the integrator.

``fused_step``: q_DCA[k] = q_opt[k-1] + Ts I_s[k], q_opt[k] = w_a q_DCA[k] + (1 - w_a) q_model[k],
V_o = k (q_d - q_opt) (the DCA's law, ``drive.dca``). The charge model maps the piezo voltage to its
charge; the DSP computes the piezo voltage as ch5 section 3 does, V_p = V_o - V_s, from the amplifier
output it commanded at the previous sample (DAC output times the amplifier gain, which the drive clamps
to the amplifier's reach so the value it uses is the one commanded) and the sensing voltage just
measured. Rate rule: the model runs every M loop samples (its sampling interval is M Ts) on the V_p of
that sample, and its output is held between updates.

params: the DCA's [0..5], then [6] w_a [-], [7] M [samples], [8] lowest and [9] highest amplifier
output [V], [10] length of the model block, then the model's own params.
state: [0] q_opt [C], [1] last commanded amplifier output V_o [V], [2] held q_model [C], [3] samples
until the next model update, [4] last V_p fed to the model [V], then the model's own state.

The model block (``charge_model_step``) is a linear charge map in free run,
y[k] = c + sum_i a_i y[k-i] + sum_j b_j u[k-j] (i = 1..n_a, j = 0..n_b-1):
params [n_a, n_b, c, a_1..a_na, b_0..b_{nb-1}] (y [C], u [V]); state
[y[k-1]..y[k-na], u[k-1]..u[k-nb+1]]. out[AUX] is q_opt [C].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from ..errors import PiezoTypeError, PiezoValueError, require_finite, require_in_range, require_int
from ..plant.stages import clip, outside
from .dca import DCA, P_GAIN, P_OFFSET, P_Q0, P_RT, P_TS, S_Q, dca_integrate
from .dca import N_PARAMS as DCA_N_PARAMS
from .drift import dca_outputs
from .layout import OUT_DAC, OUT_SAT
from .pid import PIDDrive

F_W = DCA_N_PARAMS
F_M = DCA_N_PARAMS + 1
F_VLO = DCA_N_PARAMS + 2
F_VHI = DCA_N_PARAMS + 3
F_NMODEL = DCA_N_PARAMS + 4
F_HEAD = DCA_N_PARAMS + 5
F_S_VO = 1
F_S_QM = 2
F_S_CNT = 3
F_S_VP = 4
F_S_HEAD = 5
# charge model block
M_NA = 0
M_NB = 1
M_C = 2
M_HEAD = 3

_OPTS = dict(cache=True, inline="always", _nrt=False, error_model="numpy")


@njit(**_OPTS)
def fuse(w_a, q_dca, q_model):
    """ch5 eq 12: w_a q_DCA + (1 - w_a) q_model [C]."""
    return w_a * q_dca + (1.0 - w_a) * q_model


@njit(**_OPTS)
def charge_model_step(params, p0, state, s0, u):
    """One free-run sample of the linear charge map stored at ``params[p0:]``, ``state[s0:]``; returns y [C]."""
    na = int(params[p0 + M_NA])
    nb = int(params[p0 + M_NB])
    pa = p0 + M_HEAD
    pb = pa + na
    su = s0 + na
    y = params[p0 + M_C] + params[pb] * u
    for i in range(na):
        y += params[pa + i] * state[s0 + i]
    for j in range(1, nb):
        y += params[pb + j] * state[su + j - 1]
    for j in range(nb - 2, 0, -1):
        state[su + j] = state[su + j - 1]
    if nb > 1:
        state[su] = u
    for i in range(na - 1, 0, -1):
        state[s0 + i] = state[s0 + i - 1]
    if na > 0:
        state[s0] = y
    return y


@njit(**_OPTS)
def fused_step(state, params, ref, vs, disp, t, out):
    """Model-based drift correction (ch5 eqs 12-13) with the charge model in free run."""
    if state[F_S_CNT] <= 0.0:
        vp = state[F_S_VO] - vs
        state[F_S_VP] = vp
        state[F_S_QM] = charge_model_step(params, F_HEAD, state, F_S_HEAD, vp)
        state[F_S_CNT] = params[F_M]
    state[F_S_CNT] -= 1.0
    q_dca = dca_integrate(state[S_Q], vs, params[P_OFFSET], params[P_TS], params[P_RT])
    state[S_Q] = fuse(params[F_W], q_dca, state[F_S_QM])
    dca_outputs(params, ref, state[S_Q], vs, out)
    v_o = out[OUT_DAC] * params[P_GAIN]
    out[OUT_SAT] = 1.0 if outside(v_o, params[F_VLO], params[F_VHI]) else 0.0
    v_o = clip(v_o, params[F_VLO], params[F_VHI])
    out[OUT_DAC] = v_o * (1.0 / params[P_GAIN])
    state[F_S_VO] = v_o


def charge_model_params(a, b, c: float) -> np.ndarray:
    """Flat block of :func:`charge_model_step` for y[k] = c + sum a_i y[k-i] + sum b_j u[k-j].

    a : output coefficients a_1..a_na [-]; b : input coefficients b_0..b_{nb-1}
    [C/V] (at least one); c : intercept [C].
    """
    a = np.atleast_1d(np.asarray(a, dtype=float))
    b = np.atleast_1d(np.asarray(b, dtype=float))
    if a.ndim != 1 or b.ndim != 1 or b.size < 1:
        raise PiezoValueError(f"b: expected at least one input coefficient, got shape {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise PiezoValueError("a, b: expected finite coefficients, got a NaN or inf")
    return np.concatenate(([a.size, b.size, require_finite("c", c)], a, b))


def charge_model_state(block: np.ndarray, u0: float = 0.0) -> np.ndarray:
    """Model state at rest at input ``u0`` [V]: output history at the map's fixed point (if stable)."""
    na, nb = int(block[M_NA]), int(block[M_NB])
    a = block[M_HEAD:M_HEAD + na]
    b = block[M_HEAD + na:M_HEAD + na + nb]
    denom = 1.0 - float(np.sum(a))
    y0 = (block[M_C] + float(np.sum(b)) * u0) / denom if abs(denom) > 1e-12 else 0.0
    return np.concatenate((np.full(na, y0), np.full(nb - 1, u0)))


def fused_params(dca: np.ndarray, w_a: float, model_block: np.ndarray, every: int, v_lo: float,
                 v_hi: float) -> np.ndarray:
    """Params of :func:`fused_step`.

    dca : the DCA's params; w_a : weight of the integrator [-] in [0, 1];
    model_block : :func:`charge_model_params`; every : model period in loop
    samples M (model dt = M Ts); v_lo, v_hi : amplifier output reach [V].
    """
    w_a = require_in_range("w_a", w_a, 0.0, 1.0)
    every = require_int("every", every, minimum=1)
    v_lo, v_hi = require_finite("v_lo", v_lo), require_finite("v_hi", v_hi)
    if v_lo >= v_hi:
        raise PiezoValueError(f"v_lo: expected a value below v_hi={v_hi}, got {v_lo}")
    block = np.asarray(model_block, dtype=float)
    return np.concatenate((dca, [w_a, float(every), v_lo, v_hi, float(block.size)], block))


def fused_init_state(params: np.ndarray, model_state: np.ndarray) -> np.ndarray:
    """q_opt = q0, V_o = 0, held q_model = q0, model update due at the first sample, then ``model_state``."""
    return np.concatenate(([params[P_Q0], 0.0, params[P_Q0], 0.0, 0.0], np.asarray(model_state, dtype=float)))


@dataclass(frozen=True)
class ChargeMap:
    """A linear charge model y[k] = c + sum a_i y[k-i] + sum b_j u[k-j] at interval ``dt``.

    a : output coefficients a_1..a_na [-]; b : input coefficients b_0.. [C/V];
    c : intercept [C]; dt : sampling interval [s]. The input is the piezo
    voltage [V], the output its charge [C].
    """

    a: tuple
    b: tuple
    c: float
    dt: float

    def block(self) -> np.ndarray:
        """Flat block of ``charge_model_step``."""
        return charge_model_params(self.a, self.b, self.c)

    def simulate(self, u) -> np.ndarray:
        """Free run over the input ``u`` [V] from rest at u[0] [C]: the reference for tests and statistics."""
        u = np.asarray(u, dtype=float)
        a, b = np.asarray(self.a, float), np.asarray(self.b, float)
        blk = self.block()
        st = charge_model_state(blk, float(u[0]))
        na = a.size
        y_hist = list(st[:na])
        u_hist = [float(u[0])] * (b.size - 1)
        out = np.empty(u.size)
        for k, uk in enumerate(u):
            y = self.c + b[0] * uk + sum(a[i] * y_hist[i] for i in range(na)) \
                + sum(b[j] * u_hist[j - 1] for j in range(1, b.size))
            u_hist = ([uk] + u_hist)[:b.size - 1]
            y_hist = ([y] + y_hist)[:na]
            out[k] = y
        return out


def charge_map_from_model(model) -> ChargeMap:
    """The :class:`ChargeMap` of a fitted linear (ARX) NARX model of charge [C] against piezo voltage [V].

    Accepts a :class:`~piezohybrid.ident.narx.NarxModel` with an ARX map and no
    extremum or exogenous features; its coefficients in physical units are read
    by evaluating the map (with its normalisers) at the origin and at each unit
    regressor. A model whose training metadata names other units is refused.
    """
    from ..ident.narx import NarxModel
    if isinstance(model, ChargeMap):
        return model
    if not isinstance(model, NarxModel):
        raise PiezoTypeError(f"model: expected a ChargeMap or a fitted NarxModel, got {type(model).__name__}")
    if not model.is_fitted:
        raise PiezoValueError("model: expected a fitted NarxModel, got an unfitted one")
    if model.kind_ != "arx":
        raise PiezoValueError(f"model: expected an ARX charge map (the drive's compiled model step is linear), "
                              f"got a {model.kind_!r} map")
    spec = model.spec
    if spec.uses_extrema or spec.exog:
        raise PiezoValueError(f"model: expected lagged piezo voltage and charge only, got features "
                              f"{spec.feature_names()}")
    if model.dt is None:
        raise PiezoValueError("model.dt: expected the model's sampling interval [s], got None")
    tr = getattr(model, "training_", {}) or {}
    for key, unit in (("input_unit", "V"), ("output_unit", "C")):
        got = tr.get(key)
        if got not in (None, "", unit):
            raise PiezoValueError(f"model.training_[{key!r}]: expected {unit!r} (piezo voltage in, charge out), "
                                  f"got {got!r}")
    nf = spec.n_features
    X = np.vstack((np.zeros(nf), np.eye(nf)))
    y = model.predict_regressors(X)
    c = float(y[0])
    w = y[1:] - c
    b = np.zeros(spec.delay + spec.input_lags + 1)
    b[spec.delay:] = w[:spec.input_lags + 1]
    a = w[spec.input_lags + 1:spec.input_lags + 1 + spec.output_lags]
    return ChargeMap(tuple(float(v) for v in a), tuple(float(v) for v in b), c, float(model.dt))


class FusedDCA(DCA):
    """Model-based drift correction of the DCA (ch5 eqs 12-13).

    model : :class:`ChargeMap` or a fitted ARX NarxModel of charge [C] against
        piezo voltage [V]; its interval must be a whole number M of controller
        periods (the model runs every M samples and is held between updates).
    w_a : weight of the DCA's integrator [-] in [0, 1] (1: the plain DCA, 0: the
        model alone); see ``analysis.fusion.optimal_fusion_weight``.
    Other arguments as :class:`DCA`. The drive clamps its amplifier command to
    the amplifier's reach (the voltage the model is fed is then the one applied).
    """

    step = fused_step
    name = "fused"

    def __init__(self, model, w_a: float = 0.99, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.model = charge_map_from_model(model)
        self.w_a = require_in_range("w_a", w_a, 0.0, 1.0)

    def every(self, ts: float) -> int:
        """Loop samples per model update M = model dt / ts; refuses a dt that is not a multiple of ``ts`` [s]."""
        ratio = self.model.dt / ts
        m = int(round(ratio))
        if m < 1 or abs(ratio - m) > 1e-6 * max(ratio, 1.0):
            raise PiezoValueError(f"model.dt: expected a whole multiple of the controller period {ts:g} s, "
                                  f"got {self.model.dt:g} s")
        return m

    def params(self, twin, ts):
        lo, hi = PIDDrive.reach(twin)
        return fused_params(super().params(twin, ts), self.w_a, self.model.block(), self.every(ts), lo, hi)

    def init_state(self, params):
        return fused_init_state(params, charge_model_state(self.model.block(), 0.0))

    def describe(self):
        d = super().describe()
        d["model"] = {"a": list(self.model.a), "b": list(self.model.b), "c": self.model.c, "dt": self.model.dt}
        return d
