"""Settings of the learned models (``--set`` of ``harness fit`` and ``harness models sweep``).

Light on purpose (no torch): ``harness plugins`` lists these without importing the models.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from harness import MAX_SEED, SettingError, Settings, setting


class Scaling(StrEnum):
    """How inputs and outputs are scaled (thesis §3.1, feature scaling)."""

    STANDARD = "standard"
    MINMAX = "minmax"


@dataclass(frozen=True)
class NetSettings(Settings):
    """What every network shares: size, the Adam fit with early stopping, scaling, seed."""

    hidden: int = setting(64, "units of the hidden layer (ANN) or of the LSTM state", ge=1, le=4096)
    epochs: int = setting(300, "most passes over the training split", ge=1, le=100_000)
    batch_size: int = setting(64, "samples per Adam step", ge=1, le=1_000_000)
    lr: float = setting(1e-3, "Adam learning rate", gt=0, le=1)
    patience: int = setting(25, "epochs without a better validation loss before stopping", ge=1, le=100_000)
    scaler: Scaling = setting(Scaling.STANDARD, "input and output scaling, saved with the model")
    seed: int = setting(0, "seed of the split, the initial weights and the batches", ge=0, le=MAX_SEED)


@dataclass(frozen=True)
class IKSettings(NetSettings):
    """``ik-ann`` (thesis §5.3)."""

    expand: bool = setting(True, "mid-point expansion of the training split (§5.3)")


@dataclass(frozen=True)
class IDSettings(NetSettings):
    """``id-ann`` and ``id-lstm`` (thesis §5.4)."""

    horizon: int = setting(3, "T: past positions the model sees beyond x_t (Table 5.1)", ge=0, le=50)
    test_chains: int = setting(15, "trajectories held out whole for the test split (§5.4)", ge=1, le=100_000)


@dataclass(frozen=True)
class FMSettings(NetSettings):
    """``fm-ann`` and ``fm-lstm`` (thesis §6.2)."""

    horizon: int = setting(3, "T: past steps the model sees beyond t (Tables 6.2, 6.3)", ge=0, le=50)
    block: int = setting(
        50, "samples per contiguous block of the train/val/test split (at least horizon + 2)", ge=1, le=100_000
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        # a window (x_{t-T} .. x_{t+1}) lies inside one split: longer than a block, it would
        # need two neighbouring blocks of the same split, and the small splits rarely have them
        if self.block < self.horizon + 2:
            raise SettingError(
                f"setting block ({self.block}) must be at least horizon + 2 ({self.horizon + 2}): a window of "
                "T + 2 samples lies inside one block of the split"
            )
