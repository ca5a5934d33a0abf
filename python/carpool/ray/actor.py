"""The Ray actor of a :class:`carpool.ray.RolloutFleet`: one ``carpool.VectorEnv`` whose
thread pool is sized to the CPUs Ray assigns the actor, stepped with an action batch or
for k steps of a policy. A restarted incarnation refuses to step until the fleet has
reset it (its methods return None), so the fleet can tell a restart from a result."""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import ray

from carpool.vector.env import VectorEnv

__all__ = ["EnvActor"]


class EnvActor:
    """One ``carpool.VectorEnv`` in a Ray actor (see :class:`RolloutFleet`)."""

    def __init__(
        self,
        actor_index: int,
        num_envs: int,
        env_index_offset: int,
        config: Any,
        seed: int,
        num_threads: int | None,
        autoreset_mode: str,
        info_keys: tuple[str, ...],
        overrides: Mapping[str, Any],
    ) -> None:
        ctx = ray.get_runtime_context()
        if num_threads is None:
            cpus = float(ctx.get_assigned_resources().get("CPU", 1.0))
            num_threads = max(1, int(cpus))
        self._index = actor_index
        self._env = VectorEnv(
            num_envs,
            config=config,
            seed=seed,
            num_threads=num_threads,
            autoreset_mode=autoreset_mode,
            copy=False,  # results are serialized before the next call writes the buffers
            info_keys=info_keys,
            env_index_offset=env_index_offset,
            **dict(overrides),
        )
        self._obs: np.ndarray | None = None  # last observation (a copy)
        self._ready = False
        self._incarnation = uuid.uuid4().hex
        self._reconstructed = bool(ctx.was_current_actor_reconstructed)

    def describe(self) -> dict[str, Any]:
        ctx = ray.get_runtime_context()
        env = self._env
        return {
            "actor_index": self._index,
            "pid": os.getpid(),
            "node_id": ctx.get_node_id(),
            "node_ip": ray.util.get_node_ip_address(),
            "num_threads": env.num_threads,
            "num_envs": env.num_envs,
            "incarnation": self._incarnation,
            "reconstructed": self._reconstructed,
            "ready": self._ready,
            "single_observation_space": env.single_observation_space,
            "single_action_space": env.single_action_space,
            "obs_names": tuple(env.obs_names),
            "action_names": tuple(env.action_names),
            "dt_s": env.dt_s,
        }

    def reset(self, seed: Any = None, mask: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        options = None if mask is None else {"reset_mask": mask}
        obs, infos = self._env.reset(seed=seed, options=options)
        self._obs = obs.copy()
        self._ready = True
        return self._obs, infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]] | None:
        if not self._ready:
            return None  # a restarted incarnation: the fleet resets it first
        obs, rew, term, trunc, infos = self._env.step(actions)
        self._obs = obs.copy()
        return self._obs, rew, term, trunc, infos

    def sample(self, policy: Callable[[np.ndarray], np.ndarray], num_steps: int) -> dict[str, np.ndarray] | None:
        if not self._ready:
            return None
        env = self._env
        n, k = env.num_envs, int(num_steps)
        obs_dim = len(env.obs_names)
        act_dim = len(env.action_names)
        out_obs = np.empty((k, n, obs_dim), np.float32)
        out_act = np.empty((k, n, act_dim), np.float32)
        out_rew = np.empty((k, n), np.float32)
        out_term = np.empty((k, n), np.bool_)
        out_trunc = np.empty((k, n), np.bool_)
        assert self._obs is not None
        obs = self._obs
        for t in range(k):
            out_obs[t] = obs
            a = np.ascontiguousarray(policy(obs), dtype=np.float32).reshape(n, act_dim)
            out_act[t] = a
            obs, rew, term, trunc, _ = env.step(out_act[t])
            out_rew[t] = rew
            out_term[t] = term
            out_trunc[t] = trunc
        self._obs = obs.copy()
        return {
            "obs": out_obs,
            "actions": out_act,
            "rewards": out_rew,
            "terminations": out_term,
            "truncations": out_trunc,
            "last_obs": self._obs,
        }

    def crash(self, exit_code: int = 1) -> None:
        """Ends this actor's process at once (for fault-handling tests)."""
        os._exit(exit_code)

    def close(self) -> None:
        self._env.close()
