"""Where a trained ``trpo`` policy loses its precision: the simulator or the policy.

    python benchmarks/trpo_diagnosis.py ARTIFACT_DIR [--robot am-i-support] [--rollouts 32]

ARTIFACT_DIR is a trained trpo (or trpo-robust) cache entry (``harness cache list``). It
prints:

1. the LSTM simulator's open-loop rollout error against the twin (tip and mid, mean
   Euclidean over the first 50, 100 and 200 steps), from rest, on Alg. 2 babbling
   walks and on the static-inverse plans of the benchmark shapes;
2. the same policy's error on the standard suite in the simulator and on the twin;
3. the learning curve's plateau (the mean episode error at each quarter of training);
4. what the star's corners cost: its error within two steps of a vertex and elsewhere.
"""

from __future__ import annotations

import argparse
import csv
import json
import tempfile
from pathlib import Path

import numpy as np
import torch

from harness import plugins, suite, trajectories
from harness.runner import RunRequest, run


def _walks(spec, n: int, steps: int, seed: int) -> np.ndarray:
    """Alg. 2 random walks from zero actuation, ``(n, steps, k)``."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(spec.actuation_low), np.asarray(spec.actuation_high)
    u = np.zeros((n, steps, spec.n_actuators))
    a = np.zeros((n, spec.n_actuators))
    for t in range(steps):
        a = np.clip(a + rng.uniform(-0.1, 0.1, a.shape) * (hi - lo), lo, hi)
        u[:, t] = a
    return u


def _play(robot, plans: np.ndarray) -> np.ndarray:
    """Play plans ``(n, steps, k)`` from rest on a batched robot; observations ``(n, steps, P, 3)``."""
    robot.reset(0, batch_size=len(plans))
    out = []
    for t in range(plans.shape[1]):
        out.append(robot.step(torch.as_tensor(plans[:, t], dtype=torch.float64)).double().numpy())
    return np.stack(out, axis=1)


def rollout_errors(twin, sim, plans: np.ndarray) -> dict[str, float]:
    """Mean Euclidean error (mm) of the simulator against the twin over the first 50/100/200 steps."""
    real, fake = _play(twin, plans), _play(sim, plans)
    err = np.linalg.norm(real - fake, axis=-1) * 1000.0  # (n, steps, P)
    names = twin.spec.tracked_points
    out = {}
    for horizon in (50, 100, 200):
        h = min(horizon, plans.shape[1])
        for j, name in enumerate(names):
            out[f"{name}@{horizon}"] = float(err[:, :h, j].mean())
    return out


def shape_plans(twin) -> dict[str, np.ndarray]:
    """The static-inverse plans of circle, infinity and star (two laps, 3 s lead-in)."""
    out = {}
    for name in ("circle-v1", "infinity-v1", "star-v1"):
        traj = trajectories.build(name, twin.spec, {"laps": 2}, lead_in_s=3.0)
        out[name] = np.asarray(twin.static_inverse(traj.points), dtype=np.float64)[None]
    return out


def policy_errors(artifact: Path, robot: str, sim_cfg: dict, tmp: Path) -> dict[str, dict[str, float]]:
    """The policy on the standard suite, on the twin and in the simulator (mm per shape)."""
    meta = json.loads((artifact / "meta.json").read_text())
    out = {}
    for where, name, cfg in (("twin", robot, {}), ("simulator", "lstm-sim", sim_cfg)):
        req = RunRequest(
            suite=suite.load("standard"), controller=meta["name"], robot=name, robot_config=cfg, artifact=artifact
        )
        _, results = run(req, tmp / where, progress=False, echo=lambda m: None)
        out[where] = {r.trajectory: r.metrics.get("e_mean_mm", float("nan")) for r in results}
    return out


def plateau(curve: Path) -> list[tuple[int, float]]:
    """The mean episode error at each quarter of training (mean over the last tenth before it)."""
    with open(curve, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["mean_episode_error_mm"] not in ("", "nan")]
    steps = np.array([int(r["step"]) for r in rows])
    err = np.array([float(r["mean_episode_error_mm"]) for r in rows])
    out = []
    for q in (0.25, 0.5, 0.75, 1.0):
        end = steps[-1] * q
        sel = (steps <= end) & (steps >= end - steps[-1] * 0.1)
        out.append((int(end), float(err[sel].mean())))
    return out


def star_corners(artifact: Path, robot: str, tmp: Path) -> tuple[float, float]:
    """The star's error (mm) within two steps of a vertex, and elsewhere, on the twin."""
    from harness.recording import read_messages

    log = next((tmp / "twin" / "cases").glob("*star*.mcap"))
    steps = [m for topic, _, m in read_messages(log, ["/step"])]
    target = np.array([m["target"] for m in steps])
    err = np.array([m["error_mm"] for m in steps])
    d = np.diff(target, axis=0)
    turn = np.zeros(len(target), dtype=bool)
    cosang = (d[1:] * d[:-1]).sum(1) / (np.linalg.norm(d[1:], axis=1) * np.linalg.norm(d[:-1], axis=1) + 1e-12)
    corner = np.flatnonzero(cosang < 0.9) + 1
    for c in corner:
        turn[max(0, c - 2) : c + 3] = True
    return float(err[turn].mean()), float(err[~turn].mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("artifact", type=Path)
    ap.add_argument("--robot", default="am-i-support")
    ap.add_argument("--rollouts", type=int, default=32)
    args = ap.parse_args()
    torch.set_num_threads(1)
    twin = plugins.instantiate(plugins.get_robot(args.robot), {"noise_mm": 0.0})
    sim_cfg = {"model": str(args.artifact / "fm-lstm"), "simple": str(args.artifact / "fm-ann")}
    sim = plugins.instantiate(plugins.get_robot("lstm-sim"), {"model": sim_cfg["model"]})
    print("1. simulator vs twin, open loop from rest (mean Euclidean mm over the first N steps)")
    for label, plans in [("babbling walks", _walks(twin.spec, args.rollouts, 200, 0)), *shape_plans(twin).items()]:
        errs = rollout_errors(twin, sim, plans)
        print(f"   {label:15s} " + "  ".join(f"{k} {v:6.2f}" for k, v in errs.items()))
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        errs = policy_errors(args.artifact, args.robot, sim_cfg, t)
        print("2. the policy on standard (mm): " + "; ".join(
            f"{w}: " + " / ".join(f"{v:.2f}" for v in e.values()) for w, e in errs.items()))  # fmt: skip
        corner, edge = star_corners(args.artifact, args.robot, t)
        print(f"4. star on the twin: {corner:.2f} mm within two steps of a vertex, {edge:.2f} mm elsewhere")
    print("3. learning curve (step: mean episode error mm): " + ", ".join(
        f"{s}: {e:.2f}" for s, e in plateau(args.artifact / "learning_curve.csv")))  # fmt: skip


if __name__ == "__main__":
    main()
