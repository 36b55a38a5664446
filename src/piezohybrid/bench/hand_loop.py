"""A hand-written numba loop of the stack twin under the DCA: the bench's speed reference.

``piezohybrid bench`` sets the engine (``engine.loop.closed_loop``, general in
drive, electrode count, sub-steps, ADC timing and source mode) beside this loop,
which is what an engineer would write for one rig: one electrode, one plant step
per sample, a voltage amplifier with its own dynamics (the amplifier state is the
last but one network state), V_s sampled before the DAC update, and the DCA of ch3
eqs 1-10 written inline. Its arithmetic is the engine's, operation for operation
(the same dense network products, the same implicit Maxwell-slip solve, the same
noise draws in the same order), so the two runs agree to the last bit: a test
checks that, and the bench's ratio then measures only what the engine's generality costs.

It records the same signals as the engine (``REC_*`` columns, then the
displacement) and counts the same clamps (a step over the current limit is counted, not re-solved as the
engine does: the bench's run never reaches the limit); it is not a public drive.
"""
import numpy as np
from numba import njit

from ..drive.dca import DCA
from ..drive.dca import P_GAIN, P_K, P_OFFSET, P_RT, P_TS, S_Q
from ..plant.electronics import (EL_ADC_GAIN, EL_ADC_GAIN_NOM, EL_ADC_LSB, EL_ADC_NOISE, EL_ADC_OFFSET,
                                EL_ADC_RANGE, EL_AMP_NOISE, EL_AVG_ALPHA, EL_DAC_LSB, EL_DAC_RANGE, EL_GAIN,
                                EL_CURRENT_MODE, EL_IAVG, EL_IN_HI, EL_IN_LO, EL_IPEAK, EL_NEAR_RAIL, EL_NSUB,
                                EL_RAIL_HI, EL_RAIL_LO,
                                EL_RT, EL_SEN_NOISE, EL_SEN_RES, EV_ADC_CLIP, EV_AMP_INPUT,
                                EV_CURRENT_PEAK, EV_DAC_CLIP, EV_NEAR_RAIL, EV_RAIL, N_REC_BASE)
from ..plant.hysteresis import pi_step
from ..plant.kernels import (EI_Q, EI_UCMD, EI_UH2, EI_UVH, EI_VSRC_STATE, TINY, _solve_hysteresis, outputs,
                            quantize, slip_offsets)
from ..plant.rng import rng_normal, rng_seed


def supported(cp, drive) -> bool:
    """Whether :func:`stack_dca_loop` covers this compiled plant and drive (the bench's case)."""
    e = cp.eidx
    return (isinstance(drive, DCA) and drive.adc_timing == "before_update" and e.shape[0] == 1
            and int(cp.elec[EL_NSUB]) == 1 and e[0, EI_VSRC_STATE] >= 0 and cp.elec[EL_CURRENT_MODE] == 0.0)


def run_stack_dca(cp, st: dict, native: np.ndarray, dstate: np.ndarray, dparams: np.ndarray, seed: int,
                  rec: np.ndarray, ev_count: np.ndarray) -> None:
    """:func:`stack_dca_loop` on a compiled plant and its state, as ``runner.run_compiled`` calls the engine.

    ``native`` is the DCA's charge reference [C]; ``st`` (``cp.init_state()``), ``dstate``, ``rec``
    (n, N_REC_BASE + 1) and ``ev_count`` (N_EV, int64) are updated in place.
    """
    stack_dca_loop(native, dstate, dparams, cp.PhiT, cp.GamT, cp.CrT, cp.DrT, cp.eidx, cp.hk, cp.hf,
                   slip_offsets(cp.hk, cp.hf), st["hs"], np.zeros_like(st["hs"]), cp.hmax, cp.htheta, cp.shr, cp.shw,
                   st["shs"], cp.shfrac, cp.elec, cp.phis, cp.gams, st["xs"], st["z"], st["u"], seed, rec, ev_count,
                   np.zeros(cp.PhiT.shape[0]), np.zeros(cp.CrT.shape[1]), np.zeros(4, dtype=np.uint64), np.zeros(2))


