"""Running suites: cases x seeds x scenarios -> results, logs and a run directory.

The closed loop of one case, at the robot's control rate (thesis Fig. 5.3 / 6.14)::

    obs = robot.reset(seed, scenario); controller.reset(spec, targets, seed)
    for t in 0..N-1:
        a = clip(controller.act(obs, targets[t]))    # NaN/inf fails the case, never sent
        obs = robot.step(a)
        error_t = tip(obs) - targets[t]              # scored after the lead-in

A trained controller is trained (or found in the cache) once per seed of the run, so the
seeds of a case sample the training's spread as well as the robot's; ``--artifact``
gives one artifact for every seed.

A failure inside a plugin (an exception, NaN or inf, a wrong shape) fails that case with
its message and the run goes on with the next one. A run claims its directory before
any work (two runs never share one) and gives it back when it is refused before its
first case, so the same ``--out`` can be used again.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from harness import _atomic, metrics, plugins
from harness import trajectories as trajs
from harness._arrays import to_numpy
from harness.errors import PluginError, UserError
from harness.interfaces import Controller, RealTime, Robot, RobotView, SamplesReachable
from harness.progress import Progress
from harness.provenance import environment
from harness.recording import McapWriter, line_strip, pose_in_frame
from harness.results import CaseResult, Reference, ResultsWriter, format_mm, safe_name
from harness.settings import setting
from harness.spec import MAX_SEED, MM_PER_M, RobotSpec, Scenario
from harness.suite import Case, Suite, check_distinct
from harness.tables import Table, required, table_setting


class CaseFailure(Exception):
    """A plugin misbehaved during a case; the case is recorded as failed.

    A case that ran to its end and failed a check afterwards (a real arm's timing) keeps its
    scored ``steps`` and ``metrics``: results.csv then shows what the failed case measured."""

    def __init__(self, message: str, *, steps: int = 0, metrics: dict[str, float] | None = None) -> None:
        super().__init__(message)
        self.steps = steps
        self.metrics = metrics or {}


# --------------------------------------------------------------------------- requests


@dataclass
class RunRequest:
    """Everything that defines a run (written to ``config.toml``, read back by ``from_config``)."""

    suite: Suite
    controller: str
    robot: str
    controller_config: dict[str, Any] = field(default_factory=dict)
    robot_config: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] | None = None
    """The seeds (default the suite's): each trains its own artifact and seeds its cases."""
    scenarios: tuple[str, ...] | None = None
    train: bool = True
    train_on_hardware: bool = False
    artifact: Path | None = None
    """A trained artifact to use instead of the cache (``--artifact``)."""

    def __post_init__(self) -> None:
        check_distinct(self.resolved_seeds(), "the run's seeds (--seed)")
        check_distinct(self.resolved_scenarios(), "the run's scenarios (--scenario)")

    def resolved_seeds(self) -> tuple[int, ...]:
        return tuple(self.seeds) if self.seeds else self.suite.seeds

    def resolved_scenarios(self) -> tuple[str, ...]:
        return tuple(self.scenarios) if self.scenarios else self.suite.scenarios

    def to_config(self) -> dict[str, Any]:
        """The TOML structure of ``config.toml``; ``from_config`` reads it back."""
        from harness import __version__

        run: dict[str, Any] = {
            "harness_version": __version__,
            "controller": self.controller,
            "robot": self.robot,
            "seeds": list(self.resolved_seeds()),
            "scenarios": list(self.resolved_scenarios()),
            "train": self.train,
            "train_on_hardware": self.train_on_hardware,
            "controller_config": dict(self.controller_config),
            "robot_config": dict(self.robot_config),
        }
        if self.artifact is not None:
            run["given_artifact"] = str(self.artifact)
        return {"run": run, **self.suite.to_dict()}

    @classmethod
    def from_config(cls, data: dict[str, Any], source: str) -> RunRequest:
        """The request a ``config.toml`` describes, every value type-checked as the command
        line checks it (a wrong one is a ``UserError`` naming the file and the key)."""
        from harness import suite as suites

        data = dict(data)
        run = data.pop("run", None)
        if not isinstance(run, dict):
            raise UserError(f"{source} is not a harness run config (no [run] table)")
        values = RunTable.read(run, f"{source} [run]").request_keywords()
        return cls(suite=suites.from_dict(data, source, suites.known_trajectories()), **values)


@dataclass(frozen=True)
class RunTable(Table):
    """The ``[run]`` table of a ``config.toml``, what ``to_config`` writes and ``rerun`` reads."""

    controller: str = required("the controller")
    robot: str = required("the robot")
    harness_version: str = setting("", "the harness that wrote the file")
    seeds: tuple[int, ...] = setting((), "the seeds run (empty: the suite's)", ge=0, le=MAX_SEED)
    scenarios: tuple[str, ...] = setting((), "the scenarios run (empty: the suite's)")
    train: bool = setting(True, "train the controller when no artifact is cached")
    train_on_hardware: bool = setting(False, "training on a real arm was allowed")
    controller_config: dict[str, object] = table_setting("the controller's settings (--set)")
    robot_config: dict[str, object] = table_setting("the robot's settings (--robot-set)")
    artifact: str = setting("", "the trained artifact the run used (written by the run)")
    artifacts: tuple[str, ...] = setting((), "every artifact the run used (written by the run)")
    given_artifact: str | None = setting(None, "the artifact given with --artifact")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in self.scenarios:
            Scenario.parse(name)

    def request_keywords(self) -> dict[str, Any]:
        """The table as ``RunRequest`` keywords."""
        return {
            "controller": self.controller,
            "robot": self.robot,
            "controller_config": self.controller_config,
            "robot_config": self.robot_config,
            "seeds": self.seeds or None,
            "scenarios": self.scenarios or None,
            "train": self.train,
            "train_on_hardware": self.train_on_hardware,
            "artifact": Path(self.given_artifact) if self.given_artifact is not None else None,
        }


def read_config(path: Path) -> RunRequest:
    """The request of a run directory's ``config.toml`` (or of the file itself)."""
    path = path / "config.toml" if path.is_dir() else path
    if not path.is_file():
        raise UserError(f"{path} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise UserError(f"{path}: not a text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: malformed TOML: {exc}") from None
    return RunRequest.from_config(data, str(path))


# --------------------------------------------------------------------------- one case

_TOPIC_SCHEMA = {
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "time since reset, s"},
        "step": {"type": "integer"},
        "target": {"type": "array", "items": {"type": "number"}, "description": "tip target, m"},
        "tip": {"type": "array", "items": {"type": "number"}, "description": "tip position, m"},
        "mid": {"type": "array", "items": {"type": "number"}, "description": "mid-section position, m"},
        "actuation": {"type": "array", "items": {"type": "number"}, "description": "device units, after clipping"},
        "error_mm": {"type": "number", "description": "Euclidean tip error, mm"},
        "error_xyz_mm": {"type": "array", "items": {"type": "number"}, "description": "tip - target per axis, mm"},
    },
}


class CaseLog:
    """The MCAP log of one case: ``/step`` (scored) and ``/lead_in`` messages, and the
    Foxglove poses and path; written as ``.part`` and renamed when the case finishes."""

    def __init__(
        self,
        path: Path,
        spec: RobotSpec,
        trajectory: trajs.Trajectory,
        metadata: dict | None,
        channels: dict[str, tuple[str, dict[str, Any]]] | None = None,
    ) -> None:
        self.spec, self.n_lead_in = spec, trajectory.n_lead_in
        self.channels = dict(channels or {})
        self.dt_ns = int(round(1e9 / spec.control_rate_hz))
        self.mid = spec.tracked_points.index("mid") if "mid" in spec.tracked_points else None
        self.writer = McapWriter(path, metadata=metadata)
        for topic in ("/step", "/lead_in"):
            self.writer.add_channel(topic, "harness.Step", _TOPIC_SCHEMA)
        for topic in ("/target_pose", "/tip_pose") + (("/mid_pose",) if self.mid is not None else ()):
            self.writer.add_foxglove_channel(topic, "foxglove.PoseInFrame")
        self.writer.add_foxglove_channel("/path", "foxglove.SceneUpdate")
        for topic, (schema_name, schema) in self.channels.items():  # a real-time robot's own (the arm: /timing)
            self.writer.add_channel(topic, schema_name, schema)
        self.writer.write("/path", 0, line_strip(0, "target-path", trajectory.scored, (0.2, 0.6, 1.0, 1.0)))

    def step(
        self,
        t: int,
        target: np.ndarray,
        points: np.ndarray,
        actuation: np.ndarray,
        extra: dict[str, dict[str, Any]] | None = None,
    ) -> None:
        """Log step ``t``: its target, the observed points ``(n_points, 3)``, the actuation
        sent and ``extra`` messages on the channels given at construction."""
        t_ns = (t + 1) * self.dt_ns
        tip = points[0]
        msg: dict[str, Any] = {
            "t": t_ns / 1e9,
            "step": t,
            "target": target.tolist(),
            "tip": tip.tolist(),
            "actuation": actuation.tolist(),
            "error_mm": float(np.linalg.norm(tip - target) * MM_PER_M),
            "error_xyz_mm": ((tip - target) * MM_PER_M).tolist(),
        }
        if self.mid is not None:
            msg["mid"] = points[self.mid].tolist()
            self.writer.write("/mid_pose", t_ns, pose_in_frame(t_ns, points[self.mid]))
        self.writer.write("/step" if t >= self.n_lead_in else "/lead_in", t_ns, msg)
        self.writer.write("/target_pose", t_ns, pose_in_frame(t_ns, target))
        self.writer.write("/tip_pose", t_ns, pose_in_frame(t_ns, tip))
        for topic, message in (extra or {}).items():
            if topic not in self.channels:
                raise CaseFailure(f"the robot logged on {topic!r}, not one of its log_channels()")
            self.writer.write(topic, t_ns, message)

    def __enter__(self) -> CaseLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.writer.__exit__(*exc)


def _start_case(
    robot: Robot, controller: Controller, trajectory: trajs.Trajectory, seed: int, scenario: Scenario
) -> Any:
    """Reset the robot and the controller; a plugin's failure fails the case, bad input stops the run."""
    try:
        obs = robot.reset(seed=seed, scenario=scenario, batch_size=1)
    except UserError:
        raise  # bad input (a scenario parameter the robot refuses): the run stops with it
    except Exception as exc:
        raise CaseFailure(f"robot reset failed: {type(exc).__name__}: {exc}") from exc
    attach = getattr(controller, "attach", None)
    if attach is not None:  # contract 1.7: what the controller may use of the robot (RobotView)
        try:
            attach(RobotView(robot, tuple(getattr(controller, "requires", ()))))
        except UserError:
            raise
        except Exception as exc:
            raise CaseFailure(f"controller attach failed: {type(exc).__name__}: {exc}") from exc
    try:
        controller.reset(robot.spec, trajectory.points.copy(), seed, n_lead_in=trajectory.n_lead_in)
    except UserError:
        raise
    except Exception as exc:
        raise CaseFailure(f"controller reset failed: {type(exc).__name__}: {exc}") from exc
    return obs


class _Bounds:
    """The actuation bounds of a spec, and the check every controller output passes."""

    def __init__(self, spec: RobotSpec) -> None:
        import torch

        self.k = spec.n_actuators
        self.lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
        self.hi = torch.tensor(spec.actuation_high, dtype=torch.float64)

    def act(self, controller: Controller, obs: Any, target: np.ndarray, t: int) -> Any:
        """The controller's actuation for step ``t``, clipped; NaN, inf or a wrong shape fails the case."""
        import torch

        try:
            a = torch.as_tensor(
                controller.act(obs, torch.as_tensor(target[None, :], dtype=torch.float64)), dtype=torch.float64
            )
        except Exception as exc:
            raise CaseFailure(f"controller failed at step {t}: {type(exc).__name__}: {exc}") from exc
        if tuple(a.shape) != (1, self.k):
            raise CaseFailure(f"controller returned shape {tuple(a.shape)} at step {t}, expected (1, {self.k})")
        if not bool(torch.isfinite(a).all()):
            raise CaseFailure(f"controller returned NaN or inf at step {t}; nothing was sent to the robot")
        return torch.clamp(a, self.lo, self.hi)


def _advance(robot: Robot, a: Any, t: int) -> tuple[Any, np.ndarray]:
    """Send ``a`` to the robot; its observation as given and as a numpy array."""
    try:
        obs = robot.step(a)
    except Exception as exc:
        raise CaseFailure(f"robot step {t} failed: {type(exc).__name__}: {exc}") from exc
    o = to_numpy(obs)
    if not np.isfinite(o).all():
        raise CaseFailure(f"robot returned NaN or inf at step {t}")
    return obs, o


def run_case(
    robot: Robot,
    controller: Controller,
    trajectory: trajs.Trajectory,
    *,
    seed: int,
    scenario: Scenario,
    log_path: Path,
    metadata: dict[str, dict[str, str]] | None = None,
    live: Any = None,
) -> tuple[int, dict[str, float]]:
    """Run one case and write its MCAP log; return (scored steps, metrics in mm).

    ``live`` (a ``harness.live.LiveView``) streams each step as it happens, without ever
    waiting. Raises ``CaseFailure`` when a plugin misbehaves (the partial log stays as ``.part``).
    """
    spec, targets = robot.spec, trajectory.points
    bounds = _Bounds(spec)
    tips = np.empty((len(targets), 3))
    rt = robot if isinstance(robot, RealTime) else None
    channels = rt.log_channels() if rt is not None else None
    ended = False
    if live is not None:
        live.start_case(log_path.stem, spec, targets, n_lead_in=trajectory.n_lead_in, channels=channels)
    try:
        obs = _start_case(robot, controller, trajectory, seed, scenario)
        with CaseLog(log_path, spec, trajectory, metadata, channels) as log:
            for t, target in enumerate(targets):
                a = bounds.act(controller, obs, target, t)
                obs, o = _advance(robot, a, t)
                tips[t] = o[0, 0]
                extra = rt.step_log() if rt is not None else None
                a_np = to_numpy(a)[0]
                log.step(t, target, o[0], a_np, extra)
                if live is not None:
                    live.step(t, target, o[0], a_np, extra)
            scored = slice(trajectory.n_lead_in, len(targets))
            steps, reason = len(targets) - trajectory.n_lead_in, None
            if rt is not None:
                # The case is over: a real arm vents rather than hold its last command, before
                # any metric runs (a plugin's may take its time).
                ended = True
                reason = _end_case(rt, failed=False)
            measured = _measure(targets[scored], tips[scored])
            if reason is not None:
                raise CaseFailure(f"real-time: {reason}", steps=steps, metrics=measured)
    except CaseFailure as exc:
        if rt is not None and not ended:
            _end_case(rt, failed=True)  # a failed case leaves the arm vented too
        if live is not None:
            live.end_case("failed", str(exc))
        raise
    except BaseException:
        if live is not None:
            live.end_case("interrupted")
        raise
    if live is not None:
        live.end_case("ok")
    return steps, measured


def _measure(targets: np.ndarray, tips: np.ndarray) -> dict[str, float]:
    """Every registered metric of a case that ran to its end; a metric that fails fails the
    case, which keeps the columns the others measured."""
    try:
        return metrics.measure(targets, tips)
    except metrics.MetricError as exc:
        raise CaseFailure(str(exc), steps=len(targets), metrics=exc.measured) from None


def _end_case(robot: RealTime, *, failed: bool) -> str | None:
    """``robot.end_case(failed)``; when it raises, the case fails with that (a case that
    failed already keeps its first reason)."""
    try:
        return robot.end_case(failed)
    except Exception as exc:
        if failed:
            return None
        raise CaseFailure(f"robot end_case failed: {type(exc).__name__}: {exc}") from exc


def exclusive(robot: Robot) -> bool:
    """Whether one process at a time may hold ``robot`` (``RealTime.exclusive()``; a robot
    without that capability: when its spec says it is hardware)."""
    return bool(robot.exclusive()) if isinstance(robot, RealTime) else robot.spec.hardware


# --------------------------------------------------------------------------- run directories


def default_run_dir(suite: str, controller: str, robot: str, root: Path = Path("runs")) -> Path:
    """``runs/<suite>/<controller>--<robot>/<UTC timestamp>/`` (a suffix if it exists)."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    base = root / safe_name(suite) / f"{safe_name(controller)}--{safe_name(robot)}" / stamp
    p, i = base, 1
    while p.exists():
        p = base.with_name(f"{stamp}-{i}")
        i += 1
    return p


# What a run writes into its directory (and what it removes when it gives the directory back).
_RUN_FILES = ("results.csv", "results.json", "summary.md", "config.toml", "env.json")


def claim_run_dir(run_dir: Path) -> bool:
    """Make ``run_dir`` this run's, atomically and before any work: the directory must be
    new or empty (a user's files are never overwritten), and ``results.csv`` is created
    exclusively, so a second run to the same directory is refused at once.
    Returns whether the directory itself was created here."""
    if str(run_dir).strip() == "":
        raise UserError("--out must name a directory")
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"{run_dir} exists and is not a directory; choose another --out")
    created = not run_dir.exists()
    try:
        if not created and any(run_dir.iterdir()):
            if (run_dir / "results.csv").exists():
                raise UserError(f"{run_dir} already holds a run; choose another --out (nothing was overwritten)")
            raise UserError(f"{run_dir} is not empty and holds no run; choose another --out (nothing was touched)")
        run_dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(run_dir / "results.csv", os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    except FileExistsError:
        raise UserError(f"{run_dir} already holds a run; choose another --out (nothing was overwritten)") from None
    except OSError as exc:
        raise UserError(f"cannot write the run directory {run_dir}: {exc.strerror or exc}") from None
    os.close(fd)
    return created


def release_run_dir(run_dir: Path, created: bool) -> None:
    """Give back a claimed run directory in which no case started: remove what this run
    wrote (the directory was new or empty when it was claimed, so every run file in it is
    this run's), and the directory itself if the run created it and it is now empty."""
    for name in _RUN_FILES:
        (run_dir / name).unlink(missing_ok=True)
    cases = run_dir / "cases"
    if cases.is_dir() and not any(cases.iterdir()):
        cases.rmdir()
    if created and run_dir.is_dir() and not any(run_dir.iterdir()):
        run_dir.rmdir()


def _open_run_dir(
    run_dir: Path, request: RunRequest, artifacts: dict[int, Path | None], reference: Reference | None = None
) -> ResultsWriter:
    """``config.toml``, ``env.json``, ``cases/`` and the results writer of a claimed directory."""
    (run_dir / "cases").mkdir(exist_ok=True)
    config = request.to_config()
    used = [str(a) for a in dict.fromkeys(artifacts.values()) if a is not None]
    if used:  # the trained controllers used, in seed order (learning curves live there)
        config["run"]["artifact"] = used[0]
        if len(used) > 1:
            config["run"]["artifacts"] = used
    _atomic.write_text(run_dir / "config.toml", tomli_w.dumps(config))
    _atomic.write_text(run_dir / "env.json", json.dumps(environment(), indent=2) + "\n")
    title = f"{request.suite.name}: {request.controller} on {request.robot}"
    return ResultsWriter(run_dir, title, reference, request.robot_config)


# --------------------------------------------------------------------------- plugins


def make_robot(name: str, config: dict[str, Any]) -> tuple[Robot, Callable[[], Robot]]:
    """Instantiate robot ``name`` and return it with a factory for more of the same."""
    record = plugins.get_robot(name)

    def factory() -> Robot:
        robot = plugins.instantiate(record, config)
        if not isinstance(robot, Robot):
            raise UserError(f"robot plugin {name!r} returned {type(robot).__name__}, not a harness.Robot")
        return robot

    return factory(), factory


def training_factory(
    robot_name: str, spec: RobotSpec, factory: Callable[[], Robot], echo: Callable[[str], None] = print
) -> Callable[[], Robot]:
    """The robots a controller trains on: the robot itself, except for a learned simulator
    (capability ``learned``), whose controllers learn from the arm it imitates (its spec
    names it), as the thesis trains on data of the real robot and tests in silico."""
    record = plugins.get_robot(robot_name)
    if "learned" not in record.capabilities or spec.name == robot_name:
        return factory
    source = plugins.get_robot(spec.name)

    def source_factory() -> Robot:
        return plugins.instantiate(source, {})

    echo(f"{robot_name} is learned from {spec.name}: controllers train on {spec.name}")
    return source_factory


def controller_config(name: str, config: dict[str, Any], spec: RobotSpec | None) -> dict[str, Any]:
    """The user's settings over the defaults the robot declares for this controller."""
    defaults = spec.training_defaults.get(name, {}) if spec is not None else {}
    return {**defaults, **config}


def make_controller(name: str, config: dict[str, Any], spec: RobotSpec | None = None) -> Controller:
    """Instantiate controller ``name`` for a robot with ``spec`` (its training defaults apply)."""
    controller = plugins.instantiate(plugins.get_controller(name), controller_config(name, config, spec))
    if not isinstance(controller, Controller):
        raise UserError(f"controller plugin {name!r} returned {type(controller).__name__}, not a harness.Controller")
    return controller


def check_reset_signature(controller_name: str, controller: Controller, spec: RobotSpec) -> None:
    """Stop the run once, before any training or case, when the controller's ``reset``
    cannot take what the run loop passes it (an older form the harness adapts has been
    adapted by now): otherwise every case would fail alike, one by one."""
    import inspect

    try:
        sig = inspect.signature(controller.reset)
    except (TypeError, ValueError):  # a builtin or C callable: nothing to check before calling it
        return
    try:
        sig.bind(spec, np.zeros((1, 3)), 0, n_lead_in=0)
    except TypeError as exc:
        raise PluginError(
            f"controller {controller_name}: reset{sig} cannot be called as reset(spec, trajectory, seed, "
            f"n_lead_in=...) ({exc}); see the Controller contract in docs/plugins.md"
        ) from None


def check_compatible(controller_name: str, controller: Controller, robot_name: str) -> None:
    """Refuse a controller that needs a robot capability this robot lacks."""
    caps = set(plugins.get_robot(robot_name).capabilities)
    missing = [c for c in getattr(controller, "requires", ()) if c not in caps]
    if missing:
        raise UserError(
            f"controller {controller_name} needs a robot with {', '.join(missing)}; {robot_name} has none "
            f"(its capabilities: {', '.join(sorted(caps)) or 'none'})"
        )


def _check_scenarios(robot_name: str, spec: RobotSpec, scenarios: list[Scenario]) -> None:
    unsupported = [s.name for s in scenarios if not spec.supports(s)]
    if unsupported:
        raise UserError(
            f"robot {robot_name} does not support scenario {', '.join(unsupported)}; "
            f"it supports: {', '.join(spec.scenarios)}"
        )


def use_artifact(name: str, controller: Controller, artifact: Path, spec: RobotSpec) -> Path:
    """Load a given trained artifact (``--artifact DIR``) into ``controller``, bypassing the cache."""
    from harness import training
    from harness.artifacts import check_spec, read_meta

    if not training.is_trainable(controller):
        raise UserError(f"controller {name} has nothing to train, so --artifact does not apply")
    meta = read_meta(artifact)
    if meta.get("kind") != "controller" or meta.get("name") != name:
        raise UserError(f"{artifact} holds no {name} artifact (it holds {meta.get('kind')} {meta.get('name')})")
    check_spec(meta, spec.to_dict(), f"artifact {artifact}")
    controller.load(artifact)  # type: ignore[attr-defined]  # is_trainable checked it
    return artifact


def _prepare(
    request: RunRequest,
    controller: Controller,
    spec: RobotSpec,
    robot_factory: Callable[[], Robot],
    echo: Callable[[str], None],
    progress: bool,
    confirm: Callable[[str], bool] | None,
    seed: int | None = None,
) -> Path | None:
    """The controller's trained artifact, loaded: the given one, or the cache's for
    ``seed`` (default the run's first; trained if needed)."""
    from harness import training

    if request.artifact is not None:
        return use_artifact(request.controller, controller, request.artifact, spec)
    seed = request.resolved_seeds()[0] if seed is None else seed
    if training.is_trainable(controller):
        why = why_not_cached(request.controller, request.controller_config, spec, seed)
        if why:
            echo(why)
    return training.ensure(
        controller,
        request.controller,
        request.controller_config,
        spec,
        training_factory(request.robot, spec, robot_factory, echo),
        seed=seed,
        allow_train=request.train,
        allow_hardware=request.train_on_hardware,
        confirm=confirm,
        log=echo,
        progress=progress,
    )


def _differences(ours: dict[str, Any], theirs: dict[str, Any]) -> list[str]:
    return sorted(k for k in set(ours) | set(theirs) if ours.get(k) != theirs.get(k))


def why_not_cached(name: str, config: dict[str, Any], spec: RobotSpec, seed: int) -> str | None:
    """When the cache has no artifact for these inputs but has one of the same controller,
    robot and seed: the line that says what differs (a ``--robot-set`` changes the robot's
    spec, so the artifact is trained again; a user should not find that out from the
    minutes it takes). None when the artifact is cached or nothing similar is."""
    from harness import training
    from harness.artifacts import _SPEC_IGNORED, Cache

    cache = Cache()
    if cache.get(training.artifact_key(name, config, spec, seed)) is not None:
        return None
    ours_spec = {k: v for k, v in spec.to_dict().items() if k not in _SPEC_IGNORED}
    ours_config = training.keyed_config(name, config, spec)
    versions = training.controller_versions(name)
    best: tuple[int, str, list[str]] | None = None
    for entry in cache.entries():
        theirs_spec = entry.get("robot_spec")
        if entry.get("kind") != "controller" or entry.get("name") != name or entry.get("seed") != seed:
            continue
        if not isinstance(theirs_spec, dict) or theirs_spec.get("name") != spec.name or entry.get("damaged"):
            continue
        theirs_spec = {k: v for k, v in theirs_spec.items() if k not in _SPEC_IGNORED}
        what = [f"robot spec field {k}" for k in _differences(ours_spec, theirs_spec)]
        what += [f"setting {k}" for k in _differences(ours_config, dict(entry.get("config") or {}))]
        if entry.get("versions") != versions:
            what.append("the versions it was trained with")
        if best is None or len(what) < best[0]:
            best = (len(what), entry["key"], what)
    if best is None or not best[2]:
        return None
    shown = ", ".join(best[2][:4]) + (f" and {len(best[2]) - 4} more" if len(best[2]) > 4 else "")
    return (
        f"the cache has {name} for {spec.name} (seed {seed}) as {best[1]}, but it differs in {shown}, "
        "so this trains a new artifact"
    )


def _prepare_seeds(
    request: RunRequest,
    controller: Controller,
    spec: RobotSpec,
    robot_factory: Callable[[], Robot],
    echo: Callable[[str], None],
    progress: bool,
    confirm: Callable[[str], bool] | None,
) -> dict[int, Path | None]:
    """The artifact of every seed of the run: each seed trains its own (so the seeds of a
    case sample the training's spread too), unless ``--artifact`` gives one for all."""
    seeds = request.resolved_seeds()
    if request.artifact is not None:
        one = _prepare(request, controller, spec, robot_factory, echo, progress, confirm)
        return dict.fromkeys(seeds, one)
    return {s: _prepare(request, controller, spec, robot_factory, echo, progress, confirm, s) for s in seeds}


def training_key(request: RunRequest) -> str | None:
    """The artifact-cache key of what ``run(request)`` trains (None when its controller
    trains nothing or the request gives its artifact); builds the robot and controller,
    trains nothing. A sweep plans its trainings with it."""
    from harness import training

    robot, _ = make_robot(request.robot, request.robot_config)
    try:
        spec = robot.spec
        controller = make_controller(request.controller, request.controller_config, spec)
        check_compatible(request.controller, controller, request.robot)
    finally:
        robot.close()
    if request.artifact is not None or not training.is_trainable(controller):
        return None
    return training.artifact_key(request.controller, request.controller_config, spec, request.resolved_seeds()[0])


def ensure_trained(request: RunRequest, *, echo: Callable[[str], None] = print, progress: bool = True) -> Path | None:
    """Train (or find) the artifact ``run(request)`` uses, without running the suite; None
    when its controller trains nothing. Training on a real arm needs the request's
    ``train_on_hardware`` and is never confirmed here (a sweep does not ask)."""
    robot, robot_factory = make_robot(request.robot, request.robot_config)
    try:
        spec = robot.spec
        controller = make_controller(request.controller, request.controller_config, spec)
        check_compatible(request.controller, controller, request.robot)
        if exclusive(robot):
            robot.close()  # the training opens its own robot on the arm's port
        return _prepare(request, controller, spec, robot_factory, echo, progress, None)
    finally:
        robot.close()


# --------------------------------------------------------------------------- suites


@dataclass(frozen=True)
class PlannedCase:
    """One case of a run: a suite case, a seed, a scenario and its built trajectory."""

    index: int
    case: Case
    seed: int
    scenario: Scenario
    trajectory: trajs.Trajectory

    @property
    def log_name(self) -> str:
        return f"{self.index:03d}-{safe_name(self.case.name)}-{safe_name(self.scenario.name)}-s{self.seed}.mcap"

    def metadata(self, suite: str, controller: str, robot: str, spec: RobotSpec) -> dict[str, dict[str, str]]:
        """The MCAP metadata of this case's log."""
        case = {
            "suite": suite,
            "trajectory": self.case.name,
            "trajectory_id": self.case.trajectory,
            "params": json.dumps(self.case.params),
            "scenario": self.scenario.name,
            "seed": str(self.seed),
            "controller": controller,
            "robot": robot,
            "n_lead_in": str(self.trajectory.n_lead_in),
        }
        return {"case": case, "robot_spec": {"json": json.dumps(spec.to_dict())}}


def build_plan(
    suite: Suite, seeds: tuple[int, ...], scenarios: list[Scenario], spec: RobotSpec, sampler: Any
) -> list[PlannedCase]:
    """Every case of the run, its trajectory built: a bad trajectory is refused before anything runs."""
    plan: list[PlannedCase] = []
    for case in suite.cases:
        for seed in seeds:
            tseed = case.trajectory_seed if case.trajectory_seed is not None else seed
            try:
                traj = trajs.build(
                    case.trajectory, spec, case.params, seed=tseed, sampler=sampler, lead_in_s=suite.lead_in_s
                )
            except UserError as exc:  # say which file and case: a suite can hold many
                raise UserError(f"{suite.source or suite.name} case {case.name!r}: {exc}") from None
            for scenario in scenarios:
                plan.append(PlannedCase(len(plan) + 1, case, seed, scenario, traj))
    return plan


def _play(
    item: PlannedCase, request: RunRequest, robot: Robot, controller: Controller, run_dir: Path, live: Any = None
) -> CaseResult:
    """Run one planned case into the run directory; its result, ok or failed."""
    spec = robot.spec
    result = CaseResult(
        suite=request.suite.name,
        trajectory=item.case.name,
        scenario=item.scenario.name,
        seed=item.seed,
        controller=request.controller,
        robot=request.robot,
        log=f"cases/{item.log_name}",
    )
    try:
        result.steps, result.metrics = run_case(
            robot,
            controller,
            item.trajectory,
            seed=item.seed,
            scenario=item.scenario,
            log_path=run_dir / "cases" / item.log_name,
            metadata=item.metadata(request.suite.name, request.controller, request.robot, spec),
            live=live,
        )
    except CaseFailure as exc:
        result.status, result.error = "failed", str(exc)
        result.steps, result.metrics = exc.steps, exc.metrics  # what a case failed after its end measured
        partial = run_dir / "cases" / (item.log_name + ".part")
        result.log = f"cases/{partial.name}" if partial.exists() else ""
    if isinstance(robot, RealTime):
        try:
            result.timing = robot.case_summary()  # real-time statistics, into results.json
        except Exception as exc:
            result.status = "failed"
            result.error = result.error or f"robot case_summary failed: {type(exc).__name__}: {exc}"
    return result


def notify(hook: str, **kwargs: Any) -> None:
    """Call a result hook of every plugin, in pluggy's order (``tryfirst`` first, then the
    most recently registered; ``wrapper=True`` and old-style ``hookwrapper=True``
    implementations around the others), each with only the arguments it names. One that
    fails is reported in one line and the run goes on (its results are on disk already):
    that is why this is not pluggy's own call, which stops at the first exception."""
    import pluggy

    def warn(impl: Any, exc: BaseException) -> None:
        print(
            f"harness: warning: plugin {impl.plugin_name!r}: {hook} raised {type(exc).__name__}: {exc}",
            file=sys.stderr,
        )

    impls = getattr(plugins.registry().pm.hook, hook).get_hookimpls()
    is_wrapper = [bool(getattr(i, "wrapper", False) or getattr(i, "hookwrapper", False)) for i in impls]
    opened: list[tuple[Any, Any]] = []
    for impl in reversed([i for i, w in zip(impls, is_wrapper, strict=True) if w]):  # outermost first
        try:
            gen = impl.function(**{a: kwargs[a] for a in impl.argnames})
            next(gen)
            opened.append((impl, gen))
        except StopIteration:
            warn(impl, RuntimeError("the wrapper did not yield"))
        except Exception as exc:
            warn(impl, exc)
    results = []
    for impl in reversed([i for i, w in zip(impls, is_wrapper, strict=True) if not w]):
        try:
            out = impl.function(**{a: kwargs[a] for a in impl.argnames})
        except Exception as exc:
            warn(impl, exc)
        else:
            if out is not None:
                results.append(out)
    for impl, gen in reversed(opened):  # innermost first, as pluggy unwinds them
        try:
            gen.send(pluggy.Result(results, None) if getattr(impl, "hookwrapper", False) else results)
        except StopIteration:
            continue
        except Exception as exc:
            warn(impl, exc)
            continue
        gen.close()
        warn(impl, RuntimeError("the wrapper yielded twice"))


def _progress_line(result: CaseResult, took: float) -> str:
    label = f"{result.trajectory} / {result.scenario} / seed {result.seed}"
    if not result.ok:
        return f"{label}: FAILED: {result.error}"
    return f"{label}: {format_mm(result.metrics['e_mean_mm'], result.metrics['e_std_mm'])} ({took:.1f} s)"


def run(
    request: RunRequest,
    out_dir: Path | None = None,
    *,
    echo: Callable[[str], None] = print,
    progress: bool = True,
    confirm: Callable[[str], bool] | None = None,
    reference: Reference | None = None,
    live: Any = None,
) -> tuple[Path, list[CaseResult]]:
    """Run a suite end to end and write the run directory; return it and the results.

    ``confirm`` answers the question asked before training on a real arm; ``reference``
    (``--reference DIR``) gives ``summary.md`` its ``× ref`` column; ``live`` (a
    ``harness.live.LiveView``, ``--live``) streams every case as it runs."""
    suite = request.suite
    scenarios = [Scenario.parse(s) for s in request.resolved_scenarios()]
    metrics.load()  # a metric that cannot be imported stops the run before it starts
    robot, robot_factory = make_robot(request.robot, request.robot_config)
    try:
        spec: RobotSpec = robot.spec
        _check_scenarios(request.robot, spec, scenarios)
        controller = make_controller(request.controller, request.controller_config, spec)
        check_compatible(request.controller, controller, request.robot)
        check_reset_signature(request.controller, controller, spec)
        sampler = robot.sample_reachable if isinstance(robot, SamplesReachable) else None
        plan = build_plan(suite, request.resolved_seeds(), scenarios, spec, sampler)
        run_dir = out_dir if out_dir is not None else default_run_dir(suite.name, request.controller, request.robot)
        created = claim_run_dir(run_dir)
        writer: ResultsWriter | None = None
        try:
            held = exclusive(robot)
            if held:  # one process holds a real arm's port: training opens its own robot
                robot.close()
            artifacts = _prepare_seeds(request, controller, spec, robot_factory, echo, progress, confirm)
            if held:
                robot = robot_factory()
            writer = _open_run_dir(run_dir, request, artifacts, reference)
            if isinstance(robot, RealTime) and callable(log_to := getattr(robot, "log_to", None)):
                log_to(run_dir)  # a real arm's raw logs (the serial line) go into the run directory
            loaded = artifacts[request.resolved_seeds()[-1]]  # _prepare_seeds loaded the last
            # In a log every finished case gets its own line; on a terminal the bar redraws.
            bar = Progress(len(plan), suite.name, enabled=progress, log_every_s=0.0)
            for item in plan:
                if (art := artifacts[item.seed]) != loaded and art is not None:
                    controller.load(art)  # type: ignore[attr-defined]  # a trainable controller
                    loaded = art
                t0 = time.monotonic()
                result = _play(item, request, robot, controller, run_dir, live)
                writer.add(result)
                notify("harness_case_finished", result=result, run_dir=run_dir)
                bar.update(1, info=_progress_line(result, time.monotonic() - t0))
            bar.close()
            notify("harness_run_finished", run_dir=run_dir, results=list(writer.results))
        except BaseException:
            started = writer is not None and (writer.results or any((run_dir / "cases").iterdir()))
            if not started:
                release_run_dir(run_dir, created)
            raise
        return run_dir, writer.results
    finally:
        robot.close()
