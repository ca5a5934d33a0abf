"""Gymnasium registration of carpool's environments (done by ``import carpool``).

Every built-in task (a TOML under ``configs/tasks/``, compiled into the extension)
is registered under its id:

* ``carpool/LaneKeeping-v0``: the default lane-keeping task, with domain
  randomization of the vehicle (mass, yaw inertia, cornering stiffnesses); linear
  tires.
* ``carpool/LaneKeepingNominal-v0``: the same task with randomization off (the
  nominal sedan every episode).
* ``carpool/LaneKeepingHard-v0``: lane keeping at the handling limit: saturating
  tires, μ from wet to dry, 10-35 m/s, tight roads matched to speed and grip, a
  steering actuator with lag and rate limit, observation noise, several vehicles
  (``docs/tasks.md``).

Each takes ``split="train" | "nominal" | "extreme"`` (the task's evaluation splits)::

    gymnasium.make_vec("carpool/LaneKeepingHard-v0", num_envs=64,
                       vectorization_mode="vector_entry_point", split="extreme")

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

from carpool._core import BUILTIN_TASKS

__all__ = ["ENV_IDS", "TASK_FILES", "register_envs"]

#: Task id -> its file in the repository (compiled into the extension).
TASK_FILES: dict[str, str] = dict(BUILTIN_TASKS)

#: Task id -> the keyword arguments its registration passes to the env.
ENV_IDS: dict[str, dict[str, object]] = {task_id: {"config": task_id} for task_id in TASK_FILES}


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
