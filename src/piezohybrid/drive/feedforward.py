"""Inverse Prandtl-Ishlinskii feedforward drive (the inverse-model baseline of ch2 section 2.3.2).

The drive cascades the exact inverse of a play-type PI model with the
actuator: given the desired output (e.g. displacement [m]) it returns the
command (e.g. voltage [V]) that makes the forward model's output equal it.
It is a per-sample step function on flat float64 arrays:

``params = inverse_pi_params(model, gain, offset)``,
``state = inverse_pi_init_state(params)``,
``command = inverse_pi_step(state, params, desired)``.

The forward model being inverted is ``gain * model[u] + offset``, so the
drive first maps ``desired`` to model output units by
``(desired - offset)/gain``; with the defaults ``desired`` is in the model's
output units.

Params layout (flat float64, ``n`` inverse operators)::

    [0]            n              number of inverse play operators
    [1]            1/gain         [model output unit / desired unit]
    [2]            offset         [desired unit]
    [3]            w0'            inverse linear weight [input unit / output unit]
    [4]            offset'        inverse output offset [input unit]
    [5]            rest'          inverse rest level (virgin play output) [output unit]
    [6 : 6+n]      r'             inverse thresholds [output unit]
    [6+n : 6+2n]   w'             inverse weights [input unit / output unit]

State: the ``n`` play outputs of the inverse operators [output unit].
"""
from __future__ import annotations

import numpy as np
from numba import njit

from piezohybrid.errors import PiezoTypeError, PiezoValueError, require_finite, require_signal
from piezohybrid.plant.hysteresis import PrandtlIshlinskii, fit_prandtl_ishlinskii
from piezohybrid.plant.stages import play
from piezohybrid.plant.twin import Twin

from .base import Drive
from .layout import write_out

__all__ = [
    "HEADER_SIZE",
    "inverse_pi_params",
    "inverse_pi_init_state",
    "inverse_pi_step",
    "inverse_pi_run",
    "InversePIFeedforward",
]

HEADER_SIZE = 6
"""Number of scalar entries before the threshold block in the params array."""


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def inverse_pi_step(state, params, desired):
    """Command that makes the forward PI output equal ``desired``; advances ``state`` in place.

    Parameters
    ----------
    state : ndarray  Inverse play outputs, shape (n,) [model output unit]; updated in place.
    params : ndarray  Packed by :func:`inverse_pi_params` (layout in the module docstring).
    desired : float  Desired output [desired unit, e.g. m].

    Returns
    -------
    float  Command [model input unit, e.g. V].
    """
    n = int(params[0])
    y = (desired - params[2]) * params[1]
    u = params[3] * y + params[4]
    for j in range(n):
        z = play(y, params[HEADER_SIZE + j], state[j])
        state[j] = z
        u += params[HEADER_SIZE + n + j] * z
    return u


@njit(cache=True)
def inverse_pi_run(state, params, desired, out):
    """Run :func:`inverse_pi_step` over a desired signal.

    Parameters
    ----------
    state : ndarray  As in :func:`inverse_pi_step`; holds the final state on return.
    params : ndarray  As in :func:`inverse_pi_step`.
    desired : ndarray  Desired output signal, shape (N,) [desired unit].
    out : ndarray  Command signal, shape (N,), written in place [model input unit].
    """
    for k in range(desired.shape[0]):
        out[k] = inverse_pi_step(state, params, desired[k])


def inverse_pi_params(pi_model: PrandtlIshlinskii, gain: float = 1.0, offset: float = 0.0) -> np.ndarray:
    """Pack the flat params of the inverse-PI feedforward for the forward model ``gain*pi_model + offset``.

    Parameters
    ----------
    pi_model : PrandtlIshlinskii  Forward model (input unit -> model output unit).
    gain : float  Scale from model output to desired units, nonzero [desired unit / model output unit].
    offset : float  Offset of the desired output [desired unit].

    Returns
    -------
    ndarray  Flat float64 params (layout in the module docstring).

    Raises
    ------
    PiezoValueError  If ``gain`` is zero or the model is not invertible.
    """
    if not isinstance(pi_model, PrandtlIshlinskii):
        raise PiezoTypeError(f"pi_model: expected a PrandtlIshlinskii, got {type(pi_model).__name__}")
    g = require_finite("gain", gain)
    if g == 0.0:
        raise PiezoValueError("gain: expected a nonzero value, got 0.0")
    off = require_finite("offset", offset)
    inv = pi_model.inverse()
    n = inv.n_operators
    header = [float(n), 1.0 / g, off, inv.w0, inv.offset, inv.rest_input]
    return np.concatenate((header, inv.thresholds, inv.weights)).astype(np.float64)


