"""The twin's per-sample stages, each written once as a small scalar function.

Every loop calls these: the single-run loop (``engine.loop``) with one member, the
vectorised batch loop (``engine.stack8``) inside its ``for j in range(W)`` member loops.
Each stage is branch-free (conditional expressions on values both already computed
become selects), so LLVM can pack eight calls into vector instructions, and it returns
the same bits as the branching form. A stage returns the value before clipping where a
loop records a limit event (the loop decides how to count it), and takes its noise as
``noise * deviate`` drawn by the loop, which owns the order of the draws.
Units: volts, amperes, coulombs, metres, seconds.
"""
import numpy as np
from numba import njit

#: Magnitude below which states are flushed to zero (avoids subnormal arithmetic).
TINY = 1e-200

_OPTS = dict(cache=True, inline="always", _nrt=False, error_model="numpy")


@njit(**_OPTS)
def select(c, a, b):
    """``a if c else b`` with both arms already evaluated (a select, no branch)."""
    return a if c else b


@njit(**_OPTS)
def clip(v, lo, hi):
    """``v`` limited to ``[lo, hi]`` (``hi`` if above, ``lo`` if below)."""
    return select(v > hi, hi, select(v < lo, lo, v))


@njit(**_OPTS)
def outside(v, lo, hi):
    """True where ``v`` lies outside ``[lo, hi]`` (a limit event)."""
    return (v > hi) | (v < lo)


@njit(**_OPTS)
def quantize(v, lsb):
    """Round ``v`` to the nearest multiple of ``lsb`` [same unit]; no quantisation if lsb <= 0.

    The reciprocal is a multiplication off the loop's serial chain (a division on it
    costs about 15 cycles); the result differs from ``v / lsb`` only within one ulp of a tie.
    """
    qv = np.floor(v * (1.0 / lsb) + 0.5) * lsb
    return select(lsb <= 0.0, v, qv)


@njit(**_OPTS)
def flush(v):
    """``v`` or 0 where ``|v|`` <= TINY (decaying states would otherwise reach slow subnormals)."""
    return select(abs(v) > TINY, v, 0.0)


@njit(**_OPTS)
def with_noise(v, noise):
    """``v + noise`` where a noise term was drawn (``noise`` = sd * deviate; exactly ``v`` without)."""
    return select(noise != 0.0, v + noise, v)


@njit(**_OPTS)
def adc_input(vs_true, gain, offset, noise):
    """The ADC's input before clipping [V]: channel gain, offset and noise on the sensing voltage.

    ``vs_true`` [V] is R_T i; ``gain`` [V/V] the channel gain (input divider, isolation amplifier);
    ``offset`` [V] the offset at that instant (constant, drift and bias-current terms, ch5 eq 11);
    ``noise`` [V] the noise sample.
    """
    return with_noise(vs_true * gain + offset, noise)


@njit(**_OPTS)
def adc_output(v, v_range, lsb, gain_nom):
    """The DSP's reading of an ADC input ``v`` [V]: clip to +-``v_range``, quantise to ``lsb``,
    and undo the nominal channel gain ``gain_nom`` [V/V] (the DSP knows only the nominal one)."""
    return quantize(clip(v, -v_range, v_range), lsb) * (1.0 / gain_nom)


@njit(**_OPTS)
def sensor_reading(x_filtered, noise, resolution):
    """The displacement sensor's sample [m]: its low-passed output plus noise, to its resolution [m]."""
    return quantize(with_noise(x_filtered, noise), resolution)


@njit(**_OPTS)
def sensor_lowpass(x0, x1, x_true, phi, gam):
    """One exact-ZOH step of the sensor's second-order low-pass: (x0, x1) -> new (x0, x1) [m, m/s].

    ``phi`` = (p0, p1, p2, p3) is the row-major 2x2 transition matrix, ``gam`` = (g0, g1) its input column.
    """
    p0, p1, p2, p3 = phi
    g0, g1 = gam
    a0 = p0 * x0 + p1 * x1 + g0 * x_true
    a1 = p2 * x0 + p3 * x1 + g1 * x_true
    return flush(a0), flush(a1)


