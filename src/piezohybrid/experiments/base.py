"""Experiment registry and result type.

An experiment is a function ``run(quick: bool, seed: int) -> ExperimentResult``
registered under a stable id (``ch3-hysteresis-10hz``). Its result holds the
metrics (name -> number; the unit is in the name), the thesis's published
values under the same names where it gives them, notes that say how each
metric is measured and why it may differ, the parameters used, the twins it ran
(their presets as used are hashed into the report's provenance), and a function
that draws its figures on demand.

A long experiment may be split into independent parts (:func:`split_experiment`):
``parts(quick)`` names them, ``run_part(key, quick, seed)`` computes one (seeded
by ``seed`` alone, so it gives the same numbers in any process and any order)
and ``combine(partials, quick, seed)`` builds the result from all of them, in
the order ``parts`` names them. :func:`run_many` hands the parts to its workers
like whole experiments, so the longest experiment no longer bounds the job; a
serial run computes the same parts one after the other.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from ..errors import PiezoValueError


@dataclass
class ExperimentResult:
    """What one experiment measured on the twin, beside the thesis's numbers."""

    id: str
    title: str
    metrics: dict[str, float]
    published: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)
    figures: Callable[[], dict[str, Any]] | None = None
    #: The twins the experiment ran (``plant.twin.Twin``), each once; run_one hashes their presets as used.
    twins: Sequence[Any] = ()

    def to_dict(self) -> dict[str, Any]:
        """JSON-safe dictionary (figures are not included)."""
        return {"id": self.id, "title": self.title, "metrics": _clean(self.metrics),
                "published": _clean(self.published), "notes": list(self.notes), "params": _clean(self.params),
                "source": "digital twin (piezohybrid), not the thesis's rig: compare with 'published'"}


def _clean(d):
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if isinstance(d, float):
        return d if math.isfinite(d) else None
    if isinstance(d, np.ndarray):
        return _clean(d.tolist())
    if isinstance(d, np.generic):
        return _clean(d.item())
    return d


@dataclass
class Experiment:
    """A registered experiment: ``func(quick, seed)``, or, when split, its parts and their combination."""

    id: str
    title: str
    func: Callable[..., ExperimentResult]
    parts: Callable[[bool], Sequence[str]] | None = None
    run_part: Callable[..., Any] | None = None
    combine: Callable[..., ExperimentResult] | None = None

    def part_keys(self, quick: bool = False) -> list[str]:
        """The parts of a split experiment, in their combination order ([] for one that is not split)."""
        return [] if self.parts is None else list(self.parts(quick))

    def run(self, quick: bool = False, seed: int = 0) -> ExperimentResult:
        return self.func(quick=quick, seed=seed)


REGISTRY: dict[str, Experiment] = {}


def _register(exp: Experiment) -> None:
    if exp.id in REGISTRY:
        raise PiezoValueError(f"experiment id {exp.id!r} registered twice")
    REGISTRY[exp.id] = exp


def experiment(exp_id: str, title: str):
    """Decorator registering ``func(quick, seed)`` under ``exp_id``."""
    def wrap(func):
        _register(Experiment(exp_id, title, func))
        return func
    return wrap


def split_experiment(exp_id: str, title: str, parts: Callable[[bool], Sequence[str]],
                     run_part: Callable[..., Any]):
    """Decorator registering ``combine(partials, quick, seed)`` under ``exp_id`` as an experiment of parts.

    ``parts(quick)`` names the parts (strings, in combination order), ``run_part(key, quick, seed)``
    computes one (its return value crosses process boundaries: plain data and arrays), and the
    decorated ``combine`` receives ``{key: partial}`` in the order of ``parts``. Returns a function
    ``(quick, seed) -> ExperimentResult`` that runs the parts one after the other and combines them
    (what a serial run does; :func:`run_many` with workers runs the same parts in parallel).
    """
    def wrap(combine):
        def serial(quick: bool = False, seed: int = 0) -> ExperimentResult:
            return combine({k: run_part(k, quick, seed) for k in parts(quick)}, quick, seed)
        serial.__name__ = combine.__name__
        serial.__doc__ = combine.__doc__
        _register(Experiment(exp_id, title, serial, parts, run_part, combine))
        return serial
    return wrap


def get(exp_id: str) -> Experiment:
    """The experiment registered as ``exp_id`` (clear error listing the ids otherwise)."""
    _load_all()
    if exp_id not in REGISTRY:
        raise PiezoValueError(f"experiment: expected one of {sorted(REGISTRY)}, got {exp_id!r}")
    return REGISTRY[exp_id]


def ids() -> list[str]:
    """All registered experiment ids, in thesis order (by chapter, then in the order each module registers them).

    Sorted, not the registry's order: a module imported on its own (``experiments.ch6``) registers before
    :func:`_load_all` imports the others.
    """
    _load_all()
    return sorted(REGISTRY, key=_chapter)


def _chapter(exp_id: str) -> int:
    m = re.match(r"ch(\d+)-", exp_id)
    return int(m.group(1)) if m else 10**6


def _load_all() -> None:
    from . import ch3, ch4, ch5, ch6  # noqa: F401  (register on import)


