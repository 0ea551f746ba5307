"""Our TRPO against sb3-contrib's TRPO on the same tracking task and simulator.

Both train on the registered gymnasium environment ``harness/LSTMSimTracking-v0`` (an
LSTM simulator fitted on the I-Support twin, thesis §6.3; ``--env i-support`` or
``--env am-i-support``: on the twin itself, ``harness/ISupportTracking-v0`` or
``harness/AMISupportTracking-v0``, with no simulator to build) with the same
hyperparameters (Table 6.6 and stable-baselines' TRPO defaults: 1024 steps per batch,
gamma 0.99, lambda 0.98, max KL 0.005, 10 CG iterations, damping 1e-2, a line search
of up to 10 tries, 2 x 64 tanh policy and critic, log-std -1, rewards x 0.1, critic
Adam 1e-3 for 5 epochs of 256), the same number of steps and the same seed. The line
searches differ in one point: sb3-contrib halves from the first retry, ours (by default)
retries first at the KL boundary measured at the full step (``rescale_to_boundary``;
``--halving`` turns that off). Ours runs twice: on that gymnasium env through torchrl's
``GymWrapper`` (8 copies in gymnasium's ``SyncVectorEnv``, like sb3's 8 in a
``DummyVecEnv``, which sb3 builds from the env's id with ``make_vec_env``, as a user
would), and, on the simulator only, on the native batched torchrl env (``--n-envs``
simulators in one tensor, 32 by default). ``--set KEY=VALUE`` changes a task setting of
the env for every learner. Each trained policy is then evaluated deterministically on the
same 20 episodes of the nominal arm (the task's training-only jitters off). Prints
steps/s, the evaluation error in mm and the wall time; the last line is the vector env
alone, stepped with no learner: no library can train on it faster than that.

    pip install -e '.[bench]'
    python benchmarks/trpo_vs_sb3.py [--steps 200000] [--workdir DIR] [--halving]
    python benchmarks/trpo_vs_sb3.py --env i-support --steps 100000 --skip ours-gym env-alone
"""

from __future__ import annotations

import argparse
import logging
import tempfile
import time
import tomllib
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from harness import SettingError, datasets, plugins
from harness_plugins.controllers.settings import TaskSettings, TRPOSettings
from harness_plugins.controllers.trpo import TRPOController, train
from harness_plugins.controllers.trpo_env import make_torchrl_env
from harness_plugins.gym_envs import V0_TASK  # (importing it registers the environments)
from harness_plugins.models.nets import FMANN, FMLSTM

ENV_IDS = {
    "lstm-sim": "harness/LSTMSimTracking-v0",
    "i-support": "harness/ISupportTracking-v0",
    "am-i-support": "harness/AMISupportTracking-v0",
}


def build_simulator(work: Path) -> dict[str, str]:
    """Dynamic babbling on the I-Support twin and the two forward models (cached in work)."""
    data = work / "dynamic.mcap"
    if not data.exists():
        datasets.collect(plugins.instantiate(plugins.get_robot("i-support")), "dynamic", 10000, data, progress=False)
    ds = None
    for cls, name in ((FMANN, "fm-ann"), (FMLSTM, "fm-lstm")):
        if not (work / name / "meta.json").exists():
            ds = ds or datasets.load(data)
            cls(horizon=3).fit(ds, progress=False).save(work / name)
    return {"model": str(work / "fm-lstm"), "simple": str(work / "fm-ann"), "data": str(data)}


# sb3's values (trpo's own defaults differ: docs/learning.md), so that both learners get the
# same hyperparameters
OURS = {"init_log_std": -1.0, "gamma": 0.99, "lam": 0.98}
# the jitters are training's randomisation of the arm (TaskSettings: "training only"); a
# policy is judged on the arm itself, as the harness's suites do
NOMINAL = {"gain_jitter": 0.0, "offset_jitter": 0.0}


