"""``harness calibrate``: the command and its actions (``delta-m`` here; ``frame`` from
the hardware package, and any a plugin adds with :func:`add_calibrate_action`). The
measurements themselves are in :mod:`harness.calibration`."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from harness import argtypes
from harness.calibration import delta_m, record_actuations
from harness.errors import UserError
from harness.interfaces import StaticInverse
from harness.spec import Scenario

# --------------------------------------------------------------------------- harness calibrate


@dataclass(frozen=True)
class CalibrateAction:
    """One ``harness calibrate NAME`` subcommand (``configure(parser)``, ``run(args) -> exit code``)."""

    name: str
    help: str
    configure: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


CALIBRATE_ACTIONS: dict[str, CalibrateAction] = {}
_calibrate_sub: Any = None  # the subparsers of 'calibrate', once register() made them


def add_calibrate_action(
    name: str,
    help: str,
    *,
    configure: Callable[[argparse.ArgumentParser], None],
    run: Callable[[argparse.Namespace], int],
) -> None:
    """Register ``harness calibrate NAME`` (before or after ``register`` ran); a name
    registered twice by different code is a bug."""
    if name in CALIBRATE_ACTIONS and CALIBRATE_ACTIONS[name].run is not run:
        raise ValueError(f"calibrate action {name!r} is registered twice")
    CALIBRATE_ACTIONS[name] = CalibrateAction(name, help, configure, run)
    if _calibrate_sub is not None:
        configure(_calibrate_sub.add_parser(name, help=help))


def _configure_delta_m(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", required=True, help="the arm (a twin, or a real one)")
    p.add_argument("--scenario", required=True, help="the disturbance, e.g. payload-25g")
    p.add_argument(
        "--controller",
        default="",
        help="whose actuations, recorded undisturbed, play the circle (default: the robot's own static inverse)",
    )
    p.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="controller setting")
    p.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    p.add_argument("--laps", type=int, default=1, help="laps of the circle (default 1)")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="the robot's seed (default 0)")
    p.add_argument("--min-fraction", type=float, default=0.25, help="steps that count: |u| >= this x max |u|")
    p.add_argument("--json", action="store_true", help="machine-readable output")


def _cmd_delta_m(args: argparse.Namespace) -> int:
    """δm of a disturbance on an arm (Eq. 6.12): the open-loop circle with and without it."""
    import json

    from harness import training, trajectories
    from harness.runner import make_controller, make_robot, training_factory

    scenario = Scenario.parse(args.scenario)
    robot, factory = make_robot(args.robot, argtypes.parse_sets(args.robot_sets, "--robot-set"))
    with robot:
        spec = robot.spec
        if not spec.supports(scenario):
            raise UserError(f"robot {args.robot} does not support scenario {scenario.name}")
        traj = trajectories.build("circle-v1", spec, {"laps": args.laps}, lead_in_s=3.0)
        if not args.controller:
            if not isinstance(robot, StaticInverse):
                raise UserError(
                    f"robot {args.robot} has no static inverse to play the circle open loop: name a controller "
                    "whose actuations play it (--controller)"
                )
            plan = np.asarray(robot.static_inverse(traj.points), dtype=np.float64)
        else:
            settings = argtypes.parse_sets(args.sets, "--set")
            controller = make_controller(args.controller, settings, spec)
            training.ensure(controller, args.controller, settings, spec, training_factory(args.robot, spec, factory),
                            seed=args.seed, confirm=argtypes.confirm(False))  # fmt: skip
            plan = record_actuations(robot, controller, traj.points, seed=args.seed)
        found = delta_m(robot, plan, scenario, seed=args.seed, skip=traj.n_lead_in, min_fraction=args.min_fraction)
    if args.json:
        print(json.dumps(found.to_dict(), indent=2))
        return 0
    by = args.controller or "the robot's static inverse"
    print(f"delta_m of {scenario.name} on {args.robot} (Eq. 6.12; open-loop circle by {by}):")
    for i, axis in enumerate("xyz"):
        print(
            f"  {axis}: {found.mean[i]:.3f} ± {found.std[i]:.3f} over {found.n_used[i]} steps; "
            f"least-squares scale {found.lsq[i]:.3f}"
        )
    print(f"  the x-y mean of the scale (a controller's delta_m setting): {np.mean(found.lsq[:2]):.3f}")
    return 0


add_calibrate_action(
    "delta-m",
    "the delta_m of a disturbance (thesis Eq. 6.12): an open-loop circle played with and without it",
    configure=_configure_delta_m,
    run=_cmd_delta_m,
)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    action = CALIBRATE_ACTIONS.get(getattr(args, "calibrate_action", None) or "")
    if action is None:
        raise UserError(
            f"say what to calibrate: {', '.join(sorted(CALIBRATE_ACTIONS))} (see 'harness calibrate --help')"
        )
    return action.run(args)


def register(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """Add ``calibrate`` (its actions: ``CALIBRATE_ACTIONS``) to the ``harness`` subcommands."""
    global _calibrate_sub
    ca = sub.add_parser("calibrate", help="calibrate an arm: " + ", ".join(sorted(CALIBRATE_ACTIONS)))
    _calibrate_sub = ca.add_subparsers(dest="calibrate_action", metavar="ACTION", parser_class=type(ca))
    for action in CALIBRATE_ACTIONS.values():
        action.configure(_calibrate_sub.add_parser(action.name, help=action.help))
    return {"calibrate": _cmd_calibrate}
