"""Drive objects: thin classes that validate settings and pack the flat arrays of a step function.

Each drive knows its integer code for the compiled dispatch, how it connects
to the plant (voltage or current source, series capacitor, parallel resistor),
the unit of its native reference and how to turn a displacement reference [m]
into it.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import PiezoTypeError, PiezoValueError, require_choice, require_finite, require_positive
from ..plant.hysteresis import PrandtlIshlinskii
from ..plant.twin import PlantConfig, Twin
from . import layout
from .charge_amp import charge_amp_params, comstock_params
from .dca import dca_init_state, dca_params
from .feedforward import inverse_pi_init_state, inverse_pi_params
from .pid import pid_params
from .voltage import voltage_params


class Drive:
    """Base class: subclasses set ``code``, ``reference_unit`` and implement :meth:`params`."""

    code: int = -1
    reference_unit: str = ""
    aux_unit: str = ""
    name: str = "drive"

    def plant_config(self) -> PlantConfig:
        """How this drive connects to the plant (voltage source through the sensing resistor)."""
        return PlantConfig()

    def params(self, twin: Twin, ts: float) -> np.ndarray:
        """Flat params array of the step function for ``twin`` at controller period ``ts`` [s]."""
        raise NotImplementedError

    def init_state(self, params: np.ndarray) -> np.ndarray:
        """Initial flat state array."""
        return np.zeros(4)

    def reference_from_displacement(self, twin: Twin, x: np.ndarray, ts: float | None = None) -> np.ndarray:
        """Native reference for a displacement reference ``x`` [m] at controller period ``ts`` [s] (small-signal calibration)."""
        raise NotImplementedError

    def describe(self) -> dict[str, Any]:
        """JSON-safe description (name and settings)."""
        return {"name": self.name, **{k: _json(v) for k, v in vars(self).items() if not k.startswith("_")}}


def _json(v):
    if isinstance(v, float) and not np.isfinite(v):
        return str(v)
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, PrandtlIshlinskii):
        return {"n_operators": v.n_operators}
    return v


class VoltageDrive(Drive):
    """Open-loop voltage drive; the reference is the amplifier output voltage [V]."""

    code = layout.VOLTAGE
    reference_unit = "V"
    aux_unit = "V"
    name = "voltage"

    def params(self, twin, ts):
        return voltage_params(twin.value("amplifier.gain"))

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x) * twin.volts_per_metre


class CapacitorInsertion(VoltageDrive):
    """Voltage drive through a capacitor in series with the piezo (ch2 eqs 2.11-2.13).

    c_series : inserted capacitance [F]. The reference is the amplifier output voltage [V].
    """

    name = "capacitor_insertion"

    def __init__(self, c_series: float = 1e-6):
        self.c_series = require_positive("c_series", c_series)

    def plant_config(self):
        return PlantConfig(c_series=self.c_series)

    def reference_from_displacement(self, twin, x, ts=None):
        c = twin.derived()["c_free"]
        return np.asarray(x) * twin.volts_per_metre * (self.c_series + c) / self.c_series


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

    code = layout.DCA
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


class ChargeAmplifier(Drive):
    """Ideal analog charge amplifier with sensing capacitor and optional DC-feedback path (ch2 eqs 2.15-2.18).

    c_sense : C_s [F]; r2 : resistor across C_s [Ohm] (inf: none); r1 : resistor
    across the piezo [Ohm] (inf: none); i_bias : op-amp input bias current [A];
    grounded_load : the Fleming & Moheimani (2005) topology (same charge, the
    flag is recorded). The reference is V_ref [V] (load charge C_s V_ref).
    """

    code = layout.CHARGE_AMP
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

    code = layout.COMSTOCK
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


class PIDDrive(Drive):
    """Displacement-feedback PID on the twin's sensor (ch2 section 2.3.1), with anti-windup.

    kp [V/m], ki [V/(m s)], kd [V s/m]; u_min, u_max output limits [V] (default
    the amplifier rails). The reference is the desired displacement [m].
    """

    code = layout.PID
    reference_unit = "m"
    aux_unit = "V"
    name = "pid"

    def __init__(self, kp: float, ki: float = 0.0, kd: float = 0.0, u_min: float | None = None,
                 u_max: float | None = None, t_filter: float | None = None):
        self.kp, self.ki, self.kd = (float(require_finite(n, v)) for n, v in (("kp", kp), ("ki", ki), ("kd", kd)))
        for name in ("kp", "ki", "kd"):
            if getattr(self, name) < 0:
                raise PiezoValueError(f"{name}: expected a gain >= 0, got {getattr(self, name)}")
        self.u_min = None if u_min is None else require_finite("u_min", u_min)
        self.u_max = None if u_max is None else require_finite("u_max", u_max)
        if self.u_min is not None and self.u_max is not None and self.u_min >= self.u_max:
            raise PiezoValueError(f"u_min: expected a value below u_max={self.u_max}, got {self.u_min}")
        self.t_filter = None if t_filter is None else require_positive("t_filter", t_filter)

    @staticmethod
    def reach(twin: Twin) -> tuple[float, float]:
        """The amplifier output range the DAC can command [V]: rails, DAC range and input range times the gain."""
        v = twin.preset.values
        g = v["amplifier"]["gain"]
        hi = min(v["amplifier"]["rail_high"], g * v["dac"]["range"], g * v["amplifier"]["input_high"])
        lo = max(v["amplifier"]["rail_low"], -g * v["dac"]["range"], g * v["amplifier"]["input_low"])
        return lo, hi

    def params(self, twin, ts):
        lo, hi = self.reach(twin)
        lo = lo if self.u_min is None else self.u_min
        hi = hi if self.u_max is None else self.u_max
        return pid_params(self.kp, self.ki, self.kd, ts, lo, hi, twin.value("amplifier.gain"), self.t_filter)

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x, dtype=float)


class InversePIDrive(Drive):
    """Inverse Prandtl-Ishlinskii feedforward (ch2 section 2.3.2): ``model`` maps volts to metres.

    Identify the model from voltage-drive data of the twin with
    :func:`piezohybrid.plant.hysteresis.fit_prandtl_ishlinskii`. The reference is the desired displacement [m].
    """

    code = layout.INVERSE_PI
    reference_unit = "m"
    aux_unit = "V"
    name = "inverse_pi"

    def __init__(self, model: PrandtlIshlinskii):
        if not isinstance(model, PrandtlIshlinskii):
            raise PiezoTypeError(f"model: expected a PrandtlIshlinskii, got {type(model).__name__}")
        self.model = model
        self._packed = inverse_pi_params(model)

    @classmethod
    def identify(cls, twin: Twin, amplitude: float = 100.0, freq: float = 5.0, n_operators: int = 12,
                 ts: float = 1e-4, seed: int | None = 0) -> "InversePIDrive":
        """Identify the forward PI model from voltage-drive data of ``twin`` and return its inverse drive.

        The twin is driven with triangles from 0 V rising to 25, 50, 75 and 100 % of
        ``amplitude`` [V] at ``freq`` [Hz] (nested loops), and a play-type PI model is
        fitted from the amplifier voltage to the sensor displacement.
        """
        from ..engine import signals as sg
        from ..engine.runner import simulate
        from ..plant.hysteresis import fit_prandtl_ishlinskii
        amplitude = require_positive("amplitude", amplitude)
        freq = require_positive("freq", freq)
        parts = [sg.triangle(2.0 / freq, ts, freq, a / 2, offset=a / 2, phase=-np.pi / 2)
                 for a in amplitude * np.array([0.25, 0.5, 0.75, 1.0])]
        v = sg.concatenate(*parts)
        res = simulate(twin, VoltageDrive(), v, ts=ts, seed=seed)
        model = fit_prandtl_ishlinskii(res["v_amp"], res["x_sensor"], n_operators=n_operators)
        return cls(model)

    def params(self, twin, ts):
        return np.concatenate(([twin.value("amplifier.gain")], self._packed))

    def init_state(self, params):
        return inverse_pi_init_state(params[1:])

    def reference_from_displacement(self, twin, x, ts=None):
        return np.asarray(x, dtype=float)
