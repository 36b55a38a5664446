"""NARX regressors: lags, delay, last-extremum features and exogenous signals.

The NARX structure of the thesis (ch2 eq 2.9, ch4.2 eq 14) predicts the output
at sample k from lagged inputs and outputs::

    y[k] = f(u[k-d], u[k-d-1], ..., u[k-d-r_u],  y[k-1], ..., y[k-r_y],
             u_ex, y_ex,  v[k-d_v], ..., v[k-d_v-r_v])

Lag convention (ch2 eq 2.9): ``input_lags = r_u`` gives the ``r_u + 1`` terms
``u[k-d] ... u[k-d-r_u]``; ``output_lags = r_y`` gives the ``r_y`` terms
``y[k-1] ... y[k-r_y]``.  The thesis's ch4.2 eq 17 (u(t-1..3 ms), y(t-1..3 ms)
at Ts = 1 ms) is therefore ``NarxSpec(input_lags=2, output_lags=3, delay=1)``:
the thesis calls that "order 3" because it counts terms; this module counts
lags beyond the delay, as eq 2.9 does.

Last-extremum features (ch4.2 eqs 4-5, Preisach-inspired): ``u_ex`` is the value
of the input at its most recent confirmed turning point (local maximum or
minimum) and ``y_ex`` the output at that same instant.  A turning point is only
*confirmed* once the input has moved back from it by more than
``extremum_threshold`` (a hysteresis band in input units), so measurement noise
smaller than the threshold cannot create false extrema.  Before the first
turning point the first sample is taken as the last extremum.  With a delay d
the detector has seen the samples up to ``k - max(d, 1)`` when it supplies the
features for predicting ``y[k]`` (it needs the output at the turning point, and
``y[k]`` is what is being predicted, so with ``d = 0`` it lags one sample).

Names, not codes: features are described by the strings of
:meth:`NarxSpec.feature_names`, for example ``"u[k-1]"``, ``"y[k-2]"``,
``"u_ex"``, ``"y_ex"``, ``"vs[k-1]"``.

One code path for one-step and free-run use
-------------------------------------------
:func:`build_regressors` runs the same compiled online regressor
(:func:`regressor_push_input`, :func:`regressor_fill`,
:func:`regressor_push_output`) that a free-run simulation runs, feeding it the
measured outputs; so a model fed its own exact outputs reproduces the one-step
regressors bit for bit.

Flat layouts (numba)
--------------------
``ispec`` (int64), from :meth:`NarxSpec.to_arrays`; the kernels also take it as float64
(each entry is read through ``int()``), which is how the packed model of
:mod:`piezohybrid.ident.kernel` carries it inside one float array:

====  ==========================================================
 0    n_u = r_u + 1, number of input terms
 1    r_y, number of output terms
 2    d, input delay [samples]
 3    use_u_ext (0/1)
 4    use_y_ext (0/1)
 5    n_exog, number of extra exogenous signals
 6    n_features
 7    e = max(d, 1), lag of the extremum detector [samples]
 8    Lu, length of the input history buffer
 9    Ly, length of the output history buffer
10    off_ext, state offset of the extremum block
11    off_u, state offset of the input buffer
12    off_y, state offset of the output buffer
13    off_phi, state offset of a scratch regressor of n_features
14    state_size
15+4i  exog i: n_terms_i, delay_i, L_i (buffer length), off_i
====  ==========================================================

``fspec`` (float64): ``[extremum_threshold]`` in input units.

``state`` (float64, length ``ispec[14]``)::

    [0]                     number of complete samples pushed so far
    [off_ext : off_ext+10]  extremum detector (see EXT_* below)
    [off_u : off_u+Lu]      u[k], u[k-1], ... (newest first)
    [off_y : off_y+Ly]      y[k-1], y[k-2], ... (newest first, between
                            push_input and push_output of sample k)
    [off_i : off_i+L_i]     exog i, newest first
    [off_phi : +n_features] scratch regressor for step kernels

Extremum detector block (``EXT_SIZE = 10``), used by :func:`extremum_update`::

    [0] initialised (0/1)      [5] u_ex, last confirmed extremum of u
    [1] direction (-1, 0, +1)  [6] y_ex, output at that instant
    [2] candidate u            [7] index of that instant [samples]
    [3] candidate y            [8] number of confirmed turning points
    [4] candidate index        [9] number of samples processed

``Normaliser.to_array()``: ``[n, scale_0..scale_{n-1}, offset_0..offset_{n-1}]``
with ``x_normalised = x * scale + offset``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, NamedTuple

import numpy as np
from numba import njit

from piezohybrid.errors import (
    PiezoTypeError,
    PiezoValueError,
    require_choice,
    require_finite,
    require_int,
    require_signal,
)

__all__ = [
    "NarxSpec",
    "Normaliser",
    "ExtremumTrace",
    "build_regressors",
    "stack_exog",
    "online_state",
    "extremum_trace",
    "turning_points",
    "extremum_update",
    "regressor_state_init",
    "regressor_push_input",
    "regressor_push_output",
    "regressor_push",
    "regressor_fill",
    "normaliser_apply",
    "EXT_SIZE",
]

EXT_SIZE = 10
_HEADER = 15
_RESERVED = ("u", "y", "u_ex", "y_ex")
_SCHEMA = 1


# ---------------------------------------------------------------------------
# Specification
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class NarxSpec:
    """Definition of a NARX regressor (ch2 eq 2.9, ch4.2 eqs 14 and 17).

    Parameters
    ----------
    input_lags : int
        r_u >= 0 [samples]: the input terms are u[k-d], ..., u[k-d-r_u]
        (r_u + 1 terms, ch2 eq 2.9).
    output_lags : int
        r_y >= 0 [samples]: the output terms are y[k-1], ..., y[k-r_y].
    delay : int
        d >= 0, input delay t_d / Ts [samples].
    use_u_ext : bool
        Add u_ex, the input at its last confirmed turning point (ch4.2 eqs 4-5)
        [input units].
    use_y_ext : bool
        Add y_ex, the output at that instant [output units].
    exog : tuple
        Extra exogenous signals, each ``(name, n_lags)`` or
        ``(name, n_lags, delay)``: terms name[k-delay], ...,
        name[k-delay-n_lags] (n_lags + 1 terms, the input's convention); the
        delay defaults to ``delay``. Stored normalised to 3-tuples.
    extremum_threshold : float
        Hysteresis band of the extremum detector [input units, >= 0]: a
        turning point is accepted only once the input has moved back from it
        by more than this; 0 accepts every reversal.
    """

    input_lags: int = 2
    output_lags: int = 3
    delay: int = 1
    use_u_ext: bool = False
    use_y_ext: bool = False
    exog: tuple = ()
    extremum_threshold: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "input_lags", require_int("input_lags", self.input_lags, minimum=0))
        object.__setattr__(self, "output_lags", require_int("output_lags", self.output_lags, minimum=0))
        object.__setattr__(self, "delay", require_int("delay", self.delay, minimum=0))
        for name in ("use_u_ext", "use_y_ext"):
            v = getattr(self, name)
            if not isinstance(v, (bool, np.bool_)):
                raise PiezoTypeError(f"{name}: expected a bool, got {v!r}")
            object.__setattr__(self, name, bool(v))
        thr = require_finite("extremum_threshold", self.extremum_threshold)
        if thr < 0:
            raise PiezoValueError(f"extremum_threshold: expected a value >= 0 [input units], got {thr!r}")
        object.__setattr__(self, "extremum_threshold", thr)
        object.__setattr__(self, "exog", _normalise_exog(self.exog, self.delay))

    # -- derived quantities -------------------------------------------------
    @property
    def uses_extrema(self) -> bool:
        """True if u_ex or y_ex is a feature."""
        return self.use_u_ext or self.use_y_ext

    @property
    def exog_names(self) -> tuple[str, ...]:
        """Names of the extra exogenous signals, in feature order."""
        return tuple(e[0] for e in self.exog)

    @property
    def n_features(self) -> int:
        """Number of regressor columns."""
        return len(self.feature_names())

    @property
    def first_index(self) -> int:
        """First sample index k whose regressor only uses samples >= 0 [samples].

        This is also the number of history samples a free-run simulation needs
        as initial conditions.
        """
        need = [self.delay + self.input_lags, self.output_lags]
        need += [d + n for (_, n, d) in self.exog]
        if self.uses_extrema:
            need.append(max(self.delay, 1))
        return max(need)

    def feature_names(self) -> list[str]:
        """Column names of the regressor matrix, in order."""
        names = [_lag_name("u", self.delay + i) for i in range(self.input_lags + 1)]
        names += [_lag_name("y", i) for i in range(1, self.output_lags + 1)]
        if self.use_u_ext:
            names.append("u_ex")
        if self.use_y_ext:
            names.append("y_ex")
        for name, n, d in self.exog:
            names += [_lag_name(name, d + i) for i in range(n + 1)]
        return names

    # -- numba arrays --------------------------------------------------------
    def to_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(ispec, fspec)``: the int64 and float64 arrays the kernels take.

        The layouts are in the module docstring.
        """
        n_u = self.input_lags + 1
        r_y = self.output_lags
        d = self.delay
        e = max(d, 1)
        lu = max(d + n_u, e)
        ly = max(r_y, e, 1)
        n_ex = len(self.exog)
        ispec = np.zeros(_HEADER + 4 * n_ex, dtype=np.int64)
        off = 1
        off_ext = off
        off += EXT_SIZE
        off_u = off
        off += lu
        off_y = off
        off += ly
        for i, (_, n, dx) in enumerate(self.exog):
            li = dx + n + 1
            ispec[_HEADER + 4 * i: _HEADER + 4 * i + 4] = (n + 1, dx, li, off)
            off += li
        off_phi = off
        nf = self.n_features
        off += nf
        ispec[:_HEADER] = (n_u, r_y, d, int(self.use_u_ext), int(self.use_y_ext), n_ex, nf,
                           e, lu, ly, off_ext, off_u, off_y, off_phi, off)
        fspec = np.array([self.extremum_threshold], dtype=np.float64)
        return ispec, fspec

    # -- files ----------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-safe description (model files)."""
        return {
            "schema": _SCHEMA,
            "input_lags": self.input_lags,
            "output_lags": self.output_lags,
            "delay": self.delay,
            "use_u_ext": self.use_u_ext,
            "use_y_ext": self.use_y_ext,
            "exog": [[name, n, d] for (name, n, d) in self.exog],
            "extremum_threshold": self.extremum_threshold,
            "feature_names": self.feature_names(),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> "NarxSpec":
        """Inverse of :meth:`to_dict`; raises on a missing field or a wrong schema."""
        if not isinstance(data, Mapping):
            raise PiezoTypeError(f"NarxSpec: expected a mapping, got {type(data).__name__}")
        if data.get("schema", _SCHEMA) != _SCHEMA:
            raise PiezoValueError(f"NarxSpec.schema: expected {_SCHEMA}, got {data.get('schema')!r}")
        try:
            spec = cls(
                input_lags=data["input_lags"],
                output_lags=data["output_lags"],
                delay=data["delay"],
                use_u_ext=data["use_u_ext"],
                use_y_ext=data["use_y_ext"],
                exog=tuple(tuple(e) for e in data.get("exog", ())),
                extremum_threshold=data.get("extremum_threshold", 0.0),
            )
        except KeyError as exc:
            raise PiezoValueError(f"NarxSpec: missing field {exc.args[0]!r}") from None
        names = data.get("feature_names")
        if names is not None and list(names) != spec.feature_names():
            raise PiezoValueError(
                f"NarxSpec.feature_names: expected {spec.feature_names()}, got {list(names)}")
        return spec


def _lag_name(signal: str, lag: int) -> str:
    return f"{signal}[k]" if lag == 0 else f"{signal}[k-{lag}]"


def _normalise_exog(exog, delay: int) -> tuple:
    if exog is None:
        return ()
    if isinstance(exog, (str, bytes)) or not hasattr(exog, "__iter__"):
        raise PiezoTypeError(f"exog: expected a tuple of (name, n_lags[, delay]), got {exog!r}")
    out = []
    seen = set()
    for i, entry in enumerate(exog):
        if isinstance(entry, (str, bytes)) or not hasattr(entry, "__len__") or len(entry) not in (2, 3):
            raise PiezoTypeError(f"exog[{i}]: expected (name, n_lags) or (name, n_lags, delay), got {entry!r}")
        name = entry[0]
        if not isinstance(name, str) or not name.isidentifier():
            raise PiezoValueError(f"exog[{i}].name: expected an identifier such as 'vs', got {name!r}")
        if name in _RESERVED:
            raise PiezoValueError(f"exog[{i}].name: expected a name other than {_RESERVED}, got {name!r}")
        if name in seen:
            raise PiezoValueError(f"exog[{i}].name: expected unique names, got {name!r} twice")
        seen.add(name)
        n = require_int(f"exog[{i}].n_lags", entry[1], minimum=0)
        d = require_int(f"exog[{i}].delay", entry[2], minimum=0) if len(entry) == 3 else delay
        out.append((name, n, d))
    return tuple(out)


# ---------------------------------------------------------------------------
# Extremum detector kernel
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def extremum_update(ext, u_k, y_k, threshold):
    """Feed one sample to the last-extremum detector (ch4.2 eqs 4-5).

    Parameters
    ----------
    ext : float64[EXT_SIZE]
        Detector state (layout in the module docstring); zeros before the
        first sample.
    u_k : float
        Input sample [input units].
    y_k : float
        Output at the same instant [output units].
    threshold : float
        Hysteresis band [input units]: a running maximum (minimum) is confirmed
        as a turning point when the input falls below it (rises above it) by
        more than ``threshold``. Among equal extreme values the latest instant
        is kept.
    """
    j = ext[9]
    if ext[0] == 0.0:
        ext[0] = 1.0
        ext[1] = 0.0
        ext[2] = u_k
        ext[3] = y_k
        ext[4] = j
        ext[5] = u_k
        ext[6] = y_k
        ext[7] = j
        ext[9] = j + 1.0
        return
    direction = ext[1]
    cand = ext[2]
    if direction == 0.0:
        # no direction yet: the first sample stands as the last extremum
        if u_k > cand + threshold:
            ext[1] = 1.0
            ext[2] = u_k
            ext[3] = y_k
            ext[4] = j
        elif u_k < cand - threshold:
            ext[1] = -1.0
            ext[2] = u_k
            ext[3] = y_k
            ext[4] = j
    elif direction > 0.0:
        if u_k >= cand:
            ext[2] = u_k
            ext[3] = y_k
            ext[4] = j
        elif u_k < cand - threshold:
            ext[5] = cand
            ext[6] = ext[3]
            ext[7] = ext[4]
            ext[8] += 1.0
            ext[1] = -1.0
            ext[2] = u_k
            ext[3] = y_k
            ext[4] = j
    else:
        if u_k <= cand:
            ext[2] = u_k
            ext[3] = y_k
            ext[4] = j
        elif u_k > cand + threshold:
            ext[5] = cand
            ext[6] = ext[3]
            ext[7] = ext[4]
            ext[8] += 1.0
            ext[1] = 1.0
            ext[2] = u_k
            ext[3] = y_k
            ext[4] = j
    ext[9] = j + 1.0


@njit(cache=True)
def _extremum_trace_kernel(u, y, threshold, out_u, out_y, out_i, out_n):
    ext = np.zeros(EXT_SIZE)
    for k in range(u.shape[0]):
        extremum_update(ext, u[k], y[k], threshold)
        out_u[k] = ext[5]
        out_y[k] = ext[6]
        out_i[k] = ext[7]
        out_n[k] = ext[8]


class ExtremumTrace(NamedTuple):
    """Detector output after each sample j (arrays of the signal's length)."""

    u_ex: np.ndarray  #: last confirmed extremum of u [input units]
    y_ex: np.ndarray  #: y at that instant [output units]
    index: np.ndarray  #: sample index of that instant (int64)
    count: np.ndarray  #: number of confirmed turning points so far (int64)


def extremum_trace(u, y=None, threshold: float = 0.0) -> ExtremumTrace:
    """Run the last-extremum detector over a whole signal (ch4.2 eqs 4-5).

    Parameters
    ----------
    u : array_like
        Input signal [input units].
    y : array_like, optional
        Output signal [output units]; zeros if omitted.
    threshold : float
        Hysteresis band [input units, >= 0].

    Returns
    -------
    ExtremumTrace
        The detector state after each sample j (it has seen u[0..j]).
    """
    u = require_signal("u", u)
    y = np.zeros_like(u) if y is None else require_signal("y", y)
    _require_same_length("y", y, "u", u)
    thr = _require_threshold(threshold)
    n = u.size
    out_u, out_y = np.empty(n), np.empty(n)
    out_i, out_n = np.empty(n), np.empty(n)
    _extremum_trace_kernel(u, y, thr, out_u, out_y, out_i, out_n)
    return ExtremumTrace(out_u, out_y, out_i.astype(np.int64), out_n.astype(np.int64))


def turning_points(u, threshold: float = 0.0) -> np.ndarray:
    """Indices of the confirmed turning points of ``u`` [samples], in time order.

    Parameters
    ----------
    u : array_like
        Input signal [input units].
    threshold : float
        Hysteresis band [input units, >= 0].
    """
    tr = extremum_trace(u, None, threshold)
    changed = np.flatnonzero(np.diff(tr.count, prepend=0) > 0)
    return tr.index[changed]


def _require_threshold(threshold) -> float:
    thr = require_finite("threshold", threshold)
    if thr < 0:
        raise PiezoValueError(f"threshold: expected a value >= 0 [input units], got {thr!r}")
    return thr


# ---------------------------------------------------------------------------
# Online regressor kernels
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _shift_in(state, off, length, value):
    for i in range(length - 1, 0, -1):
        state[off + i] = state[off + i - 1]
    state[off] = value


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def regressor_push_input(state, ispec, fspec, u_k, exog_k):
    """Push the input u[k] [input units] and the exogenous samples exog_k[i] of sample k.

    Call it before :func:`regressor_fill` for sample k, then
    :func:`regressor_push_output` once y[k] is known or predicted.
    """
    _shift_in(state, int(ispec[11]), int(ispec[8]), u_k)
    for i in range(int(ispec[5])):
        b = _HEADER + 4 * i
        _shift_in(state, int(ispec[b + 3]), int(ispec[b + 2]), exog_k[i])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def regressor_push_output(state, ispec, fspec, y_k):
    """Push the output y[k] [output units] (measured or predicted); completes sample k.

    Feeds the extremum detector with the pair (u, y) of sample k + 1 - e,
    e = max(d, 1), so that it has seen the samples up to (k + 1) - e when the
    regressor of sample k + 1 is filled.
    """
    _shift_in(state, int(ispec[12]), int(ispec[9]), y_k)
    state[0] += 1.0
    if int(ispec[3]) != 0 or int(ispec[4]) != 0:
        e = int(ispec[7])
        if state[0] >= e:
            extremum_update(state[int(ispec[10]):int(ispec[10]) + EXT_SIZE],
                            state[int(ispec[11]) + e - 1], state[int(ispec[12]) + e - 1], fspec[0])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def regressor_push(state, ispec, fspec, u_k, y_k, exog_k):
    """Push one complete sample k (input, output, exogenous) [signal units]."""
    regressor_push_input(state, ispec, fspec, u_k, exog_k)
    regressor_push_output(state, ispec, fspec, y_k)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def regressor_fill(state, ispec, fspec, phi_out):
    """Write the regressor of the current sample k into ``phi_out[:n_features]``.

    Valid between :func:`regressor_push_input` (sample k) and
    :func:`regressor_push_output` (sample k), once at least ``first_index``
    complete samples have been pushed. Order as :meth:`NarxSpec.feature_names`.
    """
    j = 0
    off_u = int(ispec[11])
    d = int(ispec[2])
    for i in range(int(ispec[0])):
        phi_out[j] = state[off_u + d + i]
        j += 1
    off_y = int(ispec[12])
    for i in range(int(ispec[1])):
        phi_out[j] = state[off_y + i]
        j += 1
    off_ext = int(ispec[10])
    if int(ispec[3]) != 0:
        phi_out[j] = state[off_ext + 5]
        j += 1
    if int(ispec[4]) != 0:
        phi_out[j] = state[off_ext + 6]
        j += 1
    for i in range(int(ispec[5])):
        b = _HEADER + 4 * i
        off = int(ispec[b + 3])
        dx = int(ispec[b + 1])
        for m in range(int(ispec[b])):
            phi_out[j] = state[off + dx + m]
            j += 1


@njit(cache=True)
def regressor_state_init(ispec, fspec, u_hist, y_hist, exog_hist):
    """New online state after pushing the complete history samples 0..m-1.

    Parameters
    ----------
    ispec, fspec : arrays
        From :meth:`NarxSpec.to_arrays`.
    u_hist, y_hist : float64[m]
        Input and output history [signal units]; m >= first_index for a valid
        first regressor (the Python wrapper :func:`online_state` checks it).
    exog_hist : float64[m, n_exog]
        Exogenous history [signal units] (shape (m, 0) without exog).
    """
    state = np.zeros(int(ispec[14]))
    for k in range(u_hist.shape[0]):
        regressor_push(state, ispec, fspec, u_hist[k], y_hist[k], exog_hist[k])
    return state


@njit(cache=True)
def _build_kernel(ispec, fspec, u, y, exog, first, X):
    state = np.zeros(int(ispec[14]))
    for k in range(u.shape[0]):
        regressor_push_input(state, ispec, fspec, u[k], exog[k])
        if k >= first:
            regressor_fill(state, ispec, fspec, X[k - first])
        regressor_push_output(state, ispec, fspec, y[k])


# ---------------------------------------------------------------------------
# Python boundary
# ---------------------------------------------------------------------------
def _require_same_length(name, arr, ref_name, ref):
    if arr.shape[0] != ref.shape[0]:
        raise PiezoValueError(
            f"{name}: expected {ref.shape[0]} samples (the length of {ref_name}), got {arr.shape[0]}")


def stack_exog(spec: NarxSpec, exog: Mapping | None, n_samples: int) -> np.ndarray:
    """Exogenous signals as the C-contiguous (n_samples, n_exog) array the kernels take.

    Parameters
    ----------
    spec : NarxSpec
        Names the signals (``spec.exog_names``).
    exog : mapping name -> 1-D array, or None
        The signals [their own units]; must hold exactly the spec's names.
    n_samples : int
        Expected length of each signal [samples].
    """
    names = spec.exog_names
    if not names:
        if exog:
            raise PiezoValueError(f"exog: the spec has no exogenous signals, got {sorted(exog)}")
        return np.zeros((n_samples, 0))
    if exog is None or not isinstance(exog, Mapping):
        raise PiezoTypeError(f"exog: expected a mapping with the signals {list(names)}, got {exog!r}")
    missing = [n for n in names if n not in exog]
    extra = [n for n in exog if n not in names]
    if missing or extra:
        raise PiezoValueError(f"exog: expected the signals {list(names)}, got {sorted(exog)}")
    out = np.empty((n_samples, len(names)))
    for i, name in enumerate(names):
        sig = require_signal(f"exog[{name!r}]", exog[name])
        if sig.size != n_samples:
            raise PiezoValueError(
                f"exog[{name!r}]: expected {n_samples} samples (the length of u), got {sig.size}")
        out[:, i] = sig
    return out


def _check_orders(spec: NarxSpec, n: int, what: str = "u") -> None:
    need = spec.first_index + 1
    if n < need:
        raise PiezoValueError(
            f"{what}: expected at least {need} samples for input_lags={spec.input_lags}, "
            f"output_lags={spec.output_lags}, delay={spec.delay}"
            f"{', extrema' if spec.uses_extrema else ''}"
            f"{', exog ' + str(list(spec.exog)) if spec.exog else ''}, got {n}")


def build_regressors(spec: NarxSpec, u, y, exog: Mapping | None = None):
    """One-step (series-parallel) regressor matrix from measured signals.

    Parameters
    ----------
    spec : NarxSpec
        Regressor definition.
    u : array_like
        Input signal, n samples [input units].
    y : array_like
        Measured output, n samples [output units].
    exog : mapping name -> array_like, optional
        Extra exogenous signals named in ``spec.exog`` [their units].

    Returns
    -------
    X : ndarray (n - first_index, n_features)
        Row i is the regressor of sample ``first_index + i``, columns as
        ``spec.feature_names()``.
    target : ndarray (n - first_index,)
        ``y[first_index:]`` [output units].
    first_index : int
        Sample index of the first row [samples].
    """
    if not isinstance(spec, NarxSpec):
        raise PiezoTypeError(f"spec: expected a NarxSpec, got {type(spec).__name__}")
    u = require_signal("u", u)
    y = require_signal("y", y)
    _require_same_length("y", y, "u", u)
    ex = stack_exog(spec, exog, u.size)
    _check_orders(spec, u.size)
    ispec, fspec = spec.to_arrays()
    first = spec.first_index
    X = np.empty((u.size - first, spec.n_features))
    _build_kernel(ispec, fspec, u, y, ex, first, X)
    return X, y[first:].copy(), first


def online_state(spec: NarxSpec, u_hist, y_hist, exog_hist: Mapping | None = None) -> np.ndarray:
    """Validated :func:`regressor_state_init`: the state after a measured history.

    Parameters
    ----------
    spec : NarxSpec
        Regressor definition.
    u_hist, y_hist : array_like
        At least ``spec.first_index`` samples of input and output [signal units].
    exog_hist : mapping name -> array_like, optional
        Exogenous history [their units].

    Returns
    -------
    ndarray
        Flat state ready for ``regressor_push_input`` of sample m = len(u_hist).
    """
    u = np.asarray(u_hist, dtype=np.float64)
    if u.ndim != 1:
        raise PiezoTypeError(f"u_hist: expected a 1-D array, got shape {u.shape}")
    need = spec.first_index
    if u.size < need:
        raise PiezoValueError(
            f"u_hist: expected at least {need} history samples (first_index of the spec), got {u.size}")
    if u.size:
        u = require_signal("u_hist", u)
    y = np.asarray(y_hist, dtype=np.float64)
    if y.ndim != 1:
        raise PiezoTypeError(f"y_hist: expected a 1-D array, got shape {y.shape}")
    if y.size:
        y = require_signal("y_hist", y)
    _require_same_length("y_hist", y, "u_hist", u)
    ex = stack_exog(spec, exog_hist, u.size) if u.size else np.zeros((0, len(spec.exog)))
    ispec, fspec = spec.to_arrays()
    return regressor_state_init(ispec, fspec, u, y, ex)


# ---------------------------------------------------------------------------
# Normaliser
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def normaliser_apply(params, x):
    """In place ``x[i] = x[i] * scale[i] + offset[i]`` for the flat Normaliser ``params``."""
    n = int(params[0])
    for i in range(n):
        x[i] = x[i] * params[1 + i] + params[1 + n + i]


@dataclass(eq=False)
class Normaliser:
    """Per-feature affine scaling kept with a model: ``x_n = x * scale + offset``.

    Parameters
    ----------
    method : str
        ``"minmax"`` maps each feature's training range onto [-1, 1];
        ``"zscore"`` gives zero mean and unit standard deviation. A constant
        feature gets scale 1 and is shifted to 0.

    Learned attributes are ``scale_`` and ``offset_`` [1/feature unit and
    dimensionless]; a 1-D input is treated as one feature.
    """

    method: str = "minmax"
    scale_: np.ndarray | None = field(default=None, repr=False)
    offset_: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        require_choice("method", self.method, ("minmax", "zscore"))

    def fit(self, X) -> "Normaliser":
        """Learn the scaling from the training data X (n_samples[, n_features])."""
        A = _as_matrix("X", X)
        if A.shape[0] < 1:
            raise PiezoValueError("X: expected at least 1 sample, got 0")
        if self.method == "minmax":
            lo, hi = A.min(axis=0), A.max(axis=0)
            span = hi - lo
            ok = span > 0
            scale = np.where(ok, 2.0 / np.where(ok, span, 1.0), 1.0)
            offset = np.where(ok, -1.0 - lo * scale, -lo)
        else:
            mean, std = A.mean(axis=0), A.std(axis=0)
            ok = std > 0
            scale = np.where(ok, 1.0 / np.where(ok, std, 1.0), 1.0)
            offset = -mean * scale
        self.scale_, self.offset_ = scale, offset
        return self

    def _check(self, X, name):
        if self.scale_ is None:
            raise PiezoValueError("Normaliser: not fitted; call fit(X) first")
        A = _as_matrix(name, X)
        if A.shape[1] != self.scale_.size:
            raise PiezoValueError(f"{name}: expected {self.scale_.size} features, got {A.shape[1]}")
        return A

    def transform(self, X) -> np.ndarray:
        """Normalised copy of X (same shape)."""
        X0 = np.asarray(X, dtype=np.float64)
        return (self._check(X, "X") * self.scale_ + self.offset_).reshape(X0.shape)

    def inverse_transform(self, Xn) -> np.ndarray:
        """Physical values from normalised ones (same shape)."""
        X0 = np.asarray(Xn, dtype=np.float64)
        return ((self._check(Xn, "Xn") - self.offset_) / self.scale_).reshape(X0.shape)

    def to_array(self) -> np.ndarray:
        """Flat parameters for :func:`normaliser_apply`: [n, scale..., offset...]."""
        if self.scale_ is None:
            raise PiezoValueError("Normaliser: not fitted; call fit(X) first")
        return np.concatenate(([float(self.scale_.size)], self.scale_, self.offset_))

    def to_dict(self) -> dict:
        """JSON-safe description (arrays as lists)."""
        if self.scale_ is None:
            raise PiezoValueError("Normaliser: not fitted; call fit(X) first")
        return {"method": self.method, "scale": self.scale_.tolist(), "offset": self.offset_.tolist()}

    @classmethod
    def from_dict(cls, data: Mapping) -> "Normaliser":
        """Inverse of :meth:`to_dict`."""
        try:
            scale = np.asarray(data["scale"], dtype=np.float64)
            offset = np.asarray(data["offset"], dtype=np.float64)
            method = data["method"]
        except KeyError as exc:
            raise PiezoValueError(f"Normaliser: missing field {exc.args[0]!r}") from None
        if scale.ndim != 1 or scale.shape != offset.shape:
            raise PiezoValueError(
                f"Normaliser: expected scale and offset of one equal length, got {scale.shape} and {offset.shape}")
        if not (np.all(np.isfinite(scale)) and np.all(np.isfinite(offset)) and np.all(scale != 0)):
            raise PiezoValueError("Normaliser: expected finite offsets and finite non-zero scales")
        return cls(method=method, scale_=scale, offset_=offset)


def _as_matrix(name, X) -> np.ndarray:
    A = np.asarray(X, dtype=np.float64)
    if A.ndim == 1:
        A = A[:, None]
    if A.ndim != 2:
        raise PiezoTypeError(f"{name}: expected a 1-D or 2-D array, got shape {A.shape}")
    bad = ~np.isfinite(A)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise PiezoValueError(f"{name}: expected finite values, got {A[i, j]!r} at row {i}, column {j}")
    return A
