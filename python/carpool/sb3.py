"""stable-baselines3 adapter: :class:`CarpoolVecEnv`, a ``VecEnv`` over the Rust engine.

SB3 needs SAME_STEP semantics: a done step returns the first observation of the
next episode, and each done env's info holds ``"terminal_observation"`` (the
last observation of the ended episode) and ``"TimeLimit.truncated"`` (True when
the episode was cut by the time limit or the road's end rather than terminated;
PPO bootstraps the value there, SAC keeps the true next observation).

Every step returns new arrays (SB3 keeps references to them and adds to rewards in
place) and a new list of per-env info dicts, each empty but for the envs that ended.
The dicts are recycled rather than built: a dict handed out two steps ago that nobody
holds any more (its reference count says so) is emptied and handed out again, and one
that somebody kept (a callback, a wrapper) is left alone and replaced by a new one. So
SB3's wrappers may write into the infos (``VecMonitor`` adds ``"episode"``) and
callbacks may keep them, and the list costs about 10 µs at N = 4096 instead of the
~200 µs of 4096 new dicts (``benches/bench_python.py``).

Privileged information (each env's drawn parameters: friction, stiffnesses, mass, yaw
inertia, actuator lag, noise level, ...; for an asymmetric critic, a teacher or a
system-identification head, never for the deployed policy): :meth:`~CarpoolVecEnv.get_param_array`
returns them as one float32 (N, P) array, columns as :attr:`~CarpoolVecEnv.param_names`,
for the episodes the returned observations belong to; with ``terminal_params=True`` each
done env's info also holds ``"terminal_params"``, the float32 (P,) row of the episode that
ended, next to its ``"terminal_observation"`` (docs/tasks.md, "Privileged information").

Usage::

    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
    from carpool.sb3 import CarpoolVecEnv

    venv = VecNormalize(VecMonitor(CarpoolVecEnv(64, seed=0)))
    PPO("MlpPolicy", venv).learn(100_000)
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from carpool._core import recycle_info_dicts
from carpool.errors import ConfigError, InputError, InputTypeError, StateError
from carpool.vector.env import VectorEnv

__all__ = ["CarpoolVecEnv"]


class CarpoolVecEnv(VecEnv):
    """An SB3 ``VecEnv`` of N lane-keeping vehicles stepped by the Rust engine.

    Args:
        num_envs: N, or an existing :class:`carpool.VectorEnv` in SAME_STEP mode
            with ``copy=True`` to wrap (then give no other arguments).
        config, num_threads, info_keys, env_index_offset, **overrides: as
            :class:`carpool.VectorEnv`.
        seed: Seed of the first reset (as ``seed()`` before it).
        sb3_seeds: How ``seed(s)`` seeds env i. False (default): with the stream of
            (s, i), which never aliases across seeds. True: with s + i, as SB3's
            ``DummyVecEnv`` seeds its envs, so env i runs the stream of (s + i, 0) and
            the run reproduces, bit for bit, a ``DummyVecEnv`` of
            ``gymnasium.make(id)`` envs seeded with s.
        terminal_params: Put ``"terminal_params"`` (float32 (P,), the parameters of the
            episode that ended, columns as :attr:`param_names`) into each done env's
            info beside ``"terminal_observation"``. Costs one read of every env's
            parameters in each step where an episode ended. Default False.

    ``seed(s)`` and ``set_options(...)`` apply at the next ``reset()``; ``seed(s)``
    seeds the engine with the int s (env i: the stream of (s, i)), so the same seed
    gives the same bits. ``get_attr``/``set_attr``/``env_method`` act on the one
    underlying :class:`carpool.VectorEnv` and return one entry per requested index.
    With ``info_keys``, each env's info also carries its ``reward_terms`` and
    ``status`` (step values; in a done env's info those of the done step) and its
    ``params`` (dicts of floats), at a cost per env and step.
    """

    def __init__(
        self,
        num_envs: int | VectorEnv,
        config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        seed: int | None = None,
        num_threads: int | None = None,
        info_keys: Sequence[str] | None = (),
        env_index_offset: int = 0,
        sb3_seeds: bool = False,
        terminal_params: bool = False,
        **overrides: Any,
    ) -> None:
        if not isinstance(sb3_seeds, bool):
            raise InputTypeError(f"sb3_seeds must be a bool, got {type(sb3_seeds).__name__} {sb3_seeds!r}")
        if not isinstance(terminal_params, bool):
            raise InputTypeError(
                f"terminal_params must be a bool, got {type(terminal_params).__name__} {terminal_params!r}"
            )
        self.sb3_seeds = sb3_seeds
        if isinstance(num_envs, VectorEnv):
            if config is not None or seed is not None or num_threads is not None or overrides or info_keys:
                raise ConfigError("give either an existing carpool.VectorEnv or construction arguments, not both")
            venv = num_envs
            if venv.autoreset_mode != AutoresetMode.SAME_STEP:
                raise ConfigError(
                    "CarpoolVecEnv needs a VectorEnv in AutoresetMode.SAME_STEP (SB3's done semantics), "
                    f"got {venv.autoreset_mode}"
                )
            if not venv.copy:
                raise ConfigError(
                    "CarpoolVecEnv needs a VectorEnv with copy=True (SB3 keeps references), got copy=False"
                )
        else:
            venv = VectorEnv(
                num_envs,
                config=config,
                num_threads=num_threads,
                autoreset_mode=AutoresetMode.SAME_STEP,
                copy=True,
                info_keys=info_keys,
                env_index_offset=env_index_offset,
                **overrides,
            )
        self.venv = venv
        self.render_mode = venv.render_mode  # VecEnv.__init__ reads it via get_attr
        self._actions: np.ndarray | None = None
        self._base_seed: int | None = None
        # Two pools used in turn: last step's list is usually still alive (PPO's `infos`,
        # VecMonitor's copy of it) while the one before it is not.
        self._info_pools: tuple[list[dict[str, Any]], list[dict[str, Any]]] = (
            [{} for _ in range(venv.num_envs)],
            [{} for _ in range(venv.num_envs)],
        )
        self._info_turn = 0
        # terminal_params: every env's parameters as of the last reset or step (float64, the
        # engine's layout): a done env's row is its ended episode's until it is refreshed.
        self._params_now: np.ndarray | None = (
            np.zeros((venv.num_envs, len(venv.param_names)), np.float64) if terminal_params else None
        )
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        if seed is not None:
            self.seed(seed)

    # ------------------------------------------------------------ seeding
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next reset: env i gets the stream of (seed, i), or of
        (seed + i, 0) with ``sb3_seeds=True``.

        Returns ``[seed + i]`` as SB3 does. None: a random seed.
        """
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._base_seed = int(seed)
        self._seeds = [self._base_seed + i for i in range(self.num_envs)]
        return self._seeds

    def _reset_seed_arg(self) -> int | list[int | None] | None:
        if (
            not self.sb3_seeds
            and self._base_seed is not None
            and self._seeds == [self._base_seed + i for i in range(self.num_envs)]
        ):
            return self._base_seed
        if any(s is not None for s in self._seeds):
            return list(self._seeds)
        return None

    def _reset_options_arg(self) -> dict[str, Any] | None:
        opts = self._options
        if not any(opts):
            return None
        first = opts[0]
        if any(o != first for o in opts[1:]):
            raise InputError(
                f"CarpoolVecEnv applies one set of reset options to all envs; got different ones per env: {opts!r}"
            )
        return dict(first)

    # --------------------------------------------------------------- core
    def reset(self) -> VecEnvObs:
        obs, infos = self.venv.reset(seed=self._reset_seed_arg(), options=self._reset_options_arg())
        self.reset_infos = _unbatch(infos, self.num_envs) if infos else [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._base_seed = None
        self._reset_options()
        if self._params_now is not None:
            self.venv.core.params(self._params_now)
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        actions, self._actions = self._actions, None
        if actions is None:
            raise StateError("step_wait() called without step_async() on a carpool.sb3.CarpoolVecEnv")
        obs, rew, term, trunc, vinfo = self.venv.step(actions)
        dones = term | trunc
        n = self.num_envs
        if self.venv.info_keys:
            infos = _unbatch({k: v for k, v in vinfo.items() if not k.startswith(("final_", "_final_"))}, n)
        else:
            pool = self._info_pools[self._info_turn]
            self._info_turn ^= 1
            infos = recycle_info_dicts(pool)
        if "final_obs" in vinfo:
            final_obs = vinfo["final_obs"]
            final_info = _unbatch(vinfo["final_info"], n) if self.venv.info_keys else None
            for i in np.flatnonzero(dones).tolist():
                info = infos[i]
                if final_info is not None:
                    info.update(final_info[i])
                info["terminal_observation"] = final_obs[i]
                info["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
            held = self._params_now
            if held is not None and dones.any():
                ended = np.flatnonzero(dones)
                rows = held[ended].astype(np.float32)
                for j, i in enumerate(ended.tolist()):
                    infos[i]["terminal_params"] = rows[j]
                self.venv.core.params(held)  # the new episodes' rows
        return obs, rew, dones, infos

    def close(self) -> None:
        self.venv.close()

    # ------------------------------------------------------------ attributes
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """``getattr(vector_env, attr_name)`` once per requested index."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Sets the attribute on the one underlying VectorEnv (shared by all envs)."""
        list(self._get_indices(indices))
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        """Calls the method once on the VectorEnv; its result repeated per index."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """The envs are native, never wrapped by a gymnasium wrapper: all False."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """Each env's picture (see :meth:`carpool.VectorEnv.render`; drawn when indexed)
        with ``render_mode="rgb_array"``, else a None per env."""
        frames = self.venv.render()
        if frames is None or isinstance(frames, np.ndarray):
            return [None for _ in range(self.num_envs)]
        return frames

    def get_params(self) -> dict[str, np.ndarray]:
        """Each env's physical parameters (see :meth:`carpool.VectorEnv.get_params`)."""
        return self.venv.get_params()

    @property
    def param_names(self) -> list[str]:
        """The P columns of :meth:`get_param_array` (``carpool.PARAM_NAMES``: the vehicle's
        ``mass_kg`` ... ``max_steer_rad``, then ``speed_mps``, ``friction``,
        ``obs_noise``, ``actuator_lag_s``, ``preset_index``, ``road_index``)."""
        return list(self.venv.param_names)

    def get_param_array(self, out: np.ndarray | None = None) -> np.ndarray:
        """Every env's current parameters as one float32 (N, P) array, columns as
        :attr:`param_names`, in SI units (the indices as whole numbers): those of the
        episodes that the last returned observations belong to (after a done, the new
        episode's; the ended one's is the info's ``"terminal_params"``).

        Args:
            out: A float32 (N, P) C-contiguous array to write into (None: a new one).
        """
        n, p = self.num_envs, len(self.venv.param_names)
        if out is not None and (
            not isinstance(out, np.ndarray)
            or out.dtype != np.float32
            or out.shape != (n, p)
            or not out.flags.c_contiguous
            or not out.flags.writeable
        ):
            got = f"{out.dtype} {out.shape}" if isinstance(out, np.ndarray) else type(out).__name__
            raise InputError(f"out must be a writeable C-contiguous float32 array of shape {(n, p)}, got {got}")
        buf = np.empty((n, p), np.float64)
        self.venv.core.params(buf)
        if out is None:
            return buf.astype(np.float32)
        out[...] = buf
        return out


def _unbatch(infos: Mapping[str, Any], n: int) -> list[dict[str, Any]]:
    """Gymnasium's masked batched info dict → a list of n per-env dicts."""
    out: list[dict[str, Any]] = [{} for _ in range(n)]
    for key, value in infos.items():
        if key.startswith("_"):
            continue
        mask = infos.get("_" + key)
        rows: Iterable[int] = np.flatnonzero(mask).tolist() if mask is not None else range(n)
        if isinstance(value, dict):
            sub = _unbatch(value, n)
            for i in rows:
                out[i][key] = sub[i]
        else:
            for i in rows:
                v = value[i]
                out[i][key] = v.item() if isinstance(v, np.generic) else v
    return out
