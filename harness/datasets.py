"""Babbling datasets: static (Alg. 1, thesis §5.2) and dynamic (Alg. 2, §6.1).

A dataset is one MCAP file. Each control step writes one JSON message per channel,
holding every chain of the batch: ``/actuation`` (device units, ``(B, k)``), ``/tip``
and, for robots that track it, ``/mid`` (metres, ``(B, 3)``), and ``/time`` (seconds
since the start of the chain). A message may name its rows' chains (``"chain": [..]``,
default ``0..B-1``), which lets chains of different lengths (played trajectories)
share the format. Metadata record ``dataset``: robot spec, algorithm and
its parameters, seed, number of chains, versions.

Alignment follows the thesis: sample ``t`` of a chain pairs the actuation ``tau_t``
with the position ``x_t`` read when it was sent, so ``tau_t`` applied at ``x_t`` leads to
``x_{t+1}`` (the next sample). For static babbling the position is read after the
settle pause, so it is the equilibrium reached under ``tau_t``.

On a batched (simulated) robot, B independent chains of the same algorithm run side by
side (``n_chains`` in the metadata); on hardware there is one chain. The file is
flushed every ``flush_every`` steps, so an interrupted collection keeps what it wrote,
and ``resume=True`` continues it: the complete steps on disk are copied into a new file
and the babbling goes on, with a random stream derived from (seed, steps done). The
robot restarts at rest, so the resumed part is recorded as new chains (new chain ids):
no sample pairs a pre-interruption state with a post-restart one. Dynamic chains restart
from zero actuation (Alg. 2's start); static ones from their last actuation (every
reading follows a settle). A resumed dataset is valid babbling, not bit-identical to an
uninterrupted one.

Alg. 2 writes delta = 10 % of the range while the text of §6.1 says 20 %; ``delta``
is a parameter defaulting to Alg. 2's 10 %, or for dynamic babbling to the step a robot
declares for its closed-loop pipeline (:func:`default_delta`; the realistic twins declare
§6.1's 20 %, docs/robots.md).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np

from harness._arrays import to_numpy
from harness.errors import UserError
from harness.interfaces import RealTime, Robot
from harness.progress import Progress
from harness.provenance import versions
from harness.recording import McapWriter, read_messages
from harness.settings import derived_seed
from harness.spec import NOMINAL, RobotSpec

FORMAT = "harness.dataset/1"
DEFAULT_DELTA = 0.1  # Alg. 1's and Alg. 2's step: 10 % of the actuation range


class Babbling(StrEnum):
    """The two babbling algorithms of the thesis."""

    STATIC = "static"  # Alg. 1, §5.2
    DYNAMIC = "dynamic"  # Alg. 2, §6.1


@dataclass
class Dataset:
    """Babbling samples, chain by chain (each chain contiguous and in time order)."""

    actuation: np.ndarray  # (N, k) device units
    tip: np.ndarray  # (N, 3) m
    mid: np.ndarray | None  # (N, 3) m, or None
    time: np.ndarray  # (N,) s since the chain started
    chain: np.ndarray  # (N,) chain index
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actuation)

    @property
    def spec(self) -> RobotSpec:
        """The spec of the robot the data came from."""
        return RobotSpec.from_dict(self.meta["robot_spec"])

    @property
    def positions(self) -> np.ndarray:
        """Tracked positions side by side: ``(N, 3)`` tip, or ``(N, 6)`` tip then mid."""
        return self.tip if self.mid is None else np.concatenate([self.tip, self.mid], axis=1)

    def chains(self) -> list[slice]:
        """The slice of every chain, in order."""
        if len(self.chain) == 0:
            return []
        edges = np.flatnonzero(np.diff(self.chain)) + 1
        starts = np.concatenate([[0], edges])
        ends = np.concatenate([edges, [len(self.chain)]])
        return [slice(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]

    def expanded(self) -> Dataset:
        """Mid-point expansion (§5.3): between every two successive samples of a chain,
        append their mid-point (positions and actuations alike); static data only."""
        parts = []
        for sl in self.chains():
            a, tp = self.actuation[sl], self.tip[sl]
            md = self.mid[sl] if self.mid is not None else None
            mids = (
                (a[1:] + a[:-1]) / 2,
                (tp[1:] + tp[:-1]) / 2,
                None if md is None else (md[1:] + md[:-1]) / 2,
                (self.time[sl][1:] + self.time[sl][:-1]) / 2,
            )
            parts.append(((a, tp, md, self.time[sl]), mids, self.chain[sl][0]))
        acts, tips, mids_, times, chains = [], [], [], [], []
        for orig, mids, c in parts:
            for block in (orig, mids):
                acts.append(block[0])
                tips.append(block[1])
                mids_.append(block[2])
                times.append(block[3])
                chains.append(np.full(len(block[0]), c))
        return Dataset(
            actuation=np.concatenate(acts),
            tip=np.concatenate(tips),
            mid=None if self.mid is None else np.concatenate(mids_),
            time=np.concatenate(times),
            chain=np.concatenate(chains),
            meta={**self.meta, "expanded": True},
        )

    def sha256(self) -> str:
        """A hash of the samples (recorded in model artifacts)."""
        h = hashlib.sha256()
        for arr in (self.actuation, self.tip, self.mid, self.chain):
            if arr is not None:
                h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        return h.hexdigest()


# ---------------------------------------------------------------------------- babbling


class StaticBabbler:
    """Alg. 1: small random steps of at most delta, bounce away from the limits (the next
    two steps point inward), a random repositioning every ``reposition_every`` steps."""

    def __init__(
        self, low: np.ndarray, high: np.ndarray, delta: float, reposition_every: int, rng: np.random.Generator
    ):
        self.low, self.high = low, high
        self.delta = delta * (high - low)
        self.every = reposition_every
        self.rng = rng
        self.bounce_up = np.zeros_like(low, dtype=int)
        self.bounce_down = np.zeros_like(low, dtype=int)

    def next(self, prev: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The next actuation of every chain; ``t`` is each chain's step count."""
        low, high, d = self.low, self.high, self.delta
        self.bounce_up = np.where(prev < low + d, 2, self.bounce_up)
        self.bounce_down = np.where(prev > high - d, 2, self.bounce_down)
        u = self.rng.uniform(-1.0, 1.0, size=prev.shape)
        step = np.where(self.bounce_up > 0, np.abs(u) * d, np.where(self.bounce_down > 0, -np.abs(u) * d, u * d))
        self.bounce_up = np.maximum(self.bounce_up - 1, 0)
        self.bounce_down = np.maximum(self.bounce_down - 1, 0)
        nxt = np.clip(prev + step, low, high)
        reposition = (t > 0) & (t % self.every == 0)
        if reposition.any():
            fresh = self.rng.uniform(low, high, size=prev.shape)
            nxt = np.where(reposition[:, None], fresh, nxt)
        return nxt


