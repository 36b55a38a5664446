"""The DCA's three drift-removal baselines of thesis ch5 section 2, each a compiled step and its class.

The DCA integrates the sensing voltage, so an ADC offset V_bias makes the
measured charge ramp by V_bias / R_T per second (ch5 eq 11) and the output
voltage with it until a rail. Each drive here is the DCA of ``drive.dca``
(params [0..5] in its layout: k [V/C], R_T [Ohm], Ts [s], amplifier gain G
[V/V], offset [V], q0 [C]; state [0] the measured charge [C]) with one change,
and reuses the DCA's law (``dca_integrate``, ``dca_command``):

* **LPF bias estimator** (``lpf_step``): b[k] = b[k-1] + alpha (V_s[k] - b[k-1]),
  alpha = 1 - exp(-2 pi f_c Ts), and V_s - b is integrated. The integrand is
  V_s high-passed, so the measured charge is the true one through
  (1 - alpha)(1 - z^-1) / (1 - (1 - alpha) z^-1): a constant offset V_0 leaves
  a bounded charge error Ts V_0 (1 - alpha) / (alpha R_T) (about V_0 / (2 pi f_c R_T))
  instead of a ramp, and a signal below f_c is removed with the offset.
  params [6] alpha [-]; state [1] the bias estimate b [V].
* **Integrator reset** (``reset_step``): whenever the reference crosses a
  level (a sign change of ref - level between two samples, or ref landing on
  it), the measured charge is set to what the loop should have delivered,
  g ref[k-1] (g the loop's DC gain: the charge at t_k answers the command of
  sample k-1), discarding the drift accumulated since the last crossing.
  params [6] level [C], [7] g [-]; state [1] previous ref [C], [2] ref - level
  at the previous sample [C], [3] number of resets.
* **Leaky integrator** (``leaky_step``): q[k] = a q[k-1] + Ts (V_s - offset) / R_T
  with a = exp(-eps Ts), the discrete 1/(s + eps); a constant offset leaves
  Ts V_0 / (R_T (1 - a)) (about V_0 / (eps R_T)). params [6] a [-].

Every step writes out[AUX] = the charge estimate it controls on [C]. The
model-based drift correction (ch5 eqs 12-13) is in ``drive.drift_model``.
"""
import numpy as np
from numba import njit

from ..errors import require_finite, require_positive
from .dca import DCA, P_GAIN, P_K, P_OFFSET, P_Q0, P_RT, P_TS, S_Q, dca_command, dca_integrate
from .dca import N_PARAMS as DCA_N_PARAMS
from .layout import OUT_AUX, OUT_DAC, OUT_IINJ, OUT_VSENSE

# LPF bias estimator
L_ALPHA = DCA_N_PARAMS
L_S_BIAS = 1
# integrator reset
R_LEVEL = DCA_N_PARAMS
R_GAIN = DCA_N_PARAMS + 1
R_S_PREV_REF = 1
R_S_PREV_D = 2
R_S_COUNT = 3
# leaky integrator
K_A = DCA_N_PARAMS

_OPTS = dict(cache=True, inline="always", _nrt=False, error_model="numpy")


# ---------------------------------------------------------------------------
# laws (each written once)
# ---------------------------------------------------------------------------
@njit(**_OPTS)
def dca_outputs(params, ref, q, vs, out):
    """The DCA's outputs for the charge estimate ``q`` [C]: DAC voltage of ch3 eq 8 [V], V_s [V], q as AUX."""
    out[OUT_DAC] = dca_command(params[P_K], ref, q, params[P_GAIN])
    out[OUT_IINJ] = 0.0
    out[OUT_VSENSE] = vs
    out[OUT_AUX] = q


@njit(**_OPTS)
def lowpass_update(y, x, alpha):
    """First-order low-pass y + alpha (x - y) [unit of x]."""
    return y + alpha * (x - y)


@njit(**_OPTS)
def crossed(d_prev, d_now):
    """True when a signal d (ref - level) changes sign between two samples or lands on zero from off it."""
    return d_prev * d_now < 0.0 or (d_now == 0.0 and d_prev != 0.0)


# ---------------------------------------------------------------------------
# steps
# ---------------------------------------------------------------------------
@njit(**_OPTS)
def lpf_step(state, params, ref, vs, disp, t, out):
    """DCA with the LPF bias estimator: integrate V_s minus its low-pass estimate."""
    state[L_S_BIAS] = lowpass_update(state[L_S_BIAS], vs, params[L_ALPHA])
    state[S_Q] = dca_integrate(state[S_Q], vs - state[L_S_BIAS], params[P_OFFSET], params[P_TS], params[P_RT])
    dca_outputs(params, ref, state[S_Q], vs, out)


