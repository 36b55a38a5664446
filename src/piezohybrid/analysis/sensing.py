"""Sensing-resistor design: sensing voltage, resistor choice and SNR.

Under charge drive the displacement fixes the charge, ``q = Q' d`` with
``Q' = charge_per_metre`` [C/m] (the piezo's capacitance divided by its
stroke per volt, e.g. 3.4 uF / 0.28 um/V = 12.1 C/m for the stack). For a
sinusoidal displacement of amplitude ``D`` at frequency ``f`` the current
amplitude is ``2 pi f Q' D`` and the peak sensing voltage is
``V_s = R_T 2 pi f Q' D`` (ch3 eq 2 and 5 read backwards; ch3 sections 3.4
and 3.6, ch5 section 4.5). Small V_s at low frequency is what limits the
DCA's signal-to-noise ratio; a large V_s at the highest frequency is what
saturates the ADC.

Thesis check (ch3 section 3.6): 25 um amplitude at 100 Hz on the stack with a
10 V ADC gives ``Rs = 10 / (2 pi 100 * 12.14 * 25e-6) = 52.4 Ohm``, the
"50 Ohm" of the text.
"""
from __future__ import annotations

import math

from piezohybrid._docstrings import shared_params
from piezohybrid.analysis.dca import _is_open, total_resistance
from piezohybrid.errors import require_finite, require_positive

__all__ = [
    "sensing_voltage_amplitude",
    "choose_sensing_resistor",
    "snr_db",
    "min_frequency_for_snr",
]


def _current_amplitude(freq: float, displacement_amplitude: float, charge_per_metre: float) -> float:
    return 2.0 * math.pi * freq * displacement_amplitude * charge_per_metre


def _validate_motion(freq, displacement_amplitude, charge_per_metre):
    freq = require_positive("freq", freq)
    displacement_amplitude = require_positive("displacement_amplitude", displacement_amplitude)
    charge_per_metre = require_positive("charge_per_metre", charge_per_metre)
    return freq, displacement_amplitude, charge_per_metre


def sensing_voltage_amplitude(r_total: float, freq: float, displacement_amplitude: float,
                              charge_per_metre: float) -> float:
    """Peak sensing voltage ``V_s = R_T 2 pi f Q' D`` for a sinusoidal displacement.

    Parameters
    ----------
    r_total : float
        Total sensing resistance R_T [Ohm] (ch5 eq 4).
    freq : float
        Frequency of the displacement [Hz], > 0.
    displacement_amplitude : float
        Amplitude D of the sinusoidal displacement [m] (half the peak-to-peak).
    charge_per_metre : float
        Charge needed per metre of displacement Q' [C/m].

    Returns
    -------
    float
        Peak V_s [V].
    """
    r_total = require_positive("r_total", r_total)
    freq, displacement_amplitude, charge_per_metre = _validate_motion(
        freq, displacement_amplitude, charge_per_metre)
    return r_total * _current_amplitude(freq, displacement_amplitude, charge_per_metre)


@shared_params
def choose_sensing_resistor(displacement_amplitude: float, freq: float, charge_per_metre: float,
                            v_adc_max: float, rp: float = 0.0, r_adc: float = math.inf) -> float:
    """Largest Rs whose peak V_s stays within the ADC range (ch3 section 3.6).

    Solves ``R_T(Rs) 2 pi f Q' D = v_adc_max`` with
    ``R_T = Rs || (rp + r_adc)`` (ch5 eq 4). The bound is on V_s, the voltage
    across Rs; the attenuation of the rp / r_adc divider in front of the ADC is
    ignored, which is conservative.

    Parameters
    ----------
    displacement_amplitude : float
        Largest displacement amplitude D to be driven [m].
    freq : float
        Highest frequency at that amplitude [Hz].
    {charge_per_metre}
    v_adc_max : float
        Largest admissible |V_s| (ADC full scale) [V].
    rp : float
        Protection resistor [Ohm], >= 0.
    {r_adc}

    Returns
    -------
    float
        Rs [Ohm]; ``math.inf`` if even an open sensing resistor keeps V_s in
        range (the ADC branch alone, rp + r_adc, is small enough).
    """
    freq, displacement_amplitude, charge_per_metre = _validate_motion(
        freq, displacement_amplitude, charge_per_metre)
    v_adc_max = require_positive("v_adc_max", v_adc_max)
    rp = require_positive("rp", rp, allow_zero=True)
    rt_max = v_adc_max / _current_amplitude(freq, displacement_amplitude, charge_per_metre)
    if _is_open(r_adc):
        return rt_max
    r_adc = require_positive("r_adc", r_adc)
    branch = rp + r_adc
    if branch <= rt_max:
        return math.inf
    return rt_max * branch / (branch - rt_max)


@shared_params
def snr_db(rs: float, freq: float, displacement_amplitude: float, charge_per_metre: float,
           noise_rms: float, rp: float = 0.0, r_adc: float = math.inf) -> float:
    """SNR of the sensing voltage, ``20 log10(V_s,rms / noise_rms)`` (ch5 Table 1).

    ``V_s,rms = R_T 2 pi f Q' D / sqrt(2)`` for the sinusoidal displacement;
    the noise is taken as frequency independent (white, referred to V_s).

    Parameters
    ----------
    {rs}
    freq : float
        Frequency [Hz].
    {displacement_amplitude, charge_per_metre}
    noise_rms : float
        RMS noise on the measured V_s [V], > 0.
    {rp, r_adc}

    Returns
    -------
    float
        SNR [dB].
    """
    r_total = total_resistance(rs, rp, r_adc)
    noise_rms = require_positive("noise_rms", noise_rms)
    v = sensing_voltage_amplitude(r_total, freq, displacement_amplitude, charge_per_metre)
    return 20.0 * math.log10(v / math.sqrt(2.0) / noise_rms)


def min_frequency_for_snr(rs: float, snr_db: float, displacement_amplitude: float, charge_per_metre: float,
                          noise_rms: float, rp: float = 0.0, r_adc: float = math.inf) -> float:
    """Lowest frequency at which :func:`snr_db` reaches the target (ch3 section 3.6).

    Inverts ``20 log10(R_T 2 pi f Q' D / (sqrt(2) noise_rms)) = snr_db``:
    ``f = sqrt(2) noise_rms 10**(snr_db/20) / (R_T 2 pi Q' D)``. The SNR grows
    20 dB per decade of frequency, so every frequency above this one is usable.

    Parameters
    ----------
    snr_db : float
        Required SNR [dB].
    rs, displacement_amplitude, charge_per_metre, noise_rms, rp, r_adc : float
        As in :func:`snr_db`.

    Returns
    -------
    float
        Frequency [Hz].
    """
    r_total = total_resistance(rs, rp, r_adc)
    target = require_finite("snr_db", snr_db)
    noise_rms = require_positive("noise_rms", noise_rms)
    displacement_amplitude = require_positive("displacement_amplitude", displacement_amplitude)
    charge_per_metre = require_positive("charge_per_metre", charge_per_metre)
    v_rms_needed = noise_rms * 10.0 ** (target / 20.0)
    return math.sqrt(2.0) * v_rms_needed / (r_total * 2.0 * math.pi * charge_per_metre * displacement_amplitude)
