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


def test_optical_sensor_resolution_is_0p09_um_not_a_multiple(records):
    """ch4.2 section 4.3: 0.09 um resolution; the smallest recorded step is one resolution step."""
    _, va = records
    steps = np.abs(np.diff(va.y))
    assert np.min(steps[steps > 0]) == pytest.approx(0.09, rel=1e-6)


class _FakeResult(dict):
    pass


def _fake_simulate(calls):
    """A stand-in for ``simulate`` whose signals are ramps of the controller sample index n."""
    def simulate(twin, drive, volts, ts, seed):
        calls.append((np.array(volts), ts, seed))
        n = np.arange(len(volts), dtype=float)
        return _FakeResult(dac=n, x_sensor=n * 1e-6, x=2 * n * 1e-6, vs_meas=n)
    return simulate


def test_record_decimation_units_and_sensing_alignment(monkeypatch):
    """At the model rate k (every 10th sample n = 10 k): u = gain * dac[10 k], y = x_sensor[10 k] in um,
    y_true = x[10 k] in um; vs[k] is the mean of V_s over the previous model period (samples 10 (k-1) ..
    10 k - 1), vs[0] = 0, so that sum(vs[k-N+1..k-1]) is the charge moved from t_(k-N) to t_(k-1)."""
    from types import SimpleNamespace

    from piezohybrid.experiments import ch4_data
    calls = []
    monkeypatch.setattr(ch4_data, "simulate", _fake_simulate(calls))
    twin = SimpleNamespace(value=lambda name: {"amplifier.gain": 10.0}[name])
    rec = ch4_data.validation_record(twin, seed=7, duration=0.05)  # 500 samples at 0.1 ms -> 50 at 1 ms
    (volts, ts, seed), = calls
    assert ts == 1e-4 and seed == 7
    t = np.arange(500) * 1e-4
    np.testing.assert_allclose(volts, 20.0 * np.sin(10.0 * t), atol=1e-12)  # 20 sin(10 t) V, t in s
    k = np.arange(50)
    np.testing.assert_allclose(rec.u, 10.0 * 10 * k)
    np.testing.assert_allclose(rec.y, 10 * k, rtol=1e-12)
    np.testing.assert_allclose(rec.y_true, 20 * k, rtol=1e-12)
    expected_vs = np.concatenate(([0.0], [np.mean(np.arange(10 * (j - 1), 10 * j)) for j in range(1, 50)]))
    np.testing.assert_allclose(rec.vs, expected_vs)
    kk, n = 30, 4
    assert np.sum(rec.vs[kk - n + 1:kk]) * 10 == pytest.approx(np.sum(np.arange(10 * (kk - n), 10 * (kk - 1))))
    assert rec.dt == TS_MODEL


def test_triangle_record_is_the_requested_triangle(monkeypatch):
    from types import SimpleNamespace

    from piezohybrid.experiments import ch4_data
    calls = []
    monkeypatch.setattr(ch4_data, "simulate", _fake_simulate(calls))
    twin = SimpleNamespace(value=lambda name: 10.0)
    rec = ch4_data.triangle_record(20.0, twin, seed=5, duration=0.1)
    (volts, ts, seed), = calls
    assert seed == 5 and rec.name == "triangle_20Hz" and rec.u.size == 100
    # +/-20 V at 20 Hz: peaks of +/-20 V a period (50 ms) apart
    assert np.max(volts) == pytest.approx(20.0, abs=0.05) and np.min(volts) == pytest.approx(-20.0, abs=0.05)
    assert np.argmax(volts[500:]) + 500 - np.argmax(volts[:500]) == 500
