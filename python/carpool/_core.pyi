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
