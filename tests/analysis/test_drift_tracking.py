"""analysis.drift against the twin: the DCA's drift rate and the remedies' tracking error in closed loop."""
import numpy as np
import pytest

from piezohybrid import Twin, metrics
from piezohybrid.analysis import drift as adrift
from piezohybrid.drive import DCA, LeakyDCA, LowPassBiasDCA
from piezohybrid import signals as sg
from piezohybrid.engine.runner import simulate

TS = 1e-4


@pytest.mark.parametrize("kind,corner", [("leaky", 20.0), ("lpf", 3.0)])
def test_remedy_loop_response_on_the_twin(kind, corner):
    """Delivered charge under the remedy over that of the plain DCA equals analysis.drift.loop_tracking_ratio."""
    tw = Twin("nec-ae0505d44h40").ideal_capacitor().with_mechanisms(offset=False)
    make = {"leaky": lambda: LeakyDCA(eps=corner, adc_timing="after_update"),
            "lpf": lambda: LowPassBiasDCA(cutoff=corner, adc_timing="after_update")}[kind]
    f = 8.0
    q_ref = sg.sine(2.0, TS, f, 40e-6)
    runs = {}
    for name, d in (("dca", DCA(adc_timing="after_update")), ("remedy", make())):
        res = simulate(tw, d, q_ref, ts=TS, seed=None)
        m = res.time >= 1.0
        q = res["q_delivered"][m]
        runs[name] = (metrics.gain_ratio(q_ref[m], q, f, TS), metrics.phase_lag_deg(q_ref[m], q, f, TS))
    d = tw.derived()
    dca = DCA(adc_timing="after_update")
    expected = adrift.loop_tracking_ratio(kind, corner, TS, d["c_free"], d["r_series"], dca.gain(tw, TS), f)
    assert abs(expected) > 1.03 and abs(np.angle(expected)) > 0.2   # large enough to be measured
    assert runs["remedy"][0] / runs["dca"][0] == pytest.approx(abs(expected), rel=0.005)
    lead = runs["dca"][1] - runs["remedy"][1]
    assert lead == pytest.approx(np.degrees(np.angle(expected)), abs=0.3)


def test_loop_ratio_tends_to_one_over_h_at_high_gain():
    r = adrift.loop_tracking_ratio("leaky", 5.0, TS, 3.4e-6, 55.0, 1e12, 3.0)
    assert r == pytest.approx(1.0 + adrift.tracking_error("leaky", 5.0, TS, 3.0), rel=1e-6)


@pytest.mark.parametrize("kind,corner", [("lpf", 0.5), ("leaky", np.pi)])
def test_lowest_tracking_frequency_inverts_tracking_error(kind, corner):
    f = adrift.lowest_tracking_frequency(kind, corner, TS, 0.05)
    assert abs(adrift.tracking_error(kind, corner, TS, f)) == pytest.approx(0.05, rel=1e-9)
    assert abs(adrift.tracking_error(kind, corner, TS, 1.1 * f)) < 0.05
    # continuous-time limit: f_c / tol and eps / (2 pi tol)
    approx = corner / 0.05 if kind == "lpf" else corner / (2 * np.pi * 0.05)
    assert f == pytest.approx(approx, rel=0.005)


def test_reset_bound_and_time_to_limit():
    assert adrift.reset_error_bound(-1e-3, 50.0, 0.05) == pytest.approx(1e-6)
    assert adrift.time_to_limit(1e-3, 50.0, 1e-4) == pytest.approx(5.0)
    assert adrift.time_to_limit(0.0, 50.0, 1e-4) == float("inf")
