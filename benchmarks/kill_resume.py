"""Kill a training at random points, resume it, and compare the artifact with an
uninterrupted one, file by file (their ``SHA256SUMS``).

    python benchmarks/kill_resume.py --kills 10
    python benchmarks/kill_resume.py --controller id --robot i-support --set static_samples=2000 --kills 5

Each kill point is drawn uniformly in (1 s, the uninterrupted training's wall time); the
killed command is run again in the same cache until it finishes. Prints one line per kill
point: when it was killed, what the work folder held then, and whether the artifact
matches. Exit status 1 if any differs.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _train(cache: Path, argv: list[str], kill_after: float | None = None) -> float:
    """Run ``harness train`` in ``cache``; kill it with SIGKILL after ``kill_after`` s."""
    env = {**os.environ, "HARNESS_CACHE_DIR": str(cache)}
    cmd = [sys.executable, "-m", "harness.cli", "train", *argv]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        proc.wait(timeout=kill_after)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return time.monotonic() - t0


def _sums(cache: Path) -> dict[str, str]:
    """Every committed entry's ``SHA256SUMS`` by entry name."""
    return {p.parent.name: p.read_text() for p in cache.glob("*/SHA256SUMS")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="ik")
    ap.add_argument("--robot", default="i-support")
    ap.add_argument("--set", action="append", dest="sets", default=None, metavar="KEY=VALUE")
    ap.add_argument("--kills", type=int, default=10)
    ap.add_argument("--seed", type=int, default=1, help="seed of the kill points")
    args = ap.parse_args()
    sets = args.sets if args.sets is not None else ["static_samples=3000", "ik_epochs=40"]
    argv = ["--controller", args.controller, "--robot", args.robot, *[a for s in sets for a in ("--set", s)]]
    rng = random.Random(args.seed)
    root = Path(tempfile.mkdtemp(prefix="kill-resume-"))
    try:
        wall = _train(root / "clean", argv)
        reference = _sums(root / "clean")
        print(f"uninterrupted: {wall:.1f} s, {len(reference)} entry/entries")
        differ = 0
        for i in range(args.kills):
            cache = root / f"kill{i}"
            at = rng.uniform(1.0, wall)
            _train(cache, argv, kill_after=at)
            work = sorted(p.name for p in (cache / ".work").glob("*/*")) if (cache / ".work").is_dir() else []
            committed = bool(_sums(cache))
            _train(cache, argv)
            same = _sums(cache) == reference
            differ += not same
            state = "already committed" if committed else ", ".join(work) or "nothing on disk"
            print(f"kill {i + 1}: at {at:5.1f} s ({state}): {'identical' if same else 'DIFFERENT'}")
            shutil.rmtree(cache, ignore_errors=True)
        print(f"{args.kills - differ} of {args.kills} resumed artifacts identical to the uninterrupted one")
        return 1 if differ else 0
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
