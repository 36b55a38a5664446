"""The tolerance bands as data (experiments/bands.py): every band is well formed, its published value is
REFERENCE.md's where it is built around one, and ``verdict``/``judge``/``overall`` follow their definitions
on hand-made values."""
import math

import pytest

from piezohybrid.errors import PiezoValueError
from piezohybrid.experiments import ExperimentResult
from piezohybrid.experiments import bands as B


def test_every_band_is_well_formed_and_has_a_reason():
    assert B.BANDS
    for eid, per in B.BANDS.items():
        assert per, eid
        for name, band in per.items():
            assert band.experiment == eid and band.metric == name
            assert band.kind in B.KINDS
            assert len(band.reason) > 20, (eid, name)
            if band.lo is not None and band.hi is not None:
                assert band.lo <= band.hi
        assert any(b.headline for b in per.values()), eid  # the summary has something to show


def test_relative_bands_are_centred_on_reference_values():
    """Bands given as 'within 35 % of the thesis' sit around REFERENCE.md's numbers (typed here)."""
    tri = B.BANDS["ch3-triangle-errors"]
    for um, pub in ((4, 3.35), (8, 5.02), (20, 7.18)):
        b = tri[f"voltage_max_error_pct_{um}um"]
        assert (b.lo, b.hi) == pytest.approx((0.65 * pub, 1.35 * pub), rel=1e-12)
    snr = B.BANDS["ch3-snr"]["snr_db_rs200_f1"]
    assert (snr.lo, snr.hi) == pytest.approx((34.27 - 6, 34.27 + 6))
    rs = B.BANDS["ch3-sensing-resistor"]["rs_ohm"]
    assert (rs.lo, rs.hi) == pytest.approx((32.5, 67.5))
    # ch4.3: the thesis's cut of the total at 15 Hz, 100 (0.6242 - 0.4541) / 0.6242
    assert B.BANDS["ch4-hybrid-velocity"]["accumulated_removed_pct_f15"].lo == pytest.approx(27.2509, abs=1e-3)


def test_verdict_at_the_ends_and_outside():
    b = B.Band("x", "m", 1.0, 2.0, "model", "a reason long enough to read")
    assert [B.verdict(b, v) for v in (0.999, 1.0, 1.5, 2.0, 2.001)] == ["fail", "pass", "pass", "pass", "fail"]
    assert B.verdict(b, None) == "missing" and B.verdict(b, math.nan) == "missing"
    assert B.verdict(B.Band("x", "m", None, 2.0, "model", "r"), -1e300) == "pass"
    assert B.verdict(B.Band("x", "m", 1.0, None, "model", "r"), 1e300) == "pass"
    assert B.verdict(B.Band("x", "m", None, None, "thesis", "r"), 5.0) == "not judged"
    assert B.verdict(b, math.inf) == "fail"


def test_band_text():
    assert B.Band("x", "m", 11.0, 17.0, "calibration", "r").text() == "[11, 17]"
    assert B.Band("x", "m", None, 2.0, "model", "r").text() == "<= 2"
    assert B.Band("x", "m", 85.0, None, "model", "r").text() == ">= 85"
    assert B.Band("x", "m", None, None, "model", "r").text() == "not judged"


def test_bad_bands_are_refused_naming_the_field():
    with pytest.raises(PiezoValueError, match="kind: expected one of"):
        B.Band("x", "m", 0.0, 1.0, "guess", "r")
    with pytest.raises(PiezoValueError, match=r"x/m: expected lo <= hi, got \[2.0, 1.0\]"):
        B.Band("x", "m", 2.0, 1.0, "model", "r")


def test_judge_rows_and_overall_on_a_hand_made_result():
    bands = {"e": {"a": B.Band("e", "a", 0.0, 1.0, "model", "r", headline=True),
                   "b": B.Band("e", "b", None, 5.0, "model", "r"),
                   "c": B.Band("e", "c", None, None, "thesis", "r"),
                   "d": B.Band("e", "d", 0.0, None, "model", "r")}}
    res = ExperimentResult("e", "t", {"a": 0.5, "b": 6.0, "c": 1.0}, {"a": 0.7})
    rows = B.judge(res, bands)
    assert [(r["metric"], r["verdict"]) for r in rows] == [("a", "pass"), ("b", "fail"), ("c", "not judged"),
                                                         ("d", "missing")]
    assert rows[0]["twin"] == 0.5 and rows[0]["thesis"] == 0.7 and rows[1]["thesis"] is None
    assert B.judge(res.to_dict(), bands) == rows  # a saved result judges the same
    assert B.overall(rows) == "fail"
    assert B.overall(rows[2:]) == "missing"
    assert B.overall([rows[0], rows[2]]) == "pass"
    assert B.overall(rows[2:3]) == "not judged" and B.overall([]) == "not judged"
    assert B.judge(ExperimentResult("other", "t", {"a": 1.0}), bands) == []
