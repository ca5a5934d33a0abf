"""Baseline controllers from Python: construction, batch shapes, normalization,
lane keeping with each, errors."""

from __future__ import annotations

import numpy as np
import pytest

import carpool
from carpool.controllers import CONTROLLER_NAMES


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_each_controller_keeps_the_lane(name: str) -> None:
    env = carpool.VectorEnv(8, seed=0, num_threads=1, randomization={"enabled": False}, max_episode_steps=400)
    pol = carpool.controllers.make(name, env)
    assert pol.name == name and pol.vehicle == "sedan"
    obs, _ = env.reset(seed=2)
    for _ in range(400):
        a = pol(obs)
        assert a.shape == (8, 1) and a.dtype == np.float32 and np.all(np.abs(a) <= 1)
        obs, _, term, _, _ = env.step(a)
        assert not term.any(), f"{name} left the lane"
    env.close()


def test_normalized_observations_give_the_same_actions() -> None:
    raw = carpool.VectorEnv(16, seed=0, randomization={"enabled": False})
    norm = carpool.VectorEnv(16, seed=0, randomization={"enabled": False}, observation={"normalize": True})
    o1, _ = raw.reset(seed=4)
    o2, _ = norm.reset(seed=4)
    for name in CONTROLLER_NAMES:
        a1 = carpool.controllers.make(name, raw)(o1)
        a2 = carpool.controllers.make(name, norm)(o2)
        np.testing.assert_allclose(a1, a2, atol=1e-5)


def test_single_observations_gains_predict_and_large_batches() -> None:
    env = carpool.LaneKeepingEnv(randomization={"enabled": False})
    obs, _ = env.reset(seed=0)
    pol = carpool.controllers.make("lqr", env, r_steer=20.0)
    assert pol.gains["r_steer"] == 20.0
    a = pol(obs)
    assert a.shape == (1,)
    act, state = pol.predict(obs[None])
    assert act.shape == (1, 1) and state is None
    k = pol.core.lqr_gain(20.0)
    assert k is not None and k[0] > 0
    big = np.tile(obs, (70_000, 1))
    out = pol(big)
    assert out.shape == (70_000, 1) and np.all(out == out[0])
    env.close()


def test_two_component_actions_get_zero_acceleration() -> None:
    env = carpool.VectorEnv(3, seed=0, action={"longitudinal": True})
    obs, _ = env.reset(seed=0)
    a = carpool.controllers.make("stanley", env)(obs)
    assert a.shape == (3, 2) and np.all(a[:, 1] == 0)
    env.close()


def test_design_vehicle_and_errors() -> None:
    env = carpool.VectorEnv(2, seed=0, vehicle="suv", randomization={"enabled": False})
    assert carpool.controllers.make("lqr", env).vehicle == "suv"
    assert carpool.controllers.make("lqr", env, vehicle="sedan").vehicle == "sedan"
    with pytest.raises(carpool.ConfigError, match="unknown controller"):
        carpool.controllers.make("pid", env)
    with pytest.raises(carpool.ConfigError, match="lookahead"):
        carpool.controllers.make("pure_pursuit", env, look=1.0)
    with pytest.raises(carpool.ConfigError, match="k_soft"):
        carpool.controllers.make("stanley", env, k_soft=-1.0)
    pol = carpool.controllers.make("lqr", env)
    with pytest.raises(carpool.InputError, match="shape"):
        pol(np.zeros((2, 3), np.float32))
    with pytest.raises(TypeError):
        carpool.controllers.make("lqr", object())
    env.close()
