"""The tracking task as a single gymnasium environment (one episode at a time).

Same task as the batched torchrl environment (``trpo_env``): the same observation,
action mapping and reward, on a physical twin or in an LSTM simulator. Episodes end by
a time limit (``truncated``) at the end of their trajectory.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
import torch

import harness
from harness import RobotSpec, UserError, datasets, plugins
from harness_plugins.controllers.settings import TaskSettings
from harness_plugins.controllers.trpo_env import Task, TrackingCore, trajectory_bank

RENDER_MODES = ("human", "rgb_array")


class TrackingGymEnv(gymnasium.Env):
    """Track random splines with a soft arm.

    Args:
        robot: a harness robot (default ``i-support``), used unless ``model`` is given.
        robot_settings: that robot's settings, as ``--robot-set`` gives them (a dict, e.g.
            ``{"noise_mm": 0}``); checked as the command line checks them.
        model, simple, data: an ``fm-lstm`` artifact, an optional ``fm-ann`` for the
            first steps, and the babbling dataset they were fitted on (knots and scaling).
        seed: seed of the trajectories and the episodes.
        render_mode: ``None``; ``"rgb_array"``: ``render()`` returns a picture ``(H, W, 3)``
            uint8 of the target path, the tip's path so far and the tip, seen from above
            (x-y) and from the side (x-z); ``"human"``: the same picture in a matplotlib
            window, drawn at every ``reset`` and ``step`` and paced at ``render_fps``.
        **task: the task's settings (``TaskSettings``: observation, reward, q, r, n_min,
            n_max, bank; default 256 trajectories), over the robot's trpo defaults (the
            registered ids add their own: ``harness_plugins.gym_envs.V0_TASK``).

    ``metadata["render_fps"]`` is the robot's control rate (10 Hz for both arms; the
    class attribute says 10 because gymnasium reads it before an env is built).
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(
        self,
        robot: str = "i-support",
        model: str = "",
        simple: str = "",
        data: str = "",
        seed: int = 0,
        render_mode: str | None = None,
        robot_settings: Mapping[str, Any] | None = None,
        **task: Any,
    ) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise UserError(f"tracking env: render_mode {render_mode!r} is not one of None, 'human', 'rgb_array'")
        names = TaskSettings.names()
        unknown = [k for k in task if k not in names]
        if unknown:
            # Python's own error for an unknown keyword, word for word: wrappers probe an env
            # with optional keywords (torchrl's GymEnv tries frameskip) and drop the ones it
            # refuses with this TypeError
            raise TypeError(
                f"TrackingGymEnv.__init__() got an unexpected keyword argument {unknown[0]!r} "
                f"(its task settings: {', '.join(names)})"
            )
        self.render_mode = render_mode
        if model:
            from harness_plugins.robots.lstm_sim import LSTMSimulator

            if not data:
                raise UserError("the LSTM-simulator env needs data=DATASET.mcap (the babbling the model learned)")
            if robot_settings:
                raise UserError("tracking env: robot_settings are a robot's; the LSTM-simulator env (model=) has none")
            backend: Any = LSTMSimulator(model=model, simple=simple)
        else:
            if robot_settings is not None and not isinstance(robot_settings, Mapping):
                raise UserError(f"tracking env: robot_settings must be a dict of settings, got {robot_settings!r}")
            record = plugins.get_robot(robot)
            backend = plugins.instantiate(record, dict(robot_settings or {}))
            if not isinstance(backend, harness.SamplesReachable):
                raise UserError(f"robot {robot} cannot tell reachable points (capability sample_reachable)")
        spec = backend.spec
        # the task settings of trpo: the robot's defaults, then the keyword arguments; checked
        # before the robot's statistics, which take seconds on a twin
        robot_defaults = {k: v for k, v in spec.training_defaults.get("trpo", {}).items() if k in names}
        settings = TaskSettings.from_config({"bank": 256, **robot_defaults, **task}, owner="tracking env")
        if model:
            ds = datasets.load(data)
            positions = ds.positions
            n_min, n_max, size = settings.n_min, settings.n_max, settings.bank
            bank = trajectory_bank(spec, np.asarray(ds.tip), n_min, n_max, size, seed, include_rest=False)
        else:
            positions, bank = robot_task_data(record, backend, settings, seed, robot_settings)
        pos = torch.as_tensor(positions, dtype=torch.float32)
        self.task = Task(spec, pos.mean(0), pos.std(0), settings)
        self.core = TrackingCore(backend, self.task, bank, batch_size=1, seed=seed)
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (spec.n_actuators,), np.float32)
        self.metadata = {**type(self).metadata, "render_fps": spec.control_rate_hz}
        self._tips: list[np.ndarray] = []  # the tip since the episode began, for render()
        self._view: PathView | None = None  # built at the first render: most envs never draw

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self.core.gen.manual_seed(seed)
        obs = self.core.reset()
        self._tips = [self.core.hist[0, 0, :3].numpy().copy()]
        if self.render_mode == "human":
            self.render()
        return obs[0].numpy(), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float32)
        if a.size != self.task.k or not np.isfinite(a).all():
            # the action mapping clips, but a NaN passes any clip: it must never reach the robot
            raise ValueError(f"tracking env: the action must be {self.task.k} finite numbers, got {a.tolist()}")
        obs, reward, done, info = self.core.step(torch.tensor(a.reshape(1, -1)))
        self._tips.append(self.core.hist[0, 0, :3].numpy().copy())
        if self.render_mode == "human":
            self.render()
        return (
            obs[0].numpy(),
            float(reward[0]),
            False,
            bool(done[0]),
            # numpy scalars, so wrappers that read info into tensors (torchrl's) see a dtype
            {k: np.float32(info[k][0]) for k in ("error_mm", "episode_error_mm")},
        )

    def render(self) -> np.ndarray | None:
        """The picture of the episode so far (``rgb_array``), or draw it in its window (``human``)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() on a tracking env made without render_mode: nothing to draw")
            return None
        human = self.render_mode == "human"
        if self._view is None or self._view.human != human:  # (a checker may switch the mode of a built env)
            self.close()
            self._view = PathView(self.task.spec, human=human)
        n = int(self.core.n[0])
        target = self.core.traj[0, :n].numpy()
        tips = np.asarray(self._tips, dtype=np.float64).reshape(-1, 3)
        return self._view.draw(target, tips, self.core._target(1)[0].numpy() if n else None)

    def close(self) -> None:
        """Close the picture's window, if one is open."""
        if self._view is not None:
            self._view.close()
            self._view = None


