"""Atomic file writing: a temporary file in the target's directory, then a rename.

Every file piezohybrid writes (traces, models, results, reports) goes through this
module, so an interrupted run (exception, Ctrl-C, full disk) leaves either the old
file or the new one, never a half-written file, and no stray temporary file.

The temporary file lives in the same directory as the target, so that the final
``os.replace`` is a rename within one file system (atomic on POSIX and Windows).

Safe outputs: a target that is a symbolic link is written through to the file it
points to (the link stays a link; the file it names is replaced atomically); a target
that exists but is not a regular file (device, FIFO, socket) is refused, and so is a
read-only file (no write permission bit) or a read-only directory: nothing is changed
and the error is one line naming the path. :func:`check_outputs` runs these checks
(and refuses an output that is one of the command's inputs) before a computation, so
an unwritable path is reported at once and not after the work. :func:`atomic_directory`
builds a set of files in a sibling temporary folder and swaps it in as a whole.
"""
from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import signal
import stat
from pathlib import Path
from typing import Iterator

from piezohybrid.errors import PiezoTypeError, PiezoValueError

__all__ = ["OutputError", "atomic_directory", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "check_outputs", "resolve_output", "same_file"]

_TMP_TAG = ".tmp-"
_OLD_TAG = ".old-"


class OutputError(PiezoValueError):
    """An output path cannot be written safely (not a regular file, read-only, one of the inputs, ...)."""


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "device"
    if stat.S_ISFIFO(mode):
        return "FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "socket"
    if stat.S_ISDIR(mode):
        return "directory"
    return "non-regular file"


def _read_only(path: Path, mode: int) -> bool:
    """True if ``path`` may not be written: no write permission bit at all, or no access for this user.

    The bits are checked as well as :func:`os.access`, so a read-only file stays untouched
    even for a user (root) whom the system would let write it.
    """
    return (mode & 0o222) == 0 or not os.access(path, os.W_OK)


def _path_arg(path, name: str = "path") -> Path:
    if isinstance(path, bytes) or not isinstance(path, (str, os.PathLike)):
        raise PiezoTypeError(f"{name}: expected a str or os.PathLike, got {path!r}")
    p = Path(os.fspath(path))
    if p.name in ("", ".", ".."):
        raise PiezoValueError(f"{name}: expected a file path, got {str(p)!r}")
    return p


def _check_directory(directory: Path, shown: Path) -> None:
    """The nearest existing ancestor of ``directory`` must be a writable directory."""
    d = directory
    while not os.path.lexists(d):
        if d.parent == d:
            break
        d = d.parent
    try:
        st = os.stat(d)
    except OSError as exc:
        raise OutputError(f"{shown}: cannot use the folder {str(d)!r} ({exc.strerror}); choose another path") from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{shown}: {str(d)!r} is an existing file where a folder is expected; "
                          "remove it or choose another path")
    if _read_only(d, st.st_mode) or not os.access(d, os.X_OK):
        raise OutputError(f"{shown}: the folder {str(d)!r} is read-only; make it writable or choose another path")


def resolve_output(path) -> Path:
    """The regular file that writing to ``path`` replaces, after the checks of a safe output.

    A symbolic link is followed (to the file it names, which may not exist yet). Refused with
    an :class:`OutputError`, before anything is changed: an existing directory, a device,
    FIFO, socket or other non-regular file, a read-only file, and a path whose folder is
    read-only or is a file.
    """
    p = _path_arg(path)
    real = Path(os.path.realpath(p))
    try:
        st = os.stat(real)
    except (FileNotFoundError, NotADirectoryError):
        st = None
    except OSError as exc:
        raise OutputError(f"{p}: cannot check the output ({exc.strerror}); choose another path") from None
    if st is not None:
        if stat.S_ISDIR(st.st_mode):
            raise OutputError(f"path: expected a file path, got the existing directory {str(p)!r}")
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{p}: refusing to write to a {_kind(st.st_mode)}: expected a regular file; "
                              "choose a file path")
        if _read_only(real, st.st_mode):
            raise OutputError(f"{p}: the file is read-only; make it writable (chmod u+w) or choose another path")
    _check_directory(real.parent, p)
    return real


