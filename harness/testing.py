"""A conformance kit for plugin authors, in the style of gymnasium's ``check_env``.

Run it in your plugin's tests::

    from harness.testing import check_robot, check_controller, check_trajectory
    check_robot(MyRobot())
    check_controller(MyController(), MyRobot().spec)

or from the command line on anything installed: ``harness plugins check NAME ...``. Each
``check_*`` raises :class:`ConformanceError` listing what to fix; ``robot_findings`` and
friends return the findings one by one (what ``harness plugins check`` prints).

What is checked:

- a robot: its spec; reset (shape, finite, at ``spec.rest_position``); ``steps`` steps
  unbatched and batched (shape, finite, inside the workspace box, the same numbers for the
  same seed); every scenario family it declares, a plugin's too, by playing the family's
  ``example`` (``ScenarioFamilyRecord``); the capabilities its record declares; refusal of
  actuations with a wrong shape or NaN (``ValueError``); ``close()``.
- a controller: shapes and finite outputs along a circle, the same actions for the same
  seed, observations fed back as if tracked perfectly. One written to an older form of
  the contract is adapted as a run adapts it, with a ``PluginDeprecationWarning``.
- a trajectory: shape ``(N, 3)``, finite, inside the robot's workspace, the same points
  for the same seed.
- a scenario family (contract 1.9): its ``example`` is an id of it and of no other
  family; given a robot, the robot declares it and plays the example.
- a metric (contract 1.9): on a known case it returns every column it declares, each a
  finite number, the same for the same input; its columns clash with no other metric's.
- a sweep executor (contract 1.9): its factory builds it from ``workers=1`` (and
  ``address=None``) into something with ``describe``, ``start``, ``stop`` and ``run``
  (nothing is started).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from harness._arrays import to_numpy
from harness.errors import UserError
from harness.interfaces import Controller, Robot, SamplesReachable, StaticInverse, UnreportedMeta, adapt_legacy
from harness.spec import LEGACY_FAMILIES, NOMINAL, RobotSpec, Scenario, builtin_scenario_families, scenario_families

SCENARIO_EXAMPLES = {r.name: r.example for r in builtin_scenario_families()}
"""The built-in families' examples. The kit plays the example of every family a robot
declares, a plugin's too, from the registry (``harness.spec.scenario_families()``)."""


class ConformanceError(AssertionError):
    """A plugin breaks the harness's interface contract."""


class _Finding(Exception):
    pass


def _require(cond: bool, msg: str) -> None:
    if not cond:
        raise _Finding(msg)


def _collect(checks: list[Callable[[], None]]) -> list[str]:
    """Run each check; the findings, one per failed check (a crash is a finding too)."""
    out = []
    for check in checks:
        try:
            check()
        except _Finding as f:
            out.append(str(f))
        except Exception as exc:  # its message on one line: `harness plugins check` prints one per finding
            why = " ".join(str(exc).split())
            out.append(f"{check.__name__.strip('_').replace('_', ' ')}: raised {type(exc).__name__}: {why}")
    return out


def _raise(findings: list[str]) -> None:
    if findings:
        raise ConformanceError("; ".join(findings))


def _actuations(spec: RobotSpec, n: int, batch: int, seed: int) -> list[Any]:
    import torch

    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor(spec.actuation_low, dtype=torch.float64)
    hi = torch.tensor(spec.actuation_high, dtype=torch.float64)
    return [lo + (hi - lo) * torch.rand(batch, spec.n_actuators, generator=g, dtype=torch.float64) for _ in range(n)]


# --------------------------------------------------------------------------- robots


