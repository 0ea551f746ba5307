"""The ``harness`` command line: argument parsing, printing and exit codes, no logic.

Exit codes: 0 every case ok; 1 some case failed (results still written); 2 bad input
(one line on stderr, no traceback); 130 interrupted by Ctrl-C, 143 by SIGTERM (what
finished is on disk, and a robot is left safe).
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from harness import __version__, argtypes
from harness.errors import HardwareError, Terminated, UserError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.exit(2, f"harness: error: {message} (see '{self.prog} --help')\n")


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", required=True, help="controller name (see 'harness plugins')")
    p.add_argument("--robot", required=True, help="robot name (see 'harness plugins')")
    p.add_argument(
        "--seed",
        type=argtypes.seed,
        action="append",
        dest="seeds",
        help="seed (repeatable: each trains its own artifact; default: the suite's)",
    )
    p.add_argument("--scenario", action="append", dest="scenarios", help="scenario, e.g. payload-25g (repeatable)")
    p.add_argument(
        "--out", type=argtypes.nonempty_path, help="run directory (default runs/<suite>/<controller>--<robot>/<time>)"
    )
    p.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="controller setting (repeatable)")
    p.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    p.add_argument(
        "--artifact", type=argtypes.nonempty_path, help="use this trained artifact folder instead of the cache"
    )
    p.add_argument("--no-train", action="store_true", help="fail instead of training when no artifact is cached")
    p.add_argument("--train", action="store_true", help="allow training on a hardware robot")
    p.add_argument("--yes", action="store_true", help="confirm training on a hardware robot without asking")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG figures into the run directory")
    p.add_argument(
        "--reference",
        type=argtypes.nonempty_path,
        metavar="DIR",
        help="a run or sweep directory whose results (any controller's) are the reference: summary.md then shows "
        "each case's error also as a ratio to it (× ref), matched by robot, suite, case, scenario and seed",
    )
    p.add_argument(
        "--live",
        type=_port,
        nargs="?",
        const=8765,
        metavar="PORT",
        help="stream each case as it runs to Foxglove over its WebSocket protocol (default port 8765; the live "
        "extra: pip install -e '.[live]'; docs/live.md)",
    )


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0 to 65535 (0: a free one), not {text!r}")
    return value


# The core's modules that add their own subcommands: each has ``register(subparsers) ->
# {name: handler}``. Other commands come from installed distributions, through the entry
# points of COMMANDS_GROUP (the harness's own ``rig`` among them; docs/plugins.md).
COMMAND_MODULES = (
    "harness.report",
    "harness.compare",
    "harness.sweep",
    "harness.calibration_cli",
    "harness.doctor",
)
COMMANDS_GROUP = "harness.commands"


def _plugin_commands(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """The commands of the ``harness.commands`` entry points. One that does not import, that
    fails to register, or that names a command there is already is skipped with one warning
    line (every other command still works); ``HARNESS_DISABLED_PLUGINS`` skips it quietly."""
    import os
    from importlib import metadata

    disabled = {w.strip() for w in os.environ.get("HARNESS_DISABLED_PLUGINS", "").split(",") if w.strip()}
    handlers: dict[str, Callable[[argparse.Namespace], int]] = {}
    seen: set[tuple[str, str]] = set()
    for ep in metadata.entry_points(group=COMMANDS_GROUP):
        dist = ep.dist.name if ep.dist is not None else "?"
        if ep.name in disabled or (ep.name, ep.value) in seen:  # a distribution seen twice on sys.path
            continue
        seen.add((ep.name, ep.value))
        taken = set(sub.choices)
        try:
            found = ep.load()(sub)
            if not isinstance(found, dict) or not all(callable(h) for h in found.values()):
                raise TypeError("register(subparsers) must return {command name: handler}")
            if stray := sorted(set(found) - (set(sub.choices) - taken)):
                raise ValueError(f"register() returned handlers for commands it did not add: {', '.join(stray)}")
            handlers.update(found)
            continue
        except argparse.ArgumentError as exc:  # a name that is taken: argparse refuses it
            why = f"{exc.message}, which the harness has already" if "conflicting" in str(exc) else str(exc)
        except (Exception, SystemExit) as exc:
            why = f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0]}".rstrip(": ")
        for name in set(sub.choices) - taken:  # what it added before it failed goes again
            del sub.choices[name]
            sub._choices_actions[:] = [a for a in sub._choices_actions if a.dest != name]
        print(
            f"harness: warning: command entry point {ep.name!r} ({ep.value}, distribution {dist}) is skipped: "
            f"{why}; fix or uninstall it (pip uninstall {dist}), or skip it with HARNESS_DISABLED_PLUGINS={ep.name}",
            file=sys.stderr,
        )
    return handlers


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to render ``--help``)."""
    import importlib

    p = _Parser(prog="harness", description="Benchmark soft-robot controllers on simulated and real arms.")
    from harness import CONTRACT_VERSION

    p.add_argument("--version", action="version", version=f"harness {__version__} (plugin contract {CONTRACT_VERSION})")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    _add_run_commands(sub)
    _add_info_commands(sub)
    _add_learning_commands(sub)
    extra: dict = {}
    for modname in COMMAND_MODULES:
        extra.update(importlib.import_module(modname).register(sub))
    extra.update(_plugin_commands(sub))
    p.set_defaults(_extra_handlers=extra)
    return p


