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

import itertools
import math
import tomllib
from collections.abc import Mapping
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from carpool import dynamics
from carpool.errors import CarpoolError, ConfigError, InputError, InputTypeError

__all__ = ["DEFAULT_GAINS", "DEFAULT_HORIZON", "DEFAULT_ITERATIONS", "MAX_HORIZON", "MpcController"]

F64 = npt.NDArray[np.float64]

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

_MIN_ROWS_PER_THREAD: Final = 256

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


def _wrap(a: F64) -> F64:
    """Angles wrapped into [−π, π] (as they are when within it)."""
    if float(np.max(np.abs(a), initial=0.0)) <= math.pi:
        return a
    return np.asarray((a + math.pi) % (2.0 * math.pi) - math.pi, dtype=np.float64)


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


class _Traj:
    """A batch of trajectories: states (H+1, M, 5), controls (H, M), distances ahead (H+1,
    M) [m], the curvature of each period (H, M) and at each state (H, M) [1/m], the
    steering rate of each period (H, M) [rad/s], and the cost (M,)."""

    __slots__ = ("cost", "kap_ref", "kap_step", "rate", "s", "u", "x")

    def __init__(self, x: F64, u: F64, s: F64, kap_step: F64, kap_ref: F64, rate: F64, cost: F64) -> None:
        self.x, self.u, self.s, self.kap_step, self.kap_ref, self.rate, self.cost = (
            x,
            u,
            s,
            kap_step,
            kap_ref,
            rate,
            cost,
        )


class _Preview:
    """The previewed curvature of N envs as pieces: on interval j of the preview
    distances, κ = k0[i·(P−1) + j] + slope[...]·(s − d_j); ``base`` (M,) the offset of
    each row's env (rows may repeat envs)."""

    __slots__ = ("base", "k0", "slope")

    def __init__(self, preview: F64, d: F64, rows: int) -> None:
        n, p = preview.shape
        if p >= 2:
            gap = np.diff(d)
            slope = np.diff(preview, axis=1) / np.where(gap > 0.0, gap, np.inf)
            self.k0: F64 = np.ascontiguousarray(preview[:, :-1]).reshape(-1)
            self.slope: F64 = np.ascontiguousarray(slope).reshape(-1)
            width = p - 1
        else:
            self.k0 = np.ascontiguousarray(preview[:, :1]).reshape(-1) if p else np.zeros(n)
            self.slope = np.zeros_like(self.k0)
            width = 1
        self.base = (np.arange(rows) % max(n, 1)) * width


