"""The learned models of the thesis: IK ANN (§5.3), ID ANN/LSTM (§5.4), FM ANN/LSTM (§6.2).

Every model is a small torch network between two scalers (standard or min-max, saved
with it), fitted with Adam on the MSE loss with early stopping on a validation split,
and saved as tensors plus JSON metadata through ``harness.artifacts`` (nothing is
unpickled on load; a weights file whose hash does not match its metadata is refused).

Inputs (per sample; P = 3 for a tip-only robot, 6 with the mid-section; k actuators):

- ``ik-ann``: x_t (3, the tip) -> tau_t (k); one hidden layer of 64 tanh.
- ``id-ann``: [x_{t+1}, x_t, ..., x_{t-T}] (3 (T + 2)) -> tau_t (k); 64 tanh.
- ``id-lstm``: the same T + 2 positions as a sequence of 3-vectors -> tau_t.
- ``fm-ann``: Eq. 6.1 / 6.3, [x_t, tau_t, x_{t-1}, ..., x_{t-T}] (P (T + 1) + k) -> x_{t+1}.
- ``fm-lstm``: Eq. 6.6 / 6.7, the sequence [x_j, tau_j] for j = t-T..t (P + k each) -> x_{t+1}.

The forward models output x_{t+1} but learn the step x_{t+1} - x_t (scaled): the same
map, better conditioned, since a step is millimetres while a position is decimetres.

Splits are made of contiguous blocks of each chain (``block`` samples), never of
single samples, so that overlapping windows of the test set were not seen in training.
"""

from __future__ import annotations

import hashlib
import math
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from harness import Model, RobotSpec, UserError
from harness.artifacts import (
    META,
    check_spec,
    load_tensors,
    read_meta,
    save_tensors,
    verify_manifest,
    write_manifest,
    write_meta,
)
from harness.progress import Progress
from harness_plugins.models.settings import FMSettings, IDSettings, IKSettings, NetSettings, Scaling

WEIGHTS = "weights.pt"
MAX_WIDTH = 100_000  # inputs or outputs a meta.json may declare: beyond, it is not one of ours
# Hidden activations held at once (samples x hidden units x steps of an LSTM's window), in
# one Adam batch (256 MiB of float32, gradients on top) and in a pass over a whole split
# (4 GiB): beyond, a setting asks for an allocation that fails or swaps the machine.
MAX_BATCH_ACTIVATIONS = 2**26
MAX_PASS_ACTIVATIONS = 2**30

# ---------------------------------------------------------------------------- scalers


class Scaler:
    """Standard (mean 0, std 1) or min-max (to [lo, hi]) scaling per feature."""

    def __init__(self, kind: Scaling | str = Scaling.STANDARD, lo: float = -1.0, hi: float = 1.0) -> None:
        try:
            self.kind = Scaling(kind)
        except ValueError:
            raise UserError(f"unknown scaler {kind!r}; use {' or '.join(Scaling)}") from None
        self.lo, self.hi = lo, hi
        self.shift = torch.zeros(0)
        self.scale = torch.ones(0)

    def fit(self, x: Tensor) -> Scaler:
        """Learn the statistics of ``x`` (rows are samples; extra leading dims are flattened)."""
        flat = x.reshape(-1, x.shape[-1])
        if self.kind is Scaling.STANDARD:
            self.shift = flat.mean(0)
            self.scale = flat.std(0).clamp_min(1e-9)
        else:
            mn, mx = flat.min(0).values, flat.max(0).values
            self.scale = ((mx - mn) / (self.hi - self.lo)).clamp_min(1e-12)
            self.shift = mn - self.lo * self.scale
        return self

    def transform(self, x: Tensor) -> Tensor:
        return (x - self.shift) / self.scale

    def inverse(self, y: Tensor) -> Tensor:
        return y * self.scale + self.shift

    def state(self, prefix: str) -> dict[str, Tensor]:
        return {f"{prefix}.shift": self.shift, f"{prefix}.scale": self.scale}

    def describe(self) -> dict[str, Any]:
        return {"kind": str(self.kind), "lo": self.lo, "hi": self.hi}

    @classmethod
    def restore(cls, desc: dict[str, Any], tensors: dict[str, Tensor], prefix: str) -> Scaler:
        s = cls(desc["kind"], desc.get("lo", -1.0), desc.get("hi", 1.0))
        s.shift, s.scale = tensors[f"{prefix}.shift"], tensors[f"{prefix}.scale"]
        return s


