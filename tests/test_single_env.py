"""carpool.LaneKeepingEnv and the Gymnasium registration of carpool's ids."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import carpool

IDS = ["carpool/LaneKeeping-v0", "carpool/LaneKeepingNominal-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_registered_and_passes_check_env_without_warnings(env_id):
    assert env_id in gymnasium.registry
    spec = gymnasium.spec(env_id)
    assert spec.max_episode_steps == 1000  # the task's; make's TimeLimit is the one limit
    env = gymnasium.make(env_id)
    assert isinstance(env.unwrapped, carpool.LaneKeepingEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_make_wrappers_do_not_warn_over_an_episode():
    env = gymnasium.make("carpool/LaneKeeping-v0", max_episode_steps=50)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, info = env.reset(seed=0)
        steps = 0
        while True:
            obs, rew, term, trunc, info = env.step(env.action_space.sample())
            steps += 1
            assert obs in env.observation_space
            assert isinstance(rew, float) and isinstance(term, bool) and isinstance(trunc, bool)
            if term or trunc:
                break
    assert steps <= 50
    if not term:
        assert trunc and steps == 50  # truncated once, at the limit asked for


@pytest.mark.parametrize("limit", [1200, 1000, 30])
def test_make_max_episode_steps_is_the_one_limit_in_force(limit):
    """Above the task's 1000 too: the engine does not cut at its own limit under make.
    (An open road keeps the task's 1000 steps of road ahead of a start unless told more.)"""
    more_road = {"road.start_reserve_steps": limit} if limit > 1000 else {}
    env = gymnasium.make("carpool/LaneKeepingNominal-v0", max_episode_steps=limit, **more_road)
    policy = carpool.controllers.make("lqr", env.unwrapped)
    obs, _ = env.reset(seed=0)
    for steps in range(1, 2000):
        obs, _, term, trunc, _ = env.step(policy(obs))
        if term or trunc:
            break
    assert (steps, term, trunc) == (limit, False, True)
    env.close()


def test_make_vec_passes_max_episode_steps_to_the_engine():
    import tomllib

    for kwargs, want in (({}, 600), ({"max_episode_steps": 40}, 40)):
        vec = gymnasium.make_vec("carpool/LaneKeepingHard-v0", num_envs=2,
                                 vectorization_mode="vector_entry_point", **kwargs)
        try:
            assert tomllib.loads(vec.unwrapped.config_toml())["max_episode_steps"] == want
        finally:
            vec.close()


def test_stable_baselines3_env_checker():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(carpool.LaneKeepingEnv())


def test_matches_env_zero_of_the_vector_env():
    single = carpool.LaneKeepingEnv(info_keys=("reward_terms", "params", "status"))
    vec = carpool.VectorEnv(3, info_keys=("reward_terms", "params", "status"), autoreset_mode="disabled")
    o1, i1 = single.reset(seed=77)
    o2, i2 = vec.reset(seed=77)
    np.testing.assert_array_equal(o1, o2[0])
    assert i1["params"]["mass_kg"] == i2["params"]["mass_kg"][0]
    rng = np.random.default_rng(0)
    for _ in range(30):
        a = rng.uniform(-0.3, 0.3, size=(3, 1)).astype(np.float32)
        o1, r1, te1, tr1, i1 = single.step(a[0])
        o2, r2, te2, tr2, i2 = vec.step(a)
        np.testing.assert_array_equal(o1, o2[0])
        assert r1 == r2[0] and te1 == te2[0] and tr1 == tr2[0]
        assert i1["status"] == i2["status"][0]
        assert i1["reward_terms"]["lateral"] == i2["reward_terms"]["lateral"][0]
        if te1 or tr1:
            break


def test_reset_seed_determinism_and_fresh_arrays():
    env = carpool.LaneKeepingEnv()
    o1, _ = env.reset(seed=3)
    o2, _ = env.reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert o1 is not o2
    o3, _ = env.reset(seed=4)
    assert not np.array_equal(o1, o3)
    s1, *_ = env.step(np.zeros(1, np.float32))
    keep = s1.copy()
    env.step(np.zeros(1, np.float32))
    np.testing.assert_array_equal(s1, keep)


def test_nominal_variant_is_the_nominal_sedan():
    env = gymnasium.make("carpool/LaneKeepingNominal-v0")
    sedan = carpool.load_vehicle("sedan")
    for seed in range(3):
        env.reset(seed=seed)
        p = env.unwrapped.get_params()
        for k in ("mass_kg", "yaw_inertia_kgm2", "c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad"):
            assert p[k] == pytest.approx(sedan[k])
    randomized = gymnasium.make("carpool/LaneKeeping-v0")
    masses = set()
    for seed in range(3):
        randomized.reset(seed=seed)
        masses.add(randomized.unwrapped.get_params()["mass_kg"])
    assert len(masses) == 3


def test_make_passes_config_overrides():
    env = gymnasium.make("carpool/LaneKeeping-v0", speed_mps=12.0, **{"randomization.enabled": False})
    env.reset(seed=0)
    assert env.unwrapped.get_params()["speed_mps"] == pytest.approx(12.0)
    with pytest.raises(carpool.ConfigError, match="speeed"):
        gymnasium.make("carpool/LaneKeeping-v0", speeed=1.0)


@pytest.mark.parametrize(
    "action, exc, match",
    [
        (np.zeros(2, np.float32), ValueError, r"shape \(1,\)"),
        (np.zeros((1, 1), np.float32), ValueError, r"shape \(1,\)"),
        (np.zeros(1, np.int64), TypeError, "dtype int64"),
        (np.array([np.nan], np.float32), ValueError, "non-finite"),
    ],
)
def test_bad_actions(action, exc, match):
    env = carpool.LaneKeepingEnv()
    env.reset(seed=0)
    with pytest.raises(exc, match=match):
        env.step(action)
    env.step(np.zeros(1, np.float32))


def test_closed_and_unreset_env_raise():
    env = carpool.LaneKeepingEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(1, np.float32))
    with pytest.raises(RuntimeError, match="closed"):
        env.reset()
    with pytest.raises(ValueError, match="options"):
        carpool.LaneKeepingEnv().reset(options={"x": 1})
