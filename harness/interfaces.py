"""The three plugin interfaces: Robot, Controller, Model.

Each is a small base class; its docstring says what a subclass must provide. Arrays are
torch tensors (imported lazily: this module itself stays light so that plugin listing
never imports torch). Shapes are batched: actuations ``(B, k)``, observations
``(B, n_points, 3)`` in metres in the robot's base frame, with the tip first.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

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

    Optional capabilities:
    - ``static_inverse(points) -> actuation``: the exact actuation that holds each tip
      point ``(M, 3)`` in static equilibrium (twins only; used by ``static-inverse``).
    - ``sample_reachable(n, generator) -> (n, 3)``: tip positions the robot can reach,
      used to draw random trajectories inside the true task space instead of its box.
    """

    spec: RobotSpec
    batch_size: int = 1

    def reset(self, seed: int = 0, scenario: Scenario = NOMINAL, batch_size: int = 1) -> torch.Tensor:
        """Start a new episode and return the first observation ``(B, n_points, 3)``."""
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


class Controller:
    """Maps what it sees to the next actuation.

    - ``reset(spec, trajectory, seed)``: called once per case with the whole target
      trajectory ``(N, 3)`` (numpy, metres). Open-loop controllers plan here.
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

    def reset(self, spec: RobotSpec, trajectory: np.ndarray, seed: int = 0) -> None:
        """Prepare for a new trajectory; the default keeps nothing."""

    def act(self, obs: torch.Tensor, target_next: torch.Tensor) -> torch.Tensor:
        """Return the next actuation ``(B, k)``."""
        raise NotImplementedError


class Model:
    """A learned map fitted on a dataset (IK, ID or FM).

    - ``fit(dataset, progress=None) -> self``: train, normalisation included (the scalers
      belong to the model and are saved with it). Settings come through the factory
      (``--set``), never through ``fit``.
    - ``predict(batch) -> tensor``: inputs in physical units, outputs in physical units.
    - ``save(directory)`` / ``load(directory)``: through ``harness.artifacts`` so that no
      artifact can run code when it is loaded.
    """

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
