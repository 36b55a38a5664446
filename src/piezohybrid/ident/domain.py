"""The domain of a NARX map: the box of its training regressors, and a model clamped to it.

Outside the box of its training regressors a Sugeno map is extrapolated by the
consequent of the nearest rule and an ANN by its linear neurons, with nothing
to bound them; in free run (ch4.2 eq 16) the model's own outputs can carry the
regressor there. :func:`regressor_box` gives the per-feature range [lo, hi] of
the one-step regressors of the training records; :class:`DomainClampedNarx`
clips every regressor to it before the map is evaluated (the box block of the
packed model, :mod:`piezohybrid.ident.kernel`), in one-step and free-run
prediction alike.

Units: the box in the units of the features (the model's input and output units).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from piezohybrid.errors import PiezoValueError, require_finite
from piezohybrid.ident.kernel import narx_run, pack, pack_params
from piezohybrid.ident.narx import NarxModel, fitted_model, record_lists
from piezohybrid.ident.regressors import build_regressors

__all__ = ["regressor_box", "DomainClampedNarx"]


def regressor_box(model: NarxModel, u, y, exog=None, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature range of the one-step regressors of records (the map's training domain).

    Parameters
    ----------
    model : NarxModel
        Fitted model (its spec defines the regressor).
    u, y : array_like or list of array_like
        The training records [input units], [output units].
    exog : mapping or list of mappings, optional
        Exogenous signals per record [their units].
    margin : float
        Widening of each side as a fraction of the feature's span [dimensionless, >= 0].

    Returns
    -------
    lo, hi : ndarray (n_features,)
        Box corners [feature units].
    """
    model = fitted_model(model)
    m = require_finite("margin", margin)
    if m < 0:
        raise PiezoValueError(f"margin: expected a value >= 0 [fraction of the span], got {m!r}")
    us, ys, es = record_lists(u, y, exog)
    X = np.vstack([build_regressors(model.spec, uu, yy, ee)[0] for uu, yy, ee in zip(us, ys, es)])
    lo, hi = X.min(axis=0), X.max(axis=0)
    span = hi - lo
    return lo - m * span, hi + m * span


class DomainClampedNarx:
    """A fitted NarxModel whose map is only evaluated inside a regressor box.

    Each regressor (lags, extrema, exogenous terms) is clipped to [lo, hi]
    before the map, in one-step and in free-run prediction alike; inside the
    box the output equals the model's exactly.

    Parameters
    ----------
    model : NarxModel
        Fitted model (not modified).
    lo, hi : array_like (n_features,)
        Box [feature units], ``lo <= hi``; usually :func:`regressor_box` of
        the training records (:meth:`from_training`).
    """

    def __init__(self, model: NarxModel, lo, hi) -> None:
        self.model = fitted_model(model)
        nf = model.spec.n_features
        lo = np.ascontiguousarray(lo, dtype=np.float64)
        hi = np.ascontiguousarray(hi, dtype=np.float64)
        for name, a in (("lo", lo), ("hi", hi)):
            if a.shape != (nf,) or not np.all(np.isfinite(a)):
                raise PiezoValueError(f"{name}: expected {nf} finite values (one per feature), got shape {a.shape}")
        if np.any(lo > hi):
            j = int(np.argmax(lo > hi))
            raise PiezoValueError(f"lo, hi: expected lo <= hi, got lo={lo[j]!r} > hi={hi[j]!r} at feature {j}")
        self.lo, self.hi = lo, hi

    @classmethod
    def from_training(cls, model: NarxModel, u, y, exog=None, margin: float = 0.0) -> "DomainClampedNarx":
        """Clamp to the box of the training records' regressors (:func:`regressor_box`)."""
        lo, hi = regressor_box(model, u, y, exog, margin)
        return cls(model, lo, hi)

    @property
    def first_index(self) -> int:
        """Initial-condition samples [samples]."""
        return self.model.first_index

    def pack(self, u_hist=None, y_hist=None) -> tuple[np.ndarray, np.ndarray]:
        """``(params, state)`` of the packed model with its box, for :func:`~piezohybrid.ident.kernel.step`."""
        return pack(self.model, u_hist, y_hist, (self.lo, self.hi))

    def predict(self, u, y=None, exog: Mapping | None = None, steps_ahead: int | None = None) -> np.ndarray:
        """As :meth:`NarxModel.predict` [output units], with the regressor clipped to the box."""
        u, y, ex, first, horizon = self.model._prepare(u, y, exog, steps_ahead)
        out = np.empty(u.size)
        narx_run(pack_params(self.model, (self.lo, self.hi)), u, y, ex, first, horizon, out)
        return out
