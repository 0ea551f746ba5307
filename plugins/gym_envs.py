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
``harness_plugins.controllers.trpo_gym.TrackingGymEnv``; the v0 ids pin the task they
were registered with (``V0_TASK``; a keyword changes it). Each accepts ``render_mode``
(``None``, ``"rgb_array"``, ``"human"``) and declares ``metadata`` (``render_modes``,
``render_fps`` = the robot's control rate), as gymnasium's wrappers and vector envs expect.

A worker process (sb3's ``SubprocVecEnv``, gymnasium's ``AsyncVectorEnv``) has its own
registry: where nothing imports this module there (a notebook, a test), use the
``module:id`` form above, which imports it.
"""

from __future__ import annotations

import gymnasium

_ENTRY = "harness_plugins.controllers.trpo_gym:TrackingGymEnv"

# The task v0 was registered with: Alg. 3's observation (Table 6.4, the robot's model), its
# error divided by the tip's data std, no preview, no running error average and no jitter.
# trpo's task has since gained those as defaults (tuned for trpo's own discount); an id
# keeps its meaning, so v0 pins them off: trpo's task is these keywords, or a new version.
V0_TASK = {"preview": 0, "integral_steps": 0, "error_scale": None, "gain_jitter": 0.0, "offset_jitter": 0.0}


def register_envs() -> None:
    """Register the harness tracking environments with gymnasium (idempotent)."""
    specs = {
        "harness/ISupportTracking-v0": {"robot": "i-support", **V0_TASK},
        "harness/AMISupportTracking-v0": {"robot": "am-i-support", **V0_TASK},
        "harness/LSTMSimTracking-v0": dict(V0_TASK),
    }
    for env_id, kwargs in specs.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=_ENTRY, kwargs=kwargs)


register_envs()
