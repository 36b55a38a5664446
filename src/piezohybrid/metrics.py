"""Metrics on sampled signals: sine fits, hysteresis, tracking errors, settling, SNR.

Every function takes 1-D arrays sampled at a fixed interval (``dt`` [s] where
time matters) and validates them at the boundary. Units follow the inputs:
an error of displacement signals given in metres is in metres; functions
that end in ``_pct`` return per cent, ``_db`` decibels, ``_deg`` degrees.

Conventions
-----------
* A fitted sine is ``y[n] ~ A sin(2 pi f n dt + phi) + offset`` with the time
  origin at the first sample.
* Percentages of a "range" use the peak-to-peak value (max - min).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numba import njit

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import (
    PiezoValueError,
    require_choice,
    require_finite,
    require_in_range,
    require_int,
    require_positive,
    require_signal,
)

__all__ = [
    "sine_fit",
    "phase_lag_deg",
    "gain_ratio",
    "max_hysteresis_pct",
    "max_abs_error_pct",
    "mae",
    "rmse",
    "nrmse",
    "max_error",
    "settling_time",
    "sinad_db",
    "snr_db",
]


# ----------------------------------------------------------------------------- helpers

def _pair(name_a: str, a, name_b: str, b, min_length: int = 1) -> tuple[np.ndarray, np.ndarray]:
    a = require_signal(name_a, a, min_length=min_length)
    b = require_signal(name_b, b, min_length=min_length)
    if a.size != b.size:
        raise PiezoValueError(f"{name_b}: expected the same length as {name_a} ({a.size}), got {b.size}")
    return a, b


def _range(name: str, x: np.ndarray) -> float:
    r = float(np.max(x) - np.min(x))
    if r <= 0.0:
        raise PiezoValueError(f"{name}: expected a non-constant signal (range > 0), got range {r!r}")
    return r


def _validate_freq_dt(freq, dt) -> tuple[float, float]:
    dt = require_positive("dt", dt)
    freq = require_positive("freq", freq)
    nyq = 0.5 / dt
    if freq >= nyq:
        raise PiezoValueError(f"freq: expected a frequency below Nyquist {nyq} Hz (dt={dt}), got {freq!r}")
    return freq, dt


def _harmonic_fit(name: str, x: np.ndarray, freq: float, dt: float,
                  harmonics: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Least squares of x on [1, sin(h w t), cos(h w t) for h in harmonics].

    Returns the coefficients [offset, a_1, b_1, a_2, b_2, ...] and the residual.
    """
    t = np.arange(x.size) * dt
    cols = [np.ones_like(t)]
    for h in harmonics:
        wt = 2.0 * np.pi * h * freq * t
        cols.append(np.sin(wt))
        cols.append(np.cos(wt))
    a = np.column_stack(cols)
    coef, _, rank, _ = np.linalg.lstsq(a, x, rcond=None)
    if rank < a.shape[1]:
        raise PiezoValueError(
            f"{name}: cannot fit a sine of {freq} Hz to {x.size} samples at dt={dt} s "
            f"(design matrix rank {rank} < {a.shape[1]}); use more samples or another frequency")
    return coef, x - a @ coef


def _amp_phase(a: float, b: float) -> tuple[float, float]:
    # a sin(wt) + b cos(wt) = A sin(wt + phi), A = hypot(a, b), phi = atan2(b, a)
    return math.hypot(a, b), math.atan2(b, a)


def _wrap_deg(d: float) -> float:
    """Wrap an angle to [-180, 180) degrees."""
    return (d + 180.0) % 360.0 - 180.0


# ----------------------------------------------------------------------------- sine fits

@shared_params
def sine_fit(y, freq: float, dt: float) -> tuple[float, float, float]:
    """Fit ``y[n] = A sin(2 pi f n dt + phi) + offset`` by linear least squares.

    Parameters
    ----------
    y : array_like
        Samples [any unit], at least 3.
    freq : float
        Known frequency of the sine [Hz], 0 < freq < 1/(2 dt).
    {dt}

    Returns
    -------
    (amplitude, phase_rad, offset) : tuple of float
        A >= 0 [unit of y], phi in [-pi, pi] [rad] with t = 0 at the first
        sample, offset [unit of y].
    """
    y = require_signal("y", y, min_length=3)
    freq, dt = _validate_freq_dt(freq, dt)
    coef, _ = _harmonic_fit("y", y, freq, dt, (1,))
    amp, phase = _amp_phase(coef[1], coef[2])
    return amp, phase, float(coef[0])


