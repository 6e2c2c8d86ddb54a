"""Atomic file writes (a temporary file in the target's folder, then one rename) and an inter-process file lock.

A write that fails (or is interrupted) leaves the previous file, if any, untouched and no partial file.
"""
import contextlib
import json
import os
import tempfile
from typing import BinaryIO, Callable

__all__ = ["atomic_write", "atomic_write_json", "file_lock"]


def _current_umask() -> int:
    """The process's umask: from ``/proc`` on Linux (no change to process state), else by setting it back."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write(path: str, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(f)`` on a temporary binary file, then move it to ``path`` atomically.

    The file gets the permissions ``open()`` would give a new file (0666 less the process's umask), not the
    owner-only 0600 of a temporary file."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, 0o666 & ~_current_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def atomic_write_json(path: str, data, indent: int = 1, sort_keys: bool = False) -> None:
    """``data`` as JSON at ``path``, atomically (:func:`atomic_write`; the folder is made when missing); keys sorted
    with ``sort_keys`` (stable files for version control)."""
    text = json.dumps(data, indent=indent, sort_keys=sort_keys).encode()
    atomic_write(path, lambda f: f.write(text))


@contextlib.contextmanager
def file_lock(path: str):
    """Hold an exclusive lock on ``<path>.lock`` for the ``with`` block (POSIX ``flock``; elsewhere no lock), so
    that read-modify-write updates of ``path`` by several processes do not lose each other's changes."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no inter-process lock
        yield
        return
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    with open(path + ".lock", "a") as f:
        fcntl.flock(f.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
