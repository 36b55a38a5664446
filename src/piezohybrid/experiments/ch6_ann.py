"""The ANN of ch6 section 5 trained on the tube twin as the thesis trained it on the rig.

Records (ch6 section 5): voltage-drive triangles of 20, 40 and 60 V amplitude at 0.1
and 0.5 Hz, 10 s each, x+ driven with +V and x- with -V, y grounded; the model's input
is the x+ piezo voltage ``v_piezo`` [V], its output the capacitive sensor's displacement
``x_sensor`` [m], sampled at Ts = 1 ms. 40 V at 0.5 Hz is held out for validation; the
other five records train the map. Model (ch6 eqs 22-23): NARX with t_d = Ts (delay 1),
r_v = r_d = 7 (V_p(k-1) ... V_p(k-8) and d(k-1) ... d(k-7)), semi-linear ANN map
(Nguyen-Widrow initialisation, Levenberg-Marquardt), built by the same options as
``piezohybrid identify --model semilinear --input-lags 7 --output-lags 7 --delay 1
--hidden 5`` (``ident.workflow.make_estimator``), so a user fits the same model from a
recording of their own tube.

The trained model is kept as a model file (``ident.modelfile``) beside this module,
``models/ch6-ann.json`` + ``.npz``; ``python -m piezohybrid.experiments.ch6_ann`` rewrites it.
"""
from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..drive import VoltageDrive
from .. import signals as sg
from ..engine.runner import simulate
from ..ident.modelfile import load_model, save_model
from ..ident.narx import NarxModel
from ..ident.regressors import NarxSpec
from ..ident.workflow import IdentifyOptions, make_estimator
from ..plant.twin import Twin

TUBE = "pi-pt130.24"
MODEL_TS = 1e-3
AMPLITUDES_V = (20.0, 40.0, 60.0)
FREQS_HZ = (0.1, 0.5)
RECORD_S = 10.0
VALIDATION = (40.0, 0.5)
OPTIONS = IdentifyOptions(model="semilinear", input_lags=7, output_lags=7, delay=1, hidden=5, seed=0)
MODEL_FILE = Path(__file__).with_name("models") / "ch6-ann"


@dataclass(frozen=True)
class Record:
    """One training record: x+ piezo voltage u [V] and displacement y [m] at dt [s]."""

    amplitude_v: float
    freq_hz: float
    u: np.ndarray
    y: np.ndarray
    dt: float


def record(twin: Twin, amplitude: float, freq: float, seed: int, duration: float = RECORD_S,
           ts: float = MODEL_TS) -> Record:
    """Voltage-drive triangle of ``amplitude`` [V] at ``freq`` [Hz] from rest, sampled at ``ts`` [s]."""
    v = sg.triangle(duration, ts, freq, amplitude)
    r = simulate(twin, VoltageDrive(), v, ts=ts, seed=seed)
    return Record(amplitude, freq, np.array(r["v_piezo"]), np.array(r["x_sensor"]), ts)


def records(seed: int = 0, duration: float = RECORD_S) -> tuple[list[Record], Record]:
    """(training records, validation record) of ch6 section 5 on the tube twin."""
    twin = Twin(TUBE)
    train, val = [], None
    for i, (a, f) in enumerate((a, f) for a in AMPLITUDES_V for f in FREQS_HZ):
        rec = record(twin, a, f, seed + i, duration)
        if (a, f) == VALIDATION:
            val = rec
        else:
            train.append(rec)
    return train, val


def fit_ann(train: list[Record], opts: IdentifyOptions = OPTIONS) -> NarxModel:
    """Fit the NARX semi-linear ANN of ch6 eqs 22-23 on the training records (one-step regressors, LM)."""
    opts.validate()
    spec = NarxSpec(input_lags=opts.input_lags, output_lags=opts.output_lags, delay=opts.delay)
    model = NarxModel(spec, make_estimator(opts), dt=train[0].dt).fit([r.u for r in train], [r.y for r in train])
    model.set_signals("v_piezo", "V", "x_sensor", "m")
    return model


def train_and_save(path=MODEL_FILE, seed: int = 0) -> NarxModel:
    """Record, fit and write the model file at ``path`` (``.json`` + ``.npz``)."""
    train, _ = records(seed)
    model = fit_ann(train)
    model.training_["source"] = "tube twin, ch6 section 5 triangles (experiments/ch6_ann.py)"
    save_model(model, path)
    return model


@functools.lru_cache(maxsize=2)
def trained_ann(path: str = str(MODEL_FILE)) -> NarxModel:
    """The model of the model file (loaded once per process)."""
    return load_model(path)


if __name__ == "__main__":  # pragma: no cover
    m = train_and_save(sys.argv[1] if len(sys.argv) > 1 else MODEL_FILE)
    print(f"wrote {sys.argv[1] if len(sys.argv) > 1 else MODEL_FILE}: {m.spec.feature_names()}")
