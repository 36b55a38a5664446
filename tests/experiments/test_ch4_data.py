"""The chapter 4 identification records made on the twin."""
import numpy as np
import pytest

from piezohybrid.experiments.ch4_data import TS_MODEL, training_records, triangle_record, validation_record


@pytest.fixture(scope="module")
def records():
    return training_records(), validation_record()


def test_training_set_is_the_five_excitations_of_ch4(records):
    tr, _ = records
    assert [r.name for r in tr] == ["triangle_80Vps", "triangle_800Vps", "triangle_8000Vps", "repeating_stair",
                                    "chirp_1_100Hz"]
    for r in tr:
        assert r.u.size == r.y.size == r.vs.size == int(round(2.0 / TS_MODEL))
        assert r.dt == TS_MODEL
        assert np.max(np.abs(r.u)) <= 20.0 + 0.01  # amplifier noise and DAC steps
    # the slow triangle reaches +/-20 V; its slope is 80 V/s at the model rate
    slow = tr[0]
    assert np.max(slow.u) == pytest.approx(20.0, abs=0.1)
    assert np.median(np.abs(np.diff(slow.u))) / TS_MODEL == pytest.approx(80.0, rel=0.01)


def test_displacement_is_quantised_to_the_optical_sensor_resolution(records):
    _, va = records
    steps = va.y / 0.09
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert 3.0 < np.max(va.y) < 6.0     # +/-20 V gives about +/-5 um (ch4.3 Table 1 caption)


def test_sensing_voltage_is_the_block_mean_so_its_sum_tracks_the_charge(records):
    tr, _ = records
    r = tr[1]  # 800 V/s triangle: constant current on each slope
    assert np.sign(r.vs[100]) == np.sign(r.u[101] - r.u[99])
    tri = triangle_record(20.0)
    assert tri.u.size == int(round(1.0 / TS_MODEL))
