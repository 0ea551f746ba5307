import shutil

import gymnasium
import numpy as np
import pytest
import torch

from harness import UserError, datasets, suite
from harness.runner import RunRequest, run
from harness_plugins.controllers.settings import TaskSettings, TRPOSettings
from harness_plugins.controllers.trpo import (
    GaussianPolicyNet,
    TRPOController,
    advantages,
    conjugate_gradient,
    fisher_vector_product,
    gaussian_kl,
    train,
    trpo_update,
)
from harness_plugins.controllers.trpo_env import Task, TrackingCore, make_torchrl_env, trajectory_bank
from harness_plugins.models.nets import FMANN, FMLSTM
from harness_plugins.robots.lstm_sim import LSTMSimulator
from harness_testplugin import LagArm


def test_conjugate_gradient_solves_spd_systems():
    g = torch.Generator().manual_seed(0)
    a = torch.randn(8, 8, generator=g, dtype=torch.float64)
    A = a @ a.T + 8 * torch.eye(8, dtype=torch.float64)
    b = torch.randn(8, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: A @ v, b, iters=20)
    torch.testing.assert_close(x, torch.linalg.solve(A, b))


def test_gaussian_kl_matches_torch_distributions():
    from torch.distributions import Independent, Normal, kl_divergence

    l0, s0, l1, s1 = torch.randn(5, 3), torch.rand(5, 3) + 0.1, torch.randn(5, 3), torch.rand(5, 3) + 0.1
    ref = kl_divergence(Independent(Normal(l0, s0), 1), Independent(Normal(l1, s1), 1))
    torch.testing.assert_close(gaussian_kl(l0, s0, l1, s1), ref)


def test_fisher_vector_product_is_the_fisher_information():
    """For a Gaussian policy, F = E[J_mu^T diag(1/s^2) J_mu] + the log-std block 2 I."""
    torch.manual_seed(0)
    net = GaussianPolicyNet(4, 2, hidden=5, init_log_std=-0.3)
    obs = torch.randn(16, 4)
    params = list(net.parameters())
    n = sum(p.numel() for p in params)
    fvp = fisher_vector_product(net, obs, damping=0.0)
    F = torch.stack([fvp(e) for e in torch.eye(n)])

    # explicit: Jacobian of the mean wrt parameters, per sample
    def mean_flat(theta):
        i, out = 0, {}
        for name, p in net.named_parameters():
            out[name] = theta[i : i + p.numel()].view_as(p)
            i += p.numel()
        return torch.func.functional_call(net, out, (obs,))[0]

    theta = torch.cat([p.detach().reshape(-1) for p in params])
    J = torch.autograd.functional.jacobian(mean_flat, theta)  # (16, 2, n)
    std = net.log_std.detach().exp()
    F_mu = torch.einsum("bki,k,bkj->ij", J, 1 / std**2, J) / len(obs)
    expected = F_mu.clone()
    ls = slice(n - 2, n)  # log_std is the last parameter
    names = [name for name, _ in net.named_parameters()]
    assert names[-1] == "log_std" or names[0] == "log_std"
    if names[0] == "log_std":
        ls = slice(0, 2)
    expected[ls, ls] += 2 * torch.eye(2)
    torch.testing.assert_close(F, expected, atol=1e-5, rtol=1e-4)


def test_advantages_run_along_each_envs_time_axis():
    """GAE per env row, as a hand-written recursion: a batch boundary is no episode end,
    so one env's last steps bootstrap from its critic, not from the next env's steps."""
    from tensordict import TensorDict
    from torchrl.modules import ValueOperator
    from torchrl.objectives.value import GAE

    torch.manual_seed(0)
    B, T, gamma, lam = 3, 6, 0.9, 0.8
    vnet = torch.nn.Linear(2, 1)
    obs, nxt, rew = torch.randn(B, T, 2), torch.randn(B, T, 2), torch.randn(B, T, 1)
    done = torch.zeros(B, T, 1, dtype=torch.bool)
    done[1, 2] = True  # an episode ends (truncated) inside the batch
    batch = TensorDict(
        {
            "observation": obs,
            "next": {
                "observation": nxt,
                "reward": rew,
                "done": done,
                "terminated": torch.zeros_like(done),
                "truncated": done.clone(),
            },
        },
        batch_size=[B, T],
    )
    gae = GAE(gamma=gamma, lmbda=lam, value_network=ValueOperator(vnet, in_keys=["observation"]), average_gae=False)
    out = advantages(gae, batch, reward_scale=0.5)
    assert out.shape == (B * T,)
    with torch.no_grad():
        v, v_next = vnet(obs).squeeze(-1), vnet(nxt).squeeze(-1)
    expected = torch.zeros(B, T)
    for b in range(B):
        running = 0.0
        for t in reversed(range(T)):
            delta = 0.5 * rew[b, t, 0] + gamma * v_next[b, t] - v[b, t]
            running = delta + gamma * lam * (0.0 if done[b, t, 0] else 1.0) * running
            expected[b, t] = running
    torch.testing.assert_close(out["advantage"].squeeze(-1), expected.reshape(-1))
    torch.testing.assert_close(out["value_target"].squeeze(-1), (expected + v).reshape(-1))


