"""Every error of carpool's Python API is a ``carpool.CarpoolError`` that names the bad value.

A table of bad calls: each must raise the expected carpool class (which is also the
built-in users caught before: ValueError, TypeError, RuntimeError), and its message
must contain the offending value or name.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import carpool
from carpool import (
    CarpoolError,
    ClosedError,
    ConfigError,
    InputError,
    InputTypeError,
    VectorEnv,
    controllers,
    dynamics,
)
from carpool.engine import Engine, check_engine, engine_members
from carpool.errors import StateError
from carpool.evaluation import evaluate
from carpool.evaluation.metrics import moving_average

F32 = np.float32


def _env(n: int = 2, **kw: Any) -> VectorEnv:
    return VectorEnv(n, seed=0, num_threads=1, **kw)


def _reset_env(n: int = 2, **kw: Any) -> VectorEnv:
    env = _env(n, **kw)
    env.reset()
    return env


def _closed_env() -> VectorEnv:
    env = _env()
    env.close()
    return env


def _actions(n: int = 2, value: float = 0.0, dtype: Any = F32) -> np.ndarray:
    return np.full((n, 1), value, dtype)


def _sim(**kw: Any) -> Any:
    args: dict[str, Any] = {
        "model": "kinematic",
        "vehicle": "sedan",
        "x0": np.zeros(3),
        "inputs": np.zeros((4, 3)),
        "dt_s": 0.01,
    }
    args.update(kw)
    return dynamics.simulate(**args)


def _set_render_index(env: VectorEnv, index: Any) -> None:
    env.render_index = index


# (id, call, expected class, a piece of the message that names the bad value)
BAD_CALLS: list[tuple[str, Callable[[], Any], type[Exception], str]] = [
    # --- VectorEnv constructor
    ("num_envs 0", lambda: VectorEnv(0), ConfigError, "num_envs"),
    ("num_envs str", lambda: VectorEnv("four"), InputTypeError, "'four'"),
    ("num_threads 0", lambda: VectorEnv(2, num_threads=0), ConfigError, "num_threads"),
    ("autoreset bogus", lambda: VectorEnv(2, autoreset_mode="bogus"), ConfigError, "'bogus'"),
    ("autoreset int", lambda: VectorEnv(2, autoreset_mode=3), ConfigError, "got 3"),
    ("seed str", lambda: VectorEnv(2, seed="zero"), InputTypeError, "'zero'"),
    ("seed negative", lambda: VectorEnv(2, seed=-1), InputError, "-1"),
    ("seed bool", lambda: VectorEnv(2, seed=True), InputTypeError, "True"),
    ("seed list short", lambda: VectorEnv(4, seed=[1, 2, 3]), InputError, "length=3"),
    ("seed list long", lambda: VectorEnv(2, seed=[1, 2, 3]), InputError, "num_envs=2"),
    ("seed list bad entry", lambda: VectorEnv(2, seed=[1, "x"]), InputTypeError, "seed[1]"),
    ("seed list negative entry", lambda: VectorEnv(2, seed=[-5, 1]), InputError, "-5"),
    ("split bogus", lambda: VectorEnv(2, split="bogus"), ConfigError, "bogus"),
    ("split int", lambda: VectorEnv(2, split=3), InputTypeError, "split"),
    ("config key", lambda: VectorEnv(2, bogus_key=1.0), ConfigError, "bogus_key"),
    ("config nested key", lambda: VectorEnv(2, **{"reward.bogus": 1.0}), ConfigError, "bogus"),
    ("config value", lambda: VectorEnv(2, speed_mps=-3.0), ConfigError, "speed_mps"),
    ("config task id", lambda: VectorEnv(2, config="carpool/Nope-v0"), ConfigError, "carpool/Nope-v0"),
    ("config type", lambda: VectorEnv(2, config=3.5), InputTypeError, "float"),
    ("info_keys", lambda: VectorEnv(2, info_keys=["bogus"]), ConfigError, "bogus"),
    ("render_mode", lambda: VectorEnv(2, render_mode="human"), ConfigError, "'human'"),
    ("render_size", lambda: VectorEnv(2, render_size=(0, 10)), ConfigError, "(0, 10)"),
    ("render_view_m", lambda: VectorEnv(2, render_view_m=float("nan")), ConfigError, "nan"),
    ("render_path_length", lambda: VectorEnv(2, render_path_length=-1), ConfigError, "-1"),
    ("render_index", lambda: VectorEnv(2, render_mode="rgb_array", render_index=5), InputError, "5"),
    ("env_index_offset", lambda: VectorEnv(2, env_index_offset=-1), ConfigError, "-1"),
    ("env_index_offset type", lambda: VectorEnv(2, env_index_offset="a"), InputTypeError, "'a'"),
    ("_core not an engine", lambda: VectorEnv(2, _core=object()), InputTypeError, "object"),
    # --- reset
    ("reset seed list length", lambda: _reset_env().reset(seed=[1, 2, 3]), InputError, "length=3"),
    ("reset seed type", lambda: _reset_env().reset(seed=1.5), InputTypeError, "1.5"),
    ("reset seed too large", lambda: _reset_env().reset(seed=2**64), InputError, str(2**64)),
    ("reset options type", lambda: _reset_env().reset(options=[1]), InputTypeError, "list"),
    ("reset options key", lambda: _reset_env().reset(options={"bogus": 1}), InputError, "bogus"),
    (
        "reset mask list",
        lambda: _reset_env().reset(options={"reset_mask": [True, True]}),
        InputTypeError,
        "list",
    ),
    (
        "reset mask shape",
        lambda: _reset_env().reset(options={"reset_mask": np.ones(3, bool)}),
        InputError,
        "(3,)",
    ),
    (
        "reset mask dtype",
        lambda: _reset_env().reset(options={"reset_mask": np.ones(2, np.int64)}),
        InputTypeError,
        "int64",
    ),
    (
        "reset mask all false",
        lambda: _reset_env().reset(options={"reset_mask": np.zeros(2, bool)}),
        InputError,
        "False",
    ),
    (
        "first reset masked",
        lambda: _env(autoreset_mode="disabled").reset(options={"reset_mask": np.array([True, False])}),
        StateError,
        "first reset",
    ),
    # --- step
    ("step before reset", lambda: _env().step(_actions()), StateError, "reset()"),
    ("step shape", lambda: _reset_env().step(_actions(3)), InputError, "(3, 1)"),
    ("step dtype", lambda: _reset_env().step(_actions(dtype=np.int32)), InputTypeError, "int32"),
    ("step nan", lambda: _reset_env().step(_actions(value=np.nan)), InputError, "NaN"),
    ("step inf", lambda: _reset_env().step(_actions(value=np.inf)), InputError, "inf"),
    ("step ragged", lambda: _reset_env().step([[0.0], [0.0, 1.0]]), InputError, "actions"),
    (
        "step non-contiguous",
        lambda: _reset_env().step(np.zeros((2, 2), np.float64)[:, :1]),
        InputError,
        "contiguous",
    ),
    ("render_index without render_mode", lambda: _set_render_index(_env(), 1), ConfigError, "render_mode"),
    ("render_index out of range", lambda: _set_render_index(_env(render_mode="rgb_array"), 7), InputError, "7"),
    # --- closed env
    ("closed reset", lambda: _closed_env().reset(), ClosedError, "reset()"),
    ("closed step", lambda: _closed_env().step(_actions()), ClosedError, "step()"),
    ("closed get_params", lambda: _closed_env().get_params(), ClosedError, "get_params()"),
    ("closed engine", lambda: _closed_env().core.params(np.zeros((2, 11))), ClosedError, "closed"),
    # --- the single env
    ("single step before reset", lambda: carpool.LaneKeepingEnv().step(np.zeros(1, F32)), StateError, "reset()"),
    ("single reset options", lambda: carpool.LaneKeepingEnv().reset(options={"x": 1}), InputError, "'x'"),
    ("single seed", lambda: carpool.LaneKeepingEnv().reset(seed="s"), InputTypeError, "'s'"),
    ("single render_size", lambda: carpool.LaneKeepingEnv(render_size=(5,)), ConfigError, "(5,)"),
    # --- controllers
    ("controller name", lambda: controllers.make("bogus", _env()), ConfigError, "bogus"),
    ("controller gain", lambda: controllers.make("lqr", _env(), bogus=1.0), ConfigError, "bogus"),
    ("controller env", lambda: controllers.make("lqr", object()), InputTypeError, "object"),
    ("controller vehicle", lambda: controllers.make("lqr", _env(), vehicle="nocar"), ConfigError, "nocar"),
    ("controller vehicle type", lambda: controllers.make("lqr", _env(), vehicle=3), InputTypeError, "3"),
    # --- dynamics
    ("simulate model", lambda: _sim(model="bogus"), ConfigError, "bogus"),
    ("simulate dt", lambda: _sim(dt_s=-0.1), ConfigError, "dt_s"),
    ("simulate x0 shape", lambda: _sim(x0=np.zeros(4)), InputError, "(4,)"),
    ("simulate NaN input", lambda: _sim(inputs=np.full((2, 3), np.nan)), InputError, "NaN"),
    ("simulate vehicle", lambda: _sim(vehicle="nocar"), ConfigError, "nocar"),
    ("simulate vehicle type", lambda: _sim(vehicle=5), InputTypeError, "vehicle"),
    ("simulate substeps", lambda: _sim(substeps=0), ConfigError, "substeps"),
    ("simulate integrator", lambda: _sim(integrator="leapfrog"), ConfigError, "leapfrog"),
    ("simulate tire", lambda: _sim(model="dynamic", x0=np.zeros(5), inputs=np.ones((2, 2)), tire="x"), ConfigError, "x"),
    # --- evaluation / metrics
    ("evaluate policy", lambda: evaluate(object(), _env()), InputTypeError, "object"),
    ("evaluate episodes", lambda: evaluate(lambda o: np.zeros((2, 1), F32), _env(), episodes=0), InputError, "0"),
    ("moving_average window", lambda: moving_average([1.0, 2.0], 0), InputError, "0"),
]


@pytest.mark.parametrize(("call", "cls", "names"), [c[1:] for c in BAD_CALLS], ids=[c[0] for c in BAD_CALLS])
def test_bad_call_raises_a_carpool_error_naming_the_value(
    call: Callable[[], Any], cls: type[Exception], names: str
) -> None:
    with pytest.raises(cls) as info:
        call()
    e = info.value
    assert isinstance(e, CarpoolError), f"{type(e).__mro__} is not a carpool.CarpoolError"
    assert names in str(e), f"message {str(e)!r} does not name {names!r}"


def test_the_classes_keep_their_builtin_bases() -> None:
    """``except ValueError`` / ``TypeError`` / ``RuntimeError`` keep working."""
    assert issubclass(ConfigError, ValueError) and issubclass(InputError, ValueError)
    assert issubclass(InputTypeError, TypeError)
    assert issubclass(ClosedError, RuntimeError) and issubclass(StateError, RuntimeError)
    assert issubclass(carpool.InternalError, RuntimeError)
    for cls in (ConfigError, InputError, InputTypeError, ClosedError, StateError, carpool.InternalError):
        assert issubclass(cls, CarpoolError)
    assert carpool.StateError is StateError


def test_the_gymnasium_wording_of_a_wrong_seed_list_is_kept() -> None:
    env = _reset_env(4)
    with pytest.raises(ValueError, match=r"the length must match num_envs=4 but got length=2"):
        env.reset(seed=[1, 2])


# --------------------------------------------------------------- constructor seeds
def test_constructor_takes_a_seed_list_like_reset() -> None:
    seeds = [11, None, 7, 2**63]
    a = VectorEnv(4, seed=seeds, num_threads=1)
    b = VectorEnv(4, num_threads=1)
    obs_a, _ = a.reset()
    obs_b, _ = b.reset(seed=seeds)
    np.testing.assert_array_equal(obs_a, obs_b)
    for _ in range(20):
        act = np.full((4, 1), 0.3, F32)
        np.testing.assert_array_equal(a.step(act)[0], b.step(act)[0])
    # The seed list is for the first reset only; later unseeded resets continue the streams.
    np.testing.assert_array_equal(a.reset()[0], b.reset()[0])
    # Different per-env seeds give different first observations (the list is not ignored).
    c = VectorEnv(4, seed=[1, 2, 3, 4], num_threads=1)
    assert not np.array_equal(c.reset()[0], obs_a)


def test_a_rejected_reset_keeps_the_constructor_seed() -> None:
    a = VectorEnv(2, seed=[5, 6], num_threads=1)
    with pytest.raises(InputError):
        a.reset(seed=[1])
    b = VectorEnv(2, num_threads=1)
    np.testing.assert_array_equal(a.reset()[0], b.reset(seed=[5, 6])[0])


# --------------------------------------------------------------- the engine check
def test_vector_env_checks_the_engine_it_is_given() -> None:
    core = carpool.BatchEngine(3, num_threads=1)
    env = VectorEnv(3, _core=core)
    assert env.core is core
    with pytest.raises(ConfigError, match=r"num_envs=4 .* num_envs=3"):
        VectorEnv(4, _core=carpool.BatchEngine(3, num_threads=1))
    with pytest.raises(ConfigError, match="same_step"):
        VectorEnv(3, autoreset_mode="same_step", _core=carpool.BatchEngine(3, num_threads=1))


def test_an_object_that_lacks_engine_members_is_named_with_what_it_lacks() -> None:
    class HalfEngine:
        num_envs = 2

        def reset(self, obs: np.ndarray) -> None:
            pass

    with pytest.raises(InputTypeError, match="HalfEngine") as info:
        VectorEnv(2, _core=HalfEngine())
    msg = str(info.value)
    assert "'step'" in msg and "'params'" in msg and "'num_envs'" not in msg


def test_both_engines_have_every_member_of_the_protocol() -> None:
    members = engine_members(Engine)
    assert {"num_envs", "reset", "step", "params", "close", "obs_names", "autoreset"} <= set(members)
    core = carpool.BatchEngine(1, num_threads=1)
    assert check_engine(core) is core
    from carpool.shm import ShmClient

    # Both are Rust classes: every member of the protocol is on the class.
    assert all(hasattr(ShmClient, m) for m in members), [m for m in members if not hasattr(ShmClient, m)]
    assert all(hasattr(carpool.BatchEngine, m) for m in members)


# --------------------------------------------------------------- the Ray fleet
def test_ray_fleet_errors_are_carpool_errors() -> None:
    ray_fleet = pytest.importorskip("carpool.ray")
    assert issubclass(ray_fleet.ActorFailedError, CarpoolError)
    assert issubclass(ray_fleet.ActorFailedError, RuntimeError)
    assert issubclass(ray_fleet.ActorTimeoutError, CarpoolError)
    assert issubclass(ray_fleet.ActorTimeoutError, TimeoutError)
    e = ray_fleet.ActorFailedError("actor 1 died", 1, range(4, 8))
    assert e.actor_index == 1 and e.env_indices == range(4, 8)


RAY_BAD_ARGS: list[tuple[str, dict[str, Any], type[Exception], str]] = [
    ("num_actors", {"num_actors": 0}, ConfigError, "num_actors"),
    ("envs_per_actor", {"envs_per_actor": "2"}, ConfigError, "'2'"),
    ("on_actor_failure", {"on_actor_failure": "ignore"}, ConfigError, "'ignore'"),
    ("num_threads_per_actor", {"num_threads_per_actor": 0}, ConfigError, "num_threads_per_actor"),
    ("max_restarts", {"max_restarts": -1}, ConfigError, "-1"),
    ("timeout_s", {"timeout_s": 0}, ConfigError, "timeout_s"),
    ("seed", {"seed": -2}, InputError, "-2"),
    ("autoreset_mode", {"autoreset_mode": "sometimes"}, ConfigError, "'sometimes'"),
    ("info_keys", {"info_keys": ["bogus"]}, ConfigError, "bogus"),
]


@pytest.mark.parametrize(("kw", "cls", "names"), [c[1:] for c in RAY_BAD_ARGS], ids=[c[0] for c in RAY_BAD_ARGS])
def test_ray_fleet_rejects_bad_arguments_before_starting_ray(kw: dict[str, Any], cls: type[Exception], names: str) -> None:
    ray_fleet = pytest.importorskip("carpool.ray")
    import ray

    args: dict[str, Any] = {"num_actors": 1, "envs_per_actor": 2}
    args.update(kw)
    was_up = ray.is_initialized()
    with pytest.raises(cls) as info:
        ray_fleet.RolloutFleet(**args)
    assert isinstance(info.value, CarpoolError)
    assert names in str(info.value)
    assert ray.is_initialized() == was_up  # refused before any cluster was started
