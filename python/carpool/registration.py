"""Gymnasium registration of carpool's environments (done by ``import carpool``).

* ``carpool/LaneKeeping-v0``: the default lane-keeping task, with domain
  randomization of the vehicle (mass, yaw inertia, cornering stiffnesses).
* ``carpool/LaneKeepingNominal-v0``: the same task with randomization off (the
  nominal sedan every episode).

``gymnasium.make(id)`` gives a :class:`carpool.LaneKeepingEnv`;
``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``
gives the native :class:`carpool.VectorEnv`. Keyword arguments of either reach the
config (``gymnasium.make(id, speed_mps=15.0)``).

The ids register ``max_episode_steps=None``: the engine truncates episodes itself
at the config's ``max_episode_steps`` (default 1000), so no ``TimeLimit`` wrapper
is added on top (that would count the same limit twice). Pass
``max_episode_steps=...`` to change the engine's limit.
"""

from __future__ import annotations

import gymnasium

__all__ = ["ENV_IDS", "register_envs"]

ENV_IDS: dict[str, dict[str, object]] = {
    "carpool/LaneKeeping-v0": {},
    "carpool/LaneKeepingNominal-v0": {
        "id": "carpool/LaneKeepingNominal-v0",
        "randomization": {"enabled": False},
    },
}


def register_envs() -> None:
    """Registers the ids of :data:`ENV_IDS` (idempotent)."""
    for env_id, kwargs in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="carpool.env:LaneKeepingEnv",
            vector_entry_point="carpool.vector_env:VectorEnv",
            max_episode_steps=None,
            kwargs=dict(kwargs),
        )