def test_an_update_improves_the_surrogate_inside_the_trust_region():
    torch.manual_seed(1)
    net = GaussianPolicyNet(3, 2, hidden=16, init_log_std=-0.5)
    obs = torch.randn(512, 3)
    with torch.no_grad():
        loc, std = net(obs)
    act = loc + std * torch.randn_like(loc)
    adv = (act[:, 0] - loc[:, 0]) - 0.5 * (act[:, 1] - loc[:, 1])  # a learnable preference
    adv = (adv - adv.mean()) / adv.std()
    cfg = TRPOSettings(max_kl=0.01)
    before = [p.detach().clone() for p in net.parameters()]
    stats = trpo_update(net, obs, act, adv, cfg)
    assert stats["accepted"] == 1.0
    assert 0 < stats["kl"] <= cfg.max_kl
    assert stats["improve"] > 0
    with torch.no_grad():
        loc1, std1 = net(obs)
    assert float(gaussian_kl(loc, std, loc1, std1).mean()) == pytest.approx(stats["kl"], rel=1e-4)
    assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))


def test_an_overshooting_step_is_retried_at_the_measured_kl_boundary():
    # advantages that favour actions near the mean: the step shrinks the std, where the
    # quadratic model underestimates the KL, so the full step lands outside the bound
    results = {}
    for rescale in (True, False):
        torch.manual_seed(2)  # the same policy and batch for both line searches
        obs = torch.randn(1024, 3)
        net = GaussianPolicyNet(3, 2, hidden=16, init_log_std=-0.5)
        with torch.no_grad():
            loc, std = net(obs)
        act = loc + std * torch.randn_like(loc)
        adv = -((act - loc) ** 2).sum(1)
        adv = (adv - adv.mean()) / adv.std()
        results[rescale] = trpo_update(net, obs, act, adv, TRPOSettings(max_kl=0.01, rescale_to_boundary=rescale))
    halved, rescaled = results[False], results[True]
    assert halved["accepted"] == rescaled["accepted"] == 1.0
    assert halved["step_frac"] == 0.5  # the full step overshot
    assert 0.5 < rescaled["step_frac"] < 1.0
    assert 0.9 * 0.01 < rescaled["kl"] <= 0.01  # just inside the trust region
    assert rescaled["kl"] > 3 * halved["kl"]
    assert rescaled["improve"] > halved["improve"]


def test_the_robot_declares_its_trpo_defaults_and_set_wins(isup, am):
    from dataclasses import replace

    from harness.runner import make_controller

    extra = 3 * 4 + 3  # the default preview of 4 targets and the running error average
    for robot, model, size in ((isup, "model3", 9 + extra), (am, "model4", 6 + 6 + 6 + extra)):
        ctl = make_controller("trpo", {}, robot.spec)
        P = 3 * robot.spec.n_points
        task = Task(robot.spec, torch.zeros(P), torch.ones(P), ctl.settings)
        assert (str(task.settings.observation), task.obs_dim) == (model, size)
        assert (ctl.settings.n_min, ctl.settings.n_max) == (60, 120)
    assert make_controller("trpo", {}, am.spec).settings.steps == 1_000_000
    assert make_controller("trpo", {"observation": "model3"}, am.spec).settings.observation == "model3"
    plain = replace(am.spec, training_defaults={})
    assert make_controller("trpo", {}, plain).settings.steps == TRPOSettings().steps


