"""The closed loop of ``loop.closed_loop`` for a block of ``LANES`` batch members at once.

The single-run loop is latency-bound: each sample's chain (current -> ADC ->
drive -> DAC -> plant step -> implicit Maxwell-slip solve -> state) is serial,
so most of the core's execution units idle. Here every stage of a sample runs
over ``LANES`` members before the next stage starts: the members' chains are
independent, so the core overlaps them, and the linear network products
(C z + D u, Phi z + Gamma u, the flush of tiny states, the sensor) run with the
member index innermost, so they vectorise across members. The parts with
member-dependent control flow (ADC, DAC, amplifier clipping and their events,
the drive step, the noise, the Newton solve of the slip elements, the
strain-hysteresis plays, the current-limit re-solve) run per member with the
same scalar code as the single run.

Every member performs exactly the floating-point operations of its single run,
in the same order, so each member's trace equals ``closed_loop`` on that member
bit for bit (noise included: member j draws from its own stream, in the same
order). The block's structure must be uniform: one ``eidx`` (states, inputs,
electrodes, element counts), one drive kind, one number of plant sub-steps, one
ADC timing, one source mode and one controller period; numeric values may
differ per member.

Layouts (one block; ``W = LANES``): member-innermost ``[..., W]`` for the network
and per-member scalars (``PhiT (nz, nz, W)``, ``GamT (nu, nz, W)``, ``CrT (nz, ny, W)``,
``DrT (nu, ny, W)``, ``z (nz, W)``, ``u (nu, W)``, ``xs (3, W)``, ``elec (N_EL, W)``,
``signs, hmax, htheta, shfrac, isens (E, W)``, ``phis (4, W)``, ``gams (2, W)``,
``ref (n, W)``, ``rec (rows, ncols, W)``, ``ev_* (N_EV, W)``); member-major
``[W, ...]`` for what the scalar per-member code reads contiguously
(``hk, hf, hfk, hs, hs_next (W, E, nh)``, ``shr, shw, shs (W, E, nsh)``,
``dstate (W, nds)``, ``dparams (W, ndp)``, ``dout (W, 5)``, ``rng_s (W, 4)``, ``rng_c (W, 2)``).
"""
import numpy as np
from numba import njit, prange

from ..drive.dispatch import drive_step
from ..plant.electronics import (EL_ADC_GAIN, EL_ADC_GAIN_NOM, EL_ADC_LSB, EL_ADC_NOISE,
                                 EL_ADC_OFFSET, EL_ADC_RANGE, EL_AMP_NOISE, EL_AVG_ALPHA,
                                 EL_CURRENT_MODE, EL_DAC_LSB, EL_DAC_RANGE, EL_GAIN, EL_IAVG,
                                 EL_IN_HI, EL_IN_LO, EL_IPEAK, EL_NEAR_RAIL, EL_NSUB,
                                 EL_RAIL_HI, EL_RAIL_LO, EL_RT, EL_SEN_NOISE,
                                 EL_SEN_RES, EL_SENSE_E, EL_TIMING, EL_TS, EV_ADC_CLIP,
                                 EV_AMP_INPUT, EV_CURRENT_AVG, EV_CURRENT_PEAK, EV_DAC_CLIP,
                                 EV_DRIVE_SAT, EV_NEAR_RAIL, EV_RAIL, REC_AUX, REC_CURRENT, REC_DAC, REC_QCORE,
                                 REC_QDEL, REC_REF, REC_VAMP, REC_VPIEZO, REC_VS, REC_VS_MEAS,
                                 REC_VSENSE, REC_X, REC_XSENSOR, N_REC_BASE)
from ..plant.hysteresis import pi_step
from ..plant.kernels import (EI_NHYST, EI_NSH, EI_Q, EI_UCMD, EI_UH2, EI_UIINJ, EI_UVH, EI_VSRC_STATE, TINY,
                             _solve_hysteresis, quantize)
from ..plant.rng import rng_normal, rng_seed

#: Members per block (the vector width the member-innermost loops are written for).
LANES = 8

