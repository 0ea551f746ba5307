"""Train only the TRPO stage on a trained artifact's data and forward models, with other
settings, and score the policy on a suite: the fast loop for tuning ``trpo``.

    python benchmarks/trpo_tuning.py ARTIFACT_DIR --robot am-i-support --set steps=1000000 --set max_kl=0.01
    python benchmarks/trpo_tuning.py ARTIFACT_DIR --robot am-i-support --seeds 0 1 2 --scenario payload-25g

ARTIFACT_DIR is a trained trpo cache entry (``harness cache list``): its babbling data and
its fm-ann / fm-lstm are reused, so a run costs the TRPO training alone. Prints the
training time (one thread) and the mean Euclidean error per shape on the twin.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np
import torch

from harness import plugins, suite
from harness.artifacts import save_tensors
from harness.runner import RunRequest, controller_config, run
from harness_plugins.controllers.trpo import train
from harness_plugins.controllers.trpo_env import make_torchrl_env
from harness_plugins.robots.lstm_sim import LSTMSimulator


def _sets(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, raw = item.partition("=")
        try:
            out[key] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            out[key] = raw
    return out


def train_policy(artifact: Path, out: Path, controller: str, robot: str, settings: dict, seed: int) -> float:
    """A copy of ``artifact`` in ``out`` with a policy trained with ``settings``; the training seconds."""
    shutil.copytree(artifact, out, ignore=shutil.ignore_patterns("checkpoint.pt", "SHA256SUMS"))
    spec = plugins.instantiate(plugins.get_robot(robot), {}).spec
    ctl = plugins.instantiate(plugins.get_controller(controller), controller_config(controller, settings, spec))
    sim = LSTMSimulator(model=str(out / "fm-lstm"), simple=str(out / "fm-ann"))
    cfg = ctl.settings.replace(seed=seed + ctl.settings.seed)
    core = ctl._core(sim, out / "dynamic.mcap", cfg, sim.spec)
    t0 = time.perf_counter()
    pnet, curve = train(make_torchrl_env(core), cfg, curve_path=out / "learning_curve.csv", progress=False)
    took = time.perf_counter() - t0
    save_tensors(out / "policy.pt", {f"policy.{k}": v for k, v in pnet.state_dict().items()})
    meta = json.loads((out / "policy.json").read_text())
    meta.update(
        trpo=cfg.to_dict(), obs_mean=core.task.mean.tolist(), obs_std=core.task.std.tolist(), n_obs=core.task.obs_dim
    )
    (out / "policy.json").write_text(json.dumps(meta))
    top = json.loads((out / "meta.json").read_text())
    (out / "meta.json").write_text(json.dumps({**top, "name": controller}))
    return took


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("artifact", type=Path)
    ap.add_argument("--robot", default="am-i-support")
    ap.add_argument("--controller", default="trpo")
    ap.add_argument("--set", action="append", default=[], dest="sets")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--scenario", action="append", default=None)
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--keep", type=Path, help="copy each seed's artifact and run directory here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    settings = _sets(args.sets)
    rows = []
    for seed in args.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            art = Path(tmp) / "artifact"
            took = train_policy(args.artifact, art, args.controller, args.robot, settings, seed)
            req = RunRequest(
                suite=suite.load(args.suite),
                controller=args.controller,
                robot=args.robot,
                artifact=art,
                scenarios=tuple(args.scenario) if args.scenario else None,
            )
            _, results = run(req, Path(tmp) / "run", progress=False, echo=lambda m: None)
            if args.keep is not None:
                shutil.copytree(tmp, args.keep / f"seed{seed}", dirs_exist_ok=True)
            errs = {f"{r.trajectory}/{r.scenario}": r.metrics.get("e_mean_mm", float("nan")) for r in results}
            rows.append(errs)
            print(f"seed {seed}: {took:.0f} s; " + ", ".join(f"{k} {v:.2f}" for k, v in errs.items()), flush=True)
    if len(rows) > 1:
        keys = rows[0]
        print("mean: " + ", ".join(f"{k} {np.mean([r[k] for r in rows]):.2f}" for k in keys))


if __name__ == "__main__":
    main()
