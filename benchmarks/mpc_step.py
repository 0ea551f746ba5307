"""How long one control step of the planning controllers takes, on one core.

    python benchmarks/mpc_step.py [--controller mppi] [--robot i-support] [--set KEY=VALUE ...]
                                  [--trajectory circle-v1] [--laps 2]

Plays one trajectory (its lead-in included) on the robot, timing each call of the
controller's ``act`` (what must fit in the 100 ms control period to drive a real arm), with
``torch.set_num_threads(1)``. A trainable controller (``mppi``) is trained on first use
through the artifact cache (``HARNESS_CACHE_DIR`` picks the cache). Prints the step time's
median, 99th percentile and maximum in ms, the tip error over the scored steps, and the
load average (timings on a loaded machine are longer).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from harness import metrics, training, trajectories
from harness.argtypes import parse_sets
from harness.interfaces import RobotView
from harness.runner import make_controller, make_robot
from harness.spec import Scenario


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="mppi")
    ap.add_argument("--robot", default="i-support")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="controller setting")
    ap.add_argument("--trajectory", default="circle-v1")
    ap.add_argument("--laps", type=int, default=2)
    ap.add_argument("--scenario", default="nominal")
    args = ap.parse_args()
    torch.set_num_threads(1)
    config = parse_sets(args.set, "--set")

    robot, factory = make_robot(args.robot, {})
    controller = make_controller(args.controller, config, robot.spec)
    if training.is_trainable(controller):
        training.ensure(controller, args.controller, config, robot.spec, factory, seed=0)
    traj = trajectories.build(args.trajectory, robot.spec, {"laps": args.laps})
    scenario = Scenario.parse(args.scenario)
    obs = robot.reset(seed=0, scenario=scenario, batch_size=1)
    if hasattr(controller, "attach"):
        controller.attach(RobotView(robot, tuple(getattr(controller, "requires", ()))))
    controller.reset(robot.spec, traj.points.copy(), 0, n_lead_in=traj.n_lead_in)
    lo = torch.tensor(robot.spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(robot.spec.actuation_high, dtype=torch.float64)
    times, tips = [], []
    for target in traj.points:
        t0 = time.perf_counter()
        a = controller.act(obs, torch.as_tensor(target[None, :], dtype=torch.float64))
        times.append(time.perf_counter() - t0)
        obs = robot.step(torch.clamp(torch.as_tensor(a, dtype=torch.float64), lo, hi))
        tips.append(np.asarray(obs, dtype=np.float64)[0, 0])
    ms = np.array(times) * 1e3
    scored = slice(traj.n_lead_in, len(traj.points))
    err = metrics.summarize(traj.points[scored], np.array(tips)[scored])["e_mean_mm"]
    load = os.getloadavg()[0]
    print(
        f"{args.controller} on {args.robot} ({args.trajectory}, {args.scenario}, {len(ms)} steps, "
        f"settings {config or 'default'}):"
        f" step median {np.median(ms):.1f} ms, p99 {np.percentile(ms, 99):.1f} ms, max {ms.max():.1f} ms;"
        f" error {err:.3f} mm; load average {load:.2f}"
    )


if __name__ == "__main__":
    main()
