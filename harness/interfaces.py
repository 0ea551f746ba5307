"""The three plugin interfaces: Robot, Controller, Model.

Each is a small base class; its docstring says what a subclass must provide. Arrays are
torch tensors (imported lazily: this module itself stays light so that plugin listing
never imports torch). Shapes are batched: actuations ``(B, k)``, observations
``(B, n_points, 3)`` in metres in the robot's base frame, with the tip first.

The older forms of the contract that plugins may still follow (``LEGACY_FORMS``) are
adapted by ``adapt_legacy`` where a plugin is built, with a ``PluginDeprecationWarning``.
"""

from __future__ import annotations

import abc
import inspect
import sys
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, runtime_checkable

from harness.spec import NOMINAL, RobotSpec, Scenario

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
    import torch

_T = TypeVar("_T")


class Robot:
    """Something that takes actuations and returns tracked 3D points.

    A subclass must set ``spec`` (a :class:`RobotSpec`) and implement ``_reset`` and
    ``_step``; the public ``reset``/``step`` check shapes around them (as torchrl's
    ``EnvBase`` does), so every robot fails the same way on bad input.

    - ``reset(seed, scenario, batch_size) -> obs``: start ``batch_size`` independent
      copies from rest; the same seed must give the same numbers.
    - ``step(actuation) -> obs``: apply ``actuation`` of shape ``(B, k)`` (device units,
      already inside the bounds) for one control period ``1 / spec.control_rate_hz``.
    - ``close()``: leave the robot safe (vent the chambers, release the port). It is
      always called, also after an error.

    Optional capabilities, each a method and a tag in the robot's record
    (``RobotRecord(capabilities=(...))``); a record that declares one the class lacks is
    refused when the robot is built (``ROBOT_CAPABILITIES``):

    - ``static_inverse`` (:class:`StaticInverse`): the exact actuation that holds each
      tip point ``(M, 3)`` in static equilibrium (used by the ``static-inverse`` controller).
    - ``sample_reachable`` (:class:`SamplesReachable`): ``n`` tip positions the robot can
      reach, so random trajectories are drawn inside the true task space, not its box.
    - ``steady_state`` (:class:`SteadyState`): the points held at rest under each
      actuation row (used to scale observations of the tracking environments).
    - ``real_time`` (:class:`RealTime`, contract 1.6): a robot on the wall clock (a real
      arm): extra log channels, the end of a case (vent), a timing summary, exclusive access.
    - ``rollout`` (:class:`Rollout`, contract 1.7): from its current state, predict what
      ``B`` candidate actuation sequences would make it read, without changing it (used by
      the ``oracle`` reference controller, which plans on the robot itself).

    Free-form tags need no method: ``learned`` (a learned simulator; its spec names the
    arm it imitates, and controllers for it train on that arm).

    ``describe()`` returns measured calibration numbers for ``harness robots describe``
    (nothing by default).
    """

    spec: RobotSpec
    batch_size: int = 1

    def reset(self, seed: int = 0, scenario: Scenario | str = NOMINAL, batch_size: int = 1) -> torch.Tensor:
        """Start a new episode and return the first observation ``(B, n_points, 3)``;
        ``scenario`` is a :class:`~harness.Scenario` or its id (``"payload-25g"``)."""
        if isinstance(scenario, str):
            scenario = Scenario.parse(scenario)
        if batch_size < 1:
            raise ValueError("batch_size must be at least 1")
        if self.spec.hardware and batch_size != 1:
            raise ValueError("hardware robots have batch_size 1")
        if not self.spec.supports(scenario):
            raise ValueError(f"robot {self.spec.name} does not support scenario {scenario.name}")
        self.batch_size = batch_size
        obs = self._reset(int(seed), scenario, batch_size)
        self._check_obs(obs)
        return obs

    def step(self, actuation: torch.Tensor) -> torch.Tensor:
        """Apply one actuation row per batch element and return the next observation."""
        import torch

        if not isinstance(actuation, torch.Tensor):
            actuation = torch.as_tensor(actuation)
        expected = (self.batch_size, self.spec.n_actuators)
        if tuple(actuation.shape) != expected:
            raise ValueError(f"actuation has shape {tuple(actuation.shape)}, expected {expected}")
        if not bool(torch.isfinite(actuation).all()):
            raise ValueError("actuation holds NaN or inf; nothing was sent to the robot")
        obs = self._step(actuation)
        self._check_obs(obs)
        return obs

    def close(self) -> None:
        """Leave the robot safe; the default has nothing to release."""

    def describe(self) -> dict[str, float | str]:
        """Measured calibration numbers (``harness robots describe``), name -> number or
        text; none by default."""
        return {}

    def _check_obs(self, obs: object) -> None:
        expected = (self.batch_size, self.spec.n_points, 3)
        if tuple(getattr(obs, "shape", ())) != expected:
            raise ValueError(
                f"robot {self.spec.name} returned an observation of shape "
                f"{tuple(getattr(obs, 'shape', ()))}, expected {expected}"
            )

    def _reset(self, seed: int, scenario: Scenario, batch_size: int) -> torch.Tensor:
        raise NotImplementedError

    def _step(self, actuation: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def __enter__(self) -> Robot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@runtime_checkable
class StaticInverse(Protocol):
    """Capability ``static_inverse``: ``static_inverse(points (M, 3)) -> (M, k)`` device units."""

    def static_inverse(self, points: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor: ...


@runtime_checkable
class SamplesReachable(Protocol):
    """Capability ``sample_reachable``: ``sample_reachable(n, generator) -> (n, 3)`` tip
    positions in metres, drawn with the given ``numpy.random.Generator``."""

    def sample_reachable(self, n: int, generator: np.random.Generator) -> np.ndarray: ...


@runtime_checkable
class SteadyState(Protocol):
    """Capability ``steady_state``: ``steady_state(actuation (B, k)) -> (B, n_points, 3)``."""

    def steady_state(self, actuation: np.ndarray) -> np.ndarray | torch.Tensor: ...


@runtime_checkable
class RealTime(Protocol):
    """Capability ``real_time``: a robot that runs against the wall clock (a real arm).

    The runner asks it, and nothing else, what a case on such a robot needs beyond
    ``reset`` and ``step``:

    - ``log_channels()``: extra channels of the case's MCAP log, ``{topic: (schema name,
      JSON schema)}`` (the arm: ``/timing``);
    - ``step_log()``: after each step, the messages for those channels, ``{topic: message}``
      (a topic left out writes nothing for that step);
    - ``end_case(failed)``: called once when a case ends, ``failed`` true when it failed
      already (the arm vents here, so that it never holds a case's last command); returns
      why the case fails after all (too many overruns, say), or None;
    - ``case_summary()``: a JSON-serialisable dict stored as the case's ``timing`` in
      ``results.json``;
    - ``exclusive()``: true when one process at a time may hold the robot (a serial
      port): the runner closes it before a training, which builds its own, and builds it
      again afterwards.

    Optional (contract 1.8; not part of the ``isinstance`` check, so a 1.6 robot stays one):

    - ``log_to(folder)``: where the robot's own raw logs go from now on (the arm: its
      serial line, ``serial.log``). The runner calls it with the run directory before the
      first case, a collection with ``OUT.logs`` beside its dataset.
    """

    def log_channels(self) -> dict[str, tuple[str, dict[str, object]]]: ...

    def step_log(self) -> dict[str, dict[str, object]]: ...

    def end_case(self, failed: bool) -> str | None: ...

    def case_summary(self) -> dict[str, object]: ...

    def exclusive(self) -> bool: ...


@runtime_checkable
class Rollout(Protocol):
    """Capability ``rollout``: ``rollout(actuation (B, H, k)) -> (B, H, n_points, 3)``.

    From the robot's current state (batch 1: the state a controller's ``act`` sees), each
    of the ``B`` rows of ``actuation`` (device units, inside the bounds) is played for ``H``
    control periods on a copy of the robot, and the points it would read after each period
    are returned: its whole hidden state is cloned (pneumatics, delays, memory, the
    scenario and what it has yet to do), the measurement noise and the process noise are
    left out (their mean: what the robot would do, not one draw of it). The robot itself
    is left exactly as it was, its random streams included: a case played with rollouts in
    between reads the same numbers as one without.
    """

    def rollout(self, actuation: torch.Tensor) -> torch.Tensor: ...


ROBOT_CAPABILITIES: dict[str, tuple[type, str]] = {
    "static_inverse": (StaticInverse, "static_inverse"),
    "sample_reachable": (SamplesReachable, "sample_reachable"),
    "steady_state": (SteadyState, "steady_state"),
    "real_time": (RealTime, "end_case"),
    "rollout": (Rollout, "rollout"),
}
"""Capability tag -> (the protocol a robot with it implements, its method)."""


class Controller:
    """Maps what it sees to the next actuation.

    - ``reset(spec, trajectory, seed, *, n_lead_in)``: called once per case with the whole
      target trajectory ``(N, 3)`` (numpy, metres, base frame); its first ``n_lead_in``
      points are the unscored lead-in from rest. Open-loop controllers plan here.
    - ``act(obs, target_next) -> actuation``: ``obs`` is the current observation
      ``(B, n_points, 3)``, ``target_next`` the tip target for the coming step
      ``(B, 3)``; return ``(B, k)`` in device units. The harness clips the result to the
      bounds and fails the case on NaN/inf: nothing invalid reaches a robot.

    A trainable controller also implements ``fit(robot_factory, *, seed, workdir,
    progress) -> meta`` (write the artifact into ``workdir``, return JSON metadata) and
    ``load(artifact_dir)``; ``harness.training.ensure`` caches what ``fit`` writes. Its
    settings are its constructor's (``--set``), so ``fit`` takes none.
    ``requires`` lists robot capabilities the controller needs (for example
    ``("static_inverse",)``); other robots get a clear refusal.

    ``attach(robot)`` (contract 1.7; optional, the default keeps nothing): called at the
    start of every case, after the robot's reset and before ``reset``, with a
    :class:`RobotView` of the robot the case runs on: its ``spec`` and the methods of the
    capabilities in ``requires``, nothing else (it cannot step, reset or close the robot).
    A controller that plans on the robot itself (``requires = ("rollout",)``) keeps it.
    """

    requires: tuple[str, ...] = ()

    def attach(self, robot: RobotView) -> None:
        """Keep what the controller needs of the case's robot; the default keeps nothing."""

    def reset(self, spec: RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        """Prepare for a new trajectory; the default keeps nothing."""

    def act(self, obs: torch.Tensor, target_next: torch.Tensor) -> torch.Tensor:
        """Return the next actuation ``(B, k)``."""
        raise NotImplementedError


class RobotView:
    """What ``Controller.attach`` gets of a robot: its ``spec`` and the methods of the
    capabilities the controller ``requires`` (``view.rollout(...)``); anything else is
    an ``AttributeError``."""

    __slots__ = ("_robot", "_allowed", "spec")

    def __init__(self, robot: Robot, capabilities: tuple[str, ...]) -> None:
        self._robot = robot
        self.spec = robot.spec
        self._allowed = frozenset(ROBOT_CAPABILITIES[c][1] for c in capabilities if c in ROBOT_CAPABILITIES)

    # Any: the robot's own method of that name, whose signature is its capability's
    # (``view.rollout`` is ``Rollout.rollout``); a proxy cannot say which statically.
    def __getattr__(self, name: str) -> Any:
        if name in self._allowed:
            return getattr(self._robot, name)
        raise AttributeError(f"the controller's view of the robot has no {name!r} (it may use: {self.capabilities()})")

    def capabilities(self) -> str:
        """The methods the view offers, for messages."""
        return ", ".join(sorted(self._allowed)) or "spec only"


class TrainableController(Controller, abc.ABC):
    """A controller with a training pipeline; the harness trains it once per (settings,
    robot spec, seed, versions) and caches the artifact.

    - ``fit(robot_factory, *, seed, workdir, progress) -> meta``: build the artifact in
      ``workdir`` (a folder that survives an interruption, so a pipeline that skips the
      steps whose outputs exist resumes), using robots made by ``robot_factory()`` (close
      each one), and return JSON-ready metadata (``*_test`` tables are printed by
      ``harness train``). ``seed`` is the seed the artifact is for: each seed of a run
      trains its own, so ``load`` may be called again on the same controller between cases.
    - ``load(artifact_dir)``: load what ``fit`` wrote (also a folder given with
      ``--artifact``); check its spec with ``harness.artifacts.check_spec`` in ``reset``.
    """

    @abc.abstractmethod
    def fit(
        self, robot_factory: Callable[[], Robot], *, seed: int, workdir: Path, progress: bool = True
    ) -> dict[str, object]:
        """Train into ``workdir``; return metadata."""

    @abc.abstractmethod
    def load(self, artifact_dir: Path) -> None:
        """Load a trained artifact."""


class Model:
    """A learned map fitted on a dataset (IK, ID or FM).

    - ``fit(dataset, progress=None) -> self``: train, normalisation included (the scalers
      belong to the model and are saved with it). Settings come through the factory
      (``--set``), never through ``fit``.
    - ``predict(batch) -> tensor``: inputs in physical units, outputs in physical units.
    - ``save(directory)`` / ``load(directory)``: through ``harness.artifacts`` so that no
      artifact can run code when it is loaded.
    - ``meta``: after ``fit``, the keys the harness reads (``MODEL_META``): ``test``, a
      table of held-out errors (name -> number, ``n`` the number of test samples), and
      ``epochs_run``, the epochs the fit ran; ``harness fit`` and ``harness models sweep``
      refuse a model without them in one line.
    """

    # Any: a JSON table the model fills and the harness reads back by key (``MODEL_META``,
    # checked by ``check_model_meta``), like the values of a TOML table.
    meta: dict[str, Any]

    kind: str = ""

    # ``dataset`` is Any: a ``harness.datasets.Dataset``, which this layer cannot name (the
    # engine sits above it), and a model annotates as that.
    def fit(self, dataset: Any, progress: bool | None = None) -> Model:
        """Fit the model on ``dataset``."""
        raise NotImplementedError

    # ``batch`` is Any: its form is the model kind's own (a tensor for IK and ID, the pair
    # ``(x, u)`` of tensors for FM), which a model annotates exactly.
    def predict(self, batch: Any) -> torch.Tensor:
        """Map inputs to outputs."""
        raise NotImplementedError

    def save(self, directory: Path) -> None:
        """Write the model (weights and metadata) to ``directory``."""
        raise NotImplementedError

    @classmethod
    def load(cls, directory: Path) -> Model:
        """Read a model written by ``save``."""
        raise NotImplementedError


MODEL_META = {"test": "held-out errors, name -> number (n: how many test samples)", "epochs_run": "epochs run"}
"""The ``Model.meta`` keys the harness reads after ``fit``, and what each holds."""


class UnreportedMeta(dict[str, Any]):
    """The ``meta`` the harness gives a fitted model that set none (contract 1.2 and
    earlier): no held-out errors and an unknown epoch count."""


def check_model_meta(model: Model, name: str) -> None:
    """Refuse (one line) a fitted model whose ``meta`` lacks what the harness reads.

    A model that sets no ``meta`` at all follows contract 1.2 or earlier, which did not ask
    for it: it gets an :class:`UnreportedMeta` and a ``PluginDeprecationWarning``."""
    from harness.errors import PluginError

    if not hasattr(model, "meta"):
        warn_legacy(_model_plugin(name), f"model {name!r}", "model-without-meta", model)
        model.meta = UnreportedMeta(test={}, epochs_run=None)
        return
    if isinstance(model.meta, UnreportedMeta):
        return
    meta = getattr(model, "meta", None)
    if not isinstance(meta, dict):
        raise PluginError(f"model {name!r}: after fit, model.meta must be a dict (keys: {', '.join(MODEL_META)})")
    test = meta.get("test")
    if not isinstance(test, dict) or not all(isinstance(v, (int, float)) for v in test.values()):
        raise PluginError(f"model {name!r}: model.meta['test'] must be a dict of held-out errors (name -> number)")
    if not isinstance(meta.get("epochs_run"), int):
        raise PluginError(f"model {name!r}: model.meta['epochs_run'] must be the number of epochs the fit ran")


def _model_plugin(name: str) -> str:
    """The plugin that registered model ``name`` (for a warning), or ``?``."""
    from harness import plugins
    from harness.errors import PluginError

    try:
        return plugins.get_model(name).plugin or "?"
    except PluginError:
        return "?"


# --------------------------------------------------------------------------- older forms of the contract


class PluginDeprecationWarning(DeprecationWarning):
    """A plugin follows an older form of the contract, which the harness adapts; only a
    major contract version may remove the adaptation (docs/plugins.md, Stability)."""


if not sys.warnoptions:
    # The harness is an application as much as a library, and whoever runs it is often the
    # author of the plugin it warns about; Python hides DeprecationWarning outside __main__.
    # -W and PYTHONWARNINGS (sys.warnoptions) decide when they are given, as does pytest.
    warnings.filterwarnings("default", category=PluginDeprecationWarning)


@dataclass(frozen=True)
class LegacyForm:
    """An older form of the contract that the harness still adapts."""

    until: str
    """The last contract version that documented the form."""
    what: str
    """What the plugin does."""
    then: str
    """What the harness does with it."""
    fix: str
    """How to write it for the current contract."""


LEGACY_FORMS: dict[str, LegacyForm] = {
    "reset-without-lead-in": LegacyForm(
        "1.2",
        "Controller.reset(spec, trajectory, seed) takes no n_lead_in keyword",
        "it is called without it",
        "accept '*, n_lead_in=0' (the length of the unscored lead-in)",
    ),
    "trainable-by-methods": LegacyForm(
        "1.2",
        "a controller with fit() and load() does not subclass harness.TrainableController",
        "it is trained as one",
        "subclass harness.TrainableController",
    ),
    "fit-with-config": LegacyForm(
        "1.1",
        "fit(robot_factory, config, *, seed, workdir) takes the controller's settings as config",
        "it is passed the settings the controller was built with",
        "write fit(robot_factory, *, seed, workdir, progress) and keep what the constructor got",
    ),
    "model-fit-with-config": LegacyForm(
        "1.1",
        "Model.fit(dataset, config, progress) takes the model's settings as config",
        "it is passed the settings the model was built with",
        "write fit(dataset, progress=None) and keep what the constructor got",
    ),
    "model-without-meta": LegacyForm(
        "1.2",
        "the model sets no meta in fit",
        "harness fit saves it and reports no held-out errors (models sweep has none to tabulate)",
        "set meta = {'test': {...}, 'epochs_run': n} (harness.interfaces.MODEL_META)",
    ),
}
"""Every older form the harness adapts, by id (listed in CHANGELOG.md with its release)."""

_WARNED: set[tuple[str, str]] = set()


def forget_warnings() -> None:
    """Warn again about forms already warned about (after the registry is rebuilt, in tests)."""
    _WARNED.clear()


def warn_legacy(plugin: str | None, label: str, form: str, obj: object) -> None:
    """One ``PluginDeprecationWarning`` per plugin and form, pointing at the plugin's code.

    ``plugin`` is the entry-point name (None for an instance made without a record, as in a
    plugin's own tests); a plugin is told once per form whichever way it was built, as its
    classes are known by their top-level package."""
    cls = obj if isinstance(obj, type) else type(obj)
    key = (cls.__module__.partition(".")[0], form)
    if key in _WARNED:
        return
    _WARNED.add(key)
    f = LEGACY_FORMS[form]
    who = f"plugin {plugin!r} ({label}, class {cls.__qualname__})" if plugin else f"{label} ({cls.__module__})"
    message = (
        f"{who}: {f.what}, a form of contract {f.until} and earlier; {f.then}. To follow the contract, "
        f"{f.fix}: contract 2.0 may drop this adaptation (docs/plugins.md, Stability)"
    )
    method = {"reset-without-lead-in": "reset", "model-without-meta": "fit"}.get(form, "fit")
    code = getattr(getattr(cls, method, None), "__code__", None)
    if code is None:
        warnings.warn(message, PluginDeprecationWarning, stacklevel=3)
        return
    # Shown at the plugin's own method (its file and line), as its author would fix it there.
    warnings.warn_explicit(message, PluginDeprecationWarning, code.co_filename, code.co_firstlineno, cls.__module__)


def adapt_legacy(
    obj: _T, kind: str, config: Mapping[str, object] | None = None, *, plugin: str | None, label: str
) -> _T:
    """``obj`` (a plugin of ``kind`` built with the settings ``config``) made to answer the
    current contract where it follows an older form (``LEGACY_FORMS``), with one warning
    per plugin and form. Each adapted method becomes an attribute of the instance that
    calls the plugin's own method in its older form; the type and the identity of ``obj``
    stay. A plugin written to the current contract is returned untouched, and so is one
    adapted already."""
    for form in _adapt(obj, kind, dict(config or {})):
        warn_legacy(plugin, label, form, obj)
    return obj


def _adapt(obj: object, kind: str, config: dict[str, object]) -> list[str]:
    """The forms of ``obj`` adapted (see ``adapt_legacy``)."""
    found: list[str] = []
    if kind == "controller":
        reset = _method(obj, "reset")
        params = None if reset is None else _parameters(reset)
        # Only the old form itself is adapted; a reset that cannot take (spec, trajectory,
        # seed) either is no known form, and the run refuses it before its first case.
        if reset is not None and params is not None and not _accepts(params, "n_lead_in") and _binds(reset, 3):
            if _patch(obj, "reset", _ResetWithoutLeadIn(reset)):
                found.append("reset-without-lead-in")
        found += _adapt_trainable(obj, config)
    elif kind == "model":
        fit = _method(obj, "fit")
        params = None if fit is None else _parameters(fit)
        if fit is not None and params is not None and len(_positional(params, ("progress",))) >= 2:
            if _patch(obj, "fit", _ModelFitWithConfig(fit, config, _accepts(params, "progress"))):
                found.append("model-fit-with-config")
    return found


def _adapt_trainable(obj: object, config: dict[str, object]) -> list[str]:
    """A controller trainable by contract 1.0-1.2's definition (a ``fit`` taking ``seed`` and
    ``workdir`` beside a ``load``), made a ``TrainableController`` with today's ``fit``."""
    fit = _method(obj, "fit")
    params = None if fit is None else _parameters(fit)
    if fit is None or params is None or not callable(getattr(obj, "load", None)):
        return []
    if not (_accepts(params, "seed") and _accepts(params, "workdir")):
        return []  # some other fit: not a training pipeline of any contract
    found: list[str] = []
    if not isinstance(obj, TrainableController):
        TrainableController.register(type(obj))
        found.append("trainable-by-methods")
    with_config = len(_positional(params, ("seed", "workdir", "progress"))) >= 2
    takes_progress = _accepts(params, "progress")
    if (with_config or not takes_progress) and _patch(
        obj, "fit", _FitWithConfig(fit, config if with_config else None, takes_progress)
    ):
        found += ["fit-with-config"] if with_config else []
    return found


def _method(obj: object, name: str) -> Callable[..., object] | None:
    """``obj``'s attribute ``name`` if it is callable (a method an older form may have)."""
    fn = getattr(obj, name, None)
    return fn if callable(fn) else None


def _parameters(fn: Callable[..., object]) -> dict[str, inspect.Parameter] | None:
    try:
        return dict(inspect.signature(fn).parameters)
    except (TypeError, ValueError):  # a builtin or an extension: nothing to adapt
        return None


def _binds(fn: Callable[..., object], n_positional: int) -> bool:
    """Whether ``fn`` can be called with ``n_positional`` positional arguments."""
    try:
        inspect.signature(fn).bind(*([None] * n_positional))
    except TypeError:
        return False
    return True


def _accepts(params: dict[str, inspect.Parameter], name: str) -> bool:
    """Whether a call may pass ``name=...``."""
    if any(p.kind is p.VAR_KEYWORD for p in params.values()):
        return True
    return name in params and params[name].kind is not inspect.Parameter.POSITIONAL_ONLY


def _positional(params: dict[str, inspect.Parameter], but: tuple[str, ...]) -> list[str]:
    kinds = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return [n for n, p in params.items() if p.kind in kinds and n not in but]


def _patch(obj: object, name: str, shim: object) -> bool:
    """Set the instance attribute ``name``; False for an object that has no ``__dict__``."""
    try:
        object.__setattr__(obj, name, shim)
    except (AttributeError, TypeError):
        return False
    return True


class _Shim:
    """A method of a plugin's instance, called in its older form."""

    def __init__(self, method: Callable[..., object]) -> None:
        self.method = method
        self.__name__ = getattr(method, "__name__", type(self).__name__)
        self.__doc__ = getattr(method, "__doc__", None)

    def __repr__(self) -> str:
        return f"<{self.__name__} of {self.method!r}, adapted to the current contract>"


class _ResetWithoutLeadIn(_Shim):
    def __call__(self, spec: RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> object:
        return self.method(spec, trajectory, seed)


class _FitWithConfig(_Shim):
    def __init__(self, method: Callable[..., object], config: dict[str, object] | None, takes_progress: bool) -> None:
        super().__init__(method)
        self.config, self.takes_progress = config, takes_progress

    def __call__(
        self, robot_factory: Callable[[], Robot], *, seed: int, workdir: Path, progress: bool = True
    ) -> object:
        args = (robot_factory,) if self.config is None else (robot_factory, dict(self.config))
        extra = {"progress": progress} if self.takes_progress else {}
        return self.method(*args, seed=seed, workdir=workdir, **extra)


class _ModelFitWithConfig(_Shim):
    def __init__(self, method: Callable[..., object], config: dict[str, object], takes_progress: bool) -> None:
        super().__init__(method)
        self.config, self.takes_progress = config, takes_progress

    def __call__(self, dataset: object, progress: bool | None = None) -> object:
        return self.method(dataset, dict(self.config), *((progress,) if self.takes_progress else ()))
