"""The stack under the DCA for 8 batch members at once, vectorised across members.

A batch of one stack rig under the digital charge amplifier (a sensing-resistor,
gain or noise sweep) is the commonest sweep, and its members' per-sample chains
are independent: here every stage of a sample is a ``for j in range(W)`` loop over
8 members with no branch inside (conditional expressions and min/max become
selects), on stack-allocated work arrays, so LLVM's SLP vectoriser packs each
stage into vector instructions. Per member, the floating-point operations are those
of ``loop.closed_loop``, in the same order, so each member's record and event counts
equal its single run bit for bit (``tests/engine/test_stack8.py`` checks it).

What it covers (:func:`unsupported` says why a batch is refused): the DCA
(``drive.dca``), one electrode with a dynamic voltage amplifier (its state in the
network), one plant step per sample, V_s sampled before the DAC update, voltage
source mode, at least one Maxwell-slip element, amplifier sign +1, at most
``NZ_MAX`` states, ``NU_MAX`` inputs, ``NH_MAX`` slip elements and ``NSH_MAX``
strain plays, recorded signals among ``electronics.REC_NAMES``.

A step whose current exceeds the amplifier's limit is counted here, not re-solved
as ``closed_loop`` does; ``engine.batch`` re-runs every member with such a count
through ``closed_loop``, so results stay exact.

Not vectorised: the rare lanes whose ziggurat draw falls outside the fast layer,
and the rare continuation of the bracketed Newton slip solve for lanes whose first
trial fails (both scalar, per lane).

The kernel relies on two numba details, guarded by :func:`build` (a failure makes
``engine.batch`` fall back to its general kernels and say so): an ``alloca``
intrinsic for the work arrays (LLVM then knows they alias no argument), and
``numba.config.SLP_VECTORIZE``, off by default, switched on for this kernel's
compilation only (the 8-trip member loops are unrolled before the loop vectoriser
runs, so only the SLP vectoriser packs them).

Layouts (one block of ``W`` members, member index last): ref (n, W); dstate
(N_STATE, W); dp (N_PARAMS, W); gq (W,) Gamma[q, v_h]; beside the block, its ``plant.compiled.Hysteresis``
(the one electrode's): hk, hf, hfk (nh, W), hmax, htheta, shfrac (W,), shr, shw (nsh, W); hs (nh, W); shs (nsh, W); elec (N_EL, W); phis (4, W); gams (2, W); xs (3, W); z (nz, W); u (nu, W);
rec (rows, ncols, W); ev_count (N_EV, W); member-major: rng_s (W, 4), rng_c (W, 2).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir
from numba import njit, prange, types, uint64
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from ..drive.dca import DCA, P_GAIN, P_K, P_OFFSET, P_RT, P_TS, S_Q, dca_command, dca_integrate
from ..plant.electronics import (EL_ADC_BIAS, EL_ADC_DRIFT, EL_ADC_GAIN, EL_ADC_GAIN_NOM, EL_ADC_LSB, EL_ADC_NOISE,
                                 EL_ADC_OFFSET,
                                 EL_ADC_RANGE, EL_AMP_NOISE, EL_AVG_ALPHA, EL_CURRENT_MODE, EL_DAC_LSB,
                                 EL_DAC_RANGE, EL_GAIN, EL_IAVG, EL_IN_HI, EL_IN_LO, EL_IPEAK, EL_NEAR_RAIL,
                                 EL_NSUB, EL_RAIL_HI, EL_RAIL_LO, EL_RT, EL_SEN_NOISE, EL_SEN_RES, EL_TIMING, EL_TS,
                                 EV_ADC_CLIP, EV_AMP_INPUT, EV_CURRENT_PEAK, EV_DAC_CLIP, EV_NEAR_RAIL, EV_RAIL,
                                 N_EV, N_REC_BASE)
from ..plant.compiled import Hysteresis, member_hysteresis
from ..plant.kernels import EI_NHYST, EI_NSH, EI_Q, EI_UCMD, EI_UH2, EI_UVH, EI_VSRC_STATE, newton_finish
from ..plant.rng import _ZX, _normal_slow, _rotl, rng_seed, zig_layer
from ..plant.stages import (adc_input, adc_output, clip, current_average, current_limit, dac_output, flush, near_rail_band,
                            outside, play, select, sensor_lowpass, sensor_reading, slip_converged, slip_element,
                            slip_first_guess, theta_free_charge, theta_mean, with_noise)

W = 8
NZ_MAX = 8
NU_MAX = 8
NY_MAX = 8
NH_MAX = 32
NSH_MAX = 8
NX_MAX = NZ_MAX + NU_MAX
NH2_MAX = 2 * NH_MAX

OPTS = dict(_nrt=False, error_model="numpy")


@intrinsic
def _local(typingctx, rows, dtype):
    """A (rows, W) C-contiguous stack array (alloca in the entry block, zero-filled); rows a literal."""
    if not isinstance(rows, types.IntegerLiteral):
        return None
    nrow = rows.literal_value
    if isinstance(dtype, types.NumberClass):
        elty = dtype.instance_type
    elif isinstance(dtype, types.DType):
        elty = dtype.dtype
    else:
        return None
    arrty = types.Array(elty, 2, "C")

    def codegen(context, builder, sig, args):
        llty = context.get_data_type(elty)
        item = context.get_abi_sizeof(llty)
        buf = cgutils.alloca_once(builder, ir.ArrayType(llty, nrow * W))
        ptr = builder.gep(buf, [ir.Constant(ir.IntType(32), 0), ir.Constant(ir.IntType(32), 0)])
        ary = make_array(arrty)(context, builder)
        intp = lambda v: context.get_constant(types.intp, v)  # noqa: E731
        populate_array(ary, data=ptr, shape=[intp(nrow), intp(W)], strides=[intp(W * item), intp(item)],
                       itemsize=intp(item), meminfo=None)
        return ary._getvalue()

    return arrty(rows, dtype), codegen


RB = 4  # rows per block of the network products


@njit(inline="always", **OPTS)
def _block_products(ptr, cix, cf, rows, x, out, acc):
    """``out[rows[b, q]] = sum_k cf[k, q] * x[cix[k]]`` per row block b, k in ``ptr[b]:ptr[b + 1]``.

    The RB accumulators of a block stay in registers and their chains interleave; each row's sum runs in
    ascending column order from +0.0, as the scalar loop's. ``rows[b, q]`` < 0 marks a padding row.
    """
    for b in range(rows.shape[0]):
        for j in range(W):
            acc[0, j] = 0.0
            acc[1, j] = 0.0
            acc[2, j] = 0.0
            acc[3, j] = 0.0
        for k in range(ptr[b], ptr[b + 1]):
            c = cix[k]
            for j in range(W):
                xv = x[c, j]
                acc[0, j] += cf[k, 0, j] * xv
                acc[1, j] += cf[k, 1, j] * xv
                acc[2, j] += cf[k, 2, j] * xv
                acc[3, j] += cf[k, 3, j] * xv
        for q in range(RB):
            r = rows[b, q]
            if r >= 0:
                for j in range(W):
                    out[r, j] = acc[q, j]


@njit(inline="always", **OPTS)
def _normal_lanes(rs, ur, nx, P, krow, nrm, d, rng_s):
    """One standard normal deviate per lane whose ``P[krow]`` > 0 into ``nrm[d]`` (``rng_normal``, lane-wise).

    xoshiro256** and the ziggurat's fast path in vector form on the lane-inner state ``rs`` (4, W)
    (``ur`` (1, W) uint64 scratch); the rare rejected lanes finish in the scalar ``_normal_slow`` from
    the same state (copied through ``rng_s[j]``), so each lane's stream and values are ``rng_normal``'s.
    """
    nbad = 0
    for j in range(W):
        on = P[krow, j] > 0.0
        o0 = rs[0, j]
        o1 = rs[1, j]
        o2 = rs[2, j]
        o3 = rs[3, j]
        res = _rotl(o1 * uint64(5), 7) * uint64(9)
        t = o1 << uint64(17)
        s2 = o2 ^ o0
        s3 = o3 ^ o1
        s1 = o1 ^ s2
        s0 = o0 ^ s3
        s2 = s2 ^ t
        s3 = _rotl(s3, 45)
        rs[0, j] = select(on, s0, o0)
        rs[1, j] = select(on, s1, o1)
        rs[2, j] = select(on, s2, o2)
        rs[3, j] = select(on, s3, o3)
        ur[0, j] = res
        i, neg, x = zig_layer(res)
        ok = x < _ZX[i + 1]
        old = nrm[d, j]
        nx[0, j] = select(on, select(neg, -x, x), old)
        nbad += on & (not ok)
    if nbad > 0:
        for j in range(W):
            res = ur[0, j]
            i, neg, x = zig_layer(res)
            if P[krow, j] > 0.0 and not x < _ZX[i + 1]:
                sl = rng_s[j]
                for m in range(4):
                    sl[m] = rs[m, j]
                nx[0, j] = _normal_slow(sl, i, x, neg)
                for m in range(4):
                    rs[m, j] = sl[m]
    for j in range(W):
        nrm[d, j] = nx[0, j]
    return nbad


# rows of the per-lane parameter block
(K_RT, K_ADC_GAIN, K_ADC_OFF, K_ADC_NOISE, K_ADC_R, K_ADC_LSB, K_ADC_NOM, K_SEN_NOISE, K_SEN_RES, K_DAC_R,
 K_DAC_LSB, K_IN_LO, K_IN_HI, K_AMP_NOISE, K_RAIL_LO, K_RAIL_HI, K_NEAR_HI, K_NEAR_LO, K_IPEAK, K_IAVG, K_ALPHA,
 K_TH, K_G, K_KD, K_GD, K_OFFD, K_TSD, K_RTD, K_HMAX, K_SHF, K_PH0, K_PH1, K_PH2, K_PH3, K_GS0, K_GS1,
 K_ADC_DRIFT, K_ADC_BIAS, K_TS) = range(39)
N_K = 39


class Block(NamedTuple):
    """One block of ``W`` members (layouts: module docstring); with a leading block axis, all blocks."""

    ref: np.ndarray
    dstate: np.ndarray
    dp: np.ndarray
    gq: np.ndarray
    hs: np.ndarray
    shs: np.ndarray
    elec: np.ndarray
    phis: np.ndarray
    gams: np.ndarray
    xs: np.ndarray
    z: np.ndarray
    u: np.ndarray
    seeds: np.ndarray
    rec: np.ndarray
    ev_count: np.ndarray
    rng_s: np.ndarray
    rng_c: np.ndarray


class Terms(NamedTuple):
    """The network's term lists (:func:`term_lists`); the ``*_cf`` coefficients per block."""

    net_ptr: np.ndarray
    net_ix: np.ndarray
    net_cf: np.ndarray
    net_rows: np.ndarray
    out_ptr: np.ndarray
    out_ix: np.ndarray
    out_cf: np.ndarray
    out_rows: np.ndarray
    vh_ix: np.ndarray
    vh_cf: np.ndarray
    i0_ix: np.ndarray
    i0_cf: np.ndarray


