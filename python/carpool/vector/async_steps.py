"""Asynchronous stepping of a :class:`carpool.VectorEnv` in groups of envs, after
EnvPool's ``send``/``recv`` interface.

The N envs are cut into ⌈N / B⌉ fixed **groups** of B = ``batch_size`` consecutive envs
(group g holds envs ``[g·B, min((g+1)·B, N))``: the last one holds the rest when B does
not divide N). B is a multiple of 8 (or N), so that every group is whole SIMD blocks or
ends at N: the engine's own rule for a range of envs (``check_env_range``). A group is in
one of three states:

* ``IDLE``: its last results were received; the caller may :meth:`AsyncSteps.send`
  actions to it;
* ``IN_FLIGHT``: its step runs on the stepping thread (the engine's own threads with
  the GIL released), while the caller works on other groups;
* ``READY``: its results (or its first observations after ``async_reset``) wait for
  :meth:`AsyncSteps.recv`.

The engine's stepping thread (a Rust thread that never takes the GIL, so a policy
running in Python cannot hold a step up; over shared memory, the server, with the Rust
client keeping up to two requests on the wire) runs the sent groups one after another, in
the order they were sent, each on all of the engine's threads (``num_threads``);
:meth:`AsyncSteps.recv` returns the group sent (or readied) longest ago, which is thus
the first to finish. A step in flight writes buffers of the engine's own; ``recv``
copies them into new arrays (or, with ``copy=False``, into the group's buffers, which
its next ``recv`` overwrites).

Bits: an env's trajectory depends on its own seed stream and actions alone (each SIMD
lane is its own), so it is the same bits as under synchronous ``step()`` calls with the
same per-env actions, whatever the order in which groups are sent.
"""

from __future__ import annotations

import enum
import threading
from collections import deque
from typing import Any, NamedTuple, Protocol

import numpy as np
import numpy.typing as npt

from carpool.engine import F32, Bools, Engine
from carpool.errors import ConfigError, InputError, InputTypeError, StateError

__all__ = ["AsyncEngine", "AsyncSteps", "GroupResults", "async_engine", "check_batch_size"]

SIMD_BLOCK = 8
"""Envs per SIMD block: a group is whole blocks."""


class AsyncEngine(Engine, Protocol):
    """An engine that steps ranges of its envs while the caller goes on (``BatchEngine``
    on its stepping thread, ``ShmClient`` with the server)."""

    def submit_step(self, actions: F32, first_env: int, env_count: int, /) -> int:
        """Checks ``actions`` (float32 (env_count, A)) and queues the step of envs
        ``[first_env, first_env + env_count)``; its ticket, at once."""
        ...

    def collect_step(
        self,
        ticket: int,
        obs_out: F32,
        reward_out: F32,
        terminated_out: Bools,
        truncated_out: Bools,
        terms_out: F32 | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: F32 | None = None,
        /,
    ) -> None:
        """Waits for the step of ``ticket`` and writes its outputs (env_count rows)."""
        ...

    def wait_steps(self, discard: bool = False, /) -> None:
        """Waits until no step is queued or running; ``discard``: drops uncollected outputs."""
        ...


def async_engine(engine: Engine, info_keys: tuple[str, ...]) -> AsyncEngine:
    """``engine`` as an :class:`AsyncEngine`; ``ConfigError`` when it cannot step a
    range of its envs (an engine without ``submit_step``) or ``info_keys`` asks for what
    a group's step cannot report."""
    if not callable(getattr(engine, "submit_step", None)):
        raise ConfigError(
            f"asynchronous stepping (send/recv, batch_size < num_envs) needs an engine that steps ranges of its "
            f"envs (the in-process engine, or a shared-memory client); {type(engine).__name__} steps all its envs "
            f"per call"
        )
    if "params" in info_keys:
        raise ConfigError(
            "info_keys 'params' is not reported by recv() (reading every env's parameters would wait for the "
            "steps in flight); call get_params() instead"
        )
    return engine  # type: ignore[return-value]


def check_batch_size(batch_size: Any, num_envs: int) -> int:
    """``batch_size`` checked for ``num_envs`` envs: an int B with 1 <= B <= N, a multiple
    of 8 unless B = N (the last group holds the rest when B does not divide N). None: N.
    Raises ``InputError`` / ``InputTypeError`` naming the value."""
    if batch_size is None:
        return num_envs
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)):
        raise InputTypeError(f"batch_size must be an int or None, got {type(batch_size).__name__} {batch_size!r}")
    b = int(batch_size)
    if not 1 <= b <= num_envs:
        raise InputError(f"batch_size must be in [1, num_envs={num_envs}], got {b}")
    if b != num_envs and b % SIMD_BLOCK != 0:
        raise InputError(
            f"batch_size={b} must be a multiple of {SIMD_BLOCK} (envs are stepped in whole SIMD blocks of "
            f"{SIMD_BLOCK}; the last group may end at num_envs={num_envs}), or equal num_envs"
        )
    return b


