"""Progress of long commands on stderr: a tqdm bar on a terminal, one line per step otherwise, nothing when quiet.

tqdm because it is one small pure-Python package with no dependencies of its own, draws a bar with the
elapsed and remaining time, and writes to any stream (here always stderr, so stdout stays the
command's output, e.g. valid JSON).
"""
from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``total`` steps of ``what``; call :meth:`step` after each (with what was done), :meth:`close` at the end.

    ``mode``: 'bar' (tqdm), 'lines' (one line per step: '[i/n] label (elapsed s)'), 'quiet' (nothing)
    or 'auto' (bar if ``stream`` is a terminal, lines otherwise).
    """

    def __init__(self, total: int, what: str, mode: str = "auto", stream: TextIO | None = None):
        if mode not in ("auto", "bar", "lines", "quiet"):
            raise ValueError(f"progress mode: expected auto, bar, lines or quiet, got {mode!r}")
        self.stream = sys.stderr if stream is None else stream
        if mode == "auto":
            isatty = getattr(self.stream, "isatty", None)
            mode = "bar" if isatty is not None and isatty() else "lines"
        self.mode, self.total, self.what, self.done = mode, total, what, 0
        self.t0 = time.perf_counter()
        self._bar = None
        if mode == "bar":
            from tqdm import tqdm
            self._bar = tqdm(total=total, desc=what, file=self.stream, unit="step", dynamic_ncols=True)

    def start(self, label: str) -> None:
        """Say what runs now (the bar's postfix; nothing in line mode, which reports on completion)."""
        if self._bar is not None:
            self._bar.set_postfix_str(label, refresh=True)

    def step(self, label: str) -> None:
        self.done += 1
        if self.mode == "bar":
            self._bar.set_postfix_str(label, refresh=False)
            self._bar.update(1)
        elif self.mode == "lines":
            el = time.perf_counter() - self.t0
            print(f"{self.what}: [{self.done}/{self.total}] {label} ({el:.1f} s elapsed)", file=self.stream,
                  flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
