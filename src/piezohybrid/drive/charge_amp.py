"""Analog charge amplifiers of the literature (thesis ch2 section 2.3.3), ideal op-amp.

With an ideal high-gain op-amp the voltage across the sensing capacitor C_s
(in parallel with the DC-feedback resistor R_2) equals the reference V_ref, so
the load current is i = C_s dV_ref/dt + V_ref / R_2 - i_bias (ch2 eqs 2.15-2.18;
Fleming & Moheimani 2005 for the grounded-load form, whose ideal behaviour is
the same: it differs in where C_s sits, not in the charge it delivers). The
resistor R_1 across the piezo belongs to the plant (its leakage path). Eq 2.16's
high-pass s/(s + 1/(R_1 C_p)) is the part of the load charge that passes
through C_s; below the corner 1/(R_1 C_p) (ch2 eq 2.17) the circuit becomes a
voltage amplifier with gain R_1/R_2 (eq 2.18), which is why hysteresis returns at low frequency. The op-amp
input bias current i_bias charges C_s and makes the load charge drift, which is
why Comstock (1981) resets periodically (``comstock_step``).

charge_amp params: [0] C_s [F], [1] 1/R_2 [S] (0: no DC path), [2] i_bias [A],
[3] Ts [s]. state: [0] previous V_ref [V], [1] delivered charge [C].
comstock params: [0] C_s [F], [1] i_bias [A], [2] Ts [s], [3] reset period [s],
[4] initialisation time [s], [5] discharge time constant [s].
comstock state: [0] previous V_ref, [1] delivered charge, [2] time in phase [s],
[3] mode (0 charge, 1 initialisation).
The reference is V_ref [V]; the load charge is C_s V_ref.
"""
import numpy as np
from numba import njit

from ..errors import PiezoValueError, require_finite, require_positive
from ..plant.twin import PlantConfig
from .base import Drive
from .layout import write_out

CA_CS, CA_G2, CA_IBIAS, CA_TS = 0, 1, 2, 3
CA_S_VPREV, CA_S_Q = 0, 1
CO_CS, CO_IBIAS, CO_TS, CO_PERIOD, CO_TINIT, CO_TAU = 0, 1, 2, 3, 4, 5
CO_S_VPREV, CO_S_Q, CO_S_T, CO_S_MODE = 0, 1, 2, 3


def charge_amp_params(c_sense: float, ts: float, r2: float = np.inf, i_bias: float = 0.0) -> np.ndarray:
    """Flat params for :func:`charge_amp_step`: C_s [F], Ts [s], R_2 [Ohm] (inf: none), i_bias [A]."""
    g2 = 0.0 if r2 == np.inf else 1.0 / require_positive("r2", r2)
    return np.array([require_positive("c_sense", c_sense), g2, require_finite("i_bias", i_bias),
                     require_positive("ts", ts)])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def charge_amp_step(state, params, ref, vs, disp, t, out):
    """One sample of the ideal charge amplifier: i = C_s dV_ref/dt + V_ref/R_2 - i_bias."""
    i = params[CA_CS] * (ref - state[CA_S_VPREV]) / params[CA_TS] + ref * params[CA_G2] - params[CA_IBIAS]
    state[CA_S_VPREV] = ref
    state[CA_S_Q] += i * params[CA_TS]
    write_out(out, 0.0, i, ref, state[CA_S_Q])


