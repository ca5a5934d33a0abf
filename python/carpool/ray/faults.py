"""Fault handling of a :class:`carpool.ray.RolloutFleet`: what a dead actor becomes.

Ray reports a dead actor as a :class:`ray.exceptions.RayActorError` from any call to it.
The fleet's round trips (:meth:`FaultHandling._gather` and friends) return such errors
in place of the results, and :meth:`FaultHandling._handle_fault` turns each into either
an :class:`ActorFailedError` naming the actor, its node and its env index range
(``on_actor_failure="raise"``, or restarts used up), or, once Ray has restarted the
actor, a reset of its envs with a seed derived from (fleet seed, actor, restart count),
recorded as a :class:`FaultEvent`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import ray
from ray.exceptions import ActorDiedError, GetTimeoutError, RayActorError

from carpool.errors import CarpoolError

__all__ = ["ActorFailedError", "ActorTimeoutError", "FaultEvent", "FaultHandling"]


class ActorFailedError(CarpoolError, RuntimeError):
    """An actor of a :class:`RolloutFleet` died (or could not be restarted); a
    ``carpool.CarpoolError`` and a RuntimeError.

    Attributes: ``actor_index``, ``env_indices`` (range of the fleet's env indices the
    actor held), ``cause`` (the exception Ray raised, or None).
    """

    def __init__(self, message: str, actor_index: int, env_indices: range, cause: BaseException | None = None):
        super().__init__(message)
        self.actor_index = actor_index
        self.env_indices = env_indices
        self.cause = cause


class ActorTimeoutError(CarpoolError, TimeoutError):
    """Actors of a :class:`RolloutFleet` did not answer within the fleet's ``timeout_s``;
    a ``carpool.CarpoolError`` and a TimeoutError (as before). ``actor_indices``: the
    actors that were late."""

    def __init__(self, message: str, actor_indices: Sequence[int]):
        super().__init__(message)
        self.actor_indices = list(actor_indices)


@dataclass(frozen=True)
class FaultEvent:
    """One actor failure seen by the fleet.

    ``env_indices``: the fleet env indices the actor held (all of them were reset when
    ``restarted``); ``reset_seed``: the seed those envs were reset with; ``step``: the
    fleet's step counter (env steps per env) when the fault was seen; ``cause``: what
    Ray reported; ``old_pid``/``new_pid``: the actor's process before and after.
    """

    actor_index: int
    env_indices: range
    restarted: bool
    reset_seed: int | None
    step: int
    cause: str
    old_pid: int | None = None
    new_pid: int | None = None


class FaultHandling:
    """The fault handling and the fault-aware round trips of :class:`carpool.ray.RolloutFleet`
    (a mixin: the fleet holds the state below)."""

    num_envs: int
    envs_per_actor: int
    seed: int
    on_actor_failure: str
    max_restarts: int
    timeout_s: float
    actors: list[Any]
    faults: list[FaultEvent]
    _info: list[dict[str, Any]]
    _generation: list[int]
    _restarts: list[int]
    _fresh: dict[int, np.ndarray]
    _steps: int

    def env_range(self, actor_index: int) -> range:
        """The fleet env indices actor ``actor_index`` holds."""
        e = self.envs_per_actor
        return range(actor_index * e, (actor_index + 1) * e)

    def _error(self, j: int, cause: BaseException | None, what: str) -> ActorFailedError:
        r = self.env_range(j)
        info = self._info[j] if hasattr(self, "_info") else {}
        where = f"pid {info.get('pid')} on node {info.get('node_ip')}" if info else "not started"
        why = "" if cause is None else f": {type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}"
        return ActorFailedError(
            f"carpool.ray.RolloutFleet: actor {j} ({where}), holding envs {r.start}..{r.stop - 1} "
            f"of {self.num_envs}, {what}{why}",
            j,
            r,
            cause,
        )

    def _handle_fault(self, j: int, cause: BaseException | None) -> np.ndarray:
        """Actor j died (cause) or came back un-reset (None): raise, or wait for Ray's
        restart, reset its envs and return their observations."""
        if isinstance(cause, BaseException) and not isinstance(cause, RayActorError):
            raise cause  # an error inside the actor's method (bad input...): not a fault
        r = self.env_range(j)
        old_pid = self._info[j].get("pid")
        if self.on_actor_failure == "raise":
            raise self._error(j, cause, "died (on_actor_failure='raise'; 'restart' resets its envs instead)")
        self._restarts[j] += 1
        if self._restarts[j] > self.max_restarts:
            raise self._error(j, cause, f"died and Ray's restarts are used up (max_restarts={self.max_restarts})")
        self._generation[j] += 1
        reset_seed = int(
            np.random.SeedSequence([self.seed, 0xFA17, j, self._restarts[j]]).generate_state(1, np.uint64)[0]
        )
        deadline = time.monotonic() + self.timeout_s
        last: BaseException | None = cause
        died = 0  # ActorDiedError answers: Ray gave the actor up (or had not yet seen it die)
        while True:
            try:
                info = ray.get(self.actors[j].describe.remote(), timeout=max(1.0, deadline - time.monotonic()))
                obs, _ = ray.get(
                    self.actors[j].reset.remote(reset_seed, None), timeout=max(1.0, deadline - time.monotonic())
                )
                break
            except (RayActorError, GetTimeoutError) as e:
                last = e
                if isinstance(e, ActorDiedError):
                    died += 1
                    if died >= 10:
                        raise self._error(j, e, "died and Ray did not restart it") from e
                if time.monotonic() >= deadline:
                    raise self._error(j, last, f"died and did not come back within {self.timeout_s:g} s") from e
                time.sleep(0.2)
        self._info[j] = info
        self.faults.append(
            FaultEvent(
                actor_index=j,
                env_indices=r,
                restarted=True,
                reset_seed=reset_seed,
                step=self._steps,
                cause="actor came back un-reset" if cause is None else f"{type(cause).__name__}: {cause}",
                old_pid=old_pid,
                new_pid=info.get("pid"),
            )
        )
        self._fresh.pop(j, None)
        return np.asarray(obs)

    # ------------------------------------------------------------------ plumbing
    def _gather(self, refs: Sequence[Any], what: str) -> list[Any]:
        """ray.get of each ref (None stays None), with exceptions returned in place."""
        live = [r for r in refs if r is not None]
        if live:
            _, not_ready = ray.wait(live, num_returns=len(live), timeout=self.timeout_s)
            if not_ready:
                late = [j for j, r in enumerate(refs) if r is not None and r in not_ready]
                raise ActorTimeoutError(
                    f"carpool.ray.RolloutFleet.{what}: actors {late} did not answer within {self.timeout_s:g} s",
                    late,
                )
        out: list[Any] = []
        for r in refs:
            if r is None:
                out.append(None)
                continue
            try:
                out.append(ray.get(r))
            except RayActorError as e:
                out.append(e)
        return out

    def _get_one(self, j: int, ref: Any, what: str) -> Any:
        try:
            return ray.get(ref, timeout=self.timeout_s)
        except RayActorError as e:
            return e
        except GetTimeoutError as e:
            raise ActorTimeoutError(
                f"carpool.ray.RolloutFleet.{what}: actor {j} did not answer within {self.timeout_s:g} s", [j]
            ) from e

    def _get_map(self, refs: Mapping[int, Any], what: str) -> dict[int, Any]:
        keys = list(refs)
        vals = self._gather([refs[k] for k in keys], what)
        out = {}
        for j, v in zip(keys, vals, strict=True):
            if isinstance(v, BaseException):
                if what == "reset" and self.on_actor_failure == "restart":
                    v = (self._handle_fault(j, v), {})  # reset with its fault seed
                else:
                    raise self._error(j, v, f"died during {what}()")
            out[j] = v
        return out

    def _get_all(self, refs: Sequence[Any], what: str) -> list[Any]:
        vals = self._gather(refs, what)
        for j, v in enumerate(vals):
            if isinstance(v, BaseException):
                raise self._error(j, v, f"died during {what}()")
        return vals
