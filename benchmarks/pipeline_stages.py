"""Where the closed-loop pipeline's time goes: ``trpo`` (or ``trpo-robust``) trained from
nothing on a robot, stage by stage (collect, the two forward models, TRPO), one thread.

Prints each stage's wall time and share, and the load average before and after.

    python benchmarks/pipeline_stages.py [--robot i-support] [--controller trpo] [--seed 0]
        [--set KEY=VALUE ...]   (tiny trainings: --set samples=2000 --set steps=8192)
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import torch

from harness import argtypes, datasets, plugins
from harness.progress import Stages


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="i-support")
    ap.add_argument("--controller", default="trpo", choices=("trpo", "trpo-robust"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", default=[])
    args = ap.parse_args()
    torch.set_num_threads(1)
    load0 = os.getloadavg()[0]
    record = plugins.get_robot(args.robot)
    spec = plugins.instantiate(record).spec
    config = {**spec.training_defaults.get(args.controller, {}), **argtypes.parse_sets(args.sets, "--set")}
    controller = plugins.instantiate(plugins.get_controller(args.controller), config)
    s = controller.settings
    times: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        t0 = time.perf_counter()
        datasets.collect(
            plugins.instantiate(record), "dynamic", s.samples, work / "dynamic.mcap", seed=args.seed, delta=s.delta,
            progress=False,
        )  # fmt: skip
        (work / "dynamic.done").touch()
        times["collect dynamic babbling"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        controller._fit_forward_models(args.seed, work / "dynamic.mcap", work, Stages(4, enabled=False))
        times["fit fm-ann and fm-lstm"] = time.perf_counter() - t0
        t0 = time.perf_counter()  # the rest of fit: the simulator, the trajectory bank, TRPO, the artifact
        controller.fit(lambda: plugins.instantiate(record), seed=args.seed, workdir=work, progress=False)
        times["TRPO in the LSTM simulator"] = time.perf_counter() - t0
    total = sum(times.values())
    print(f"{args.controller} on {args.robot}, seed {args.seed}: {s.samples} samples, {s.steps} TRPO steps")
    for what, t in times.items():
        print(f"  {what}: {t:.1f} s ({t / total:.0%})")
    print(f"  the pipeline: {total:.1f} s; load average {load0:.2f} before, {os.getloadavg()[0]:.2f} after")


if __name__ == "__main__":
    main()