def _add_run_commands(sub: Any) -> None:
    run = sub.add_parser("run", help="run a suite or a single trajectory")
    run_sub = run.add_subparsers(dest="what", metavar="WHAT", parser_class=_Parser)
    rs = run_sub.add_parser("suite", help="run a benchmark suite (default: standard)")
    rs.add_argument("suite", nargs="?", default="standard", help="suite name or path to a .toml file")
    _add_run_args(rs)
    rt = run_sub.add_parser("trajectory", help="run one trajectory (an id such as circle-v1, or a CSV file)")
    rt.add_argument("trajectory", help="trajectory id or path to an N x 3 CSV file in metres")
    rt.add_argument("--param", action="append", dest="params", metavar="KEY=VALUE", help="trajectory parameter")
    rt.add_argument(
        "--lead-in",
        type=argtypes.number(0, 60),
        default=3.0,
        help="unscored seconds to reach the start (0-60, default 3)",
    )
    _add_run_args(rt)

    rr = sub.add_parser("rerun", help="run again what a run directory's config.toml describes")
    rr.add_argument("config", type=argtypes.nonempty_path, help="config.toml of an earlier run (or its run directory)")
    rr.add_argument("--out", type=argtypes.nonempty_path, help="new run directory")
    rr.add_argument("--yes", action="store_true", help="confirm training on a hardware robot without asking")
    rr.add_argument("--quiet", action="store_true", help="no progress lines")
    rr.add_argument("--no-plots", action="store_true", help="do not write PNG figures")


def _add_info_commands(sub: Any) -> None:
    pl = sub.add_parser("plugins", help="list installed plugins (and their settings)")
    pl.add_argument("--json", action="store_true", help="machine-readable output, settings included")
    pl_sub = pl.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    ps = pl_sub.add_parser("show", help="one plugin: description, capabilities, settings with type, default and help")
    ps.add_argument("name")
    ps.add_argument("--json", action="store_true", help="machine-readable output")
    pc = pl_sub.add_parser("check", help="run the conformance kit on installed plugins (one line per finding)")
    pc.add_argument("names", nargs="+", metavar="NAME", help="robots, controllers, models, trajectories or suites")
    pc.add_argument(
        "--robot",
        default="",
        help='robot a controller, trajectory or suite is checked on (default: the installed robot tagged "default")',
    )
    pc.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="the plugin's settings")
    pc.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot settings")
    pc.add_argument("--data", type=argtypes.nonempty_path, help="dataset a model is fitted on")
    pc.add_argument("--train", action="store_true", help="train a trainable controller first (cached)")
    pc.add_argument("--steps", type=argtypes.count(10, 100_000), default=200, help="steps of each robot rollout (200)")
    sub.add_parser("suites", help="list available suites")

    ca = sub.add_parser("cache", help="inspect or clear the artifact cache")
    ca_sub = ca.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    cl = ca_sub.add_parser("list", help="list cached artifacts (and whether each is sound)")
    cl.add_argument("--json", action="store_true")
    cc = ca_sub.add_parser("clear", help="delete every cached artifact, or the ones named")
    cc.add_argument("keys", nargs="*", metavar="KEY", help="entries to delete (see 'harness cache list'); none: all")

    ro = sub.add_parser("robots", help="robot tools")
    ro_sub = ro.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    rd = ro_sub.add_parser("describe", help="measure and print a robot's calibration")
    rd.add_argument("name")
    rd.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE")
    rd.add_argument("--json", action="store_true")


