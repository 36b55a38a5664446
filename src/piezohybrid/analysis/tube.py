"""Closed forms of the tube rig's displacement loop and complementary filter (ch6).

The grounded-load digital charge-based displacement estimator (GDCDE) gives
``d = (K / Rs) integral(V_s)`` (ch6 eq 2); a proportional controller
``V_i = Kc (d_r - d)`` (ch6 eq 16) closes the loop around the capacitor model
of the electrode (ch6 eq 13), giving the first-order loop of ch6 eq 19 whose
pole is ch6 eq 20. The complementary filter blends the GDCDE (high-pass) and
the ANN (low-pass) with ``s / (s + wc)`` and ``wc / (s + wc)`` (ch6 eqs 4-6).

Thesis check: for C_L = 8.5 nF and Rs = 50 kOhm with K = Kc = 0, eq 20 gives
``1 / (Rs C_L) = 2352.9 rad/s = 374.5 Hz``. The thesis labels the rad/s
figure "f_critical"; the expression is an angular frequency.
"""
from __future__ import annotations

import math

import control

from piezohybrid._docstrings import expand_params, parse_entries
from piezohybrid.errors import require_positive

#: The parameters of the ch6 eq 19 loop, described once for the functions below.
_loop_params = expand_params(parse_entries("""
rs : float
    Sensing resistor [Ohm].
c_load : float
    Electrode capacitance C_L [F].
kc : float
    Proportional controller gain Kc [V/m], >= 0 (thesis: 230 V/um = 2.3e8 V/m).
k : float
    Charge-to-displacement gain K of ch6 eq 1 [m/C], >= 0.
"""))

__all__ = [
    "THESIS_WC_RAD_S",
    "loop_corner_rad_s",
    "gdcde_loop_tf",
    "complementary_filters",
    "complementary_filters_discrete",
    "loop_dc_gain",
]

THESIS_WC_RAD_S = math.pi
"""Cross-over of the thesis's complementary filter, pi rad/s = 0.5 Hz (ch6 eq 5)."""


def _validate_loop(rs, c_load, kc, k):
    rs = require_positive("rs", rs)
    c_load = require_positive("c_load", c_load)
    kc = require_positive("kc", kc, allow_zero=True)
    k = require_positive("k", k, allow_zero=True)
    return rs, c_load, kc, k


@_loop_params
def loop_corner_rad_s(rs: float, c_load: float, kc: float = 0.0, k: float = 0.0) -> float:
    """Corner of the GDCDE displacement loop, ``(1 + Kc K C_L) / (Rs C_L)`` (ch6 eq 20).

    Parameters
    ----------
    {rs, c_load, kc, k}

    Returns
    -------
    float
        Corner [rad/s]; divide by 2 pi for Hz.
    """
    rs, c_load, kc, k = _validate_loop(rs, c_load, kc, k)
    return (1.0 + kc * k * c_load) / (rs * c_load)


@_loop_params
def gdcde_loop_tf(rs: float, c_load: float, kc: float, k: float) -> control.TransferFunction:
    """``d_GDCDE / d_r = Kc K C_L / (Rs C_L s + 1 + Kc K C_L)`` (ch6 eq 19), continuous.

    Parameters
    ----------
    {rs, c_load, kc, k}

    Returns
    -------
    control.TransferFunction
        From reference displacement [m] to estimated displacement [m]; its
        pole is ``-loop_corner_rad_s(rs, c_load, kc, k)``.
    """
    rs, c_load, kc, k = _validate_loop(rs, c_load, kc, k)
    g = kc * k * c_load
    return control.tf([g], [rs * c_load, 1.0 + g])


def complementary_filters(wc: float) -> tuple[control.TransferFunction, control.TransferFunction]:
    """High-pass and low-pass of the complementary filter (ch6 eqs 4-5).

    ``W_GDCDE = s / (s + wc)`` on the charge-based estimate and
    ``W_ANN = wc / (s + wc)`` on the model estimate; they sum to exactly 1
    (ch6 eq 6).

    Parameters
    ----------
    wc : float
        Cross-over frequency [rad/s], > 0 (thesis: pi rad/s, THESIS_WC_RAD_S).

    Returns
    -------
    (hpf, lpf) : tuple of control.TransferFunction
        Continuous-time filters [-].
    """
    wc = require_positive("wc", wc)
    hpf = control.tf([1.0, 0.0], [1.0, wc])
    lpf = control.tf([wc], [1.0, wc])
    return hpf, lpf


def complementary_filters_discrete(wc: float, ts: float) -> tuple[control.TransferFunction, control.TransferFunction]:
    """The discrete pair the sensorless drive runs (ch6 eqs 4-7 with the restart of eq 10), period ``ts``.

    With ``a = 1 - exp(-wc Ts)`` (the matched pole ``exp(-wc Ts)`` of ``wc / (s + wc)``):
    ``W_ANN(z) = a z / (z - (1 - a))`` on the model estimate and
    ``W_GDCDE(z) = (1 - a)(z - 1) / (z - (1 - a))`` on the plain integral of the current
    (what the per-sample blend ``(1 - a) (d_hat(k-1) + K Ts i) + a d_ANN`` amounts to).
    Their numerators sum to the common denominator, so ``W_ANN + W_GDCDE = 1`` exactly.

    Parameters
    ----------
    wc : float
        Cross-over frequency [rad/s], > 0.
    ts : float
        Sampling period of the filter [s], > 0.

    Returns
    -------
    (hpf, lpf) : tuple of control.TransferFunction
        Discrete-time filters [-] with ``dt = ts``.
    """
    wc = require_positive("wc", wc)
    ts = require_positive("ts", ts)
    a = -math.expm1(-wc * ts)
    hpf = control.tf([1.0 - a, -(1.0 - a)], [1.0, -(1.0 - a)], ts)
    lpf = control.tf([a, 0.0], [1.0, -(1.0 - a)], ts)
    return hpf, lpf


def loop_dc_gain(rs: float, c_load: float, kc: float, k: float) -> float:
    """DC gain of ch6 eq 19, ``Kc K C_L / (1 + Kc K C_L)`` [1].

    Parameters
    ----------
    rs : float
        Sensing resistor [Ohm] (it sets the corner, not the DC gain).
    c_load : float
        Electrode capacitance C_L [F].
    kc : float
        Proportional gain Kc [V/m], >= 0.
    k : float
        Charge-to-displacement gain K [m/C], >= 0.
    """
    rs, c_load, kc, k = _validate_loop(rs, c_load, kc, k)
    g = kc * k * c_load
    return g / (1.0 + g)
