"""The one array helper the core needs: whatever a plugin returns, as a float64 numpy array."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def to_numpy(x: object) -> npt.NDArray[np.float64]:
    """A torch tensor (any device) or array-like as a float64 numpy array."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)