def _add_learning_commands(sub: Any) -> None:
    tr = sub.add_parser("train", help="train a controller's pipeline for a robot (cached; resumable)")
    tr.add_argument("--controller", required=True)
    tr.add_argument("--robot", required=True)
    tr.add_argument("--seed", type=argtypes.seed, default=0)
    tr.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="controller setting")
    tr.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    tr.add_argument("--force", action="store_true", help="train again even when the artifact is cached")
    tr.add_argument("--train", action="store_true", help="allow training on a hardware robot")
    tr.add_argument("--yes", action="store_true", help="confirm training on a hardware robot without asking")
    tr.add_argument("--quiet", action="store_true")

    co = sub.add_parser("collect", help="record a babbling dataset (Alg. 1 static, Alg. 2 dynamic) to MCAP")
    co.add_argument("algorithm", choices=("static", "dynamic"))
    co.add_argument("--robot", required=True)
    co.add_argument(
        "--samples",
        type=argtypes.count(1, 100_000_000),
        required=True,
        help="samples (rounded up to a multiple of chains)",
    )
    co.add_argument("--out", type=argtypes.nonempty_path, required=True, help="dataset file (.mcap)")
    co.add_argument("--seed", type=argtypes.seed, default=0)
    co.add_argument("--resume", action="store_true", help="continue an interrupted collection in --out")
    co.add_argument(
        "--chains",
        type=argtypes.count(1, 10_000),
        help="chains side by side (default 20 static, 10 dynamic; 1 on hardware)",
    )
    co.add_argument(
        "--delta",
        type=argtypes.number(0, 1, low_open=True),
        help="step as a fraction of the range (Alg. 1/2; default 0.1, dynamic: the robot's babbling_delta if set)",
    )
    co.add_argument(
        "--settle",
        type=argtypes.number(0, 600, low_open=True),
        default=2.0,
        help="static: seconds to settle per reading",
    )
    co.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE")
    co.add_argument("--quiet", action="store_true")

    fi = sub.add_parser("fit", help="fit a learned model on a dataset")
    fi.add_argument("model", help="model kind (see 'harness plugins'): ik-ann, id-ann, id-lstm, fm-ann, fm-lstm")
    fi.add_argument("--data", type=argtypes.nonempty_path, required=True, help="dataset file (.mcap)")
    fi.add_argument(
        "--out", type=argtypes.nonempty_path, required=True, help="artifact folder (must not exist, or --force)"
    )
    fi.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="e.g. horizon=3, epochs=300")
    fi.add_argument("--force", action="store_true", help="replace an existing artifact folder")
    fi.add_argument("--quiet", action="store_true")

    mo = sub.add_parser("models", help="model tools")
    mo_sub = mo.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    sw = mo_sub.add_parser("sweep", help="fit models over horizons and print Tables 6.2/6.3 (FM) or 5.1 (ID)")
    sw.add_argument("models", nargs="+")
    sw.add_argument("--horizons", type=argtypes.count(0, 50), nargs="+", default=[1, 2, 3, 4])
    src = sw.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=argtypes.nonempty_path, help="dataset file")
    src.add_argument("--robot", help="collect a fresh dynamic dataset on this robot (forward models)")
    sw.add_argument(
        "--samples", type=argtypes.count(100, 100_000_000), default=10000, help="with --robot: dynamic samples"
    )
    sw.add_argument(
        "--delta",
        type=argtypes.number(0, 1, low_open=True),
        help="with --robot: babbling step, a fraction of the range (default: the robot's babbling_delta, else 0.1)",
    )
    sw.add_argument("--seed", type=argtypes.seed, default=0)
    sw.add_argument(
        "--out", type=argtypes.nonempty_path, help="CSV file for the table (default: sweep-<robot or data>.csv)"
    )
    sw.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE")
    sw.add_argument("--quiet", action="store_true")


