"""Running suites: cases x seeds x scenarios -> results, logs and a run directory.

The closed loop of one case, at the robot's control rate (thesis Fig. 5.3 / 6.14)::

    obs = robot.reset(seed, scenario); controller.reset(spec, targets, seed)
    for t in 0..N-1:
        a = clip(controller.act(obs, targets[t]))    # NaN/inf fails the case, never sent
        obs = robot.step(a)
        error_t = tip(obs) - targets[t]              # scored after the lead-in

A failure inside a plugin (an exception, NaN or inf, a wrong shape) fails that case with
its message and the run goes on with the next one.
"""

from __future__ import annotations

import datetime as _dt
import json
import platform
import re
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from harness import _atomic, metrics, plugins, tomlw
from harness import trajectories as trajs
from harness.errors import UserError
from harness.interfaces import Controller, Robot
from harness.progress import Progress
from harness.recording import McapWriter
from harness.results import CaseResult, ResultsWriter
from harness.spec import MM_PER_M, RobotSpec, Scenario
from harness.suite import Suite


class CaseFailure(Exception):
    """A plugin misbehaved during a case; the case is recorded as failed."""


@dataclass
class RunRequest:
    """Everything that defines a run (written to ``config.toml``)."""

    suite: Suite
    controller: str
    robot: str
    controller_config: dict[str, Any] = field(default_factory=dict)
    robot_config: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] | None = None
    scenarios: tuple[str, ...] | None = None
    train: bool = True
    train_on_hardware: bool = False

    def resolved_seeds(self) -> tuple[int, ...]:
        return tuple(self.seeds) if self.seeds else self.suite.seeds

    def resolved_scenarios(self) -> tuple[str, ...]:
        return tuple(self.scenarios) if self.scenarios else self.suite.scenarios

    def to_config(self) -> dict[str, Any]:
        """The TOML structure of ``config.toml``; ``harness rerun`` reads it back."""
        from harness import __version__

        return {
            "run": {
                "harness_version": __version__,
                "controller": self.controller,
                "robot": self.robot,
                "seeds": list(self.resolved_seeds()),
                "scenarios": list(self.resolved_scenarios()),
                "train": self.train,
                "train_on_hardware": self.train_on_hardware,
                "controller_config": dict(self.controller_config),
                "robot_config": dict(self.robot_config),
            },
            **self.suite.to_dict(),
        }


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


