"""``carpool.VectorEnv``: the Rust batch engine as a Gymnasium 1.x vector env.

N independent lane-keeping vehicles are stepped in parallel by the Rust engine
(``carpool._core.BatchEngine``) on its own thread pool, with the GIL released;
the engine writes observations, rewards and flags straight into numpy arrays
(no copy between engine and Python).

Units: observations are in SI units as named by :attr:`VectorEnv.obs_names`
(``e_y_m`` in m, ``e_psi_rad`` in rad, ``vy_mps`` in m/s, ``yaw_rate_radps`` in
rad/s, ``steer_rad`` in rad, ``speed_mps`` in m/s, road curvature previews
``curvature_<d>m_1pm`` in 1/m), unless the config sets
``observation.normalize``. The action is the steering command in [-1, 1] (times
the vehicle's maximum road-wheel angle), plus a longitudinal acceleration
command in [-1, 1] when ``action.longitudinal`` is set. One step lasts
:attr:`VectorEnv.dt_s` seconds.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from carpool.engine import CoreSpec, Engine, render_engine
from carpool.errors import ClosedError, ConfigError, InputError, InputTypeError, StateError
from carpool.vector.args import (
    INFO_KEYS,
    INT_PARAMS,
    RENDER_MODES,
    Seed,
    check_actions,
    check_given_engine,
    check_info_keys,
    check_render_mode,
    check_render_options,
    check_seed,
    engine_mode,
    entropy_seed,
    make_spaces,
    new_engine,
    parse_autoreset_mode,
)
from carpool.vector.async_steps import AsyncSteps, async_engine, check_batch_size
from carpool.vector.infos import StepInfos, StepOutputs
from carpool.vector.jacobians import env_jacobians, model_config
from carpool.vector.render import PathRecorder, RenderFrames, mosaic

__all__ = ["INFO_KEYS", "RENDER_MODES", "AutoresetMode", "VectorEnv", "make_spaces"]


class VectorEnv(CoreSpec, gymnasium.vector.VectorEnv[np.ndarray, np.ndarray, np.ndarray]):
    """N lane-keeping vehicles stepped by the Rust engine, as a Gymnasium vector env.

    Args:
        num_envs: Number of envs N (>= 1).
        config: The task: None (the default lane-keeping task), a registered task id
            such as ``"carpool/LaneKeepingHard-v0"``, a path to a task TOML file, or a
            dict of config keys (missing keys take their defaults).
        split: One of the task's evaluation splits (see :attr:`splits`): ``"train"``
            (the randomization agents train on; the task as written), ``"nominal"`` (no
            randomization) or ``"extreme"`` (ranges outside the train ranges, held-out
            vehicles); None (default): the task as written, which is ``"train"``.
            ``overrides`` are set on top of the split.
        seed: Seed of the first :meth:`reset` that is given no seed (as EnvPool's
            ``seed``): an int, or a list of ``num_envs`` ints/None, exactly as
            ``reset(seed=...)`` takes it (see Seeding below); None: that reset draws a
            seed from the OS. Checked here: a bad seed raises at construction.
        num_threads: Threads that step the envs, the calling one included; None: one per core.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or
            ``DISABLED`` (then reset ended envs with ``options={"reset_mask": ...}``).
        copy: True (default): every ``reset``/``step`` returns new arrays that no later
            call writes into (safe for learners that keep references, such as
            stable-baselines3). False: the engine writes into the same preallocated
            buffers every step, so the arrays returned by one step are **overwritten
            by the next** (copy them yourself if you keep them); fastest.
        render_mode: None, or ``"rgb_array"``: :meth:`render` returns one top-down
            picture (uint8 (H, W, 3)) per env, as Gymnasium's vector envs do (drawn when
            indexed): road, lane edges, the vehicle at its heading with its front wheels
            steered; :meth:`render_mosaic` tiles the first k into one image.
        render_index: The env whose recent path the pictures draw (default 0; settable).
        render_size: ``(width, height)`` of the picture, px (default (400, 400)).
        render_view_m: Width of the view around the vehicle, m (default 60).
        render_path_length: Positions kept of the rendered env's recent path (default 200).
        info_keys: Extra per-env data to report in the infos, any of
            :data:`INFO_KEYS`; default none (``infos`` is ``{}`` except for the
            SAME_STEP final observations), to keep the step light.
        env_index_offset: Global index of env 0, for the seed streams of a fleet of
            engines: env i of this engine draws from the stream of
            (seed, env_index_offset + i).
        spin_us: How long the engine's threads busy-wait at each side of a step's
            hand-off before they sleep, µs: the helper threads watching for the next
            step, the calling thread watching for the helpers to finish it. Spinning
            saves the tens of µs a wake-up costs (in a VM especially) when steps follow
            each other closely, and costs that much core time otherwise (yielding to
            other threads between short bursts). None (default): helpers 200, caller
            50; one number: both sides; ``(helper_us, caller_us)``: each. Each in
            [0, 10000] (0: sleep at once, best when other busy processes or engines
            share the cores; rounded to whole µs). Results do not depend on it; with
            ``num_threads=1`` it is unused.
        batch_size: B, the envs :meth:`recv` returns at a time in asynchronous
            stepping (EnvPool's ``batch_size``; see Asynchronous stepping below): a
            multiple of 8, or ``num_envs`` (None, the default); when B does not divide
            ``num_envs`` the last group holds the rest. :meth:`step` steps every env
            whatever B.
        **overrides: Config keys set on top of ``config``: dotted paths such as
            ``**{"reward.lateral": 2.0}``, plain keys such as ``speed_mps=15.0``, or
            nested dicts such as ``reward={"lateral": 2.0}`` (merged key by key; a dict
            with a ``kind`` key, such as a road spec, replaces the table). Unknown keys
            raise ``ConfigError`` naming the key.

    Seeding: ``reset(seed=s)`` with an int gives env i the stream derived from
    (s, env_index_offset + i); this is **not** the same as ``reset(seed=[s, s+1, ...])``,
    which gives env i the stream of (seeds[i], 0). Streams of different indices and
    different seeds never coincide, so seed s + k of a neighbouring worker does not
    alias the streams of this one (RLlib-style per-worker seeding relies on this).
    ``None`` entries in a seed list continue those envs' streams.

    Results are the same bits whatever ``num_threads``.

    Infos follow Gymnasium's masked layout: each key ``k`` holds an (N, ...) array
    and a bool mask ``"_k"``; nested dicts recurse. In SAME_STEP mode, the envs that
    ended have their last observation in ``infos["final_obs"]`` (object array, None
    elsewhere, mask ``"_final_obs"``) and their last step's info in
    ``infos["final_info"]`` (mask ``"_final_info"``), exactly as
    ``gymnasium.vector.SyncVectorEnv`` reports them; the returned observation is
    already the first of the next episode.

    Rewards are float32 (N,); terminations and truncations bool (N,). The engine
    truncates episodes at ``max_episode_steps`` itself (``truncations`` True).

    Asynchronous stepping (EnvPool's interface): the envs form ⌈N / B⌉ fixed groups of
    B = ``batch_size`` consecutive envs (the last holds the rest). :meth:`async_reset` resets every env and
    readies every group; :meth:`recv` returns the next group's ``(obs, rewards,
    terminations, truncations, infos)`` (B rows; ``infos["env_id"]`` its env ids);
    :meth:`send` starts that group's step and returns at once: the engine steps it (GIL
    released, on the engine's threads) while the caller computes the next group's
    actions. Every env's trajectory is the same bits as under :meth:`step` with the same
    per-env actions. Over shared memory too (``carpool.shm.connect(..., batch_size=B)``:
    the server steps one group while the caller computes the next)::

        env = carpool.VectorEnv(4096, batch_size=2048, seed=0)
        env.async_reset()
        for _ in range(1000):
            obs, rew, term, trunc, info = env.recv()
            env.send(policy(obs), info["env_id"])
    """

    metadata: dict[str, Any] = {  # noqa: RUF012 -- Gymnasium declares it so (an instance may replace it)
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": RENDER_MODES,
    }

    def __init__(
        self,
        num_envs: int,
        config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        seed: int | Sequence[int | None] | None = None,
        num_threads: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        copy: bool = True,
        render_mode: str | None = None,
        info_keys: Sequence[str] | None = (),
        env_index_offset: int = 0,
        render_index: int = 0,
        render_size: tuple[int, int] = (400, 400),
        render_view_m: float = 60.0,
        render_path_length: int = 200,
        split: str | None = None,
        spin_us: float | tuple[float, float] | None = None,
        batch_size: int | None = None,
        _core: Engine | None = None,
        **overrides: Any,
    ) -> None:
        mode = parse_autoreset_mode(autoreset_mode)
        check_render_mode(render_mode)
        check_render_options(render_size, render_view_m, render_path_length)
        self._info_keys = check_info_keys(info_keys)
        # `_core`: an engine built elsewhere (carpool.engine.Engine; the shared-memory
        # client passes its connection); otherwise the in-process engine.
        if _core is None:
            self._core: Engine = new_engine(
                num_envs, config, overrides, num_threads, engine_mode(mode), env_index_offset, split, spin_us
            )
        else:
            self._core = check_given_engine(_core, num_envs, mode)
        n = self._core.num_envs
        self.num_envs = n
        self.metadata = {**type(self).metadata, "autoreset_mode": mode, "render_fps": round(1.0 / self._core.dt_s)}
        self.render_mode = render_mode
        self.autoreset_mode = mode
        self.copy = bool(copy)
        self.single_observation_space, self.single_action_space = make_spaces(self._core)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)

        od = len(self._core.obs_names)
        self._obs_shape = (n, od)
        self._act_shape = (n, len(self._core.action_names))
        self._term_names: tuple[str, ...] = tuple(self._core.reward_terms)
        self._param_names: tuple[str, ...] = tuple(self._core.param_names)
        # The last observations (a masked reset keeps the rows it does not reset); the
        # step's outputs are made by the engine (new arrays, or with copy=False the same
        # ones each step: its own, or views on a shared-memory reply).
        self._obs = np.zeros(self._obs_shape, np.float32)
        want = self._info_keys
        self._want_terms = "reward_terms" in want
        self._want_status = "status" in want
        keep = getattr(self._core, "keep_outputs", None)
        if not self.copy and keep is not None:
            # copy=False in process: one set of buffers for resets and steps alike, which
            # the engine writes into at every step.
            keep(
                self._obs,
                np.zeros(n, np.float32),
                np.zeros(n, np.bool_),
                np.zeros(n, np.bool_),
                np.zeros((n, len(self._term_names)), np.float32) if self._want_terms else None,
                np.zeros(n, np.uint8) if self._want_status else None,
                np.zeros(self._obs_shape, np.float32) if mode == AutoresetMode.SAME_STEP else None,
            )
        self._params_buf = np.zeros((n, len(self._param_names)), np.float64) if "params" in want else None
        self._infos = StepInfos(self._term_names, self._params_dict if self._params_buf is not None else None)
        # Envs whose last step ended (NEXT_STEP: the engine resets them at the next step),
        # kept for the infos' masks (the engine keeps its own: will_reset).
        self._pending = np.zeros(n, np.bool_)
        self._was_reset = False
        self._pending_seed: Seed = check_seed(seed, n)
        self._recorder: PathRecorder | None = None
        if render_mode == "rgb_array":
            drawer = render_engine(self._core)
            self._recorder = PathRecorder(drawer, 0, render_path_length, *render_size, render_view_m)
            self._recorder.set_index(render_index)
        self.batch_size = check_batch_size(batch_size, n)
        # Asynchronous stepping: made at once when B < N (so a bad engine or info key
        # raises here), else at the first async call.
        self._async: AsyncSteps | None = None
        if self.batch_size < n:
            self._async = self._new_async_steps()
        # Set by recv(): the envs' latest observations are in the groups' buffers, not in
        # self._obs (a masked reset gathers them first).
        self._obs_in_groups = False
        # A step with nothing to report beside its outputs (no infos to build, no path to
        # record, no groups in flight) is one call into the engine: the small-batch path.
        self._plain = not want and self._recorder is None and self._async is None and mode != AutoresetMode.SAME_STEP

    # ------------------------------------------------------------------ spec
    @property
    def action_names(self) -> list[str]:
        """Names of the action components."""
        return list(self._core.action_names)

    @property
    def param_names(self) -> list[str]:
        """Keys of :meth:`get_params`."""
        return list(self._param_names)

    @property
    def split(self) -> str | None:
        """The evaluation split the task was resolved to (None: the task as written)."""
        return getattr(self._core, "split", None)

    @property
    def splits(self) -> dict[str, dict[str, Any]]:
        """The task's evaluation splits: ``{name: {"description": str, "eval_seed": int}}``.
        Evaluations of a split reset with its ``eval_seed`` (see :mod:`carpool.benchmark`)."""
        return {name: {"description": d, "eval_seed": int(s)} for name, d, s in getattr(self._core, "splits", ())}

    @property
    def diagnostic_names(self) -> list[str]:
        """Keys of :meth:`get_diagnostics` (empty when the engine reports none)."""
        return list(getattr(self._core, "diagnostic_names", ()))

    @property
    def num_threads(self) -> int:
        """Worker threads of the engine."""
        return int(self._core.num_threads)

    @property
    def spin_us(self) -> tuple[int, int] | None:
        """The engine's spin budgets, ``(helper_us, caller_us)``; None when the engine
        is another process's (shared memory)."""
        spin = getattr(self._core, "spin_us", None)
        return None if spin is None else (int(spin[0]), int(spin[1]))

    @property
    def env_index_offset(self) -> int:
        """Global index of env 0 (fleet seeding)."""
        return int(self._core.env_index_offset)

    @property
    def info_keys(self) -> tuple[str, ...]:
        """What the infos report (see :data:`INFO_KEYS`)."""
        return self._info_keys

    def _check_open(self, what: str) -> None:
        """Refuses ``what`` on a closed env; otherwise waits until no asynchronous step
        is in flight (the calls that read or reset the envs' state run on a quiet engine;
        results in flight are kept for :meth:`recv`)."""
        if self.closed:
            raise ClosedError(f"{what}() called on a closed carpool.VectorEnv")
        if self._async is not None:
            self._async.wait()

    def _reset_mask(self, options: Mapping[str, Any] | None) -> np.ndarray | None:
        if options is None:
            return None
        if not isinstance(options, Mapping):
            raise InputTypeError(f"options must be a dict or None, got {type(options).__name__}")
        unknown = [k for k in options if k != "reset_mask"]
        if unknown:
            raise InputError(f"unknown reset options {unknown}; supported: ['reset_mask']")
        if "reset_mask" not in options:
            return None
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray):
            raise InputTypeError(f"`options['reset_mask']` must be a numpy array, got {type(mask)}")
        if mask.shape != (self.num_envs,):
            raise InputError(f"`options['reset_mask']` must have shape `({self.num_envs},)`, got {mask.shape}")
        if mask.dtype != np.bool_:
            raise InputTypeError(f"`options['reset_mask']` must have `dtype=np.bool_`, got {mask.dtype}")
        if not np.any(mask):
            # InputError (a ValueError, as Gymnasium raises): the class the shared-memory
            # server's rejection of an all-zero mask maps to.
            raise InputError(
                "`options['reset_mask']` must contain a boolean array with at least one True value, "
                f"got reset_mask={mask}"
            )
        return np.ascontiguousarray(mask)

    def _actions(self, actions: Any) -> np.ndarray:
        return check_actions(actions, self._act_shape)

    def _params_dict(self) -> dict[str, np.ndarray]:
        buf = self._params_buf if self._params_buf is not None else np.empty((self.num_envs, len(self._param_names)))
        self._core.params(buf)
        out = {}
        for j, name in enumerate(self._param_names):
            col = buf[:, j]
            out[name] = col.astype(np.int64) if name in INT_PARAMS else col.copy()
        return out

    # ------------------------------------------------------------------- API
    def get_params(self) -> dict[str, np.ndarray]:
        """Each env's current physical parameters: a dict of (N,) arrays.

        Keys (:attr:`param_names`): ``mass_kg`` (kg), ``yaw_inertia_kgm2`` (kg·m²),
        ``lf_m``/``lr_m`` (CG to front/rear axle, m), ``c_alpha_front_n_per_rad``/
        ``c_alpha_rear_n_per_rad`` (axle cornering stiffness, N/rad),
        ``track_width_m`` (m), ``max_steer_rad`` (rad), ``speed_mps`` (m/s),
        ``friction`` (the tire–road friction coefficient μ with a saturating tire; a
        stiffness factor with the linear tire), ``obs_noise`` (std as a fraction of each component's
        scale), ``actuator_lag_s`` (s), and the int64 ``preset_index`` and
        ``road_index``. Before the first reset the values are the placeholders of
        un-reset envs.
        """
        self._check_open("get_params")
        return self._params_dict()

    def get_diagnostics(self) -> dict[str, np.ndarray]:
        """Each env's vehicle diagnostics at its current state: a dict of float64 (N,)
        arrays, computed on demand (the step does not pay for them).

        Keys (:attr:`diagnostic_names`): ``lateral_accel_mps2`` (a_y = V̇y + Vx·r, the
        CG's lateral acceleration in the vehicle frame, left positive, m/s²),
        ``front_utilization`` / ``rear_utilization`` (|Fy|/(μ·Fz) of each axle: 1 when
        it slides; the linear tire, which has no limit, is measured against μ = 1 and
        may exceed 1) and ``sideslip_rad`` (β = atan(Vy/Vx), rad). After a step they
        describe the state the step ended in (with NEXT_STEP autoreset, an env that
        just ended still holds its final state).
        """
        self._check_open("get_diagnostics")
        names = self.diagnostic_names
        diagnostics = getattr(self._core, "diagnostics", None)
        if not names or diagnostics is None:
            raise InputError(f"this env's engine ({type(self._core).__name__}) reports no diagnostics")
        buf = np.empty((self.num_envs, len(names)), np.float64)
        diagnostics(buf)
        return {name: buf[:, j].copy() for j, name in enumerate(names)}

    def _model_config(self) -> dict[str, Any]:
        """The task's integration settings (see :func:`carpool.vector.jacobians.model_config`),
        parsed once."""
        cached: dict[str, Any] | None = getattr(self, "_model_cfg", None)
        if cached is None:
            cached = self._model_cfg = model_config(self._core.config_toml())
        return cached

    def jacobians(self, actions: npt.ArrayLike) -> dict[str, Any]:
        """The exact derivatives of every env's next physics state, for model-based RL.

        What it is of: the dynamic model's state x = (X, Y, ψ, Vy, r) [m, m, rad, m/s,
        rad/s] one period after the current one, as the engine integrates it (the
        task's integrator, sub-steps, tire and low-speed blend), with respect to x, the
        model's inputs u = (Vx [m/s], δ [rad]) that the next step holds, and each env's
        drawn parameters (:meth:`get_params`). δ is the road-wheel angle the model sees
        after the action's scaling (× ``max_steer_rad``), the rate limit and the
        actuator lag: δ = δ_prev + α·(clip(target) − δ_prev) with α = 1 − exp(−dt/lag).
        The chain to the action is ``dsteer_daction`` = ∂δ/∂action[0] (α·max_steer_rad
        inside the limits, 0 where the action or the rate limit clips it), so
        ∂x_next/∂action[0] = ``du[:, :, 1] * dsteer_daction[:, None]``.

        Computed by :func:`carpool.dynamics.step_jacobians` at each env's state; its
        ``x_next`` is the state the engine's next step reaches (bit for bit, except that
        the engine flushes |Vy|, |r|, |ψ| < 1e-60 to 0). Envs that ended last step
        (``will_reset``, NEXT_STEP autoreset) are reset by the next step instead; their
        rows describe their final state. With the linear tire the drawn stiffnesses
        already include ``friction`` (a stiffness factor there): ``dparams`` then holds
        ∂/∂c_alpha of those drawn stiffnesses, and ∂/∂friction with the undrawn base
        stiffness held. Tasks with ``action.longitudinal`` are not supported (Vx
        changes inside the period there): ConfigError.

        Args:
            actions: (N, action_dim) as for :meth:`step`; finite.

        Returns:
            A dict: ``x`` (N, 5), ``u`` (N, 2), ``x_next``, ``dx``, ``du``, ``dparams``
            (as :func:`carpool.dynamics.step_jacobians`), ``dsteer_daction`` (N,), and
            ``will_reset`` (bool (N,)).
        """
        self._check_open("jacobians")
        a = self._actions(actions)
        out = env_jacobians(self._core, self._model_config(), a, self._params_dict(), self.dt_s)
        will_reset = np.zeros(self.num_envs, np.bool_)
        getattr(self._core, "will_reset")(will_reset)  # noqa: B009 -- optional engine member, as the model's
        out["will_reset"] = will_reset
        return out

    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets all envs, or those of ``options["reset_mask"]`` (bool (N,)).

        Rows not in the mask keep their last observation. ``seed``: None (continue
        each env's stream; the first reset uses the constructor's seed or one from
        the OS), an int, or a list of N ints/None (see the class docs).
        """
        self._check_open("reset")
        self._refuse_if_outstanding("reset", "or async_reset() to start over")
        mask = self._reset_mask(options)
        if self._obs_in_groups and self._async is not None:
            # Rows a masked reset leaves keep their last observation: gather them (into
            # the env's own buffer with copy=False; never into an array handed out).
            if self.copy or not self._obs.flags.writeable:
                self._obs = np.empty(self._obs_shape, np.float32)
            self._async.last_obs(self._obs)
            self._obs_in_groups = False
        if not self._obs.flags.writeable:
            # With copy=False, the last step's obs is a read-only view a ViewEngine owns:
            # the reset writes into a copy of it.
            self._obs = self._obs.copy()
        n = self.num_envs
        if mask is None:
            obs = np.empty(self._obs_shape, np.float32) if self.copy else self._obs
        else:
            if not self._was_reset and not mask.all():
                raise StateError("the first reset() must reset every env (no reset_mask, or an all-True one)")
            obs = self._obs.copy() if self.copy else self._obs

        checked = check_seed(seed, n)
        if checked is None and not self._was_reset:
            checked = self._pending_seed if self._pending_seed is not None else entropy_seed()
        self._pending_seed = None
        if checked is None:
            self._core.reset(obs, mask=mask)
        elif isinstance(checked, int):
            self._core.reset(obs, seed=checked, mask=mask)
            self._np_random, self._np_random_seed = seeding.np_random(checked)
        else:
            given = np.array([v is not None for v in checked], dtype=np.bool_)
            values = np.array([0 if v is None else v for v in checked], dtype=np.uint64)
            base = mask if mask is not None else np.ones(n, np.bool_)
            m_seeded, m_cont = base & given, base & ~given
            if m_seeded.any():
                self._core.reset(obs, seeds=values, mask=m_seeded)
            if m_cont.any():
                self._core.reset(obs, mask=m_cont)
            if checked[0] is not None:
                self._np_random, self._np_random_seed = seeding.np_random(checked[0])
        if self._np_random is None:
            self._np_random, self._np_random_seed = seeding.np_random(entropy_seed())

        if mask is None:
            self._pending[:] = False
        else:
            self._pending[mask] = False
        self._was_reset = True
        self._obs = obs
        self._obs_in_groups = False

        infos = self._infos.reset(n, mask)
        if self._recorder is not None:
            self._recorder.record()
        return obs, infos

    def step(self, actions: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every env with ``actions`` (float32 (N, action_dim), C order, finite).

        Returns ``(obs (N, obs_dim) float32, rewards (N,) float32, terminations (N,)
        bool, truncations (N,) bool, infos)``. Wrong shapes, dtypes, non-contiguous
        arrays or NaN actions raise (``InputError``/``InputTypeError``, subclasses of
        ValueError/TypeError) and change nothing; a step before the first ``reset``
        raises ``StateError`` (the engine's rule, in process and over shared memory).
        """
        if self._plain:
            if self.closed:
                raise ClosedError("step() called on a closed carpool.VectorEnv")
            obs, rew, term, trunc, _, _, _ = self._core.step_outputs(actions, self.copy)
            self._obs = obs
            return obs, rew, term, trunc, {}
        if self.closed:
            raise ClosedError("step() called on a closed carpool.VectorEnv")
        self._refuse_if_outstanding("step")
        out = self._step_outputs(actions)
        obs, rew, term, trunc = out.obs, out.reward, out.terminated, out.truncated
        self._obs = obs
        self._obs_in_groups = False
        n = self.num_envs
        mode = self.autoreset_mode
        if mode == AutoresetMode.NEXT_STEP:
            was_reset = self._pending.copy() if self._info_keys else None
            np.logical_or(term, trunc, out=self._pending)
        else:
            was_reset = None

        infos: dict[str, Any] = {}
        if mode == AutoresetMode.SAME_STEP:
            done = term | trunc
            if done.any():
                infos = self._infos.same_step(done, out)
            elif self._info_keys:
                infos = self._infos.step(np.ones(n, np.bool_), out)
        elif self._info_keys:
            stepped = ~was_reset if was_reset is not None else np.ones(n, np.bool_)
            infos = self._infos.step(stepped, out)
        if self._recorder is not None:
            self._recorder.record()
        return obs, rew, term, trunc, infos

    def _step_outputs(self, actions: npt.ArrayLike) -> StepOutputs:
        """Runs the engine: obs, rewards and flags are new arrays when ``copy``, else the
        ones the engine hands out at every step (its own, or read-only views on a
        shared-memory reply); the info sources (terms, status, final_obs) likewise."""
        return StepOutputs(*self._core.step_outputs(actions, self.copy, self._want_terms, self._want_status))

    # ----------------------------------------------------------------- async
    def _new_async_steps(self) -> AsyncSteps:
        return AsyncSteps(
            async_engine(self._core, self._info_keys),
            self.batch_size,
            want_terms=self._want_terms,
            want_status=self._want_status,
            same_step=self.autoreset_mode == AutoresetMode.SAME_STEP,
        )

    def _async_steps(self, what: str) -> AsyncSteps:
        if self.closed:
            raise ClosedError(f"{what}() called on a closed carpool.VectorEnv")
        if self._async is None:
            self._async = self._new_async_steps()
            self._plain = False
        return self._async

    def _refuse_if_outstanding(self, what: str, hint: str = "") -> None:
        if self._async is not None and self._async.outstanding():
            k = self._async.outstanding()
            raise StateError(
                f"{what}() while {k} group(s) of batch_size={self.batch_size} envs have steps in flight or results "
                f"waiting: recv() them first{', ' + hint if hint else ''}; nothing was changed"
            )

    def async_reset(self, *, seed: int | Sequence[int | None] | None = None) -> None:
        """Resets every env and readies every group (EnvPool's ``async_reset``).

        Args:
            seed: As :meth:`reset`'s (None: continue each env's stream; the first reset
                uses the constructor's seed).

        Returns:
            None. The next :meth:`recv` calls return each group's first observations,
            group 0 first (rewards 0, flags False, ``infos["env_id"]``). Steps in
            flight are waited for and every result not yet received is dropped.
        """
        steps = self._async_steps("async_reset")
        steps.discard()
        obs, _ = self.reset(seed=seed)
        steps.ready_all(obs)

    def send(self, actions: npt.ArrayLike, env_ids: npt.ArrayLike | None = None) -> None:
        """Starts the step of one group of envs and returns at once (EnvPool's ``send``).

        Args:
            actions: float32 (B, action_dim) (float64 is converted), finite (unless the
                task's ``action.non_finite`` is ``"zero"``); row k is env
                ``env_ids[k]``'s action. Copied: the array may be reused at once.
            env_ids: The B ids of one group, each once, in any order (as
                ``infos["env_id"]`` of :meth:`recv` gives them); None: every env, when
                ``batch_size`` is ``num_envs``.

        Raises:
            InputError / InputTypeError: bad shapes or dtypes, an id out of range or
                repeated, ids of more than one group, a NaN action (naming the env and
                component). StateError: the group has a step in flight or results not
                yet received, or no reset was done. Nothing is sent then.
        """
        steps = self._async_steps("send")
        if not self._was_reset:
            raise StateError("call async_reset() (or reset()) before send() on a carpool.VectorEnv")
        if env_ids is None:
            if self.batch_size != self.num_envs:
                raise InputError(
                    f"send() needs env_ids when batch_size={self.batch_size} < num_envs={self.num_envs}: the ids "
                    f"of the group, as recv() returned them in infos['env_id']"
                )
            env_ids = np.arange(self.num_envs)
        g, order = steps.group_of(env_ids)
        a = check_actions(actions, (len(steps.group_envs(g)), self._act_shape[1]))
        if order is not None:
            a = np.ascontiguousarray(a[order])
        steps.send(g, a)

    def recv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """The results of the group sent (or readied) longest ago, once its step is done
        (EnvPool's ``recv``; waits for it with the GIL released).

        Returns:
            ``(obs (B, obs_dim) float32, rewards (B,) float32, terminations (B,) bool,
            truncations (B,) bool, infos)``: row k is env ``infos["env_id"][k]``'s
            (int32 (B,), ascending). ``infos`` holds the :attr:`info_keys` of those
            envs in the masked layout of :meth:`step` (B rows), and in SAME_STEP mode
            their final observations. New arrays, unless ``copy=False`` (then the
            group's buffers, overwritten by its next step).

        Raises:
            StateError: nothing was sent or readied. A step that failed in the engine
                raises its error here.
        """
        steps = self._async_steps("recv")
        r = steps.recv(self.copy)
        envs = steps.group_envs(r.group)
        rows = slice(envs.start, envs.stop)
        b = len(envs)
        out = StepOutputs(r.obs, r.reward, r.terminated, r.truncated, r.terms, r.status, r.final_obs)
        mode = self.autoreset_mode
        infos: dict[str, Any] = {}
        if r.stepped and mode == AutoresetMode.SAME_STEP:
            done = r.terminated | r.truncated
            if done.any():
                infos = self._infos.same_step(done, out)
            elif self._info_keys:
                infos = self._infos.step(np.ones(b, np.bool_), out)
        elif r.stepped and self._info_keys:
            stepped = ~self._pending[rows] if mode == AutoresetMode.NEXT_STEP else np.ones(b, np.bool_)
            infos = self._infos.step(stepped, out)
        if mode == AutoresetMode.NEXT_STEP:
            np.logical_or(r.terminated, r.truncated, out=self._pending[rows])
        infos["env_id"] = np.arange(envs.start, envs.stop, dtype=np.int32)
        infos["_env_id"] = np.ones(b, np.bool_)
        self._obs_in_groups = True  # the latest observations are in the groups' buffers
        if self._recorder is not None and self._recorder.index in envs:
            steps.wait()
            self._recorder.record()
        return r.obs, r.reward, r.terminated, r.truncated, infos

    # ---------------------------------------------------------------- misc
    @property
    def render_index(self) -> int:
        """The env :meth:`render` draws (setting it clears the recorded path)."""
        return self._recorder.index if self._recorder is not None else 0

    @render_index.setter
    def render_index(self, index: int) -> None:
        if self._recorder is None:
            raise ConfigError(f"render_index needs render_mode='rgb_array', got render_mode={self.render_mode!r}")
        self._recorder.set_index(index)

    def render(self, index: int | None = None) -> RenderFrames | np.ndarray | None:  # type: ignore[override]  # index: extra
        """Pictures of the envs, with ``render_mode="rgb_array"`` (None otherwise).

        Args:
            index: None for every env's frame, or one env's index for its frame alone.

        Returns:
            With ``index`` None, one frame per env as Gymnasium's vector envs return them
            (so its vector ``HumanRendering`` and ``RecordVideo`` work): a lazy
            :class:`~carpool.vector.render.RenderFrames` sequence of ``num_envs`` top-down
            pictures (uint8 (H, W, 3)), each drawn when indexed. With ``index``, env
            ``index``'s picture. Only env :attr:`render_index` is drawn with its recent
            path (the others' are not recorded).
        """
        if self._recorder is None:
            return None
        self._check_open("render")
        if index is None:
            return RenderFrames(self._recorder)
        return self._recorder.frame(index)

    def render_mosaic(self, count: int = 16, cols: int | None = None) -> np.ndarray | None:
        """The pictures of the first ``count`` envs (at most ``num_envs``) tiled row by row
        into one uint8 image, ``cols`` wide (default: the smallest square grid); None
        when ``render_mode`` is None. For a video of many vehicles side by side."""
        if self._recorder is None:
            return None
        self._check_open("render_mosaic")
        if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
            raise InputError(f"render_mosaic count must be an int >= 1, got {count!r}")
        frames = RenderFrames(self._recorder)
        return mosaic(frames[: min(int(count), self.num_envs)], cols)

    def close_extras(self, **kwargs: Any) -> None:
        """Drops the engine and its threads."""
        # Gymnasium 1.2's VectorEnv.__del__ closes envs whose __init__ raised before
        # the engine existed.
        # The engine's close finishes the asynchronous steps in flight and ends its
        # stepping thread.
        core = getattr(self, "_core", None)
        if core is not None:
            core.close()

    def __repr__(self) -> str:
        return (
            f"carpool.VectorEnv(num_envs={self.num_envs}, autoreset_mode={self.autoreset_mode.name}, "
            f"num_threads={self._core.num_threads}, copy={self.copy}, id={self._core.id!r})"
        )
