"""``harness sweep``: its flags, the sweep a command line asks for and its directory, the
executor it names, the dry run, and what the command prints and exits with."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from harness import argtypes
from harness.errors import PluginError, Terminated, UserError
from harness.plugins import EXECUTOR_ADDRESS, one_line
from harness.sweep.driver import run
from harness.sweep.executors import Executor, LocalExecutor, RayExecutor
from harness.sweep.gather import summary_table
from harness.sweep.grid import SWEEP_FILE, SweepSpec, _slug, from_flags, load_file
from harness.sweep.journal import JOURNAL, Journal
from harness.sweep.plan import CELLS, Plan, Unit, UnitOutcome, _worker_env, make_plan

MAX_WORKERS = 256
ADDRESS = EXECUTOR_ADDRESS  # the capability of an executor record whose factory takes --address


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _load_dir(path: Path) -> SweepSpec:
    return load_file(path / SWEEP_FILE)


def spec_and_dir(args: argparse.Namespace) -> tuple[SweepSpec, Path]:
    """The sweep a command line asks for and its directory (``sweep.toml`` checked, not written)."""
    grid_flags = [
        f
        for f, v in (
            ("--controller", args.controllers),
            ("--robot", args.robots),
            ("--scenario", args.scenarios),
            ("--seeds", args.seeds),
            ("--set", args.sets),
            ("--robot-set", args.robot_sets),
            ("--suite", args.suite),
        )
        if v
    ]
    src: Path | None = args.source
    if src is not None:
        if grid_flags:
            raise UserError(
                f"{', '.join(grid_flags)}: the grid comes from {src}; give a sweep file or directory, or the flags"
            )
        if src.is_dir():
            if not (src / SWEEP_FILE).is_file():
                raise UserError(f"{src} is not a sweep directory (no {SWEEP_FILE})")
            if args.out is not None and args.out.resolve() != src.resolve():
                raise UserError("a sweep directory continues in place; leave out --out")
            return _load_dir(src), src
        spec = load_file(src)
    else:
        if not args.controllers or not args.robots:
            raise UserError("give a sweep file (SWEEP.toml), a sweep directory, or --controller and --robot")
        spec = from_flags(
            controllers=args.controllers,
            robots=args.robots,
            suite=args.suite or "standard",
            scenarios=args.scenarios,
            seeds=args.seeds,
            sets=args.sets or (),
            robot_sets=args.robot_sets or (),
        )
    out: Path = args.out if args.out is not None else Path("sweeps") / _slug(spec.name)
    if str(out).strip() == "":
        raise UserError("--out must name a directory")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file, not a directory")
    if (out / SWEEP_FILE).is_file():
        saved = _load_dir(out)
        if not saved.same_grid(spec):
            raise UserError(
                f"{out} holds another sweep (see its {SWEEP_FILE}); continue it with 'harness sweep {out}' "
                "or choose another --out"
            )
        spec = saved
    elif out.is_dir() and any(out.iterdir()):
        raise UserError(f"{out} is not empty and holds no sweep; choose another --out (nothing was touched)")
    return spec, out


def _dry_run(plan: Plan) -> None:
    cached = plan.cached()
    journal = Journal(plan.dir / JOURNAL).read()
    print(f"sweep {plan.spec.name} in {plan.dir}: {len(plan.trainings)} trainings, {len(plan.cells)} cells")
    for key, u in plan.trainings.items():
        state = "cached" if key in cached else _journal_state(journal, key)
        print(f"  training {key}: {u.label} [{state}]")
    for c in plan.cells:
        done = (plan.dir / CELLS / c.id / "results.csv").is_file()
        state = "finished" if done else _journal_state(journal, c.id)
        needs = plan.training_of[c.id]
        print(f"  cell {c.id}" + (f" (after {needs})" if needs else "") + f" [{state}]")


def _journal_state(journal: dict[str, UnitOutcome], uid: str) -> str:
    return journal[uid].status.value if uid in journal else "to run"


def executor_record(name: str) -> Any:
    """The executor record called ``name`` (``harness_sweep_executors``); an unknown name is a
    one-line ``PluginError`` that lists the known ones."""
    from harness import plugins

    return plugins.registry().get("executor", name)


def make_executor(record: Any, workers: int, address: str | None = None) -> Executor:
    """Build an executor from its record: ``factory(workers=N)``, and ``address=`` too where
    the record has the capability ``"address"`` (``harness.plugins.build_executor``: a factory
    that cannot be imported, cannot take those keywords, or raises is a one-line
    ``PluginError``, a ``UserError`` of its own passes). One that returns no ``Executor`` is a
    one-line ``PluginError`` too; a plugin's is guarded, so that an exception of its own
    methods is one as well (``_Guarded``)."""
    from harness import plugins

    where = f"executor {record.name!r} (plugin {record.plugin or '?'})"
    executor = plugins.build_executor(record, workers, address)
    if not isinstance(executor, Executor):
        raise PluginError(
            f"{where}: its factory returned "
            f"{type(executor).__name__}, which lacks describe(), start(env), stop() or run(units, echo) "
            "(see harness.sweep.Executor)"
        )
    if isinstance(executor, (LocalExecutor, RayExecutor)):
        return executor  # the harness's own: nothing to guard
    return _Guarded(executor, where)


class _Guarded:
    """A plugin's executor, its exceptions turned into one-line ``PluginError``s naming it
    (a ``UserError`` it raises, Ctrl-C and SIGTERM pass as they are), and what its ``run``
    yields checked: pairs of one of the units it was given and a ``UnitOutcome``."""

    def __init__(self, executor: Executor, where: str) -> None:
        self._executor = executor
        self._where = where

    def _call(self, what: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except UserError:
            raise
        except Exception as exc:
            raise PluginError(f"{self._where}: {what} raised {one_line(exc)}") from None

    def describe(self) -> str:
        text = self._call("describe()", self._executor.describe)
        return text if isinstance(text, str) else str(text)

    def start(self, env: dict[str, str]) -> None:
        self._call("start(env)", self._executor.start, env)

    def stop(self) -> None:
        self._call("stop()", self._executor.stop)

    def run(self, units: Any, echo: Callable[[str], None]) -> Iterator[tuple[Any, Any]]:
        from collections.abc import Mapping

        given = {u.id for u in units}
        results = self._call("run(units, echo)", self._executor.run, units, echo)
        try:
            it = iter(results)
        except TypeError:
            raise PluginError(
                f"{self._where}: run(units, echo) returned {type(results).__name__}, not an iterator"
            ) from None
        try:
            while True:
                try:
                    item = next(it)
                except StopIteration:
                    return
                except UserError:
                    raise
                except Exception as exc:
                    raise PluginError(f"{self._where}: run(units, echo) raised {one_line(exc)}") from None
                ok = isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], Unit) and item[0].id in given
                if not ok or not isinstance(item[1], UnitOutcome | Mapping):
                    raise PluginError(
                        f"{self._where}: run(units, echo) yielded {type(item).__name__}; it yields (unit, outcome), "
                        "each unit one it was given and its outcome a harness.sweep.UnitOutcome"
                    )
                yield item
        finally:
            close = getattr(it, "close", None)
            if close is not None:  # the driver closes this generator on Ctrl-C: the plugin's stops its work
                with contextlib.suppress(Exception):  # what stopped the sweep is what the command says
                    close()


def _cmd_sweep(args: argparse.Namespace) -> int:
    record = executor_record(args.executor)
    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        raise UserError(f"--workers must be between 1 and {MAX_WORKERS}, got {args.workers}")
    if args.address is not None and ADDRESS not in record.capabilities:
        from harness import plugins

        takers = [r.name for r in plugins.registry().records("executor").values() if ADDRESS in r.capabilities]
        if not takers:
            raise UserError(f"--address: executor {record.name!r} joins no cluster, and no executor takes an address")
        raise UserError(f"--address is for --executor {' or '.join(takers)}")
    from harness import metrics

    metrics.load()  # a metric that cannot load, or two that write one column: refused before any work
    spec, out = spec_and_dir(args)
    for v in spec.variants():  # names and settings, before the plan builds the robots (and torch loads)
        # the machine's own checks (a port) only where the cells run here: local workers, or
        # a Ray cluster started here
        local = record.name == "local" or (record.name == "ray" and args.address is None)
        argtypes.check_plugins(v.controller, dict(v.controller_config), v.robot, dict(v.robot_config), machine=local)
    reference = None
    if args.reference is not None:
        from harness.results import load_reference

        reference = load_reference(args.reference)  # before any work: a bad path is one line, exit 2
    executor = make_executor(record, args.workers or default_workers(), args.address)
    plan = make_plan(spec, out, train=not args.no_train, plots=args.plots)
    if args.dry_run:
        _dry_run(plan)
        return 0
    echo = (lambda _line: None) if args.quiet else (lambda line: print(line, flush=True))
    previous = signal.getsignal(signal.SIGTERM)

    def _term(signum: int, frame: Any) -> None:
        raise Terminated()

    signal.signal(signal.SIGTERM, _term)  # a scheduler's SIGTERM stops the sweep as Ctrl-C does
    try:
        # before the sweep directory is made: a cluster that does not answer leaves nothing behind
        executor.start(dict(_worker_env()))
        outcome = run(plan, executor, retry_failed=args.retry_failed, echo=echo, reference=reference)
    except BaseException:
        with contextlib.suppress(Exception):  # what went wrong first is what the command says
            executor.stop()
        raise
    else:
        executor.stop()
    finally:
        signal.signal(signal.SIGTERM, previous)
    table = summary_table(out / "summary.md")
    if table and not outcome.interrupted:
        print(table)
    print(f"\nsweep directory: {out} ({outcome.finished} of {outcome.total} cells finished)")
    for cid, why in outcome.failed.items():
        print(f"FAILED {cid}: {why}", file=sys.stderr)
    if outcome.interrupted:
        word = "terminated" if outcome.code == 143 else "interrupted"
        print(
            f"harness: {word}; the {outcome.finished} finished cells are in {out}; the same command continues",
            file=sys.stderr,
        )
    return outcome.code


def register(sub: Any) -> dict[str, Callable[[argparse.Namespace], int]]:
    """Add ``sweep`` to the ``harness`` subcommands; return its handler."""
    sw = sub.add_parser(
        "sweep",
        help="run a grid of controllers x robots x settings x scenarios x seeds (local processes or Ray)",
        description="Run a sweep from a file, continue one from its directory, or describe one with the flags.",
    )
    sw.add_argument("source", nargs="?", type=Path, metavar="SWEEP", help="a sweep file (.toml) or a sweep directory")
    sw.add_argument("--controller", nargs="+", dest="controllers", metavar="NAME", help="controllers of the grid")
    sw.add_argument("--robot", nargs="+", dest="robots", metavar="NAME", help="robots of the grid")
    sw.add_argument("--suite", help="suite name or .toml path (default standard)")
    sw.add_argument("--scenario", nargs="+", dest="scenarios", metavar="S", help="scenarios (default: the suite's)")
    sw.add_argument("--seeds", nargs="+", metavar="SEEDS", help="seeds: 0 1 2, 0-4 or 0,3 (default: the suite's)")
    sw.add_argument(
        "--set",
        action="append",
        dest="sets",
        metavar="[CONTROLLER.]KEY=V[,V...]",
        help="controller setting; several values sweep them (repeatable)",
    )
    sw.add_argument(
        "--robot-set", action="append", dest="robot_sets", metavar="[ROBOT.]KEY=V[,V...]", help="robot setting"
    )
    sw.add_argument("--out", type=Path, help="sweep directory (default sweeps/<name>)")
    sw.add_argument(
        "--executor",
        default="local",
        metavar="NAME",
        help="where the work runs: local, ray or an executor a plugin adds (see 'harness plugins'; default local)",
    )
    sw.add_argument(
        "--workers", type=int, help="local worker processes, or CPUs of a local Ray cluster (default: cores)"
    )
    sw.add_argument("--address", help="with --executor ray: the cluster to join (e.g. auto, or ray://host:10001)")
    sw.add_argument("--retry-failed", action="store_true", help="run again the trainings and cells that failed")
    sw.add_argument(
        "--no-train", action="store_true", help="fail a cell instead of training when no artifact is cached"
    )
    sw.add_argument("--plots", action="store_true", help="write each cell's figures (harness report draws them anyway)")
    sw.add_argument(
        "--reference",
        type=Path,
        metavar="DIR",
        help="a run or sweep directory whose results (any controller's) are the reference: summary.md then shows "
        "each error also as a ratio to it (× ref), matched by robot, suite, case, scenario and seed; give it "
        "again when the sweep is continued (default: the sweep's own controllers tagged 'reference', if any)",
    )
    sw.add_argument("--dry-run", action="store_true", help="list the trainings and cells and their state; run nothing")
    sw.add_argument("--quiet", action="store_true", help="no progress lines")
    return {"sweep": _cmd_sweep}
