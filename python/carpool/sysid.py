"""Identification of a vehicle's parameters from logged states and inputs.

:func:`fit` finds the parameters (cornering stiffnesses, yaw inertia, mass, friction:
the names :meth:`carpool.VectorEnv.get_params` uses) that make the model's one-period
predictions match a log: Levenberg–Marquardt on the one-step prediction error, with
the exact parameter derivatives of :func:`carpool.dynamics.step_jacobians` (no finite
differences). Many logs (every env of a :class:`carpool.VectorEnv` rollout) are fitted
at once, each with its own parameters.

    result = carpool.sysid.fit(states, inputs, dt_s=0.05, vehicle="sedan")
    result["c_alpha_front_n_per_rad"], result.std_errors["c_alpha_front_n_per_rad"]

What can be recovered depends on the excitation: the stiffnesses and yaw inertia need
steering that moves the lateral states; μ (``tire="fiala"``) needs a log that reaches
the grip limit; with ``tire="linear"`` friction only scales the stiffnesses, so it
cannot be fitted beside them. A parameter the log does not determine is an error, not
a silent nonsense value.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from carpool import dynamics
from carpool.errors import ConfigError, InputError

FITTABLE: tuple[str, ...] = tuple(dynamics.JACOBIAN_PARAMS)
"""The parameters :func:`fit` can identify."""

DEFAULT_PARAMS: tuple[str, ...] = ("c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad", "yaw_inertia_kgm2")
"""What :func:`fit` identifies by default: the lateral parameters random steering excites."""

MAX_CONDITION = 1e7
"""Largest condition number of the Jacobian (unit columns) of an identifiable fit."""


@dataclass(frozen=True)
class FitResult(Mapping[str, Any]):
    """What :func:`fit` found; ``result[name]`` is a fitted parameter.

    One log: floats; several (a leading batch axis): ``(B,)`` arrays, one per log.
    """

    estimates: dict[str, Any]
    """Fitted value of each parameter (its unit: kg, kg·m², N/rad, or 1 for friction)."""
    std_errors: dict[str, Any]
    """Standard error of each fitted value, from the residual variance and the Jacobian
    at the fit (0 for a noise-free log the model fits exactly)."""
    rms_residual: Any
    """Root mean square of the weighted one-step prediction errors at the fit."""
    iterations: Any
    """Levenberg–Marquardt iterations taken."""
    converged: Any
    """Whether the relative decrease of the cost fell below ``rtol``."""
    n_transitions: Any
    """Transitions (pairs of consecutive states) used."""
    state_weights: np.ndarray = field(repr=False)
    """The weight of each state column in the prediction error (1 / unit)."""

    def __getitem__(self, name: str) -> Any:
        return self.estimates[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.estimates)

    def __len__(self) -> int:
        return len(self.estimates)


def _check_params(params: Sequence[str]) -> list[str]:
    names = [params] if isinstance(params, str) else list(params)
    if not names:
        raise ConfigError(f"params is empty; fit any of {list(FITTABLE)}")
    for name in names:
        if name not in FITTABLE:
            raise ConfigError(f"cannot fit {name!r}; fit any of {list(FITTABLE)}")
    if len(set(names)) != len(names):
        raise ConfigError(f"params names a parameter twice: {names}")
    return names


def _as_logs(states: npt.ArrayLike, inputs: npt.ArrayLike, model: str) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(B, T+1, ns)`` states and ``(B, T, ni)`` inputs, and whether there was a batch axis."""
    if model not in dynamics.STATE_NAMES:
        raise ConfigError(f"unknown model {model!r}; one of {list(dynamics.STATE_NAMES)}")
    ns, ni = len(dynamics.STATE_NAMES[model]), len(dynamics.INPUT_NAMES[model])
    try:
        x = np.asarray(states, dtype=np.float64)
        u = np.asarray(inputs, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise InputError(f"states and inputs must be arrays of numbers: {e}") from e
    batched = x.ndim == 3
    if not batched:
        x = x[None]
        u = u[None] if u.ndim == 2 else u  # a wrong shape is reported below
    if x.ndim != 3 or x.shape[2] != ns:
        raise InputError(f"states must have shape (T+1, {ns}) or (B, T+1, {ns}) for {model!r}, got {np.shape(states)}")
    want = (x.shape[0], x.shape[1] - 1, ni)
    if u.shape != want:
        raise InputError(
            f"inputs must have shape {want[1:] if not batched else want} (one row per transition), "
            f"got {np.shape(inputs)}"
        )
    for name, a in (("states", x), ("inputs", u)):
        if not np.all(np.isfinite(a)):
            bad = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
            at = bad if batched else bad[1:]
            raise InputError(f"{name}{list(at)} = {a[bad]} is not finite")
    return x, u, batched


def _vehicle_rows(vehicle: dynamics.BatchVehicle, batch: int) -> dict[str, np.ndarray]:
    """The vehicle of each log as (B,) arrays of every :data:`~carpool.dynamics.VEHICLE_KEYS`."""
    named = isinstance(vehicle, str) or hasattr(vehicle, "__fspath__")
    v = dynamics.load_vehicle(vehicle) if named else vehicle  # type: ignore[arg-type]
    if not isinstance(v, Mapping):
        raise InputError(f"vehicle must be a preset name, a TOML path or a dict, got {type(vehicle).__name__}")
    missing = [k for k in dynamics.VEHICLE_KEYS if k not in v]
    if missing:
        raise ConfigError(f"vehicle lacks {missing}; a vehicle dict has {list(dynamics.VEHICLE_KEYS)}")
    out: dict[str, np.ndarray] = {}
    for k in dynamics.VEHICLE_KEYS:
        try:
            out[k] = np.broadcast_to(np.asarray(v[k], dtype=np.float64), (batch,)).copy()
        except ValueError as e:
            raise InputError(f"vehicle[{k!r}] must be a number or ({batch},), got shape {np.shape(v[k])}") from e
    return out


def fit(
    states: npt.ArrayLike,
    inputs: npt.ArrayLike,
    dt_s: float,
    model: str = "dynamic",
    vehicle: dynamics.BatchVehicle = "sedan",
    params: Sequence[str] = DEFAULT_PARAMS,
    tire: str = "linear",
    friction: float | npt.ArrayLike = 1.0,
    integrator: str = "rk4",
    substeps: int = 1,
    mask: npt.ArrayLike | None = None,
    state_weights: npt.ArrayLike | None = None,
    max_iterations: int = 50,
    rtol: float = 1e-12,
    blend_speed_mps: float = dynamics.DEFAULT_BLEND_SPEED_MPS,
    relaxation_s: float = 0.05,
) -> FitResult:
    """Fits ``params`` of ``model`` to logged states and inputs.

    Args:
        states: the logged states, ``(T+1, n_states)``, or ``(B, T+1, n_states)`` for B
            logs fitted at once (columns of :data:`carpool.dynamics.STATE_NAMES`).
        inputs: the input held over each period, ``(T, n_inputs)`` or ``(B, T,
            n_inputs)`` (:data:`carpool.dynamics.INPUT_NAMES`).
        dt_s: the period between logged states, s.
        model, tire, integrator, substeps, blend_speed_mps, relaxation_s: the model the
            predictions use, as in :func:`carpool.dynamics.step`.
        vehicle: the known parameters and the starting guess of the fitted ones: a
            preset name, a TOML path, or a dict of numbers or ``(B,)`` arrays.
        params: names of the parameters to fit, from :data:`FITTABLE`.
        friction: μ (fiala) or the stiffness factor (linear): the starting guess when
            fitted, else known; a number or ``(B,)``.
        mask: bool ``(T,)`` or ``(B, T)``: the transitions to use (default all), e.g.
            False across an episode's reset.
        state_weights: the weight of each state column in the prediction error
            (default: 1 / the RMS change of that column over one period).
        max_iterations: Levenberg–Marquardt iterations at most.
        rtol: converged when an accepted step lowers the cost by less than this
            fraction.

    Returns:
        A :class:`FitResult`: ``result[name]`` and ``result.std_errors[name]``.

    Raises:
        carpool.ConfigError: an unknown parameter, model, tire or vehicle key.
        carpool.InputError: shapes, NaN, too few transitions, or a log that does not
            determine the parameters (the message names them).
    """
    names = _check_params(params)
    x_all, u_all, batched = _as_logs(states, inputs, model)
    b, t, ns = x_all.shape[0], x_all.shape[1] - 1, x_all.shape[2]
    k = len(names)
    try:
        use = np.ones((b, t), np.bool_) if mask is None else np.broadcast_to(np.asarray(mask, np.bool_), (b, t))
    except ValueError as e:
        raise InputError(f"mask must have shape ({t},) or ({b}, {t}), got {np.asarray(mask).shape}") from e
    used = use.sum(axis=1)
    if np.any(used < max(10, 2 * k)):
        worst = int(np.argmin(used))
        raise InputError(
            f"too short a log: {int(used[worst])} transitions{f' in log {worst}' if batched else ''}; "
            f"fitting {k} parameter(s) needs at least {max(10, 2 * k)}"
        )
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise InputError(f"max_iterations must be an int >= 1, got {max_iterations!r}")
    veh = _vehicle_rows(vehicle, b)
    try:
        mu = np.broadcast_to(np.asarray(friction, dtype=np.float64), (b,)).copy()
    except ValueError as e:
        raise InputError(f"friction must be a number or ({b},), got shape {np.shape(friction)}") from e
    x0, x1 = x_all[:, :-1], x_all[:, 1:]
    step_change = (x1 - x0)[use]
    if state_weights is None:
        rms = np.sqrt(np.mean(step_change**2, axis=0))
        w = np.where(rms > 0, 1.0 / np.where(rms > 0, rms, 1.0), 1.0)
    else:
        w = np.asarray(state_weights, np.float64)
        if w.shape != (ns,) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise InputError(f"state_weights must be ({ns},) finite numbers >= 0, got {state_weights!r}")
    xr, ur = x0.reshape(b * t, ns), u_all.reshape(b * t, -1)
    target = x1.reshape(b * t, ns)
    rows_used = use.reshape(b * t)

    def current(name: str) -> np.ndarray:
        return mu if name == "friction" else veh[name]

    scale = np.stack([np.abs(current(n)) + 1e-12 for n in names], axis=1)  # (B, k): relative steps

    # The rows every prediction shares (the known parameters, one row per transition),
    # built once; a prediction sets only the fitted ones.
    fixed_rows: dict[str, Any] = {
        "vehicle": {key: np.repeat(a, t) for key, a in veh.items()},
        "friction": np.repeat(mu, t),
    }
    kw: dict[str, Any] = {
        "integrator": integrator,
        "substeps": substeps,
        "tire": tire,
        "blend_speed_mps": blend_speed_mps,
        "relaxation_s": relaxation_s,
    }
    mask_rows = rows_used[:, None]

    def args(values: np.ndarray) -> tuple[dict[str, Any], np.ndarray]:
        """The vehicle rows and friction rows at per-log parameter values (B, k)."""
        vehicle = dict(fixed_rows["vehicle"])
        friction = fixed_rows["friction"]
        for j, name in enumerate(names):
            if name == "friction":
                friction = np.repeat(values[:, j], t)
            else:
                vehicle[name] = np.repeat(values[:, j], t)
        return vehicle, friction

    def residuals(xn: np.ndarray) -> np.ndarray:
        """Weighted one-step errors (B, T·ns) of the predictions ``xn``."""
        res: np.ndarray = (((xn - target) * w) * mask_rows).reshape(b, t * ns)
        return res

    def cost_at(values: np.ndarray) -> np.ndarray:
        vehicle, friction = args(values)
        res = residuals(dynamics.step(model, vehicle, xr, ur, dt_s, friction=friction, **kw))
        cost: np.ndarray = 0.5 * np.einsum("bi,bi->b", res, res)
        return cost

    def linearize(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The residuals (B, T·ns) and their Jacobian (B, T·ns, k) in the relative
        parametrization."""
        vehicle, friction = args(values)
        out = dynamics.step_jacobians(model, vehicle, xr, ur, dt_s, friction=friction, **kw)
        jac = np.stack([out["dparams"][name] * w * mask_rows for name in names], axis=-1)
        return residuals(out["x_next"]), jac.reshape(b, t * ns, k) * scale[:, None, :]

    p = np.stack([current(n) for n in names], axis=1).astype(np.float64)
    lam = np.full(b, 1e-3)
    iterations = np.zeros(b, np.int64)
    converged = np.zeros(b, np.bool_)
    res, jac = linearize(p)
    cost = 0.5 * np.einsum("bi,bi->b", res, res)
    _check_identifiable(jac, names, batched)
    for _ in range(max_iterations):
        active = ~converged
        if not active.any():
            break
        a = np.einsum("bik,bil->bkl", jac, jac)
        g = np.einsum("bik,bi->bk", jac, res)
        diag = np.einsum("bkk->bk", a)
        damped = a + lam[:, None, None] * np.einsum("bk,kl->bkl", np.maximum(diag, 1e-300), np.eye(k))
        delta = -np.linalg.solve(damped, g[..., None])[..., 0]
        trial = p + delta * scale
        ok = np.all(trial > 0, axis=1) & active
        trial = np.where(ok[:, None], trial, p)
        cost_t = cost_at(trial)
        better = ok & (cost_t < cost)
        iterations += active
        drop = np.where(better, (cost - cost_t) / np.maximum(cost, 1e-300), 0.0)
        tiny_step = np.max(np.abs(delta), axis=1) < 1e-10  # relative: the fit cannot move
        converged |= better & ((drop < rtol) | (cost_t == 0.0) | tiny_step)
        converged |= active & ~better & (lam > 1e12)
        p = np.where(better[:, None], trial, p)
        lam = np.where(better, np.maximum(lam / 3.0, 1e-12), lam * 4.0)
        if better.any():
            res, jac = linearize(p)
            cost = 0.5 * np.einsum("bi,bi->b", res, res)
    a = np.einsum("bik,bil->bkl", jac, jac)
    m = used * ns
    sigma2 = 2.0 * cost / np.maximum(m - k, 1)
    cov = np.linalg.pinv(a) * sigma2[:, None, None]
    std = np.sqrt(np.maximum(np.einsum("bkk->bk", cov), 0.0)) * scale
    rms = np.sqrt(2.0 * cost / np.maximum(m, 1))

    def out(a: np.ndarray) -> Any:
        return a if batched else a[0].item()

    return FitResult(
        estimates={name: out(p[:, j]) for j, name in enumerate(names)},
        std_errors={name: out(std[:, j]) for j, name in enumerate(names)},
        rms_residual=out(rms),
        iterations=out(iterations),
        converged=out(converged),
        n_transitions=out(used),
        state_weights=w,
    )


def _check_identifiable(jac: np.ndarray, names: list[str], batched: bool) -> None:
    """Refuses a log whose prediction error does not determine every parameter: a
    parameter it does not depend on, or parameters it only depends on together."""
    norms = np.sqrt(np.einsum("bik,bik->bk", jac, jac))
    for b in range(jac.shape[0]):
        where = f" (log {b})" if batched else ""
        flat = [names[j] for j in range(len(names)) if not norms[b, j] > 0]
        if flat:
            raise InputError(f"{flat} not identifiable from this log{where}: the predictions do not depend on them")
        unit = jac[b] / norms[b]
        s = np.linalg.svd(unit, compute_uv=False)
        cond = s[0] / s[-1] if s[-1] > 0 else np.inf
        if not cond < MAX_CONDITION:
            raise InputError(
                f"{names} not identifiable together from this log{where}: their effects on the predictions are "
                f"(nearly) proportional (condition number {cond:.3g}); excite the vehicle more, or fit fewer"
            )


__all__ = ["DEFAULT_PARAMS", "FITTABLE", "FitResult", "fit"]
