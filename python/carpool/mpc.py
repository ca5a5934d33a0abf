"""Nonlinear model-predictive lane keeping: iLQR on the task's vehicle model, batched.

``carpool.controllers.make("mpc", env, horizon=20, iterations=1, **gains)`` builds a
:class:`MpcController`: every control step it solves, for all N envs at once (numpy,
vectorized over N: no per-env Python loop), the finite-horizon problem

    minimize over u_0 … u_{H−1} ∈ [−1, 1]:   Σ_k ℓ(x_k, u_k) + ℓ_H(x_H)
    subject to x_{k+1} = f(x_k, u_k; κ),  x_0 = the (filtered) observation,

by iterative LQR (Li & Todorov 2004; the box as in Tassa, Mansard & Todorov 2014),
warm started from the previous step's solution shifted by one step, and applies u_0.

**Model** (the one the env integrates, at the task's *nominal* parameters: the design
vehicle's preset, the task's tire model and friction, its nominal actuator lag; not the
per-env randomized truth, which a baseline does not know). State x = (e_y [m], e_ψ
[rad], Vy [m/s], r [rad/s], δ [rad]); δ is the road-wheel angle the actuator held over
the last period (the observation's ``steer_rad``). One period of f:

1. actuator (the task's ``[action]``, the same steps as the engine's ``held_steer``):
   a target angle τ, then δ' = δ + a·(τ − δ) with a = 1 − exp(−dt / actuator_lag_s)
   (1 without lag). With a steering rate limit R [rad per period] the control is the
   *rate command* u ∈ [−1, 1]: τ = clip(δ + R·u, ±max_steer), so that the rate limit is
   exactly the box on u (the action sent is τ / max_steer); without one, u is the action
   itself, τ = max_steer·u. The steering angle limit enters through the clip of τ
   (derivative 0 beyond it), not as a constraint;
2. vehicle: one period of the dynamic bicycle model (``docs/equations.md`` §3) with the
   task's tire (§6, ``"linear"`` or ``"fiala"`` at the nominal μ), integrator, sub-steps
   and low-speed blend, holding δ' at the (filtered) observed speed Vx, started in the
   road frame at the foot point (X = 0, Y = e_y, ψ = e_ψ): :func:`carpool.dynamics.step`
   for the rollouts (the env's own arithmetic, bit for bit at nominal parameters) and
   :func:`carpool.dynamics.step_jacobians` for the derivatives (exact forward-mode
   derivatives of the period integrated with ``jacobian_substeps`` sub-steps: 1 by
   default, which gives those of the task's 5 to about 1 % at 1/4 of the cost; set it to
   the task's sub-steps for the exact derivatives of the rollout's map);
3. road: the end pose projected onto the centreline ahead, an arc of the previewed
   curvature κ at the period's midpoint (§5's exact arc projection): the new e_y, e_ψ
   and the distance travelled along the road. κ(s) is the observation's curvature
   previews, linearly interpolated in distance ahead and constant beyond the last (the
   road is assumed known over the preview); its variation with s is left out of the
   derivatives.

**Cost** (Gauss–Newton quadratic, exact here since each term is a square of a residual
linear in (x, u) except where the clips act): over the states x_1 … x_H,

    q_e_y·e_y² + q_e_psi·(e_ψ − e_ψ,ss)² + q_steer·(δ − δ_ss)²       (× ``terminal`` at x_H)

plus over the controls q_steer_rate·((δ_{k+1} − δ_k)/dt)² + r_command·u_k², where
δ_ss = (L + K·V²)·κ and e_ψ,ss = (−lr + m·V²·lf/(L·Cαr))·κ are the linear model's
steady-state steer and sideslip heading on the curvature at the state (the references
of LQR's feed-forward; ``docs/equations.md`` §4). Defaults: :data:`DEFAULT_GAINS` (units
there). They were chosen on ``carpool/LaneKeepingHard-v0`` with seeds apart from the
evaluation seeds (train split seed 7, extreme seed 8, nominal seed 9; 32–64 episodes):
heavier steering-rate and heading weights and a light lateral weight keep the loop
damped under the unknown lag, grip and sensor noise. A tracking-tuned MPC (q_e_y = 4,
q_e_psi = 25, q_steer_rate = 0.5, terminal = 5) tracks the nominal car best (lateral RMS
0.033 m on nominal seed 9, against 0.044 m for the defaults and 0.045 m for LQR) but
leaves the lane in 9 % of train-split episodes (seed 7; the defaults: 0 %);
``docs/tasks.md`` has the numbers.

**Solver.** Each iteration: the derivatives along the current trajectory, stage by
stage (one :func:`~carpool.dynamics.step_jacobians` call of N rows per stage, split
over ``threads`` threads); a backward pass with a Levenberg–Marquardt regularization of
the control Hessian per env, Q̃_uu = Q_uu·(1 + μ), and the box by clamping (the control
is scalar, so the box QP is a clip: where ū + k leaves [−1, 1] the step is clipped and
the feedback gain zeroed, as in clamped iLQR); a forward pass for the step sizes
α ∈ {1, 0.5, 0.2} at once (one :func:`~carpool.dynamics.step` call of 3·N rows per
stage), each env keeping its own best α if it lowers its cost (else its trajectory, and
μ grows ×4; μ shrinks ×4 after a full step). A rollout that produces a non-finite or
absurd state counts as infinite cost. The iteration budget is fixed (a real-time
iteration scheme: warm started, one iteration per step by default; the loop stops early
only when no env expects any improvement).

**Filters.** The hard task's sensors are noisy (up to 5 % of each component's scale:
0.03 rad of steer, more than the 0.0275 rad the rate limit allows per period), and the
rate command is relative to δ, so δ_0 is filtered: the plan's prediction of the held
steer from the last command, corrected by ``steer_filter`` × (observed − predicted);
the speed, constant within an episode, by ``speed_filter`` (not with the longitudinal
action). The other components are used as observed (as LQR uses them).

**Warm start and episode restarts.** The previous solution shifted by one step (the
last control repeated), μ and the filters are kept per env. An env starts cold (u from
a steady-state steering guess, μ = 0, filters at the observation) on the first call,
after :meth:`MpcController.reset` (or ``predict(..., episode_start=mask)``), when the
engine it was made for reports that env's episode step count going back (the batch is
that engine's: same N), and when its observation is far from what the previous plan
predicted: |ΔVx| > 4 m/s, |Δe_y| > 0.5 m or |Δe_ψ| > 0.15 rad. A missed restart costs a
worse initial guess and a few steps of filter transient.

**Limits.** Nominal parameters only (no estimation of μ, stiffness or lag); the speed is
held constant over the horizon (with ``action.longitudinal`` the acceleration command
is 0); the road beyond the preview keeps its last previewed curvature; the cost per
control step is hundreds of times LQR's (``docs/performance.md``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from carpool import dynamics
from carpool._mpc_model import F64, _Preview, _Traj, _wrap
from carpool._mpc_solver import _Solver
from carpool.errors import CarpoolError, ConfigError, InputError, InputTypeError

__all__ = ["DEFAULT_GAINS", "DEFAULT_HORIZON", "DEFAULT_ITERATIONS", "MAX_HORIZON", "MpcController"]

DEFAULT_HORIZON: Final = 20
"""Default horizon, control steps (1 s at the tasks' 20 Hz)."""

DEFAULT_ITERATIONS: Final = 1
"""Default iLQR iterations per control step (warm started)."""

DEFAULT_JACOBIAN_SUBSTEPS: Final = 1
"""Default integration sub-steps of the period whose derivatives the solver uses (the
rollouts integrate with the task's own sub-steps; see the module docs)."""

MAX_HORIZON: Final = 1000
"""Largest horizon accepted, control steps."""

MAX_ITERATIONS: Final = 100
"""Largest iteration count accepted per control step."""

DEFAULT_GAINS: Final[Mapping[str, float]] = {
    "q_e_y": 0.5,  # 1/m²: weight of e_y² per state (1.4 m costs 1)
    "q_e_psi": 200.0,  # 1/rad²: weight of (e_ψ − e_ψ,ss)² (0.07 rad costs 1)
    "q_steer": 1.0,  # 1/rad²: weight of (δ − δ_ss)²
    "q_steer_rate": 4.0,  # s²/rad²: weight of ((δ_{k+1} − δ_k)/dt)² per step (0.5 rad/s costs 1)
    "r_command": 1e-4,  # –: weight of u², u the control in [−1, 1] (keeps Q_uu > 0)
    "terminal": 20.0,  # –: factor on the state cost of x_H
    "steer_filter": 0.25,  # –: gain of the held-steer filter, (0, 1]; 1: the observation as it is
    "speed_filter": 0.2,  # –: gain of the speed filter, (0, 1]; 1: the observation as it is
}
"""The MPC's default cost weights and filter gains (units in the comments; see the module
docs); ``make("mpc", env, **gains)`` overrides them by name. Every weight must be finite
and >= 0, ``q_e_y`` and ``terminal`` > 0; the filter gains in (0, 1]."""

_POSITIVE: Final = ("q_e_y", "terminal")
_FRACTIONS: Final = ("steer_filter", "speed_filter")

_OPTIONS: Final = ("horizon", "iterations", "substeps", "jacobian_substeps", "threads")
"""The integer options, beside the gains."""

_ALPHAS: Final = np.array([1.0, 0.5, 0.2])
"""Step sizes the forward pass tries side by side."""

_MU_GROWTH: Final = 4.0
_MU_START: Final = 1.0
_MU_MAX: Final = 1e8
_MU_FLOOR: Final = 1e-6

# Observation components the model reads.
_OBS_FIELDS: Final = ("e_y_m", "e_psi_rad", "vy_mps", "yaw_rate_radps", "steer_rad", "speed_mps")

# A new episode (or a jump the plan cannot explain): cold start beyond these.
_RESET_SPEED_MPS: Final = 4.0
_RESET_E_Y_M: Final = 0.5
_RESET_E_PSI_RAD: Final = 0.15

_MIN_SPEED_MPS: Final = 0.1


def _check_int(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputTypeError(
            f"controller mpc: {name} must be an int in [{low}, {high}], got {type(value).__name__} {value!r}"
        )
    if not low <= int(value) <= high:
        raise ConfigError(f"controller mpc: {name} must be in [{low}, {high}], got {value!r}")
    return int(value)


def _check_gains(gains: Mapping[str, Any]) -> dict[str, float]:
    out = dict(DEFAULT_GAINS)
    for name, value in gains.items():
        if name not in DEFAULT_GAINS:
            available = ", ".join([*_OPTIONS, *DEFAULT_GAINS])
            raise ConfigError(f"controller mpc: unknown gain {name!r}; available: {available}")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
            raise InputTypeError(
                f"controller mpc: gain `{name}` must be a number, got {type(value).__name__} {value!r}"
            )
        v = float(value)
        if name in _FRACTIONS:
            ok, bound = 0.0 < v <= 1.0, "in (0, 1]"
        elif name in _POSITIVE:
            ok, bound = math.isfinite(v) and v > 0.0, "finite and > 0"
        else:
            ok, bound = math.isfinite(v) and v >= 0.0, "finite and >= 0"
        if not ok:
            raise ConfigError(f"controller mpc: invalid gain `{name}` = {value!r}: must be {bound}")
        out[name] = v
    return out


class MpcController(_Solver):
    """Nonlinear MPC (iLQR) lane keeping for a task's observation batches; see the
    module docs for the formulation. Build it with ``carpool.controllers.make("mpc",
    env, ...)``.

    Call it like the other baselines: ``policy(obs) -> actions`` for (N, obs_dim)
    float32 batches (a single (obs_dim,) observation gives (action_dim,)); ``predict``
    returns ``(actions, None)`` as an SB3 model does. Unlike the classical controllers
    it keeps state between calls (the warm start, per env): feed it one env batch's
    consecutive observations, and :meth:`reset` envs whose episodes restart when that is
    known (restarts are also detected, see the module docs).

    Args:
        engine: The task's engine (``carpool._core.BatchEngine`` or any engine with
            ``obs_names``, ``obs_gain``, ``action_names``, ``dt_s`` and ``config_toml``).
        vehicle: Design for this preset (name or file) instead of the task's vehicle.
        horizon: Horizon H, control steps of the task's ``dt_s`` (int in [1,
            :data:`MAX_HORIZON`]; default 20).
        iterations: iLQR iterations per control step (int in [1, 100]; default 1).
        substeps: Integration sub-steps per period of the rollouts (default: the task's).
        jacobian_substeps: Sub-steps per period of the step whose derivatives the solver
            uses (default 1; the rollouts' count gives their exact derivatives).
        threads: Threads that share the derivative calls (default 1).
        **gains: Cost weights and filter gains over :data:`DEFAULT_GAINS`; unknown names
            raise ``ConfigError``, bad values ``ConfigError`` / ``InputTypeError``
            (an int option of the wrong type or range too), naming the value.
    """

    def __init__(
        self,
        engine: Any,
        *,
        vehicle: str | None = None,
        horizon: Any = DEFAULT_HORIZON,
        iterations: Any = DEFAULT_ITERATIONS,
        substeps: Any = None,
        jacobian_substeps: Any = DEFAULT_JACOBIAN_SUBSTEPS,
        threads: Any = 1,
        **gains: Any,
    ) -> None:
        self._horizon = _check_int("horizon", horizon, 1, MAX_HORIZON)
        self._iterations = _check_int("iterations", iterations, 1, MAX_ITERATIONS)
        self._jac_substeps = _check_int("jacobian_substeps", jacobian_substeps, 1, 10_000)
        self._threads = _check_int("threads", threads, 1, 256)
        self._pool: ThreadPoolExecutor | None = None
        self._gains = _check_gains(gains)
        for member in ("obs_names", "obs_gain", "action_names", "dt_s", "config_toml"):
            if not hasattr(engine, member):
                raise InputTypeError(f"controller mpc needs an engine with `{member}`; got {type(engine).__name__}")
        cfg = tomllib.loads(engine.config_toml())
        names = list(engine.obs_names)
        missing = [f for f in _OBS_FIELDS if f not in names]
        if missing:
            raise ConfigError(f"controller mpc: the observation lacks {missing} (it has {names})")
        self._cols = np.array([names.index(f) for f in _OBS_FIELDS])
        preview = [float(d) for d in cfg["observation"]["preview_distances_m"]]
        # The observation's own previews; a history's frames (`curvature_0m_1pm@t-1`) are not.
        curvature_cols = [i for i, nm in enumerate(names) if nm.startswith("curvature_") and "@" not in nm]
        if len(curvature_cols) != len(preview):
            raise ConfigError(
                f"controller mpc: {len(curvature_cols)} curvature observations for {len(preview)} preview distances"
            )
        order = np.argsort(preview, kind="stable")
        self._preview_m: F64 = np.asarray(preview, np.float64)[order]
        self._preview_cols = np.asarray(curvature_cols, np.int64)[order]
        self._inv_gain: F64 = 1.0 / np.asarray(engine.obs_gain, np.float64)
        self._action_dim = len(engine.action_names)
        self._dt = float(engine.dt_s)

        if vehicle is not None and not isinstance(vehicle, str):
            raise InputTypeError(f"vehicle must be a preset name or a path (str), got {type(vehicle).__name__}")
        self._vehicle_name = vehicle if vehicle is not None else str(cfg["vehicle"])
        veh = dynamics.load_vehicle(self._vehicle_name)
        self._veh: dict[str, float] = {k: float(veh[k]) for k in dynamics.VEHICLE_KEYS}
        self._tire = str(cfg["tire"])
        self._friction = float(cfg["friction"])
        self._integrator = str(cfg["integrator"])
        self._substeps = int(cfg["substeps"]) if substeps is None else _check_int("substeps", substeps, 1, 10_000)
        blend = cfg["low_speed_blend"]
        self._blend = float(blend["blend_speed_mps"])
        self._relax = float(blend["relaxation_s"])
        act = cfg["action"]
        self._max_steer = float(self._veh["max_steer_rad"])
        self._rate = float(act["steer_rate_limit_radps"]) * self._dt  # rad per period; 0: none
        lag = float(act["actuator_lag_s"])
        self._lag_alpha = 1.0 - math.exp(-self._dt / lag) if lag > 0.0 else 1.0
        # Steady-state references of the linear model at the nominal stiffnesses (the
        # linear tire's `friction` scales them; the Fiala tire's slope at 0 is Cα).
        scale = self._friction if self._tire == "linear" else 1.0
        cf = self._veh["c_alpha_front_n_per_rad"] * scale
        cr = self._veh["c_alpha_rear_n_per_rad"] * scale
        m, lf, lr = self._veh["mass_kg"], self._veh["lf_m"], self._veh["lr_m"]
        wheelbase = lf + lr
        self._wheelbase = wheelbase
        self._understeer = m * (lr * cr - lf * cf) / (wheelbase * cf * cr)
        self._sideslip_coef = m * lf / (wheelbase * cr)
        self._lr = lr

        # Warm start, per env (sized on the first call).
        self._n = 0
        self._u_warm: F64 = np.zeros((self._horizon, 0))
        self._mu: F64 = np.zeros(0)
        self._cold: npt.NDArray[np.bool_] = np.zeros(0, np.bool_)
        self._x1_pred: F64 = np.zeros((0, 5))
        self._vx_est: F64 = np.zeros(0)
        self._steps_prev: npt.NDArray[np.int64] | None = None
        self._engine = engine
        self._longitudinal = bool(act["longitudinal"])
        self._last: _Traj | None = None
        self._cost_start: F64 = np.zeros(0)

    # ------------------------------------------------------------------ interface
    @property
    def name(self) -> str:
        """``"mpc"``."""
        return "mpc"

    @property
    def vehicle(self) -> str:
        """The vehicle preset (or file) the model uses."""
        return self._vehicle_name

    @property
    def gains(self) -> dict[str, float]:
        """The cost weights and filter gains in use (see :data:`DEFAULT_GAINS`; the
        integer options are :attr:`horizon` and :attr:`iterations`)."""
        return dict(self._gains)

    @property
    def horizon(self) -> int:
        """The horizon H, control steps."""
        return self._horizon

    @property
    def iterations(self) -> int:
        """iLQR iterations per control step."""
        return self._iterations

    def reset(self, mask: npt.ArrayLike | None = None) -> None:
        """Forgets the warm start of every env (``mask`` None) or of the envs where the
        bool (N,) ``mask`` is True: their next solve starts cold."""
        if mask is None:
            self._n = 0
            return
        m = np.asarray(mask, dtype=np.bool_).reshape(-1)
        if self._n == 0:
            return
        if m.shape != (self._n,):
            raise InputError(f"mpc reset: mask must have shape ({self._n},), got {m.shape}")
        self._cold |= m

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3-style: ``(actions, None)``; ``episode_start`` (bool (N,), optional) marks
        envs whose episode starts with this observation (they start cold)."""
        if episode_start is not None:
            o = np.asarray(observation)
            n = 1 if o.ndim == 1 else o.shape[0]
            if self._n == n:
                self.reset(np.asarray(episode_start, np.bool_).reshape(-1))
        return self(observation), None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, action_dim) float32 in [−1, 1] for observations (N, obs_dim)
        (steer command; a second, acceleration component is 0)."""
        o = np.asarray(obs)
        single = o.ndim == 1
        if single:
            o = o.reshape(1, -1)
        if o.ndim != 2 or o.shape[1] != len(self._inv_gain):
            raise InputError(f"mpc: observations must have shape (N, {len(self._inv_gain)}), got {np.shape(obs)}")
        if o.dtype.kind not in "fiu":
            raise InputTypeError(f"mpc: observations must be a float array, got dtype {o.dtype}")
        si = o.astype(np.float64) * self._inv_gain
        si[~np.isfinite(si)] = 0.0
        steer = self._solve(si)
        out = np.zeros((si.shape[0], self._action_dim), np.float32)
        out[:, 0] = np.clip(steer / self._max_steer, -1.0, 1.0)
        return out[0] if single else out

    @property
    def plan(self) -> dict[str, np.ndarray]:
        """The last solve's plan: ``x`` (H+1, N, 5) predicted states (e_y [m], e_ψ [rad],
        Vy [m/s], r [rad/s], δ [rad]), ``u`` (H, N) controls in [−1, 1] (rate commands
        with a rate limit, else actions), ``s_m`` (H+1, N) distance along the road [m],
        ``cost`` (N,) and ``cost_start`` (N,), the cost of the initial guess (the warm
        start, or the cold guess) before the iterations. Empty before the first call."""
        t = self._last
        if t is None:
            return {}
        return {
            "x": t.x.copy(),
            "u": t.u.copy(),
            "s_m": t.s.copy(),
            "cost": t.cost.copy(),
            "cost_start": self._cost_start.copy(),
        }

    def close(self) -> None:
        """Stops the helper threads (``threads`` > 1); the controller stays usable (they
        restart on demand)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __repr__(self) -> str:
        return (
            f"carpool.mpc.MpcController(vehicle={self.vehicle!r}, horizon={self._horizon}, "
            f"iterations={self._iterations}, gains={self.gains})"
        )

    def _episode_steps(self, n: int) -> npt.NDArray[np.int64] | None:
        """The engine's step count of each env's episode, when the controller's engine
        has them for N envs (None otherwise)."""
        steps = getattr(self._engine, "episode_steps", None)
        if steps is None or getattr(self._engine, "num_envs", -1) != n:
            return None
        buf = np.zeros(n, np.uint32)
        try:
            steps(buf)
        except (CarpoolError, TypeError, ValueError):
            return None
        return buf.astype(np.int64)

    def _prepare(self, n: int, x0: F64, vx: F64) -> None:
        """Sizes the warm start for N envs, marks the envs to start cold (see the module
        docs) and sets their filtered steer and speed."""
        steps = self._episode_steps(n)
        if n != self._n:
            self._n = n
            self._u_warm = np.zeros((self._horizon, n))
            self._mu = np.zeros(n)
            self._cold = np.ones(n, np.bool_)
            self._x1_pred = x0.copy()
            self._vx_est = vx.copy()
        else:
            self._cold |= (
                (np.abs(vx - self._vx_est) > _RESET_SPEED_MPS)
                | (np.abs(x0[:, 0] - self._x1_pred[:, 0]) > _RESET_E_Y_M)
                | (np.abs(_wrap(x0[:, 1] - self._x1_pred[:, 1])) > _RESET_E_PSI_RAD)
            )
            if steps is not None and self._steps_prev is not None:
                self._cold |= steps < self._steps_prev
        self._steps_prev = steps
        # Filters (the observation is noisy): the held steer, predicted by the plan from
        # the last command, corrected by the observed one; the speed (constant within an
        # episode unless the task has the longitudinal action) averaged.
        cold = self._cold
        b_steer = self._gains["steer_filter"]
        b_speed = 1.0 if self._longitudinal else self._gains["speed_filter"]
        steer_pred = self._x1_pred[:, 4]
        x0[:, 4] = np.where(cold, x0[:, 4], steer_pred + b_steer * (x0[:, 4] - steer_pred))
        self._vx_est = np.where(cold, vx, self._vx_est + b_speed * (vx - self._vx_est))

    def _solve(self, si: F64) -> F64:
        """The road-wheel angle target [rad] to command for each env, from observations
        in SI units (N, obs_dim); updates the warm start."""
        n = si.shape[0]
        x0 = np.ascontiguousarray(si[:, self._cols[:5]])
        previewed = np.ascontiguousarray(si[:, self._preview_cols])
        self._prepare(n, x0, np.maximum(si[:, self._cols[5]], _MIN_SPEED_MPS))
        vx = self._vx_est.copy()
        cold = self._cold.copy()
        self._mu[cold] = 0.0
        dss, hss = self._refs(vx)
        na = len(_ALPHAS)
        # The candidates of the line search, stacked: row a·N + i is env i at step _ALPHAS[a].
        x0_c = np.tile(x0, (na, 1))
        vx_c, dss_c, hss_c = np.tile(vx, na), np.tile(dss, na), np.tile(hss, na)
        preview = _Preview(previewed, self._preview_m, n)
        preview_c = _Preview(previewed, self._preview_m, na * n)
        alpha_c = np.repeat(_ALPHAS, n)
        t = self._rollout(x0, vx, preview, dss, hss, u_open=self._u_warm, cold=cold)
        self._cost_start = t.cost.copy()
        for _ in range(self._iterations):
            k_ff, k_fb, dv = self._backward(t, vx, dss, hss)
            if float(np.max(-dv)) < 1e-12:
                break
            ref = _Traj(
                np.tile(t.x, (1, na, 1)),
                np.tile(t.u, (1, na)),
                t.s,
                t.kap_step,
                t.kap_ref,
                t.rate,
                t.cost,
            )
            c = self._rollout(
                x0_c,
                vx_c,
                preview_c,
                dss_c,
                hss_c,
                ref=ref,
                k_ff=np.tile(k_ff, (1, na)),
                k_fb=np.tile(k_fb, (1, na, 1)),
                alphas=alpha_c,
            )
            costs = c.cost.reshape(na, n)
            best = np.argmin(costs, axis=0)  # the first (largest α) among equal costs
            best_cost = costs[best, np.arange(n)]
            accept = best_cost < t.cost
            rows = best * n + np.arange(n)
            sel = np.flatnonzero(accept)
            if sel.size:
                r = rows[sel]
                t.x[:, sel] = c.x[:, r]
                t.u[:, sel] = c.u[:, r]
                t.s[:, sel] = c.s[:, r]
                t.kap_step[:, sel] = c.kap_step[:, r]
                t.kap_ref[:, sel] = c.kap_ref[:, r]
                t.rate[:, sel] = c.rate[:, r]
                t.cost[sel] = best_cost[sel]
            full = accept & (best == 0)
            self._mu = np.where(full, self._mu / _MU_GROWTH, self._mu)
            self._mu[self._mu < _MU_FLOOR] = 0.0
            self._mu = np.where(accept, self._mu, np.minimum(np.maximum(self._mu * _MU_GROWTH, _MU_START), _MU_MAX))
        self._last = t
        # The command of the first stage, and the warm start of the next call.
        tgt, _, _ = self._target(x0[:, 4], t.u[0])
        self._u_warm = np.concatenate([t.u[1:], t.u[-1:]], axis=0)
        self._x1_pred = t.x[1].copy()
        self._cold[:] = False
        return tgt
