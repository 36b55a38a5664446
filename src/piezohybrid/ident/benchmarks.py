"""Synthetic benchmark systems that are not piezo models, for the structure search (issue 15).

Two systems of the system-identification literature, generated from their
published equations (the code is the project's own):

* :func:`wiener_hammerstein`: a Wiener-Hammerstein chain, linear filter G1, a
  static nonlinearity f, linear filter G2, with the structure of the
  Schoukens/Ljung WH benchmark (2009): G1 a third-order Chebyshev type I
  low-pass (0.5 dB ripple, 4.4 kHz), G2 a third-order inverse Chebyshev
  (type II) low-pass (40 dB stop band from 5 kHz), both at fs = 51.2 kHz, f a
  saturating (tanh) or diode-like (one-sided saturation) map, excited by
  band-limited Gaussian noise.
* :func:`duffing`: the forced Duffing oscillator
  x'' + d x' + a x + b x^3 = u, integrated by fixed-step classical RK4 with
  ``substeps`` steps per sample and u held constant over each sample
  (zero-order hold), excited by band-limited Gaussian noise.

Both are seeded and deterministic: one seed fixes the excitation and the
measurement noise (white Gaussian, added to the output). The records carry the
noise-free output beside the measured one, so a model's free-run error can be
set against the noise floor.

The filter of both excitations and of the WH chain is one compiled stage
(:func:`filter_df2t`, transposed direct form II, the recursion of
``scipy.signal.lfilter``); the Duffing integrator is another (:func:`duffing_rk4`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy import signal as sps

from .._docstrings import expand_params, parse_entries
from ..errors import PiezoValueError, require_choice, require_finite, require_int, require_positive

#: The record generators' common parameters, described once.
_record_params = expand_params(parse_entries("""
n : int
    Samples.
seed : int
    Seed of the excitation and the noise.
"""))

__all__ = ["BenchmarkRecord", "wiener_hammerstein", "duffing", "wh_filters", "filter_df2t", "duffing_rk4",
           "band_limited_noise", "WH_FS", "WH_NONLINEARITIES"]

#: Sampling rate of the Schoukens/Ljung WH benchmark [Hz].
WH_FS = 51200.0
#: Static maps of :func:`wiener_hammerstein`.
WH_NONLINEARITIES = ("tanh", "diode", "identity")


@dataclass
class BenchmarkRecord:
    """One synthetic record: input ``u``, measured output ``y`` and noise-free output ``y_true``.

    ``dt`` is the sampling interval [s]; ``units`` names the input and output units;
    ``params`` the settings that made the record.
    """

    name: str
    u: np.ndarray
    y: np.ndarray
    y_true: np.ndarray
    dt: float
    units: tuple[str, str]
    params: dict


@njit(cache=True)
def filter_df2t(b, a, x):
    """y = B(q^-1)/A(q^-1) x from rest, transposed direct form II (a[0] = 1; len(b) = len(a)).

    The linear filter stage of the WH chain and of the excitations; the
    recursion of ``scipy.signal.lfilter`` with zero initial state.
    """
    m = a.size - 1
    z = np.zeros(m + 1)
    y = np.empty(x.size)
    for k in range(x.size):
        yk = b[0] * x[k] + z[0]
        for i in range(m):
            z[i] = b[i + 1] * x[k] + z[i + 1] - a[i + 1] * yk
        y[k] = yk
    return y


@njit(cache=True, inline="always")
def _duffing_accel(x, v, u, d, a, b):
    """x'' of x'' + d x' + a x + b x^3 = u [m/s^2]."""
    return u - d * v - a * x - b * x * x * x


