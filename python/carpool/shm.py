"""The shared-memory face: a ``carpool serve`` server as a ``carpool.VectorEnv``.

::

    $ carpool serve --num-envs 4096 --service lk0 &
    >>> import carpool.shm
    >>> env = carpool.shm.connect("lk0", timeout_s=10)
    >>> obs, info = env.reset(seed=0)
    >>> obs, rew, term, trunc, info = env.step(actions)

:func:`connect` returns a :class:`ShmVectorEnv`, a :class:`carpool.VectorEnv` (so a
``gymnasium.vector.VectorEnv``) with the same interface, infos, seeding and autoreset
behaviour; only the engine lives in the server process. The connection is
``carpool._core.ShmClient``: carpool's one shared-memory client, written in Rust
(``carpool_shm::Client``, the same one Rust and C programs use), with the GIL released
while it waits. The protocol: ``docs/shm-protocol.md``.

Zero copy: the server's engine writes its outputs straight into a shared-memory
sample; with ``copy=False`` :meth:`~ShmVectorEnv.step` returns read-only numpy views on
that sample, valid until the next call (as the in-process env's buffers are
overwritten by the next step), not after :meth:`~ShmVectorEnv.close`. ``copy=True``
(the default) copies them once. Observations of ``reset`` are always copied.

Failures: a server that dies while the client waits raises :class:`ServerDiedError`
within the client's poll slice; no reply within ``reply_timeout_s`` raises
:class:`ReplyTimeoutError`; no server on the name raises :class:`NoServerError`; a
server that already has a client, or whose services hold as many processes as they
allow, raises :class:`ServerBusyError`. Bad input raises what it raises in process
(``carpool.InputError`` naming the value, refused before anything is sent), a step
before the first reset ``carpool.StateError``. Error replies map to classes by their
status: version-mismatch :class:`ShmVersionError`, bad-request :class:`ShmProtocolError`,
session-mismatch :class:`SessionError`, internal ``carpool.InternalError``.

Asynchronous stepping: ``connect(..., batch_size=B)`` gives EnvPool's
``async_reset``/``send``/``recv`` as in process: each ``send`` is one step-envs request
carrying that group's actions alone, and the server steps one group while the caller
computes the next one's actions. Same bits as in process.

Shared-memory segments are readable only by the user who runs the server: run server
and client as the same user.
"""

from __future__ import annotations

from collections.abc import Sequence

from carpool._core import (
    NoServerError,
    ReplyTimeoutError,
    RequestNotDeliveredError,
    ServerBusyError,
    ServerDiedError,
    SessionError,
    ShmClient,
    ShmError,
    ShmProtocolError,
    ShmVersionError,
)
from carpool.errors import InputTypeError
from carpool.vector.args import parse_autoreset_mode
from carpool.vector.env import VectorEnv

__all__ = [
    "NoServerError",
    "ReplyTimeoutError",
    "RequestNotDeliveredError",
    "ServerBusyError",
    "ServerDiedError",
    "SessionError",
    "ShmClient",
    "ShmCore",
    "ShmError",
    "ShmProtocolError",
    "ShmVectorEnv",
    "ShmVersionError",
    "connect",
]

ShmCore = ShmClient
"""The connection's former name (the Python client of earlier releases): the same class."""


class ShmVectorEnv(VectorEnv):
    """:class:`carpool.VectorEnv` whose engine runs in a ``carpool serve`` process.

    Args:
        core: The connection (:func:`connect` makes it).
        copy, seed, info_keys, batch_size: As for :class:`carpool.VectorEnv`; the
            autoreset mode is the server's.
    """

    def __init__(
        self,
        core: ShmClient,
        copy: bool = True,
        seed: int | Sequence[int | None] | None = None,
        info_keys: Sequence[str] | None = (),
        batch_size: int | None = None,
    ) -> None:
        if not isinstance(core, ShmClient):
            raise InputTypeError(
                f"core must be a carpool.shm.ShmClient (see carpool.shm.connect), got {type(core).__name__}"
            )
        super().__init__(
            core.num_envs,
            seed=seed,
            autoreset_mode=parse_autoreset_mode(core.autoreset),
            copy=copy,
            info_keys=info_keys,
            batch_size=batch_size,
            _core=core,
        )
        self._shm = core

    @property
    def core(self) -> ShmClient:
        """The shared-memory connection (:class:`ShmClient`)."""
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
        service: The server's ``--service`` name.
        timeout_s: How long to wait for the server to appear (:class:`NoServerError`).
        copy, seed, info_keys: As for :class:`carpool.VectorEnv`.
        reply_timeout_s: How long one request waits for its reply (default
            ``max(timeout_s, 30)``); a server that dies is reported sooner, within
            ``poll_s``.
        poll_s: Longest single block on the event between liveness checks, s.
        spin_us: Poll this long for a reply before blocking, µs (0: block at once).
        batch_size: As for :class:`carpool.VectorEnv`: B < N steps groups of B envs
            with ``send``/``recv`` (None: N).

    Returns:
        The env, reset by nobody yet: call ``reset`` first.
    """
    core = ShmClient(service, timeout_s=timeout_s, reply_timeout_s=reply_timeout_s, poll_s=poll_s, spin_us=spin_us)
    try:
        return ShmVectorEnv(core, copy=copy, seed=seed, info_keys=info_keys, batch_size=batch_size)
    except BaseException:
        core.close()  # a refused argument must not keep the server busy
        raise
