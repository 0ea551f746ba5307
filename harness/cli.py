"""The ``harness`` command line: argument parsing, printing and exit codes, no logic.

Exit codes: 0 every case ok; 1 some case failed (results still written); 2 bad input
(one line on stderr, no traceback); 130 interrupted (what finished is on disk).
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

from harness import __version__
from harness.errors import UserError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2, like every other bad input
        self.exit(2, f"harness: error: {message} (see '{self.prog} --help')\n")


def _parse_sets(items: list[str] | None, flag: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"{flag} expects key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw  # a bare word is a string
        out[key.strip()] = value
    return out


def _seed(text: str) -> int:
    """A seed: a non-negative integer (numpy's generators take no negative seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed must be a non-negative integer, got {value}")
    return value


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", required=True, help="controller name (see 'harness plugins')")
    p.add_argument("--robot", required=True, help="robot name (see 'harness plugins')")
    p.add_argument("--seed", type=_seed, action="append", dest="seeds", help="seed (repeatable; default: the suite's)")
    p.add_argument("--scenario", action="append", dest="scenarios", help="scenario, e.g. payload-25g (repeatable)")
    p.add_argument("--out", type=Path, help="run directory (default runs/<suite>/<controller>--<robot>/<time>)")
    p.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="controller setting (repeatable)")
    p.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    p.add_argument("--no-train", action="store_true", help="fail instead of training when no artifact is cached")
    p.add_argument("--train", action="store_true", help="allow training on a hardware robot")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--no-plots", action="store_true", help="do not write PNG figures into the run directory")


