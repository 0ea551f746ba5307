"""The grid of a sweep: its variants and cells, read from a sweep file or from the flags
of ``harness sweep``, every key checked (``from_dict``, ``load_file``, ``from_flags``), and
the ``sweep.toml`` a sweep directory keeps (``sweep_toml_text``)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import tomli_w

from harness.errors import UserError
from harness.settings import SettingError, setting
from harness.spec import MAX_SEED
from harness.suite import Suite
from harness.tables import Table, required

MAX_CELLS = 10_000  # a grid that large is a typo, not a plan
MAX_SEEDS = 1_000

SWEEP_FILE = "sweep.toml"

Value = bool | int | float | str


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


def _names(names: tuple[str, ...], key: str) -> None:
    if not names or not all(names):
        raise SettingError(f"key {key!r} must be a non-empty array of names")
    if len(set(names)) != len(names):
        raise SettingError(f"key {key!r} lists a name twice")


@dataclass(frozen=True)
class SweepTable(Table):
    """The ``[sweep]`` table of a sweep file (a single name is read as a list of one)."""

    controllers: tuple[str, ...] = required("the controllers swept")
    robots: tuple[str, ...] = required("the robots swept")
    name: str = setting("sweep", "the sweep's name (a sweep file's own name when it has none)")
    suite: str | None = setting(None, "a suite's name or a .toml path (default standard; or an inline [suite])")
    scenarios: tuple[str, ...] | None = setting(None, "the scenarios (default: the suite's)")
    seeds: object = setting(None, "seeds: integers or ranges such as 0-4, or a string of them (default: the suite's)")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.name.strip():
            raise SettingError("key 'name' must be a non-empty string")
        _names(self.controllers, "controllers")
        _names(self.robots, "robots")
        if self.scenarios is not None:
            _names(self.scenarios, "scenarios")

    @classmethod
    def read_head(cls, head: dict[str, Any], where: str) -> SweepTable:
        """The checked ``[sweep]`` table; a bare string where names are listed is a list of one."""
        if head.get("suite") == "":  # an optional key given empty would read as left out: refused
            raise SettingError(f"{where}: key 'suite' must be a suite name or a path to a .toml file")
        head = {k: [v] if k in ("controllers", "robots", "scenarios") and isinstance(v, str) else v
                for k, v in head.items()}  # fmt: skip
        return cls.read(head, where)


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
    where = f"{source} [sweep]"
    table = SweepTable.read_head(head, where)
    suite_obj = _suite_of(data, table, where, source, base_dir)
    controllers, robots = table.controllers, table.robots
    scenarios = table.scenarios if table.scenarios is not None else suite_obj.scenarios
    for s in scenarios:
        try:
            Scenario.parse(s)
        except UserError as exc:
            raise UserError(f"{where}: {exc}") from None
    raw_seeds = table.seeds if table.seeds is not None else list(suite_obj.seeds)
    seeds = parse_seeds(raw_seeds if isinstance(raw_seeds, list) else [raw_seeds], f"{where} seeds")
    settings = _settings_table(data.get("settings", {}), controllers, "settings", source)
    robot_settings = _settings_table(data.get("robot_settings", {}), robots, "robot_settings", source)
    n = len(scenarios) * len(seeds) * _variant_count(controllers, robots, settings, robot_settings)
    if n > MAX_CELLS:  # counted before anything is expanded
        raise UserError(f"{source}: the grid has {n} cells; a sweep holds at most {MAX_CELLS}")
    return SweepSpec(
        name=table.name.strip(),
        suite=suite_obj,
        controllers=controllers,
        robots=robots,
        scenarios=scenarios,
        seeds=seeds,
        settings=settings,
        robot_settings=robot_settings,
    )


def _suite_of(data: dict[str, Any], head: SweepTable, where: str, source: str, base_dir: Path | None) -> Any:
    """The sweep's suite: ``[sweep] suite`` (a name, or a path from ``base_dir``) or inline."""
    from harness import suite as suites

    inline = "suite" in data or "cases" in data
    if inline and head.suite is not None:
        raise UserError(f"{where}: give the suite either as [sweep] suite or as an inline [suite] table, not both")
    if inline:
        return suites.from_dict(
            {"suite": data.get("suite"), "cases": data.get("cases")}, source, suites.known_trajectories()
        )
    name = head.suite if head.suite is not None else "standard"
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
