"""Excitation signals: the thesis's test inputs as sampled arrays.

Every generator takes the signal ``duration`` [s] and the sampling interval ``dt``
[s] and returns a float64 array of ``n = int(round(duration / dt))`` samples taken at
``t_k = k * dt`` for ``k = 0 .. n-1`` (the last sample is at ``duration - dt``; under
a zero-order hold the ``n`` samples cover exactly ``duration``).

The signals of the thesis:

* triangles of +/-20 V with slopes of 80, 800 and 8000 V/s, 2 s each
  (ch4.2 and ch4.3 training data): :func:`slope_triangle`;
* the "repeating stair" of ch4.2 Fig 3: :func:`repeating_stair`;
* the +/-20 V chirp from 1 Hz to 100 Hz over 2 s (ch4.2): :func:`chirp`;
* the 20 sin(10 t) V validation input (ch4.2): :func:`sine`;
* the decaying 5 Hz triangle of ch5 Fig 10: :func:`decaying_triangle`;
* the 40 V voltage step used for creep (ch3): :func:`step`;
* the raster scan of a tube scanner, a triangle in x and a slowly increasing ramp
  in y (ch5, ch6): :func:`raster`.

Sample-boundary decisions (a step time, a stair level change) are made with a
relative tolerance of 1e-9 of a sample or level so that, e.g., a level that should
start exactly at sample k does not slip to sample k+1 through rounding of ``k*dt``.

All arguments are validated at the call; errors name the field, the expected and
the received value.
"""
from __future__ import annotations

import math

import numpy as np

from piezohybrid._docstrings import shared_params
from piezohybrid.errors import (
    PiezoValueError,
    require_choice,
    require_finite,
    require_int,
    require_positive,
    require_signal,
)

__all__ = [
    "chirp",
    "concatenate",
    "decaying_triangle",
    "raster",
    "repeating_stair",
    "sine",
    "slope_triangle",
    "step",
    "time_vector",
    "triangle",
]

#: Relative tolerance for decisions at a sample or level boundary.
_BOUNDARY_TOL = 1e-9

CHIRP_METHODS = ("linear", "logarithmic")
RASTER_Y_SHAPES = ("ramp", "stair")


# --------------------------------------------------------------------------- validation

def _n_samples(duration, dt) -> tuple[int, float, float]:
    """Validate ``duration`` and ``dt`` [s]; return (n, duration, dt)."""
    dt = require_positive("dt", dt)
    duration = require_positive("duration", duration)
    if duration < dt:
        raise PiezoValueError(f"duration: expected a value >= dt = {dt!r} s, got {duration!r}")
    return int(round(duration / dt)), duration, dt


def _frequency(name: str, value, dt: float, *, allow_zero: bool = False) -> float:
    """Validate a frequency [Hz]: finite, > 0 (or >= 0) and below Nyquist 0.5/dt."""
    f = require_positive(name, value, allow_zero=allow_zero)
    nyquist = 0.5 / dt
    if f >= nyquist:
        raise PiezoValueError(
            f"{name}: expected a frequency below the Nyquist frequency 0.5/dt = {nyquist!r} Hz, got {f!r}"
        )
    return f


def _amplitude(name: str, value) -> float:
    """Validate an amplitude [signal unit]: finite and >= 0 (use offset/phase for the sign)."""
    return require_positive(name, value, allow_zero=True)


# --------------------------------------------------------------------------- shapes

def _unit_triangle(cycles: np.ndarray) -> np.ndarray:
    """Symmetric unit triangle with the zeros and peaks of ``sin(2*pi*cycles)``.

    0 at cycles = 0 rising to +1 at 1/4, 0 at 1/2, -1 at 3/4, period 1; equal to
    ``(2/pi) * arcsin(sin(2*pi*cycles))`` but computed without trigonometry.
    """
    u = np.mod(cycles + 0.25, 1.0)
    return 1.0 - 4.0 * np.abs(u - 0.5)


def _boundary_index(t: np.ndarray, period: float) -> np.ndarray:
    """Index of the interval of length ``period`` [s] that holds each ``t`` [s]."""
    return np.floor(t / period + _BOUNDARY_TOL).astype(np.int64)


# --------------------------------------------------------------------------- generators

def time_vector(duration: float, dt: float) -> np.ndarray:
    """Sample times ``t_k = k * dt`` [s], ``k = 0 .. round(duration/dt) - 1``.

    Parameters
    ----------
    duration : float
        Signal duration [s]; >= dt.
    dt : float
        Sampling interval [s]; > 0.
    """
    n, _, dt = _n_samples(duration, dt)
    return np.arange(n, dtype=np.float64) * dt


