"""Steps/s of the native tracking vector env against gymnasium's ``SyncVectorEnv``.

The native vector env (``harness_plugins.gym_envs.TrackingVectorEnv``, what
``gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")`` returns)
steps all its copies as one batched robot; ``vectorization_mode="sync"`` steps N single
envs one after the other. Both run the registered task on the I-Support twin
(``harness/ISupportTracking-v0``, its v0 keywords: 60-120 point episodes, a bank of 256),
with uniform random actions in [-1, 1] and gymnasium's default autoreset (next step), so
that episode ends and restarts are part of the cost. ``steps/s = copies x step() calls per
second``, on one thread; the envs are measured interleaved, round after round
(``--rounds``), so that each sees the same machine load, and the table gives each one's
median. The load average is printed with it.

Then, unless ``--skip trpo``, sb3-contrib's TRPO (``trpo_vs_sb3.py``'s hyperparameters, 1024
steps per update) trains ``--trpo-steps`` steps on the native vector env through
``sb3_vec_env`` (``--trpo-copies`` copies, 64 by default) and on the env alone as sb3's users
build it (``make_vec_env``: 8 single envs in a ``DummyVecEnv``, unless ``--skip trpo-dummy``),
with the native env's own rate without a learner for comparison. Needs the ``bench`` extra
(``pip install -c constraints.txt -e '.[bench]'``).

Run: ``python benchmarks/vector_env.py [--copies 64] [--sync 8] [--seconds 5] [--rounds 3]
[--trpo-steps 8192] [--skip trpo trpo-dummy]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import gymnasium
import numpy as np
import torch

import harness_plugins.gym_envs  # noqa: F401  (registers the ids)

ENV_ID = "harness/ISupportTracking-v0"


def rate(env: Any, seconds: float, seed: int = 0) -> float:
    """Copies x ``step`` calls per second of vector env ``env`` under random actions."""
    rng = np.random.default_rng(seed)
    shape = (env.num_envs, *env.single_action_space.shape)
    actions = [rng.uniform(-1.0, 1.0, shape).astype(np.float32) for _ in range(16)]
    env.reset(seed=seed)
    env.step(actions[0])  # warm-up
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds or calls < 3:
        env.step(actions[calls % len(actions)])
        calls += 1
    return env.num_envs * calls / (time.perf_counter() - t0)


def trpo(venv: Any, steps: int, n_steps: int) -> float:
    """Training steps/s of sb3-contrib's TRPO (``trpo_vs_sb3.py``'s configuration) on sb3 vector env ``venv``."""
    from trpo_vs_sb3 import sb3_trpo  # this folder is the script's: on sys.path

    model = sb3_trpo(venv, n_steps=n_steps)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    return model.num_timesteps / (time.perf_counter() - t0)


def main() -> None:
    """Print the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--copies", type=int, default=64, help="copies of the native vector env")
    ap.add_argument("--sync", type=int, default=8, help="single envs in gymnasium's SyncVectorEnv")
    ap.add_argument("--seconds", type=float, default=5.0, help="per measurement")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--trpo-steps", type=int, default=8192)
    ap.add_argument("--trpo-copies", type=int, default=64)
    ap.add_argument("--skip", nargs="*", default=[], choices=["trpo", "trpo-dummy"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    load = [os.getloadavg()[0]]
    envs = {
        f"native x {args.copies} (vector_entry_point)": gymnasium.make_vec(
            ENV_ID, num_envs=args.copies, vectorization_mode="vector_entry_point"
        ),
        f"native x {args.sync} (vector_entry_point)": gymnasium.make_vec(
            ENV_ID, num_envs=args.sync, vectorization_mode="vector_entry_point"
        ),
        f"SyncVectorEnv x {args.sync} (sync)": gymnasium.make_vec(
            ENV_ID, num_envs=args.sync, vectorization_mode="sync"
        ),
    }
    runs: dict[str, list[float]] = {name: [] for name in envs}
    for _ in range(args.rounds):
        for name, env in envs.items():  # interleaved: every env in every round
            runs[name].append(rate(env, args.seconds))
        load.append(os.getloadavg()[0])
    print(
        f"{ENV_ID}, one thread; load average (1 min) during the runs: {min(load):.2f}-{max(load):.2f} "
        f"on {os.cpu_count()} cores"
    )
    sync = statistics.median(runs[f"SyncVectorEnv x {args.sync} (sync)"])
    print(f"{'vector env':<34} {'steps/s':>10} {'x sync':>7}   (median of {args.rounds} rounds of {args.seconds:g} s)")
    for name, values in runs.items():
        med = statistics.median(values)
        print(f"{name:<34} {med:>10,.0f} {med / sync:>7.1f}")
    for env in envs.values():
        env.close()
    if "trpo" in args.skip:
        return
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor

    from harness_plugins.gym_envs import sb3_vec_env

    n = args.trpo_copies
    per_update = 1024
    load = [os.getloadavg()[0]]
    same_step = gymnasium.vector.AutoresetMode.SAME_STEP
    native = gymnasium.make_vec(ENV_ID, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=same_step)
    alone = rate(native, args.seconds)
    rows = [(f"native x {n} alone (no learner)", alone)]
    rows.append(
        (f"TRPO on native x {n} (sb3_vec_env)", trpo(VecMonitor(sb3_vec_env(native)), args.trpo_steps, per_update // n))
    )
    load.append(os.getloadavg()[0])
    if "trpo-dummy" not in args.skip:
        dummy = make_vec_env(ENV_ID, n_envs=8, seed=0)
        rows.append(("TRPO on DummyVecEnv x 8 (make_vec_env)", trpo(dummy, args.trpo_steps, per_update // 8)))
        load.append(os.getloadavg()[0])
    print()
    print(
        f"sb3-contrib TRPO, {args.trpo_steps} steps, {per_update} per update; load average (1 min): "
        f"{min(load):.2f}-{max(load):.2f}"
    )
    for name, value in rows:
        print(f"{name:<40} {value:>10,.0f} steps/s")


if __name__ == "__main__":
    main()