@njit(cache=True)
def duffing_rk4(u, dt, substeps, d, a, b, x0, v0):
    """Displacement x [m] and velocity x' [m/s] at the samples, classical RK4 with u held over each sample.

    ``u`` [m/s^2] (force per mass), ``dt`` the sampling interval [s], ``substeps``
    RK4 steps of dt/substeps per sample; x[0] = x0, v[0] = v0; x[k + 1] follows from
    x[k] under u[k] (zero-order hold).
    """
    n = u.size
    xs = np.empty(n)
    vs = np.empty(n)
    h = dt / substeps
    x = x0
    v = v0
    for k in range(n):
        xs[k] = x
        vs[k] = v
        uk = u[k]
        for _ in range(substeps):
            k1x = v
            k1v = _duffing_accel(x, v, uk, d, a, b)
            k2x = v + 0.5 * h * k1v
            k2v = _duffing_accel(x + 0.5 * h * k1x, k2x, uk, d, a, b)
            k3x = v + 0.5 * h * k2v
            k3v = _duffing_accel(x + 0.5 * h * k2x, k3x, uk, d, a, b)
            k4x = v + h * k3v
            k4v = _duffing_accel(x + h * k3x, k4x, uk, d, a, b)
            x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return xs, vs


def _ba(b, a):
    """Numerator and denominator padded to one length, normalised to a[0] = 1."""
    b = np.atleast_1d(np.asarray(b, dtype=float))
    a = np.atleast_1d(np.asarray(a, dtype=float))
    n = max(a.size, b.size)
    b = np.concatenate((b, np.zeros(n - b.size))) / a[0]
    a = np.concatenate((a, np.zeros(n - a.size))) / a[0]
    return b, a


def band_limited_noise(n: int, dt: float, bandwidth: float, rms: float, rng: np.random.Generator) -> np.ndarray:
    """Gaussian noise of ``rms`` [input units] low-pass filtered to ``bandwidth`` [Hz] (6th-order Butterworth).

    ``n`` samples at ``dt`` [s]; scaled so that the returned signal's RMS is ``rms``.
    """
    require_int("n", n, minimum=2)
    require_positive("dt", dt)
    nyquist = 0.5 / dt
    if not 0.0 < bandwidth < nyquist:
        raise PiezoValueError(f"bandwidth: expected a frequency in (0, {nyquist:g}) Hz, got {bandwidth!r}")
    require_positive("rms", rms)
    b, a = _ba(*sps.butter(6, bandwidth, fs=1.0 / dt))
    x = filter_df2t(b, a, rng.standard_normal(n))
    return x * (rms / float(np.sqrt(np.mean(x ** 2))))


