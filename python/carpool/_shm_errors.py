"""The exceptions of the shared-memory client, and the map from a reply's status code to
its exception class (``docs/shm-protocol.md``, "Status codes"). Every class is a
``carpool.CarpoolError``.

::

    ShmError(CarpoolError, RuntimeError)
    ├── NoServerError(ShmError, TimeoutError)     no server on the name within the timeout
    ├── ServerBusyError                           the server already has a client
    ├── ServerDiedError                           the server died while the client waited
    ├── ReplyTimeoutError(ShmError, TimeoutError) the server (alive) did not reply in time
    ├── RequestNotDeliveredError                  iceoryx2 did not deliver a request
    ├── SessionError                              status 5, session-mismatch
    └── ShmProtocolError(ShmError, ValueError)    status 2, bad-request (or an unknown status)
        └── ShmVersionError                       status 1, version-mismatch
    carpool.InputError                            status 3, invalid-input (as in process)
    carpool.InternalError                         status 4, internal (an engine panic)
"""

from __future__ import annotations

from carpool import _shm_layout as L
from carpool.errors import CarpoolError, InputError, InternalError

__all__ = [
    "REPLY_ERRORS",
    "NoServerError",
    "ReplyTimeoutError",
    "RequestNotDeliveredError",
    "ServerBusyError",
    "ServerDiedError",
    "SessionError",
    "ShmError",
    "ShmProtocolError",
    "ShmVersionError",
    "remote_error",
]


class ShmError(CarpoolError, RuntimeError):
    """A shared-memory connection failed."""


class NoServerError(ShmError, TimeoutError):
    """No server appeared on the service name within the timeout."""


class ServerBusyError(ShmError):
    """The server already has a client (it serves one at a time)."""


class ServerDiedError(ShmError):
    """The server died or went away while the client waited."""


class ReplyTimeoutError(ShmError, TimeoutError):
    """The server (still alive) did not reply within the timeout."""


class ShmProtocolError(ShmError, ValueError):
    """The server rejected a malformed message (status bad-request: N, size, flags,
    fields), or a reply broke the protocol."""


class ShmVersionError(ShmProtocolError):
    """Client and server speak different protocol versions (status version-mismatch)."""


class SessionError(ShmError):
    """The request's session is not the server's open one (status session-mismatch):
    another client connected since, or this one was closed."""


class RequestNotDeliveredError(ShmError):
    """iceoryx2 did not deliver a request: the server's queue was full (more than
    ``MAX_IN_FLIGHT`` requests in flight). The server never saw it."""



# Shown (and pickled) under their public home.
for _cls in (
    ShmError,
    NoServerError,
    ServerBusyError,
    ServerDiedError,
    ReplyTimeoutError,
    ShmProtocolError,
    ShmVersionError,
    SessionError,
    RequestNotDeliveredError,
):
    _cls.__module__ = "carpool.shm"


def remote_error(status: int, what: str, msg: str) -> Exception:
    """The exception of an error reply with ``status`` to command ``what``."""
    text = f"server rejected {what}: {msg}"
    if status == L.STATUS_INVALID_INPUT:
        return InputError(msg)  # the engine's own message, as in process
    if status == L.STATUS_INTERNAL:
        return InternalError(text)
    if status == L.STATUS_VERSION_MISMATCH:
        return ShmVersionError(f"{text} (version-mismatch)")
    if status == L.STATUS_SESSION_MISMATCH:
        return SessionError(f"{text} (session-mismatch)")
    if status == L.STATUS_BAD_REQUEST:
        return ShmProtocolError(f"{text} (bad-request)")
    return ShmProtocolError(f"{text} (status {status}, unknown to protocol {L.PROTOCOL_VERSION})")


REPLY_ERRORS = (InputError, InternalError, ShmProtocolError, SessionError)
"""The classes :func:`remote_error` returns: raised while waiting, they mean the server
answered the request (with an error), so it is no longer in flight."""
