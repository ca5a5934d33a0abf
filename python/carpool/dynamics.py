"""Vehicle models of carpool: open-loop simulation, linearization, Ackermann geometry, presets.

All quantities are SI: m, s, kg, rad, N, N/rad (see ``docs/equations.md``).

Models and their columns:

===========  ===========================================  ==========================================
model        states (columns of ``x0`` and the result)    inputs (columns of ``inputs``)
===========  ===========================================  ==========================================
kinematic    X [m], Y [m], ψ [rad]                        speed_mps, delta_front_rad, delta_rear_rad
dynamic      X [m], Y [m], ψ [rad], Vy [m/s], r [rad/s]   vx_mps, delta_rad
linear       X [m], Y [m], ψ [rad], Vy [m/s], r [rad/s]   vx_mps, delta_rad
===========  ===========================================  ==========================================

* ``kinematic``: §1, the kinematic bicycle with front and rear steering.
* ``dynamic``: §3, the nonlinear dynamic bicycle with a choice of tire (§6:
  ``"linear"``, Fy = Cα·α with no grip limit, or ``"fiala"``, the brush model that
  saturates at μ·Fz); below ``blend_speed_mps`` it blends smoothly to the kinematic
  model so that Vx may reach 0.
* ``linear``: §4 for (Vy, r); X, Y, ψ are integrated from them as in §3. Vx must be > 0.

A *vehicle* is a preset name (see :func:`vehicles`), a path to a preset TOML file, or a
dict with exactly the keys of :data:`VEHICLE_KEYS`. Steering inputs beyond
``max_steer_rad`` are clipped to it. Bad input raises :class:`carpool.ConfigError` /
:class:`carpool.InputError` (both ``ValueError``) or :class:`carpool.InputTypeError`
(a ``TypeError``), with the offending value named.
"""

from __future__ import annotations

import os
from typing import Any, Final, Union

import numpy as np
import numpy.typing as npt

from carpool import _core

Vehicle = Union[str, "os.PathLike[str]", dict[str, float]]
"""A preset name, a path to a preset TOML file, or a dict of the vehicle keys."""

MODELS: Final = ("kinematic", "dynamic", "linear")
"""The model names accepted by :func:`simulate`."""

INTEGRATORS: Final = ("euler", "rk4")
"""The integrator names accepted by :func:`simulate`."""

VEHICLE_KEYS: Final = tuple(_core.VEHICLE_FIELDS)
"""The keys of a vehicle dict, in order (``mass_kg``, ``yaw_inertia_kgm2``, ``lf_m``,
``lr_m``, ``c_alpha_front_n_per_rad``, ``c_alpha_rear_n_per_rad``, ``track_width_m``,
``max_steer_rad``), as the Rust ``VehicleParams`` defines them."""

STATE_NAMES: Final = {
    "kinematic": ("x_m", "y_m", "yaw_rad"),
    "dynamic": ("x_m", "y_m", "yaw_rad", "vy_mps", "yaw_rate_radps"),
    "linear": ("x_m", "y_m", "yaw_rad", "vy_mps", "yaw_rate_radps"),
}
"""State column names per model."""

INPUT_NAMES: Final = {
    "kinematic": ("speed_mps", "delta_front_rad", "delta_rear_rad"),
    "dynamic": ("vx_mps", "delta_rad"),
    "linear": ("vx_mps", "delta_rad"),
}
"""Input column names per model."""

DEFAULT_BLEND_SPEED_MPS: Final = 3.0
"""Default speed below which the dynamic model blends to the kinematic one, m/s."""

TIRES: Final = tuple(_core.TIRE_MODELS)
"""The tire models accepted by :func:`simulate` and :func:`tire_force`: ``"linear"``
and ``"fiala"``."""

GRAVITY_MPS2: Final = 9.81
"""g used for the static axle loads of the saturating tire, m/s²."""


def simulate(
    model: str,
    vehicle: Vehicle,
    x0: npt.ArrayLike,
    inputs: npt.ArrayLike,
    dt_s: float,
    integrator: str = "rk4",
    substeps: int = 1,
    blend_speed_mps: float = DEFAULT_BLEND_SPEED_MPS,
    tire: str = "linear",
    friction: float = 1.0,
) -> npt.NDArray[np.float64]:
    """Integrate ``model`` from ``x0`` through the rows of ``inputs``.

    Each input row is held for one period ``dt_s`` [s], integrated in ``substeps``
    equal sub-steps of ``integrator`` (``"rk4"`` or ``"euler"``).

    Args:
        model: ``"kinematic"``, ``"dynamic"`` or ``"linear"``.
        vehicle: preset name, TOML path or dict of :data:`VEHICLE_KEYS`.
        x0: initial state, shape ``(n_states,)``: kinematic ``(X, Y, ψ)``;
            dynamic/linear ``(X, Y, ψ, Vy, r)`` [m, m, rad, m/s, rad/s].
        inputs: shape ``(T, n_inputs)``: kinematic columns ``speed_mps,
            delta_front_rad, delta_rear_rad``; dynamic/linear ``vx_mps, delta_rad``.
            Any float or integer array (converted to float64). Speeds must be
            ``>= 0`` (``> 0`` for ``linear``, and for ``dynamic`` with the blend off).
        dt_s: period of each input row, s (> 0).
        integrator: ``"rk4"`` (default) or ``"euler"``.
        substeps: sub-steps per period, in [1, 10000].
        blend_speed_mps: dynamic model only: below this speed it blends to the
            kinematic model; 0 disables the blend.
        tire: dynamic model only: ``"linear"`` (default) or ``"fiala"`` (saturating
            at μ·Fz with static axle loads Fzf = m·g·lr/L, Fzr = m·g·lf/L). The other
            models take only ``"linear"``.
        friction: the tire–road friction coefficient μ of ``"fiala"`` (> 0, default
            1; dry asphalt ≈ 0.9–1.0, wet ≈ 0.5–0.7); for ``"linear"`` a factor on both
            cornering stiffnesses, as in the tasks' randomization.

    Returns:
        float64 array of shape ``(T + 1, n_states)``; row 0 is ``x0``.
    """
    return _core.simulate(
        model, vehicle, x0, inputs, dt_s, integrator, substeps, blend_speed_mps, tire, friction
    )