# ---------------------------------------------------------------------------- networks


class MLP(nn.Module):
    """in -> [hidden tanh] x layers -> out (linear)."""

    def __init__(self, n_in: int, n_out: int, hidden: int = 64, layers: int = 1) -> None:
        super().__init__()
        mods: list[nn.Module] = []
        width = n_in
        for _ in range(layers):
            mods += [nn.Linear(width, hidden), nn.Tanh()]
            width = hidden
        mods.append(nn.Linear(width, n_out))
        self.net = nn.Sequential(*mods)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class SeqLSTM(nn.Module):
    """A one-layer LSTM (tanh, sigmoid gates) over a short window; the last hidden state
    goes through a linear layer."""

    def __init__(self, n_in: int, n_out: int, hidden: int = 64) -> None:
        super().__init__()
        self.lstm = nn.LSTM(n_in, hidden, batch_first=True)
        self.head = nn.Linear(hidden, n_out)

    def forward(self, x: Tensor) -> Tensor:
        out, _ = self.lstm(x)
        return self.head(out[:, -1])


# ---------------------------------------------------------------------------- splits


def block_split(chain: np.ndarray, fractions: tuple[float, float, float], seed: int, block: int = 50) -> np.ndarray:
    """Assign every sample to 0 train / 1 val / 2 test by contiguous blocks of each chain."""
    rng = np.random.default_rng(seed)
    labels = np.empty(len(chain), dtype=np.int64)
    ids = []
    start = 0
    while start < len(chain):
        end = start
        while end < len(chain) and chain[end] == chain[start] and end - start < block:
            end += 1
        ids.append((start, end))
        start = end
    order = rng.permutation(len(ids))
    n = len(ids)
    n_val = max(1, int(round(fractions[1] * n)))
    n_test = max(1, int(round(fractions[2] * n)))
    for rank, i in enumerate(order):
        s, e = ids[i]
        labels[s:e] = 1 if rank < n_val else 2 if rank < n_val + n_test else 0
    return labels


def chain_split(n_chains: int, n_test: int, val_fraction: float, seed: int) -> np.ndarray:
    """Label whole chains (trajectories) 0/1/2; ``n_test`` chains are held out (§5.4: 15)."""
    if n_chains < n_test + 2:
        raise UserError(f"need more than {n_test + 1} trajectories to hold {n_test} out; got {n_chains}")
    rng = np.random.default_rng(seed)
    order = rng.permutation(n_chains)
    labels = np.zeros(n_chains, dtype=np.int64)
    labels[order[:n_test]] = 2
    n_val = max(1, int(round(val_fraction * (n_chains - n_test))))
    labels[order[n_test : n_test + n_val]] = 1
    return labels


# ---------------------------------------------------------------------------- the models