def comstock_params(c_sense: float, ts: float, period: float, t_init: float, i_bias: float = 0.0,
                    tau: float | None = None) -> np.ndarray:
    """Flat params for :func:`comstock_step`.

    c_sense [F], ts [s], period between resets [s], t_init initialisation
    time [s] (< period), i_bias [A], tau discharge time constant [s]
    (default t_init / 5).
    """
    period = require_positive("period", period)
    t_init = require_positive("t_init", t_init)
    if t_init >= period:
        raise PiezoValueError(f"t_init: expected a value below period={period}, got {t_init}")
    tau = t_init / 5.0 if tau is None else require_positive("tau", tau)
    return np.array([require_positive("c_sense", c_sense), require_finite("i_bias", i_bias),
                     require_positive("ts", ts), period, t_init, tau])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def comstock_step(state, params, ref, vs, disp, t, out):
    """One sample of Comstock's periodically reset charge amplifier (1981).

    Charge mode as the ideal charge amplifier without DC path. Every ``period``
    the sensing capacitor is shorted and, for ``t_init``, the actuator is
    discharged toward zero charge (the mid-range point A of ch2 Fig 2.16) with
    time constant ``tau``; charge mode then resumes from V_ref = 0, which steps
    the load charge back to C_s V_ref (the reset disturbance the literature reports).
    """
    ts = params[CO_TS]
    state[CO_S_T] += ts
    if state[CO_S_MODE] == 0.0:
        i = params[CO_CS] * (ref - state[CO_S_VPREV]) / ts - params[CO_IBIAS]
        state[CO_S_VPREV] = ref
        vsense = ref
        if state[CO_S_T] >= params[CO_PERIOD]:
            state[CO_S_MODE] = 1.0
            state[CO_S_T] = 0.0
    else:
        i = -state[CO_S_Q] * (1.0 - np.exp(-ts / params[CO_TAU])) / ts
        vsense = 0.0
        if state[CO_S_T] >= params[CO_TINIT]:
            state[CO_S_MODE] = 0.0
            state[CO_S_T] = 0.0
            state[CO_S_VPREV] = 0.0
    state[CO_S_Q] += i * ts
    write_out(out, 0.0, i, vsense, state[CO_S_Q])


class ChargeAmplifier(Drive):
    """Ideal analog charge amplifier with sensing capacitor and optional DC-feedback path (ch2 eqs 2.15-2.18).

    c_sense : C_s [F]; r2 : resistor across C_s [Ohm] (inf: none); r1 : resistor
    across the piezo [Ohm] (inf: none); i_bias : op-amp input bias current [A];
    grounded_load : the Fleming & Moheimani (2005) topology (same charge, the
    flag is recorded). The reference is V_ref [V] (load charge C_s V_ref).
    """

    step = charge_amp_step
    reference_unit = "V"
    aux_unit = "C"
    name = "charge_amplifier"

    def __init__(self, c_sense: float, r2: float = np.inf, r1: float = np.inf, i_bias: float = 0.0,
                 grounded_load: bool = True):
        self.c_sense = require_positive("c_sense", c_sense)
        self.r2 = require_positive("r2", r2, allow_inf=True)
        self.r1 = require_positive("r1", r1, allow_inf=True)
        self.i_bias = require_finite("i_bias", i_bias)
        self.grounded_load = bool(grounded_load)

    def plant_config(self):
        return PlantConfig(source="current", r_parallel=self.r1)

    def params(self, twin, ts):
        return charge_amp_params(self.c_sense, ts, self.r2, self.i_bias)

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x) * twin.charge_per_metre / self.c_sense


class Comstock(ChargeAmplifier):
    """Comstock's (1981) charge amplifier with periodic reset (ch2 Fig 2.15).

    c_sense [F], period between resets [s], t_init initialisation time [s], i_bias [A].
    """

    step = comstock_step
    name = "comstock"

    def __init__(self, c_sense: float, period: float = 1.0, t_init: float = 0.02, i_bias: float = 0.0):
        super().__init__(c_sense, i_bias=i_bias)
        self.period = require_positive("period", period)
        self.t_init = require_positive("t_init", t_init)
        if self.t_init >= self.period:
            raise PiezoValueError(f"t_init: expected a value below period={period}, got {t_init}")

    def plant_config(self):
        return PlantConfig(source="current")

    def params(self, twin, ts):
        return comstock_params(self.c_sense, ts, self.period, self.t_init, self.i_bias)