@shared_params
def sine(duration: float, dt: float, freq: float, amplitude: float,
         offset: float = 0.0, phase: float = 0.0) -> np.ndarray:
    """``offset + amplitude * sin(2*pi*freq*t + phase)``.

    The thesis's validation input 20 sin(10 t) V (ch4.2) is
    ``sine(2.0, 1e-3, 10 / (2*pi), 20.0)``.

    Parameters
    ----------
    {duration, dt, freq}
    amplitude : float
        Peak amplitude [signal unit, e.g. V]; >= 0.
    offset : float
        Constant added to the wave [signal unit].
    phase : float
        Phase at t = 0 [rad].
    """
    t = time_vector(duration, dt)
    freq = _frequency("freq", freq, dt)
    amplitude = _amplitude("amplitude", amplitude)
    offset = require_finite("offset", offset)
    phase = require_finite("phase", phase)
    return offset + amplitude * np.sin(2.0 * math.pi * freq * t + phase)


@shared_params
def triangle(duration: float, dt: float, freq: float, amplitude: float,
             offset: float = 0.0, phase: float = 0.0) -> np.ndarray:
    """Symmetric triangle wave with the zeros and peaks of the matching sine.

    Starts at ``offset`` (for ``phase = 0``) and rises with slope
    ``4 * amplitude * freq`` to the peak ``offset + amplitude`` at ``t = 1/(4 freq)``,
    falls to ``offset - amplitude`` at ``3/(4 freq)`` and repeats with period ``1/freq``.

    Parameters
    ----------
    {duration, dt, freq}
    amplitude : float
        Peak amplitude [signal unit]; >= 0.
    {offset}
    phase : float
        Phase at t = 0 [rad], as for :func:`sine` (``pi/2`` starts at the peak).
    """
    t = time_vector(duration, dt)
    freq = _frequency("freq", freq, dt)
    amplitude = _amplitude("amplitude", amplitude)
    offset = require_finite("offset", offset)
    phase = require_finite("phase", phase)
    return offset + amplitude * _unit_triangle(freq * t + phase / (2.0 * math.pi))


@shared_params
def slope_triangle(duration: float, dt: float, slope: float, amplitude: float,
                   offset: float = 0.0) -> np.ndarray:
    """Triangle between ``offset -/+ amplitude`` defined by its slope.

    The thesis's training triangles (ch4.2, ch4.3): +/-20 V at +/-80, 800 and 8000 V/s,
    2 s each, e.g. ``slope_triangle(2.0, 1e-3, 800.0, 20.0)``. The frequency is
    ``slope / (4 * amplitude)`` (1, 10 and 100 Hz for those three). Like
    :func:`triangle`, it starts at ``offset`` and rises.

    Parameters
    ----------
    {duration, dt}
    slope : float
        Magnitude of the slope [signal unit / s, e.g. V/s]; > 0, with
        ``slope / (4 * amplitude)`` below 0.5/dt.
    amplitude : float
        Peak amplitude [signal unit]; > 0.
    {offset}
    """
    _, _, dt = _n_samples(duration, dt)
    slope = require_positive("slope", slope)
    amplitude = require_positive("amplitude", amplitude)
    freq = slope / (4.0 * amplitude)
    limit = 2.0 * amplitude / dt
    if freq >= 0.5 / dt:
        raise PiezoValueError(
            f"slope: expected a slope below 2*amplitude/dt = {limit!r} (triangle frequency "
            f"slope/(4*amplitude) below the Nyquist frequency {0.5 / dt!r} Hz), got {slope!r}"
        )
    return triangle(duration, dt, freq, amplitude, offset=offset)


