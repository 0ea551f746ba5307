"""Gymnasium registrations of the tracking task (thesis §6.3), for any RL library.

Importing this module registers the environments; ``gymnasium.make`` can also import it
itself with the ``module:id`` form::

    import gymnasium as gym
    env = gym.make("harness_plugins.gym_envs:harness/ISupportTracking-v0")   # on the twin
    env = gym.make("harness_plugins.gym_envs:harness/LSTMSimTracking-v0",
                   model="DIR/fm-lstm", simple="DIR/fm-ann", data="DIR/dynamic.mcap")

Ids: ``harness/ISupportTracking-v0`` and ``harness/AMISupportTracking-v0`` run on the
physical twins (episodes from rest along random splines through reachable points);
``harness/LSTMSimTracking-v0`` runs in an LSTM simulator (Alg. 3 starts; needs the
fitted ``model`` and the babbling ``data`` it came from). Keyword arguments: see
``harness_plugins.controllers.trpo_gym.TrackingGymEnv``; each accepts ``render_mode``
(``None``, ``"rgb_array"``, ``"human"``) and declares ``metadata`` (``render_modes``,
``render_fps`` = the robot's control rate), as gymnasium's wrappers and vector envs expect.

A worker process (sb3's ``SubprocVecEnv``, gymnasium's ``AsyncVectorEnv``) has its own
registry: where nothing imports this module there (a notebook, a test), use the
``module:id`` form above, which imports it.
"""

from __future__ import annotations

import gymnasium

_ENTRY = "harness_plugins.controllers.trpo_gym:TrackingGymEnv"


def register_envs() -> None:
    """Register the harness tracking environments with gymnasium (idempotent)."""
    specs = {
        "harness/ISupportTracking-v0": {"robot": "i-support"},
        "harness/AMISupportTracking-v0": {"robot": "am-i-support"},
        "harness/LSTMSimTracking-v0": {},
    }
    for env_id, kwargs in specs.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=_ENTRY, kwargs=kwargs)


register_envs()
