"""What the command line's modules share (``harness.cli``, ``harness.compare``,
``harness.calibration_cli``, ``harness.hardware_cli``, a plugin's own command): argument
types, each turning a word into a value or refusing it in one line (argparse then exits
2), the ``--set`` parser, the question asked before training on a real arm, and the end
of a run."""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from harness.errors import UserError
from harness.spec import MAX_SEED


def nonempty_path(text: str) -> Path:
    """A path that is not empty: ``Path("")`` would be the current directory."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return Path(text)


def parse_sets(items: list[str] | None, flag: str) -> dict[str, Any]:
    """``key=value`` words (``--set``, ``--robot-set``, ``--param``) -> a dict; each value read
    as TOML (``3``, ``0.5``, ``true``, ``[1, 2]``), a bare word as a string."""
    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise UserError(f"{flag} expects key=value, got {item!r}")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except (tomllib.TOMLDecodeError, ValueError):  # ValueError: an integer of over 4300 digits
            value = raw  # a bare word is a string (the setting's own check refuses it)
        out[key.strip()] = value
    return out


def check_plugins(
    controller: str | None = None,
    controller_config: dict[str, Any] | None = None,
    robot: str | None = None,
    robot_config: dict[str, Any] | None = None,
    *,
    machine: bool = True,
) -> None:
    """Refuse, before torch or a robot loads, what a command would refuse later: an unknown
    controller or robot, a setting its plugin does not have or a value it refuses
    (``plugins.check_config``), and, with ``machine`` (the robot runs on this machine), what
    a robot's settings check of it (``preflight()``, optional and without arguments: a
    serial port that does not exist, another arm's frame file). A typo then costs a second,
    not the time it takes to load them."""
    from harness import plugins
    from harness.errors import PluginError

    if controller:
        plugins.check_config(plugins.get_controller(controller), controller_config or {})
    if robot:
        record = plugins.get_robot(robot)
        # A robot's settings are whole without training defaults: built here (a lab file they
        # name is read), their checks across settings run too, and the machine checks they declare.
        settings = plugins.check_config(record, robot_config or {}, whole=machine)
        check = getattr(settings, "preflight", None)
        if callable(check) and _no_required(check):
            try:
                check()
            except UserError:
                raise
            except Exception as exc:
                raise PluginError(
                    f"robot {record.name!r} (plugin {record.plugin or '?'}): its settings' preflight() raised "
                    f"{type(exc).__name__}: {exc}"
                ) from None


def _no_required(fn: Callable[..., Any]) -> bool:
    """Whether ``fn`` can be called without arguments (a ``preflight()`` of another meaning,
    one that takes some, is not the harness's to call)."""
    import inspect

    try:
        inspect.signature(fn).bind()
    except TypeError:
        return False
    except ValueError:  # no signature to read (a builtin): not a method written for this
        return False
    return True


def seed(text: str) -> int:
    """A seed: an integer in 0..MAX_SEED (what every generator the harness seeds accepts)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer in 0..{MAX_SEED}, got {text!r}") from None
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"seed must be an integer in 0..{MAX_SEED}, got {value}")
    return value


def number(low: float, high: float, *, low_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high] (or (low, high])."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        inside = (low < value if low_open else low <= value) and value <= high
        if not (math.isfinite(value) and inside):
            where = f"{'(' if low_open else '['}{low:g}, {high:g}]"
            raise argparse.ArgumentTypeError(f"expected a number in {where}, got {text!r}")
        return value

    return parse


def count(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: an integer in [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer in {low}..{high}, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"expected an integer in {low}..{high}, got {value}")
        return value

    return parse


def confirm(yes: bool) -> Callable[[str], bool]:
    """The question asked before training on a real arm: type its name (or ``--yes``)."""

    def ask(robot: str) -> bool:
        if yes:
            return True
        if not sys.stdin.isatty():
            return False
        print(f"harness: training moves the real arm {robot} for a long time.", file=sys.stderr)
        return input(f"harness: type {robot} to go on: ").strip() == robot

    return ask


def finish(run_dir: Path, results: list[Any], plots: bool = True, quiet: bool = False) -> int:
    """The end of a run on the command line: its figures, its table, the run directory and
    one line per failed case on stderr; the exit code (1 when a case failed)."""
    from harness.results import text_table

    if plots:
        from harness import plots as figures

        figures.write_run_plots(run_dir, progress=False if quiet else None)
    print(text_table(results))
    print(f"\nrun directory: {run_dir}")
    failed = [r for r in results if not r.ok]
    for r in failed:
        print(f"FAILED {r.trajectory} / {r.scenario} / seed {r.seed}: {r.error}", file=sys.stderr)
    return 1 if failed else 0