_TASK_DATA: dict[tuple[Any, ...], tuple[np.ndarray, tuple[torch.Tensor, torch.Tensor]]] = {}


def robot_task_data(
    record: Any, robot: Any, settings: TaskSettings, seed: int, robot_settings: Mapping[str, Any] | None = None
) -> tuple[np.ndarray, tuple[torch.Tensor, torch.Tensor]]:
    """What an env on a robot (built from ``record`` with ``robot_settings``) is made of:
    steady positions ``(2000, P)`` under random actuations (the observation's scaling) and
    the bank of splines through 2000 reachable points (``trajectory_bank``).

    Kept per process by record, robot settings, seed and bank settings: a vector env builds n copies of
    one env, and these cost seconds each on the I-Support twin, tens on the AM-I-Support;
    the arrays are only read."""
    given = tuple(sorted((str(k), repr(v)) for k, v in (robot_settings or {}).items()))
    key = (record, given, seed, settings.n_min, settings.n_max, settings.bank)
    if key not in _TASK_DATA:
        rng = np.random.default_rng(seed)
        spec = robot.spec
        knots = np.asarray(robot.sample_reachable(2000, rng), dtype=np.float64)
        if isinstance(robot, harness.SteadyState):
            u = rng.uniform(spec.actuation_low, spec.actuation_high, (2000, spec.n_actuators))
            positions = np.asarray(robot.steady_state(u), dtype=np.float64).reshape(2000, -1)
        else:
            positions = np.tile(knots, (1, spec.n_points))
        bank = trajectory_bank(spec, knots, settings.n_min, settings.n_max, settings.bank, seed, include_rest=True)
        if len(_TASK_DATA) >= 8:  # a loop over seeds must not hold every one's bank
            del _TASK_DATA[next(iter(_TASK_DATA))]
        _TASK_DATA[key] = (positions, bank)
    return _TASK_DATA[key]


