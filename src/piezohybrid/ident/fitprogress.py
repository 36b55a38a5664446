"""Progress of the fits inside identify (ANFIS epochs, subtractive clustering and the fuzzy fit), and their time cap.

The fits report through the project's progress convention (:mod:`piezohybrid.report.progress`:
a tqdm bar on a terminal, one line per step off a terminal, nothing when quiet, always on
stderr). A library call stays silent: the command line opens :func:`fit_progress` with its
mode around the fit, and the fits ask :func:`fit_bar` for a progress of their steps.

The same steps bound a fit's time: inside :func:`fit_time_cap` every step (an LM iteration of the
semi-linear fit or of the output-error refinement, an ANFIS epoch, a block of the subtractive
clustering, a residual of an operator's nonlinear fit) checks the cap, and the first step after it
raises :class:`FitStopped`, so a fit overruns its cap by at most one step. The structure search
(:mod:`~piezohybrid.ident.search`) caps each candidate this way.
"""
from __future__ import annotations

import contextlib
import contextvars
import time

from ..errors import require_choice, require_positive
from ..report.progress import Progress

__all__ = ["fit_progress", "fit_bar", "MODES", "FitStopped", "fit_time_cap", "check_time_cap", "time_cap_check"]

MODES = ("auto", "bar", "lines", "quiet")
_MODE: contextvars.ContextVar = contextvars.ContextVar("piezohybrid_fit_progress", default="quiet")
#: (deadline on time.perf_counter [s], cap [s]) of the innermost fit_time_cap block, or None
_CAP: contextvars.ContextVar = contextvars.ContextVar("piezohybrid_fit_time_cap", default=None)


class FitStopped(RuntimeError):
    """A fit ran past the time cap of the :func:`fit_time_cap` block around it and was abandoned."""

    def __init__(self, cap_s: float, elapsed_s: float):
        super().__init__(f"fit: stopped at its time cap of {cap_s:.4g} s (after {elapsed_s:.4g} s)")
        self.cap_s = cap_s
        self.elapsed_s = elapsed_s


@contextlib.contextmanager
def fit_progress(mode: str = "auto"):
    """Within this block the fits report their progress in ``mode`` (one of :data:`MODES`)."""
    token = _MODE.set(require_choice("mode", mode, MODES))
    try:
        yield
    finally:
        _MODE.reset(token)


@contextlib.contextmanager
def fit_time_cap(cap_s: float):
    """Within this block a fit stops with :class:`FitStopped` at its first step after ``cap_s`` [s].

    A block inside another keeps the earlier of the two deadlines.
    """
    cap_s = require_positive("cap_s", cap_s)
    now = time.perf_counter()
    cap = (now + cap_s, cap_s, now)
    outer = _CAP.get()
    if outer is not None and outer[0] < cap[0]:
        cap = outer
    token = _CAP.set(cap)
    try:
        yield
    finally:
        _CAP.reset(token)


def _check(cap) -> None:
    now = time.perf_counter()
    if now > cap[0]:
        raise FitStopped(cap[1], now - cap[2])


def check_time_cap() -> None:
    """Raise :class:`FitStopped` if the time cap around this call (:func:`fit_time_cap`) is passed."""
    cap = _CAP.get()
    if cap is not None:
        _check(cap)


def time_cap_check():
    """The check of the time cap around this call as a callable (it keeps that cap in any thread), or None
    without a cap."""
    cap = _CAP.get()
    return None if cap is None else (lambda *_: _check(cap))


class _CappedProgress(Progress):
    """A :class:`~piezohybrid.report.progress.Progress` whose every step checks a time cap."""

    def __init__(self, total: int, what: str, mode: str, check):
        super().__init__(total, what, mode)
        self._check = check

    def step(self, label: str) -> None:
        super().step(label)
        self._check()


def fit_bar(total: int, what: str):
    """A :class:`~piezohybrid.report.progress.Progress` of ``total`` steps in the current mode (its steps check
    the time cap around the call, :func:`fit_time_cap`)."""
    check = time_cap_check()
    if check is None:
        return Progress(total, what, _MODE.get())
    return _CappedProgress(total, what, _MODE.get(), check)
