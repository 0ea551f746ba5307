"""The example plugin's command, ``harness example-settle`` (entry point group
``harness.commands`` in pyproject.toml). Every ``harness`` command loads this module, so it
imports nothing heavy: the arm (torch) is imported when the command runs."""

from harness import argtypes

SETTLED_MM = 0.01  # the tip counts as settled once it stays this close to where it ends


def _settle(args):
    from harness import Scenario

    from .arm import PointArm
    from .settings import PointArmSettings

    # a bad --robot-set is the harness's one line (a harness.UserError), exit 2
    config = argtypes.parse_sets(args.robot_sets, "--robot-set")
    settings = PointArmSettings.from_config(config, owner="robot example-point-arm")
    arm = PointArm(settings)
    mn = f"{args.gust_mn:.6f}".rstrip("0").rstrip(".")
    scenario = Scenario.parse(f"gust-{mn}mn")  # this plugin's own scenario family
    import torch

    arm.reset(seed=0, scenario=scenario)
    rest = torch.tensor(arm.spec.rest_position, dtype=torch.float64)
    zero = torch.zeros(1, arm.spec.n_actuators, dtype=torch.float64)
    steps = int(round(args.seconds * arm.spec.control_rate_hz))
    offsets_mm = [float((arm.step(zero)[0, 0, 0] - rest[0]) * 1000.0) for _ in range(steps)]
    arm.close()
    final = offsets_mm[-1]
    late = [i for i, x in enumerate(offsets_mm) if abs(x - final) > SETTLED_MM]
    settled_s = (late[-1] + 1 if late else 0) * arm.spec.dt
    expected = args.gust_mn * 1e-3 / settings.stiffness * 1000.0
    print(
        f"{scenario.name} on {arm.spec.name}: the tip ends {final:.2f} mm off rest along x "
        f"(F/k = {expected:.2f} mm), within {SETTLED_MM} mm of it after {settled_s:.1f} s"
    )
    return 0


def register(subparsers):
    """Add ``example-settle`` to the ``harness`` command; return its handler."""
    p = subparsers.add_parser(
        "example-settle", help="how far and how fast the example arm settles under a gust (example plugin)"
    )
    p.add_argument("--gust-mn", type=argtypes.number(0.0, 1000.0), default=20.0, help="the push in mN (default 20)")
    p.add_argument("--seconds", type=argtypes.number(0.1, 600.0), default=10.0, help="how long to watch (default 10)")
    p.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="an arm setting")
    return {"example-settle": _settle}