# scalar rows of the scratch array (one value per lane), then the per-electrode and per-output rows
(_VS_NOW, _DISP, _DAC, _AMP_IN, _V_AMP, _I_NOW, _QCORE, _LIVE) = range(8)
_N_SCALAR_ROWS = 8


def lane_work_rows(nz: int, n_electrodes: int, ny: int, n_modes: int) -> int:
    """Rows (of ``LANES`` floats) of the scratch array :func:`lane_loop` needs."""
    return _N_SCALAR_ROWS + nz + ny + 7 * n_electrodes + N_REC_BASE + n_modes


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _event(ev_count, ev_first, ev_extreme, kind, j, t, value):
    if ev_count[kind, j] == 0:
        ev_first[kind, j] = t
    ev_count[kind, j] += 1
    if abs(value) > abs(ev_extreme[kind, j]):
        ev_extreme[kind, j] = value


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _clip(v, lo, hi, ev_count, ev_first, ev_extreme, kind, j, t):
    if v > hi:
        _event(ev_count, ev_first, ev_extreme, kind, j, t, v)
        return hi
    if v < lo:
        _event(ev_count, ev_first, ev_extreme, kind, j, t, v)
        return lo
    return v


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _adc(vs_true, elec, j, ev_count, ev_first, ev_extreme, t, noisy, rng_s, rng_c):
    v = vs_true * elec[EL_ADC_GAIN, j] + elec[EL_ADC_OFFSET, j]
    if noisy and elec[EL_ADC_NOISE, j] > 0.0:
        v += elec[EL_ADC_NOISE, j] * rng_normal(rng_s[j], rng_c[j])
    r = elec[EL_ADC_RANGE, j]
    v = _clip(v, -r, r, ev_count, ev_first, ev_extreme, EV_ADC_CLIP, j, t)
    return quantize(v, elec[EL_ADC_LSB, j]) * (1.0 / elec[EL_ADC_GAIN_NOM, j])


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _outputs_lanes(CT, DT, z, u, w, row0, nrow):
    """w[row0 + r, :] = C z + D u for every lane (rows r < nrow of the transposed CT, DT)."""
    nz = z.shape[0]
    nu = u.shape[0]
    for r in range(nrow):
        o = row0 + r
        for j in range(LANES):
            w[o, j] = 0.0
        for c in range(nz):
            for j in range(LANES):
                w[o, j] += CT[c, r, j] * z[c, j]
        for c in range(nu):
            for j in range(LANES):
                w[o, j] += DT[c, r, j] * u[c, j]


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _outputs_lane(CT, DT, z, u, w, row0, nrow, j):
    """As :func:`_outputs_lanes` for lane ``j`` only (the same operations in the same order)."""
    for r in range(nrow):
        acc = 0.0
        for c in range(z.shape[0]):
            acc += CT[c, r, j] * z[c, j]
        for c in range(u.shape[0]):
            acc += DT[c, r, j] * u[c, j]
        w[row0 + r, j] = acc


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _pre_lane(eidx, shr, shw, shs, shfrac, z, u, vh_prev, j):
    """Step 1 of ``plant_substep`` for lane j: keep v_h, zero its input, advance the strain plays."""
    for e in range(eidx.shape[0]):
        vh_prev[e, j] = u[eidx[e, EI_UVH], j]
        u[eidx[e, EI_UVH], j] = 0.0
        nsh = eidx[e, EI_NSH]
        if nsh > 0:
            q0 = z[eidx[e, EI_Q], j]
            u[eidx[e, EI_UH2], j] = shfrac[e, j] * (pi_step(q0, shr[j, e, :nsh], shw[j, e, :nsh], shs[j, e, :nsh]) - q0)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _slip_lane(GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, z, u, znew, hslope, vh_prev, j):
    """Step 3 of ``plant_substep`` for lane j: the implicit Maxwell-slip solve of every electrode."""
    nz = z.shape[0]
    for e in range(eidx.shape[0]):
        nh = eidx[e, EI_NHYST]
        if nh == 0:
            continue
        iq = eidx[e, EI_Q]
        ivh = eidx[e, EI_UVH]
        th = htheta[e, j]
        g = GamT[ivh, iq, j]
        vh0 = vh_prev[e, j]
        q, vh, slope = _solve_hysteresis(znew[iq, j] + (1.0 - th) * g * vh0, th * g, hk[j, e, :nh], hf[j, e, :nh],
                                         hfk[j, e, :nh], hs[j, e, :nh], hs_next[j, e, :nh], hmax[e, j], z[iq, j],
                                         vh0, hslope[e, j])
        hslope[e, j] = slope
        vmean = (1.0 - th) * vh0 + th * vh
        for r in range(nz):
            znew[r, j] = znew[r, j] + GamT[ivh, r, j] * vmean
        u[ivh, j] = vh


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _substep_lanes(PhiT, GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw, shs, shfrac, z, u, znew,
                   hslope, vh_prev):
    """``plant_substep`` for every lane: the network product runs member-innermost."""
    for j in range(LANES):
        _pre_lane(eidx, shr, shw, shs, shfrac, z, u, vh_prev, j)
    _outputs_lanes(PhiT, GamT, z, u, znew, 0, z.shape[0])  # Phi z + Gamma u, the same product
    for j in range(LANES):
        _slip_lane(GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, z, u, znew, hslope, vh_prev, j)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _substep_lane(PhiT, GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw, shs, shfrac, z, u, znew,
                  hslope, vh_prev, j):
    """``plant_substep`` for lane ``j`` only (the re-solve of a current-limited step)."""
    _pre_lane(eidx, shr, shw, shs, shfrac, z, u, vh_prev, j)
    _outputs_lane(PhiT, GamT, z, u, znew, 0, z.shape[0], j)  # Phi z + Gamma u for lane j
    _slip_lane(GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, z, u, znew, hslope, vh_prev, j)