def test_trpo_settings_are_type_checked():
    assert TRPOController(init_log_std=-1).settings.init_log_std == -1.0  # an int for a float
    with pytest.raises(UserError, match="steps must be an integer"):
        TRPOController(steps=1.5)
    with pytest.raises(UserError, match="rescale_to_boundary must be true or false"):
        TRPOController(rescale_to_boundary=1)
    with pytest.raises(UserError, match="observation must be one of model1, model2, model3, model4"):
        TRPOController(observation="model9")
    with pytest.raises(UserError, match="multiple of n_envs"):
        TRPOController(n_envs=3)


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("trpo")
    ds = datasets.load(datasets.collect(LagArm(), "dynamic", 3000, d / "dynamic.mcap", progress=False))
    FMLSTM(horizon=2, epochs=40, batch_size=128).fit(ds, progress=False).save(d / "fm-lstm")
    FMANN(horizon=2, epochs=40, batch_size=128).fit(ds, progress=False).save(d / "fm-ann")
    return d


def _core(sim_dir, n_envs=16, observation="model3", seed=0):
    sim = LSTMSimulator(model=str(sim_dir / "fm-lstm"), simple=str(sim_dir / "fm-ann"))
    ds = datasets.load(sim_dir / "dynamic.mcap")
    pos = torch.as_tensor(ds.positions, dtype=torch.float32)
    task = Task(sim.spec, pos.mean(0), pos.std(0), TaskSettings(observation=observation, preview=0, integral_steps=0))
    bank = trajectory_bank(sim.spec, ds.tip, 30, 60, 64, seed, include_rest=False)
    sim.reset(0, batch_size=n_envs)
    return TrackingCore(sim, task, bank, n_envs, seed=seed)


@pytest.mark.parametrize("observation,size", [("model1", 6), ("model2", 15), ("model3", 9), ("model4", 12)])
def test_the_env_follows_torchrl_specs_for_every_observation_model(sim_dir, observation, size):
    from torchrl.envs.utils import check_env_specs

    env = make_torchrl_env(_core(sim_dir, 4, observation))
    check_env_specs(env)
    assert env.observation_spec["observation"].shape == (4, size)


def test_episodes_start_on_their_trajectory_as_alg_3(sim_dir):
    core = _core(sim_dir, 2)
    core.reset()
    T = core.T
    # the position history is the trajectory's first T + 1 points, newest first
    torch.testing.assert_close(core.backend.hx[:, 0], core.traj[:, T])
    torch.testing.assert_close(core.backend.hx[:, T], core.traj[:, 0])
    assert core.backend._bridge.tolist() == [T, T]
    _, reward, done, info = core.step(torch.zeros(2, 3))
    torch.testing.assert_close(-reward, info["error_mm"])  # Eq. 6.8


@pytest.mark.slow
def test_training_reduces_the_tracking_error_and_is_seeded(sim_dir):
    # a wider trust region than Table 6.6's so that 32 updates show the trend
    cfg = TRPOSettings(steps=32 * 1024, n_envs=16, init_log_std=-1.0, max_kl=0.05)
    _, curve = train(make_torchrl_env(_core(sim_dir)), cfg, progress=False)
    first = np.nanmean([r["mean_episode_error_mm"] for r in curve[:4]])
    last = np.nanmean([r["mean_episode_error_mm"] for r in curve[-4:]])
    assert last < 0.8 * first, (first, last)
    assert all(r["kl"] <= cfg.max_kl for r in curve)
    short = TRPOSettings(steps=2048, n_envs=16)
    a, _ = train(make_torchrl_env(_core(sim_dir)), short, progress=False)
    b, _ = train(make_torchrl_env(_core(sim_dir)), short, progress=False)
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


@pytest.mark.slow
def test_a_checkpoint_resumes_training(sim_dir, tmp_path):
    cfg = TRPOSettings(steps=4096, n_envs=16)
    ckpt = tmp_path / "ckpt.pt"
    _, curve = train(make_torchrl_env(_core(sim_dir)), cfg, checkpoint=ckpt, progress=False, checkpoint_every=1)
    assert len(curve) == 4
    more = TRPOSettings(steps=6144, n_envs=16)
    _, curve2 = train(make_torchrl_env(_core(sim_dir)), more, checkpoint=ckpt, progress=False)
    assert len(curve2) == 6 and curve2[:4] == curve


