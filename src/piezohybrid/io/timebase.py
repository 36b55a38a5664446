"""The sampling interval of a recorded time column: a robust step estimate, its jitter and its gaps.

A data-acquisition system stamps its samples with a clock that jitters: the differences of a
real time column scatter around the sampling interval. A column is accepted as a uniform time
base when

* it is finite and strictly increasing;
* it has no gaps: no difference of 1.5 steps or more (a missing sample makes one of about 2);
* its jitter, ``max |diff - step| / step``, is at most ``tolerance`` (default 1 % of the step),

where ``step`` is the median of the differences (a few bad differences do not move it). The
sampling interval ``dt`` is then the mean step ``(t[-1] - t[0]) / (n - 1)``: within the jitter
of the median, and for a jitter-free column the value earlier piezohybrid versions returned.
Otherwise the error states the measured jitter (or the gaps, by index) and what to do: resample
the recording onto a uniform time base, raise the tolerance, or give ``dt`` to use a fixed
interval instead of the time column.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite

__all__ = ["DEFAULT_TIME_TOLERANCE", "GAP_STEPS", "TimeBase", "analyse_time", "check_tolerance", "uniform_time_base"]

#: Default accepted jitter of a time column, as a fraction of the step (issue 16: 1 %).
DEFAULT_TIME_TOLERANCE = 0.01
#: A difference of this many median steps or more is a gap (missing samples).
GAP_STEPS = 1.5
_MAX_LISTED = 8


@dataclass(frozen=True)
class TimeBase:
    """What a time column says about its sampling.

    Attributes
    ----------
    dt : float
        Mean step ``(t[-1] - t[0]) / (n - 1)`` [s].
    t0 : float
        First time [s].
    step : float
        Median of the differences [s].
    jitter : float
        ``max |diff - step| / step`` over the differences that are not gaps [fraction of the step].
    jitter_index : int
        Sample index ``i`` whose difference ``t[i] - t[i-1]`` has that largest deviation.
    gaps : tuple of (int, int)
        ``(i, missing)``: the difference ``t[i] - t[i-1]`` spans ``missing`` + 1 steps.
    n : int
        Number of samples.
    """

    dt: float
    t0: float
    step: float
    jitter: float
    jitter_index: int
    gaps: tuple
    n: int

    def describe(self) -> str:
        """One line: median step, jitter and gaps."""
        text = f"median step {self.step:.6g} s, jitter {self.jitter:.3g} of the step"
        if self.gaps:
            text += f", {gaps_text(self.gaps)}"
        return text


def check_tolerance(value, name: str = "time_tolerance") -> float:
    """``value`` as a jitter tolerance: a number in (0, 0.5) [fraction of the step]."""
    if isinstance(value, bool):
        raise PiezoTypeError(f"{name}: expected a fraction of the step in (0, 0.5) such as 0.01, got {value!r}")
    v = require_finite(name, value)
    if not 0.0 < v < GAP_STEPS - 1.0:
        raise PiezoValueError(
            f"{name}: expected a fraction of the step in (0, {GAP_STEPS - 1.0:g}) such as 0.01 (1 %), got {v!r}"
        )
    return v


def gaps_text(gaps) -> str:
    """``"2 gaps (missing samples) at index 120 (1 missing), 450 (3 missing)"``, at most 8 listed."""
    listed = ", ".join(f"{i} ({m} missing)" for i, m in gaps[:_MAX_LISTED])
    more = f" and {len(gaps) - _MAX_LISTED} more" if len(gaps) > _MAX_LISTED else ""
    plural = "gap" if len(gaps) == 1 else "gaps"
    return f"{len(gaps)} {plural} (missing samples) at index {listed}{more}"


def analyse_time(t, where: str = "", name: str = "time") -> TimeBase:
    """Step, jitter and gaps of a time vector [s]; raises only if it is not finite and increasing.

    Parameters
    ----------
    t : array_like
        Sample times [s], 1-D, at least 2 samples.
    where : str
        Prefix of error messages (the file, ``"rec.csv: "``).
    name : str
        Name of the time column, for error messages.
    """
    t = np.asarray(t, dtype=np.float64).ravel()
    if t.size < 2:
        raise PiezoValueError(f"{where}time column {name!r}: expected at least 2 samples to give dt, got {t.size}")
    bad = ~np.isfinite(t)
    if bad.any():
        i = int(np.argmax(bad))
        raise PiezoValueError(f"{where}time column {name!r}: expected finite values, got {float(t[i])!r} at index {i}")
    d = np.diff(t)
    if not (d > 0.0).all():
        i = int(np.argmax(d <= 0.0)) + 1
        raise PiezoValueError(
            f"{where}time column {name!r}: expected increasing time, got {float(t[i])!r} s after "
            f"{float(t[i - 1])!r} s at index {i}"
        )
    step = float(np.median(d))
    ratio = d / step
    gap = ratio >= GAP_STEPS
    gaps = tuple((int(i) + 1, int(round(ratio[i])) - 1) for i in np.flatnonzero(gap))
    dev = np.where(gap, 0.0, np.abs(d - step))
    k = int(np.argmax(dev))
    return TimeBase(float((t[-1] - t[0]) / (t.size - 1)), float(t[0]), step, float(dev[k] / step), k + 1, gaps,
                    int(t.size))


def uniform_time_base(t, tolerance: float = DEFAULT_TIME_TOLERANCE, where: str = "", name: str = "time",
                      dt_hint: str = "dt (dt=, --dt)") -> TimeBase:
    """The :class:`TimeBase` of ``t`` [s] if it is uniform within ``tolerance``, else an error saying why.

    Parameters
    ----------
    t : array_like
        Sample times [s].
    tolerance : float
        Accepted jitter [fraction of the step], in (0, 0.5).
    where, name : str
        Error message prefix and time column name.
    dt_hint : str
        How the caller gives a fixed interval, for the error's advice.
    """
    tolerance = check_tolerance(tolerance)
    tb = analyse_time(t, where, name)
    advice = (f"resample the recording onto a uniform time base, or give {dt_hint} to use a fixed sampling "
              "interval instead of the time column")
    if tb.gaps:
        raise PiezoValueError(
            f"{where}time column {name!r}: expected uniform steps of {tb.step:.6g} s (the median step), got "
            f"{gaps_text(tb.gaps)}; fill the gaps or {advice}"
        )
    if tb.jitter > tolerance:
        d = np.diff(np.asarray(t, dtype=np.float64).ravel())
        first = int(np.argmax(np.abs(d - tb.step) > tolerance * tb.step)) + 1
        raise PiezoValueError(
            f"{where}time column {name!r}: expected uniform steps of {tb.step:.6g} s (the median step) within a "
            f"jitter of {tolerance:.3g} of the step, got a jitter of {tb.jitter:.3g} of the step "
            f"(max |step - median| / median, the step to index {tb.jitter_index}; first bad index {first}); "
            f"raise the time tolerance (time_tolerance=, --time-tolerance) to at least {tb.jitter:.2g} if the "
            f"jitter is harmless, or {advice}"
        )
    return tb
