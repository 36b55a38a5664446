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
- ``"members"``: ``loop.closed_loop`` once per member, members in parallel (any
  drive, user drives included).

Both kernels call the same stage functions (``plant.stages``) and the same drive
laws. ``kernel="auto"`` takes stack8 where the batch allows it, else members;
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
from ..plant.compiled import Hysteresis, PlantArrays, PlantState, member_arrays, member_state
from ..plant.twin import CompiledPlant, Twin, compile_many
from ..plant.kernels import EI_Q, EI_UVH
from . import stack8
from .loop import Record, Scratch, closed_loop, work_size
from .result import BatchResult
from .shape import shape_of

_KERNELS = ("auto", "stack8", "members")
_STRUCTURAL = (el.EL_NSUB, el.EL_TIMING, el.EL_CURRENT_MODE, el.EL_SENSE_E)


@njit(cache=True, parallel=True)
def _batch_kernel(drive, shape, ref, dstate, dparams, plant, st, scratch, record):
    """``closed_loop`` for every member (the structures' leading axis), members across threads; ``shape`` the
    facts the members share (``engine.shape.shape_of``)."""
    for b in prange(ref.shape[0]):
        closed_loop(drive, shape, ref[b], dstate[b], dparams[b], member_arrays(plant, b), member_state(st, b),
                    Scratch(scratch.work[b], scratch.hs_next[b], scratch.rng_s[b], scratch.rng_c[b], scratch.seed[b]),
                    Record(record.rec[b], record.rec_src, record.stride, record.ev_count[b], record.ev_first[b],
                           record.ev_extreme[b]))


def simulate_batch(members: Sequence[tuple[Twin, Drive]], reference, *, reference_kind: str = "native",
                   ts: float | None = None, seed: int | None = 0, record: Sequence[str] = ("x_sensor",),
                   stride: int = 1, kernel: str = "auto", progress=None, chunk: int | None = None) -> BatchResult:
    """Run every (twin, drive) member on ``reference`` (1-D, or 2-D with one row per member).

    ``reference`` is one sample per controller period, in each drive's native unit or,
    with ``reference_kind="displacement"``, in metres [m]; ``ts`` is the controller
    period [s] (None: each twin's own, which must then agree). ``record`` names the
    signals kept (of ``electronics.REC_NAMES``); ``stride`` keeps one sample in that
    many. ``seed`` None switches noise off; otherwise member b uses seed + b.
    ``kernel``: "auto", "stack8" or "members" (module docstring). "stack8" on a batch it
    does not cover or on a numba that cannot build it is an error. The result's ``kernel``,
    ``kernel_note`` and ``rerun`` say which kernel ran, why a faster one did not, and
    which members stack8 handed to ``closed_loop``.

    ``progress``: None (nothing), a mode of :class:`piezohybrid.report.progress.Progress` ("auto": a bar on
    a terminal, a line per step otherwise; "bar", "lines", "quiet"), or an object with ``step(label)``.
    With progress the members run in chunks of ``chunk`` (default: 32 per thread, whole blocks of 8), one
    compiled call and one progress step per chunk, never per sample; each member's result is the same as
    in one call, bit for bit (members are independent, each with its own seed).
    """
    require_choice("kernel", kernel, _KERNELS)
    prep = prepare_batch(members, reference, reference_kind=reference_kind, ts=ts, seed=seed, record=record,
                         stride=stride)
    rec, evc, info = run_prepared(prep, kernel, with_info=True, progress=progress, chunk=chunk)
    _check_finite(rec, prep)
    # one recorded signal: rec[:, :, 0] is already contiguous and is kept without a copy
    return BatchResult(prep.time, {k: np.ascontiguousarray(rec[:, :, c]) for c, k in enumerate(prep.record)}, evc,
                       el.EVENT_KINDS, **info)


def _check_finite(rec: np.ndarray, prep) -> None:
    """Raise a one-line error naming the member, the signal and the time [s] of the first recorded value that is
    not finite (rec: (members, rows, signals)): a drive's step that returned NaN or inf, or a diverged plant."""
    bad = ~np.isfinite(rec)
    if bad.any():
        b, k, c = (int(i) for i in np.unravel_index(int(np.argmax(bad)), rec.shape))
        raise PiezoValueError(f"member {b}: expected finite recorded signals, got {float(rec[b, k, c])!r} in "
                              f"{prep.record[c]!r} at t = {prep.time[k]:.6g} s (a drive command that is not a "
                              f"finite number, or a plant that diverged)")


