"""The compiled closed loop: ADC -> drive step -> DAC -> amplifier -> plant sub-steps -> sensor.

One call runs a whole simulation with no Python call per sample. Per
controller sample n (time t_n = n Ts):

1. measure: the sensing voltage V_s = R_T i (ADC: channel gain, offset, noise,
   clipping, quantisation) and the displacement sensor (low-pass, noise,
   resolution), sampled at the end of the previous interval; with
   ``EL_TIMING = TIMING_AFTER_UPDATE`` the V_s sample is taken just after the
   DAC update (with the command finally applied) and used at the next sample
   (the timing of thesis ch3 eqs 7-8); it is kept in ``xs[2]`` so a run can be continued;
2. the drive computes the DAC voltage (or, for current-source drives, the load current);
3. DAC range and resolution, amplifier input range, output noise and rails;
4. the plant advances ``nsub`` exact sub-steps; a step whose current would
   exceed the amplifier's peak (or, once the running average exceeds it, the
   average) limit is re-solved with the command that meets the limit (up to
   four corrections, for the slip elements make the current non-linear in the command);
5. the row n of ``rec`` is written with the state at t_n and the command applied over [t_n, t_n+1).

Every clamp is counted in ``ev_count`` with the time of its first occurrence
(``ev_first``) and the most extreme value it met (``ev_extreme``).
"""
from numba import njit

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
from ..plant.rng import rng_normal, rng_seed
from ..plant.kernels import (EI_Q, EI_UCMD, EI_UIINJ, EI_UVH, EI_VSRC_STATE, outputs, plant_commit,
                             plant_substep, quantize, sensor_step)


def work_size(nz: int, n_electrodes: int, ny: int) -> int:
    """Length of the scratch array :func:`closed_loop` needs."""
    return nz + 8 * n_electrodes + 5 + 2 * ny + N_REC_BASE


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _event(ev_count, ev_first, ev_extreme, kind, t, value):
    if ev_count[kind] == 0:
        ev_first[kind] = t
    ev_count[kind] += 1
    if abs(value) > abs(ev_extreme[kind]):
        ev_extreme[kind] = value


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _clip(v, lo, hi, ev_count, ev_first, ev_extreme, kind, t):
    if v > hi:
        _event(ev_count, ev_first, ev_extreme, kind, t, v)
        return hi
    if v < lo:
        _event(ev_count, ev_first, ev_extreme, kind, t, v)
        return lo
    return v


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _adc(vs_true, elec, ev_count, ev_first, ev_extreme, t, noisy, rng_s, rng_c):
    v = vs_true * elec[EL_ADC_GAIN] + elec[EL_ADC_OFFSET]
    if noisy and elec[EL_ADC_NOISE] > 0.0:
        v += elec[EL_ADC_NOISE] * rng_normal(rng_s, rng_c)
    r = elec[EL_ADC_RANGE]
    v = _clip(v, -r, r, ev_count, ev_first, ev_extreme, EV_ADC_CLIP, t)
    return quantize(v, elec[EL_ADC_LSB]) * (1.0 / elec[EL_ADC_GAIN_NOM])


