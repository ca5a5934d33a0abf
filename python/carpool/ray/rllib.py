"""RLlib (new API stack) with carpool's native vector env.

RLlib's ``SingleAgentEnvRunner`` builds its env with
``gymnasium.make_vec(config.env, num_envs=config.num_envs_per_env_runner,
vectorization_mode=config.gym_env_vectorize_mode, **config.env_config)``. With
``gym_env_vectorize_mode="vector_entry_point"`` that is one :class:`carpool.VectorEnv`
of ``num_envs_per_env_runner`` envs per runner (no Python env per vehicle), with
``env_config`` as its keyword arguments (``num_threads``, config keys...).

What RLlib needs, and what :func:`configure` sets up:

* **NEXT_STEP autoreset.** RLlib's sampling loop treats the step after a done as
  the reset transition (NEXT_STEP); a SAME_STEP env would silently splice episodes.
  carpool's default is NEXT_STEP; :func:`check_env` (installed as an
  ``on_environment_created`` callback) refuses any other mode with a clear error.
* **carpool imported in every runner.** Remote runners are fresh Ray worker
  processes: ``gymnasium.make_vec("carpool/LaneKeeping-v0")`` fails there with
  ``NamespaceNotFound`` unless something imports carpool first. Either name the
  env ``"carpool:carpool/LaneKeeping-v0"`` (Gymnasium imports the module before
  the lookup), or use :func:`configure`, whose callback lives in this module, so
  unpickling the config on a runner imports carpool (and registers its ids).
* **Distinct random streams per runner.** RLlib seeds runner k's first reset with
  ``config.seed + k`` (an int). carpool derives env i's stream from (seed, i), and
  streams of different (seed, index) pairs never coincide, so runner k's envs never
  alias runner k+1's (tested in ``tests/ray/test_rllib.py``). With ``seed=None`` every
  runner draws its own seed from the OS.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from gymnasium.vector import AutoresetMode

import carpool  # noqa: F401  (registers carpool's Gymnasium ids in this process)
from carpool.errors import ConfigError
from carpool.vector.args import parse_autoreset_mode
from carpool.vector.env import VectorEnv

__all__ = ["ENV_ID", "check_env", "configure"]

#: The id to give RLlib: with the ``carpool:`` module prefix, Gymnasium imports
#: carpool (and so registers the id) in every env runner process.
ENV_ID = "carpool:carpool/LaneKeeping-v0"


def check_env(*, env: Any = None, env_runner: Any = None, **kwargs: Any) -> None:
    """RLlib ``on_environment_created`` callback: the env must be a NEXT_STEP vector env.

    Raises ``carpool.ConfigError`` (a ValueError) for a carpool env in another autoreset mode (RLlib would
    corrupt its episodes) and for a non-vector carpool env.
    """
    inner = getattr(env, "unwrapped", env)
    if isinstance(inner, VectorEnv):
        mode = inner.autoreset_mode
    else:
        mode = getattr(inner, "metadata", {}).get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if mode != AutoresetMode.NEXT_STEP:
        where = f" (env runner {getattr(env_runner, 'worker_index', '?')})" if env_runner is not None else ""
        raise ConfigError(
            f"RLlib's env runners need autoreset_mode=NEXT_STEP, but the env{where} has {mode}; "
            "drop 'autoreset_mode' from env_config"
        )


def configure(
    config: Any,
    num_envs_per_env_runner: int,
    env: str = ENV_ID,
    env_config: Mapping[str, Any] | None = None,
    num_threads_per_env_runner: int | None = 1,
) -> Any:
    """Sets an RLlib ``AlgorithmConfig`` up for carpool's native vector env; returns it.

    ``config.environment(env, env_config=...)``,
    ``config.env_runners(gym_env_vectorize_mode="vector_entry_point",
    num_envs_per_env_runner=...)``, and :func:`check_env` as an
    ``on_environment_created`` callback (appended to any already there).

    Args:
        config: An ``AlgorithmConfig`` (``PPOConfig()``...).
        num_envs_per_env_runner: Envs of each runner's ``carpool.VectorEnv``.
        env: The Gymnasium id (default ``"carpool:carpool/LaneKeeping-v0"``; the
            plain ``"carpool/LaneKeeping-v0"`` works too with this function, see the
            module docs).
        env_config: Keyword arguments for ``carpool.VectorEnv`` (config keys,
            ``info_keys``...); ``autoreset_mode`` other than NEXT_STEP is refused.
        num_threads_per_env_runner: Threads of each runner's engine (default 1,
            matching RLlib's default of one CPU per runner); None: one per core, or
            what ``env_config["num_threads"]`` says.
    """
    cfg = dict(env_config or {})
    if "autoreset_mode" in cfg and parse_autoreset_mode(cfg["autoreset_mode"]) != AutoresetMode.NEXT_STEP:
        raise ConfigError(
            f"RLlib's env runners need autoreset_mode=NEXT_STEP, got {cfg['autoreset_mode']!r} in env_config"
        )
    if num_threads_per_env_runner is not None:
        cfg.setdefault("num_threads", int(num_threads_per_env_runner))
    config.environment(env, env_config=cfg)
    config.env_runners(
        gym_env_vectorize_mode="vector_entry_point",
        num_envs_per_env_runner=int(num_envs_per_env_runner),
    )
    existing = getattr(config, "callbacks_on_environment_created", None)
    if existing is None:
        callbacks: Any = check_env
    elif isinstance(existing, (list, tuple)):
        callbacks = [*existing, check_env] if check_env not in existing else list(existing)
    else:
        callbacks = [existing, check_env] if existing is not check_env else existing
    config.callbacks(on_environment_created=callbacks)
    return config
