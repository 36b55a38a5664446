"""Atomic file writing: a temporary file in the target's directory, then a rename.

Every file piezohybrid writes (traces, models, results, reports) goes through this
module, so an interrupted run (exception, Ctrl-C, full disk) leaves either the old
file or the new one, never a half-written file, and no stray temporary file.

The temporary file lives in the same directory as the target, so that the final
``os.replace`` is a rename within one file system (atomic on POSIX and Windows).
"""
from __future__ import annotations

import contextlib
import os
import secrets
from pathlib import Path
from typing import Iterator

from piezohybrid.errors import PiezoTypeError, PiezoValueError

__all__ = ["atomic_path", "atomic_write_bytes", "atomic_write_text"]

_TMP_TAG = ".tmp-"


def _target_path(path) -> Path:
    """Validate ``path`` and return it as a ``Path``."""
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
        raise PiezoTypeError(f"path: expected a str or os.PathLike, got {path!r}")
    p = Path(os.fspath(path))
    if p.name in ("", ".", ".."):
        raise PiezoValueError(f"path: expected a file path, got {str(p)!r}")
    if p.is_dir():
        raise PiezoValueError(f"path: expected a file path, got the existing directory {str(p)!r}")
    return p


def _create_temp(target: Path, suffix: str) -> Path:
    """Create an empty, exclusive temporary file next to ``target``.

    ``os.open`` with mode 0o666 lets the process umask decide the permissions, as for
    any ordinary new file (``tempfile.mkstemp`` would force 0o600).
    """
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = target.with_name(f".{target.name}{_TMP_TAG}{secrets.token_hex(6)}{suffix}")
        try:
            fd = os.open(tmp, flags, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"path: could not create a unique temporary file next to {str(target)!r}")


def _fsync_file(path: Path) -> None:
    """Flush ``path``'s data to disk before it is renamed into place."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_BINARY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    """Make the rename durable (best effort: not every platform can open a directory)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _copy_mode(src: Path, dst: Path) -> None:
    """Give the new file the permission bits of the file it replaces."""
    try:
        os.chmod(dst, src.stat().st_mode & 0o7777)
    except OSError:
        pass


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it onto ``path`` on success.

    For libraries that want a file name rather than a file object (h5py, numpy,
    matplotlib's ``savefig``). The temporary file already exists (empty) when the
    block starts; the library may truncate or recreate it. When the block exits
    normally the temporary file is flushed to disk and moved onto ``path`` with
    ``os.replace`` (an existing target is replaced only then); when the block raises
    (any exception, including ``KeyboardInterrupt``) the temporary file is removed,
    the target is left untouched and the exception propagates.

    Parameters
    ----------
    path : str or os.PathLike
        Final file path. Missing parent directories are created.
    suffix : str, optional
        Ending of the temporary file name. Defaults to ``path``'s own suffix
        (e.g. ``".npy"``), so libraries that infer the format from the extension,
        or append one when it is missing (``numpy.save``), write to the yielded path.

    Yields
    ------
    pathlib.Path
        The temporary path to write to.
    """
    target = _target_path(path)
    if suffix is None:
        suffix = target.suffix
    elif not isinstance(suffix, str):
        raise PiezoTypeError(f"suffix: expected a str or None, got {suffix!r}")
    elif any(sep in suffix for sep in ("/", "\\", os.sep)):
        raise PiezoValueError(f"suffix: expected a file name ending without separators, got {suffix!r}")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create_temp(target, suffix)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(
                f"path: the temporary file {str(tmp)!r} for {str(target)!r} disappeared before the rename"
            )
        _fsync_file(tmp)
        if target.exists():
            _copy_mode(target, tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(target.parent)


def atomic_write_bytes(path, data) -> Path:
    """Write ``data`` to ``path`` atomically and return the final path.

    Parameters
    ----------
    path : str or os.PathLike
        Final file path; missing parent directories are created.
    data : bytes, bytearray or memoryview
        The complete file content.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise PiezoTypeError(f"data: expected bytes, bytearray or memoryview, got {type(data).__name__}")
    target = _target_path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return target


def atomic_write_text(path, text: str, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically and return the final path.

    Line endings are written exactly as they are in ``text`` (no translation).

    Parameters
    ----------
    path : str or os.PathLike
        Final file path; missing parent directories are created.
    text : str
        The complete file content.
    encoding : str
        Text encoding (default UTF-8).
    """
    if not isinstance(text, str):
        raise PiezoTypeError(f"text: expected a str, got {type(text).__name__}")
    return atomic_write_bytes(path, text.encode(encoding))
