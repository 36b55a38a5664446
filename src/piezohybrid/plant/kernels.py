"""Compiled step of the twin's plant: exact linear network plus implicit hysteresis.

Each plant step advances the zero-order-hold network (``network.py``) by one
sub-step h: z+ = Phi z + Gamma u. The Maxwell-slip hysteresis voltage v_h of
each electrode (a function of its core charge) enters as (1 - theta) v_h0 + theta v_h1,
its values at the start and the end of the step, the end value solved implicitly:
q = q_free + g ((1 - theta) v_h0 + theta v_h(q)), g = Gamma[q, v_h] < 0, which has a
unique root because v_h is non-decreasing in q. theta is 1/2 (trapezoidal, second
order) unless the step is stiff against the slip elements' elastance, where the
trapezoidal rule would ring at the Nyquist frequency; ``twin.compile`` then raises
theta just enough to damp that parasitic mode to 5 % per step (see ``hysteresis_theta``). The root is found by a
bracketed Newton iteration on the piecewise-linear operator. The strain
hysteresis h2 (a play-type PI on q) is explicit: it only drives the mechanics.

Index table ``eidx`` (one row per electrode, int64), columns ``EI_*``: state
index of the core charge, input indices (command, v_h, h2, injected current),
output rows (current, terminal voltage, source voltage, charge, delivered
charge, series-capacitor voltage), the amplifier state index (-1 if static),
and the numbers of Maxwell-slip elements and strain-hysteresis operators.
"""
import numpy as np
from numba import njit

from .hysteresis import maxwell_slip_trial_next, pi_step
from .stages import (TINY, flush, quantize, sensor_lowpass, slip_converged, slip_first_guess, theta_free_charge,
                     theta_mean)

__all__ = ["TINY", "quantize", "outputs", "plant_substep", "plant_commit", "sensor_step", "newton_finish",
           "slip_offsets"]

# columns of eidx
EI_Q, EI_UCMD, EI_UVH, EI_UH2, EI_UIINJ, EI_ROW_I, EI_ROW_VPZ, EI_ROW_VSRC, EI_ROW_Q, EI_ROW_QINT, \
    EI_ROW_VCSER, EI_VSRC_STATE, EI_NHYST, EI_NSH = range(14)
N_EI = 14


