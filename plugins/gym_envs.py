"""Gymnasium registrations of the tracking task (thesis §6.3), for any RL library.

Importing this module registers the environments; ``gymnasium.make`` can also import it
itself with the ``module:id`` form::

    import gymnasium as gym
    env = gym.make("harness_plugins.gym_envs:harness/ISupportTracking-v0")   # on the twin
    env = gym.make("harness_plugins.gym_envs:harness/LSTMSimTracking-v0",
                   model="DIR/fm-lstm", simple="DIR/fm-ann", data="DIR/dynamic.mcap")

Ids: ``harness/ISupportTracking-v0`` and ``harness/AMISupportTracking-v0`` run on the
physical twins (episodes from rest along random splines through reachable points);
``harness/LSTMSimTracking-v0`` runs in an LSTM simulator (Alg. 3 starts; needs the
fitted ``model`` and the babbling ``data`` it came from). Keyword arguments: see
``harness_plugins.controllers.trpo_gym.TrackingGymEnv``; the v0 ids pin the task they
were registered with (``V0_TASK``; a keyword changes it). Each accepts ``render_mode``
(``None``, ``"rgb_array"``, ``"human"``) and declares ``metadata`` (``render_modes``,
``render_fps`` = the robot's control rate), as gymnasium's wrappers and vector envs expect.

Every id has a native vector env too, all copies stepped as one batched robot (one
tensor; ``TrackingVectorEnv``), which ``gymnasium.make_vec`` returns by default or with
``vectorization_mode="vector_entry_point"``; ``vectorization_mode="sync"`` gives gymnasium's
``SyncVectorEnv`` of single envs::

    venv = gym.make_vec("harness/ISupportTracking-v0", num_envs=64, vectorization_mode="vector_entry_point")

A worker process (sb3's ``SubprocVecEnv``, gymnasium's ``AsyncVectorEnv``) has its own
registry: where nothing imports this module there (a notebook, a test), use the
``module:id`` form above, which imports it.
"""

from __future__ import annotations

import copy
import numbers
from typing import Any

import gymnasium
import numpy as np

_ENTRY = "harness_plugins.controllers.trpo_gym:TrackingGymEnv"
_VECTOR_ENTRY = "harness_plugins.gym_envs:TrackingVectorEnv"

# The task v0 was registered with: Alg. 3's observation (Table 6.4, the robot's model), its
# error divided by the tip's data std, no preview, no running error average and no jitter.
# trpo's task has since gained those as defaults (tuned for trpo's own discount); an id
# keeps its meaning, so v0 pins them off: trpo's task is these keywords, or a new version.
V0_TASK = {"preview": 0, "integral_steps": 0, "error_scale": None, "gain_jitter": 0.0, "offset_jitter": 0.0}


def register_envs() -> None:
    """Register the harness tracking environments with gymnasium (idempotent)."""
    specs = {
        "harness/ISupportTracking-v0": {"robot": "i-support", **V0_TASK},
        "harness/AMISupportTracking-v0": {"robot": "am-i-support", **V0_TASK},
        "harness/LSTMSimTracking-v0": dict(V0_TASK),
    }
    for env_id, kwargs in specs.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=_ENTRY, vector_entry_point=_VECTOR_ENTRY, kwargs=kwargs)


# ---------------------------------------------------------------------------- vector env

# TrackingCore's per-copy state, batch first: a core over a robot is built for one copy
# (trpo's own core runs robots one episode at a time) and widened to n here
_PER_COPY = ("traj", "n", "t", "hist", "tau_prev", "err_prev", "err_avg", "gain", "offset", "ep_err_sum", "ep_steps")
_INFO_KEYS = ("error_mm", "episode_error_mm")


class TrackingVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of the tracking env stepped as one batched robot (one tensor).

    What ``gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")``
    returns for each id above (and ``make_vec`` without a mode, which prefers a vector entry
    point). Each copy is the single env (``TrackingGymEnv``, same keywords): the same
    observation, action mapping (out-of-bounds actions clipped by the mapping; an action
    that is not ``k`` finite numbers a ``ValueError`` before anything moves), reward, and
    episodes that end ``truncated`` at the end of their path, never ``terminated``. Copy
    ``i`` draws its episodes from its own generator, seeded ``seed + i`` when built and
    ``s + i`` by ``reset(seed=s)`` (a list seeds each copy), in the single env's order, so
    that N single envs reset with the same seeds play the same episodes.

    Args:
        num_envs: copies.
        robot, model, simple, data, seed, robot_settings, **task: as ``TrackingGymEnv``.
        autoreset_mode: gymnasium's ``AutoresetMode`` (or its value): ``NEXT_STEP`` (the
            default, as gymnasium 1.x's vector envs), ``SAME_STEP`` (``final_obs`` and
            ``final_info`` in the infos) or ``DISABLED`` (reset ended copies with
            ``reset(options={"reset_mask": mask})``).
        render_mode: ``None`` only (a vector env does not draw; ``vectorization_mode="sync"``
            gives each copy its pictures).

    On an LSTM simulator the copies are its batch, which restarts copies on its own. On a
    physical twin the copies are one batched arm: a copy starts again from the twin's state
    at rest (the state tensors the twin lists in ``_batched_state``, which its ``rollout``
    uses too), and its first reading is a twin reset with that copy's episode seed, as the
    single env reads it. After that reading, the twin's measurement noise comes from the
    batched arm's one generator (seeded from copy 0's episode seed at every full reset), so
    the numbers equal N single envs' only with the noise off (``noise_mm = 0``), to float32
    rounding; with the noise on they share its distribution, not its draws.
    """

    metadata: dict[str, Any] = {
        "autoreset_mode": gymnasium.vector.AutoresetMode.NEXT_STEP,
        "render_modes": [],
        "render_fps": 10,
    }

    def __init__(
        self,
        num_envs: int = 1,
        robot: str = "i-support",
        model: str = "",
        simple: str = "",
        data: str = "",
        seed: int = 0,
        render_mode: str | None = None,
        autoreset_mode: Any = gymnasium.vector.AutoresetMode.NEXT_STEP,
        robot_settings: Any = None,
        **task: Any,
    ) -> None:
        import torch

        from harness import UserError
        from harness_plugins.controllers.trpo_env import TrackingCore
        from harness_plugins.controllers.trpo_gym import TrackingGymEnv

        modes = gymnasium.vector.AutoresetMode
        if isinstance(num_envs, bool) or not isinstance(num_envs, numbers.Integral) or num_envs < 1:
            raise UserError(f"tracking vector env: num_envs must be a whole number of at least 1, got {num_envs!r}")
        num_envs = int(num_envs)  # a numpy integer too
        try:
            self.autoreset_mode = autoreset_mode if isinstance(autoreset_mode, modes) else modes(autoreset_mode)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in modes)
            raise UserError(f"tracking vector env: autoreset_mode {autoreset_mode!r} is not one of {choices}") from None
        if render_mode is not None:
            raise UserError(
                f"tracking vector env: render_mode {render_mode!r}: the vector env does not draw "
                "(make_vec(..., vectorization_mode='sync') gives each copy its pictures)"
            )
        # one single env builds what every copy shares (and checks the keywords as it does)
        single = TrackingGymEnv(
            robot=robot, model=model, simple=simple, data=data, seed=seed, robot_settings=robot_settings, **task
        )
        backend, self.task = single.core.backend, single.task
        bank = (single.core.points, single.core.lengths)
        self.num_envs = n = num_envs
        self.render_mode = None
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, n)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, n)
        self.metadata = {
            **type(self).metadata,
            "autoreset_mode": self.autoreset_mode,
            "render_fps": single.metadata["render_fps"],
        }
        if single.core.learned:
            self.core = TrackingCore(backend, self.task, bank, batch_size=n, seed=seed)
        else:
            batched = getattr(backend, "_batched_state", None)
            if not callable(batched):
                raise UserError(
                    f"robot {backend.spec.name}: the tracking vector env restarts copies of one batched robot, "
                    "which needs the robot's state by batch row (a physical twin's); "
                    "use make_vec(..., vectorization_mode='sync')"
                )
            # the first reading of each episode: a reset of a copy of the robot, as the single env reads it
            self._reader = copy.deepcopy(backend)
            self._reader.reset(seed=0, batch_size=1)
            self._rest = {name: getattr(self._reader, name).clone() for name in self._reader._batched_state()}
            self.core = TrackingCore(backend, self.task, bank, batch_size=1, seed=seed)
            self._widen(n)
            backend.reset(seed=seed, batch_size=n)
        self.gens = [torch.Generator().manual_seed(seed + i) for i in range(n)]
        self._autoreset = np.zeros(n, dtype=bool)
        self._started = False

    def _widen(self, n: int) -> None:
        """The core's per-copy state from one copy to ``n``."""
        import torch

        core = self.core
        for name in _PER_COPY:
            value = getattr(core, name)
            setattr(core, name, value.expand(n, *value.shape[1:]).clone())
        core.B, core.rows = n, torch.arange(n)
        # a per-copy tensor the core gained and this list lacks would be broadcast silently
        left = [k for k, v in vars(core).items() if isinstance(v, torch.Tensor) and v.dim() and len(v) == 1]
        left = [k for k in left if k not in ("points", "lengths")]
        if n > 1 and left:
            raise RuntimeError(f"TrackingCore holds per-copy state the vector env does not widen: {left}")

    def _start(self, rows: list[int], full: bool = False) -> None:
        """Start new episodes in ``rows``: copy i's draws from its own generator, in the
        order ``TrackingCore.reset`` draws them for the single env."""
        import torch

        core, task = self.core, self.task
        gain, shift = task.settings.gain_jitter, task.settings.offset_jitter
        picks, seeds, gains, shifts = [], [], [], []
        for i in rows:
            g = self.gens[i]
            picks.append(torch.randint(0, len(core.lengths), (1,), generator=g))
            if not core.learned:
                seeds.append(int(torch.randint(0, 2**31, (1,), generator=g)))
            if gain:
                gains.append(1 + gain * (2 * torch.rand(1, task.k, generator=g) - 1))
            if shift:
                shifts.append(shift * (2 * torch.rand(1, 3, generator=g) - 1))
        idx, pick, P = torch.tensor(rows), torch.cat(picks), task.P
        core.traj[idx] = core.points[pick]
        core.n[idx] = core.lengths[pick]
        if core.learned:  # TrackingCore.reset's Alg. 3 start, for these rows
            T = core.T
            start = core.rest.expand(len(idx), T + 1, P).clone()
            start[:, :, :3] = core.traj[idx, : T + 1].flip(1)
            past = core.backend.hx.clone()
            past[idx] = start
            mask = torch.zeros(core.B, dtype=torch.bool)
            mask[idx] = True
            core.backend.reset_history(past, bridge=True, mask=mask)
            core.t[idx] = T
            core.hist[idx] = torch.cat([start, start[:, -1:].expand(-1, max(0, 4 - (T + 1)), -1)], dim=1)[:, :4]
        else:
            if full:  # the batched arm's own noise, reproducible from the copies' seeds
                core.backend.reset(seed=seeds[0], batch_size=core.B)
            x = torch.cat([self._reader.reset(seed=s, batch_size=1).reshape(1, P) for s in seeds]).to(torch.float32)
            robot = core.backend
            for name, dim in robot._batched_state().items():
                now = getattr(robot, name)
                shape = list(now.shape)
                shape[dim] = len(idx)
                setattr(robot, name, now.index_copy(dim, idx, self._rest[name].expand(*shape)))
            core.t[idx] = 0
            core.hist[idx] = x[:, None].expand(-1, 4, -1)
        core.tau_prev[idx] = 0.0
        core.err_prev[idx] = 0.0
        core.err_avg[idx] = 0.0
        if gain:
            core.gain[idx] = torch.cat(gains)
        if shift:
            core.offset[idx] = torch.cat(shifts).repeat(1, P // 3)
        core.ep_err_sum[idx] = 0.0
        core.ep_steps[idx] = 0.0

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start new episodes in every copy, or in ``options["reset_mask"]``'s; ``seed``: an
        int seeds copy i with ``seed + i``, a list one seed (or None) per copy."""
        n = self.num_envs
        if seed is None:
            seeds: list[Any] = [None] * n
        elif isinstance(seed, numbers.Integral):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"tracking vector env: {len(seeds)} seeds for {n} copies")
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"])
            if mask.shape != (n,) or mask.dtype != np.bool_ or not mask.any():
                raise ValueError(f"tracking vector env: options['reset_mask'] must be {n} booleans, at least one True")
        rows = np.flatnonzero(mask).tolist()
        for i in rows:
            if seeds[i] is not None:
                self.gens[i].manual_seed(int(seeds[i]))
        self._start(rows, full=bool(mask.all()))
        self._autoreset[mask] = False
        self._started = True
        return self.core.observation().numpy(), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every copy with its row of ``actions`` ``(num_envs, k)``; copies whose episode
        ended start again as ``autoreset_mode`` says."""
        import torch

        if not self._started:
            raise RuntimeError("tracking vector env: call reset() before step()")
        n, k = self.num_envs, self.task.k
        a = np.array(actions, dtype=np.float32)
        if a.size != n * k:
            raise ValueError(f"tracking vector env: the actions must be {n} rows of {k} numbers, got shape {a.shape}")
        a = a.reshape(n, k)
        mode = gymnasium.vector.AutoresetMode
        restart = self._autoreset.copy() if self.autoreset_mode is mode.NEXT_STEP else np.zeros(n, dtype=bool)
        if self.autoreset_mode is mode.DISABLED and self._autoreset.any():
            ended = np.flatnonzero(self._autoreset).tolist()
            raise ValueError(
                f"tracking vector env: copies {ended} ended their episodes; with autoreset_mode DISABLED reset them "
                "first (reset(options={'reset_mask': mask}))"
            )
        bad = ~np.isfinite(a).all(axis=1) & ~restart  # a restarting copy's action is ignored, as gymnasium does
        if bad.any():
            # the action mapping clips, but a NaN passes any clip: it must never reach the robot
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(
                f"tracking vector env: each action must be {k} finite numbers; copy {i} got {a[i].tolist()}"
            )
        a[restart] = 0.0  # stepped with the others (one batched robot), then started again
        obs_t, reward_t, done_t, info_t = self.core.step(torch.from_numpy(a))
        rewards = reward_t.numpy().astype(np.float64)
        truncations = done_t.numpy().copy()
        terminations = np.zeros(n, dtype=bool)
        values = {key: info_t[key].numpy() for key in _INFO_KEYS}
        obs = obs_t.numpy()
        infos: dict[str, Any] = {}
        if self.autoreset_mode is mode.SAME_STEP and truncations.any():
            ended = np.flatnonzero(truncations)
            final_obs = np.full(n, None, dtype=object)
            for i in ended:
                final_obs[i] = obs[i].copy()
            infos |= {"final_obs": final_obs, "_final_obs": truncations.copy()}
            infos |= {"final_info": _masked(values, truncations), "_final_info": truncations.copy()}
            restart = truncations.copy()
        if restart.any():
            self._start(np.flatnonzero(restart).tolist())
            obs = self.core.observation().numpy()
            if self.autoreset_mode is mode.NEXT_STEP:
                rewards[restart] = 0.0
                truncations[restart] = False
        infos |= _masked(values, ~restart)
        self._autoreset = terminations | truncations
        return obs, rewards, terminations, truncations, infos


def _masked(values: dict[str, np.ndarray], present: np.ndarray) -> dict[str, Any]:
    """gymnasium's vector infos: each value per copy (0 where absent) and its mask ``_key``."""
    if not present.any():
        return {}
    out: dict[str, Any] = {}
    for key, v in values.items():
        out[key] = np.where(present, v, 0).astype(np.float32)
        out[f"_{key}"] = present.copy()
    return out


def sb3_vec_env(env: TrackingVectorEnv) -> Any:
    """stable-baselines3's ``VecEnv`` over a tracking vector env built with
    ``autoreset_mode=SAME_STEP`` (sb3's own convention: an ended copy starts again in the
    same step, its last observation in ``info["terminal_observation"]`` and
    ``info["TimeLimit.truncated"]`` set, as sb3's ``DummyVecEnv`` gives them). Wrap it in sb3's
    ``VecMonitor`` for episode returns. The copies are one env: ``get_attr`` and ``env_method``
    read it or run the method once and give every index that one result. Needs
    stable-baselines3 (the ``bench`` extra)."""
    from harness import UserError

    try:
        from stable_baselines3.common.vec_env import VecEnv
    except ImportError:
        raise UserError("sb3_vec_env needs stable-baselines3: pip install -c constraints.txt -e '.[bench]'") from None
    if env.unwrapped.metadata.get("autoreset_mode") is not gymnasium.vector.AutoresetMode.SAME_STEP:
        raise UserError(
            "sb3_vec_env: build the vector env with autoreset_mode=gymnasium.vector.AutoresetMode.SAME_STEP "
            "(sb3 resets an ended copy in the same step)"
        )

    class TrackingSB3VecEnv(VecEnv):
        """The tracking vector env as sb3 steps vector envs (``reset() -> obs``, ``step -> obs,
        rewards, dones, infos``)."""

        def __init__(self) -> None:
            # before sb3's __init__, which reads render_mode through get_attr
            self.env = env
            self._actions: np.ndarray | None = None
            super().__init__(env.num_envs, env.single_observation_space, env.single_action_space)

        def reset(self) -> np.ndarray:
            # sb3's seed(s) seeds copy i with s + i: the same list the vector env takes
            seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
            obs, _ = self.env.reset(seed=seeds)
            self._reset_seeds()
            self._reset_options()
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
            obs, rewards, terminated, truncated, info = self.env.step(self._actions)
            dones = terminated | truncated
            final = info.get("final_info", {})
            infos: list[dict[str, Any]] = []
            for i in range(self.num_envs):
                src = final if dones[i] else info
                one: dict[str, Any] = {
                    key: src[key][i] for key in _INFO_KEYS if src.get(f"_{key}", [False] * (i + 1))[i]
                }
                one["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                if dones[i]:
                    one["terminal_observation"] = info["final_obs"][i]
                infos.append(one)
            return obs, rewards.astype(np.float32), dones, infos

        def close(self) -> None:
            self.env.close()

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(self.env, attr_name) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            setattr(self.env, attr_name, value)

        def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any) -> list[Any]:
            # the copies are one env: the method runs once (not once per index), its result given to each
            result = getattr(self.env, method_name)(*args, **kwargs)
            return [result for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
            return [False for _ in self._get_indices(indices)]

    return TrackingSB3VecEnv()


register_envs()
