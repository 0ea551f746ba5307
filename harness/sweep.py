"""Sweeps: a grid of controllers x robots x settings x scenarios x seeds, as trainings and
suite runs on local worker processes or a Ray cluster.

A sweep file (TOML; every key is checked, as in a suite file)::

    [sweep]
    name = "openloop"                            # default: the file name; the directory is sweeps/<name>
    suite = "standard"                           # a suite name or a .toml path (relative to this file)
    controllers = ["static-inverse", "ik", "id"]
    robots = ["i-support", "am-i-support"]
    scenarios = ["nominal", "payload-25g"]       # default: the suite's
    seeds = [0, 1, 2]                            # or "0-2"; default: the suite's

    [settings.trpo]                              # controller settings (--set); a list sweeps its values
    steps = [500000, 1000000]

    [robot_settings.am-i-support]                # robot settings (--robot-set), the same way
    noise_mm = [0.1, 0.2]

A suite may also be written inline, as top-level ``[suite]`` and ``[[cases]]`` tables in
place of ``[sweep] suite``; the ``sweep.toml`` a sweep directory keeps is written so.

A *variant* is one controller on one robot with one combination of the listed settings;
a *cell* is one variant under one scenario with one seed: one ``harness run`` whose run
directory is ``cells/<cell>/``. A cell's controller trains with the cell's seed, so the
cells of a variant that differ only in scenario share their training: the plan holds
each training once, keyed as the artifact cache keys it (the cache is the unit of
work), runs it first, and starts a cell once its training is in the cache.

The sweep directory::

    sweep.toml       the grid, normalised (``harness sweep DIR`` continues it); its first
                     line is the sha256 of the rest, so a copy cut short is refused
    journal.jsonl    one line per finished or failed training and cell (fsynced)
    results.csv      every case of every finished cell: cell, variant, set.<key>,
                     robot_set.<key>, then the columns of a run's results.csv
    results.json     the same with each case's log (relative to the sweep directory)
    summary.md       mean and 95 % interval across seeds (Student's t) per variant
    cells/<cell>/    a normal run directory per finished cell
    logs/<unit>.log  what each training and cell printed, tracebacks included

A cell is finished when its run directory exists: a worker runs it in
``cells/.<cell>.part`` and renames that when the run is complete, so a sweep killed at
any point (driver or worker) continues with the same command without running a finished
cell again. A failed training or cell is recorded in the journal with its error and
retried only with ``--retry-failed``.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import datetime as _dt
import hashlib
import itertools
import json
import math
import os
import re
import shutil
import signal
import sys
import time
import tomllib
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import tomli_w

from harness import _atomic
from harness.errors import Terminated, UserError
from harness.spec import MAX_SEED
from harness.suite import Suite

MAX_CELLS = 10_000  # a grid that large is a typo, not a plan
MAX_SEEDS = 1_000
MAX_WORKERS = 256
MAX_LOST = 3  # times a unit may lose its worker process before it is recorded as failed
RAY_PROBE_TIMEOUT_S = 10.0  # a TCP connection to a Ray cluster's port
RAY_CONNECT_TIMEOUT_S = 60.0  # joining the cluster once its port answers
RAY_CLIENT_PORT = 10001  # what Ray's client assumes for ray://HOST
SWEEP_FILE = "sweep.toml"
JOURNAL = "journal.jsonl"
CELLS = "cells"
LOGS = "logs"
CELL_COLUMNS = ("cell", "variant")
ENV_PASSED = ("HARNESS_PLUGINS", "HARNESS_DISABLED_PLUGINS", "HARNESS_DISABLE_PLUGIN_AUTOLOAD", "PYTHONPATH")

Value = bool | int | float | str


# --------------------------------------------------------------------------- the grid


@dataclass(frozen=True)
class Variant:
    """One controller on one robot with one combination of settings."""

    controller: str
    robot: str
    controller_config: dict[str, Value] = field(default_factory=dict)
    robot_config: dict[str, Value] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """``trpo[steps=500000]--am-i-support``: what results.csv's ``variant`` column holds."""
        return f"{self.controller}{_config_text(self.controller_config)}--{self.robot}{_config_text(self.robot_config)}"


@dataclass(frozen=True)
class Cell:
    """One variant under one scenario with one seed: one suite run."""

    variant: Variant
    scenario: str
    seed: int

    @property
    def id(self) -> str:
        """The run directory's name under ``cells/``."""
        return _slug(f"{self.variant.label}--{self.scenario}--s{self.seed}")


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: the suite and the axes of the grid."""

    name: str
    suite: Suite
    controllers: tuple[str, ...]
    robots: tuple[str, ...]
    scenarios: tuple[str, ...]
    seeds: tuple[int, ...]
    settings: dict[str, dict[str, list[Value]]] = field(default_factory=dict)
    robot_settings: dict[str, dict[str, list[Value]]] = field(default_factory=dict)

    def variants(self) -> list[Variant]:
        """Every variant, controllers outermost, then robots, then settings in the order given."""
        out = []
        for c in self.controllers:
            for r in self.robots:
                for cc in _combinations(self.settings.get(c, {})):
                    for rc in _combinations(self.robot_settings.get(r, {})):
                        out.append(Variant(c, r, cc, rc))
        return out

    def cells(self) -> list[Cell]:
        """Every cell: variant, then scenario, then seed."""
        return [Cell(v, sc, s) for v in self.variants() for sc in self.scenarios for s in self.seeds]

    def to_dict(self) -> dict[str, Any]:
        """The TOML structure of ``sweep.toml`` (the suite inline)."""
        out: dict[str, Any] = {
            "sweep": {
                "name": self.name,
                "controllers": list(self.controllers),
                "robots": list(self.robots),
                "scenarios": list(self.scenarios),
                "seeds": list(self.seeds),
            }
        }
        if self.settings:
            out["settings"] = {k: dict(v) for k, v in self.settings.items()}
        if self.robot_settings:
            out["robot_settings"] = {k: dict(v) for k, v in self.robot_settings.items()}
        return {**out, **self.suite.to_dict()}

    def same_grid(self, other: SweepSpec) -> bool:
        """Whether two specs describe the same cells (the name aside)."""

        def core(s: SweepSpec) -> str:
            d = s.to_dict()
            d["sweep"].pop("name")
            return json.dumps(d, sort_keys=True, default=str)

        return core(self) == core(other)

    def digest(self) -> str:
        """Eight hex digits that name the grid (the default directory of a flag-made sweep)."""
        d = self.to_dict()
        d["sweep"].pop("name")
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:8]


def _combinations(grid: dict[str, list[Value]]) -> list[dict[str, Value]]:
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]


def _value_text(v: Value) -> str:
    return ("true" if v else "false") if isinstance(v, bool) else str(v)


def _config_text(config: dict[str, Value]) -> str:
    return "[" + ",".join(f"{k}={_value_text(v)}" for k, v in config.items()) + "]" if config else ""


def _slug(text: str) -> str:
    """A file name: unsafe characters become ``_``; a long name keeps a hash of the whole."""
    # ``ik[epochs=60]--i-support`` reads as ``ik@epochs=60--i-support``
    safe = re.sub(r"[^A-Za-z0-9._=,@+-]+", "_", text.replace("[", "@").replace("]", "")).strip("._") or "cell"
    if len(safe) > 120:
        safe = f"{safe[:100]}-{hashlib.sha256(text.encode()).hexdigest()[:8]}"
    return safe


def parse_seeds(items: Sequence[Any], where: str = "seeds") -> tuple[int, ...]:
    """Seeds from ``[0, 1]``, ``"0-4"``, ``"0,2,5"`` or a mix; non-negative, distinct, at most ``MAX_SEEDS``."""
    out: list[int] = []
    for item in items:
        if isinstance(item, int) and not isinstance(item, bool):
            parts: list[str] = [str(item)]
        elif isinstance(item, str):
            parts = [p.strip() for p in item.split(",") if p.strip()]
        else:
            raise UserError(f"{where}: a seed is a non-negative integer or a range such as 0-4, got {item!r}")
        for p in parts:
            m = re.fullmatch(r"(\d+)(?:-(\d+))?", p)
            if not m:
                raise UserError(f"{where}: a seed is a non-negative integer or a range such as 0-4, got {p!r}")
            lo, hi = int(m[1]), int(m[2] if m[2] is not None else m[1])
            if hi < lo:
                raise UserError(f"{where}: the range {p} runs backwards")
            if hi - lo + 1 + len(out) > MAX_SEEDS:
                raise UserError(f"{where}: at most {MAX_SEEDS} seeds per sweep")
            if hi > MAX_SEED:  # the same bound as every other seed (run --seed, rerun, results.csv)
                raise UserError(f"{where}: seed {hi} is above the largest seed, {MAX_SEED}")
            out += range(lo, hi + 1)
    if not out:
        raise UserError(f"{where}: give at least one seed")
    dup = sorted({s for s in out if out.count(s) > 1})
    if dup:
        raise UserError(f"{where}: seed {dup[0]} is listed twice")
    return tuple(out)


def _values(raw: Any, where: str) -> list[Value]:
    """A setting's values: a scalar is one value, an array sweeps its values."""
    vals = raw if isinstance(raw, list) else [raw]
    if not vals:
        raise UserError(f"{where}: an empty list sweeps nothing; give at least one value")
    for v in vals:
        if not isinstance(v, (bool, int, float, str)) or (isinstance(v, float) and not math.isfinite(v)):
            raise UserError(f"{where}: a setting value is a string, number or boolean, got {v!r}")
    if len({json.dumps(v) for v in vals}) != len(vals):
        raise UserError(f"{where}: a value is listed twice")
    return list(vals)


