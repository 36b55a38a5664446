"""Prototype: the stack twin under the DCA for 8 members at once, member index innermost.

Every per-sample stage of ``piezohybrid.bench_loop.stack_dca_loop`` is written as a
``for j in range(W)`` loop over the 8 members with no branch inside (conditional
expressions and min/max become selects), on stack-allocated work arrays (an
intrinsic ``_local``: an alloca that LLVM knows aliases no argument, so the j loops
vectorise without run-time alias checks). Per lane, the floating-point operations are
those of the scalar loop, in the same order, so each member's run is bit-identical.

Not vectorised: the normal deviates (ziggurat, drawn per lane in a scalar loop at the
start of each sample, in the scalar loop's order) and the rare continuation of the
bracketed Newton slip solve for lanes whose first trial fails (scalar, per lane).
"""
import numba
import numpy as np
from llvmlite import ir
from numba import njit, types, uint64
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array

from piezohybrid.drive.dca import P_GAIN, P_K, P_OFFSET, P_RT, P_TS, S_Q
from piezohybrid.plant.electronics import (EL_ADC_GAIN, EL_ADC_GAIN_NOM, EL_ADC_LSB, EL_ADC_NOISE, EL_ADC_OFFSET,
                                           EL_ADC_RANGE, EL_AMP_NOISE, EL_AVG_ALPHA, EL_DAC_LSB, EL_DAC_RANGE,
                                           EL_GAIN, EL_IAVG, EL_IN_HI, EL_IN_LO, EL_IPEAK, EL_NEAR_RAIL, EL_RAIL_HI,
                                           EL_RAIL_LO, EL_RT, EL_SEN_NOISE, EL_SEN_RES, EV_ADC_CLIP, EV_AMP_INPUT,
                                           EV_CURRENT_PEAK, EV_DAC_CLIP, EV_NEAR_RAIL, EV_RAIL, N_EV, N_REC_BASE)
from piezohybrid.plant.kernels import EI_Q, EI_UCMD, EI_UH2, EI_UVH, EI_VSRC_STATE, TINY, newton_finish
from piezohybrid.plant.rng import _ZX, _normal_slow, _rotl, rng_seed, zig_layer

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


@njit(inline="always", **OPTS)
def _sel(c, a, b):
    """``a if c else b`` with both arms already evaluated (a select, no branch)."""
    return a if c else b


@njit(inline="always", **OPTS)
def _quant(v, lsb):
    """``plant.kernels.quantize`` with both arms evaluated (a select): the same value."""
    qv = np.floor(v * (1.0 / lsb) + 0.5) * lsb
    return _sel(lsb <= 0.0, v, qv)


@njit(inline="always", **OPTS)
def _clip(v, lo, hi):
    """``hi if v > hi else (lo if v < lo else v)`` as selects."""
    return _sel(v > hi, hi, _sel(v < lo, lo, v))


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
        rs[0, j] = _sel(on, s0, o0)
        rs[1, j] = _sel(on, s1, o1)
        rs[2, j] = _sel(on, s2, o2)
        rs[3, j] = _sel(on, s3, o3)
        ur[0, j] = res
        i, neg, x = zig_layer(res)
        ok = x < _ZX[i + 1]
        old = nrm[d, j]
        nx[0, j] = _sel(on, _sel(neg, -x, x), old)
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
 K_TH, K_G, K_KD, K_GD, K_OFFD, K_TSD, K_RTD, K_HMAX, K_SHF, K_PH0, K_PH1, K_PH2, K_PH3, K_GS0, K_GS1) = range(36)
N_K = 36