class DynamicBabbler:
    """Alg. 2: each step adds U(-delta, delta) per actuator and clips to the bounds."""

    def __init__(self, low: np.ndarray, high: np.ndarray, delta: float, rng: np.random.Generator):
        self.low, self.high = low, high
        self.delta = delta * (high - low)
        self.rng = rng

    def next(self, prev: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The next actuation of every chain."""
        return np.clip(prev + self.rng.uniform(-self.delta, self.delta, size=prev.shape), self.low, self.high)


# ---------------------------------------------------------------------------- collection


@dataclass(frozen=True)
class _Plan:
    """What a collection does: the algorithm, its chains and steps, the parameters recorded."""

    algorithm: Babbling
    chains: int
    steps_total: int
    settle_steps: int
    params: dict[str, Any]


# Before contract 1.10 a robot declared its dynamic babbling step as the ``delta`` of the
# training defaults of this controller; read, with a warning, until 0.9.0.
_LEGACY_DELTA_OWNER = "trpo"
_warned_legacy: set[str] = set()


def default_delta(spec: RobotSpec, algorithm: str) -> float:
    """The babbling step when none is given: :data:`DEFAULT_DELTA`, or for dynamic babbling
    the robot's ``babbling_delta`` (``RobotSpec``), so that ``harness collect dynamic`` and
    ``harness models sweep`` babble as the robot's own pipeline does."""
    if algorithm != Babbling.DYNAMIC:
        return DEFAULT_DELTA
    if spec.babbling_delta is not None:
        return float(spec.babbling_delta)
    legacy = spec.training_defaults.get(_LEGACY_DELTA_OWNER, {}).get("delta")
    if legacy is None:
        return DEFAULT_DELTA
    if spec.name not in _warned_legacy:
        import warnings

        from harness.interfaces import PluginDeprecationWarning

        _warned_legacy.add(spec.name)
        warnings.warn(
            f"robot {spec.name} declares its dynamic babbling step for collections as training_defaults"
            f"[{_LEGACY_DELTA_OWNER!r}]['delta'] (contract 1.9); declare RobotSpec(babbling_delta=...) as well "
            "(a controller's training defaults stay its own): the old form is read for this until 0.9.0",
            PluginDeprecationWarning,
            stacklevel=2,
        )
    return float(legacy)


def _arm_of(spec: object) -> object:
    """A recorded spec less its babbling step (a suggestion, recorded in the params; a file
    of a harness before contract 1.10 has none)."""
    return {k: v for k, v in spec.items() if k != "babbling_delta"} if isinstance(spec, dict) else spec


def _plan(
    spec: RobotSpec,
    algorithm: str,
    samples: int,
    chains: int | None,
    delta: float,
    settle_s: float,
    reposition_every: int,
) -> _Plan:
    """Check the request and resolve its defaults (one chain on hardware)."""
    try:
        algo = Babbling(algorithm)
    except ValueError:
        raise UserError(f"unknown babbling algorithm {algorithm!r}; use static or dynamic") from None
    if samples < 1:
        raise UserError("--samples must be at least 1")
    if not 0 < delta <= 1:
        raise UserError("delta must be in (0, 1] (a fraction of the actuation range)")
    if not (math.isfinite(settle_s) and 0 < settle_s <= 600):
        raise UserError(f"the settle time must be in (0, 600] s, got {settle_s}")
    if chains is None:
        chains = 1 if spec.hardware else min(samples, 20 if algo is Babbling.STATIC else 10)
    if spec.hardware and chains != 1:
        raise UserError("a hardware robot babbles in one chain (--chains 1)")
    if chains < 1:
        raise UserError("--chains must be at least 1")
    steps_total = math.ceil(samples / chains)
    static = algo is Babbling.STATIC
    settle_steps = max(1, int(round(settle_s * spec.control_rate_hz))) if static else 1
    params = {
        "delta": delta,
        "samples": steps_total * chains,
        "n_chains": chains,
        "settle_s": settle_s if static else 1.0 / spec.control_rate_hz,
        "reposition_every": reposition_every if static else None,
    }
    return _Plan(algo, chains, steps_total, settle_steps, params)


@dataclass
class _Resume:
    """What an interrupted collection left: its complete steps, to be copied as they are."""

    done: Dataset | None = None
    copied: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)
    steps_done: int = 0
    segment: int = 0


