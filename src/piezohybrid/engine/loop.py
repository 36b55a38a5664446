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
from typing import NamedTuple

import numpy as np
from numba import njit

from ..drive.registry import drive_step
from ..plant.compiled import PlantArrays
from ..plant.electronics import (EL_ADC_BIAS, EL_ADC_DRIFT, EL_ADC_GAIN, EL_ADC_GAIN_NOM, EL_ADC_LSB,
                                 EL_ADC_NOISE, EL_ADC_OFFSET, EL_ADC_RANGE, EL_AMP_NOISE, EL_AVG_ALPHA,
                                 EL_DAC_LSB, EL_DAC_RANGE, EL_GAIN, EL_IAVG, EL_IN_HI, EL_IN_LO, EL_IPEAK,
                                 EL_NEAR_RAIL, EL_RAIL_HI, EL_RAIL_LO, EL_RT, EL_SEN_NOISE, EL_SEN_RES, EL_TS,
                                 EV_ADC_CLIP, EV_AMP_INPUT, EV_CURRENT_AVG, EV_CURRENT_PEAK, EV_DAC_CLIP,
                                 EV_DRIVE_SAT, EV_NEAR_RAIL, EV_RAIL, N_EV, REC_AUX, REC_CURRENT, REC_DAC,
                                 REC_QCORE, REC_QDEL, REC_REF, REC_VAMP, REC_VPIEZO, REC_VS, REC_VS_MEAS,
                                 REC_VSENSE, REC_X, REC_XSENSOR, N_REC_BASE)
from ..plant.kernels import (EI_Q, EI_UCMD, EI_UIINJ, EI_UVH, EI_VSRC_STATE, outputs, plant_commit,
                             plant_substep, sensor_step)
from ..plant.rng import rng_normal, rng_seed
from ..plant.stages import (adc_input, adc_output, clip, current_average, current_limit, dac_output,
                            near_rail_band, outside, sensor_reading, with_noise)
from .shape import is_after_update, is_current_mode, n_electrodes, n_substeps, sensing_electrode


class Scratch(NamedTuple):
    """A run's scratch space and noise: ``work`` (``work_size`` floats), ``hs_next`` (shape of the
    sliders), the generator state ``rng_s`` uint64 (4,), ``rng_c`` float64 (2,) (``plant.rng``), and
    ``seed`` (< 0: every noise source off)."""

    work: np.ndarray
    hs_next: np.ndarray
    rng_s: np.ndarray
    rng_c: np.ndarray
    seed: int


class Record(NamedTuple):
    """What a run writes: ``rec`` (rows, ncols), column k is signal ``rec_src[k]`` (``REC_*``, then the
    modes), one row every ``stride`` samples; the events' counts, first times [s] and extreme values
    (each (N_EV,), ``EV_*``)."""

    rec: np.ndarray
    rec_src: np.ndarray
    stride: int
    ev_count: np.ndarray
    ev_first: np.ndarray
    ev_extreme: np.ndarray


def work_size(nz: int, n_electrodes: int, ny: int) -> int:
    """Length of the scratch array :func:`closed_loop` needs."""
    return nz + 8 * n_electrodes + 5 + 2 * ny + N_REC_BASE


def scratch_for(plant: PlantArrays, seed: int) -> Scratch:
    """Fresh scratch space for a run of ``plant`` with noise ``seed`` (< 0: none)."""
    nz, ny = plant.CrT.shape
    return Scratch(np.zeros(work_size(nz, plant.eidx.shape[0], ny)), np.zeros_like(plant.hk),
                   np.zeros(4, dtype=np.uint64), np.zeros(2), int(seed))


def record_for(rec: np.ndarray, rec_src: np.ndarray | None = None, stride: int = 1) -> Record:
    """A record of ``rec`` (every column in order unless ``rec_src`` says otherwise) with cleared events."""
    src = np.arange(rec.shape[1], dtype=np.int64) if rec_src is None else rec_src
    return Record(rec, src, int(stride), np.zeros(N_EV, dtype=np.int64), np.zeros(N_EV), np.zeros(N_EV))


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _event(record, kind, t, value):
    """Count a limit event of ``kind`` at time ``t`` [s] with the value that crossed the limit."""
    if record.ev_count[kind] == 0:
        record.ev_first[kind] = t
    record.ev_count[kind] += 1
    if abs(value) > abs(record.ev_extreme[kind]):
        record.ev_extreme[kind] = value


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _limit(v, lo, hi, record, kind, t):
    """``v`` clipped to ``[lo, hi]``, recording an event of ``kind`` if it was outside."""
    if outside(v, lo, hi):
        _event(record, kind, t, v)
    return clip(v, lo, hi)


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _noise(sd, noisy, scratch):
    """``sd`` times a standard normal deviate if noise is on and ``sd`` > 0 (no draw otherwise)."""
    if noisy and sd > 0.0:
        return sd * rng_normal(scratch.rng_s, scratch.rng_c)
    return 0.0


