"""Parameter descriptions written once and filled into the numpydoc docstrings of a module.

A module whose functions share parameters (``duration`` and ``dt`` of every
signal generator, ``c_load`` and ``ts`` of every DCA closed form) keeps one
description of each in a table; a docstring names them on one line as
``{duration, dt}`` and :func:`shared_params` writes the full entries in their
place, so ``help()`` shows the same text as if each were written out.
"""
from __future__ import annotations

from typing import Callable, Mapping


def shared_params(table: Mapping[str, tuple[str, ...]]) -> Callable:
    """Return a decorator that expands ``{name, ...}`` lines of a docstring from ``table``.

    Parameters
    ----------
    table : mapping
        Parameter name -> ``(type, description line, ...)``; each description
        line is indented under the ``name : type`` line as numpydoc wants.
    """

    def fill(func):
        if func.__doc__ is None:  # python -OO strips docstrings
            return func
        lines = []
        for line in func.__doc__.split("\n"):
            stripped = line.strip()
            if stripped.startswith("{") and stripped.endswith("}"):
                indent = line[: len(line) - len(line.lstrip())]
                for name in stripped[1:-1].split(", "):
                    kind, *desc = table[name]
                    lines.append(f"{indent}{name} : {kind}")
                    lines += [f"{indent}    {d}" for d in desc]
            else:
                lines.append(line)
        func.__doc__ = "\n".join(lines)
        return func

    return fill
