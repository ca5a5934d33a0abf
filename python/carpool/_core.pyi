"""Type stubs for ``carpool._core``, the Rust extension (pyo3) behind ``carpool``.

Use the documented wrappers in :mod:`carpool.dynamics` and :mod:`carpool.errors`;
this module is the thin conversion layer. SI units throughout.
"""

import os
from typing import Final

import numpy as np
import numpy.typing as npt

__version__: Final[str]

_Vehicle = str | os.PathLike[str] | dict[str, float]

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

class InternalError(CarpoolError, RuntimeError):
    """A bug inside carpool: a Rust panic, caught at the boundary (also a RuntimeError)."""

def simulate(
    model: str,
    vehicle: _Vehicle,
    x0: npt.ArrayLike,
    inputs: npt.ArrayLike,
    dt_s: float,
    integrator: str | None = None,
    substeps: int | None = None,
    blend_speed_mps: float | None = None,
) -> npt.NDArray[np.float64]:
    """Integrate ``model`` ("kinematic", "dynamic", "linear") from ``x0`` (n_states,)
    through ``inputs`` (T, n_inputs), each row held for ``dt_s`` s; returns (T+1, n_states).
    Defaults: integrator "rk4", substeps 1, blend_speed_mps 3.0."""

def derivative(
    model: str,
    vehicle: _Vehicle,
    state: npt.ArrayLike,
    input: npt.ArrayLike,
    blend_speed_mps: float | None = None,
) -> npt.NDArray[np.float64]:
    """ẋ of ``model`` at ``state`` (n_states,) under one ``input`` row (n_inputs,)."""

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

_Config = str | os.PathLike[str] | dict[str, object] | None
_F32 = npt.NDArray[np.float32]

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

    def __init__(
        self,
        num_envs: int,
        config: _Config = None,
        overrides: dict[str, object] | None = None,
        num_threads: int | None = None,
        autoreset: str = "next_step",
        env_index_offset: int = 0,
        toml: str | None = None,
        spin_us: float | tuple[float, float] | None = None,
    ) -> None:
        """``config``: None (default task), a TOML file path or a dict; ``toml``: TOML
        text instead. ``overrides``: dotted keys (``"reward.lateral"``) or nested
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

    def params(self, out: npt.NDArray[np.float64]) -> None:
        """Every env's current physical parameters into ``out`` (float64
        (N, len(param_names))), in SI units as named."""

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
    def max_episode_steps(self) -> int: ...
    @property
    def dt_s(self) -> float:
        """Control period, s."""