# --------------------------------------------------------------------------- listing


def _cmd_plugins(args: argparse.Namespace) -> int:
    from harness import CONTRACT_VERSION, plugins

    if args.action == "show":
        return _show_plugins([plugins.describe(r, parameters=True) for r in plugins.find(args.name)], args.json)
    if args.action == "check":
        return _check_plugins(args)
    rows = plugins.listing()
    if args.json:  # every row also names the contract it was loaded under (harness_contract)
        print(json.dumps(rows, indent=2))
        return 0
    print(f"harness {__version__}, plugin contract {CONTRACT_VERSION}")
    width = max((len(r["name"]) for r in rows), default=4)
    kind = ""
    for r in rows:
        if r["kind"] != kind:
            kind = r["kind"]
            print(f"{kind.replace('trajectory', 'trajectorie')}s:")
        print(f"  {r['name'].ljust(width)}  {r['version']:>4}  [{r['distribution']}]  {r['description']}")
    return 0


def _show_plugins(rows: list[dict[str, Any]], as_json: bool) -> int:
    if as_json:
        print(json.dumps(rows, indent=2))
        return 0
    from harness.hookspecs import UNDECLARED_CONTRACT

    for r in rows:
        print(f"{r['kind']} {r['name']} {r['version']} [{r['distribution']}]: {r['description']}")
        if r["capabilities"]:
            print(f"  capabilities: {', '.join(r['capabilities'])}")
        written_for = r["contract"] or f"{UNDECLARED_CONTRACT} (not declared)"
        print(f"  contract: written for {written_for}; this harness has {r['harness_contract']}")
        if "error" in r:
            print(f"  BROKEN: {r['error']}")
            continue
        for p in r.get("parameters", []):
            print(f"  parameter {p['name']} ({p['type']}, default {p['default']!r})")
        if r["kind"] == "scenario":
            print(f"  ids: {r['help']} (e.g. {r['example']})")
        if r["kind"] == "metric":
            print(f"  columns: {', '.join(r['columns'])}")
        if r["kind"] in ("trajectory", "scenario", "metric", "executor", "suite"):
            continue  # no settings of their own (a suite's are its file's)
        if r["settings"] is None:
            print("  settings: not declared (the factory's keyword arguments)")
            continue
        print("  settings:" if r["settings"] else "  settings: none")
        for s in r["settings"]:
            allowed = ", ".join(s.get("choices", [])) or s.get("range", "")
            detail = f"{s['type']}, default {s['default']!r}" + (f"; {allowed}" if allowed else "")
            detail += "; run time" if s.get("trained") is False else ""
            print(f"    {s['name']} ({detail}): {s['help']}")
    return 0


def _check_plugins(args: argparse.Namespace) -> int:
    from harness import testing

    bad = 0
    for name in args.names:
        findings = testing.plugin_findings(
            name,
            robot=args.robot,
            settings=argtypes.parse_sets(args.sets, "--set"),
            robot_settings=argtypes.parse_sets(args.robot_sets, "--robot-set"),
            data=str(args.data) if args.data else "",
            train=args.train,
            steps=args.steps,
        )
        for label, finding in findings:
            print(f"{label}: {finding}")
        if not findings:
            print(f"{name}: ok")
        bad += len(findings)
    return 1 if bad else 0


