"""Type stubs for ``carpool._core``, the Rust extension (pyo3) behind ``carpool``.

Use the documented wrappers in :mod:`carpool.dynamics` and :mod:`carpool.errors`;
this module is the thin conversion layer. SI units throughout.
"""

import os
from typing import Any, Final, Self, TypeAlias, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "BASELINE_NAMES",
    "BUILTIN_TASKS",
    "CONTROLLER_NAMES",
    "DIAGNOSTIC_NAMES",
    "JACOBIAN_PARAMS",
    "MAX_EPISODE_STEPS",
    "MPC_DEFAULT_GAINS",
    "MPC_DEFAULT_HORIZON",
    "MPC_DEFAULT_ITERATIONS",
    "MPC_MAX_HORIZON",
    "MPC_MAX_ITERATIONS",
    "PARAM_NAMES",
    "REQUIRED_SPLITS",
    "SHM_PROTOCOL_VERSION",
    "STATUS_NUMERICAL_FAILURE",
    "STATUS_OFF_LANE",
    "STATUS_ROAD_END",
    "TIRE_MODELS",
    "VEHICLE_FIELDS",
    "BatchEngine",
    "CarpoolError",
    "ClosedError",
    "ConfigError",
    "Controller",
    "InputError",
    "InputTypeError",
    "InternalError",
    "Mpc",
    "NoServerError",
    "ReplyTimeoutError",
    "RequestNotDeliveredError",
    "ServerBusyError",
    "ServerDiedError",
    "SessionError",
    "ShmClient",
    "ShmError",
    "ShmProtocolError",
    "ShmVersionError",
    "StateError",
    "__version__",
    "_panic_for_tests",
    "_shm_status_error",
    "ackermann",
    "check_actions",
    "cli_main",
    "derivative",
    "linearize",
    "load_vehicle",
    "recycle_info_dicts",
    "resolve_task_config",
    "simulate",
    "step",
    "step_jacobians",
    "tire_force",
    "understeer_gradient",
    "vehicles",
]

__version__: Final[str]

_Vehicle: TypeAlias = str | os.PathLike[str] | dict[str, float]

class CarpoolError(Exception):
    """Base class of every error raised by carpool."""

class ConfigError(CarpoolError, ValueError):
    """An invalid configuration, vehicle parameter or option (also a ValueError)."""

class InputError(CarpoolError, ValueError):
    """A bad input array or value: NaN, wrong shape, out of range (also a ValueError)."""

class InputTypeError(CarpoolError, TypeError):
    """An input of the wrong type or dtype (also a TypeError)."""

class ClosedError(CarpoolError, RuntimeError):
    """An operation on an object that was closed (also a RuntimeError)."""

class StateError(CarpoolError, RuntimeError):
    """A call the object's state does not allow (also a RuntimeError)."""

class InternalError(CarpoolError, RuntimeError):
    """A bug inside carpool: a Rust panic, caught at the boundary (also a RuntimeError)."""

class ShmError(CarpoolError, RuntimeError):
    """A shared-memory connection failed (also a RuntimeError); shown as ``carpool.shm``'s."""

class NoServerError(ShmError, TimeoutError):
    """No server appeared on the service name within the timeout."""

class ServerBusyError(ShmError):
    """The server already has a client, or its services hold as many attached processes
    as they allow (its node limit)."""

class ServerDiedError(ShmError):
    """The server died or went away while the client waited."""

class ReplyTimeoutError(ShmError, TimeoutError):
    """The server (still alive) did not reply within the timeout."""

class RequestNotDeliveredError(ShmError):
    """iceoryx2 did not deliver a request (the server's queue was full or it left)."""

class SessionError(ShmError):
    """The request's session is not the server's open one (status session-mismatch)."""

class ShmProtocolError(ShmError, ValueError):
    """The server rejected a malformed message (status bad-request), or a reply broke
    the protocol."""

class ShmVersionError(ShmProtocolError):
    """Client and server speak different protocol versions (status version-mismatch)."""

