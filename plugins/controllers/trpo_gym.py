"""The tracking task as a single gymnasium environment (one episode at a time).

Same task as the batched torchrl environment (``trpo_env``): the same observation,
action mapping and reward, on a physical twin or in an LSTM simulator. Episodes end by
a time limit (``truncated``) at the end of their trajectory.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import torch

import harness
from harness import UserError, datasets, plugins
from harness_plugins.controllers.settings import TaskSettings
from harness_plugins.controllers.trpo_env import Task, TrackingCore, trajectory_bank


class TrackingGymEnv(gymnasium.Env):
    """Track random splines with a soft arm.

    Args:
        robot: a harness robot (default ``i-support``), used unless ``model`` is given.
        model, simple, data: an ``fm-lstm`` artifact, an optional ``fm-ann`` for the
            first steps, and the babbling dataset they were fitted on (knots and scaling).
        seed: seed of the trajectories and the episodes.
        **task: the task's settings (``TaskSettings``: observation, reward, q, r, n_min,
            n_max, bank; default 256 trajectories), over the robot's trpo defaults.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        robot: str = "i-support",
        model: str = "",
        simple: str = "",
        data: str = "",
        seed: int = 0,
        **task: Any,
    ) -> None:
        rng = np.random.default_rng(seed)
        if model:
            from harness_plugins.robots.lstm_sim import LSTMSimulator

            if not data:
                raise UserError("the LSTM-simulator env needs data=DATASET.mcap (the babbling the model learned)")
            backend: Any = LSTMSimulator(model=model, simple=simple)
            ds = datasets.load(data)
            positions, knots, include_rest = ds.positions, ds.tip, False
        else:
            backend = plugins.instantiate(plugins.get_robot(robot))
            if not isinstance(backend, harness.SamplesReachable):
                raise UserError(f"robot {robot} cannot tell reachable points (capability sample_reachable)")
            knots = backend.sample_reachable(2000, rng)
            if isinstance(backend, harness.SteadyState):
                steady = backend.steady_state
                u = rng.uniform(
                    backend.spec.actuation_low, backend.spec.actuation_high, (2000, backend.spec.n_actuators)
                )
                positions = np.asarray(steady(u), dtype=np.float64).reshape(2000, -1)
            else:
                positions = np.tile(knots, (1, backend.spec.n_points))
            include_rest = True
        spec = backend.spec
        # the task settings of trpo: the robot's defaults, then the keyword arguments
        names = TaskSettings.names()
        robot_defaults = {k: v for k, v in spec.training_defaults.get("trpo", {}).items() if k in names}
        settings = TaskSettings.from_config({"bank": 256, **robot_defaults, **task}, owner="tracking env")
        pos = torch.as_tensor(positions, dtype=torch.float32)
        self.task = Task(spec, pos.mean(0), pos.std(0), settings)
        bank = trajectory_bank(
            spec, np.asarray(knots), settings.n_min, settings.n_max, settings.bank, seed, include_rest=include_rest
        )
        self.core = TrackingCore(backend, self.task, bank, batch_size=1, seed=seed)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (spec.n_actuators,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self.core.gen.manual_seed(seed)
        obs = self.core.reset()
        return obs[0].numpy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(1, -1))
        obs, reward, done, info = self.core.step(a)
        return (
            obs[0].numpy(),
            float(reward[0]),
            False,
            bool(done[0]),
            # numpy scalars, so wrappers that read info into tensors (torchrl's) see a dtype
            {k: np.float32(info[k][0]) for k in ("error_mm", "episode_error_mm")},
        )
