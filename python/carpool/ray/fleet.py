"""``carpool.ray.RolloutFleet``: many ``carpool.VectorEnv`` engines as Ray actors.

Each actor owns one :class:`carpool.VectorEnv` of ``envs_per_actor`` envs, with its
thread pool sized to the CPUs Ray assigns the actor (``num_cpus_per_actor``). Actor
``j`` holds the fleet's envs ``[j * envs_per_actor, (j + 1) * envs_per_actor)`` and
builds its engine with ``env_index_offset = j * envs_per_actor``, so env ``g`` of the
fleet always draws from the random stream of (fleet seed, ``g``): a fleet of
``A x E`` envs gives the same bits as one ``VectorEnv(A * E, seed=seed)`` stepped with
the same actions, on whatever nodes the actors land.

Two ways to drive it:

* :meth:`RolloutFleet.step` (or :meth:`~RolloutFleet.step_async` +
  :meth:`~RolloutFleet.step_wait`): one (N, action_dim) action batch for the whole
  fleet, split by actor; the results come back through Ray's object store and are
  concatenated into (N, ...) arrays, Gymnasium-style.
* :meth:`RolloutFleet.sample` / :meth:`~RolloutFleet.iter_samples`: each actor runs a
  (picklable) policy for k steps locally and returns (k, n, ...) arrays.
  ``iter_samples`` keeps the next batch in flight while the driver consumes the
  current one, so the actors step while the learner works.

The actor is in :mod:`carpool.ray.actor`, the policies in :mod:`carpool.ray.policies`,
the fault handling in :mod:`carpool.ray.faults`.

Faults: when an actor dies (its process exits, its node goes away, ``ray.kill``), the
fleet either raises :class:`ActorFailedError` naming the actor and the env index
range it held (``on_actor_failure="raise"``), or lets Ray restart the actor
(``max_restarts``), resets that actor's envs and goes on
(``on_actor_failure="restart"``, the default). Every fault is recorded as a
:class:`FaultEvent` in :attr:`RolloutFleet.faults`; the step or sample that saw it
marks the reset envs in ``infos["fault_reset"]`` / :attr:`Rollout.fault_reset`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np
import ray
from gymnasium import spaces
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from carpool.errors import ClosedError, ConfigError, InputError, InputTypeError, StateError
from carpool.ray.actor import EnvActor
from carpool.ray.faults import ActorFailedError, ActorTimeoutError, FaultEvent, FaultHandling
from carpool.ray.policies import ConstantPolicy, LinearPolicy
from carpool.vector.args import check_info_keys, entropy_seed, parse_autoreset_mode, seed_value

__all__ = [
    "ActorFailedError",
    "ActorTimeoutError",
    "ConstantPolicy",
    "FaultEvent",
    "LinearPolicy",
    "Rollout",
    "RolloutFleet",
]

_FAILURE_MODES = ("restart", "raise")


@dataclass
class Rollout:
    """k steps of every env of the fleet (arrays are (k, N, ...), env-major within a step).

    ``obs[t]`` is what ``actions[t]`` was computed from; ``rewards[t]``,
    ``terminations[t]``, ``truncations[t]`` are the results of that step (with the
    fleet's autoreset mode: in NEXT_STEP, a step right after a done is the reset
    transition, reward 0, its action ignored); ``last_obs`` (N, obs_dim) follows the
    last step. ``fault_reset`` (N,) marks envs whose actor died and was restarted
    during this batch: their rows start fresh episodes (reset at ``obs[0]``).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    last_obs: np.ndarray
    fault_reset: np.ndarray
    faults: list[FaultEvent] = field(default_factory=list)

    @property
    def num_steps(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def num_env_steps(self) -> int:
        return int(self.rewards.size)


# --------------------------------------------------------------------------- infos
def _filler(sample: np.ndarray, n: int) -> np.ndarray:
    if sample.dtype == object:
        return np.full((n, *sample.shape[1:]), None, dtype=object)
    return np.zeros((n, *sample.shape[1:]), dtype=sample.dtype)


def _concat_infos(parts: Sequence[Mapping[str, Any]], sizes: Sequence[int]) -> dict[str, Any]:
    """Concatenates Gymnasium-style masked info dicts of consecutive env ranges.

    A key missing from a part is filled with zeros (None for object arrays, False for
    the ``_k`` masks), so the masks stay right.
    """
    keys: list[str] = []
    for p in parts:
        for k in p:
            if k not in keys:
                keys.append(k)
    out: dict[str, Any] = {}
    for k in keys:
        vals = [p.get(k) for p in parts]
        sample = next(v for v in vals if v is not None)
        if isinstance(sample, Mapping):
            out[k] = _concat_infos([v if v is not None else {} for v in vals], sizes)
        else:
            sample = np.asarray(sample)
            out[k] = np.concatenate(
                [np.asarray(v) if v is not None else _filler(sample, n) for v, n in zip(vals, sizes, strict=True)]
            )
    return out


# --------------------------------------------------------------------------- fleet
class _StepHandle:
    def __init__(self, refs: list[Any], generations: list[int], actions: np.ndarray | None):
        self.refs = refs
        self.generations = generations
        self.actions = actions


class RolloutFleet(FaultHandling):
    """``num_actors`` Ray actors, each owning a ``carpool.VectorEnv`` of ``envs_per_actor`` envs.

    Call ``ray.init(...)`` first (or let this call it with Ray's defaults).

    Args:
        num_actors: Number of actors A (>= 1).
        envs_per_actor: Envs per actor E (>= 1); the fleet has N = A * E envs.
        config: The task, as for :class:`carpool.VectorEnv` (None, a TOML path valid
            on every node, or a dict).
        seed: The fleet seed: the first :meth:`reset` given no seed uses it; env g
            of the fleet draws from the stream of (seed, g), exactly as env g of
            ``carpool.VectorEnv(N, seed=seed)``. None: one seed is drawn from the OS
            for the whole fleet (kept in :attr:`seed`).
        num_threads_per_actor: Threads of each actor's engine pool; None: the number
            of CPUs Ray assigns the actor (``num_cpus_per_actor``, at least 1).
        num_cpus_per_actor: CPUs each actor asks Ray for (default 1).
        autoreset_mode: The envs' autoreset mode (default NEXT_STEP).
        on_actor_failure: ``"restart"`` (default): Ray restarts a dead actor (up to
            ``max_restarts`` times), the fleet resets its envs and records a
            :class:`FaultEvent`; ``"raise"``: :class:`ActorFailedError` naming the
            actor and its env index range.
        max_restarts: Ray's ``max_restarts`` per actor in ``"restart"`` mode.
        scheduling_strategy: Ray's scheduling strategy for the actors (default
            ``"SPREAD"``: over the nodes).
        actor_options: More ``.options(...)`` for the actors (``resources``,
            ``runtime_env``, ...).
        timeout_s: Limit for any one round trip to the actors (creation included).
        info_keys: As for :class:`carpool.VectorEnv` (step mode only).
        **overrides: Config keys, as for :class:`carpool.VectorEnv`.

    Attributes: ``num_envs``, ``num_actors``, ``envs_per_actor``, ``seed``,
    ``single_observation_space``, ``single_action_space``, ``observation_space``,
    ``action_space``, ``actors`` (the actor handles), ``faults`` (list of
    :class:`FaultEvent`), :meth:`env_range`, :meth:`describe`.
    """

    def __init__(
        self,
        num_actors: int,
        envs_per_actor: int,
        config: str | os.PathLike[str] | Mapping[str, Any] | None = None,
        seed: int | None = 0,
        num_threads_per_actor: int | None = None,
        *,
        num_cpus_per_actor: float = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        on_actor_failure: str = "restart",
        max_restarts: int = 3,
        scheduling_strategy: Any = "SPREAD",
        actor_options: Mapping[str, Any] | None = None,
        timeout_s: float = 120.0,
        info_keys: Sequence[str] = (),
        **overrides: Any,
    ) -> None:
        if not isinstance(num_actors, int) or num_actors < 1:
            raise ConfigError(f"num_actors must be an int >= 1, got {num_actors!r}")
        if not isinstance(envs_per_actor, int) or envs_per_actor < 1:
            raise ConfigError(f"envs_per_actor must be an int >= 1, got {envs_per_actor!r}")
        if on_actor_failure not in _FAILURE_MODES:
            raise ConfigError(f"on_actor_failure must be one of {_FAILURE_MODES}, got {on_actor_failure!r}")
        if num_threads_per_actor is not None and (
            not isinstance(num_threads_per_actor, int) or num_threads_per_actor < 1
        ):
            raise ConfigError(f"num_threads_per_actor must be None or an int >= 1, got {num_threads_per_actor!r}")
        if isinstance(max_restarts, bool) or not isinstance(max_restarts, int) or max_restarts < 0:
            raise ConfigError(f"max_restarts must be an int >= 0, got {max_restarts!r}")
        if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not 0 < timeout_s < float("inf"):
            raise ConfigError(f"timeout_s must be a finite number > 0 (s), got {timeout_s!r}")
        if seed is not None:
            seed = seed_value(seed)
        if isinstance(config, os.PathLike):
            config = os.fspath(config)
        self.num_actors = num_actors
        self.envs_per_actor = envs_per_actor
        self.num_envs = num_actors * envs_per_actor
        self.seed: int = entropy_seed() if seed is None else seed
        self.autoreset_mode = parse_autoreset_mode(autoreset_mode)
        check_info_keys(info_keys)
        self.on_actor_failure = on_actor_failure
        self.max_restarts = int(max_restarts) if on_actor_failure == "restart" else 0
        self.timeout_s = float(timeout_s)
        self.faults: list[FaultEvent] = []
        self.closed = False
        self.actors: list[Any] = []

        if not ray.is_initialized():
            ray.init()
        opts: dict[str, Any] = {
            "num_cpus": num_cpus_per_actor,
            "max_restarts": self.max_restarts,
            "max_task_retries": 0,  # a step is not idempotent: never replay one
        }
        if scheduling_strategy is not None:
            opts["scheduling_strategy"] = scheduling_strategy
        opts.update(actor_options or {})
        remote_cls = ray.remote(EnvActor)
        mode_name = self.autoreset_mode.name.lower()
        for j in range(num_actors):
            self.actors.append(
                remote_cls.options(**opts).remote(
                    j,
                    envs_per_actor,
                    j * envs_per_actor,
                    config,
                    self.seed,
                    num_threads_per_actor,
                    mode_name,
                    tuple(info_keys),
                    dict(overrides),
                )
            )
        self._generation = [0] * num_actors
        self._restarts = [0] * num_actors
        try:
            self._info = self._get_all([a.describe.remote() for a in self.actors], "start")
        except BaseException:
            self.close()
            raise
        d0 = self._info[0]
        self.single_observation_space: spaces.Box = d0["single_observation_space"]
        self.single_action_space: spaces.Box = d0["single_action_space"]
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.obs_names: tuple[str, ...] = d0["obs_names"]
        self.action_names: tuple[str, ...] = d0["action_names"]
        self.dt_s: float = d0["dt_s"]
        self._act_shape = (self.num_envs, len(self.action_names))
        self._obs_dim = len(self.obs_names)
        self._last_obs: np.ndarray | None = None
        # NEXT_STEP: reset observations of restarted actors, returned on the next step.
        self._fresh: dict[int, np.ndarray] = {}
        self._pending_step: _StepHandle | None = None
        self._policy: tuple[Any, Any] | None = None  # (policy, its ObjectRef)
        self._steps = 0

    # ------------------------------------------------------------------ info
    def describe(self) -> list[dict[str, Any]]:
        """Per actor: pid, node id and IP, engine threads, env count (asks the actors)."""
        self._check_open("describe")
        infos = self._get_all([a.describe.remote() for a in self.actors], "describe")
        keep = ("actor_index", "pid", "node_id", "node_ip", "num_threads", "num_envs", "reconstructed")
        return [{k: d[k] for k in keep} | {"env_indices": self.env_range(j)} for j, d in enumerate(infos)]

    def __repr__(self) -> str:
        return (
            f"carpool.ray.RolloutFleet(num_actors={self.num_actors}, envs_per_actor={self.envs_per_actor}, "
            f"seed={self.seed}, autoreset_mode={self.autoreset_mode.name}, on_actor_failure={self.on_actor_failure!r})"
        )

    # ----------------------------------------------------------------- reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: Mapping[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets the fleet's envs (or those of ``options["reset_mask"]``, bool (N,)).

        ``seed`` as for :meth:`carpool.VectorEnv.reset`: an int s gives env g the
        stream of (s, g); a list of N seeds is split over the actors.
        """
        self._check_open("reset")
        self._drain_step()
        mask = None
        if options is not None:
            unknown = [k for k in options if k != "reset_mask"]
            if unknown:
                raise InputError(f"unknown reset options {unknown}; supported: ['reset_mask']")
            mask = options.get("reset_mask")
            if mask is not None:
                mask = np.asarray(mask)
                if mask.shape != (self.num_envs,) or mask.dtype != np.bool_:
                    raise InputError(
                        f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), "
                        f"got {mask.dtype} {mask.shape}"
                    )
                if not mask.any():
                    raise InputError(f"options['reset_mask'] must contain at least one True value, got {mask}")
        if seed is None and self._last_obs is None:
            seed = self.seed
        seeds: list[Any]
        if seed is None or isinstance(seed, (int, np.integer)):
            seeds = [seed] * self.num_actors
        elif isinstance(seed, (Sequence, np.ndarray)) and not isinstance(seed, (str, bytes)):
            seed = list(seed)
            if len(seed) != self.num_envs:
                raise InputError(
                    f"a seed list must have num_envs={self.num_envs} entries, got {len(seed)}: seed={seed!r}"
                )
            seeds = [seed[r.start : r.stop] for r in map(self.env_range, range(self.num_actors))]
        else:
            raise InputTypeError(f"seed must be an int, a list of ints or None, got {type(seed).__name__} {seed!r}")

        refs: dict[int, Any] = {}
        for j, a in enumerate(self.actors):
            r = self.env_range(j)
            m = None if mask is None else mask[r.start : r.stop]
            if m is not None and not m.any():
                continue
            refs[j] = a.reset.remote(seeds[j], None if m is None or m.all() else np.ascontiguousarray(m))
        results = self._get_map(refs, "reset")
        prev = self._last_obs
        obs = np.empty((self.num_envs, self._obs_dim), np.float32) if prev is None else prev.copy()
        parts, sizes = [], []
        for j in range(self.num_actors):
            r = self.env_range(j)
            if j in results and results[j] is not None:
                o, info = results[j]
                obs[r.start : r.stop] = o
                parts.append(info)
                self._fresh.pop(j, None)
            else:
                parts.append({})
            sizes.append(len(r))
        self._last_obs = obs.copy()
        infos = _concat_infos(parts, sizes) if any(parts) else {}
        return obs, infos

    # ------------------------------------------------------------------ step
    def step_async(self, actions: np.ndarray) -> None:
        """Sends one (N, action_dim) action batch to the actors; returns at once."""
        self._check_open("step_async")
        if self._last_obs is None:
            raise StateError("call reset() before step() on a carpool.ray.RolloutFleet")
        if self._pending_step is not None:
            raise StateError("step_async() called twice without step_wait() on a carpool.ray.RolloutFleet")
        a = np.asarray(actions)
        if a.dtype.kind != "f":
            raise InputTypeError(f"actions must be a float array (float32), got dtype {a.dtype}")
        if a.shape != self._act_shape:
            raise InputError(f"actions must have shape {self._act_shape}, got {a.shape}")
        a = np.ascontiguousarray(a, dtype=np.float32)
        if not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a).all(axis=1))
            raise InputError(f"actions must be finite; env rows {bad[:10].tolist()} hold NaN or inf")
        refs: list[Any] = []
        for j, actor in enumerate(self.actors):
            if j in self._fresh:
                refs.append(None)  # NEXT_STEP after a restart: this step is the reset transition
            else:
                r = self.env_range(j)
                refs.append(actor.step.remote(a[r.start : r.stop]))
        self._pending_step = _StepHandle(refs, list(self._generation), a)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Waits for the batch sent by :meth:`step_async`; returns Gymnasium's 5-tuple of (N, ...) arrays.

        ``infos["fault_reset"]`` (with mask ``"_fault_reset"``) marks the envs of an
        actor that died and was restarted in this step: in NEXT_STEP mode their row
        holds the last observation with ``truncations`` True (the next step returns
        their reset observation, reward 0); in SAME_STEP the reset observation, with
        the last one in ``infos["final_obs"]``.
        """
        self._check_open("step_wait")
        h = self._pending_step
        if h is None:
            raise StateError("step_wait() called without step_async() on a carpool.ray.RolloutFleet")
        self._pending_step = None
        n = self.num_envs
        obs = np.empty((n, self._obs_dim), np.float32)
        rew = np.zeros(n, np.float32)
        term = np.zeros(n, np.bool_)
        trunc = np.zeros(n, np.bool_)
        fault = np.zeros(n, np.bool_)
        parts: list[Mapping[str, Any]] = []
        sizes: list[int] = []
        assert self._last_obs is not None
        prev = self._last_obs
        results = self._gather(h.refs, "step")
        for j in range(self.num_actors):
            r = self.env_range(j)
            s = slice(r.start, r.stop)
            sizes.append(len(r))
            res = results[j]
            if h.refs[j] is None:  # reset transition of a restarted actor (NEXT_STEP)
                obs[s] = self._fresh.pop(j)
                parts.append({})
                continue
            if isinstance(res, BaseException) or res is None:
                fresh_obs = self._handle_fault(j, res)
                fault[s] = True
                trunc[s] = True
                mode = self.autoreset_mode
                if mode == AutoresetMode.SAME_STEP:
                    obs[s] = fresh_obs
                    fo = np.full(len(r), None, dtype=object)
                    for i in range(len(r)):
                        fo[i] = prev[r.start + i].copy()
                    parts.append({"final_obs": fo, "_final_obs": np.ones(len(r), np.bool_)})
                else:
                    obs[s] = prev[s]
                    if mode == AutoresetMode.NEXT_STEP:
                        self._fresh[j] = fresh_obs
                    parts.append({})
                continue
            o, rw, te, tr, info = res
            obs[s], rew[s], term[s], trunc[s] = o, rw, te, tr
            parts.append(info)
        infos = _concat_infos(parts, sizes) if any(parts) else {}
        if fault.any():
            infos["fault_reset"] = fault.copy()
            infos["_fault_reset"] = fault.copy()
        self._last_obs = obs.copy()
        self._steps += 1
        return obs, rew, term, trunc, infos

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every env of the fleet with ``actions`` (N, action_dim) float32."""
        self.step_async(actions)
        return self.step_wait()

    # ---------------------------------------------------------------- sample
    def set_policy(self, policy: Callable[[np.ndarray], np.ndarray]) -> None:
        """Puts ``policy`` into Ray's object store once; :meth:`sample` with no policy uses it."""
        self._policy = (policy, ray.put(policy))

    def _policy_ref(self, policy: Any) -> Any:
        if policy is None:
            if self._policy is None:
                raise StateError("no policy: pass one to sample() or call set_policy() first")
            return self._policy[1]
        if isinstance(policy, ray.ObjectRef):
            return policy
        if self._policy is None or self._policy[0] is not policy:
            self.set_policy(policy)
        assert self._policy is not None
        return self._policy[1]

    def sample_async(self, policy: Any = None, num_steps: int = 1) -> _StepHandle:
        """Asks every actor for ``num_steps`` steps of ``policy`` (obs (n, d) -> actions
        (n, a), picklable); returns a handle for :meth:`sample_wait` at once."""
        self._check_open("sample_async")
        if self._last_obs is None:
            raise StateError("call reset() before sample() on a carpool.ray.RolloutFleet")
        if self._pending_step is not None:
            raise StateError(
                "a step_async() is pending: call step_wait() before sample() on a carpool.ray.RolloutFleet"
            )
        if isinstance(num_steps, bool) or not isinstance(num_steps, (int, np.integer)) or int(num_steps) < 1:
            raise InputError(f"num_steps must be an int >= 1, got {num_steps!r}")
        ref = self._policy_ref(policy)
        refs = [a.sample.remote(ref, int(num_steps)) for a in self.actors]
        h = _StepHandle(refs, list(self._generation), None)
        h.policy_ref = ref  # type: ignore[attr-defined]
        h.num_steps = int(num_steps)  # type: ignore[attr-defined]
        return h

    def sample_wait(self, handle: _StepHandle) -> Rollout:
        """The :class:`Rollout` of a :meth:`sample_async` handle."""
        self._check_open("sample_wait")
        k: int = handle.num_steps  # type: ignore[attr-defined]
        results = self._gather(handle.refs, "sample")
        n, d = self.num_envs, self._obs_dim
        ad = len(self.action_names)
        out = Rollout(
            obs=np.empty((k, n, d), np.float32),
            actions=np.empty((k, n, ad), np.float32),
            rewards=np.empty((k, n), np.float32),
            terminations=np.empty((k, n), np.bool_),
            truncations=np.empty((k, n), np.bool_),
            last_obs=np.empty((n, d), np.float32),
            fault_reset=np.zeros(n, np.bool_),
        )
        n_faults = len(self.faults)
        for j in range(self.num_actors):
            r = self.env_range(j)
            s = slice(r.start, r.stop)
            res = results[j]
            if isinstance(res, BaseException) or res is None:
                stale = handle.generations[j] < self._generation[j]
                if not stale:
                    self._handle_fault(j, res)
                    out.fault_reset[s] = True
                # Sample again from the restarted actor's fresh envs.
                res = self._get_one(j, self.actors[j].sample.remote(handle.policy_ref, k), "sample")  # type: ignore[attr-defined]
                if isinstance(res, BaseException) or res is None:
                    self._handle_fault(j, res)
                    out.fault_reset[s] = True
                    res = self._get_one(j, self.actors[j].sample.remote(handle.policy_ref, k), "sample")  # type: ignore[attr-defined]
                    if isinstance(res, BaseException) or res is None:
                        raise self._error(j, res, "failed again right after its restart")
            self._fresh.pop(j, None)
            out.obs[:, s] = res["obs"]
            out.actions[:, s] = res["actions"]
            out.rewards[:, s] = res["rewards"]
            out.terminations[:, s] = res["terminations"]
            out.truncations[:, s] = res["truncations"]
            out.last_obs[s] = res["last_obs"]
        out.faults = self.faults[n_faults:]
        self._last_obs = out.last_obs.copy()
        self._steps += k
        return out

    def sample(self, policy: Any = None, num_steps: int = 1) -> Rollout:
        """``num_steps`` steps of ``policy`` in every actor, as one :class:`Rollout`."""
        return self.sample_wait(self.sample_async(policy, num_steps))

    def iter_samples(
        self, policy: Any = None, num_steps: int = 1, num_batches: int | None = None
    ) -> Iterator[Rollout]:
        """Yields :class:`Rollout` batches of ``num_steps`` steps, pipelined: the next
        batch is already requested (with the policy current at that moment: the one
        last given to :meth:`set_policy`, or ``policy``) when a batch is yielded, so the
        actors step while the caller consumes. ``num_batches`` None: endless."""
        if policy is not None:
            self.set_policy(policy)
        handle = self.sample_async(None, num_steps)
        b = 0
        try:
            while True:
                b += 1
                last = num_batches is not None and b >= num_batches
                nxt = None if last else self.sample_async(None, num_steps)
                batch = self.sample_wait(handle)
                handle = nxt  # type: ignore[assignment]
                yield batch
                if last:
                    return
        finally:
            if handle is not None and not self.closed:
                # Drain the request left in flight so the actors' states stay known.
                try:
                    self.sample_wait(handle)
                except Exception:  # noqa: BLE001 -- best effort while the iterator is dropped; the fleet stays usable
                    pass

    # ------------------------------------------------------------------ plumbing
    def _drain_step(self) -> None:
        if self._pending_step is not None:
            self.step_wait()

    def _check_open(self, what: str) -> None:
        if self.closed:
            raise ClosedError(f"{what}() called on a closed carpool.ray.RolloutFleet")

    # ------------------------------------------------------------------ close
    def close(self) -> None:
        """Ends the actors (idempotent)."""
        if self.closed:
            return
        self.closed = True
        for a in self.actors:
            try:
                ray.kill(a, no_restart=True)
            except Exception:  # noqa: BLE001 -- an actor that is already gone cannot be killed: nothing to do
                pass
        self.actors = []

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "closed", True) and ray.is_initialized():
            try:
                self.close()
            except Exception:  # noqa: BLE001 -- __del__ must not raise (Ray may be shutting down)
                pass