class _State(enum.Enum):
    IDLE = "idle"
    IN_FLIGHT = "in flight"
    READY = "ready"


class GroupResults(NamedTuple):
    """One group's outputs, as :meth:`AsyncSteps.recv` hands them out."""

    group: int
    """The group's index g (envs [g·B, min((g+1)·B, N)))."""
    obs: F32
    """(B, D) observations (fewer rows for a last group that holds the rest)."""
    reward: F32
    """(B,) rewards."""
    terminated: Bools
    """(B,) terminations."""
    truncated: Bools
    """(B,) truncations."""
    terms: F32 | None
    """(B, T) reward terms, when asked for."""
    status: npt.NDArray[np.uint8] | None
    """(B,) status bits, when asked for."""
    final_obs: F32 | None
    """(B, D) final observations of the envs that ended (same_step mode)."""
    stepped: bool
    """False for the first observations of an ``async_reset`` (no step was taken)."""


class _Group:
    """One group's buffers and state."""

    def __init__(self, b: int, d: int, t: int, want_terms: bool, want_status: bool, same_step: bool) -> None:
        self.obs = np.zeros((b, d), np.float32)
        self.reward = np.zeros(b, np.float32)
        self.terminated = np.zeros(b, np.bool_)
        self.truncated = np.zeros(b, np.bool_)
        self.terms = np.zeros((b, t), np.float32) if want_terms else None
        self.status = np.zeros(b, np.uint8) if want_status else None
        self.final_obs = np.zeros((b, d), np.float32) if same_step else None
        self.state = _State.IDLE
        self.ticket: int | None = None  # the step in flight
        self.stepped = False