def _settings_table(raw: Any, names: tuple[str, ...], what: str, where: str) -> dict[str, dict[str, list[Value]]]:
    if not isinstance(raw, dict):
        raise UserError(f"{where}: [{what}] must be a table of [{what}.<name>] tables")
    out: dict[str, dict[str, list[Value]]] = {}
    for name, table in raw.items():
        if name not in names:
            raise UserError(f"{where}: [{what}.{name}]: {name} is not in the sweep (it has {', '.join(names)})")
        if not isinstance(table, dict):
            raise UserError(f"{where}: [{what}.{name}] must be a table of settings")
        out[name] = {k: _values(v, f"{where} [{what}.{name}] {k}") for k, v in table.items()}
    return out


def _names(raw: Any, key: str, where: str) -> tuple[str, ...]:
    if isinstance(raw, str):
        raw = [raw]
    if not isinstance(raw, list) or not raw or not all(isinstance(x, str) and x for x in raw):
        raise UserError(f"{where}: '{key}' must be a non-empty array of names")
    if len(set(raw)) != len(raw):
        raise UserError(f"{where}: '{key}' lists a name twice")
    return tuple(raw)


_SWEEP_KEYS = ("name", "suite", "controllers", "robots", "scenarios", "seeds")


def from_dict(data: dict[str, Any], source: str = "<sweep>", base_dir: Path | None = None) -> SweepSpec:
    """Validate a parsed sweep file (``base_dir``: where a relative suite path starts)."""
    from harness.spec import Scenario

    unknown = [k for k in data if k not in ("sweep", "settings", "robot_settings", "suite", "cases")]
    if unknown:
        raise UserError(
            f"{source}: unknown top-level key {unknown[0]!r}; expected [sweep], [settings.*], [robot_settings.*] "
            "and optionally an inline [suite] with [[cases]]"
        )
    head = data.get("sweep")
    if not isinstance(head, dict):
        raise UserError(f"{source}: missing [sweep] table")
    for k in head:
        if k not in _SWEEP_KEYS:
            raise UserError(f"{source} [sweep]: unknown key {k!r}; allowed keys: {', '.join(_SWEEP_KEYS)}")
    where = f"{source} [sweep]"
    suite_obj = _suite_of(data, head, where, source, base_dir)
    sweep_name = head.get("name", "sweep")
    if not isinstance(sweep_name, str) or not sweep_name.strip():
        raise UserError(f"{where}: 'name' must be a non-empty string")
    controllers = _names(head.get("controllers"), "controllers", where)
    robots = _names(head.get("robots"), "robots", where)
    scenarios = _names(head.get("scenarios", list(suite_obj.scenarios)), "scenarios", where)
    for s in scenarios:
        try:
            Scenario.parse(s)
        except UserError as exc:
            raise UserError(f"{where}: {exc}") from None
    raw_seeds = head.get("seeds", list(suite_obj.seeds))
    seeds = parse_seeds(raw_seeds if isinstance(raw_seeds, list) else [raw_seeds], f"{where} seeds")
    settings = _settings_table(data.get("settings", {}), controllers, "settings", source)
    robot_settings = _settings_table(data.get("robot_settings", {}), robots, "robot_settings", source)
    n = len(scenarios) * len(seeds) * _variant_count(controllers, robots, settings, robot_settings)
    if n > MAX_CELLS:  # counted before anything is expanded
        raise UserError(f"{source}: the grid has {n} cells; a sweep holds at most {MAX_CELLS}")
    return SweepSpec(
        name=sweep_name.strip(),
        suite=suite_obj,
        controllers=controllers,
        robots=robots,
        scenarios=scenarios,
        seeds=seeds,
        settings=settings,
        robot_settings=robot_settings,
    )


def _suite_of(data: dict[str, Any], head: dict[str, Any], where: str, source: str, base_dir: Path | None) -> Any:
    """The sweep's suite: ``[sweep] suite`` (a name, or a path from ``base_dir``) or inline."""
    from harness import suite as suites

    inline = "suite" in data or "cases" in data
    if inline and "suite" in head:
        raise UserError(f"{where}: give the suite either as [sweep] suite or as an inline [suite] table, not both")
    if inline:
        return suites.from_dict(
            {"suite": data.get("suite"), "cases": data.get("cases")}, source, suites.known_trajectories()
        )
    name = head.get("suite", "standard")
    if not isinstance(name, str) or not name:
        raise UserError(f"{where}: 'suite' must be a suite name or a path to a .toml file")
    rel = base_dir / name if base_dir is not None else None
    return suites.load(rel if rel is not None and rel.is_file() else name)


def _variant_count(controllers: Any, robots: Any, settings: dict[str, Any], robot_settings: dict[str, Any]) -> int:
    """How many variants the grid has (controllers x robots x their settings' values)."""
    return sum(
        math.prod(len(v) for v in settings.get(c, {}).values())
        * math.prod(len(v) for v in robot_settings.get(r, {}).values())
        for c in controllers
        for r in robots
    )


# The first line of the sweep.toml a sweep directory keeps: a copy cut short (which may
# still parse, as a suite without its lead-in, say) or edited is refused, not continued.
DIGEST_PREFIX = "# harness sweep; sha256 of the lines below: "


def sweep_toml_text(spec: SweepSpec) -> str:
    """What a sweep directory's ``sweep.toml`` holds: the digest line, then the grid."""
    body = tomli_w.dumps(spec.to_dict())
    return f"{DIGEST_PREFIX}{hashlib.sha256(body.encode()).hexdigest()}\n{body}"


