"""Captions of the experiments' figures: what each shows and what to look at, by (experiment id, figure name)."""
from __future__ import annotations

CAPTIONS: dict[tuple[str, str], str] = {
    ("ch2-creep-step", "creep"):
        "Displacement after a 40 V step (a 2 ms ramp) under voltage drive and under the DCA. Look at the slow rise "
        "of the voltage-drive curve after the ramp (creep; the thesis's 11.5 um is reached after about 4.5 s) "
        "and at the flat DCA curve.",
    ("ch3-hysteresis-10hz", "loops"):
        "Displacement against the drive at 10 Hz over the last cycles, 11.54 um range. Look at the width of the "
        "loop: the thesis measured 1598 nm (about 14 % of the range) under voltage drive and 144 nm under the DCA.",
    ("ch3-triangle-errors", "triangles"):
        "Tracking error of 5 Hz triangles of 4, 8 and 20 um, % of the range, after an affine fit of the "
        "reference. Look at the peaks: the thesis gives 3.35/5.02/7.18 % (voltage) and 0.76/0.52/0.64 % (DCA).",
    ("ch3-charge-displacement", "loops"):
        "Displacement against measured charge under the DCA at 1, 20, 100 and 500 Hz, both normalised. Look at "
        "the loops opening as the frequency rises: a phase lag that the thesis sees above about 100 Hz.",
    ("ch4-fuzzy-orders", "free_runs"):
        "Free runs of the fuzzy NARX models on the validation signal, by output order, with and without extrema, "
        "against the measured displacement. Look at the runs without extrema drifting away from the measurement.",
    ("ch4-fuzzy-orders", "error_vs_horizon"):
        "RMSE against the prediction horizon (measured output fed back every h samples): h = 1 is the one-step "
        "error, the longest horizon the free run. Look at how much error accumulates between the two.",
    ("ch4-hybrid-velocity", "mae_vs_n"):
        "MAE of the hybrid velocity method against N, twin and thesis (ch4.3 Table 1), with the fuzzy model "
        "alone as a level. Look at where each curve has its minimum (the thesis's optimal N).",
    ("ch4-hybrid-velocity", "cut_vs_accumulated_error"):
        "Cut of the MAE by the hybrid method against the accumulated share of the free-run error, over a sweep "
        "of the consequent cutoff; dotted lines are the thesis's cuts. Look at the cut rising with the share.",
}


def caption(exp_id: str, name: str) -> str:
    """The caption of one figure (a plain description when none is declared)."""
    return CAPTIONS.get((exp_id, name), f"Figure '{name}' of {exp_id}.")
