"""Closed forms of the DCA's drift and of its simple remedies (ch5 eq 11 and section 2).

A constant error V_0 on the sensing voltage integrates to a charge ramp
V_0 / R_T [C/s] (ch5 eq 11). The remedies of ``drive.drift`` replace the
integrator 1/(1 - z^-1) by

* the LPF bias estimator: H(z) = (1 - alpha)(1 - z^-1) / (1 - (1 - alpha) z^-1),
  alpha = 1 - exp(-2 pi f_c Ts);
* the leaky integrator: H(z) = (1 - z^-1) / (1 - a z^-1), a = exp(-eps Ts);

as the map from the true charge to the measured one. The loop makes the
measured charge follow the desired one, so the true charge is q_d / H: its
relative error 1/H - 1 is c / (1 - z^-1) with c = alpha / (1 - alpha) (LPF) or
1 - a (leaky), of magnitude c / (2 sin(pi f Ts)), about f_c / f or
eps / (2 pi f): both track only well above their corner, and a constant
(0 Hz) part of the reference is lost. A constant V_0 leaves a bounded charge
error, Ts V_0 (1 - alpha) / (alpha R_T) and Ts V_0 / ((1 - a) R_T).
"""
from __future__ import annotations

import numpy as np

from ..errors import PiezoValueError, require_choice, require_finite, require_positive

__all__ = ["drift_rate", "time_to_limit", "lpf_offset_charge", "leaky_offset_charge", "remedy_coefficient",
           "tracking_error", "loop_tracking_ratio", "lowest_tracking_frequency", "reset_error_bound"]

_KINDS = ("lpf", "leaky")


def drift_rate(offset: float, r_total: float) -> float:
    """Drift of the DCA's measured charge, V_0 / R_T [C/s] (ch5 eq 11).

    offset : constant error of the sensing voltage V_0 [V]; r_total : R_T [Ohm].
    """
    return require_finite("offset", offset) / require_positive("r_total", r_total)


def time_to_limit(offset: float, r_total: float, charge_margin: float) -> float:
    """Time until the drift uses up ``charge_margin`` [C] (e.g. the charge between the operating point and a rail) [s].

    offset [V], r_total [Ohm]; inf for a zero offset.
    """
    margin = require_positive("charge_margin", charge_margin)
    rate = abs(drift_rate(offset, r_total))
    return float("inf") if rate == 0 else margin / rate


def _alpha(cutoff, ts):
    return 1.0 - np.exp(-2.0 * np.pi * require_positive("cutoff", cutoff) * require_positive("ts", ts))


def lpf_offset_charge(offset: float, r_total: float, ts: float, cutoff: float) -> float:
    """Steady charge error of the LPF bias estimator under a constant V_0 [C].

    offset V_0 [V], r_total R_T [Ohm], ts [s], cutoff f_c [Hz]:
    Ts V_0 (1 - alpha) / (alpha R_T) (about V_0 / (2 pi f_c R_T)).
    """
    a = _alpha(cutoff, ts)
    return ts * require_finite("offset", offset) * (1.0 - a) / (a * require_positive("r_total", r_total))


def leaky_offset_charge(offset: float, r_total: float, ts: float, eps: float) -> float:
    """Steady charge error of the leaky integrator under a constant V_0 [C].

    offset [V], r_total [Ohm], ts [s], eps leak rate [1/s]: Ts V_0 / ((1 - a) R_T), a = exp(-eps Ts).
    """
    a = np.exp(-require_positive("eps", eps) * require_positive("ts", ts))
    return ts * require_finite("offset", offset) / ((1.0 - a) * require_positive("r_total", r_total))


def remedy_coefficient(kind: str, corner: float, ts: float) -> float:
    """c of the relative error c / (1 - z^-1): alpha / (1 - alpha) for "lpf" (corner = f_c [Hz]), 1 - a for "leaky" (corner = eps [1/s])."""
    require_choice("kind", kind, _KINDS)
    if kind == "lpf":
        a = _alpha(corner, ts)
        return a / (1.0 - a)
    return 1.0 - np.exp(-require_positive("eps", corner) * require_positive("ts", ts))


def tracking_error(kind: str, corner: float, ts: float, freq) -> np.ndarray:
    """Complex relative charge error q_true / q_d - 1 = c / (1 - exp(-j 2 pi f Ts)) at ``freq`` [Hz] [-].

    kind "lpf" (corner f_c [Hz]) or "leaky" (corner eps [1/s]); ts [s]. Its
    magnitude is the peak displacement error as a fraction of a sine's amplitude.
    """
    c = remedy_coefficient(kind, corner, ts)
    f = np.asarray(freq, dtype=float)
    if np.any(f <= 0) or np.any(f >= 0.5 / ts):
        raise PiezoValueError(f"freq: expected frequencies in (0, {0.5 / ts:g}) Hz, got {freq!r}")
    return c / (1.0 - np.exp(-2j * np.pi * f * ts))


def loop_tracking_ratio(kind: str, corner: float, ts: float, c_load: float, r_total: float, k: float,
                        freq) -> np.ndarray:
    """Charge response of the remedy's loop over the plain DCA's, (z - a + b) / (z - a + b H(z)), at ``freq`` [Hz].

    The loop of ch3 eq 10 (a = exp(-Ts / (R C)), b = Ts k / R) with the
    remedy's H(z) in place of the integrator's unit gain: q / q_d = b / (z - a + b H).
    kind, corner, ts as :func:`tracking_error`; c_load C [F], r_total R [Ohm]
    (the whole series path), k loop gain [V/C]. For b much larger than
    |z - a| it tends to 1 / H = 1 + :func:`tracking_error`.
    """
    c = remedy_coefficient(kind, corner, ts)
    f = np.asarray(freq, dtype=float)
    if np.any(f <= 0) or np.any(f >= 0.5 / ts):
        raise PiezoValueError(f"freq: expected frequencies in (0, {0.5 / ts:g}) Hz, got {freq!r}")
    rc = require_positive("r_total", r_total) * require_positive("c_load", c_load)
    a = np.exp(-ts / rc)
    b = ts * require_positive("k", k) / r_total
    z = np.exp(2j * np.pi * f * ts)
    h = 1.0 / (1.0 + c / (1.0 - 1.0 / z))
    return (z - a + b) / (z - a + b * h)


def lowest_tracking_frequency(kind: str, corner: float, ts: float, tolerance: float) -> float:
    """Lowest frequency [Hz] at which the remedy's relative error |1/H - 1| is within ``tolerance`` [-].

    Closed form: sin(pi f Ts) = c / (2 tolerance); about f_c / tolerance (LPF)
    or eps / (2 pi tolerance) (leaky). Raises if no frequency below Nyquist meets it.
    """
    tol = require_positive("tolerance", tolerance)
    c = remedy_coefficient(kind, corner, ts)
    s = c / (2.0 * tol)
    if s >= 1.0:
        raise PiezoValueError(f"tolerance: expected a value above {c / 2:.6g} (reachable below Nyquist), got {tol!r}")
    return float(np.arcsin(s) / (np.pi * ts))


def reset_error_bound(offset: float, r_total: float, interval: float) -> float:
    """Largest drift the integrator reset lets accumulate between resets ``interval`` [s] apart: |V_0| T / R_T [C]."""
    return abs(drift_rate(offset, r_total)) * require_positive("interval", interval)