def _check_params(params) -> np.ndarray:
    p = require_signal("params", params, min_length=HEADER_SIZE)
    n = p[0]
    if n < 0 or n != int(n) or p.size != HEADER_SIZE + 2 * int(n):
        raise PiezoValueError(
            f"params: expected {HEADER_SIZE} + 2*n entries with n = params[0] a count >= 0, "
            f"got n={n!r} and {p.size} entries"
        )
    return p


def inverse_pi_init_state(params) -> np.ndarray:
    """Virgin state of the inverse operators (every play output at the inverse rest level).

    Parameters
    ----------
    params : ndarray  Packed by :func:`inverse_pi_params`.

    Returns
    -------
    ndarray  State, shape (n,) [model output unit].
    """
    p = _check_params(params)
    return np.full(int(p[0]), p[5])


class InversePIFeedforward:
    """Inverse Prandtl-Ishlinskii feedforward: desired output -> command.

    Parameters
    ----------
    model : PrandtlIshlinskii  Forward model of the actuator (command [V] -> output, e.g. [m]).
    gain : float  Scale from model output to desired units [desired unit / model output unit].
    offset : float  Offset of the desired output [desired unit].
    """

    def __init__(self, model: PrandtlIshlinskii, *, gain: float = 1.0, offset: float = 0.0):
        self._params = inverse_pi_params(model, gain, offset)
        self._model = model

    @classmethod
    def from_data(cls, u, y, n_operators: int = 10, *, thresholds=None,
                  fit_offset: bool = True) -> "InversePIFeedforward":
        """Fit a PI model to a record (:func:`fit_prandtl_ishlinskii`) and invert it.

        Parameters
        ----------
        u : array_like  Command record [V].
        y : array_like  Output record [output unit, e.g. m].
        n_operators : int  Number of play operators.
        thresholds : array_like or None  Play thresholds [V]; default spread over the input half range.
        fit_offset : bool  Fit an output offset.
        """
        model = fit_prandtl_ishlinskii(u, y, n_operators, thresholds, offset=fit_offset)
        return cls(model)

    @property
    def model(self) -> PrandtlIshlinskii:
        """The forward model."""
        return self._model

    @property
    def params(self) -> np.ndarray:
        """Flat params for :func:`inverse_pi_step` (copy)."""
        return self._params.copy()

    def init_state(self) -> np.ndarray:
        """A fresh virgin state for :func:`inverse_pi_step` [model output unit]."""
        return inverse_pi_init_state(self._params)

    def run(self, desired, state=None) -> np.ndarray:
        """Commands for a desired output signal (compiled loop).

        Parameters
        ----------
        desired : array_like  Desired output signal, shape (N,) [desired unit].
        state : ndarray or None  State to continue from, updated in place;
            default a fresh virgin state.

        Returns
        -------
        ndarray  Command signal, shape (N,) [model input unit].
        """
        d = require_signal("desired", desired)
        if state is None:
            state = self.init_state()
        else:
            n = int(self._params[0])
            if not isinstance(state, np.ndarray) or state.dtype != np.float64 or state.shape != (n,):
                raise PiezoTypeError(
                    f"state: expected a float64 array of shape ({n},) to update in place, got "
                    f"{type(state).__name__}" + (f" of shape {state.shape} and dtype {state.dtype}"
                                                 if isinstance(state, np.ndarray) else "")
                )
            require_signal("state", state, min_length=0)
        out = np.empty_like(d)
        inverse_pi_run(state, self._params, d, out)
        return out


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def inverse_pi_drive_step(state, params, ref, vs, disp, t, out):
    """One sample of the feedforward drive: params = [amplifier gain G [V/V], *inverse_pi_params]."""
    v = inverse_pi_step(state, params[1:], ref)
    write_out(out, v / params[0], 0.0, 0.0, v)


class InversePIDrive(Drive):
    """Inverse Prandtl-Ishlinskii feedforward (ch2 section 2.3.2): ``model`` maps volts to metres.

    Identify the model from voltage-drive data of the twin with
    :func:`piezohybrid.engine.feedforward.identify_inverse_pi` (or fit one to a recording with
    :func:`piezohybrid.plant.hysteresis.fit_prandtl_ishlinskii`). The reference is the desired displacement [m].
    """

    step = inverse_pi_drive_step
    reference_unit = "m"
    aux_unit = "V"
    name = "inverse_pi"

    def __init__(self, model: PrandtlIshlinskii):
        if not isinstance(model, PrandtlIshlinskii):
            raise PiezoTypeError(f"model: expected a PrandtlIshlinskii, got {type(model).__name__}")
        self.model = model
        self._packed = inverse_pi_params(model)

    def params(self, twin, ts):
        return np.concatenate(([twin.value("amplifier.gain")], self._packed))

    def init_state(self, params):
        return inverse_pi_init_state(params[1:])

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x, dtype=float)
