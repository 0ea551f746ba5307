"""The registered gymnasium environments as gymnasium, stable-baselines3 and torchrl expect them."""

import re
import warnings

import gymnasium
import matplotlib
import numpy as np
import pytest
import torch

import harness_plugins.gym_envs  # noqa: F401  (registers the environments)
from harness import SettingError, UserError, datasets, plugins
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


@pytest.fixture(autouse=True)
def _sb3_logs_in_tmp_path(monkeypatch, tmp_path):
    """stable-baselines3 makes a log folder for every model (SB3-<time> in the system's
    temporary folder unless SB3_LOGDIR says where): keep them in the test's own folder."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3"))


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


# ---------------------------------------------------------------------------- vector env

MODES = gymnasium.vector.AutoresetMode
# float32 rounding: the twins' batched float64 arm gives the single envs' numbers to the
# bit; the LSTM simulator's float32 batch differs from its batch of one by a few ulps
F32 = {"rtol": 1e-6, "atol": 1e-6}


@pytest.fixture
def quiet_twins(monkeypatch):
    """The twins built with their measurement noise off (the robot setting ``noise_mm=0``)
    for every env a test builds, the twins' and the LSTM simulator's alike (whose envs take no
    ``robot_settings``)."""
    real = plugins.instantiate

    def instantiate(record, config=None):
        if record.kind == "robot":
            config = {"noise_mm": 0.0, **(config or {})}
        return real(record, config)

    monkeypatch.setattr(plugins, "instantiate", instantiate)


def make_native(env_id, n, sim_dir, mode=MODES.NEXT_STEP, **extra):
    kwargs = {**env_kwargs(env_id, sim_dir), **extra}
    return gymnasium.make_vec(
        env_id, num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode=mode, **kwargs
    )


def make_sync(env_id, n, sim_dir, mode=MODES.NEXT_STEP):
    """gymnasium's SyncVectorEnv of ``n`` single envs (``reset(seed=s)`` seeds env i with s + i)."""
    kwargs = env_kwargs(env_id, sim_dir)
    return gymnasium.make_vec(
        env_id, num_envs=n, vectorization_mode="sync", vector_kwargs={"autoreset_mode": mode}, **kwargs
    )


def assert_same_infos(native, sync):
    """The same info keys, masks and values (``final_obs`` and ``final_info`` included)."""
    assert sorted(native) == sorted(sync)
    for key, want in sync.items():
        got = native[key]
        if key == "final_obs":
            for a, b in zip(got, want, strict=True):
                assert (a is None) == (b is None)
                if b is not None:
                    np.testing.assert_allclose(a, b, **F32)
        elif key == "final_info":
            assert_same_infos(got, want)
        else:
            assert got.dtype == want.dtype, key
            np.testing.assert_allclose(got, want, **F32, err_msg=key)


def test_make_vec_gives_the_native_vector_env_with_the_single_env_s_spaces():
    from harness_plugins.gym_envs import TrackingVectorEnv

    env_id = "harness/ISupportTracking-v0"
    venv = gymnasium.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", **SMALL)
    single = gymnasium.make(env_id, **SMALL)
    assert type(venv) is TrackingVectorEnv and venv.num_envs == 4
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space == gymnasium.spaces.Box(-np.inf, np.inf, (4, 9), np.float32)
    assert venv.action_space == gymnasium.spaces.Box(-1.0, 1.0, (4, 3), np.float32)
    assert venv.metadata["autoreset_mode"] is MODES.NEXT_STEP
    assert venv.metadata["render_fps"] == single.metadata["render_fps"]
    assert venv.spec.id == env_id and venv.spec.kwargs["vectorization_mode"] == "vector_entry_point"
    obs, info = venv.reset(seed=0)
    assert obs.shape == (4, 9) and obs.dtype == np.float32 and info == {}
    assert venv.observation_space.contains(obs)
    obs, rewards, terminated, truncated, _ = venv.step(venv.action_space.sample())
    assert venv.observation_space.contains(obs)
    assert rewards.shape == terminated.shape == truncated.shape == (4,) and rewards.dtype == np.float64
    # without a mode, make_vec prefers the vector entry point; the copies are one robot
    again = gymnasium.make_vec(env_id, num_envs=np.int64(2), **SMALL)
    assert type(again) is TrackingVectorEnv and again.core.B == 2 and again.core.backend.batch_size == 2