def _kernel(blk, h, terms, eidx, rec_src, stride):
    """8 members of the stack under the DCA for ``blk.ref.shape[0]`` samples (a :class:`Block`).

    ``h`` is the block's :class:`~piezohybrid.plant.compiled.Hysteresis` (the one electrode's slip elements
    and strain plays, member axis innermost).

    ``eidx`` (1, N_EI) is shared; ``seeds`` int64 (W,) (< 0: noise off for that member); ``rec`` row k
    holds sample k * ``stride``, column c signal ``rec_src[c]`` (a ``REC_*`` index); ``ev_count`` is
    incremented. State arrays are updated in place. The network products run over row blocks (see
    :func:`term_lists`): ``net_*`` for Phi z + Gamma u with x = [z; u], ``out_*`` for the used rows of
    C z + D u; ``vh_*`` is the Gamma[:, v_h] column and ``i0_*`` the current row of [C D] (applied to
    the new state); ``gq`` (W,) is Gamma[q, v_h] [C/V], the charge's sensitivity to v_h over a step.
    """
    ref, dstate, dp, gq = blk.ref, blk.dstate, blk.dp, blk.gq
    hk, hf, hfk, hs, hmax, htheta = h.hk, h.hf, h.hfk, blk.hs, h.hmax, h.htheta
    shr, shw, shs, shfrac = h.shr, h.shw, blk.shs, h.shfrac
    elec, phis, gams, xs, z, u = blk.elec, blk.phis, blk.gams, blk.xs, blk.z, blk.u
    seeds, rec, ev_count, rng_s, rng_c = blk.seeds, blk.rec, blk.ev_count, blk.rng_s, blk.rng_c
    net_ptr, net_ix, net_cf, net_rows = terms.net_ptr, terms.net_ix, terms.net_cf, terms.net_rows
    out_ptr, out_ix, out_cf, out_rows = terms.out_ptr, terms.out_ix, terms.out_cf, terms.out_rows
    vh_ix, vh_cf, i0_ix, i0_cf = terms.vh_ix, terms.vh_cf, terms.i0_ix, terms.i0_cf
    nz = z.shape[0]
    nu = u.shape[0]
    nh = eidx[0, EI_NHYST]
    nsh = eidx[0, EI_NSH]
    iq = eidx[0, EI_Q]
    icmd = eidx[0, EI_UCMD]
    ivh = eidx[0, EI_UVH]
    ih2 = eidx[0, EI_UH2]
    iv = eidx[0, EI_VSRC_STATE]
    # stack work arrays
    P = _local(N_K, np.float64)
    xl = _local(NX_MAX, np.float64)  # x = [z; u]
    xn = _local(NX_MAX, np.float64)  # [z_new; u_new]
    zl = xl[:nz]
    ul = xl[nz:]
    zn = xn[:nz]
    un = xn[nz:]
    yl = _local(NY_MAX, np.float64)
    hsb = _local(NH2_MAX, np.float64)  # slider positions, ping-pong: current and trial halves
    co = 0  # row offset of the current half
    hkl = _local(NH_MAX, np.float64)
    hfl = _local(NH_MAX, np.float64)
    hfkl = _local(NH_MAX, np.float64)
    srl = _local(NSH_MAX, np.float64)
    swl = _local(NSH_MAX, np.float64)
    ssl = _local(NSH_MAX, np.float64)
    st = _local(12, np.float64)  # per-lane scalars of the loop
    acc = _local(RB, np.float64)  # accumulators of one row block (constant indices: registers)
    vacc = _local(2, np.float64)  # v, dv of the trial (constant indices: registers)
    fx = _local(7, np.float64)  # exchange with the scalar solve fallback
    nrm = _local(3, np.float64)
    rs = _local(4, np.uint64)
    ur = _local(1, np.uint64)
    nx = _local(1, np.float64)  # exchange with the scalar ziggurat fallback
    cnt = _local(N_EV, np.int64)
    sig = _local(N_REC_BASE, np.float64)  # this sample's signals, REC_* rows
    row = 0  # the rec row written next, and the samples until then
    rec_due = 0
    # rows of st
    S_QEST, S_AVG, S_LIM, S_SLOPE, S_XS0, S_XS1, S_VH0, S_Q0, S_QF, S_GG, S_LO, S_HI = range(12)
    for j in range(W):
        noisy = seeds[j] >= 0
        if noisy:
            rng_seed(rng_s[j], rng_c[j], seeds[j])
        for m in range(4):
            rs[m, j] = rng_s[j, m]
        P[K_RT, j] = elec[EL_RT, j]
        P[K_ADC_GAIN, j] = elec[EL_ADC_GAIN, j]
        P[K_ADC_OFF, j] = elec[EL_ADC_OFFSET, j]
        P[K_ADC_NOISE, j] = elec[EL_ADC_NOISE, j] if noisy else 0.0
        P[K_ADC_R, j] = elec[EL_ADC_RANGE, j]
        P[K_ADC_LSB, j] = elec[EL_ADC_LSB, j]
        P[K_ADC_NOM, j] = elec[EL_ADC_GAIN_NOM, j]
        P[K_SEN_NOISE, j] = elec[EL_SEN_NOISE, j] if noisy else 0.0
        P[K_SEN_RES, j] = elec[EL_SEN_RES, j]
        P[K_DAC_R, j] = elec[EL_DAC_RANGE, j]
        P[K_DAC_LSB, j] = elec[EL_DAC_LSB, j]
        P[K_IN_LO, j] = elec[EL_IN_LO, j]
        P[K_IN_HI, j] = elec[EL_IN_HI, j]
        P[K_AMP_NOISE, j] = elec[EL_AMP_NOISE, j] / elec[EL_GAIN, j] if noisy else 0.0
        rail_lo = elec[EL_RAIL_LO, j]
        rail_hi = elec[EL_RAIL_HI, j]
        P[K_RAIL_LO, j] = rail_lo
        P[K_RAIL_HI, j] = rail_hi
        P[K_NEAR_LO, j], P[K_NEAR_HI, j] = near_rail_band(rail_lo, rail_hi, elec[EL_NEAR_RAIL, j])
        P[K_ADC_DRIFT, j] = elec[EL_ADC_DRIFT, j]
        P[K_ADC_BIAS, j] = elec[EL_ADC_BIAS, j]
        P[K_TS, j] = elec[EL_TS, j]
        P[K_IPEAK, j] = elec[EL_IPEAK, j]
        P[K_IAVG, j] = elec[EL_IAVG, j]
        P[K_ALPHA, j] = elec[EL_AVG_ALPHA, j]
        P[K_TH, j] = htheta[j]
        P[K_G, j] = gq[j]
        P[K_KD, j] = dp[P_K, j]
        P[K_GD, j] = dp[P_GAIN, j]
        P[K_OFFD, j] = dp[P_OFFSET, j]
        P[K_TSD, j] = dp[P_TS, j]
        P[K_RTD, j] = dp[P_RT, j]
        P[K_HMAX, j] = hmax[j]
        P[K_SHF, j] = shfrac[j]
        for i in range(4):
            P[K_PH0 + i, j] = phis[i, j]
        P[K_GS0, j] = gams[0, j]
        P[K_GS1, j] = gams[1, j]
        for r in range(nz):
            zl[r, j] = z[r, j]
        for r in range(nu):
            ul[r, j] = u[r, j]
        for i in range(nh):
            hsb[i, j] = hs[i, j]
            hkl[i, j] = hk[i, j]
            hfl[i, j] = hf[i, j]
            hfkl[i, j] = hfk[i, j]
        for i in range(nsh):
            srl[i, j] = shr[i, j]
            swl[i, j] = shw[i, j]
            ssl[i, j] = shs[i, j]
        for e in range(N_EV):
            cnt[e, j] = 0
    for j in range(W):
        st[S_QEST, j] = dstate[S_Q, j]
        st[S_AVG, j] = 0.0
        st[S_LIM, j] = elec[EL_IPEAK, j]
        st[S_SLOPE, j] = 0.0
        st[S_XS0, j] = xs[0, j]
        st[S_XS1, j] = xs[1, j]
        nrm[0, j] = 0.0
        nrm[1, j] = 0.0
        nrm[2, j] = 0.0
    for j in range(W):
        st[S_Q0, j] = 0.0
        st[S_VH0, j] = 0.0
        st[S_QF, j] = 0.0
        st[S_GG, j] = 0.0
        st[S_LO, j] = 0.0
        st[S_HI, j] = 0.0
    for n in range(ref.shape[0]):
        no = NH_MAX - co  # row offset of the trial half
        # the lane's normal deviates in the scalar loop's order (ADC, sensor, amplifier)
        _normal_lanes(rs, ur, nx, P, K_ADC_NOISE, nrm, 0, rng_s)
        _normal_lanes(rs, ur, nx, P, K_SEN_NOISE, nrm, 1, rng_s)
        _normal_lanes(rs, ur, nx, P, K_AMP_NOISE, nrm, 2, rng_s)
        # measure: y = C z + D u
        _block_products(out_ptr, out_ix, out_cf, out_rows, xl, yl, acc)
        # ADC, sensor, DCA, DAC, amplifier input (selects only)
        for j in range(W):
            i_now = yl[0, j]
            offset = P[K_ADC_OFF, j] + P[K_ADC_DRIFT, j] * (n * P[K_TS, j]) + P[K_ADC_BIAS, j]
            vs = adc_input(i_now * P[K_RT, j], P[K_ADC_GAIN, j], offset, P[K_ADC_NOISE, j] * nrm[0, j])
            ar = P[K_ADC_R, j]
            cnt[EV_ADC_CLIP, j] += outside(vs, -ar, ar)
            vs = adc_output(vs, ar, P[K_ADC_LSB, j], P[K_ADC_NOM, j])
            disp = sensor_reading(st[S_XS0, j], P[K_SEN_NOISE, j] * nrm[1, j], P[K_SEN_RES, j])
            q_est = dca_integrate(st[S_QEST, j], vs, P[K_OFFD, j], P[K_TSD, j], P[K_RTD, j])
            st[S_QEST, j] = q_est
            dac = dca_command(P[K_KD, j], ref[n, j], q_est, P[K_GD, j])
            dr = P[K_DAC_R, j]
            cnt[EV_DAC_CLIP, j] += outside(dac, -dr, dr)
            dac = dac_output(dac, dr, P[K_DAC_LSB, j])
            hi_ = P[K_IN_HI, j]
            lo_ = P[K_IN_LO, j]
            cnt[EV_AMP_INPUT, j] += outside(dac, lo_, hi_)
            amp_in = clip(dac, lo_, hi_)
            cmd = with_noise(amp_in, P[K_AMP_NOISE, j] * nrm[2, j])
            nrm[0, j] = cmd  # the deviates are consumed: row 0 carries the command to the next loop
            sig[0, j] = ref[n, j]
            sig[1, j] = dac
            sig[3, j] = yl[1, j]
            sig[4, j] = i_now
            sig[5, j] = i_now * P[K_RT, j]
            sig[6, j] = vs
            sig[8, j] = yl[3, j]
            sig[9, j] = yl[4, j]
            sig[10, j] = disp
            sig[11, j] = q_est
            sig[12, j] = vs
        # the network rows chosen at run time (icmd, ivh, iq, iv) in a loop of their own: with them
        # inside the loop above, LLVM kept that loop scalar (8 turns of about 120 instructions, about a
        # fifth of the kernel's time); without them it is packed like the other stages
        for j in range(W):
            ul[icmd, j] = nrm[0, j]
            st[S_VH0, j] = ul[ivh, j]
            ul[ivh, j] = 0.0
            st[S_Q0, j] = zl[iq, j]
            sig[2, j] = zl[iv, j]
            sig[7, j] = zl[iq, j]
        # strain-hysteresis plays (pi_step), element outside, lane inside
        if nsh > 0:
            for j in range(W):
                nrm[0, j] = 0.0  # reused as the play sum (the deviate is consumed)
            for i in range(nsh):
                for j in range(W):
                    zz = play(st[S_Q0, j], srl[i, j], ssl[i, j])
                    ssl[i, j] = zz
                    nrm[0, j] += swl[i, j] * zz
            for j in range(W):
                sf = P[K_SHF, j]
                ul[ih2, j] = sf * (nrm[0, j] - st[S_Q0, j])
        # the exact network: znew = Phi z + Gamma u
        _block_products(net_ptr, net_ix, net_cf, net_rows, xl, zn, acc)
        # implicit slip solve: first guess and first trial in vector form
        for j in range(W):
            vh0 = st[S_VH0, j]
            q_free, gg = theta_free_charge(zn[iq, j], P[K_TH, j], P[K_G, j], vh0)
            hm = P[K_HMAX, j]
            st[S_QF, j] = q_free
            st[S_GG, j] = gg
            st[S_Q0, j] = slip_first_guess(q_free, gg, vh0, st[S_SLOPE, j], zl[iq, j])
            st[S_LO, j] = q_free + gg * hm
            st[S_HI, j] = q_free - gg * hm
            vacc[0, j] = 0.0  # v
            vacc[1, j] = 0.0  # dv
        for i in range(nh):
            for j in range(W):
                # v += f | v -= f | v += e: one add of the selected term (a - b == a + (-b) exactly);
                # dv += k if elastic: dv >= +0.0 and never -0.0, so dv + 0.0 == dv exactly
                v_i, dv_i, s_i = slip_element(st[S_Q0, j], hkl[i, j], hsb[co + i, j], hfl[i, j], hfkl[i, j])
                vacc[0, j] = vacc[0, j] + v_i
                vacc[1, j] = vacc[1, j] + dv_i
                hsb[no + i, j] = s_i
        for j in range(W):
            nrm[0, j] = vacc[0, j]
            nrm[1, j] = vacc[1, j]
        nfail = 0
        for j in range(W):
            q = st[S_Q0, j]
            q_free = st[S_QF, j]
            rres = q - q_free - st[S_GG, j] * nrm[0, j]
            nfail += not slip_converged(rres, q, q_free)
        # the rare lanes that need more iterations read and write an exchange array only, so the
        # per-lane state arrays keep constant indices (registers) on the common path
        for j in range(W):
            fx[0, j] = st[S_Q0, j]
            fx[1, j] = nrm[0, j]
            fx[2, j] = nrm[1, j]
            fx[3, j] = st[S_QF, j]
            fx[4, j] = st[S_GG, j]
            fx[5, j] = st[S_LO, j]
            fx[6, j] = st[S_HI, j]
        if nfail > 0:
            for j in range(W):
                q = fx[0, j]
                q_free = fx[3, j]
                rres = q - q_free - fx[4, j] * fx[1, j]
                if not slip_converged(rres, q, q_free):
                    q, v, dv = newton_finish(q_free, fx[4, j], (fx[5, j], fx[6, j]), (q, rres, fx[1, j], fx[2, j]),
                                             (hkl[:nh, j], hfl[:nh, j], hfkl[:nh, j], hsb[co:co + nh, j],
                                              hsb[no:no + nh, j]))
                    fx[0, j] = q
                    fx[1, j] = v
                    fx[2, j] = dv
        for j in range(W):
            st[S_Q0, j] = fx[0, j]
            nrm[0, j] = fx[1, j]
            nrm[1, j] = fx[2, j]
        for j in range(W):
            vh = nrm[0, j]
            st[S_SLOPE, j] = nrm[1, j]
            nrm[2, j] = theta_mean(P[K_TH, j], st[S_VH0, j], vh)
            ul[ivh, j] = vh
        for k in range(vh_ix.shape[0]):
            r = vh_ix[k]
            for j in range(W):
                zn[r, j] = zn[r, j] + vh_cf[k, j] * nrm[2, j]
        for c in range(nu):
            for j in range(W):
                un[c, j] = ul[c, j]
        for j in range(W):
            nrm[1, j] = 0.0  # i_new
        for k in range(i0_ix.shape[0]):
            c = i0_ix[k]
            for j in range(W):
                nrm[1, j] += i0_cf[k, j] * xn[c, j]
        for j in range(W):
            i_new = nrm[1, j]
            cnt[EV_CURRENT_PEAK, j] += abs(i_new) > st[S_LIM, j] * (1.0 + 1e-9)
            st[S_VH0, j] = zl[iv, j]  # v_amp
        co = no  # accept the trial's sliders
        for r in range(nz):
            for j in range(W):
                zl[r, j] = flush(zn[r, j])
        for j in range(W):
            zv = zl[iv, j]
            rh = P[K_RAIL_HI, j]
            rl = P[K_RAIL_LO, j]
            cnt[EV_RAIL, j] += outside(zv, rl, rh)
            zl[iv, j] = clip(zv, rl, rh)
            avg = current_average(st[S_AVG, j], nrm[1, j], P[K_ALPHA, j])
            st[S_AVG, j] = avg
            st[S_LIM, j] = current_limit(avg, P[K_IPEAK, j], P[K_IAVG, j])
            cnt[EV_NEAR_RAIL, j] += outside(st[S_VH0, j], P[K_NEAR_LO, j], P[K_NEAR_HI, j])
            st[S_XS0, j], st[S_XS1, j] = sensor_lowpass(st[S_XS0, j], st[S_XS1, j], yl[4, j],
                                                        (P[K_PH0, j], P[K_PH1, j], P[K_PH2, j], P[K_PH3, j]),
                                                        (P[K_GS0, j], P[K_GS1, j]))
        if rec_due == 0:
            for c in range(rec_src.shape[0]):
                s = rec_src[c]
                for j in range(W):
                    rec[row, c, j] = sig[s, j]
            row += 1
            rec_due = stride
        rec_due -= 1
    for j in range(W):
        dstate[S_Q, j] = st[S_QEST, j]
        xs[0, j] = st[S_XS0, j]
        xs[1, j] = st[S_XS1, j]
    for j in range(W):
        for r in range(nz):
            z[r, j] = zl[r, j]
        for r in range(nu):
            u[r, j] = ul[r, j]
        for i in range(nh):
            hs[i, j] = hsb[co + i, j]
        for i in range(nsh):
            shs[i, j] = ssl[i, j]
        for e in range(N_EV):
            ev_count[e, j] += cnt[e, j]
        for m in range(4):
            rng_s[j, m] = rs[m, j]


