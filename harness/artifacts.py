"""Trained artifacts: safe save/load and the cache.

An artifact is a folder holding ``meta.json`` (plain JSON) and tensors saved with
``torch.save`` and loaded with ``torch.load(weights_only=True)``, so loading a
downloaded artifact can never run code. The cache lives in ``$HARNESS_CACHE_DIR``
(default: ``$XDG_CACHE_HOME/harness`` or ``~/.cache/harness``); entries are keyed by
(controller or model, config, robot spec, seed, versions) and committed by renaming a
finished temporary folder, so a crash never leaves a half-written entry behind.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

from harness import _atomic
from harness.errors import UserError

META = "meta.json"


def cache_root() -> Path:
    """The artifact cache folder (not created)."""
    env = os.environ.get("HARNESS_CACHE_DIR")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "harness"


# Spec fields that do not change what a trained model means: a learned simulator plays
# fewer scenarios than its source robot but is the same arm, and the defaults a robot
# suggests to controllers are settings (keyed on their own), not the arm.
_SPEC_IGNORED = ("scenarios", "training_defaults")
# What an artifact may differ in and still fit: the same arm under another name (the real
# arm and its twin), hardware or simulated, with other scenarios or free-form facts.
_SPEC_IGNORED_FOR_USE = (*_SPEC_IGNORED, "name", "hardware", "extra")


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def cache_key(
    kind: str, name: str, config: dict[str, Any], spec: dict[str, Any], seed: int, versions: dict[str, str]
) -> str:
    """A stable key for a trained thing: the same inputs give the same key. Spec fields
    that do not change the arm (``_SPEC_IGNORED``) are left out, so a learned simulator
    finds what was trained for the robot it imitates."""
    spec = {k: v for k, v in spec.items() if k not in _SPEC_IGNORED}
    blob = _canonical({"kind": kind, "name": name, "config": config, "spec": spec, "seed": seed, "versions": versions})
    digest = hashlib.sha256(blob.encode()).hexdigest()[:16]
    return f"{kind}-{name}-{digest}"


def save_tensors(path: str | Path, tensors: dict[str, Any]) -> None:
    """Save a flat dict of tensors (atomically) in a form ``load_tensors`` reads safely."""
    import io

    import torch

    for k, v in tensors.items():
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"tensor {k!r} is a {type(v).__name__}; only tensors go in weights, the rest in meta.json")
    buf = io.BytesIO()
    torch.save({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, buf)
    _atomic.write_bytes(path, buf.getvalue())


def load_tensors(path: str | Path) -> dict[str, Any]:
    """Load tensors saved by ``save_tensors``; nothing but tensors can be unpickled."""
    import pickle

    import torch

    p = Path(path)
    if not p.is_file():
        raise UserError(f"artifact file {p} does not exist")
    try:
        out = torch.load(p, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError) as exc:
        raise UserError(f"{p} is not a safe tensor file ({str(exc).splitlines()[0]})") from None
    if not isinstance(out, dict):
        raise UserError(f"{p} does not hold a dict of tensors")
    return out


def write_meta(directory: str | Path, meta: dict[str, Any]) -> None:
    """Write an artifact's ``meta.json`` atomically."""
    _atomic.write_text(Path(directory) / META, json.dumps(meta, indent=2, sort_keys=True, default=str) + "\n")


def read_meta(directory: str | Path) -> dict[str, Any]:
    """Read an artifact's ``meta.json``, with a clear error when it is missing or broken."""
    p = Path(directory) / META
    if not p.is_file():
        raise UserError(f"{directory} is not an artifact (no {META})")
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise UserError(f"{p} is not valid JSON: {exc}") from None


def check_spec(meta: dict[str, Any], spec: dict[str, Any], what: str = "artifact") -> None:
    """Refuse an artifact trained for another arm. Name, hardware flag, scenarios and
    ``extra`` are left out, so what was trained on a twin runs on its real arm."""
    theirs = meta.get("robot_spec")
    if theirs is None:
        raise UserError(f"{what} has no robot_spec in its metadata")

    def core(d: dict[str, Any]) -> str:
        return _canonical({k: v for k, v in d.items() if k not in _SPEC_IGNORED_FOR_USE})

    if core(theirs) != core(spec):
        raise UserError(
            f"{what} was trained for robot {theirs.get('name', '?')} with another spec than "
            f"{spec.get('name', '?')}; retrain it for this robot"
        )


class Cache:
    """The artifact cache: ``get(key)``, ``workdir(key)`` + ``commit(key, ...)``, ``entries()``, ``clear()``."""

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else cache_root()

    def path(self, key: str) -> Path:
        """Where entry ``key`` lives (whether or not it exists)."""
        return self.root / key

    def get(self, key: str) -> Path | None:
        """The folder of a complete entry, or None."""
        p = self.path(key)
        return p if (p / META).is_file() else None

    def workdir(self, key: str) -> Path:
        """A persistent scratch folder for building entry ``key``; it survives a crash so
        that a resumable pipeline can pick up its finished steps."""
        p = self.root / ".work" / key
        p.mkdir(parents=True, exist_ok=True)
        return p

    def commit(self, key: str, folder: Path, meta: dict[str, Any]) -> Path:
        """Write ``meta`` into ``folder`` and make it entry ``key`` in one rename."""
        write_meta(folder, {**meta, "key": key})
        final = self.path(key)
        old = None
        if final.exists():  # move the old entry aside first: there is always one complete entry
            old = final.with_name(f".{key}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(final, old)
        os.replace(folder, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return final

    def entries(self) -> list[dict[str, Any]]:
        """Metadata of every complete entry, with its ``path`` and ``size_bytes``."""
        if not self.root.is_dir():
            return []
        out = []
        for p in sorted(self.root.iterdir()):
            if p.name.startswith(".") or not (p / META).is_file():
                continue
            try:
                meta = json.loads((p / META).read_text())
            except json.JSONDecodeError:
                meta = {"key": p.name, "damaged": True}
            size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            out.append({**meta, "key": p.name, "path": str(p), "size_bytes": size})
        return out

    def clear(self) -> int:
        """Delete every entry (and leftovers of interrupted builds); return how many entries went."""
        if not self.root.is_dir():
            return 0
        n = 0
        for p in self.root.iterdir():
            if p.is_dir():
                if not p.name.startswith("."):
                    n += 1
                shutil.rmtree(p)
        return n