# --- running: one experiment as the report needs it, and many in parallel processes -------------------------
def preset_hash(values: dict) -> str:
    """SHA-256 (first 16 hex digits) of a preset's values as canonical JSON (sorted keys)."""
    text = json.dumps(_clean(values), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def preset_hashes(twins: Sequence[Any]) -> dict[str, str]:
    """'{preset name}' -> hash of its values as used (overrides included) for each distinct preset among
    ``twins``; a preset used with different values appears as 'name#2', 'name#3', in the order given."""
    seen: dict[str, str] = {}
    for tw in twins:
        h = preset_hash(tw.preset.values)
        if h in seen.values():
            continue
        name, k = tw.preset.name, 2
        key = name
        while key in seen:
            key, k = f"{name}#{k}", k + 1
        seen[key] = h
    return seen


#: Setters and getters of the thread count of the OpenBLAS builds numpy and scipy load (plain and suffixed names).
_BLAS_SETTERS = ("openblas_set_num_threads", "scipy_openblas_set_num_threads", "scipy_openblas_set_num_threads64_")
_BLAS_GETTERS = ("openblas_get_num_threads", "scipy_openblas_get_num_threads", "scipy_openblas_get_num_threads64_")


def _openblas_libraries() -> list[tuple[Any, Any]]:
    """(setter, getter) of every OpenBLAS library loaded in this process (found in /proc/self/maps; none
    elsewhere or for another BLAS)."""
    import ctypes
    paths = []
    try:
        with open("/proc/self/maps", encoding="utf-8") as f:
            for line in f:
                path = line.split()[-1] if len(line.split()) >= 6 else ""
                if "openblas" in os.path.basename(path).lower() and path not in paths:
                    paths.append(path)
    except OSError:
        return []
    out = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        setter = next((getattr(lib, n) for n in _BLAS_SETTERS if hasattr(lib, n)), None)
        getter = next((getattr(lib, n) for n in _BLAS_GETTERS if hasattr(lib, n)), None)
        if setter is not None and getter is not None:
            setter.argtypes, getter.restype = [ctypes.c_int], ctypes.c_int
            out.append((setter, getter))
    return out


@contextlib.contextmanager
def single_threaded_blas() -> Iterator[int]:
    """Run the block with one BLAS thread (numpy's and scipy's OpenBLAS), restoring the counts after it.

    The experiments' parallelism is their processes (``run_many``) and parts. OpenBLAS splits a least-squares
    solve over threads in a way that moves its last digits (about 1e-13 relative), so with its default of
    one thread per core the numbers depended on the machine and on what else ran beside them; with parallel
    workers those threads also competed for the same cores (on a busy 2-core machine a 10000 x 200 solve
    took 20 times longer). Yields the number of libraries set (0: no OpenBLAS found, nothing changed).
    """
    libs = _openblas_libraries()
    before = [get() for _, get in libs]
    for set_, _ in libs:
        set_(1)
    try:
        yield len(libs)
    finally:
        for (set_, _), n in zip(libs, before):
            set_(n)


def _entry(exp_id: str, res: ExperimentResult, wall: float, quick: bool, seed: int, figures: bool) -> dict[str, Any]:
    """The report entry of a result: ``to_dict()`` plus wall time, presets, seed, quick and the figures."""
    if res.id != exp_id:
        raise PiezoValueError(f"experiment {exp_id!r}: expected a result with that id, got {res.id!r}")
    entry = res.to_dict()
    entry.update({"wall_time_s": round(wall, 3), "presets": preset_hashes(res.twins), "seed": seed,
                  "quick": quick})
    if figures and res.figures is not None:
        from ..report.html import draw_figures
        entry["figures"] = draw_figures(res.figures())
    return entry


def run_one(exp_id: str, quick: bool = False, seed: int = 0, figures: bool = True) -> dict[str, Any]:
    """Run one experiment and return its report entry: ``to_dict()`` plus ``wall_time_s`` [s] (the run,
    figures excluded), ``presets`` (name -> hash of each twin's preset as used, from the result's
    ``twins``), ``seed``, ``quick`` and, if ``figures``, ``figures``: a list of {name, png, svg} (bytes)
    drawn from the result."""
    exp = get(exp_id)
    with single_threaded_blas():
        t0 = time.perf_counter()
        res = exp.run(quick=quick, seed=seed)
        wall = time.perf_counter() - t0
    return _entry(exp_id, res, wall, quick, seed, figures)


def _run_part(exp_id: str, key: str, quick: bool, seed: int) -> tuple[Any, float]:
    """One part of a split experiment in a worker: (its partial result, wall time [s])."""
    with single_threaded_blas():
        t0 = time.perf_counter()
        out = get(exp_id).run_part(key, quick, seed)
        return out, time.perf_counter() - t0


def _combine(exp_id: str, partials: dict[str, Any], part_wall: float, quick: bool, seed: int,
             figures: bool) -> dict[str, Any]:
    """The entry of a split experiment from its parts (in a worker); its wall time is the parts' sum plus
    the combination's."""
    with single_threaded_blas():
        t0 = time.perf_counter()
        res = get(exp_id).combine(partials, quick, seed)
        wall = part_wall + time.perf_counter() - t0
    return _entry(exp_id, res, wall, quick, seed, figures)


def task_count(exp_ids: Sequence[str], quick: bool = False) -> int:
    """Progress steps of :func:`run_many` with ``part_progress``: one per experiment and one per part."""
    return sum(1 + len(get(eid).part_keys(quick)) for eid in exp_ids)


def default_jobs() -> int:
    """The cores this process may use (at least 1)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


def fork_safe() -> bool:
    """False once this process has started numba's OpenMP threads (a parallel kernel has run): GNU OpenMP
    cannot be forked, and a forked worker would abort. Other threading layers, or none started, fork."""
    from numba.np.ufunc import parallel as npp
    if not getattr(npp, "_is_initialized", False):
        return True
    import numba
    return numba.threading_layer() != "omp"


def _one_fit_thread() -> None:
    """A worker process's fits run on one thread (``ident.normal.fit_threads``): the parallelism is the workers,
    and a fit's second thread would compete with the other worker for its core (the results do not change)."""
    os.environ.setdefault("PIEZOHYBRID_FIT_THREADS", "1")


def run_many(exp_ids: Sequence[str], quick: bool = False, seed: int = 0, figures: bool = True, jobs: int = 1,
             progress: Callable[[str, dict[str, Any]], None] | None = None,
             cost: dict[str, float] | None = None,
             part_progress: Callable[[str, str, float], None] | None = None) -> list[dict[str, Any]]:
    """:func:`run_one` for each id, in ``jobs`` worker processes (1: in this process), entries in the order
    of ``exp_ids``. ``progress(exp_id, entry)`` is called as each experiment finishes, and
    ``part_progress(exp_id, part, wall_s)`` as each part of a split experiment does (then
    :func:`task_count` steps in all). ``cost``: expected
    wall times [s] (e.g. of an earlier run); workers take the costliest first (unknown ones before all),
    so the longest experiment does not start last. A split experiment's parts are handed out as tasks of
    their own (each costed at its share of the experiment's time), and its parts are combined in a worker
    as soon as the last one is done.

    Each experiment (and each part) is seeded by ``seed`` alone, so the entries do not depend on ``jobs``
    (apart from the wall times). Workers are forked, so experiments registered at run time are seen by them.
    """
    if not isinstance(jobs, int) or jobs < 1:
        raise PiezoValueError(f"jobs: expected an integer >= 1, got {jobs!r}")
    exps = {eid: get(eid) for eid in exp_ids}
    tasks = [(eid, key) for eid in exp_ids for key in (exps[eid].part_keys(quick) or [None])]
    jobs = min(jobs, len(tasks))
    out: dict[str, dict[str, Any]] = {}
    if jobs > 1 and not fork_safe():
        print("piezohybrid: running the experiments one after another in this process: it has started numba's "
              "OpenMP threads, and a forked worker would abort", file=sys.stderr)
        jobs = 1
    if jobs <= 1:
        for eid in exp_ids:
            keys = exps[eid].part_keys(quick)
            if keys:  # part by part, as the workers would (the serial experiment is the same combination)
                partials, walls = {}, 0.0
                for key in keys:
                    partials[key], wall = _run_part(eid, key, quick, seed)
                    walls += wall
                    if part_progress:
                        part_progress(eid, key, wall)
                out[eid] = _combine(eid, partials, walls, quick, seed, figures)
            else:
                out[eid] = run_one(eid, quick, seed, figures)
            if progress:
                progress(eid, out[eid])
        return [out[eid] for eid in exp_ids]
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    known = cost or {}

    def expected(task):
        eid, key = task
        n = len(exps[eid].part_keys(quick)) or 1
        return known.get(eid, math.inf) / n
    ctx = mp.get_context("fork")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_one_fit_thread) as pool:
        futures = {}
        for eid, key in sorted(tasks, key=lambda t: -expected(t)):  # stable: equal costs keep their order
            fut = (pool.submit(run_one, eid, quick, seed, figures) if key is None
                   else pool.submit(_run_part, eid, key, quick, seed))
            futures[fut] = (eid, key)
        partials: dict[str, dict[str, Any]] = {eid: {} for eid, key in tasks if key is not None}
        walls: dict[str, float] = dict.fromkeys(partials, 0.0)
        while futures:
            done, _ = wait(futures, return_when=FIRST_COMPLETED)
            for fut in done:
                eid, key = futures.pop(fut)
                if key is None:  # a whole experiment, or the combination of a split one's parts
                    out[eid] = fut.result()
                    if progress:
                        progress(eid, out[eid])
                    continue
                partials[eid][key], wall = fut.result()
                walls[eid] += wall
                if part_progress:
                    part_progress(eid, key, wall)
                keys = exps[eid].part_keys(quick)
                if len(partials[eid]) == len(keys):
                    ordered = {k: partials[eid][k] for k in keys}
                    futures[pool.submit(_combine, eid, ordered, walls[eid], quick, seed, figures)] = (eid, None)
    return [out[eid] for eid in exp_ids]