@njit(cache=True, _nrt=False, error_model="numpy")
def lane_loop(ref, kind, dstate, dparams, PhiT, GamT, CrT, DrT, eidx, signs, hk, hf, hfk, hs, hs_next, hmax, htheta,
              shr, shw, shs, shfrac, isens, elec, phis, gams, xs, z, u, seeds, rec, ev_count, ev_first, ev_extreme,
              w, dout, rng_s, rng_c, rec_src, rec_stride):
    """Run ``closed_loop`` on the ``LANES`` members of one block (layouts in the module docstring).

    ``seeds`` (int64, one per lane): all < 0 switches every noise source off, otherwise lane j's
    generator is seeded with ``seeds[j]``. ``w`` is scratch of ``lane_work_rows(...)`` rows.
    The structural values (sub-steps, ADC timing, source mode, sensing electrode, period) are
    read from lane 0; the caller guarantees they are the same in every lane.
    """
    noisy = seeds[0] >= 0
    if noisy:
        for j in range(LANES):
            rng_seed(rng_s[j], rng_c[j], seeds[j])
    n_samples = ref.shape[0]
    ts = elec[EL_TS, 0]
    nsub = int(elec[EL_NSUB, 0])
    E = eidx.shape[0]
    se = int(elec[EL_SENSE_E, 0])
    current_mode = elec[EL_CURRENT_MODE, 0] > 0.0
    after_update = elec[EL_TIMING, 0] > 0.0
    nz = z.shape[0]
    ny = CrT.shape[1]
    n_modes = ny - E - 3
    y_vpz = E
    y_qint = E + 2
    y_x = E + 3
    ZN = _N_SCALAR_ROWS
    Y = ZN + nz
    YI = Y + ny
    AVG = YI + E
    LIM = AVG + E
    HSL = LIM + E
    VHP = HSL + E
    YI0 = VHP + E
    YI0O = YI0 + E
    REC = YI0O + E
    znew = w[ZN:ZN + nz]
    y = w[Y:Y + ny]
    yi = w[YI:YI + E]
    avg = w[AVG:AVG + E]
    lim = w[LIM:LIM + E]
    hslope = w[HSL:HSL + E]
    vh_prev = w[VHP:VHP + E]
    yi0 = w[YI0:YI0 + E]
    recv = w[REC:REC + N_REC_BASE + n_modes]
    for e in range(E):
        for j in range(LANES):
            avg[e, j] = 0.0
            lim[e, j] = elec[EL_IPEAK, j]
            hslope[e, j] = 0.0
    row = 0  # the row of rec written next, and the samples until then
    rec_due = 0
    for n in range(n_samples):
        t = n * ts
        _outputs_lanes(CrT, DrT, z, u, w, Y, ny)
        for j in range(LANES):
            i_now = y[se, j]
            w[_I_NOW, j] = i_now
            w[_QCORE, j] = z[eidx[se, EI_Q], j]
            w[_V_AMP, j] = 0.0
            w[_VS_NOW, j] = _adc(i_now * elec[EL_RT, j], elec, j, ev_count, ev_first, ev_extreme, t, noisy,
                                 rng_s, rng_c)
            disp = xs[0, j]
            sen_noise = elec[EL_SEN_NOISE, j] if noisy else 0.0
            if sen_noise > 0.0:
                disp += sen_noise * rng_normal(rng_s[j], rng_c[j])
            disp = quantize(disp, elec[EL_SEN_RES, j])
            w[_DISP, j] = disp
            dout[j, 4] = 0.0
            drive_step(kind, dstate[j], dparams[j], ref[n, j], xs[2, j] if after_update else w[_VS_NOW, j], disp, t,
                       dout[j])
            if dout[j, 4] != 0.0:
                _event(ev_count, ev_first, ev_extreme, EV_DRIVE_SAT, j, t, dout[j, 0])
            r = elec[EL_DAC_RANGE, j]
            dac = quantize(_clip(dout[j, 0], -r, r, ev_count, ev_first, ev_extreme, EV_DAC_CLIP, j, t),
                           elec[EL_DAC_LSB, j])
            w[_DAC, j] = dac
            amp_in = _clip(dac, elec[EL_IN_LO, j], elec[EL_IN_HI, j], ev_count, ev_first, ev_extreme, EV_AMP_INPUT,
                           j, t)
            gain = elec[EL_GAIN, j]
            rail_lo = elec[EL_RAIL_LO, j]
            rail_hi = elec[EL_RAIL_HI, j]
            amp_noise = elec[EL_AMP_NOISE, j] / gain if noisy else 0.0
            for e in range(E):
                cmd = signs[e, j] * amp_in
                if amp_noise > 0.0:
                    cmd += amp_noise * rng_normal(rng_s[j], rng_c[j])
                if eidx[e, EI_VSRC_STATE] < 0 and not current_mode:
                    cmd = _clip(cmd * gain, rail_lo, rail_hi, ev_count, ev_first, ev_extreme, EV_RAIL, j, t) * (1.0 / gain)
                u[eidx[e, EI_UCMD], j] = cmd
                if current_mode:
                    iinj = signs[e, j] * dout[j, 1]
                    if abs(iinj) > lim[e, j]:
                        _event(ev_count, ev_first, ev_extreme,
                               EV_CURRENT_PEAK if avg[e, j] <= elec[EL_IAVG, j] else EV_CURRENT_AVG, j, t, iinj)
                        iinj = lim[e, j] if iinj > 0 else -lim[e, j]
                    v_out = y[y_vpz, j] + signs[e, j] * dout[j, 2] if e == se else signs[e, j] * dout[j, 2]
                    if (v_out >= rail_hi and iinj > 0.0) or (v_out <= rail_lo and iinj < 0.0):
                        _event(ev_count, ev_first, ev_extreme, EV_RAIL, j, t, v_out)
                        iinj = 0.0
                    u[eidx[e, EI_UIINJ], j] = iinj
        for s in range(nsub):
            _substep_lanes(PhiT, GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw, shs, shfrac, z, u,
                           znew, hslope, vh_prev)
            _outputs_lanes(CrT, DrT, znew, u, w, YI, E)
            if not current_mode:
                for j in range(LANES):
                    w[_LIVE, j] = 1.0
                for _ in range(4):
                    n_live = 0
                    for j in range(LANES):
                        if w[_LIVE, j] == 0.0:
                            continue
                        over = False
                        for e in range(E):
                            if abs(yi[e, j]) > lim[e, j] * (1.0 + 1e-9):
                                over = True
                                _event(ev_count, ev_first, ev_extreme,
                                       EV_CURRENT_PEAK if avg[e, j] <= elec[EL_IAVG, j] else EV_CURRENT_AVG, j, t,
                                       yi[e, j])
                                target = lim[e, j] if yi[e, j] > 0 else -lim[e, j]
                                u[eidx[e, EI_UCMD], j] += (target - yi[e, j]) / isens[e, j]
                        if over:
                            n_live += 1
                            _substep_lane(PhiT, GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw, shs,
                                          shfrac, z, u, znew, hslope, vh_prev, j)
                            _outputs_lane(CrT, DrT, znew, u, w, YI, E, j)
                        else:
                            w[_LIVE, j] = 0.0
                    if n_live == 0:
                        break
            if s == 0 and after_update:
                for j in range(LANES):
                    for e in range(E):
                        yi0[e, j] = u[eidx[e, EI_UVH], j]
                        u[eidx[e, EI_UVH], j] = vh_prev[e, j]
                    _outputs_lane(CrT, DrT, z, u, w, YI0O, E, j)
                    for e in range(E):
                        u[eidx[e, EI_UVH], j] = yi0[e, j]
                    xs[2, j] = _adc(w[YI0O + se, j] * elec[EL_RT, j], elec, j, ev_count, ev_first, ev_extreme, t,
                                    noisy, rng_s, rng_c)
            if s == 0:
                for j in range(LANES):
                    if current_mode:
                        w[_V_AMP, j] = y[y_vpz, j] + signs[se, j] * dout[j, 2]
                    elif eidx[se, EI_VSRC_STATE] >= 0:
                        w[_V_AMP, j] = z[eidx[se, EI_VSRC_STATE], j]
                    else:
                        w[_V_AMP, j] = elec[EL_GAIN, j] * u[eidx[se, EI_UCMD], j]
            # commit: the trial's slider positions, znew into z with tiny values flushed
            for j in range(LANES):
                for e in range(E):
                    for i in range(eidx[e, EI_NHYST]):
                        hs[j, e, i] = hs_next[j, e, i]
            for r in range(nz):
                for j in range(LANES):
                    v = znew[r, j]
                    z[r, j] = v if abs(v) > TINY else 0.0
            for j in range(LANES):
                for e in range(E):
                    iv = eidx[e, EI_VSRC_STATE]
                    if iv >= 0 and not current_mode:
                        if z[iv, j] > elec[EL_RAIL_HI, j]:
                            _event(ev_count, ev_first, ev_extreme, EV_RAIL, j, t, z[iv, j])
                            z[iv, j] = elec[EL_RAIL_HI, j]
                        elif z[iv, j] < elec[EL_RAIL_LO, j]:
                            _event(ev_count, ev_first, ev_extreme, EV_RAIL, j, t, z[iv, j])
                            z[iv, j] = elec[EL_RAIL_LO, j]
                    avg[e, j] += elec[EL_AVG_ALPHA, j] * (abs(yi[e, j]) - avg[e, j])
                    lim[e, j] = elec[EL_IPEAK, j] if avg[e, j] <= elec[EL_IAVG, j] else elec[EL_IAVG, j]
        for j in range(LANES):
            rail_lo = elec[EL_RAIL_LO, j]
            rail_hi = elec[EL_RAIL_HI, j]
            near_hi = rail_hi - (1.0 - elec[EL_NEAR_RAIL, j]) * (rail_hi - rail_lo)
            near_lo = rail_lo + (1.0 - elec[EL_NEAR_RAIL, j]) * (rail_hi - rail_lo)
            v_amp = w[_V_AMP, j]
            if v_amp > near_hi or v_amp < near_lo:
                _event(ev_count, ev_first, ev_extreme, EV_NEAR_RAIL, j, t, v_amp)
        if rec_due == 0:
            for j in range(LANES):
                i_now = w[_I_NOW, j]
                recv[REC_REF, j] = ref[n, j]
                recv[REC_DAC, j] = w[_DAC, j]
                recv[REC_VAMP, j] = w[_V_AMP, j]
                recv[REC_VPIEZO, j] = y[y_vpz, j]
                recv[REC_CURRENT, j] = i_now
                recv[REC_VS, j] = i_now * elec[EL_RT, j]
                recv[REC_VS_MEAS, j] = w[_VS_NOW, j]
                recv[REC_QCORE, j] = w[_QCORE, j]
                recv[REC_QDEL, j] = y[y_qint, j]
                recv[REC_X, j] = y[y_x, j]
                recv[REC_XSENSOR, j] = w[_DISP, j]
                recv[REC_AUX, j] = dout[j, 3]
                recv[REC_VSENSE, j] = dout[j, 2]
                for m in range(n_modes):
                    recv[N_REC_BASE + m, j] = y[y_x + m, j]
            for k in range(rec_src.shape[0]):
                src = rec_src[k]
                for j in range(LANES):
                    rec[row, k, j] = recv[src, j]
            row += 1
            rec_due = rec_stride
        rec_due -= 1
        # the sensor's second-order low-pass (kernels.sensor_step, member-innermost)
        for j in range(LANES):
            x_true = y[y_x, j]
            a0 = phis[0, j] * xs[0, j] + phis[1, j] * xs[1, j] + gams[0, j] * x_true
            a1 = phis[2, j] * xs[0, j] + phis[3, j] * xs[1, j] + gams[1, j] * x_true
            xs[0, j] = a0 if abs(a0) > TINY else 0.0
            xs[1, j] = a1 if abs(a1) > TINY else 0.0