def _fit_nonzero(name: str, x: np.ndarray, freq: float, dt: float) -> tuple[float, float]:
    amp, phase, _ = sine_fit(x, freq, dt)
    scale = float(np.max(np.abs(x)))
    if amp <= 1e-12 * scale or amp == 0.0:
        raise PiezoValueError(f"{name}: expected a signal with a component at {freq} Hz, got fitted amplitude {amp!r}")
    return amp, phase


@shared_params
def phase_lag_deg(u, y, freq: float, dt: float) -> float:
    """Phase by which ``y`` lags ``u`` at ``freq``, from two sine fits.

    Parameters
    ----------
    u : array_like
        Input (reference) signal [any unit].
    y : array_like
        Output signal, same length and sampling as ``u`` [any unit].
    freq : float
        Frequency of the excitation [Hz].
    {dt}

    Returns
    -------
    float
        ``phi_u - phi_y`` wrapped to [-180, 180) [deg]; positive when y lags u.
    """
    u, y = _pair("u", u, "y", y, min_length=3)
    freq, dt = _validate_freq_dt(freq, dt)
    _, pu = _fit_nonzero("u", u, freq, dt)
    _, py = _fit_nonzero("y", y, freq, dt)
    return _wrap_deg(math.degrees(pu - py))


@shared_params
def gain_ratio(u, y, freq: float, dt: float) -> float:
    """Amplitude ratio ``A_y / A_u`` of the fitted sines at ``freq``.

    Parameters
    ----------
    u : array_like
        Input signal [unit_u].
    y : array_like
        Output signal, same length [unit_y].
    freq : float
        Frequency [Hz].
    {dt}

    Returns
    -------
    float
        Gain [unit_y / unit_u], >= 0.
    """
    u, y = _pair("u", u, "y", y, min_length=3)
    freq, dt = _validate_freq_dt(freq, dt)
    au, _ = _fit_nonzero("u", u, freq, dt)
    ay, _, _ = sine_fit(y, freq, dt)
    return ay / au


# ----------------------------------------------------------------------------- hysteresis

@njit(cache=True)
def _turning_points(u, thresh):
    """Indices of the reversals of u (zig-zag with a dead band ``thresh``).

    Always contains 0 and n-1. A reversal is confirmed only once u has moved
    more than ``thresh`` back from the running extreme, so noise smaller than
    the dead band does not split a branch.
    """
    n = u.size
    out = np.empty(n + 2, np.int64)
    out[0] = 0
    m = 1
    direction = 0
    hi_i = 0
    lo_i = 0
    ext_i = 0
    for i in range(1, n):
        x = u[i]
        if direction == 0:
            if x > u[hi_i]:
                hi_i = i
            if x < u[lo_i]:
                lo_i = i
            if u[hi_i] - u[lo_i] > thresh:
                if hi_i > lo_i:
                    direction = 1
                    if lo_i > 0:
                        out[m] = lo_i
                        m += 1
                    ext_i = hi_i
                else:
                    direction = -1
                    if hi_i > 0:
                        out[m] = hi_i
                        m += 1
                    ext_i = lo_i
        elif direction == 1:
            if x >= u[ext_i]:
                ext_i = i
            elif u[ext_i] - x > thresh:
                out[m] = ext_i
                m += 1
                direction = -1
                ext_i = i
        else:
            if x <= u[ext_i]:
                ext_i = i
            elif x - u[ext_i] > thresh:
                out[m] = ext_i
                m += 1
                direction = 1
                ext_i = i
    if out[m - 1] != n - 1:
        out[m] = n - 1
        m += 1
    return out[:m]