def same_file(a, b) -> bool:
    """True if paths ``a`` and ``b`` name the same file (links and hard links followed)."""
    ra, rb = os.path.realpath(a), os.path.realpath(b)
    if ra == rb:
        return True
    try:
        return os.path.samefile(ra, rb)
    except OSError:
        return False


def check_outputs(outputs, inputs=()) -> list[Path]:
    """Check every output path before a computation starts; return their resolved files.

    Parameters
    ----------
    outputs : iterable of (flag, path)
        Each output with the option that named it (``("--out", "run.csv")``); ``None`` paths
        are skipped.
    inputs : iterable of (flag, path)
        The command's inputs: an output naming the same file as one of them is refused.
    """
    outs = [(flag, p) for flag, p in outputs if p is not None]
    ins = [(flag, p) for flag, p in inputs if p is not None]
    resolved = []
    for flag, p in outs:
        try:
            real = resolve_output(p)
        except OutputError as exc:
            raise OutputError(f"{flag}: {exc}") from None
        for iflag, ip in ins:
            if same_file(real, ip):
                raise OutputError(f"{flag}: {str(p)!r} is also the input {iflag}; writing it would destroy "
                                  "the input: choose another output path")
        for (oflag, _), other in zip(outs, resolved):
            if same_file(real, other):
                raise OutputError(f"{flag}: {str(p)!r} is also the output {oflag}; choose distinct paths")
        resolved.append(real)
    return resolved


def _target_path(path) -> Path:
    """Validate ``path`` and return the regular file it makes (symbolic links followed)."""
    return resolve_output(path)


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
        Final file path. Missing parent directories are created. A symbolic link is
        followed: the file it names is replaced and the link kept. A device, FIFO, socket,
        read-only file or read-only folder is refused (:class:`OutputError`) before the
        block runs.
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


@contextlib.contextmanager
def _signals_deferred():
    """Hold SIGINT and SIGTERM back for a few system calls (the swap of a directory)."""
    sigs = {signal.SIGINT, signal.SIGTERM}
    try:
        old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs)
    except (AttributeError, OSError, ValueError):
        old = None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def atomic_directory(path) -> Iterator[Path]:
    """Yield a fresh sibling folder of ``path``; swap it in for ``path`` when the block succeeds.

    The whole set of files is built in ``.NAME.tmp-XXXX`` next to ``path``; on success an
    existing ``path`` is renamed aside, the new folder renamed onto ``path`` and the old one
    removed, with SIGINT and SIGTERM held back during those renames. When the block raises
    (including ``KeyboardInterrupt`` and the ``SystemExit`` of a SIGTERM handler) the
    temporary folder is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : str or os.PathLike
        The result folder. An existing file there is refused (:class:`OutputError`).
    """
    target = Path(os.path.realpath(_path_arg(path)))
    if os.path.lexists(target) and not target.is_dir():
        raise OutputError(f"{path}: an existing file where a folder is expected; remove it or choose another path")
    _check_directory(target.parent, Path(os.fspath(path)))
    if target.is_dir() and _read_only(target, os.stat(target).st_mode):
        raise OutputError(f"{path}: the folder is read-only; make it writable or choose another path")
    target.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(100):
        tmp = target.with_name(f".{target.name}{_TMP_TAG}{secrets.token_hex(6)}")
        try:
            os.mkdir(tmp)
            break
        except FileExistsError:
            continue
    else:
        raise FileExistsError(f"path: could not create a unique temporary folder next to {str(target)!r}")
    try:
        yield tmp
        with _signals_deferred():
            old = None
            if target.exists():
                old = target.with_name(f".{target.name}{_OLD_TAG}{secrets.token_hex(6)}")
                os.rename(target, old)
            try:
                os.rename(tmp, target)
            except BaseException:
                if old is not None:
                    os.rename(old, target)
                raise
            if old is not None:
                shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(target.parent)
