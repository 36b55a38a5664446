"""Closed forms of the literature baselines reviewed in thesis ch2 section 2.3.3.

* Leakage limits any charge drive at low frequency: ``q_p / q_in`` is a
  high-pass with corner ``1 / (2 pi R_L C_p)`` (ch2 eq 2.10).
* Capacitor insertion reduces the sensitivity of the charge to a change of
  capacitance by ``a = C_series / (C_series + C_p)`` (ch2 eq 2.13).
* The charge amplifier with a DC feedback path is a high-pass from reference
  voltage to load charge (ch2 eq 2.16) with corner ``1 / (R1 C_p)``
  (ch2 eq 2.17); well below the corner it is a voltage amplifier of gain
  R1 / R2 (ch2 eq 2.18) and so does not remove hysteresis there.
"""
from __future__ import annotations

import math

import control

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import require_positive

__all__ = [
    "capacitor_insertion_ratio",
    "dc_feedback_charge_amplifier",
    "dc_feedback_corner",
    "dc_feedback_low_frequency_gain",
    "leakage_highpass_tf",
    "leakage_highpass_corner_hz",
]


@shared_params
def capacitor_insertion_ratio(c_series: float, c_piezo: float) -> float:
    """Sensitivity reduction factor ``a = C_series / (C_series + C_p)`` (ch2 eq 2.13).

    Parameters
    ----------
    c_series : float
        Capacitor inserted in series [F].
    {c_piezo}

    Returns
    -------
    float
        a [-], in (0, 1); also the fraction of the drive voltage that reaches
        the piezo.
    """
    c_series = require_positive("c_series", c_series)
    c_piezo = require_positive("c_piezo", c_piezo)
    return c_series / (c_series + c_piezo)


@shared_params
def dc_feedback_corner(c_piezo: float, r1: float) -> float:
    """High-pass corner of the DC-feedback charge amplifier, ``1 / (R1 C_p)`` (ch2 eq 2.17).

    Parameters
    ----------
    {c_piezo}
    r1 : float
        DC feedback resistor R1 (across the piezo side) [Ohm].

    Returns
    -------
    float
        omega_c [rad/s].
    """
    c_piezo = require_positive("c_piezo", c_piezo)
    r1 = require_positive("r1", r1)
    return 1.0 / (r1 * c_piezo)


@shared_params
def dc_feedback_charge_amplifier(c_sense: float, c_piezo: float, r1: float) -> control.TransferFunction:
    """``q_L / V_ref = C_s s / (s + 1 / (R1 C_p))`` (ch2 eq 2.16), continuous time.

    Parameters
    ----------
    {c_sense, c_piezo}
    r1 : float
        DC feedback resistor R1 [Ohm].

    Returns
    -------
    control.TransferFunction
        From reference voltage [V] to load charge [C]; high-frequency gain C_s.
    """
    c_sense = require_positive("c_sense", c_sense)
    wc = dc_feedback_corner(c_piezo, r1)
    return control.tf([c_sense, 0.0], [1.0, wc])


def dc_feedback_low_frequency_gain(r1: float, r2: float) -> float:
    """Voltage gain ``V_p / V_ref = R1 / R2`` well below the corner (ch2 eq 2.18).

    Parameters
    ----------
    r1 : float
        DC feedback resistor R1 [Ohm].
    r2 : float
        DC feedback resistor R2 [Ohm].

    Returns
    -------
    float
        Gain [V/V].
    """
    r1 = require_positive("r1", r1)
    r2 = require_positive("r2", r2)
    return r1 / r2


@shared_params
def leakage_highpass_tf(r_leak: float, c_piezo: float) -> control.TransferFunction:
    """``q_p / q_in = R_L C_p s / (R_L C_p s + 1)`` (ch2 eq 2.10), continuous time.

    Parameters
    ----------
    r_leak : float
        Leakage resistance R_L across the piezo [Ohm].
    {c_piezo}

    Returns
    -------
    control.TransferFunction
        From applied charge [C] to the charge on C_p [C].
    """
    r_leak = require_positive("r_leak", r_leak)
    c_piezo = require_positive("c_piezo", c_piezo)
    tau = r_leak * c_piezo
    return control.tf([tau, 0.0], [tau, 1.0])


@shared_params
def leakage_highpass_corner_hz(r_leak: float, c_piezo: float) -> float:
    """Leakage corner ``f_c = 1 / (2 pi R_L C_p)`` (ch2 eq 2.10).

    For the stack (5 MOhm, 3.4 uF) f_c is about 9.4 mHz.

    Parameters
    ----------
    r_leak : float
        Leakage resistance R_L [Ohm].
    {c_piezo}

    Returns
    -------
    float
        f_c [Hz].
    """
    r_leak = require_positive("r_leak", r_leak)
    c_piezo = require_positive("c_piezo", c_piezo)
    return 1.0 / (2.0 * math.pi * r_leak * c_piezo)
