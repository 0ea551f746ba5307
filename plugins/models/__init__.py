"""First-party learned models (thesis §5.3, §5.4, §6.2). No torch import here."""

from __future__ import annotations

from harness import ModelRecord, hookimpl

_M = "harness_plugins.models.nets"
_S = "harness_plugins.models.settings"


@hookimpl
def harness_models() -> list[ModelRecord]:
    """IK, ID and FM networks, tagged ``inverse`` (actuation from poses) or ``forward``
    (poses from actuations), which ``harness models sweep`` reads."""
    return [
        ModelRecord(
            "ik-ann",
            f"{_M}:IKANN",
            "inverse kinematics: tip -> actuation, 64 tanh (§5.3)",
            "1",
            ("inverse",),
            settings=f"{_S}:IKSettings",
        ),
        ModelRecord(
            "id-ann",
            f"{_M}:IDANN",
            "inverse dynamics ANN: [x_t+1 .. x_t-T] -> tau_t (§5.4)",
            "1",
            ("inverse",),
            settings=f"{_S}:IDSettings",
        ),
        ModelRecord(
            "id-lstm",
            f"{_M}:IDLSTM",
            "inverse dynamics LSTM (§5.4, Table 5.1)",
            "1",
            ("inverse",),
            settings=f"{_S}:IDSettings",
        ),
        ModelRecord(
            "fm-ann",
            f"{_M}:FMANN",
            "forward model ANN, Eq. 6.1/6.3 (§6.2.1)",
            "1",
            ("forward",),
            settings=f"{_S}:FMSettings",
        ),
        ModelRecord(
            "fm-lstm",
            f"{_M}:FMLSTM",
            "forward model LSTM, Eq. 6.6/6.7 (§6.2.2)",
            "1",
            ("forward",),
            settings=f"{_S}:FMSettings",
        ),
    ]