class NetModel(Model):
    """What every model shares: settings, scalers, the training loop, save and load."""

    kind = ""
    Settings: type[NetSettings] = NetSettings
    recurrent = False
    fractions: tuple[float, float, float] = (0.75, 0.10, 0.15)

    def __init__(self, settings: NetSettings | None = None, **overrides: Any) -> None:
        self.settings = self.Settings.build(settings, overrides)
        self._check_activations(self.settings.batch_size, "a batch", MAX_BATCH_ACTIVATIONS, "batch_size")
        self.net: nn.Module | None = None
        self.x_scaler = Scaler(self.settings.scaler)
        self.y_scaler = Scaler(self.settings.scaler)
        self.spec: RobotSpec | None = None
        self.meta: dict[str, Any] = {}

    @property
    def horizon(self) -> int:
        """T, the past steps the model sees (0 for a model without a horizon)."""
        return int(getattr(self.settings, "horizon", 0))

    @property
    def window(self) -> int:
        """Consecutive samples of one chain that one training example spans (1: a single sample)."""
        return 1

    def check_chains(self, longest: int, where: str = "the dataset") -> None:
        """Refuse, in one line, a horizon whose window does not fit in a chain of ``longest``
        samples (the longest chain ``where`` has, or will have)."""
        if self.window > longest:
            limit = f"horizon <= {longest - 2}" if longest >= 2 else "a dataset with longer chains"
            raise UserError(
                f"{self.kind}: horizon {self.horizon} needs chains of at least {self.window} samples and the longest "
                f"chain of {where} has {longest}: use {limit}, or babble longer chains (more samples, fewer chains)"
            )

    def check_dataset(self, dataset: Any) -> None:
        """Refuse, in one line and before any fitting, settings this dataset cannot serve."""
        if len(dataset) == 0:
            raise UserError(f"{self.kind}: the dataset holds no samples")
        self.check_chains(longest_chain(dataset.chain))

    def _check_activations(self, n: int, what: str, limit: int, fix: str = "the number of samples") -> None:
        """Refuse ``n`` samples at once through the network when their activations exceed ``limit``."""
        steps = self.window if self.recurrent else 1
        cost = n * self.settings.hidden * steps
        if cost > limit:
            per = f" x {steps} steps" if steps > 1 else ""
            raise UserError(
                f"{self.kind}: {what} of {n} samples x hidden {self.settings.hidden}{per} would hold {cost:.3g} "
                f"activations at once, more than {limit:.3g}: lower hidden or {fix}"
            )

    # -- data -> (inputs, targets) tensors; subclasses define it
    def windows(self, ds: Any, mask: np.ndarray) -> tuple[Tensor, Tensor]:
        raise NotImplementedError

    def _labels(self, ds: Any) -> np.ndarray:
        return block_split(ds.chain, self.fractions, self.settings.seed, self.settings.block)  # type: ignore[attr-defined]

    def _build(self, n_in: int, n_out: int) -> nn.Module:
        h = self.settings.hidden
        return SeqLSTM(n_in, n_out, h) if self.recurrent else MLP(n_in, n_out, h)

    def fit(self, dataset: Any, progress: Any = None) -> NetModel:
        """Fit on the training split with early stopping on the validation split; the
        test split's errors go into ``self.meta['test']``."""
        cfg = self.settings
        self.check_dataset(dataset)
        torch.manual_seed(cfg.seed)
        self.spec = dataset.spec
        labels = self._labels(dataset)
        sets = [self.windows(dataset, labels == i) for i in range(3)]
        (x_tr, y_tr), (x_va, y_va), (x_te, _) = sets
        self._check_activations(max(len(x_va), len(x_te)), "a pass over a split", MAX_PASS_ACTIVATIONS)
        if len(x_tr) < 10 or len(x_va) < 1 or len(x_te) < 1:
            raise UserError(
                f"dataset too small for {self.kind} with horizon {self.horizon}: {len(x_tr)} training, {len(x_va)} "
                f"validation and {len(x_te)} test windows (need 10, 1 and 1; babble more samples)"
            )
        self.x_scaler.fit(x_tr)
        self.y_scaler.fit(y_tr)
        xs_tr, ys_tr = self.x_scaler.transform(x_tr), self.y_scaler.transform(y_tr)
        xs_va, ys_va = self.x_scaler.transform(x_va), self.y_scaler.transform(y_va)
        n_in = x_tr.shape[-1]
        self.net = self._build(n_in, y_tr.shape[-1])
        opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        bs = cfg.batch_size
        best, best_state, bad, best_epoch = math.inf, None, 0, 0
        curve = []
        gen = torch.Generator().manual_seed(cfg.seed)
        epochs = cfg.epochs
        bar = Progress(epochs, f"fit {self.kind}", enabled=progress is not False)
        for epoch in range(epochs):
            self.net.train()
            perm = torch.randperm(len(xs_tr), generator=gen)
            total = 0.0
            for i in range(0, len(perm), bs):
                idx = perm[i : i + bs]
                loss = torch.mean((self.net(xs_tr[idx]) - ys_tr[idx]) ** 2)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += loss.item() * len(idx)
            self.net.eval()
            with torch.no_grad():
                val = float(torch.mean((self.net(xs_va) - ys_va) ** 2))
            curve.append({"epoch": epoch + 1, "loss": total / len(perm), "val_loss": val})
            bar.update(1, info=f"loss {total / len(perm):.4g} val {val:.4g}")
            if val < best - 1e-7:
                best, bad, best_epoch = val, 0, epoch + 1
                best_state = {k: v.clone() for k, v in self.net.state_dict().items()}
            else:
                bad += 1
                if bad >= cfg.patience:
                    break
        bar.close()
        if best_state is not None:
            self.net.load_state_dict(best_state)
        self.net.eval()
        starts = np.flatnonzero(np.concatenate([[True], np.diff(dataset.chain) != 0]))
        self.meta = {
            "kind": self.kind,
            # where the tracked points sit at rest (first sample of each chain): simulators start there
            "rest_positions": dataset.positions[starts].mean(axis=0).tolist(),
            "config": cfg.to_dict(),
            "horizon": self.horizon,
            "robot_spec": self.spec.to_dict(),
            "dataset_sha256": dataset.sha256(),
            "dataset_meta": {k: dataset.meta.get(k) for k in ("algorithm", "params", "seed")},
            "epochs_run": len(curve),
            "learning_curve": curve,
            "n_train": len(x_tr),
            "n_val": len(x_va),
            "n_test": len(sets[2][0]),
            "test": self.evaluate_windows(*sets[2]),
        }
        if len(curve) < epochs:
            # the bar stops short of its total: say why, and which epoch's weights are kept
            bar.note(
                f"stopped early at epoch {len(curve)} of {epochs}: the validation loss did not improve for "
                f"{cfg.patience} epochs (patience); keeping the weights of epoch {best_epoch}"
            )
        held_out = describe_errors(self.meta["test"])
        bar.note(f"{self.kind} held-out error ({self.meta['n_test']} test windows): {held_out}")
        return self

    # -- inference on raw (unscaled) inputs
    def predict_raw(self, x: Tensor) -> Tensor:
        """Network output in physical units for raw windows ``x``."""
        assert self.net is not None, "fit or load the model first"
        with torch.no_grad():
            return self.y_scaler.inverse(self.net(self.x_scaler.transform(x)))

    def evaluate_windows(self, x: Tensor, y: Tensor) -> dict[str, float]:
        raise NotImplementedError

    def evaluate(self, dataset: Any) -> dict[str, float]:
        """Errors on every window of ``dataset`` (e.g. freshly collected data)."""
        if self.spec is not None:
            check_spec({"robot_spec": self.spec.to_dict()}, dataset.spec.to_dict(), f"model {self.kind}")
        self.check_dataset(dataset)
        self._check_activations(len(dataset), "an evaluation", MAX_PASS_ACTIVATIONS)
        return self.evaluate_windows(*self.windows(dataset, np.ones(len(dataset), dtype=bool)))

    # -- persistence
    def save(self, directory: str | Path) -> None:
        assert self.net is not None and self.spec is not None
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        tensors = {f"net.{k}": v for k, v in self.net.state_dict().items()}
        tensors.update(self.x_scaler.state("x_scaler"))
        tensors.update(self.y_scaler.state("y_scaler"))
        save_tensors(d / WEIGHTS, tensors)
        from harness.provenance import versions

        write_meta(
            d,
            {
                **self.meta,
                "model": self.kind,
                "n_in": int(self._n_in()),
                "n_out": int(self._n_out()),
                "scalers": {"x": self.x_scaler.describe(), "y": self.y_scaler.describe()},
                "versions": versions(),
                "weights_sha256": _sha256(d / WEIGHTS),
            },
        )
        write_manifest(d, [META, WEIGHTS])  # the metadata is covered too, not only the weights

    def _n_in(self) -> int:
        first = next(iter(self.net.parameters()))  # type: ignore[union-attr]
        return first.shape[1]

    def _n_out(self) -> int:
        return list(self.net.parameters())[-1].shape[0]  # type: ignore[union-attr]

    @classmethod
    def load(cls, directory: str | Path, spec: RobotSpec | None = None) -> NetModel:
        """Load a saved model; refuse a tampered file or an artifact for another robot."""
        d = Path(directory)
        meta = read_meta(d)
        problem = verify_manifest(d, strict=False)
        if problem:
            raise UserError(f"{d}: {problem} (damaged or edited; fit it again)")
        if meta.get("model") != cls.kind:
            raise UserError(f"{d} holds a {meta.get('model', 'unknown')} model, not {cls.kind}")
        if meta.get("weights_sha256") != _sha256(d / WEIGHTS):
            raise UserError(f"{d / WEIGHTS} does not match the hash in its meta.json (tampered or damaged)")
        if spec is not None:
            check_spec(meta, spec.to_dict(), f"model {d}")
        tensors = load_tensors(d / WEIGHTS)
        config = meta.get("config")
        if not isinstance(config, dict):
            raise UserError(f"{d / META}: 'config' must be a table of the model's settings")
        # artifacts of older versions stored every model's settings: keep this model's
        m = cls(cls.Settings.from_config({k: v for k, v in config.items() if k in cls.Settings.names()}, str(d)))
        m.meta = meta
        try:
            m.spec = RobotSpec.from_dict(meta["robot_spec"])
            n_in, n_out = int(meta["n_in"]), int(meta["n_out"])
            if not (0 < n_in <= MAX_WIDTH and 0 < n_out <= MAX_WIDTH):
                raise ValueError(f"n_in {n_in} / n_out {n_out} out of range")
            m.net = m._build(n_in, n_out)
            m.net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
            m.x_scaler = Scaler.restore(meta["scalers"]["x"], tensors, "x_scaler")
            m.y_scaler = Scaler.restore(meta["scalers"]["y"], tensors, "y_scaler")
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise UserError(f"{d}: the weights do not match its meta.json ({first})") from None
        m.net.eval()
        return m


