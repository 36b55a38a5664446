"""Voltage drive: the amplifier drives the piezo open loop (the baseline of ch2/ch3).

params: [0] amplifier gain G [V/V]. state: unused (length 1).
The reference is the desired amplifier output voltage [V]; the DAC gets ref / G.
"""
import numpy as np
from numba import njit

from .layout import OUT_AUX, OUT_DAC, OUT_IINJ, OUT_VSENSE

P_GAIN = 0
N_PARAMS = 1
N_STATE = 1


def voltage_params(amp_gain: float) -> np.ndarray:
    """Flat params for :func:`voltage_step`; ``amp_gain`` [V/V]."""
    return np.array([float(amp_gain)])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def voltage_step(state, params, ref, vs, disp, t, out):
    """One sample of open-loop voltage drive (see module docstring)."""
    out[OUT_DAC] = ref * (1.0 / params[P_GAIN])
    out[OUT_IINJ] = 0.0
    out[OUT_VSENSE] = 0.0
    out[OUT_AUX] = ref