def _shm_status_error(status: int, message: str) -> CarpoolError:
    """The exception a shared-memory reply of ``status`` raises (tests of the map)."""

def check_actions(actions: npt.ArrayLike, shape: list[int], name: str = "actions") -> npt.NDArray[np.float32]:
    """``actions`` as a C-contiguous float32 array of ``shape`` (float64 and sequences
    converted; the array itself when it is one); ``InputError``/``InputTypeError``
    naming what is wrong. The check every step applies."""

def simulate(
    model: str,
    vehicle: _Vehicle,
    x0: npt.ArrayLike,
    inputs: npt.ArrayLike,
    dt_s: float,
    integrator: str | None = None,
    substeps: int | None = None,
    blend_speed_mps: float | None = None,
    tire: str | None = None,
    friction: float | None = None,
) -> npt.NDArray[np.float64]:
    """Integrate ``model`` ("kinematic", "dynamic", "linear") from ``x0`` (n_states,)
    through ``inputs`` (T, n_inputs), each row held for ``dt_s`` s; returns (T+1, n_states).
    Defaults: integrator "rk4", substeps 1, blend_speed_mps 3.0, tire "linear", friction 1."""

def derivative(
    model: str,
    vehicle: _Vehicle,
    state: npt.ArrayLike,
    input: npt.ArrayLike,
    blend_speed_mps: float | None = None,
    tire: str | None = None,
    friction: float | None = None,
) -> npt.NDArray[np.float64]:
    """ẋ of ``model`` at ``state`` (n_states,) under one ``input`` row (n_inputs,)."""

TIRE_MODELS: Final[list[str]]

JACOBIAN_PARAMS: Final[list[str]]

def step(
    model: str,
    vehicle: Any,
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    dt_s: float,
    integrator: str | None = None,
    substeps: int | None = None,
    tire: str | None = None,
    friction: Any = None,
    blend_speed_mps: float | None = None,
    relaxation_s: float | None = None,
) -> npt.NDArray[np.float64]:
    """One period of N vehicles: x (N, n_states), u (N, n_inputs) -> (N, n_states)."""

def step_jacobians(
    model: str,
    vehicle: Any,
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    dt_s: float,
    integrator: str | None = None,
    substeps: int | None = None,
    tire: str | None = None,
    friction: Any = None,
    blend_speed_mps: float | None = None,
    relaxation_s: float | None = None,
) -> dict[str, Any]:
    """:func:`step` with ``x_next``, ``dx``, ``du`` and ``dparams`` (exact, forward-mode)."""

def tire_force(
    tire: str,
    alpha: npt.ArrayLike,
    c_alpha: npt.ArrayLike,
    normal_load: npt.ArrayLike,
    friction: npt.ArrayLike | None = None,
) -> npt.NDArray[np.float64]:
    """Lateral force (N) of an axle at slip angles ``alpha`` (rad), element-wise over
    broadcast arrays; ``friction`` μ (fiala) or stiffness factor (linear), default 1."""

