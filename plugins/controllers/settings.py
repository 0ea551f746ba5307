"""Settings of the first-party controllers (``--set key=value``).

Light on purpose (no torch): ``harness plugins`` lists these without importing the
controllers. A robot may declare its own defaults for any of them
(``RobotSpec.training_defaults``); ``--set`` wins over both.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from harness import MAX_SEED, Scenario, SettingError, Settings, UserError, setting
from harness_plugins.models.settings import FMSettings

# Trajectory points held in memory at once (the episode bank, the simulators' targets):
# 10 million points are 120 MB of float32; beyond, a setting asks for an absurd allocation.
MAX_POINTS = 10_000_000
# Dynamic babbling (Alg. 2) runs this many chains side by side on a simulated robot when
# the pipeline does not say (``harness.datasets.collect``; one on hardware, which is longer).
DYNAMIC_CHAINS = 10
# The pipeline's forward models split their data in blocks of this many samples: a window
# of horizon + 2 samples must fit in one.
FM_BLOCK: int = FMSettings.block
# Policy activations of one update (steps_per_batch x hidden: the surrogate and its gradient
# run on the whole batch), 512 MiB of float32 per layer.
MAX_POLICY_ACTIVATIONS = 2**27


@dataclass(frozen=True)
class StaticInverseSettings(Settings):
    """``static-inverse`` has no settings: it plays the nominal twin's exact inverse."""


