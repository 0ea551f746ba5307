"""frozen-linear-ik: a linear inverse map, tip position -> actuation, by ridge least squares.

Frozen at harness plugin contract 1.0: never edit this file to follow a change of the
harness (README.md). In 1.0 a model was ``fit(dataset, config, progress)``, ``predict``,
``save`` and ``load``; nothing asked for ``meta``.
"""

from pathlib import Path

import numpy as np
import torch

from harness import Model
from harness.artifacts import load_tensors, read_meta, save_tensors, write_meta


class LinearIK(Model):
    kind = "ik"

    def __init__(self, ridge=1e-9):
        self.ridge = float(ridge)
        self._w = None

    def fit(self, dataset, config, progress=None):
        ridge = float((config or {}).get("ridge", self.ridge))
        x = np.hstack([np.asarray(dataset.tip, dtype=np.float64), np.ones((len(dataset), 1))])
        y = np.asarray(dataset.actuation, dtype=np.float64)
        w = np.linalg.solve(x.T @ x + ridge * np.eye(x.shape[1]), x.T @ y)
        self._w = torch.as_tensor(w)
        return self

    def predict(self, batch):
        tip = torch.as_tensor(batch, dtype=torch.float64).reshape(-1, 3)
        return torch.cat([tip, torch.ones(len(tip), 1, dtype=torch.float64)], dim=1) @ self._w

    def save(self, directory):
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        save_tensors(d / "weights.pt", {"w": self._w})
        write_meta(d, {"kind": "frozen-linear-ik", "ridge": self.ridge})

    @classmethod
    def load(cls, directory):
        model = cls(ridge=read_meta(directory)["ridge"])
        model._w = load_tensors(Path(directory) / "weights.pt")["w"]
        return model
