"""Trained artifacts: safe save/load and the cache.

An artifact is a folder holding ``meta.json`` (plain JSON) and tensors saved with
``torch.save`` and loaded with ``torch.load(weights_only=True)``, so loading a
downloaded artifact can never run code. The cache lives in ``$HARNESS_CACHE_DIR``
(default: ``$XDG_CACHE_HOME/harness`` or ``~/.cache/harness``); entries are keyed by
(controller or model, config, robot spec, seed, versions) and committed by renaming a
finished temporary folder, so a crash never leaves a half-written entry behind.

Integrity: a committed entry holds ``SHA256SUMS`` (the hash of every file, ``meta.json``
included), and its ``meta.json`` must reproduce the entry's key. Both catch damage and
edits made by mistake; neither is a signature, so they do not stop someone who rewrites
the hashes on purpose (treat a downloaded artifact like downloaded code's data: check
where it came from). Building an entry holds a per-key lock (``.locks/<key>.lock``), so
two processes that need the same artifact train it once: the second waits and loads it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from harness import _atomic
from harness.errors import UserError

META = "meta.json"
MANIFEST = "SHA256SUMS"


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
# suggests to controllers (its training defaults, its babbling step) are settings
# (``training.keyed_config`` keys the controller's among its settings; a collection records
# the step it used), not the arm.
_SPEC_IGNORED = ("scenarios", "training_defaults", "babbling_delta")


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
        meta = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise UserError(f"{p} is not valid JSON: {exc}") from None
    except RecursionError:  # nested deeper than any artifact writes
        raise UserError(f"{p} is not an artifact's {META}: nested too deeply") from None
    if not isinstance(meta, dict):
        raise UserError(f"{p}: expected a JSON object, got {type(meta).__name__}")
    return meta


# What makes a trained artifact apply to a robot: the arm (actuators, bounds, tracked
# points, rate, workspace, rest), not its name or whether it is the real one, so an
# artifact trained on a twin drives the real arm built to the same spec (``--artifact``).
_ARM_IGNORED = (*_SPEC_IGNORED, "name", "hardware", "extra")


# Bounds an arm may widen and stay the same arm: a higher box limit (thesis §6.5.5 raised
# it from 100 to 150 for the weighted test) and the larger workspace that follows from it.
_WIDER_OK = (("actuation_low", "actuation_high"), ("workspace_low", "workspace_high"))


def _contains(theirs: dict[str, Any], spec: dict[str, Any], low: str, high: str) -> bool:
    """Whether ``spec``'s [low, high] contains ``theirs``' in every coordinate."""
    if all(_canonical(theirs.get(k)) == _canonical(spec.get(k)) for k in (low, high)):
        return True
    try:
        t_low, t_high, s_low, s_high = (list(map(float, d[k])) for d in (theirs, spec) for k in (low, high))
    except (KeyError, TypeError, ValueError):
        return False
    if not len(t_low) == len(t_high) == len(s_low) == len(s_high):
        return False
    return all(a >= b and c <= d for a, b, c, d in zip(t_low, s_low, t_high, s_high, strict=True))


def check_spec(meta: dict[str, Any], spec: dict[str, Any], what: str = "artifact") -> None:
    """Refuse an artifact trained for another arm (see ``_ARM_IGNORED``). Wider actuation
    and workspace bounds (``_WIDER_OK``) are the same arm: an artifact trained within them
    applies."""
    theirs = meta.get("robot_spec")
    if not isinstance(theirs, dict):
        raise UserError(f"{what} has no robot_spec table in its metadata")
    bounded = {k for pair in _WIDER_OK for k in pair}
    differ = {
        k
        for k in set(theirs) | set(spec)
        if k not in _ARM_IGNORED and k not in bounded and _canonical(theirs.get(k)) != _canonical(spec.get(k))
    }
    for low, high in _WIDER_OK:
        if not _contains(theirs, spec, low, high):
            differ |= {low, high}
    if differ:
        raise UserError(
            f"{what} was trained for robot {theirs.get('name', '?')}, an arm that differs from "
            f"{spec.get('name', '?')} in {', '.join(sorted(differ))}; train one for this robot ('harness train "
            f"--controller ... --robot {spec.get('name', '?')}')"
        )


def _file_hash(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_manifest(folder: Path, names: list[str] | None = None) -> None:
    """``SHA256SUMS``: the hash of every file under ``folder`` (sorted, relative paths),
    or of the files ``names`` only."""
    if names is not None:
        files = [folder / n for n in sorted(names)]
    else:
        files = sorted(p for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST)
    lines = [f"{_file_hash(p)}  {p.relative_to(folder).as_posix()}" for p in files]
    _atomic.write_text(folder / MANIFEST, "\n".join(lines) + "\n")


def verify_manifest(folder: Path, strict: bool = True) -> str | None:
    """What does not match ``SHA256SUMS`` (None when everything does, or there is none);
    ``strict`` also refuses files the manifest does not list."""
    manifest = folder / MANIFEST
    if not manifest.is_file():
        return None  # entries of older versions carry none; their key is still checked
    try:
        listed = dict(line.split("  ", 1)[::-1] for line in manifest.read_text().splitlines() if line)
    except (ValueError, UnicodeDecodeError):
        return f"{MANIFEST} is malformed"
    present = {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file() and p.name != MANIFEST}
    for name in sorted(present | set(listed) if strict else set(listed)):
        if name not in listed:
            return f"{name} is not in {MANIFEST}"
        if name not in present:
            return f"{name} is missing"
        if _file_hash(folder / name) != listed[name]:
            return f"{name} does not match its hash"
    return None


# A cache entry's folder name, as ``cache_key`` makes it: ``<kind>-<name>-<16 hex digits>``.
_KEY_NAME = re.compile(r"[a-z0-9][a-z0-9._-]*-[0-9a-f]{16}")
# The cache marks its root as the Cache Directory Tagging Specification says (backup tools
# skip it), and ``clear`` trusts only a root whose every item it recognises.
CACHE_TAG = "CACHEDIR.TAG"
_TAG_TEXT = (
    "Signature: 8a477f597d28d172789f06886806bc55\n"
    "# This folder is the artifact cache of the soft-robot harness; 'harness cache clear' empties it.\n"
)


class Cache:
    """The artifact cache: ``get(key)``, ``lock(key)``, ``workdir(key)`` + ``commit(key, ...)``,
    ``entries()``, ``remove(key)``, ``clear()``."""

    def __init__(self, root: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else cache_root()

    def _make_root(self) -> None:
        """Create the root (and its tag) before anything is written into it."""
        self.root.mkdir(parents=True, exist_ok=True)
        if not (self.root / CACHE_TAG).exists():
            _atomic.write_text(self.root / CACHE_TAG, _TAG_TEXT)

    def _recognised(self, p: Path) -> bool:
        """Whether ``p``, an item of the root, is the cache's own: an entry, the build
        locks and work folders, an entry moved aside by ``commit``, or the tag."""
        name = p.name
        if name == CACHE_TAG:
            return p.is_file()
        if name in (".locks", ".work"):
            return p.is_dir()
        if name.startswith(".") and name.endswith(".old"):
            return p.is_dir() and _KEY_NAME.fullmatch(name[1:-4]) is not None
        return p.is_dir() and _KEY_NAME.fullmatch(name) is not None and (p / META).is_file()

    def foreign(self) -> list[str]:
        """The names of the root's items that are not the cache's own (sorted)."""
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if not self._recognised(p))

    def path(self, key: str) -> Path:
        """Where entry ``key`` lives (whether or not it exists)."""
        return self.root / key

    def get(self, key: str) -> Path | None:
        """The folder of a complete entry, or None; a damaged entry is a ``UserError``."""
        p = self.path(key)
        if not (p / META).is_file():
            return None
        problem = self.check(key)
        if problem:
            raise UserError(
                f"cached artifact {key} is damaged ({problem}); retrain it with 'harness train --force' "
                f"or remove it with 'harness cache clear {key}'"
            )
        return p

    def check(self, key: str) -> str | None:
        """What is wrong with entry ``key`` (None when it is sound): files against
        ``SHA256SUMS``, and ``meta.json`` against the key it must reproduce."""
        p = self.path(key)
        problem = verify_manifest(p)
        if problem:
            return problem
        try:
            meta = read_meta(p)
            fields = [meta[k] for k in ("kind", "name", "config", "robot_spec", "seed", "versions")]
            if not isinstance(fields[2], dict) or not isinstance(fields[3], dict) or not isinstance(fields[5], dict):
                return f"{META} has a malformed config, robot_spec or versions"
            if cache_key(*fields) != key:
                return f"its {META} does not describe this entry (edited?)"
        except UserError:
            return f"{META} is not a valid JSON object"
        except OSError:
            return f"{META} cannot be read"
        except (KeyError, TypeError):
            return f"{META} lacks kind, name, config, robot_spec, seed or versions"
        return None

    @contextlib.contextmanager
    def lock(self, key: str, on_wait: Callable[[str], None] | None = None) -> Iterator[None]:
        """Hold the build lock of entry ``key`` (POSIX ``flock``, ``_atomic.file_lock``);
        ``on_wait`` is told when another process holds it and this one waits."""
        self._make_root()

        def waiting() -> None:
            if on_wait is not None:
                on_wait(f"another process is building {key}; waiting for it")

        with _atomic.file_lock(self.root / ".locks" / f"{key}.lock", on_wait=waiting, required=True):
            yield

    def workdir(self, key: str) -> Path:
        """A persistent scratch folder for building entry ``key``; it survives a crash so
        that a resumable pipeline can pick up its finished steps (hold ``lock(key)``)."""
        self._make_root()
        p = self.root / ".work" / key
        p.mkdir(parents=True, exist_ok=True)
        return p

    def commit(self, key: str, folder: Path, meta: dict[str, Any]) -> Path:
        """Write ``meta`` and ``SHA256SUMS`` into ``folder`` and make it entry ``key`` in one rename."""
        write_meta(folder, {**meta, "key": key})
        write_manifest(folder)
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
        """Metadata of every complete entry, with ``key``, ``path``, ``size_bytes`` and
        ``damaged`` (what is wrong with it, or None)."""
        if not self.root.is_dir():
            return []
        out = []
        for p in sorted(self.root.iterdir()):
            if p.name.startswith(".") or not (p / META).is_file():
                continue
            try:
                meta = read_meta(p)
            except UserError:
                meta = {}  # check() below says what is wrong with it
            size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            out.append({**meta, "key": p.name, "path": str(p), "size_bytes": size, "damaged": self.check(p.name)})
        return out

    def remove(self, key: str) -> bool:
        """Delete one entry and what an interrupted build of it left; whether it existed."""
        if "/" in key or key.startswith(".") or not key:
            raise UserError(f"{key!r} is not a cache key (see 'harness cache list')")
        existed = self.path(key).is_dir()
        for p in (self.path(key), self.root / ".work" / key):
            shutil.rmtree(p, ignore_errors=True)
        return existed

    def clear(self) -> int:
        """Delete every entry (and leftovers of interrupted builds); return how many entries went.

        Only what the cache recognises as its own is removed, and a root holding anything
        else (``HARNESS_CACHE_DIR`` pointed at a home or project folder) is refused whole:
        a ``UserError``, nothing removed."""
        if not self.root.is_dir():
            return 0
        foreign = self.foreign()
        if foreign:
            more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
            shown = ", ".join(repr(n) for n in foreign[:3]) + more
            raise UserError(
                f"{self.root} does not look like a harness cache: it holds {shown}, which no cache entry is; "
                "nothing was removed (point HARNESS_CACHE_DIR at the cache itself)"
            )
        n = 0
        for p in self.root.iterdir():
            if p.name in (CACHE_TAG, ".locks"):
                continue  # a lock may be held by a build going on now: its file stays
            if p.name != ".work" and not p.name.startswith("."):
                n += 1
            shutil.rmtree(p)
        return n
