"""Tolerance bands: where the twin is expected to land, next to each published value, and why.

Every band is data: the experiment id, the metric, the interval ``[lo, hi]`` the
twin's value must fall in (``None`` for an open end; given absolutely, as a
relative tolerance around the thesis's value, or as an absolute one), the kind of
reason and the reason itself. Kinds:

- ``calibration``: the preset was calibrated to this number, so the twin must hit it;
- ``model``: a limitation of the twin (lumped model, simulated sensor) the band allows for;
- ``thesis``: a known inconsistency of the thesis (REFERENCE.md), so the printed value is
  not a target; the band, if any, is what the equations allow;
- ``closed form``: the twin against the closed form it must reproduce (no thesis number).

A band with neither end is declared "not judged" (its reason says why). ``headline``
marks the metrics the report's summary shows. ``quick`` says whether a ``--quick``
run is expected inside the band (the tests check those).

:func:`verdict` judges one value, :func:`judge` every band of a result.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

from ..errors import PiezoValueError

KINDS = ("calibration", "model", "thesis", "closed form")
PASS, FAIL, MISSING, NOT_JUDGED = "pass", "fail", "missing", "not judged"


@dataclass(frozen=True)
class Band:
    """The interval one metric of one experiment must fall in, and why (units are those of the metric)."""

    experiment: str
    metric: str
    lo: float | None
    hi: float | None
    kind: str
    reason: str
    headline: bool = False
    quick: bool = True

    def __post_init__(self):
        if self.kind not in KINDS:
            raise PiezoValueError(f"band {self.experiment}/{self.metric} kind: expected one of {KINDS}, "
                                  f"got {self.kind!r}")
        if self.lo is not None and self.hi is not None and self.lo > self.hi:
            raise PiezoValueError(f"band {self.experiment}/{self.metric}: expected lo <= hi, got "
                                  f"[{self.lo}, {self.hi}]")

    def text(self) -> str:
        """The interval as a reader sees it: '[11, 17]', '<= 2', '>= 85', 'not judged'."""
        if self.lo is None and self.hi is None:
            return NOT_JUDGED
        if self.lo is None:
            return f"<= {self.hi:.4g}"
        if self.hi is None:
            return f">= {self.lo:.4g}"
        return f"[{self.lo:.4g}, {self.hi:.4g}]"

    def to_dict(self) -> dict[str, Any]:
        return {"metric": self.metric, "lo": self.lo, "hi": self.hi, "kind": self.kind, "reason": self.reason,
                "headline": self.headline, "quick": self.quick, "band": self.text()}


def _rel(pub: float, tol: float) -> tuple[float, float]:
    """[pub (1 - tol), pub (1 + tol)], ordered (pub may be negative)."""
    a, b = pub * (1 - tol), pub * (1 + tol)
    return (min(a, b), max(a, b))


def _rows() -> list[Band]:
    """The declared bands; published values typed from REFERENCE.md ('Published numbers')."""
    out: list[Band] = []

    def add(eid, metric, lo, hi, kind, reason, headline=False, quick=True):
        out.append(Band(eid, metric, lo, hi, kind, reason, headline, quick))

    # ch2 Fig 2.4: creep after a 40 V step (11.5 um final, 4.5 s to settle)
    e = "ch2-creep-step"
    add(e, "voltage_final_um", 10.0, 13.0, "calibration",
        "the preset's creep is calibrated against ch2 Fig 2.4 (settles to the final 11.5 um); +/- 13 % allows "
        "the stroke's other targets (ch3 Table 1 ranges)", headline=True)
    add(e, "voltage_settle_1pct_s", 3.0, 6.0, "calibration",
        "the creep and dielectric-absorption branches are calibrated against ch2 Fig 2.4's 4.5 s; a 1 % "
        "settling time read from a slow tail moves a lot with little change of the curve, hence +/- 1.5 s",
        headline=True)

    # ch3 Fig 4: 10 Hz sine, 11.54 um range, 1598 nm (13.85 %) voltage, 144 nm (1.25 %) DCA, 91 % reduction
    e = "ch3-hysteresis-10hz"
    add(e, "voltage_max_hysteresis_pct", 11.0, 17.0, "calibration",
        "the Prandtl-Ishlinskii operators are calibrated to the thesis's 13.85 % at 10 Hz; +/- 3 points "
        "allow the calibration's other targets (triangle errors, creep)", headline=True)
    add(e, "dca_max_hysteresis_pct", None, 2.0, "calibration",
        "the preset's strain-vs-charge hysteresis is calibrated against the thesis's 144 nm (1.25 %) under "
        "the DCA; the band also admits the sensing noise on top of it", headline=True)
    add(e, "reduction_pct", 85.0, None, "model",
        "follows from the two bands above: the thesis's 91 % less the DCA's allowance")

    # ch3 Table 1: 5 Hz triangles, max error % of range
    e = "ch3-triangle-errors"
    for um, (v, _d) in {4: (3.35, 0.76), 8: (5.02, 0.52), 20: (7.18, 0.64)}.items():
        add(e, f"voltage_max_error_pct_{um}um", *_rel(v, 0.35), "calibration",
            f"the slip elements are calibrated against this table and the 10 Hz loop together, with one "
            f"amplitude law for all three ranges; the thesis's {v} % within 35 %", headline=(um == 8))
        add(e, f"dca_max_error_pct_{um}um", None, 1.2, "model",
            "the DCA's residual error is the twin's sensing noise and charge non-linearity, not fitted; "
            "the band asks for the thesis's order (0.5-0.8 %)", headline=(um == 8))

    # ch3 Figs 6-7: the phase of displacement against charge
    e = "ch3-charge-displacement"
    for f in (1, 20):
        add(e, f"phase_lag_deg_f{f}", -2.0, 2.0, "model",
            "the thesis's loops are straight lines below 100 Hz (no phase lag); the band allows the "
            "twin's sensor low-pass", headline=(f == 20))

    # ch5 Table 1: SNR of V_s in dB
    e = "ch3-snr"
    snr = {10: (-20.91, -18.94, 3.92, 24.65), 200: (-4.97, 14.34, 34.27, 40.98), 400: (0.15, 19.97, 39.81, 41.29)}
    for rs, row in snr.items():
        for f, pub in zip(("0p01", "0p1", "1", "10"), row):
            name = f"snr_db_rs{rs}_f{f}"
            if pub > 0:
                add(e, name, pub - 6.0, pub + 6.0, "calibration",
                    f"the ADC noise is calibrated to the thesis's SNR table; +/- 6 dB (a factor of 2 in "
                    f"amplitude) around {pub} dB", headline=(rs == 200 and f == "1"))
            else:
                add(e, name, None, None, "model",
                    f"below 0 dB ({pub} dB) the thesis's figure is set by its rig's low-frequency noise "
                    "(drift, mains), which the twin's white ADC noise does not model; reported, not judged")

    # ch3 Table 2: voltage drop at +/-5 um
    e = "ch3-voltage-drop"
    for f, pub in (("10", 0.25), ("75", 1.93)):
        add(e, f"drop_v_dca_f{f}", *_rel(pub, 0.35), "model",
            f"the drop across the 50 Ohm sensing resistor is R_s i, with the twin's current; {pub} V within "
            "35 % (the thesis's rig current is not given)", headline=(f == "75"))
    for f in ("0p1", "1"):
        add(e, f"drop_v_dca_f{f}", None, None, "model",
            "at 0.1 and 1 Hz the thesis's 0.01-0.02 V is at its meter's resolution; reported, not judged")
    for f in ("0p1", "1", "10", "75"):
        add(e, f"drop_pct_capins_f{f}", 65.0, 80.0, "calibration",
            "capacitor insertion's divider (ch2 eq 2.12) with the stack's capacitance; the preset's "
            "dielectric-absorption capacitance is calibrated against the thesis's 72 %", headline=(f == "10"))
        add(e, f"drop_pct_chargeamp_f{f}", 9.0, 14.0, "closed form",
            "the grounded charge amplifier's C_p / C_s share (ch2 eqs 2.15-2.18): 11-12 % for 30 uF",
            headline=(f == "10"))

    # ch3 eq 10: the DCA's closed loop
    e = "ch3-dca-bandwidth"
    add(e, "sim_vs_closed_form_pct", -1.0, 1.0, "closed form",
        "the twin reduced to an ideal capacitor must reproduce eq 10's -3 dB bandwidth within 1 %", headline=True)
    add(e, "dc_gain", 0.0, 1.0, "closed form", "eq 10 with a stable gain has a DC gain in (0, 1)")
    add(e, "gain_db_f10000", None, None, "thesis",
        "the thesis claims 0 dB and ~0 phase up to 10 kHz, which no stable first-order loop of eq 10 gives "
        "at fs/4 (REFERENCE.md); reported, not judged")

    # ch3 section 3.6: the sensing resistor rule
    e = "ch3-sensing-resistor"
    add(e, "rs_ohm", *_rel(50.0, 0.35), "closed form",
        "the rule's closed form with the datasheet's charge per metre; the thesis rounds to 50 Ohm and its "
        "ADC's input stage is not given", headline=True)
    add(e, "min_frequency_hz", *_rel(3.0, 0.35), "closed form",
        "30 dB against the preset's ADC noise; the thesis's 3 Hz within 35 %", headline=True)

    # ch4.2 Table 1: one-step errors above the sensor's quantisation floor
    e = "ch4-fuzzy-orders"
    floor = 0.09 / math.sqrt(12) * 0.9
    for ry in (1, 2, 3):
        for ext in ("none", "uex", "both"):
            add(e, f"onestep_error_um_ry{ry}_{ext}", floor, 1.0, "model",
                "one-step error at least the optical sensor's quantisation floor (0.09 um / sqrt 12, less "
                "10 %) and below 1 um; the twin's data are not the rig's, so the thesis's cells are not "
                "targets", headline=(ry == 3 and ext == "both"))

    # ch4.3 Table 1: share of the accumulated error removed, at least the thesis's cut of the total
    e = "ch4-hybrid-velocity"
    cuts = {15: (0.6242, 0.4541), 20: (0.4586, 0.2787), 50: (0.6824, 0.3777), 75: (1.6075, 0.8524)}
    for f, (alone, best) in cuts.items():
        lo = 100.0 * (alone - best) / alone
        add(e, f"accumulated_removed_pct_f{f}", lo, None, "model",
            f"the method removes accumulated error only; the twin's model accumulates little (free run within "
            f"1-14 % of one-step), so the thesis's cut of the total ({lo:.1f} %) is asked of the accumulated "
            "part, a lower bound of what the rig removed", headline=True)
        add(e, f"improvement_pct_f{f}", None, None, "model",
            "the cut of the total MAE is mostly the one-step error on the twin, which the method cannot "
            "remove; reported, not judged")
    return out


#: Every declared band, by experiment id, then metric.
BANDS: dict[str, dict[str, Band]] = {}
for _b in _rows():
    if _b.metric in BANDS.setdefault(_b.experiment, {}):
        raise PiezoValueError(f"band {_b.experiment}/{_b.metric} declared twice")
    BANDS[_b.experiment][_b.metric] = _b
del _b


def bands_for(exp_id: str) -> dict[str, Band]:
    """The bands of one experiment (empty if it declares none)."""
    return dict(BANDS.get(exp_id, {}))


def verdict(band: Band, value: float | None) -> str:
    """'pass' if ``lo <= value <= hi``, 'fail' outside, 'missing' for no value or NaN, 'not judged' for no ends."""
    if band.lo is None and band.hi is None:
        return NOT_JUDGED
    if value is None or not isinstance(value, (int, float)) or math.isnan(value):
        return MISSING
    if band.lo is not None and value < band.lo:
        return FAIL
    if band.hi is not None and value > band.hi:
        return FAIL
    return PASS


def judge(result: Any, bands: dict[str, dict[str, Band]] | None = None) -> list[dict[str, Any]]:
    """One row per band of ``result`` (an ExperimentResult or its to_dict()): metric, twin, thesis, band, verdict.

    Rows follow the band declaration order.
    """
    bands = BANDS if bands is None else bands
    d = result if isinstance(result, dict) else result.to_dict()
    metrics, published = d.get("metrics", {}), d.get("published", {})
    rows = []
    for name, band in bands.get(d["id"], {}).items():
        value = metrics.get(name)
        rows.append({**band.to_dict(), "twin": value, "thesis": published.get(name),
                     "verdict": verdict(band, value)})
    return rows


def overall(rows: Iterable[dict[str, Any]]) -> str:
    """An experiment's verdict: 'fail' if any band fails, 'missing' if any value is, 'pass' if some band passed,
    'not judged' otherwise (no band, or only undeclared ones)."""
    vs = [r["verdict"] for r in rows]
    for v in (FAIL, MISSING, PASS):
        if v in vs:
            return v
    return NOT_JUDGED
