"""carpool.evaluate: figures of controllers, callables and SB3 models; lane departures
counted from the status bits or from the terminal observations; every autoreset mode."""

from __future__ import annotations

import numpy as np
import pytest

import carpool
from carpool import AutoresetMode


def _env(mode=AutoresetMode.NEXT_STEP, **kw):
    return carpool.VectorEnv(4, seed=0, num_threads=1, autoreset_mode=mode, randomization={"enabled": False},
                             max_episode_steps=200, **kw)


def test_controller_figures_are_good_and_deterministic() -> None:
    env = _env(info_keys=("status",))
    pol = carpool.controllers.make("lqr", env)
    r1 = carpool.evaluate(pol, env, 6, seed=3)
    r2 = carpool.evaluate(pol, env, 6, seed=3)
    assert r1.to_dict() == r2.to_dict()
    assert r1.episodes == 6 and r1.lane_departure_fraction == 0.0 and r1.mean_length == 200
    assert r1.lateral_rms_m < 0.2 and r1.heading_rms_rad < 0.05 and r1.mean_return > 150
    assert len(r1.returns) == 6 and r1["mean_return"] == r1.mean_return
    env.close()


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize("status", [True, False])
def test_departures_counted_in_every_mode(mode, status) -> None:
    env = _env(mode, info_keys=("status",) if status else ())
    # Full left lock: every episode leaves the lane quickly.
    hard_left = lambda obs: np.ones((obs.shape[0], 1), np.float32)  # noqa: E731
    r = carpool.evaluate(hard_left, env, 10, seed=0)
    assert r.episodes == 10 and r.lane_departure_fraction == 1.0 and r.failure_fraction == 0.0
    assert r.mean_length < 60 and r.mean_return < 0
    # Steering straight on curved roads: a mix, never a failure.
    lqr = carpool.controllers.make("lqr", env)
    assert carpool.evaluate(lqr, env, 5, seed=0).lane_departure_fraction == 0.0
    env.close()


def test_normalized_observations_are_unscaled() -> None:
    a = _env()
    b = _env(observation={"normalize": True})
    ra = carpool.evaluate(carpool.controllers.make("stanley", a), a, 4, seed=1)
    rb = carpool.evaluate(carpool.controllers.make("stanley", b), b, 4, seed=1)
    assert ra.lateral_rms_m == pytest.approx(rb.lateral_rms_m, rel=1e-3)
    assert ra.heading_rms_rad == pytest.approx(rb.heading_rms_rad, rel=1e-3)


def test_sb3_model_and_trajectory() -> None:
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    from carpool.sb3 import CarpoolVecEnv

    torch.set_num_threads(1)
    venv = CarpoolVecEnv(4, seed=0, randomization={"enabled": False}, max_episode_steps=50)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, device="cpu", seed=0)
    model.learn(64)
    env = _env()
    r = carpool.evaluate(model, env, 4, seed=0)
    assert r.episodes == 4 and np.isfinite(r.mean_return)
    tr = carpool.evaluation.trajectory(carpool.controllers.make("lqr", env), env, seed=2, max_steps=100)
    assert len(tr["e_y_m"]) == 101 and np.all(np.diff(tr["distance_m"]) > 0.5)
    assert np.abs(tr["e_y_m"]).max() < 1.75
    venv.close()
    with pytest.raises(ValueError, match="episodes"):
        carpool.evaluate(model, env, 0)
    with pytest.raises(TypeError):
        carpool.evaluate(42, env, 1)