def load_file(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file; its name defaults to the file name. A file that
    starts with the digest line of ``sweep_toml_text`` must match it."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"sweep file {p} does not exist")
    raw = p.read_bytes()
    first, _, rest = raw.partition(b"\n")
    if first.startswith(DIGEST_PREFIX.encode()):
        if first[len(DIGEST_PREFIX) :].strip().decode("ascii", "replace") != hashlib.sha256(rest).hexdigest():
            raise UserError(
                f"{p}: the file does not match the sha256 on its first line: it was cut short or edited "
                "after the sweep wrote it; restore it, or delete that line to take the file as it is"
            )
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{p}: malformed TOML: {exc}") from None
    except UnicodeDecodeError:
        raise UserError(f"{p}: not a text file") from None
    head = data.get("sweep")
    if isinstance(head, dict) and "name" not in head:
        head["name"] = p.stem
    return from_dict(data, str(p), p.parent)


def _split_set(item: str, flag: str, names: tuple[str, ...], what: str) -> tuple[str, str, list[Value]]:
    """``trpo.steps=1,2`` -> ("trpo", "steps", [1, 2]); a bare key needs a single ``what``."""
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"{flag} expects [{what.upper()}.]KEY=VALUE[,VALUE...], got {item!r}")
    owner, dot, name = key.partition(".")
    if not dot:
        if len(names) != 1:
            raise UserError(
                f"{flag} {item}: say which {what} it is for ({what.upper()}.{key}=...): the sweep has several"
            )
        owner, name = names[0], key
    if owner not in names:
        raise UserError(f"{flag} {item}: {owner} is not among the sweep's {what}s ({', '.join(names)})")
    try:
        parsed = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = None
    if not isinstance(parsed, list):
        parsed = []
        for part in raw.split(","):
            try:
                parsed.append(tomllib.loads(f"v = {part.strip()}")["v"])
            except tomllib.TOMLDecodeError:
                parsed.append(part.strip())  # a bare word is a string
    return owner, name, _values(parsed, f"{flag} {item}")


def from_flags(
    *,
    controllers: Sequence[str],
    robots: Sequence[str],
    suite: str = "standard",
    scenarios: Sequence[str] | None = None,
    seeds: Sequence[str] | None = None,
    sets: Sequence[str] = (),
    robot_sets: Sequence[str] = (),
    name: str | None = None,
) -> SweepSpec:
    """The sweep the simple flags describe (``--controller a b --robot c --seeds 0-4 --set a.k=1,2``)."""
    controllers, robots = tuple(controllers), tuple(robots)
    data: dict[str, Any] = {
        "sweep": {"name": name or "sweep", "suite": suite, "controllers": list(controllers), "robots": list(robots)}
    }
    if scenarios:
        data["sweep"]["scenarios"] = list(scenarios)
    if seeds:
        data["sweep"]["seeds"] = list(seeds)
    for flag, items, names, what, table in (
        ("--set", sets, controllers, "controller", "settings"),
        ("--robot-set", robot_sets, robots, "robot", "robot_settings"),
    ):
        for item in items:
            owner, key, vals = _split_set(item, flag, names, what)
            data.setdefault(table, {}).setdefault(owner, {})[key] = vals
    spec = from_dict(data, "command line", Path.cwd())
    if name is None:  # named after the grid, so that the same command finds the same directory
        spec = replace(spec, name=f"{spec.suite.name}-{spec.digest()}")
    return spec


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class Unit:
    """One piece of work for a worker: a training (``id`` = its cache key) or a cell."""

    kind: str  # "train" or "cell"
    id: str
    label: str
    request: Any  # harness.runner.RunRequest
    sweep_dir: str
    deps: tuple[str, ...] = ()
    plots: bool = False
    env: tuple[tuple[str, str], ...] = ()

    @property
    def run_dir(self) -> Path:
        """A cell's run directory (finished cells only)."""
        return Path(self.sweep_dir) / CELLS / self.id


@dataclass
class Plan:
    """What a sweep runs: each training once (by cache key), then the cells."""

    spec: SweepSpec
    dir: Path
    cells: list[Cell]
    cell_units: dict[str, Unit]  # cell id -> unit (deps: the training it needs, if any)
    trainings: dict[str, Unit]  # cache key -> unit
    training_of: dict[str, str | None]  # cell id -> cache key

    def cached(self) -> set[str]:
        """Training keys whose artifact is in the cache now."""
        from harness.artifacts import Cache

        cache = Cache()
        return {k for k in self.trainings if cache.get(k) is not None}


def _worker_env() -> tuple[tuple[str, str], ...]:
    """What a worker on another node needs to see the same plugins and the same cache."""
    from harness.artifacts import cache_root

    env = {k: os.environ[k] for k in ENV_PASSED if k in os.environ}
    env["HARNESS_CACHE_DIR"] = str(cache_root().expanduser().resolve())
    return tuple(sorted(env.items()))


def make_plan(spec: SweepSpec, sweep_dir: Path, *, train: bool = True, plots: bool = False) -> Plan:
    """Check every variant (plugins, settings, scenarios) and list the trainings and cells.

    Bad input (an unknown plugin or setting, a scenario a robot does not support) is a
    ``UserError`` here, before anything runs."""
    from harness import runner
    from harness.runner import RunRequest
    from harness.spec import Scenario

    sweep_dir = sweep_dir.resolve()
    env = _worker_env()
    specs: dict[str, Any] = {}
    cells = spec.cells()
    cell_units: dict[str, Unit] = {}
    trainings: dict[str, Unit] = {}
    training_of: dict[str, str | None] = {}
    keys: dict[tuple[str, int], str | None] = {}
    for cell in cells:
        v = cell.variant
        robot_key = v.robot + _config_text(v.robot_config)
        if robot_key not in specs:
            robot, _ = runner.make_robot(v.robot, dict(v.robot_config))
            try:
                specs[robot_key] = robot.spec
            finally:
                robot.close()
        rspec = specs[robot_key]
        if not rspec.supports(Scenario.parse(cell.scenario)):
            raise UserError(
                f"robot {v.robot} does not support scenario {cell.scenario}; it supports: {', '.join(rspec.scenarios)}"
            )
        request = RunRequest(
            suite=spec.suite,
            controller=v.controller,
            robot=v.robot,
            controller_config=dict(v.controller_config),
            robot_config=dict(v.robot_config),
            seeds=(cell.seed,),
            scenarios=(cell.scenario,),
            train=train,
        )
        if (v.label, cell.seed) not in keys:  # the scenario is not part of a training's key
            keys[(v.label, cell.seed)] = runner.training_key(request)
        key = keys[(v.label, cell.seed)]
        training_of[cell.id] = key
        if key is not None and key not in trainings:
            trainings[key] = Unit("train", key, f"train {v.label} seed {cell.seed}", request, str(sweep_dir), env=env)
        cell_units[cell.id] = Unit(
            "cell", cell.id, cell.id, request, str(sweep_dir), (key,) if key else (), plots=plots, env=env
        )
    if len(cell_units) != len(cells):
        raise UserError("two cells of the sweep map to the same directory name; rename a setting value")
    return Plan(spec, sweep_dir, cells, cell_units, trainings, training_of)


# --------------------------------------------------------------------------- a worker's side


def _init_worker(parent: int) -> None:
    """A local worker process: one torch thread, Ctrl-C left to the driver, and gone
    when the driver is (so a killed driver leaves no worker running a cell behind)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the driver died before prctl took effect
        os._exit(1)
    import torch

    torch.set_num_threads(1)


@contextlib.contextmanager
def _file_lock(path: Path, *, blocking: bool = True) -> Iterator[bool]:
    """An exclusive ``flock`` on ``path`` (yields False when ``blocking=False`` and it is held).
    Where the file system has no locks, it yields True and locks nothing."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield True
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a+") as f:
        held: bool | None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
            held = True
        except BlockingIOError:
            held = False
        except OSError:  # e.g. ENOLCK on a network file system without lock support
            held = None
        try:
            yield held is not False
        finally:
            if held:
                fcntl.flock(f, fcntl.LOCK_UN)


