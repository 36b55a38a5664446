"""The drive registry: how the compiled loops call a drive's step function.

A drive is a compiled step function ``step(state, params, ref, vs, disp, t, out)``
(``layout.py`` says what each argument and output slot holds) plus a thin class
(``base.Drive``) that validates settings and packs ``params``. The loops take a
*drive tag*: a small value whose numba type names the step function. The loop is
compiled once per step function and inlines it (no call through a pointer, no
integer dispatch), and numba caches that compilation like any other, because the
tag's type is a plain name that is the same in every process.

The tag's name carries a fingerprint of the source file that defines the step and of
the package's compiled code (plant/, drive/, engine/, ident/: the stages a loop inlines),
so editing a drive's module or any stage compiles the loops afresh instead of loading a
stale cache entry (numba's own cache tracks only the loop's file).

Every ``Drive`` subclass that sets ``step`` is registered when the class is created;
``drive_tag(step)`` returns its tag. A user's drive written outside the package works the
same way: subclass ``Drive``, set ``step`` to an ``@njit`` function of the signature above.
"""
from __future__ import annotations

import functools
import hashlib
import inspect
from pathlib import Path

from numba import config, types
from numba.core.extending import (NativeValue, models, overload, register_model, typeof_impl, unbox)
from numba.core.registry import CPUDispatcher

from ..errors import PiezoTypeError

#: step functions by tag name
_STEPS: dict[str, CPUDispatcher] = {}


class TagType(types.Type):
    """The numba type of a tag, a value that carries no data: ``value`` is what a loop is compiled for, as a
    compile-time constant, and the type's name ``<kind>(<label>)`` is the same in every process."""

    kind = "Tag"

    def __init__(self, value, label: str):
        self.value = value
        super().__init__(name=f"{self.kind}({label})")


class DriveTagType(TagType):
    """The numba type of a drive tag: one type per step function (its value is the step's key)."""

    kind = "DriveTag"


def register_tag(py_class: type, nb_type: type, value_and_label) -> None:
    """Make the instances of ``py_class`` numba values of type ``nb_type`` (a :class:`TagType`), built from
    ``value_and_label(instance)`` = (value, label)."""
    register_model(nb_type)(models.OpaqueModel)
    typeof_impl.register(py_class)(lambda val, c: nb_type(*value_and_label(val)))
    unbox(nb_type)(lambda typ, obj, c: NativeValue(c.context.get_dummy_value()))


class DriveTag:
    """A value the loops take to know which step function to inline (see the module docstring)."""

    __slots__ = ("key",)

    def __init__(self, key: str):
        self.key = key

    def __repr__(self) -> str:
        return f"DriveTag({self.key!r})"


register_tag(DriveTag, DriveTagType, lambda tag: (tag.key, tag.key))


#: the subpackages whose numba functions a compiled loop may inline
_COMPILED_PARTS = ("plant", "drive", "engine", "ident")


@functools.lru_cache(maxsize=1)
def _package_fingerprint() -> bytes:
    """A hash of every source file of the package's compiled code (read once per process, a few ms)."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha1()
    for part in _COMPILED_PARTS:
        for path in sorted((root / part).rglob("*.py")):
            h.update(path.relative_to(root).as_posix().encode())
            h.update(path.read_bytes())
    return h.digest()


def _fingerprint(fn) -> str:
    """A short hash of the source file that defines ``fn`` (of its code object where there is no file)
    and of the package's compiled code."""
    try:
        src = inspect.getsourcefile(fn)
        data = open(src, "rb").read() if src else None
    except (OSError, TypeError):
        data = None
    if data is None:
        code = fn.__code__
        data = code.co_code + repr(code.co_consts).encode()
    return hashlib.sha1(data + _package_fingerprint()).hexdigest()[:12]


def drive_tag(step) -> DriveTag:
    """The tag of a compiled step function (registering it on first use).

    ``step`` must be a numba ``@njit`` function ``step(state, params, ref, vs, disp, t, out)``.
    """
    if not (isinstance(step, CPUDispatcher) or (config.DISABLE_JIT and inspect.isfunction(step))):
        raise PiezoTypeError(f"step: expected a numba @njit function step(state, params, ref, vs, disp, t, out), "
                             f"got {type(step).__name__}")
    fn = getattr(step, "py_func", step)  # a plain function only with NUMBA_DISABLE_JIT=1
    key = f"{fn.__module__}.{fn.__qualname__}:{_fingerprint(fn)}"
    known = _STEPS.get(key)
    if known is not None and known is not step:
        raise PiezoTypeError(f"step: two different functions share the name {key!r}")
    _STEPS[key] = step
    return DriveTag(key)


def drive_step(tag, state, params, ref, vs, disp, t, out):
    """Call the step function named by ``tag``: inlined in compiled loops, its Python form in plain Python.

    The Python form lets a loop's ``py_func`` run as an independent check of the compiled loop.
    """
    step = _STEPS[tag.key]
    getattr(step, "py_func", step)(state, params, ref, vs, disp, t, out)


@overload(drive_step, inline="always")
def _drive_step_impl(tag, state, params, ref, vs, disp, t, out):
    if not isinstance(tag, DriveTagType):
        return None
    step = _STEPS[tag.value]

    def impl(tag, state, params, ref, vs, disp, t, out):
        step(state, params, ref, vs, disp, t, out)

    return impl