def _kernel(ref, dstate, dp, PhiT, GamT, CrT, DrT, eidx, hk, hf, hfk, hs, hmax, htheta, shr, shw, shs, shfrac,
            elec, phis, gams, xs, z, u, seeds, rec, ev_count, rng_s, rng_c, net_ptr, net_ix, net_cf,
            net_rows, out_ptr, out_ix, out_cf, out_rows, vh_ix, vh_cf, i0_ix, i0_cf):
    """8 members of the stack under the DCA for ``ref.shape[0]`` samples (member index last everywhere).

    ref (n, 8); dstate (N_STATE, 8); dp (N_PARAMS, 8); PhiT (nz, nz, 8); GamT (nu, nz, 8); CrT (nz, ny, 8);
    DrT (nu, ny, 8); eidx (1, N_EI) shared; hk, hf, hfk, hs (nh, 8); hmax, htheta, shfrac (8,);
    shr, shw, shs (nsh, 8); elec (N_EL, 8); phis (4, 8); gams (2, 8); xs (3, 8); z (nz, 8); u (nu, 8);
    seeds int64 (8,) (< 0: noise off for that lane); rec (n, N_REC_BASE + 1, 8); ev_count int64 (N_EV, 8);
    rng_s uint64 (8, 4); rng_c (8, 2). State arrays are updated in place.
    The network products run over row blocks (see :func:`term_lists`): ``net_*`` for Phi z + Gamma u
    with x = [z; u], ``out_*`` for the used rows of C z + D u; ``vh_*`` is the Gamma[:, v_h] column and
    ``i0_*`` the current row of [C D] (applied to the new state); PhiT... are read for Gamma[q, v_h] only.
    """
    nz = z.shape[0]
    nu = u.shape[0]
    nh = hk.shape[0]
    nsh = shr.shape[0]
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
    acc = _local(RB, np.float64)
    vacc = _local(2, np.float64)
    fx = _local(7, np.float64)  # exchange with the scalar solve fallback  # v, dv of the trial (constant indices: registers)  # accumulators of one row block (constant indices: registers)
    nrm = _local(3, np.float64)
    rs = _local(4, np.uint64)
    ur = _local(1, np.uint64)
    nx = _local(1, np.float64)  # exchange with the scalar ziggurat fallback
    cnt = _local(N_EV, np.int64)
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
        P[K_NEAR_HI, j] = rail_hi - (1.0 - elec[EL_NEAR_RAIL, j]) * (rail_hi - rail_lo)
        P[K_NEAR_LO, j] = rail_lo + (1.0 - elec[EL_NEAR_RAIL, j]) * (rail_hi - rail_lo)
        P[K_IPEAK, j] = elec[EL_IPEAK, j]
        P[K_IAVG, j] = elec[EL_IAVG, j]
        P[K_ALPHA, j] = elec[EL_AVG_ALPHA, j]
        P[K_TH, j] = htheta[j]
        P[K_G, j] = GamT[ivh, iq, j]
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
            vs = i_now * P[K_RT, j] * P[K_ADC_GAIN, j] + P[K_ADC_OFF, j]
            an = P[K_ADC_NOISE, j]
            vsn = vs + an * nrm[0, j]
            vs = _sel(an > 0.0, vsn, vs)
            ar = P[K_ADC_R, j]
            cnt[EV_ADC_CLIP, j] += (vs > ar) | (vs < -ar)
            vs = _clip(vs, -ar, ar)
            vs = _quant(vs, P[K_ADC_LSB, j]) * (1.0 / P[K_ADC_NOM, j])
            disp = st[S_XS0, j]
            sn = P[K_SEN_NOISE, j]
            dispn = disp + sn * nrm[1, j]
            disp = _sel(sn > 0.0, dispn, disp)
            disp = _quant(disp, P[K_SEN_RES, j])
            q_est = st[S_QEST, j] + P[K_TSD, j] * (vs - P[K_OFFD, j]) * (1.0 / P[K_RTD, j])
            st[S_QEST, j] = q_est
            dac = P[K_KD, j] * (ref[n, j] - q_est) * (1.0 / P[K_GD, j])
            dr = P[K_DAC_R, j]
            cnt[EV_DAC_CLIP, j] += (dac > dr) | (dac < -dr)
            dac = _clip(dac, -dr, dr)
            dac = _quant(dac, P[K_DAC_LSB, j])
            hi_ = P[K_IN_HI, j]
            lo_ = P[K_IN_LO, j]
            cnt[EV_AMP_INPUT, j] += (dac > hi_) | (dac < lo_)
            amp_in = _clip(dac, lo_, hi_)
            am = P[K_AMP_NOISE, j]
            cmdn = amp_in + am * nrm[2, j]
            cmd = _sel(am > 0.0, cmdn, amp_in)
            ul[icmd, j] = cmd
            st[S_VH0, j] = ul[ivh, j]
            ul[ivh, j] = 0.0
            st[S_Q0, j] = zl[iq, j]
            rec[n, 0, j] = ref[n, j]
            rec[n, 1, j] = dac
            rec[n, 2, j] = zl[iv, j]
            rec[n, 3, j] = yl[1, j]
            rec[n, 4, j] = i_now
            rec[n, 5, j] = i_now * P[K_RT, j]
            rec[n, 6, j] = vs
            rec[n, 7, j] = zl[iq, j]
            rec[n, 8, j] = yl[3, j]
            rec[n, 9, j] = yl[4, j]
            rec[n, 10, j] = disp
            rec[n, 11, j] = q_est
            rec[n, 12, j] = vs
            rec[n, N_REC_BASE, j] = yl[4, j]
        # strain-hysteresis plays (pi_step), element outside, lane inside
        if nsh > 0:
            for j in range(W):
                nrm[0, j] = 0.0  # reused as the play sum (the deviate is consumed)
            for i in range(nsh):
                for j in range(W):
                    q0 = st[S_Q0, j]
                    rr = srl[i, j]
                    zz = min(max(ssl[i, j], q0 - rr), q0 + rr)
                    on = P[K_SHF, j] > 0.0
                    old = ssl[i, j]
                    ssl[i, j] = _sel(on, zz, old)
                    nrm[0, j] += swl[i, j] * zz
            for j in range(W):
                sf = P[K_SHF, j]
                h2 = sf * (nrm[0, j] - st[S_Q0, j])
                old = ul[ih2, j]
                ul[ih2, j] = _sel(sf > 0.0, h2, old)
        # the exact network: znew = Phi z + Gamma u
        _block_products(net_ptr, net_ix, net_cf, net_rows, xl, zn, acc)
        # implicit slip solve: first guess and first trial in vector form
        for j in range(W):
            th = P[K_TH, j]
            g = P[K_G, j]
            vh0 = st[S_VH0, j]
            q_free = zn[iq, j] + (1.0 - th) * g * vh0
            gg = th * g
            slope = st[S_SLOPE, j]
            hm = P[K_HMAX, j]
            st[S_QF, j] = q_free
            st[S_GG, j] = gg
            st[S_Q0, j] = (q_free + gg * (vh0 - slope * zl[iq, j])) / (1.0 - gg * slope)  # the guess
            st[S_LO, j] = q_free + gg * hm
            st[S_HI, j] = q_free - gg * hm
            vacc[0, j] = 0.0  # v
            vacc[1, j] = 0.0  # dv
        for i in range(nh):
            for j in range(W):
                q = st[S_Q0, j]
                ki = hkl[i, j]
                si = hsb[co + i, j]
                fi = hfl[i, j]
                fki = hfkl[i, j]
                e = ki * (q - si)
                up = e >= fi
                dn = e <= -fi
                # v += f | v -= f | v += e: one add of the selected term (a - b == a + (-b) exactly)
                vacc[0, j] = vacc[0, j] + _sel(up, fi, _sel(dn, -fi, e))
                # dv += k if elastic: dv >= +0.0 and never -0.0, so dv + 0.0 == dv exactly
                vacc[1, j] = vacc[1, j] + _sel(up | dn, 0.0, ki)
                sup = q - fki
                sdn = q + fki
                hsb[no + i, j] = _sel(up, sup, _sel(dn, sdn, si))
        for j in range(W):
            nrm[0, j] = vacc[0, j]
            nrm[1, j] = vacc[1, j]
        nfail = 0
        for j in range(W):
            q = st[S_Q0, j]
            q_free = st[S_QF, j]
            rres = q - q_free - st[S_GG, j] * nrm[0, j]
            ok = abs(rres) <= 1e-13 * (abs(q) + abs(q_free) + 1e-18)
            nfail += not ok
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
                if not abs(rres) <= 1e-13 * (abs(q) + abs(q_free) + 1e-18):
                    q, v, dv = newton_finish(q, q_free, fx[4, j], fx[5, j], fx[6, j], rres, fx[1, j],
                                             fx[2, j], hkl[:nh, j], hfl[:nh, j], hfkl[:nh, j], hsb[co:co + nh, j],
                                             hsb[no:no + nh, j])
                    fx[0, j] = q
                    fx[1, j] = v
                    fx[2, j] = dv
        for j in range(W):
            st[S_Q0, j] = fx[0, j]
            nrm[0, j] = fx[1, j]
            nrm[1, j] = fx[2, j]
        for j in range(W):
            th = P[K_TH, j]
            vh = nrm[0, j]
            st[S_SLOPE, j] = nrm[1, j]
            vh0 = st[S_VH0, j]
            nrm[2, j] = (1.0 - th) * vh0 + th * vh  # vmean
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
                v = zn[r, j]
                zl[r, j] = _sel(abs(v) > TINY, v, 0.0)
        for j in range(W):
            zv = zl[iv, j]
            rh = P[K_RAIL_HI, j]
            rl = P[K_RAIL_LO, j]
            cnt[EV_RAIL, j] += (zv > rh) | (zv < rl)
            zl[iv, j] = _clip(zv, rl, rh)
            i_new = nrm[1, j]
            avg = st[S_AVG, j] + P[K_ALPHA, j] * (abs(i_new) - st[S_AVG, j])
            st[S_AVG, j] = avg
            ip = P[K_IPEAK, j]
            ia = P[K_IAVG, j]
            st[S_LIM, j] = _sel(avg <= ia, ip, ia)
            v_amp = st[S_VH0, j]
            cnt[EV_NEAR_RAIL, j] += (v_amp > P[K_NEAR_HI, j]) | (v_amp < P[K_NEAR_LO, j])
            x0 = st[S_XS0, j]
            x1 = st[S_XS1, j]
            y4 = yl[4, j]
            a0 = P[K_PH0, j] * x0 + P[K_PH1, j] * x1 + P[K_GS0, j] * y4
            a1 = P[K_PH2, j] * x0 + P[K_PH3, j] * x1 + P[K_GS1, j] * y4
            st[S_XS0, j] = _sel(abs(a0) > TINY, a0, 0.0)
            st[S_XS1, j] = _sel(abs(a1) > TINY, a1, 0.0)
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