def _logger(path: Path) -> tuple[Callable[[str], None], Any]:
    path.parent.mkdir(parents=True, exist_ok=True)
    f = open(path, "a")  # noqa: SIM115 - closed by the caller
    stamp = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    f.write(f"--- {stamp} pid {os.getpid()}\n")
    f.flush()

    def echo(line: str) -> None:
        f.write(line + "\n")
        f.flush()

    return echo, f


def _run_cell(unit: Unit, echo: Callable[[str], None]) -> dict[str, Any]:
    from harness import runner

    final = unit.run_dir
    part = final.with_name(f".{final.name}.part")
    # A second process on the same cell (a worker orphaned by a killed driver on a
    # platform without PDEATHSIG) waits here and then finds the cell finished.
    with _file_lock(Path(unit.sweep_dir) / ".locks" / f"{unit.id}.lock"):
        if (final / "results.csv").is_file():
            return {"note": "already finished"}
        shutil.rmtree(part, ignore_errors=True)  # what an interrupted attempt left
        shutil.rmtree(final, ignore_errors=True)  # never a complete run: it has no results.csv
        _, results = runner.run(unit.request, part, echo=echo, progress=False)
        if unit.plots:
            from harness import plots

            plots.write_run_plots(part, progress=False)
        os.replace(part, final)  # the cell is finished in one rename
    ok = [r.metrics["e_mean_mm"] for r in results if r.ok]
    return {
        "cases": len(results),
        "failed_cases": len(results) - len(ok),
        "e_mean_mm": sum(ok) / len(ok) if ok else None,
    }


def run_unit(unit: Unit, *deps: dict[str, Any]) -> dict[str, Any]:
    """Run one training or cell in a worker; return its outcome (never raises for a
    failure of the work itself: the error goes into the outcome and the unit's log)."""
    for k, v in unit.env:
        if os.environ.get(k) != v:
            os.environ[k] = v
            if k.startswith("HARNESS_"):
                from harness import plugins

                plugins.reset_registry()
    failed = [d for d in deps if d.get("status") != "done"]
    if failed:
        return {"status": "failed", "ran": False, "error": f"not run: its training failed: {failed[0].get('error')}"}
    import torch

    torch.set_num_threads(1)
    log_path = Path(unit.sweep_dir) / LOGS / f"{unit.id}.log"
    echo, handle = _logger(log_path)
    t0, c0 = time.monotonic(), time.process_time()

    def took() -> dict[str, float]:
        return {"seconds": time.monotonic() - t0, "cpu_s": time.process_time() - c0}

    try:
        if unit.kind == "train":
            from harness import runner

            artifact = runner.ensure_trained(unit.request, echo=echo, progress=False)
            out: dict[str, Any] = {"artifact": str(artifact) if artifact else None}
        else:
            out = _run_cell(unit, echo)
        return {"status": "done", "ran": True, **took(), **out}
    except UserError as exc:
        echo(f"error: {exc}")
        return {"status": "failed", "ran": True, **took(), "error": str(exc)}
    except Exception as exc:
        echo(traceback.format_exc())
        error = f"{type(exc).__name__}: {exc} (traceback in {LOGS}/{log_path.name})"
        return {"status": "failed", "ran": True, **took(), "error": error}
    finally:
        handle.close()


# --------------------------------------------------------------------------- executors


def _lost(n: int) -> dict[str, Any]:
    return {"status": "failed", "ran": True, "error": f"its worker process died {n} times while running it"}