def _compare(native, sync, n, seed, steps_after=3, limit=120):
    """Step both with the same random actions until every copy has started a new episode
    and ``steps_after`` more steps; every result must agree. The steps on which only some
    copies ended (the others went on) are returned."""
    obs_n, info_n = native.reset(seed=seed)
    obs_s, info_s = sync.reset(seed=seed)
    np.testing.assert_allclose(obs_n, obs_s, **F32)
    assert info_n == info_s == {}
    rng = np.random.default_rng(seed)
    ended, partial, left = np.zeros(n, dtype=bool), [], steps_after
    for t in range(limit):
        actions = rng.uniform(-1.2, 1.2, (n, *native.single_action_space.shape)).astype(np.float32)
        got, want = native.step(actions), sync.step(actions)
        for a, b in zip(got[:4], want[:4], strict=True):
            assert a.dtype == b.dtype
            np.testing.assert_allclose(a, b, **F32, err_msg=f"step {t}")
        assert_same_infos(got[4], want[4])
        done = want[2] | want[3]
        if done.any() and not done.all():
            partial.append(t)
        ended |= done
        if ended.all():
            left -= 1
            if left < 0:
                return partial
    raise AssertionError(f"some copies never ended an episode in {limit} steps: {ended}")


@pytest.mark.parametrize("mode", [MODES.NEXT_STEP, MODES.SAME_STEP], ids=lambda m: m.value)
@pytest.mark.parametrize("env_id", [ENV_IDS[0], ENV_IDS[2]])
def test_the_copies_play_what_single_envs_reset_with_the_same_seeds_play(env_id, mode, sim_dir, quiet_twins):
    """N copies reset with seed s give, step by step, what N single envs reset with s + i
    give (gymnasium's SyncVectorEnv of them), across the autoreset boundary: observations,
    rewards, the flags and the infos (``final_obs``/``final_info`` in SAME_STEP)."""
    native, sync = make_native(env_id, 3, sim_dir, mode), make_sync(env_id, 3, sim_dir, mode)
    if env_id != ENV_IDS[2]:
        assert native.core.backend.noise_mm == 0.0 and sync.envs[0].unwrapped.core.backend.noise_mm == 0.0
    partial = _compare(native, sync, 3, seed=7)
    assert partial  # some copies restarted while the others went on: the partial restarts were checked


@pytest.mark.slow
@pytest.mark.parametrize("mode", [MODES.NEXT_STEP, MODES.SAME_STEP], ids=lambda m: m.value)
def test_the_am_i_support_copies_play_what_single_envs_play(mode, quiet_twins):
    env_id = ENV_IDS[1]
    assert _compare(make_native(env_id, 3, None, mode), make_sync(env_id, 3, None, mode), 3, seed=7)


