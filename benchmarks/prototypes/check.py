"""Bit identity and speed of lanes8.stack_dca_lanes8 against bench_loop.stack_dca_loop (one thread).

Usage: python benchmarks/prototypes/check.py [n_check] [n_time] [--asm]
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import piezohybrid as ph  # noqa: E402
from piezohybrid.bench_loop import stack_dca_loop, supported  # noqa: E402
from piezohybrid.plant import electronics as el  # noqa: E402
from piezohybrid.plant.kernels import EI_NHYST, EI_NSH, EI_UVH, slip_offsets  # noqa: E402

import lanes8  # noqa: E402

STACK = "nec-ae0505d44h40"
W = 8
SPARSE = os.environ.get("SPARSE", "1") == "1"  # leave out the all-lane-zero terms of the network products


def build(n):
    drive = ph.drive.DCA(offset=0.0)
    members = []
    for j in range(W):
        twin = ph.Twin(STACK).with_overrides({"sensing.sensing_resistor": 45.0 + 2.5 * j})
        ts = twin.sample_time
        cp = twin.compile(ts, drive.plant_config())
        assert supported(cp, drive)
        t = np.arange(n) * ts
        ref_m = 1e-5 * (1 - np.cos(2 * np.pi * 10.0 * t)) / 2
        native = np.ascontiguousarray(drive.reference_from_displacement(twin, ref_m), dtype=float)
        dp = drive.params(twin, ts)
        mode = os.environ.get("SEED_MODE", "j")  # j: seed j; off: noise off (-1); mixed: odd lanes off
        seed = j if mode == "j" else (-1 if mode == "off" or j % 2 else j)
        members.append(dict(cp=cp, native=native, dp=dp, ds=drive.init_state(dp), st=cp.init_state(), seed=seed))
    return members


def single_args(m, rec, ev):
    cp, st = m["cp"], m["st"]
    return (m["native"], m["ds"], m["dp"], cp.PhiT, cp.GamT, cp.CrT, cp.DrT, cp.eidx, cp.hk, cp.hf,
            slip_offsets(cp.hk, cp.hf), st["hs"], np.zeros_like(st["hs"]), cp.hmax, cp.htheta, cp.shr, cp.shw,
            st["shs"], cp.shfrac, cp.elec, cp.phis, cp.gams, st["xs"], st["z"], st["u"], m["seed"], rec, ev,
            np.zeros(cp.PhiT.shape[0]), np.zeros(cp.CrT.shape[1]), np.zeros(4, np.uint64), np.zeros(2))


def stackl(arrs):
    return np.ascontiguousarray(np.stack([np.asarray(a, dtype=float) for a in arrs], axis=-1))


def lanes_args(ms, rec, ev):
    cps = [m["cp"] for m in ms]
    sts = [m["st"] for m in ms]
    for cp in cps[1:]:
        assert np.array_equal(cp.eidx, cps[0].eidx)
    nh = int(cps[0].eidx[0, EI_NHYST])
    nsh = int(cps[0].eidx[0, EI_NSH])
    assert cps[0].hk.shape[1] == nh and cps[0].shr.shape[1] == nsh
    lanes = dict(
        ref=stackl([m["native"] for m in ms]),
        dstate=stackl([m["ds"] for m in ms]),
        dp=stackl([m["dp"] for m in ms]),
        PhiT=stackl([cp.PhiT for cp in cps]), GamT=stackl([cp.GamT for cp in cps]),
        CrT=stackl([cp.CrT for cp in cps]), DrT=stackl([cp.DrT for cp in cps]),
        eidx=cps[0].eidx,
        hk=stackl([cp.hk[0] for cp in cps]), hf=stackl([cp.hf[0] for cp in cps]),
        hfk=stackl([slip_offsets(cp.hk, cp.hf)[0] for cp in cps]), hs=stackl([st["hs"][0] for st in sts]),
        hmax=stackl([cp.hmax[0] for cp in cps]), htheta=stackl([cp.htheta[0] for cp in cps]),
        shr=stackl([cp.shr[0] for cp in cps]), shw=stackl([cp.shw[0] for cp in cps]),
        shs=stackl([st["shs"][0] for st in sts]), shfrac=stackl([cp.shfrac[0] for cp in cps]),
        elec=stackl([cp.elec for cp in cps]), phis=stackl([cp.phis for cp in cps]),
        gams=stackl([cp.gams for cp in cps]), xs=stackl([st["xs"] for st in sts]),
        z=stackl([st["z"] for st in sts]), u=stackl([st["u"] for st in sts]),
        seeds=np.array([m["seed"] for m in ms], np.int64), rec=rec, ev_count=ev,
        rng_s=np.zeros((W, 4), np.uint64), rng_c=np.zeros((W, 2)))
    tl = lanes8.term_lists(lanes["PhiT"], lanes["GamT"], lanes["CrT"], lanes["DrT"], int(cps[0].eidx[0, EI_UVH]),
                           sparse=SPARSE)
    for key, val in zip(("net_ptr", "net_ix", "net_cf", "net_rows", "out_ptr", "out_ix", "out_cf", "out_rows",
                         "vh_ix", "vh_cf", "i0_ix", "i0_cf"), tl):
        lanes[key] = val
    return lanes


def call_lanes(kernel, L):
    kernel(L["ref"], L["dstate"], L["dp"], L["PhiT"], L["GamT"], L["CrT"], L["DrT"], L["eidx"], L["hk"], L["hf"],
           L["hfk"], L["hs"], L["hmax"], L["htheta"], L["shr"], L["shw"], L["shs"], L["shfrac"], L["elec"],
           L["phis"], L["gams"], L["xs"], L["z"], L["u"], L["seeds"], L["rec"], L["ev_count"], L["rng_s"],
           L["rng_c"], L["net_ptr"], L["net_ix"], L["net_cf"], L["net_rows"], L["out_ptr"], L["out_ix"], L["out_cf"],
           L["out_rows"], L["vh_ix"], L["vh_cf"], L["i0_ix"], L["i0_cf"])


def check(n):
    ms = build(n)
    nc = el.N_REC_BASE + 1
    L = lanes_args(ms, np.zeros((n, nc, W)), np.zeros((el.N_EV, W), np.int64))  # before the singles mutate state
    recs, evs = [], []
    for m in ms:
        rec = np.zeros((n, nc))
        ev = np.zeros(el.N_EV, np.int64)
        stack_dca_loop(*single_args(m, rec, ev))
        recs.append(rec)
        evs.append(ev)
    call_lanes(lanes8.stack_dca_lanes8, L)
    bad = []
    for j, m in enumerate(ms):
        for col in range(nc):
            if not np.array_equal(recs[j][:, col], L["rec"][:, col, j]):
                k = np.flatnonzero(recs[j][:, col] != L["rec"][:, col, j])[0]
                bad.append(f"lane {j} rec col {col} first differs at sample {k}")
        if not np.array_equal(evs[j], L["ev_count"][:, j]):
            bad.append(f"lane {j} events {evs[j]} vs {L['ev_count'][:, j]}")
        st = m["st"]
        for key, a, b in (("z", st["z"], L["z"][:, j]), ("u", st["u"], L["u"][:, j]), ("hs", st["hs"][0], L["hs"][:, j]),
                          ("shs", st["shs"][0], L["shs"][:, j]), ("xs0:2", st["xs"][:2], L["xs"][:2, j]),
                          ("q_est", m["ds"], L["dstate"][:, j])):
            if not np.array_equal(a, b):
                bad.append(f"lane {j} final {key} differs")
    span = [np.ptp(r[:, el.REC_X]) for r in recs]
    print(f"check n={n}: {'BIT-IDENTICAL' if not bad else 'MISMATCH'}; x ptp per lane (um)",
          np.round(np.array(span) * 1e6, 3), "events lane0", evs[0])
    for b in bad[:20]:
        print("  ", b)
    return not bad


def timing(n, rounds=3):
    """Interleaved rounds (8 single runs, then one lanes run); minima of wall and CPU time."""
    ms = build(n)
    nc = el.N_REC_BASE + 1
    rec1 = np.zeros((n, nc))
    recL = np.zeros((n, nc, W))
    t_single, t_lanes = [], []
    c_single, c_lanes = [], []  # CPU time of this process (less sensitive to other load on the machine)
    for _ in range(rounds):
        tot = 0.0
        ctot = 0.0
        for m in ms:
            m["st"] = m["cp"].init_state()
            m["ds"] = ph.drive.DCA(offset=0.0).init_state(m["dp"])
            args = single_args(m, rec1, np.zeros(el.N_EV, np.int64))
            c0 = time.process_time()
            t0 = time.perf_counter()
            stack_dca_loop(*args)
            tot += time.perf_counter() - t0
            ctot += time.process_time() - c0
        t_single.append(tot)
        c_single.append(ctot)
        for m in ms:
            m["st"] = m["cp"].init_state()
            m["ds"] = ph.drive.DCA(offset=0.0).init_state(m["dp"])
        L = lanes_args(ms, recL, np.zeros((el.N_EV, W), np.int64))
        c0 = time.process_time()
        t0 = time.perf_counter()
        call_lanes(lanes8.stack_dca_lanes8, L)
        t_lanes.append(time.perf_counter() - t0)
        c_lanes.append(time.process_time() - c0)
    s = min(t_single) / (n * W) * 1e9
    lz = min(t_lanes) / (n * W) * 1e9
    print(f"timing n={n}, {rounds} rounds, minima: single {s:.2f} ns/member-step, lanes8 {lz:.2f} ns/member-step, "
          f"ratio {s / lz:.2f}x")
    print("  all rounds wall single (s):", np.round(t_single, 4), "lanes (s):", np.round(t_lanes, 4))
    cs = min(c_single) / (n * W) * 1e9
    cl = min(c_lanes) / (n * W) * 1e9
    print(f"  CPU-time minima: single {cs:.2f} ns/member-step, lanes8 {cl:.2f} ns/member-step, ratio {cs / cl:.2f}x")


def asm_report():
    import re
    k = lanes8.make_uncached()
    ms = build(64)
    L = lanes_args(ms, np.zeros((64, el.N_REC_BASE + 1, W)), np.zeros((el.N_EV, W), np.int64))
    call_lanes(k, L)
    asm = k.inspect_asm(k.signatures[0])
    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, "lanes8.s"), "w") as fh:
        fh.write(asm)
    lines = [ln.strip() for ln in asm.splitlines() if ln.startswith("\t") and not ln.strip().startswith(".")]
    fp = [ln for ln in lines if re.match(r"v(add|sub|mul|div|fmadd|fmsub|fnmadd|max|min|cmp|blendm|rndscale|and|or|xor|mov(a|u)p)[a-z0-9]*", ln)]
    def count(pat):
        return sum(1 for ln in fp if re.search(pat, ln))
    print("asm lines:", len(lines))
    for reg in ("zmm", "ymm", "xmm"):
        pk = count("pd.*%" + reg)
        sc = count("sd\\s.*%" + reg)
        print(f"  {reg}: packed pd ops {pk}, scalar sd ops {sc}")
    for op in ("vmulpd", "vaddpd", "vsubpd", "vdivpd", "vfmadd", "vrndscalepd", "vcmppd", "vblendmpd", "vmaxpd",
               "vminpd", "vmulsd", "vaddsd", "vdivsd", "vucomisd"):
        print(f"  {op}: {sum(1 for ln in lines if ln.startswith(op))}", end=";")
    print()


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    n_check = int(args[0]) if args else 20000
    n_time = int(args[1]) if len(args) > 1 else 400000
    if "--asm" in sys.argv:
        asm_report()
    ok = check(n_check)
    if n_time > 0:
        timing(n_time, int(os.environ.get("ROUNDS", "3")))
    sys.exit(0 if ok else 1)
