"""Sensorless displacement control of the grounded-load tube (thesis ch6 sections 2-4).

Stages, each one compiled inline function the step calls:

1. GDCDE (ch6 eqs 2, 8-9): the current through the high-side sensing resistor,
   ``i = (V_s - offset) / R_T``, integrated to charge; ``d_GDCDE = K q``. Any ADC
   offset and the leakage current enter the integral (ch6 eq 3's V_bias).
   Index convention: the loop hands the drive V_s at t_n, the current at the end of
   the interval [t_{n-1}, t_n) the last command was held over; that is the
   thesis's i(k-1) of eq 9 for the estimate q(k) used at sample k.
2. Integrator restart (ch6 eq 10): with the fused estimate, the integral restarts
   every sample from the last fused estimate, ``q(k) = Ts i(k-1) + d_hat(k-1) / K``.
3. The ANN estimate (ch6 eqs 21-23): a fitted ``ident.narx.NarxModel`` of the piezo
   voltage [V] to displacement [m] (any map; ch6 uses the semi-linear ANN), run in free
   run by the identification package's compiled step ``ident.kernel.step`` on its own
   packed arrays stored inside the drive's (``kernel.pack``). Rate rule: the model's
   interval ``t_d`` (its dt, 1 ms in the thesis) must be a whole number M >= 1 of loop
   periods Ts (a model with another dt is refused, naming both); at loop samples
   n = 0, M, 2M, ... the model takes the piezo voltage ``V_p(n) = V_i(n-1) - V_s(n)``
   (the amplifier output held over the last interval minus the sensing-resistor drop)
   as its next input sample and gives d_ANN, which is held for the next M loop
   samples (zero-order hold); in between the model does not run.
4. Complementary filter (ch6 eqs 4-7) with ``wc`` [rad/s]: per sample
   ``d_hat = (1 - a) d_GDCDE + a d_ANN``, a = 1 - exp(-wc Ts). With the restart,
   d_GDCDE(k) = d_hat(k-1) + K Ts i, so in z the pair is
   ``W_ANN = a / (1 - (1 - a) z^-1)`` and ``W_GDCDE = (1 - a)(1 - z^-1) / (1 - (1 - a) z^-1)``
   on the plain integral: a low-pass and a high-pass with the matched pole
   exp(-wc Ts), whose sum is 1 exactly (the weights 1 - a and a sum to one at every sample).
5. Proportional control (ch6 eq 15): ``V_i = Kc (d_r - d_hat)`` at the amplifier
   output, clipped to the reach [u_min, u_max] (flagged as drive saturation);
   DAC = V_i / G. The plant drives x+ with V_i, x- with -V_i and grounds y+ and y-
   (the tube twin's electrode signs).

params: [0] Kc [V/m], [1] K [m/C], [2] R_T [Ohm], [3] Ts [s], [4] amplifier gain G [V/V],
[5] offset subtracted from V_s [V], [6] a (filter weight of d_ANN per sample) [1],
[7] estimator (0 fused, 1 GDCDE alone, 2 ANN alone), [8] M, ANN interval [loop samples],
[9] u_min [V], [10] u_max [V], [11] initial estimate d_hat(-1) [m], [12 ...] the model's
``kernel.pack`` params (absent for the GDCDE alone).
state: [0] q [C], [1] d_hat [m], [2] d_ANN held [m], [3] V_i of the last sample [V],
[4] loop samples to the next ANN update, [5] d_GDCDE [m], [6 ...] the model's ``kernel`` state.
The reference is the desired displacement d_r [m]; out[AUX] is d_hat [m].
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..errors import PiezoValueError, require_choice, require_finite, require_int, require_limits, require_positive
from ..ident import kernel
from ..plant.stages import clip, outside
from ..plant.twin import Twin
from .base import Drive
from .dca import dca_integrate
from .layout import OUT_AUX, OUT_DAC, OUT_IINJ, OUT_SAT, OUT_VSENSE
from .pid import PIDDrive

P_KC, P_K, P_RT, P_TS, P_GAIN, P_OFFSET, P_ALPHA, P_MODE, P_DECIM, P_UMIN, P_UMAX, P_D0 = range(12)
P_MODEL = 12
S_Q, S_DHAT, S_DANN, S_VPREV, S_COUNT, S_DG = range(6)
S_MODEL = 6
FUSED, GDCDE, ANN = 0, 1, 2
ESTIMATORS = {"fused": FUSED, "gdcde": GDCDE, "ann": ANN}


def filter_weight(wc: float, ts: float) -> float:
    """Weight a of d_ANN per sample, 1 - exp(-wc Ts): the matched pole of W_ANN = wc/(s + wc) (ch6 eq 5).

    wc [rad/s], ts [s].
    """
    return -math.expm1(-require_positive("wc", wc) * require_positive("ts", ts))


def sensorless_params(kc: float, k: float, r_total: float, ts: float, amp_gain: float, wc: float,
                      estimator: str, u_min: float, u_max: float, offset: float = 0.0,
                      model: np.ndarray | None = None, decim: int = 1, d0: float = 0.0) -> np.ndarray:
    """Flat params for :func:`sensorless_step` (layout and units in the module docstring).

    kc [V/m], k [m/C], r_total [Ohm], ts [s], amp_gain [V/V], wc [rad/s], estimator
    "fused" | "gdcde" | "ann", u_min and u_max [V] at the amplifier output, offset [V],
    model: the model's ``kernel.pack`` params, decim: ANN interval [loop samples],
    d0: initial estimate [m].
    """
    if estimator not in ESTIMATORS:
        raise PiezoValueError(f"estimator: expected one of {sorted(ESTIMATORS)}, got {estimator!r}")
    if estimator != "gdcde" and model is None:
        raise PiezoValueError(f"model: expected a packed ANN model for estimator {estimator!r}, got None")
    u_min, u_max = require_limits("u_min", u_min, "u_max", u_max, "V")
    head = np.array([require_positive("kc", kc), require_positive("k", k), require_positive("r_total", r_total),
                     require_positive("ts", ts), require_positive("amp_gain", amp_gain),
                     require_finite("offset", offset), filter_weight(wc, ts), float(ESTIMATORS[estimator]),
                     float(require_int("decim", decim, minimum=1)), u_min, u_max, require_finite("d0", d0)])
    if estimator == "gdcde" or model is None:
        return head
    return np.concatenate((head, np.asarray(model, dtype=np.float64)))


def sensorless_init_state(params: np.ndarray) -> np.ndarray:
    """Initial state: charge and estimates at d0, the ANN due at the first sample, its lags at rest (zeros)."""
    if params.size > P_MODEL:
        pm = params[P_MODEL:]
        first = int(pm[kernel.PAR_FIRST])
        model_state = kernel.measured_history(pm, np.zeros(first), np.zeros(first), np.zeros((first, 0)), first)
    else:
        model_state = np.zeros(0)
    st = np.concatenate((np.zeros(S_MODEL), model_state))
    st[S_DHAT] = params[P_D0]
    st[S_Q] = params[P_D0] / params[P_K]
    return st


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def gdcde_charge(q_prev, d_hat_prev, vs, offset, ts, r_total, k, restart):
    """Charge estimate [C]: eq 9 ``q(k) = Ts i(k-1) + q(k-1)``, or with the restart eq 10 ``Ts i(k-1) + d_hat(k-1)/K``.

    ``i = (V_s - offset) / R_T``: the DCA's integration (``dca.dca_integrate``, ch3 eq 5) from the chosen base.
    """
    base = d_hat_prev * (1.0 / k) if restart else q_prev
    return dca_integrate(base, vs, offset, ts, r_total)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def complementary_blend(d_gdcde, d_ann, a):
    """Fused estimate (ch6 eq 7): weights 1 - a on d_GDCDE and a on d_ANN (they sum to one)."""
    return d_gdcde + a * (d_ann - d_gdcde)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def p_control(d_ref, d_hat, kc, u_min, u_max):
    """Proportional law V_i = Kc (d_r - d_hat) (ch6 eq 15) clipped to [u_min, u_max]; returns (V_i, clipped)."""
    v = kc * (d_ref - d_hat)
    return clip(v, u_min, u_max), 1.0 if outside(v, u_min, u_max) else 0.0


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def ann_stage(state, params, vs):
    """The held ANN estimate [m]: ``kernel.step`` on V_p = V_i(n-1) - V_s every M samples, else held."""
    if state[S_COUNT] <= 0.0:
        state[S_DANN] = kernel.step(params[P_MODEL:], state[S_MODEL:], state[S_VPREV] - vs)
        state[S_COUNT] = params[P_DECIM]
    state[S_COUNT] -= 1.0
    return state[S_DANN]


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def sensorless_step(state, params, ref, vs, disp, t, out):
    """One loop sample: GDCDE, ANN, complementary filter with restart, P control (module docstring)."""
    mode = params[P_MODE]
    k = params[P_K]
    fused = mode == 0.0
    state[S_Q] = gdcde_charge(state[S_Q], state[S_DHAT], vs, params[P_OFFSET], params[P_TS], params[P_RT], k, fused)
    d_g = k * state[S_Q]
    state[S_DG] = d_g
    if mode == 1.0:
        d_hat = d_g
    else:
        d_ann = ann_stage(state, params, vs)
        d_hat = complementary_blend(d_g, d_ann, params[P_ALPHA]) if fused else d_ann
    state[S_DHAT] = d_hat
    v, sat = p_control(ref, d_hat, params[P_KC], params[P_UMIN], params[P_UMAX])
    state[S_VPREV] = v
    out[OUT_DAC] = v * (1.0 / params[P_GAIN])
    out[OUT_IINJ] = 0.0
    out[OUT_VSENSE] = vs
    out[OUT_AUX] = d_hat
    out[OUT_SAT] = sat


class SensorlessDrive(Drive):
    """Sensorless P control of the tube on the GDCDE, the ANN or their complementary fusion (ch6).

    Parameters
    ----------
    estimator : "fused" (complementary filter with the integrator restart, ch6 eqs 4-10),
        "gdcde" (the charge estimate alone, eq 9) or "ann" (the model alone, eqs 21-23).
    model : fitted ``ident.narx.NarxModel`` of piezo voltage [V] to displacement [m]
        (ch6: semi-linear ANN, r_v = r_d = 7, t_d = 1 ms), e.g. ``ident.modelfile.load_model``
        of a file ``piezohybrid identify`` wrote; required unless estimator is "gdcde". Its
        ``dt`` [s] must be a whole number of loop periods (the ANN runs every ``dt / Ts``
        samples and its output is held in between; module docstring).
    kc : float  Proportional gain Kc [V/m] at the amplifier output (thesis 230 V/um = 2.3e8 V/m, eq 15).
    k : float, optional  Charge-to-displacement gain K [m/C] of eq 1 (default: the twin's, 1 /
        ``twin.charge_per_metre``).
    wc : float  Cross-over of the complementary filter [rad/s] (thesis pi rad/s, eqs 4-5).
    offset : float  Offset subtracted from every V_s sample [V] (0: none, as eq 3).
    The reference is the desired displacement [m]; ``drive_aux`` is the estimate d_hat [m].
    """

    step = sensorless_step
    reference_unit = "m"
    aux_unit = "m"
    name = "sensorless"

    def __init__(self, estimator: str = "fused", model=None, kc: float = 2.3e8, k: float | None = None,
                 wc: float = math.pi, offset: float = 0.0):
        self.estimator = require_choice("estimator", estimator, tuple(ESTIMATORS))
        self.kc = require_positive("kc", kc)
        self.k = None if k is None else require_positive("k", k)
        self.wc = require_positive("wc", wc)
        self.offset = require_finite("offset", offset)
        if self.estimator != "gdcde" and model is None:
            raise PiezoValueError(f"model: expected a fitted NarxModel for estimator {estimator!r}, got None")
        self._model = model
        self._packed = None
        if model is not None:
            head = kernel.header(model)
            if head.dt is None:
                raise PiezoValueError("model.dt: expected the model's sampling interval [s], got None")
            for field, want, got in (("input_unit", "V", head.input_unit), ("output_unit", "m", head.output_unit)):
                if got is not None and got != want:
                    raise PiezoValueError(f"model.{field}: expected {want!r}, got {got!r}")
            self._packed = kernel.pack(model)[0]
            self._dt = float(head.dt)

    @property
    def model(self):
        """The NARX model of the ANN estimate (None for the GDCDE alone)."""
        return self._model

    def describe(self):
        out = {"name": self.name, "estimator": self.estimator, "kc": self.kc, "k": self.k, "wc": self.wc,
               "offset": self.offset}
        if self._packed is not None:
            out["model_dt"] = self._dt
        return out

    def charge_gain(self, twin: Twin) -> float:
        """K [m/C] used on ``twin``."""
        return self.k if self.k is not None else 1.0 / twin.charge_per_metre

    def decimation(self, ts: float) -> int:
        """ANN interval in loop samples, model dt / ts (must be a whole number >= 1)."""
        if self._packed is None:
            return 1
        dt = self._dt
        m = int(round(dt / ts))
        if m < 1 or abs(m * ts - dt) > 1e-9 * dt:
            raise PiezoValueError(f"model.dt: expected a whole multiple of the loop period Ts = {ts:g} s, "
                                  f"got {dt:g} s ({dt / ts:.6g} Ts)")
        return m

    def params(self, twin, ts):
        lo, hi = PIDDrive.reach(twin)
        model = None if self.estimator == "gdcde" else self._packed
        return sensorless_params(self.kc, self.charge_gain(twin), twin.derived()["r_total"], ts,
                                 twin.value("amplifier.gain"), self.wc, self.estimator, lo, hi, self.offset,
                                 model, self.decimation(ts))

    def init_state(self, params):
        return sensorless_init_state(params)

    def loop_gain(self, twin: Twin) -> float:
        """Kc times the displacement per amplifier volt at DC, Kc / ``twin.volts_per_metre`` (Kc K C_L of eq 19) [1]."""
        return self.kc / twin.volts_per_metre

    def dc_gain(self, twin: Twin) -> float:
        """Estimate over reference at DC, G / (1 + G) with G = :meth:`loop_gain` (ch6 eq 19 at s = 0)."""
        g = self.loop_gain(twin)
        return g / (1.0 + g)

    def reference_from_displacement(self, twin, x, ts=None):
        """d_r for a wanted displacement ``x`` [m]: x divided by the P loop's DC gain (eq 19 at s = 0)."""
        return np.asarray(x, dtype=float) / self.dc_gain(twin)