class _RobotChecks:
    """The checks of ``robot_findings``, one method each (each raises ``_Finding``)."""

    def __init__(self, robot: Robot, spec: RobotSpec, steps: int, batch_size: int, rest_tolerance_m: float) -> None:
        self.robot, self.spec, self.steps = robot, spec, steps
        self.batch_size, self.rest_tolerance_m = batch_size, rest_tolerance_m

    def rollout(self, seed: int, batch: int, scenario: Scenario = NOMINAL, n: int | None = None) -> np.ndarray:
        spec, p = self.spec, self.spec.n_points
        self.robot.reset(seed=seed, scenario=scenario, batch_size=batch)
        out = []
        for t, a in enumerate(_actuations(spec, self.steps if n is None else n, batch, seed=1234)):
            ob = to_numpy(self.robot.step(a))
            _require(ob.shape == (batch, p, 3), f"step {t} returned shape {ob.shape}, expected ({batch}, {p}, 3)")
            _require(bool(np.isfinite(ob).all()), f"step {t} returned NaN or inf for an actuation inside the bounds")
            out.append(ob)
        return np.stack(out)

    def reset_at_rest(self) -> None:
        p = self.spec.n_points
        o = to_numpy(self.robot.reset(seed=0, scenario=NOMINAL, batch_size=1))
        _require(o.shape == (1, p, 3), f"reset returned shape {o.shape}, expected (1, {p}, 3)")
        _require(bool(np.isfinite(o).all()), "reset returned NaN or inf")
        err = float(np.linalg.norm(o[0, 0] - np.asarray(self.spec.rest_position)))
        _require(
            err <= self.rest_tolerance_m,
            f"after reset the tip is {err * 1000:.1f} mm from spec.rest_position; the spec must say where rest is",
        )

    def seeded_and_inside(self) -> None:
        first, second = self.rollout(7, 1), self.rollout(7, 1)
        same = np.array_equal(first, second)
        _require(same, f"the same seed and actuations gave different observations ({self.steps} steps)")
        lo = np.asarray(self.spec.workspace_low) - 1e-3
        hi = np.asarray(self.spec.workspace_high) + 1e-3
        tips = first[:, :, 0, :].reshape(-1, 3)
        _require(
            bool(np.all((tips >= lo) & (tips <= hi))),
            "the tip left spec.workspace_low/high under actuations inside the bounds; enlarge the workspace box",
        )

    def batched(self) -> None:
        if self.spec.hardware:
            return  # a real arm runs one episode at a time
        out = self.rollout(7, self.batch_size)
        _require(out.shape[1] == self.batch_size, "a batched rollout lost its batch dimension")

    def declared_scenarios(self) -> None:
        """Play the example of each family the spec declares (the registry's records: a
        plugin's family too); one finding naming every example that failed."""
        families = scenario_families()
        problems = []
        for family in self.spec.scenarios:
            record = families.get(family)
            if record is None:
                problems.append(f"no scenario family {family!r} is registered (known: {', '.join(families)})")
                continue
            if family in LEGACY_FAMILIES:
                continue  # added to SCENARIO_FAMILIES by an older plugin: no example to play
            under = f"under scenario {record.example} (family {family})"
            try:
                self.rollout(3, 1, Scenario.parse(record.example), n=max(10, self.steps // 4))
            except _Finding as f:
                problems.append(f"{f} {under}")
            except Exception as exc:
                problems.append(f"raised {type(exc).__name__}: {' '.join(str(exc).split())} {under}")
        _require(not problems, "declared scenarios: " + "; ".join(problems))

    def closes(self) -> None:
        self.robot.close()
        self.robot.close()  # twice is allowed: the harness closes in every finally


def robot_findings(
    robot: Robot,
    *,
    steps: int = 200,
    batch_size: int = 3,
    rest_tolerance_m: float = 0.005,
    capabilities: tuple[str, ...] = (),
    scenarios: bool = True,
) -> list[str]:
    """Everything wrong with ``robot`` (see the module docstring); empty when it conforms.

    ``capabilities`` are the tags its record declares (their methods are exercised)."""
    if not isinstance(robot, Robot):
        return [f"{type(robot).__name__} is not a harness.Robot"]
    spec = getattr(robot, "spec", None)
    if not isinstance(spec, RobotSpec):
        return ["robot.spec must be a harness.RobotSpec"]
    c = _RobotChecks(robot, spec, steps, batch_size, rest_tolerance_m)

    def declared_capabilities() -> None:
        _check_capabilities(robot, spec, capabilities)

    def refuses_bad_actuations() -> None:
        _refuses_bad_actuations(robot, spec)

    checks = [c.reset_at_rest, c.seeded_and_inside, c.batched] + ([c.declared_scenarios] if scenarios else [])
    return _collect([*checks, declared_capabilities, refuses_bad_actuations]) + _collect([c.closes])


def _check_capabilities(robot: Robot, spec: RobotSpec, capabilities: tuple[str, ...]) -> None:
    rng = np.random.default_rng(0)
    reach = None
    if "sample_reachable" in capabilities:
        _require(isinstance(robot, SamplesReachable), "capability sample_reachable declared, no sample_reachable()")
        reach = np.asarray(robot.sample_reachable(8, rng), dtype=np.float64)  # type: ignore[union-attr]
        ok = reach.shape == (8, 3) and bool(np.isfinite(reach).all())
        _require(ok, "sample_reachable must return (n, 3) finite points")
        lo, hi = np.asarray(spec.workspace_low), np.asarray(spec.workspace_high)
        _require(bool(np.all((reach >= lo) & (reach <= hi))), "sample_reachable returned points outside the workspace")
    if "static_inverse" in capabilities:
        _require(isinstance(robot, StaticInverse), "capability static_inverse declared, no static_inverse()")
        points = reach if reach is not None else np.asarray(spec.rest_position, dtype=np.float64)[None, :]
        u = to_numpy(robot.static_inverse(points))  # type: ignore[union-attr]
        k = spec.n_actuators
        _require(u.shape == (len(points), k), f"static_inverse returned shape {u.shape}, expected ({len(points)}, {k})")
        lo_u, hi_u = np.asarray(spec.actuation_low), np.asarray(spec.actuation_high)
        inside = bool(np.isfinite(u).all() and np.all((u >= lo_u - 1e-9) & (u <= hi_u + 1e-9)))
        _require(inside, "static_inverse returned actuations outside the bounds or NaN")


def _refuses_bad_actuations(robot: Robot, spec: RobotSpec) -> None:
    import torch

    robot.reset(seed=0, scenario=NOMINAL, batch_size=1)
    k = spec.n_actuators
    for bad, what in (
        (torch.zeros(1, k + 1, dtype=torch.float64), "a wrong shape"),
        (torch.full((1, k), float("nan"), dtype=torch.float64), "NaN"),
    ):
        try:
            robot.step(bad)
        except ValueError:
            continue
        except Exception as exc:
            raise _Finding(
                f"step raised {type(exc).__name__} for an actuation with {what}; it must raise ValueError"
            ) from None
        raise _Finding(f"step accepted an actuation with {what}; it must raise ValueError")


def check_robot(robot: Robot, **kw: Any) -> None:
    """Raise ``ConformanceError`` unless ``robot`` conforms (``robot_findings`` for the options)."""
    _raise(robot_findings(robot, **kw))


# --------------------------------------------------------------------------- controllers


def controller_findings(controller: Controller, spec: RobotSpec, *, trajectory: np.ndarray | None = None) -> list[str]:
    """Everything wrong with ``controller`` playing a short circle (or ``trajectory``) on ``spec``."""
    import torch

    from harness import trajectories

    if not isinstance(controller, Controller):
        return [f"{type(controller).__name__} is not a harness.Controller"]
    # An instance made in a plugin's own tests, not from its record: adapted the same way.
    adapt_legacy(controller, "controller", plugin=None, label=f"controller {type(controller).__name__}")
    if trajectory is None:
        trajectory = trajectories.circle(spec, laps=1, points_per_lap=20)
    traj = np.asarray(trajectory, dtype=np.float64)
    rest = torch.tensor(spec.rest_position, dtype=torch.float64)

    def play(seed: int) -> np.ndarray:
        controller.reset(spec, traj.copy(), seed, n_lead_in=0)
        obs = rest.repeat(1, spec.n_points, 1)
        out = []
        for t in range(len(traj)):
            a = to_numpy(controller.act(obs, torch.as_tensor(traj[t][None, :], dtype=torch.float64)))
            k = spec.n_actuators
            _require(a.shape == (1, k), f"act returned shape {a.shape} at step {t}, expected (1, {k})")
            _require(bool(np.isfinite(a).all()), f"act returned NaN or inf at step {t}")
            out.append(a)
            # Feed back the target as if tracked perfectly: closed-loop controllers see motion.
            obs = torch.as_tensor(traj[t], dtype=torch.float64).repeat(1, spec.n_points, 1)
        return np.concatenate(out)

    def seeded() -> None:
        a1, a2 = play(3), play(3)
        _require(np.array_equal(a1, a2), "the same seed, trajectory and observations gave different actuations")

    return _collect([seeded])


def check_controller(controller: Controller, spec: RobotSpec, *, trajectory: np.ndarray | None = None) -> None:
    """Raise ``ConformanceError`` unless ``controller`` conforms on ``spec``."""
    _raise(controller_findings(controller, spec, trajectory=trajectory))


# --------------------------------------------------------------------------- trajectories


def trajectory_findings(name: str, spec: RobotSpec, params: dict[str, Any] | None = None) -> list[str]:
    """Everything wrong with trajectory ``name`` built for ``spec`` (default parameters)."""
    from harness import trajectories

    def builds() -> None:
        a = trajectories.build(name, spec, params, seed=0, lead_in_s=0.0).points
        b = trajectories.build(name, spec, params, seed=0, lead_in_s=0.0).points
        _require(np.array_equal(a, b), "the same seed gave different points")

    return _collect([builds])


def check_trajectory(name: str, spec: RobotSpec, params: dict[str, Any] | None = None) -> None:
    """Raise ``ConformanceError`` unless trajectory ``name`` builds for ``spec``."""
    _raise(trajectory_findings(name, spec, params))


# --------------------------------------------------------------------------- contract 1.9's kinds


def scenario_family_findings(name: str, robot: Robot | None = None, *, steps: int = 200) -> list[str]:
    """Everything wrong with the registered scenario family ``name``: its ``example`` must
    be an id of it and of no other family (``Scenario.parse``); with ``robot``, the robot
    must declare the family and play the example (``steps`` steps, as ``robot_findings``
    plays it)."""
    from harness import plugins

    record: Any = plugins.registry().get("scenario", name)

    def parses() -> None:
        got = Scenario.parse(record.example)
        _require(got.family == name, f"its example {got.name!r} parses as family {got.family!r}")

    def plays() -> None:
        if robot is None:
            return
        spec: Any = getattr(robot, "spec", None)
        _require(isinstance(spec, RobotSpec), "robot.spec must be a harness.RobotSpec")
        declared = ", ".join(spec.scenarios)
        _require(name in spec.scenarios, f"robot {spec.name} does not declare it (spec.scenarios: {declared})")
        try:
            _RobotChecks(robot, spec, steps, 1, 0.0).rollout(
                3, 1, Scenario.parse(record.example), n=max(10, steps // 4)
            )
        except _Finding as f:
            raise _Finding(f"{spec.name} under scenario {record.example}: {f}") from None

    return _collect([parses, plays])


def check_scenario_family(name: str, robot: Robot | None = None, **kw: Any) -> None:
    """Raise ``ConformanceError`` unless scenario family ``name`` conforms (on ``robot``)."""
    _raise(scenario_family_findings(name, robot, **kw))


def _known_case() -> tuple[np.ndarray, np.ndarray]:
    """A metric's test case: 40 targets on a 2 cm circle, the tip 1 mm off in x and
    lagging by one step (metres)."""
    t = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    target = np.stack([0.02 * np.cos(t), 0.02 * np.sin(t), np.full_like(t, -0.2)], axis=1)
    actual = np.roll(target, 1, axis=0) + np.array([0.001, 0.0, 0.0])
    return target, actual


def metric_findings(name: str) -> list[str]:
    """Everything wrong with the registered metric ``name``: on a known case (a circle, the
    tip off and late) it returns every column it declares, each a finite number, the same
    twice; no other metric writes one of its columns."""
    from harness import metrics, plugins

    record: Any = plugins.registry().get("metric", name)

    def columns_are_its_own() -> None:
        reserved = [c for c in record.columns if c in metrics._RESERVED]
        _require(not reserved, f"column {', '.join(map(repr, reserved))} is one of results.csv's own; rename it")
        others = {c: r for r in plugins.registry().records("metric").values() if r.name != name for c in r.columns}
        clash = [f"{c!r} (metric {others[c].name!r}, plugin {others[c].plugin})" for c in record.columns if c in others]
        _require(not clash, f"another metric writes column {', '.join(clash)}")

    def measures() -> None:
        fn = plugins._load(record, "factory", record.factory)
        _require(callable(fn), f"its factory {record.factory!r} is not a function")
        target, actual = _known_case()
        first, problem = metrics._values(record, fn(target.copy(), actual.copy()))
        _require(problem is None, str(problem).removeprefix(f"{metrics._where(record)} "))
        again, _ = metrics._values(record, fn(target.copy(), actual.copy()))
        _require(first == again, "the same targets and tips gave different numbers")

    return _collect([columns_are_its_own, measures])


def check_metric(name: str) -> None:
    """Raise ``ConformanceError`` unless metric ``name`` conforms."""
    _raise(metric_findings(name))


_EXECUTOR_METHODS = ("describe", "start", "stop", "run")


def executor_findings(name: str) -> list[str]:
    """Everything wrong with the registered sweep executor ``name``: its factory builds it
    from ``workers=1`` (and ``address=None`` with the capability ``address``), and it has
    ``describe()`` (a text), ``start(env)``, ``stop()`` and ``run(units, echo)``. Nothing is
    started or run."""
    from harness import plugins

    record = plugins.registry().get("executor", name)

    def builds() -> None:
        try:
            executor = plugins.build_executor(record, 1)
        except plugins.PluginError as exc:
            raise _Finding(str(exc).removeprefix(f"executor {name!r} (plugin {record.plugin or '?'}): ")) from None
        missing = [m for m in _EXECUTOR_METHODS if not callable(getattr(executor, m, None))]
        _require(not missing, f"{type(executor).__name__} has no {', '.join(f'{m}()' for m in missing)}")
        text = executor.describe()
        _require(isinstance(text, str) and bool(text.strip()), f"describe() returned {text!r}, not a few words")

    return _collect([builds])


def check_executor(name: str) -> None:
    """Raise ``ConformanceError`` unless sweep executor ``name`` conforms."""
    _raise(executor_findings(name))


# --------------------------------------------------------------------------- any installed plugin


def default_robot() -> str:
    """The robot a check plays on when none is named: the installed robot record tagged
    ``default`` (the first by name if several are), or a ``UserError`` asking for one."""
    from harness import plugins

    robots = plugins.registry().records("robot")
    tagged = sorted(name for name, record in robots.items() if "default" in record.capabilities)
    if not tagged:
        raise UserError(
            f"no installed robot is tagged 'default': name the robot to check on (--robot; installed: "
            f"{', '.join(sorted(robots)) or 'none'})"
        )
    return tagged[0]


def plugin_findings(
    name: str,
    *,
    robot: str = "",
    settings: dict[str, Any] | None = None,
    robot_settings: dict[str, Any] | None = None,
    data: str = "",
    train: bool = False,
    steps: int = 200,
) -> list[tuple[str, str]]:
    """``(plugin, finding)`` for every plugin called ``name`` (what ``harness plugins check``
    prints): a robot is built and checked; a controller plays on ``robot`` (a trainable one
    needs a cached artifact, or ``train``); a model is fitted on the dataset ``data`` and
    saved and loaded; a trajectory is built for ``robot``; a scenario family's example is
    parsed, and played on ``robot`` when one is named; a metric measures a known case; a
    sweep executor is built. Without ``robot``, what needs one plays on the robot tagged
    ``default`` (:func:`default_robot`)."""
    from harness import plugins, runner

    records = plugins.find(name)
    # What the user typed is bad input, not a plugin's finding: an unknown robot, robot
    # settings it refuses, or --set settings the checked plugin's schema refuses end the
    # check with one UserError before anything runs.
    needs_robot = {r.kind for r in records} - {"robot", "metric", "executor"} - ({"scenario"} if not robot else set())
    if needs_robot:
        runner.make_robot(robot or default_robot(), robot_settings or {})[0].close()
    for record in records:
        try:
            schema = record.load_settings() if record.kind in ("robot", "controller", "model") else None
        except plugins.PluginError:
            continue  # a settings class that does not import: the plugin's finding, below
        if schema is not None:
            mine = {**(robot_settings or {}), **(settings or {})} if record.kind == "robot" else settings or {}
            schema.from_config(mine, owner=f"{record.kind} {record.name}")
    out: list[tuple[str, str]] = []
    for record in records:
        label = f"{record.kind} {record.name}"
        try:
            found = _record_findings(record, robot, settings or {}, robot_settings or {}, data, train, steps)
        except Exception as exc:  # a plugin that cannot even be built: that is the finding
            found = [f"{type(exc).__name__}: {exc}"]
        out += [(label, f) for f in found]
    return out


def _record_findings(
    record: Any, robot: str, settings: dict, robot_settings: dict, data: str, train: bool, steps: int
) -> list[str]:
    from harness import plugins, runner

    if record.kind == "robot":
        built = plugins.instantiate(record, {**robot_settings, **settings})
        return robot_findings(built, steps=steps, capabilities=tuple(record.capabilities))
    if record.kind == "metric":
        return metric_findings(record.name)
    if record.kind == "executor":
        return executor_findings(record.name)
    if record.kind == "scenario":
        if not robot:
            return scenario_family_findings(record.name)
        played, _ = runner.make_robot(robot, robot_settings)
        try:
            return scenario_family_findings(record.name, played, steps=steps)
        finally:
            played.close()
    target, _ = runner.make_robot(robot or default_robot(), robot_settings)
    spec = target.spec
    target.close()
    if record.kind == "suite":
        return _suite_findings(record.name, spec)
    if record.kind == "trajectory":
        return trajectory_findings(record.name, spec, settings)
    if record.kind == "model":
        return _model_findings(record, settings, data)
    return _controller_findings_trained(record.name, settings, robot or default_robot(), robot_settings, spec, train)


def _suite_findings(name: str, spec: RobotSpec) -> list[str]:
    """Every case of suite ``name`` built for ``spec`` (a case that does not build is a finding)."""
    from harness import suite, trajectories
    from harness.spec import Scenario

    s = suite.load(name)
    out = []
    unsupported = [sc for sc in s.scenarios if not spec.supports(Scenario.parse(sc))]
    if unsupported:  # `harness run suite` would refuse it on this robot
        supported = ", ".join(spec.scenarios)
        out.append(f"scenario {', '.join(unsupported)} not supported by {spec.name} (it supports {supported})")
    for case in s.cases:
        try:
            trajectories.build(case.trajectory, spec, case.params, seed=s.seeds[0], lead_in_s=s.lead_in_s)
        except UserError as exc:
            out.append(f"case {case.name!r} on {spec.name}: {exc}")
    return out


def _controller_findings_trained(
    name: str, settings: dict, robot: str, robot_settings: dict, spec: RobotSpec, train: bool
) -> list[str]:
    from harness import runner, training
    from harness.artifacts import Cache

    controller = runner.make_controller(name, settings, spec)
    runner.check_compatible(name, controller, robot)
    if training.is_trainable(controller):
        key = training.artifact_key(name, settings, spec, 0)
        if not train and Cache().get(key) is None:
            return [f"not trained for {robot}: pass --train to train it (seed 0) and check how it acts"]
        _, factory = runner.make_robot(robot, robot_settings)
        robots = runner.training_factory(robot, spec, factory)
        training.ensure(controller, name, settings, spec, robots, log=lambda m: None)
    return controller_findings(controller, spec)


def _model_findings(record: Any, settings: dict, data: str) -> list[str]:
    import tempfile
    from pathlib import Path

    from harness import datasets, plugins
    from harness.interfaces import check_model_meta

    if not data:
        return ["a model is checked on a dataset: pass --data FILE.mcap (see 'harness collect')"]
    model = plugins.instantiate(record, settings)
    found = _collect([lambda: model.fit(datasets.load(data), progress=False)])
    if found:
        return found
    try:
        check_model_meta(model, record.name)
    except Exception as exc:
        return [str(exc)]
    with tempfile.TemporaryDirectory() as tmp:
        model.save(Path(tmp) / "m")
        again = type(model).load(Path(tmp) / "m")
    if isinstance(model.meta, UnreportedMeta):  # no held-out errors to compare (contract 1.2 and earlier)
        ok = isinstance(again, type(model))
        return [] if ok else [f"load() returned {type(again).__name__}, not a {type(model).__name__}"]
    _same = getattr(again, "meta", {}).get("test") == model.meta.get("test")
    return [] if _same else ["load() does not give back the saved model (its meta['test'] differs)"]
