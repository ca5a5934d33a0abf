"""RLlib's env runners with carpool's native vector env (gym_env_vectorize_mode=
"vector_entry_point"): the env RLlib builds, the per-runner seeding, the NEXT_STEP
guard, and one PPO iteration with a remote env runner on a local Ray (127.0.0.1,
no dashboard, scratch temp dir), shut down at the end even on failure.
"""

from __future__ import annotations

import os

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before Ray is imported

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

pytest.importorskip("ray.rllib")

import carpool  # noqa: E402
from carpool.ray import rllib as carpool_rllib  # noqa: E402
from carpool.ray.local import local_ray  # noqa: E402

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def ray_local():
    with local_ray(num_cpus=2, log_to_driver=False) as info:
        yield info


def _make_vec(env_id: str, n: int, **kwargs):
    # Exactly RLlib's call in SingleAgentEnvRunner.make_env.
    return gymnasium.make_vec(env_id, num_envs=n, vectorization_mode=gymnasium.VectorizeMode("vector_entry_point"), **kwargs)


@pytest.mark.parametrize("env_id", ["carpool/LaneKeeping-v0", carpool_rllib.ENV_ID])
def test_vector_entry_point_gives_the_native_next_step_env(env_id):
    env = _make_vec(env_id, 8, num_threads=1)
    try:
        assert isinstance(env.unwrapped, carpool.VectorEnv)
        assert env.num_envs == 8
        assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
        carpool_rllib.check_env(env=env)
    finally:
        env.close()


def test_runner_seeds_s_and_s_plus_1_give_disjoint_streams():
    """RLlib resets runner k with seed + k: neighbouring runners must not share streams."""
    n, s = 8, 42
    a, b = _make_vec("carpool/LaneKeeping-v0", n, num_threads=1), _make_vec("carpool/LaneKeeping-v0", n, num_threads=1)
    try:
        oa, _ = a.reset(seed=s)
        ob, _ = b.reset(seed=s + 1)
        pa, pb = a.unwrapped.get_params(), b.unwrapped.get_params()
        for key in ("mass_kg", "yaw_inertia_kgm2", "c_alpha_front_n_per_rad"):
            va, vb = pa[key], pb[key]
            # No env of one runner draws the same parameters as any env of the other.
            assert not np.isin(va, vb).any(), key
            assert len(np.unique(np.concatenate([va, vb]))) == 2 * n, key
        assert not any(np.array_equal(oa[i], ob[j]) for i in range(n) for j in range(n))
    finally:
        a.close()
        b.close()


def test_same_step_is_refused():
    from ray.rllib.algorithms.ppo import PPOConfig

    with pytest.raises(ValueError, match="NEXT_STEP"):
        carpool_rllib.configure(PPOConfig(), 4, env_config={"autoreset_mode": "same_step"})
    env = _make_vec("carpool/LaneKeeping-v0", 2, autoreset_mode="same_step", num_threads=1)
    try:
        with pytest.raises(ValueError, match="NEXT_STEP"):
            carpool_rllib.check_env(env=env)
    finally:
        env.close()


@pytest.mark.slow  # starts Ray and trains one PPO iteration (about 20 s)
def test_one_ppo_iteration_with_a_remote_env_runner(ray_local):
    from ray.rllib.algorithms.ppo import PPOConfig

    seed, n = 11, 8
    config = (
        PPOConfig()
        .env_runners(num_env_runners=1, rollout_fragment_length=32)
        .training(train_batch_size_per_learner=256, minibatch_size=128, num_epochs=1)
        .debugging(seed=seed)
    )
    # The plain id: configure() makes the remote runner import carpool.
    carpool_rllib.configure(config, num_envs_per_env_runner=n, env="carpool/LaneKeeping-v0")
    assert config.gym_env_vectorize_mode == "vector_entry_point"
    algo = config.build_algo()
    try:
        result = algo.train()
        runners = result["env_runners"]
        assert runners["num_env_steps_sampled"] >= 256
        assert np.isfinite(result["learners"]["default_policy"]["total_loss"])
        remote = algo.env_runner_group.foreach_env_runner(
            lambda r: (
                r.worker_index,
                type(r.env.unwrapped).__name__,
                r.env.num_envs,
                r.env.unwrapped.np_random_seed,
                r.env.unwrapped.num_threads,
            ),
            local_env_runner=False,
        )
        # Runner 1 holds one carpool.VectorEnv of n envs, first reset with seed + 1.
        assert remote == [(1, "VectorEnv", n, seed + 1, 1)]
    finally:
        algo.stop()