@njit(cache=True, parallel=True)
def lanes_batch(ref, kind, dstate, dparams, PhiT, GamT, CrT, DrT, eidx, signs, hk, hf, hfk, hs, hs_next, hmax, htheta,
                shr, shw, shs, shfrac, isens, elec, phis, gams, xs, z, u, seeds, rec, ev_count, ev_first, ev_extreme,
                w, dout, rng_s, rng_c, rec_src, rec_stride):
    """:func:`lane_loop` over every block (the leading axis of each array), blocks spread across threads."""
    for b in prange(ref.shape[0]):
        lane_loop(ref[b], kind, dstate[b], dparams[b], PhiT[b], GamT[b], CrT[b], DrT[b], eidx, signs[b], hk[b], hf[b],
                  hfk[b], hs[b], hs_next[b], hmax[b], htheta[b], shr[b], shw[b], shs[b], shfrac[b], isens[b], elec[b],
                  phis[b], gams[b], xs[b], z[b], u[b], seeds[b], rec[b], ev_count[b], ev_first[b], ev_extreme[b],
                  w[b], dout[b], rng_s[b], rng_c[b], rec_src, rec_stride)


def to_lanes(a: np.ndarray, member_axis_last: bool, width: int = LANES) -> np.ndarray:
    """Stacked per-member array (B, ...) with B a multiple of ``width`` -> blocks (B/width, ..., width) or
    (B/width, width, ...)."""
    B = a.shape[0]
    blocks = a.reshape((B // width, width) + a.shape[1:])
    if member_axis_last:
        blocks = np.moveaxis(blocks, 1, -1)
    return np.ascontiguousarray(blocks)


def from_lanes(a: np.ndarray) -> np.ndarray:
    """Blocks (nb, ..., width) -> per-member (nb * width, ...)."""
    m = np.moveaxis(a, -1, 1)
    return np.ascontiguousarray(m.reshape((m.shape[0] * m.shape[1],) + m.shape[2:]))