def describe_errors(test: dict[str, Any]) -> str:
    """A model's test errors (``meta['test']``) in words with their units: ``tip 0.50 ± 0.24 mm
    one step ahead`` for a forward model, ``2.10 ± 1.90 % of the actuation range`` for an
    inverse one."""
    parts = []
    for point in ("tip", "mid"):
        if f"{point}_mean_mm" in test:
            parts.append(f"{point} {test[f'{point}_mean_mm']:.2f} ± {test.get(f'{point}_std_mm', math.nan):.2f} mm")
    if parts:
        return ", ".join(parts) + " one step ahead"
    if "act_mean_pct" in test:
        return f"{test['act_mean_pct']:.2f} ± {test.get('act_std_pct', math.nan):.2f} % of the actuation range"
    return ", ".join(f"{k} {v:.3g}" for k, v in test.items() if k != "n" and isinstance(v, int | float))


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""


def _t(a: np.ndarray) -> Tensor:
    return torch.as_tensor(np.ascontiguousarray(a), dtype=torch.float32)


def longest_chain(chain: np.ndarray) -> int:
    """Samples in the longest run of one chain label (a window never spans two runs)."""
    chain = np.asarray(chain)
    if len(chain) == 0:
        return 0
    edges = np.flatnonzero(np.diff(chain) != 0) + 1
    return int(np.max(np.diff(np.concatenate([[0], edges, [len(chain)]]))))


