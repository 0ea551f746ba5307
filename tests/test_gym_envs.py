"""The registered gymnasium environments as gymnasium, stable-baselines3 and torchrl expect them."""

import warnings

import gymnasium
import matplotlib
import numpy as np
import pytest
import torch

import harness_plugins.gym_envs  # noqa: F401  (registers the environments)
from harness import SettingError, UserError, datasets
from harness_plugins.models.nets import FMANN, FMLSTM
from harness_testplugin import LagArm

# stable-baselines3 and sb3-contrib are the optional `bench` extra, which CI installs; the
# README's plain test command (no extras) runs the rest of this file.
SB3 = "pip install -c constraints.txt -e '.[bench]'"


def _need_sb3() -> None:
    pytest.importorskip("stable_baselines3", reason=SB3)
    pytest.importorskip("sb3_contrib", reason=SB3)


ENV_IDS = ("harness/ISupportTracking-v0", "harness/AMISupportTracking-v0", "harness/LSTMSimTracking-v0")
# short episodes and small banks: the twins take a while per step, and these tests only
# need a few episodes of each env
SMALL = {"bank": 4, "n_min": 20, "n_max": 30}


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("gym-sim")
    ds = datasets.load(datasets.collect(LagArm(), "dynamic", 2000, d / "dynamic.mcap", progress=False))
    FMLSTM(horizon=2, epochs=20, batch_size=128).fit(ds, progress=False).save(d / "fm-lstm")
    FMANN(horizon=2, epochs=20, batch_size=128).fit(ds, progress=False).save(d / "fm-ann")
    return d


@pytest.fixture
def agg():
    """matplotlib's off-screen backend, so that the human mode opens no window in a test."""
    before = matplotlib.get_backend()
    matplotlib.use("agg")
    yield
    matplotlib.use(before)


def env_kwargs(env_id, sim_dir):
    """The keywords each registered env needs on top of the small task."""
    if env_id == "harness/LSTMSimTracking-v0":
        return {
            "model": str(sim_dir / "fm-lstm"),
            "simple": str(sim_dir / "fm-ann"),
            "data": str(sim_dir / "dynamic.mcap"),
            **SMALL,
        }
    return dict(SMALL)


def run_episode(env, seed=0, steps=None):
    """Step ``env`` with a fixed action until its episode ends (or ``steps``); the last info."""
    env.reset(seed=seed)
    action = np.full(env.action_space.shape, 0.2, dtype=np.float32)
    n = 0
    while True:
        _, _, terminated, truncated, info = env.step(action)
        n += 1
        if terminated or truncated or n == steps:
            return info


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_each_env_accepts_render_mode_and_draws_the_episode(env_id, sim_dir):
    env = gymnasium.make(env_id, render_mode="rgb_array", **env_kwargs(env_id, sim_dir))
    meta = env.unwrapped.metadata
    assert set(meta["render_modes"]) == {"human", "rgb_array"}
    assert meta["render_fps"] == env.unwrapped.task.spec.control_rate_hz
    env.reset(seed=0)
    first = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    run_episode(env, steps=10)
    later = env.render()
    assert later.shape == first.shape
    # the tip's path and the tip moved: the picture is not the one drawn at reset
    assert (later != first).any(axis=2).sum() > 50
    env.close()
    quiet = gymnasium.make(env_id, render_mode=None, **env_kwargs(env_id, sim_dir))
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="made without render_mode: nothing to draw"):
        assert quiet.render() is None


@pytest.mark.slow
@pytest.mark.parametrize(("env_id", "size"), [(ENV_IDS[0], 9), (ENV_IDS[1], 18), (ENV_IDS[2], 9)])
def test_the_v0_ids_keep_the_task_they_were_registered_with(env_id, size, sim_dir):
    """Alg. 3's observation as Table 6.4 writes it (Model 3: target, tip, error; the AM's
    Model 4 adds the mid-section and the last actuation), no jitter: not trpo's later defaults."""
    env = gymnasium.make(env_id, **env_kwargs(env_id, sim_dir))
    settings = env.unwrapped.task.settings
    assert env.observation_space.shape == (size,)
    assert (settings.preview, settings.integral_steps, settings.error_scale) == (0, 0, None)
    assert (settings.gain_jitter, settings.offset_jitter) == (0.0, 0.0)
    # a keyword still changes the task
    richer = gymnasium.make(env_id, **env_kwargs(env_id, sim_dir), preview=2)
    assert richer.observation_space.shape == (size + 6,)


def test_the_picture_shows_the_target_path_and_the_tip():
    """The target is drawn in grey, the tip's path in blue, the tip in red: each is there."""
    env = gymnasium.make("harness/ISupportTracking-v0", render_mode="rgb_array", **SMALL)
    run_episode(env, steps=8)
    img = env.render().astype(int)

    def near(rgb):
        return int((np.abs(img - np.array(rgb)).sum(axis=2) < 40).sum())

    assert near((153, 153, 153)) > 20  # the target's dashed grey line ("0.6")
    assert near((31, 119, 180)) > 5  # C0: the tip's path
    assert near((214, 39, 40)) > 5  # C3: the tip


def test_a_render_mode_outside_the_declared_ones_is_refused():
    with pytest.raises(UserError, match="render_mode 'ansi'"), pytest.warns(UserWarning, match="possible render_modes"):
        gymnasium.make("harness/ISupportTracking-v0", render_mode="ansi", **SMALL)