class LocalExecutor:
    """Worker processes on this machine (``concurrent.futures``, spawned, one torch thread each).

    A unit is submitted once the units it depends on have finished, at most ``workers``
    at a time. When a worker dies, the pool is broken for every unit in it: the pool is
    rebuilt and those units start again (a unit that loses its worker ``MAX_LOST`` times
    is recorded as failed)."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers

    def describe(self) -> str:
        return f"{self.workers} local worker process{'es' if self.workers != 1 else ''}"

    def start(self, env: dict[str, str]) -> None:
        """Nothing to join: the workers start with ``run``."""

    def stop(self) -> None:
        """Nothing to leave: ``run`` stops its workers."""

    def run(self, units: Sequence[Unit], echo: Callable[[str], None]) -> Iterator[tuple[Unit, dict[str, Any]]]:
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        ctx = mp.get_context("spawn")  # no fork of a driver that may hold torch's threads
        waiting = list(units)
        order = {u.id: i for i, u in enumerate(units)}
        results: dict[str, dict[str, Any]] = {}
        lost: dict[str, int] = {}
        running: dict[Future, Unit] = {}
        pool: ProcessPoolExecutor | None = None
        try:
            while waiting or running:
                if pool is None:
                    pool = ProcessPoolExecutor(
                        self.workers, mp_context=ctx, initializer=_init_worker, initargs=(os.getpid(),)
                    )
                broken = False
                for u in [u for u in waiting if all(d in results for d in u.deps)]:
                    if len(running) >= self.workers:
                        break
                    try:
                        f = pool.submit(run_unit, u, *(results[d] for d in u.deps))
                    except BrokenProcessPool:  # a worker died since the last wait; u never started
                        broken = True
                        break
                    waiting.remove(u)
                    running[f] = u
                if not broken:
                    if not running:  # pragma: no cover - a dependency outside the plan
                        raise RuntimeError(f"units wait on work that is not in the plan: {[u.id for u in waiting]}")
                    done, _ = wait(running, return_when=FIRST_COMPLETED)
                    for f in list(done):
                        u = running.pop(f)
                        r, died = _outcome(f, u, lost, waiting)
                        broken = broken or died
                        if r is not None:
                            results[u.id] = r
                            yield u, r
                if broken:
                    # every unit of a broken pool fails with it: they start again in a new pool
                    for f in wait(running).done:
                        u = running.pop(f)
                        if (r := _outcome(f, u, lost, waiting)[0]) is not None:
                            results[u.id] = r
                            yield u, r
                    waiting.sort(key=lambda u: order[u.id])
                    echo("a worker process died; its units start again in new workers")
                    pool.shutdown(wait=True)
                    pool = None
        finally:
            if pool is not None:
                if running:  # interrupted: stop the work in flight (finished units are on disk)
                    for p in mp.active_children():
                        p.terminate()
                pool.shutdown(wait=True, cancel_futures=True)


def _outcome(f: Any, u: Unit, lost: dict[str, int], waiting: list[Unit]) -> tuple[dict[str, Any] | None, bool]:
    """A finished future's result (None when its worker died and the unit waits again;
    after ``MAX_LOST`` deaths it fails), and whether its worker died."""
    from concurrent.futures.process import BrokenProcessPool

    try:
        return f.result(), False
    except BrokenProcessPool:
        lost[u.id] = lost.get(u.id, 0) + 1
        if lost[u.id] < MAX_LOST:
            waiting.append(u)
            return None, True
        return _lost(lost[u.id]), True


class RayExecutor:
    """Tasks on a Ray cluster: ``--address ADDR`` (``auto`` for the one ``ray start``
    runs here), else a local cluster of ``workers`` CPUs started for the sweep. A cell is
    passed its training's result, so Ray starts it when the training has finished. The
    sweep and cache directories must be on storage every node sees.

    ``start`` joins (or starts) the cluster; the driver calls it before the sweep
    directory is made, so an address that does not answer is refused with nothing written.
    Joining is bounded (``RAY_CONNECT_TIMEOUT_S``), and Ctrl-C and SIGTERM stop it."""

    name = "ray"

    def __init__(self, workers: int, address: str | None = None) -> None:
        import importlib.util

        if importlib.util.find_spec("ray") is None:  # refused before any planning or output
            raise UserError("--executor ray needs Ray: pip install -c constraints.txt 'harness[ray]'")
        if address is not None:
            address = address.strip()
            if not address:
                raise UserError("--address must name a Ray cluster (auto, HOST:PORT or ray://HOST:PORT)")
            if address.startswith("ray://") and importlib.util.find_spec("grpc") is None:
                raise UserError(
                    f"--address {address}: a ray:// address needs Ray's client, which is not installed: "
                    f"pip install -c constraints.txt 'ray[client]=={_ray_version()}'"
                )
            _endpoint(address)  # a malformed port is refused here, before any planning
        self.workers = workers
        self.address = address
        self._started = False

    def describe(self) -> str:
        where = f"the Ray cluster at {self.address}" if self.address else f"a local Ray cluster of {self.workers} CPUs"
        return where

    def start(self, env: dict[str, str]) -> None:
        """Join the cluster at ``address`` (or start a local one); nothing when Ray is up already.

        ``env``: the environment every task gets (``_worker_env``)."""
        if self.address:
            endpoint = _endpoint(self.address)
            if endpoint is not None:
                _probe(self.address, *endpoint)  # seconds, where Ray would retry for minutes
        import ray

        if ray.is_initialized():
            return
        env = {**env}
        env.setdefault("OMP_NUM_THREADS", "1")
        # Ray's info lines would bury the driver's own (its native warnings are its own)
        kwargs: dict[str, Any] = {
            "runtime_env": {"env_vars": env},
            "include_dashboard": False,
            "logging_level": "WARNING",
        }
        with _handlers_kept():
            if self.address:
                _join(ray, self.address, kwargs)
            else:
                # In this thread: Ray ties the processes of the cluster it starts to the
                # thread that starts them (parent-death signal), so not in a helper thread.
                # "local": a new cluster, even where `ray start` runs one on this machine.
                try:
                    ray.init(address="local", num_cpus=self.workers, **kwargs)
                except SystemExit as exc:  # Ray's own SIGTERM handler, while it starts the cluster
                    if exc.code == signal.SIGTERM:
                        raise Terminated() from None
                    raise
                except Exception as exc:
                    raise UserError(f"cannot start a local Ray cluster: {_first_line(exc)}") from None
        self._started = True

    def stop(self) -> None:
        """Leave the cluster (a local one stops) if ``start`` joined it."""
        if self._started:
            import ray

            self._started = False
            ray.shutdown()

    def run(self, units: Sequence[Unit], echo: Callable[[str], None]) -> Iterator[tuple[Unit, dict[str, Any]]]:
        import ray

        self.start(dict(units[0].env) if units else {})
        # Ray retries a task whose worker died (not one that raised): MAX_LOST tries in all.
        task = ray.remote(num_cpus=1, max_retries=MAX_LOST - 1)(run_unit)
        refs: dict[str, Any] = {}
        pending: dict[Any, Unit] = {}
        try:
            for u in units:
                ref = task.remote(u, *(refs[d] for d in u.deps))
                refs[u.id] = ref
                pending[ref] = u
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    u = pending.pop(ref)
                    try:
                        r = ray.get(ref)
                    except Exception as exc:  # the task's worker died MAX_LOST times, or Ray failed
                        r = {"status": "failed", "ran": True, "error": f"{type(exc).__name__}: {str(exc)[:500]}"}
                    yield u, r
        finally:
            for ref in pending:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
            self.stop()


def _ray_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("ray")
    except metadata.PackageNotFoundError:  # pragma: no cover - find_spec found it
        return "2.9"


def _endpoint(address: str) -> tuple[str, int] | None:
    """The host and port an address names (``HOST:PORT``, ``[IPv6]:PORT``, ``ray://HOST[:PORT]``);
    None for a word Ray resolves itself (``auto``, ``local``)."""
    client = address.startswith("ray://")
    rest = address[len("ray://") :] if client else address
    m = re.fullmatch(r"(?:\[(?P<v6>[^\]]*)\]|(?P<host>[^:\[\]]*))(?::(?P<port>.*))?", rest)
    if m is None:
        return None  # a form Ray parses itself
    host, port = (m["v6"] if m["v6"] is not None else m["host"]), m["port"]
    if port is None:
        return (host, RAY_CLIENT_PORT) if client and host else None
    if not (port.isascii() and port.isdigit()) or not 0 < int(port) < 65536:
        raise UserError(f"--address {address}: the port must be an integer in 1..65535, got {port!r}")
    if not host:
        raise UserError(f"--address {address}: give the host before the port (HOST:PORT)")
    return host, int(port)


def _probe(address: str, host: str, port: int) -> None:
    """Refuse an address where nothing accepts a connection (Ray would retry for many minutes)."""
    import socket

    try:
        with socket.create_connection((host, port), timeout=RAY_PROBE_TIMEOUT_S):
            pass
    except OSError as exc:
        why = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise UserError(
            f"--address {address}: nothing answers at {host}:{port} ({why}); "
            "start the cluster there (ray start --head) or give the address it printed"
        ) from None


def _join(ray: Any, address: str, kwargs: dict[str, Any]) -> None:
    """``ray.init(address=...)`` in a helper thread, waited for at most
    ``RAY_CONNECT_TIMEOUT_S``: a cluster port that accepts but does not answer holds
    ``ray.init`` in native code for minutes, where no signal handler runs; here the wait
    is a lock, which Ctrl-C and SIGTERM interrupt."""
    import logging
    import threading

    outcome: dict[str, BaseException] = {}

    def connect() -> None:
        try:
            ray.init(address=address, **kwargs)
        except BaseException as exc:  # handed to the driver's thread
            outcome["error"] = exc

    worker_log = logging.getLogger("ray._private.worker")
    quiet = _NoSigtermWarning()
    worker_log.addFilter(quiet)
    try:
        thread = threading.Thread(target=connect, name="harness-ray-connect", daemon=True)
        thread.start()
        thread.join(RAY_CONNECT_TIMEOUT_S)
    finally:
        worker_log.removeFilter(quiet)
    if thread.is_alive():
        raise UserError(
            f"--address {address}: the Ray cluster did not answer within {RAY_CONNECT_TIMEOUT_S:g} s; "
            "is it a Ray cluster of this Ray version, and is it up?"
        )
    if "error" in outcome:
        exc = outcome["error"]
        if isinstance(exc, KeyboardInterrupt):  # pragma: no cover - signals go to the main thread
            raise exc
        raise UserError(f"--address {address}: cannot join the Ray cluster: {_first_line(exc)}")


def _first_line(exc: BaseException) -> str:
    """``Type: the first line of the message``: Ray's errors run to many lines."""
    return f"{type(exc).__name__}: {(str(exc).strip().splitlines() or [''])[0][:300]}"


class _NoSigtermWarning:
    """Drops Ray's warning that it set no SIGTERM handler from a helper thread: the driver has one."""

    def filter(self, record: Any) -> bool:
        return "SIGTERM handler is not set" not in record.getMessage()


@contextlib.contextmanager
def _handlers_kept() -> Iterator[None]:
    """Put back the driver's SIGTERM and SIGINT handlers after Ray starts: ``ray.init``
    installs its own (a Python one that exits, and a native one that prints a crash dump)."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        if _main_thread():
            for s, handler in saved.items():
                if handler is not None:
                    signal.signal(s, handler)


def _main_thread() -> bool:
    """Whether this is the main thread (the only one that may set signal handlers)."""
    import threading

    return threading.current_thread() is threading.main_thread()


# --------------------------------------------------------------------------- the driver


class Journal:
    """``journal.jsonl``: one fsynced line per finished or failed unit (the driver writes it).

    Read back, every record is checked (a line that is not a record, or a field of the
    wrong type, is a ``UserError`` naming the line and the field); only a last line
    without its newline, what a driver killed while appending leaves, is passed over."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._mended = False

    def read(self) -> dict[str, dict[str, Any]]:
        """The last record of every unit."""
        out: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return out
        if not self.path.is_file():
            raise UserError(f"{self.path} is not a file; move it away and the same command continues")
        *lines, tail = self.path.read_bytes().split(b"\n")
        for n, raw in enumerate(lines, 1):
            if raw.strip():
                rec = _journal_record(raw, f"{self.path} line {n}")
                out[rec["unit"]] = rec
        if tail.strip():
            with contextlib.suppress(UserError):  # torn by a kill: that unit simply runs again
                rec = _journal_record(tail, "")
                out[rec["unit"]] = rec
        return out

    def append(self, record: dict[str, Any]) -> None:
        """Add one record, on disk before this returns."""
        if not self._mended:
            self._mend()
        with open(self.path, "a") as f:
            f.write(json.dumps(record, default=str) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def _mend(self) -> None:
        """End the file with a newline before the first append: a torn last line is cut off
        (a whole record that only lacks its newline gets one), so that it does not run into
        the next record."""
        self._mended = True
        if not self.path.is_file():
            return
        with open(self.path, "r+b") as f:
            data = f.read()
            if not data or data.endswith(b"\n"):
                return
            tail = data[data.rfind(b"\n") + 1 :]
            try:
                _journal_record(tail, "")
            except UserError:
                f.truncate(len(data) - len(tail))
            else:
                f.write(b"\n")
            f.flush()
            os.fsync(f.fileno())


_JOURNAL_CHOICES = {"kind": ("train", "cell"), "status": ("done", "failed")}


def _journal_record(raw: bytes, where: str) -> dict[str, Any]:
    """One line of ``journal.jsonl``, its fields checked (those the driver reads)."""
    again = "; fix or delete that line and the same command continues (failed units then run again)"
    try:
        rec = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise UserError(f"{where}: not a JSON record{again}") from None
    if not isinstance(rec, dict):
        raise UserError(f"{where}: a record must be a JSON object, got {type(rec).__name__}{again}")
    unit = rec.get("unit")
    if not isinstance(unit, str) or not unit:
        raise UserError(f"{where}: field 'unit' must be a non-empty string, got {_short(unit)}{again}")
    for key, choices in _JOURNAL_CHOICES.items():
        if rec.get(key) not in choices:
            want = " or ".join(f'"{c}"' for c in choices)
            raise UserError(f"{where}: field '{key}' must be {want}, got {_short(rec.get(key))}{again}")
    if not isinstance(rec.get("ran", True), bool):
        raise UserError(f"{where}: field 'ran' must be true or false, got {_short(rec['ran'])}{again}")
    if not isinstance(rec.get("error", ""), (str, type(None))):
        raise UserError(f"{where}: field 'error' must be a string, got {_short(rec['error'])}{again}")
    return rec


def _short(value: Any) -> str:
    """A value as a message quotes it: its JSON, cut to 40 characters."""
    text = json.dumps(value, default=str)
    return text if len(text) <= 40 else text[:37] + "..."


def _setting_columns(spec: SweepSpec) -> list[str]:
    keys = [k for c in spec.controllers for k in spec.settings.get(c, {})]
    rkeys = [k for r in spec.robots for k in spec.robot_settings.get(r, {})]
    return [f"set.{k}" for k in dict.fromkeys(keys)] + [f"robot_set.{k}" for k in dict.fromkeys(rkeys)]


def _cell_rows(plan: Plan, cell: Cell) -> tuple[list[str], list[dict[str, str]], list[dict[str, Any]]]:
    """A finished cell's rows: its CSV header, the CSV rows as text, its results.json rows.

    Both files are checked first (types, ranges, and that they hold the cell's cases: one
    per case of the suite, with the cell's scenario and seed); a damaged cell is a
    ``UserError`` that names the file and the field."""
    from harness.results import load_results

    run_dir = plan.dir / CELLS / cell.id
    try:
        checked = load_results(run_dir)
        _check_cell_cases(run_dir / "results.csv", checked, cell, [c.name for c in plan.spec.suite.cases])
        js = _cell_json(run_dir / "results.json", checked)
    except UserError as exc:
        raise UserError(f"{exc}; delete {run_dir} and the same command runs that cell again") from None
    with open(run_dir / "results.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = list(reader.fieldnames or [])
    return header, rows, js


def _check_cell_cases(path: Path, rows: list[dict[str, Any]], cell: Cell, names: list[str]) -> None:
    """A cell's run holds each case of the suite once, under the cell's scenario and seed."""
    for n, row in enumerate(rows, 2):  # line 1 is the header
        for key, want in (("scenario", cell.scenario), ("seed", cell.seed)):
            if row[key] != want:
                raise UserError(f"{path} line {n}: field '{key}' must be {want!r} (the cell's), got {row[key]!r}")
    got = [row["trajectory"] for row in rows]
    if sorted(got) != sorted(names):
        raise UserError(
            f"{path}: field 'trajectory' must name each case of the suite once ({', '.join(names)}), "
            f"got {', '.join(got) or 'no rows'}"
        )


def _cell_json(path: Path, csv_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A cell's ``results.json``: a list of case objects, the fields the sweep reads checked,
    the same cases as its ``results.csv``."""

    try:
        data = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise UserError(f"{path} is missing (every finished run has one)") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:  # RecursionError: nested too deep
        raise UserError(f"{path}: not a JSON file ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(data, list):
        raise UserError(f"{path}: must be a JSON array of case objects, got {type(data).__name__}")
    for n, row in enumerate(data, 1):
        where = f"{path} case {n}"
        if not isinstance(row, dict):
            raise UserError(f"{where}: must be a JSON object, got {type(row).__name__}")
        for key in ("trajectory", "scenario", "status"):
            if not isinstance(row.get(key), str):
                raise UserError(f"{where}: field '{key}' must be a string, got {_short(row.get(key))}")
        seed = row.get("seed")
        if not isinstance(seed, int) or isinstance(seed, bool) or not 0 <= seed <= MAX_SEED:
            raise UserError(f"{where}: field 'seed' must be an integer in 0..{MAX_SEED}, got {_short(seed)}")
        e = row.get("e_mean_mm")
        if e is not None and not _millimetres(e):
            raise UserError(f"{where}: field 'e_mean_mm' must be a number >= 0 (mm) or null, got {_short(e)}")
        for key in ("error", "log"):
            if not isinstance(row.get(key), (str, type(None))):
                raise UserError(f"{where}: field '{key}' must be a string, got {_short(row.get(key))}")
    keys = sorted((r["trajectory"], r["scenario"], r["seed"]) for r in data)
    if keys != sorted((r["trajectory"], r["scenario"], r["seed"]) for r in csv_rows):
        raise UserError(f"{path}: its cases (trajectory, scenario, seed) are not those of the results.csv beside it")
    return data


def _millimetres(value: Any) -> bool:
    """Whether ``value`` is an error in mm: a finite number >= 0 (an integer too large for a float is not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return 0 <= float(value) < math.inf
    except OverflowError:
        return False


class Gatherer:
    """The sweep's ``results.csv``, ``results.json`` and ``summary.md``, rewritten
    atomically from the finished cells' run directories."""

    def __init__(self, plan: Plan, reference: Any = None) -> None:
        self.plan = plan
        self.reference = reference  # harness.results.Reference (--reference), else found in the rows
        self._rows: dict[str, tuple[list[str], list[dict[str, str]], list[dict[str, Any]]]] = {}

    def add(self, cell_id: str) -> None:
        cell = next(c for c in self.plan.cells if c.id == cell_id)
        self._rows[cell_id] = _cell_rows(self.plan, cell)

    def finished(self) -> list[Cell]:
        return [c for c in self.plan.cells if c.id in self._rows]

    def write(self, notes: dict[str, str]) -> None:
        """Rewrite the three files; ``notes`` says why an unfinished cell is missing."""
        from harness.results import COLUMNS

        set_cols = _setting_columns(self.plan.spec)
        header: list[str] = list(CELL_COLUMNS) + set_cols
        run_cols: list[str] = list(COLUMNS)
        for h, _, _ in self._rows.values():
            run_cols += [c for c in h if c not in run_cols]
        header += run_cols
        text_rows, json_rows = [], []
        for cell in self.finished():
            _, rows, js = self._rows[cell.id]
            v = cell.variant
            extra: dict[str, Any] = {"cell": cell.id, "variant": v.label}
            for col in set_cols:
                kind, _, key = col.partition(".")
                config = v.controller_config if kind == "set" else v.robot_config
                extra[col] = _value_text(config[key]) if key in config else ""
            for row in rows:
                text_rows.append({**extra, **row})
            for row in js:
                log = row.get("log")
                json_rows.append({**extra, **row, "log": f"{CELLS}/{cell.id}/{log}" if log else ""})
        d = self.plan.dir
        _atomic.write_text(d / "results.csv", _csv_text(header, text_rows))
        _atomic.write_text(d / "results.json", json.dumps(json_rows, indent=2) + "\n")
        _atomic.write_text(d / "summary.md", summary_markdown(self.plan, json_rows, notes, self.reference))


def _csv_text(header: list[str], rows: list[dict[str, Any]]) -> str:
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=header, extrasaction="ignore", lineterminator="\r\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def _fmt_interval(values: Sequence[float]) -> tuple[str, str]:
    if not values:
        return "-", "-"
    from harness.stats import mean_interval95

    mean, half = mean_interval95(values)
    return f"{mean:.2f}", "n/a (one seed)" if half is None else f"[{mean - half:.2f}, {mean + half:.2f}]"


def _md(text: Any) -> str:
    return str(text).replace("|", "\\|")


def summary_markdown(plan: Plan, rows: list[dict[str, Any]], notes: dict[str, str], reference: Any = None) -> str:
    """``summary.md``: per variant and scenario the suite's mean error across seeds, then
    per case, each with a 95 % interval; the cells that are not finished, and why.

    Where a reference exists (``reference``, from ``--reference DIR``; else the results of
    the sweep's controllers tagged ``reference``), both tables gain a column ``× ref``: the
    geometric mean of the per-case, per-seed ratios of the error to the reference's for the
    same robot, suite, case, scenario and seed (``—`` where there is none)."""
    from harness.results import NO_RATIO, RATIO_HEADER, format_ratio, geometric_ratio, tagged_reference

    spec = plan.spec
    ref = reference if reference is not None else tagged_reference(rows)

    def ratio_cell(mine: list[dict[str, Any]]) -> str:
        return f" {format_ratio(geometric_ratio(ref.ratio(r) for r in mine))} |" if ref is not None else ""

    ratio_head, ratio_rule = (f" {RATIO_HEADER} |", "---:|") if ref is not None else ("", "")
    ok = [r for r in rows if r.get("status") == "ok" and isinstance(r.get("e_mean_mm"), (int, float))]
    variants = list(dict.fromkeys(c.variant.label for c in plan.cells))
    trajectories = [c.name for c in spec.suite.cases]
    n_done = len({r["cell"] for r in rows})
    out = [
        f"# Sweep {spec.name}: suite {spec.suite.name}",
        "",
        f"{n_done} of {len(plan.cells)} cells finished ({len(variants)} variants x {len(spec.scenarios)} scenarios "
        f"x {len(spec.seeds)} seeds). Error: the Euclidean tracking error of each case, mean over its scored steps "
        "(Eq. 6.15), in mm. Across seeds: the mean of those values and its 95 % confidence interval, Student's t "
        "with n - 1 degrees of freedom, mean ± t(0.975, n-1) · s / √n (s the sample standard deviation, n the "
        "seeds that count).",
        *(
            [
                "",
                f"{RATIO_HEADER}: the geometric mean of each case's error over the reference's "
                f"({_md('; '.join(ref.labels()))}) for the same robot, suite, case, scenario and seed, over the "
                f"cases and seeds where both succeeded; {NO_RATIO} where there is none.",
            ]
            if ref is not None
            else []
        ),
        "",
        "## Per variant and scenario",
        "",
        "Per seed, the mean error over the suite's cases (a seed counts when all of its cases succeeded).",
        "",
        "| variant | scenario | seeds | mean [mm] | 95 % interval [mm] |" + ratio_head,
        "|---|---|---:|---:|---|" + ratio_rule,
    ]
    for v in variants:
        for sc in spec.scenarios:
            per_seed = []
            for s in spec.seeds:
                mine = [r for r in ok if r["variant"] == v and r["scenario"] == sc and r["seed"] == s]
                if mine and len(mine) == len(trajectories):
                    per_seed.append(sum(r["e_mean_mm"] for r in mine) / len(mine))
            mean, ci = _fmt_interval(per_seed)
            mine = [r for r in ok if r["variant"] == v and r["scenario"] == sc]
            out.append(f"| {_md(v)} | {_md(sc)} | {len(per_seed)} | {mean} | {ci} |" + ratio_cell(mine))
    out += [
        "",
        "## Per case",
        "",
        "| variant | scenario | trajectory | seeds | mean [mm] | 95 % interval [mm] | failed |" + ratio_head,
        "|---|---|---|---:|---:|---|---:|" + ratio_rule,
    ]
    for v in variants:
        for sc in spec.scenarios:
            for t in trajectories:
                mine = [r for r in rows if r["variant"] == v and r["scenario"] == sc and r["trajectory"] == t]
                vals = [r["e_mean_mm"] for r in mine if r in ok]
                mean, ci = _fmt_interval(vals)
                out.append(
                    f"| {_md(v)} | {_md(sc)} | {_md(t)} | {len(vals)} | {mean} | {ci} | {len(mine) - len(vals)} |"
                    + ratio_cell(mine)
                )
    failures = [r for r in rows if r.get("status") != "ok"]
    if failures:
        out += ["", "## Failed cases", ""]
        out += [f"- {_md(r['cell'])}: {_md(r['trajectory'])}: {_md(r.get('error', ''))}" for r in failures]
    if notes:
        out += ["", "## Cells not finished", ""]
        out += [f"- {_md(cid)}: {_md(why)}" for cid, why in notes.items()]
    return "\n".join(out) + "\n"


@dataclass
class Outcome:
    """What ``run`` did: exit code, counts and where it all is."""

    code: int
    finished: int
    total: int
    failed: dict[str, str]
    interrupted: bool = False


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def run(
    plan: Plan,
    executor: LocalExecutor | RayExecutor,
    *,
    retry_failed: bool = False,
    echo: Callable[[str], None] = print,
    reference: Any = None,
) -> Outcome:
    """Run what is left of a planned sweep and gather it; return the outcome.

    Writes ``sweep.toml`` on the first run. Finished cells (their run directory exists)
    and trainings (their artifact is in the cache) are skipped; failed ones too, unless
    ``retry_failed``. ``KeyboardInterrupt`` stops the workers; what finished is gathered
    and the outcome says ``interrupted``. A second driver on the same directory is refused.
    ``reference`` (a ``harness.results.Reference``, ``--reference DIR``) gives ``summary.md``
    its ``× ref`` columns; without one, the sweep's own tagged reference controllers do."""
    d = plan.dir
    d.mkdir(parents=True, exist_ok=True)
    with _file_lock(d / ".lock", blocking=False) as mine:
        if not mine:
            raise UserError(f"another harness sweep is running in {d}; wait for it or stop it first")
        if not (d / SWEEP_FILE).is_file():
            _atomic.write_text(d / SWEEP_FILE, sweep_toml_text(plan.spec))
        elif not load_file(d / SWEEP_FILE).same_grid(plan.spec):
            raise UserError(f"{d} holds another sweep (see its {SWEEP_FILE}); choose another directory")
        return _run_locked(plan, executor, retry_failed, echo, reference)


def _run_locked(
    plan: Plan,
    executor: LocalExecutor | RayExecutor,
    retry_failed: bool,
    echo: Callable[[str], None],
    reference: Any = None,
) -> Outcome:
    import scipy.stats  # noqa: F401  # now: a Ctrl-C in the middle of this import would break the summary

    d = plan.dir
    for sub in (CELLS, LOGS):  # here, where a file in their place is refused before any work
        (d / sub).mkdir(parents=True, exist_ok=True)
    journal = Journal(d / JOURNAL)
    state = journal.read()
    gather = Gatherer(plan, reference)
    for c in plan.cells:
        if (d / CELLS / c.id / "results.csv").is_file():
            gather.add(c.id)
    done_cells = {c.id for c in gather.finished()}
    cached = plan.cached()

    trainings, cells, notes = _schedule(plan, state, retry_failed, done_cells, cached)
    skipped = {k: v for k, v in notes.items() if k in plan.cell_units}
    echo(
        f"sweep {plan.spec.name}: {len(plan.cells)} cells ({len(done_cells)} finished), "
        f"{len(plan.trainings)} trainings ({len(cached)} in the cache); "
        f"running {len(trainings)} trainings and {len(cells)} cells on {executor.describe()}"
    )
    if skipped:
        echo(f"{len(skipped)} cell(s) failed in an earlier run and are not retried (--retry-failed retries them)")
    echo(f"sweep directory: {d}")

    gather.write(_pending_notes(plan, done_cells, notes))
    units = trainings + cells
    total, n = len(units), 0
    t_start = time.monotonic()
    failed: dict[str, str] = dict(skipped)
    interrupted = 0
    results = executor.run(units, echo) if units else _nothing()
    try:
        for unit, result in results:
            n += 1
            journal.append({"unit": unit.id, "kind": unit.kind, "utc": _now(), **result})
            if result["status"] == "done" and unit.kind == "cell":
                gather.add(unit.id)
                done_cells.add(unit.id)
            elif result["status"] != "done":
                failed[unit.id] = result.get("error", "")
            echo(f"[{n}/{total}] {unit.label}: {_said(unit, result, time.monotonic() - t_start)}")
            if unit.kind == "cell":
                gather.write(_pending_notes(plan, done_cells, {**notes, **failed}))
    except KeyboardInterrupt as exc:
        interrupted = 143 if isinstance(exc, Terminated) else 130  # SIGTERM or Ctrl-C
    finally:
        results.close()  # stops the workers now, not when the generator is collected
    return _wrap_up(plan, gather, done_cells, {**notes, **failed}, failed, interrupted)


def _wrap_up(
    plan: Plan,
    gather: Gatherer,
    done_cells: set[str],
    pending: dict[str, str],
    failed: dict[str, str],
    interrupted: int,
) -> Outcome:
    """Gather what finished (a cell may finish while the driver is being interrupted),
    write the sweep's results and summary, and say how it went."""
    for c in plan.cells:
        if c.id not in done_cells and (plan.dir / CELLS / c.id / "results.csv").is_file():
            gather.add(c.id)
            done_cells.add(c.id)
    gather.write(_pending_notes(plan, done_cells, pending))
    finished = len(gather.finished())
    cell_failures = {k: v for k, v in failed.items() if k in plan.cell_units}
    bad_cases = any(r.get("status") != "ok" for _, rows, _ in gather._rows.values() for r in rows)
    if interrupted:
        code = interrupted  # the exit code of the signal that stopped the driver
    elif cell_failures or bad_cases or finished < len(plan.cells):
        code = 1
    else:
        code = 0
    return Outcome(code, finished, len(plan.cells), cell_failures, bool(interrupted))


def _schedule(
    plan: Plan, state: dict[str, Any], retry_failed: bool, done_cells: set[str], cached: Any
) -> tuple[list[Unit], list[Unit], dict[str, str]]:
    """What runs now: the trainings not cached, the cells not finished, and why each other
    unit does not run (``notes``: it or its training failed earlier and is not retried)."""

    def failed_before(uid: str) -> bool:
        return not retry_failed and state.get(uid, {}).get("status") == "failed"

    notes: dict[str, str] = {}  # unit id -> why it does not run now
    trainings = []
    for key, unit in plan.trainings.items():
        if key in cached:
            continue
        if failed_before(key):
            notes[key] = f"training failed earlier: {state[key].get('error')}"
            continue
        trainings.append(unit)
    scheduled = {u.id for u in trainings}
    cells = []
    for c in plan.cells:
        if c.id in done_cells:
            continue
        key = plan.training_of[c.id]
        if key is not None and key in notes:
            notes[c.id] = notes[key]
            continue
        # A cell that never ran (its training had failed) runs once its training is there.
        if failed_before(c.id) and state[c.id].get("ran", True):
            notes[c.id] = f"failed earlier: {state[c.id].get('error')}"
            continue
        unit = plan.cell_units[c.id]
        cells.append(replace(unit, deps=tuple(k for k in unit.deps if k in scheduled)))
    return trainings, cells, notes


def _said(unit: Unit, result: dict[str, Any], elapsed_s: float) -> str:
    """The progress line's words for a finished unit."""
    if result["status"] != "done":
        return f"FAILED: {result.get('error')}"
    if unit.kind == "cell" and result.get("note"):
        return str(result["note"])
    took = f"{result.get('seconds', 0.0):.1f} s; {_fmt_s(elapsed_s)} elapsed"
    if unit.kind != "cell":
        return f"trained ({took})"
    em, bad = result.get("e_mean_mm"), result.get("failed_cases", 0)
    what = f"{result.get('cases', 0) - bad} ok" + (f", {bad} FAILED" if bad else "")
    what += f", mean {em:.2f} mm" if isinstance(em, (int, float)) else ""
    return f"{what} ({took})"


def _nothing() -> Iterator[tuple[Unit, dict[str, Any]]]:
    yield from ()


def _pending_notes(plan: Plan, done: set[str], notes: dict[str, str]) -> dict[str, str]:
    out = {}
    for c in plan.cells:
        if c.id in done:
            continue
        key = plan.training_of[c.id]
        why = notes.get(c.id) or (f"its training failed: {notes[key]}" if key in notes else "not run yet")
        out[c.id] = why
    return out


def _fmt_s(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def summary_table(path: Path) -> str:
    """The first table of ``summary.md`` (what the terminal shows at the end)."""
    lines = path.read_text().splitlines()
    try:
        start = lines.index("## Per variant and scenario")
    except ValueError:
        return ""
    table = []
    for line in lines[start + 1 :]:
        if line.startswith("## "):
            break
        if line.startswith("|"):
            table.append(line)
    return "\n".join(table)


# --------------------------------------------------------------------------- CLI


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
        state = "cached" if key in cached else journal.get(key, {}).get("status", "to run")
        print(f"  training {key}: {u.label} [{state}]")
    for c in plan.cells:
        done = (plan.dir / CELLS / c.id / "results.csv").is_file()
        state = "finished" if done else journal.get(c.id, {}).get("status", "to run")
        needs = plan.training_of[c.id]
        print(f"  cell {c.id}" + (f" (after {needs})" if needs else "") + f" [{state}]")


def _cmd_sweep(args: argparse.Namespace) -> int:
    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        raise UserError(f"--workers must be between 1 and {MAX_WORKERS}, got {args.workers}")
    if args.address and args.executor != "ray":
        raise UserError("--address is for --executor ray")
    spec, out = spec_and_dir(args)
    reference = None
    if args.reference is not None:
        from harness.results import load_reference

        reference = load_reference(args.reference)  # before any work: a bad path is one line, exit 2
    workers = args.workers or default_workers()
    executor: LocalExecutor | RayExecutor
    if args.executor == "ray":
        executor = RayExecutor(workers, args.address)
    else:
        executor = LocalExecutor(workers)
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
    finally:
        executor.stop()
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
    sw.add_argument("--executor", choices=("local", "ray"), default="local", help="where the work runs (default local)")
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
