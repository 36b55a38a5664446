"""Experiment registry and result type.

An experiment is a function ``run(quick: bool, seed: int) -> ExperimentResult``
registered under a stable id (``ch3-hysteresis-10hz``). Its result holds the
metrics (name -> number; the unit is in the name), the thesis's published
values under the same names where it gives them, notes that say how each
metric is measured and why it may differ, the parameters used, and a function
that draws its figures on demand.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, Callable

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
