"""The three plugin interfaces: Robot, Controller, Model.

Each is a small base class; its docstring says what a subclass must provide. Arrays are
torch tensors (imported lazily: this module itself stays light so that plugin listing
never imports torch). Shapes are batched: actuations ``(B, k)``, observations
``(B, n_points, 3)`` in metres in the robot's base frame, with the tip first.
"""

from __future__ import annotations

import abc
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from harness.spec import NOMINAL, RobotSpec, Scenario

if TYPE_CHECKING:  # pragma: no cover
    import numpy as np
    import torch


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

    def describe(self) -> dict[str, Any]:
        """Measured calibration numbers (``harness robots describe``); none by default."""
        return {}

    def _check_obs(self, obs: Any) -> None:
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

    def static_inverse(self, points: Any) -> Any: ...


@runtime_checkable
class SamplesReachable(Protocol):
    """Capability ``sample_reachable``: ``sample_reachable(n, generator) -> (n, 3)`` tip
    positions in metres, drawn with the given ``numpy.random.Generator``."""

    def sample_reachable(self, n: int, generator: np.random.Generator) -> np.ndarray: ...


@runtime_checkable
class SteadyState(Protocol):
    """Capability ``steady_state``: ``steady_state(actuation (B, k)) -> (B, n_points, 3)``."""

    def steady_state(self, actuation: Any) -> Any: ...


ROBOT_CAPABILITIES: dict[str, tuple[type, str]] = {
    "static_inverse": (StaticInverse, "static_inverse"),
    "sample_reachable": (SamplesReachable, "sample_reachable"),
    "steady_state": (SteadyState, "steady_state"),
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
    """

    requires: tuple[str, ...] = ()

    def reset(self, spec: RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        """Prepare for a new trajectory; the default keeps nothing."""

    def act(self, obs: torch.Tensor, target_next: torch.Tensor) -> torch.Tensor:
        """Return the next actuation ``(B, k)``."""
        raise NotImplementedError


class TrainableController(Controller, abc.ABC):
    """A controller with a training pipeline; the harness trains it once per (settings,
    robot spec, seed, versions) and caches the artifact.

    - ``fit(robot_factory, *, seed, workdir, progress) -> meta``: build the artifact in
      ``workdir`` (a folder that survives an interruption, so a pipeline that skips the
      steps whose outputs exist resumes), using robots made by ``robot_factory()`` (close
      each one), and return JSON-ready metadata (``*_test`` tables are printed by
      ``harness train``). ``seed`` is the run's first seed.
    - ``load(artifact_dir)``: load what ``fit`` wrote (also a folder given with
      ``--artifact``); check its spec with ``harness.artifacts.check_spec`` in ``reset``.
    """

    @abc.abstractmethod
    def fit(self, robot_factory: Any, *, seed: int, workdir: Path, progress: bool = True) -> dict[str, Any]:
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

    meta: dict[str, Any]

    kind: str = ""

    def fit(self, dataset: Any, progress: Any = None) -> Model:
        """Fit the model on ``dataset``."""
        raise NotImplementedError

    def predict(self, batch: Any) -> Any:
        """Map inputs to outputs."""
        raise NotImplementedError

    def save(self, directory: Any) -> None:
        """Write the model (weights and metadata) to ``directory``."""
        raise NotImplementedError

    @classmethod
    def load(cls, directory: Any) -> Model:
        """Read a model written by ``save``."""
        raise NotImplementedError


MODEL_META = {"test": "held-out errors, name -> number (n: how many test samples)", "epochs_run": "epochs run"}
"""The ``Model.meta`` keys the harness reads after ``fit``, and what each holds."""


def check_model_meta(model: Any, name: str) -> None:
    """Refuse (one line) a fitted model whose ``meta`` lacks what the harness reads."""
    from harness.errors import PluginError

    meta = getattr(model, "meta", None)
    if not isinstance(meta, dict):
        raise PluginError(f"model {name!r}: after fit, model.meta must be a dict (keys: {', '.join(MODEL_META)})")
    test = meta.get("test")
    if not isinstance(test, dict) or not all(isinstance(v, (int, float)) for v in test.values()):
        raise PluginError(f"model {name!r}: model.meta['test'] must be a dict of held-out errors (name -> number)")
    if not isinstance(meta.get("epochs_run"), int):
        raise PluginError(f"model {name!r}: model.meta['epochs_run'] must be the number of epochs the fit ran")