def slip_offsets(hk: np.ndarray, hf: np.ndarray) -> np.ndarray:
    """``hf / hk`` element by element [C]: the slider offset of a slipping element (0 where hk = 0)."""
    hk = np.asarray(hk, dtype=float)
    hf = np.asarray(hf, dtype=float)
    out = np.zeros(np.broadcast(hk, hf).shape)
    np.divide(hf, hk, out=out, where=hk != 0.0)
    return out


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def outputs(CT, DT, z, u, y):
    """y = C z + D u with C, D stored transposed (CT[c, r]); one register accumulator per row."""
    for r in range(y.shape[0]):
        acc = 0.0
        for c in range(z.shape[0]):
            acc += CT[c, r] * z[c]
        for c in range(u.shape[0]):
            acc += DT[c, r] * u[c]
        y[r] = acc


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _solve_hysteresis(q_free, g, elements, hmax, previous):
    """Root of q = q_free + g * H(q) for the Maxwell-slip H (g <= 0). Returns (q, v_h, dv_h/dq).

    ``elements`` = (k, f, fk, s, s_next): the elements' elastances [V/C], break-away voltages [V],
    f / k [C], slider positions [C] and the array that receives the positions at the returned charge;
    ``previous`` = (q_prev, v_prev, slope_prev) of the previous step [C, V, V/C]. The first guess linearises H about the previous step (value ``v_prev``, slope
    ``slope_prev`` at ``q_prev``); it is exact unless an element changes between
    elastic and slipping within the step, so one trial evaluation usually
    confirms it. Otherwise a bracketed Newton iteration on the piecewise-linear H finishes.
    """
    k, f, fk, s, s_next = elements
    q_prev, v_prev, slope_prev = previous
    if k.shape[0] == 0:
        return q_free, 0.0, 0.0
    if g == 0.0:  # the charge does not depend on v_h (current source without a leakage path)
        v, dv = maxwell_slip_trial_next(q_free, k, f, fk, s, s_next)
        return q_free, v, dv
    q = slip_first_guess(q_free, g, v_prev, slope_prev, q_prev)
    v, dv = maxwell_slip_trial_next(q, k, f, fk, s, s_next)
    r = q - q_free - g * v
    if slip_converged(r, q, q_free):
        return q, v, dv
    return newton_finish(q_free, g, (q_free + g * hmax, q_free - g * hmax), (q, r, v, dv), elements)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def newton_finish(q_free, g, bracket, trial, elements):
    """The bracketed Newton iterations of :func:`_solve_hysteresis` after a first trial that failed.

    ``bracket`` = (lo, hi) [C]; ``trial`` = (q, r, v, dv): the trial charge [C], its residual [C], the
    slip voltage [V] and slope [V/C] there; ``elements`` as for :func:`_solve_hysteresis`. At most 59
    more trials (60 with the first); if none converges, the last Newton step is returned with the last
    trial's ``v, dv``.
    """
    lo, hi = bracket
    q, r, v, dv = trial
    k, f, fk, s, s_next = elements
    for _ in range(59):
        q, lo, hi = _newton_step(q, r, g, dv, lo, hi)
        v, dv = maxwell_slip_trial_next(q, k, f, fk, s, s_next)
        r = q - q_free - g * v
        if slip_converged(r, q, q_free):
            return q, v, dv
    q, lo, hi = _newton_step(q, r, g, dv, lo, hi)
    return q, v, dv


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _newton_step(q, r, g, dv, lo, hi):
    """Shrink the bracket by the failed trial at ``q`` and take the Newton step, bisecting if it leaves it."""
    if r > 0.0:
        hi = q
    else:
        lo = q
    qn = q - r / (1.0 - g * dv)
    if qn <= lo or qn >= hi:
        qn = 0.5 * (lo + hi)
    return qn, lo, hi


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def plant_substep(p, st, hs_next, znew, qsol, hslope, vh_prev):
    """Trial step: advance the plant state ``st.z`` by one sub-step into ``znew``.

    ``p``: the plant's arrays (``plant.compiled.PlantArrays``); ``st``: its state
    (``PlantState``: z, u, hs, shs). ``u`` holds the inputs (commands, injected currents, external forces); the
    v_h and h2 entries are written here. The hysteresis sliders are not moved
    (``hs`` untouched) and ``z`` is not changed: call :func:`plant_commit` to
    accept the step. The strain-hysteresis plays are advanced (idempotent for a
    repeated trial from the same state). ``qsol`` receives each electrode's solved charge;
    ``hslope`` holds each electrode's hysteresis slope dv_h/dq, the first guess of the next step;
    ``vh_prev`` is scratch (the v_h of the previous step); ``hs_next`` (shape of ``hs``)
    receives the slider positions of the trial; ``hfk`` is ``hf / hk`` (see :func:`slip_offsets`).
    """
    PhiT, GamT, eidx, htheta = p.PhiT, p.GamT, p.eidx, p.htheta
    z, u, hs, shs = st.z, st.u, st.hs, st.shs
    E = eidx.shape[0]
    for e in range(E):
        vh_prev[e] = u[eidx[e, EI_UVH]]
        u[eidx[e, EI_UVH]] = 0.0
        nsh = eidx[e, EI_NSH]
        if nsh > 0:
            q0 = z[eidx[e, EI_Q]]
            u[eidx[e, EI_UH2]] = p.shfrac[e] * (pi_step(q0, p.shr[e, :nsh], p.shw[e, :nsh], shs[e, :nsh]) - q0)
    outputs(PhiT, GamT, z, u, znew)  # znew = Phi z + Gamma u: the output product on the state matrices
    for e in range(E):
        nh = eidx[e, EI_NHYST]
        iq = eidx[e, EI_Q]
        if nh == 0:
            qsol[e] = znew[iq]
            continue
        ivh = eidx[e, EI_UVH]
        # theta method in v_h: the network sees (1 - theta) v_h0 + theta v_h1 over the step
        th = htheta[e]
        vh0 = vh_prev[e]
        q_free, gg = theta_free_charge(znew[iq], th, GamT[ivh, iq], vh0)
        q, vh, slope = _solve_hysteresis(q_free, gg, (p.hk[e, :nh], p.hf[e, :nh], p.hfk[e, :nh], hs[e, :nh],
                                                      hs_next[e, :nh]), p.hmax[e], (z[iq], vh0, hslope[e]))
        hslope[e] = slope
        vmean = theta_mean(th, vh0, vh)
        for r in range(z.shape[0]):
            znew[r] = znew[r] + GamT[ivh, r] * vmean
        u[ivh] = vh
        qsol[e] = q


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def plant_commit(eidx, hs, hs_next, z, znew):
    """Accept a trial step: take the trial's slider positions and copy znew into z."""
    for e in range(eidx.shape[0]):
        for i in range(eidx[e, EI_NHYST]):
            hs[e, i] = hs_next[e, i]
    for r in range(z.shape[0]):
        z[r] = flush(znew[r])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def sensor_step(phis, gams, xs, x_true):
    """Advance the displacement sensor's second-order low-pass (exact ZOH) and return its output [m]."""
    xs[0], xs[1] = sensor_lowpass(xs[0], xs[1], x_true, (phis[0], phis[1], phis[2], phis[3]), (gams[0], gams[1]))
    return xs[0]
