"""experiments.common: the calibration loop the hysteresis experiment uses."""
import numpy as np
import pytest

from piezohybrid import Twin, simulate
from piezohybrid.drive import VoltageDrive
from piezohybrid import signals as sg
from piezohybrid.experiments.common import calibrated_run, window


@pytest.mark.parametrize("iterations", [1, 6])
def test_calibrated_run_returns_the_result_of_the_scale_it_returns(iterations):
    # a 10 Hz sine under voltage drive: hysteresis and creep make the first guess miss the range
    twin = Twin("nec-ae0505d44h40")
    ts, target = twin.sample_time, 11.54e-6
    shape = sg.sine(0.3, ts, 10.0, target / 2, offset=target / 2, phase=-np.pi / 2)
    res, scale = calibrated_run(twin, VoltageDrive(), shape, target, ts, 0, 0.1, iterations=iterations)
    again = simulate(twin, VoltageDrive(), shape * scale, reference_kind="displacement", ts=ts, seed=0)
    np.testing.assert_array_equal(res["x_sensor"], again["x_sensor"])
    measured = np.ptp(res["x_sensor"][window(res, 0.1)])
    if iterations == 6:
        assert measured == pytest.approx(target, rel=2e-3)
    else:
        # one correction: closer than the uncorrected run, though not necessarily within the tolerance
        first = simulate(twin, VoltageDrive(), shape, reference_kind="displacement", ts=ts, seed=0)
        assert abs(measured - target) < abs(np.ptp(first["x_sensor"][window(first, 0.1)]) - target)
