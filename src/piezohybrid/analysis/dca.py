"""Closed-form analysis of the digital charge amplifier (DCA) loop.

The DCA (thesis ch3 section 2, reprinted again in ch5 section 5.2) measures
the voltage ``V_s`` across a sensing resistor in series with the piezo,
integrates it to a charge ``q = (1/R_T) * integral(V_s)`` (ch3 eq 5) and closes
a high-gain loop ``V_o = k (q_desired - q_measured)`` (ch3 eq 8). With the
piezo modelled as a capacitor ``C_L`` the plant from amplifier output to
sensing voltage is the high-pass ``H(s) = R_T C_L s / (R_T C_L s + 1)``
(ch3 eq 6), discretised as ch3 eq 7, and the closed loop is ch3 eq 10::

    q_actual / q_desired = b / (z - a + b),   a = exp(-Ts / (R_T C_L)),
                                               b = Ts k / R_T.

It is a first-order discrete system with its single pole at ``p = a - b``;
every function below is a closed form of that pole.

Notes on the thesis's claims
----------------------------
* The DC gain of eq 10 is ``b / (1 - a + b)``, not 1: the differentiating
  plant zero at z = 1 cancels the integrator of eq 8, so the loop is type 0.
  For ``Ts << R_T C_L`` it is about ``k C_L / (1 + k C_L)``.
* Ch3 claims 0 dB and "approximately zero phase" up to 10 kHz for C = 3.4 uF,
  Rs = 100 Ohm and fs = 40 kHz. At 10 kHz = fs/4 the point on the unit circle
  is z = j, and for any real pole -1 < p < 1 the phase of ``b / (j - p)`` lies
  strictly between -135 and -45 degrees for k > 0 (between 45 and 135 for
  k < 0). No stable gain k therefore gives a near-zero phase at 10 kHz with
  eq 10; the claim is not reproducible from the thesis's own transfer function.
"""
from __future__ import annotations

import math

import control
import numpy as np
from scipy.optimize import brentq

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import PiezoValueError, require_finite, require_positive

__all__ = [
    "total_resistance",
    "pole_coefficient",
    "sensing_tf",
    "charge_integrator_tf",
    "controller_tf",
    "closed_loop",
    "closed_loop_pole",
    "frequency_response",
    "stable_gain_range",
    "dc_gain",
    "deadbeat_gain",
    "bandwidth_hz",
]


def total_resistance(rs: float, rp: float = 0.0, r_adc: float = math.inf) -> float:
    """Total sensing resistance ``R_T = Rs || (Rp + R_inputADC)`` (ch5 eq 4).

    Parameters
    ----------
    rs : float
        Sensing resistor [Ohm], > 0.
    rp : float
        Protection resistor in series with the ADC input [Ohm], >= 0.
    r_adc : float
        ADC input resistance [Ohm], > 0; ``math.inf`` (the default) for an
        ideal ADC, which gives ``R_T = Rs`` (ch3 eq 4 with no ADC loading).

    Returns
    -------
    float
        R_T [Ohm].
    """
    rs = require_positive("rs", rs)
    rp = require_positive("rp", rp, allow_zero=True)
    if _is_open(r_adc):
        return rs
    r_adc = require_positive("r_adc", r_adc)
    branch = rp + r_adc
    return rs * branch / (rs + branch)


def _is_open(r_adc) -> bool:
    """True if ``r_adc`` is +inf (an ideal, non-loading ADC input)."""
    return isinstance(r_adc, (int, float, np.floating)) and r_adc == math.inf


def _validate_plant(c_load, r_total, ts):
    c_load = require_positive("c_load", c_load)
    r_total = require_positive("r_total", r_total)
    ts = require_positive("ts", ts)
    return c_load, r_total, ts


def _a_b(c_load: float, r_total: float, ts: float, k: float) -> tuple[float, float]:
    """Return (a, b) of ch3 eq 10 for already validated inputs."""
    a = math.exp(-ts / (r_total * c_load))
    b = ts * k / r_total
    return a, b


@shared_params
def pole_coefficient(c_load: float, r_total: float, ts: float) -> float:
    """``a = exp(-Ts / (R_T C_L))``, the pole of the sensing plant (ch3 eq 7).

    Parameters
    ----------
    {c_load}
    r_total : float
        Total sensing resistance R_T [Ohm] (see :func:`total_resistance`).
    {ts}

    Returns
    -------
    float
        a [-], in (0, 1).
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    return math.exp(-ts / (r_total * c_load))


@shared_params
def sensing_tf(c_load: float, r_total: float, ts: float) -> control.TransferFunction:
    """Discrete plant ``V_s / V_o = (z - 1) / (z - a)`` (ch3 eq 7).

    Parameters
    ----------
    {c_load, r_total}
    ts : float
        Sampling interval [s]; becomes the TF's ``dt``.

    Returns
    -------
    control.TransferFunction
        From amplifier output voltage [V] to sensing voltage [V].
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    a, _ = _a_b(c_load, r_total, ts, 0.0)
    return control.tf([1.0, -1.0], [1.0, -a], ts)


