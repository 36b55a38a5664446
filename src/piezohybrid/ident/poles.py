"""Poles of the output recursion of an ARX NARX model: is its free run stable?

For an ARX map the free run (ch4.2 eq 16) is the linear recursion
``y[k] = a_1 y[k-1] + ... + a_r y[k-r] + (input terms)``; it stays bounded for
bounded inputs iff every root of ``z^r - a_1 z^(r-1) - ... - a_r`` lies inside
the unit circle.
"""
from __future__ import annotations

import numpy as np

from piezohybrid.errors import PiezoTypeError
from piezohybrid.ident.arx import ARX
from piezohybrid.ident.narx import NarxModel, fitted_model

__all__ = ["arx_poles"]


def arx_poles(model: NarxModel) -> np.ndarray:
    """Poles of the output recursion of a fitted ARX NarxModel [dimensionless, z-plane].

    The physical weight of ``y[k-i]`` is ``a_i = w_i * xscale_i / yscale``
    (normalisers included); the poles are the roots of
    ``z^r - a_1 z^(r-1) - ... - a_r``. Empty for r_y = 0. The free run is
    stable (for bounded u and extrema) iff every pole has modulus < 1.
    """
    model = fitted_model(model)
    if not isinstance(model.estimator_, ARX):
        raise PiezoTypeError(f"model.estimator_: expected an ARX map, got {type(model.estimator_).__name__}")
    names = model.spec.feature_names()
    r = model.spec.output_lags
    if r == 0:
        return np.zeros(0, dtype=complex)
    cols = [names.index(f"y[k-{i}]") for i in range(1, r + 1)]
    w = model.estimator_.coef_[cols]
    a = w * model.x_normaliser_.scale_[cols] / model.y_normaliser_.scale_[0]
    return np.roots(np.concatenate(([1.0], -a)))