def test_with_the_twin_s_noise_on_the_copies_still_start_as_the_single_envs_do():
    """The noise of the batched arm is its own, but each episode's path, length and first
    reading are the copy's (its seed's), as the single env's: the same resets, the same ends."""
    env_id = ENV_IDS[0]
    native, sync = make_native(env_id, 2, None), make_sync(env_id, 2, None)
    assert native.core.backend.noise_mm > 0
    obs_n, _ = native.reset(seed=3)
    obs_s, _ = sync.reset(seed=3)
    np.testing.assert_allclose(obs_n, obs_s, **F32)
    action = np.full((2, 3), 0.3, dtype=np.float32)
    restarts, differed, played = 0, False, []
    for _ in range(60):
        restart = native.unwrapped._autoreset.copy()
        obs_n, _, _, trunc_n, _ = native.step(action)
        obs_s, _, _, trunc_s, _ = sync.step(action)
        np.testing.assert_array_equal(trunc_n, trunc_s)
        # a restarting copy's first reading is the single env's reset
        np.testing.assert_allclose(obs_n[restart], obs_s[restart], **F32)
        restarts += int(restart.sum())
        differed |= not np.allclose(obs_n[~restart], obs_s[~restart], **F32)
        played.append(obs_n)
    assert restarts >= 2 and differed  # the noise was on: mid-episode readings differ
    # the batched arm's noise is seeded by the reset too: the same seed plays the same numbers
    native.reset(seed=3)
    for want in played:
        np.testing.assert_array_equal(native.step(action)[0], want)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_an_action_that_is_not_finite_is_a_value_error_and_no_copy_moves(bad):
    venv = make_native(ENV_IDS[0], 3, None)
    venv.reset(seed=0)
    core = venv.unwrapped.core
    before = (core.t.clone(), core.hist.clone())
    stepped = []
    core.backend.step = lambda u: stepped.append(u)
    actions = np.zeros((3, 3), dtype=np.float32)
    actions[1, 2] = bad
    with pytest.raises(ValueError, match=r"each action must be 3 finite numbers; copy 1 got") as err:
        venv.step(actions)
    assert "\n" not in str(err.value)
    assert stepped == [] and torch.equal(core.t, before[0]) and torch.equal(core.hist, before[1])
    with pytest.raises(ValueError, match=r"the actions must be 3 rows of 3 numbers, got shape \(3, 2\)"):
        venv.step(np.zeros((3, 2), dtype=np.float32))
    assert stepped == []


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"num_envs": 0}, "num_envs must be a whole number of at least 1, got 0"),
        ({"num_envs": 2.5}, "num_envs must be a whole number of at least 1, got 2.5"),
        ({"num_envs": True}, "num_envs must be a whole number of at least 1, got True"),
        ({"num_envs": 2, "autoreset_mode": "sometimes"}, "autoreset_mode 'sometimes' is not one of 'NextStep'"),
        ({"num_envs": 2, "render_mode": "rgb_array"}, "render_mode 'rgb_array': the vector env does not draw"),
    ],
)
def test_a_bad_num_envs_autoreset_mode_or_render_mode_is_one_user_error(kwargs, needle):
    with pytest.raises(UserError, match=needle) as err:
        gymnasium.make_vec("harness/ISupportTracking-v0", vectorization_mode="vector_entry_point", **kwargs, **SMALL)
    assert "\n" not in str(err.value)


def test_with_autoreset_disabled_reset_mask_restarts_only_the_ended_copies(quiet_twins):
    env_id = ENV_IDS[0]
    native, sync = make_native(env_id, 3, None, MODES.DISABLED), make_sync(env_id, 3, None, MODES.DISABLED)
    assert native.metadata["autoreset_mode"] is MODES.DISABLED
    np.testing.assert_allclose(native.reset(seed=11)[0], sync.reset(seed=11)[0], **F32)
    rng = np.random.default_rng(0)
    masked = 0
    for _ in range(70):
        actions = rng.uniform(-1, 1, (3, 3)).astype(np.float32)
        got, want = native.step(actions), sync.step(actions)
        for a, b in zip(got[:4], want[:4], strict=True):
            np.testing.assert_allclose(a, b, **F32)
        ended = got[3]
        if not ended.any():
            continue
        # an ended copy is not restarted by step: stepping again is refused, and nothing moves
        t = native.unwrapped.core.t.clone()
        copies = np.flatnonzero(ended).tolist()
        with pytest.raises(ValueError, match=re.escape(f"copies {copies} ended their episodes; with autoreset_mode")):
            native.step(actions)
        assert torch.equal(native.unwrapped.core.t, t)
        seed = [100, 101, 102] if masked % 2 else None  # a seed reaches the masked copies only
        obs, info = native.reset(seed=seed, options={"reset_mask": ended.copy()})
        want_obs, _ = sync.reset(seed=seed, options={"reset_mask": ended.copy()})
        assert info == {}
        np.testing.assert_allclose(obs, want_obs, **F32)
        # the copies that went on kept their state: the same observation as before the reset
        np.testing.assert_array_equal(obs[~ended], got[0][~ended])
        masked += 1
    assert masked >= 2
    for bad in (np.zeros(3, dtype=bool), np.ones(2, dtype=bool), np.array([1, 0, 0])):
        with pytest.raises(ValueError, match=r"options\['reset_mask'\] must be 3 booleans, at least one True"):
            native.reset(options={"reset_mask": bad})


