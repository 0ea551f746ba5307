"""Open-loop controllers of thesis chapter 5: ``ik`` (IK ANN) and ``id`` (ID LSTM).

The training pipeline (Fig. 5.1), each step skipped when its output is already in the
work folder, so an interrupted training resumes:

1. static babbling, Alg. 1 (``static_samples``, 4000), settle simulated on twins;
2. ``ik-ann`` fitted on it, the training split mid-point expanded (§5.3);
3. ``id`` only: ``trajectories`` random splines (240: half of 60 points, half of 90,
   §5.4) through 5 reachable task-space points and the rest position, mapped to
   actuations by the IK network, played on the robot at the control rate, the
   positions recorded (an MCAP dataset, one chain per trajectory); on a real arm one
   trajectory per episode, each kept as it is played, so that this step resumes too;
4. ``id`` only: ``id-lstm`` (horizon T = 2, Table 5.1's best) fitted with the recorded
   positions as inputs and the played actuations as targets, 15 trajectories held out.

At run time (Fig. 5.3) both plan in ``reset`` and ignore feedback. ``id`` feeds the
network the targets in place of positions: ``tau_t = ID(x_tar[t+1], x_tar[t], ..,
x_tar[t-T])``, the targets before the start taken as the rest position (the arm
starts there). In the harness's loop the target passed with step t is the position
the tip should reach after it, so ``x_tar[t+1]`` is the runner's ``target[t]``.
"""

from __future__ import annotations

import io
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

import harness
from harness import datasets, provenance
from harness import trajectories as trajs
from harness.artifacts import check_spec
from harness.progress import Stages
from harness.results import write_curve
from harness.settings import derived_seed
from harness_plugins.controllers.settings import IDControllerSettings, IKControllerSettings

# Trajectory seeds of the ID training set start here; suites use small seeds, so the
# benchmark's random trajectories are never ones the ID network was trained on.
TRAIN_SEED_BASE = 1_000_000
TRAIN_SEED_STRIDE = 10_000  # each run seed's splines: TRAIN_SEED_BASE + seed * stride + i


def train_spline_seed(seed: int, i: int) -> int:
    """The seed of spline ``i`` of the ID training set of run seed ``seed``: the formula while it
    stays in range (seeds up to about 429 000, so every artifact trained so far keeps its
    splines), else the formula's value hashed into ``TRAIN_SEED_BASE..MAX_SEED`` (still no
    suite's seed)."""
    return derived_seed(TRAIN_SEED_BASE + seed * TRAIN_SEED_STRIDE + i, low=TRAIN_SEED_BASE)


