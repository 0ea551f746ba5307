"""Where the units of a sweep run: the ``Executor`` protocol the driver calls, and the two
the harness ships, worker processes on this machine (``LocalExecutor``, ``--executor
local``) and Ray tasks (``RayExecutor``, ``--executor ray``). Both are registered through
the ``harness_sweep_executors`` hook (``harness.builtin``), as a third party's are."""

from __future__ import annotations

import contextlib
import os
import re
import signal
from collections.abc import Callable, Iterator, Sequence
from typing import Any, Protocol, runtime_checkable

from harness.errors import Terminated, UserError
from harness.sweep.plan import Status, Unit, UnitOutcome
from harness.sweep.worker import _init_worker, run_unit

MAX_LOST = 3  # times a unit may lose its worker process before it is recorded as failed
RAY_PROBE_TIMEOUT_S = 10.0  # a TCP connection to a Ray cluster's port
RAY_CONNECT_TIMEOUT_S = 60.0  # joining the cluster once its port answers
RAY_CLIENT_PORT = 10001  # what Ray's client assumes for ray://HOST


@runtime_checkable
class Executor(Protocol):
    """Where the units of a sweep run.

    ``harness sweep`` builds one from its record (``harness_sweep_executors``, chosen with
    ``--executor NAME``) and calls ``start(env)`` before it makes the sweep directory; the
    driver, ``harness.sweep.run(plan, executor)``, then calls ``describe()`` and
    ``run(units, echo)``; ``stop()`` comes last, also after a failure. Called from Python,
    ``harness.sweep.run`` calls only ``describe`` and ``run``.

    - ``describe()``: a few words for the progress line ("2 local worker processes");
    - ``start(env)``: join or start what the units run on. A cluster that does not answer
      is refused here (a ``harness.UserError``) with nothing written. ``env`` holds what
      every worker must see (the plugin switches, ``PYTHONPATH`` and the absolute
      ``HARNESS_CACHE_DIR``); each ``unit.env`` holds it too;
    - ``run(units, echo)``: run every unit, each once, and yield ``(unit, outcome)`` as
      each finishes, in any order. A unit may start only once every unit named in its
      ``deps`` has finished, and gets their outcomes: run it as
      ``run_unit(unit, *outcomes_of_its_deps)`` (``harness.sweep.run_unit``), in whatever
      process or machine, which never raises for a failure of the work itself. A unit that
      cannot be run (its worker lost) is yielded as a failed ``UnitOutcome`` with an
      ``error``. ``echo(line)`` prints a line of progress. Best written as a generator: the
      driver closes it on Ctrl-C or SIGTERM, and its ``finally`` stops the work in flight;
    - ``stop()``: leave what ``start`` joined.

    The units' results are files in the sweep directory (``unit.sweep_dir``) and the
    artifact cache, so every worker must see both at the same paths."""

    def describe(self) -> str:
        """Where the work runs, in a few words."""
        ...

    def start(self, env: dict[str, str]) -> None:
        """Join or start the workers' side (once, before the sweep directory is made)."""
        ...

    def stop(self) -> None:
        """Leave what ``start`` joined (always called, also after a failure)."""
        ...

    def run(self, units: Sequence[Unit], echo: Callable[[str], None]) -> Iterator[tuple[Unit, UnitOutcome]]:
        """Run ``units`` (each after its ``deps``) and yield each with its outcome as it finishes."""
        ...


def _lost(n: int) -> UnitOutcome:
    return UnitOutcome(Status.FAILED, error=f"its worker process died {n} times while running it")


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

    def run(self, units: Sequence[Unit], echo: Callable[[str], None]) -> Iterator[tuple[Unit, UnitOutcome]]:
        """Run ``units`` on ``workers`` processes, each once its deps have finished."""
        import multiprocessing as mp
        from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool

        ctx = mp.get_context("spawn")  # no fork of a driver that may hold torch's threads
        waiting = list(units)
        order = {u.id: i for i, u in enumerate(units)}
        results: dict[str, UnitOutcome] = {}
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


def _outcome(f: Any, u: Unit, lost: dict[str, int], waiting: list[Unit]) -> tuple[UnitOutcome | None, bool]:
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

    def run(self, units: Sequence[Unit], echo: Callable[[str], None]) -> Iterator[tuple[Unit, UnitOutcome]]:
        """Submit every unit as a Ray task (a cell gets its training's result, so Ray starts
        it when that has finished) and yield each as it finishes."""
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
                        r = UnitOutcome(Status.FAILED, error=f"{type(exc).__name__}: {str(exc)[:500]}")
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
