"""Atomic file writes (a reader sees the old file or the new one, never half of one), the
check that an output can be written at all, made before any work, and the one exclusive
file lock the harness takes (the artifact cache's build locks, a sweep's driver and cell
locks)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from harness.errors import UserError


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file 0600; give it the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text(path: str | Path, text: str) -> None:
    """Atomic text write (UTF-8)."""
    write_bytes(path, text.encode("utf-8"))


def check_writable(path: str | Path, *, folder: bool = False, force: bool = False) -> None:
    """Refuse, before any work, an output that cannot be written: an existing folder where
    a file goes (or a file where a folder goes), an existing artifact folder without
    ``force``, or a parent the user may not write to."""
    p = Path(path)
    if folder:
        if p.exists() and not p.is_dir():
            raise UserError(f"{p} exists and is not a folder")
        if p.is_dir() and any(p.iterdir()) and not force:
            raise UserError(f"{p} already holds files; choose another --out or pass --force to replace it")
    elif p.is_dir():
        raise UserError(f"{p} is a folder; give a file name")
    parent = p if folder else p.parent
    existing = next((q for q in (parent, *parent.parents) if q.exists()), Path("."))
    if not existing.is_dir() or not os.access(existing, os.W_OK):
        raise UserError(f"cannot write {p}: {existing} is not a writable folder")


@contextlib.contextmanager
def file_lock(
    path: str | Path, *, blocking: bool = True, on_wait: Callable[[], None] | None = None, required: bool = False
) -> Iterator[bool]:
    """Hold an exclusive POSIX ``flock`` on ``path`` (made, with its folder, if missing) for
    the ``with`` block; yield whether it is held.

    When another process holds it, ``blocking=False`` yields False at once; otherwise
    ``on_wait`` (if given) is called once and the lock is waited for. Where the
    platform or the file system has no locks (not POSIX; ``ENOLCK`` on a network file
    system without lock support), it yields True and locks nothing, or, when the lock is
    ``required`` (two processes would write the same files), refuses in one line."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield True
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        held: bool | None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            held = True
        except BlockingIOError:
            held = False
        except OSError:  # e.g. ENOLCK: nothing can be locked here
            held = None
        if held is False and blocking:
            if on_wait is not None:
                on_wait()
            try:
                fcntl.flock(f, fcntl.LOCK_EX)
                held = True
            except OSError:  # as above: the file system took its locks away
                held = None
        if held is None and required:
            raise UserError(
                f"cannot lock {path}: its file system has no file locks (a network mount without them?); "
                "put it on a local disk (for the artifact cache: HARNESS_CACHE_DIR)"
            )
        try:
            yield held is not False
        finally:
            if held:
                fcntl.flock(f, fcntl.LOCK_UN)