@shared_params
def charge_integrator_tf(r_total: float, ts: float) -> control.TransferFunction:
    """Discrete charge integrator ``q / V_s = Ts / ((z - 1) R_T)`` (ch3 eq 5, as in eq 8).

    Parameters
    ----------
    {r_total, ts}

    Returns
    -------
    control.TransferFunction
        From sensing voltage [V] to measured charge [C].
    """
    r_total = require_positive("r_total", r_total)
    ts = require_positive("ts", ts)
    return control.tf([ts / r_total], [1.0, -1.0], ts)


@shared_params
def controller_tf(r_total: float, ts: float, k: float) -> control.TransferFunction:
    """Feedback part of the DCA algorithm, ``C(z) = k Ts / ((z - 1) R_T)`` (ch3 eq 8).

    Ch3 eq 8 reads ``V_o = k q_desired - C(z) V_s``. Because the measured
    charge is ``q = C(z) V_s / k`` the loop is a unity feedback on charge with
    loop gain ``L = C(z) H(z)`` (``H`` from :func:`sensing_tf`), so
    ``control.feedback(controller_tf(...) * sensing_tf(...), 1)`` equals
    :func:`closed_loop` (ch3 eq 10) after the pole-zero cancellation at z = 1.

    Parameters
    ----------
    {r_total, ts, k}

    Returns
    -------
    control.TransferFunction
        From sensing voltage [V] to the amplifier command it subtracts [V].
    """
    r_total = require_positive("r_total", r_total)
    ts = require_positive("ts", ts)
    k = require_finite("k", k)
    return control.tf([k * ts / r_total], [1.0, -1.0], ts)


@shared_params
def closed_loop(c_load: float, r_total: float, ts: float, k: float) -> control.TransferFunction:
    """Closed loop ``q_actual / q_desired = b / (z - a + b)`` (ch3 eq 10).

    Parameters
    ----------
    {c_load, r_total}
    ts : float
        Sampling interval [s]; becomes the TF's ``dt``.
    {k}

    Returns
    -------
    control.TransferFunction
        Discrete first-order TF from desired charge [C] to actual charge [C].
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    k = require_finite("k", k)
    a, b = _a_b(c_load, r_total, ts, k)
    return control.tf([b], [1.0, b - a], ts)


@shared_params
def closed_loop_pole(c_load: float, r_total: float, ts: float, k: float) -> float:
    """The single closed-loop pole ``p = a - Ts k / R_T`` of ch3 eq 10.

    Parameters
    ----------
    {c_load, r_total, ts, k}

    Returns
    -------
    float
        Pole location on the real z axis [-]; the loop is stable iff |p| < 1.
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    k = require_finite("k", k)
    a, b = _a_b(c_load, r_total, ts, k)
    return a - b


@shared_params
def frequency_response(c_load: float, r_total: float, ts: float, k: float, freqs_hz) -> tuple[np.ndarray, np.ndarray]:
    """Gain and phase of ch3 eq 10 at ``z = exp(j 2 pi f Ts)``.

    Parameters
    ----------
    {c_load, r_total, ts}
    k : float
        Loop gain [V/C], non-zero.
    freqs_hz : array_like
        Frequencies [Hz], each in [0, 1/(2 Ts)] (up to Nyquist).

    Returns
    -------
    gain_db : numpy.ndarray
        ``20 log10 |q_actual / q_desired|`` [dB].
    phase_deg : numpy.ndarray
        Phase [deg] in (-180, 180]; negative means the actual charge lags.
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    k = require_finite("k", k)
    if k == 0.0:
        raise PiezoValueError("k: expected a non-zero loop gain [V/C], got 0.0")
    f = _validate_freqs(freqs_hz, ts)
    a, b = _a_b(c_load, r_total, ts, k)
    z = np.exp(1j * 2.0 * np.pi * f * ts)
    h = b / (z - a + b)
    return 20.0 * np.log10(np.abs(h)), np.degrees(np.angle(h))


def _validate_freqs(freqs_hz, ts: float) -> np.ndarray:
    f = np.atleast_1d(np.asarray(freqs_hz, dtype=np.float64))
    if f.ndim != 1:
        raise PiezoValueError(f"freqs_hz: expected a scalar or 1-D array, got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise PiezoValueError("freqs_hz: expected finite frequencies [Hz], got NaN or inf")
    nyq = 0.5 / ts
    if np.any(f < 0.0) or np.any(f > nyq):
        bad = f[(f < 0.0) | (f > nyq)][0]
        raise PiezoValueError(f"freqs_hz: expected values in [0, {nyq}] Hz (Nyquist of ts={ts}), got {bad!r}")
    return f


@shared_params
def stable_gain_range(c_load: float, r_total: float, ts: float) -> tuple[float, float]:
    """Open interval of loop gains k for which ch3 eq 10 is stable.

    The pole is ``p = a - Ts k / R_T``; ``|p| < 1`` gives
    ``(a - 1) R_T / Ts < k < (a + 1) R_T / Ts``. The lower end is negative;
    the interval is open (at either end the pole is on the unit circle).

    Parameters
    ----------
    {c_load, r_total, ts}

    Returns
    -------
    (k_min, k_max) : tuple of float
        Bounds [V/C] of the open stable interval.
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    a, _ = _a_b(c_load, r_total, ts, 0.0)
    return (a - 1.0) * r_total / ts, (a + 1.0) * r_total / ts