_f8_1, _f8_2, _f8_3 = types.float64[::1], types.float64[:, ::1], types.float64[:, :, ::1]
_i8_1, _i8_2 = types.int64[::1], types.int64[:, ::1]
SIG = types.void(_f8_2, _f8_2, _f8_2, _f8_3, _f8_3, _f8_3, _f8_3, _i8_2, _f8_2, _f8_2, _f8_2, _f8_2, _f8_1, _f8_1,
                 _f8_2, _f8_2, _f8_2, _f8_1, _f8_2, _f8_2, _f8_2, _f8_2, _f8_2, _f8_2, _i8_1, _f8_3, _i8_2,
                 types.uint64[:, ::1], _f8_2, _i8_1, _i8_1, _f8_3, _i8_2, _i8_1, _i8_1, _f8_3, _i8_2, _i8_1, _f8_2,
                 _i8_1, _f8_2)


def _compile(cache, slp=True):
    """Compile the kernel eagerly for SIG, with LLVM's SLP vectoriser on (numba's default is off).

    The j loops (trip count 8) are fully unrolled before the loop vectoriser runs, so only the SLP
    vectoriser packs them; numba reads ``config.SLP_VECTORIZE`` when it builds the pass pipeline, so it
    is switched on for this compilation only.
    """
    old = numba.config.SLP_VECTORIZE
    numba.config.SLP_VECTORIZE = 1 if slp else 0
    try:
        return njit(SIG, cache=cache, **OPTS)(_kernel)
    finally:
        numba.config.SLP_VECTORIZE = old


