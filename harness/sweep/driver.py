"""The driver of a sweep: what is left to run (``_schedule``), running it on an executor,
the journal and the gathered results as each unit finishes, and the outcome (``run``)."""

from __future__ import annotations

import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass, replace
from typing import Any

from harness import _atomic
from harness.errors import Terminated, UserError
from harness.sweep.executors import Executor
from harness.sweep.gather import Gatherer
from harness.sweep.grid import SWEEP_FILE, load_file, sweep_toml_text
from harness.sweep.journal import JOURNAL, Journal
from harness.sweep.plan import CELLS, LOGS, Plan, Unit, UnitOutcome, as_outcome


@dataclass
class Outcome:
    """What ``run`` did: exit code, counts and where it all is."""

    code: int
    finished: int
    total: int
    failed: dict[str, str]
    interrupted: bool = False


def run(
    plan: Plan,
    executor: Executor,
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
    with _atomic.file_lock(d / ".lock", blocking=False) as mine:
        if not mine:
            raise UserError(f"another harness sweep is running in {d}; wait for it or stop it first")
        if not (d / SWEEP_FILE).is_file():
            _atomic.write_text(d / SWEEP_FILE, sweep_toml_text(plan.spec))
        elif not load_file(d / SWEEP_FILE).same_grid(plan.spec):
            raise UserError(f"{d} holds another sweep (see its {SWEEP_FILE}); choose another directory")
        return _run_locked(plan, executor, retry_failed, echo, reference)


def _run_locked(
    plan: Plan,
    executor: Executor,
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
            outcome = as_outcome(result)  # an executor written before the typed outcome yields a dict
            journal.append(unit, outcome)
            if outcome.done and unit.kind == "cell":
                gather.add(unit.id)
                done_cells.add(unit.id)
            elif not outcome.done:
                failed[unit.id] = outcome.error or ""
            echo(f"[{n}/{total}] {unit.label}: {_said(unit, outcome, time.monotonic() - t_start)}")
            if unit.kind == "cell":
                gather.write(_pending_notes(plan, done_cells, {**notes, **failed}))
    except KeyboardInterrupt as exc:
        interrupted = 143 if isinstance(exc, Terminated) else 130  # SIGTERM or Ctrl-C
    finally:
        if isinstance(results, Generator):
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
    plan: Plan, state: dict[str, UnitOutcome], retry_failed: bool, done_cells: set[str], cached: Any
) -> tuple[list[Unit], list[Unit], dict[str, str]]:
    """What runs now: the trainings not cached, the cells not finished, and why each other
    unit does not run (``notes``: it or its training failed earlier and is not retried)."""

    def failed_before(uid: str) -> bool:
        return not retry_failed and uid in state and not state[uid].done

    notes: dict[str, str] = {}  # unit id -> why it does not run now
    trainings = []
    for key, unit in plan.trainings.items():
        if key in cached:
            continue
        if failed_before(key):
            notes[key] = f"training failed earlier: {state[key].error}"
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
        if failed_before(c.id) and state[c.id].ran:
            notes[c.id] = f"failed earlier: {state[c.id].error}"
            continue
        unit = plan.cell_units[c.id]
        cells.append(replace(unit, deps=tuple(k for k in unit.deps if k in scheduled)))
    return trainings, cells, notes


def _said(unit: Unit, outcome: UnitOutcome, elapsed_s: float) -> str:
    """The progress line's words for a finished unit."""
    if not outcome.done:
        return f"FAILED: {outcome.error}"
    if unit.kind == "cell" and outcome.note:
        return outcome.note
    seconds = outcome.seconds if outcome.seconds is not None else 0.0
    took = f"{seconds:.1f} s; {_fmt_s(elapsed_s)} elapsed"
    if unit.kind != "cell":
        return f"trained ({took})"
    em, bad = outcome.e_mean_mm, outcome.failed_cases or 0
    what = f"{(outcome.cases or 0) - bad} ok" + (f", {bad} FAILED" if bad else "")
    what += f", mean {em:.2f} mm" if em is not None else ""
    return f"{what} ({took})"


def _nothing() -> Iterator[tuple[Unit, UnitOutcome]]:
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
