"""The digital charge amplifier (DCA), thesis ch3 eqs 1-10 and ch5 eqs 1-5.

The DSP integrates the sensing voltage, q_p = (1/R_T) * integral V_s dt
(ch3 eq 5, ch5 eq 5, with R_T = R_s || (R_p + R_inputADC), ch5 eq 4), and closes
a high-gain loop V_o = k (q_desired - q_measured) (ch3 eq 8). Works for the
stack's low-side and the tube's high-side sensing (the loop gives it V_s as
the voltage across R_s either way) and at any sampling rate.

params: [0] k [V/C] at the amplifier output, [1] R_T [Ohm], [2] Ts [s],
[3] amplifier gain G [V/V], [4] offset estimate subtracted from V_s [V]
(an auto-zero; 0 for none), [5] initial measured charge [C].
state: [0] measured charge q_m [C].
The reference is the desired charge [C]; out[AUX] is q_m.
"""
import numpy as np
from numba import njit

from ..errors import require_finite, require_positive
from .layout import OUT_AUX, OUT_DAC, OUT_IINJ, OUT_VSENSE

P_K = 0
P_RT = 1
P_TS = 2
P_GAIN = 3
P_OFFSET = 4
P_Q0 = 5
N_PARAMS = 6
S_Q = 0
N_STATE = 1


def dca_params(k: float, r_total: float, ts: float, amp_gain: float, offset: float = 0.0,
               q0: float = 0.0) -> np.ndarray:
    """Flat params for :func:`dca_step`.

    k [V/C], r_total R_T [Ohm], ts [s], amp_gain [V/V], offset [V] (subtracted
    from each V_s sample), q0 initial measured charge [C].
    """
    return np.array([require_positive("k", k), require_positive("r_total", r_total),
                     require_positive("ts", ts), require_positive("amp_gain", amp_gain),
                     require_finite("offset", offset), require_finite("q0", q0)])


def dca_init_state(params: np.ndarray) -> np.ndarray:
    """Initial state: the measured charge starts at params[P_Q0]."""
    return np.array([params[P_Q0]])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def dca_step(state, params, ref, vs, disp, t, out):
    """One DSP sample of the DCA: integrate V_s (eq 5), V_o = k (q_d - q_m) (eq 8)."""
    state[S_Q] += params[P_TS] * (vs - params[P_OFFSET]) * (1.0 / params[P_RT])
    v_o = params[P_K] * (ref - state[S_Q])
    out[OUT_DAC] = v_o * (1.0 / params[P_GAIN])
    out[OUT_IINJ] = 0.0
    out[OUT_VSENSE] = vs
    out[OUT_AUX] = state[S_Q]
