"""The ANN displacement estimate of the sensorless drive as one compiled stage (ch6 eqs 21-23).

A NARX map of the piezo voltage to displacement, ``d(k) = F(V_p(k - r_de), ...,
V_p(k - r_de - r_v), d(k-1), ..., d(k - r_d))`` (ch6 eq 22), run in free run: the
map's own past outputs are fed back. The map is the semi-linear ANN of ch6 eq 23
(``ident.semilinear``, kind code 2.0) evaluated by ident's own compiled function;
this module only keeps the lag buffers and the normalisation around it, packed at
an offset inside the drive's flat arrays.

Packed model (float64, at ``p0`` in the drive's params)::

    [0] n_u = r_v + 1 input terms   [1] r_d output terms   [2] r_de delay [samples]
    [3] m, length of the map's flat parameters
    [4 : 4+n]        regressor scale    (x_n = x * scale + offset, n = n_u + r_d)
    [4+n : 4+2n]     regressor offset
    [4+2n], [5+2n]   output scale, offset (y = (y_n - offset) / scale)
    [6+2n : 6+2n+m]  the map's flat parameters (``SemiLinearANN.to_flat()``)

Model state (float64, at ``s0`` in the drive's state)::

    [0 : r_de + n_u]      V_p(k), V_p(k-1), ... (newest first) [V]
    [.. : + max(r_d, 1)]  d(k-1), d(k-2), ... (newest first) [m]
    [.. : + n]            scratch regressor row
"""
from __future__ import annotations

import numpy as np
from numba import njit

from ..errors import PiezoTypeError, PiezoValueError
from ..ident.semilinear import SEMILINEAR_KIND, semilinear_eval

M_NU, M_RY, M_DELAY, M_LEN, M_HEAD = 0, 1, 2, 3, 4


def pack_model(model) -> tuple[np.ndarray, int, float]:
    """Pack a fitted NARX model for :func:`ann_update`.

    model : ``ident.narx.NarxModel`` with a semi-linear ANN map on pure lags (no
    extrema, no exogenous signals). Returns ``(packed params, state length, dt [s])``.
    """
    from ..ident.narx import NarxModel
    if not isinstance(model, NarxModel):
        raise PiezoTypeError(f"model: expected a fitted NarxModel, got {type(model).__name__}")
    if not model.is_fitted:
        raise PiezoValueError("model: expected a fitted NarxModel, got an unfitted one")
    spec = model.spec
    if spec.uses_extrema or spec.exog:
        raise PiezoValueError(f"model.spec: expected pure lags (no extrema, no exog), got {spec.feature_names()}")
    flat, xnorm, ynorm, _, _ = model.kernel_args()
    if flat[0] != SEMILINEAR_KIND:
        raise PiezoValueError(f"model: expected a semi-linear ANN map (kind {SEMILINEAR_KIND}), got kind {flat[0]}")
    if model.dt is None:
        raise PiezoValueError("model.dt: expected the model's sampling interval [s], got None")
    n_u, r_y, d = spec.input_lags + 1, spec.output_lags, spec.delay
    n = n_u + r_y
    packed = np.concatenate(([n_u, r_y, d, flat.size], xnorm[1:1 + n], xnorm[1 + n:1 + 2 * n],
                             ynorm[1:3], flat)).astype(np.float64)
    return packed, model_state_size(packed), float(model.dt)


def model_state_size(packed: np.ndarray) -> int:
    """Length of the model's state block for a packed model."""
    n_u, r_y, d = int(packed[M_NU]), int(packed[M_RY]), int(packed[M_DELAY])
    return d + n_u + max(r_y, 1) + n_u + r_y


def packed_size(packed: np.ndarray) -> int:
    """Length of the packed model (header, normalisation and map)."""
    n = int(packed[M_NU]) + int(packed[M_RY])
    return M_HEAD + 2 * n + 2 + int(packed[M_LEN])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def ann_update(params, p0, state, s0, vp):
    """One free-run sample of the packed NARX model: push V_p(k) [V], return d(k) [m] and feed it back."""
    n_u = int(params[p0 + M_NU])
    r_y = int(params[p0 + M_RY])
    d = int(params[p0 + M_DELAY])
    m = int(params[p0 + M_LEN])
    n = n_u + r_y
    lu = d + n_u
    ly = r_y if r_y > 1 else 1
    u0 = s0
    y0 = s0 + lu
    f0 = y0 + ly
    for j in range(lu - 1, 0, -1):
        state[u0 + j] = state[u0 + j - 1]
    state[u0] = vp
    sc = p0 + M_HEAD
    of = sc + n
    for i in range(n_u):
        state[f0 + i] = state[u0 + d + i] * params[sc + i] + params[of + i]
    for i in range(r_y):
        state[f0 + n_u + i] = state[y0 + i] * params[sc + n_u + i] + params[of + n_u + i]
    ys = params[of + n]
    yo = params[of + n + 1]
    mp = of + n + 2
    y = (semilinear_eval(params[mp:mp + m], state[f0:f0 + n]) - yo) / ys
    for j in range(ly - 1, 0, -1):
        state[y0 + j] = state[y0 + j - 1]
    state[y0] = y
    return y