def _window_index(chain: np.ndarray, mask: np.ndarray, back: int, ahead: int) -> np.ndarray:
    """Indices t whose window [t - back, t + ahead] stays inside one chain and inside ``mask``."""
    n = len(chain)
    t = np.arange(back, n - ahead)
    ok = np.ones(len(t), dtype=bool)
    for o in range(-back, ahead + 1):
        ok &= (chain[t + o] == chain[t]) & mask[t + o]
    return t[ok]


# ---------------------------------------------------------------------------- forward models


class ForwardModel(NetModel):
    """x_{t+1} from the last T + 1 positions and actuations (Eq. 6.1/6.3, 6.6/6.7)."""

    @property
    def window(self) -> int:
        """x_{t-T} .. x_{t+1}: T + 2 samples."""
        return self.horizon + 2

    def windows(self, ds: Any, mask: np.ndarray) -> tuple[Tensor, Tensor, Tensor]:
        T = self.horizon
        pos, act = ds.positions, ds.actuation
        t = _window_index(ds.chain, mask, T, 1)
        hist_x = np.stack([pos[t - j] for j in range(T + 1)], axis=1)  # (n, T+1, P), j=0 is x_t
        hist_u = np.stack([act[t - j] for j in range(T + 1)], axis=1)
        return self.features(_t(hist_x), _t(hist_u)), _t(pos[t + 1] - pos[t])

    def features(self, hist_x: Tensor, hist_u: Tensor) -> Tensor:
        """Network inputs from histories ``(n, T+1, P)`` and ``(n, T+1, k)``, newest first."""
        raise NotImplementedError

    def predict(self, batch: tuple[Tensor, Tensor]) -> Tensor:
        """x_{t+1} from (positions newest first ``(n, T+1, P)``, actuations ``(n, T+1, k)``)."""
        hist_x, hist_u = batch
        return hist_x[:, 0].to(torch.float32) + self.predict_raw(self.features(hist_x.float(), hist_u.float()))

    def evaluate_windows(self, x: Tensor, y: Tensor) -> dict[str, float]:
        pred = self.predict_raw(x)
        err = (pred - y).double() * 1000.0
        out = {}
        e_tip = err[:, :3].norm(dim=1)
        out["tip_mean_mm"], out["tip_std_mm"] = float(e_tip.mean()), float(e_tip.std(unbiased=False))
        if err.shape[1] == 6:
            e_mid = err[:, 3:].norm(dim=1)
            out["mid_mean_mm"], out["mid_std_mm"] = float(e_mid.mean()), float(e_mid.std(unbiased=False))
        out["n"] = len(x)
        return out


