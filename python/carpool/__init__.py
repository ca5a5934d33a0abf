"""carpool: batch-rollout RL environments for lateral vehicle dynamics."""

from carpool._core import __version__
from carpool import dynamics
from carpool.dynamics import load_vehicle, vehicles
from carpool.errors import (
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
    "__version__",
    "dynamics",
    "load_vehicle",
    "vehicles",
]