def linearize(
    vehicle: _Vehicle, vx_mps: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """``(A (2, 2), B (2,))`` of the linear lateral model over (Vy, r) at ``vx_mps`` > 0."""

def ackermann(vehicle: _Vehicle, radius_m: float) -> tuple[float, float]:
    """``(delta_outer_rad, delta_inner_rad)`` for a path of radius ``radius_m`` (m)."""

def understeer_gradient(vehicle: _Vehicle) -> float:
    """Understeer gradient K, rad per m/s² (> 0: understeer)."""

def vehicles() -> list[str]:
    """Names of the built-in vehicle presets."""

def load_vehicle(name_or_path: str | os.PathLike[str]) -> dict[str, float]:
    """A preset (built-in name or TOML path) as a dict of the eight vehicle keys."""

def _panic_for_tests() -> None:
    """Panics inside the Rust boundary; raises ``InternalError`` (for tests)."""

# ---------------------------------------------------------------------------
# The batch engine (crates/carpool-py/src/engine.rs)

STATUS_OFF_LANE: Final[int]
"""Status bit: the CG left the lane (|e_y| > half the lane width); terminated."""
STATUS_NUMERICAL_FAILURE: Final[int]
"""Status bit: the vehicle's state became non-finite or absurd; terminated."""
STATUS_ROAD_END: Final[int]
"""Status bit: the vehicle passed the end of an open road; truncated."""
VEHICLE_FIELDS: Final[list[str]]
PARAM_NAMES: Final[list[str]]
"""Names of the per-env physical parameters, in ``BatchEngine.params`` column order."""
DIAGNOSTIC_NAMES: Final[list[str]]
"""Names of the diagnostics, in ``BatchEngine.diagnostics`` column order."""
BUILTIN_TASKS: Final[list[tuple[str, str]]]
MAX_EPISODE_STEPS: Final[int]

def resolve_task_config(
    config: str | os.PathLike[str] | dict[str, Any] | None = None,
    toml: str | None = None,
    split: str | None = None,
    overrides: dict[str, Any] | None = None,
) -> str:
    """The task config as :class:`BatchEngine` would run it (arguments as there), as
    resolved TOML text: every key, the splits, the split applied, the overrides on top;
    validated, not built (cheap)."""
"""``(task id, file in the repository)`` of every built-in task."""
REQUIRED_SPLITS: Final[list[str]]
"""The evaluation splits every task defines."""

_Config: TypeAlias = str | os.PathLike[str] | dict[str, object] | None
_F32: TypeAlias = npt.NDArray[np.float32]
_StepOutputs: TypeAlias = tuple[
    _F32,
    _F32,
    npt.NDArray[np.bool_],
    npt.NDArray[np.bool_],
    _F32 | None,
    npt.NDArray[np.uint8] | None,
    _F32 | None,
]
_U32: TypeAlias = npt.NDArray[np.uint32]

@final
class BatchEngine:
    """N lane-keeping envs stepped in parallel (Rust, rayon) into caller-owned numpy
    arrays, with the GIL released and no copy. Arrays must have exactly the stated
    dtype and shape and be C-contiguous, writeable and non-overlapping; otherwise
    ``InputTypeError``/``InputError`` naming the argument. A rejected call changes
    nothing. Using one engine from two threads at once raises ``RuntimeError``
    ("busy"). A panic inside the engine's parallel work (a bug) raises
    ``InternalError`` and poisons the engine: later steps raise ``InternalError``
    until every env has been reset (``reset`` with no mask, or masked resets that
    together cover every env), or the engine is recreated. A panic anywhere else
    in the binding disables the engine for good (recreate it).
    Prefer :class:`carpool.VectorEnv`."""

    def __new__(
        cls,
        num_envs: int,
        config: _Config = None,
        overrides: dict[str, object] | None = None,
        num_threads: int | None = None,
        autoreset: str = "next_step",
        env_index_offset: int = 0,
        toml: str | None = None,
        split: str | None = None,
        spin_us: float | tuple[float, float] | None = None,
    ) -> Self:
        """``config``: None (default task), a task id, a TOML file path or a dict;
        ``toml``: TOML text instead; ``split``: one of the task's evaluation splits.
        ``overrides``: dotted keys (``"reward.lateral"``) or nested
        dicts merged on top. ``autoreset``: "next_step", "same_step" or "disabled".
        ``env_index_offset``: global index of env 0 (seed streams of a fleet).
        ``spin_us``: how long the engine's threads busy-wait for the next hand-off
        before sleeping, µs (rounded to whole µs, each in [0, 10000]): None for the
        defaults (helpers 200, caller 50), one number for both sides, or
        ``(helper_us, caller_us)``. Unused with one thread."""

    def reset(
        self,
        obs_out: _F32,
        seed: int | None = None,
        seeds: npt.ArrayLike | list[int] | None = None,
        mask: npt.NDArray[np.bool_] | None = None,
    ) -> None:
        """Resets the envs of ``mask`` (bool (N,); None: all) into their rows of
        ``obs_out`` (float32 (N, obs_dim)). ``seed``: env i gets the stream of
        (seed, env_index_offset + i); ``seeds`` (N ints): env i gets (seeds[i], 0);
        neither: streams continue."""

    def step(
        self,
        actions: _F32,
        obs_out: _F32,
        reward_out: _F32,
        terminated_out: npt.NDArray[np.bool_],
        truncated_out: npt.NDArray[np.bool_],
        terms_out: _F32 | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: _F32 | None = None,
    ) -> None:
        """One control period of ``dt_s`` s for every env. ``actions`` float32
        (N, action_dim), finite; outputs: obs (N, obs_dim), reward (N,), flags (N,),
        reward terms (N, n_terms), status bits uint8 (N,), final observations
        (N, obs_dim; required in same_step mode, only rows of ended envs written)."""

    def step_outputs(
        self, actions: npt.ArrayLike, copy: bool = True, terms: bool = False, status: bool = False
    ) -> _StepOutputs:
        """Steps every env with ``actions`` (float32 (N, action_dim); float64 and
        sequences converted) and returns ``(obs, reward, terminated, truncated, terms |
        None, status | None, final_obs | None)``: terms/status when asked for, final_obs
        in same_step mode. ``copy``: new arrays; else the same ones at every call (those
        of :meth:`keep_outputs`, or the engine's own). ``StateError`` before the first
        reset of every env."""

    def keep_outputs(
        self,
        obs: _F32,
        reward: _F32,
        terminated: npt.NDArray[np.bool_],
        truncated: npt.NDArray[np.bool_],
        terms: _F32 | None = None,
        status: npt.NDArray[np.uint8] | None = None,
        final_obs: _F32 | None = None,
    ) -> None:
        """Makes ``step_outputs(copy=False)`` write into (and hand out) these arrays."""

    def step_single(
        self, action: npt.ArrayLike, terms: bool = False, status: bool = False
    ) -> tuple[_F32, float, bool, bool, _F32 | None, int | None]:
        """The step of an engine of one env: ``action`` float32 (action_dim,) →
        ``(obs (obs_dim,), reward, terminated, truncated, terms (n_terms,) | None,
        status | None)``."""

    def will_reset(self, out: npt.NDArray[np.bool_]) -> None:
        """Per env, whether the next step resets it instead of stepping it (its episode
        ended in the last step; next_step autoreset) into ``out`` (bool (N,))."""

    def submit_step(self, actions: _F32, first_env: int, env_count: int) -> int:
        """Queues a step of envs [first_env, first_env + env_count) (first_env a
        multiple of 8; the end one or N) with ``actions`` float32 (env_count,
        action_dim) (checked now, copied) on the engine's stepping thread, which never
        takes the GIL; returns its ticket at once."""

    def collect_step(
        self,
        ticket: int,
        obs_out: _F32,
        reward_out: _F32,
        terminated_out: npt.NDArray[np.bool_],
        truncated_out: npt.NDArray[np.bool_],
        terms_out: _F32 | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: _F32 | None = None,
    ) -> None:
        """Waits (GIL released) for the step of ``ticket`` and copies its outputs
        (env_count rows each) into the arrays; raises the step's error, if any."""

    def wait_steps(self, discard: bool = False) -> None:
        """Waits until no submitted step is queued or running; ``discard``: drops the
        outputs not yet collected."""

    def params(self, out: npt.NDArray[np.float64]) -> None:
        """Every env's current physical parameters into ``out`` (float64
        (N, len(param_names))), in SI units as named."""

    def diagnostics(self, out: npt.NDArray[np.float64]) -> None:
        """Every env's diagnostics of its current state into ``out`` (float64
        (N, len(diagnostic_names))): lateral acceleration, axle grip use, sideslip."""

    def model_states(self, out: npt.NDArray[np.float64]) -> None:
        """Every env's physics state and held inputs into ``out`` (float64
        (N, len(model_state_names))): X, Y, ψ, Vy, r, Vx, δ, actuator lag factor."""

    def next_inputs(self, actions: npt.NDArray[np.float32], out: npt.NDArray[np.float64]) -> None:
        """The model inputs every env's next step would hold for ``actions`` (float32
        (N, action_dim), finite) into ``out`` (float64 (N, len(next_input_names))): Vx,
        the road-wheel angle after the actuator, and its derivative by action[0]."""

    def render(
        self,
        index: int,
        path: npt.NDArray[np.float64] | None = None,
        width: int = 400,
        height: int = 400,
        view_m: float = 60.0,
    ) -> npt.NDArray[np.uint8]:
        """A top-down picture (uint8 (height, width, 3)) of env ``index`` with ``path``
        (float64 (K, 2) recent CG positions, m); the view is ``view_m`` m wide."""

    def vehicle_pose(self, index: int) -> tuple[float, float, float, float, float, int, float, int]:
        """``(x_m, y_m, yaw_rad, steer_rad, vx_mps, road_index, s_m, episode_step)``."""

    @property
    def obs_gain(self) -> list[float]:
        """Output gain of each observation component (SI value = observation / gain)."""

    def episode_steps(self, out: npt.NDArray[np.uint32]) -> None:
        """Steps taken in each env's current episode into ``out`` (uint32 (N,))."""

    def close(self) -> None:
        """Drops the engine and its threads; later calls raise ``ClosedError``."""

    def config_toml(self) -> str:
        """The resolved task configuration as TOML text."""

    def _panic_for_tests(self) -> None:
        """Panics inside the boundary (tests)."""

    def _panic_in_shard_for_tests(self, env: int) -> None:
        """Panics inside the engine, in the shard of env ``env`` (tests)."""

    @property
    def closed(self) -> bool: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def num_threads(self) -> int: ...
    @property
    def spin_us(self) -> tuple[int, int]:
        """The spin budgets, ``(helper_us, caller_us)``."""
    @property
    def autoreset(self) -> str:
        """"next_step", "same_step" or "disabled"."""
    @property
    def env_index_offset(self) -> int: ...
    @property
    def simd_level(self) -> str: ...
    @property
    def id(self) -> str: ...
    @property
    def obs_names(self) -> list[str]:
        """Observation components; units in the names (``_m``, ``_rad``, ``_mps``, ``_1pm``)."""
    @property
    def obs_low(self) -> list[float]:
        """Lower bounds (-inf where unbounded)."""
    @property
    def obs_high(self) -> list[float]: ...
    @property
    def action_names(self) -> list[str]: ...
    @property
    def action_low(self) -> list[float]: ...
    @property
    def action_high(self) -> list[float]: ...
    @property
    def reward_terms(self) -> list[str]: ...
    @property
    def param_names(self) -> list[str]: ...
    @property
    def diagnostic_names(self) -> list[str]: ...
    @property
    def model_state_names(self) -> list[str]: ...
    @property
    def next_input_names(self) -> list[str]: ...
    @property
    def split(self) -> str | None:
        """The split the task was resolved to (None: the task as written)."""
    @property
    def splits(self) -> list[tuple[str, str, int]]:
        """``(name, description, eval_seed)`` of each of the task's splits."""
    @property
    def max_episode_steps(self) -> int: ...
    @property
    def dt_s(self) -> float:
        """Control period, s."""

# ---------------------------------------------------------------------------
# The shared-memory client (crates/carpool-py/src/shm_client.rs)

SHM_PROTOCOL_VERSION: Final[int]

@final
class ShmClient:
    """A connection to a ``carpool serve`` server: the Rust client (``carpool_shm::Client``)
    as a carpool engine (the members of ``BatchEngine`` that ``VectorEnv`` uses), each
    call made with the GIL released. ``copy=False`` steps return read-only views on the
    reply in shared memory, valid until the next call (not after :meth:`close`). Prefer
    :func:`carpool.shm.connect`."""

    def __new__(
        cls,
        service: str,
        timeout_s: float = 10.0,
        reply_timeout_s: float | None = None,
        poll_s: float = 0.05,
        spin_us: float = 0.0,
    ) -> Self:
        """Connects (waits up to ``timeout_s`` for the server: ``NoServerError``).
        ``reply_timeout_s``: per request (default max(timeout_s, 30)); ``poll_s``: the
        longest block between liveness checks, s; ``spin_us``: poll this long for a
        reply before blocking, µs."""

    def reset(
        self,
        obs_out: _F32,
        seed: int | None = None,
        seeds: npt.ArrayLike | list[int] | None = None,
        mask: npt.NDArray[np.bool_] | None = None,
    ) -> None:
        """As :meth:`BatchEngine.reset`, on the server's envs."""

    def step(
        self,
        actions: _F32,
        obs_out: _F32,
        reward_out: _F32,
        terminated_out: npt.NDArray[np.bool_],
        truncated_out: npt.NDArray[np.bool_],
        terms_out: _F32 | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: _F32 | None = None,
    ) -> None:
        """As :meth:`BatchEngine.step`: the reply copied into the arrays."""

    def step_outputs(
        self, actions: npt.ArrayLike, copy: bool = True, terms: bool = False, status: bool = False
    ) -> _StepOutputs:
        """As :meth:`BatchEngine.step_outputs`; ``copy=False``: read-only views on the
        reply sample in shared memory."""

    def submit_step(self, actions: _F32, first_env: int, env_count: int) -> int:
        """Sends the step of envs [first_env, first_env + env_count) (checked now by the
        engine's rule); its ticket, at once."""

    def collect_step(
        self,
        ticket: int,
        obs_out: _F32,
        reward_out: _F32,
        terminated_out: npt.NDArray[np.bool_],
        truncated_out: npt.NDArray[np.bool_],
        terms_out: _F32 | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: _F32 | None = None,
    ) -> None:
        """Waits for the step of ``ticket`` (the oldest not collected) and copies its
        outputs into the arrays."""

    def wait_steps(self, discard: bool = False) -> None:
        """Waits until no submitted step is with the server; ``discard``: drops those not
        collected."""

    def params(self, out: npt.NDArray[np.float64]) -> None:
        """Every env's current physical parameters into ``out`` (float64 (N, P))."""

    def raw_request(
        self, command: int, payload: bytes | None = None, flags: int = 0, **fields: int
    ) -> tuple[dict[str, int], bytes]:
        """Any request (header fields by name) and its reply; for tests of the server."""

    def config_toml(self) -> str:
        """The server's resolved task configuration as TOML text."""

    def close(self) -> None:
        """Ends the session and drops the connection; idempotent."""

    def server_alive(self) -> bool:
        """Whether the server process is alive."""

    @property
    def closed(self) -> bool: ...
    @property
    def dropped_replies(self) -> int:
        """Replies received and dropped (of another session, or another request)."""
    @property
    def info(self) -> dict[str, Any]:
        """The server's spec (its get-spec reply)."""
    @property
    def layout(self) -> dict[str, Any]:
        """The step reply's byte offsets (``info["layout"]``)."""
    @property
    def service(self) -> str: ...
    @property
    def session(self) -> int:
        """This connection's session id."""
    @property
    def server_pid(self) -> int: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def num_threads(self) -> int: ...
    @property
    def env_index_offset(self) -> int: ...
    @property
    def autoreset(self) -> str: ...
    @property
    def id(self) -> str: ...
    @property
    def obs_names(self) -> list[str]: ...
    @property
    def obs_low(self) -> list[float]: ...
    @property
    def obs_high(self) -> list[float]: ...
    @property
    def obs_gain(self) -> list[float]:
        """Output gain of each observation component (SI value = observation / gain)."""
    @property
    def action_names(self) -> list[str]: ...
    @property
    def action_low(self) -> list[float]: ...
    @property
    def action_high(self) -> list[float]: ...
    @property
    def reward_terms(self) -> list[str]: ...
    @property
    def param_names(self) -> list[str]: ...
    @property
    def max_episode_steps(self) -> int: ...
    @property
    def dt_s(self) -> float:
        """Control period, s."""

# ---------------------------------------------------------------------------
# Baseline controllers (crates/carpool-py/src/controllers.rs)

CONTROLLER_NAMES: Final[list[str]]
"""The stateless controllers' names (``stanley``, ``pure_pursuit``, ``lqr``)."""
BASELINE_NAMES: Final[list[str]]
"""Every controller's name: :data:`CONTROLLER_NAMES` and ``mpc``."""
MPC_DEFAULT_GAINS: Final[dict[str, float]]
"""The MPC's default options (``horizon``, ``iterations``, cost weights, filter gains)."""
MPC_DEFAULT_HORIZON: Final[int]
MPC_DEFAULT_ITERATIONS: Final[int]
MPC_MAX_HORIZON: Final[int]
MPC_MAX_ITERATIONS: Final[int]

@final
class Controller:
    """A baseline controller (Stanley, pure pursuit, LQR) for an engine's task.
    Prefer :func:`carpool.controllers.make`."""

    def __new__(
        cls, name: str, engine: BatchEngine, gains: dict[str, float] | None = None, vehicle: str | None = None
    ) -> Self: ...
    def act(self, obs: _F32, out: _F32 | None = None) -> _F32:
        """Actions (N, action_dim) float32 for observations (N, obs_dim) float32."""
    def steer_rad(self, obs: _F32) -> list[float]:
        """Road-wheel angles commanded, rad (before clipping)."""
    def gains(self) -> dict[str, float]: ...
    def lqr_gain(self, speed_mps: float) -> tuple[float, float, float, float] | None:
        """The LQR feedback gain at ``speed_mps``; None for the other controllers."""
    @property
    def name(self) -> str: ...
    @property
    def vehicle(self) -> str: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...

@final
class Mpc:
    """The MPC baseline for an engine's task, with a plan per env between calls.
    Prefer :func:`carpool.controllers.make` (``"mpc"``)."""

    def __new__(
        cls,
        engine: BatchEngine,
        gains: dict[str, Any] | None = None,
        vehicle: str | None = None,
        threads: int | None = None,
    ) -> Self: ...
    def act(self, obs: _F32, out: _F32 | None = None, episode_steps: _U32 | None = None) -> _F32:
        """One control step: actions (N, action_dim) float32 for observations (N, obs_dim)
        float32; ``episode_steps``: the engine's episode step counts (uint32 (N,))."""
    def time_pass(self, obs: _F32, name: str) -> None:
        """Runs ``"forward"`` or ``"jacobians"`` alone over the horizon, for timing."""
    def reset(self, mask: list[bool] | None = None) -> None:
        """Forgets every env's plan (None) or those where ``mask`` is True."""
    def plan(self) -> dict[str, npt.NDArray[np.float64]]:
        """``x`` (N, H+1, 5), ``u`` (N, H), ``s_m`` (N, H+1), ``cost``, ``cost_start`` (N,)."""
    def gains(self) -> dict[str, float]: ...
    @property
    def name(self) -> str: ...
    @property
    def vehicle(self) -> str: ...
    @property
    def horizon(self) -> int: ...
    @property
    def iterations(self) -> int: ...
    @property
    def threads(self) -> int: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...

def recycle_info_dicts(pool: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A new list of empty dicts, reusing those of ``pool`` nothing else references."""

def cli_main(argv: list[str]) -> int:
    """Runs the ``carpool`` command line on ``argv`` (the program name first), printing
    to the process's stdout and stderr, with the GIL released; returns the exit status
    (``carpool/__main__.py``)."""
