"""Parameter descriptions written once and filled into numpydoc docstrings.

Parameters that many functions share (``duration`` and ``dt`` of every signal
generator, ``c_load`` and ``ts`` of every DCA closed form) are described once in
:data:`PARAMS`; a docstring names them on one line as ``{duration, dt}`` (a
joint entry such as ``u, y`` by its whole name, ``{u, y}``) and
:func:`shared_params` writes the full entries in their place, so ``help()``
shows the same text as if each were written out. A function whose parameter
means something more specific writes its own entry instead.
"""
from __future__ import annotations

from typing import Callable, Mapping

#: The shared entries, written as a numpydoc Parameters section, grouped by the module that uses them.
_ENTRIES = """
duration : float
    Signal duration [s].
dt : float
    Sampling interval [s].
freq : float
    Frequency [Hz]; > 0 and below 0.5/dt.
offset : float
    Centre value [signal unit].

c_load : float
    Piezo capacitance C_L [F].
r_total : float
    Total sensing resistance R_T [Ohm].
ts : float
    Sampling interval [s].
k : float
    Loop gain [V/C].

rs : float
    Sensing resistor [Ohm].
rp : float
    Protection resistor [Ohm].
r_adc : float
    ADC input resistance [Ohm]; ``math.inf`` for an ideal ADC.
displacement_amplitude : float
    Displacement amplitude D [m].
charge_per_metre : float
    Charge per metre of displacement Q' [C/m].

c_piezo : float
    Piezo capacitance C_p [F].
c_sense : float
    Sensing capacitor C_s [F].
v_piezo_amplitude : float
    Amplitude of the voltage across the piezo [V].

reference : array_like
    Reference signal [unit].
actual : array_like
    Compared signal, same length and unit [unit].

X : array_like (N, n)
    Inputs [input units].
y : array_like (N,)
    Targets [output units].
model : NarxModel
    Fitted model.
u, y : array_like (n,)
    Measured input [input units] and output [output units].
exog : mapping, optional
    The model's exogenous signals [their units].
"""
# signals.py: duration, dt, freq, offset; analysis/dca.py (ch3 eq 10): c_load, r_total, ts, k;
# analysis/sensing.py (ch3 section 3.6, ch5 Table 1): rs .. charge_per_metre; analysis/baselines.py and
# analysis/drops.py (ch2 section 2.3.3): c_piezo, c_sense, v_piezo_amplitude; metrics.py: dt, reference, actual;
# ident/ (fits on data X, y; validation of a NarxModel on measured u, y): X .. exog.


def parse_entries(text: str) -> dict[str, tuple[str, ...]]:
    """Read numpydoc entries (``name : type`` lines, each followed by indented description lines).

    Returns
    -------
    dict
        Parameter name -> ``(type, description line, ...)``.
    """
    table: dict[str, tuple[str, ...]] = {}
    name = None
    for line in text.split("\n"):
        if not line.strip():
            continue
        if line.startswith(" "):
            table[name] += (line.strip(),)
        else:
            name, kind = line.split(" : ", 1)  # a joint entry "u, y : ..." is one name
            table[name] = (kind,)
    return table


#: Parameter name -> (type, description line, ...), the shared vocabulary of the docstrings.
PARAMS: dict[str, tuple[str, ...]] = parse_entries(_ENTRIES)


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
                inner = stripped[1:-1]
                for name in [inner] if inner in table else inner.split(", "):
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
