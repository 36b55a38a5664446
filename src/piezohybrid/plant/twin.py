"""The digital twin: a preset turned into the arrays the compiled loop runs.

:class:`Twin` derives the physical model from a preset (datasheet values and
calibrated mechanisms, each with its source in the preset file):

- stack: k = F_b / stroke, T_p = F_b / V_rated, m = k / (2 pi f_r)^2,
  b = 2 zeta sqrt(k m); the datasheet (small-signal) capacitance C is the
  series combination of the elastic Maxwell-slip elements (total elastance
  frac / C) and the core capacitance C_core = C_p + T_p^2 / k;
- tube: four quadrant electrodes (x+, x-, y+, y-) with three modes (x, y
  bending from the x+/x- and y+/y- differences, z axial from the sum);
- hysteresis: Maxwell slip on each electrode's core charge; creep branches;
  leakage; a small strain hysteresis (play-type PI) that charge drive cannot
  remove; amplifier gain, rails, current limits, bandwidth, noise; the sensing
  circuit R_T = R_s || (R_p + R_in) (ch5 eq 4); ADC, DAC; displacement sensor.

Mechanisms can be switched off one by one (:meth:`Twin.with_mechanisms`), e.g.
to compare with the closed forms that model the piezo as a capacitor.
"""
from __future__ import annotations

import copy
import functools
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import PiezoTypeError, PiezoValueError, require_positive
from ..presets import Preset, load_preset
from . import electronics as el
from .kernels import (EI_NHYST, EI_NSH, EI_Q, EI_ROW_I, EI_ROW_Q, EI_ROW_QINT, EI_ROW_VCSER,
                      EI_ROW_VPZ, EI_ROW_VSRC, EI_UCMD, EI_UH2, EI_UIINJ, EI_UVH, EI_VSRC_STATE,
                      N_EI, slip_offsets)
from .compiled import PlantArrays, PlantState
from .hysteresis import maxwell_slip_virgin_series
from .network import ElectrodeSpec, ModeSpec, Network, build_network, discretize_zoh

MECHANISMS = ("hysteresis", "creep", "strain_hysteresis", "leakage", "coupling", "amplifier_dynamics",
              "noise", "quantization", "offset", "sensor_dynamics")
N_STRAIN_PLAYS = 6


@dataclass
class PlantConfig:  # validated on construction
    """How a drive connects to the plant.

    source : "voltage" (amplifier through the sensing resistor) or "current"
    (an ideal current source, for the analog charge amplifiers);
    c_series : capacitor inserted in series [F] (inf: none);
    r_parallel : extra resistor across each driven electrode [Ohm] (inf: none),
    e.g. the DC-feedback resistor R_1 of a charge amplifier;
    adc_timing : "before_update" or "after_update" (see engine.loop).
    """

    source: str = "voltage"
    c_series: float = np.inf
    r_parallel: float = np.inf
    adc_timing: str = "before_update"

    def __post_init__(self):
        if self.source not in ("voltage", "current"):
            raise PiezoValueError(f"PlantConfig.source: expected 'voltage' or 'current', got {self.source!r}")
        if self.adc_timing not in ("before_update", "after_update"):
            raise PiezoValueError(
                f"PlantConfig.adc_timing: expected 'before_update' or 'after_update', got {self.adc_timing!r}")
        require_positive("PlantConfig.c_series", self.c_series, allow_inf=True)
        require_positive("PlantConfig.r_parallel", self.r_parallel, allow_inf=True)