def _epoch_rows(curve: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A model's learning curve as ``learning_curve.csv`` rows (``step`` is the epoch)."""
    return [{"step": r["epoch"], "loss": r["loss"], "val_loss": r["val_loss"]} for r in curve]


def play_trajectories(robot: harness.Robot, plans: list[np.ndarray], out: Path, *, seed: int, meta: dict) -> Path:
    """Play each actuation plan open loop from rest and record a dataset: chain i holds
    (tau_t, x_t) of trajectory i.

    A simulated robot plays trajectories of equal length as one batch. A real arm plays one
    per episode (batch 1), each from a vented rest, and keeps each one played at once (in
    ``<out>.played/``), so that an interrupted playing goes on with the next one: on the arm
    they take hours (thesis §5.4)."""
    if robot.spec.hardware:
        kept = out.with_name(out.name + ".played")
        samples = _play_on_the_arm(robot, plans, kept, seed)
    else:
        kept, samples = None, _play_batched(robot, plans, seed)
    _write_played(robot.spec, samples, out, meta)
    if kept is not None:
        shutil.rmtree(kept, ignore_errors=True)  # the dataset holds them now
    return out


Played = tuple[np.ndarray, np.ndarray, np.ndarray | None]  # actuations, tips, mids of one trajectory


def _play_batched(robot: harness.Robot, plans: list[np.ndarray], seed: int) -> dict[int, Played]:
    """Trajectories of equal length side by side, one batch per length."""
    by_len: dict[int, list[int]] = {}
    for i, p in enumerate(plans):
        by_len.setdefault(len(p), []).append(i)
    samples: dict[int, Played] = {}
    for n, idx in sorted(by_len.items()):
        acts = np.stack([plans[i] for i in idx], axis=1)  # (n, B, k)
        tips, mids = _play(robot, acts, derived_seed(seed + n))
        for j, i in enumerate(idx):
            samples[i] = (acts[:, j], tips[:, j], None if mids is None else mids[:, j])
    return samples


def _play_on_the_arm(robot: harness.Robot, plans: list[np.ndarray], kept: Path, seed: int) -> dict[int, Played]:
    """One trajectory per episode; each kept in ``kept`` as soon as it is played, and one kept
    there already (an interrupted playing) taken as it is when it is the same plan."""
    kept.mkdir(exist_ok=True)
    samples: dict[int, Played] = {}
    for i, plan in enumerate(plans):
        path = kept / f"{i:05d}.npz"
        done = _read_played(path, plan)
        if done is None:
            tips, mids = _play(robot, plan[:, None], derived_seed(seed + i))
            done = (plan, tips[:, 0], None if mids is None else mids[:, 0])
            _keep_played(path, done)
        samples[i] = done
    return samples


def _play(robot: harness.Robot, acts: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray | None]:
    """Play ``acts`` (n, B, k) from a reset; the tips (and mids) each actuation was applied at."""
    spec = robot.spec
    n, b = acts.shape[:2]
    obs = robot.reset(seed=seed, batch_size=b).numpy().astype(np.float64)
    tips = np.empty((n, b, 3))
    mids = np.empty((n, b, 3)) if "mid" in spec.tracked_points else None
    for t in range(n):
        tips[t] = obs[:, 0]
        if mids is not None:
            mids[t] = obs[:, spec.tracked_points.index("mid")]
        obs = robot.step(torch.as_tensor(acts[t])).numpy().astype(np.float64)
    return tips, mids


def _keep_played(path: Path, played: Played) -> None:
    a, x, m = played
    buf = io.BytesIO()
    np.savez(buf, actuation=a, tip=x, **({} if m is None else {"mid": m}))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)  # a kill never leaves half a trajectory under its name


def _read_played(path: Path, plan: np.ndarray) -> Played | None:
    """A kept trajectory of this very plan, or None (none kept, or another plan's)."""
    if not path.is_file():
        return None
    try:
        with np.load(path) as f:
            a, x = f["actuation"], f["tip"]
            m = f["mid"] if "mid" in f.files else None
    except (OSError, ValueError, KeyError):
        return None
    if a.shape != plan.shape or not np.array_equal(a, plan) or x.shape != (len(plan), 3):
        return None
    return a, x, m


def _write_played(spec: harness.RobotSpec, samples: dict[int, Played], out: Path, meta: dict) -> None:
    """The dataset of the played trajectories, chain i for trajectory i: one sample per
    (trajectory, t), since trajectories differ in length."""
    tmp = out.with_name(out.name + ".part")
    w = datasets.DatasetWriter(tmp, spec, meta, chain_ids=[], t_ns_step=1)
    mid = spec.tracked_points.index("mid") if "mid" in spec.tracked_points else None
    dt = 1.0 / spec.control_rate_hz
    obs = np.zeros((1, spec.n_points, 3))
    step = 0
    for i in range(len(samples)):
        a, x, m = samples[i]
        for t in range(len(a)):
            obs[0, 0] = x[t]
            if mid is not None:
                obs[0, mid] = m[t] if m is not None else np.nan
            w.step(step, a[t][None], obs, t * dt, chain_ids=[i])
            step += 1
    w.close()
    tmp.replace(out)


