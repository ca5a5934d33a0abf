"""Baseline lateral controllers: reference policies for the lane-keeping task.

Three classical controllers and a model-predictive one, implemented in Rust
(``carpool_env::controllers``) and run on whole observation batches with the GIL
released:

* ``"stanley"``: the Stanley law on the front-axle errors, with a front-slip curvature
  feed-forward and yaw-rate damping (gains ``k``, ``k_soft``, ``k_yaw``,
  ``slip_feedforward``).
* ``"pure_pursuit"``: pursuit of the centreline point a lookahead ahead (from e_y, e_ψ
  and the previewed curvature), about the rear axle, with an understeer correction
  (gains ``lookahead_s``, ``min_lookahead_m``, ``understeer``).
* ``"lqr"``: LQR on the 4-state road-error model (e_y, ė_y, e_ψ, ė_ψ) of the linear
  bicycle model, discretized at the task's control period, gains from the discrete
  Riccati equation (scheduled by speed), with the steady-state curvature feed-forward
  (weights ``q_e_y``, ``q_e_y_rate``, ``q_e_psi``, ``q_e_psi_rate``, ``r_steer``;
  ``preview_s``, ``gain_schedule``).
* ``"mpc"``: nonlinear MPC by iLQR (:class:`MpcController`) on the task's own model
  (the engine's actuator, dynamic bicycle model, tire, integrator and sub-steps) at its
  nominal parameters, the road errors driven by the previewed curvature, exact
  derivatives from dual numbers, batched over the envs eight at a time on SIMD lanes and
  over ``threads`` threads, warm started (``horizon``, ``iterations``; weights
  ``q_e_y``, ``q_e_psi``, ``q_steer``, ``q_steer_rate``, ``r_command``, ``terminal``;
  filters ``steer_filter``, ``speed_filter``: :data:`MPC_DEFAULT_GAINS`). It keeps a
  plan per env between calls (:meth:`MpcController.reset`) and costs some hundred times
  LQR per step (``benches/bench_mpc.py``); ``docs/tasks.md`` has the formulation.

They read the same observations a learned policy reads (normalized or not: the task's
scales are applied) and return the same actions (steer / max steer of the design
vehicle, clipped to [-1, 1]; 0 acceleration when the task has a second component).
All four have the interface of :class:`BaselineController`::

    env = carpool.VectorEnv(4096, seed=0)
    policy = carpool.controllers.make("lqr", env)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(policy(obs))
"""

from __future__ import annotations

from typing import Any, Final, Literal, Protocol, overload, runtime_checkable

import numpy as np
import numpy.typing as npt

from carpool import _core
from carpool._core import CONTROLLER_NAMES, BatchEngine
from carpool._core import Controller as _CoreController
from carpool._core import Mpc as _CoreMpc
from carpool.engine import engine_of
from carpool.errors import CarpoolError, InputError, InputTypeError

__all__ = [
    "BASELINE_NAMES",
    "CONTROLLER_NAMES",
    "MPC_DEFAULT_GAINS",
    "BaselineController",
    "Controller",
    "MpcController",
    "make",
]

BASELINE_NAMES: Final = tuple(_core.BASELINE_NAMES)
"""Every name :func:`make` takes: the stateless controllers (:data:`CONTROLLER_NAMES`:
``stanley``, ``pure_pursuit``, ``lqr``) and ``mpc``."""

MPC_DEFAULT_GAINS: Final[dict[str, float]] = dict(_core.MPC_DEFAULT_GAINS)
"""The MPC's default options (``horizon`` and ``iterations`` as whole numbers, the cost
weights and filter gains; ``carpool_env::controllers::MpcGains`` documents each with its
unit), before a task's ``[controllers.mpc]`` and the gains given to :func:`make`."""


@runtime_checkable
class BaselineController(Protocol):
    """What every baseline controller of :func:`make` offers (:class:`Controller` and
    :class:`MpcController`)."""

    @property
    def name(self) -> str:
        """The canonical name (one of :data:`BASELINE_NAMES`)."""
        ...

    @property
    def vehicle(self) -> str:
        """The vehicle preset the controller is designed for."""
        ...

    @property
    def gains(self) -> dict[str, float]:
        """The gains (or cost weights) in use."""
        ...

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions (N, action_dim) float32 in [-1, 1] for observations (N, obs_dim);
        a single observation (obs_dim,) gives (action_dim,)."""
        ...

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3-style: ``(actions, None)``."""
        ...

    def reset(self, mask: npt.ArrayLike | None = None) -> None:
        """Forgets per-env state (all envs, or those of the bool (N,) ``mask``): the
        start of new episodes. A no-op for the stateless controllers."""
        ...