@njit(**_OPTS)
def leaky_step(state, params, ref, vs, disp, t, out):
    """DCA with the leaky integrator 1/(s + eps): q[k] = a q[k-1] + Ts I_s[k]."""
    state[S_Q] = dca_integrate(params[K_A] * state[S_Q], vs, params[P_OFFSET], params[P_TS], params[P_RT])
    dca_outputs(params, ref, state[S_Q], vs, out)


@njit(**_OPTS)
def reset_step(state, params, ref, vs, disp, t, out):
    """DCA whose integrator is reset to g ref[k-1] where the reference crosses the level."""
    d = ref - params[R_LEVEL]
    if crossed(state[R_S_PREV_D], d):
        state[S_Q] = params[R_GAIN] * state[R_S_PREV_REF]
        state[R_S_COUNT] += 1.0
    else:
        state[S_Q] = dca_integrate(state[S_Q], vs, params[P_OFFSET], params[P_TS], params[P_RT])
    state[R_S_PREV_D] = d
    state[R_S_PREV_REF] = ref
    dca_outputs(params, ref, state[S_Q], vs, out)


# ---------------------------------------------------------------------------
# params and state (validated once, outside the loop)
# ---------------------------------------------------------------------------
def lpf_alpha(cutoff: float, ts: float) -> float:
    """Smoothing factor of the bias estimator, 1 - exp(-2 pi f_c Ts) [-]; cutoff f_c [Hz], ts [s]."""
    return float(1.0 - np.exp(-2.0 * np.pi * require_positive("cutoff", cutoff) * require_positive("ts", ts)))


def lpf_params(dca: np.ndarray, cutoff: float) -> np.ndarray:
    """Params of :func:`lpf_step`: the DCA's params (``dca_params``) and the cut-off ``cutoff`` [Hz]."""
    return np.concatenate((dca, [lpf_alpha(cutoff, dca[P_TS])]))


def lpf_init_state(params: np.ndarray, bias0: float = 0.0) -> np.ndarray:
    """Measured charge q0 [C] and bias estimate ``bias0`` [V]."""
    return np.array([params[P_Q0], require_finite("bias0", bias0)])


def leaky_params(dca: np.ndarray, eps: float) -> np.ndarray:
    """Params of :func:`leaky_step`: the DCA's params and the leak rate ``eps`` [1/s]."""
    eps = require_positive("eps", eps)
    return np.concatenate((dca, [np.exp(-eps * dca[P_TS])]))


def reset_params(dca: np.ndarray, level: float, gain: float) -> np.ndarray:
    """Params of :func:`reset_step`: the DCA's params, the reference level [C] and the loop's DC gain g [-]."""
    return np.concatenate((dca, [require_finite("level", level), require_positive("gain", gain)]))


def reset_init_state(params: np.ndarray) -> np.ndarray:
    """q0 [C]; previous reference 0 (no crossing is detected at the first sample)."""
    return np.array([params[P_Q0], 0.0, 0.0, 0.0])


# ---------------------------------------------------------------------------
# classes: each a DCA with one change (loop gain, timing, offset estimate and
# displacement calibration are the DCA's; the reference is the desired charge [C])
# ---------------------------------------------------------------------------
class LowPassBiasDCA(DCA):
    """DCA with the LPF bias estimator (ch5 section 2, Bazghaleh et al. 2010).

    cutoff : f_c of the first-order bias estimator [Hz]; signals below it are
    removed with the offset. Other arguments as :class:`DCA`.
    """

    step = lpf_step
    name = "lpf"
    n_state = 2

    def __init__(self, cutoff: float = 0.5, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.cutoff = require_positive("cutoff", cutoff)

    def params(self, twin, ts):
        return lpf_params(super().params(twin, ts), self.cutoff)

    def init_state(self, params):
        return lpf_init_state(params)


class LeakyDCA(DCA):
    """DCA with the modified (leaky) integrator 1/(s + eps) in place of 1/s.

    eps : leak rate [1/s] (corner eps / (2 pi) [Hz]). Other arguments as :class:`DCA`.
    """

    step = leaky_step
    name = "leaky"
    n_state = 1

    def __init__(self, eps: float = 3.0, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.eps = require_positive("eps", eps)

    def params(self, twin, ts):
        return leaky_params(super().params(twin, ts), self.eps)

    def init_state(self, params):
        return np.array([params[P_Q0]])


class ResetDCA(DCA):
    """DCA whose integrator is reset where the reference crosses ``level``.

    level : reference level [C] (native charge reference; 0 for a reference
    centred on zero charge). At each crossing the measured charge is set to the
    loop's DC gain times the previous reference sample. Other arguments as :class:`DCA`.
    """

    step = reset_step
    name = "reset"
    n_state = 4

    def __init__(self, level: float = 0.0, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.level = require_finite("level", level)

    def params(self, twin, ts):
        return reset_params(super().params(twin, ts), self.level, self.dc_gain(twin, ts))

    def init_state(self, params):
        return reset_init_state(params)