stack8_kernel = njit(cache=True, **OPTS)(_kernel)


@njit(inline="always", **OPTS)
def _block(a, b):
    """Block ``b`` of the all-blocks :class:`Block` ``a`` (views)."""
    return Block(a.ref[b], a.dstate[b], a.dp[b], a.gq[b], a.hs[b], a.shs[b],
                 a.elec[b], a.phis[b], a.gams[b], a.xs[b], a.z[b], a.u[b],
                 a.seeds[b], a.rec[b], a.ev_count[b], a.rng_s[b], a.rng_c[b])


@njit(inline="always", **OPTS)
def _block_terms(t, b):
    """The term lists of block ``b`` (the sparsity pattern is shared, the coefficients are the block's)."""
    return Terms(t.net_ptr, t.net_ix, t.net_cf[b], t.net_rows, t.out_ptr, t.out_ix, t.out_cf[b], t.out_rows,
                 t.vh_ix, t.vh_cf[b], t.i0_ix, t.i0_cf[b])


@njit(cache=True, parallel=True)
def stack8_blocks(blocks, hyst, terms, eidx, rec_src, stride):
    """:func:`stack8_kernel` over every block of ``W`` members (the leading axis of ``blocks``), blocks across threads.

    ``blocks`` is a :class:`Block`, ``hyst`` a ``Hysteresis`` and ``terms`` a :class:`Terms` with a leading block axis on each
    field, except the shared ``eidx``, the term lists' ``*_ptr``, ``*_ix``, ``*_rows`` (one sparsity
    pattern for the batch), ``rec_src`` and ``stride``.
    """
    for b in prange(blocks.ref.shape[0]):
        stack8_kernel(_block(blocks, b), member_hysteresis(hyst, b), _block_terms(terms, b), eidx, rec_src, stride)


