"""Files written by earlier versions of piezohybrid (tests/data/legacy) still load, with the same values.

The files were written by the SimulationResult and Trace writers of format version 1, before the
time-series types were merged. Their contents are closed forms, rebuilt here:

* ``simulation_result_v1.{csv,h5}``: 200 samples at dt = 2**-12 s from t = 0; ``v_amp`` [V] =
  round(80 sin(2 pi k / 50)) / 8, ``x`` [m] = (k mod 25) 2**-20, ``q_core`` [C] = 1e-6 cos(2 pi k / 40)
  with NaN at k = 7 and -0.0 at k = 8; params and one rail event.
* ``trace_v1.{csv,h5}``, ``trace_v1_v5.mat``, ``trace_v1_v73.mat``: 200 samples at dt = 1 ms from
  t0 = 0.5 s; ``Vp`` [mV] = round(1000 sin(0.1 k)), ``Model Root/Plant/d`` [µm] = (k mod 16) / 4,
  ``q`` [] = k / 3; metadata {"rig": "stack", "fs_hz": 1000, "notes": ["a", "b"]} (not in the CSV).
"""
from pathlib import Path

import numpy as np
import pytest

from piezohybrid.engine.result import Event, SimulationResult
from piezohybrid.io.traces import read_trace

LEGACY = Path(__file__).resolve().parents[1] / "data" / "legacy"
SIM_DT = 2.0 ** -12
TRACE_FILES = ("trace_v1.csv", "trace_v1.h5", "trace_v1_v5.mat", "trace_v1_v73.mat")


def _simulation_expected():
    k = np.arange(200)
    q = 1e-6 * np.cos(2 * np.pi * k / 40.0)
    q[7], q[8] = np.nan, -0.0
    return {"v_amp": np.round(80.0 * np.sin(2 * np.pi * k / 50.0)) / 8.0, "x": (k % 25) * 2.0 ** -20,
            "q_core": q}


def _trace_expected():
    k = np.arange(200)
    return {"Vp": np.round(1000.0 * np.sin(0.1 * k)), "Model Root/Plant/d": (k % 16) * 0.25, "q": k / 3.0}


@pytest.mark.parametrize("name, reader", [("simulation_result_v1.csv", SimulationResult.from_csv),
                                          ("simulation_result_v1.h5", SimulationResult.from_hdf5)])
def test_simulation_result_v1_files_load_with_the_same_values(name, reader):
    res = reader(LEGACY / name)
    expected = _simulation_expected()
    assert res.names == tuple(expected)
    assert res.units == {"v_amp": "V", "x": "m", "q_core": "C"}
    assert res.dt == SIM_DT  # stored exactly
    np.testing.assert_array_equal(res.time, np.arange(200) * SIM_DT)
    for key, values in expected.items():
        assert res[key].tobytes() == values.tobytes(), key  # bit for bit, NaN and -0.0 included
    assert res.params == {"preset": "nec-ae0505d44h40", "ts": SIM_DT, "seed": 0, "drive": {"name": "dca", "k": 2.5}}
    assert res.events == (Event("rail", "v_amp", 0.01171875, 3, 10.25, 10.0, "amplifier at its +10 V rail"),)


@pytest.mark.parametrize("name", TRACE_FILES)
def test_trace_v1_files_load_with_the_same_values(name):
    tr = read_trace(LEGACY / name)
    expected = _trace_expected()
    assert list(tr.names) == list(expected)
    assert tr.units == {"Vp": "mV", "Model Root/Plant/d": "\u00b5m", "q": ""}
    assert tr.dt == pytest.approx(1e-3, rel=1e-13)
    assert tr.t0 == pytest.approx(0.5, abs=1e-15)
    for key, values in expected.items():
        np.testing.assert_array_equal(tr[key], values, err_msg=key)
    if not name.endswith(".csv"):  # the v1 CSV had no place for metadata
        assert {k: tr.metadata[k] for k in ("rig", "fs_hz", "notes")} == {"rig": "stack", "fs_hz": 1000,
                                                                           "notes": ["a", "b"]}
    np.testing.assert_array_equal(tr.to_si()["Model Root/Plant/d"], expected["Model Root/Plant/d"] * 1e-6)