@njit(**_OPTS)
def dac_output(v, v_range, lsb):
    """The DAC's output [V] for a commanded ``v`` [V]: clipped to +-``v_range`` and quantised to ``lsb``."""
    return quantize(clip(v, -v_range, v_range), lsb)


@njit(**_OPTS)
def current_average(avg, i, alpha):
    """The amplifier's running average of |i| [A] after one sub-step (first order, weight ``alpha``)."""
    return avg + alpha * (abs(i) - avg)


@njit(**_OPTS)
def current_limit(avg, i_peak, i_avg):
    """The current limit in force [A]: the peak limit while the average stays within ``i_avg``."""
    return select(avg <= i_avg, i_peak, i_avg)


@njit(**_OPTS)
def envelope_play(u_up, u_down, r, z):
    """The generalised play of threshold ``r`` [input unit]: new output from output ``z`` (Al Janaideh,
    Rakheja and Su's form, z = max(g_l(u) - r, min(g_r(u) + r, z)), with the bounds applied in the
    classical play's order).

    ``u_up`` = g_l(u) is the loading (ascending) envelope function at the input, ``u_down`` = g_r(u) the
    unloading one; with both equal to ``u`` this is :func:`play`. Where the envelopes part by more than
    ``2 r`` the unloading bound wins.
    """
    return min(max(z, u_up - r), u_down + r)


@njit(**_OPTS)
def play(u, r, z):
    """The play (backlash) operator of threshold ``r``: its new output for input ``u`` from output ``z``."""
    return envelope_play(u, u, r, z)


@njit(**_OPTS)
def relay(u, alpha, beta, s):
    """A Preisach relay (ch2 eq 2.8): +1 when ``u >= alpha``, -1 when ``u <= beta``, else its value ``s``.

    ``alpha >= beta`` [input unit]; the +1 test is made first.
    """
    return 1.0 if u >= alpha else (-1.0 if u <= beta else s)


@njit(**_OPTS)
def slip_element(q, k, s, f, fk):
    """One Maxwell-slip (elasto-slide) element at charge ``q`` [C]; returns (v, dv/dq, s_next).

    Stiffness ``k`` [V/C], slider ``s`` [C], break-away voltage ``f`` [V], ``fk`` = f / k [C].
    Elastic: v = k (q - s), slope k, slider stays. Slipping: v = +-f, slope 0, the slider
    follows at q -+ f/k.
    """
    e = k * (q - s)
    up = e >= f
    dn = e <= -f
    v = select(up, f, select(dn, -f, e))
    dv = select(up | dn, 0.0, k)
    s_next = select(up, q - fk, select(dn, q + fk, s))
    return v, dv, s_next


@njit(**_OPTS)
def slip_first_guess(q_free, g, v_prev, slope_prev, q_prev):
    """The implicit slip solve's first guess [C]: q = q_free + g H(q) with H linearised about the last step."""
    return (q_free + g * (v_prev - slope_prev * q_prev)) / (1.0 - g * slope_prev)


@njit(**_OPTS)
def slip_converged(r, q, q_free):
    """The residual test of the slip solve: |r| within 1e-13 of the charges' scale [C]."""
    return abs(r) <= 1e-13 * (abs(q) + abs(q_free) + 1e-18)


@njit(**_OPTS)
def near_rail_band(rail_lo, rail_hi, fraction):
    """The (low, high) amplifier voltages [V] beyond which a run warns that a rail is near."""
    span = rail_hi - rail_lo
    return rail_lo + (1.0 - fraction) * span, rail_hi - (1.0 - fraction) * span


@njit(**_OPTS)
def theta_free_charge(q_network, theta, g, vh0):
    """The theta method's charge without the unknown end-of-step v_h, and that v_h's gain [C, C/V].

    ``q_network`` [C] is the network's step with v_h = 0; over the step the network sees
    (1 - theta) vh0 + theta vh1, ``g`` [C/V] = Gamma[q, v_h] (< 0). The step's charge is then
    q = q_free + theta g vh1, solved with :func:`slip_first_guess` and the element law.
    """
    return q_network + (1.0 - theta) * g * vh0, theta * g


@njit(**_OPTS)
def theta_mean(theta, vh0, vh1):
    """The v_h the network sees over a step [V]: (1 - theta) vh0 + theta vh1."""
    return (1.0 - theta) * vh0 + theta * vh1