def _sig_blocks():
    """The one signature :func:`stack8_blocks` is compiled for (C-contiguous arrays, block axis first)."""
    f = [None] + [types.Array(types.float64, d, "C") for d in (1, 2, 3, 4, 5)]
    i = [None] + [types.Array(types.int64, d, "C") for d in (1, 2, 3)]
    u8 = types.Array(types.uint64, 3, "C")
    hyst = types.NamedTuple((f[3], f[3], f[3], f[2], f[2], f[3], f[3], f[2]), Hysteresis)
    blk = types.NamedTuple((f[3], f[3], f[3], f[2], f[3], f[3], f[3], f[3], f[3], f[3], f[3], f[3], i[2], f[4], i[3],
                            u8, f[3]), Block)
    terms = types.NamedTuple((i[1], i[1], f[4], i[2], i[1], i[1], f[4], i[2], i[1], f[3], i[1], f[3]), Terms)
    return types.void(blk, hyst, terms, i[2], i[1], types.int64)


@functools.lru_cache(maxsize=None)
def build():
    """Compile (or load from the cache) :func:`stack8_blocks` with LLVM's SLP vectoriser on; returns it.

    Raises whatever numba raises if the kernel cannot be built (``engine.batch`` then falls back to
    its general kernels and reports why). Compiled for one signature only: a call with other array
    types is a TypeError, never a silent recompilation without vectorisation.
    """
    old = numba.config.SLP_VECTORIZE
    numba.config.SLP_VECTORIZE = 1
    try:
        stack8_blocks.compile(_sig_blocks())
    finally:
        numba.config.SLP_VECTORIZE = old
    stack8_blocks.disable_compile()
    return stack8_blocks