class FMANN(ForwardModel):
    """Eq. 6.1 / 6.3: [x_t, tau_t, x_{t-1} .. x_{t-T}] through one hidden layer of 64 tanh."""

    kind = "fm-ann"
    Settings = FMSettings

    def features(self, hist_x: Tensor, hist_u: Tensor) -> Tensor:
        return torch.cat([hist_x[:, 0], hist_u[:, 0], hist_x[:, 1:].flatten(1)], dim=1)


class FMLSTM(ForwardModel):
    """Eq. 6.6 / 6.7: the sequence [x_j, tau_j], j = t-T .. t, through an LSTM of 64."""

    kind = "fm-lstm"
    Settings = FMSettings
    recurrent = True

    def features(self, hist_x: Tensor, hist_u: Tensor) -> Tensor:
        return torch.cat([hist_x, hist_u], dim=2).flip(1)  # oldest first, as time runs


# ---------------------------------------------------------------------------- inverse models


class _ActuationError:
    def evaluate_windows(self, x: Tensor, y: Tensor) -> dict[str, float]:
        spec = self.spec  # type: ignore[attr-defined]
        span = torch.tensor(spec.actuation_high, dtype=torch.float64) - torch.tensor(
            spec.actuation_low, dtype=torch.float64
        )
        pred = self.predict_raw(x).double()  # type: ignore[attr-defined]
        pct = (pred - y.double()).abs() / span * 100.0
        return {"act_mean_pct": float(pct.mean()), "act_std_pct": float(pct.std(unbiased=False)), "n": len(x)}


