"""Baseline lateral controllers: reference policies for the lane-keeping task.

Three classical controllers, implemented in Rust (``carpool_env::controllers``) and run
on whole observation batches with the GIL released, and a model-predictive one in
Python (numpy):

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
* ``"mpc"``: nonlinear MPC by iLQR (:mod:`carpool.mpc`) on the dynamic bicycle model
  with the task's tire, nominal parameters and actuator (lag, rate limit), the road
  errors driven by the previewed curvature, batched over the envs and warm started
  (``horizon``, ``iterations``; weights ``q_e_y``, ``q_e_psi``, ``q_steer``,
  ``q_steer_rate``, ``r_command``, ``terminal``; filters ``steer_filter``,
  ``speed_filter``). It keeps a warm start per env
  between calls (:meth:`~carpool.mpc.MpcController.reset`), and costs far more per
  step than the others (``docs/performance.md``).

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

from typing import TYPE_CHECKING, Any, Final, Literal, Protocol, overload, runtime_checkable

import numpy as np
import numpy.typing as npt

from carpool._core import CONTROLLER_NAMES, BatchEngine
from carpool._core import Controller as _CoreController
from carpool.engine import engine_of
from carpool.errors import InputTypeError

if TYPE_CHECKING:
    from carpool.mpc import MpcController

__all__ = ["BASELINE_NAMES", "CONTROLLER_NAMES", "BaselineController", "Controller", "make"]

BASELINE_NAMES: Final = (*CONTROLLER_NAMES, "mpc")
"""Every name :func:`make` takes: the Rust controllers (:data:`CONTROLLER_NAMES`:
``stanley``, ``pure_pursuit``, ``lqr``) and ``mpc``."""


@runtime_checkable
class BaselineController(Protocol):
    """What every baseline controller of :func:`make` offers (the Rust
    :class:`Controller` and :class:`carpool.mpc.MpcController`)."""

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
            ``"mpc"``: ``horizon`` (control steps, int >= 1), ``iterations`` (iLQR
            iterations per step, int >= 1), ``substeps``, ``jacobian_substeps``,
            ``threads`` and the cost weights and filter gains of
            :data:`carpool.mpc.DEFAULT_GAINS` (see :class:`carpool.mpc.MpcController`;
            task files hold no MPC gains).

    Returns:
        The controller (a :class:`Controller`, or a :class:`carpool.mpc.MpcController`
        for ``"mpc"``); ``.gains`` lists every gain in use.
    """
    engine = engine_of(vector_env)
    if isinstance(name, str) and name.strip().lower() == "mpc":
        from carpool.mpc import MpcController

        if vehicle is not None and not isinstance(vehicle, str):
            raise InputTypeError(
                f"vehicle must be a preset name or a path (str), got {type(vehicle).__name__} {vehicle!r}"
            )
        return MpcController(engine, vehicle=vehicle, **gains)
    if not isinstance(engine, BatchEngine):
        # The Rust controller reads the task from the in-process engine.
        raise InputTypeError(
            f"controllers need an in-process carpool engine (carpool.BatchEngine, behind carpool.VectorEnv); "
            f"got {type(engine).__name__}"
        )
    if vehicle is not None and not isinstance(vehicle, str):
        raise InputTypeError(f"vehicle must be a preset name or a path (str), got {type(vehicle).__name__} {vehicle!r}")
    return Controller(_CoreController(name, engine, gains or None, vehicle))