def _row_blocks(M: np.ndarray, rowlist) -> tuple:
    """Row-block term lists of ``out[r] = sum_c M[:, c, r, :] x[c]`` for the rows ``rowlist``.

    ``M`` (nb, ncol, nrow, W) holds the coefficients of every block and member. The rows are grouped
    in blocks of RB; each lists the columns c whose coefficients are nonzero somewhere in its rows, in
    any block or member, in ascending order, with the RB coefficients per member (``cf``
    (nb, K, RB, W); padding rows have zeros and row index -1).
    """
    nb = M.shape[0]
    ptr, ix, cfs, rows = [0], [], [], []
    for i in range(0, len(rowlist), RB):
        blk = list(rowlist[i:i + RB])
        sub = M[:, :, blk, :]
        keep = np.flatnonzero(np.any(sub != 0.0, axis=(0, 2, 3)))
        cf = np.zeros((nb, keep.size, RB, W))
        cf[:, :, :len(blk), :] = sub[:, keep]
        ix.extend(keep.tolist())
        cfs.append(cf)
        ptr.append(len(ix))
        rows.append(blk + [-1] * (RB - len(blk)))
    return (np.array(ptr, np.int64), np.array(ix, np.int64), np.ascontiguousarray(np.concatenate(cfs, axis=1)),
            np.array(rows, np.int64))


