"""Identification of the inverse-Prandtl-Ishlinskii feedforward drive on the twin (ch2 section 2.3.2)."""
from __future__ import annotations

import numpy as np

from ..drive.feedforward import InversePIDrive
from ..drive.voltage import VoltageDrive
from ..errors import require_positive
from ..plant.hysteresis import fit_prandtl_ishlinskii
from ..plant.twin import Twin
from .. import signals as sg
from .runner import simulate


def identify_inverse_pi(twin: Twin, amplitude: float = 100.0, freq: float = 5.0, n_operators: int = 12,
                        ts: float = 1e-4, seed: int | None = 0) -> InversePIDrive:
    """Identify the forward PI model from voltage-drive data of ``twin`` and return its inverse drive.

    The twin is driven with triangles from 0 V rising to 25, 50, 75 and 100 % of
    ``amplitude`` [V] at ``freq`` [Hz] (nested loops), and a play-type PI model with
    ``n_operators`` operators is fitted from the amplifier voltage to the sensor displacement;
    ``ts`` [s] is the controller period of the identification run.
    """
    amplitude = require_positive("amplitude", amplitude)
    freq = require_positive("freq", freq)
    parts = [sg.triangle(2.0 / freq, ts, freq, a / 2, offset=a / 2, phase=-np.pi / 2)
             for a in amplitude * np.array([0.25, 0.5, 0.75, 1.0])]
    v = sg.concatenate(*parts)
    res = simulate(twin, VoltageDrive(), v, ts=ts, seed=seed)
    model = fit_prandtl_ishlinskii(res["v_amp"], res["x_sensor"], n_operators=n_operators)
    return InversePIDrive(model)
