"""Evaluation of lane-keeping policies: :func:`evaluate` and :func:`trajectory`.

A policy is anything that maps an observation batch to an action batch: a trained
stable-baselines3 model (its ``predict`` is used, deterministic by default, with the
observation normalization of a ``VecNormalize`` given as ``normalize``), a baseline
controller of :mod:`carpool.controllers`, or any callable ``obs (N, obs_dim) ->
actions (N, action_dim)``.

Figures, per episode then averaged over episodes (each episode counts once):

* ``mean_return`` (and ``std_return``): the sum of rewards of an episode;
* ``lane_departure_fraction``: fraction of episodes terminated by leaving the lane
  (status bit ``STATUS_OFF_LANE``), apart from ``failure_fraction`` (numerical failure,
  ``STATUS_NUMERICAL_FAILURE``);
* ``mean_length``: steps per episode;
* the metrics of :mod:`carpool.evaluation.metrics`: ``lateral_rms_m``, ``sdlp_m`` (standard
  deviation of lateral position), ``heading_rms_rad``, the ISO 11270 comfort
  fractions (``lateral_accel_exceed_fraction``, ``lateral_jerk_exceed_fraction``,
  ``comfort_violation_fraction``) and the axle saturation fractions
  (``front_saturation_fraction``, ``rear_saturation_fraction``,
  ``saturation_fraction``).

e_y, e_ψ, the lateral acceleration and the axles' grip use are the engine's
noise-free diagnostics after each step (:meth:`carpool.VectorEnv.get_diagnostics`);
an engine without diagnostics (a shared-memory client) gives e_y and e_ψ from the
observations (with their noise, undoing the task's normalization) and NaN comfort and
saturation figures. Evaluation is deterministic: the env is reset with ``seed`` and
env i runs its share of the episodes (episodes are assigned to envs up front, so short
episodes are not over-represented). ``carpool.benchmark`` fixes the rest of the
protocol (one episode per env, the split's seed), so that every evaluation of a split
runs the same episodes.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode

from carpool._core import STATUS_NUMERICAL_FAILURE, STATUS_OFF_LANE
from carpool.engine import engine_of, render_engine
from carpool.errors import InputError, InputTypeError
from carpool.evaluation.metrics import METRIC_NAMES, episode_metrics

__all__ = ["EvalResult", "as_policy", "evaluate", "trajectory"]

_PER_EPISODE = (
    "returns",
    "lengths",
    "lateral_rms_per_episode",
    "heading_rms_per_episode",
    "departed",
    "env_index",
    "per_episode",
)


@dataclass
class EvalResult:
    """What :func:`evaluate` measured (see the module docs for the definitions)."""

    episodes: int
    mean_return: float
    std_return: float
    lateral_rms_m: float
    heading_rms_rad: float
    lane_departure_fraction: float
    failure_fraction: float
    mean_length: float
    sdlp_m: float = math.nan
    lateral_accel_exceed_fraction: float = math.nan
    lateral_jerk_exceed_fraction: float = math.nan
    comfort_violation_fraction: float = math.nan
    front_saturation_fraction: float = math.nan
    rear_saturation_fraction: float = math.nan
    saturation_fraction: float = math.nan
    returns: list[float] = field(default_factory=list, repr=False)
    lengths: list[int] = field(default_factory=list, repr=False)
    lateral_rms_per_episode: list[float] = field(default_factory=list, repr=False)
    heading_rms_per_episode: list[float] = field(default_factory=list, repr=False)
    departed: list[bool] = field(default_factory=list, repr=False)
    #: Every metric of :data:`carpool.evaluation.metrics.METRIC_NAMES` per episode, in episode order.
    per_episode: dict[str, list[float]] = field(default_factory=dict, repr=False)
    #: The env that ran each episode. The per-episode lists are in the order the episodes
    #: ended; sorting by this (stably) puts them in env order, which with one episode per
    #: env (the benchmark's protocol) is the same episode for every policy.
    env_index: list[int] = field(default_factory=list, repr=False)

    def to_dict(self, per_episode: bool = False) -> dict[str, Any]:
        """The figures as a dict (with the per-episode lists when ``per_episode``)."""
        d = asdict(self)
        if not per_episode:
            for k in _PER_EPISODE:
                d.pop(k)
        return d

    def __getitem__(self, key: str) -> Any:
        return getattr(self, key)


def as_policy(
    policy: Any, normalize: Any = None, deterministic: bool = True
) -> Callable[[np.ndarray], np.ndarray]:
    """``policy`` as a function of an observation batch.

    ``normalize``: None, a ``VecNormalize`` (its ``normalize_obs``) or a callable
    applied to the observations before a model sees them.
    """
    if normalize is None:
        norm: Callable[[np.ndarray], np.ndarray] = lambda o: o  # noqa: E731
    elif hasattr(normalize, "normalize_obs"):
        norm = normalize.normalize_obs
    elif callable(normalize):
        norm = normalize
    else:
        raise InputTypeError(f"normalize must be None, a VecNormalize or a callable, got {type(normalize).__name__}")
    from carpool.controllers import Controller

    if isinstance(policy, Controller):
        return lambda o: policy(norm(o))
    if hasattr(policy, "predict") and hasattr(policy, "policy"):  # an SB3 algorithm
        return lambda o: policy.predict(norm(o), deterministic=deterministic)[0]
    if callable(policy):
        return lambda o: policy(norm(o))
    if hasattr(policy, "predict"):
        return lambda o: policy.predict(norm(o), deterministic=deterministic)[0]
    raise InputTypeError(f"policy must be an SB3 model, a controller or a callable, got {type(policy).__name__}")


def _gains(vector_env: Any, obs_dim: int) -> np.ndarray:
    try:
        return np.asarray(engine_of(vector_env).obs_gain, dtype=np.float64)
    except InputTypeError:
        return np.ones(obs_dim)


def _actions(a: Any, n: int, ad: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    if a.shape == (n,) and ad == 1:
        a = a.reshape(n, 1)
    return np.ascontiguousarray(a)


class _EpisodeLog:
    """Per-env series of the current episode: one row per env, one column per step."""

    def __init__(self, n: int, max_steps: int) -> None:
        self.cols = max_steps + 1
        self.series = {k: np.zeros((n, self.cols)) for k in ("e_y", "e_psi", "a_y", "front", "rear")}
        self.count = np.zeros(n, np.int64)

    def record(self, rows: np.ndarray, values: dict[str, np.ndarray]) -> None:
        idx = np.flatnonzero(rows & (self.count < self.cols))
        at = self.count[idx]
        for k, v in values.items():
            self.series[k][idx, at] = v[idx]
        self.count[rows] += 1

    def take(self, i: int) -> dict[str, np.ndarray]:
        k = min(int(self.count[i]), self.cols)
        self.count[i] = 0
        return {name: s[i, :k].copy() for name, s in self.series.items()}


def evaluate(
    policy: Any,
    vector_env: Any,
    episodes: int = 20,
    *,
    seed: int | None = 0,
    deterministic: bool = True,
    normalize: Any = None,
) -> EvalResult:
    """Runs ``episodes`` episodes of ``policy`` on ``vector_env`` (a :class:`carpool.VectorEnv`
    in any autoreset mode) and returns the figures (see the module docs).

    ``seed``: the seed of the reset that starts the evaluation (None: continue the
    streams). ``deterministic`` and ``normalize`` apply to SB3 models (see
    :func:`as_policy`). In SAME_STEP mode the last step of each episode has no
    diagnostics (the engine has already reset it), so it is left out of the series.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)):
        raise InputTypeError(f"episodes must be an int, got {type(episodes).__name__} {episodes!r}")
    if episodes < 1:
        raise InputError(f"episodes must be >= 1, got {episodes}")
    act = as_policy(policy, normalize, deterministic)
    n = int(vector_env.num_envs)
    mode = getattr(vector_env, "autoreset_mode", AutoresetMode.NEXT_STEP)
    obs, _ = vector_env.reset(seed=seed)
    od = obs.shape[1]
    ad = int(np.prod(vector_env.single_action_space.shape))
    g = _gains(vector_env, od)
    dt_s = float(getattr(vector_env, "dt_s", 0.05))
    diag_names = list(getattr(vector_env, "diagnostic_names", ()))
    has_diag = "lateral_accel_mps2" in diag_names and hasattr(vector_env, "get_diagnostics")
    quota = np.full(n, episodes // n, np.int64)
    quota[: episodes % n] += 1
    done_count = np.zeros(n, np.int64)
    ret = np.zeros(n)
    steps = np.zeros(n, np.int64)
    pending = np.zeros(n, np.bool_)  # NEXT_STEP: this step only resets these envs
    res = EvalResult(episodes, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    res.per_episode = {k: [] for k in METRIC_NAMES}
    fails = 0
    max_ep = int(getattr(vector_env, "max_episode_steps", 10_000))
    log = _EpisodeLog(n, max_ep)
    limit = (int(quota.max()) + 1) * (max_ep + 1) + 10
    for _ in range(limit):
        if (done_count >= quota).all():
            break
        a = _actions(act(obs), n, ad)
        obs, rew, term, trunc, infos = vector_env.step(a)
        valid = ~pending
        done = (term | trunc) & valid
        last = obs
        status = None
        if mode == AutoresetMode.SAME_STEP and done.any():
            last = obs.copy()
            fo = infos["final_obs"]
            for i in np.flatnonzero(done):
                last[i] = fo[i]
            fi = infos.get("final_info", {})
            if "status" in fi:
                status = np.where(done, fi["status"], infos.get("status", 0))
        elif "status" in infos:
            status = infos["status"]
        if has_diag:
            d = vector_env.get_diagnostics()
            values = {
                "e_y": d["lateral_error_m"],
                "e_psi": d["heading_error_rad"],
                "a_y": d["lateral_accel_mps2"],
                "front": d["front_utilization"],
                "rear": d["rear_utilization"],
            }
            # SAME_STEP: an env that ended is already in its next episode.
            rows = valid & ~done if mode == AutoresetMode.SAME_STEP else valid
        else:
            values = {"e_y": last[:, 0] / g[0], "e_psi": last[:, 1] / g[1]}
            rows = valid
        log.record(rows, values)
        ret[valid] += rew[valid]
        steps[valid] += 1
        for i in np.flatnonzero(done):
            series = log.take(int(i))
            if done_count[i] < quota[i]:
                if term[i]:
                    if status is not None:
                        off = bool(status[i] & STATUS_OFF_LANE)
                        failed = bool(status[i] & STATUS_NUMERICAL_FAILURE)
                    else:  # a failed vehicle's observation is all zeros
                        failed = not np.any(last[i])
                        off = not failed
                else:
                    off = failed = False
                fails += failed
                m = episode_metrics(
                    dt_s,
                    series["e_y"],
                    series["e_psi"],
                    series["a_y"] if has_diag else None,
                    series["front"] if has_diag else None,
                    series["rear"] if has_diag else None,
                )
                for k in METRIC_NAMES:
                    res.per_episode[k].append(m[k])
                res.returns.append(float(ret[i]))
                res.lengths.append(int(steps[i]))
                res.lateral_rms_per_episode.append(m["lateral_rms_m"])
                res.heading_rms_per_episode.append(m["heading_rms_rad"])
                res.departed.append(off)
                res.env_index.append(int(i))
            done_count[i] += 1
            ret[i] = 0.0
            steps[i] = 0
        if mode == AutoresetMode.NEXT_STEP:
            pending = done.copy()
        elif mode == AutoresetMode.DISABLED and done.any():
            obs, _ = vector_env.reset(options={"reset_mask": done})
    n_done = len(res.returns)
    if n_done == 0:
        raise InputError("no episode finished within the step limit")
    res.episodes = n_done
    res.mean_return = float(np.mean(res.returns))
    res.std_return = float(np.std(res.returns))
    res.lane_departure_fraction = float(np.mean(res.departed))
    res.failure_fraction = fails / n_done
    res.mean_length = float(np.mean(res.lengths))
    for k in METRIC_NAMES:
        values_k = np.asarray(res.per_episode[k], np.float64)
        setattr(res, k, float(np.mean(values_k)) if not np.isnan(values_k).all() else math.nan)
    return res


def trajectory(
    policy: Any,
    vector_env: Any,
    *,
    seed: int = 0,
    index: int = 0,
    max_steps: int | None = None,
    deterministic: bool = True,
    normalize: Any = None,
) -> dict[str, np.ndarray]:
    """One episode of env ``index`` after ``reset(seed=seed)``: arrays of the distance
    travelled along the road ``distance_m``, ``e_y_m``, ``e_psi_rad``, ``steer_rad`` and the
    positions ``x_m``, ``y_m``, one entry per step (the first is the reset state)."""
    act = as_policy(policy, normalize, deterministic)
    core = render_engine(engine_of(vector_env))
    obs, _ = vector_env.reset(seed=seed)
    g = np.asarray(core.obs_gain)
    n = int(vector_env.num_envs)
    ad = int(np.prod(vector_env.single_action_space.shape))
    cols: dict[str, list[float]] = {k: [] for k in ("distance_m", "e_y_m", "e_psi_rad", "steer_rad", "x_m", "y_m")}
    dist = 0.0
    pose = core.vehicle_pose(index)
    s_prev = pose[6]

    def record(o: np.ndarray, p: tuple[Any, ...]) -> None:
        cols["distance_m"].append(dist)
        cols["e_y_m"].append(float(o[index, 0] / g[0]))
        cols["e_psi_rad"].append(float(o[index, 1] / g[1]))
        cols["steer_rad"].append(float(p[3]))
        cols["x_m"].append(float(p[0]))
        cols["y_m"].append(float(p[1]))

    record(obs, pose)
    steps = max_steps if max_steps is not None else int(getattr(vector_env, "max_episode_steps", 1000))
    for _ in range(steps):
        obs, _r, term, trunc, _ = vector_env.step(_actions(act(obs), n, ad))
        if (term[index] or trunc[index]) and getattr(vector_env, "autoreset_mode", None) == AutoresetMode.SAME_STEP:
            break  # the returned state is already the next episode's
        pose = core.vehicle_pose(index)
        dist += abs(pose[6] - s_prev)
        s_prev = pose[6]
        record(obs, pose)
        if term[index] or trunc[index]:
            break
    return {k: np.asarray(v) for k, v in cols.items()}
