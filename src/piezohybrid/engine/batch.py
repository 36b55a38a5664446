"""Many simulations in one compiled call: one (twin, drive) parameter set per member, run across cores.

All members must share the array structure of the first (preset kind, state,
element and branch counts, drive kind): mechanism switches that keep the arrays'
shapes (noise, quantisation, offset, coupling, leakage, sensor dynamics) may be
mixed, and so may every parameter value. Each member has its own noise stream
(seed + member index).

Three kernels give the same result, member by member and bit for bit:

- ``"stack8"`` (``engine.stack8``): the stack under the DCA (one electrode, a
  dynamic amplifier, one plant step per sample, V_s before the DAC update), 8
  members per block vectorised across members, blocks in parallel. Members whose
  current reaches the amplifier's limit are re-run with ``closed_loop`` (the
  kernel counts such steps but does not re-solve them);
- ``"lanes"`` (``engine.lanes``): blocks of ``LANES`` members advance together,
  stage by stage, so the core overlaps the members' serial chains and the
  network products vectorise across members; blocks run in parallel
  (``numba.prange``). Needs one structure in the whole batch (the same index
  table, sub-steps, ADC timing and source mode);
- ``"members"``: ``loop.closed_loop`` once per member, members in parallel.

``kernel="auto"`` takes the first of stack8, lanes, members that the batch allows;
``BatchResult.kernel`` says which ran and ``BatchResult.kernel_note`` why a faster
one did not (stack8 is compiled on first use; if numba cannot build it, auto falls
back and says so).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from numba import njit, prange

from ..drive.base import Drive
from ..errors import PiezoTypeError, PiezoValueError, require_choice, require_int, require_signal
from ..plant import electronics as el
from ..plant.twin import CompiledPlant, Twin, compile_many
from ..plant.kernels import EI_Q, EI_UVH, slip_offsets
from . import stack8
from .lanes import LANES, from_lanes, lane_work_rows, lanes_batch, to_lanes
from .result import BatchResult
from .loop import closed_loop, work_size

_KERNELS = ("auto", "stack8", "lanes", "members")
# arrays whose member axis goes innermost in the lanes kernel (the others stay member-major)
_LANE_INNER = ("PhiT", "GamT", "CrT", "DrT", "signs", "hmax", "htheta", "shfrac", "isens", "elec", "phis", "gams",
               "xs", "z", "u", "native")
_STRUCTURAL = (el.EL_NSUB, el.EL_TIMING, el.EL_CURRENT_MODE, el.EL_SENSE_E)


@njit(cache=True, parallel=True)
def _batch_kernel(ref, kind, dstate, dparams, PhiT, GamT, CrT, DrT, CiT, DiT, eidx, signs, hk, hf, hfk, hs, hs_next, hmax,
                  htheta,
                  shr, shw, shs, shfrac, isens, elec, phis, gams, xs, z, u, seeds, rec, evc, evf, eve, work,
                  rng_s, rng_c, rec_src, stride):
    for b in prange(PhiT.shape[0]):
        closed_loop(ref[b], kind, dstate[b], dparams[b], PhiT[b], GamT[b], CrT[b], DrT[b], CiT[b], DiT[b],
                    eidx[b], signs[b], hk[b], hf[b], hfk[b], hs[b], hs_next[b], hmax[b], htheta[b], shr[b], shw[b], shs[b], shfrac[b],
                    isens[b], elec[b], phis[b], gams[b], xs[b], z[b], u[b], seeds[b], rec[b], evc[b],
                    evf[b], eve[b], work[b], rng_s[b], rng_c[b], rec_src, stride)


def simulate_batch(members: Sequence[tuple[Twin, Drive]], reference, *, reference_kind: str = "native",
                   ts: float | None = None, seed: int | None = 0, record: Sequence[str] = ("x_sensor",),
                   stride: int = 1, kernel: str = "auto") -> BatchResult:
    """Run every (twin, drive) member on ``reference`` (1-D, or 2-D with one row per member).

    ``reference`` is one sample per controller period, in each drive's native unit or,
    with ``reference_kind="displacement"``, in metres [m]; ``ts`` is the controller
    period [s] (None: each twin's own, which must then agree). ``record`` names the
    signals kept (of ``electronics.REC_NAMES``); ``stride`` keeps one sample in that
    many. ``seed`` None switches noise off; otherwise member b uses seed + b.
    ``kernel``: "auto", "stack8", "lanes" or "members" (module docstring). "stack8" on
    a batch it does not cover or on a numba that cannot build it, and "lanes" on a
    batch whose structure is not uniform, are errors. The result's ``kernel``,
    ``kernel_note`` and ``rerun`` say which kernel ran, why a faster one did not, and
    which members stack8 handed to ``closed_loop``.
    """
    require_choice("kernel", kernel, _KERNELS)
    prep = prepare_batch(members, reference, reference_kind=reference_kind, ts=ts, seed=seed, record=record,
                         stride=stride)
    rec, evc, info = run_prepared(prep, kernel, with_info=True)
    # one recorded signal: rec[:, :, 0] is already contiguous and is kept without a copy
    return BatchResult(prep.time, {k: np.ascontiguousarray(rec[:, :, c]) for c, k in enumerate(prep.record)}, evc,
                       el.EVENT_KINDS, **info)


@dataclass
class PreparedBatch:
    """The stacked per-member arrays of a batch, ready for a kernel (see :func:`prepare_batch`)."""

    arrays: dict
    code: int
    seeds: np.ndarray
    cols: np.ndarray
    rows: int
    stride: int
    time: np.ndarray
    record: tuple


def prepare_batch(members: Sequence[tuple[Twin, Drive]], reference, *, reference_kind: str = "native",
                  ts: float | None = None, seed: int | None = 0, record: Sequence[str] = ("x_sensor",),
                  stride: int = 1) -> PreparedBatch:
    """Validate a batch and compile and stack its members (arguments as :func:`simulate_batch`)."""
    if not members:
        raise PiezoValueError("members: expected at least one (twin, drive) pair, got none")
    for b, pair in enumerate(members):
        if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and isinstance(pair[0], Twin)
                and isinstance(pair[1], Drive)):
            got = (f"({', '.join(type(x).__name__ for x in pair)})" if isinstance(pair, (tuple, list))
                   else type(pair).__name__)
            raise PiezoTypeError(f"members[{b}]: expected a (Twin, Drive) pair, got {got}")
    require_choice("reference_kind", reference_kind, ("native", "displacement"))
    stride = require_int("stride", stride, minimum=1)
    if isinstance(record, str):
        raise PiezoTypeError(f"record: expected a sequence of signal names, got the string {record!r} "
                             f"(write ({record!r},))")
    for name in record:
        if name not in el.REC_NAMES:
            raise PiezoValueError(f"record: expected names from {list(el.REC_NAMES)}, got {name!r}")
    ref = np.asarray(reference, dtype=float)
    B = len(members)
    if ref.ndim == 1:
        ref = require_signal("reference", ref, min_length=2)  # one row for every member (not copied B times)
    elif ref.ndim != 2 or ref.shape[0] != B:
        raise PiezoValueError(f"reference: expected shape (n,) or ({B}, n), got {ref.shape}")
    else:
        for b in range(B):  # each member's row, as a 1-D reference is checked
            require_signal(f"reference[{b}]", ref[b], min_length=2)
    plants = _compile_members(members, ts)
    packs = [_pack(twin, drive, ref if ref.ndim == 1 else ref[b], reference_kind, plants[b])
             for b, (twin, drive) in enumerate(members)]
    first = packs[0]
    for b, p in enumerate(packs[1:], start=1):
        if p["code"] != first["code"]:
            raise PiezoValueError(f"members[{b}]: drive kind differs from members[0] (a batch runs one kind of drive)")
        if p["elec"][el.EL_TS] != first["elec"][el.EL_TS]:
            raise PiezoValueError(f"members[{b}]: controller period {p['elec'][el.EL_TS]:g} s differs from "
                                  f"members[0]'s {first['elec'][el.EL_TS]:g} s; give ts or use one sample rate")
        for key, arr in p.items():
            if key != "code" and getattr(arr, "shape", ()) != getattr(first[key], "shape", ()):
                raise PiezoValueError(f"members[{b}]: structure differs from members[0] in {key!r} "
                                      f"({np.shape(arr)} vs {np.shape(first[key])}); a batch needs one structure")
    # np.array of equal-shaped arrays stacks them as np.stack does, in one pass (np.stack is 2-10x slower here)
    st = {k: np.ascontiguousarray(np.array([p[k] for p in packs])) for k in first if k != "code"}
    n = ref.shape[-1]
    rows = (n + stride - 1) // stride
    cols = np.array([el.REC_NAMES.index(name) for name in record], dtype=np.int64)
    if seed is None:
        seeds = np.full(B, -1, dtype=np.int64)
    else:
        seed = require_int("seed", seed, minimum=0)
        if seed + B - 1 > np.iinfo(np.int64).max:
            raise PiezoValueError(f"seed: expected a value <= {np.iinfo(np.int64).max - B + 1} for {B} members "
                                  f"(member b uses seed + b), got {seed}")
        seeds = seed + np.arange(B, dtype=np.int64)
    ts_used = float(first["elec"][el.EL_TS])
    return PreparedBatch(st, int(first["code"]), seeds, cols, rows, stride, np.arange(rows) * stride * ts_used,
                         tuple(record))


def run_prepared(prep: PreparedBatch, kernel: str = "auto", with_info: bool = False):
    """Run a prepared batch: (record (members, rows, signals), event counts (members, kinds)).

    With ``with_info`` a third item: {"kernel": the kernel that ran, "kernel_note": why auto did not
    take a faster one, "rerun": members stack8 handed to closed_loop}.
    """
    require_choice("kernel", kernel, _KERNELS)
    st = prep.arrays
    n = st["native"].shape[1]
    stride = require_int("prep.stride", prep.stride, minimum=1)
    if prep.rows != -(-n // stride):  # the kernels write rows 0 .. rows - 1 without bounds checks
        raise PiezoValueError(f"prep.rows: expected {-(-n // stride)} rows for {n} samples at stride {stride}, "
                              f"got {prep.rows!r}")
    uniform = _uniform_structure(st)
    why8 = uniform if uniform is not None else stack8_unsupported(st, prep.code, prep.cols)
    if kernel == "stack8" and why8 is not None:
        raise PiezoValueError(f"kernel: 'stack8' does not cover this batch: {why8}")
    if kernel == "lanes" and uniform is not None:
        raise PiezoValueError(f"kernel: 'lanes' needs one structure in the whole batch; {uniform}")
    note = ""
    if kernel in ("auto", "stack8") and why8 is None:
        blocks, err = _stack8_build()
        if blocks is not None:
            rec, evc, rerun = _run_stack8(blocks, st, prep.code, prep.seeds, prep.cols, prep.rows, prep.stride)
            info = {"kernel": "stack8", "kernel_note": "", "rerun": rerun}
            return (rec, evc, info) if with_info else (rec, evc)
        if kernel == "stack8":
            raise PiezoValueError(f"kernel: 'stack8' could not be built on this numba ({err})")
        note = f"stack8 could not be built ({err})"
    elif kernel == "auto":
        note = f"stack8: {why8}"
    use_lanes = kernel == "lanes" or (kernel == "auto" and uniform is None)
    if kernel == "auto" and not use_lanes:
        note += f"; lanes: {uniform}"
    run = _run_lanes if use_lanes else _run_members
    rec, evc = run(st, prep.code, prep.seeds, prep.cols, prep.rows, prep.stride)
    info = {"kernel": "lanes" if use_lanes else "members", "kernel_note": note if kernel == "auto" else "",
            "rerun": ()}
    return (rec, evc, info) if with_info else (rec, evc)


def stack8_unsupported(st: dict[str, np.ndarray], code: int, cols: np.ndarray) -> str | None:
    """None if the stacked batch ``st`` (one structure) fits the stack8 kernel, else what keeps it out."""
    return stack8.unsupported(st["eidx"][0], st["elec"], st["signs"], code, st["PhiT"].shape[1],
                              st["GamT"].shape[1], cols)


def _stack8_build():
    """(the compiled stack8 block kernel, None), or (None, the error) if numba cannot build it."""
    try:
        return stack8.build(), None
    except Exception as exc:  # noqa: BLE001 - any failure of numba's internals falls back to the general kernels
        return None, f"{type(exc).__name__}: {exc}"


def _run_stack8(kernel, st, code, seeds, cols, rows, stride):
    """The stack8 kernel on members padded to whole blocks of 8; members that reached the current limit
    are re-run with ``closed_loop`` (``_run_members``). Returns (rec, evc, the re-run member indices)."""
    W = stack8.W
    B = seeds.shape[0]
    Bp = -(-B // W) * W
    pick = np.minimum(np.arange(Bp), B - 1)

    def inner(a, read_only=False):  # (B, ...) -> blocks (nb, ..., W), member innermost; a view of st only if read_only
        out = to_lanes(a if Bp == B else a[pick], True, W)
        # to_lanes returns a view when the move is trivial (a member axis next to size-1 axes): the kernel
        # updates its state arrays in place, and the prepared batch must not change
        return out if read_only or not np.shares_memory(out, a) else out.copy()

    PhiT, GamT, CrT, DrT = (inner(st[k], read_only=True) for k in ("PhiT", "GamT", "CrT", "DrT"))
    ivh = int(st["eidx"][0, 0, EI_UVH])
    terms = stack8.term_lists(PhiT, GamT, CrT, DrT, ivh)
    nb = Bp // W
    rec = np.empty((nb, rows, cols.size, W))  # the kernel writes every row
    evc = np.zeros((nb, el.N_EV, W), dtype=np.int64)
    hfk = slip_offsets(st["hk"], st["hf"])
    iq = int(st["eidx"][0, 0, EI_Q])
    kernel(inner(st["native"], read_only=True), inner(st["dstate"]), inner(st["dparams"]),
           np.ascontiguousarray(GamT[:, ivh, iq, :]),
           np.ascontiguousarray(st["eidx"][0]), inner(st["hk"][:, 0]), inner(st["hf"][:, 0]), inner(hfk[:, 0]),
           inner(st["hs"][:, 0]), inner(st["hmax"][:, 0]), inner(st["htheta"][:, 0]), inner(st["shr"][:, 0]),
           inner(st["shw"][:, 0]), inner(st["shs"][:, 0]), inner(st["shfrac"][:, 0]), inner(st["elec"]),
           inner(st["phis"]), inner(st["gams"]), inner(st["xs"]), inner(st["z"]), inner(st["u"]), inner(seeds), rec,
           evc, np.zeros((nb, W, 4), dtype=np.uint64), np.zeros((nb, W, 2)), *terms, cols, int(stride))
    rec = from_lanes(rec)[:B]
    evc = from_lanes(evc)[:B]
    over = np.flatnonzero(evc[:, el.EV_CURRENT_PEAK] > 0)
    if over.size:
        sub = {k: v[over] for k, v in st.items()}
        rec_o, evc_o = _run_members(sub, code, seeds[over], cols, rows, stride)
        rec[over] = rec_o
        evc[over] = evc_o
    return rec, evc, tuple(int(b) for b in over)


def _uniform_structure(st: dict[str, np.ndarray]) -> str | None:
    """None if every member has member 0's index table and structural electronics values, else what differs."""
    if np.any(st["eidx"] != st["eidx"][:1]):
        return "the members' plant index tables differ"
    for k in _STRUCTURAL:
        if np.any(st["elec"][:, k] != st["elec"][0, k]):
            return f"electronics entry {k} (sub-steps, ADC timing, source mode or sensing electrode) differs"
    return None


def _run_members(st, code, seeds, cols, rows, stride):
    """The per-member kernel: ``closed_loop`` for each member, members across threads (``st`` is not modified)."""
    B = seeds.shape[0]
    rec = np.zeros((B, rows, cols.size))
    evc = np.zeros((B, el.N_EV), dtype=np.int64)
    work = np.zeros((B, work_size(st["PhiT"].shape[1], st["eidx"].shape[1], st["CrT"].shape[2])))
    _batch_kernel(st["native"], code, st["dstate"].copy(), st["dparams"], st["PhiT"], st["GamT"], st["CrT"],
                  st["DrT"], st["CiT"], st["DiT"], st["eidx"], st["signs"], st["hk"], st["hf"],
                  slip_offsets(st["hk"], st["hf"]), st["hs"].copy(), np.zeros_like(st["hs"]), st["hmax"], st["htheta"],
                  st["shr"], st["shw"], st["shs"].copy(), st["shfrac"], st["isens"], st["elec"], st["phis"], st["gams"],
                  st["xs"].copy(), st["z"].copy(), st["u"].copy(), seeds, rec, evc, np.zeros((B, el.N_EV)), np.zeros((B, el.N_EV)), work,
                  np.zeros((B, 4), dtype=np.uint64), np.zeros((B, 2)), cols, stride)
    return rec, evc


def _run_lanes(st, code, seeds, cols, rows, stride):
    """The lanes kernel: members padded to whole blocks of ``LANES`` (copies of the last member, dropped after)."""
    B = seeds.shape[0]
    Bp = -(-B // LANES) * LANES
    pick = np.minimum(np.arange(Bp), B - 1)
    lanes = {k: to_lanes(st[k][pick], k in _LANE_INNER) for k in _LANE_INNER + ("dstate", "dparams", "hk", "hf",
                                                                               "hs", "shr", "shw", "shs")}
    hfk = to_lanes(slip_offsets(st["hk"], st["hf"])[pick], False)
    nb = Bp // LANES
    nz, E, ny = st["PhiT"].shape[1], st["eidx"].shape[1], st["CrT"].shape[2]
    seeds_b = to_lanes(seeds[pick], False)
    rec = np.zeros((nb, rows, cols.size, LANES))
    evc = np.zeros((nb, el.N_EV, LANES), dtype=np.int64)
    w = np.zeros((nb, lane_work_rows(nz, E, ny, ny - E - 3), LANES))
    lanes_batch(lanes["native"], code, lanes["dstate"], lanes["dparams"], lanes["PhiT"], lanes["GamT"], lanes["CrT"],
                lanes["DrT"], np.ascontiguousarray(st["eidx"][0]), lanes["signs"], lanes["hk"], lanes["hf"], hfk,
                lanes["hs"], np.zeros_like(lanes["hs"]), lanes["hmax"], lanes["htheta"], lanes["shr"], lanes["shw"],
                lanes["shs"], lanes["shfrac"], lanes["isens"], lanes["elec"], lanes["phis"], lanes["gams"],
                lanes["xs"], lanes["z"], lanes["u"], seeds_b, rec, evc, np.zeros((nb, el.N_EV, LANES)),
                np.zeros((nb, el.N_EV, LANES)), w, np.zeros((nb, LANES, 5)),
                np.zeros((nb, LANES, 4), dtype=np.uint64), np.zeros((nb, LANES, 2)), cols, stride)
    return from_lanes(rec)[:B], from_lanes(evc)[:B]


def _compile_members(members: Sequence[tuple[Twin, Drive]], ts) -> list[CompiledPlant]:
    """The members' compiled plants, in order: members that share a Twin and a plant configuration share
    one plant, and the twins of one configuration are compiled together (``plant.twin.compile_many``)."""
    by_cfg: dict = {}  # configuration -> (PlantConfig, {id(twin): twin})
    keys = []
    for twin, drive in members:
        cfg = drive.plant_config()
        ck = (cfg.source, cfg.c_series, cfg.r_parallel, cfg.adc_timing)
        by_cfg.setdefault(ck, (cfg, {}))[1].setdefault(id(twin), twin)  # members keeps every twin alive
        keys.append((ck, id(twin)))
    compiled = {(ck, tid): cp for ck, (cfg, twins) in by_cfg.items()
                for tid, cp in zip(twins, compile_many(list(twins.values()), ts, cfg))}
    return [compiled[k] for k in keys]


def _pack(twin: Twin, drive: Drive, ref: np.ndarray, reference_kind: str, cp: CompiledPlant) -> dict[str, Any]:
    native = drive.reference_from_displacement(twin, ref, cp.ts) if reference_kind == "displacement" else ref
    dparams = drive.params(twin, cp.ts)
    st = cp.init_state()
    return {"native": np.ascontiguousarray(native, dtype=float), "code": drive.code, "dparams": dparams,
            "dstate": drive.init_state(dparams), "PhiT": cp.PhiT, "GamT": cp.GamT, "CrT": cp.CrT, "DrT": cp.DrT,
            "CiT": cp.CiT, "DiT": cp.DiT, "eidx": cp.eidx, "signs": cp.signs, "hk": cp.hk, "hf": cp.hf,
            "hs": st["hs"], "hmax": cp.hmax, "htheta": cp.htheta, "shr": cp.shr, "shw": cp.shw, "shs": st["shs"], "shfrac": cp.shfrac,
            "isens": cp.isens, "elec": cp.elec, "phis": cp.phis, "gams": cp.gams, "xs": st["xs"], "z": st["z"],
            "u": st["u"], "n_modes": len(cp.mode_names)}