@shared_params
def chirp(duration: float, dt: float, f0: float, f1: float, amplitude: float,
          offset: float = 0.0, method: str = "linear") -> np.ndarray:
    """Phase-continuous swept sine from ``f0`` at t = 0 to ``f1`` at t = ``duration``.

    ``offset + amplitude * sin(phi(t))`` with the instantaneous frequency
    ``phi'(t) / (2*pi)``:

    * ``"linear"``: ``f(t) = f0 + (f1 - f0) t / T``, so
      ``phi(t) = 2*pi*(f0 t + (f1 - f0) t^2 / (2 T))``;
    * ``"logarithmic"``: ``f(t) = f0 (f1/f0)^(t/T)``, so
      ``phi(t) = 2*pi*f0*T/ln(f1/f0) * ((f1/f0)^(t/T) - 1)``;

    with ``T = duration``. The thesis's chirp is +/-20 V from 1 Hz to 100 Hz over 2 s
    (ch4.2): ``chirp(2.0, 1e-3, 1.0, 100.0, 20.0)``.

    Parameters
    ----------
    duration : float
        Signal duration and sweep time T [s].
    {dt}
    f0, f1 : float
        Start and end frequency [Hz]; >= 0 (> 0 for ``"logarithmic"``), below 0.5/dt.
    amplitude : float
        Peak amplitude [signal unit]; >= 0.
    offset : float
        Centre value [signal unit].
    method : {"linear", "logarithmic"}
        Sweep law.
    """
    t = time_vector(duration, dt)
    _, duration, dt = _n_samples(duration, dt)
    method = require_choice("method", method, CHIRP_METHODS)
    log = method == "logarithmic"
    f0 = _frequency("f0", f0, dt, allow_zero=not log)
    f1 = _frequency("f1", f1, dt, allow_zero=not log)
    amplitude = _amplitude("amplitude", amplitude)
    offset = require_finite("offset", offset)
    if log and f0 != f1:
        ratio = f1 / f0
        phi = 2.0 * math.pi * f0 * duration / math.log(ratio) * np.expm1(t / duration * math.log(ratio))
    else:
        phi = 2.0 * math.pi * (f0 * t + (f1 - f0) * t * t / (2.0 * duration))
    return offset + amplitude * np.sin(phi)


@shared_params
def repeating_stair(duration: float, dt: float, amplitude: float, n_levels: int,
                    level_duration: float, offset: float = 0.0) -> np.ndarray:
    """Staircase climbing from ``-amplitude`` to ``+amplitude`` and back, repeating.

    The "repeating stair" excitation of ch4.2 Fig 3. The ``n_levels`` levels are
    ``offset + linspace(-amplitude, amplitude, n_levels)``; the sequence of level
    indices is ``0, 1, ..., n_levels-1, n_levels-2, ..., 1`` and then repeats, each
    level held for ``level_duration``, so one period lasts
    ``2 * (n_levels - 1) * level_duration``. Level j starts at the first sample with
    ``t_k >= j * level_duration``.

    Parameters
    ----------
    {duration, dt}
    amplitude : float
        Half of the peak-to-peak range [signal unit]; >= 0.
    n_levels : int
        Number of distinct levels, including both extremes; >= 2.
    level_duration : float
        Time each level is held [s]; >= dt.
    {offset}
    """
    t = time_vector(duration, dt)
    _, _, dt = _n_samples(duration, dt)
    amplitude = _amplitude("amplitude", amplitude)
    n_levels = require_int("n_levels", n_levels, minimum=2)
    level_duration = require_positive("level_duration", level_duration)
    if level_duration < dt:
        raise PiezoValueError(
            f"level_duration: expected a value >= dt = {dt!r} s (one sample per level), got {level_duration!r}"
        )
    offset = require_finite("offset", offset)
    period_levels = 2 * (n_levels - 1)
    j = np.mod(_boundary_index(t, level_duration), period_levels)
    index = np.where(j < n_levels, j, period_levels - j)
    levels = np.linspace(-amplitude, amplitude, n_levels)
    return offset + levels[index]


@shared_params
def decaying_triangle(duration: float, dt: float, freq: float, amplitude: float,
                      decay_time: float, offset: float = 0.0) -> np.ndarray:
    """Triangle whose amplitude decays as ``exp(-t / decay_time)``.

    ``offset + amplitude * exp(-t/decay_time) * tri(freq t)`` with ``tri`` the unit
    triangle of :func:`triangle` (starts at ``offset`` and rises); the input of the
    fusion test of ch5 Fig 10 (a decaying 5 Hz triangle).

    Parameters
    ----------
    {duration, dt, freq}
    amplitude : float
        Initial envelope amplitude [signal unit]; >= 0.
    decay_time : float
        Time constant of the exponential envelope [s]; > 0.
    {offset}
    """
    t = time_vector(duration, dt)
    _, _, dt = _n_samples(duration, dt)
    freq = _frequency("freq", freq, dt)
    amplitude = _amplitude("amplitude", amplitude)
    decay_time = require_positive("decay_time", decay_time)
    offset = require_finite("offset", offset)
    return offset + amplitude * np.exp(-t / decay_time) * _unit_triangle(freq * t)