def term_lists(PhiT, GamT, CrT, DrT, ivh: int, y_rows=(0, 1, 3, 4)) -> tuple:
    """The kernel's term lists from the block-stacked network (PhiT (nb, nz, nz, W), ... DrT (nb, nu, ny, W)).

    Leaving out a column whose coefficients are zero for every member, and adding the +-0 products of
    zeros inside a kept column, leave every sum as ``closed_loop``'s dense product has it, bit for bit:
    each sum starts at +0.0 and runs in ascending column order (z first, then u), and adding a +-0
    product to a sum never changes it (finite states). ``y_rows``: the rows of C z + D u the kernel
    reads (current, terminal voltage, delivered charge, displacement).
    Returns (net_ptr, net_ix, net_cf, net_rows, out_ptr, out_ix, out_cf, out_rows, vh_ix, vh_cf, i0_ix, i0_cf).
    """
    nz = PhiT.shape[1]
    net = _row_blocks(np.concatenate([PhiT, GamT], axis=1), list(range(nz)))
    out = _row_blocks(np.concatenate([CrT, DrT], axis=1), list(y_rows))
    gv = GamT[:, ivh, :, :]  # (nb, nz, W)
    vh_ix = np.flatnonzero(np.any(gv != 0.0, axis=(0, 2)))
    i0 = np.concatenate([CrT[:, :, 0, :], DrT[:, :, 0, :]], axis=1)  # (nb, nz + nu, W)
    i0_ix = np.flatnonzero(np.any(i0 != 0.0, axis=(0, 2)))
    return net + out + (vh_ix.astype(np.int64), np.ascontiguousarray(gv[:, vh_ix]), i0_ix.astype(np.int64),
                        np.ascontiguousarray(i0[:, i0_ix]))