def _cmd_suites(args: argparse.Namespace) -> int:
    from harness import suite

    for name, s, broken in suite.suite_listing():
        if s is None:
            print(f"{name}: BROKEN: {broken}")
            continue
        cases = ", ".join(c.name for c in s.cases)
        print(f"{name}: {s.description} [{cases}] ({s.source})")
    return 0


def _cmd_cache(args: argparse.Namespace) -> int:
    from harness.artifacts import Cache

    cache = Cache()
    if args.action == "clear":
        if args.keys:
            for key in args.keys:
                if not cache.remove(key):
                    raise UserError(f"no cached artifact {key!r} in {cache.root} (see 'harness cache list')")
            print(f"removed {len(args.keys)} cached artifact(s) from {cache.root}")
            return 0
        print(f"removed {cache.clear()} cached artifact(s) from {cache.root}")
        return 0
    entries = cache.entries()
    if args.json:
        print(json.dumps(entries, indent=2, default=str))
        return 0
    print(f"cache: {cache.root}")
    foreign = cache.foreign()
    if foreign:
        print(f"  warning: {len(foreign)} item(s) here are no cache entries ({foreign[0]!r}, ...): is this the cache?")
    if not entries:
        print("  (empty)")
    for e in entries:
        spec = e.get("robot_spec")
        robot = spec.get("name", "?") if isinstance(spec, dict) else "?"
        state = f"  DAMAGED: {e['damaged']}" if e["damaged"] else ""
        print(
            f"  {e['key']}  {e.get('name', '?')} for {robot}, seed {e.get('seed', '?')}, "
            f"{e['size_bytes'] / 1e6:.1f} MB{state}"
        )
    return 0


def _cmd_robots(args: argparse.Namespace) -> int:
    from harness.runner import make_robot

    robot, _ = make_robot(args.name, argtypes.parse_sets(args.robot_sets, "--robot-set"))
    try:
        info: dict[str, Any] = {"spec": robot.spec.to_dict(), "calibration": robot.describe()}
    finally:
        robot.close()
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    for k, v in info["spec"].items():
        if k not in ("extra", "training_defaults"):
            print(f"{k}: {v}")
    for k, v in info.get("calibration", {}).items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    return 0


# --------------------------------------------------------------------------- running


def _trajectory_suite(args: argparse.Namespace) -> Any:
    """The one-case suite of ``harness run trajectory``."""
    from harness import suite

    params = argtypes.parse_sets(args.params, "--param")
    traj = args.trajectory
    if traj.endswith(".csv") or Path(traj).is_file():
        params["path"] = str(Path(traj).resolve())
        traj = "csv-v1"
    name = Path(args.trajectory).stem if traj == "csv-v1" else traj
    data = {
        "suite": {"name": "trajectory", "lead_in_s": args.lead_in},
        "cases": [{"name": name, "trajectory": traj, "params": params}],
    }
    return suite.from_dict(data, "command line", suite.known_trajectories())


def _cmd_run(args: argparse.Namespace) -> int:
    from harness import runner, suite
    from harness.runner import RunRequest
    from harness.spec import Scenario

    for s in args.scenarios or []:
        Scenario.parse(s)
    reference = None
    if args.reference is not None:  # read before the run: a bad path is one line, exit 2, and nothing ran
        from harness.results import load_reference

        reference = load_reference(args.reference)
    request = RunRequest(
        suite=suite.load(args.suite) if args.what == "suite" else _trajectory_suite(args),
        controller=args.controller,
        robot=args.robot,
        controller_config=argtypes.parse_sets(args.sets, "--set"),
        robot_config=argtypes.parse_sets(args.robot_sets, "--robot-set"),
        seeds=tuple(args.seeds) if args.seeds else None,
        scenarios=tuple(args.scenarios) if args.scenarios else None,
        train=not args.no_train,
        train_on_hardware=args.train,
        artifact=args.artifact,
    )
    live = _live_view(args.live)  # before anything runs: a port in use is one line, exit 2
    try:
        run_dir, results = runner.run(
            request,
            args.out,
            progress=not args.quiet,
            confirm=argtypes.confirm(args.yes),
            reference=reference,
            live=live,
        )
    finally:
        if live is not None:
            live.close()
    return argtypes.finish(run_dir, results, plots=not args.no_plots, quiet=args.quiet)


