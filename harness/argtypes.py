"""Argument types shared by the command line's parsers: each turns a word into a value
or refuses it with one line (argparse then exits 2)."""

from __future__ import annotations

import argparse
from pathlib import Path


def nonempty_path(text: str) -> Path:
    """A path that is not empty: ``Path("")`` would be the current directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return Path(text)
