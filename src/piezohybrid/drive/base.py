"""The drive interface: a thin class that validates settings and packs the flat arrays of a step function.

A drive is one module: its compiled step ``step(state, params, ref, vs, disp, t, out)``
(slots in ``layout.py``), and a subclass of :class:`Drive` that sets ``step`` and says how
the drive connects to the plant (voltage or current source, series capacitor, parallel
resistor, ADC timing), the unit of its native reference, how to turn a displacement
reference [m] into it, and how to pack ``params`` and the initial ``state``. Setting
``step`` registers the drive (``registry.py``); nothing in the engine changes.

A user's drive outside the package is written the same way::

    from numba import njit
    from piezohybrid.drive import Drive, layout

    @njit(inline="always")
    def pi_step(state, params, ref, vs, disp, t, out):   # PI on the sensor [m] -> amplifier volts
        e = ref - disp
        state[0] += params[1] * params[2] * e
        out[layout.OUT_DAC] = (params[0] * e + state[0]) / params[3]

    class SensorPI(Drive):
        step = pi_step
        name = "sensor_pi"
        reference_unit = "m"
        def __init__(self, kp, ki): self.kp, self.ki = kp, ki
        def params(self, twin, ts): return np.array([self.kp, self.ki, ts, twin.value("amplifier.gain")])
        def reference_from_displacement(self, twin, x, ts=None): return np.asarray(x, float)
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..plant.twin import PlantConfig, Twin
from .registry import DriveTag, drive_tag

#: every drive class with a step, by name (the command line's ``--drive`` choices come from here)
DRIVES: dict[str, type] = {}


class Drive:
    """Base class: subclasses set ``step``, ``name``, ``reference_unit`` and implement :meth:`params`."""

    step: ClassVar[Any] = None
    n_state: ClassVar[int] = 4
    reference_unit: str = ""
    aux_unit: str = ""
    name: str = "drive"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.step is not None:
            drive_tag(cls.step)  # registered now: a bad step is an error at class creation
            DRIVES.setdefault(cls.name, cls)

    @classmethod
    def tag(cls) -> DriveTag:
        """The tag the compiled loops take for this drive's step (see ``registry``)."""
        return drive_tag(cls.step)

    def plant_config(self) -> PlantConfig:
        """How this drive connects to the plant (voltage source through the sensing resistor)."""
        return PlantConfig()

    def params(self, twin: Twin, ts: float) -> np.ndarray:
        """Flat params array of the step function for ``twin`` at controller period ``ts`` [s]."""
        raise NotImplementedError

    def init_state(self, params: np.ndarray) -> np.ndarray:
        """Initial flat state array (``n_state`` zeros unless the drive says otherwise)."""
        return np.zeros(self.n_state)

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
    if hasattr(v, "n_operators"):
        return {"n_operators": int(v.n_operators)}
    return v
