"""The PufferLib env: :class:`CarpoolPufferEnv` (one agent per carpool env, the engine
writing into PufferLib's buffers), and :func:`make_vecenv` / :func:`env_creators`, which
vectorize it over PufferLib's workers with the global env indices of one
``carpool.VectorEnv``. The package docs (:mod:`carpool.puffer`) say the conventions."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium.vector import AutoresetMode

from carpool.engine import CoreSpec
from carpool.errors import ClosedError, ConfigError, InputError, InputTypeError, StateError
from carpool.puffer.compat import (
    Multiprocessing,
    PufferLibMissingError,
    exit_with_owner,
    import_pufferl,
    pufferlib_import,
)
from carpool.puffer.train import mlp_policy, train_config
from carpool.vector.args import (
    check_actions,
    engine_mode,
    entropy_seed,
    is_int,
    make_spaces,
    new_engine,
    parse_autoreset_mode,
    seed_value,
)

__all__ = [
    "BUFFER_KEYS",
    "CarpoolPufferEnv",
    "Multiprocessing",
    "PufferLibMissingError",
    "env_creators",
    "import_pufferl",
    "make_vecenv",
    "mlp_policy",
    "train_config",
]


# carpool.puffer.compat has imported PufferLib (and gym) already; this import, too, raises
# PufferLibMissingError without it.
with pufferlib_import("pufferlib"):
    import pufferlib
    import pufferlib.vector

#: The buffers a ``buf`` mapping must hold (PufferLib's ``set_buffers`` keys).
BUFFER_KEYS = ("observations", "rewards", "terminals", "truncations", "masks", "actions")

F32 = npt.NDArray[np.float32]
Bools = npt.NDArray[np.bool_]


class CarpoolPufferEnv(CoreSpec, pufferlib.PufferEnv):  # type: ignore[misc]  # pufferlib is untyped
    """``num_envs`` lane-keeping envs stepped by carpool's engine, as one native
    PufferLib env with one agent per carpool env.

    Args:
        num_envs: Number of carpool envs (PufferLib agents) n of this env, >= 1.
        config: The task, as for :class:`carpool.VectorEnv`: None (the default task), a
            registered task id such as ``"carpool/LaneKeeping-v0"``, a task TOML path,
            or a dict of config keys.
        buf: PufferLib's buffers to write into (a mapping with :data:`BUFFER_KEYS`:
            ``observations`` float32 (n, obs_dim), ``rewards`` float32 (n,),
            ``terminals``/``truncations``/``masks`` bool (n,), ``actions`` float32
            (n, action_dim); each C-contiguous, the outputs writeable), as
            ``pufferlib.vector`` passes them; None: the env allocates its own.
        seed: Seed of the first :meth:`reset` given no seed (PufferLib passes one at
            construction); ``seed - seed_offset`` is the carpool seed. None: that reset
            draws one from the OS.
        split: One of the task's evaluation splits (``"train"``, ``"nominal"``,
            ``"extreme"``), as for :class:`carpool.VectorEnv`; None: the task as written.
        num_threads: Engine threads (the calling one included); None: one per core.
            Give 1 (or cores / workers) under ``pufferlib.vector.Multiprocessing``.
        env_index_offset: Global index of env 0: env i draws from the stream of
            (seed, env_index_offset + i), so envs of different workers never share a
            stream and the workers together equal one ``carpool.VectorEnv``.
        seed_offset: What ``pufferlib.vector`` adds to the reset seed of this env: its
            ``Serial`` resets env j with ``seed + j``, its ``Multiprocessing`` worker w
            (one env per worker) with ``seed + w``. The engine is reset with
            ``seed - seed_offset``, the seed given to the vector env.
            :func:`env_creators` sets it.
        autoreset_mode: ``"same_step"`` (default) or ``"next_step"`` (see the module
            docs); an ``AutoresetMode`` works too.
        spin_us: The engine's spin budgets, as for :class:`carpool.VectorEnv`.
        owner_pid: The process that builds the vector env (:func:`env_creators` sets
            it): an env built in a child process of it (a ``Multiprocessing``
            worker) ends that process once the owner is gone, which PufferLib's
            workers would otherwise outlive, spinning, if the owner dies without
            closing them. None: no such watch.
        privileged: Keep :attr:`params` (float32 (n, P), every env's current drawn
            parameters, columns as :attr:`param_names`) up to date after every reset and
            step, and in same_step mode :attr:`final_params` (the rows of the envs that
            ended in the last step: the ended episodes' parameters). Costs one read of
            every env's parameters per reset and per step that ended an episode.
            Default False (:meth:`get_param_array` reads them on demand either way).
        **overrides: Config keys set on top of ``config``, as for
            :class:`carpool.VectorEnv` (``**{"observation.normalize": True}``).

    Raises:
        carpool.ConfigError: a bad config, override, mode or offset.
        carpool.InputError / carpool.InputTypeError: a bad ``buf``, ``seed`` or
            ``seed_offset``.
    """

    def __init__(
        self,
        num_envs: int = 1,
        config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        *,
        buf: Mapping[str, np.ndarray] | None = None,
        seed: int | None = None,
        split: str | None = None,
        num_threads: int | None = None,
        env_index_offset: int = 0,
        seed_offset: int = 0,
        autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
        spin_us: float | tuple[float, float] | None = None,
        owner_pid: int | None = None,
        privileged: bool = False,
        **overrides: Any,
    ) -> None:
        if not isinstance(privileged, bool):
            raise InputTypeError(f"privileged must be a bool, got {type(privileged).__name__} {privileged!r}")
        mode = parse_autoreset_mode(autoreset_mode)
        if mode == AutoresetMode.DISABLED:
            raise ConfigError(
                "CarpoolPufferEnv resets ended envs itself: autoreset_mode must be 'same_step' or 'next_step', "
                "got 'disabled'"
            )
        if not is_int(seed_offset):
            raise InputTypeError(f"seed_offset must be an int, got {type(seed_offset).__name__} {seed_offset!r}")
        if not 0 <= int(seed_offset) < 2**64:
            raise InputError(f"seed_offset must be in [0, 2**64), got {seed_offset}")
        self._seed_offset = int(seed_offset)
        self._first_seed = None if seed is None else self._carpool_seed(seed)
        if buf is not None:
            _check_buf_keys(buf)
        core = new_engine(num_envs, config, overrides, num_threads, engine_mode(mode), env_index_offset, split, spin_us)
        try:
            self.single_observation_space, self.single_action_space = make_spaces(core)
            self.num_agents = int(core.num_envs)
            self.render_mode = None
            super().__init__(buf)
            n, d, a = self.num_agents, len(core.obs_names), len(core.action_names)
            _check_buffer("observations", self.observations, np.float32, (n, d), out=True)
            _check_buffer("rewards", self.rewards, np.float32, (n,), out=True)
            _check_buffer("terminals", self.terminals, np.bool_, (n,), out=True)
            _check_buffer("truncations", self.truncations, np.bool_, (n,), out=True)
            _check_buffer("masks", self.masks, np.bool_, (n,), out=False)
            _check_buffer("actions", self.actions, np.float32, (n, a), out=False)
        except BaseException:
            core.close()
            raise
        self._core = core
        self._term_names = tuple(core.reward_terms)
        self._mode = mode
        self._act_shape = (n, a)
        self._final_obs: F32 | None = np.zeros((n, d), np.float32) if mode == AutoresetMode.SAME_STEP else None
        self._ret = np.zeros(n, np.float64)
        self._len = np.zeros(n, np.int64)
        self._done = np.zeros(n, np.bool_)
        self._was_reset = False
        p = len(core.param_names)
        self._params64 = np.zeros((n, p), np.float64)  # the engine's layout, converted into `params`
        #: float32 (n, P): every env's current parameters (``privileged=True``; else None).
        self.params: F32 | None = np.zeros((n, p), np.float32) if privileged else None
        #: float32 (n, P), same_step and ``privileged=True``: row i holds the parameters of the
        #: episode env i ended in the last step (valid where ``terminals | truncations``).
        self.final_params: F32 | None = (
            np.zeros((n, p), np.float32) if privileged and mode == AutoresetMode.SAME_STEP else None
        )
        if owner_pid is not None:
            exit_with_owner(owner_pid)

    # ------------------------------------------------------------------ spec
    @property
    def action_names(self) -> list[str]:
        """Names of the action components."""
        return list(self._core.action_names)

    @property
    def env_index_offset(self) -> int:
        """Global index of env 0 (the seed streams of a vectorized run)."""
        return int(self._core.env_index_offset)

    @property
    def seed_offset(self) -> int:
        """What is subtracted from a reset seed before it seeds the engine."""
        return self._seed_offset

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """``AutoresetMode.SAME_STEP`` or ``NEXT_STEP``."""
        return self._mode

    @property
    def num_threads(self) -> int:
        """Threads of the engine."""
        return int(self._core.num_threads)

    @property
    def param_names(self) -> list[str]:
        """The P columns of :attr:`params`, :attr:`final_params` and
        :meth:`get_param_array` (``carpool.PARAM_NAMES``)."""
        return list(self._core.param_names)

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return bool(self._core.closed)

    # ------------------------------------------------------------------- API
    def reset(self, seed: int | None = None) -> tuple[F32, list[dict[str, Any]]]:
        """Resets every env.

        Args:
            seed: None (continue each env's stream; the first reset uses the
                constructor's ``seed``, or one from the OS), or an int >=
                :attr:`seed_offset`: env i then gets the stream of
                (seed - seed_offset, env_index_offset + i).

        Returns:
            ``(observations, [])``: the observations buffer (float32 (n, obs_dim)),
            written in place, and no infos. Rewards, terminals and truncations are
            zeroed.
        """
        self._check_open("reset")
        if seed is not None:
            base: int | None = self._carpool_seed(seed)
        elif not self._was_reset:
            base = self._first_seed if self._first_seed is not None else entropy_seed()
        else:
            base = None
        if base is None:
            self._core.reset(self.observations)
        else:
            self._core.reset(self.observations, seed=base)
        self.rewards.fill(0.0)
        self.terminals.fill(False)
        self.truncations.fill(False)
        self._ret.fill(0.0)
        self._len.fill(0)
        self._done.fill(False)
        self._was_reset = True
        if self.params is not None:
            self._read_params(self.params)
        return self.observations, []

    def step(self, actions: npt.ArrayLike) -> tuple[F32, F32, Bools, Bools, list[dict[str, Any]]]:
        """Steps every env once.

        Args:
            actions: float32 (n, action_dim), finite (float64 is converted; other
                dtypes, shapes or non-contiguous arrays raise ``carpool.InputError`` /
                ``carpool.InputTypeError`` and change nothing). The env's own
                ``actions`` buffer is read in place.

        Returns:
            ``(observations, rewards, terminals, truncations, infos)``: the env's
            buffers (written in place by the engine) and the list of per-episode dicts
            of the envs that ended (see the module docs).
        """
        self._check_open("step")
        if not self._was_reset:
            raise StateError("call reset() before step() on a carpool.puffer.CarpoolPufferEnv")
        a = check_actions(actions, self._act_shape)
        obs, rew, term, trunc = self.observations, self.rewards, self.terminals, self.truncations
        if self._final_obs is not None:
            self._core.step(a, obs, rew, term, trunc, None, None, self._final_obs)
        else:
            self._core.step(a, obs, rew, term, trunc)
        # next_step mode: the envs that ended in the last step were reset in this one.
        resetting = self._mode == AutoresetMode.NEXT_STEP and bool(self._done.any())
        infos = self._episode_infos()
        if self.params is not None and (infos or resetting):
            if self.final_params is not None:
                ended = self._done
                self.final_params[ended] = self.params[ended]
            self._read_params(self.params)
        return obs, rew, term, trunc, infos

    def get_param_array(self, out: F32 | None = None) -> F32:
        """Every env's current drawn parameters as one float32 (n, P) array (columns as
        :attr:`param_names`, SI units, the two indices as whole numbers): those of the
        episodes the observations buffer belongs to. Read on demand (no per-step cost).

        Args:
            out: A float32 (n, P) C-contiguous writeable array to fill (None: a new one).
        """
        self._check_open("get_param_array")
        shape = self._params64.shape
        if out is None:
            out = np.empty(shape, np.float32)
        else:
            _check_buffer("out", out, np.float32, shape, out=True)
        self._read_params(out)
        return out

    def close(self) -> None:
        """Releases the engine and its threads; idempotent. Later calls raise
        ``carpool.ClosedError``."""
        core = getattr(self, "_core", None)
        if core is not None:
            core.close()

    def __repr__(self) -> str:
        return (
            f"carpool.puffer.CarpoolPufferEnv(num_envs={self.num_agents}, env_index_offset={self.env_index_offset}, "
            f"autoreset_mode={self._mode.name}, id={self._core.id!r})"
        )

    # ------------------------------------------------------------- internals
    def _read_params(self, out: F32) -> None:
        self._core.params(self._params64)
        out[...] = self._params64

    def _check_open(self, what: str) -> None:
        if self._core.closed:
            raise ClosedError(f"{what}() called on a closed carpool.puffer.CarpoolPufferEnv")

    def _carpool_seed(self, seed: Any) -> int:
        value = seed_value(seed)
        if value < self._seed_offset:
            raise InputError(f"seed {value} is below this env's seed_offset {self._seed_offset}")
        return value - self._seed_offset

    def _episode_infos(self) -> list[dict[str, Any]]:
        """Adds the step to each env's episode and returns the dicts of those that ended."""
        ret, length, done = self._ret, self._len, self._done
        np.add(ret, self.rewards, out=ret)
        length += 1
        if self._mode == AutoresetMode.NEXT_STEP and done.any():
            # `done` still holds the last step's ends: the engine reset those envs in
            # this step (reward 0), which belongs to no episode.
            ret[done] = 0.0
            length[done] = 0
        np.logical_or(self.terminals, self.truncations, out=done)
        if not done.any():
            return []
        idx = np.flatnonzero(done)
        infos = [
            {"episode_return": r, "episode_length": n}
            for r, n in zip(ret[idx].tolist(), length[idx].tolist(), strict=True)
        ]
        if self._mode == AutoresetMode.SAME_STEP:
            ret[idx] = 0.0
            length[idx] = 0
        return infos


def _check_buf_keys(buf: Any) -> None:
    if not isinstance(buf, Mapping):
        raise InputTypeError(f"buf must be None or a mapping of PufferLib's buffers, got {type(buf).__name__}")
    missing = [k for k in BUFFER_KEYS if k not in buf]
    if missing:
        raise InputError(f"buf lacks the buffers {missing} (it needs {list(BUFFER_KEYS)})")


def _check_buffer(name: str, arr: Any, dtype: type[np.generic], shape: tuple[int, ...], *, out: bool) -> None:
    if not isinstance(arr, np.ndarray):
        raise InputTypeError(f"buf[{name!r}] must be a numpy array, got {type(arr).__name__}")
    if arr.dtype != dtype:
        raise InputTypeError(f"buf[{name!r}] must have dtype {np.dtype(dtype)}, got {arr.dtype}")
    if arr.shape != shape:
        raise InputError(f"buf[{name!r}] must have shape {shape}, got {arr.shape}")
    if not arr.flags.c_contiguous:
        raise InputError(f"buf[{name!r}] must be C-contiguous")
    if out and not arr.flags.writeable:
        raise InputError(f"buf[{name!r}] must be writeable")


def _check_layout(num_envs: Any, num_workers: Any) -> int:
    """``num_envs // num_workers``, checked."""
    for name, v in (("num_envs", num_envs), ("num_workers", num_workers)):
        if not is_int(v):
            raise InputTypeError(f"{name} must be an int, got {type(v).__name__} {v!r}")
        if int(v) < 1:
            raise ConfigError(f"{name} must be >= 1, got {v}")
    if num_envs % num_workers:
        raise ConfigError(f"num_envs ({num_envs}) must be a multiple of num_workers ({num_workers})")
    return int(num_envs) // int(num_workers)


def env_creators(
    num_envs: int,
    num_workers: int = 1,
    config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
    *,
    env_index_offset: int = 0,
    **env_kwargs: Any,
) -> tuple[list[Callable[..., CarpoolPufferEnv]], list[tuple[()]], list[dict[str, Any]]]:
    """The creators, args and kwargs of ``pufferlib.vector.make`` for ``num_envs``
    carpool envs in ``num_workers`` :class:`CarpoolPufferEnv`\\ s, one per worker:
    PufferLib env w holds the carpool envs of global index
    ``[env_index_offset + w*n, env_index_offset + (w+1)*n)``, ``n = num_envs // num_workers``.

    Use them with ``pufferlib.vector.Serial`` or :class:`Multiprocessing` (or
    PufferLib's own, which hangs in a ``reset`` after a ``step`` that brought infos) with
    ``num_envs=num_workers`` PufferLib envs (and, for ``Multiprocessing``,
    ``num_workers=num_workers``: one env per worker, so that each worker's reset seed is
    ``seed + w``, which ``seed_offset`` undoes)::

        creators, args, kwargs = carpool.puffer.env_creators(64, 2, "carpool/LaneKeeping-v0", num_threads=1)
        vecenv = pufferlib.vector.make(creators, env_args=args, env_kwargs=kwargs,
                                       backend=carpool.puffer.Multiprocessing, num_envs=2, num_workers=2)

    Args:
        num_envs: Total carpool envs, a multiple of ``num_workers``.
        num_workers: PufferLib envs (workers), >= 1.
        config: The task (as for :class:`CarpoolPufferEnv`).
        env_index_offset: Global index of the first env (to place the whole run in a
            larger fleet).
        **env_kwargs: Further :class:`CarpoolPufferEnv` arguments (split, num_threads,
            autoreset_mode, spin_us, config overrides); not ``buf``, ``seed``,
            ``num_envs``, ``env_index_offset``, ``seed_offset`` or ``owner_pid`` (set
            here, ``owner_pid`` to this process, or by PufferLib).

    Returns:
        ``(creators, env_args, env_kwargs)``, lists of ``num_workers`` entries.
    """
    n = _check_layout(num_envs, num_workers)
    taken = sorted({"buf", "seed", "num_envs", "seed_offset", "owner_pid"} & set(env_kwargs))
    if taken:
        raise ConfigError(f"env_creators sets {taken} itself (or PufferLib does); do not pass them")
    if not is_int(env_index_offset):
        raise InputTypeError(f"env_index_offset must be an int, got {type(env_index_offset).__name__}")
    if not 0 <= int(env_index_offset) <= 2**64 - num_envs:
        raise ConfigError(f"env_index_offset must be in [0, 2**64 - num_envs], got {env_index_offset}")
    base = int(env_index_offset)
    creators: list[Callable[..., CarpoolPufferEnv]] = [CarpoolPufferEnv] * num_workers
    args: list[tuple[()]] = [() for _ in range(num_workers)]
    owner = os.getpid()
    kwargs = [
        {
            **env_kwargs,
            "num_envs": n,
            "config": config,
            "env_index_offset": base + w * n,
            "seed_offset": w,
            "owner_pid": owner,
        }
        for w in range(num_workers)
    ]
    return creators, args, kwargs


_BACKENDS = ("native", "serial", "multiprocessing")


def make_vecenv(
    num_envs: int,
    num_workers: int = 1,
    config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
    *,
    backend: str | None = None,
    seed: int = 0,
    num_threads: int | None = None,
    batch_workers: int | None = None,
    overwork: bool = False,
    env_index_offset: int = 0,
    **env_kwargs: Any,
) -> Any:
    """A PufferLib vector env of ``num_envs`` carpool envs (agents), ready for
    PufferLib's trainer (``pufferlib.pufferl.PuffeRL``).

    Args:
        num_envs: Total carpool envs, a multiple of ``num_workers``.
        num_workers: Worker processes (``"multiprocessing"``) or in-process PufferLib
            envs (``"serial"``); worker w steps the envs of global index
            ``[w*n, (w+1)*n)``, ``n = num_envs // num_workers``.
        config: The task (as for :class:`carpool.VectorEnv`).
        backend: ``"native"`` (one :class:`CarpoolPufferEnv`, itself the vector env;
            needs ``num_workers == 1``), ``"serial"`` (``pufferlib.vector.Serial``) or
            ``"multiprocessing"`` (:class:`Multiprocessing`, PufferLib's with a fix;
            buffers in shared memory); None: native for one worker, else
            multiprocessing.
        seed: PufferLib's construction seed: the seed of a first ``reset()`` given
            none.
        num_threads: Engine threads per PufferLib env; None: one per core with one
            worker, else 1.
        batch_workers: ``"multiprocessing"`` only: how many workers' blocks one
            ``recv()`` returns (PufferLib's ``batch_size``, in PufferLib envs); None:
            all (synchronous).
        overwork: PufferLib's check that ``num_workers`` <= physical cores is skipped.
        env_index_offset: Global index of the first env.
        **env_kwargs: Further :class:`CarpoolPufferEnv` arguments (split,
            autoreset_mode, spin_us, config overrides).

    Returns:
        The vector env (a :class:`CarpoolPufferEnv`, or a ``pufferlib.vector.Serial`` /
        ``Multiprocessing``); ``reset(seed=s)`` then ``step(actions)`` with float32
        (num_envs, action_dim) actions give the bits of ``carpool.VectorEnv(num_envs,
        config, autoreset_mode=...)`` reset with s.
    """
    _check_layout(num_envs, num_workers)
    if backend is None:
        backend = "native" if num_workers == 1 else "multiprocessing"
    if not isinstance(backend, str) or backend.lower() not in _BACKENDS:
        raise ConfigError(f"backend must be one of {list(_BACKENDS)} or None, got {backend!r}")
    backend = backend.lower()
    if num_threads is None and num_workers > 1:
        num_threads = 1
    seed = seed_value(seed)
    if backend == "native":
        if num_workers != 1:
            raise ConfigError(f"backend 'native' is one env in this process: num_workers must be 1, got {num_workers}")
        if batch_workers is not None:
            raise ConfigError("batch_workers is for backend 'multiprocessing'")
        return CarpoolPufferEnv(
            num_envs, config, seed=seed, num_threads=num_threads, env_index_offset=env_index_offset, **env_kwargs
        )
    creators, args, kwargs = env_creators(
        num_envs, num_workers, config, env_index_offset=env_index_offset, num_threads=num_threads, **env_kwargs
    )
    if backend == "serial":
        if batch_workers is not None:
            raise ConfigError("batch_workers is for backend 'multiprocessing'")
        return pufferlib.vector.make(
            creators, env_args=args, env_kwargs=kwargs, backend=pufferlib.vector.Serial, num_envs=num_workers, seed=seed
        )
    if batch_workers is not None and (not is_int(batch_workers) or not 1 <= batch_workers <= num_workers):
        raise ConfigError(
            f"batch_workers must be None or an int in [1, num_workers={num_workers}], got {batch_workers!r}"
        )
    if batch_workers is not None and num_workers % batch_workers:
        raise ConfigError(f"num_workers ({num_workers}) must be a multiple of batch_workers ({batch_workers})")
    return pufferlib.vector.make(
        creators,
        env_args=args,
        env_kwargs=kwargs,
        backend=Multiprocessing,
        num_envs=num_workers,
        num_workers=num_workers,
        batch_size=num_workers if batch_workers is None else int(batch_workers),
        overwork=bool(overwork),
        seed=seed,
    )
