"""``carpool.LaneKeepingEnv``: one lane-keeping vehicle as a ``gymnasium.Env``.

The same Rust engine as :class:`carpool.VectorEnv`, with one env and autoreset
disabled. Registered as ``carpool/LaneKeeping-v0`` (randomized vehicle) and
``carpool/LaneKeepingNominal-v0`` (the nominal vehicle, no randomization).

Observation (float32, SI units, see :attr:`LaneKeepingEnv.obs_names`): lateral
error ``e_y_m`` (m), heading error ``e_psi_rad`` (rad), lateral velocity
``vy_mps`` (m/s), yaw rate ``yaw_rate_radps`` (rad/s), road-wheel angle
``steer_rad`` (rad), speed ``speed_mps`` (m/s) and the road curvature ahead
``curvature_<d>m_1pm`` (1/m). Action (float32): steering command in [-1, 1].
Episodes end when the vehicle leaves its lane (terminated) or after
``max_episode_steps`` steps of ``dt_s`` s each (truncated, by the engine itself:
the registered ids set no ``TimeLimit``, so the limit is not applied twice).
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium.utils import seeding

from carpool._core import MAX_EPISODE_STEPS, BatchEngine, resolve_task_config
from carpool.engine import CoreSpec
from carpool.errors import ClosedError, InputError, InputTypeError
from carpool.vector.args import (
    INT_PARAMS,
    RENDER_MODES,
    check_info_keys,
    check_render_mode,
    check_render_options,
    entropy_seed,
    make_spaces,
    new_engine,
)
from carpool.vector.render import PathRecorder

__all__ = ["LaneKeepingEnv", "gymnasium_entry_point"]


class LaneKeepingEnv(CoreSpec, gymnasium.Env[np.ndarray, np.ndarray]):
    """One lane-keeping vehicle (see the module docs).

    Args:
        config: None (default task), a task id, a path to a task TOML file, or a dict.
        split: An evaluation split of the task (``"train"``, ``"nominal"``,
            ``"extreme"``), as :class:`carpool.VectorEnv` takes it; None: as written.
        render_mode: None, or ``"rgb_array"``: :meth:`render` returns a top-down picture
            (uint8 (H, W, 3)) of the road, lane edges, the vehicle at its heading with its
            front wheels steered, and its recent path (works with Gymnasium's
            ``RecordVideo``).
        render_size: ``(width, height)`` of the picture, px (default (400, 400)).
        render_view_m: Width of the view around the vehicle, m (default 60).
        render_path_length: Positions kept of the recent path (default 200).
        info_keys: Extra data in the infos, any of ``carpool.vector.env.INFO_KEYS``:
            ``"reward_terms"`` (dict of float, step only), ``"params"`` (dict of the
            physical parameters, reset and step), ``"status"`` (int bits, step only).
        num_threads: Engine threads (default 1: one env needs no pool).
        **overrides: Config keys on top of ``config`` (as :class:`carpool.VectorEnv`).

    ``reset(seed=s)`` gives the same episode as env 0 of a ``VectorEnv`` reset with
    ``seed=s``.
    """

    metadata: dict[str, Any] = {"render_modes": RENDER_MODES}  # noqa: RUF012 -- Gymnasium declares it so

    def __init__(
        self,
        config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        render_mode: str | None = None,
        info_keys: Sequence[str] | None = (),
        num_threads: int | None = 1,
        render_size: tuple[int, int] = (400, 400),
        render_view_m: float = 60.0,
        render_path_length: int = 200,
        split: str | None = None,
        **overrides: Any,
    ) -> None:
        check_render_mode(render_mode)
        check_render_options(render_size, render_view_m, render_path_length)
        self.render_mode = render_mode
        self._info_keys = check_info_keys(info_keys)
        self._core: BatchEngine = new_engine(1, config, overrides, num_threads, "disabled", 0, split)
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / self._core.dt_s)}
        self.observation_space, self.action_space = make_spaces(self._core)
        self._od = len(self._core.obs_names)
        self._ad = len(self._core.action_names)
        self._term_names = tuple(self._core.reward_terms)
        self._param_names = tuple(self._core.param_names)
        self._want_terms = "reward_terms" in self._info_keys
        self._want_status = "status" in self._info_keys
        self._was_reset = False
        self._closed = False
        self._recorder: PathRecorder | None = None
        if render_mode == "rgb_array":
            self._recorder = PathRecorder(self._core, 0, render_path_length, *render_size, render_view_m)
        # Nothing to add to a step's outputs: the step is one call into the engine.
        self._plain = not self._info_keys and self._recorder is None

    def get_params(self) -> dict[str, float]:
        """The vehicle's current physical parameters (keys as ``VectorEnv.get_params``)."""
        if self._closed:
            raise ClosedError("get_params() called on a closed carpool.LaneKeepingEnv")
        buf = np.empty((1, len(self._param_names)), np.float64)
        self._core.params(buf)
        return {
            k: (int(buf[0, j]) if k in INT_PARAMS else float(buf[0, j])) for j, k in enumerate(self._param_names)
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Starts an episode; ``seed`` (int) reseeds the vehicle's stream."""
        if self._closed:
            raise ClosedError("reset() called on a closed carpool.LaneKeepingEnv")
        if options:
            raise InputError(f"unknown reset options {sorted(options)}; this env takes none")
        if seed is not None:
            if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
                raise InputTypeError(f"seed must be an int or None, got {type(seed).__name__} {seed!r}")
            if not 0 <= int(seed) < 2**64:
                raise InputError(f"seed must be in [0, 2**64), got {seed}")
        super().reset(seed=None if seed is None else int(seed))
        if seed is None and not self._was_reset:
            seed = entropy_seed()
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        obs = np.empty((1, self._od), np.float32)
        if seed is None:
            self._core.reset(obs)
        else:
            self._core.reset(obs, seed=int(seed))
        self._was_reset = True
        info: dict[str, Any] = {}
        if "params" in self._info_keys:
            info["params"] = self.get_params()
        if self._recorder is not None:
            self._recorder.clear()
            self._recorder.record()
        return obs[0], info

    def step(self, action: npt.ArrayLike) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One control period with ``action`` (float (action_dim,), finite).

        Returns ``(obs float32 (obs_dim,), reward, terminated, truncated, info)``. A bad
        action raises (``InputError``/``InputTypeError``, naming it) and changes
        nothing; a step before ``reset`` raises ``StateError`` (the engine's rule)."""
        if self._closed:
            raise ClosedError("step() called on a closed carpool.LaneKeepingEnv")
        obs, rew, term, trunc, terms, status = self._core.step_single(action, self._want_terms, self._want_status)
        if self._plain:
            return obs, rew, term, trunc, {}
        info: dict[str, Any] = {}
        if terms is not None:
            info["reward_terms"] = {k: float(terms[j]) for j, k in enumerate(self._term_names)}
        if "params" in self._info_keys:
            info["params"] = self.get_params()
        if status is not None:
            info["status"] = status
        if self._recorder is not None:
            self._recorder.record()
        return obs, rew, term, trunc, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]  # Gymnasium's RenderFrame is unbound
        """With ``render_mode="rgb_array"``: a top-down picture (uint8 (H, W, 3)) of the
        vehicle on its road with its recent path; None when ``render_mode`` is None."""
        if self._recorder is None:
            return None
        if self._closed:
            raise ClosedError("render() called on a closed carpool.LaneKeepingEnv")
        return self._recorder.frame()

    def close(self) -> None:
        """Drops the engine; later calls raise ``ClosedError``."""
        if not self._closed:
            self._core.close()
            self._closed = True


def gymnasium_entry_point(**kwargs: Any) -> LaneKeepingEnv:
    """The env ``gymnasium.make`` builds for a carpool id: a :class:`LaneKeepingEnv`
    whose engine does not cut episodes itself.

    ``gymnasium.make(id, max_episode_steps=M)`` keeps ``M`` for itself and wraps the env
    in a ``TimeLimit(M)`` (the registered limit, the task's ``max_episode_steps``, when
    none is given; none at all with ``M = -1``). So the engine's own limit is lifted to
    the largest a config allows (``MAX_EPISODE_STEPS``) and the ``TimeLimit`` is the one
    time limit in force: the one asked for. The starts on an open road stay the task's
    (``road.start_reserve_steps`` is set to its limit), so ``gymnasium.make(id)`` runs the
    same episodes as :class:`LaneKeepingEnv`; for episodes longer than the task's on an
    open road, ask for the road too (``gymnasium.make(id, max_episode_steps=1200,
    **{"road.start_reserve_steps": 1200})``), or the road's end may truncate them first.
    ``gymnasium.make_vec`` passes the limit to
    :class:`carpool.VectorEnv` instead, whose engine applies it.

    Args:
        **kwargs: As :class:`LaneKeepingEnv`; an explicit ``max_episode_steps`` wins.
    """
    if "max_episode_steps" not in kwargs:
        # The starts stay the task's: an open road keeps the task's limit of road ahead.
        steps = _task_max_episode_steps(kwargs.get("config"), kwargs.get("split"))
        kwargs.setdefault("road.start_reserve_steps", steps)
        kwargs["max_episode_steps"] = MAX_EPISODE_STEPS
    return LaneKeepingEnv(**kwargs)


def _task_max_episode_steps(config: Any, split: str | None) -> int:
    """The ``max_episode_steps`` of the task ``config`` (resolved to ``split``)."""
    # Resolved (the split applied: it may set its own limit), not built: cheap.
    return int(tomllib.loads(resolve_task_config(config, split=split))["max_episode_steps"])