class MpcController:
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
        curvature_cols = [i for i, nm in enumerate(names) if nm.startswith("curvature_")]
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

    # ------------------------------------------------------------------ the model
    def _target(self, delta: F64, u: F64) -> tuple[F64, F64, F64]:
        """The actuator's target angle τ [rad] and ∂τ/∂δ, ∂τ/∂u."""
        ms = self._max_steer
        if self._rate > 0.0:
            raw = delta + self._rate * u
            inside = (np.abs(raw) < ms).astype(np.float64)
            return np.minimum(np.maximum(raw, -ms), ms), inside, inside * self._rate
        return ms * u, np.zeros_like(u), np.full_like(u, ms)

    def _kappa(self, s: F64, road: _Preview) -> F64:
        """Curvature [1/m] at distances ``s`` (M,) ahead on each row's previewed road."""
        d = self._preview_m
        p = len(d)
        if p == 0:
            return np.zeros_like(s)
        if p == 1:
            return np.asarray(road.k0[road.base], np.float64)
        sc = np.minimum(np.maximum(s, d[0]), d[-1])
        j = np.minimum(np.searchsorted(d, sc, side="right") - 1, p - 2)
        idx = road.base + j
        return np.asarray(road.k0[idx] + road.slope[idx] * (sc - d[j]), np.float64)

    def _vehicle_step(self, pose: F64, u: F64, jac: bool) -> dict[str, Any]:
        kw: dict[str, Any] = {
            "integrator": self._integrator,
            "substeps": self._jac_substeps if jac else self._substeps,
            "tire": self._tire,
            "friction": self._friction,
            "blend_speed_mps": self._blend,
            "relaxation_s": self._relax,
        }
        if not jac:
            return {"x_next": dynamics.step("dynamic", self._veh, pose, u, self._dt, **kw)}
        m = pose.shape[0]
        if self._threads == 1 or m < 2 * _MIN_ROWS_PER_THREAD:
            return dynamics.step_jacobians("dynamic", self._veh, pose, u, self._dt, **kw)
        # The rows are independent: chunks on the pool's threads (the call releases the
        # GIL), the same bits as one call.
        parts = min(self._threads, m // _MIN_ROWS_PER_THREAD)
        cuts = np.linspace(0, m, parts + 1).astype(int)
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="carpool-mpc")
        futures = [
            self._pool.submit(dynamics.step_jacobians, "dynamic", self._veh, pose[a:b], u[a:b], self._dt, **kw)
            for a, b in itertools.pairwise(cuts)
        ]
        outs = [f.result() for f in futures]
        return {key: np.concatenate([o[key] for o in outs]) for key in ("x_next", "dx", "du")}

    def _step(self, x: F64, u: F64, vx: F64, kap: F64, jac: bool) -> dict[str, F64]:
        """One period for M rows: ``x`` (M, 5), ``u`` (M,), ``vx`` (M,), the period's
        curvature ``kap`` (M,). Returns ``x_next`` (M, 5), ``ds`` (M,) [m], ``rate``
        (M,) [rad/s] and with ``jac`` ``A`` (M, 5, 5), ``B`` (M, 5), ``drate_dd``,
        ``drate_du`` (M,). Non-finite results are flagged in ``bad`` (M,) and replaced
        by the start state."""
        delta = x[:, 4]
        tgt, dtgt_dd, dtgt_du = self._target(delta, u)
        a = self._lag_alpha
        dn = delta + a * (tgt - delta)
        m = x.shape[0]
        pose = np.zeros((m, 5))
        pose[:, 1:5] = x[:, 0:4]
        veh_u = np.empty((m, 2))
        veh_u[:, 0] = vx
        veh_u[:, 1] = dn
        out = self._vehicle_step(pose, veh_u, jac)
        phi: F64 = out["x_next"]
        # Projection onto the arc of curvature kap from the foot point (heading 0).
        pa, pb, ppsi = phi[:, 0], phi[:, 1], phi[:, 2]
        ka = kap * pa
        kb = 1.0 - kap * pb
        d2 = np.maximum(ka * ka + kb * kb, 1e-12)
        dist = np.sqrt(d2)
        small = np.abs(kap) < 1e-12
        ds = np.where(small, pa, np.arctan2(ka, kb) / np.where(small, 1.0, kap))
        num = 2.0 * pb - kap * (pa * pa + pb * pb)
        den = 1.0 + dist
        e_y = num / den
        e_psi = _wrap(ppsi - kap * ds)
        x_next = np.empty((m, 5))
        x_next[:, 0] = e_y
        x_next[:, 1] = e_psi
        x_next[:, 2:4] = phi[:, 3:5]
        x_next[:, 4] = dn
        res: dict[str, F64] = {"x_next": x_next, "ds": ds, "rate": a * (tgt - delta) / self._dt}
        if jac:
            ds_da = kb / d2
            ds_db = ka / d2
            dden_da = ka * kap / dist
            dden_db = -kb * kap / dist
            dey_da = (-2.0 * kap * pa * den - num * dden_da) / (den * den)
            dey_db = ((2.0 - 2.0 * kap * pb) * den - num * dden_db) / (den * den)
            dpsi_da = -kap * ds_da
            dpsi_db = -kap * ds_db
            dx = out["dx"]
            du = out["du"][:, :, 1]
            ddn_dd = 1.0 - a + a * dtgt_dd
            ddn_du = a * dtgt_du
            # d(pose_next)/d(x): the pose's columns Y, ψ, Vy, r are e_y, e_ψ, Vy, r; δ acts
            # through the held steer.
            dphi = np.empty((m, 5, 5))
            dphi[:, :, 0:4] = dx[:, :, 1:5]
            dphi[:, :, 4] = du * ddn_dd[:, None]
            dphi_du = du * ddn_du[:, None]
            big_a = np.zeros((m, 5, 5))
            big_a[:, 0, :] = dey_da[:, None] * dphi[:, 0, :] + dey_db[:, None] * dphi[:, 1, :]
            big_a[:, 1, :] = dpsi_da[:, None] * dphi[:, 0, :] + dpsi_db[:, None] * dphi[:, 1, :] + dphi[:, 2, :]
            big_a[:, 2, :] = dphi[:, 3, :]
            big_a[:, 3, :] = dphi[:, 4, :]
            big_a[:, 4, 4] = ddn_dd
            big_b = np.empty((m, 5))
            big_b[:, 0] = dey_da * dphi_du[:, 0] + dey_db * dphi_du[:, 1]
            big_b[:, 1] = dpsi_da * dphi_du[:, 0] + dpsi_db * dphi_du[:, 1] + dphi_du[:, 2]
            big_b[:, 2] = dphi_du[:, 3]
            big_b[:, 3] = dphi_du[:, 4]
            big_b[:, 4] = ddn_du
            res["A"], res["B"] = big_a, big_b
            res["drate_dd"] = a * (dtgt_dd - 1.0) / self._dt
            res["drate_du"] = a * dtgt_du / self._dt
        return res

    # ------------------------------------------------------------------ the cost
    def _refs(self, vx: F64) -> tuple[F64, F64]:
        """Per row: steady-state steer and heading error per unit curvature [rad·m]."""
        v2 = vx * vx
        return self._wheelbase + self._understeer * v2, -self._lr + self._sideslip_coef * v2

    def _cost(self, t: _Traj, dss: F64, hss: F64) -> F64:
        """Total cost of the trajectories (M,); ``dss``, ``hss`` (M,) from :meth:`_refs`."""
        g = self._gains
        x = t.x[1:]
        kap = t.kap_ref
        state = (
            g["q_e_y"] * x[:, :, 0] ** 2
            + g["q_e_psi"] * (x[:, :, 1] - hss * kap) ** 2
            + g["q_steer"] * (x[:, :, 4] - dss * kap) ** 2
        )
        state[-1] *= g["terminal"]
        ctrl = g["q_steer_rate"] * t.rate**2 + g["r_command"] * t.u**2
        return np.asarray(np.sum(state + ctrl, axis=0), np.float64)

    # ------------------------------------------------------------------ the solver
    def _rollout(
        self,
        x0: F64,
        vx: F64,
        preview: _Preview,
        dss: F64,
        hss: F64,
        u_open: F64 | None = None,
        ref: _Traj | None = None,
        k_ff: F64 | None = None,
        k_fb: F64 | None = None,
        alphas: F64 | None = None,
        cold: npt.NDArray[np.bool_] | None = None,
    ) -> _Traj:
        """Forward simulation of M rows. Controls: ``u_open`` (H, M) open loop; or the
        iLQR policy u = clip(ū + α·k + K·(x − x̄)) around ``ref`` with ``alphas`` per row;
        rows with ``cold`` steer towards the steady-state angle as fast as allowed."""
        h = self._horizon
        m = x0.shape[0]
        xs = np.empty((h + 1, m, 5))
        us = np.empty((h, m))
        ss = np.zeros((h + 1, m))
        kap_step = np.empty((h, m))
        kap_ref = np.empty((h, m))
        rate = np.empty((h, m))
        bad = np.zeros(m, np.bool_)
        xs[0] = x0
        half = 0.5 * vx * self._dt
        for k in range(h):
            xk = xs[k]
            kap_step[k] = self._kappa(ss[k] + half, preview)
            if ref is not None and k_ff is not None and k_fb is not None and alphas is not None:
                dxk = xk - ref.x[k]
                dxk[:, 1] = _wrap(dxk[:, 1])
                u = ref.u[k] + alphas * k_ff[k] + np.einsum("mj,mj->m", k_fb[k], dxk)
            elif u_open is not None:
                u = u_open[k].copy()
            else:
                u = np.zeros(m)
            if cold is not None and cold.any():
                want = dss * self._kappa(ss[k] + 2.0 * half, preview)
                guess = (want - xk[:, 4]) / self._rate if self._rate > 0.0 else want / self._max_steer
                u = np.where(cold, guess, u)
            u = np.minimum(np.maximum(u, -1.0), 1.0)
            us[k] = u
            r = self._step(xk, u, vx, kap_step[k], jac=False)
            xn = r["x_next"]
            ok = np.isfinite(xn).all(axis=1) & (np.abs(xn[:, 2]) < 1e3) & (np.abs(xn[:, 3]) < 1e2)
            if not ok.all():
                bad |= ~ok
                xn[~ok] = xk[~ok]
                r["ds"][~ok] = 0.0
            xs[k + 1] = xn
            ss[k + 1] = ss[k] + r["ds"]
            rate[k] = r["rate"]
            kap_ref[k] = self._kappa(ss[k + 1], preview)
        t = _Traj(xs, us, ss, kap_step, kap_ref, rate, np.zeros(m))
        t.cost = self._cost(t, dss, hss)
        t.cost[bad | ~np.isfinite(t.cost)] = np.inf
        return t

    def _backward(self, t: _Traj, vx: F64, dss: F64, hss: F64) -> tuple[F64, F64, F64]:
        """The regularized, clamped backward pass along ``t``: feed-forward steps k (H,
        N), feedback gains K (H, N, 5) and the expected cost change of a full step (N,)
        (negative)."""
        h, n = self._horizon, t.x.shape[1]
        g = self._gains

        def state_terms(x: F64, kap: F64, w: float) -> tuple[F64, F64]:
            lx = np.zeros((n, 5))
            lx[:, 0] = 2.0 * w * g["q_e_y"] * x[:, 0]
            lx[:, 1] = 2.0 * w * g["q_e_psi"] * (x[:, 1] - hss * kap)
            lx[:, 4] = 2.0 * w * g["q_steer"] * (x[:, 4] - dss * kap)
            diag = 2.0 * w * np.array([g["q_e_y"], g["q_e_psi"], 0.0, 0.0, g["q_steer"]])
            return lx, diag

        # The value function at the horizon: the terminal cost.
        v_x, diag = state_terms(t.x[h], t.kap_ref[h - 1], g["terminal"])
        v_xx = np.broadcast_to(np.diag(diag), (n, 5, 5)).copy()
        k_ff = np.empty((h, n))
        k_fb = np.empty((h, n, 5))
        dv = np.zeros(n)
        mu = self._mu
        qr, rc = g["q_steer_rate"], g["r_command"]
        for k in range(h - 1, -1, -1):
            # The derivatives of stage k, at the trajectory's state and control.
            lin = self._step(t.x[k], t.u[k], vx, t.kap_step[k], jac=True)
            a_k, b_k = lin["A"], lin["B"]
            rho, drd, dru = lin["rate"], lin["drate_dd"], lin["drate_du"]
            if k >= 1:
                lx, diag = state_terms(t.x[k], t.kap_ref[k - 1], 1.0)
            else:
                lx, diag = np.zeros((n, 5)), np.zeros(5)
            lx[:, 4] += 2.0 * qr * rho * drd
            lu = 2.0 * qr * rho * dru + 2.0 * rc * t.u[k]
            luu = 2.0 * qr * dru**2 + 2.0 * rc
            lux4 = 2.0 * qr * dru * drd
            q_x = lx + np.einsum("nij,ni->nj", a_k, v_x)
            q_u = lu + np.einsum("ni,ni->n", b_k, v_x)
            va = v_xx @ a_k
            q_xx = np.swapaxes(a_k, 1, 2) @ va
            q_xx[:, np.arange(5), np.arange(5)] += diag
            q_xx[:, 4, 4] += 2.0 * qr * drd**2
            q_ux = np.einsum("ni,nij->nj", b_k, va)
            q_ux[:, 4] += lux4
            q_uu = luu + np.einsum("ni,nij,nj->n", b_k, v_xx, b_k)
            q_uu = np.maximum(q_uu, 1e-12)
            reg = q_uu * (1.0 + mu)
            kk = -q_u / reg
            kf = -q_ux / reg[:, None]
            # The box [−1, 1]: a clipped step has no feedback (clamped iLQR, scalar control).
            u_new = t.u[k] + kk
            clamped = (u_new > 1.0) | (u_new < -1.0)
            kk = np.where(clamped, np.clip(u_new, -1.0, 1.0) - t.u[k], kk)
            kf[clamped] = 0.0
            k_ff[k], k_fb[k] = kk, kf
            dv += kk * q_u + 0.5 * kk * kk * q_uu
            v_x = q_x + kf * (q_uu * kk + q_u)[:, None] + q_ux * kk[:, None]
            kq = kf[:, :, None] * q_ux[:, None, :]
            v_xx = q_xx + q_uu[:, None, None] * kf[:, :, None] * kf[:, None, :] + kq + np.swapaxes(kq, 1, 2)
            v_xx = 0.5 * (v_xx + np.swapaxes(v_xx, 1, 2))
        return k_ff, k_fb, dv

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