@dataclass(frozen=True)
class IKControllerSettings(Settings):
    """``ik``: the chapter-5 pipeline up to the IK network."""

    static_samples: int = setting(4000, "static babbling samples (Alg. 1, §5.2)", ge=100, le=1_000_000)
    ik_epochs: int = setting(500, "most epochs of the IK network", ge=1, le=100_000)
    chains: int | None = setting(
        None,
        "babbling chains side by side (at most static_samples); empty: 20 on a simulated robot, 1 on hardware",
        ge=1,
        le=1000,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.chains is not None and self.chains > self.static_samples:
            # each chain babbles at least one sample: more chains than samples would babble more than asked
            raise SettingError(f"setting chains ({self.chains}) must be at most static_samples ({self.static_samples})")


@dataclass(frozen=True)
class IDControllerSettings(IKControllerSettings):
    """``id``: the chapter-5 pipeline, IK network then ID LSTM on IK-played splines."""

    trajectories: int = setting(240, "random splines played through the IK network (§5.4)", ge=20, le=100_000)
    horizon: int = setting(2, "T of the ID LSTM (Table 5.1's best is 2)", ge=0, le=50)
    id_epochs: int = setting(300, "most epochs of the ID network", ge=1, le=100_000)
    test_trajectories: int = setting(
        15, "splines held out for the ID test split (§5.4; at most trajectories - 2)", ge=1, le=10_000
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        # the ID split keeps at least one spline for training and one for validation
        if self.test_trajectories > self.trajectories - 2:
            raise SettingError(
                f"setting test_trajectories ({self.test_trajectories}) must be at most trajectories - 2 "
                f"({self.trajectories - 2}): one spline is left for training and one for validation"
            )


class Observation(StrEnum):
    """What the policy sees (thesis Table 6.4)."""

    MODEL1 = "model1"
    MODEL2 = "model2"
    MODEL3 = "model3"
    MODEL4 = "model4"


class Reward(StrEnum):
    """The reward of the tracking task (thesis Eqs. 6.8-6.11)."""

    EQ6_8 = "eq6.8"
    EQ6_9 = "eq6.9"
    EQ6_10 = "eq6.10"
    EQ6_11 = "eq6.11"


@dataclass(frozen=True)
class TaskSettings(Settings):
    """The tracking task of Alg. 3 (also the gymnasium environments' settings)."""

    observation: Observation = setting(Observation.MODEL3, "controller inputs, Table 6.4 (robots may set a default)")
    reward: Reward = setting(Reward.EQ6_8, "reward function, Eqs. 6.8-6.11")
    q: float = setting(1.0, "Eq. 6.11 weight on the squared tracking error (mm^2)", ge=0, le=1e6)
    r: float = setting(0.0, "Eq. 6.11 weight on the squared actuation change ((% of range)^2)", ge=0, le=1e6)
    n_min: int = setting(60, "fewest points of a training episode's spline", ge=5, le=10_000)
    n_max: int = setting(120, "most points of a training episode's spline", ge=5, le=10_000)
    bank: int = setting(
        1024, "random splines drawn for the training episodes (bank x n_max at most 10 million)", ge=1, le=1_000_000
    )
    preview: int = setting(
        4, "targets beyond the next one the policy also sees (0: Table 6.4's models as written)", ge=0, le=20
    )
    error_scale: float | None = setting(
        0.02,
        "length (m) the tracking error e(t) is divided by in the observation; empty: the tip's data std",
        # below 0.1 mm the observation is the tracker's noise, magnified past what tanh units tell
        # apart (and at 1e-300 inf in float32); 10 m is beyond any arm's reach
        ge=1e-4,
        le=10,
    )
    integral_steps: int = setting(
        10, "the policy also sees the error averaged over about this many steps (0: not)", ge=0, le=10_000
    )
    gain_jitter: float = setting(
        0.15, "training only: each episode scales each actuator's command by U(1 - jitter, 1 + jitter)", ge=0, lt=1
    )
    offset_jitter: float = setting(
        0.0,
        "training only: each episode shifts the observed arm by U(-this, this) per axis (m), an offset to remove",
        ge=0,
        le=0.1,
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_max < self.n_min:
            raise SettingError(f"setting n_max ({self.n_max}) must be at least n_min ({self.n_min})")
        if self.bank * self.n_max > MAX_POINTS:
            raise SettingError(
                f"settings bank x n_max ({self.bank} x {self.n_max}) must be at most {MAX_POINTS}: the bank holds "
                "every spline's points in memory"
            )


@dataclass(frozen=True)
class TRPOSettings(TaskSettings):
    """``trpo``: the chapter-6 pipeline and TRPO's hyperparameters (Tables 6.5 and 6.6; the
    rest are stable-baselines' TRPO defaults, which the thesis most likely ran)."""

    samples: int = setting(10_000, "dynamic babbling samples (Alg. 2, §6.1)", ge=100, le=10_000_000)
    delta: float = setting(0.1, "babbling step as a fraction of the range (Alg. 2)", gt=0, le=1)
    horizon: int = setting(
        3,
        "T of the forward models (Tables 6.2, 6.3); T + 2 at most n_min and a tenth of samples",
        ge=0,
        le=FM_BLOCK - 2,
    )
    fm_epochs: int = setting(300, "most epochs of each forward model", ge=1, le=100_000)
    fm_batch: int = setting(
        256, "minibatch of the forward models' Adam (256: a third of 64's time, docs/learning.md)", ge=1, le=1_000_000
    )
    fm_lr: float = setting(3e-3, "learning rate of the forward models' Adam", gt=0, le=1)
    steps: int = setting(
        750_000, "environment steps of TRPO, at least steps_per_batch (robots set their own)", ge=1, le=1_000_000_000
    )
    steps_per_batch: int = setting(1024, "timesteps per policy update (Table 6.6)", ge=2, le=1_000_000)
    n_envs: int = setting(
        32,
        "simulators stepped side by side (more is faster, fewer gives longer rollouts); times n_max at most 10 million",
        ge=1,
        le=65_536,
    )
    gamma: float = setting(0.85, "discount (Table 6.6 has 0.99; docs/learning.md says why not)", gt=0, le=1)
    lam: float = setting(0.9, "GAE lambda (Table 6.6 has 0.98)", ge=0, le=1)
    max_kl: float = setting(0.005, "trust-region radius on the mean KL (Table 6.6)", gt=0, le=10)
    cg_iters: int = setting(10, "conjugate-gradient iterations for the natural gradient", ge=1, le=1000)
    cg_damping: float = setting(1e-2, "damping added to the Fisher-vector product", ge=0, le=100)
    fvp_subsample: int = setting(
        5,
        "Fisher-vector products use every n-th sample (stable-baselines: 5), at most steps_per_batch",
        ge=1,
        le=1_000_000,
    )
    line_search_steps: int = setting(10, "steps the line search tries before keeping the old policy", ge=1, le=100)
    rescale_to_boundary: bool = setting(
        True, "first backtrack to the KL boundary measured at the full step instead of halving"
    )
    hidden: int = setting(64, "units per hidden layer of the policy and critic (2 layers, tanh)", ge=1, le=4096)
    init_log_std: float = setting(-0.5, "initial log std of the actions (actions span [-1, 1])", ge=-20, le=5)
    vf_lr: float = setting(1e-3, "critic learning rate (Adam)", gt=0, le=1)
    vf_epochs: int = setting(5, "critic epochs over each batch", ge=0, le=1000)
    vf_batch: int = setting(256, "critic minibatch size", ge=1, le=10_000_000)
    reward_scale: float = setting(0.1, "rewards are multiplied by this for the critic and advantages", gt=0, le=1000)
    obs_norm: bool = setting(False, "running normalisation of the observations (torchrl's VecNorm)")
    reward_norm: bool = setting(False, "running normalisation of the rewards (torchrl's VecNorm)")
    norm_decay: float = setting(0.9999, "decay of the running normalisation's statistics", gt=0, lt=1)
    seed: int = setting(
        0, "added to the training seed for the policy, the simulators and the episodes", ge=0, le=MAX_SEED
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.steps_per_batch % self.n_envs:
            raise SettingError(
                f"setting steps_per_batch ({self.steps_per_batch}) must be a multiple of n_envs ({self.n_envs})"
            )
        checks = (
            # one update is steps_per_batch steps, however few were asked for
            (
                self.steps >= self.steps_per_batch,
                f"steps ({self.steps}) must be at least steps_per_batch ({self.steps_per_batch}): one policy update",
            ),
            (
                self.fvp_subsample <= self.steps_per_batch,
                f"fvp_subsample ({self.fvp_subsample}) must be at most steps_per_batch ({self.steps_per_batch})",
            ),
            # an episode starts at its spline's point T (Alg. 3) and needs one more to step to
            (
                self.n_min >= self.horizon + 2,
                f"n_min ({self.n_min}) must be at least horizon + 2 "
                f"({self.horizon + 2}): an episode starts T points into its spline",
            ),
            # the forward models' windows of T + 2 samples must fit in a babbling chain
            (
                self.samples >= DYNAMIC_CHAINS * (self.horizon + 2),
                f"samples ({self.samples}) must be at least "
                f"{DYNAMIC_CHAINS} x (horizon + 2) ({DYNAMIC_CHAINS * (self.horizon + 2)}): dynamic babbling runs "
                f"{DYNAMIC_CHAINS} chains, each must hold a window of the forward models",
            ),
            (
                self.steps_per_batch * self.hidden <= MAX_POLICY_ACTIVATIONS,
                f"steps_per_batch x hidden ({self.steps_per_batch} x {self.hidden}) must be at most "
                f"{MAX_POLICY_ACTIVATIONS}: an update runs the policy on the whole batch",
            ),
            (
                self.n_envs * self.n_max <= MAX_POINTS,
                f"n_envs x n_max ({self.n_envs} x {self.n_max}) must be at "
                f"most {MAX_POINTS}: every simulator holds its episode's spline",
            ),
        )
        for ok, text in checks:
            if not ok:
                raise SettingError(f"setting {text}")


class DeltaFilter(StrEnum):
    """How the controller smooths the measured delta_m before the policy sees it."""

    NONE = "none"  # the ratio of this step (the thesis)
    EMA = "ema"  # an exponential moving average over about filter_steps steps
    WINDOW = "window"  # the least-squares scale over the last filter_steps steps


@dataclass(frozen=True)
class TRPORobustSettings(TRPOSettings):
    """``trpo-robust``: TRPO with delta_m as an input (thesis §6.4, Fig. 6.7), and the
    disturbance it measures simulated in training."""

    variant: int = setting(
        1, "§6.4 variant: 1 U(low, high) per episode; 2 the same and per-step jitter; 3 {1, delta_m}", ge=1, le=3
    )
    delta_low: float = setting(0.8, "variants 1, 2: the smallest delta_m of an episode (§6.4: 0.6)", gt=0, le=5)
    delta_high: float = setting(1.2, "variants 1, 2: the largest delta_m of an episode (§6.4: 1)", gt=0, le=5)
    per_axis: bool = setting(
        True, "variants 1, 2: draw each axis's delta_m on its own (false: one for x, y, z, as §6.4)"
    )
    jitter: float = setting(0.1, "variant 2: the per-step change U(-jitter, jitter)", ge=0, le=1)
    jitter_prob: float = setting(0.5, "variant 2: the chance of a change at each step", ge=0, le=1)
    delta_m: float | None = setting(
        None,
        "variant 3: the disturbed delta_m (all axes); empty: measured on the arm (calibration_scenario)",
        gt=0,
        le=5,
    )
    calibration_scenario: str = setting(
        "payload-25g", "variant 3: the disturbance whose delta_m is measured (Eq. 6.12)"
    )
    filter: DeltaFilter = setting(
        DeltaFilter.EMA, "how the measured delta_m is smoothed before the policy sees it (§6.4: none)"
    )
    filter_steps: int = setting(
        10,
        "the filter's length in steps (ema: time constant; window: steps); n_envs x this at most 10 million",
        ge=1,
        le=1000,
    )
    min_coordinate: float = setting(
        0.1, "a coordinate closer to rest than this (in data stds) keeps the last ratio (no 0/0)", gt=0, le=10
    )
    rescale: bool = setting(
        False,
        "the policy also sees positions, targets and errors divided by delta_m about rest: the arm the model knows",
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.delta_high < self.delta_low:
            raise SettingError(f"setting delta_high ({self.delta_high}) must be at least delta_low ({self.delta_low})")
        if self.n_envs * self.filter_steps > MAX_POINTS:
            raise SettingError(
                f"settings n_envs x filter_steps ({self.n_envs} x {self.filter_steps}) must be at most {MAX_POINTS}: "
                "the filter keeps that many steps"
            )
        try:
            Scenario.parse(self.calibration_scenario)
        except (UserError, ValueError) as exc:
            raise SettingError(f"setting calibration_scenario: {exc}") from None


@dataclass(frozen=True)
class PlannerSettings(Settings):
    """Sampling model-predictive control (MPPI, Williams et al. 2017): what ``oracle`` and
    ``mppi`` share. Each step samples ``candidates`` actuation sequences of ``plan_steps``
    control periods around the previous plan, predicts where each takes the tracked
    points, and averages them weighted by ``exp(-(cost - best) / lambda)``, ``lambda`` the
    ``temperature`` times the spread of the costs (``harness_plugins.controllers.mppi``)."""

    candidates: int = setting(512, "actuation sequences sampled per step (K)", ge=2, le=100_000, trained=False)
    plan_steps: int = setting(6, "planning horizon in control periods (H)", ge=1, le=200, trained=False)
    iterations: int = setting(
        3, "sampling rounds per control step, each around the last round's plan", ge=1, le=50, trained=False
    )
    anneal: float = setting(
        0.5, "each round's perturbations are this times the last round's", gt=0, le=1, trained=False
    )
    temperature: float = setting(
        0.05,
        "MPPI's lambda, as a fraction of the spread (median - best) of the candidates' costs",
        gt=0,
        le=100,
        trained=False,
    )
    noise: float = setting(
        0.05, "standard deviation of the sampled perturbations, as a fraction of the range", gt=0, le=1, trained=False
    )
    correlation: float = setting(
        0.9,
        "correlation of a perturbation from one period to the next (AR(1); 0: white in time)",
        ge=0,
        lt=1,
        trained=False,
    )
    smoothing: float = setting(
        0.0,
        "weight of the squared actuation change ((fraction of range)^2) against the error (mm^2)",
        ge=0,
        le=1e6,
        trained=False,
    )
    seed: int = setting(0, "added to the case's seed for the sampler", ge=0, le=MAX_SEED, trained=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.candidates * self.plan_steps > MAX_POINTS:
            raise SettingError(
                f"setting candidates x plan_steps ({self.candidates} x {self.plan_steps}) must be at most {MAX_POINTS}"
            )


@dataclass(frozen=True)
class OracleSettings(PlannerSettings):
    """``oracle``: MPPI on a clone of the robot itself (its ``rollout`` capability): the
    privileged reference bound; twice the samples of ``mppi`` (convergence:
    docs/controllers.md)."""

    candidates: int = setting(1024, "actuation sequences sampled per step (K)", ge=2, le=100_000, trained=False)


@dataclass(frozen=True)
class MPPISettings(PlannerSettings):
    """``mppi``: MPPI on an fm-lstm fitted on dynamic babbling (the forward model ``trpo``
    learns), with no access to the robot beyond what it observes."""

    samples: int = setting(10_000, "dynamic babbling samples (Alg. 2, §6.1)", ge=100, le=10_000_000)
    delta: float | None = setting(
        None, "babbling step as a fraction of the range (Alg. 2); empty: the robot's for trpo (else 0.1)", gt=0, le=1
    )
    horizon: int = setting(3, "T of the forward model (Tables 6.2, 6.3)", ge=0, le=FM_BLOCK - 2)
    fm_epochs: int = setting(300, "most epochs of the forward model", ge=1, le=100_000)
    fm_batch: int = setting(256, "minibatch of the forward model's Adam", ge=1, le=1_000_000)
    fm_lr: float = setting(3e-3, "learning rate of the forward model's Adam", gt=0, le=1)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.samples < DYNAMIC_CHAINS * (self.horizon + 2):
            raise SettingError(
                f"setting samples ({self.samples}) must be at least {DYNAMIC_CHAINS} x (horizon + 2) "
                f"({DYNAMIC_CHAINS * (self.horizon + 2)}): each babbling chain must hold a window of the forward model"
            )


@dataclass(frozen=True)
class JacobianSettings(Settings):
    """``jacobian``: model-less feedback with an online-estimated Jacobian (Yip and
    Camarillo 2014); no training."""

    gain: float = setting(0.3, "feedback: fraction of the tip error corrected per step", ge=0, le=2)
    feedforward: float = setting(1.0, "weight of the target's own step (feed-forward)", ge=0, le=2)
    lead: int = setting(2, "feed-forward preview: the target's step this many steps ahead", ge=0, le=50)
    predict: bool = setting(True, "feed back the tip predicted once the commands sent have acted")
    lag_s: float = setting(0.25, "time constant of the tip's first-order lag behind the command (s)", ge=0, le=10)
    delay: int = setting(0, "pure delay between a command and the tip's response (control periods)", ge=0, le=20)
    damping: float = setting(
        0.05, "damped pseudoinverse: damping relative to the Jacobian's largest singular value", ge=0, le=10
    )
    max_step: float = setting(0.2, "largest change of one actuator per step, as a fraction of the range", gt=0, le=1)
    probe: float = setting(0.1, "initial estimate: each actuator raised by this fraction of the range", gt=0, le=0.5)
    probe_steps: int = setting(3, "control periods each probe is held", ge=1, le=50)
    update_rate: float = setting(0.1, "Broyden update's step (0: keep the probed Jacobian)", ge=0, le=1)
    forgetting: float = setting(0.0, "RLS forgetting factor (0: Broyden's update instead)", ge=0, le=1)
    update_window: int = setting(1, "motions over this many steps are paired", ge=1, le=20)
    min_step: float = setting(
        0.01, "smallest command change (fraction of the range) that updates the Jacobian", ge=0, le=1
    )
    dither: float = setting(0.0, "random perturbation added to each command, fraction of the range", ge=0, le=0.2)
    null_gain: float = setting(
        0.0, "redundant arms: pull towards low actuation in the Jacobian's null space", ge=0, le=1
    )
    seed: int = setting(0, "added to the case's seed for the dither", ge=0, le=MAX_SEED)
