"""Progress of the fits inside identify (ANFIS epochs, subtractive clustering and the fuzzy fit).

The fits report through the project's progress convention (:mod:`piezohybrid.report.progress`:
a tqdm bar on a terminal, one line per step off a terminal, nothing when quiet, always on
stderr). A library call stays silent: the command line opens :func:`fit_progress` with its
mode around the fit, and the fits ask :func:`fit_bar` for a progress of their steps.
"""
from __future__ import annotations

import contextlib
import contextvars

from ..errors import require_choice

__all__ = ["fit_progress", "fit_bar", "MODES"]

MODES = ("auto", "bar", "lines", "quiet")
_MODE: contextvars.ContextVar = contextvars.ContextVar("piezohybrid_fit_progress", default="quiet")


@contextlib.contextmanager
def fit_progress(mode: str = "auto"):
    """Within this block the fits report their progress in ``mode`` (one of :data:`MODES`)."""
    token = _MODE.set(require_choice("mode", mode, MODES))
    try:
        yield
    finally:
        _MODE.reset(token)


def fit_bar(total: int, what: str):
    """A :class:`~piezohybrid.report.progress.Progress` of ``total`` steps in the current mode."""
    from ..report.progress import Progress
    return Progress(total, what, _MODE.get())
