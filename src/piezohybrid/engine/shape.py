"""The loop's shape: the facts of a compiled plant that the closed loop is compiled for.

``loop.closed_loop`` is general: any number of electrodes E, any number of plant
sub-steps per controller sample, a voltage or a current source, V_s sampled before
or after the DAC update. Read from the arrays at run time, those facts cost the
loop about a fifth of its time (per-electrode loops and branches that LLVM cannot
remove, measured against ``bench.hand_loop``). The loop therefore takes a *shape
tag* beside the drive tag: a value whose numba type carries the facts, so that
they are constants when the loop is compiled. E = 1 unrolls the electrode loops
and fixes the sensing electrode, one sub-step removes the sub-step loop, and the
source mode and ADC timing remove the branches of the other case. A fact the tag
leaves open (``None``) is read from the arrays, as before; a batch whose members
differ in a fact leaves it open. The arithmetic is the same either way, so results
are the same bits. A tag must describe the arrays it runs with: make it with :func:`shape_of`
(``runner.loop_arguments`` and the batch do); a contradicting fixed fact would run the wrong branches.

Like the drive tag, the tag's type has a plain name (``LoopShape(E=1,nsub=1,voltage,before)``),
the same in every process, so numba caches each compiled shape.
"""
from __future__ import annotations

import numpy as np
from numba.core.extending import overload

from ..drive.registry import TagType, register_tag
from ..errors import PiezoValueError
from ..plant.electronics import EL_CURRENT_MODE, EL_NSUB, EL_SENSE_E, EL_TIMING

#: sub-step counts fixed at compile time (others are read at run time: one compilation serves them all)
_FIXED_NSUB = (1,)


class LoopShape:
    """The facts a loop is compiled for: ``electrodes`` (E), ``nsub`` (plant sub-steps per sample),
    ``current_mode`` (current-source drive) and ``after_update`` (V_s sampled after the DAC update);
    each ``None`` where the loop reads it from the arrays."""

    __slots__ = ("electrodes", "nsub", "current_mode", "after_update")

    def __init__(self, electrodes: int | None = None, nsub: int | None = None, current_mode: bool | None = None,
                 after_update: bool | None = None):
        for name, v in (("electrodes", electrodes), ("nsub", nsub)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1):
                raise PiezoValueError(f"{name}: expected a positive integer or None, got {v!r}")
        for name, v in (("current_mode", current_mode), ("after_update", after_update)):
            if v is not None and not isinstance(v, (bool, np.bool_)):
                raise PiezoValueError(f"{name}: expected True, False or None, got {v!r}")
        self.electrodes = None if electrodes is None else int(electrodes)
        self.nsub = None if nsub is None else int(nsub)
        self.current_mode = None if current_mode is None else bool(current_mode)
        self.after_update = None if after_update is None else bool(after_update)

    def facts(self) -> tuple:
        return (self.electrodes, self.nsub, self.current_mode, self.after_update)

    def key(self) -> str:
        e, n, c, a = self.facts()
        mode = "any-source" if c is None else ("current" if c else "voltage")
        timing = "any-timing" if a is None else ("after" if a else "before")
        return f"E={'any' if e is None else e},nsub={'any' if n is None else n},{mode},{timing}"

    def __repr__(self) -> str:
        return f"LoopShape({self.key()})"

    def __eq__(self, other) -> bool:
        return isinstance(other, LoopShape) and other.facts() == self.facts()

    def __hash__(self) -> int:
        return hash(self.facts())


def shape_of(eidx: np.ndarray, elec: np.ndarray) -> LoopShape:
    """The shape of a compiled plant (``eidx`` (E, N_EI), ``elec`` (N_EL,)) or of a batch's members
    (``eidx`` (B, E, N_EI), ``elec`` (B, N_EL)): each fact the members share, ``None`` where they differ."""
    elec = np.atleast_2d(elec)
    E = int(eidx.shape[-2])

    def common(col):
        v = elec[:, col]
        return v[0] if np.all(v == v[0]) else None

    nsub = common(EL_NSUB)
    mode = common(EL_CURRENT_MODE)
    timing = common(EL_TIMING)
    return LoopShape(E, int(nsub) if nsub is not None and int(nsub) in _FIXED_NSUB else None,
                     None if mode is None else bool(mode > 0.0), None if timing is None else bool(timing > 0.0))


#: the open shape: every fact read at run time
ANY_SHAPE = LoopShape()


class LoopShapeType(TagType):
    """The numba type of a shape tag: one type per set of facts (its value, the tuple of :meth:`LoopShape.facts`)."""

    kind = "LoopShape"


register_tag(LoopShape, LoopShapeType, lambda shape: (shape.facts(), shape.key()))


# The loop asks for each fact through these four functions: in compiled code an overload returns the
# fact as a constant (or reads it, where the tag leaves it open); in plain Python they do the same.

def n_electrodes(shape, arr):
    """E: the number of electrodes (``arr``: the index table eidx, one row per electrode)."""
    return arr.shape[0] if shape.electrodes is None else shape.electrodes


def sensing_electrode(shape, arr):
    """The electrode whose current the ADC reads (0 where E = 1; ``arr``: the electronics elec)."""
    return 0 if shape.electrodes == 1 else int(arr[EL_SENSE_E])


def n_substeps(shape, arr):
    """Plant sub-steps per controller sample (``arr``: the electronics elec)."""
    return int(arr[EL_NSUB]) if shape.nsub is None else shape.nsub


def is_current_mode(shape, arr):
    """Whether the drive commands a current source (``arr``: the electronics elec, ``EL_CURRENT_MODE``)."""
    return arr[EL_CURRENT_MODE] > 0.0 if shape.current_mode is None else shape.current_mode


def is_after_update(shape, arr):
    """Whether V_s is sampled just after the DAC update (``arr``: the electronics elec, ``EL_TIMING``, ch3 eqs 7-8)."""
    return arr[EL_TIMING] > 0.0 if shape.after_update is None else shape.after_update


def _fixed(fact, read):
    """An overload implementation: the constant ``fact``, or ``read`` where the fact is open."""
    if fact is None:
        return read
    return lambda shape, arr: fact


@overload(n_electrodes, inline="always")
def _n_electrodes(shape, arr):
    if isinstance(shape, LoopShapeType):
        return _fixed(shape.value[0], lambda shape, arr: arr.shape[0])


@overload(sensing_electrode, inline="always")
def _sensing_electrode(shape, arr):
    if isinstance(shape, LoopShapeType):
        return _fixed(0 if shape.value[0] == 1 else None, lambda shape, arr: int(arr[EL_SENSE_E]))


@overload(n_substeps, inline="always")
def _n_substeps(shape, arr):
    if isinstance(shape, LoopShapeType):
        return _fixed(shape.value[1], lambda shape, arr: int(arr[EL_NSUB]))


@overload(is_current_mode, inline="always")
def _is_current_mode(shape, arr):
    if isinstance(shape, LoopShapeType):
        return _fixed(shape.value[2], lambda shape, arr: arr[EL_CURRENT_MODE] > 0.0)


@overload(is_after_update, inline="always")
def _is_after_update(shape, arr):
    if isinstance(shape, LoopShapeType):
        return _fixed(shape.value[3], lambda shape, arr: arr[EL_TIMING] > 0.0)

