"""Choosing the consequent cutoff by leave-one-record-out free-run error."""
import math

import numpy as np
import pytest

from piezohybrid.errors import PiezoTypeError, PiezoValueError
from piezohybrid.ident.narx import NarxModel, SugenoEstimator
from piezohybrid.ident.regressors import NarxSpec
from piezohybrid.ident.selection import choose_rcond, free_run_rmse, split_record
from piezohybrid.ident.workflow import IdentifyOptions, identify_trace

SPEC = NarxSpec(input_lags=2, output_lags=1, delay=1)


def _ramps(seed, n=500):
    """A first-order system driven by constant-rate ramps (nearly collinear input lags) plus noise."""
    rng = np.random.default_rng(seed)
    slopes = rng.uniform(0.01, 0.2, 6) * rng.choice([-1, 1], 6)
    u = np.clip(np.cumsum(np.repeat(slopes, n // 6 + 1)[:n]), -3, 3)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.9 * y[k - 1] + 0.1 * np.tanh(u[k - 1]) + 0.02 * u[k - 1]
    return u, y + rng.normal(0, 1e-3, n)


RECORDS = [_ramps(s) for s in range(3)]


def _direct_score(rc):
    """The same cross-validation written with plain fits: genfis2 with the cutoff on the other records."""
    errs = []
    for i, (u, y) in enumerate(RECORDS):
        us = [r[0] for j, r in enumerate(RECORDS) if j != i]
        ys = [r[1] for j, r in enumerate(RECORDS) if j != i]
        m = NarxModel(SPEC, SugenoEstimator(radii=0.5, rcond=rc)).fit(us, ys)
        p = m.predict(u, y)
        r = math.sqrt(float(np.mean((p[1:] - y[1:]) ** 2)))
        errs.append(min(r, float(np.ptp(y))) if math.isfinite(r) else float(np.ptp(y)))
    return float(np.mean(errs))


def test_scores_equal_a_direct_refit_and_the_choice_is_their_minimum():
    grid = (None, 1e-3, 1e-1)
    rc, scores = choose_rcond(SPEC, [r[0] for r in RECORDS], [r[1] for r in RECORDS], grid=grid)
    assert list(scores) == ["none", "0.001", "0.1"]
    for key, cut in zip(scores, grid):
        # the refit and the direct fit agree to round-off; a free run of a near-marginal model
        # amplifies round-off, so the scores are compared at 2 %
        assert scores[key] == pytest.approx(_direct_score(cut), rel=2e-2)
    assert scores["none" if rc is None else f"{rc:g}"] == min(scores.values())


class _Diverging:
    first_index = 2

    def predict(self, u, y, steps_ahead=None):
        return np.full(len(u), np.inf)


class _Exact:
    first_index = 1

    def predict(self, u, y, steps_ahead=None):
        return np.asarray(y) + 0.5


def test_free_run_rmse_caps_a_diverging_run_at_the_output_range():
    y = np.linspace(-2.0, 3.0, 50)
    assert free_run_rmse(_Diverging(), np.zeros(50), y) == pytest.approx(5.0)
    assert free_run_rmse(_Exact(), np.zeros(50), y) == pytest.approx(0.5)


def test_split_record_is_contiguous_and_complete():
    u = np.arange(10.0)
    us, ys = split_record(u, 2 * u, 3)
    assert [p.size for p in us] == [3, 4, 3]
    np.testing.assert_array_equal(np.concatenate(us), u)
    np.testing.assert_array_equal(np.concatenate(ys), 2 * u)
    with pytest.raises(PiezoValueError, match="n"):
        split_record(u, u, 1)
    with pytest.raises(PiezoValueError, match="y"):
        split_record(u, u[:-1], 2)


def test_choose_rcond_errors_name_the_field():
    u, y = RECORDS[0]
    with pytest.raises(PiezoValueError, match="u_records"):
        choose_rcond(SPEC, [u], [y])
    with pytest.raises(PiezoValueError, match="u_records"):
        choose_rcond(SPEC, [u, u], [y])
    with pytest.raises(PiezoValueError, match="rcond"):
        choose_rcond(SPEC, [u, u], [y, y], grid=(None, 1.5))
    with pytest.raises(PiezoValueError, match="grid"):
        choose_rcond(SPEC, [u, u], [y, y], grid=())
    with pytest.raises(PiezoTypeError, match="spec"):
        choose_rcond("u2y1", [u, u], [y, y])
    with pytest.raises(PiezoValueError, match="dt"):
        choose_rcond(SPEC, [u, u], [y, y], dt=-1.0)


def test_identify_with_auto_cutoff_records_the_choice():
    u = np.concatenate([r[0] for r in RECORDS])
    y = np.concatenate([r[1] for r in RECORDS])
    opts = IdentifyOptions(model="fuzzy", input_lags=2, output_lags=1, rcond="auto")
    model, met = identify_trace(u, y, 1e-3, opts)
    assert model.training_["rcond"] in (None, 1e-4, 1e-3, 1e-2, 1e-1)
    assert model.estimator_.rcond == model.training_["rcond"]
    assert math.isfinite(met["one_step"]["rmse"])
    fixed, _ = identify_trace(u, y, 1e-3, IdentifyOptions(model="fuzzy", input_lags=2, output_lags=1, rcond=1e-2))
    assert fixed.estimator_.rcond == 1e-2


@pytest.mark.parametrize("model,rcond,match", [("arx", 1e-3, "applies"), ("fuzzy", "sometimes", "auto"),
                                                ("anfis", 0.0, "rcond"), ("anfis", 2.0, "rcond")])
def test_identify_rejects_a_bad_cutoff(model, rcond, match):
    u, y = RECORDS[0]
    with pytest.raises(PiezoValueError, match=match):
        identify_trace(u, y, 1e-3, IdentifyOptions(model=model, rcond=rcond))


# --------------------------------------------------------------------------- capped finite run; identify extrema

class _Offset:
    first_index = 1

    def __init__(self, offset):
        self.offset = offset

    def predict(self, u, y, steps_ahead=None):
        return np.asarray(y) + self.offset


def test_free_run_rmse_caps_a_finite_run_further_off_than_the_range():
    y = np.linspace(-2.0, 3.0, 50)                       # range 5
    assert free_run_rmse(_Offset(4.9), np.zeros(50), y) == pytest.approx(4.9, rel=1e-12)
    assert free_run_rmse(_Offset(12.0), np.zeros(50), y) == 5.0
    assert free_run_rmse(_Offset(-1e200), np.zeros(50), y) == 5.0


@pytest.mark.parametrize("extrema,u_ext,y_ext", [("none", False, False), ("u", True, False), ("both", True, True)])
def test_identify_extrema_option_and_the_default_threshold_of_one_percent_of_the_input_range(extrema, u_ext, y_ext):
    k = np.arange(400)
    u = 2.5 * np.sin(2 * np.pi * k / 100) + 0.5          # range 5 (from -2 to 3)
    y = np.zeros(k.size)
    for n in range(1, k.size):
        y[n] = 0.8 * y[n - 1] + 0.2 * u[n - 1]
    model, _ = identify_trace(u, y, 1e-3, IdentifyOptions(model="arx", extrema=extrema))
    assert (model.spec.use_u_ext, model.spec.use_y_ext) == (u_ext, y_ext)
    assert model.spec.extremum_threshold == pytest.approx(0.05, rel=1e-9)
    given, _ = identify_trace(u, y, 1e-3, IdentifyOptions(model="arx", extrema=extrema, threshold=0.3))
    assert given.spec.extremum_threshold == 0.3
