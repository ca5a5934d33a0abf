"""The engine interface: what :class:`carpool.VectorEnv` needs from the object that
steps its envs.

Two implementations satisfy it:

* ``carpool._core.BatchEngine``: the Rust engine, in this process (pyo3);
* :class:`carpool.shm.ShmCore`: a ``carpool serve`` server, over shared memory.

``VectorEnv(..., _core=engine)`` accepts any object with the members of
:class:`Engine` (checked by :func:`check_engine`: anything else raises
``carpool.InputTypeError`` naming what is missing). An engine that also has the
members of :class:`ViewEngine` is stepped through :meth:`ViewEngine.step_views`.

Who owns which buffer:

* :meth:`Engine.reset`, :meth:`Engine.step`, :meth:`Engine.params` write into
  arrays the **caller** owns and passes in (VectorEnv allocates them: fresh ones per
  call when ``copy=True``, the same ones every call when ``copy=False``). The engine
  keeps no reference to them after the call returns, and a rejected call
  (``carpool.InputError``...) writes nothing.
* :meth:`ViewEngine.step_views` returns read-only arrays the **engine** owns (views
  on the shared-memory reply for ``ShmCore``). They are valid until the next call on
  that engine; the caller copies what it keeps. VectorEnv never writes into them.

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
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from carpool.errors import ConfigError, InputTypeError

if TYPE_CHECKING:
    from carpool._core import BatchEngine

__all__ = [
    "DiagnosticsEngine",
    "Engine",
    "RenderEngine",
    "StepViews",
    "ViewEngine",
    "check_engine",
    "engine_members",
    "view_engine",
]

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
Bools = npt.NDArray[np.bool_]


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


class StepViews(NamedTuple):
    """The outputs of one :meth:`ViewEngine.step_views`: read-only arrays the engine
    owns, valid until the next call on it."""

    obs: F32
    """(N, D) observations after the step (the next episode's first one for envs
    that were reset in the step)."""
    reward: F32
    """(N,) rewards."""
    terminated: Bools
    """(N,) terminations."""
    truncated: Bools
    """(N,) truncations."""
    terms: F32
    """(N, T) reward terms."""
    status: npt.NDArray[np.uint8]
    """(N,) status bits (``carpool.STATUS_*``)."""
    final_obs: F32 | None
    """(N, D) final observations of the envs that ended (same_step mode; rows of
    other envs undefined); None in the other modes."""


class ViewEngine(Engine, Protocol):
    """An engine that can step without copying its outputs (``ShmCore``)."""

    def step_views(self, actions: F32, /) -> StepViews:
        """Steps like :meth:`Engine.step` and returns the outputs as engine-owned
        read-only views (:class:`StepViews`), valid until the next call."""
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
            f"_core must be a carpool engine (carpool._core.BatchEngine, carpool.shm.ShmCore or an object with "
            f"the members of carpool._engine.Engine); got {type(obj).__name__} {obj!r:.80}, which lacks {missing}"
        )
    return obj  # type: ignore[no-any-return]


def view_engine(engine: Engine) -> ViewEngine | None:
    """``engine`` as a :class:`ViewEngine` when it has ``step_views``, else None."""
    return engine if callable(getattr(engine, "step_views", None)) else None  # type: ignore[return-value]


def render_engine(engine: Engine) -> RenderEngine:
    """``engine`` as a :class:`RenderEngine`; ``carpool.ConfigError`` if it cannot draw."""
    missing = _missing(engine, RenderEngine)
    if missing:
        raise ConfigError(
            f"render_mode='rgb_array' needs an engine that can draw; {type(engine).__name__} lacks {missing}"
        )
    return engine  # type: ignore[return-value]


if TYPE_CHECKING:  # mypy checks that the in-process engine satisfies the interfaces

    def _batch_engine_is_an_engine(e: BatchEngine) -> tuple[DiagnosticsEngine, RenderEngine]:
        return e, e
