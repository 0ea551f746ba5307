"""The example plugin's metric (registered in ``harness_example/__init__.py``)."""

import numpy as np


def p95(target, actual):
    """The 95th percentile of the Euclidean tip error over a case's scored steps, in mm.

    ``target`` and ``actual``: ``(N, 3)`` float64 arrays in metres (the harness passes copies)."""
    errors_mm = np.linalg.norm(np.asarray(actual) - np.asarray(target), axis=1) * 1000.0
    return {"e_p95_mm": float(np.percentile(errors_mm, 95))}