@shared_params
def dc_gain(c_load: float, r_total: float, ts: float, k: float) -> float:
    """DC gain of ch3 eq 10, ``b / (1 - a + b)`` (its value at z = 1).

    Parameters
    ----------
    {c_load, r_total, ts}
    k : float
        Loop gain [V/C]. For an unstable k the number is the formal z = 1
        value, not a steady state.

    Returns
    -------
    float
        Steady-state q_actual / q_desired [C/C].
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    k = require_finite("k", k)
    a, b = _a_b(c_load, r_total, ts, k)
    return b / (1.0 - a + b)


@shared_params
def deadbeat_gain(c_load: float, r_total: float, ts: float) -> float:
    """Gain that puts the pole of ch3 eq 10 at z = 0: ``k = a R_T / Ts``.

    The closed loop is then ``a / z``: a one-sample delay with gain a.

    Parameters
    ----------
    {c_load, r_total, ts}

    Returns
    -------
    float
        k [V/C].
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    a, _ = _a_b(c_load, r_total, ts, 0.0)
    return a * r_total / ts


@shared_params
def bandwidth_hz(c_load: float, r_total: float, ts: float, k: float, dbdrop: float = -3.0) -> float:
    """Frequency where the gain of ch3 eq 10 has fallen ``|dbdrop|`` dB below its DC gain.

    Found by ``scipy.optimize.brentq`` on the closed form
    ``20 log10(|H(f)| / |H(0)|) - dbdrop`` over [0, Nyquist]. On the unit
    circle ``|H|`` of a real first-order pole is monotonic in f (falling for a
    pole in (0, 1), rising for a pole in (-1, 0), flat for the pole at 0), so
    the bracket is exact. Default ``dbdrop = -3`` dB as ``control.bandwidth``.

    Parameters
    ----------
    {c_load, r_total, ts}
    k : float
        Loop gain [V/C], non-zero and inside :func:`stable_gain_range`.
    dbdrop : float
        Drop that defines the bandwidth [dB], < 0.

    Returns
    -------
    float
        Bandwidth [Hz], or ``nan`` when the gain has not dropped by
        ``|dbdrop|`` at the Nyquist frequency 1/(2 Ts) (pole at or left of 0,
        or a drop larger than the loop can reach).
    """
    c_load, r_total, ts = _validate_plant(c_load, r_total, ts)
    k = require_finite("k", k)
    dbdrop = require_finite("dbdrop", dbdrop)
    if dbdrop >= 0.0:
        raise PiezoValueError(f"dbdrop: expected a negative drop [dB], got {dbdrop!r}")
    if k == 0.0:
        raise PiezoValueError("k: expected a non-zero loop gain [V/C], got 0.0")
    k_min, k_max = stable_gain_range(c_load, r_total, ts)
    if not (k_min < k < k_max):
        raise PiezoValueError(f"k: expected a stable gain in ({k_min}, {k_max}) V/C, got {k!r}")
    a, b = _a_b(c_load, r_total, ts, k)
    p = a - b
    g0 = 1.0 - p  # |z - p| at z = 1; |H(f)| / |H(0)| = g0 / |z - p|

    def drop(f: float) -> float:
        z = complex(math.cos(2.0 * math.pi * f * ts), math.sin(2.0 * math.pi * f * ts))
        return 20.0 * math.log10(g0 / abs(z - p)) - dbdrop

    nyq = 0.5 / ts
    if drop(nyq) >= 0.0:
        return math.nan
    return float(brentq(drop, 0.0, nyq, xtol=1e-12 * nyq, rtol=1e-14))
