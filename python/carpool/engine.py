"""The engine interface: what :class:`carpool.VectorEnv` needs from the object that
steps its envs.

Two implementations satisfy it, both Rust classes of the extension:

* ``carpool._core.BatchEngine``: the batch engine, in this process;
* ``carpool._core.ShmClient``: a ``carpool serve`` server, over shared memory (the Rust
  client, ``carpool.shm``).

``VectorEnv(..., _core=engine)`` accepts any object with the members of
:class:`Engine` (checked by :func:`check_engine`: anything else raises
``carpool.InputTypeError`` naming what is missing).

Who owns which buffer:

* :meth:`Engine.reset`, :meth:`Engine.step`, :meth:`Engine.params` write into
  arrays the **caller** owns and passes in. The engine keeps no reference to them
  after the call returns, and a rejected call (``carpool.InputError``...) writes
  nothing.
* :meth:`Engine.step_outputs` (what ``VectorEnv.step`` calls) returns arrays the
  **engine** makes: new ones per call with ``copy=True``; with ``copy=False`` the same
  ones at every call (the in-process engine's own, overwritten by the next step) or
  read-only views on the shared-memory reply (``ShmClient``), valid until the next
  call on that engine. VectorEnv never writes into them.

Shapes use N = ``num_envs``, D = ``len(obs_names)``, A = ``len(action_names)``,
T = ``len(reward_terms)``, P = ``len(param_names)``. Every array is C-contiguous.
Units are SI, as named (``dt_s`` in s).

Optional members, used when present: ``diagnostic_names`` + ``diagnostics(out)``
(float64 (N, len(diagnostic_names)), caller-owned; see :class:`DiagnosticsEngine`),
``vehicle_pose(i)`` + ``render(...)`` (for ``render_mode="rgb_array"``; see
:class:`RenderEngine`), ``split`` (str or None) and ``splits`` (a sequence of
``(name, description, eval_seed)``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
import numpy.typing as npt

from carpool.errors import ConfigError, InputTypeError

if TYPE_CHECKING:
    from carpool._core import BatchEngine

__all__ = [
    "CoreSpec",
    "DiagnosticsEngine",
    "Engine",
    "RenderEngine",
    "StepOutputTuple",
    "check_engine",
    "engine_members",
    "engine_of",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
Bools = npt.NDArray[np.bool_]

StepOutputTuple = tuple[F32, F32, Bools, Bools, F32 | None, npt.NDArray[np.uint8] | None, F32 | None]
"""What :meth:`Engine.step_outputs` returns: ``(obs (N, D), reward (N,), terminated (N,),
truncated (N,), terms (N, T) | None, status (N,) | None, final_obs (N, D) | None)``."""


class Engine(Protocol):
    """N lane-keeping envs that reset and step in place (see the module docs for who
    owns the buffers). Every method raises a ``carpool.CarpoolError`` subclass on bad
    input and changes nothing then; after :meth:`close` every method raises
    ``carpool.ClosedError``."""

    @property
    def num_envs(self) -> int:
        """N, the number of envs (>= 1)."""
        ...

    @property
    def num_threads(self) -> int:
        """Threads that step the envs (for ShmCore: the server's)."""
        ...

    @property
    def env_index_offset(self) -> int:
        """Global index of env 0 (seed streams of a fleet; 0 for ShmCore)."""
        ...

    @property
    def id(self) -> str:
        """The task id of the resolved config."""
        ...

    @property
    def autoreset(self) -> str:
        """``"next_step"``, ``"same_step"`` or ``"disabled"``: how the engine resets
        envs that ended (VectorEnv's ``autoreset_mode`` must match it)."""
        ...

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        ...

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        ...

    @property
    def max_episode_steps(self) -> int:
        """Steps after which the engine truncates an episode."""
        ...

    @property
    def obs_names(self) -> Sequence[str]:
        """The D observation components, units in the names."""
        ...

    @property
    def obs_low(self) -> Sequence[float]:
        """D lower bounds of the observation (-inf where unbounded)."""
        ...

    @property
    def obs_high(self) -> Sequence[float]:
        """D upper bounds of the observation (+inf where unbounded)."""
        ...

    @property
    def obs_gain(self) -> Sequence[float]:
        """D output gains: a component's SI value is the observation divided by its gain
        (1 unless the task normalizes observations)."""
        ...

    @property
    def action_names(self) -> Sequence[str]:
        """The A action components."""
        ...

    @property
    def action_low(self) -> Sequence[float]:
        """A lower bounds of the action."""
        ...

    @property
    def action_high(self) -> Sequence[float]:
        """A upper bounds of the action."""
        ...

    @property
    def reward_terms(self) -> Sequence[str]:
        """The T reward terms; the reward is their sum."""
        ...

    @property
    def param_names(self) -> Sequence[str]:
        """The P per-env physical parameters (columns of :meth:`params`)."""
        ...

    def reset(
        self,
        obs_out: F32,
        /,
        seed: int | None = None,
        seeds: npt.NDArray[np.uint64] | None = None,
        mask: Bools | None = None,
    ) -> None:
        """Resets the envs of ``mask`` (bool (N,); None: all) and writes their first
        observations into their rows of ``obs_out`` (float32 (N, D), caller-owned;
        other rows untouched). ``seed`` (int in [0, 2**64)): env i gets the stream of
        (seed, env_index_offset + i); ``seeds`` (uint64 (N,)): env i gets the stream
        of (seeds[i], 0); neither: each env continues its stream. Not both."""
        ...

    def step(
        self,
        actions: F32,
        obs_out: F32,
        reward_out: F32,
        terminated_out: Bools,
        truncated_out: Bools,
        terms_out: F32 | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: F32 | None = None,
        /,
    ) -> None:
        """One control period of ``dt_s`` for every env. ``actions``: float32 (N, A),
        finite (read only during the call). Writes, into caller-owned arrays: obs
        (N, D), reward (N,), terminated / truncated (N,); when given, the reward terms
        (N, T), the status bits uint8 (N,) and, in same_step mode (then required), the
        final observations (N, D) of the envs that ended (only their rows)."""
        ...

    def step_outputs(
        self, actions: npt.ArrayLike, copy: bool = True, terms: bool = False, status: bool = False
    ) -> StepOutputTuple:
        """One control period for every env (as :meth:`step`), returning the outputs in
        arrays the engine makes (see the module docs for ``copy``). ``actions``: float32
        (N, A) (float64 and sequences are converted; other dtypes and shapes refused).
        ``terms``/``status``: also return the reward terms and status bits (else None);
        ``final_obs`` is returned in same_step mode (the rows of envs that ended), else
        None. ``StateError`` before the first reset of every env."""
        ...

    def params(self, out: F64, /) -> None:
        """Every env's current physical parameters into ``out`` (float64 (N, P),
        caller-owned), in SI units as :attr:`param_names` names them."""
        ...

    def config_toml(self) -> str:
        """The resolved task configuration as TOML text."""
        ...

    def close(self) -> None:
        """Releases the engine (threads, or the server session); idempotent."""
        ...


class DiagnosticsEngine(Engine, Protocol):
    """An engine that reports vehicle diagnostics (``BatchEngine``)."""

    @property
    def diagnostic_names(self) -> Sequence[str]:
        """Columns of :meth:`diagnostics`."""
        ...

    def diagnostics(self, out: F64, /) -> None:
        """Each env's diagnostics at its current state into ``out`` (float64
        (N, len(diagnostic_names)), caller-owned)."""
        ...


class RenderEngine(Engine, Protocol):
    """An engine that can draw its envs (``BatchEngine``)."""

    def vehicle_pose(self, index: int, /) -> tuple[float, float, float, float, float, int, float, int]:
        """Env ``index``'s (x_m, y_m, yaw_rad, steer_rad, vx_mps, road_index, s_m,
        episode_step)."""
        ...

    def render(
        self, index: int, path: F64 | None = None, width: int = 400, height: int = 400, view_m: float = 60.0, /
    ) -> npt.NDArray[np.uint8]:
        """A top-down picture (uint8 (height, width, 3)) of env ``index``, with
        ``path`` (float64 (K, 2) positions, m) drawn; ``view_m`` m wide."""
        ...


class CoreSpec:
    """What an env built on a carpool engine tells about its task, read from the engine:
    the base of the vector env, the single env and the PufferLib env (each keeps its
    engine in ``_core``)."""

    _core: Engine
    _term_names: tuple[str, ...]

    @property
    def core(self) -> Engine:
        """The engine (``carpool._core.BatchEngine`` in process, ``carpool._core.ShmClient``
        over shared memory; the interface: :class:`Engine`)."""
        return self._core

    @property
    def obs_names(self) -> list[str]:
        """Names of the observation components (with units in the names)."""
        return list(self._core.obs_names)

    @property
    def reward_terms(self) -> list[str]:
        """Names of the reward terms; the reward is their sum."""
        return list(self._term_names)

    @property
    def dt_s(self) -> float:
        """Control period, s."""
        return float(self._core.dt_s)

    @property
    def max_episode_steps(self) -> int:
        """Steps after which the engine truncates an episode."""
        return int(self._core.max_episode_steps)

    def config_toml(self) -> str:
        """The resolved task configuration as TOML text."""
        return self._core.config_toml()


def engine_of(env: Any) -> Engine:
    """The carpool engine behind ``env``: a :class:`carpool.VectorEnv`, a
    :class:`carpool.LaneKeepingEnv`, a ``carpool.sb3.CarpoolVecEnv`` or a PufferLib env
    (each has a ``core`` property), through any Gymnasium or stable-baselines3 wrappers
    (``env``, ``venv``, ``unwrapped``); an engine itself is returned as it is.
    ``carpool.InputTypeError`` when there is none."""
    e = env
    for _ in range(16):
        core = getattr(e, "core", None)
        if core is not None and not _missing(core, Engine):
            return core  # type: ignore[no-any-return]
        if hasattr(e, "venv"):
            e = e.venv
        elif hasattr(e, "env"):
            e = e.env
        elif hasattr(e, "unwrapped") and e.unwrapped is not e:
            e = e.unwrapped
        else:
            break
    if not _missing(env, Engine):
        return env  # type: ignore[no-any-return]
    raise InputTypeError(f"cannot find a carpool engine in {type(env).__name__}; pass a carpool.VectorEnv")


def engine_members(protocol: type = Engine) -> tuple[str, ...]:
    """The public members (properties and methods) ``protocol`` requires, sorted."""
    names: set[str] = set()
    for klass in protocol.__mro__:
        if klass in (object, Protocol) or not getattr(klass, "_is_protocol", False):
            continue
        names.update(
            k for k, v in vars(klass).items() if not k.startswith("_") and (callable(v) or isinstance(v, property))
        )
    return tuple(sorted(names))


def _missing(obj: Any, protocol: type) -> list[str]:
    return [name for name in engine_members(protocol) if not hasattr(obj, name)]


def check_engine(obj: Any) -> Engine:
    """``obj`` if it has every member of :class:`Engine`; else ``carpool.InputTypeError``
    naming the object's type and the missing members."""
    missing = _missing(obj, Engine)
    if missing:
        raise InputTypeError(
            f"_core must be a carpool engine (carpool._core.BatchEngine, carpool._core.ShmClient or an object with "
            f"the members of carpool.engine.Engine); got {type(obj).__name__} {obj!r:.80}, which lacks {missing}"
        )
    return obj  # type: ignore[no-any-return]


def render_engine(engine: Engine) -> RenderEngine:
    """``engine`` as a :class:`RenderEngine`; ``carpool.ConfigError`` if it cannot draw."""
    missing = _missing(engine, RenderEngine)
    if missing:
        raise ConfigError(
            f"render_mode='rgb_array' needs an engine that can draw; {type(engine).__name__} lacks {missing}"
        )
    return engine  # type: ignore[return-value]


if TYPE_CHECKING:  # mypy checks that the in-process engine satisfies the interfaces

    from carpool._core import ShmClient

    def _batch_engine_is_an_engine(e: BatchEngine) -> tuple[DiagnosticsEngine, RenderEngine]:
        return e, e

    def _shm_client_is_an_engine(c: ShmClient) -> Engine:
        return c
