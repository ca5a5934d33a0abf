"""carpool: batch-rollout RL environments for lateral vehicle dynamics."""

from carpool._core import __version__
from carpool import dynamics
from carpool.dynamics import load_vehicle, vehicles
from carpool._core import (
    PARAM_NAMES,
    STATUS_NUMERICAL_FAILURE,
    STATUS_OFF_LANE,
    STATUS_ROAD_END,
    BatchEngine,
)
from carpool.env import LaneKeepingEnv
from carpool import controllers
from carpool.evaluation import EvalResult, evaluate
from carpool.registration import ENV_IDS, register_envs
from carpool.vector_env import INFO_KEYS, AutoresetMode, VectorEnv
from carpool.errors import (
    CarpoolError,
    ClosedError,
    ConfigError,
    InputError,
    InputTypeError,
    InternalError,
    StateError,
)

register_envs()

__all__ = [
    "AutoresetMode",
    "BatchEngine",
    "EvalResult",
    "ENV_IDS",
    "INFO_KEYS",
    "LaneKeepingEnv",
    "PARAM_NAMES",
    "STATUS_NUMERICAL_FAILURE",
    "STATUS_OFF_LANE",
    "STATUS_ROAD_END",
    "VectorEnv",
    "register_envs",
    "CarpoolError",
    "ClosedError",
    "ConfigError",
    "InputError",
    "InputTypeError",
    "InternalError",
    "StateError",
    "__version__",
    "controllers",
    "evaluate",
    "dynamics",
    "load_vehicle",
    "vehicles",
]