def evaluate(env_id: str, policy, kwargs: dict, episodes: int = 20, seed: int = 123) -> float:
    """Mean episode tracking error (mm) of a deterministic policy ``obs -> action``, on
    the nominal arm (no jitter)."""
    env = gym.make(env_id, **{**kwargs, **NOMINAL}, seed=seed)
    errs = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            obs, _, term, trunc, info = env.step(policy(obs))
            done = term or trunc
        errs.append(info["episode_error_mm"])
    return float(np.mean(errs))


def sb3_trpo(venv, n_steps: int, seed: int = 0):
    """sb3-contrib's TRPO as this comparison configures it (a 64-64 tanh policy, target KL
    0.005, 10 conjugate-gradient steps, a line search halving up to 10 times), on sb3 vector
    env ``venv``, ``n_steps`` per copy per update."""
    from sb3_contrib import TRPO

    return TRPO(
        "MlpPolicy",
        venv,
        learning_rate=1e-3,
        n_steps=n_steps,
        batch_size=128,
        gamma=0.99,
        gae_lambda=0.98,
        target_kl=0.005,
        cg_max_steps=10,
        cg_damping=1e-2,
        line_search_shrinking_factor=0.5,
        line_search_max_iter=10,
        n_critic_updates=5,
        normalize_advantage=True,
        seed=seed,
        device="cpu",
        policy_kwargs={"net_arch": [64, 64], "activation_fn": nn.Tanh, "log_std_init": -1.0},
    )


def run_sb3(env_id: str, kwargs: dict, steps: int, seed: int) -> tuple[float, float]:
    from stable_baselines3.common.env_util import make_vec_env

    # from the id, as sb3's users build it (it asks for render_mode="rgb_array"); the reward
    # scale goes on after sb3's Monitor, which so records the task's own returns
    venv = make_vec_env(
        env_id,
        n_envs=8,
        seed=seed,
        env_kwargs={**kwargs, "seed": seed},
        wrapper_class=gym.wrappers.TransformReward,
        wrapper_kwargs={"func": lambda r: 0.1 * r},
    )
    model = sb3_trpo(venv, n_steps=128, seed=seed)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    rate = steps / (time.perf_counter() - t0)
    err = evaluate(env_id, lambda o: model.predict(o, deterministic=True)[0], kwargs)
    return rate, err


def _policy_fn(pnet):
    def act(obs):
        with torch.no_grad():
            return pnet(torch.as_tensor(obs, dtype=torch.float32)[None])[0][0].numpy()

    return act


