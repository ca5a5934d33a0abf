"""Observation history (``observation.history_steps``, issue 26 §1) through every front end.

The engine writes the history into the step's rows (its own tests, in
crates/carpool-batch/tests/it/history.rs, check it bit by bit in every autoreset mode and
thread count); here each front end is checked to take the width, names and bounds from
the spec, and to return the engine's rows: the VectorEnv (step, async send/recv, copy=False),
the single env, SB3, shared memory, PufferLib and the Ray fleet.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import carpool

K = 3
HIST = {"observation.history_steps": K}
SHORT = {"max_episode_steps": 25}
BASE_NAMES = ["e_y_m", "e_psi_rad", "vy_mps", "yaw_rate_radps", "steer_rad", "speed_mps",
              "curvature_0m_1pm", "curvature_10m_1pm", "curvature_20m_1pm", "curvature_40m_1pm"]
D = len(BASE_NAMES)


def expected_names(k: int, actions: tuple[str, ...] = ("steer",)) -> list[str]:
    names = list(BASE_NAMES)
    for j in range(k, 0, -1):
        names += [f"{n}@t-{j}" for n in BASE_NAMES] + [f"action_{a}@t-{j}" for a in actions]
    return names + (["history_valid_frames"] if k else [])


def actions(rng: np.random.Generator, n: int, ad: int = 1) -> np.ndarray:
    # Wide, past [-1, 1] at times: vehicles leave the lane, and a frame holds the clamped action.
    return rng.uniform(-1.3, 1.3, size=(n, ad)).astype(np.float32)


def split_row(obs: np.ndarray, ad: int = 1, k: int = K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(observation proper, frames (…, k, D + ad) oldest first, valid count) of rows `obs`."""
    frames = obs[..., D:-1].reshape(*obs.shape[:-1], k, D + ad)
    return obs[..., :D], frames, obs[..., -1]


def check_step(prev: np.ndarray, a: np.ndarray, obs: np.ndarray, reset: np.ndarray, what: str) -> None:
    """Rows `obs` after rows `prev` answered by actions `a`: the newest frame is the previous
    observation and the clamped action, older frames shift by one, one more frame is real;
    rows in `reset` are a reset's (history zero, count 0)."""
    ad = a.shape[1]
    p_obs, p_frames, p_count = split_row(prev, ad)
    _, frames, count = split_row(obs, ad)
    go = ~reset
    np.testing.assert_array_equal(frames[go, -1, :D], p_obs[go], err_msg=f"{what}: frame t-1 observation")
    np.testing.assert_array_equal(frames[go, -1, D:], np.clip(a[go], -1, 1), err_msg=f"{what}: frame t-1 action")
    np.testing.assert_array_equal(frames[go, :-1], p_frames[go, 1:], err_msg=f"{what}: older frames")
    np.testing.assert_array_equal(count[go], np.minimum(p_count[go] + 1, K), err_msg=f"{what}: count")
    assert (frames[reset] == 0).all() and (count[reset] == 0).all(), f"{what}: a reset's history"


def assert_bits(a: np.ndarray, b: np.ndarray, what: str = "") -> None:
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, what
    if a.dtype == np.float32:
        a, b = a.view(np.uint32), b.view(np.uint32)
    np.testing.assert_array_equal(a, b, err_msg=what)


# ---------------------------------------------------------------------------
# VectorEnv


@pytest.mark.parametrize("k", [0, 1, K])
def test_width_names_and_bounds_follow_the_history(k):
    env = carpool.VectorEnv(2, seed=0, **{"observation.history_steps": k, "action.longitudinal": True})
    ad = 2
    assert env.obs_names == expected_names(k, ("steer", "accel"))
    od = D + k * (D + ad) + (1 if k else 0)
    assert env.single_observation_space.shape == (od,)
    assert env.observation_space.shape == (2, od)
    low, high = env.single_observation_space.low, env.single_observation_space.high
    for j in range(k):
        f = D + j * (D + ad)
        assert_bits(low[f:f + D], low[:D])
        assert_bits(high[f:f + D], high[:D])
        assert (low[f + D:f + D + ad] == -1).all() and (high[f + D:f + D + ad] == 1).all()
    if k:
        assert (low[-1], high[-1]) == (0.0, float(k))
    assert len(env.core.obs_gain) == od
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, od) and obs in env.observation_space
    for _ in range(5):
        obs, *_ = env.step(np.zeros((2, ad), np.float32))
        assert obs in env.observation_space
    env.close()