@njit(cache=True, _nrt=False, error_model="numpy")
def closed_loop(ref, kind, dstate, dparams, PhiT, GamT, CrT, DrT, CiT, DiT, eidx, signs, hk, hf, hfk, hs, hs_next, hmax,
                htheta,
                shr, shw, shs, shfrac, isens, elec, phis, gams, xs, z, u, seed, rec,
                ev_count, ev_first, ev_extreme, work, rng_s, rng_c, rec_src, rec_stride=1):
    """Run the closed loop over ``ref`` (one reference sample per controller sample).

    Arrays are built by ``Twin.compile`` and the drive's params functions; the
    state arrays (``dstate``, ``hs``, ``shs``, ``xs``, ``z``, ``u``) are updated in
    place and hold the final state on return, so a run can be continued.
    ``CrT``/``DrT`` are the transposed reduced output matrices (rows: the current
    of each electrode, then terminal voltage, source voltage and delivered charge
    of the sensing electrode, then each mode's displacement).
    ``rec_src`` selects the recorded signals: column k of ``rec`` is internal signal
    ``rec_src[k]`` (``REC_*``, then the modes); ``arange`` records everything.
    ``rec_stride`` writes one row of ``rec`` every that many samples (row n // stride).
    ``seed`` < 0 disables every noise source; otherwise the generator state
    (``rng_s`` uint64[4], ``rng_c`` float64[2], see ``plant.rng``) is seeded with it. ``rec`` has one row per sample,
    columns ``REC_*`` then the displacement of every mechanical mode.
    ``CiT``/``DiT`` are the first E columns of ``CrT``/``DrT`` (the currents), contiguous.
    ``work`` is a scratch array of at least ``work_size(nz, E, ny)`` floats (see
    :func:`work_size`); the kernel runs without reference counting (``_nrt=False``),
    so it allocates nothing and every array it uses is passed in.
    """
    noisy = seed >= 0
    if noisy:
        rng_seed(rng_s, rng_c, seed)
    n_samples = ref.shape[0]
    ts = elec[EL_TS]
    nsub = int(elec[EL_NSUB])
    E = eidx.shape[0]
    se = int(elec[EL_SENSE_E])
    y_vpz = E
    y_qint = E + 2
    y_x = E + 3
    current_mode = elec[EL_CURRENT_MODE] > 0.0
    after_update = elec[EL_TIMING] > 0.0
    gain = elec[EL_GAIN]
    rail_lo = elec[EL_RAIL_LO]
    rail_hi = elec[EL_RAIL_HI]
    near_hi = rail_hi - (1.0 - elec[EL_NEAR_RAIL]) * (rail_hi - rail_lo)
    near_lo = rail_lo + (1.0 - elec[EL_NEAR_RAIL]) * (rail_hi - rail_lo)
    n_modes = CrT.shape[1] - E - 3
    rt = elec[EL_RT]
    amp_noise = elec[EL_AMP_NOISE] / gain if noisy else 0.0
    sen_noise = elec[EL_SEN_NOISE] if noisy else 0.0
    nz = z.shape[0]
    ny = CrT.shape[1]
    znew = work[0:nz]
    qsol = work[nz:nz + E]
    avg = work[nz + E:nz + 2 * E]
    lim = work[nz + 2 * E:nz + 3 * E]
    yi = work[nz + 3 * E:nz + 4 * E]
    dout = work[nz + 4 * E:nz + 4 * E + 5]
    y = work[nz + 4 * E + 5:nz + 4 * E + 5 + ny]
    hslope = work[nz + 4 * E + 5 + ny:nz + 5 * E + 5 + ny]
    vh_prev = work[nz + 5 * E + 5 + ny:nz + 6 * E + 5 + ny]
    yi0 = work[nz + 6 * E + 5 + ny:nz + 7 * E + 5 + ny]
    yi0_out = work[nz + 7 * E + 5 + ny:nz + 8 * E + 5 + ny]
    recv = work[nz + 8 * E + 5 + ny:nz + 8 * E + 5 + ny + N_REC_BASE + n_modes]
    for e in range(E):
        avg[e] = 0.0
        lim[e] = elec[EL_IPEAK]
        hslope[e] = 0.0
    # the row of rec written next, and the samples until then (an integer division per sample costs more)
    row = 0
    rec_due = 0
    iq_se = eidx[se, EI_Q]
    iv_se = eidx[se, EI_VSRC_STATE]
    icmd_se = eidx[se, EI_UCMD]
    for n in range(n_samples):
        t = n * ts
        outputs(CrT, DrT, z, u, y)
        i_now = y[se]
        q_core_now = z[iq_se]
        v_amp = 0.0
        vs_now = _adc(i_now * rt, elec, ev_count, ev_first, ev_extreme, t, noisy, rng_s, rng_c)
        disp = xs[0]
        if sen_noise > 0.0:
            disp += sen_noise * rng_normal(rng_s, rng_c)
        disp = quantize(disp, elec[EL_SEN_RES])
        dout[4] = 0.0
        drive_step(kind, dstate, dparams, ref[n], xs[2] if after_update else vs_now, disp, t, dout)
        if dout[4] != 0.0:
            _event(ev_count, ev_first, ev_extreme, EV_DRIVE_SAT, t, dout[0])
        # DAC, amplifier input range, output noise, rails (static amplifier)
        r = elec[EL_DAC_RANGE]
        dac = quantize(_clip(dout[0], -r, r, ev_count, ev_first, ev_extreme, EV_DAC_CLIP, t), elec[EL_DAC_LSB])
        amp_in = _clip(dac, elec[EL_IN_LO], elec[EL_IN_HI], ev_count, ev_first, ev_extreme, EV_AMP_INPUT, t)
        for e in range(E):
            cmd = signs[e] * amp_in
            if amp_noise > 0.0:
                cmd += amp_noise * rng_normal(rng_s, rng_c)
            if eidx[e, EI_VSRC_STATE] < 0 and not current_mode:
                cmd = _clip(cmd * gain, rail_lo, rail_hi, ev_count, ev_first, ev_extreme, EV_RAIL, t) * (1.0 / gain)
            u[eidx[e, EI_UCMD]] = cmd
            if current_mode:
                iinj = signs[e] * dout[1]
                if abs(iinj) > lim[e]:
                    _event(ev_count, ev_first, ev_extreme,
                           EV_CURRENT_PEAK if avg[e] <= elec[EL_IAVG] else EV_CURRENT_AVG, t, iinj)
                    iinj = lim[e] if iinj > 0 else -lim[e]
                v_out = y[y_vpz] + signs[e] * dout[2] if e == se else signs[e] * dout[2]
                if (v_out >= rail_hi and iinj > 0.0) or (v_out <= rail_lo and iinj < 0.0):
                    _event(ev_count, ev_first, ev_extreme, EV_RAIL, t, v_out)
                    iinj = 0.0
                u[eidx[e, EI_UIINJ]] = iinj
        # plant sub-steps; a step whose current would exceed the limit is re-solved with a lower command
        for s in range(nsub):
            plant_substep(PhiT, GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw, shs, shfrac, z, u, znew, qsol,
                          hslope, vh_prev)
            outputs(CiT, DiT, znew, u, yi)
            if not current_mode:
                for _ in range(4):
                    over = False
                    for e in range(E):
                        if abs(yi[e]) > lim[e] * (1.0 + 1e-9):
                            over = True
                            _event(ev_count, ev_first, ev_extreme,
                                   EV_CURRENT_PEAK if avg[e] <= elec[EL_IAVG] else EV_CURRENT_AVG, t, yi[e])
                            target = lim[e] if yi[e] > 0 else -lim[e]
                            u[eidx[e, EI_UCMD]] += (target - yi[e]) / isens[e]
                    if not over:
                        break
                    plant_substep(PhiT, GamT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw, shs, shfrac, z, u,
                                  znew, qsol, hslope, vh_prev)
                    outputs(CiT, DiT, znew, u, yi)
            if s == 0 and after_update:
                # V_s just after the DAC update: the state at t_n with the command finally applied
                for e in range(E):
                    yi0[e] = u[eidx[e, EI_UVH]]
                    u[eidx[e, EI_UVH]] = vh_prev[e]
                outputs(CiT, DiT, z, u, yi0_out)
                for e in range(E):
                    u[eidx[e, EI_UVH]] = yi0[e]
                xs[2] = _adc(yi0_out[se] * rt, elec, ev_count, ev_first, ev_extreme, t, noisy, rng_s, rng_c)
            if s == 0:
                # the amplifier output applied over the first sub-step (after any current limiting)
                if current_mode:
                    v_amp = y[y_vpz] + signs[se] * dout[2]
                elif iv_se >= 0:
                    v_amp = z[iv_se]
                else:
                    v_amp = gain * u[icmd_se]
            plant_commit(eidx, hs, hs_next, z, znew)
            for e in range(E):
                iv = eidx[e, EI_VSRC_STATE]
                if iv >= 0 and not current_mode:
                    if z[iv] > rail_hi:
                        _event(ev_count, ev_first, ev_extreme, EV_RAIL, t, z[iv])
                        z[iv] = rail_hi
                    elif z[iv] < rail_lo:
                        _event(ev_count, ev_first, ev_extreme, EV_RAIL, t, z[iv])
                        z[iv] = rail_lo
                avg[e] += elec[EL_AVG_ALPHA] * (abs(yi[e]) - avg[e])
                lim[e] = elec[EL_IPEAK] if avg[e] <= elec[EL_IAVG] else elec[EL_IAVG]
        if v_amp > near_hi or v_amp < near_lo:
            _event(ev_count, ev_first, ev_extreme, EV_NEAR_RAIL, t, v_amp)
        # record the state at t_n and the command held over [t_n, t_n+1)
        if rec_due == 0:
            recv[REC_REF] = ref[n]
            recv[REC_DAC] = dac
            recv[REC_VAMP] = v_amp
            recv[REC_VPIEZO] = y[y_vpz]
            recv[REC_CURRENT] = i_now
            recv[REC_VS] = i_now * rt
            recv[REC_VS_MEAS] = vs_now
            recv[REC_QCORE] = q_core_now
            recv[REC_QDEL] = y[y_qint]
            recv[REC_X] = y[y_x]
            recv[REC_XSENSOR] = disp
            recv[REC_AUX] = dout[3]
            recv[REC_VSENSE] = dout[2]
            for j in range(n_modes):
                recv[N_REC_BASE + j] = y[y_x + j]
            for k in range(rec_src.shape[0]):
                rec[row, k] = recv[rec_src[k]]
            row += 1
            rec_due = rec_stride
        rec_due -= 1
        sensor_step(phis, gams, xs, y[y_x])