def vector_env(env_id: str, kwargs: dict, seed: int, n: int = 8) -> gym.vector.SyncVectorEnv:
    """``n`` copies (seeds seed .. seed + n - 1) in gymnasium's ``SyncVectorEnv``, like
    sb3's ``DummyVecEnv``; an episode's end resets in the same step, as torchrl's
    ``GymWrapper`` requires."""
    return gym.vector.SyncVectorEnv(
        [lambda i=i: gym.make(env_id, **kwargs, seed=seed + i) for i in range(n)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )


def env_alone(env_id: str, kwargs: dict, seed: int, steps: int = 16_000) -> float:
    """Steps/s of the vector env with no learner (zero actions): the ceiling for any
    library that trains on it."""
    env = vector_env(env_id, kwargs, seed)
    env.reset(seed=seed)
    a = np.zeros((env.num_envs, *env.single_action_space.shape), dtype=np.float32)
    t0 = time.perf_counter()
    for _ in range(steps // env.num_envs):
        env.step(a)
    return steps / (time.perf_counter() - t0)


def run_ours_gym(env_id: str, kwargs: dict, steps: int, seed: int, rescale: bool) -> tuple[float, float]:
    from torchrl.envs import GymWrapper

    env = GymWrapper(vector_env(env_id, kwargs, seed))
    cfg = TRPOSettings(steps=steps, n_envs=8, seed=seed, rescale_to_boundary=rescale, **OURS)
    t0 = time.perf_counter()
    pnet, _ = train(env, cfg, progress=False)
    rate = steps / (time.perf_counter() - t0)
    return rate, evaluate(env_id, _policy_fn(pnet), kwargs)


def run_ours_native(kwargs: dict, task: dict, steps: int, seed: int, n_envs: int, rescale: bool) -> tuple[float, float]:
    from harness_plugins.robots.lstm_sim import LSTMSimulator

    ctl = TRPOController(init_log_std=-1.0)
    # the task of the registered env (its v0 settings, then --set), in one batched env
    run = {"steps": steps, "n_envs": n_envs, "seed": seed, "rescale_to_boundary": rescale}
    cfg = TRPOSettings.from_config({**run, **OURS, **V0_TASK, **task})
    core = ctl._core(
        LSTMSimulator(model=kwargs["model"], simple=kwargs["simple"]),
        Path(kwargs["data"]),
        cfg,
        LSTMSimulator(model=kwargs["model"]).spec,
    )
    t0 = time.perf_counter()
    pnet, _ = train(make_torchrl_env(core), cfg, progress=False)
    rate = steps / (time.perf_counter() - t0)
    return rate, evaluate(ENV_IDS["lstm-sim"], _policy_fn(pnet), {**kwargs, **task})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--env", choices=sorted(ENV_IDS), default="lstm-sim", help="the registered env to train on")
    ap.add_argument("--workdir", type=Path, help="reuse the simulator built there")
    ap.add_argument("--n-envs", type=int, default=TRPOSettings().n_envs, help="simulators in our native env")
    ap.add_argument("--halving", action="store_true", help="our line search halves from the first retry, as sb3's")
    ap.add_argument("--skip", nargs="*", default=[], choices=["sb3", "ours-gym", "ours-native", "env-alone"])
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a task setting of the env (TaskSettings, e.g. gain_jitter=0), for every learner",
    )
    args = ap.parse_args()
    env_id = ENV_IDS[args.env]
    task = {}
    for item in args.set:  # values as TOML literals, as the harness's own --set reads them
        key, eq, raw = item.partition("=")
        if not eq:
            ap.error(f"--set {item!r}: use KEY=VALUE")
        try:
            task[key.strip()] = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            task[key.strip()] = raw
    try:
        TaskSettings.from_config(task, owner="--set")  # before any training starts
    except SettingError as exc:
        ap.error(str(exc))
    torch.set_num_threads(1)
    import torchrl  # noqa: F401  (sets up its logger, quieted next)

    logging.getLogger("torchrl").setLevel(logging.WARNING)  # GymWrapper's spec notices
    if args.env == "lstm-sim":
        work = args.workdir or Path(tempfile.mkdtemp())
        work.mkdir(parents=True, exist_ok=True)
        kwargs = build_simulator(work)
    else:
        kwargs = {}  # the id names the twin: nothing to build
    env_kwargs = {**kwargs, **task}
    what = f"{env_id} {task}" if task else env_id
    print(f"{what}: {args.steps} steps, seed {args.seed}, one thread; eval: 20 deterministic episodes, no jitter")
    rows = []
    t_start = time.perf_counter()
    if "ours-native" not in args.skip and args.env == "lstm-sim":  # a batched env of simulators only
        name = f"ours, native batched env ({args.n_envs})"
        rows.append((name, *run_ours_native(kwargs, task, args.steps, args.seed, args.n_envs, not args.halving)))
    if "ours-gym" not in args.skip:
        rate, err = run_ours_gym(env_id, env_kwargs, args.steps, args.seed, not args.halving)
        rows.append(("ours, gymnasium env x 8", rate, err))
    if "sb3" not in args.skip:
        rows.append(("sb3-contrib TRPO, gymnasium env x 8", *run_sb3(env_id, env_kwargs, args.steps, args.seed)))
    for name, rate, err in rows:
        print(f"{name:<38} {rate:>10,.0f} steps/s   eval error {err:6.2f} mm")
    print(f"{'wall time (training and evaluation)':<38} {time.perf_counter() - t_start:>10,.0f} s")
    if "env-alone" not in args.skip:
        rate = env_alone(env_id, env_kwargs, args.seed)
        print(f"{'gymnasium env x 8 alone (no learner)':<38} {rate:>10,.0f} steps/s")


if __name__ == "__main__":
    main()
