"""Shared layout of every drive step function.

A drive is ``step(state, params, ref, vs, disp, t, out)``: ``state`` and
``params`` are flat float64 arrays (layouts in each drive's module), ``ref`` is
the reference sample, ``vs`` the sensing voltage reconstructed from the ADC [V],
``disp`` the displacement-sensor sample [m], ``t`` the time [s]. It writes:

- ``out[OUT_DAC]``: DAC voltage [V] (voltage-source drives);
- ``out[OUT_IINJ]``: current injected by a current-source drive [A];
- ``out[OUT_VSENSE]``: voltage across the drive's own sensing element [V]
  (the voltage drop, e.g. the sensing capacitor of a charge amplifier);
- ``out[OUT_AUX]``: the drive's internal estimate (measured charge [C],
  integrator state, ...) for the result;
- ``out[OUT_SAT]``: 1.0 when the drive clamped its own output this sample
  (recorded as a ``drive_saturation`` event), else 0.0.

:func:`write_out` writes the first four in one call.
"""
from numba import njit

OUT_DAC = 0
OUT_IINJ = 1
OUT_VSENSE = 2
OUT_AUX = 3
OUT_SAT = 4
N_OUT = 5


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def write_out(out, dac, iinj, vsense, aux):
    """Write a drive step's DAC voltage [V], injected current [A], sensing-element voltage [V] and estimate."""
    out[OUT_DAC] = dac
    out[OUT_IINJ] = iinj
    out[OUT_VSENSE] = vsense
    out[OUT_AUX] = aux
