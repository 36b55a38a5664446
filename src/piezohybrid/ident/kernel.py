"""The compiled NARX step: one float array per model, one function per sample, every map.

A fitted :class:`~piezohybrid.ident.narx.NarxModel` becomes two flat float64
arrays with :func:`pack`:

* ``params``: everything the prediction needs (the spec's lags, delay and
  extremum settings, the normalisers, an optional regressor box, the map's code
  and weights, the model's dt), read only;
* ``state``: the online regressor state (lag buffers, extremum tracker and a
  scratch regressor), updated in place by every step.

:func:`step` (``step(params, state, u) -> y_hat``) is the free run of ch4.2
eq 16 one sample at a time: it pushes the input u[k], forms the regressor
(extrema included), evaluates the map by its integer code (ARX, semi-linear
ANN, Sugeno: one compiled signature serves every map), pushes y_hat[k] into the
output lags and returns it. It allocates nothing and runs without reference
counting, so a drive's compiled step can call it with the model's arrays
stored inside its own flat arrays: ``step(params[o:], state[s:], u)`` (every
offset below is relative to the start of the packed block).

The step in two halves, with the regressor hook between
--------------------------------------------------------
:func:`narx_regressor` (push the input, fill the regressor) and
:func:`narx_output` (box clip, normalise, evaluate the map, push the output)
are the two halves of every NARX step in the package: :func:`step`, the
whole-signal predictions of :func:`narx_run` (free run, one-step, n-step),
the hybrid velocity method (:mod:`piezohybrid.ident.hybrid`, which rebuilds
the output lags between the halves, ch4.3 eq 21) and the sensitivity pass of
output-error refinement (:mod:`piezohybrid.ident.refine`, which evaluates the
map's gradient instead of the map).

``params`` layout (float64)
---------------------------
==================  ===========================================================
 index              content
==================  ===========================================================
 ``PAR_SIZE``       total length of ``params``
 ``PAR_STATE_SIZE`` length of ``state``
 ``PAR_DT``         sampling interval the model was fitted at [s] (NaN if none)
 ``PAR_FIRST``      first_index: history samples the free run needs [samples]
 ``PAR_SPEC``       offset of ``ispec`` as floats (regressors module layout)
 ``PAR_FSPEC``      offset of ``fspec`` = [extremum_threshold] [input units]
 ``PAR_XNORM``      offset of the regressor normaliser ``[n, scale..., offset...]``
 ``PAR_YNORM``      offset of the output normaliser ``[1, scale, offset]``
 ``PAR_BOX``        offset of the box ``[n_box, lo..., hi...]`` [feature units];
                    n_box = 0: no clipping, else n_box = n_features
 ``PAR_MAP``        offset of the map: element 0 is the code (``MAP_ARX`` 1.0,
                    ``MAP_SEMILINEAR`` 2.0, ``MAP_SUGENO`` 3.0), then the map's
                    own flat layout (arx, semilinear and sugeno modules)
 ``PAR_N_EXOG``     number of extra exogenous signals (0 for :func:`step`)
==================  ===========================================================

Blocks follow the ``PAR_HEADER`` header in the order spec, fspec, xnorm,
ynorm, box, map.

``state`` layout (float64, length ``params[PAR_STATE_SIZE]``): the online
regressor state of :mod:`piezohybrid.ident.regressors`: ``state[STATE_COUNT]``
counts the complete samples pushed, then the extremum tracker, the input,
output and exogenous lag buffers (newest first) and a scratch regressor, at the
offsets ``ispec`` holds.

Checking a model against a drive
--------------------------------
:func:`header` gives the model's dt and its input and output names and units
(a :class:`ModelHeader`); :func:`require_compatible` raises a one-line error
when a drive's sampling interval or signals differ, so whoever builds a drive
refuses a model fitted at another dt.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_positive
from piezohybrid.ident.arx import ARX_KIND, arx_eval, arx_gradient
from piezohybrid.ident.regressors import (
    normaliser_apply,
    online_state,
    regressor_fill,
    regressor_push,
    regressor_push_input,
    regressor_push_output,
)
from piezohybrid.ident.semilinear import SEMILINEAR_KIND, semilinear_eval, semilinear_gradient
from piezohybrid.ident.sugeno import sugeno_eval, sugeno_gradient

__all__ = [
    "PAR_SIZE", "PAR_STATE_SIZE", "PAR_DT", "PAR_FIRST", "PAR_SPEC", "PAR_FSPEC", "PAR_XNORM", "PAR_YNORM",
    "PAR_BOX", "PAR_MAP", "PAR_N_EXOG", "PAR_HEADER", "STATE_COUNT", "MAP_ARX", "MAP_SEMILINEAR", "MAP_SUGENO",
    "ModelHeader", "pack", "header", "require_compatible", "map_eval", "map_gradient", "box_clip",
    "narx_regressor", "narx_output", "step", "step_exog", "measured_push", "measured_history", "narx_run",
]

PAR_SIZE = 0
PAR_STATE_SIZE = 1
PAR_DT = 2
PAR_FIRST = 3
PAR_SPEC = 4
PAR_FSPEC = 5
PAR_XNORM = 6
PAR_YNORM = 7
PAR_BOX = 8
PAR_MAP = 9
PAR_N_EXOG = 10
#: Length of the header of ``params``.
PAR_HEADER = 11
#: ``state[STATE_COUNT]``: complete samples pushed so far.
STATE_COUNT = 0

MAP_ARX = ARX_KIND
MAP_SEMILINEAR = SEMILINEAR_KIND
MAP_SUGENO = 3.0


# ---------------------------------------------------------------------------
# Kernels
# ---------------------------------------------------------------------------
@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def map_eval(m, phi):
    """Output of the static map ``m`` (code in ``m[0]``) at the normalised regressor ``phi``.

    Parameters
    ----------
    m : float64[:]
        Flat map: code, then the map's layout (module docstring).
    phi : float64[:]
        Normalised regressor [model input units].

    Returns
    -------
    float
        Normalised output [model output units]; NaN for an unknown code.
    """
    code = m[0]
    if code == MAP_ARX:
        return arx_eval(m, phi)
    if code == MAP_SEMILINEAR:
        return semilinear_eval(m, phi)
    if code == MAP_SUGENO:
        return sugeno_eval(m[1:], phi)
    return np.nan


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def map_gradient(m, phi, dfdphi, dfdq):
    """Value of the map ``m`` at ``phi``, d f / d phi into ``dfdphi``, d f / d theta into ``dfdq``.

    theta are the map's refinable parameters (``estimator.refinable_indices()``):
    ARX intercept and weights, the semi-linear ANN's network weights, the Sugeno
    consequents. NaN for an unknown code.
    """
    code = m[0]
    if code == MAP_ARX:
        return arx_gradient(m, phi, dfdphi, dfdq)
    if code == MAP_SEMILINEAR:
        return semilinear_gradient(m, phi, dfdphi, dfdq)
    if code == MAP_SUGENO:
        return sugeno_gradient(m[1:], phi, dfdphi, dfdq)
    return np.nan


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def box_clip(box, phi, inside):
    """Clip ``phi`` to the box ``[n_box, lo..., hi...]`` (no-op for n_box != len(phi)).

    ``inside[j]`` (if ``inside`` has the regressor's length) is set to 1.0 where
    phi_j was inside the box and 0.0 where it was clipped.
    """
    nf = phi.shape[0]
    mark = inside.shape[0] == nf
    if int(box[0]) != nf:
        if mark:
            for j in range(nf):
                inside[j] = 1.0
        return
    for j in range(nf):
        v = 1.0
        if phi[j] < box[1 + j]:
            phi[j] = box[1 + j]
            v = 0.0
        elif phi[j] > box[1 + nf + j]:
            phi[j] = box[1 + nf + j]
            v = 0.0
        if mark:
            inside[j] = v


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def narx_regressor(params, state, u_k, exog_k):
    """First half of a NARX step: push u[k] [input units] and exog_k, fill the regressor of sample k.

    Returns the regressor (physical units, a view into the state's scratch), which a
    hook may change before :func:`narx_output`.
    """
    sp = params[int(params[PAR_SPEC]):]
    fs = params[int(params[PAR_FSPEC]):]
    regressor_push_input(state, sp, fs, u_k, exog_k)
    off = int(sp[13])
    phi = state[off:off + int(sp[6])]
    regressor_fill(state, sp, fs, phi)
    return phi


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def narx_output(params, state, phi):
    """Second half: clip ``phi`` to the box, normalise, evaluate the map, push y[k]; returns y[k] [output units]."""
    box_clip(params[int(params[PAR_BOX]):], phi, phi[0:0])
    normaliser_apply(params[int(params[PAR_XNORM]):], phi)
    yn = params[int(params[PAR_YNORM]):]
    y = (map_eval(params[int(params[PAR_MAP]):], phi) - yn[2]) / yn[1]
    regressor_push_output(state, params[int(params[PAR_SPEC]):], params[int(params[PAR_FSPEC]):], y)
    return y


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def step_exog(params, state, u, exog_k):
    """One free-run sample with the exogenous samples ``exog_k`` of sample k [their units]."""
    phi = narx_regressor(params, state, u, exog_k)
    return narx_output(params, state, phi)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def step(params, state, u):
    """One free-run sample of a packed model: push u [input units], predict, feed the prediction back.

    Parameters
    ----------
    params : float64[:]
        Packed model (:func:`pack`; module docstring), read only.
    state : float64[:]
        Packed regressor state, updated in place.
    u : float
        Input of this sample [the model's input units].

    Returns
    -------
    float
        y_hat of this sample [the model's output units]. No allocation; for a model
        without exogenous signals (:func:`pack` refuses the others).
    """
    return step_exog(params, state, u, params[0:0])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def measured_push(params, state, u_k, y_k, exog_k):
    """Push one measured sample k (input, output, exogenous) [signal units] into a packed model's state."""
    regressor_push(state, params[int(params[PAR_SPEC]):], params[int(params[PAR_FSPEC]):], u_k, y_k, exog_k)


@njit(cache=True)
def measured_history(params, u, y, exog, first):
    """A new state of the packed model holding the measured samples 0 .. first - 1 (a run's initial conditions)."""
    state = np.zeros(int(params[PAR_STATE_SIZE]))
    for k in range(first):
        measured_push(params, state, u[k], y[k], exog[k])
    return state


@njit(cache=True)
def narx_run(params, u, y, exog, first, horizon, out):
    """Predict a whole signal: free run (horizon 0), one-step (1) or reset every h samples (h).

    Parameters
    ----------
    params : float64[:]
        Packed model.
    u : float64[n]
        Input [input units].
    y : float64[n]
        Measured output [output units]; only ``y[:first]`` is read when
        ``horizon`` is 0.
    exog : float64[n, n_exog]
        Exogenous signals [their units].
    first : int
        Initial-condition samples (first_index); ``out`` copies ``y`` there.
    horizon : int
        0 free run; h >= 1: the simulated state is reset to the measured
        history at samples first, first + h, first + 2h, ...
    out : float64[n]
        Prediction [output units], written in place.
    """
    true_state = measured_history(params, u, y, exog, first)
    out[:first] = y[:first]
    sim = true_state.copy()
    for k in range(first, u.shape[0]):
        if horizon > 0 and (k - first) % horizon == 0:
            sim[:] = true_state
        out[k] = step_exog(params, sim, u[k], exog[k])
        if horizon > 0:
            measured_push(params, true_state, u[k], y[k], exog[k])


# ---------------------------------------------------------------------------
# Python boundary
# ---------------------------------------------------------------------------
class ModelHeader(NamedTuple):
    """What a drive checks before running a model: its sampling interval and its signals."""

    dt: float | None  #: sampling interval the model was fitted at [s]
    input_name: str | None  #: name of the model's input signal (e.g. "v_piezo")
    input_unit: str | None  #: unit of the input (e.g. "V")
    output_name: str | None  #: name of the model's output signal
    output_unit: str | None  #: unit of the output (e.g. "C")
    first_index: int  #: history samples the free run needs [samples]
    map_code: float  #: MAP_ARX, MAP_SEMILINEAR or MAP_SUGENO


def _require_model(model):
    if not (hasattr(model, "spec") and hasattr(model, "estimator") and hasattr(model, "is_fitted")):
        raise PiezoTypeError(f"model: expected a fitted NarxModel, got {type(model).__name__}")
    if not model.is_fitted:
        raise PiezoValueError("model: expected a fitted NarxModel (call fit first), got an unfitted one")
    return model


def header(model) -> ModelHeader:
    """The model's :class:`ModelHeader` (names and units from ``model.signals``)."""
    model = _require_model(model)
    sig = model.signals
    return ModelHeader(model.dt, sig.get("input_name"), sig.get("input_unit"), sig.get("output_name"),
                       sig.get("output_unit"), int(model.spec.first_index), float(model.estimator_.to_flat()[0]))


def require_compatible(head: ModelHeader, dt: float, input_unit: str | None = None,
                       output_unit: str | None = None, what: str = "model") -> None:
    """Refuse a model whose sampling interval or units differ from a drive's.

    Parameters
    ----------
    head : ModelHeader
        From :func:`header`.
    dt : float
        The drive's sampling interval [s]; it must equal the model's within
        1e-9 relative (a model without dt is refused too).
    input_unit, output_unit : str, optional
        Units the drive feeds and expects; checked where both the drive and the
        model name one.
    what : str
        Name of the field in the error (e.g. ``"drive.model"``).
    """
    if not isinstance(head, ModelHeader):
        raise PiezoTypeError(f"{what}: expected a ModelHeader (kernel.header(model)), got {type(head).__name__}")
    dt = require_positive("dt", dt)
    if head.dt is None:
        raise PiezoValueError(f"{what}.dt: expected a model fitted at {dt!r} s, got a model without dt")
    if not math.isclose(head.dt, dt, rel_tol=1e-9, abs_tol=0.0):
        raise PiezoValueError(f"{what}.dt: expected a model fitted at the drive's {dt!r} s, got {head.dt!r} s")
    for field, want, got in (("input_unit", input_unit, head.input_unit),
                             ("output_unit", output_unit, head.output_unit)):
        if want is not None and got is not None and want != got:
            raise PiezoValueError(f"{what}.{field}: expected {want!r}, got {got!r}")


def pack(model, u_hist=None, y_hist=None, box=None) -> tuple[np.ndarray, np.ndarray]:
    """``(params, state)``: a fitted model as the two flat arrays of :func:`step` (module docstring).

    Parameters
    ----------
    model : NarxModel
        Fitted model, without exogenous signals in its spec.
    u_hist, y_hist : array_like, optional
        Measured history of at least ``first_index`` samples [input units],
        [output units] (both or neither); the state is the one after pushing
        it, so stepping from there is ``model.predict(u, y_hist)``'s free run.
        None: the actuator at rest, ``first_index`` samples of zeros.
    box : (lo, hi), optional
        Clip every regressor to this box before the map [feature units]
        (:func:`~piezohybrid.ident.domain.regressor_box`).
    """
    model = _require_model(model)
    if model.spec.exog:
        raise PiezoValueError(f"model.spec.exog: expected no exogenous signals for the drive step, "
                              f"got {list(model.spec.exog_names)}")
    params = pack_params(model, box)
    if (u_hist is None) != (y_hist is None):
        raise PiezoValueError("u_hist, y_hist: expected both or neither")
    if u_hist is None:
        u_hist = y_hist = np.zeros(model.spec.first_index)
    return params, online_state(model.spec, u_hist, y_hist)


def pack_params(model, box=None) -> np.ndarray:
    """The ``params`` array of :func:`pack` for any fitted model (exogenous signals allowed)."""
    model = _require_model(model)
    spec = model.spec
    ispec, fspec = spec.to_arrays()
    xn = model.x_normaliser_.to_array()
    yn = model.y_normaliser_.to_array()
    nf = spec.n_features
    if box is None:
        bx = np.zeros(1)
    else:
        lo = np.ascontiguousarray(box[0], dtype=np.float64)
        hi = np.ascontiguousarray(box[1], dtype=np.float64)
        if lo.shape != (nf,) or hi.shape != (nf,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) \
                or np.any(lo > hi):
            raise PiezoValueError(f"box: expected (lo, hi) of {nf} finite values each with lo <= hi")
        bx = np.concatenate(([float(nf)], lo, hi))
    m = np.asarray(model.estimator_.to_flat(), dtype=np.float64)
    blocks = [ispec.astype(np.float64), fspec, xn, yn, bx, m]
    head = np.zeros(PAR_HEADER)
    off = PAR_HEADER
    for idx, blk in zip((PAR_SPEC, PAR_FSPEC, PAR_XNORM, PAR_YNORM, PAR_BOX, PAR_MAP), blocks):
        head[idx] = off
        off += blk.size
    head[PAR_SIZE] = off
    head[PAR_STATE_SIZE] = ispec[14]
    head[PAR_DT] = np.nan if model.dt is None else float(model.dt)
    head[PAR_FIRST] = spec.first_index
    head[PAR_N_EXOG] = len(spec.exog)
    return np.ascontiguousarray(np.concatenate([head] + blocks))