@dataclass
class CompiledPlant:
    """Everything the compiled loop needs for one (twin, drive, Ts) combination.

    ``arrays``: the named arrays the loops read (``plant.compiled.PlantArrays``: the transposed
    ZOH and output matrices, the index table, the slip elements, the electronics, ...), each
    also readable as an attribute (``cp.PhiT``, ``cp.elec``); ``network``: the linear network
    they came from; ``ts``: the controller period [s]; ``mode_names``: the mechanical modes.
    """

    arrays: PlantArrays
    network: Network
    ts: float
    mode_names: tuple

    def __getattr__(self, name: str):
        if name in PlantArrays._fields:
            return getattr(self.__dict__["arrays"], name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def init_state(self) -> PlantState:
        """Fresh plant state at rest: zero charge, virgin hysteresis, sensor at 0.

        ``xs`` holds the sensor filter's two states and the held V_s sample of the
        after-update ADC timing.
        """
        nu, nz = self.GamT.shape
        return PlantState(np.zeros(nz), np.zeros(nu), np.zeros_like(self.hk), np.zeros_like(self.shr), np.zeros(3))


class Twin:
    """A digital twin of a piezo rig built from a preset.

    Parameters
    ----------
    preset : str, Path or Preset
        Built-in name (``"nec-ae0505d44h40"``, ``"pi-pt130.24"``), a preset file, or a Preset.
    overrides : mapping, optional
        ``{"section.field": value}`` in SI units (or "value unit" strings).
    """

    def __init__(self, preset: str | Preset = "nec-ae0505d44h40", overrides: Mapping[str, Any] | None = None,
                 mechanisms: Mapping[str, bool] | None = None):
        self.preset = preset if isinstance(preset, Preset) else load_preset(preset)
        if overrides:
            self.preset = self.preset.with_overrides(overrides)
        self._derived = None
        self.mechanisms = {m: True for m in MECHANISMS}
        for name, on in (mechanisms or {}).items():
            if name not in MECHANISMS:
                raise PiezoValueError(f"mechanisms: unknown mechanism {name!r}; expected one of {list(MECHANISMS)}")
            self.mechanisms[name] = bool(on)

    # --- construction helpers -------------------------------------------------
    def with_mechanisms(self, **flags: bool) -> "Twin":
        """A copy with mechanisms switched on or off (names in ``MECHANISMS``)."""
        mech = dict(self.mechanisms)
        mech.update(flags)
        return Twin(copy.deepcopy(self.preset), mechanisms=mech)

    def with_overrides(self, overrides: Mapping[str, Any]) -> "Twin":
        """A copy with preset fields overridden."""
        return Twin(self.preset.with_overrides(overrides), mechanisms=self.mechanisms)

    def ideal_capacitor(self) -> "Twin":
        """The twin reduced to a linear capacitor behind an ideal amplifier, ADC and DAC."""
        return self.with_mechanisms(**{m: False for m in MECHANISMS})

    @property
    def kind(self) -> str:
        """"stack" or "tube"."""
        return self.preset.kind

    @property
    def sample_time(self) -> float:
        """Default controller sample time [s] (from the preset)."""
        return 1.0 / self.preset.values["controller"]["sample_rate"]

    def value(self, key: str) -> Any:
        """A preset value in SI units, ``"section.field"``."""
        return self.preset.get(key)

    # --- derived physics ------------------------------------------------------
    def derived(self) -> dict[str, float]:
        """Derived lumped parameters (SI): k, T_p, m, b, C_p, C_core, k_h, R_T, ...

        Computed once per twin (a Twin is not changed after construction: the
        ``with_*`` methods return new twins).
        """
        if self._derived is None:
            self._derived = self._derive()
        return dict(self._derived)

    def _derive(self) -> dict[str, float]:
        a = self.preset.values["actuator"]
        s = self.preset.values["sensing"]
        d: dict[str, float] = {}
        c_free = a["capacitance"]
        frac = a["hysteresis_elastance_fraction"] if self.mechanisms["hysteresis"] else 0.0
        d["elastance_hysteresis"] = frac / c_free
        if frac >= 1.0:
            raise PiezoValueError(f"actuator.hysteresis_elastance_fraction: expected a value < 1, got {frac}")
        c_core = c_free / (1.0 - frac)
        if self.kind == "stack":
            # the datasheet stroke is the quasi-static displacement at rated voltage on the virgin curve,
            # before creep: the slip elements take v_h, the rest v_p = V - v_h drives the stack, k = T_p v_p / stroke
            t_p = a["blocking_force"] / a["rated_voltage"]
            v_p = a["rated_voltage"] - self._virgin_hysteresis_voltage(a["rated_voltage"], c_core, frac / c_free)
            k = t_p * v_p / a["stroke_at_rated_voltage"]
            m = k / (2 * np.pi * a["resonance"]) ** 2
            d.update(stiffness=k, t_p=t_p, mass=m, damping=2 * a["damping_ratio"] * np.sqrt(k * m))
            coupling_c = t_p ** 2 / k
        else:
            k = a["modal_stiffness"]
            gain = a["xy_deflection_at_rated_voltage"] / a["rated_voltage"]  # m per volt of (V+ - V-)
            # the datasheet gain holds at rated voltage on the virgin curve, where the slip elements take v_h
            v = a["rated_voltage"]
            t_p = gain * k * v / (v - self._virgin_hysteresis_voltage(v, c_core, frac / c_free))
            d.update(stiffness=k, t_p=t_p, deflection_gain=gain)
            coupling_c = t_p ** 2 / k
        if not self.mechanisms["coupling"]:
            coupling_c = 0.0
        c_p = c_core - coupling_c
        if c_p <= 0:
            raise PiezoValueError(
                f"actuator: the electromechanical capacitance T_p^2/k = {coupling_c:.3g} F exceeds the "
                f"core capacitance {c_core:.3g} F; check capacitance, blocking_force and stroke")
        d.update(c_free=c_free, c_core=c_core, c_p=c_p)
        r_in = s["protection_resistor"] + s["adc_input_resistance"]
        rs = s["sensing_resistor"]
        d["r_total"] = rs * r_in / (rs + r_in)
        if s["topology"] == "low_side":
            d["adc_gain"] = s["adc_input_resistance"] / r_in * s["channel_gain"]
            # the ADC input's bias current flows through R_p + R_s in parallel with R_in (R_s small)
            r_src = s["protection_resistor"] + rs
            d["r_adc_source"] = r_src * s["adc_input_resistance"] / (r_src + s["adc_input_resistance"])
        else:
            d["adc_gain"] = s["channel_gain"]
            # behind an isolation amplifier the bias current sees its input resistance
            d["r_adc_source"] = s["adc_input_resistance"]
        amp = self.preset.values["amplifier"]
        d["r_series"] = d["r_total"] + amp["output_resistance"]
        d["charge_per_metre"] = self.charge_per_metre_from(d)
        return d

    def _virgin_hysteresis_voltage(self, v: float, c_core: float, elastance: float) -> float:
        """Slip-element voltage v_h [V] on the virgin curve at terminal voltage ``v`` [V] (quasi-static).

        Solves q = C_core (v - H(q)) with H(q) = sum_i clip(k_i q, -f_i, f_i) in closed form
        (``hysteresis.maxwell_slip_virgin_series``).
        """
        a = self.preset.values["actuator"]
        n = int(a["hysteresis_elements"])
        if not self.mechanisms["hysteresis"] or n == 0 or elastance == 0:
            return 0.0
        i = np.arange(1, n + 1)
        w = np.exp(-a["hysteresis_weight_decay"] * i)
        k = elastance * w / w.sum()
        f = a["hysteresis_max_breakaway"] * i / n
        return float(maxwell_slip_virgin_series(v, c_core, k, f)[1])

    def charge_per_metre_from(self, d: Mapping[str, float]) -> float:
        """Static charge per metre of displacement at small signal [C/m] (core charge, elastic elements)."""
        if self.kind == "stack":
            # x = T q / (C_p k + T^2)  (quasi-static, no creep)
            return (d["c_p"] * d["stiffness"] + d["t_p"] ** 2) / d["t_p"]
        # tube: x = g (V+ - V-) = 2 g V with +V on x+ and -V on x-; the x+ charge is C_core V
        return d["c_core"] / (2.0 * d["deflection_gain"])

    @property
    def volts_per_metre(self) -> float:
        """Amplifier output voltage per metre at small signal [V/m] (datasheet stroke / voltage)."""
        a = self.preset.values["actuator"]
        if self.kind == "stack":
            return a["rated_voltage"] / a["stroke_at_rated_voltage"]
        return 1.0 / (2.0 * self.derived()["deflection_gain"])

    @property
    def charge_per_metre(self) -> float:
        """Charge per metre of displacement [C/m] used to turn displacement references into charge."""
        return self.derived()["charge_per_metre"]

    # --- compilation ----------------------------------------------------------
    def electrode_specs(self, config: PlantConfig) -> tuple[list[ElectrodeSpec], list[ModeSpec], np.ndarray, list[str]]:
        """The linear network's electrodes, modes and coupling for a drive configuration."""
        d = self.derived()
        a = self.preset.values["actuator"]
        amp = self.preset.values["amplifier"]
        r_leak = a["leakage_resistance"] if self.mechanisms["leakage"] else np.inf
        if np.isfinite(config.r_parallel):
            r_leak = 1.0 / (1.0 / r_leak + 1.0 / config.r_parallel)
        creep = self.mechanisms["creep"]
        cc = tuple(f * d["c_p"] for f in a["creep_capacitance_fraction"]) if creep else ()
        ct = tuple(a["creep_time_constant"]) if creep else ()
        ce = tuple(a["creep_strain_efficiency"]) if creep else ()
        bw = amp["bandwidth"] if self.mechanisms["amplifier_dynamics"] else np.inf
        r_ser = d["r_series"] if config.source == "voltage" else np.inf
        t_p = d["t_p"] if self.mechanisms["coupling"] else 0.0
        spec = ElectrodeSpec(c_p=d["c_p"], r_leak=r_leak, t_p=t_p, r_series=r_ser, amp_gain=amp["gain"],
                             amp_bandwidth=bw, c_series=config.c_series, creep_c=cc, creep_tau=ct, creep_eta=ce)
        if self.kind == "stack":
            modes = [ModeSpec(d["mass"], d["damping"], d["stiffness"])]
            return [spec], modes, np.ones((1, 1)), ["x"]
        zeta = a["damping_ratio"]
        kx = d["stiffness"]
        mx = kx / (2 * np.pi * a["bending_resonance"]) ** 2
        z_gain = a["axial_stroke_at_rated_voltage"] / a["rated_voltage"]
        kz = 0.25 * 4 * d["t_p"] / z_gain if d["t_p"] > 0 else kx
        mz = kz / (2 * np.pi * a["axial_resonance"]) ** 2
        modes = [ModeSpec(mx, 2 * zeta * np.sqrt(kx * mx), kx), ModeSpec(mx, 2 * zeta * np.sqrt(kx * mx), kx),
                 ModeSpec(mz, 2 * zeta * np.sqrt(kz * mz), kz)]
        M = np.array([[1.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, -1.0], [-0.25, -0.25, -0.25, -0.25]])
        if not self.mechanisms["coupling"]:
            # keep the displacement map without back-coupling: drive the modes with T_p but no back-EMF
            spec.t_p = d["t_p"]
        return [copy.deepcopy(spec) for _ in range(4)], modes, M, ["x", "y", "z"]

    def compile(self, ts: float | None = None, config: PlantConfig | None = None) -> CompiledPlant:
        """Discretise and pack the twin for the loop at controller period ``ts`` [s] (``compile_many`` of one)."""
        return compile_many([self], ts, config)[0]

    def _hysteresis_arrays(self, E: int):
        a = self.preset.values["actuator"]
        n = int(a["hysteresis_elements"]) if self.mechanisms["hysteresis"] else 0
        if n == 0 or a["hysteresis_elastance_fraction"] == 0 or a["hysteresis_max_breakaway"] == 0:
            return np.zeros((E, 0)), np.zeros((E, 0)), np.zeros(E)
        i = np.arange(1, n + 1)
        w = np.exp(-a["hysteresis_weight_decay"] * i)
        w /= w.sum()
        k = self.derived()["elastance_hysteresis"] * w
        f = a["hysteresis_max_breakaway"] * i / n
        return np.tile(k, (E, 1)), np.tile(f, (E, 1)), np.full(E, f.sum())

    def _strain_hysteresis_arrays(self, E: int):
        a = self.preset.values["actuator"]
        frac = a["strain_hysteresis_fraction"] if self.mechanisms["strain_hysteresis"] else 0.0
        j = np.arange(1, N_STRAIN_PLAYS + 1)
        r = a["strain_hysteresis_charge_scale"] * j / N_STRAIN_PLAYS
        w = np.full(N_STRAIN_PLAYS, 1.0 / N_STRAIN_PLAYS)
        return np.tile(r, (E, 1)), np.tile(w, (E, 1)), np.full(E, frac)

    def _electronics(self, ts: float, nsub: int, config: PlantConfig, net: Network) -> np.ndarray:
        v = self.preset.values
        amp, adc, dac, sen = v["amplifier"], v["adc"], v["dac"], v["sensor"]
        d = self.derived()
        m = self.mechanisms
        e = np.zeros(el.N_EL)
        e[el.EL_TS] = ts
        e[el.EL_NSUB] = nsub
        e[el.EL_GAIN] = amp["gain"]
        e[el.EL_RAIL_LO], e[el.EL_RAIL_HI] = amp["rail_low"], amp["rail_high"]
        e[el.EL_IN_LO], e[el.EL_IN_HI] = amp["input_low"], amp["input_high"]
        e[el.EL_IPEAK], e[el.EL_IAVG] = amp["current_peak_max"], amp["current_average_max"]
        e[el.EL_AVG_ALPHA] = 1.0 - np.exp(-ts / nsub / amp["current_average_window"])
        e[el.EL_AMP_NOISE] = amp["output_noise"] if m["noise"] else 0.0
        e[el.EL_RT] = d["r_total"]
        e[el.EL_ADC_GAIN] = d["adc_gain"]
        e[el.EL_ADC_GAIN_NOM] = d["adc_gain"]
        e[el.EL_ADC_RANGE] = adc["range"]
        e[el.EL_ADC_LSB] = 2 * adc["range"] / 2 ** adc["bits"] if (m["quantization"] and adc["bits"] > 0) else 0.0
        e[el.EL_ADC_NOISE] = adc["noise"] if m["noise"] else 0.0
        e[el.EL_ADC_OFFSET] = adc["offset"] if m["offset"] else 0.0
        e[el.EL_ADC_DRIFT] = adc.get("offset_drift", 0.0) if m["offset"] else 0.0
        e[el.EL_ADC_BIAS] = adc.get("bias_current", 0.0) * d["r_adc_source"] if m["offset"] else 0.0
        e[el.EL_DAC_RANGE] = dac["range"]
        e[el.EL_DAC_LSB] = 2 * dac["range"] / 2 ** dac["bits"] if (m["quantization"] and dac["bits"] > 0) else 0.0
        e[el.EL_SEN_NOISE] = sen["noise"] if m["noise"] else 0.0
        e[el.EL_SEN_RES] = sen["resolution"] if m["quantization"] else 0.0
        e[el.EL_TIMING] = 0.0 if config.adc_timing == "before_update" else 1.0
        e[el.EL_SENSE_E] = 0
        e[el.EL_ROW_X] = net.output_row[("x", 0)]
        e[el.EL_CURRENT_MODE] = 1.0 if config.source == "current" else 0.0
        e[el.EL_NEAR_RAIL] = 0.95
        return e

    def _sensor_arrays(self, ts: float) -> tuple[np.ndarray, np.ndarray]:
        sen = self.preset.values["sensor"]
        if not self.mechanisms["sensor_dynamics"]:
            return np.array([0.0, 0.0, 0.0, 0.0]), np.array([1.0, 0.0])
        phis, gams = _sensor_zoh(float(sen["bandwidth"]), float(ts))
        return np.array(phis), np.array(gams)


@functools.lru_cache(maxsize=64)
def _sensor_zoh(bandwidth: float, ts: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Exact ZOH of the sensor's second-order Butterworth low-pass at ``bandwidth`` [Hz], period ``ts`` [s].

    Returns Phi (2x2, row-major) and Gamma (2) as tuples; cached, for every member of a
    parameter sweep shares its sensor.
    """
    w = 2 * np.pi * bandwidth
    zeta = np.sqrt(0.5)
    # states: the output y and its rate divided by w (keeps the matrix well scaled)
    A = w * np.array([[0.0, 1.0], [-1.0, -2 * zeta]])
    B = np.array([[0.0], [w]])
    Phi, Gam = discretize_zoh(A, B, ts)
    return tuple(Phi.ravel().tolist()), tuple(Gam.ravel().tolist())


def hysteresis_theta(g: float, elastance: float, damping: float = 0.05) -> float:
    """Weight theta of the end-of-step slip voltage in the plant step (0.5 <= theta <= 1).

    With the slip elements elastic (total elastance ``elastance`` [V/C]) and the
    charge's sensitivity to v_h over one step ``g`` [C/V], the theta method leaves a
    parasitic mode q_n+1 ~ -(1 - theta) x / (1 + theta x) q_n, x = |g| elastance. The
    smallest theta >= 1/2 that keeps its magnitude at most ``damping`` is returned:
    1/2 (second order) for non-stiff steps, up to 1 (backward Euler) for stiff ones.
    """
    x = abs(g) * elastance
    if x <= damping / (1.0 - 0.5 * damping) * 2 or x == 0.0:
        return 0.5
    return float(min(1.0, max(0.5, (x - damping) / (x * (1.0 + damping)))))


def compile_many(twins, ts: float | None = None, config: PlantConfig | None = None) -> list[CompiledPlant]:
    """Discretise and pack many twins at once (a parameter sweep); plant b equals ``twins[b].compile(ts, config)``.

    twins : sequence of Twin; ts : controller period [s] (None: each twin's ``sample_time``);
    config : PlantConfig (None: the default). Twins of one structure (kind, mechanisms, sub-steps,
    period, element and branch counts, which resistors and capacitors are finite) share one network
    assembly with a member axis (see ``network.build_network``), so a sweep pays the Python of the
    assembly once; each member's numbers are those of its own compile, bit for bit. Returns one
    CompiledPlant per twin, in order.
    """
    for b, twin in enumerate(twins):
        if not isinstance(twin, Twin):
            raise PiezoTypeError(f"twins[{b}]: expected a Twin, got {type(twin).__name__}")
    config = config or PlantConfig()
    if config.source not in ("voltage", "current"):
        raise PiezoValueError(f"config.source: expected 'voltage' or 'current', got {config.source!r}")
    if config.adc_timing not in ("before_update", "after_update"):
        raise PiezoValueError(
            f"config.adc_timing: expected 'before_update' or 'after_update', got {config.adc_timing!r}")
    ts_given = None if ts is None else require_positive("ts", ts)
    groups: dict = {}
    parts = []
    for b, twin in enumerate(twins):
        t = twin.sample_time if ts_given is None else ts_given
        nsub = int(twin.preset.values["controller"]["substeps"])
        electrodes, modes, M, mode_names = twin.electrode_specs(config)
        parts.append((t, nsub, electrodes, modes, M, mode_names))
        if len(twins) == 1:
            groups[None] = [0]
            break
        key = (twin.kind, tuple(sorted(twin.mechanisms.items())), t, nsub, M.tobytes(), M.shape, tuple(mode_names),
               tuple((len(x.creep_c),) + tuple(bool(np.isfinite(v)) for v in
                                               (x.r_leak, x.r_series, x.c_series, x.amp_bandwidth))
                     for x in electrodes), len(modes))
        groups.setdefault(key, []).append(b)
    plants: list = [None] * len(twins)
    for members in groups.values():
        for b, cp in zip(members, _compile_group([twins[b] for b in members], [parts[b] for b in members], config)):
            plants[b] = cp
    return plants


def _stack_specs(specs: list) -> Any:
    """One spec whose numeric fields hold (members,) arrays of the members' values (tuples field by field)."""
    first = specs[0]
    fields = {}
    for name, v in vars(first).items():
        if isinstance(v, tuple):
            fields[name] = tuple(np.array([s.__dict__[name][k] for s in specs], dtype=float) for k in range(len(v)))
        else:
            fields[name] = np.array([s.__dict__[name] for s in specs], dtype=float)
    return type(first)(**fields)


def _compile_group(twins: list, parts: list, config: PlantConfig) -> list[CompiledPlant]:
    """The plants of twins of one structure (``parts``: their (ts, nsub, electrodes, modes, M, mode_names))."""
    ts, nsub, electrodes0, modes0, M, mode_names = parts[0]
    E = len(electrodes0)
    if len(twins) == 1:  # the specs' numbers as they are: the same arithmetic as member arrays, without the stacking
        electrodes, modes = electrodes0, modes0
    else:
        electrodes = [_stack_specs([p[2][e] for p in parts]) for e in range(E)]
        modes = [_stack_specs([p[3][j] for p in parts]) for j in range(len(modes0))]
    net = _with_member_axis(build_network(electrodes, modes, M))
    if twins[0].kind == "tube" and not twins[0].mechanisms["coupling"]:
        _remove_back_coupling(net, electrodes, M)
    Phi, Gam = discretize_zoh(net.A, net.B, ts / nsub)
    eidx = np.zeros((E, N_EI), dtype=np.int64)
    for e in range(E):
        eidx[e, EI_Q] = net.state_q[e]
        eidx[e, EI_UCMD] = net.input_cmd[e]
        eidx[e, EI_UVH] = net.input_vh[e]
        eidx[e, EI_UH2] = net.input_h2[e]
        eidx[e, EI_UIINJ] = net.input_iinj[e]
        eidx[e, EI_ROW_I] = net.output_row[("i", e)]
        eidx[e, EI_ROW_VPZ] = net.output_row[("v_pz", e)]
        eidx[e, EI_ROW_VSRC] = net.output_row[("v_src", e)]
        eidx[e, EI_ROW_Q] = net.output_row[("q", e)]
        eidx[e, EI_ROW_QINT] = net.output_row[("q_int", e)]
        eidx[e, EI_ROW_VCSER] = net.output_row[("v_cser", e)]
        eidx[e, EI_VSRC_STATE] = net.state_vsrc[e]
    rows = [net.output_row[("i", e)] for e in range(E)] + [net.output_row[(k, 0)] for k in ("v_pz", "v_src", "q_int")]
    rows += [net.output_row[("x", j)] for j in range(len(mode_names))]
    CrT_all = np.ascontiguousarray(np.swapaxes(net.C[:, rows], 1, 2))
    DrT_all = np.ascontiguousarray(np.swapaxes(net.D[:, rows], 1, 2))
    PhiT_all = np.ascontiguousarray(np.swapaxes(Phi, 1, 2))
    GamT_all = np.ascontiguousarray(np.swapaxes(Gam, 1, 2))
    out = []
    for b, twin in enumerate(twins):
        hk, hf, hmax = twin._hysteresis_arrays(E)
        shr, shw, shfrac = twin._strain_hysteresis_arrays(E)
        ei = eidx.copy()
        ei[:, EI_NHYST] = hk.shape[1]
        ei[:, EI_NSH] = [shr.shape[1] if shfrac[e] > 0 else 0 for e in range(E)]
        # each member owns its index maps, as a single compile's plant does
        net_b = Network(net.A[b], net.B[b], net.C[b], net.D[b], net.n_electrodes, net.n_modes, net.state_q.copy(),
                        net.state_vsrc.copy(), net.input_cmd.copy(), net.input_vh.copy(), net.input_h2.copy(),
                        net.input_iinj.copy(), net.input_fext.copy(), dict(net.output_row), list(net.state_names))
        isens = np.array([net_b.C[ei[e, EI_ROW_I]] @ Gam[b][:, ei[e, EI_UCMD]] + net_b.D[ei[e, EI_ROW_I], ei[e, EI_UCMD]]
                          for e in range(E)])
        isens[isens == 0.0] = 1.0
        signs = np.ones(E) if twin.kind == "stack" else np.array([1.0, -1.0, 0.0, 0.0])
        elec = twin._electronics(ts, nsub, config, net_b)
        phis, gams = twin._sensor_arrays(ts)
        CrT, DrT = CrT_all[b], DrT_all[b]
        CiT = np.ascontiguousarray(CrT[:, :E])
        DiT = np.ascontiguousarray(DrT[:, :E])
        htheta = np.array([hysteresis_theta(Gam[b][ei[e, EI_Q], ei[e, EI_UVH]], hk[e].sum()) for e in range(E)])
        arrays = PlantArrays(PhiT_all[b], GamT_all[b], CrT, DrT, CiT, DiT, ei, signs, hk, hf, slip_offsets(hk, hf),
                             hmax, htheta, shr, shw, shfrac, isens, elec, phis, gams)
        out.append(CompiledPlant(arrays, net_b, ts, tuple(mode_names)))
    return out


def _with_member_axis(net: Network) -> Network:
    """``net`` with a leading member axis on A, B, C, D (added if it was built from the specs of one twin)."""
    if net.A.ndim == 2:
        net.A, net.B, net.C, net.D = net.A[None], net.B[None], net.C[None], net.D[None]
    return net


def _remove_back_coupling(net: Network, electrodes, M) -> None:
    """Tube without coupling: keep the force on the modes but drop the back-EMF terms.

    The electrical rows are rebuilt with t_p = 0; the mechanical rows are kept
    (``net``'s arrays have the leading member axis of ``compile_many``).
    """
    el0 = [copy.deepcopy(x) for x in electrodes]
    for x in el0:
        x.t_p = np.zeros_like(np.asarray(x.t_p, dtype=float))
    n0 = _with_member_axis(build_network(el0, [ModeSpec(1.0, 0.0, 1.0) for _ in range(M.shape[0])], M))
    mech_rows = set()
    for j in range(M.shape[0]):
        xs = int(np.argmax(net.C[0, net.output_row[("x", j)]]))
        mech_rows.update({xs, xs + 1})
    for row in range(net.A.shape[1]):
        if row not in mech_rows:
            net.A[:, row] = n0.A[:, row]
            net.B[:, row] = n0.B[:, row]
    for key, row in net.output_row.items():
        if key[0] != "x":
            net.C[:, row] = n0.C[:, row]
            net.D[:, row] = n0.D[:, row]