@shared_params
def step(duration: float, dt: float, amplitude: float, t_step: float = 0.0,
         offset: float = 0.0) -> np.ndarray:
    """``offset`` before ``t_step``, ``offset + amplitude`` from ``t_step`` on.

    The first sample at the new value is the first with ``t_k >= t_step``. The ch3
    creep test (a 40 V voltage step) is ``step(10.0, 1e-3, 40.0)``.

    Parameters
    ----------
    {duration, dt}
    amplitude : float
        Step height [signal unit]; any finite value (negative steps down).
    t_step : float
        Step time [s]; in [0, duration].
    offset : float
        Value before the step [signal unit].
    """
    t = time_vector(duration, dt)
    _, duration, dt = _n_samples(duration, dt)
    amplitude = require_finite("amplitude", amplitude)
    t_step = require_finite("t_step", t_step)
    if not (0.0 <= t_step <= duration):
        raise PiezoValueError(f"t_step: expected a value in [0, duration = {duration!r}] s, got {t_step!r}")
    offset = require_finite("offset", offset)
    after = t >= t_step - _BOUNDARY_TOL * dt
    return np.where(after, offset + amplitude, offset)


@shared_params
def raster(duration: float, dt: float, line_freq: float, x_amplitude: float,
           y_amplitude: float, n_lines: int | None = None, *,
           y_shape: str = "ramp") -> tuple[np.ndarray, np.ndarray]:
    """Raster scan references ``(x, y)`` for a tube scanner.

    As in ch5 and ch6: x tracks a triangle, y "a very slowly increasing ramp".

    * ``x = x_amplitude * tri(...)``: a triangle at ``line_freq`` that starts at
      ``-x_amplitude`` and rises to ``+x_amplitude`` at ``1/(2 line_freq)``. One
      *line* is one half period of x (a trace or a retrace), so lines alternate
      direction and last ``T_line = 1/(2 line_freq)`` each.
    * ``y_shape="ramp"`` (default, the thesis's choice): y rises linearly from
      ``-y_amplitude`` at t = 0 to ``+y_amplitude`` at ``n_lines * T_line``, i.e. by
      ``2 y_amplitude / n_lines`` per line, and holds ``+y_amplitude`` after that.
    * ``y_shape="stair"``: y is constant during each line and steps at the line
      turning points from ``-y_amplitude`` (line 0) to ``+y_amplitude`` (line
      ``n_lines - 1``), by ``2 y_amplitude / (n_lines - 1)``, holding the last level
      after that (needs ``n_lines >= 2``).

    Parameters
    ----------
    {duration, dt}
    line_freq : float
        Frequency of the x triangle [Hz]; > 0 and below 0.5/dt (two lines per period).
    x_amplitude, y_amplitude : float
        Half ranges of x and y [signal unit, e.g. V or m]; >= 0.
    n_lines : int, optional
        Number of lines of the scan; default: the complete lines that fit in
        ``duration``, ``floor(2 * line_freq * duration)`` (at least 1).
    y_shape : {"ramp", "stair"}
        Shape of the slow axis, see above.

    Returns
    -------
    x, y : numpy.ndarray
        The fast- and slow-axis references, each of ``round(duration/dt)`` samples.
    """
    t = time_vector(duration, dt)
    _, duration, dt = _n_samples(duration, dt)
    line_freq = _frequency("line_freq", line_freq, dt)
    x_amplitude = _amplitude("x_amplitude", x_amplitude)
    y_amplitude = _amplitude("y_amplitude", y_amplitude)
    y_shape = require_choice("y_shape", y_shape, RASTER_Y_SHAPES)
    line_time = 0.5 / line_freq
    if n_lines is None:
        n_lines = max(1, int(math.floor(duration / line_time + _BOUNDARY_TOL)))
    minimum = 2 if y_shape == "stair" else 1
    n_lines = require_int("n_lines", n_lines, minimum=minimum)
    x = x_amplitude * _unit_triangle(line_freq * t - 0.25)
    if y_shape == "ramp":
        fraction = np.clip(t / (n_lines * line_time), 0.0, 1.0)
    else:
        line = np.minimum(_boundary_index(t, line_time), n_lines - 1)
        fraction = line / (n_lines - 1)
    y = y_amplitude * (2.0 * fraction - 1.0)
    return x, y


def concatenate(*segments) -> np.ndarray:
    """Join signal segments (1-D arrays sampled at the same ``dt``) end to end.

    For a compound excitation such as the ch4.2 training set (three slope triangles,
    a repeating stair and a chirp, 2 s each). The segments carry no ``dt``; the
    caller makes sure they share one.

    Parameters
    ----------
    *segments : array_like
        One or more 1-D arrays of finite samples [signal unit].
    """
    if not segments:
        raise PiezoValueError("segments: expected at least one 1-D array, got none")
    arrays = [require_signal(f"segments[{i}]", seg) for i, seg in enumerate(segments)]
    return np.concatenate(arrays)
