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

The package, one module per job: ``grid`` (the sweep file and flags), ``plan`` (units,
their typed outcome, the plan), ``worker`` (one unit in a worker), ``executors`` (the
``Executor`` protocol, local processes, Ray), ``journal``, ``gather`` (results and
summary), ``driver`` (``run``) and ``cli`` (``harness sweep``). Everything is importable
from ``harness.sweep`` itself. More executors come from plugins, through the
``harness_sweep_executors`` hook (docs/plugins.md, "Adding a sweep executor").
"""

from harness._atomic import file_lock as _file_lock  # noqa: F401  # the name this module had before it was a package
from harness.sweep.cli import (
    ADDRESS,
    MAX_WORKERS,
    default_workers,
    executor_record,
    make_executor,
    register,
    spec_and_dir,
)
from harness.sweep.driver import Outcome, run
from harness.sweep.executors import (
    MAX_LOST,
    RAY_CLIENT_PORT,
    RAY_CONNECT_TIMEOUT_S,
    RAY_PROBE_TIMEOUT_S,
    Executor,
    LocalExecutor,
    RayExecutor,
)
from harness.sweep.gather import CELL_COLUMNS, Gatherer, summary_markdown, summary_table
from harness.sweep.grid import (
    DIGEST_PREFIX,
    MAX_CELLS,
    MAX_SEEDS,
    SWEEP_FILE,
    Cell,
    SweepSpec,
    Value,
    Variant,
    from_dict,
    from_flags,
    load_file,
    parse_seeds,
    sweep_toml_text,
)
from harness.sweep.journal import JOURNAL, Journal
from harness.sweep.plan import CELLS, ENV_PASSED, LOGS, Plan, Status, Unit, UnitOutcome, make_plan
from harness.sweep.worker import run_unit

__all__ = [
    "ADDRESS",
    "CELLS",
    "CELL_COLUMNS",
    "DIGEST_PREFIX",
    "ENV_PASSED",
    "JOURNAL",
    "LOGS",
    "MAX_CELLS",
    "MAX_LOST",
    "MAX_SEEDS",
    "MAX_WORKERS",
    "RAY_CLIENT_PORT",
    "RAY_CONNECT_TIMEOUT_S",
    "RAY_PROBE_TIMEOUT_S",
    "SWEEP_FILE",
    "Cell",
    "Executor",
    "Gatherer",
    "Journal",
    "LocalExecutor",
    "Outcome",
    "Plan",
    "RayExecutor",
    "Status",
    "SweepSpec",
    "Unit",
    "UnitOutcome",
    "Value",
    "Variant",
    "default_workers",
    "executor_record",
    "from_dict",
    "from_flags",
    "load_file",
    "make_executor",
    "make_plan",
    "parse_seeds",
    "register",
    "run",
    "run_unit",
    "spec_and_dir",
    "summary_markdown",
    "summary_table",
    "sweep_toml_text",
]
