"""Identification data of chapter 4 made on the stack twin.

Training (ch4.2 section 3): +/-20 V triangles at 80, 800 and 8000 V/s, a
repeating stair and a chirp (1-100 Hz, as ch5 section 3.1 states for the same
data), 2 s each; validation: 20 sin(10 t) V for 2 s. The twin runs under voltage
drive at 10 kHz; the records are taken at the models' Ts = 1 ms. The ch4 rig
measured with an optical sensor of 0.09 um resolution (ch4.2 section 4.3), so
the sensor's resolution is set to that for these records.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..drive import VoltageDrive
from .. import signals as sg
from ..engine.runner import simulate
from ..plant.twin import Twin

STACK = "nec-ae0505d44h40"
TS_SIM = 1e-4
TS_MODEL = 1e-3
DECIMATE = int(round(TS_MODEL / TS_SIM))
UM = 1e6


@dataclass
class Record:
    """One record at the model rate: commanded voltage u [V], displacement y [um], sensing voltage vs [V].

    ``y`` is what the sensor recorded; ``y_true`` [um], the twin's true displacement at the same
    instants, is kept beside it to measure the recording's own error (None where not known).
    """

    name: str
    u: np.ndarray
    y: np.ndarray
    vs: np.ndarray
    dt: float = TS_MODEL
    y_true: np.ndarray | None = None


def ch4_twin() -> Twin:
    """The stack twin with the ch4 rig's optical sensor resolution (0.09 um)."""
    return Twin(STACK, {"sensor.resolution": 0.09e-6})


def _record(twin: Twin, name: str, volts: np.ndarray, seed: int) -> Record:
    res = simulate(twin, VoltageDrive(), volts, ts=TS_SIM, seed=seed)
    n = volts.size // DECIMATE * DECIMATE
    # the model input is the voltage the DSP commands (DAC value times the amplifier gain), as a
    # controller knows it: noise-free, so the input's extrema repeat exactly from cycle to cycle
    u = res["dac"][:n:DECIMATE] * twin.value("amplifier.gain")
    y = res["x_sensor"][:n:DECIMATE] * UM
    # the sensing voltage averaged over the model period that ends at each sample (integrate and dump):
    # vs[k] covers (t_k-1, t_k], so the sum of vs[k-N+1..k-1] is the charge that moved from t_k-N to
    # t_k-1, the alignment ch4.3 eq 21 needs (vs[0] = 0: no current before the record)
    blocks = res["vs_meas"][:n].reshape(-1, DECIMATE).mean(axis=1)
    vs = np.concatenate(([0.0], blocks[:-1]))
    y_true = res["x"][:n:DECIMATE] * UM
    return Record(name, np.ascontiguousarray(u), np.ascontiguousarray(y), np.ascontiguousarray(vs),
                  y_true=np.ascontiguousarray(y_true))


def training_records(twin: Twin | None = None, seed: int = 0, duration: float = 2.0) -> list[Record]:
    """The five training excitations of ch4.2 section 3 (each ``duration`` [s])."""
    twin = twin or ch4_twin()
    recs = []
    for k, slope in enumerate((80.0, 800.0, 8000.0)):
        recs.append(_record(twin, f"triangle_{slope:g}Vps", sg.slope_triangle(duration, TS_SIM, slope, 20.0), seed + k))
    stair = sg.repeating_stair(duration, TS_SIM, 20.0, n_levels=9, level_duration=0.05)
    recs.append(_record(twin, "repeating_stair", stair, seed + 3))
    chirp = sg.chirp(duration, TS_SIM, 1.0, 100.0, 20.0)
    recs.append(_record(twin, "chirp_1_100Hz", chirp, seed + 4))
    return recs


def validation_record(twin: Twin | None = None, seed: int = 100, duration: float = 2.0) -> Record:
    """20 sin(10 t) V (ch4.2 section 3)."""
    twin = twin or ch4_twin()
    return _record(twin, "20sin10t", sg.sine(duration, TS_SIM, 10.0 / (2 * np.pi), 20.0), seed)


def triangle_record(freq: float, twin: Twin | None = None, seed: int = 200, duration: float = 1.0,
                    amplitude: float = 20.0) -> Record:
    """A +/-``amplitude`` V triangle at ``freq`` [Hz] (ch4.3 Table 1 uses +/-20 V)."""
    twin = twin or ch4_twin()
    return _record(twin, f"triangle_{freq:g}Hz", sg.triangle(duration, TS_SIM, freq, amplitude), seed)
