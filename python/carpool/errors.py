"""carpool's exception classes (defined in the Rust extension, ``carpool._core``).

::

    CarpoolError(Exception)
    ├── ConfigError(CarpoolError, ValueError)      invalid config, vehicle parameter or option
    ├── InputError(CarpoolError, ValueError)       bad array or value: NaN, wrong shape, out of range
    ├── InputTypeError(CarpoolError, TypeError)    wrong type or dtype
    ├── ClosedError(CarpoolError, RuntimeError)    use of a closed object
    └── InternalError(CarpoolError, RuntimeError)  a bug: a Rust panic, caught at the boundary

Every message names the offending value. Because each class also derives from a
built-in, ``except ValueError`` / ``except TypeError`` keep working.
"""

from carpool._core import (
    CarpoolError,
    ClosedError,
    ConfigError,
    InputError,
    InputTypeError,
    InternalError,
)

__all__ = [
    "CarpoolError",
    "ClosedError",
    "ConfigError",
    "InputError",
    "InputTypeError",
    "InternalError",
]