@pytest.mark.slow
def test_trpo_trains_through_the_harness_and_runs_a_suite(tmp_path):
    settings = {"samples": 2000, "fm_epochs": 20, "steps": 4096, "n_envs": 16, "bank": 32, "n_min": 30, "n_max": 60}
    req = RunRequest(suite=suite.load("standard"), controller="trpo", robot="test-arm", controller_config=settings)
    run_dir, results = run(req, tmp_path / "run", progress=False)
    assert [r.status for r in results] == ["ok"] * 3
    cfg = (run_dir / "config.toml").read_text()
    assert "artifact = " in cfg
    # the cached artifact is reused: the second run trains nothing
    from harness.artifacts import Cache

    assert len(Cache().entries()) == 1
    run(req, tmp_path / "run2", progress=False)
    assert len(Cache().entries()) == 1


def test_the_gymnasium_envs(sim_dir):
    from gymnasium.utils.env_checker import check_env

    import harness_plugins.gym_envs  # noqa: F401

    env = gymnasium.make(
        "harness/LSTMSimTracking-v0",
        model=str(sim_dir / "fm-lstm"),
        simple=str(sim_dir / "fm-ann"),
        data=str(sim_dir / "dynamic.mcap"),
        bank=8,
        n_min=20,
        n_max=30,
    )
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert not terminated and reward == pytest.approx(-info["error_mm"], rel=1e-5)
        if truncated:
            break
    assert 15 <= steps <= 30
    twin = gymnasium.make("harness/ISupportTracking-v0", bank=2)
    obs, _ = twin.reset(seed=0)
    assert obs.shape == twin.observation_space.shape


@pytest.mark.slow
def test_running_normalisation_is_carried_by_the_trained_policy(tmp_path):
    settings = {"samples": 2000, "fm_epochs": 20, "steps": 4096, "n_envs": 16, "bank": 32, "n_min": 30, "n_max": 60}
    settings.update(obs_norm=True, reward_norm=True)
    req = RunRequest(suite=suite.load("standard"), controller="trpo", robot="test-arm", controller_config=settings)
    _, results = run(req, tmp_path / "run", progress=False)
    assert [r.status for r in results] == ["ok"] * 3
    from harness.artifacts import Cache

    art = Cache().entries()[0]["path"]
    ctl = TRPOController(**settings)
    ctl.load(art)
    assert ctl.pnet.normalized
    assert not torch.allclose(ctl.pnet.obs_scale, torch.ones_like(ctl.pnet.obs_scale))
    # the normalisation is the running statistics of what the policy saw in training
    assert bool((ctl.pnet.obs_scale > 0).all()) and bool(torch.isfinite(ctl.pnet.obs_loc).all())


def test_the_preview_the_policy_sees_is_the_same_in_training_and_on_the_arm(sim_dir):
    core = _core(sim_dir, 2)
    core.task.settings = TaskSettings(preview=2)  # (the task's other settings stay as built)
    core.reset()
    torch.testing.assert_close(core._preview(), torch.stack([core._target(2), core._target(3)], dim=1))
    # the controller: at runner step t the next target is point t, the preview points t+1, t+2
    ctl = TRPOController(preview=2)
    ctl.task = Task(core.task.spec, core.task.mean, core.task.std, ctl.settings)
    ctl._plan, ctl._t = torch.arange(30.0).reshape(10, 3), 4
    torch.testing.assert_close(ctl._preview(1)[0], torch.arange(30.0).reshape(10, 3)[5:7])
    ctl._t = 9  # past the end the last point repeats, as the training episodes pad
    torch.testing.assert_close(ctl._preview(1)[0], torch.arange(30.0).reshape(10, 3)[[9, 9]])


