"""Atomic file writes (a reader sees the old file or the new one, never half of one), and
the check that an output can be written at all, made before any work."""

from __future__ import annotations

import os
import tempfile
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