@pytest.mark.parametrize("mode", ["next_step", "same_step", "disabled"])
@pytest.mark.parametrize("threads", [1, 2])
def test_the_last_frame_is_the_last_step(mode, threads):
    n = 24
    noise = {"dist": "uniform", "low": 0.0, "high": 0.05, "relative": False}
    env = carpool.VectorEnv(n, seed=3, num_threads=threads, autoreset_mode=mode, **HIST, **SHORT,
                            **{"observation.normalize": True, "randomization.obs_noise": noise})
    prev, _ = env.reset(seed=3)
    check_step(np.zeros_like(prev), np.zeros((n, 1), np.float32), prev, np.ones(n, bool), "reset")
    rng = np.random.default_rng(0)
    pending = np.zeros(n, bool)
    resets = 0
    for t in range(60):
        a = actions(rng, n)
        obs, _, term, trunc, info = env.step(a)
        done = term | trunc
        if mode == "next_step":
            check_step(prev, a, obs, pending, f"step {t}")
            resets += pending.sum()
            pending = done
        elif mode == "same_step":
            check_step(prev, a, obs, done, f"step {t}")
            for i in np.flatnonzero(done):
                check_step(prev[i:i + 1], a[i:i + 1], info["final_obs"][i][None], np.zeros(1, bool), f"final {t}")
            resets += done.sum()
        else:
            check_step(prev, a, obs, np.zeros(n, bool), f"step {t}")
            if done.any():
                obs, _ = env.reset(options={"reset_mask": done})
                every = np.ones(done.sum(), bool)
                check_step(obs[done], a[done], obs[done], every, f"masked reset {t}")
                resets += done.sum()
        prev = obs
    assert resets > 5, "the test should cover resets"
    env.close()


