"""Voltage drive: the amplifier drives the piezo open loop (the baseline of ch2/ch3).

params: [0] amplifier gain G [V/V]. state: unused (length 1).
The reference is the desired amplifier output voltage [V]; the DAC gets ref / G.
"""
import numpy as np
from numba import njit

from ..errors import require_positive
from ..plant.twin import PlantConfig
from .base import Drive
from .layout import write_out

P_GAIN = 0
N_PARAMS = 1
N_STATE = 1


def voltage_params(amp_gain: float) -> np.ndarray:
    """Flat params for :func:`voltage_step`; ``amp_gain`` [V/V]."""
    return np.array([float(amp_gain)])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def voltage_step(state, params, ref, vs, disp, t, out):
    """One sample of open-loop voltage drive (see module docstring)."""
    write_out(out, ref * (1.0 / params[P_GAIN]), 0.0, 0.0, ref)


class VoltageDrive(Drive):
    """Open-loop voltage drive; the reference is the amplifier output voltage [V]."""

    step = voltage_step
    reference_unit = "V"
    aux_unit = "V"
    name = "voltage"

    def params(self, twin, ts):
        return voltage_params(twin.value("amplifier.gain"))

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x) * twin.volts_per_metre


class CapacitorInsertion(VoltageDrive):
    """Voltage drive through a capacitor in series with the piezo (ch2 eqs 2.11-2.13).

    c_series : inserted capacitance [F]. The reference is the amplifier output voltage [V].
    """

    name = "capacitor_insertion"

    def __init__(self, c_series: float = 1e-6):
        self.c_series = require_positive("c_series", c_series)

    def plant_config(self):
        return PlantConfig(c_series=self.c_series)

    def reference_from_displacement(self, twin, x, ts=None):
        c = twin.derived()["c_free"]
        return np.asarray(x) * twin.volts_per_metre * (self.c_series + c) / self.c_series