stack_dca_lanes8 = _compile(True)


def term_lists(PhiT, GamT, CrT, DrT, ivh, sparse=True, y_rows=(0, 1, 3, 4)):
    """Row-block term lists of the lane-stacked network products for :func:`stack_dca_lanes8`.

    The rows are grouped in blocks of RB; block b lists the columns c of x = [z; u] (z first, then u at
    nz + c: the scalar loop's order) with the RB coefficients per lane (``cf`` (K, RB, W); padding rows
    have zeros and row index -1). With ``sparse`` a column whose coefficients are exactly zero in every
    row of the block and every lane is left out; a zero coefficient inside a kept column adds a +-0
    product. Both leave every sum bit-identical: the accumulator starts at +0.0 and is never -0.0, so
    adding a +-0 product never changes it (finite states). ``y_rows``: the rows of C z + D u the loop
    uses (row 2, the source voltage, is never read).
    """
    nz, nu = PhiT.shape[0], GamT.shape[0]

    def keep(v):
        return not sparse or np.any(v != 0.0)

    def build(A, B, rowlist):
        blocks = [list(rowlist[i:i + RB]) for i in range(0, len(rowlist), RB)]
        ptr, ix, cf, rows = [0], [], [], []
        for blk in blocks:
            rows.append(blk + [-1] * (RB - len(blk)))
            for base, M in ((0, A), (nz, B)):
                for c in range(M.shape[0]):
                    co = np.zeros((RB, W))
                    for q, r in enumerate(blk):
                        co[q] = M[c, r]
                    if keep(co):
                        ix.append(base + c)
                        cf.append(co)
            ptr.append(len(ix))
        return (np.array(ptr, np.int64), np.array(ix, np.int64), np.ascontiguousarray(np.array(cf)),
                np.array(rows, np.int64).reshape(len(blocks), RB))

    net = build(PhiT, GamT, list(range(nz)))
    out = build(CrT, DrT, list(y_rows))
    rows = [r for r in range(nz) if keep(GamT[ivh, r])]
    vh_ix = np.array(rows, np.int64)
    vh_cf = np.ascontiguousarray(np.array([GamT[ivh, r] for r in rows], dtype=float).reshape(len(rows), W))
    i0 = [(c, CrT[c, 0]) for c in range(nz) if keep(CrT[c, 0])] + \
         [(nz + c, DrT[c, 0]) for c in range(nu) if keep(DrT[c, 0])]
    i0_ix = np.array([c for c, _ in i0], np.int64)
    i0_cf = np.ascontiguousarray(np.array([v for _, v in i0], dtype=float).reshape(len(i0), W))
    return net + out + (vh_ix, vh_cf, i0_ix, i0_cf)


def make_uncached(slp=True):
    """The same kernel compiled without the cache (for ``inspect_asm``)."""
    return _compile(False, slp)