def _resume_state(out: Path, resume: bool, plan: _Plan, spec: RobotSpec, seed: int, log: Callable) -> _Resume:
    """The state to continue from (nothing for a new file); a file of another collection is refused."""
    if not out.exists():
        if resume:
            log(f"{out} does not exist yet; starting a new collection")
        return _Resume()
    if not resume:
        raise UserError(f"{out} exists; pass --resume to continue it or choose another --out")
    try:
        done = load(out, recover=True)
    except UserError:
        with open(out, "rb") as f:
            head = f.read(8)
        if head in (b"", b"\x89MCAP0\r\n"[: len(head)]):  # interrupted before its first sample was on disk
            log(f"{out} holds no complete sample yet; starting the collection again")
            return _Resume()
        raise
    m = done.meta
    if m.get("algorithm") != plan.algorithm or _arm_of(m.get("robot_spec")) != _arm_of(spec.to_dict()):
        raise UserError(f"{out} was collected with another algorithm or robot; it cannot be resumed here")
    if m.get("params", {}).get("n_chains") != plan.chains or m.get("seed") != seed:
        raise UserError(f"{out} was collected with other chains/seed; resume with the same --chains and --seed")
    if not len(done):
        return _Resume(done)
    # The robot restarts at rest, so every chain goes on as a new chain (new ids).
    steps_done = len(done) // plan.chains  # the loader keeps only complete steps
    copied = [(tp, t, msg) for tp, t, msg in read_messages(out, recover=True) if int(msg["step"]) < steps_done]
    return _Resume(done, copied, steps_done, int(done.chain.max()) // plan.chains + 1)


class DatasetWriter:
    """The MCAP file of a dataset (``FORMAT``): one message per channel and sample, a row per chain.

    A collection writes every chain's row at each sample (``chain_ids`` given here); a dataset
    whose chains differ in length (the open-loop pipeline's played trajectories, one chain
    each) passes the chains of each sample to :meth:`step` instead. ``t_ns_step`` is the
    MCAP log time between two samples.
    """

    def __init__(
        self,
        path: Path,
        spec: RobotSpec,
        meta: dict[str, Any],
        chain_ids: list[int],
        t_ns_step: int,
        extra_channels: dict[str, tuple[str, dict[str, Any]]] | None = None,
    ):
        self.spec, self.chain_ids, self.t_ns_step = spec, chain_ids, t_ns_step
        self.mid = spec.tracked_points.index("mid") if "mid" in spec.tracked_points else None
        self.writer = McapWriter(path, atomic=False, metadata={"dataset": {"json": json.dumps(meta)}})
        self._syncing: threading.Thread | None = None
        for topic in ["/actuation", "/tip", "/time"] + (["/mid"] if self.mid is not None else []):
            self.writer.add_channel(topic, f"harness.dataset{topic.replace('/', '.')}", {"type": "object"})
        # A real arm's own channels (``RealTime.log_channels``: its ``/timing``), one message per robot step.
        self.extra = dict(extra_channels or {})
        for topic, (schema, json_schema) in self.extra.items():
            self.writer.add_channel(topic, schema, json_schema)

    def robot_step(self, s: int, messages: dict[str, dict[str, Any]]) -> None:
        """After each robot step of sample ``s``: the robot's messages for its own channels."""
        for topic, msg in messages.items():
            if topic in self.extra:
                # "step" is the sample's, as on every dataset channel (a resume copies by it).
                self.writer.write(topic, s * self.t_ns_step, {**msg, "robot_step": msg.get("step"), "step": s})

    def step(
        self, s: int, act: np.ndarray, obs: np.ndarray, t_chain: float, chain_ids: list[int] | None = None
    ) -> None:
        """Sample ``s``: the actuations ``(B, k)`` with the positions ``(B, n_points, 3)`` they
        were sent at, ``t_chain`` seconds into each chain; ``chain_ids`` (default: the
        writer's) names the chain of each row."""
        chains = self.chain_ids if chain_ids is None else chain_ids
        t_ns = s * self.t_ns_step
        self.writer.write("/actuation", t_ns, {"step": s, "chain": chains, "value": act.tolist()})
        self.writer.write("/tip", t_ns, {"step": s, "value": obs[:, 0].tolist()})
        if self.mid is not None:
            self.writer.write("/mid", t_ns, {"step": s, "value": obs[:, self.mid].tolist()})
        self.writer.write("/time", t_ns, {"step": s, "value": [t_chain] * len(chains)})

    def flush(self) -> None:
        """Hand what was written to the system now, and make it durable in the background.

        An fsync waits for the disk, seconds while other processes write (measured: 0.1-0.5 s
        on a shared machine, and a babbling step on the arm 1.1 s late, so that the box's 500 ms
        watchdog vented it mid-collection). The babbling loop does not wait for it: once
        handed over, the samples survive a killed process; the fsync only adds a power loss.
        """
        self.writer.flush(sync=False)
        # One sync at a time: a flush while one runs starts none (the next flush or the close syncs).
        if self._syncing is None or not self._syncing.is_alive():
            syncing = threading.Thread(target=_fsync, args=(self.writer.fileno(),), daemon=True)
            syncing.start()
            self._syncing = syncing  # only once started: a Ctrl-C inside start() leaves none to join

    def close(self) -> None:
        """Finish the file (after the fsync in flight, which holds its descriptor)."""
        if self._syncing is not None and self._syncing.is_alive():
            self._syncing.join()
        self.writer.close()


_DatasetWriter = DatasetWriter  # the name before 0.7.0


def _fsync(fd: int) -> None:
    try:
        os.fsync(fd)
    except OSError:
        pass  # a full disk or a gone device: the close that follows reports it


def _babbler(plan: _Plan, spec: RobotSpec, delta: float, reposition_every: int, rng: np.random.Generator) -> Any:
    low = np.asarray(spec.actuation_low, dtype=np.float64)
    high = np.asarray(spec.actuation_high, dtype=np.float64)
    if plan.algorithm is Babbling.STATIC:
        return StaticBabbler(low, high, delta, reposition_every, rng)
    return DynamicBabbler(low, high, delta, rng)


def _start_actuation(plan: _Plan, spec: RobotSpec, state: _Resume) -> np.ndarray:
    """Where each chain starts: zero actuation (Alg. 2's start), or for a resumed static
    collection each chain's last actuation (every reading follows a settle, so no
    transition crosses the restart)."""
    if state.done is not None and state.steps_done and plan.algorithm is Babbling.STATIC:
        done = state.done
        last = [np.flatnonzero(done.chain == c)[-1] for c in sorted(set(done.chain.tolist()))][-plan.chains :]
        return done.actuation[last]
    return np.zeros((plan.chains, spec.n_actuators))


def _babble(
    robot: Robot,
    plan: _Plan,
    babbler: Any,
    writer: DatasetWriter,
    state: _Resume,
    seed: int,
    flush_every: int,
    bar: Any,
) -> None:
    """The babbling loop of Alg. 1 / Alg. 2 from ``state.steps_done`` on, flushed every ``flush_every`` steps."""
    import torch

    dt = 1.0 / robot.spec.control_rate_hz
    rt = robot if isinstance(robot, RealTime) and writer.extra else None
    prev = _start_actuation(plan, robot.spec, state)
    obs = to_numpy(robot.reset(seed=derived_seed(seed + state.steps_done), scenario=NOMINAL, batch_size=plan.chains))
    for s in range(state.steps_done, plan.steps_total):
        act = babbler.next(prev, np.full(plan.chains, s))
        a_t = torch.as_tensor(act, dtype=torch.float64)
        t_chain = (s - state.steps_done) * dt * plan.settle_steps
        if plan.algorithm is Babbling.STATIC:
            for _ in range(plan.settle_steps):  # the 2 s pause of Alg. 1, simulated
                obs_t = robot.step(a_t)
                if rt is not None:
                    writer.robot_step(s, rt.step_log())
            obs = to_numpy(obs_t)
            writer.step(s, act, obs, t_chain)
        else:
            writer.step(s, act, obs, t_chain)  # tau_t with the x_t it is applied at
            obs = to_numpy(robot.step(a_t))
            if rt is not None:
                writer.robot_step(s, rt.step_log())
        prev = act
        if (s + 1) % flush_every == 0:
            writer.flush()
        bar.update(plan.chains)


def continue_in_pipeline(out: Path, spec: RobotSpec) -> bool:
    """Whether a training pipeline should continue the interrupted collection ``out``
    (``collect(..., resume=...)``) rather than babble again from the start.

    Only on hardware: there babbling again costs the arm's time, and no two collections
    are the same anyway. A resumed collection is valid babbling but not the uninterrupted
    one, so on a simulated robot the partial file is removed here and the babbling starts
    again: one cache key then always means one artifact, however often it was killed."""
    if spec.hardware:
        return out.exists()
    out.unlink(missing_ok=True)
    out.with_name(out.name + ".resume.tmp").unlink(missing_ok=True)
    return False


def collect(
    robot: Robot,
    algorithm: str,
    samples: int,
    out: str | Path,
    *,
    seed: int = 0,
    chains: int | None = None,
    delta: float | None = None,
    settle_s: float = 2.0,
    reposition_every: int = 200,
    resume: bool = False,
    flush_every: int = 50,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> Path:
    """Run Alg. 1 (``static``) or Alg. 2 (``dynamic``) on ``robot`` and write an MCAP dataset.

    ``samples`` is rounded up to a multiple of ``chains``; ``delta`` defaults to
    :func:`default_delta`. On a simulated robot the
    settle pause of Alg. 1 is simulated by stepping the robot for ``settle_s``. The
    robot is closed (left safe) when the collection ends, however it ends.
    """
    spec, out = robot.spec, Path(out)
    if delta is None:
        delta = default_delta(spec, algorithm)
    plan = _plan(spec, algorithm, samples, chains, delta, settle_s, reposition_every)
    state = _resume_state(out, resume, plan, spec, seed, log)
    meta = {
        "format": FORMAT,
        "algorithm": str(plan.algorithm),
        "params": plan.params,
        "seed": seed,
        "robot_spec": spec.to_dict(),
        "versions": versions(),
    }
    rng = np.random.default_rng([seed, state.steps_done])
    babbler = _babbler(plan, spec, delta, reposition_every, rng)
    tmp = out.with_name(out.name + ".resume.tmp") if state.done is not None else out
    chain_ids = [state.segment * plan.chains + c for c in range(plan.chains)]
    t_ns_step = int(round(1e9 * plan.settle_steps / spec.control_rate_hz))
    real_time = robot if isinstance(robot, RealTime) else None
    writer = DatasetWriter(tmp, spec, meta, chain_ids, t_ns_step, real_time.log_channels() if real_time else None)
    if real_time is not None and callable(log_to := getattr(real_time, "log_to", None)):
        folder = out.with_name(out.name + ".logs")  # the arm's raw logs beside the dataset (its serial line)
        folder.mkdir(exist_ok=True)
        log_to(folder)
    try:
        for topic, t_ns, msg in state.copied:
            writer.writer.write(topic, t_ns, msg)
        bar = Progress(plan.steps_total * plan.chains, f"collect {plan.algorithm} on {spec.name}", enabled=progress)
        bar.update(state.steps_done * plan.chains)
        _babble(robot, plan, babbler, writer, state, seed, flush_every, bar)
        bar.close()
    finally:
        try:
            robot.close()  # first: an interrupted arm is vented before the file is finished
        finally:
            writer.close()  # also on Ctrl-C: everything written so far stays readable
        if tmp != out:
            os.replace(tmp, out)  # the copy holds the old samples and the new ones
    return out


# ---------------------------------------------------------------------------- loading


def load(path: str | Path, *, recover: bool = False, expand: bool = False) -> Dataset:
    """Read a dataset file. ``recover`` reads a file whose collection was interrupted;
    ``expand`` applies the mid-point expansion of §5.3. A file that is no harness
    dataset (or a damaged one) is a ``UserError``."""
    path = Path(path)
    try:
        return _load(path, recover, expand)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise UserError(f"{path} is not a valid harness dataset ({type(exc).__name__}: {exc})") from None


def _load(path: Path, recover: bool, expand: bool) -> Dataset:
    from harness.recording import read_metadata

    meta: dict[str, Any] | None = None
    if not recover:
        md = read_metadata(path)
        if "dataset" not in md:
            raise UserError(f"{path} is an MCAP file but not a harness dataset (no 'dataset' metadata)")
        meta = json.loads(md["dataset"]["json"])
    by_step: dict[str, dict[int, Any]] = {"/actuation": {}, "/tip": {}, "/mid": {}, "/time": {}}
    chain_of: dict[int, list[int]] = {}
    for topic, _, msg in read_messages(path, recover=recover):
        if topic in by_step:
            by_step[topic][int(msg["step"])] = msg["value"]
            if topic == "/actuation" and "chain" in msg:
                chain_of[int(msg["step"])] = [int(c) for c in msg["chain"]]
    if meta is None:
        meta = _recover_meta(path)
    if meta.get("format") != FORMAT:
        raise UserError(f"{path} is not a {FORMAT} dataset")
    steps = sorted(set(by_step["/actuation"]) & set(by_step["/tip"]) & set(by_step["/time"]))
    has_mid = "mid" in meta["robot_spec"]["tracked_points"]
    if has_mid:
        steps = [s for s in steps if s in by_step["/mid"]]
    # keep the complete prefix: a torn tail may have lost one channel's last messages
    steps = steps[: next((i for i, s in enumerate(steps) if s != i), len(steps))]
    if not steps:
        raise UserError(f"{path} holds no complete sample")
    # Each message holds one row per chain (``chain`` lists them; default 0..B-1); samples
    # are regrouped chain by chain, each chain in step order.
    per_chain: dict[int, list[tuple[Any, ...]]] = {}
    for s in steps:
        rows = by_step["/actuation"][s]
        ids = chain_of.get(s, list(range(len(rows))))
        for j, c in enumerate(ids):
            per_chain.setdefault(c, []).append(
                (
                    rows[j],
                    by_step["/tip"][s][j],
                    by_step["/mid"][s][j] if has_mid else None,
                    by_step["/time"][s][j],
                )
            )
    order = sorted(per_chain)
    flat = [row for c in order for row in per_chain[c]]
    ds = Dataset(
        actuation=np.asarray([r[0] for r in flat], dtype=np.float64),
        tip=np.asarray([r[1] for r in flat], dtype=np.float64),
        mid=np.asarray([r[2] for r in flat], dtype=np.float64) if has_mid else None,
        time=np.asarray([r[3] for r in flat], dtype=np.float64),
        chain=np.concatenate([np.full(len(per_chain[c]), i) for i, c in enumerate(order)]),
        meta=meta,
    )
    return ds.expanded() if expand else ds


def _recover_meta(path: Path) -> dict[str, Any]:
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as f:
        try:
            for m in NonSeekingReader(f).iter_metadata():
                if m.name == "dataset":
                    return json.loads(m.metadata["json"])
        except Exception:  # a torn tail after the metadata record
            pass
    raise UserError(f"{path} is not a harness dataset (no 'dataset' metadata)")