class OpenLoop(harness.TrainableController):
    """Shared pipeline and planning of ``ik`` and ``id``."""

    needs_id = False
    Settings: type[IKControllerSettings] = IKControllerSettings
    settle_s = 2.0  # Alg. 1's pause before each static reading (thesis §5.2); 20 held steps on the arm

    def __init__(self, settings: IKControllerSettings | None = None, **overrides: Any) -> None:
        self.settings = self.Settings.build(settings, overrides)
        self.ik: Any = None
        self.idm: Any = None
        self._plan: torch.Tensor | None = None
        self._t = 0

    # ------------------------------------------------------------------ training
    def fit(
        self,
        robot_factory: Callable[[], harness.Robot],
        *,
        seed: int,
        workdir: Path,
        progress: bool = True,
    ) -> dict[str, Any]:
        """Run the chapter-5 pipeline into ``workdir`` (resumable step by step), each step
        announced with its number (2 for ``ik``, 4 for ``id``) and what it will do."""
        stages = Stages(4 if self.needs_id else 2, enabled=progress)
        ik = self._fit_ik(robot_factory, seed, workdir, progress, stages)
        out: dict[str, Any] = {"ik_test": ik.meta["test"]}
        if not self.needs_id:
            write_curve(_epoch_rows(ik.meta["learning_curve"]), workdir / "learning_curve.csv")
            return out
        played = workdir / "trajectories.mcap"
        if played.exists():
            stages.skip("play the IK's splines on the robot")
        else:
            n = self.settings.trajectories  # type: ignore[attr-defined]
            stages.start(
                "play the IK's splines on the robot",
                f"{n} random splines of 60 and 90 points at the control rate, recorded for the ID (§5.4)",
            )
            self._play_ik_splines(robot_factory, ik, seed, played)
        if (workdir / "id" / "meta.json").exists():
            stages.skip("fit id-lstm")
        else:
            s = self.settings
            stages.start(
                "fit id-lstm",
                f"horizon T = {s.horizon}, at most {s.id_epochs} epochs, "  # type: ignore[attr-defined]
                f"{s.test_trajectories} splines held out whole",  # type: ignore[attr-defined]
            )
        idm = self._fit_id(played, seed, workdir, progress)
        write_curve(_epoch_rows(idm.meta["learning_curve"]), workdir / "learning_curve.csv")
        out["id_test"] = idm.meta["test"]
        return out

    def _fit_ik(
        self, robot_factory: Callable[[], harness.Robot], seed: int, workdir: Path, progress: bool, stages: Stages
    ) -> Any:
        """Steps 1-2: static babbling (Alg. 1), then the IK network on it (§5.3)."""
        from harness_plugins.models.nets import IKANN

        s = self.settings
        static = workdir / "static.mcap"
        if (workdir / "static.done").exists():
            stages.skip("collect static babbling")
        else:
            robot = robot_factory()
            chains = s.chains if s.chains is not None else (1 if robot.spec.hardware else 20)
            stages.start(
                "collect static babbling",
                f"{s.static_samples} samples on {robot.spec.name} in {chains} chain{'s' if chains > 1 else ''}, "
                "each held until the arm settles (Alg. 1)",
            )
            datasets.collect(
                robot,
                "static",
                s.static_samples,
                static,
                seed=seed,
                chains=chains,
                settle_s=self.settle_s,
                resume=datasets.continue_in_pipeline(static, robot.spec),
                progress=progress,
            )
            (workdir / "static.done").touch()
        if (workdir / "ik" / "meta.json").exists():
            stages.skip("fit ik-ann")
        else:
            stages.start("fit ik-ann", f"at most {s.ik_epochs} epochs")
            ik = IKANN(epochs=s.ik_epochs, seed=seed, expand=True).fit(datasets.load(static), progress=progress)
            ik.save(workdir / "ik")
            write_curve(_epoch_rows(ik.meta["learning_curve"]), workdir / "ik" / "learning_curve.csv")
        return IKANN.load(workdir / "ik")

    def _play_ik_splines(self, robot_factory: Callable[[], harness.Robot], ik: Any, seed: int, out: Path) -> None:
        """Step 3: random splines through reachable points, mapped by the IK network and
        played on the robot at the control rate, recorded as a dataset (§5.4)."""
        s = self.settings
        robot = robot_factory()
        try:
            spec = robot.spec
            sampler = robot.sample_reachable if isinstance(robot, harness.SamplesReachable) else None
            n = s.trajectories  # type: ignore[attr-defined]
            targets = [
                trajs.random_spline(
                    spec, seed=train_spline_seed(seed, i), n_points=60 if i < n // 2 else 90, sampler=sampler
                )
                for i in range(n)
            ]
            lo, hi = np.asarray(spec.actuation_low), np.asarray(spec.actuation_high)
            plans = [np.clip(ik.predict(torch.as_tensor(p)).double().numpy(), lo, hi) for p in targets]
            meta = {
                "format": datasets.FORMAT,
                "algorithm": "ik-trajectories",
                "params": {"trajectories": n, "n_points": [60, 90], "n_chains": n},
                "seed": seed,
                "robot_spec": spec.to_dict(),
                "versions": provenance.versions(),
            }
            play_trajectories(robot, plans, out, seed=seed, meta=meta)
        finally:
            robot.close()

    def _fit_id(self, played: Path, seed: int, workdir: Path, progress: bool) -> Any:
        """Step 4: the ID LSTM on the played splines, some held out whole (§5.4)."""
        from harness_plugins.models.nets import IDLSTM

        s = self.settings
        if not (workdir / "id" / "meta.json").exists():
            idm = IDLSTM(
                horizon=s.horizon,  # type: ignore[attr-defined]
                epochs=s.id_epochs,  # type: ignore[attr-defined]
                test_chains=s.test_trajectories,  # type: ignore[attr-defined]
                batch_size=128,
                seed=seed,
            )
            idm.fit(datasets.load(played), progress=progress)
            idm.save(workdir / "id")
            write_curve(_epoch_rows(idm.meta["learning_curve"]), workdir / "id" / "learning_curve.csv")
        return IDLSTM.load(workdir / "id")

    def load(self, artifact_dir: Path) -> None:
        """Load the fitted networks of a cached artifact."""
        from harness_plugins.models.nets import IDLSTM, IKANN

        d = Path(artifact_dir)
        self.ik = IKANN.load(d / "ik")
        self.idm = IDLSTM.load(d / "id") if self.needs_id else None

    # ------------------------------------------------------------------ control
    def _check(self, spec: harness.RobotSpec) -> None:
        model = self.idm if self.needs_id else self.ik
        if model is None:
            raise RuntimeError(f"{type(self).__name__}: not trained (the harness trains it before a run)")
        check_spec(model.meta, spec.to_dict(), "this controller's artifact")

    def act(self, obs: Any, target_next: Any) -> torch.Tensor:
        """The planned actuation of this step; feedback is ignored (open loop)."""
        if self._plan is None:
            raise RuntimeError("act() before reset()")
        t = min(self._t, len(self._plan) - 1)
        self._t += 1
        return self._plan[t].unsqueeze(0).expand(obs.shape[0], -1).clone()


class IKController(OpenLoop):
    """``ik``: tau_t = IK(x_tar[t+1]) (§5.3)."""

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        self._check(spec)
        self._plan = self.ik.predict(torch.as_tensor(trajectory)).double()
        self._t = 0


class IDController(OpenLoop):
    """``id``: tau_t = ID(x_tar[t+1], x_tar[t], .., x_tar[t-T]) (§5.4, Fig. 5.3)."""

    needs_id = True
    Settings = IDControllerSettings

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        self._check(spec)
        T = self.idm.horizon
        rest = np.asarray(spec.rest_position, dtype=np.float64)
        padded = np.vstack([np.repeat(rest[None, :], T + 1, axis=0), np.asarray(trajectory, dtype=np.float64)])
        n = len(trajectory)
        # window for runner step t: padded rows t+T+1 (= target[t]) back to t
        seq = np.stack([padded[np.arange(n) + T + 1 - j] for j in range(T + 2)], axis=1)
        self._plan = self.idm.predict(torch.as_tensor(seq)).double()
        self._t = 0
