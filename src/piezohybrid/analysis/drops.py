"""Voltage lost across the sensing element of each charge-drive scheme.

The piezo is modelled as a linear capacitor ``C_p`` that must see a
sinusoidal voltage of amplitude ``V_p`` (the voltage that produces the wanted
displacement). Each scheme puts a sensing element in series with it; the
driver must supply ``V_driver = V_p + V_drop`` as phasors. Every function
returns the drop amplitude ``|V_drop|`` [V] and ``100 |V_drop| / |V_driver|``
[%], computed from complex phasors (ch3 Table 2, ch5 Table 2, ch6 Table 1).

Closed forms (``w = 2 pi f``):

* DCA / GDCDE, resistor R_T in series: ``V_drop = j w R_T C_p V_p``,
  percent = ``100 w R_T C_p / sqrt(1 + (w R_T C_p)^2)``; grows with f.
* Capacitor insertion (ch2 eqs 2.11-2.13) and the grounded-load charge
  amplifier (Fleming & Moheimani 2005), capacitor C in series:
  ``V_drop = (C_p / C) V_p``, percent = ``100 C_p / (C + C_p)``; independent
  of f (the charge amplifier uses a large sensing capacitor, hence a small
  drop; capacitor insertion a small one, hence a large drop).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import require_positive

__all__ = ["VoltageDrop", "dca_drop", "capacitor_insertion_drop", "charge_amplifier_drop"]


@dataclass(frozen=True)
class VoltageDrop:
    """Amplitude of the voltage across the sensing element.

    Attributes
    ----------
    volts : float
        |V_drop| [V] (amplitude, same convention as the piezo amplitude given).
    percent : float
        100 |V_drop| / |V_driver| [%], V_driver = V_p + V_drop as phasors.
    """

    volts: float
    percent: float


def _from_phasors(v_piezo: complex, v_drop: complex) -> VoltageDrop:
    v_driver = v_piezo + v_drop
    return VoltageDrop(volts=abs(v_drop), percent=100.0 * abs(v_drop) / abs(v_driver))


@shared_params
def dca_drop(r_total: float, c_piezo: float, freq: float, v_piezo_amplitude: float) -> VoltageDrop:
    """Drop across the DCA's (or GDCDE's) sensing resistance at frequency ``freq``.

    The piezo current phasor is ``j w C_p V_p``, the drop ``R_T`` times it.

    Parameters
    ----------
    r_total : float
        Sensing resistance in series with the piezo, R_T [Ohm] (ch5 eq 4).
    {c_piezo}
    freq : float
        Frequency of the sinusoidal motion [Hz], > 0.
    v_piezo_amplitude : float
        Amplitude of the voltage across the piezo [V], > 0.

    Returns
    -------
    VoltageDrop
    """
    r_total = require_positive("r_total", r_total)
    c_piezo = require_positive("c_piezo", c_piezo)
    freq = require_positive("freq", freq)
    v_p = complex(require_positive("v_piezo_amplitude", v_piezo_amplitude), 0.0)
    current = 1j * 2.0 * math.pi * freq * c_piezo * v_p
    return _from_phasors(v_p, r_total * current)


def _series_capacitor_drop(name: str, c_series, c_piezo, v_piezo_amplitude) -> VoltageDrop:
    """Validate and return the drop of a capacitor ``c_series`` (called ``name``) in series with the piezo."""
    c_series = require_positive(name, c_series)
    c_piezo = require_positive("c_piezo", c_piezo)
    v_p = complex(require_positive("v_piezo_amplitude", v_piezo_amplitude), 0.0)
    # Same current through both capacitors: V_series = (C_p / C_series) V_p at any frequency.
    return _from_phasors(v_p, (c_piezo / c_series) * v_p)


@shared_params
def capacitor_insertion_drop(c_series: float, c_piezo: float, v_piezo_amplitude: float) -> VoltageDrop:
    """Drop across the capacitor inserted in series with the piezo (ch2 section 2.3.3.2).

    Parameters
    ----------
    c_series : float
        Inserted capacitor C_series [F].
    {c_piezo, v_piezo_amplitude}

    Returns
    -------
    VoltageDrop
        ``volts = (C_p / C_series) V_p``; ``percent = 100 C_p / (C_series + C_p)``
        = ``100 (1 - a)`` with a of ch2 eq 2.13.
    """
    return _series_capacitor_drop("c_series", c_series, c_piezo, v_piezo_amplitude)


@shared_params
def charge_amplifier_drop(c_sense: float, c_piezo: float, v_piezo_amplitude: float) -> VoltageDrop:
    """Drop across the sensing capacitor of a grounded-load charge amplifier.

    In the grounded-load charge amplifier (Fleming & Moheimani 2005) the
    sensing capacitor sits in series between the load and ground and the
    amplifier drives the series pair, so electrically the drop is that of a
    series capacitor (the DC feedback resistors are neglected, as they only
    matter below the corner of ch2 eq 2.17).

    Parameters
    ----------
    {c_sense, c_piezo, v_piezo_amplitude}

    Returns
    -------
    VoltageDrop
        ``volts = (C_p / C_s) V_p``; ``percent = 100 C_p / (C_s + C_p)``.
    """
    return _series_capacitor_drop("c_sense", c_sense, c_piezo, v_piezo_amplitude)
