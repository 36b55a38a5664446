"""Parameter descriptions written once and filled into numpydoc docstrings.

Parameters that many functions share (``duration`` and ``dt`` of every signal
generator, ``c_load`` and ``ts`` of every DCA closed form) are described once in
:data:`PARAMS`; a docstring names them on one line as ``{duration, dt}`` and
:func:`shared_params` writes the full entries in their place, so ``help()``
shows the same text as if each were written out. A function whose parameter
means something more specific writes its own entry instead.
"""
from __future__ import annotations

from typing import Callable, Mapping

#: Parameter name -> (type, description line, ...), the shared vocabulary of the docstrings.
PARAMS: dict[str, tuple[str, ...]] = {
    # signal generators (signals.py)
    "duration": ("float", "Signal duration [s]."),
    "dt": ("float", "Sampling interval [s]."),  # also metrics.py
    "freq": ("float", "Frequency [Hz]; > 0 and below 0.5/dt."),
    "offset": ("float", "Centre value [signal unit]."),
    # DCA loop closed forms (analysis/dca.py, ch3 eq 10)
    "c_load": ("float", "Piezo capacitance C_L [F]."),
    "r_total": ("float", "Total sensing resistance R_T [Ohm]."),
    "ts": ("float", "Sampling interval [s]."),
    "k": ("float", "Loop gain [V/C]."),
    # error metrics (metrics.py)
    "reference": ("array_like", "Reference signal [unit]."),
    "actual": ("array_like", "Compared signal, same length and unit [unit]."),
}


def expand_params(table: Mapping[str, tuple[str, ...]]) -> Callable:
    """Return a decorator that expands ``{name, ...}`` lines of a docstring from ``table``.

    Parameters
    ----------
    table : mapping
        Parameter name -> ``(type, description line, ...)``; each description
        line is indented under the ``name : type`` line as numpydoc wants.
    """

    def fill(func):
        if func.__doc__ is None:  # python -OO strips docstrings
            return func
        lines = []
        for line in func.__doc__.split("\n"):
            stripped = line.strip()
            if stripped.startswith("{") and stripped.endswith("}"):
                indent = line[: len(line) - len(line.lstrip())]
                for name in stripped[1:-1].split(", "):
                    kind, *desc = table[name]
                    lines.append(f"{indent}{name} : {kind}")
                    lines += [f"{indent}    {d}" for d in desc]
            else:
                lines.append(line)
        func.__doc__ = "\n".join(lines)
        return func

    return fill


#: The decorator for the project's docstrings: expands ``{name, ...}`` lines from :data:`PARAMS`.
shared_params = expand_params(PARAMS)
