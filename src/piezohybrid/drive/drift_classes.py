"""Drive classes of the DCA's drift remedies (ch5): each validates its settings and packs ``drive.drift``'s arrays.

Every class is a :class:`~piezohybrid.drive.base.DCA` with one change; the loop
gain, timing, offset estimate and the displacement-to-charge calibration are
the DCA's. The reference is the desired charge [C].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import PiezoTypeError, PiezoValueError, require_finite, require_in_range, require_positive
from . import layout
from .base import DCA, PIDDrive
from .drift import (charge_model_params, charge_model_state, fused_init_state, fused_params, leaky_params,
                    lpf_init_state, lpf_params, reset_init_state, reset_params)


class LowPassBiasDCA(DCA):
    """DCA with the LPF bias estimator (ch5 section 2, Bazghaleh et al. 2010).

    cutoff : f_c of the first-order bias estimator [Hz]; signals below it are
    removed with the offset. Other arguments as :class:`DCA`.
    """

    code = layout.DRIFT_LPF
    name = "dca_lpf"

    def __init__(self, cutoff: float = 0.5, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.cutoff = require_positive("cutoff", cutoff)

    def params(self, twin, ts):
        return lpf_params(super().params(twin, ts), self.cutoff)

    def init_state(self, params):
        return lpf_init_state(params)


class LeakyDCA(DCA):
    """DCA with the modified (leaky) integrator 1/(s + eps) in place of 1/s.

    eps : leak rate [1/s] (corner eps / (2 pi) [Hz]). Other arguments as :class:`DCA`.
    """

    code = layout.DRIFT_LEAKY
    name = "dca_leaky"

    def __init__(self, eps: float = 3.0, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.eps = require_positive("eps", eps)

    def params(self, twin, ts):
        return leaky_params(super().params(twin, ts), self.eps)

    def init_state(self, params):
        return np.array([params[5]])


class ResetDCA(DCA):
    """DCA whose integrator is reset where the reference crosses ``level``.

    level : reference level [C] (native charge reference; 0 for a reference
    centred on zero charge). At each crossing the measured charge is set to the
    loop's DC gain times the previous reference sample. Other arguments as :class:`DCA`.
    """

    code = layout.DRIFT_RESET
    name = "dca_reset"

    def __init__(self, level: float = 0.0, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.level = require_finite("level", level)

    def params(self, twin, ts):
        return reset_params(super().params(twin, ts), self.level, self.dc_gain(twin, ts))

    def init_state(self, params):
        return reset_init_state(params)


@dataclass(frozen=True)
class ChargeMap:
    """A linear charge model y[k] = c + sum a_i y[k-i] + sum b_j u[k-j] at interval ``dt``.

    a : output coefficients a_1..a_na [-]; b : input coefficients b_0.. [C/V];
    c : intercept [C]; dt : sampling interval [s]. The input is the piezo
    voltage [V], the output its charge [C].
    """

    a: tuple
    b: tuple
    c: float
    dt: float

    def block(self) -> np.ndarray:
        """Flat block of ``drive.drift.charge_model_step``."""
        return charge_model_params(self.a, self.b, self.c)

    def simulate(self, u) -> np.ndarray:
        """Free run over the input ``u`` [V] from rest at u[0] [C]: the reference for tests and statistics."""
        u = np.asarray(u, dtype=float)
        a, b = np.asarray(self.a, float), np.asarray(self.b, float)
        blk = self.block()
        st = charge_model_state(blk, float(u[0]))
        na = a.size
        y_hist = list(st[:na])
        u_hist = [float(u[0])] * (b.size - 1)
        out = np.empty(u.size)
        for k, uk in enumerate(u):
            y = self.c + b[0] * uk + sum(a[i] * y_hist[i] for i in range(na)) \
                + sum(b[j] * u_hist[j - 1] for j in range(1, b.size))
            u_hist = ([uk] + u_hist)[:b.size - 1]
            y_hist = ([y] + y_hist)[:na]
            out[k] = y
        return out


def charge_map_from_model(model) -> ChargeMap:
    """The :class:`ChargeMap` of a fitted linear (ARX) NARX model of charge [C] against piezo voltage [V].

    Accepts a :class:`~piezohybrid.ident.narx.NarxModel` with an ARX map and no
    extremum or exogenous features; its coefficients in physical units are read
    by evaluating the map (with its normalisers) at the origin and at each unit
    regressor. A model whose training metadata names other units is refused.
    """
    from ..ident.narx import NarxModel
    if isinstance(model, ChargeMap):
        return model
    if not isinstance(model, NarxModel):
        raise PiezoTypeError(f"model: expected a ChargeMap or a fitted NarxModel, got {type(model).__name__}")
    if not model.is_fitted:
        raise PiezoValueError("model: expected a fitted NarxModel, got an unfitted one")
    if model.kind_ != "arx":
        raise PiezoValueError(f"model: expected an ARX charge map (the drive's compiled model step is linear), "
                              f"got a {model.kind_!r} map")
    spec = model.spec
    if spec.uses_extrema or spec.exog:
        raise PiezoValueError(f"model: expected lagged piezo voltage and charge only, got features "
                              f"{spec.feature_names()}")
    if model.dt is None:
        raise PiezoValueError("model.dt: expected the model's sampling interval [s], got None")
    tr = getattr(model, "training_", {}) or {}
    for key, unit in (("input_unit", "V"), ("output_unit", "C")):
        got = tr.get(key)
        if got not in (None, "", unit):
            raise PiezoValueError(f"model.training_[{key!r}]: expected {unit!r} (piezo voltage in, charge out), "
                                  f"got {got!r}")
    nf = spec.n_features
    X = np.vstack((np.zeros(nf), np.eye(nf)))
    y = model.predict_regressors(X)
    c = float(y[0])
    w = y[1:] - c
    b = np.zeros(spec.delay + spec.input_lags + 1)
    b[spec.delay:] = w[:spec.input_lags + 1]
    a = w[spec.input_lags + 1:spec.input_lags + 1 + spec.output_lags]
    return ChargeMap(tuple(float(v) for v in a), tuple(float(v) for v in b), c, float(model.dt))


class FusedDCA(DCA):
    """Model-based drift correction of the DCA (ch5 eqs 12-13).

    model : :class:`ChargeMap` or a fitted ARX NarxModel of charge [C] against
        piezo voltage [V]; its interval must be a whole number M of controller
        periods (the model runs every M samples and is held between updates).
    w_a : weight of the DCA's integrator [-] in [0, 1] (1: the plain DCA, 0: the
        model alone); see ``analysis.fusion.optimal_fusion_weight``.
    Other arguments as :class:`DCA`. The drive clamps its amplifier command to
    the amplifier's reach (the voltage the model is fed is then the one applied).
    """

    code = layout.FUSED
    name = "dca_fused"

    def __init__(self, model, w_a: float = 0.99, **dca_kwargs):
        super().__init__(**dca_kwargs)
        self.model = charge_map_from_model(model)
        self.w_a = require_in_range("w_a", w_a, 0.0, 1.0)

    def every(self, ts: float) -> int:
        """Loop samples per model update M = model dt / ts; refuses a dt that is not a multiple of ``ts`` [s]."""
        ratio = self.model.dt / ts
        m = int(round(ratio))
        if m < 1 or abs(ratio - m) > 1e-6 * max(ratio, 1.0):
            raise PiezoValueError(f"model.dt: expected a whole multiple of the controller period {ts:g} s, "
                                  f"got {self.model.dt:g} s")
        return m

    def params(self, twin, ts):
        lo, hi = PIDDrive.reach(twin)
        return fused_params(super().params(twin, ts), self.w_a, self.model.block(), self.every(ts), lo, hi)

    def init_state(self, params):
        return fused_init_state(params, charge_model_state(self.model.block(), 0.0))

    def describe(self):
        d = super().describe()
        d["model"] = {"a": list(self.model.a), "b": list(self.model.b), "c": self.model.c, "dt": self.model.dt}
        return d