@dataclass
class PreparedBatch:
    """The stacked per-member arrays of a batch, ready for a kernel (see :func:`prepare_batch`)."""

    arrays: dict
    drive: Any  # the members' drive tag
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
        if p["drive"].key != first["drive"].key:
            raise PiezoValueError(f"members[{b}]: drive kind differs from members[0] (a batch runs one kind of drive)")
        if p["elec"][el.EL_TS] != first["elec"][el.EL_TS]:
            raise PiezoValueError(f"members[{b}]: controller period {p['elec'][el.EL_TS]:g} s differs from "
                                  f"members[0]'s {first['elec'][el.EL_TS]:g} s; give ts or use one sample rate")
        for key, arr in p.items():
            if key != "drive" and getattr(arr, "shape", ()) != getattr(first[key], "shape", ()):
                raise PiezoValueError(f"members[{b}]: structure differs from members[0] in {key!r} "
                                      f"({np.shape(arr)} vs {np.shape(first[key])}); a batch needs one structure")
    # np.array of equal-shaped arrays stacks them as np.stack does, in one pass (np.stack is 2-10x slower here)
    st = {k: np.ascontiguousarray(np.array([p[k] for p in packs])) for k in first if k != "drive"}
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
    return PreparedBatch(st, first["drive"], seeds, cols, rows, stride, np.arange(rows) * stride * ts_used,
                         tuple(record))


def _chunk_size(chunk: int | None, n_members: int) -> int:
    """Members per chunk of a batch run with progress: ``chunk``, or 32 per numba thread, whole blocks of 8."""
    if chunk is None:
        import numba
        chunk = 4 * stack8.W * max(numba.get_num_threads(), 1)
    chunk = require_int("chunk", chunk, minimum=1)
    return min(chunk, n_members)