@njit(cache=True, inline="always", _nrt=False, error_model="numpy")
def _adc(vs_true, elec, t, noisy, scratch, record):
    """The DSP's V_s reading [V] of the true sensing voltage ``vs_true`` [V] at time ``t`` [s] (``plant.stages``)."""
    offset = elec[EL_ADC_OFFSET] + elec[EL_ADC_DRIFT] * t + elec[EL_ADC_BIAS]
    v = adc_input(vs_true, elec[EL_ADC_GAIN], offset, _noise(elec[EL_ADC_NOISE], noisy, scratch))
    r = elec[EL_ADC_RANGE]
    if outside(v, -r, r):
        _event(record, EV_ADC_CLIP, t, v)
    return adc_output(v, r, elec[EL_ADC_LSB], elec[EL_ADC_GAIN_NOM])


@njit(cache=True, _nrt=False, error_model="numpy")
def closed_loop(drive, shape, ref, dstate, dparams, plant, st, scratch, record):
    """Run the closed loop of ``drive`` on ``plant`` over ``ref`` (one reference sample per controller sample).

    ``drive`` is the drive's tag (``Drive.tag()``): the loop is compiled once per step function,
    with the step inlined; ``shape`` the plant's :class:`~piezohybrid.engine.shape.LoopShape`
    (``shape_of(plant.eidx, plant.elec)``): the loop is compiled once per shape, its facts
    constants. ``dstate``/``dparams`` are the drive's flat arrays; ``plant`` a
    :class:`~piezohybrid.plant.compiled.PlantArrays`; ``st`` its
    :class:`~piezohybrid.plant.compiled.PlantState`, updated in place (it holds the final state on
    return, so a run can be continued); ``scratch`` a :class:`Scratch` (its generator is seeded
    with ``scratch.seed`` unless it is < 0, which switches every noise source off); ``record`` a
    :class:`Record`. The kernel runs without reference counting (``_nrt=False``): it allocates
    nothing, every array it uses is passed in.
    """
    p = plant
    elec = p.elec
    z = st.z
    u = st.u
    xs = st.xs
    rec = record.rec
    rec_src = record.rec_src
    rec_stride = record.stride
    noisy = scratch.seed >= 0
    if noisy:
        rng_seed(scratch.rng_s, scratch.rng_c, scratch.seed)
    n_samples = ref.shape[0]
    ts = elec[EL_TS]
    nsub = n_substeps(shape, elec)
    E = n_electrodes(shape, p.eidx)
    se = sensing_electrode(shape, elec)
    y_vpz = E
    y_qint = E + 2
    y_x = E + 3
    current_mode = is_current_mode(shape, elec)
    after_update = is_after_update(shape, elec)
    gain = elec[EL_GAIN]
    rail_lo = elec[EL_RAIL_LO]
    rail_hi = elec[EL_RAIL_HI]
    near_lo, near_hi = near_rail_band(rail_lo, rail_hi, elec[EL_NEAR_RAIL])
    n_modes = p.CrT.shape[1] - E - 3
    rt = elec[EL_RT]
    amp_noise = elec[EL_AMP_NOISE] / gain
    nz = z.shape[0]
    ny = p.CrT.shape[1]
    work = scratch.work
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
    iq_se = p.eidx[se, EI_Q]
    iv_se = p.eidx[se, EI_VSRC_STATE]
    icmd_se = p.eidx[se, EI_UCMD]

    for n in range(n_samples):
        t = n * ts
        outputs(p.CrT, p.DrT, z, u, y)
        i_now = y[se]
        q_core_now = z[iq_se]
        v_amp = 0.0
        vs_now = _adc(i_now * rt, elec, t, noisy, scratch, record)
        disp = sensor_reading(xs[0], _noise(elec[EL_SEN_NOISE], noisy, scratch), elec[EL_SEN_RES])
        dout[4] = 0.0
        drive_step(drive, dstate, dparams, ref[n], xs[2] if after_update else vs_now, disp, t, dout)
        if dout[4] != 0.0:
            _event(record, EV_DRIVE_SAT, t, dout[0])
        # DAC, amplifier input range, output noise, rails (static amplifier)
        r = elec[EL_DAC_RANGE]
        if outside(dout[0], -r, r):
            _event(record, EV_DAC_CLIP, t, dout[0])
        dac = dac_output(dout[0], r, elec[EL_DAC_LSB])
        amp_in = _limit(dac, elec[EL_IN_LO], elec[EL_IN_HI], record, EV_AMP_INPUT, t)
        for e in range(E):
            cmd = with_noise(p.signs[e] * amp_in, _noise(amp_noise, noisy, scratch))
            if p.eidx[e, EI_VSRC_STATE] < 0 and not current_mode:
                cmd = _limit(cmd * gain, rail_lo, rail_hi, record, EV_RAIL, t) * (1.0 / gain)
            u[p.eidx[e, EI_UCMD]] = cmd
            if current_mode:
                iinj = p.signs[e] * dout[1]
                if abs(iinj) > lim[e]:
                    _event(record, EV_CURRENT_PEAK if avg[e] <= elec[EL_IAVG] else EV_CURRENT_AVG, t, iinj)
                    iinj = lim[e] if iinj > 0 else -lim[e]
                v_out = y[y_vpz] + p.signs[e] * dout[2] if e == se else p.signs[e] * dout[2]
                if (v_out >= rail_hi and iinj > 0.0) or (v_out <= rail_lo and iinj < 0.0):
                    _event(record, EV_RAIL, t, v_out)
                    iinj = 0.0
                u[p.eidx[e, EI_UIINJ]] = iinj
        # plant sub-steps
        for s in range(nsub):
            # the trial step, re-solved (at most four times) while a voltage-source current exceeds its limit
            for attempt in range(5):
                plant_substep(p, st, scratch.hs_next, znew, qsol, hslope, vh_prev)
                outputs(p.CiT, p.DiT, znew, u, yi)
                over = False
                if not current_mode and attempt < 4:
                    for e in range(E):
                        if abs(yi[e]) > lim[e] * (1.0 + 1e-9):
                            over = True
                            _event(record, EV_CURRENT_PEAK if avg[e] <= elec[EL_IAVG] else EV_CURRENT_AVG, t, yi[e])
                            target = lim[e] if yi[e] > 0 else -lim[e]
                            u[p.eidx[e, EI_UCMD]] += (target - yi[e]) / p.isens[e]
                if not over:
                    break
            if s == 0 and after_update:
                # V_s just after the DAC update: the state at t_n with the command finally applied
                for e in range(E):
                    yi0[e] = u[p.eidx[e, EI_UVH]]
                    u[p.eidx[e, EI_UVH]] = vh_prev[e]
                outputs(p.CiT, p.DiT, z, u, yi0_out)
                for e in range(E):
                    u[p.eidx[e, EI_UVH]] = yi0[e]
                xs[2] = _adc(yi0_out[se] * rt, elec, t, noisy, scratch, record)
            if s == 0:
                # the amplifier output applied over the first sub-step (after any current limiting)
                if current_mode:
                    v_amp = y[y_vpz] + p.signs[se] * dout[2]
                elif iv_se >= 0:
                    v_amp = z[iv_se]
                else:
                    v_amp = gain * u[icmd_se]
            plant_commit(p.eidx, st.hs, scratch.hs_next, z, znew)
            for e in range(E):
                iv = p.eidx[e, EI_VSRC_STATE]
                if iv >= 0 and not current_mode:
                    z[iv] = _limit(z[iv], rail_lo, rail_hi, record, EV_RAIL, t)
                avg[e] = current_average(avg[e], yi[e], elec[EL_AVG_ALPHA])
                lim[e] = current_limit(avg[e], elec[EL_IPEAK], elec[EL_IAVG])
        if v_amp > near_hi or v_amp < near_lo:
            _event(record, EV_NEAR_RAIL, t, v_amp)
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
        sensor_step(p.phis, p.gams, xs, y[y_x])