class Controller:
    """A baseline controller: ``policy(obs) -> actions`` for (N, obs_dim) float32 batches.

    Also usable where an SB3 model is expected: :meth:`predict` returns ``(actions,
    None)``. A single observation (obs_dim,) gives a single action (action_dim,).
    """

    def __init__(self, core: _CoreController) -> None:
        self._c = core
        self._out: np.ndarray | None = None

    @property
    def name(self) -> str:
        """``stanley``, ``pure_pursuit`` or ``lqr``."""
        return self._c.name

    @property
    def vehicle(self) -> str:
        """The vehicle preset the controller is designed for."""
        return self._c.vehicle

    @property
    def gains(self) -> dict[str, float]:
        """The gains in use."""
        return dict(self._c.gains())

    @property
    def core(self) -> _CoreController:
        """The Rust controller (``carpool._core.Controller``)."""
        return self._c

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.ascontiguousarray(obs, dtype=np.float32)
        single = o.ndim == 1
        if single:
            o = o.reshape(1, -1)
        a = self._c.act(o)
        return a[0] if single else a

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3-style: ``(actions, None)``."""
        return self(observation), None

    def reset(self, mask: npt.ArrayLike | None = None) -> None:
        """Nothing to forget: the classical controllers are pure functions of the
        observation (see :meth:`BaselineController.reset`)."""

    def steer_rad(self, obs: np.ndarray) -> np.ndarray:
        """The road-wheel angles commanded (rad, before clipping), float64 (N,)."""
        return np.asarray(self._c.steer_rad(np.ascontiguousarray(obs, dtype=np.float32)))

    def __repr__(self) -> str:
        return f"carpool.controllers.Controller({self.name!r}, vehicle={self.vehicle!r}, gains={self.gains})"


class MpcController:
    """The MPC baseline (``carpool_env::controllers::Mpc``): ``policy(obs) -> actions``
    for (N, obs_dim) batches, like :class:`Controller`, but it keeps a plan per env
    between calls (the warm start of the next solve): feed it one env batch's
    consecutive observations, and :meth:`reset` envs whose episodes restart when that is
    known. Restarts are also detected: from the engine it was made for (an env whose
    episode step count goes back, when the batch is that engine's) and from the
    observations (a jump the plan cannot explain). Build it with :func:`make`.
    """

    def __init__(self, core: _CoreMpc, engine: Any) -> None:
        self._c = core
        self._engine = engine
        self._steps: np.ndarray | None = None

    @property
    def name(self) -> str:
        """``"mpc"``."""
        return self._c.name

    @property
    def vehicle(self) -> str:
        """The vehicle preset (or file) the model uses."""
        return self._c.vehicle

    @property
    def gains(self) -> dict[str, float]:
        """The options in use (``horizon`` and ``iterations`` as floats; see
        :data:`MPC_DEFAULT_GAINS`)."""
        return dict(self._c.gains())

    @property
    def horizon(self) -> int:
        """The horizon H, control steps."""
        return self._c.horizon

    @property
    def iterations(self) -> int:
        """iLQR iterations per control step."""
        return self._c.iterations

    @property
    def threads(self) -> int:
        """Threads a step runs on (the actions do not depend on it)."""
        return self._c.threads

    @property
    def core(self) -> _CoreMpc:
        """The Rust controller (``carpool._core.Mpc``)."""
        return self._c

    @property
    def plan(self) -> dict[str, np.ndarray]:
        """The last solve's plan: ``x`` (N, H+1, 5) predicted states (e_y [m], e_ψ [rad],
        Vy [m/s], r [rad/s], δ [rad]), ``u`` (N, H) controls in [−1, 1] (rate commands
        with a rate limit, else actions), ``s_m`` (N, H+1) distance along the road [m],
        ``cost`` (N,) and ``cost_start`` (N,), the cost of the initial guess (the warm
        start, or the cold guess) before the iterations. Empty before the first call."""
        return dict(self._c.plan())

    def _episode_steps(self, n: int) -> np.ndarray | None:
        """The engine's episode step counts when the batch is its (N envs)."""
        if getattr(self._engine, "num_envs", -1) != n:
            return None
        if self._steps is None or self._steps.shape != (n,):
            self._steps = np.zeros(n, np.uint32)
        try:
            self._engine.episode_steps(self._steps)
        except CarpoolError:
            return None
        return self._steps

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs)
        if o.dtype.kind not in "fiu":
            raise InputTypeError(f"mpc: observations must be a float array, got dtype {o.dtype}")
        single = o.ndim == 1
        if single:
            o = o.reshape(1, -1)
        if o.ndim != 2:
            raise InputError(f"mpc: observations must have shape (N, obs_dim), got {np.shape(obs)}")
        o = np.ascontiguousarray(o, dtype=np.float32)
        a = self._c.act(o, episode_steps=self._episode_steps(o.shape[0]))
        return a[0] if single else a

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, None]:
        """SB3-style: ``(actions, None)``; ``episode_start`` (bool (N,), optional) marks
        envs whose episode starts with this observation (they start cold)."""
        if episode_start is not None:
            o = np.asarray(observation)
            n = 1 if o.ndim == 1 else o.shape[0]
            if self._c.num_envs == n:
                self.reset(episode_start)
        return self(observation), None

    def reset(self, mask: npt.ArrayLike | None = None) -> None:
        """Forgets the plan of every env (``mask`` None) or of the envs where the bool
        (N,) ``mask`` is True: their next solve starts cold."""
        if mask is None:
            self._c.reset()
        else:
            self._c.reset(np.asarray(mask, dtype=np.bool_).reshape(-1).tolist())

    def time_pass(self, obs: np.ndarray, name: str) -> None:
        """Runs a part of a step's work alone, for timing (``benches/bench_mpc.py``):
        ``"forward"``, the rollout of the warm start over the horizon, or
        ``"jacobians"``, the same rollout with every stage's exact derivatives (dual
        numbers). Changes nothing; ``obs`` is the batch of the last call (another size is
        refused: it would forget every plan)."""
        self._c.time_pass(np.ascontiguousarray(obs, dtype=np.float32), name)

    def close(self) -> None:
        """Nothing to release (a step's threads end with it); kept for symmetry."""

    def __repr__(self) -> str:
        return (
            f"carpool.controllers.MpcController(vehicle={self.vehicle!r}, horizon={self.horizon}, "
            f"iterations={self.iterations}, gains={self.gains})"
        )