def run_prepared(prep: PreparedBatch, kernel: str = "auto", with_info: bool = False, progress=None,
                 chunk: int | None = None):
    """Run a prepared batch: (record (members, rows, signals), event counts (members, kinds)).

    With ``with_info`` a third item: {"kernel": the kernel that ran, "kernel_note": why auto did not
    take a faster one, "rerun": members stack8 handed to closed_loop}. ``progress`` and ``chunk``: as
    :func:`simulate_batch` (members in chunks, one compiled call and one progress step per chunk).
    """
    require_choice("kernel", kernel, _KERNELS)
    if progress is not None:
        return _run_in_chunks(prep, kernel, with_info, progress, chunk)
    st = prep.arrays
    n = st["native"].shape[1]
    stride = require_int("prep.stride", prep.stride, minimum=1)
    if prep.rows != -(-n // stride):  # the kernels write rows 0 .. rows - 1 without bounds checks
        raise PiezoValueError(f"prep.rows: expected {-(-n // stride)} rows for {n} samples at stride {stride}, "
                              f"got {prep.rows!r}")
    uniform = _uniform_structure(st)
    why8 = uniform if uniform is not None else stack8_unsupported(st, prep.drive, prep.cols)
    if kernel == "stack8" and why8 is not None:
        raise PiezoValueError(f"kernel: 'stack8' does not cover this batch: {why8}")
    note = ""
    if kernel in ("auto", "stack8") and why8 is None:
        blocks, err = _stack8_build()
        if blocks is not None:
            rec, evc, rerun = _run_stack8(blocks, st, prep.drive, prep.seeds, prep.cols, prep.rows, prep.stride)
            info = {"kernel": "stack8", "kernel_note": "", "rerun": rerun}
            return (rec, evc, info) if with_info else (rec, evc)
        if kernel == "stack8":
            raise PiezoValueError(f"kernel: 'stack8' could not be built on this numba ({err})")
        note = f"stack8 could not be built ({err})"
    elif kernel == "auto":
        note = f"stack8: {why8}"
    rec, evc = _run_members(st, prep.drive, prep.seeds, prep.cols, prep.rows, prep.stride)
    info = {"kernel": "members", "kernel_note": note if kernel == "auto" else "", "rerun": ()}
    return (rec, evc, info) if with_info else (rec, evc)


def _run_in_chunks(prep: PreparedBatch, kernel: str, with_info: bool, progress, chunk: int | None):
    """:func:`run_prepared` chunk by chunk of members, a progress step after each (same results, member by member)."""
    from ..report.progress import Progress
    B = prep.seeds.shape[0]
    size = _chunk_size(chunk, B)
    starts = list(range(0, B, size))
    own = isinstance(progress, str)
    bar = Progress(len(starts), "batch", progress) if own else progress
    if not callable(getattr(bar, "step", None)):
        raise PiezoTypeError(f"progress: expected None, a progress mode or an object with step(label), "
                             f"got {type(progress).__name__}")
    # the kernel auto takes is decided on the whole batch (and said as run_prepared says it), so every
    # chunk runs the same one
    note = ""
    if kernel == "auto":
        why = _uniform_structure(prep.arrays) or stack8_unsupported(prep.arrays, prep.drive, prep.cols)
        err = None if why is not None else _stack8_build()[1]
        note = f"stack8: {why}" if why is not None else ("" if err is None else f"stack8 could not be built ({err})")
        kernel = "stack8" if why is None and err is None else "members"
    recs, evcs, rerun, info = [], [], [], {}
    try:
        for a in starts:
            b = min(a + size, B)
            part = PreparedBatch({k: v[a:b] for k, v in prep.arrays.items()}, prep.drive, prep.seeds[a:b],
                                 prep.cols, prep.rows, prep.stride, prep.time, prep.record)
            rec, evc, info = run_prepared(part, kernel, with_info=True)
            recs.append(rec)
            evcs.append(evc)
            rerun += [a + m for m in info["rerun"]]
            bar.step(f"members {b}/{B} ({info['kernel']})")
    finally:
        if own:
            bar.close()
    rec, evc = np.concatenate(recs), np.concatenate(evcs)
    if not with_info:
        return rec, evc
    return rec, evc, {"kernel": info["kernel"], "kernel_note": note, "rerun": tuple(rerun)}


def stack8_unsupported(st: dict[str, np.ndarray], drive, cols: np.ndarray) -> str | None:
    """None if the stacked batch ``st`` (one structure, drive tag ``drive``) fits the stack8 kernel, else why not."""
    return stack8.unsupported(st["eidx"][0], st["elec"], st["signs"], drive, st["PhiT"].shape[1],
                              st["GamT"].shape[1], cols)


def _stack8_build():
    """(the compiled stack8 block kernel, None), or (None, the error) if numba cannot build it."""
    try:
        return stack8.build(), None
    except Exception as exc:  # noqa: BLE001 - any failure of numba's internals falls back to the general kernels
        return None, f"{type(exc).__name__}: {exc}"


def _run_stack8(kernel, st, drive, seeds, cols, rows, stride):
    """The stack8 kernel on members padded to whole blocks of 8; members that reached the current limit
    are re-run with ``closed_loop`` (``_run_members``). Returns (rec, evc, the re-run member indices)."""
    W = stack8.W
    B = seeds.shape[0]
    Bp = -(-B // W) * W
    pick = np.minimum(np.arange(Bp), B - 1)

    def inner(a, read_only=False):  # (B, ...) -> blocks (nb, ..., W), member innermost; a view of st only if read_only
        out = stack8.to_blocks(a if Bp == B else a[pick])
        # to_blocks returns a view when the move is trivial (a member axis next to size-1 axes): the kernel
        # updates its state arrays in place, and the prepared batch must not change
        return out if read_only or not np.shares_memory(out, a) else out.copy()

    PhiT, GamT, CrT, DrT = (inner(st[k], read_only=True) for k in ("PhiT", "GamT", "CrT", "DrT"))
    ivh = int(st["eidx"][0, 0, EI_UVH])
    terms = stack8.term_lists(PhiT, GamT, CrT, DrT, ivh)
    nb = Bp // W
    rec = np.empty((nb, rows, cols.size, W))  # the kernel writes every row
    evc = np.zeros((nb, el.N_EV, W), dtype=np.int64)
    iq = int(st["eidx"][0, 0, EI_Q])
    hyst = Hysteresis(*(inner(st[k][:, 0]) for k in Hysteresis._fields))  # the one electrode's
    blocks = stack8.Block(inner(st["native"], read_only=True), inner(st["dstate"]), inner(st["dparams"]),
                          np.ascontiguousarray(GamT[:, ivh, iq, :]), inner(st["hs"][:, 0]),
                          inner(st["shs"][:, 0]), inner(st["elec"]), inner(st["phis"]), inner(st["gams"]),
                          inner(st["xs"]), inner(st["z"]), inner(st["u"]), inner(seeds), rec, evc,
                          np.zeros((nb, W, 4), dtype=np.uint64), np.zeros((nb, W, 2)))
    kernel(blocks, hyst, stack8.Terms(*terms), np.ascontiguousarray(st["eidx"][0]), cols, int(stride))
    rec = stack8.from_blocks(rec)[:B]
    evc = stack8.from_blocks(evc)[:B]
    over = np.flatnonzero(evc[:, el.EV_CURRENT_PEAK] > 0)
    if over.size:
        sub = {k: v[over] for k, v in st.items()}
        rec_o, evc_o = _run_members(sub, drive, seeds[over], cols, rows, stride)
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


def _run_members(st, drive, seeds, cols, rows, stride):
    """The per-member kernel: ``closed_loop`` for each member, members across threads (``st`` is not modified)."""
    B = seeds.shape[0]
    rec = np.zeros((B, rows, cols.size))
    evc = np.zeros((B, el.N_EV), dtype=np.int64)
    plant = PlantArrays(*(st[k] for k in PlantArrays._fields))
    state = PlantState(*(st[k].copy() for k in PlantState._fields))
    nz, E, ny = st["PhiT"].shape[1], st["eidx"].shape[1], st["CrT"].shape[2]
    scratch = Scratch(np.zeros((B, work_size(nz, E, ny))), np.zeros_like(st["hs"]), np.zeros((B, 4), dtype=np.uint64),
                      np.zeros((B, 2)), seeds)
    record = Record(rec, cols, int(stride), evc, np.zeros((B, el.N_EV)), np.zeros((B, el.N_EV)))
    _batch_kernel(drive, shape_of(st["eidx"], st["elec"]), st["native"], st["dstate"].copy(), st["dparams"], plant, state,
                  scratch, record)
    return rec, evc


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
    return {"native": np.ascontiguousarray(native, dtype=float), "drive": drive.tag(), "dparams": dparams,
            "dstate": drive.init_state(dparams), **cp.arrays._asdict(), **st._asdict(), "n_modes": len(cp.mode_names)}
