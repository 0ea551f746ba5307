"""A worker's side: run one training or cell (``run_unit``), its output in ``logs/``,
and return its ``UnitOutcome``; a cell is written as ``cells/.<cell>.part`` and renamed
when it is complete."""

from __future__ import annotations

import datetime as _dt
import os
import shutil
import signal
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from harness._atomic import file_lock
from harness._process import die_with_parent
from harness.errors import UserError
from harness.sweep.plan import LOGS, Status, Unit, UnitOutcome, as_outcome


def _init_worker(parent: int) -> None:
    """A local worker process: one torch thread, Ctrl-C left to the driver, and gone
    when the driver is (so a killed driver leaves no worker running a cell behind)."""
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ["MKL_NUM_THREADS"] = "1"
    os.environ["HARNESS_PLOT_PROCESSES"] = "1"  # a cell's figures (--plots) in this process: workers share the cores
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent, signal.SIGTERM)
    import torch

    torch.set_num_threads(1)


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
    """Run a cell into ``cells/.<cell>.part`` and rename it when complete; return the
    ``UnitOutcome`` fields it adds (its cases, or a note that it was finished already)."""
    from harness import runner

    final = unit.run_dir
    part = final.with_name(f".{final.name}.part")
    # A second process on the same cell (a worker orphaned by a killed driver on a
    # platform without PDEATHSIG) waits here and then finds the cell finished.
    with file_lock(Path(unit.sweep_dir) / ".locks" / f"{unit.id}.lock"):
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


def run_unit(unit: Unit, *deps: UnitOutcome) -> UnitOutcome:
    """Run one training or cell in a worker; return its outcome (never raises for a
    failure of the work itself: the error goes into the outcome and the unit's log).

    ``deps``: the outcomes of the units it needs (its training), in ``unit.deps`` order; a
    unit whose training failed does not run (``ran=False``)."""
    for k, v in unit.env:
        if os.environ.get(k) != v:
            os.environ[k] = v
            if k.startswith("HARNESS_"):
                from harness import plugins

                plugins.reset_registry()
    failed = [d for d in map(as_outcome, deps) if not d.done]
    if failed:
        return UnitOutcome(Status.FAILED, ran=False, error=f"not run: its training failed: {failed[0].error}")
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
        return UnitOutcome(Status.DONE, **took(), **out)
    except UserError as exc:
        echo(f"error: {exc}")
        return UnitOutcome(Status.FAILED, **took(), error=str(exc))
    except Exception as exc:
        echo(traceback.format_exc())
        error = f"{type(exc).__name__}: {exc} (traceback in {LOGS}/{log_path.name})"
        return UnitOutcome(Status.FAILED, **took(), error=error)
    finally:
        handle.close()