@overload
def make(
    name: Literal["stanley", "pure_pursuit", "lqr"], vector_env: Any, *, vehicle: str | None = None, **gains: float
) -> Controller: ...
@overload
def make(name: Literal["mpc"], vector_env: Any, *, vehicle: str | None = None, **gains: float) -> MpcController: ...
@overload
def make(name: str, vector_env: Any, *, vehicle: str | None = None, **gains: float) -> BaselineController: ...
def make(name: str, vector_env: Any, *, vehicle: str | None = None, **gains: float) -> BaselineController:
    """A baseline controller for ``vector_env``'s task.

    Args:
        name: ``"stanley"``, ``"pure_pursuit"``, ``"lqr"`` or ``"mpc"`` (see the module
            docs).
        vector_env: A :class:`carpool.VectorEnv` (or a ``LaneKeepingEnv``,
            ``CarpoolVecEnv``, a wrapper of one, or a ``BatchEngine``): the controller
            reads its observation layout, control period and nominal vehicle.
        vehicle: Design the controller for this preset (name or file) instead of the
            task's vehicle (e.g. to evaluate a sedan-tuned controller on an SUV).
        **gains: Gains over the task's tuned gains (its ``[controllers.<name>]`` table,
            e.g. ``r_steer = 1000`` for LQR on ``carpool/LaneKeepingHard-v0``), which are
            over the controller's defaults; unknown names raise ``ConfigError``. For
            ``"mpc"``: ``horizon`` (control steps, int in [1, 1000]), ``iterations``
            (iLQR iterations per step, int in [1, 100]), the cost weights and filter
            gains of :data:`MPC_DEFAULT_GAINS`, and ``threads`` (int >= 1, default one
            per core; not a gain: the actions do not depend on it).

    Returns:
        The controller (a :class:`Controller`, or an :class:`MpcController` for
        ``"mpc"``); ``.gains`` lists every gain in use.
    """
    engine = engine_of(vector_env)
    if not isinstance(engine, BatchEngine):
        # The Rust controller reads the task from the in-process engine.
        raise InputTypeError(
            f"controllers need an in-process carpool engine (carpool.BatchEngine, behind carpool.VectorEnv); "
            f"got {type(engine).__name__}"
        )
    if vehicle is not None and not isinstance(vehicle, str):
        raise InputTypeError(f"vehicle must be a preset name or a path (str), got {type(vehicle).__name__} {vehicle!r}")
    if isinstance(name, str) and name.strip().lower() == "mpc":
        options: dict[str, Any] = dict(gains)
        threads = options.pop("threads", None)
        return MpcController(_CoreMpc(engine, options or None, vehicle, threads), engine)
    return Controller(_CoreController(name, engine, gains or None, vehicle))
