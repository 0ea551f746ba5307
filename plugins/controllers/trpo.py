"""``trpo``: Trust Region Policy Optimization in the LSTM simulator (thesis ch. 6).

Read top to bottom, like a single-file RL script:

1. ``TRPOSettings``: every hyperparameter with its meaning (Tables 6.5 and 6.6; the rest
   are stable-baselines' TRPO defaults, which the thesis most likely ran).
2. ``make_agent``: the policy, a Gaussian whose mean is a 2 x 64 tanh network with a
   linear output and whose log-std is a free parameter, and the critic (2 x 64 tanh),
   as torchrl's ``ProbabilisticActor`` and ``ValueOperator``.
3. ``train``: torchrl's ``Collector`` gathers ``steps_per_batch`` transitions from the
   batched simulator; ``GAE`` computes advantages along each env's time axis;
   ``trpo_update`` then
   - forms the surrogate advantage L(theta) = mean(pi_theta(a|s) / pi_old(a|s) * A),
   - solves F x = g for the natural gradient with ``cg_iters`` conjugate-gradient steps,
     F v by Fisher-vector products (the Hessian of the mean KL, plus damping),
   - scales the step to the trust-region boundary KL = ``max_kl`` (0.5 s^T F s = max_kl),
   - backtracks up to ``line_search_steps`` times and accepts only a step that improves L
     with the KL inside ``max_kl`` (else keeps the old policy): when the full step
     overshoots the KL, the first retry is rescaled to the measured boundary, the others
     halve the step;
   and the critic is fitted separately by Adam on the GAE returns.
4. ``TRPOController``: the harness controller, whose ``fit`` runs the pipeline of the
   thesis (dynamic babbling -> fm-ann + fm-lstm -> TRPO in the LSTM simulator), resumable
   from its checkpoints, and whose ``act`` plays the deterministic policy (its mean).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

import harness
from harness import datasets
from harness.artifacts import check_spec, load_tensors, save_tensors
from harness.progress import Progress, Stages, say
from harness.results import write_curve
from harness.settings import derived_seed
from harness_plugins.controllers.settings import TRPOSettings
from harness_plugins.controllers.trpo_env import Task, TrackingCore, make_torchrl_env, trajectory_bank
from harness_plugins.models.nets import fit_into

# ---------------------------------------------------------------------------- 1. settings
# ``TRPOSettings`` (plugins/controllers/settings.py): every hyperparameter with its
# meaning, Tables 6.5 and 6.6; the rest are stable-baselines' TRPO defaults.


# ---------------------------------------------------------------------------- 2. agent


class GaussianPolicyNet(nn.Module):
    """obs -> (mean, std): 2 x ``hidden`` tanh, linear mean, state-independent log-std.

    ``obs_loc`` / ``obs_scale`` are the running observation normalisation of training
    (``obs_norm``), applied when ``normalized``: in training the environment normalises
    (torchrl's ``VecNorm``), and the trained policy carries the final statistics."""

    def __init__(self, n_obs: int, n_act: int, hidden: int, init_log_std: float) -> None:
        super().__init__()
        self.mean = nn.Sequential(
            nn.Linear(n_obs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, n_act)
        )
        self.log_std = nn.Parameter(torch.full((n_act,), init_log_std))
        self.register_buffer("obs_loc", torch.zeros(n_obs))
        self.register_buffer("obs_scale", torch.ones(n_obs))
        self.normalized = False
        # small last layer: the first actions sit near the middle of the range
        with torch.no_grad():
            self.mean[-1].weight.mul_(0.01)
            self.mean[-1].bias.zero_()

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        if self.normalized:
            obs = (obs - self.obs_loc) / self.obs_scale
        loc = self.mean(obs)
        return loc, self.log_std.exp().expand_as(loc)


def make_value_net(n_obs: int, hidden: int) -> nn.Module:
    """The critic: obs -> V(obs), 2 x ``hidden`` tanh."""
    return nn.Sequential(
        nn.Linear(n_obs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, 1)
    )


def make_agent(n_obs: int, n_act: int, cfg: TRPOSettings) -> tuple[Any, Any, GaussianPolicyNet, nn.Module]:
    """The torchrl actor and critic, and their plain networks."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

    torch.manual_seed(cfg.seed)
    pnet = GaussianPolicyNet(n_obs, n_act, cfg.hidden, cfg.init_log_std)
    actor = ProbabilisticActor(
        TensorDictModule(pnet, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=IndependentNormal,
        # trpo_update recomputes pi_old(a|s) from the batch: the sample's log-prob would
        # only add an eighth to each policy call in the collector
        return_log_prob=False,
    )
    vnet = make_value_net(n_obs, cfg.hidden)
    critic = ValueOperator(vnet, in_keys=["observation"])
    return actor, critic, pnet, vnet


# ---------------------------------------------------------------------------- 3. TRPO


def _flat_grad(y: Tensor, params: list[Tensor], **kw: Any) -> Tensor:
    return torch.cat([g.reshape(-1) for g in torch.autograd.grad(y, params, **kw)])


def _set_flat(params: list[Tensor], flat: Tensor) -> None:
    i = 0
    for p in params:
        n = p.numel()
        p.data.copy_(flat[i : i + n].view_as(p))
        i += n


def conjugate_gradient(fvp: Callable[[Tensor], Tensor], b: Tensor, iters: int) -> Tensor:
    """Approximately solve F x = b with ``iters`` conjugate-gradient steps."""
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    rr = r @ r
    for _ in range(iters):
        fp = fvp(p)
        alpha = rr / (p @ fp + 1e-10)
        x += alpha * p
        r -= alpha * fp
        rr_new = r @ r
        if rr_new < 1e-12:
            break
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def gaussian_kl(loc0: Tensor, std0: Tensor, loc1: Tensor, std1: Tensor) -> Tensor:
    """KL(N0 || N1) of diagonal Gaussians, summed over action dimensions."""
    return (torch.log(std1 / std0) + (std0**2 + (loc0 - loc1) ** 2) / (2 * std1**2) - 0.5).sum(-1)


def gaussian_log_prob(loc: Tensor, std: Tensor, a: Tensor) -> Tensor:
    return (-((a - loc) ** 2) / (2 * std**2) - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)


def fisher_vector_product(pnet: GaussianPolicyNet, obs: Tensor, damping: float) -> Callable[[Tensor], Tensor]:
    """v -> (F + damping I) v at the current policy, F the Fisher information (the Hessian
    of the mean KL from the current policy).

    For a Gaussian with a state-independent log-std the Fisher is known in closed form,
    F = mean_n J_n^T diag(1 / std^2) J_n for the mean network (J_n: the Jacobian of the
    mean of sample n with respect to the weights) and 2 I for the log-std. For the
    2-layer tanh network, J v (a forward-mode pass) and J^T w (a backward pass) are a
    dozen matrix products, written out below: the CG loop runs them ten times per
    update, and the autograd engine's per-call overhead would dominate otherwise.
    ``tests/test_trpo.py`` checks the result against the Fisher built from autograd.
    """
    (l1, _, l2, _, l3) = pnet.mean
    with torch.no_grad():
        W1, b1, W2, b2, W3 = l1.weight, l1.bias, l2.weight, l2.bias, l3.weight
        h1 = torch.tanh(torch.addmm(b1, obs, W1.T))
        h2 = torch.tanh(torch.addmm(b2, h1, W2.T))
        d1, d2 = 1 - h1**2, 1 - h2**2  # tanh'
        inv_var_n = pnet.log_std.exp().pow(-2) / len(obs)
    # where each parameter sits in the flat vector of pnet.parameters() (the update's order)
    slices, i = {}, 0
    for name, prm in pnet.named_parameters():
        slices[name] = slice(i, i + prm.numel())
        i += prm.numel()
    s = [slices[f"mean.{j}.{w}"] for j in (0, 2, 4) for w in ("weight", "bias")]

    def fvp(v: Tensor) -> Tensor:
        dW1, db1 = v[s[0]].view_as(W1), v[s[1]]
        dW2, db2 = v[s[2]].view_as(W2), v[s[3]]
        dW3, db3 = v[s[4]].view_as(W3), v[s[5]]
        # J v: the change of the mean along v
        dh1 = d1 * torch.addmm(db1, obs, dW1.T)
        dh2 = d2 * (torch.addmm(db2, h1, dW2.T) + dh1 @ W2.T)
        dmu = torch.addmm(db3, h2, dW3.T) + dh2 @ W3.T
        # J^T w with w = diag(1/std^2) J v / N
        w = dmu * inv_var_n
        g2 = (w @ W3) * d2
        g1 = (g2 @ W2) * d1
        out = torch.empty_like(v)
        out[s[4]] = (w.T @ h2).reshape(-1)
        out[s[5]] = w.sum(0)
        out[s[2]] = (g2.T @ h1).reshape(-1)
        out[s[3]] = g2.sum(0)
        out[s[0]] = (g1.T @ obs).reshape(-1)
        out[s[1]] = g1.sum(0)
        out[slices["log_std"]] = 2.0 * v[slices["log_std"]]
        return out + damping * v

    return fvp


def trpo_update(pnet: GaussianPolicyNet, obs: Tensor, act: Tensor, adv: Tensor, cfg: TRPOSettings) -> dict[str, float]:
    """One natural-gradient step with line search inside the KL trust region."""
    params = [p for p in pnet.parameters()]
    with torch.no_grad():
        loc_old, std_old = pnet(obs)
        logp_old = gaussian_log_prob(loc_old, std_old, act)

    def surrogate() -> Tensor:
        loc, std = pnet(obs)
        return (torch.exp(gaussian_log_prob(loc, std, act) - logp_old) * adv).mean()

    def mean_kl() -> Tensor:
        loc, std = pnet(obs)
        return gaussian_kl(loc_old, std_old, loc, std).mean()

    loss = surrogate()
    g = _flat_grad(loss, params)
    fvp = fisher_vector_product(pnet, obs[:: cfg.fvp_subsample], cfg.cg_damping)
    step_dir = conjugate_gradient(fvp, g, cfg.cg_iters)
    shs = 0.5 * (step_dir @ fvp(step_dir))
    if not torch.isfinite(shs) or shs <= 0:
        return {"kl": 0.0, "improve": 0.0, "accepted": 0.0, "step_frac": 0.0}
    full_step = step_dir * torch.sqrt(cfg.max_kl / shs)  # to the trust-region boundary

    theta_old = torch.cat([p.data.reshape(-1) for p in params])
    old_loss = float(loss.detach())
    frac = 1.0
    with torch.no_grad():
        for i in range(cfg.line_search_steps):
            _set_flat(params, theta_old + frac * full_step)
            new_loss, kl = float(surrogate()), float(mean_kl())
            if math.isfinite(new_loss) and kl <= cfg.max_kl and new_loss > old_loss:
                return {"kl": kl, "improve": new_loss - old_loss, "accepted": 1.0, "step_frac": frac}
            if i == 0 and cfg.rescale_to_boundary and math.isfinite(kl) and cfg.max_kl < kl < 4 * cfg.max_kl:
                # the quadratic model underestimated the KL (it does whenever the step
                # shrinks the std): retry just inside the measured boundary, not at 1/4 of it
                frac = 0.99 * math.sqrt(cfg.max_kl / kl)
            else:
                frac *= 0.5
        _set_flat(params, theta_old)  # no acceptable step: keep the old policy
    return {"kl": 0.0, "improve": 0.0, "accepted": 0.0, "step_frac": 0.0}


def fit_critic(
    vnet: nn.Module, opt: torch.optim.Optimizer, obs: Tensor, ret: Tensor, cfg: TRPOSettings, gen: Any
) -> float:
    """Adam on the squared error to the GAE returns, ``vf_epochs`` passes of minibatches."""
    total = 0.0
    for _ in range(cfg.vf_epochs):
        perm = torch.randperm(len(obs), generator=gen)
        for i in range(0, len(obs), cfg.vf_batch):
            idx = perm[i : i + cfg.vf_batch]
            loss = ((vnet(obs[idx]).squeeze(-1) - ret[idx]) ** 2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total = loss.item()
    return total


def advantages(gae: Any, batch: Any, reward_scale: float) -> Any:
    """GAE advantages and value targets of a collector batch, flattened to ``[N]``.

    The collector hands over ``[envs, time]``; GAE runs along time (the last dimension)
    *before* flattening: on the flat batch each env's last steps would take in the next
    env's advantages, since a batch boundary is no episode end.
    """
    batch["next", "reward"] = batch["next", "reward"] * reward_scale
    with torch.no_grad():
        gae(batch)
    return batch.reshape(-1)


def _normalize(env: Any, cfg: TRPOSettings) -> tuple[Any, Any]:
    """``env`` behind torchrl's running normalisation (``VecNorm``) of the observations
    and/or the rewards, as the settings ask; the transform (None without one)."""
    keys = [key for key, on in (("observation", cfg.obs_norm), ("reward", cfg.reward_norm)) if on]
    if not keys:
        return env, None
    from torchrl.envs import TransformedEnv, VecNorm

    norm = VecNorm(in_keys=keys, decay=cfg.norm_decay, new_api=True, reduce_batch_dims=True)
    return TransformedEnv(env, norm), norm


def train(
    env: Any,
    cfg: TRPOSettings,
    *,
    checkpoint: Path | None = None,
    curve_path: Path | None = None,
    progress: bool = True,
    checkpoint_every: int = 50,
) -> tuple[GaussianPolicyNet, list[dict[str, float]]]:
    """Train a policy on ``env`` (batched torchrl env) for ``cfg.steps`` steps.

    With ``checkpoint`` the state is saved every ``checkpoint_every`` updates and a run
    that finds one continues from it (same curve, remaining steps).
    """
    from torchrl.collectors import Collector
    from torchrl.objectives.value import GAE

    # argument validation of torch.distributions costs more than the policy itself here
    torch.distributions.Distribution.set_default_validate_args(False)
    env, norm = _normalize(env, cfg)
    actor, critic, pnet, vnet = make_agent(
        env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1], cfg
    )
    # fused: one kernel per Adam step, which takes a quarter off each critic fit here
    vopt = torch.optim.Adam(vnet.parameters(), lr=cfg.vf_lr, fused=True)
    done_steps, curve = _restore(checkpoint, pnet, vnet, vopt, norm)
    env.set_seed(derived_seed(cfg.seed + done_steps))
    remaining = cfg.steps - done_steps
    if remaining > 0:
        gae = GAE(gamma=cfg.gamma, lmbda=cfg.lam, value_network=critic, average_gae=False)
        n_batches = math.ceil(remaining / cfg.steps_per_batch)
        collector = Collector(
            env,
            actor,
            frames_per_batch=cfg.steps_per_batch,
            total_frames=n_batches * cfg.steps_per_batch,
            auto_register_policy_transforms=False,  # the policy is stateless: it needs no InitTracker
        )
        gen = torch.Generator().manual_seed(derived_seed(cfg.seed + done_steps))
        bar = Progress(cfg.steps, "train trpo", enabled=progress)
        bar.update(done_steps)
        t0 = time.perf_counter() - (curve[-1]["wall_s"] if curve else 0.0)  # wall time counts across resumes
        for i, batch in enumerate(collector):
            batch = advantages(gae, batch, cfg.reward_scale)
            adv = batch["advantage"].squeeze(-1)
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            obs, act = batch["observation"], batch["action"]
            stats = trpo_update(pnet, obs, act, adv, cfg)
            vloss = fit_critic(vnet, vopt, obs, batch["value_target"].squeeze(-1), cfg, gen)
            done_steps += batch.numel()
            curve.append(_curve_row(batch, curve, stats, vloss, pnet, cfg, done_steps, time.perf_counter() - t0))
            bar.update(batch.numel(), info=f"episode error {curve[-1]['mean_episode_error_mm']:.2f} mm")
            if checkpoint is not None and (i + 1) % checkpoint_every == 0:
                _save_checkpoint(checkpoint, pnet, vnet, vopt, done_steps, curve, norm)
                if curve_path is not None:
                    write_curve(curve, curve_path)
        bar.close()
        collector.shutdown()
    if checkpoint is not None:
        _save_checkpoint(checkpoint, pnet, vnet, vopt, done_steps, curve, norm)
    if curve_path is not None:
        write_curve(curve, curve_path)
    if norm is not None and cfg.obs_norm:
        obs_norm = norm.to_observation_norm()  # the policy carries the final statistics
        obs_norm = obs_norm[0] if not hasattr(obs_norm, "loc") else obs_norm
        pnet.obs_loc.copy_(obs_norm.loc.reshape(-1))
        pnet.obs_scale.copy_(obs_norm.scale.reshape(-1))
        pnet.normalized = True
    return pnet, curve


def _curve_row(
    batch: Any, curve: list, stats: dict, vloss: float, pnet: Any, cfg: TRPOSettings, steps: int, wall: float
) -> dict[str, float]:
    """One line of ``learning_curve.csv``: the update's statistics."""
    finished = batch["next", "done"].squeeze(-1)
    ep_err = curve[-1]["mean_episode_error_mm"] if curve else float("nan")
    if finished.any() and ("next", "episode_error_mm") in batch.keys(include_nested=True):
        ep_err = float(batch["next", "episode_error_mm"][finished].mean())
    return {
        "step": steps,
        "mean_episode_error_mm": ep_err,
        "mean_reward": float(batch["next", "reward"].mean() / cfg.reward_scale),
        "kl": stats["kl"],
        "accepted": stats["accepted"],
        "step_frac": stats["step_frac"],
        "value_loss": vloss,
        "action_std": float(pnet.log_std.detach().exp().mean()),
        "wall_s": wall,
    }


def _restore(checkpoint: Path | None, pnet: Any, vnet: Any, vopt: Any, norm: Any) -> tuple[int, list]:
    """The steps done and the curve so far, the networks restored from ``checkpoint``."""
    if checkpoint is None or not checkpoint.is_file():
        return 0, []
    state = torch.load(checkpoint, weights_only=True)
    pnet.load_state_dict(state["policy"], strict=False)  # checkpoints of older versions lack obs_loc
    vnet.load_state_dict(state["critic"])
    vopt.load_state_dict(state["critic_opt"])
    if norm is not None and "norm" in state:
        norm.load_state_dict(state["norm"])
    return int(state["steps"]), json.loads(bytes(state["curve"].tolist()).decode())


def _save_checkpoint(
    path: Path, pnet: nn.Module, vnet: nn.Module, vopt: Any, steps: int, curve: list, norm: Any = None
) -> None:
    import io

    from harness._atomic import write_bytes

    buf = io.BytesIO()
    blob = torch.tensor(list(json.dumps(curve).encode()), dtype=torch.uint8)
    state = {
        "policy": pnet.state_dict(),
        "critic": vnet.state_dict(),
        "critic_opt": vopt.state_dict(),
        "steps": steps,
        "curve": blob,
    }
    if norm is not None:
        state["norm"] = norm.state_dict()
    torch.save(state, buf)
    write_bytes(path, buf.getvalue())


# ---------------------------------------------------------------------------- 4. controller


class TRPOController(harness.TrainableController):
    """Closed loop: a TRPO policy trained in the LSTM simulator, played deterministically.

    Settings (``--set``): ``TRPOSettings`` (the pipeline, the task of Alg. 3 and TRPO's
    hyperparameters); the robot's ``training_defaults["trpo"]`` fill in what the user
    leaves out (training steps and observation model on the twins).
    """

    Settings: type[TRPOSettings] = TRPOSettings
    n_extra = 0  # observation features a variant adds (trpo-robust: delta_m)

    def __init__(self, settings: TRPOSettings | None = None, **overrides: Any) -> None:
        self.settings = self.Settings.build(settings, overrides)
        try:  # the forward models' settings are checked here, not after the babbling
            self._forward_models(seed=0)
        except harness.UserError as exc:
            raise harness.SettingError(f"the forward models (horizon, fm_epochs, fm_batch, fm_lr): {exc}") from None
        self.pnet: GaussianPolicyNet | None = None
        self.task: Task | None = None
        self.meta: dict[str, Any] = {}

    def _forward_models(self, seed: int) -> list[tuple[Any, str]]:
        """The pipeline's fm-ann and fm-lstm, not fitted yet, with their artifact names."""
        from harness_plugins.models.nets import FMANN, FMLSTM

        s = self.settings
        return [
            (cls(horizon=s.horizon, epochs=s.fm_epochs, batch_size=s.fm_batch, lr=s.fm_lr, seed=seed), name)
            for cls, name in ((FMANN, "fm-ann"), (FMLSTM, "fm-lstm"))
        ]

    def _fit_forward_models(self, seed: int, data: Path, workdir: Path, stages: Stages) -> None:
        """Both forward models on the babbling ``data``, each saved in ``workdir`` once whole."""
        ds = None
        for fm, name in self._forward_models(seed):
            if (workdir / name / "meta.json").exists():
                stages.skip(f"fit {name}")
                continue
            ds = ds or datasets.load(data)
            stages.start(
                f"fit {name}",
                f"{len(ds)} samples, horizon T = {fm.horizon}, at most {fm.settings.epochs} epochs (stopping after "
                f"{fm.settings.patience} without a better validation loss)",
            )
            fit_into(fm, ds, workdir / name, progress=stages.enabled)

    # ------------------------------------------------------------------ pipeline
    def fit(
        self,
        robot_factory: Callable[[], harness.Robot],
        *,
        seed: int,
        workdir: Path,
        progress: bool = True,
    ) -> dict[str, Any]:
        """Dynamic babbling -> fm-ann + fm-lstm -> TRPO in the LSTM simulator (resumable)."""
        return self._pipeline(robot_factory, seed, workdir, Stages(4, enabled=progress))

    def _pipeline(
        self, robot_factory: Callable[[], harness.Robot], seed: int, workdir: Path, stages: Stages
    ) -> dict[str, Any]:
        """``fit``'s four steps, each announced in ``stages`` (a variant may number more before them)."""
        from harness_plugins.robots.lstm_sim import LSTMSimulator

        s = self.settings
        progress = stages.enabled
        data = workdir / "dynamic.mcap"
        if (workdir / "dynamic.done").exists():
            stages.skip("collect dynamic babbling")
        else:
            robot = robot_factory()
            stages.start(
                "collect dynamic babbling",
                f"{s.samples} samples on {robot.spec.name} at {robot.spec.control_rate_hz:g} Hz, each actuator "
                f"stepping by up to {s.delta:.0%} of its range (Alg. 2)",
            )
            datasets.collect(
                robot,
                "dynamic",
                s.samples,
                data,
                seed=seed,
                delta=s.delta,
                resume=datasets.continue_in_pipeline(data, robot.spec),
                progress=progress,
            )
            (workdir / "dynamic.done").touch()
        self._fit_forward_models(seed, data, workdir, stages)
        sim = LSTMSimulator(model=str(workdir / "fm-lstm"), simple=str(workdir / "fm-ann"))
        spec = sim.spec
        # the run's seed plus the setting's, kept in range for the largest of both (derived_seed)
        cfg = s.replace(seed=derived_seed(seed + s.seed))
        core = self._core(sim, data, cfg, spec)
        checkpoint = workdir / "checkpoint.pt"
        # A training continued from a checkpoint starts fresh episodes and random streams
        # there, so its policy is not the uninterrupted one: the artifact records where.
        resumed = int(torch.load(checkpoint, weights_only=True)["steps"]) if checkpoint.is_file() else 0
        updates = math.ceil(cfg.steps / cfg.steps_per_batch)
        plan = (
            f"{cfg.steps} steps in the LSTM simulator ({cfg.n_envs} side by side, {updates} updates of "
            f"{cfg.steps_per_batch} steps)"
        )
        if resumed:
            done = resumed >= cfg.steps
            plan += f", done already (the checkpoint is at step {resumed})" if done else f", resuming at step {resumed}"
        stages.start("train trpo", plan)
        pnet, curve = train(
            make_torchrl_env(core),
            cfg,
            checkpoint=checkpoint,
            curve_path=workdir / "learning_curve.csv",
            progress=progress,
        )
        save_tensors(workdir / "policy.pt", {f"policy.{k}": v for k, v in pnet.state_dict().items()})
        self.meta = {
            "trpo": cfg.to_dict(),
            "obs_mean": core.task.mean.tolist(),
            "obs_std": core.task.std.tolist(),
            "n_obs": core.task.obs_dim,
            "robot_spec": spec.to_dict(),
            "fm_lstm_test": json.loads((workdir / "fm-lstm" / "meta.json").read_text())["test"],
            "fm_ann_test": json.loads((workdir / "fm-ann" / "meta.json").read_text())["test"],
            "final_episode_error_mm": curve[-1]["mean_episode_error_mm"] if curve else None,
            "train_wall_s": curve[-1]["wall_s"] if curve else None,
        }
        if 0 < resumed < cfg.steps:
            self.meta["train_resumed_from_step"] = resumed
        if curve:
            say("  " + self._episode_error_note(curve[-1]["mean_episode_error_mm"], cfg), enabled=progress)
        (workdir / "policy.json").write_text(json.dumps(self.meta, indent=2))
        return {k: v for k, v in self.meta.items() if k.endswith("_test") or k.startswith(("final", "train"))}

    def _episode_error_note(self, error_mm: float, cfg: TRPOSettings) -> str:
        """What the training's last episode error measures, and why a suite scores otherwise
        (docs/learning.md, "What the training prints", has the measured parts)."""
        how = ["sampled (exploring) actions", "in the LSTM simulator", "on random training splines"]
        how += self._training_perturbations(cfg)
        return (
            f"training episode error {error_mm:.2f} mm: the last update's episodes, {', '.join(how)}; a suite "
            "scores the deterministic policy on the robot along its own shapes, so the two differ (docs/learning.md)"
        )

    def _training_perturbations(self, cfg: TRPOSettings) -> list[str]:
        """What the training episodes add to the nominal arm (a variant adds its own)."""
        out = []
        if cfg.gain_jitter:
            out.append(f"gains jittered by up to {cfg.gain_jitter:.0%}")
        if cfg.offset_jitter:
            out.append(f"the arm shifted by up to {cfg.offset_jitter * 1000:g} mm")
        return out

    def _core(self, sim: Any, data: Path, cfg: TRPOSettings, spec: harness.RobotSpec) -> TrackingCore:
        ds = datasets.load(data)
        pos = torch.as_tensor(ds.positions, dtype=torch.float32)
        task = Task(spec, pos.mean(0), pos.std(0), cfg, self.n_extra)
        bank = trajectory_bank(spec, ds.tip, cfg.n_min, cfg.n_max, cfg.bank, cfg.seed, include_rest=False)
        sim.reset(cfg.seed, batch_size=cfg.n_envs)
        return self._make_core(sim, task, bank, cfg)

    def _make_core(self, sim: Any, task: Task, bank: Any, cfg: TRPOSettings) -> TrackingCore:
        """The training environment's episode logic (a variant changes it here)."""
        return TrackingCore(sim, task, bank, cfg.n_envs, seed=cfg.seed)

    def load(self, artifact_dir: Path) -> None:
        """Load the trained policy and its observation scaling."""
        d = Path(artifact_dir)
        self.meta = json.loads((d / "policy.json").read_text())
        spec = harness.RobotSpec.from_dict(self.meta["robot_spec"])
        # policies of older versions kept the task's settings apart
        saved = {**self.meta.get("task", {}), **self.meta["trpo"]}
        cfg = self.Settings.from_config({k: v for k, v in saved.items() if k in self.Settings.names()}, str(d))
        mean, std = torch.tensor(self.meta["obs_mean"]), torch.tensor(self.meta["obs_std"])
        self.settings = cfg  # how the policy was trained is how it acts
        self.task = Task(spec, mean, std, cfg, self.n_extra)
        self.pnet = GaussianPolicyNet(self.meta["n_obs"], spec.n_actuators, cfg.hidden, cfg.init_log_std)
        state = {k[len("policy.") :]: v for k, v in load_tensors(d / "policy.pt").items()}
        for key, buffer in self.pnet.state_dict().items():
            state.setdefault(key, buffer)  # policies of older versions had no observation normalisation
        self.pnet.load_state_dict(state)
        self.pnet.normalized = cfg.obs_norm
        self.pnet.eval()

    # ------------------------------------------------------------------ control
    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        if self.pnet is None or self.task is None:
            raise RuntimeError("trpo: not trained (the harness trains it before a run)")
        check_spec(self.meta, spec.to_dict(), "this trpo policy")
        self.task.limit_to(spec)
        self._plan = torch.as_tensor(trajectory, dtype=torch.float32)  # the targets ahead (preview)
        self._t = 0
        self._err_avg: Tensor | None = None
        self._hist: Tensor | None = None
        self._target_now: Tensor | None = None
        self._tau_prev = torch.zeros(1, spec.n_actuators)

    def act(self, obs: Any, target_next: Any) -> Tensor:
        """The policy's mean action for the observed state and the next target."""
        assert self.pnet is not None and self.task is not None
        b = obs.shape[0]
        x = torch.as_tensor(obs, dtype=torch.float32).reshape(b, -1)
        if self._hist is None:
            self._hist = x[:, None].expand(-1, 4, -1).clone()
            self._target_now = x[:, :3].clone()  # at rest: no error yet
            self._tau_prev = self._tau_prev.expand(b, -1).clone()
        else:
            self._hist = torch.cat([x[:, None], self._hist[:, :-1]], dim=1)
        tgt = torch.as_tensor(target_next, dtype=torch.float32)
        if self._err_avg is None:
            self._err_avg = torch.zeros(b, 3)
        else:  # e(t) of the observation just received, as the training episodes fold it in
            self._err_avg = self.task.average_error(self._err_avg, self._target_now, self._hist)
        extra = self._features(x)
        o = self.task.observe(
            tgt, self._hist, self._target_now, self._tau_prev, extra, self._preview(b), self._err_avg, self._unscale()
        )
        self._t += 1
        with torch.no_grad():
            loc, _ = self.pnet(o)
        tau = self.task.actuation(loc)
        self._acted(x, tau)
        self._target_now, self._tau_prev = tgt, tau
        return tau.double()

    def _preview(self, b: int) -> Tensor | None:
        """The targets after the next one: step t's next target is the trajectory's point t."""
        n = self.task.settings.preview if self.task is not None else 0
        if not n:
            return None
        idx = torch.clamp(torch.arange(self._t + 1, self._t + 1 + n), max=len(self._plan) - 1)
        return self._plan[idx].unsqueeze(0).expand(b, -1, -1)

    def _features(self, x: Tensor) -> Tensor | None:
        """The observation features a variant adds, from the newest observation ``x (B, P)``."""
        return None

    def _unscale(self) -> tuple[Tensor, Tensor] | None:
        """A scale and rest positions the observation is divided by (trpo-robust's ``rescale``)."""
        return None

    def _acted(self, x: Tensor, tau: Tensor) -> None:
        """What a variant records after acting (trpo-robust: its forward model's prediction)."""
