"""The one unit table of piezohybrid: every unit string a preset, a trace file or an option may use.

Each unit maps to ``(factor, si)``: a value in that unit times ``factor`` is the value in the
SI unit ``si`` (``"mV"`` -> ``(1e-3, "V")``, ``"um"`` -> ``(1e-6, "m")``; ``""`` for a
dimensionless quantity). The table is built from SI prefixes (p n u µ μ m k M G) on the base
units V A C m s F Hz N W Ohm, plus the dimensionless spellings ``""``, ``"1"``, ``"-"`` and
``"V/V"``, ``"cm"``, ``"N/m"``, ``"1/uF"`` (the DCA's gain unit in the presets) and the drift
rates ``"V/s"``, ``"mV/s"``, ``"uV/s"`` (an ADC's offset drift).

The factors are the decimal powers of ten as float64 literals (``1e-6``, not ``10**-6``), so
a preset value in ``uF`` converts exactly as a hand multiplication by ``1e-6`` does.
"""
from __future__ import annotations

import numpy as np

from piezohybrid.errors import PiezoTypeError, PiezoValueError

__all__ = ["UNITS", "describe", "dimension", "known_units", "lookup", "scale", "si_unit", "to_si"]

_PREFIXES = {"p": 1e-12, "n": 1e-9, "u": 1e-6, "\u00b5": 1e-6, "\u03bc": 1e-6,
             "m": 1e-3, "": 1.0, "k": 1e3, "M": 1e6, "G": 1e9}
_BASES = {"V": "V", "A": "A", "C": "C", "m": "m", "s": "s", "F": "F", "Hz": "Hz",
          "N": "N", "W": "W", "Ohm": "Ohm", "ohm": "Ohm", "\u03a9": "Ohm"}
_SPECIAL = {"": (1.0, ""), "1": (1.0, ""), "-": (1.0, ""), "V/V": (1.0, ""), "cm": (1e-2, "m"),
            "N/m": (1.0, "N/m"), "1/uF": (1e6, "1/F"), "V/s": (1.0, "V/s"), "mV/s": (1e-3, "V/s"),
            "uV/s": (1e-6, "V/s")}


def _build() -> dict[str, tuple[float, str]]:
    table = dict(_SPECIAL)
    for base, si in _BASES.items():
        for prefix, factor in _PREFIXES.items():
            table.setdefault(prefix + base, (factor, si))
    return table


#: unit string -> (factor to SI, SI unit); read-only by convention.
UNITS: dict[str, tuple[float, str]] = _build()


def describe() -> str:
    """A one-line summary of the known units, for error messages."""
    return ("prefixes p n u m k M G on V A C m s F Hz N W Ohm (e.g. mV, uA, nC, um, ms, kOhm, uF); "
            "'' or '1' or 'V/V' for dimensionless, cm, N/m, 1/uF, V/s, mV/s, uV/s")


def lookup(unit) -> tuple[float, str]:
    """``(factor, si)`` of ``unit`` (surrounding spaces ignored); an error naming the unit if unknown."""
    if not isinstance(unit, str):
        raise PiezoTypeError(f"unit: expected a str, got {unit!r}")
    key = unit.strip()
    if key not in UNITS:
        raise PiezoValueError(f"unit: expected a known unit ({describe()}), got {unit!r}")
    return UNITS[key]


def scale(unit: str) -> float:
    """Factor from ``unit`` to its SI unit (``scale("um") == 1e-6``)."""
    return lookup(unit)[0]


def si_unit(unit: str) -> str:
    """SI unit that ``unit`` converts to (``"um"`` -> ``"m"``, ``"V/V"`` -> ``""``)."""
    return lookup(unit)[1]


def dimension(unit: str) -> str:
    """Physical dimension of ``unit``: its SI unit, ``"1"`` for dimensionless."""
    return lookup(unit)[1] or "1"


def known_units() -> list[str]:
    """Every unit string of the table, sorted."""
    return sorted(UNITS)


def to_si(values, unit: str) -> np.ndarray:
    """Convert ``values`` given in ``unit`` to the SI unit (V, A, C, m, s, F, Hz, N, W, Ohm).

    Parameters
    ----------
    values : array_like
        Numbers in ``unit`` [unit].
    unit : str
        Unit of ``values``, e.g. ``"mV"``, ``"um"`` (or ``"µm"``), ``"nC"``, ``"ms"``;
        ``""`` means dimensionless (no change).

    Returns
    -------
    numpy.ndarray
        ``values`` in SI [the unit :func:`si_unit` returns].
    """
    return np.asarray(values, dtype=np.float64) * scale(unit)
