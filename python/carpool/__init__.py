"""carpool: batch-rollout RL environments for lateral vehicle dynamics."""

from carpool import controllers, dynamics, sysid
from carpool._core import (
    PARAM_NAMES,
    STATUS_NUMERICAL_FAILURE,
    STATUS_OFF_LANE,
    STATUS_ROAD_END,
    BatchEngine,
    __version__,
)
from carpool.dynamics import load_vehicle, vehicles
from carpool.env import LaneKeepingEnv
from carpool.errors import (
    CarpoolError,
    ClosedError,
    ConfigError,
    InputError,
    InputTypeError,
    InternalError,
    StateError,
)
from carpool.evaluation import EvalResult, evaluate
from carpool.registration import ENV_IDS, register_envs
from carpool.vector import INFO_KEYS, AutoresetMode, VectorEnv

register_envs()

__all__ = [
    "ENV_IDS",
    "INFO_KEYS",
    "PARAM_NAMES",
    "STATUS_NUMERICAL_FAILURE",
    "STATUS_OFF_LANE",
    "STATUS_ROAD_END",
    "AutoresetMode",
    "BatchEngine",
    "CarpoolError",
    "ClosedError",
    "ConfigError",
    "EvalResult",
    "InputError",
    "InputTypeError",
    "InternalError",
    "LaneKeepingEnv",
    "StateError",
    "VectorEnv",
    "__version__",
    "controllers",
    "dynamics",
    "evaluate",
    "load_vehicle",
    "register_envs",
    "sysid",
    "vehicles",
]
