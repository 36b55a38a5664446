"""Drift-free charge drives: the DCA's drift remedies of thesis ch5 as compiled step functions.

The DCA integrates the sensing voltage, so an ADC offset V_bias makes the
measured charge ramp by V_bias / R_T per second (ch5 eq 11) and the output
voltage with it until a rail. Each drive here is the DCA of ``drive.dca``
(params [0..5] in its layout: k [V/C], R_T [Ohm], Ts [s], amplifier gain G
[V/V], offset [V], q0 [C]; state [0] the measured charge [C]) with one change:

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
* **Model-based drift correction** (``fused_step``, ch5 eqs 12-13):
  q_DCA[k] = q_opt[k-1] + Ts I_s[k], q_opt[k] = w_a q_DCA[k] + (1 - w_a) q_model[k],
  V_o = k (q_d - q_opt). The charge model maps the piezo voltage to its charge;
  the DSP computes the piezo voltage as ch5 section 3 does, V_p = V_o - V_s,
  from the amplifier output it commanded at the previous sample (DAC output
  times the amplifier gain, which the drive clamps to the amplifier's reach so
  the value it uses is the one commanded) and the sensing voltage just measured.
  Rate rule: the model runs every M loop samples (its sampling interval is
  M Ts) on the V_p of that sample, and its output is held between updates.
  params [6] w_a [-], [7] M [samples], [8] lowest and [9] highest amplifier
  output [V], [10] length of the model block, then the model's own params;
  state [1] last commanded amplifier output V_o [V], [2] held q_model [C],
  [3] samples until the next model update, [4] last V_p fed to the model [V],
  then the model's own state.

The model block (``charge_model_step``) is a linear charge map in free run,
y[k] = c + sum_i a_i y[k-i] + sum_j b_j u[k-j] (i = 1..n_a, j = 0..n_b-1):
params [n_a, n_b, c, a_1..a_na, b_0..b_{nb-1}] (y [C], u [V]); state
[y[k-1]..y[k-na], u[k-1]..u[k-nb+1]].

Every step writes out[AUX] = the charge estimate it controls on [C].
"""
import numpy as np
from numba import njit

from ..errors import PiezoValueError, require_finite, require_in_range, require_int, require_positive
from .dca import N_PARAMS as DCA_N_PARAMS
from .dca import P_GAIN, P_K, P_OFFSET, P_Q0, P_RT, P_TS, S_Q
from .layout import OUT_AUX, OUT_DAC, OUT_IINJ, OUT_SAT, OUT_VSENSE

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
# model-based drift correction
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


# ---------------------------------------------------------------------------
# laws (each written once)
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def dca_charge_increment(params, vs):
    """Charge through R_T over one sample, Ts (V_s - offset) / R_T [C] (ch3 eq 5, ch5 eq 5)."""
    return params[P_TS] * (vs - params[P_OFFSET]) * (1.0 / params[P_RT])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def dca_command(params, ref, q, vs, out):
    """V_o = k (q_d - q) (ch3 eq 8) written to ``out`` as the DAC voltage; returns V_o [V]."""
    v_o = params[P_K] * (ref - q)
    out[OUT_DAC] = v_o * (1.0 / params[P_GAIN])
    out[OUT_IINJ] = 0.0
    out[OUT_VSENSE] = vs
    out[OUT_AUX] = q
    return v_o


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def lowpass_update(y, x, alpha):
    """First-order low-pass y + alpha (x - y) [unit of x]."""
    return y + alpha * (x - y)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def fuse(w_a, q_dca, q_model):
    """ch5 eq 12: w_a q_DCA + (1 - w_a) q_model [C]."""
    return w_a * q_dca + (1.0 - w_a) * q_model


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def crossed(d_prev, d_now):
    """True when a signal d (ref - level) changes sign between two samples or lands on zero from off it."""
    return d_prev * d_now < 0.0 or (d_now == 0.0 and d_prev != 0.0)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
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


# ---------------------------------------------------------------------------
# steps
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def lpf_step(state, params, ref, vs, disp, t, out):
    """DCA with the LPF bias estimator: integrate V_s minus its low-pass estimate."""
    state[L_S_BIAS] = lowpass_update(state[L_S_BIAS], vs, params[L_ALPHA])
    state[S_Q] += dca_charge_increment(params, vs - state[L_S_BIAS])
    dca_command(params, ref, state[S_Q], vs, out)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def leaky_step(state, params, ref, vs, disp, t, out):
    """DCA with the leaky integrator 1/(s + eps): q[k] = a q[k-1] + Ts I_s[k]."""
    state[S_Q] = params[K_A] * state[S_Q] + dca_charge_increment(params, vs)
    dca_command(params, ref, state[S_Q], vs, out)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def reset_step(state, params, ref, vs, disp, t, out):
    """DCA whose integrator is reset to g ref[k-1] where the reference crosses the level."""
    d = ref - params[R_LEVEL]
    if crossed(state[R_S_PREV_D], d):
        state[S_Q] = params[R_GAIN] * state[R_S_PREV_REF]
        state[R_S_COUNT] += 1.0
    else:
        state[S_Q] += dca_charge_increment(params, vs)
    state[R_S_PREV_D] = d
    state[R_S_PREV_REF] = ref
    dca_command(params, ref, state[S_Q], vs, out)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def fused_step(state, params, ref, vs, disp, t, out):
    """Model-based drift correction (ch5 eqs 12-13) with the charge model in free run."""
    if state[F_S_CNT] <= 0.0:
        vp = state[F_S_VO] - vs
        state[F_S_VP] = vp
        state[F_S_QM] = charge_model_step(params, F_HEAD, state, F_S_HEAD, vp)
        state[F_S_CNT] = params[F_M]
    state[F_S_CNT] -= 1.0
    q_dca = state[S_Q] + dca_charge_increment(params, vs)
    state[S_Q] = fuse(params[F_W], q_dca, state[F_S_QM])
    v_o = dca_command(params, ref, state[S_Q], vs, out)
    out[OUT_SAT] = 0.0
    if v_o > params[F_VHI]:
        v_o = params[F_VHI]
        out[OUT_SAT] = 1.0
    elif v_o < params[F_VLO]:
        v_o = params[F_VLO]
        out[OUT_SAT] = 1.0
    out[OUT_DAC] = v_o * (1.0 / params[P_GAIN])
    state[F_S_VO] = v_o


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