def test_sb3_vec_env_steps_as_sb3_s_dummy_vec_env_and_trains_under_vec_monitor(quiet_twins):
    _need_sb3()
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from harness_plugins.gym_envs import sb3_vec_env

    env_id = ENV_IDS[0]
    with pytest.raises(UserError, match="build the vector env with autoreset_mode=.*SAME_STEP"):
        sb3_vec_env(make_native(env_id, 2, None))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ours = sb3_vec_env(make_native(env_id, 2, None, MODES.SAME_STEP))
    assert [str(w.message) for w in caught] == [] and ours.render_mode is None
    theirs = DummyVecEnv([lambda: gymnasium.make(env_id, **SMALL) for _ in range(2)])
    assert ours.observation_space == theirs.observation_space and ours.action_space == theirs.action_space
    ours.seed(5)
    theirs.seed(5)
    np.testing.assert_allclose(ours.reset(), theirs.reset(), **F32)
    rng = np.random.default_rng(5)
    ends = 0
    for _ in range(45):
        actions = rng.uniform(-1, 1, (2, 3)).astype(np.float32)
        obs, rewards, dones, infos = ours.step(actions)
        want_obs, want_rewards, want_dones, want_infos = theirs.step(actions)
        np.testing.assert_allclose(obs, want_obs, **F32)
        assert rewards.dtype == want_rewards.dtype == np.float32
        np.testing.assert_allclose(rewards, want_rewards, **F32)
        np.testing.assert_array_equal(dones, want_dones)
        for got, want in zip(infos, want_infos, strict=True):
            assert sorted(got) == sorted(want)
            for key, value in want.items():
                np.testing.assert_allclose(got[key], value, **F32, err_msg=key)
        ends += int(dones.sum())
        for i in np.flatnonzero(dones):
            assert infos[i]["TimeLimit.truncated"] and infos[i]["terminal_observation"].shape == (9,)
    assert ends >= 2
    # a method runs once on the one batched env, its result given to each copy
    calls = []
    ours.env.ping = lambda: calls.append(1) or "pong"
    assert ours.env_method("ping") == ["pong", "pong"] and calls == [1]
    # sb3 trains on it; VecMonitor records whole episodes through the same-step resets
    model, changed = _train_sb3_small(VecMonitor(ours))
    assert changed and model.num_timesteps >= 512
    lengths = [ep["l"] for ep in model.ep_info_buffer]
    assert len(lengths) >= 8 and all(SMALL["n_min"] - 1 <= n <= SMALL["n_max"] - 1 for n in lengths)


def _train_sb3_small(venv):
    from sb3_contrib import TRPO

    model = TRPO("MlpPolicy", venv, n_steps=128, batch_size=128, seed=0, device="cpu")
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=512)
    return model, any(not torch.equal(a, b) for a, b in zip(before, model.policy.parameters(), strict=True))


def test_robot_settings_reach_the_robot_and_a_bad_one_is_one_user_error(sim_dir):
    from harness import UserError
    from harness_plugins.controllers.trpo_gym import TrackingGymEnv

    quiet = gymnasium.make(ENV_IDS[0], robot_settings={"noise_mm": 0}).unwrapped
    assert quiet.core.backend.settings.noise_mm == 0
    assert gymnasium.make(ENV_IDS[0]).unwrapped.core.backend.settings.noise_mm > 0
    # the vector env hands them to its batched robot
    venv = gymnasium.make_vec(ENV_IDS[0], num_envs=2, robot_settings={"noise_mm": 0})
    assert venv.core.backend.settings.noise_mm == 0
    with pytest.raises(UserError, match="robot i-support setting noise_mm"):
        TrackingGymEnv(robot_settings={"noise_mm": -1})
    with pytest.raises(UserError, match="has no setting 'nope'"):
        TrackingGymEnv(robot_settings={"nope": 1})
    with pytest.raises(UserError, match="robot_settings must be a dict"):
        TrackingGymEnv(robot_settings=[("noise_mm", 0)])
    with pytest.raises(UserError, match="the LSTM-simulator env"):
        TrackingGymEnv(**env_kwargs(ENV_IDS[2], sim_dir), robot_settings={"noise_mm": 0})