@njit(cache=True, _nrt=False, error_model="numpy")
def stack_dca_loop(ref, dstate, dp, PhiT, GamT, CrT, DrT, eidx, hk, hf, hfk, hs, hs_next, hmax, htheta, shr, shw,
                   shs, shfrac, elec, phis, gams, xs, z, u, seed, rec, ev_count, znew, y, rng_s, rng_c):
    """The stack under the DCA for ``ref.shape[0]`` samples (arrays as ``closed_loop`` takes them).

    ``rec`` (n, N_REC_BASE + 1) receives every signal; ``ev_count`` (N_EV) the clamps;
    ``znew`` (nz) and ``y`` (ny) are scratch; ``seed`` < 0 switches the noise off.
    """
    noisy = seed >= 0
    if noisy:
        rng_seed(rng_s, rng_c, seed)
    nz = z.shape[0]
    nu = u.shape[0]
    iq = eidx[0, EI_Q]
    icmd = eidx[0, EI_UCMD]
    ivh = eidx[0, EI_UVH]
    ih2 = eidx[0, EI_UH2]
    iv = eidx[0, EI_VSRC_STATE]
    nh = hk.shape[1]
    nsh = shr.shape[1] if shfrac[0] > 0.0 else 0
    rt = elec[EL_RT]
    adc_gain, adc_off, adc_noise = elec[EL_ADC_GAIN], elec[EL_ADC_OFFSET], elec[EL_ADC_NOISE] if noisy else 0.0
    adc_r, adc_lsb, adc_nom = elec[EL_ADC_RANGE], elec[EL_ADC_LSB], elec[EL_ADC_GAIN_NOM]
    sen_noise = elec[EL_SEN_NOISE] if noisy else 0.0
    sen_res = elec[EL_SEN_RES]
    dac_r, dac_lsb = elec[EL_DAC_RANGE], elec[EL_DAC_LSB]
    in_lo, in_hi = elec[EL_IN_LO], elec[EL_IN_HI]
    gain = elec[EL_GAIN]
    amp_noise = elec[EL_AMP_NOISE] / gain if noisy else 0.0
    rail_lo, rail_hi = elec[EL_RAIL_LO], elec[EL_RAIL_HI]
    near_hi = rail_hi - (1.0 - elec[EL_NEAR_RAIL]) * (rail_hi - rail_lo)
    near_lo = rail_lo + (1.0 - elec[EL_NEAR_RAIL]) * (rail_hi - rail_lo)
    ipeak, iavg, alpha = elec[EL_IPEAK], elec[EL_IAVG], elec[EL_AVG_ALPHA]
    th = htheta[0]
    g = GamT[ivh, iq]
    k_dca, g_dca, off_dca, ts_dca, rt_dca = dp[P_K], dp[P_GAIN], dp[P_OFFSET], dp[P_TS], dp[P_RT]
    q_est = dstate[S_Q]
    avg = 0.0
    lim = ipeak
    slope = 0.0
    for n in range(ref.shape[0]):
        # measure: the outputs at t_n, the sensing voltage through the ADC, the displacement sensor
        outputs(CrT, DrT, z, u, y)
        i_now = y[0]
        q_core = z[iq]
        vs = i_now * rt * adc_gain + adc_off
        if adc_noise > 0.0:
            vs += adc_noise * rng_normal(rng_s, rng_c)
        if vs > adc_r or vs < -adc_r:
            ev_count[EV_ADC_CLIP] += 1
            vs = adc_r if vs > adc_r else -adc_r
        vs = quantize(vs, adc_lsb) * (1.0 / adc_nom)
        disp = xs[0]
        if sen_noise > 0.0:
            disp += sen_noise * rng_normal(rng_s, rng_c)
        disp = quantize(disp, sen_res)
        # the DCA (ch3 eqs 5 and 8)
        q_est += ts_dca * (vs - off_dca) * (1.0 / rt_dca)
        dac = k_dca * (ref[n] - q_est) * (1.0 / g_dca)
        if dac > dac_r or dac < -dac_r:
            ev_count[EV_DAC_CLIP] += 1
            dac = dac_r if dac > dac_r else -dac_r
        dac = quantize(dac, dac_lsb)
        amp_in = dac
        if amp_in > in_hi or amp_in < in_lo:
            ev_count[EV_AMP_INPUT] += 1
            amp_in = in_hi if amp_in > in_hi else in_lo
        cmd = amp_in
        if amp_noise > 0.0:
            cmd += amp_noise * rng_normal(rng_s, rng_c)
        u[icmd] = cmd
        # the plant step: exact network, strain plays, implicit slip solve (plant_substep, one electrode)
        vh0 = u[ivh]
        u[ivh] = 0.0
        if nsh > 0:
            q0 = z[iq]
            u[ih2] = shfrac[0] * (pi_step(q0, shr[0, :nsh], shw[0, :nsh], shs[0, :nsh]) - q0)
        outputs(PhiT, GamT, z, u, znew)  # Phi z + Gamma u, the same dense product
        q, vh, slope = _solve_hysteresis(znew[iq] + (1.0 - th) * g * vh0, th * g,
                                         (hk[0, :nh], hf[0, :nh], hfk[0, :nh], hs[0, :nh], hs_next[0, :nh]), hmax[0],
                                         (z[iq], vh0, slope))
        vmean = (1.0 - th) * vh0 + th * vh
        for r in range(nz):
            znew[r] = znew[r] + GamT[ivh, r] * vmean
        u[ivh] = vh
        i_new = 0.0
        for c in range(nz):
            i_new += CrT[c, 0] * znew[c]
        for c in range(nu):
            i_new += DrT[c, 0] * u[c]
        if abs(i_new) > lim * (1.0 + 1e-9):
            ev_count[EV_CURRENT_PEAK] += 1  # the engine re-solves such a step; this loop only counts it
        v_amp = z[iv]
        for i in range(nh):
            hs[0, i] = hs_next[0, i]
        for r in range(nz):
            v = znew[r]
            z[r] = v if abs(v) > TINY else 0.0
        if z[iv] > rail_hi or z[iv] < rail_lo:
            ev_count[EV_RAIL] += 1
            z[iv] = rail_hi if z[iv] > rail_hi else rail_lo
        avg += alpha * (abs(i_new) - avg)
        lim = ipeak if avg <= iavg else iavg
        if v_amp > near_hi or v_amp < near_lo:
            ev_count[EV_NEAR_RAIL] += 1
        rec[n, 0] = ref[n]
        rec[n, 1] = dac
        rec[n, 2] = v_amp
        rec[n, 3] = y[1]
        rec[n, 4] = i_now
        rec[n, 5] = i_now * rt
        rec[n, 6] = vs
        rec[n, 7] = q_core
        rec[n, 8] = y[3]
        rec[n, 9] = y[4]
        rec[n, 10] = disp
        rec[n, 11] = q_est
        rec[n, 12] = vs
        rec[n, N_REC_BASE] = y[4]
        # the displacement sensor's low-pass (exact ZOH)
        a0 = phis[0] * xs[0] + phis[1] * xs[1] + gams[0] * y[4]
        a1 = phis[2] * xs[0] + phis[3] * xs[1] + gams[1] * y[4]
        xs[0] = a0 if abs(a0) > TINY else 0.0
        xs[1] = a1 if abs(a1) > TINY else 0.0
    dstate[S_Q] = q_est
