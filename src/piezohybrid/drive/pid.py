"""Displacement-feedback PID on the (simulated) sensor, with anti-windup (ch2 section 2.3.1).

u = kp e + ki * integral e + kd * filtered de/dt, e = ref - disp [m]; u is the
amplifier output voltage [V], limited to [u_min, u_max] (normally the rails).
Anti-windup by conditional integration: the integrator holds while the output
is saturated and the error would push it further into saturation. Either a
held integrator or a clamped output sets the drive's saturation flag.

params: [0] kp [V/m], [1] ki [V/(m s)], [2] kd [V s/m], [3] Ts [s], [4] u_min [V],
[5] u_max [V], [6] derivative filter time constant [s], [7] amplifier gain [V/V].
state: [0] integrator [V], [1] previous error [m], [2] filtered derivative [m/s].
"""
import numpy as np
from numba import njit

from ..errors import PiezoValueError, require_finite, require_limits, require_positive
from ..plant.twin import Twin
from .base import Drive
from .layout import OUT_SAT, write_out

P_KP, P_KI, P_KD, P_TS, P_UMIN, P_UMAX, P_TF, P_GAIN = range(8)
S_I, S_EPREV, S_D = 0, 1, 2


def pid_params(kp: float, ki: float, kd: float, ts: float, u_min: float, u_max: float,
               amp_gain: float, t_filter: float | None = None) -> np.ndarray:
    """Flat params for :func:`pid_step` (units in the module docstring)."""
    kp, ki, kd = (require_finite(n, v) for n, v in (("kp", kp), ("ki", ki), ("kd", kd)))
    for name, v in (("kp", kp), ("ki", ki), ("kd", kd)):
        if v < 0:
            raise PiezoValueError(f"{name}: expected a gain >= 0, got {v}")
    u_min, u_max = require_limits("u_min", u_min, "u_max", u_max)
    ts = require_positive("ts", ts)
    tf = 10 * ts if t_filter is None else require_positive("t_filter", t_filter)
    return np.array([kp, ki, kd, ts, u_min, u_max, tf, require_positive("amp_gain", amp_gain)])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def pid_step(state, params, ref, vs, disp, t, out):
    """One sample of the PID with conditional-integration anti-windup."""
    e = ref - disp
    ts = params[P_TS]
    a = ts / (params[P_TF] + ts)
    state[S_D] += a * ((e - state[S_EPREV]) / ts - state[S_D])
    state[S_EPREV] = e
    u_unsat = params[P_KP] * e + state[S_I] + params[P_KD] * state[S_D]
    trial = state[S_I] + params[P_KI] * ts * e
    u = params[P_KP] * e + trial + params[P_KD] * state[S_D]
    out[OUT_SAT] = 0.0
    if (u > params[P_UMAX] and e > 0.0) or (u < params[P_UMIN] and e < 0.0):
        u = u_unsat  # hold the integrator
        out[OUT_SAT] = 1.0
    else:
        state[S_I] = trial
    if u > params[P_UMAX]:
        u = params[P_UMAX]
        out[OUT_SAT] = 1.0
    elif u < params[P_UMIN]:
        u = params[P_UMIN]
        out[OUT_SAT] = 1.0
    write_out(out, u * (1.0 / params[P_GAIN]), 0.0, 0.0, state[S_I])


class PIDDrive(Drive):
    """Displacement-feedback PID on the twin's sensor (ch2 section 2.3.1), with anti-windup.

    kp [V/m], ki [V/(m s)], kd [V s/m]; u_min, u_max output limits [V] (default
    the amplifier rails). The reference is the desired displacement [m].
    """

    step = pid_step
    reference_unit = "m"
    aux_unit = "V"
    name = "pid"

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, u_min: float | None = None,
                 u_max: float | None = None, t_filter: float | None = None):
        self.kp, self.ki, self.kd = (float(require_finite(n, v)) for n, v in (("kp", kp), ("ki", ki), ("kd", kd)))
        for name in ("kp", "ki", "kd"):
            if getattr(self, name) < 0:
                raise PiezoValueError(f"{name}: expected a gain >= 0, got {getattr(self, name)}")
        self.u_min = None if u_min is None else require_finite("u_min", u_min)
        self.u_max = None if u_max is None else require_finite("u_max", u_max)
        if self.u_min is not None and self.u_max is not None and self.u_min >= self.u_max:
            raise PiezoValueError(f"u_min: expected a value below u_max={self.u_max}, got {self.u_min}")
        self.t_filter = None if t_filter is None else require_positive("t_filter", t_filter)

    @staticmethod
    def reach(twin: Twin) -> tuple[float, float]:
        """The amplifier output range the DAC can command [V]: rails, DAC range and input range times the gain."""
        v = twin.preset.values
        g = v["amplifier"]["gain"]
        hi = min(v["amplifier"]["rail_high"], g * v["dac"]["range"], g * v["amplifier"]["input_high"])
        lo = max(v["amplifier"]["rail_low"], -g * v["dac"]["range"], g * v["amplifier"]["input_low"])
        return lo, hi

    def params(self, twin, ts):
        lo, hi = self.reach(twin)
        lo = lo if self.u_min is None else self.u_min
        hi = hi if self.u_max is None else self.u_max
        return pid_params(self.kp, self.ki, self.kd, ts, lo, hi, twin.value("amplifier.gain"), self.t_filter)

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x, dtype=float)