def test_async_steps_and_copy_false_give_the_stepped_bits():
    n, b = 16, 8
    ref = carpool.VectorEnv(n, seed=5, num_threads=1, **HIST, **SHORT)
    asy = carpool.VectorEnv(n, seed=5, num_threads=2, batch_size=b, copy=False, **HIST, **SHORT)
    want, _ = ref.reset(seed=5)
    asy.async_reset(seed=5)
    rng = np.random.default_rng(1)
    got = {}
    for _ in range(2):
        obs, _, _, _, info = asy.recv()
        got[int(info["env_id"][0]) // b] = obs.copy()
    for t in range(40):
        a = actions(rng, n)
        for g in (0, 1):
            assert_bits(got[g], want[g * b:(g + 1) * b], f"group {g} step {t}")
            asy.send(a[g * b:(g + 1) * b], np.arange(g * b, (g + 1) * b))
            obs, _, _, _, info = asy.recv()
            got[int(info["env_id"][0]) // b] = obs.copy()
        want, *_ = ref.step(a)
    ref.close()
    asy.close()


# ---------------------------------------------------------------------------
# The single env


def test_single_env_carries_the_history():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = carpool.LaneKeepingEnv(**HIST)
    assert env.observation_space.shape == (D + K * (D + 1) + 1,)
    assert env.obs_names == expected_names(K)
    check_env(env, skip_render_check=True)
    made = gymnasium.make("carpool/LaneKeeping-v0", **HIST)
    ref = carpool.VectorEnv(1, **HIST)
    obs, _ = made.reset(seed=4)
    want, _ = ref.reset(seed=4)
    assert_bits(obs, want[0])
    rng = np.random.default_rng(2)
    for t in range(30):
        a = actions(rng, 1)
        obs, _, term, trunc, _ = made.step(a[0])
        want, *_ = ref.step(a)
        assert_bits(obs, want[0], f"step {t}")
        if term or trunc:
            break
    made.close()
    ref.close()
    env.close()


# ---------------------------------------------------------------------------
# SB3


def test_sb3_vec_env_and_terminal_observations_carry_the_history():
    pytest.importorskip("stable_baselines3")
    from carpool.sb3 import CarpoolVecEnv

    n = 8
    venv = CarpoolVecEnv(n, seed=1, **HIST, **SHORT)
    assert venv.observation_space.shape == (D + K * (D + 1) + 1,)
    ref = carpool.VectorEnv(n, autoreset_mode="same_step", **HIST, **SHORT)
    assert_bits(venv.reset(), ref.reset(seed=1)[0])
    rng = np.random.default_rng(0)
    finals = 0
    for t in range(40):
        a = actions(rng, n)
        obs, _, dones, infos = venv.step(a)
        o_ref, _, _, _, i_ref = ref.step(a)
        assert_bits(obs, o_ref, f"step {t}")
        for i in np.flatnonzero(dones):
            assert_bits(infos[i]["terminal_observation"], i_ref["final_obs"][i])
            assert infos[i]["terminal_observation"][-1] > 0  # the ended episode's frames
            finals += 1
    assert finals > 0
    venv.close()
    ref.close()


# ---------------------------------------------------------------------------
# Shared memory


def test_shm_serves_the_history(tmp_path: Path):
    pytest.importorskip("carpool.shm")
    from support.servers import CARPOOL, Server, unique

    from carpool import shm

    if not CARPOOL.exists():
        pytest.skip(f"{CARPOOL} not built (make build-cli)")
    cfg = tmp_path / "history.toml"
    cfg.write_text(f"max_episode_steps = 25\n[observation]\nhistory_steps = {K}\n")
    n = 16
    for mode in ("next_step", "same_step"):
        with Server(unique("history"), n, "--config", str(cfg), "--autoreset", mode) as srv:
            remote = shm.connect(srv.service, timeout_s=10)
            local = carpool.VectorEnv(n, config=str(cfg), autoreset_mode=mode, num_threads=1)
            try:
                assert list(remote.obs_names) == list(local.obs_names) == expected_names(K)
                assert remote.single_observation_space == local.single_observation_space
                assert_bits(remote.reset(seed=2)[0], local.reset(seed=2)[0])
                rng = np.random.default_rng(3)
                for t in range(40):
                    a = actions(rng, n)
                    got, want = remote.step(a), local.step(a)
                    for x, y in zip(got[:4], want[:4], strict=True):
                        assert_bits(x, y, f"{mode} step {t}")
                    if mode == "same_step" and "final_obs" in want[4]:
                        for i in np.flatnonzero(want[4]["_final_obs"]):
                            assert_bits(got[4]["final_obs"][i], want[4]["final_obs"][i])
            finally:
                remote.close()
                local.close()


# ---------------------------------------------------------------------------
# PufferLib


def test_puffer_env_carries_the_history():
    puffer = pytest.importorskip("carpool.puffer", exc_type=ImportError)
    n = 8
    for mode in ("same_step", "next_step"):
        env = puffer.CarpoolPufferEnv(n, num_threads=1, autoreset_mode=mode, **HIST, **SHORT)
        ref = carpool.VectorEnv(n, num_threads=1, autoreset_mode=mode, **HIST, **SHORT)
        assert env.single_observation_space.shape == (D + K * (D + 1) + 1,)
        assert env.observations.shape == (n, D + K * (D + 1) + 1)
        assert_bits(env.reset(seed=7)[0], ref.reset(seed=7)[0])
        rng = np.random.default_rng(7)
        for t in range(40):
            a = actions(rng, n)
            got, want = env.step(a), ref.step(a)
            for x, y in zip(got[:4], want[:4], strict=True):
                assert_bits(x, y, f"{mode} step {t}")
        env.close()
        ref.close()


# ---------------------------------------------------------------------------
# The Ray fleet


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_ray_fleet_carries_the_history():
    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    pytest.importorskip("ray")
    from carpool.ray import RolloutFleet
    from carpool.ray.local import local_cluster

    with local_cluster(num_workers=2, cpus_per_worker=1, log_to_driver=False):
        ref = carpool.VectorEnv(8, seed=9, num_threads=1, **HIST, **SHORT)
        with RolloutFleet(2, 4, seed=9, **HIST, **SHORT) as fleet:
            assert list(fleet.obs_names) == expected_names(K)
            assert_bits(fleet.reset()[0], ref.reset()[0])
            rng = np.random.default_rng(9)
            for t in range(30):
                a = actions(rng, 8)
                got, want = fleet.step(a), ref.step(a)
                for x, y in zip(got[:4], want[:4], strict=True):
                    assert_bits(x, y, f"step {t}")
        ref.close()


# ---------------------------------------------------------------------------
# Classical controllers read the observation proper and ignore the frames.


@pytest.mark.parametrize("name", ["lqr", "stanley", "pure_pursuit"])
def test_controllers_act_the_same_with_a_history(name):
    n = 8
    plain = carpool.VectorEnv(n, seed=6, **{"observation.normalize": True})
    hist = carpool.VectorEnv(n, seed=6, **HIST, **{"observation.normalize": True})
    cp, ch = carpool.controllers.make(name, plain), carpool.controllers.make(name, hist)
    o_p, _ = plain.reset()
    o_h, _ = hist.reset()
    for t in range(50):
        a_p, a_h = cp(o_p), ch(o_h)
        assert_bits(a_p, a_h, f"{name} step {t}")
        o_p, *_ = plain.step(a_p)
        o_h, *_ = hist.step(a_h)
        assert_bits(o_p, o_h[:, :D], f"{name} step {t}")
    plain.close()
    hist.close()


def test_the_mpc_reads_the_observation_proper():
    n = 4
    plain = carpool.VectorEnv(n, config="carpool/LaneKeepingHard-v0", seed=2)
    hist = carpool.VectorEnv(n, config="carpool/LaneKeepingHard-v0", seed=2, **HIST)
    mp = carpool.controllers.make("mpc", plain, horizon=5)
    mh = carpool.controllers.make("mpc", hist, horizon=5)
    o_p, _ = plain.reset()
    o_h, _ = hist.reset()
    d = len(plain.obs_names)
    for t in range(10):
        a_p, a_h = mp(o_p), mh(o_h)
        assert_bits(a_p, a_h, f"step {t}")
        o_p, *_ = plain.step(a_p)
        o_h, *_ = hist.step(a_h)
        assert_bits(o_p, o_h[:, :d], f"step {t}")
    plain.close()
    hist.close()