def _live_view(port: int | None) -> Any:
    """``--live [PORT]``: the Foxglove live view, started, with where to connect said once."""
    if port is None:
        return None
    from harness.live import LAYOUT_PATH, LiveView

    live = LiveView(port=port)
    print(
        f"live view: {live.url} (Foxglove: Open connection, Foxglove WebSocket; layout: {LAYOUT_PATH})",
        file=sys.stderr,
        flush=True,
    )
    return live


def _cmd_rerun(args: argparse.Namespace) -> int:
    from harness import runner

    request = runner.read_config(args.config)
    run_dir, results = runner.run(request, args.out, progress=not args.quiet, confirm=argtypes.confirm(args.yes))
    return argtypes.finish(run_dir, results, plots=not args.no_plots, quiet=args.quiet)


def _cmd_train(args: argparse.Namespace) -> int:
    from harness import plots, training
    from harness.artifacts import read_meta
    from harness.runner import check_compatible, make_controller, make_robot, training_factory

    config = argtypes.parse_sets(args.sets, "--set")
    robot, factory = make_robot(args.robot, argtypes.parse_sets(args.robot_sets, "--robot-set"))
    spec = robot.spec
    robot.close()
    controller = make_controller(args.controller, config, spec)
    check_compatible(args.controller, controller, args.robot)
    if not training.is_trainable(controller):
        raise UserError(f"controller {args.controller} has nothing to train")
    path = training.ensure(
        controller,
        args.controller,
        config,
        spec,
        training_factory(args.robot, spec, factory),
        seed=args.seed,
        allow_hardware=args.train,
        confirm=argtypes.confirm(args.yes),
        force=args.force,
        progress=not args.quiet,
    )
    assert path is not None
    meta = read_meta(path)
    print(f"{args.controller} for {args.robot} (seed {args.seed}): {path}")
    for k, v in meta.items():
        if k.endswith("_test") and isinstance(v, dict):
            model = k[: -len("_test")].replace("_", "-")
            print(f"  {model}, held-out error: {_held_out(v)}")
    curve, png = path / "learning_curve.csv", path / plots.LEARNING_CURVE_PNG
    if curve.is_file():
        print(f"  learning curve: {curve}" + (f" ({png})" if png.is_file() else ""))
    return 0


_UNITS = {"mm": "mm", "pct": "% of the range"}


def _held_out(test: dict[str, Any]) -> str:
    """A model's held-out errors (``meta.json``'s ``test``) in words: ``tip 0.39 ± 0.21 mm``
    for each ``<what>_mean_<unit>`` with its ``<what>_std_<unit>``; other numbers as they are."""
    parts, used = [], {"n"}
    for key, value in test.items():
        m = re.fullmatch(r"(\w+?)_mean_(mm|pct)", key)
        if m is None or not isinstance(value, int | float):
            continue
        std = test.get(f"{m[1]}_std_{m[2]}")
        spread = f" ± {std:.2f}" if isinstance(std, int | float) else ""
        parts.append(f"{m[1].replace('act', 'actuation')} {value:.2f}{spread} {_UNITS[m[2]]}")
        used |= {key, f"{m[1]}_std_{m[2]}"}
    parts += [f"{k} {v:.3g}" for k, v in test.items() if k not in used and isinstance(v, int | float)]
    n = test.get("n")
    return ", ".join(parts) + (f" (over {n} held-out samples)" if isinstance(n, int) else "")


