"""The checks and conversions behind the arguments of carpool's envs (config, seeds,
autoreset mode, info keys, render options, a given engine, actions) and their spaces:
one module that :class:`carpool.VectorEnv`, :class:`carpool.LaneKeepingEnv`, the
shared-memory env, the PufferLib env and the Ray fleet share. Every error is a
:class:`carpool.CarpoolError` naming the bad value.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from carpool import _core
from carpool._core import BatchEngine
from carpool.engine import Engine, check_engine
from carpool.errors import ConfigError, InputError, InputTypeError

#: The render modes of :class:`VectorEnv` and :class:`carpool.LaneKeepingEnv`.
RENDER_MODES = ["rgb_array"]

#: What ``info_keys`` may request in the infos of ``reset``/``step``.
#:
#: * ``"reward_terms"``: a dict of the per-term rewards (float32), keyed by
#:   :attr:`VectorEnv.reward_terms`; their sum is the reward. Step infos only.
#: * ``"params"``: a dict of each env's current physical parameters (float64;
#:   ``preset_index``/``road_index`` int64), keyed like :meth:`VectorEnv.get_params`.
#:   In every reset and step info.
#: * ``"status"``: the task's status bits (uint8; ``carpool.STATUS_OFF_LANE`` = 1,
#:   ``STATUS_NUMERICAL_FAILURE`` = 2, ``STATUS_ROAD_END`` = 4). Step infos only.
INFO_KEYS = ("reward_terms", "params", "status")

_F32_MAX = float(np.finfo(np.float32).max)

INT_PARAMS = ("preset_index", "road_index")

AUTORESET_MODES = {
    "next_step": AutoresetMode.NEXT_STEP,
    "same_step": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}


def parse_autoreset_mode(mode: Any) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        key = mode.strip().lower().replace("-", "_")
        key = {"nextstep": "next_step", "samestep": "same_step"}.get(key, key)
        if key in AUTORESET_MODES:
            return AUTORESET_MODES[key]
    raise ConfigError(
        f"autoreset_mode must be a gymnasium.vector.AutoresetMode (or 'next_step', 'same_step', "
        f"'disabled'), got {mode!r}"
    )


def engine_mode(mode: AutoresetMode) -> str:
    return {
        AutoresetMode.NEXT_STEP: "next_step",
        AutoresetMode.SAME_STEP: "same_step",
        AutoresetMode.DISABLED: "disabled",
    }[mode]


def make_spaces(core: Engine) -> tuple[spaces.Box, spaces.Box]:
    """The single-env observation and action spaces of an engine (float32 Boxes).

    Components the task leaves unbounded (±inf) get ±float32-max bounds, so that the
    spaces are finite (Gymnasium's checker warns on infinite bounds); every finite
    observation lies inside.
    """
    low = np.asarray(core.obs_low, dtype=np.float32)
    high = np.asarray(core.obs_high, dtype=np.float32)
    low[np.isneginf(low)] = -_F32_MAX
    high[np.isposinf(high)] = _F32_MAX
    obs_space = spaces.Box(low, high, dtype=np.float32)
    act_space = spaces.Box(
        np.asarray(core.action_low, dtype=np.float32),
        np.asarray(core.action_high, dtype=np.float32),
        dtype=np.float32,
    )
    return obs_space, act_space


def check_info_keys(info_keys: Iterable[str] | str | None) -> tuple[str, ...]:
    if info_keys is None:
        return ()
    if isinstance(info_keys, str):
        info_keys = (info_keys,)
    keys = tuple(info_keys)
    bad = [k for k in keys if k not in INFO_KEYS]
    if bad:
        raise ConfigError(f"unknown info_keys {bad}; available: {list(INFO_KEYS)}")
    return keys


def new_engine(
    num_envs: int,
    config: str | os.PathLike[str] | Mapping[str, Any] | None,
    overrides: Mapping[str, Any],
    num_threads: int | None,
    autoreset: str,
    env_index_offset: int,
    split: str | None = None,
    spin_us: float | tuple[float, float] | None = None,
) -> BatchEngine:
    if config is not None and not isinstance(config, (str, os.PathLike, Mapping)):
        raise InputTypeError(
            f"config must be None, a task id, a path to a task TOML file or a dict, got {type(config).__name__}"
        )
    if isinstance(config, Mapping) and not isinstance(config, dict):
        config = dict(config)
    if split is not None and not isinstance(split, str):
        raise InputTypeError(f"split must be None or a split name (str), got {type(split).__name__} {split!r}")
    env_index_offset = check_env_index_offset(env_index_offset)
    return BatchEngine(
        num_envs,
        config=config,
        overrides=dict(overrides) or None,
        num_threads=num_threads,
        autoreset=autoreset,
        env_index_offset=env_index_offset,
        split=split,
        spin_us=spin_us,
    )


def check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ConfigError(f"render_mode {render_mode!r} is not supported; supported: {[*RENDER_MODES, None]}")


def is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def check_render_options(size: Any, view_m: Any, path_length: Any) -> None:
    """The picture options of :class:`VectorEnv` / ``LaneKeepingEnv``, checked up front
    (the renderer would otherwise fail at the first ``render()``)."""
    if (
        not isinstance(size, (tuple, list))
        or len(size) != 2
        or not all(is_int(v) and 1 <= int(v) <= 4096 for v in size)
    ):
        raise ConfigError(f"render_size must be (width, height), ints in [1, 4096] px, got {size!r}")
    if isinstance(view_m, bool) or not isinstance(view_m, (int, float, np.number)) or not 0 < float(view_m) < np.inf:
        raise ConfigError(f"render_view_m must be a finite number > 0 (m), got {view_m!r}")
    if not is_int(path_length) or int(path_length) < 0:
        raise ConfigError(f"render_path_length must be an int >= 0, got {path_length!r}")


def check_env_index_offset(offset: Any) -> int:
    if not is_int(offset):
        raise InputTypeError(f"env_index_offset must be an int, got {type(offset).__name__} {offset!r}")
    if not 0 <= int(offset) < 2**64:
        raise ConfigError(f"env_index_offset must be in [0, 2**64), got {offset}")
    return int(offset)


def seed_value(seed: Any) -> int:
    """One seed: an int in [0, 2**64)."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise InputTypeError(f"seed must be an int, a list of ints or None, got {type(seed).__name__} {seed!r}")
    seed = int(seed)
    if not 0 <= seed < 2**64:
        raise InputError(f"seed must be in [0, 2**64), got {seed}")
    return int(seed)


#: A checked seed argument: None, an int, or one int/None per env.
Seed = int | list[int | None] | None


def check_seed(seed: Any, num_envs: int) -> Seed:
    """The seed argument of ``VectorEnv(seed=...)`` and ``reset(seed=...)``, checked:
    None, an int in [0, 2**64), or a sequence of ``num_envs`` such ints or None."""
    if seed is None:
        return None
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
        return seed_value(seed)
    if isinstance(seed, (Sequence, np.ndarray)) and not isinstance(seed, (str, bytes)):
        seeds = list(seed)
        if len(seeds) != num_envs:
            # Gymnasium's wording (SyncVectorEnv), so that code matching it keeps working.
            raise InputError(
                f"If seeds are passed as a list the length must match num_envs={num_envs} but got "
                f"length={len(seeds)}: seed={seeds!r}"
            )
        out: list[int | None] = []
        for i, v in enumerate(seeds):
            try:
                out.append(None if v is None else seed_value(v))
            except (InputError, InputTypeError) as e:
                raise type(e)(f"seed[{i}]: {e}") from None
        return out
    raise InputTypeError(
        f"seed must be an int, a list of {num_envs} ints/None or None, got {type(seed).__name__} {seed!r}"
    )


def check_given_engine(core: Any, num_envs: Any, mode: AutoresetMode) -> Engine:
    """An engine passed as ``VectorEnv(_core=...)``: it must be one, and agree with the
    constructor's ``num_envs`` and ``autoreset_mode``."""
    engine = check_engine(core)
    if num_envs != engine.num_envs:
        raise ConfigError(f"num_envs={num_envs!r} but the engine given as _core has num_envs={engine.num_envs}")
    if engine.autoreset != engine_mode(mode):
        raise ConfigError(
            f"autoreset_mode={engine_mode(mode)!r} but the engine given as _core resets with {engine.autoreset!r}"
        )
    return engine


def entropy_seed() -> int:
    """A fresh 64-bit seed from the OS (what an unseeded first reset uses)."""
    return int(np.random.SeedSequence().generate_state(1, np.uint64)[0])


def check_actions(actions: Any, shape: tuple[int, ...]) -> np.ndarray:
    """``actions`` as a C-contiguous float32 array of ``shape`` (float64 is converted);
    ``InputError``/``InputTypeError`` naming what is wrong: the engine's own check
    (``carpool._core.check_actions``, the one every step applies). Finiteness is the
    engine's check."""
    return _core.check_actions(actions, list(shape))