def unsupported(eidx: np.ndarray, elec: np.ndarray, signs: np.ndarray, drive, nz: int, nu: int,
                rec_src: np.ndarray) -> str | None:
    """None if a uniform batch (member 0's ``eidx`` (E, N_EI), every member's ``elec`` (B, N_EL) and
    ``signs`` (B, E)) fits this kernel, else what keeps it out."""
    if getattr(drive, "key", None) != DCA.tag().key:
        return "the drive is not the DCA"
    if eidx.shape[0] != 1:
        return f"the plant has {eidx.shape[0]} electrodes (the kernel drives one)"
    checks = ((elec[:, EL_NSUB] != 1.0, "more than one plant sub-step per sample"),
              (elec[:, EL_TIMING] != 0.0, "V_s is sampled after the DAC update"),
              (elec[:, EL_CURRENT_MODE] != 0.0, "the amplifier is a current source"),
              (signs[:, 0] != 1.0, "the amplifier's sign is not +1"))
    for bad, why in checks:
        if np.any(bad):
            return why
    if eidx[0, EI_VSRC_STATE] < 0:
        return "the amplifier is static (no amplifier state in the network)"
    nh, nsh = int(eidx[0, EI_NHYST]), int(eidx[0, EI_NSH])
    if not 1 <= nh <= NH_MAX:
        return f"{nh} Maxwell-slip elements (the kernel takes 1 to {NH_MAX})"
    if nsh > NSH_MAX:
        return f"{nsh} strain plays (the kernel takes at most {NSH_MAX})"
    if nz > NZ_MAX or nu > NU_MAX:
        return f"{nz} states and {nu} inputs (the kernel takes at most {NZ_MAX} and {NU_MAX})"
    if np.any(rec_src >= N_REC_BASE):  # a guard for callers of the kernel: simulate_batch records REC_NAMES only
        return "a recorded signal is a mechanical mode"
    return None


def to_blocks(a: np.ndarray) -> np.ndarray:
    """Stacked per-member array (B, ...) with B a multiple of ``W`` -> blocks (B/W, ..., W), member innermost."""
    B = a.shape[0]
    return np.ascontiguousarray(np.moveaxis(a.reshape((B // W, W) + a.shape[1:]), 1, -1))


def from_blocks(a: np.ndarray) -> np.ndarray:
    """Blocks (nb, ..., W) -> per-member (nb * W, ...)."""
    m = np.moveaxis(a, -1, 1)
    return np.ascontiguousarray(m.reshape((m.shape[0] * m.shape[1],) + m.shape[2:]))