# Modules that add their own subcommands: each has ``register(subparsers) -> {name: handler}``.
COMMAND_MODULES = ("harness.report", "harness.sweep")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (also used to render ``--help``)."""
    p = _Parser(prog="harness", description="Benchmark soft-robot controllers on simulated and real arms.")
    p.add_argument("--version", action="version", version=f"harness {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    run = sub.add_parser("run", help="run a suite or a single trajectory")
    run_sub = run.add_subparsers(dest="what", metavar="WHAT", parser_class=_Parser)
    rs = run_sub.add_parser("suite", help="run a benchmark suite (default: standard)")
    rs.add_argument("suite", nargs="?", default="standard", help="suite name or path to a .toml file")
    _add_run_args(rs)
    rt = run_sub.add_parser("trajectory", help="run one trajectory (an id such as circle-v1, or a CSV file)")
    rt.add_argument("trajectory", help="trajectory id or path to an N x 3 CSV file in metres")
    rt.add_argument("--param", action="append", dest="params", metavar="KEY=VALUE", help="trajectory parameter")
    rt.add_argument("--lead-in", type=float, default=3.0, help="unscored seconds to reach the start (default 3)")
    _add_run_args(rt)

    rr = sub.add_parser("rerun", help="run again what a run directory's config.toml describes")
    rr.add_argument("config", type=Path, help="config.toml of an earlier run (or its run directory)")
    rr.add_argument("--out", type=Path, help="new run directory")
    rr.add_argument("--quiet", action="store_true", help="no progress lines")
    rr.add_argument("--no-plots", action="store_true", help="do not write PNG figures")

    pl = sub.add_parser("plugins", help="list installed plugins (and their settings)")
    pl.add_argument("--json", action="store_true", help="machine-readable output, settings included")
    pl_sub = pl.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    ps = pl_sub.add_parser("show", help="one plugin: description, capabilities, settings with type, default and help")
    ps.add_argument("name")
    ps.add_argument("--json", action="store_true", help="machine-readable output")
    sub.add_parser("suites", help="list available suites")

    ca = sub.add_parser("cache", help="inspect or clear the artifact cache")
    ca_sub = ca.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    cl = ca_sub.add_parser("list", help="list cached artifacts")
    cl.add_argument("--json", action="store_true")
    ca_sub.add_parser("clear", help="delete every cached artifact")

    ro = sub.add_parser("robots", help="robot tools")
    ro_sub = ro.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    rd = ro_sub.add_parser("describe", help="measure and print a robot's calibration")
    rd.add_argument("name")
    rd.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE")
    rd.add_argument("--json", action="store_true")

    tr = sub.add_parser("train", help="train a controller's pipeline for a robot (cached; resumable)")
    tr.add_argument("--controller", required=True)
    tr.add_argument("--robot", required=True)
    tr.add_argument("--seed", type=_seed, default=0)
    tr.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="controller setting")
    tr.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE", help="robot setting")
    tr.add_argument("--train", action="store_true", help="allow training on a hardware robot")
    tr.add_argument("--quiet", action="store_true")

    co = sub.add_parser("collect", help="record a babbling dataset (Alg. 1 static, Alg. 2 dynamic) to MCAP")
    co.add_argument("algorithm", choices=("static", "dynamic"))
    co.add_argument("--robot", required=True)
    co.add_argument("--samples", type=int, required=True, help="number of samples (rounded up to a multiple of chains)")
    co.add_argument("--out", type=Path, required=True, help="dataset file (.mcap)")
    co.add_argument("--seed", type=_seed, default=0)
    co.add_argument("--resume", action="store_true", help="continue an interrupted collection in --out")
    co.add_argument("--chains", type=int, help="independent chains on a batched robot (default 20 static, 10 dynamic)")
    co.add_argument("--delta", type=float, default=0.1, help="step size as a fraction of the range (Alg. 1/2: 0.1)")
    co.add_argument("--settle", type=float, default=2.0, help="static: seconds to settle before each reading")
    co.add_argument("--robot-set", action="append", dest="robot_sets", metavar="KEY=VALUE")
    co.add_argument("--quiet", action="store_true")

    fi = sub.add_parser("fit", help="fit a learned model on a dataset")
    fi.add_argument("model", help="model kind (see 'harness plugins'): ik-ann, id-ann, id-lstm, fm-ann, fm-lstm")
    fi.add_argument("--data", type=Path, required=True, help="dataset file (.mcap)")
    fi.add_argument("--out", type=Path, required=True, help="artifact folder")
    fi.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE", help="e.g. horizon=3, epochs=300")
    fi.add_argument("--quiet", action="store_true")

    mo = sub.add_parser("models", help="model tools")
    mo_sub = mo.add_subparsers(dest="action", metavar="ACTION", parser_class=_Parser)
    sw = mo_sub.add_parser("sweep", help="fit models over horizons and print Tables 6.2/6.3 (FM) or 5.1 (ID)")
    sw.add_argument("models", nargs="+")
    sw.add_argument("--horizons", type=int, nargs="+", default=[1, 2, 3, 4])
    src = sw.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help="dataset file")
    src.add_argument("--robot", help="collect a fresh dynamic dataset on this robot (forward models)")
    sw.add_argument("--samples", type=int, default=10000, help="with --robot: dynamic samples to collect")
    sw.add_argument("--seed", type=_seed, default=0)
    sw.add_argument("--out", type=Path, help="CSV file for the table (default: sweep-<robot or data>.csv)")
    sw.add_argument("--set", action="append", dest="sets", metavar="KEY=VALUE")
    sw.add_argument("--quiet", action="store_true")

    import importlib

    p.set_defaults(_extra_handlers={})
    extra: dict = {}
    for modname in COMMAND_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            continue
        extra.update(mod.register(sub))
    p.set_defaults(_extra_handlers=extra)
    return p


def _cmd_plugins(args: argparse.Namespace) -> int:
    from harness import plugins

    if args.action == "show":
        return _show_plugins([plugins.describe(r) for r in plugins.find(args.name)], args.json)
    rows = plugins.listing()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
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
    for r in rows:
        print(f"{r['kind']} {r['name']} {r['version']} [{r['distribution']}]: {r['description']}")
        if r["capabilities"]:
            print(f"  capabilities: {', '.join(r['capabilities'])}")
        if r["settings"] is None:
            print("  settings: not declared (the factory's keyword arguments)")
            continue
        print("  settings:" if r["settings"] else "  settings: none")
        for s in r["settings"]:
            allowed = ", ".join(s.get("choices", [])) or s.get("range", "")
            detail = f"{s['type']}, default {s['default']!r}" + (f"; {allowed}" if allowed else "")
            print(f"    {s['name']} ({detail}): {s['help']}")
    return 0


def _cmd_suites(args: argparse.Namespace) -> int:
    from harness import suite

    for name, path in sorted(suite.suite_files().items()):
        s = suite.load_file(path)
        cases = ", ".join(c.name for c in s.cases)
        print(f"{name}: {s.description} [{cases}] ({path})")
    return 0


def _finish(run_dir: Path, results: list[Any], plots: bool = True, quiet: bool = False) -> int:
    from harness.results import text_table

    if plots:
        _write_plots(run_dir, quiet)
    print(text_table(results))
    print(f"\nrun directory: {run_dir}")
    failed = [r for r in results if not r.ok]
    for r in failed:
        print(f"FAILED {r.trajectory} / {r.scenario} / seed {r.seed}: {r.error}", file=sys.stderr)
    return 1 if failed else 0


def _request_from_args(args: argparse.Namespace, suite_obj: Any) -> Any:
    from harness.runner import RunRequest

    return RunRequest(
        suite=suite_obj,
        controller=args.controller,
        robot=args.robot,
        controller_config=_parse_sets(args.sets, "--set"),
        robot_config=_parse_sets(args.robot_sets, "--robot-set"),
        seeds=tuple(args.seeds) if args.seeds else None,
        scenarios=tuple(args.scenarios) if args.scenarios else None,
        train=not args.no_train,
        train_on_hardware=args.train,
    )


def _cmd_run(args: argparse.Namespace) -> int:
    from harness import runner, suite
    from harness.spec import Scenario

    for s in args.scenarios or []:
        Scenario.parse(s)
    if args.what == "suite":
        suite_obj = suite.load(args.suite)
    else:
        params = _parse_sets(args.params, "--param")
        traj = args.trajectory
        if traj.endswith(".csv") or Path(traj).is_file():
            params["path"] = str(Path(traj).resolve())
            traj = "csv-v1"
        data = {
            "suite": {"name": "trajectory", "lead_in_s": args.lead_in},
            "cases": [
                {"name": Path(args.trajectory).stem if traj == "csv-v1" else traj, "trajectory": traj, "params": params}
            ],
        }
        suite_obj = suite.from_dict(data, "command line", suite._known_trajectories())
    request = _request_from_args(args, suite_obj)
    run_dir, results = runner.run(request, args.out, progress=not args.quiet)
    return _finish(run_dir, results, plots=not args.no_plots, quiet=args.quiet)


def _write_plots(run_dir: Path, quiet: bool) -> None:
    """Figures for a finished run (``harness.plots``); a run without them is still complete."""
    import importlib

    try:
        plots = importlib.import_module("harness.plots")
    except ModuleNotFoundError as exc:
        if exc.name != "harness.plots":
            raise
        return
    plots.write_run_plots(run_dir, progress=False if quiet else None)


def _cmd_rerun(args: argparse.Namespace) -> int:
    from harness import runner, suite
    from harness.runner import RunRequest

    path = args.config / "config.toml" if args.config.is_dir() else args.config
    if not path.is_file():
        raise UserError(f"{path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: malformed TOML: {exc}") from None
    run = data.pop("run", None)
    if not isinstance(run, dict) or "controller" not in run or "robot" not in run:
        raise UserError(f"{path} is not a harness run config (no [run] table with controller and robot)")
    suite_obj = suite.from_dict(data, str(path), suite._known_trajectories())
    request = RunRequest(
        suite=suite_obj,
        controller=run["controller"],
        robot=run["robot"],
        controller_config=run.get("controller_config", {}),
        robot_config=run.get("robot_config", {}),
        seeds=tuple(run.get("seeds", ())) or None,
        scenarios=tuple(run.get("scenarios", ())) or None,
        train=bool(run.get("train", True)),
        train_on_hardware=bool(run.get("train_on_hardware", False)),
    )
    run_dir, results = runner.run(request, args.out, progress=not args.quiet)
    return _finish(run_dir, results, plots=not args.no_plots, quiet=args.quiet)


def _cmd_cache(args: argparse.Namespace) -> int:
    from harness.artifacts import Cache

    cache = Cache()
    if args.action == "clear":
        n = cache.clear()
        print(f"removed {n} cached artifact(s) from {cache.root}")
        return 0
    entries = cache.entries()
    if getattr(args, "json", False):
        print(json.dumps(entries, indent=2, default=str))
        return 0
    print(f"cache: {cache.root}")
    if not entries:
        print("  (empty)")
    for e in entries:
        robot = (e.get("robot_spec") or {}).get("name", "?")
        print(
            f"  {e.get('key', '?')}  {e.get('name', '?')} for {robot}, seed {e.get('seed', '?')}, "
            f"{e['size_bytes'] / 1e6:.1f} MB"
        )
    return 0


def _cmd_robots(args: argparse.Namespace) -> int:
    from harness.runner import make_robot

    robot, _ = make_robot(args.name, _parse_sets(args.robot_sets, "--robot-set"))
    try:
        describe = getattr(robot, "describe", None)
        info: dict[str, Any] = {"spec": robot.spec.to_dict()}
        if callable(describe):
            info["calibration"] = describe()
    finally:
        robot.close()
    if args.json:
        print(json.dumps(info, indent=2, default=str))
        return 0
    for k, v in info["spec"].items():
        if k != "extra":
            print(f"{k}: {v}")
    for k, v in info.get("calibration", {}).items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from harness import training
    from harness.artifacts import read_meta
    from harness.runner import check_compatible, make_controller, make_robot, training_factory

    config = _parse_sets(args.sets, "--set")
    robot, factory = make_robot(args.robot, _parse_sets(args.robot_sets, "--robot-set"))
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
        progress=not args.quiet,
    )
    assert path is not None
    meta = read_meta(path)
    print(f"{args.controller} for {args.robot} (seed {args.seed}): {path}")
    for k, v in meta.items():
        if k.endswith("_test") and isinstance(v, dict):
            print(f"  {k}: " + ", ".join(f"{m} {x:.3f}" for m, x in v.items() if m != "n"))
    curve = path / "learning_curve.csv"
    if curve.is_file():
        import importlib

        try:
            plots = importlib.import_module("harness.plots")
            png = plots.plot_learning_curve(curve, path / "learning-curve.png")
            print(f"  learning curve: {curve} ({png})")
        except ModuleNotFoundError as exc:
            if exc.name != "harness.plots":
                raise
            print(f"  learning curve: {curve}")
    return 0


def _cmd_collect(args: argparse.Namespace) -> int:
    from harness import datasets
    from harness.runner import make_robot

    robot, _ = make_robot(args.robot, _parse_sets(args.robot_sets, "--robot-set"))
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

    model = modeling.fit(args.model, args.data, args.out, _parse_sets(args.sets, "--set"), progress=not args.quiet)
    test = ", ".join(f"{k} {v:.3f}" for k, v in model.meta["test"].items() if k != "n")
    print(f"{args.model} saved to {args.out}; held-out test split: {test}")
    return 0


def _cmd_models(args: argparse.Namespace) -> int:
    import tempfile

    from harness import datasets, modeling
    from harness.runner import make_robot

    inverse = [m for m in args.models if not m.startswith("fm-")]
    if inverse and len(inverse) != len(args.models):
        raise UserError("sweep forward models (fm-*) and inverse models separately: their errors have different units")
    if args.data is None and inverse:
        raise UserError(
            f"{', '.join(inverse)} need a dataset of IK-played trajectories: run 'harness train --controller id "
            f"--robot {args.robot}' and pass --data <its artifact>/trajectories.mcap (see 'harness cache list')"
        )
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            robot, _ = make_robot(args.robot, {})
            with robot:
                data = datasets.collect(
                    robot, "dynamic", args.samples, Path(tmp) / "dynamic.mcap", seed=args.seed, progress=not args.quiet
                )
        rows = modeling.sweep(
            args.models, data, args.horizons, _parse_sets(args.sets, "--set"), progress=not args.quiet
        )
    print(modeling.sweep_table(rows))
    out = args.out or Path(f"sweep-{args.robot or Path(args.data).stem}.csv")
    modeling.write_csv(rows, out)
    print(f"table written to {out}")
    return 0


def _one_thread() -> None:
    """Small networks and batch-1 robots: one thread is fastest, more only fight (and
    listing commands never get here, so they stay free of torch)."""
    import torch

    torch.set_num_threads(1)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``harness`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {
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
        **args._extra_handlers,
    }
    if (
        args.command is None
        or (args.command == "run" and args.what is None)
        or (args.command in ("cache", "robots", "models") and args.action is None)
    ):
        parser.parse_args([*(argv if argv is not None else sys.argv[1:]), "--help"])
        return 2
    if args.command not in ("plugins", "suites", "cache", "report", "compare"):
        _one_thread()
    try:
        return handlers[args.command](args)
    except UserError as exc:
        print(f"harness: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        done = {
            "run": "every finished case is in the run directory",
            "rerun": "every finished case is in the run directory",
            "collect": "the samples so far are in the dataset; --resume continues it",
            "train": "finished steps are kept in the cache; the same command resumes",
        }.get(args.command, "nothing was lost that had been written")
        print(f"harness: interrupted; {done}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
