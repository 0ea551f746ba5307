"""A controller for ``benchmarks/ci_gate.py``: ``id`` with its actuation off by a gain.

``id-gain`` is ``id`` (same pipeline, same artifacts for the same seed and settings)
with one more setting, ``gain``: every planned actuation is scaled about the low bound
of each actuator, ``tau' = low + gain (tau - low)``, and clipped to the bounds. It
stands for the regression a CI gate must catch: a calibration constant off by a few
per cent. Registered with ``HARNESS_PLUGINS=ci_gate_plugin`` (the benchmark does that).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

import harness
from harness_plugins.controllers.openloop import IDController
from harness_plugins.controllers.settings import IDControllerSettings


@dataclass(frozen=True)
class GainSettings(IDControllerSettings):
    """``id-gain``: ``id`` and the gain on its actuation."""

    gain: float = harness.setting(1.0, "scale of the planned actuation about each actuator's low bound", gt=0, le=2)


class GainController(IDController):
    """``id`` with its planned actuation scaled about the low bound."""

    Settings = GainSettings

    def reset(self, spec: harness.RobotSpec, trajectory: np.ndarray, seed: int = 0, *, n_lead_in: int = 0) -> None:
        super().reset(spec, trajectory, seed, n_lead_in=n_lead_in)
        low = torch.as_tensor(np.asarray(spec.actuation_low, dtype=np.float64))
        high = torch.as_tensor(np.asarray(spec.actuation_high, dtype=np.float64))
        assert self._plan is not None
        self._plan = torch.minimum(torch.maximum(low + self.settings.gain * (self._plan - low), low), high)


@harness.hookimpl
def harness_controllers() -> list[Any]:
    """The benchmark's controller."""
    return [
        harness.ControllerRecord(
            name="id-gain",
            factory="ci_gate_plugin:GainController",
            description="id with its actuation scaled by a gain (benchmarks/ci_gate.py)",
            version="1",
            settings="ci_gate_plugin:GainSettings",
        )
    ]
