"""The exact step Jacobians of a vector env's envs at their current states (what
:meth:`carpool.VectorEnv.jacobians` returns): the engine's model states and next
inputs, fed to :func:`carpool.dynamics.step_jacobians` with each env's drawn
parameters and the task's integration settings."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from typing import Any

import numpy as np

from carpool.engine import F32, Engine
from carpool.errors import ConfigError, InputError

__all__ = ["env_jacobians", "model_config"]

_STATE = ("x_m", "y_m", "yaw_rad", "vy_mps", "yaw_rate_radps")


def model_config(config_toml: str) -> dict[str, Any]:
    """The task's integration settings from its resolved config (TOML text: every key
    is there): ``integrator``, ``substeps``, ``tire``, ``blend_speed_mps``,
    ``relaxation_s``, ``longitudinal``."""
    cfg = tomllib.loads(config_toml)
    return {
        "integrator": cfg["integrator"],
        "substeps": int(cfg["substeps"]),
        "tire": cfg["tire"],
        "blend_speed_mps": float(cfg["low_speed_blend"]["blend_speed_mps"]),
        "relaxation_s": float(cfg["low_speed_blend"]["relaxation_s"]),
        "longitudinal": bool(cfg["action"]["longitudinal"]),
    }


def env_jacobians(
    core: Engine, cfg: Mapping[str, Any], actions: F32, params: Mapping[str, np.ndarray], dt_s: float
) -> dict[str, Any]:
    """Every env's next state and its exact derivatives (see
    :meth:`carpool.VectorEnv.jacobians`, whose docs give the meaning of each output).

    Args:
        core: The engine; it must report ``model_state_names``, ``model_states``,
            ``next_input_names`` and ``next_inputs`` (the in-process one does).
        cfg: :func:`model_config` of the task.
        actions: float32 (N, action_dim), shape checked (finiteness is checked here).
        params: Each env's parameters, as :meth:`carpool.VectorEnv.get_params` gives them.
        dt_s: The control period, s.

    Returns:
        ``x`` (N, 5), ``u`` (N, 2), ``x_next``, ``dx``, ``du``, ``dparams`` and
        ``dsteer_daction`` (N,).
    """
    from carpool import dynamics

    names = list(getattr(core, "model_state_names", ()))
    if not names or not hasattr(core, "next_input_names"):
        raise InputError(f"this env's engine ({type(core).__name__}) does not report its model state")
    if cfg["longitudinal"]:
        raise ConfigError("jacobians() needs a task without action.longitudinal (Vx changes inside the period there)")
    if not np.all(np.isfinite(actions)):
        bad = np.argwhere(~np.isfinite(actions))[0]
        raise InputError(f"actions[{bad[0]}, {bad[1]}] = {actions[tuple(bad)]} is not finite")
    n = actions.shape[0]
    buf = np.empty((n, len(names)), np.float64)
    getattr(core, "model_states")(buf)  # noqa: B009 -- optional engine member
    col = {name: buf[:, j] for j, name in enumerate(names)}
    # The inputs the next step holds, from the engine's own actuator code (scale, rate
    # limit, lag: the same bits as the step).
    nxt_names = list(getattr(core, "next_input_names"))  # noqa: B009 -- optional engine member
    nxt = np.empty((n, len(nxt_names)), np.float64)
    getattr(core, "next_inputs")(actions, nxt)  # noqa: B009 -- optional engine member
    nxt_col = {name: nxt[:, j] for j, name in enumerate(nxt_names)}
    x = np.stack([col[k] for k in _STATE], axis=1)
    u = np.stack([nxt_col["vx_mps"], nxt_col["steer_rad"]], axis=1)
    linear_tire = cfg["tire"] == "linear"
    vehicle: dict[str, Any] = {k: params[k] for k in dynamics.VEHICLE_KEYS}
    out = dynamics.step_jacobians(
        "dynamic",
        vehicle,
        x,
        u,
        dt_s,
        integrator=cfg["integrator"],
        substeps=cfg["substeps"],
        tire=cfg["tire"],
        friction=1.0 if linear_tire else params["friction"],
        blend_speed_mps=cfg["blend_speed_mps"],
        relaxation_s=cfg["relaxation_s"],
    )
    if linear_tire:
        # Computed at factor 1 on the drawn stiffnesses c = c0·f: ∂/∂f = (∂/∂1)/f.
        out["dparams"]["friction"] = out["dparams"]["friction"] / params["friction"][:, None]
    out["x"], out["u"] = x, u
    out["dsteer_daction"] = nxt_col["dsteer_daction"].copy()
    return out