def test_an_unknown_keyword_is_python_s_type_error_and_a_bad_value_a_setting_error():
    # wrappers probe optional keywords and drop the ones refused with this exact TypeError
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):
        gymnasium.make("harness/ISupportTracking-v0", frameskip=4, **SMALL)
    with pytest.raises(SettingError, match="bank"):
        gymnasium.make("harness/ISupportTracking-v0", bank=-1)


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0]])
def test_an_action_that_is_not_finite_or_of_the_wrong_size_never_reaches_the_robot(bad):
    env = gymnasium.make("harness/ISupportTracking-v0", disable_env_checker=True, **SMALL)
    env.reset(seed=0)
    robot = env.unwrapped.core.backend
    stepped = []
    robot.step = lambda u: stepped.append(u)
    with pytest.raises(ValueError, match="3 finite numbers"):
        env.step(np.array(bad, dtype=np.float32))
    assert stepped == []


def test_the_human_mode_draws_every_step_in_a_pyplot_figure(agg):
    import matplotlib.pyplot as plt

    figures = set(plt.get_fignums())
    env = gymnasium.make("harness/ISupportTracking-v0", render_mode="human", **SMALL)
    with pytest.warns(UserWarning, match="non-interactive backend 'agg': no window will show"):
        env.reset(seed=0)
    for _ in range(3):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert env.render() is None
    (number,) = set(plt.get_fignums()) - figures
    fig = plt.figure(number)
    tip_path = fig.axes[0].lines[1]
    assert len(tip_path.get_xdata()) == 1 + 3  # a point at reset and one per step
    env.close()
    assert not plt.fignum_exists(fig.number)


# gymnasium warns about any unbounded Box: the observation is standardised positions and
# errors, which have no bound; and the human mode says that agg shows no window
ACCEPTED = (
    "observation space minimum value is -infinity",
    "observation space maximum value is infinity",
    "non-interactive",
)


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_each_env_passes_gymnasium_s_and_sb3_s_checkers(env_id, sim_dir, agg):
    _need_sb3()
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    kwargs = env_kwargs(env_id, sim_dir)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        # the render check too: it builds the env again in each declared render mode
        check_env(gymnasium.make(env_id, render_mode="rgb_array", **kwargs).unwrapped)
        sb3_check_env(gymnasium.make(env_id, render_mode="rgb_array", **kwargs).unwrapped, skip_render_check=False)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ACCEPTED)]
    assert unexpected == []


def _train_sb3(venv, steps):
    from sb3_contrib import TRPO

    model = TRPO("MlpPolicy", venv, n_steps=256, batch_size=128, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=steps)
    changed = any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))
    return model, changed


# the AM-I-Support twin steps about four times slower than the I-Support's (two PCC modules)
@pytest.mark.slow
@pytest.mark.parametrize(("env_id", "steps"), [(ENV_IDS[0], 2048), (ENV_IDS[1], 1024), (ENV_IDS[2], 2048)])
def test_sb3_trains_on_each_env_through_make_vec_env(env_id, steps, sim_dir):
    _need_sb3()
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    torch.set_num_threads(1)
    # make_vec_env asks for render_mode="rgb_array": the failure this guards against
    venv = make_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=DummyVecEnv, env_kwargs=env_kwargs(env_id, sim_dir))
    model, changed = _train_sb3(venv, steps)
    assert model.num_timesteps >= steps and changed
    # whole episodes went through the vector env's resets (Monitor records each one)
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert len(lengths) >= 4 and all(SMALL["n_min"] - 4 <= n <= SMALL["n_max"] for n in lengths)
    assert all(np.isfinite(ep["r"]) and ep["r"] < 0 for ep in model.ep_info_buffer)
    assert venv.get_images()[0].shape[2] == 3
    venv.close()


@pytest.mark.slow
def test_sb3_trains_through_subprocesses(sim_dir):
    _need_sb3()
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # a worker process has gymnasium's registry without ours (under pytest, or in a notebook,
    # no __main__ imports harness_plugins.gym_envs for it): the module:id form imports it there
    env_id = "harness_plugins.gym_envs:harness/LSTMSimTracking-v0"
    kwargs = env_kwargs("harness/LSTMSimTracking-v0", sim_dir)
    venv = make_vec_env(env_id, n_envs=2, seed=0, vec_env_cls=SubprocVecEnv, env_kwargs=kwargs)
    try:
        model, changed = _train_sb3(venv, 512)
        assert model.num_timesteps >= 512 and changed and len(model.ep_info_buffer) >= 4
        assert venv.get_images()[0].shape[2] == 3  # each worker draws its own picture
    finally:
        venv.close()


def test_our_trpo_trains_through_torchrl_s_gym_env(sim_dir):
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    from harness_plugins.controllers.settings import TRPOSettings
    from harness_plugins.controllers.trpo import train

    torch.set_num_threads(1)
    # GymEnv passes frameskip, and drops it on the TypeError of an unknown keyword
    env = GymEnv("harness/LSTMSimTracking-v0", **env_kwargs("harness/LSTMSimTracking-v0", sim_dir))
    check_env_specs(env)
    pnet, curve = train(env, TRPOSettings(steps=512, n_envs=1, steps_per_batch=256, seed=0), progress=False)
    assert len(curve) == 2 and all(np.isfinite(c["mean_reward"]) for c in curve)
    assert any(c["accepted"] for c in curve)
