"""The digital charge amplifier (DCA), thesis ch3 eqs 1-10 and ch5 eqs 1-5.

The DSP integrates the sensing voltage, q_p = (1/R_T) * integral V_s dt
(ch3 eq 5, ch5 eq 5, with R_T = R_s || (R_p + R_inputADC), ch5 eq 4), and closes
a high-gain loop V_o = k (q_desired - q_measured) (ch3 eq 8). Works for the
stack's low-side and the tube's high-side sensing (the loop gives it V_s as
the voltage across R_s either way) and at any sampling rate.

params: [0] k [V/C] at the amplifier output, [1] R_T [Ohm], [2] Ts [s],
[3] amplifier gain G [V/V], [4] offset estimate subtracted from V_s [V]
(an auto-zero; 0 for none), [5] initial measured charge [C].
state: [0] measured charge q_m [C].
The reference is the desired charge [C]; out[AUX] is q_m.
"""
import numpy as np
from numba import njit

from ..errors import PiezoValueError, require_choice, require_finite, require_positive
from ..plant.twin import PlantConfig, Twin
from .base import Drive
from .layout import OUT_AUX, OUT_DAC, OUT_IINJ, OUT_VSENSE

P_K = 0
P_RT = 1
P_TS = 2
P_GAIN = 3
P_OFFSET = 4
P_Q0 = 5
N_PARAMS = 6
S_Q = 0
N_STATE = 1


def dca_params(k: float, r_total: float, ts: float, amp_gain: float, offset: float = 0.0,
               q0: float = 0.0) -> np.ndarray:
    """Flat params for :func:`dca_step`.

    k [V/C], r_total R_T [Ohm], ts [s], amp_gain [V/V], offset [V] (subtracted
    from each V_s sample), q0 initial measured charge [C].
    """
    return np.array([require_positive("k", k), require_positive("r_total", r_total),
                     require_positive("ts", ts), require_positive("amp_gain", amp_gain),
                     require_finite("offset", offset), require_finite("q0", q0)])


def dca_init_state(params: np.ndarray) -> np.ndarray:
    """Initial state: the measured charge starts at params[P_Q0]."""
    return np.array([params[P_Q0]])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def dca_integrate(q, vs, offset, ts, r_total):
    """The DSP's charge after one sample [C]: q + Ts (V_s - offset) / R_T (ch3 eq 5, ch5 eq 5).

    ``vs`` [V] the ADC's sensing voltage, ``offset`` [V] the auto-zero estimate, ``ts`` [s], ``r_total`` [Ohm].
    """
    return q + ts * (vs - offset) * (1.0 / r_total)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def dca_command(k, q_desired, q_measured, amp_gain):
    """The DAC voltage [V] of the DCA's loop V_o = k (q_d - q_m) (ch3 eq 8) through an amplifier of gain G [V/V]."""
    return k * (q_desired - q_measured) * (1.0 / amp_gain)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def dca_step(state, params, ref, vs, disp, t, out):
    """One DSP sample of the DCA: integrate V_s (eq 5), V_o = k (q_d - q_m) (eq 8)."""
    state[S_Q] = dca_integrate(state[S_Q], vs, params[P_OFFSET], params[P_TS], params[P_RT])
    out[OUT_DAC] = dca_command(params[P_K], ref, state[S_Q], params[P_GAIN])
    out[OUT_IINJ] = 0.0
    out[OUT_VSENSE] = vs
    out[OUT_AUX] = state[S_Q]


class DCA(Drive):
    """The digital charge amplifier (ch3 eqs 1-10, ch5 eqs 1-5).

    Parameters
    ----------
    k : float, optional  Loop gain [V/C]; default ``gain_fraction`` times the
        deadbeat gain a R_T / Ts of ch3 eq 10 with the twin's capacitance.
    gain_fraction : float  Used when ``k`` is None; 0 < f < (1 + a)/a keeps eq 10 stable on
        the nominal capacitance (checked when the params are built).
    offset : float  Offset subtracted from every V_s sample [V] (an auto-zero
        estimate, see :func:`auto_zero_offset`).
    adc_timing : "before_update" or "after_update" (the timing of ch3 eqs 7-8).
    The reference is the desired charge [C].
    """

    step = dca_step
    reference_unit = "C"
    aux_unit = "C"
    name = "dca"

    def __init__(self, k: float | None = None, gain_fraction: float = 1.5, offset: float = 0.0,
                 adc_timing: str = "before_update", q0: float = 0.0):
        self.k = None if k is None else require_positive("k", k)
        self.gain_fraction = require_positive("gain_fraction", gain_fraction)
        self.offset = require_finite("offset", offset)
        self.adc_timing = require_choice("adc_timing", adc_timing, ("before_update", "after_update"))
        self.q0 = require_finite("q0", q0)

    def plant_config(self):
        return PlantConfig(adc_timing=self.adc_timing)

    def gain(self, twin: Twin, ts: float) -> float:
        """The loop gain k [V/C] used for ``twin`` at period ``ts`` [s]."""
        if self.k is not None:
            return self.k
        d = twin.derived()
        a = np.exp(-ts / (d["r_total"] * d["c_free"]))
        return self.gain_fraction * a * d["r_total"] / ts

    def params(self, twin, ts):
        d = twin.derived()
        k = self.gain(twin, ts)
        a = np.exp(-ts / (d["r_total"] * d["c_free"]))
        k_max = (1 + a) * d["r_total"] / ts
        if k >= k_max:
            raise PiezoValueError(f"k: expected a loop gain below the stability limit (1 + a) R_T / Ts = {k_max:.6g} V/C "
                                  f"of ch3 eq 10 at Ts = {ts:g} s, got {k:.6g}")
        return dca_params(k, d["r_total"], ts, twin.value("amplifier.gain"), self.offset, self.q0)

    def init_state(self, params):
        return dca_init_state(params)

    def dc_gain(self, twin: Twin, ts: float) -> float:
        """Steady-state true charge / desired charge of this DCA on the twin's nominal capacitance.

        With R the whole series path (R_T and the amplifier's output resistance),
        a = exp(-Ts/(R C)) and beta = R C (1 - a)/Ts: after-update timing gives
        beta b / (1 - a + b) with b = Ts k / R (ch3 eq 10 writes R_T, the whole path
        there: the DSP's estimate is the delivered charge whatever R_T is, so an output
        resistance in series enters like R_T); before-update timing gives
        beta k C / (a k C + beta).
        """
        d = twin.derived()
        r, c = d["r_series"], d["c_free"]
        k = self.gain(twin, ts)
        a = np.exp(-ts / (r * c))
        beta = r * c * (1.0 - a) / ts
        if self.adc_timing == "after_update":
            b = ts * k / r
            return beta * b / (1.0 - a + b)
        return beta * k * c / (a * k * c + beta)

    def reference_from_displacement(self, twin, x, ts=None):
        """Desired charge for displacement ``x`` [m], divided by the loop's DC gain so x is reached."""
        ts = twin.sample_time if ts is None else ts
        return np.asarray(x) * twin.charge_per_metre / self.dc_gain(twin, ts)