class AsyncSteps:
    """The groups of one engine and the thread that steps them (see the module docs).

    Args:
        engine: The in-process engine (every env reset before the first send).
        batch_size: B, checked by :func:`check_batch_size`.
        want_terms: Keep the reward terms of each step (``info_keys`` has ``reward_terms``).
        want_status: Keep the status bits of each step.
        same_step: The engine's autoreset mode is same_step (final observations kept).
    """

    def __init__(
        self, engine: AsyncEngine, batch_size: int, *, want_terms: bool, want_status: bool, same_step: bool
    ) -> None:
        n = engine.num_envs
        self._engine = engine
        self._num_envs = n
        self.batch_size = check_batch_size(batch_size, n)
        d, t = len(engine.obs_names), len(engine.reward_terms)
        self._action_dim = len(engine.action_names)
        b = self.batch_size
        self._groups = [
            _Group(min(b, n - start), d, t, want_terms, want_status, same_step) for start in range(0, n, b)
        ]
        # Groups READY or IN_FLIGHT, oldest first: what recv() returns next.
        self._order: deque[int] = deque()
        self._lock = threading.Lock()  # send/recv/discard from several caller threads

    @property
    def num_groups(self) -> int:
        """⌈N / B⌉."""
        return len(self._groups)

    def group_envs(self, g: int) -> range:
        """The envs of group ``g``."""
        return range(g * self.batch_size, min((g + 1) * self.batch_size, self._num_envs))

    def outstanding(self) -> int:
        """Groups sent or readied and not yet received."""
        return len(self._order)

    def group_of(self, env_ids: Any) -> tuple[int, np.ndarray | None]:
        """The group whose envs ``env_ids`` lists (each once, any order), and the
        permutation that puts rows given in ``env_ids``'s order into the group's order
        (None when already in order). Raises ``InputError``/``InputTypeError`` naming the
        bad id; ``StateError`` when that group is not waiting for actions."""
        ids = np.asarray(env_ids)
        if ids.dtype.kind not in "iu":
            raise InputTypeError(f"env_ids must be integers, got dtype {ids.dtype}")
        b, n = self.batch_size, self._num_envs
        if ids.ndim != 1 or ids.size == 0:
            raise InputError(f"env_ids must have shape (batch_size,) = ({b},) (one group of envs), got {ids.shape}")
        out = (ids < 0) | (ids >= n)
        if out.any():
            raise InputError(f"env id {int(ids[np.argmax(out)])} is out of range [0, {n})")
        g = int(ids[0]) // b
        envs = self.group_envs(g)
        if ids.shape != (len(envs),):
            raise InputError(
                f"env_ids must have shape ({len(envs)},) (group [{envs.start}, {envs.stop}) of batch_size={b} envs, "
                f"env {int(ids[0])}'s), got {ids.shape}"
            )
        if ids[0] == envs.start and (np.diff(ids) == 1).all():  # the group, in order: the usual case
            self._check_idle(g, int(ids[0]))
            return g, None
        order = np.argsort(ids, kind="stable")
        ranked = ids[order]
        if not np.array_equal(ranked, np.arange(envs.start, envs.stop)):
            rep = ranked[1:][ranked[1:] == ranked[:-1]]
            if rep.size:
                raise InputError(f"env id {int(rep[0])} is repeated in env_ids")
            raise InputError(
                f"env_ids must be the ids of one group of batch_size={b} envs, as recv() returned them "
                f"([{envs.start}, {envs.stop}) for env {int(ids[0])}); got ids from {int(ranked[0])} to "
                f"{int(ranked[-1])}"
            )
        self._check_idle(g, int(ids[0]))
        return g, order

    def _check_idle(self, g: int, env: int) -> None:
        state = self._groups[g].state
        if state is not _State.IDLE:
            envs = self.group_envs(g)
            what = "has a step in flight" if state is _State.IN_FLIGHT else "has results waiting: recv() them first"
            raise StateError(f"env {env} (group [{envs.start}, {envs.stop})) {what}; nothing was sent")

    def send(self, g: int, actions: F32) -> None:
        """Starts group ``g``'s step with ``actions`` (float32 (group size, A), in the
        group's env order; checked by the engine now: a bad action raises, and nothing is
        sent)."""
        grp = self._groups[g]
        envs = self.group_envs(g)
        with self._lock:
            if grp.state is not _State.IDLE:  # another thread sent it meanwhile
                raise StateError(f"group [{envs.start}, {envs.stop}) is not waiting for actions; nothing was sent")
            grp.ticket = self._engine.submit_step(actions, envs.start, len(envs))
            grp.state = _State.IN_FLIGHT
            grp.stepped = True
            self._order.append(g)

    def recv(self, copy: bool) -> GroupResults:
        """The oldest outstanding group's results, once its step has finished (waits for
        it, the GIL released); ``StateError`` when nothing is outstanding. A step that
        failed raises its error here (the group is then idle again)."""
        with self._lock:
            if not self._order:
                raise StateError(
                    "recv() with no step in flight and no results waiting: send() actions first (or async_reset())"
                )
            g = self._order.popleft()
        grp = self._groups[g]
        ticket, grp.ticket = grp.ticket, None
        grp.state = _State.IDLE
        if ticket is not None:
            # Fresh arrays for the caller, or the group's, rewritten in place. Fresh ones
            # become the group's only once the step's outputs are in: a failed step
            # leaves the group's last observations as they were.
            obs, reward, term, trunc = grp.obs, grp.reward, grp.terminated, grp.truncated
            terms, status, final_obs = grp.terms, grp.status, grp.final_obs
            if copy:
                obs, reward = np.empty_like(obs), np.empty_like(reward)
                term, trunc = np.empty_like(term), np.empty_like(trunc)
                terms = None if terms is None else np.empty_like(terms)
                status = None if status is None else np.empty_like(status)
                final_obs = None if final_obs is None else np.empty_like(final_obs)
            self._engine.collect_step(ticket, obs, reward, term, trunc, terms, status, final_obs)
            grp.obs, grp.reward, grp.terminated, grp.truncated = obs, reward, term, trunc
            grp.terms, grp.status, grp.final_obs = terms, status, final_obs
            copy = False  # already new arrays

        def out(a: np.ndarray | None) -> Any:
            return None if a is None else (a.copy() if copy else a)

        return GroupResults(
            g,
            out(grp.obs),
            out(grp.reward),
            out(grp.terminated),
            out(grp.truncated),
            out(grp.terms),
            out(grp.status),
            out(grp.final_obs),
            grp.stepped,
        )

    def last_obs(self, obs: F32) -> None:
        """Writes every group's last observations into ``obs`` (N, D): when no step is in
        flight, each group's buffer holds its envs' latest ones."""
        for g, grp in enumerate(self._groups):
            envs = self.group_envs(g)
            obs[envs.start : envs.stop] = grp.obs

    def wait(self) -> None:
        """Waits until no step is in flight (results are kept for recv): what every
        other call on the engine does first. A failed step's error waits for recv."""
        if any(grp.ticket is not None for grp in self._groups):
            self._engine.wait_steps(False)

    def ready_all(self, obs: F32) -> None:
        """After a reset of every env: each group's first observations (rows of ``obs``,
        (N, D)) wait for recv, in group order, as if just stepped (rewards 0, flags
        False). The caller has discarded what was outstanding (:meth:`discard`)."""
        for g, grp in enumerate(self._groups):
            envs = self.group_envs(g)
            # New arrays: the old ones may be held by the caller (handed out by recv).
            grp.obs = np.array(obs[envs.start : envs.stop], dtype=np.float32)
            grp.reward = np.zeros_like(grp.reward)
            grp.terminated = np.zeros_like(grp.terminated)
            grp.truncated = np.zeros_like(grp.truncated)
            grp.terms = None if grp.terms is None else np.zeros_like(grp.terms)
            grp.status = None if grp.status is None else np.zeros_like(grp.status)
            grp.stepped = False
            grp.state = _State.READY
            self._order.append(g)

    def discard(self) -> None:
        """Waits for the steps in flight and drops every outstanding result (a full
        reset makes them stale): every group is idle after."""
        with self._lock:
            self._engine.wait_steps(True)
            self._order.clear()
            for grp in self._groups:
                grp.ticket = None
                grp.state = _State.IDLE