class IKANN(_ActuationError, NetModel):
    """§5.3: tip position -> actuation, one hidden layer of 64 tanh, 80/10/10 split, the
    training split expanded with mid-points."""

    kind = "ik-ann"
    Settings = IKSettings
    fractions = (0.8, 0.1, 0.1)

    def _labels(self, ds: Any) -> np.ndarray:
        return block_split(ds.chain, self.fractions, self.settings.seed, block=20)

    def windows(self, ds: Any, mask: np.ndarray) -> tuple[Tensor, Tensor]:
        x, u = ds.tip[mask], ds.actuation[mask]
        if self.settings.expand and self._is_train(mask, ds):  # type: ignore[attr-defined]
            # mid-points of successive samples that are both in this split (§5.3)
            i = np.flatnonzero(mask[:-1] & mask[1:] & (ds.chain[:-1] == ds.chain[1:]))
            x = np.concatenate([x, (ds.tip[i] + ds.tip[i + 1]) / 2])
            u = np.concatenate([u, (ds.actuation[i] + ds.actuation[i + 1]) / 2])
        return _t(x), _t(u)

    def _is_train(self, mask: np.ndarray, ds: Any) -> bool:
        return bool(np.array_equal(mask, self._labels(ds) == 0))

    def predict(self, batch: Tensor) -> Tensor:
        """Actuations ``(n, k)`` for tip positions ``(n, 3)``."""
        return self.predict_raw(torch.as_tensor(batch, dtype=torch.float32))


class InverseDynamics(_ActuationError, NetModel):
    """§5.4: tau_t from [x_{t+1}, x_t, .., x_{t-T}]; trajectories (chains) are held out whole."""

    Settings = IDSettings

    @property
    def window(self) -> int:
        """x_{t-T} .. x_{t+1}: T + 2 samples."""
        return self.horizon + 2

    def check_dataset(self, dataset: Any) -> None:
        """The horizon against the chains, and ``test_chains`` against how many there are."""
        super().check_dataset(dataset)
        n_chains = int(np.max(dataset.chain)) + 1  # as the split counts them
        n_test = self.settings.test_chains  # type: ignore[attr-defined]
        if n_chains < n_test + 2:
            raise UserError(
                f"{self.kind}: test_chains {n_test} holds out more trajectories than the dataset's {n_chains} allow "
                f"(use test_chains <= {max(n_chains - 2, 0)}: one is left for training and one for validation)"
            )

    def _labels(self, ds: Any) -> np.ndarray:
        n_chains = int(ds.chain.max()) + 1
        per_chain = chain_split(n_chains, self.settings.test_chains, 0.1, self.settings.seed)  # type: ignore[attr-defined]
        return per_chain[ds.chain.astype(int)]

    def windows(self, ds: Any, mask: np.ndarray) -> tuple[Tensor, Tensor]:
        T = self.horizon
        t = _window_index(ds.chain, mask, T, 1)
        seq = np.stack([ds.tip[t + 1 - j] for j in range(T + 2)], axis=1)  # x_{t+1}, x_t, .., x_{t-T}
        return self.features(_t(seq)), _t(ds.actuation[t])

    def features(self, seq: Tensor) -> Tensor:
        raise NotImplementedError

    def predict(self, batch: Tensor) -> Tensor:
        """tau_t for position windows ``(n, T + 2, 3)``: x_{t+1}, x_t, .., x_{t-T}."""
        return self.predict_raw(self.features(torch.as_tensor(batch, dtype=torch.float32)))


class IDANN(InverseDynamics):
    kind = "id-ann"

    def features(self, seq: Tensor) -> Tensor:
        return seq.flatten(1)


class IDLSTM(InverseDynamics):
    kind = "id-lstm"
    recurrent = True

    def features(self, seq: Tensor) -> Tensor:
        return seq.flip(1)  # oldest first


def fit_into(model: NetModel, dataset: Any, target: Path, *, progress: bool = True) -> NetModel:
    """``model.fit(dataset)`` saved as ``target`` through ``target.part``: ``target`` (whose
    ``meta.json`` a resumed pipeline takes for "done") appears only once the model is whole,
    and a folder an interrupted fit or save left is replaced."""
    part = target.with_name(target.name + ".part")
    shutil.rmtree(part, ignore_errors=True)
    model.fit(dataset, progress=progress)
    model.save(part)
    shutil.rmtree(target, ignore_errors=True)
    os.replace(part, target)
    return model