class PathView:
    """The tracking picture: the target path, the tip's path and the tip, in mm, seen from
    above (x-y) and from the side (x-z), over the robot's workspace box (fixed axes, so
    that the frames of an episode make a steady video)."""

    def __init__(self, spec: RobotSpec, human: bool) -> None:
        self.human = human
        self.interval = 1.0 / spec.control_rate_hz
        if human:
            import matplotlib.pyplot as plt
            from matplotlib.backends import BackendFilter, backend_registry

            if plt.get_backend().lower() in backend_registry.list_builtin(BackendFilter.NON_INTERACTIVE):
                gymnasium.logger.warn(
                    f"render_mode='human' with matplotlib's non-interactive backend {plt.get_backend()!r}: "
                    "no window will show (set MPLBACKEND, or use render_mode='rgb_array')"
                )
            plt.ion()
            self.fig = plt.figure(figsize=(6.4, 3.2), dpi=100)
        else:
            # no pyplot: its global state is not needed for an off-screen picture, and an env
            # in a vector env's worker process must not open windows
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(6.4, 3.2), dpi=100)
            FigureCanvasAgg(self.fig)
        lo, hi = np.asarray(spec.workspace_low) * 1000.0, np.asarray(spec.workspace_high) * 1000.0
        self.views = ((0, 1), (0, 2))  # (horizontal, vertical) axis of each panel
        self.lines = []
        for ax, (i, j), title in zip(self.fig.subplots(1, 2), self.views, ("top (x-y)", "side (x-z)"), strict=True):
            ax.set_xlim(lo[i], hi[i])
            ax.set_ylim(lo[j], hi[j])
            ax.set_aspect("equal", adjustable="box")
            ax.set_title(title, fontsize=9)
            ax.set_xlabel(f"{'xyz'[i]} (mm)", fontsize=8)
            ax.set_ylabel(f"{'xyz'[j]} (mm)", fontsize=8)
            ax.tick_params(labelsize=7)
            self.lines.append(
                (
                    ax.plot([], [], "--", color="0.6", lw=1, label="target")[0],
                    ax.plot([], [], "-", color="C0", lw=1.5, label="tip path")[0],
                    ax.plot([], [], "x", color="k", ms=6, label="next target")[0],
                    ax.plot([], [], "o", color="C3", ms=5, label="tip")[0],
                )
            )
        self.fig.axes[0].legend(loc="upper right", fontsize=6)
        self.fig.tight_layout()
        # off screen, the axes are drawn once and each frame blits the lines over them: a
        # full draw costs ten times more, which a video of every step would pay per frame
        self.background: Any = None
        if not human:
            for line in (line for group in self.lines for line in group):
                line.set_animated(True)

    def draw(self, target: np.ndarray, tips: np.ndarray, next_target: np.ndarray | None) -> np.ndarray | None:
        """Draw the target path ``(N, 3)``, the tip's path ``(M, 3)`` (last: now) and the next
        target ``(3,)`` (m); the picture in ``rgb_array`` mode, None in ``human`` mode."""
        nxt = np.empty((0, 3)) if next_target is None else np.asarray(next_target).reshape(1, 3)
        for (i, j), (tgt, path, goal, tip) in zip(self.views, self.lines, strict=True):
            tgt.set_data(target[:, i] * 1000.0, target[:, j] * 1000.0)
            path.set_data(tips[:, i] * 1000.0, tips[:, j] * 1000.0)
            goal.set_data(nxt[:, i] * 1000.0, nxt[:, j] * 1000.0)
            tip.set_data(tips[-1:, i] * 1000.0, tips[-1:, j] * 1000.0)
        if self.human:
            import matplotlib.pyplot as plt

            self.fig.canvas.draw_idle()
            plt.pause(self.interval)  # the GUI's event loop runs here; paces the episode at render_fps
            return None
        canvas: Any = self.fig.canvas
        if self.background is None:
            canvas.draw()
            self.background = canvas.copy_from_bbox(self.fig.bbox)
        canvas.restore_region(self.background)
        for ax, group in zip(self.fig.axes, self.lines, strict=False):
            for line in group:
                ax.draw_artist(line)
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Close the window (human mode); the off-screen figure needs nothing."""
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)