def _cmd_collect(args: argparse.Namespace) -> int:
    from harness import _atomic, datasets
    from harness.runner import make_robot

    _atomic.check_writable(args.out)
    robot, _ = make_robot(args.robot, argtypes.parse_sets(args.robot_sets, "--robot-set"))
    with robot:  # closed (left safe) whatever happens
        out = datasets.collect(
            robot,
            args.algorithm,
            args.samples,
            args.out,
            seed=args.seed,
            chains=args.chains,
            delta=args.delta,
            settle_s=args.settle,
            resume=args.resume,
            progress=not args.quiet,
        )
    ds = datasets.load(out)
    print(f"{out}: {len(ds)} {args.algorithm} samples from {args.robot} in {int(ds.chain.max()) + 1} chain(s)")
    return 0


def _cmd_fit(args: argparse.Namespace) -> int:
    from harness import modeling

    model = modeling.fit(
        args.model,
        args.data,
        args.out,
        argtypes.parse_sets(args.sets, "--set"),
        progress=not args.quiet,
        force=args.force,
    )
    test = ", ".join(f"{k} {v:.3f}" for k, v in model.meta["test"].items() if k != "n")
    print(f"{args.model} saved to {args.out}; held-out test split: {test or 'none reported (the model sets no meta)'}")
    return 0


def _model_direction(name: str) -> str:
    """``"forward"`` (poses from actuations, fitted on dynamic babbling) or ``"inverse"``
    (actuations from poses, fitted on played trajectories), from the model record's tag.
    A record with neither tag (written before contract 1.9) is taken by its name, as
    before: ``fm-*`` forward, any other inverse."""
    from harness import plugins

    caps = plugins.get_model(name).capabilities
    if "forward" in caps or "inverse" in caps:
        return "forward" if "forward" in caps else "inverse"
    return "forward" if name.startswith("fm-") else "inverse"


def _cmd_models(args: argparse.Namespace) -> int:
    import tempfile

    from harness import _atomic, datasets, modeling
    from harness.runner import make_robot

    inverse = [m for m in args.models if _model_direction(m) == "inverse"]
    if inverse and len(inverse) != len(args.models):
        raise UserError("sweep forward models and inverse models separately: their errors have different units")
    if args.data is None and inverse:
        raise UserError(
            f"{', '.join(inverse)} need a dataset of IK-played trajectories: run 'harness train --controller id "
            f"--robot {args.robot}' and pass --data <its artifact>/trajectories.mcap (see 'harness cache list')"
        )
    if args.data is not None and args.delta is not None:
        raise UserError("--delta sets the babbling of --robot; a --data file was babbled already")
    out = args.out or Path(f"sweep-{args.robot or Path(args.data).stem}.csv")
    _atomic.check_writable(out)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            robot, _ = make_robot(args.robot, {})
            with robot:
                data = datasets.collect(
                    robot,
                    "dynamic",
                    args.samples,
                    Path(tmp) / "dynamic.mcap",
                    seed=args.seed,
                    delta=args.delta,
                    progress=not args.quiet,
                )
        rows = modeling.sweep(
            args.models, data, args.horizons, argtypes.parse_sets(args.sets, "--set"), progress=not args.quiet
        )
    print(modeling.sweep_table(rows))
    modeling.write_csv(rows, out)
    print(f"table written to {out}")
    return 0


# --------------------------------------------------------------------------- main

_HANDLERS: dict[str, Callable[[argparse.Namespace], int]] = {
    "run": _cmd_run,
    "rerun": _cmd_rerun,
    "plugins": _cmd_plugins,
    "suites": _cmd_suites,
    "cache": _cmd_cache,
    "robots": _cmd_robots,
    "collect": _cmd_collect,
    "train": _cmd_train,
    "fit": _cmd_fit,
    "models": _cmd_models,
}
# Commands that never build a robot or a network: they stay free of torch.
# check runs a suite: not light; a sweep's driver runs no torch (its workers set their threads)
_LIGHT = ("plugins", "suites", "cache", "report", "compare", "doctor", "sweep")
_INTERRUPTED = {
    "run": "every finished case is in the run directory",
    "rerun": "every finished case is in the run directory",
    "collect": "the samples so far are in the dataset; --resume continues it",
    "train": "finished steps are kept in the cache; the same command resumes",
}


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated()