def _branch_masks(u: np.ndarray, thresh: float) -> tuple[np.ndarray, np.ndarray]:
    tp = _turning_points(u, thresh)
    rising = np.zeros(u.size, dtype=bool)
    falling = np.zeros(u.size, dtype=bool)
    for s, e in zip(tp[:-1], tp[1:]):
        if u[e] > u[s]:
            rising[s:e + 1] = True
        elif u[e] < u[s]:
            falling[s:e + 1] = True
    return rising, falling


def _binned_curve(u: np.ndarray, y: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean (u, y) in each non-empty bin of ``edges``, ordered by u."""
    inside = (u >= edges[0]) & (u <= edges[-1])
    u, y = u[inside], y[inside]
    idx = np.clip(np.searchsorted(edges, u, side="right") - 1, 0, edges.size - 2)
    nb = edges.size - 1
    cnt = np.bincount(idx, minlength=nb)
    su = np.bincount(idx, weights=u, minlength=nb)
    sy = np.bincount(idx, weights=y, minlength=nb)
    ok = cnt > 0
    return su[ok] / cnt[ok], sy[ok] / cnt[ok]


def max_hysteresis_pct(u, y, n_grid: int = 100, reversal_frac: float = 0.02) -> float:
    """Largest vertical width of the y-versus-u loop, in % of the range of y.

    Method: the samples are split into rising and falling branches by the
    direction of u between its reversals (the sign of du, with a dead band of
    ``reversal_frac`` times the range of u so that a little noise on u does not
    split a branch). All rising samples (of one or several cycles) are
    averaged in ``n_grid`` equal bins of u over the overlap of the two
    branches' u ranges, and so are the falling samples; the bin means
    (mean u, mean y) form the two branch curves, which are interpolated onto the
    common grid of bin centres. The result is the largest |y_rising - y_falling|
    at equal u divided by (max(y) - min(y)), times 100. Bin averaging makes it
    robust to a little noise on y; several cycles are averaged, not stacked.

    For ``u = sin(wt)``, ``y = sin(wt - phi)`` (an ellipse) the exact value is
    ``2 sin(phi) / 2 * 100 = 100 sin(phi)`` %: the width at u is
    ``2 sqrt(1 - u^2) sin(phi)``, largest at u = 0, and y spans 2.

    Parameters
    ----------
    u : array_like
        Input of the loop (e.g. voltage or charge) [any unit], at least 4 samples.
    y : array_like
        Output of the loop (e.g. displacement), same length [any unit].
    n_grid : int
        Number of u bins [-], >= 2.
    reversal_frac : float
        Dead band for detecting reversals of u, as a fraction of its range [-], in [0, 0.5).

    Returns
    -------
    float
        Maximum hysteresis [% of the range of y].
    """
    u, y = _pair("u", u, "y", y, min_length=4)
    n_grid = require_int("n_grid", n_grid, minimum=2)
    reversal_frac = require_in_range("reversal_frac", reversal_frac, 0.0, 0.499)
    range_u = _range("u", u)
    range_y = _range("y", y)
    rising, falling = _branch_masks(u, reversal_frac * range_u)
    if not rising.any() or not falling.any():
        raise PiezoValueError("u: expected both a rising and a falling part (a closed loop), "
                              f"got rising={bool(rising.any())}, falling={bool(falling.any())}")
    ur, yr = u[rising], y[rising]
    uf, yf = u[falling], y[falling]
    lo = max(ur.min(), uf.min())
    hi = min(ur.max(), uf.max())
    if hi <= lo:
        raise PiezoValueError(f"u: the rising and falling branches do not overlap in u (overlap [{lo}, {hi}])")
    edges = np.linspace(lo, hi, n_grid + 1)
    cur_u, cur_y = _binned_curve(ur, yr, edges)
    cdn_u, cdn_y = _binned_curve(uf, yf, edges)
    centres = 0.5 * (edges[:-1] + edges[1:])
    keep = (centres >= max(cur_u[0], cdn_u[0])) & (centres <= min(cur_u[-1], cdn_u[-1]))
    if not keep.any():
        raise PiezoValueError("u: too few samples per branch to compare the branches; lower n_grid")
    g = centres[keep]
    width = np.abs(np.interp(g, cur_u, cur_y) - np.interp(g, cdn_u, cdn_y))
    return 100.0 * float(width.max()) / range_y


# ----------------------------------------------------------------------------- tracking errors

def max_abs_error_pct(reference, actual, fit: str = "affine") -> float:
    """Maximum absolute tracking error in % of the range (ch3 Table 1 style).

    * ``fit="none"``: ``max |actual - reference| / range(reference) * 100``.
    * ``fit="affine"``: the reference is first mapped by the least-squares gain
      g and offset o (``fitted = g reference + o`` minimising
      ``||actual - fitted||``), then
      ``max |actual - fitted| / range(fitted) * 100`` with
      ``range(fitted) = |g| range(reference)``. This is how a calibrated
      displacement is compared with its command: a gain and offset
      calibration are free, the non-linearity that remains is the error.
      Normalising by the fitted range (in the units of ``actual``) keeps the
      result unit-consistent when the reference is, e.g., a voltage; when
      g = 1 it equals the range of the reference.

    Parameters
    ----------
    reference : array_like
        Desired or reference signal [unit_r], non-constant.
    actual : array_like
        Measured signal, same length [unit_a]; for ``fit="none"`` the same unit.
    fit : {"affine", "none"}
        Whether to calibrate the reference first.

    Returns
    -------
    float
        Maximum absolute error [%].
    """
    reference, actual = _pair("reference", reference, "actual", actual, min_length=2)
    fit = require_choice("fit", fit, {"affine", "none"})
    range_r = _range("reference", reference)
    if fit == "none":
        return 100.0 * float(np.max(np.abs(actual - reference))) / range_r
    a = np.column_stack([reference, np.ones_like(reference)])
    (g, o), *_ = np.linalg.lstsq(a, actual, rcond=None)
    scale = abs(g) * range_r
    if scale <= 1e-12 * float(np.max(np.abs(actual))) or scale == 0.0:
        raise PiezoValueError("actual: expected a signal that follows the reference (fitted gain != 0), got gain 0")
    return 100.0 * float(np.max(np.abs(actual - (g * reference + o)))) / scale


def _error_metric(name: str, summary: str, result: str, reduce) -> Callable[[object, object], float]:
    """Build ``name(reference, actual) -> float(reduce(actual - reference))`` with its docstring.

    The error metrics differ only in how they reduce the error signal
    ``actual - reference``; the validation and the docstring layout are shared.
    """

    def metric(reference, actual) -> float:
        reference, actual = _pair("reference", reference, "actual", actual)
        return float(reduce(actual - reference))

    metric.__name__ = metric.__qualname__ = name
    metric.__doc__ = f"""{summary}

    Parameters
    ----------
    {{reference, actual}}

    Returns
    -------
    float
        {result}
    """
    return shared_params(metric)


mae = _error_metric("mae", "Mean absolute error ``mean |actual - reference|`` [unit of the signals].",
                    "MAE [unit].", lambda e: np.mean(np.abs(e)))
rmse = _error_metric("rmse", "Root mean square error ``sqrt(mean (actual - reference)^2)`` [unit].",
                     "RMSE [unit].", lambda e: np.sqrt(np.mean(e ** 2)))
max_error = _error_metric("max_error", "Maximum absolute error ``max |actual - reference|`` [unit].",
                          "Maximum error [unit].", lambda e: np.max(np.abs(e)))


@shared_params
def nrmse(reference, actual) -> float:
    """RMSE divided by the range (max - min) of the reference [-, a fraction, not %].

    Parameters
    ----------
    reference : array_like
        Reference signal [unit], non-constant.
    {actual}

    Returns
    -------
    float
        NRMSE [-].
    """
    reference, actual = _pair("reference", reference, "actual", actual)
    return rmse(reference, actual) / _range("reference", reference)


# ----------------------------------------------------------------------------- step response

def settling_time(t, y, tol_frac: float = 0.01, final: float | None = None) -> float:
    """Time from ``t[0]`` after which ``|y - final| <= tol_frac |final|`` for good.

    Sample based: the result is ``t[j] - t[0]`` where j is the first sample of
    the final stretch inside the band (0 if y is inside the band throughout).
    The band is relative to |final|, not to the step size (e.g. the thesis's
    creep test: a 40 V step reaching its final 11.5 um after 4.5 s).

    Parameters
    ----------
    t : array_like
        Sample times [s], strictly increasing.
    y : array_like
        Response, same length [any unit].
    tol_frac : float
        Half-width of the band as a fraction of |final| [-], in (0, 1).
    final : float, optional
        Final value [unit of y]; default the last sample ``y[-1]``. Must be non-zero.

    Returns
    -------
    float
        Settling time [s]; ``nan`` if the last sample is still outside the band
        (only possible with an explicit ``final``).
    """
    t, y = _pair("t", t, "y", y, min_length=2)
    if np.any(np.diff(t) <= 0.0):
        i = int(np.argmax(np.diff(t) <= 0.0))
        raise PiezoValueError(f"t: expected strictly increasing times, got t[{i + 1}]={t[i + 1]!r} <= t[{i}]={t[i]!r}")
    tol_frac = require_in_range("tol_frac", tol_frac, 0.0, 1.0)
    if tol_frac <= 0.0 or tol_frac >= 1.0:
        raise PiezoValueError(f"tol_frac: expected a value in (0, 1), got {tol_frac!r}")
    final = float(y[-1]) if final is None else require_finite("final", final)
    if final == 0.0:
        raise PiezoValueError("final: expected a non-zero final value (the band is relative to |final|), got 0.0")
    outside = np.abs(y - final) > tol_frac * abs(final)
    if not outside.any():
        return 0.0
    last = int(np.flatnonzero(outside)[-1])
    if last == y.size - 1:
        return math.nan
    return float(t[last + 1] - t[0])


# ----------------------------------------------------------------------------- spectral quality

def _fundamental_power(coef: np.ndarray) -> float:
    return 0.5 * (coef[1] ** 2 + coef[2] ** 2)


def _ratio_db(p_signal: float, p_noise: float) -> float:
    if p_noise <= 0.0:
        return math.inf
    return 10.0 * math.log10(p_signal / p_noise)


def sinad_db(x, freq: float, dt: float) -> float:
    """Signal to noise-and-distortion ratio of a sampled sine [dB].

    ``10 log10(P_fund / P_res)``: P_fund = A^2 / 2 of the least-squares sine at
    ``freq`` (with an offset, which counts as neither signal nor noise) and
    P_res the mean square of everything else (noise and harmonics).

    It is :func:`snr_db` with no harmonic removed (``n_harmonics=0``).

    Parameters
    ----------
    x, freq, dt
        As in :func:`snr_db`: at least 4 samples [any unit], the fundamental
        frequency [Hz] below Nyquist and the sampling interval [s].

    Returns
    -------
    float
        SINAD [dB]; ``inf`` for a residual of exactly zero.
    """
    return snr_db(x, freq, dt, n_harmonics=0)


@shared_params
def snr_db(x, freq: float, dt: float, n_harmonics: int = 5) -> float:
    """Signal-to-noise ratio of a sampled sine, harmonics excluded [dB].

    The fundamental, an offset and the harmonics 2 .. n_harmonics + 1 (those
    below Nyquist) are fitted jointly by least squares; the SNR is the power
    of the fitted fundamental, A^2 / 2, over the mean square of the residual.
    With ``n_harmonics=0`` it equals :func:`sinad_db`.

    Parameters
    ----------
    x : array_like
        Samples [any unit], at least 4.
    freq : float
        Fundamental frequency [Hz], below Nyquist.
    {dt}
    n_harmonics : int
        Number of harmonics removed from the residual [-], >= 0.

    Returns
    -------
    float
        SNR [dB]; ``inf`` for a residual of exactly zero.
    """
    x = require_signal("x", x, min_length=4)
    freq, dt = _validate_freq_dt(freq, dt)
    n_harmonics = require_int("n_harmonics", n_harmonics, minimum=0)
    nyq = 0.5 / dt
    harmonics = tuple(h for h in range(1, n_harmonics + 2) if h * freq < nyq)
    coef, res = _harmonic_fit("x", x, freq, dt, harmonics)
    return _ratio_db(_fundamental_power(coef), float(np.mean(res ** 2)))
