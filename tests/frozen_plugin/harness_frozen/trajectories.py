"""frozen-line-v1: back and forth along x, ``depth`` below rest, at the control rate.

Frozen at harness plugin contract 1.0: never edit this file to follow a change of the
harness (README.md).
"""

import numpy as np


def line(spec, *, seed=0, length=None, laps=1, points_per_lap=40):
    half = spec.trajectory_size if length is None else float(length) / 2.0
    centre = np.asarray(spec.rest_position, dtype=np.float64) - np.array([0.0, 0.0, spec.trajectory_depth])
    s = np.linspace(0.0, 2.0 * np.pi * laps, int(points_per_lap) * int(laps), endpoint=False)
    return centre + np.stack([half * np.sin(s), np.zeros_like(s), np.zeros_like(s)], axis=1)
