"""Experiment registry and result type.

An experiment is a function ``run(quick: bool, seed: int) -> ExperimentResult``
registered under a stable id (``ch3-hysteresis-10hz``). Its result holds the
metrics (name -> number; the unit is in the name), the thesis's published
values under the same names where it gives them, notes that say how each
metric is measured and why it may differ, the parameters used, and a function
that draws its figures on demand.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import re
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
    id: str
    title: str
    func: Callable[..., ExperimentResult]

    def run(self, quick: bool = False, seed: int = 0) -> ExperimentResult:
        return self.func(quick=quick, seed=seed)


REGISTRY: dict[str, Experiment] = {}


def experiment(exp_id: str, title: str):
    """Decorator registering ``func(quick, seed)`` under ``exp_id``."""
    def wrap(func):
        if exp_id in REGISTRY:
            raise PiezoValueError(f"experiment id {exp_id!r} registered twice")
        REGISTRY[exp_id] = Experiment(exp_id, title, func)
        return func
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


@contextlib.contextmanager
def _recording_presets() -> Iterator[dict[str, str]]:
    """Record every twin built inside the block: '{preset name}' -> hash of its values as used (overrides
    included); a preset used with different overrides appears as 'name#2', 'name#3'."""
    from ..plant.twin import Twin
    seen: dict[str, str] = {}
    original = Twin.__init__

    def init(self, *args, **kwargs):
        original(self, *args, **kwargs)
        h = preset_hash(self.preset.values)
        if h not in seen.values():
            name, k = self.preset.name, 2
            key = name
            while key in seen:
                key, k = f"{name}#{k}", k + 1
            seen[key] = h
    Twin.__init__ = init
    try:
        yield seen
    finally:
        Twin.__init__ = original


def run_one(exp_id: str, quick: bool = False, seed: int = 0, figures: bool = True) -> dict[str, Any]:
    """Run one experiment and return its report entry: ``to_dict()`` plus ``wall_time_s`` [s] (the run,
    figures excluded), ``presets`` (name -> hash as used), ``seed``, ``quick`` and, if ``figures``,
    ``figures``: a list of {name, png, svg} (bytes) drawn from the result."""
    exp = get(exp_id)
    with _recording_presets() as presets:
        t0 = time.perf_counter()
        res = exp.run(quick=quick, seed=seed)
        wall = time.perf_counter() - t0
    entry = res.to_dict()
    entry.update({"wall_time_s": round(wall, 3), "presets": dict(presets), "seed": seed, "quick": quick})
    if figures and res.figures is not None:
        from ..report.html import draw_figures
        entry["figures"] = draw_figures(res.figures())
    return entry


def default_jobs() -> int:
    """The cores this process may use (at least 1)."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # pragma: no cover - not Linux
        return max(os.cpu_count() or 1, 1)


def run_many(exp_ids: Sequence[str], quick: bool = False, seed: int = 0, figures: bool = True, jobs: int = 1,
             progress: Callable[[str, dict[str, Any]], None] | None = None,
             cost: dict[str, float] | None = None) -> list[dict[str, Any]]:
    """:func:`run_one` for each id, in ``jobs`` worker processes (1: in this process), entries in the order
    of ``exp_ids``. ``progress(exp_id, entry)`` is called as each experiment finishes. ``cost``: expected
    wall times [s] (e.g. of an earlier run); workers take the costliest first (unknown ones before all),
    so the longest experiment does not start last.

    Each experiment is seeded by ``seed`` alone, so the entries do not depend on ``jobs`` (apart from the
    wall times). Workers are forked, so experiments registered at run time are seen by them.
    """
    if not isinstance(jobs, int) or jobs < 1:
        raise PiezoValueError(f"jobs: expected an integer >= 1, got {jobs!r}")
    for eid in exp_ids:
        get(eid)
    jobs = min(jobs, len(exp_ids))
    out: dict[str, dict[str, Any]] = {}
    if jobs <= 1:
        for eid in exp_ids:
            out[eid] = run_one(eid, quick, seed, figures)
            if progress:
                progress(eid, out[eid])
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed
        ctx = mp.get_context("fork")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            known = cost or {}
            order = sorted(exp_ids, key=lambda e: -known.get(e, math.inf))
            futures = {pool.submit(run_one, eid, quick, seed, figures): eid for eid in order}
            for fut in as_completed(futures):
                eid = futures[fut]
                out[eid] = fut.result()
                if progress:
                    progress(eid, out[eid])
    return [out[eid] for eid in exp_ids]
