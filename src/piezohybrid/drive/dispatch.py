"""One compiled entry point for every built-in drive (integer dispatch).

Numba caches a kernel only when its callees are fixed, so the engine calls
:func:`drive_step` with the drive's integer code (``layout.CODES``) instead of
a function object; each branch calls that drive's own step function.
The inverse-PI feedforward's params are ``[amplifier gain, *inverse_pi_params]``.
"""
from numba import njit

from .charge_amp import charge_amp_step, comstock_step
from .dca import dca_step
from .feedforward import inverse_pi_step
from .layout import (CHARGE_AMP, COMSTOCK, DCA, INVERSE_PI, OUT_AUX, OUT_DAC, OUT_IINJ,
                     OUT_VSENSE, PID, SENSORLESS, VOLTAGE)
from .pid import pid_step
from .sensorless import sensorless_step
from .voltage import voltage_step


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def drive_step(kind, state, params, ref, vs, disp, t, out):
    """Call the step function of drive ``kind`` (see ``layout.CODES``)."""
    if kind == DCA:
        dca_step(state, params, ref, vs, disp, t, out)
    elif kind == VOLTAGE:
        voltage_step(state, params, ref, vs, disp, t, out)
    elif kind == CHARGE_AMP:
        charge_amp_step(state, params, ref, vs, disp, t, out)
    elif kind == COMSTOCK:
        comstock_step(state, params, ref, vs, disp, t, out)
    elif kind == PID:
        pid_step(state, params, ref, vs, disp, t, out)
    elif kind == SENSORLESS:
        sensorless_step(state, params, ref, vs, disp, t, out)
    elif kind == INVERSE_PI:
        v = inverse_pi_step(state, params[1:], ref)
        out[OUT_DAC] = v / params[0]
        out[OUT_IINJ] = 0.0
        out[OUT_VSENSE] = 0.0
        out[OUT_AUX] = v