_PREFLIGHT = ("run", "train", "collect", "calibrate", "models")


def _preflighted(args: argparse.Namespace) -> bool:
    """Whether ``_preflight`` checks this command: of ``calibrate`` the core's own action only
    (a plugin's, like ``calibrate frame``, which writes the frame file a lab file may name,
    checks what it needs itself)."""
    if args.command not in _PREFLIGHT:
        return False
    return args.command != "calibrate" or getattr(args, "calibrate_action", None) == "delta-m"


def _preflight(args: argparse.Namespace) -> None:
    """Refuse bad input before torch, a robot or a controller loads (an unknown name, a
    setting its plugin does not have or a value it refuses, a suite or scenario that does
    not parse), so that a typo costs a second, not the time it takes to load them. The
    command checks all of it again where it uses it."""
    from harness import plugins
    from harness.spec import Scenario

    one = getattr(args, "scenario", None)  # harness calibrate delta-m
    for s in [*(getattr(args, "scenarios", None) or []), *([one] if isinstance(one, str) else [])]:
        Scenario.parse(s)
    if args.command == "run" and args.what == "suite":
        from harness import suite

        suite.load(args.suite)
    for model in getattr(args, "models", None) or []:  # harness models sweep
        plugins.get_model(model)
    argtypes.check_plugins(
        getattr(args, "controller", None),
        argtypes.parse_sets(getattr(args, "sets", None), "--set") if getattr(args, "controller", None) else None,
        getattr(args, "robot", None),
        argtypes.parse_sets(getattr(args, "robot_sets", None), "--robot-set"),
    )


def _dispatch(argv: list[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    needs_action = args.command in ("cache", "robots", "models") and args.action is None
    if args.command is None or (args.command == "run" and args.what is None) or needs_action:
        parser.parse_args([*(argv if argv is not None else sys.argv[1:]), "--help"])
        return 2
    if _preflighted(args):
        _preflight(args)
    if args.command not in _LIGHT:
        import torch

        # Small networks and batch-1 robots: one thread is fastest, more only fight.
        torch.set_num_threads(1)
    return {**_HANDLERS, **args._extra_handlers}[args.command](args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``harness`` console script."""
    signal.signal(signal.SIGTERM, _terminate)
    words = [a for a in (argv if argv is not None else sys.argv[1:]) if not a.startswith("-")]
    command = words[:1]
    try:
        return _dispatch(argv)
    except UserError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except HardwareError as exc:  # the arm failed outside a case (collect, train, calibrate); it is vented
        print(f"harness: error: the arm: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # the reader went away (`harness plugins | head`): stop quietly
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:  # the machine refused (a permission, a full disk): one line, like bad input
        where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"harness: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        done = _INTERRUPTED.get(command[0] if command else "", "nothing was lost that had been written")
        print(f"harness: {'terminated' if isinstance(exc, Terminated) else 'interrupted'}; {done}", file=sys.stderr)
        _forget_interrupt()
        return 143 if isinstance(exc, Terminated) else 130


def _forget_interrupt() -> None:
    """Let the exit code stand after a handled Ctrl-C.

    CPython marks an interrupt as unhandled when it leaves code run by ``exec`` of a string,
    which is how ``dataclasses`` builds its methods while a module imports; run as ``python -m
    harness.cli``, the process then ends by SIGINT instead of with 130, although the interrupt
    was handled here. The next ``exec`` of a string that finishes clears the mark."""
    exec("pass")  # a constant string, run only to clear that mark


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
