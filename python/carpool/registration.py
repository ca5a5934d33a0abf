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

Each id registers its task's ``max_episode_steps`` (1000 for LaneKeeping-v0, 600 for
LaneKeepingHard-v0), and ``max_episode_steps=M`` sets the one time limit in force:
``gymnasium.make(id, max_episode_steps=M)`` wraps Gymnasium's ``TimeLimit(M)`` around an
env whose engine does not cut episodes itself (:func:`carpool.env.gymnasium_entry_point`;
``M = -1``: no limit), and ``gymnasium.make_vec(id, ..., max_episode_steps=M)`` passes
``M`` to the engine of the :class:`carpool.VectorEnv`. On an open road, episodes longer
than the task's also need ``road.start_reserve_steps=M`` (road kept ahead of a start).
"""

from __future__ import annotations

import tomllib

import gymnasium

from carpool._core import BUILTIN_TASKS, resolve_task_config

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
            entry_point="carpool.env:gymnasium_entry_point",
            vector_entry_point="carpool.vector.env:VectorEnv",
            max_episode_steps=int(tomllib.loads(resolve_task_config(env_id))["max_episode_steps"]),
            kwargs=dict(kwargs),
        )