def wh_filters(fs: float = WH_FS) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(b1, a1), (b2, a2) of the WH chain at ``fs`` [Hz], each normalised to a[0] = 1.

    G1: third-order Chebyshev type I low-pass, 0.5 dB pass-band ripple, edge 4.4 kHz;
    G2: third-order Chebyshev type II low-pass, 40 dB stop band from 5 kHz
    (the filters of the Schoukens/Ljung WH benchmark, 2009).
    """
    require_positive("fs", fs)
    if fs <= 2 * 5000.0:
        raise PiezoValueError(f"fs: expected a sampling rate above 10000 Hz (the filters' edges are 4.4 and 5 kHz), "
                              f"got {fs!r}")
    g1 = _ba(*sps.cheby1(3, 0.5, 4400.0, fs=fs))
    g2 = _ba(*sps.cheby2(3, 40.0, 5000.0, fs=fs))
    return g1, g2


def _static_map(x: np.ndarray, kind: str, level: float) -> np.ndarray:
    """f of the WH chain: tanh saturation at +/-level, diode-like (saturates for x > 0 only), or identity."""
    if kind == "tanh":
        return level * np.tanh(x / level)
    if kind == "diode":
        return np.where(x > 0.0, level * np.tanh(x / level), x)
    return x.copy()


@_record_params
def wiener_hammerstein(n: int = 6000, *, seed: int = 0, noise: float = 0.003, rms: float = 1.0,
                       bandwidth: float = 10000.0, nonlinearity: str = "tanh", level: float = 0.6,
                       fs: float = WH_FS) -> BenchmarkRecord:
    """A Wiener-Hammerstein record: u -> G1 -> f -> G2 -> y_true, y = y_true + white noise.

    Parameters
    ----------
    {n, seed}
    noise : float
        Standard deviation of the output noise [V].
    rms : float
        RMS of the input [V] (band-limited Gaussian noise).
    bandwidth : float
        Bandwidth of the input [Hz] (the WH benchmark's excitation: 10 kHz).
    nonlinearity : str
        ``"tanh"`` (f(x) = level tanh(x / level)), ``"diode"`` (that for x > 0, f(x) = x
        below) or ``"identity"`` (a linear chain G2 G1).
    level : float
        Saturation level of f [V].
    fs : float
        Sampling rate [Hz].
    """
    require_int("n", n, minimum=2)
    require_int("seed", seed, minimum=0)
    require_positive("noise", noise, allow_zero=True)
    require_choice("nonlinearity", nonlinearity, WH_NONLINEARITIES)
    require_positive("level", level)
    (b1, a1), (b2, a2) = wh_filters(fs)
    rng = np.random.default_rng(seed)
    dt = 1.0 / fs
    u = band_limited_noise(n, dt, bandwidth, rms, rng)
    y_true = filter_df2t(b2, a2, _static_map(filter_df2t(b1, a1, u), nonlinearity, level))
    y = y_true + noise * rng.standard_normal(n)
    return BenchmarkRecord("wiener_hammerstein", u, y, y_true, dt, ("V", "V"),
                           {"seed": seed, "noise": noise, "rms": rms, "bandwidth": bandwidth,
                            "nonlinearity": nonlinearity, "level": level, "fs": fs})


@_record_params
def duffing(n: int = 6000, *, seed: int = 0, noise: float = 0.005, dt: float = 0.1, substeps: int = 10,
            d: float = 0.2, a: float = 1.0, b: float = 1.0, rms: float = 1.0, bandwidth: float = 0.5,
            x0: float = 0.0, v0: float = 0.0) -> BenchmarkRecord:
    """A forced Duffing record: x'' + d x' + a x + b x^3 = u, y = x + white noise.

    Parameters
    ----------
    {n, seed}
    noise : float
        Standard deviation of the displacement noise [m].
    dt : float
        Sampling interval [s].
    substeps : int
        RK4 steps per sample.
    d : float
        Damping per mass [1/s].
    a : float
        Linear stiffness per mass [1/s^2].
    b : float
        Cubic stiffness per mass [1/(m^2 s^2)] (> 0 hardening).
    rms : float
        RMS of the input force per mass [m/s^2] (band-limited Gaussian noise, held over each sample).
    bandwidth : float
        Bandwidth of the input [Hz].
    x0, v0 : float
        Initial displacement [m] and velocity [m/s].
    """
    require_int("n", n, minimum=2)
    require_int("seed", seed, minimum=0)
    require_positive("noise", noise, allow_zero=True)
    require_positive("dt", dt)
    require_int("substeps", substeps, minimum=1)
    require_positive("d", d, allow_zero=True)
    require_positive("a", a, allow_zero=True)
    for name, value in (("b", b), ("x0", x0), ("v0", v0)):
        require_finite(name, value)
    rng = np.random.default_rng(seed)
    u = band_limited_noise(n, dt, bandwidth, rms, rng)
    x, _ = duffing_rk4(u, float(dt), int(substeps), float(d), float(a), float(b), float(x0), float(v0))
    y = x + noise * rng.standard_normal(n)
    return BenchmarkRecord("duffing", u, y, x, float(dt), ("m/s^2", "m"),
                           {"seed": seed, "noise": noise, "dt": dt, "substeps": substeps, "d": d, "a": a, "b": b,
                            "rms": rms, "bandwidth": bandwidth})
