"""carpool's exception classes (defined in the Rust extension, ``carpool._core``).

::

    CarpoolError(Exception)
    ├── ConfigError(CarpoolError, ValueError)      invalid config, vehicle parameter or option
    ├── InputError(CarpoolError, ValueError)       bad array or value: NaN, wrong shape, out of range
    ├── InputTypeError(CarpoolError, TypeError)    wrong type or dtype
    ├── ClosedError(CarpoolError, RuntimeError)    use of a closed object
    ├── StateError(CarpoolError, RuntimeError)     a call out of order: step() before reset()
    └── InternalError(CarpoolError, RuntimeError)  a bug: a Rust panic, caught at the boundary

Every message names the offending value. Because each class also derives from a
built-in, ``except ValueError`` / ``except TypeError`` / ``except RuntimeError`` keep
working.

The front ends add their own subclasses: :class:`carpool.shm.ShmError` (and its
subclasses) for the shared-memory client, :class:`carpool.ray.ActorFailedError` and
:class:`carpool.ray.ActorTimeoutError` for the Ray fleet, and
``carpool.puffer.PufferLibMissingError(CarpoolError, ImportError)`` when PufferLib is
not installed (raised by ``import carpool.puffer``).

``StateError`` is raised by the Python wrappers (which track call order) and by the
engine (a call while another thread is inside one).
"""

from carpool._core import (
    CarpoolError,
    ClosedError,
    ConfigError,
    InputError,
    InputTypeError,
    InternalError,
    StateError,
)

__all__ = [
    "CarpoolError",
    "ClosedError",
    "ConfigError",
    "InputError",
    "InputTypeError",
    "InternalError",
    "StateError",
]
