"""Model-based drift correction of the DCA (thesis ch5 eqs 12-13): a NARX charge model fused with the integrator.

``fused_step``: q_DCA[k] = q_opt[k-1] + Ts I_s[k], q_opt[k] = w_a q_DCA[k] + (1 - w_a) q_model[k],
V_o = k (q_d - q_opt) (the DCA's law and integrator, ``drive.dca``). The charge model maps the piezo
voltage [V] to its charge [C]; it is a fitted :class:`~piezohybrid.ident.narx.NarxModel` (any map:
ARX, semi-linear ANN, Sugeno) run in free run by the identification package's compiled step
(``ident.kernel.step``) on arrays stored inside the drive's own. The DSP computes the piezo voltage as
ch5 section 3 does, V_p = V_o - V_s, from the amplifier output it commanded at the previous sample (DAC
output times the amplifier gain, which the drive clamps to the amplifier's reach so the value it uses
is the one commanded) and the sensing voltage just measured. Rate rule: the model runs every M loop
samples (its sampling interval is M Ts) on the V_p of that sample, and its output is held between
updates.

params: the DCA's [0..5], then [6] w_a [-], [7] M [samples], [8] lowest and [9] highest amplifier
output [V], then the packed model (``ident.kernel.pack``'s params) from [10].
state: [0] q_opt [C], [1] last commanded amplifier output V_o [V], [2] held q_model [C], [3] samples
until the next model update, [4] last V_p fed to the model [V], then the packed model's state from [5].
out[AUX] is q_opt [C].
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import PiezoValueError, require_finite, require_in_range, require_int
from ..ident import kernel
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
F_HEAD = DCA_N_PARAMS + 4
F_S_VO = 1
F_S_QM = 2
F_S_CNT = 3
F_S_VP = 4
F_S_HEAD = 5

_OPTS = dict(cache=True, inline="always", _nrt=False, error_model="numpy")


@njit(**_OPTS)
def fuse(w_a, q_dca, q_model):
    """ch5 eq 12: w_a q_DCA + (1 - w_a) q_model [C]."""
    return w_a * q_dca + (1.0 - w_a) * q_model


@njit(**_OPTS)
def fused_step(state, params, ref, vs, disp, t, out):
    """Model-based drift correction (ch5 eqs 12-13) with the NARX charge model in free run."""
    if state[F_S_CNT] <= 0.0:
        vp = state[F_S_VO] - vs
        state[F_S_VP] = vp
        state[F_S_QM] = kernel.step(params[F_HEAD:], state[F_S_HEAD:], vp)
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


def fused_params(dca: np.ndarray, w_a: float, model_params: np.ndarray, every: int, v_lo: float,
                 v_hi: float) -> np.ndarray:
    """Params of :func:`fused_step`.

    dca : the DCA's params; w_a : weight of the integrator [-] in [0, 1];
    model_params : the packed model (``ident.kernel.pack(model)[0]``); every : model period
    in loop samples M (model dt = M Ts); v_lo, v_hi : amplifier output reach [V].
    """
    w_a = require_in_range("w_a", w_a, 0.0, 1.0)
    every = require_int("every", every, minimum=1)
    v_lo, v_hi = require_finite("v_lo", v_lo), require_finite("v_hi", v_hi)
    if v_lo >= v_hi:
        raise PiezoValueError(f"v_lo: expected a value below v_hi={v_hi}, got {v_lo}")
    block = np.asarray(model_params, dtype=float)
    if block.ndim != 1 or block.size < kernel.PAR_HEADER or int(block[kernel.PAR_SIZE]) != block.size:
        raise PiezoValueError(f"model_params: expected a packed model (ident.kernel.pack), got {block.size} values")
    return np.concatenate((dca, [w_a, float(every), v_lo, v_hi], block))


def fused_init_state(params: np.ndarray, model_state: np.ndarray) -> np.ndarray:
    """q_opt = q0, V_o = 0, held q_model = q0, model update due at the first sample, then ``model_state``."""
    return np.concatenate(([params[P_Q0], 0.0, params[P_Q0], 0.0, 0.0], np.asarray(model_state, dtype=float)))


def model_every(model_dt: float | None, ts: float) -> int:
    """Loop samples per model update M = model dt / ts [-]; refuses a dt [s] that is not a whole multiple of ``ts`` [s]."""
    if model_dt is None:
        raise PiezoValueError("model.dt: expected the model's sampling interval [s], got None")
    ratio = model_dt / ts
    m = int(round(ratio))
    if m < 1 or abs(ratio - m) > 1e-6 * max(ratio, 1.0):
        raise PiezoValueError(f"model.dt: expected a whole multiple of the controller period {ts:g} s, "
                              f"got {model_dt:g} s")
    return m


class FusedDCA(DCA):
    """Model-based drift correction of the DCA (ch5 eqs 12-13).

    model : fitted :class:`~piezohybrid.ident.narx.NarxModel` of charge [C] against piezo voltage [V]
        (any map, no exogenous signals); its dt must be a whole number M of controller periods (the
        model runs every M samples and is held between updates), and where it names its units they
        must be V in and C out.
    w_a : weight of the DCA's integrator [-] in [0, 1] (1: the plain DCA, 0: the model alone); see
        ``analysis.fusion.optimal_fusion_weight``.
    Other arguments as :class:`DCA`. The drive clamps its amplifier command to the amplifier's reach
    (the voltage the model is fed is then the one applied). The model starts at rest (zero history).
    """

    step = fused_step
    name = "fused"

    def __init__(self, model, w_a: float = 0.99, **dca_kwargs):
        super().__init__(**dca_kwargs)
        head = kernel.header(model)
        if model.spec.exog:
            raise PiezoValueError(f"model.spec.exog: expected the piezo voltage as the only input, "
                                  f"got exogenous signals {list(model.spec.exog_names)}")
        if head.dt is None:
            raise PiezoValueError("model.dt: expected the model's sampling interval [s], got None")
        kernel.require_compatible(head, head.dt, input_unit="V", output_unit="C", what="model")
        self.model = model
        self.w_a = require_in_range("w_a", w_a, 0.0, 1.0)
        self._packed = kernel.pack(model)

    def every(self, ts: float) -> int:
        """Loop samples per model update M for controller period ``ts`` [s] (:func:`model_every`)."""
        return model_every(self.model.dt, ts)

    def params(self, twin, ts):
        m = self.every(ts)
        kernel.require_compatible(kernel.header(self.model), m * ts, input_unit="V", output_unit="C", what="model")
        lo, hi = PIDDrive.reach(twin)
        return fused_params(super().params(twin, ts), self.w_a, self._packed[0], m, lo, hi)

    def init_state(self, params):
        return fused_init_state(params, self._packed[1])

    def describe(self):
        d = super().describe()
        head = kernel.header(self.model)
        d["model"] = {"dt": head.dt, "map_code": head.map_code, "first_index": head.first_index,
                      "features": list(self.model.spec.feature_names()), **self.model.signals}
        d.pop("_packed", None)
        return d