JACOBIAN_PARAMS: Final = tuple(_core.JACOBIAN_PARAMS)
"""The parameters :func:`step_jacobians` differentiates with respect to, the keys of its
``dparams``: ``mass_kg``, ``yaw_inertia_kgm2``, ``c_alpha_front_n_per_rad``,
``c_alpha_rear_n_per_rad``, ``friction``."""

BatchVehicle = Union[Vehicle, "dict[str, float | npt.ArrayLike]"]
"""A :data:`Vehicle`, or a dict of the vehicle keys whose values are numbers or (N,)
arrays (one vehicle per row)."""


def step(
    model: str,
    vehicle: BatchVehicle,
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    dt_s: float,
    integrator: str = "rk4",
    substeps: int = 1,
    tire: str = "linear",
    friction: float | npt.ArrayLike = 1.0,
    blend_speed_mps: float = DEFAULT_BLEND_SPEED_MPS,
    relaxation_s: float = 0.05,
) -> npt.NDArray[np.float64]:
    """One period ``dt_s`` of ``model`` for a batch of N vehicles at once.

    Row i of the result is what :func:`simulate` gives for ``x0 = x[i]``,
    ``inputs = u[i:i+1]`` (bit for bit). Args as in :func:`step_jacobians`.

    Returns:
        float64 ``(N, n_states)``.
    """
    return _core.step(model, vehicle, x, u, dt_s, integrator, substeps, tire, friction, blend_speed_mps, relaxation_s)


def step_jacobians(
    model: str,
    vehicle: BatchVehicle,
    x: npt.ArrayLike,
    u: npt.ArrayLike,
    dt_s: float,
    integrator: str = "rk4",
    substeps: int = 1,
    tire: str = "linear",
    friction: float | npt.ArrayLike = 1.0,
    blend_speed_mps: float = DEFAULT_BLEND_SPEED_MPS,
    relaxation_s: float = 0.05,
) -> dict[str, Any]:
    """One period of ``model`` for N vehicles with its exact derivatives (§8).

    The derivatives are forward-mode (dual numbers carried through the same model,
    tire and integrator code as :func:`simulate`, every sub-step and RK4 stage), not
    finite differences. ``x_next`` is :func:`simulate`'s one-period output bit for bit.

    Args:
        model: ``"kinematic"``, ``"dynamic"`` or ``"linear"``.
        vehicle: a preset name, TOML path or dict of :data:`VEHICLE_KEYS`, shared by
            every row; or a dict whose values are numbers or (N,) arrays.
        x: states, ``(N, n_states)`` (columns of :data:`STATE_NAMES`).
        u: inputs held over the period, ``(N, n_inputs)`` (columns of
            :data:`INPUT_NAMES`; steering clipped to ±``max_steer_rad``).
        dt_s: the period, s (> 0).
        integrator, substeps, tire: as in :func:`simulate`.
        friction: μ (``"fiala"``) or the stiffness factor (``"linear"``), a number or (N,).
        blend_speed_mps, relaxation_s: the dynamic model's low-speed blend (§3).

    Returns:
        A dict: ``x_next`` ``(N, n_states)``; ``dx`` = ∂x_next/∂x ``(N, n_states,
        n_states)`` (``dx[i, r, c]`` = ∂x_next[r]/∂x[c]); ``du`` = ∂x_next/∂u ``(N,
        n_states, n_inputs)``; ``dparams``: for each of :data:`JACOBIAN_PARAMS`,
        ∂x_next/∂p ``(N, n_states)``. Where the step is not differentiable (steer exactly
        at ±max_steer_rad: derivative 0; Vx exactly at the 1e-3 m/s floor) the
        derivative is one-sided, from the branch the value takes; the Fiala force is
        C¹ at zero slip and at full sliding, so its derivatives there are exact.

    Raises:
        carpool.InputError / carpool.InputTypeError / carpool.ConfigError naming the
        bad value (shapes, dtypes, NaN, unknown model or tire, a bad vehicle row).
    """
    return _core.step_jacobians(
        model, vehicle, x, u, dt_s, integrator, substeps, tire, friction, blend_speed_mps, relaxation_s
    )