def _to_numpy(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def run_case(
    robot: Robot,
    controller: Controller,
    trajectory: trajs.Trajectory,
    *,
    seed: int,
    scenario: Scenario,
    log_path: Path,
    metadata: dict[str, dict[str, str]] | None = None,
) -> tuple[int, dict[str, float]]:
    """Run one case and write its MCAP log; return (scored steps, metrics in mm).

    Raises ``CaseFailure`` when a plugin misbehaves (the partial log stays as ``.part``).
    """
    import torch

    spec = robot.spec
    targets = trajectory.points
    n, k = len(targets), spec.n_actuators
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    dt_ns = int(round(1e9 / spec.control_rate_hz))
    tip_log = np.empty((n, 3))

    try:
        obs = robot.reset(seed=seed, scenario=scenario, batch_size=1)
    except UserError:
        raise  # bad input (a scenario parameter the robot refuses): the run stops with it
    except Exception as exc:
        raise CaseFailure(f"robot reset failed: {type(exc).__name__}: {exc}") from exc
    try:
        controller.reset(spec, targets.copy(), seed)
    except UserError:
        raise
    except Exception as exc:
        raise CaseFailure(f"controller reset failed: {type(exc).__name__}: {exc}") from exc

    log = McapWriter(log_path, metadata=metadata)
    with log:
        for topic in ("/step", "/lead_in"):
            log.add_channel(topic, "harness.Step", _TOPIC_SCHEMA)
        log.add_foxglove_channel("/target_pose", "foxglove.PoseInFrame")
        log.add_foxglove_channel("/tip_pose", "foxglove.PoseInFrame")
        log.add_foxglove_channel("/path", "foxglove.SceneUpdate")
        if "mid" in spec.tracked_points:
            log.add_foxglove_channel("/mid_pose", "foxglove.PoseInFrame")
        from harness.recording import line_strip

        log.write("/path", 0, line_strip(0, "target-path", trajectory.scored, (0.2, 0.6, 1.0, 1.0)))
        mid_index = spec.tracked_points.index("mid") if "mid" in spec.tracked_points else None

        for t in range(n):
            target = targets[t]
            try:
                raw = controller.act(obs, torch.as_tensor(target[None, :], dtype=torch.float64))
                a = torch.as_tensor(raw, dtype=torch.float64)
            except Exception as exc:
                raise CaseFailure(f"controller failed at step {t}: {type(exc).__name__}: {exc}") from exc
            if tuple(a.shape) != (1, k):
                raise CaseFailure(f"controller returned shape {tuple(a.shape)} at step {t}, expected (1, {k})")
            if not bool(torch.isfinite(a).all()):
                raise CaseFailure(f"controller returned NaN or inf at step {t}; nothing was sent to the robot")
            a = torch.clamp(a, lo, hi)
            try:
                obs = robot.step(a)
            except Exception as exc:
                raise CaseFailure(f"robot step {t} failed: {type(exc).__name__}: {exc}") from exc
            o = _to_numpy(obs)
            if not np.isfinite(o).all():
                raise CaseFailure(f"robot returned NaN or inf at step {t}")
            tip = o[0, 0]
            tip_log[t] = tip
            t_ns = (t + 1) * dt_ns
            msg: dict[str, Any] = {
                "t": t_ns / 1e9,
                "step": t,
                "target": target.tolist(),
                "tip": tip.tolist(),
                "actuation": _to_numpy(a)[0].tolist(),
                "error_mm": float(np.linalg.norm(tip - target) * MM_PER_M),
                "error_xyz_mm": ((tip - target) * MM_PER_M).tolist(),
            }
            if mid_index is not None:
                msg["mid"] = o[0, mid_index].tolist()
                log.write("/mid_pose", t_ns, _pose(t_ns, o[0, mid_index]))
            log.write("/step" if t >= trajectory.n_lead_in else "/lead_in", t_ns, msg)
            log.write("/target_pose", t_ns, _pose(t_ns, target))
            log.write("/tip_pose", t_ns, _pose(t_ns, tip))

    scored = slice(trajectory.n_lead_in, n)
    return n - trajectory.n_lead_in, metrics.summarize(targets[scored], tip_log[scored])


def _pose(t_ns: int, xyz: np.ndarray) -> dict[str, Any]:
    from harness.recording import pose_in_frame

    return pose_in_frame(t_ns, xyz)


def environment() -> dict[str, Any]:
    """``env.json``: versions, git commit, platform."""
    from importlib import metadata as md

    from harness import __version__

    def ver(dist: str) -> str | None:
        try:
            return md.version(dist)
        except md.PackageNotFoundError:
            return None

    commit = None
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(
            ["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=False
        )
        commit = out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "harness": __version__,
        "git_commit": commit,
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor(),
        "packages": {d: ver(d) for d in ("torch", "torchrl", "tensordict", "gymnasium", "numpy", "pandas", "mcap")},
        "plugins": [
            {"name": p.name, "distribution": p.distribution, "version": p.version} for p in plugins.registry().loaded
        ],
        "command": sys.argv,
        "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    }


def default_run_dir(suite: str, controller: str, robot: str, root: Path = Path("runs")) -> Path:
    """``runs/<suite>/<controller>--<robot>/<UTC timestamp>/`` (a suffix if it exists)."""
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    base = root / _safe(suite) / f"{_safe(controller)}--{_safe(robot)}" / stamp
    p, i = base, 1
    while p.exists():
        p = base.with_name(f"{stamp}-{i}")
        i += 1
    return p


def _safe(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._@-]+", "_", text)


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


def check_compatible(controller_name: str, controller: Controller, robot_name: str) -> None:
    """Refuse a controller that needs a robot capability this robot lacks."""
    caps = set(plugins.get_robot(robot_name).capabilities)
    missing = [c for c in getattr(controller, "requires", ()) if c not in caps]
    if missing:
        raise UserError(
            f"controller {controller_name} needs a robot with {', '.join(missing)}; {robot_name} has none "
            f"(its capabilities: {', '.join(sorted(caps)) or 'none'})"
        )


def _ensure(
    request: RunRequest,
    controller: Controller,
    spec: RobotSpec,
    robot_factory: Callable[[], Robot],
    echo: Callable[[str], None],
    progress: bool,
) -> Path | None:
    """``training.ensure`` as a run calls it: the first seed trains."""
    from harness import training

    return training.ensure(
        controller,
        request.controller,
        request.controller_config,
        spec,
        training_factory(request.robot, spec, robot_factory, echo),
        seed=request.resolved_seeds()[0],
        allow_train=request.train,
        allow_hardware=request.train_on_hardware,
        log=echo,
        progress=progress,
    )


def training_key(request: RunRequest) -> str | None:
    """The artifact-cache key of what ``run(request)`` trains, or None when its
    controller trains nothing; builds the robot and controller but trains nothing."""
    from harness import training

    robot, _ = make_robot(request.robot, request.robot_config)
    try:
        spec = robot.spec
        controller = make_controller(request.controller, request.controller_config, spec)
        check_compatible(request.controller, controller, request.robot)
    finally:
        robot.close()
    if not training.is_trainable(controller):
        return None
    return training.artifact_key(request.controller, request.controller_config, spec, request.resolved_seeds()[0])


def ensure_trained(request: RunRequest, *, echo: Callable[[str], None] = print, progress: bool = True) -> Path | None:
    """Train (or find in the cache) the artifact ``run(request)`` uses, without running
    the suite; None when its controller trains nothing."""
    robot, robot_factory = make_robot(request.robot, request.robot_config)
    try:
        spec = robot.spec
        controller = make_controller(request.controller, request.controller_config, spec)
        check_compatible(request.controller, controller, request.robot)
        return _ensure(request, controller, spec, robot_factory, echo, progress)
    finally:
        robot.close()


def run(
    request: RunRequest,
    out_dir: Path | None = None,
    *,
    echo: Callable[[str], None] = print,
    progress: bool = True,
) -> tuple[Path, list[CaseResult]]:
    """Run a suite end to end and write the run directory; return it and the results."""
    import torch

    torch.set_num_threads(1)  # batch-1 loops of small ops: more threads only add overhead
    suite = request.suite
    seeds, scenario_names = request.resolved_seeds(), request.resolved_scenarios()
    scenarios = [Scenario.parse(s) for s in scenario_names]

    robot, robot_factory = make_robot(request.robot, request.robot_config)
    try:
        spec: RobotSpec = robot.spec
        unsupported = [s.name for s in scenarios if not spec.supports(s)]
        if unsupported:
            raise UserError(
                f"robot {request.robot} does not support scenario {', '.join(unsupported)}; "
                f"it supports: {', '.join(spec.scenarios)}"
            )
        controller = make_controller(request.controller, request.controller_config, spec)
        check_compatible(request.controller, controller, request.robot)

        # Build every trajectory first: a bad one is refused before anything runs.
        sampler = getattr(robot, "sample_reachable", None)
        plan = []
        for case in suite.cases:
            for seed in seeds:
                tseed = case.trajectory_seed if case.trajectory_seed is not None else seed
                traj = trajs.build(
                    case.trajectory, spec, case.params, seed=tseed, sampler=sampler, lead_in_s=suite.lead_in_s
                )
                for scenario in scenarios:
                    plan.append((case, seed, scenario, traj))

        run_dir = out_dir or default_run_dir(suite.name, request.controller, request.robot)
        if (run_dir / "results.csv").exists():
            raise UserError(f"{run_dir} already holds a run; choose another --out (nothing was overwritten)")

        artifact = _ensure(request, controller, spec, robot_factory, echo, progress)

        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "cases").mkdir(exist_ok=True)
        config = request.to_config()
        if artifact is not None:
            config["run"]["artifact"] = str(artifact)  # the trained controller used (learning curves live there)
        _atomic.write_text(run_dir / "config.toml", tomlw.dumps(config))
        _atomic.write_text(run_dir / "env.json", json.dumps(environment(), indent=2) + "\n")
        writer = ResultsWriter(run_dir, f"{suite.name}: {request.controller} on {request.robot}")

        # In a log every finished case gets its own line; on a terminal the bar redraws.
        bar = Progress(len(plan), f"{suite.name}", enabled=progress, log_every_s=0.0)
        for i, (case, seed, scenario, traj) in enumerate(plan, start=1):
            log_name = f"{i:03d}-{_safe(case.name)}-{_safe(scenario.name)}-s{seed}.mcap"
            result = CaseResult(
                suite=suite.name,
                trajectory=case.name,
                scenario=scenario.name,
                seed=seed,
                controller=request.controller,
                robot=request.robot,
                log=f"cases/{log_name}",
            )
            meta = {
                "case": {
                    "suite": suite.name,
                    "trajectory": case.name,
                    "trajectory_id": case.trajectory,
                    "params": json.dumps(case.params),
                    "scenario": scenario.name,
                    "seed": str(seed),
                    "controller": request.controller,
                    "robot": request.robot,
                    "n_lead_in": str(traj.n_lead_in),
                },
                "robot_spec": {"json": json.dumps(spec.to_dict())},
            }
            t0 = time.monotonic()
            try:
                steps, m = run_case(
                    robot,
                    controller,
                    traj,
                    seed=seed,
                    scenario=scenario,
                    log_path=run_dir / "cases" / log_name,
                    metadata=meta,
                )
                result.steps, result.metrics = steps, m
            except CaseFailure as exc:
                result.status, result.error = "failed", str(exc)
                partial = run_dir / "cases" / (log_name + ".part")
                result.log = f"cases/{partial.name}" if partial.exists() else ""
            writer.add(result)
            took = time.monotonic() - t0
            if result.ok:
                line = (
                    f"{case.name} / {scenario.name} / seed {seed}: {result.metrics['e_mean_mm']:.2f} ± "
                    f"{result.metrics['e_std_mm']:.2f} mm ({took:.1f} s)"
                )
            else:
                line = f"{case.name} / {scenario.name} / seed {seed}: FAILED: {result.error}"
            bar.update(1, info=line)
        bar.close()
        return run_dir, writer.results
    finally:
        robot.close()
