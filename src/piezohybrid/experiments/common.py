"""Helpers shared by the experiments: auto-zero, range-calibrated runs, analysis windows."""
from __future__ import annotations

import numpy as np

from ..drive import DCA, Drive, VoltageDrive
from ..engine.result import SimulationResult
from ..engine.runner import simulate
from ..plant.twin import Twin


def auto_zero_offset(twin: Twin, ts: float, seed: int, duration: float = 1.0) -> float:
    """Offset of the sensing channel [V] as a DSP measures it: the mean V_s with the amplifier at 0 V.

    This is the usual start-up calibration of a charge drive; its residual error
    (noise / sqrt(samples)) is what the DCA then integrates into drift.
    """
    n = max(int(round(duration / ts)), 2)
    res = simulate(twin, VoltageDrive(), np.zeros(n), ts=ts, seed=seed)
    return float(np.mean(res["vs_meas"]))


def dca_for(twin: Twin, ts: float, seed: int, **kwargs) -> DCA:
    """A DCA whose offset estimate comes from :func:`auto_zero_offset`."""
    return DCA(offset=auto_zero_offset(twin, ts, seed), **kwargs)


def window(res: SimulationResult, t0: float, t1: float | None = None) -> np.ndarray:
    """Boolean mask of samples with t0 <= t < t1 [s]."""
    t = res.time
    return (t >= t0) & (t < (t[-1] + 1.0 if t1 is None else t1))


def calibrated_run(twin: Twin, drive: Drive, shape: np.ndarray, target_range: float, ts: float, seed: int,
                   t_analyse: float, signal: str = "x_sensor", iterations: int = 6,
                   rtol: float = 2e-3) -> tuple[SimulationResult, float]:
    """Run ``drive`` on a displacement-shaped reference scaled until the measured range is ``target_range`` [m].

    ``shape`` is the reference shape in metres (its own range is the first
    guess). The range is measured over the samples after ``t_analyse`` [s]; while
    it is off by more than ``rtol`` (relative) the scale is corrected by
    target/measured and the run repeated, at most ``iterations`` corrections.
    Returns the last result and the scale it was run at (the pair always belongs
    together; the last result may miss by more than ``rtol`` if the corrections ran out).
    """
    scale = 1.0
    res = simulate(twin, drive, shape, reference_kind="displacement", ts=ts, seed=seed)
    for _ in range(iterations):
        measured = float(np.ptp(res[signal][window(res, t_analyse)]))
        if measured <= 0 or abs(measured / target_range - 1.0) < rtol:
            break
        scale *= target_range / measured
        res = simulate(twin, drive, shape * scale, reference_kind="displacement", ts=ts, seed=seed)
    return res, scale


def steps(duration: float, ts: float) -> int:
    """Number of controller samples in ``duration`` [s]."""
    return int(round(duration / ts))
