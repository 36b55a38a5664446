"""Exceptions and input validation shared by every module.

Every error names the field, the expected value and the received value, so a
user who passes a bad argument sees at once what to change.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np


class PiezoValueError(ValueError):
    """A value is outside its valid domain (negative resistance, NaN, ...)."""


class PiezoTypeError(TypeError):
    """A value has the wrong type or shape."""


class LimitError(RuntimeError):
    """A drive cannot continue because a physical limit was reached (rails, ADC)."""


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    return repr(value)


def require_finite(name: str, value: Any) -> float:
    """Return ``value`` as float; raise if it is not a finite real number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PiezoTypeError(f"{name}: expected a real number, got {_describe(value)}") from None
    if not math.isfinite(v):
        raise PiezoValueError(f"{name}: expected a finite number, got {v!r}")
    return v


def require_limits(lo_name: str, lo: Any, hi_name: str, hi: Any, unit: str = "") -> tuple[float, float]:
    """Return ``(lo, hi)`` as floats; raise unless both are finite and ``lo < hi`` (an output range, ...)."""
    lo, hi = require_finite(lo_name, lo), require_finite(hi_name, hi)
    if lo >= hi:
        u = f" {unit}" if unit else ""
        raise PiezoValueError(f"{lo_name}: expected a value below {hi_name}={hi}{u}, got {lo}")
    return lo, hi


def require_positive(name: str, value: Any, *, allow_zero: bool = False, allow_inf: bool = False) -> float:
    """Return ``value`` as float; raise unless it is finite (or +inf if allowed) and > 0 (or >= 0)."""
    if allow_inf:
        try:
            if float(value) == math.inf:
                return math.inf
        except (TypeError, ValueError):
            pass
    v = require_finite(name, value)
    if allow_zero and v < 0:
        raise PiezoValueError(f"{name}: expected a value >= 0, got {v!r}")
    if not allow_zero and v <= 0:
        raise PiezoValueError(f"{name}: expected a value > 0, got {v!r}")
    return v


def require_in_range(name: str, value: Any, lo: float, hi: float) -> float:
    """Return ``value`` as float; raise unless lo <= value <= hi."""
    v = require_finite(name, value)
    if not (lo <= v <= hi):
        raise PiezoValueError(f"{name}: expected a value in [{lo}, {hi}], got {v!r}")
    return v


def require_int(name: str, value: Any, *, minimum: int | None = None) -> int:
    """Return ``value`` as int; raise unless it is an integer (>= minimum)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise PiezoTypeError(f"{name}: expected an integer, got {_describe(value)}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise PiezoValueError(f"{name}: expected an integer >= {minimum}, got {v}")
    return v


def require_array(name: str, value: Any, ndim: int, *, shape_hint: str = "") -> np.ndarray:
    """Return ``value`` as a float64 array of ``ndim`` dimensions; raise naming ``name`` otherwise.

    ``shape_hint`` (e.g. ``" (n_samples, n_features)"``) is added to the expected
    shape in the error. Finiteness is checked by :func:`require_all_finite`.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise PiezoTypeError(f"{name}: expected a {ndim}-D array of numbers, got {_describe(value)}") from None
    if arr.ndim != ndim:
        raise PiezoTypeError(f"{name}: expected a {ndim}-D array{shape_hint}, got shape {arr.shape}")
    return arr


def require_all_finite(name: str, arr: np.ndarray, what: str = "values") -> np.ndarray:
    """Return ``arr`` unless it holds NaN or inf; the error names the first bad index (row, column in 2-D)."""
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f"row {idx[0]}, column {idx[1]}" if arr.ndim == 2 else f"index {', '.join(map(str, idx))}"
        raise PiezoValueError(f"{name}: expected finite {what}, got {float(arr[idx])!r} at {where}")
    return arr


def require_signal(name: str, value: Any, *, min_length: int = 1) -> np.ndarray:
    """Return ``value`` as a 1-D float64 array of finite samples.

    Raises with the field name if it is not 1-D, is shorter than
    ``min_length`` or contains NaN or inf (the first bad index is named).
    """
    arr = require_array(name, value, 1)
    if arr.size < min_length:
        raise PiezoValueError(f"{name}: expected at least {min_length} samples, got {arr.size}")
    return np.ascontiguousarray(require_all_finite(name, arr, "samples"))


def require_choice(name: str, value: Any, choices) -> str:
    """Return ``value`` unless it is not one of ``choices``."""
    if value not in choices:
        listed = sorted(choices, key=repr)
        raise PiezoValueError(f"{name}: expected one of {listed}, got {value!r}")
    return value


def require_model_dict(d: Any, model: str, version: int) -> Mapping:
    """Return ``d`` unless it is not the ``to_dict()`` output of ``model`` at format ``version``
    (a mapping with ``d['model'] == model`` and ``d['format_version'] == version``)."""
    if not isinstance(d, Mapping):
        raise PiezoTypeError(f"d: expected a dict from {model}.to_dict(), got {type(d).__name__}")
    if d.get("model") != model:
        raise PiezoValueError(f"d['model']: expected {model!r}, got {d.get('model')!r}")
    if d.get("format_version") != version:
        raise PiezoValueError(f"d['format_version']: expected {version}, got {d.get('format_version')!r}")
    return d
