"""The shared-memory client: a ``carpool serve`` server as a ``carpool.VectorEnv``.

::

    $ target/release/carpool serve --num-envs 4096 --service lk0 &
    >>> import carpool.shm
    >>> env = carpool.shm.connect("lk0", timeout_s=10)
    >>> obs, info = env.reset(seed=0)
    >>> obs, rew, term, trunc, info = env.step(actions)

:func:`connect` returns a :class:`ShmVectorEnv`, a subclass of
:class:`carpool.VectorEnv` (so a ``gymnasium.vector.VectorEnv``) with the same
interface, infos and autoreset behaviour; only the engine lives in the server
process. It is built on the ``iceoryx2`` package (PyPI); the server creates every
service and this client only opens them.

Zero copy: the server's engine writes its outputs straight into a shared-memory
sample; with ``copy=False`` :meth:`~ShmVectorEnv.step` returns read-only numpy views
on that sample, valid until the next call (as the in-process env's buffers are
overwritten by the next step). ``copy=True`` (the default) copies them once.
Observations of :meth:`~ShmVectorEnv.reset` are always copied.

Sessions: each connection picks a random session id that the server echoes in
every reply; replies of other sessions (a client that left with requests queued)
or of other requests are dropped and counted in :attr:`ShmCore.dropped_replies`.
No received sample outlives the call that received it, except the one the
``copy=False`` views point into (released at the next call), and none is kept
alive by an exception.

Failures: a server that dies while the client waits raises :class:`ServerDiedError`
within the client's poll slice; no reply within ``reply_timeout_s`` raises
:class:`ReplyTimeoutError`; no server on the name raises :class:`NoServerError`;
a server that already has a client raises :class:`ServerBusyError`. Rejected input
raises the same ``carpool.InputError`` as in process, naming the value. Error
replies map to exception classes by their status (``docs/shm-protocol.md``):
version-mismatch :class:`ShmVersionError`, bad-request :class:`ShmProtocolError`,
invalid-input ``carpool.InputError``, internal ``carpool.InternalError``,
session-mismatch :class:`SessionError`.

Asynchronous stepping: ``connect(..., batch_size=B)`` gives EnvPool's
``async_reset``/``send``/``recv`` as in process (:class:`carpool.VectorEnv`): each
``send`` is one step-envs request carrying that group's actions alone, and up to two
are in flight, so the server steps one group while the caller computes the next one's
actions. Same bits as in process.

Shared-memory segments are readable only by the user who runs the server: run
server and client as the same user.
"""

from __future__ import annotations

from collections.abc import Sequence

from carpool._shm_core import ShmCore
from carpool._shm_errors import (
    NoServerError,
    ReplyTimeoutError,
    RequestNotDeliveredError,
    ServerBusyError,
    ServerDiedError,
    SessionError,
    ShmError,
    ShmProtocolError,
    ShmVersionError,
)
from carpool._vector_args import _MODES
from carpool.errors import InputTypeError
from carpool.vector_env import VectorEnv

__all__ = [
    "NoServerError",
    "ReplyTimeoutError",
    "RequestNotDeliveredError",
    "ServerBusyError",
    "ServerDiedError",
    "SessionError",
    "ShmCore",
    "ShmError",
    "ShmProtocolError",
    "ShmVectorEnv",
    "ShmVersionError",
    "connect",
]


class ShmVectorEnv(VectorEnv):
    """:class:`carpool.VectorEnv` whose engine runs in a ``carpool serve`` process.

    Same interface, spaces, infos, seeding and autoreset as the in-process env (the
    autoreset mode is the server's). ``copy=False``: ``step`` returns read-only views
    on the shared-memory reply, valid until the next call.
    """

    def __init__(
        self,
        core: ShmCore,
        copy: bool = True,
        seed: int | Sequence[int | None] | None = None,
        info_keys: Sequence[str] | None = (),
        batch_size: int | None = None,
    ) -> None:
        if not isinstance(core, ShmCore):
            raise InputTypeError(
                f"core must be a carpool.shm.ShmCore (see carpool.shm.connect), got {type(core).__name__}"
            )
        mode = _MODES[core.autoreset]
        # ShmCore is a carpool._engine.ViewEngine: VectorEnv reads its step outputs
        # through ShmCore.step_views (views on the reply the core owns).
        super().__init__(
            core.num_envs,
            seed=seed,
            autoreset_mode=mode,
            copy=copy,
            info_keys=info_keys,
            batch_size=batch_size,
            _core=core,
        )
        self._shm = core

    @property
    def core(self) -> ShmCore:
        """The shared-memory connection (:class:`ShmCore`)."""
        return self._shm

    def __repr__(self) -> str:
        return (
            f"carpool.shm.ShmVectorEnv(service={self.core.service!r}, num_envs={self.num_envs}, "
            f"autoreset_mode={self.autoreset_mode.name}, copy={self.copy}, id={self.core.id!r})"
        )


def connect(
    service: str,
    timeout_s: float = 10.0,
    *,
    copy: bool = True,
    seed: int | Sequence[int | None] | None = None,
    info_keys: Sequence[str] | None = (),
    reply_timeout_s: float | None = None,
    poll_s: float = 0.05,
    spin_us: float = 0.0,
    batch_size: int | None = None,
) -> ShmVectorEnv:
    """Connects to the ``carpool serve`` server on ``service``.

    Args:
        service: the server's ``--service`` name.
        timeout_s: how long to wait for the server to appear (:class:`NoServerError`).
        copy, seed, info_keys: as for :class:`carpool.VectorEnv`.
        reply_timeout_s: how long one request waits for its reply (default
            ``max(timeout_s, 30)``); a server that dies is reported sooner, within
            ``poll_s``.
        poll_s: longest single block on the event between liveness checks.
        spin_us: poll this long for a reply before blocking (0: block at once).
        batch_size: as for :class:`carpool.VectorEnv`: B < N steps groups of B envs
            with ``send``/``recv``, two step-envs requests in flight (None: N).
    """
    core = ShmCore(service, timeout_s=timeout_s, reply_timeout_s=reply_timeout_s, poll_s=poll_s, spin_us=spin_us)
    try:
        return ShmVectorEnv(core, copy=copy, seed=seed, info_keys=info_keys, batch_size=batch_size)
    except BaseException:
        core.close()  # a refused argument must not keep the server busy
        raise