@pytest.mark.slow
def test_a_training_continued_from_its_checkpoint_records_where(tmp_path):
    """A policy trained on from a checkpoint is not the uninterrupted one: its meta says so."""
    from harness import plugins
    from harness_plugins.controllers.trpo import TRPOController

    small = {"samples": 2000, "fm_epochs": 20, "n_envs": 16, "bank": 32, "n_min": 30, "n_max": 60}
    factory = lambda: plugins.instantiate(plugins.get_robot("test-arm"))  # noqa: E731
    work = tmp_path / "work"
    work.mkdir()
    whole = TRPOController(**small, steps=4096).fit(factory, seed=0, workdir=work, progress=False)
    assert "train_resumed_from_step" not in whole
    # The same work folder with a longer training: it goes on from the checkpoint at 4096 steps.
    (work / "policy.pt").unlink()
    longer = TRPOController(**small, steps=6144).fit(factory, seed=0, workdir=work, progress=False)
    assert longer["train_resumed_from_step"] == 4096


def test_a_tiny_training_numbers_its_stages_and_says_what_its_last_error_measures(tmp_path, capsys, monkeypatch):
    """What a newcomer reads while trpo trains: each stage with its number of the total and
    what it will do, each fit's held-out error, and a last line that says the training's
    episode error is not the suite's score; the learning curve titled by what was trained."""
    from harness import plots, plugins, training
    from harness.artifacts import Cache, read_meta

    titles = []
    draw = plots.plot_learning_curve
    monkeypatch.setattr(plots, "plot_learning_curve", lambda *a, **kw: titles.append(kw.get("title")) or draw(*a, **kw))
    small = {"samples": 2000, "fm_epochs": 20, "n_envs": 16, "bank": 32, "n_min": 30, "n_max": 60, "steps": 2048}
    spec = plugins.instantiate(plugins.get_robot("test-arm")).spec
    factory = lambda: plugins.instantiate(plugins.get_robot("test-arm"))  # noqa: E731
    ctl = TRPOController(**small)
    path = training.ensure(ctl, "trpo", small, spec, factory, seed=0, cache=Cache(tmp_path / "c"), log=lambda m: None)
    err = capsys.readouterr().err
    lines = err.splitlines()
    stages = [line for line in lines if line.startswith("[")]
    assert [s.split(":")[0] for s in stages] == [
        "[1/4] collect dynamic babbling",
        "[2/4] fit fm-ann",
        "[3/4] fit fm-lstm",
        "[4/4] train trpo",
    ]
    assert "2000 samples on test-arm at 10 Hz" in stages[0]
    assert "2000 samples, horizon T = 3, at most 20 epochs" in stages[1]
    assert stages[3].endswith("2048 steps in the LSTM simulator (16 side by side, 2 updates of 1024 steps)")
    meta = read_meta(path)
    for name in ("fm-ann", "fm-lstm"):
        test = meta[f"{name.replace('-', '_')}_test"]
        held_out = f"  {name} held-out error ({test['n']} test windows): tip {test['tip_mean_mm']:.2f} ± "
        assert any(line.startswith(held_out) and line.endswith(" mm one step ahead") for line in lines), name
    last = lines[-1]
    assert last.startswith(f"  training episode error {meta['final_episode_error_mm']:.2f} mm: the last update's ")
    for words in ("sampled (exploring) actions", "in the LSTM simulator", "gains jittered", "deterministic policy"):
        assert words in last
    assert titles == [plots.learning_curve_title(meta)]
    assert titles[0].startswith("trpo on test-arm, seed 0 (") and "steps=2048" in titles[0]

    # Trained on from the same work folder, the finished stages are numbered and skipped.
    work = tmp_path / "work"
    shutil.copytree(path, work)
    (work / "policy.pt").unlink()
    TRPOController(**small).fit(factory, seed=0, workdir=work, progress=True)
    stages = [line for line in capsys.readouterr().err.splitlines() if line.startswith("[")]
    assert [s.split(": ", 1)[1] for s in stages[:3]] == ["done already (in the work folder), skipped"] * 3
    assert stages[3].endswith("done already (the checkpoint is at step 2048)")


def test_trpo_robust_numbers_its_calibration_as_a_fifth_stage(tmp_path, capsys):
    from harness_plugins.controllers.trpo_robust import TRPORobustController

    ctl = TRPORobustController(variant=3, calibration_scenario="stiffness-80")  # which the test arm lacks
    with pytest.raises(UserError, match="calibration_scenario stiffness-80"):
        ctl.fit(LagArm, seed=0, workdir=tmp_path, progress=True)
    assert capsys.readouterr().err.splitlines() == [
        "[1/5] calibrate delta_m: an open-loop circle from the static inverse under stiffness-80 (Eq. 6.12)"
    ]
