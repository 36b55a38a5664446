"""Many simulations in one compiled call: one (twin, drive) parameter set per member, run across cores.

All members must share the structure of the first (same preset kind, the same
mechanisms, hysteresis element counts and drive kind); their parameter values
may differ. Members run in parallel with ``numba.prange``; each has its own
noise stream (seed + member index).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numba import njit, prange

from ..drive.base import Drive
from ..errors import PiezoValueError, require_int, require_signal
from ..plant import electronics as el
from ..plant.twin import Twin
from .loop import closed_loop, work_size


@dataclass
class BatchResult:
    """Recorded signals of every member: ``signals[name]`` has shape (members, rows)."""

    time: np.ndarray
    signals: dict[str, np.ndarray]
    event_counts: np.ndarray  # (members, n_event_kinds)
    event_kinds: tuple

    def events(self, member: int) -> dict[str, int]:
        """Event counts of one member by kind (kinds with no event left out)."""
        return {k: int(c) for k, c in zip(self.event_kinds, self.event_counts[member]) if c}


@njit(cache=True, parallel=True)
def _batch_kernel(ref, kind, dstate, dparams, PhiT, GamT, CrT, DrT, CiT, DiT, eidx, signs, hk, hf, hs, hs_next, hmax,
                  htheta,
                  shr, shw, shs, shfrac, isens, elec, phis, gams, xs, z, u, seeds, rec, evc, evf, eve, work,
                  rng_s, rng_c, rec_src, stride):
    for b in prange(PhiT.shape[0]):
        closed_loop(ref[b], kind, dstate[b], dparams[b], PhiT[b], GamT[b], CrT[b], DrT[b], CiT[b], DiT[b],
                    eidx[b], signs[b], hk[b], hf[b], hs[b], hs_next[b], hmax[b], htheta[b], shr[b], shw[b], shs[b], shfrac[b],
                    isens[b], elec[b], phis[b], gams[b], xs[b], z[b], u[b], seeds[b], rec[b], evc[b],
                    evf[b], eve[b], work[b], rng_s[b], rng_c[b], rec_src, stride)


def simulate_batch(members: Sequence[tuple[Twin, Drive]], reference, *, reference_kind: str = "native",
                   ts: float | None = None, seed: int | None = 0, record: Sequence[str] = ("x_sensor",),
                   stride: int = 1) -> BatchResult:
    """Run every (twin, drive) member on ``reference`` (1-D, or 2-D with one row per member).

    ``record`` names the signals kept (of ``electronics.REC_NAMES``); ``stride``
    keeps one sample in that many. ``seed`` None switches noise off; otherwise
    member b uses seed + b.
    """
    if not members:
        raise PiezoValueError("members: expected at least one (twin, drive) pair, got none")
    stride = require_int("stride", stride, minimum=1)
    for name in record:
        if name not in el.REC_NAMES:
            raise PiezoValueError(f"record: expected names from {list(el.REC_NAMES)}, got {name!r}")
    ref = np.asarray(reference, dtype=float)
    B = len(members)
    if ref.ndim == 1:
        ref = np.tile(require_signal("reference", ref, min_length=2), (B, 1))
    elif ref.ndim != 2 or ref.shape[0] != B:
        raise PiezoValueError(f"reference: expected shape (n,) or ({B}, n), got {ref.shape}")
    compiled: dict = {}  # members that share a Twin and a plant configuration share one compiled plant
    packs = [_pack(twin, drive, ref[b], reference_kind, ts, compiled) for b, (twin, drive) in enumerate(members)]
    first = packs[0]
    for b, p in enumerate(packs[1:], start=1):
        if p["code"] != first["code"]:
            raise PiezoValueError(f"members[{b}]: drive kind differs from members[0] (a batch runs one kind of drive)")
        if p["elec"][el.EL_TS] != first["elec"][el.EL_TS]:
            raise PiezoValueError(f"members[{b}]: controller period {p['elec'][el.EL_TS]:g} s differs from "
                                  f"members[0]'s {first['elec'][el.EL_TS]:g} s; give ts or use one sample rate")
        for key, arr in p.items():
            if key != "code" and np.shape(arr) != np.shape(first[key]):
                raise PiezoValueError(f"members[{b}]: structure differs from members[0] in {key!r} "
                                      f"({np.shape(arr)} vs {np.shape(first[key])}); a batch needs one structure")
    st = {k: np.ascontiguousarray(np.stack([p[k] for p in packs])) for k in first if k != "code"}
    n = ref.shape[1]
    rows = (n + stride - 1) // stride
    cols = [el.REC_NAMES.index(name) for name in record]
    rec = np.zeros((B, rows, len(cols)))
    evc = np.zeros((B, el.N_EV), dtype=np.int64)
    evf = np.zeros((B, el.N_EV))
    eve = np.zeros((B, el.N_EV))
    work = np.zeros((B, work_size(first["PhiT"].shape[0], first["eidx"].shape[0], first["CrT"].shape[1])))
    if seed is None:
        seeds = np.full(B, -1, dtype=np.int64)
    else:
        seed = require_int("seed", seed, minimum=0)
        if seed + B - 1 > np.iinfo(np.int64).max:
            raise PiezoValueError(f"seed: expected a value <= {np.iinfo(np.int64).max - B + 1} for {B} members "
                                  f"(member b uses seed + b), got {seed}")
        seeds = seed + np.arange(B, dtype=np.int64)
    _batch_kernel(st["native"], int(first["code"]), st["dstate"], st["dparams"], st["PhiT"], st["GamT"], st["CrT"],
                  st["DrT"], st["CiT"], st["DiT"], st["eidx"], st["signs"], st["hk"], st["hf"], st["hs"], np.zeros_like(st["hs"]),
                  st["hmax"], st["htheta"],
                  st["shr"], st["shw"], st["shs"], st["shfrac"], st["isens"], st["elec"], st["phis"], st["gams"],
                  st["xs"], st["z"], st["u"], seeds, rec, evc, evf, eve, work,
                  np.zeros((B, 4), dtype=np.uint64), np.zeros((B, 2)), np.array(cols, dtype=np.int64), stride)
    ts_used = float(first["elec"][el.EL_TS])
    return BatchResult(np.arange(rows) * stride * ts_used, {k: rec[:, :, c].copy() for c, k in enumerate(record)},
                       evc, el.EVENT_KINDS)


def _pack(twin: Twin, drive: Drive, ref: np.ndarray, reference_kind: str, ts, compiled: dict) -> dict[str, Any]:
    cfg = drive.plant_config()
    key = (id(twin), cfg.source, cfg.c_series, cfg.r_parallel, cfg.adc_timing, ts)
    if key not in compiled:
        compiled[key] = (twin, twin.compile(ts, cfg))  # the twin is kept so its id stays unique
    cp = compiled[key][1]
    native = drive.reference_from_displacement(twin, ref, cp.ts) if reference_kind == "displacement" else ref
    dparams = drive.params(twin, cp.ts)
    st = cp.init_state()
    return {"native": np.ascontiguousarray(native, dtype=float), "code": drive.code, "dparams": dparams,
            "dstate": drive.init_state(dparams), "PhiT": cp.PhiT, "GamT": cp.GamT, "CrT": cp.CrT, "DrT": cp.DrT,
            "CiT": cp.CiT, "DiT": cp.DiT, "eidx": cp.eidx, "signs": cp.signs, "hk": cp.hk, "hf": cp.hf,
            "hs": st["hs"], "hmax": cp.hmax, "htheta": cp.htheta, "shr": cp.shr, "shw": cp.shw, "shs": st["shs"], "shfrac": cp.shfrac,
            "isens": cp.isens, "elec": cp.elec, "phis": cp.phis, "gams": cp.gams, "xs": st["xs"], "z": st["z"],
            "u": st["u"], "n_modes": len(cp.mode_names)}