def derivative(
    model: str,
    vehicle: Vehicle,
    state: npt.ArrayLike,
    input: npt.ArrayLike,
    blend_speed_mps: float = DEFAULT_BLEND_SPEED_MPS,
    tire: str = "linear",
    friction: float = 1.0,
) -> npt.NDArray[np.float64]:
    """The time derivative ẋ of ``model`` at ``state`` under one ``input`` row.

    Shapes and columns as in :func:`simulate` (``state``: ``(n_states,)``, ``input``:
    ``(n_inputs,)``); steering is clipped the same way; ``tire`` and ``friction`` as in
    :func:`simulate`. Units: the state's per second.
    """
    return _core.derivative(model, vehicle, state, input, blend_speed_mps, tire, friction)


def tire_force(
    tire: str,
    alpha: npt.ArrayLike,
    c_alpha: npt.ArrayLike,
    normal_load: npt.ArrayLike,
    friction: npt.ArrayLike = 1.0,
) -> npt.NDArray[np.float64]:
    """The lateral force curve of one axle, Fy(α) [N], element-wise (§6).

    Args:
        tire: ``"linear"`` (Fy = friction·Cα·α) or ``"fiala"`` (Fy = μ·Fz·(1 − (1 −
            min(z, 1))³)·sign α with z = |tan α|·Cα/(3·μ·Fz); |α| ≥ 90° slides).
        alpha: slip angle α, rad (positive α gives positive Fy).
        c_alpha: cornering stiffness Cα of the axle, N/rad (> 0).
        normal_load: normal load Fz of the axle, N (> 0; unused by ``"linear"``).
        friction: μ for ``"fiala"``, a stiffness factor for ``"linear"`` (> 0).

    The four arguments broadcast together (numpy rules); the result has their
    broadcast shape (a 0-d array for scalars).
    """
    return _core.tire_force(tire, alpha, c_alpha, normal_load, friction)


def axle_loads(vehicle: Vehicle) -> tuple[float, float]:
    """Static normal loads ``(Fzf, Fzr)`` [N] of the front and rear axles:
    m·g·lr/L and m·g·lf/L (no load transfer), as the saturating tire uses them."""
    p = load_vehicle(vehicle) if not isinstance(vehicle, dict) else vehicle
    weight = p["mass_kg"] * GRAVITY_MPS2
    wheelbase = p["lf_m"] + p["lr_m"]
    return weight * p["lr_m"] / wheelbase, weight * p["lf_m"] / wheelbase


def linearize(
    vehicle: Vehicle, vx_mps: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """``(A, B)`` of the linear lateral model ẋ = A·x + B·δ, x = (Vy [m/s], r [rad/s]), §4.

    Args:
        vehicle: preset name, TOML path or dict.
        vx_mps: longitudinal speed Vx to linearize at, m/s (> 0).

    Returns:
        ``A`` of shape ``(2, 2)`` and ``B`` of shape ``(2,)`` (per rad of δ).
    """
    return _core.linearize(vehicle, vx_mps)


def ackermann(vehicle: Vehicle, radius_m: float) -> tuple[float, float]:
    """Front-wheel angles ``(delta_outer_rad, delta_inner_rad)`` for a path of radius ``radius_m``.

    δo = L/(R + lw/2), δi = L/(R − lw/2) (§2); the inner wheel steers more. The radius
    must exceed half the track width.
    """
    return _core.ackermann(vehicle, radius_m)


def understeer_gradient(vehicle: Vehicle) -> float:
    """Understeer gradient K = m·(lr·Cαr − lf·Cαf)/(L·Cαf·Cαr), rad per m/s² (> 0: understeer)."""
    return _core.understeer_gradient(vehicle)


def vehicles() -> list[str]:
    """Names of the built-in vehicle presets (``compact``, ``sedan``, ``suv``, ``light_truck``)."""
    return _core.vehicles()


def load_vehicle(name_or_path: str | os.PathLike[str]) -> dict[str, float]:
    """A vehicle preset as a dict of :data:`VEHICLE_KEYS`: a built-in name or a TOML file path.

    Errors (unknown key, missing key, invalid value) name the file, key and value.
    """
    return _core.load_vehicle(name_or_path)


__all__ = [
    "DEFAULT_BLEND_SPEED_MPS",
    "GRAVITY_MPS2",
    "INPUT_NAMES",
    "INTEGRATORS",
    "JACOBIAN_PARAMS",
    "MODELS",
    "STATE_NAMES",
    "TIRES",
    "VEHICLE_KEYS",
    "BatchVehicle",
    "Vehicle",
    "ackermann",
    "axle_loads",
    "derivative",
    "linearize",
    "load_vehicle",
    "simulate",
    "step",
    "step_jacobians",
    "tire_force",
    "understeer_gradient",
    "vehicles",
]
