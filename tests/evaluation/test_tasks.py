"""The task suite from Python: built-in task ids, evaluation splits, diagnostics,
the saturating tire's functions, the metrics and the benchmark runner."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import carpool
from carpool import dynamics
from carpool.evaluation.benchmark import evaluate_split, markdown_table, run_benchmark
from carpool.evaluation.metrics import episode_metrics, moving_average

HARD = "carpool/LaneKeepingHard-v0"


def test_every_builtin_task_is_registered_with_gymnasium():
    for task_id in carpool.registration.TASK_FILES:
        assert task_id in gymnasium.registry
    env = gymnasium.make_vec(HARD, num_envs=4, vectorization_mode="vector_entry_point", split="extreme")
    try:
        assert env.split == "extreme"
        obs, _ = env.reset(seed=0)
        assert obs.shape[0] == 4 and np.isfinite(obs).all()
    finally:
        env.close()
    single = gymnasium.make(HARD, split="nominal")
    try:
        obs, _ = single.reset(seed=1)
        assert np.isfinite(obs).all()
        assert single.unwrapped.get_params()["friction"] == pytest.approx(0.75)
    finally:
        single.close()


def test_splits_draw_what_they_say():
    train = carpool.VectorEnv(256, config=HARD, seed=0)
    extreme = carpool.VectorEnv(256, config=HARD, split="extreme", seed=0)
    nominal = carpool.VectorEnv(16, config=HARD, split="nominal", seed=0)
    try:
        for env in (train, extreme, nominal):
            env.reset(seed=0)
        pt, pe, pn = train.get_params(), extreme.get_params(), nominal.get_params()
        assert pt["friction"].min() >= 0.5 and pt["friction"].max() <= 1.0
        assert pe["friction"].min() >= 0.25 and pe["friction"].max() <= 0.45
        assert 10.0 <= pt["speed_mps"].min() and pt["speed_mps"].max() <= 35.0
        assert np.all(pn["friction"] == 0.75) and np.all(pn["speed_mps"] == 20.0)
        assert np.all(pn["obs_noise"] == 0.0)
        truck = dynamics.load_vehicle("light_truck")
        factor = pe["mass_kg"] / truck["mass_kg"]
        assert np.all((factor <= 0.8) | (factor >= 1.25)), "extreme masses inside the train range"
        assert set(train.splits) >= {"train", "nominal", "validation", "extreme"}
        assert extreme.splits["extreme"]["eval_seed"] == train.splits["extreme"]["eval_seed"]
    finally:
        for env in (train, extreme, nominal):
            env.close()


def test_the_validation_split_draws_outside_train_and_apart_from_extreme():
    names = ("train", "validation", "extreme")
    envs = {name: carpool.VectorEnv(256, config=HARD, split=name, seed=0) for name in names}
    try:
        p = {name: (env.reset(seed=0), env.get_params())[1] for name, env in envs.items()}
        v = p["validation"]
        assert 0.45 <= v["friction"].min() and v["friction"].max() <= 0.5  # between extreme's and train's
        assert 35.0 <= v["speed_mps"].min() and v["speed_mps"].max() <= 39.0  # above train's and extreme's
        assert p["extreme"]["speed_mps"].max() <= 35.0
        assert set(v["preset_index"]) <= set(p["train"]["preset_index"])  # train's vehicles, not the truck
        assert v["mass_kg"].max() <= dynamics.load_vehicle("suv")["mass_kg"] * 1.25  # train's mass range
        seeds = [s["eval_seed"] for s in envs["train"].splits.values()]
        assert len(set(seeds)) == len(seeds) and envs["train"].splits["validation"]["eval_seed"] == 4100
        assert "checkpoint" in envs["train"].splits["validation"]["description"]
    finally:
        for env in envs.values():
            env.close()
    default = carpool.VectorEnv(64, split="validation", seed=0)
    try:
        default.reset(seed=0)
        speed = default.get_params()["speed_mps"]
        assert 21.0 <= speed.min() and speed.max() <= 24.0  # train 20, extreme 24-30
    finally:
        default.close()


def test_every_task_has_the_splits_and_bad_splits_are_config_errors():
    env = carpool.VectorEnv(4, split="nominal", seed=0)
    try:
        env.reset(seed=0)
        p = env.get_params()
        assert np.all(p["mass_kg"] == dynamics.load_vehicle("sedan")["mass_kg"])
    finally:
        env.close()
    with pytest.raises(carpool.ConfigError, match="holdout.*train"):
        carpool.VectorEnv(4, config=HARD, split="holdout")
    with pytest.raises(carpool.InputTypeError, match="split"):
        carpool.VectorEnv(4, config=HARD, split=3)
    # Overrides are set on top of the split.
    env = carpool.VectorEnv(4, config=HARD, split="nominal", speed_mps=12.0, seed=0)
    try:
        env.reset(seed=0)
        assert np.all(env.get_params()["speed_mps"] == 12.0)
    finally:
        env.close()


def test_diagnostics_are_noise_free_and_physical():
    env = carpool.VectorEnv(64, config=HARD, seed=0)
    try:
        obs, _ = env.reset(seed=0)
        for _ in range(40):
            obs, *_ = env.step(np.full((64, 1), 0.3, np.float32))
        d = env.get_diagnostics()
        assert set(d) == set(env.diagnostic_names)
        mu = env.get_params()["friction"]
        for k in ("front_utilization", "rear_utilization"):
            assert np.all(d[k] >= 0.0) and np.all(d[k] <= 1.0 + 1e-12)
        assert np.all(np.abs(d["lateral_accel_mps2"]) <= mu * dynamics.GRAVITY_MPS2 * (1 + 1e-9))
        assert (d["front_utilization"] > 0.95).any(), "a constant 0.3 steer should saturate some fronts"
        # The observation's e_y has noise; the diagnostics' does not.
        noisy = env.get_params()["obs_noise"] > 0.01
        assert np.any(np.abs(obs[noisy, 0] - d["lateral_error_m"][noisy]) > 1e-6)
    finally:
        env.close()


def test_tire_force_curve_from_python():
    fz = 5000.0
    half = np.linspace(0.0, 1.0, 101)
    alpha = np.r_[-half[::-1], half[1:]]
    fy = dynamics.tire_force("fiala", alpha, 100_000.0, fz, 0.6)
    assert fy.shape == alpha.shape
    assert np.all(np.abs(fy) <= 0.6 * fz * (1 + 1e-15))
    np.testing.assert_array_equal(fy, -fy[::-1])
    assert dynamics.tire_force("fiala", 1e-6, 100_000.0, fz) == pytest.approx(0.1, rel=1e-4)
    assert dynamics.tire_force("linear", 0.5, 100_000.0, fz, 0.5) == pytest.approx(25_000.0)
    # Broadcasting: one α against three loads.
    assert dynamics.tire_force("fiala", 0.3, 80_000.0, np.array([1e3, 2e3, 3e3])).shape == (3,)
    with pytest.raises(carpool.ConfigError, match="tire.*bogus"):
        dynamics.tire_force("bogus", 0.1, 1.0, 1.0)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(carpool.CarpoolError, match="friction"):
            dynamics.tire_force("fiala", 0.1, 1e5, 1e3, bad)


def test_simulate_takes_a_saturating_tire():
    v, dt = 20.0, 0.01
    steer = np.linspace(0.0, 0.2, 4000)
    u = np.stack([np.full_like(steer, v), steer], 1)
    lin = dynamics.simulate("dynamic", "sedan", np.zeros(5), u, dt, tire="linear")
    fia = dynamics.simulate("dynamic", "sedan", np.zeros(5), u, dt, tire="fiala", friction=0.5)
    # Yaw rate: the linear tire's keeps growing, the saturating one's stays near μg/V.
    assert lin[-1, 4] * v > 2 * 9.81
    assert fia[-1, 4] * v < 0.5 * 9.81 * 1.1
    with pytest.raises(carpool.ConfigError, match="tire"):
        dynamics.simulate("kinematic", "sedan", np.zeros(3), np.zeros((2, 3)), dt, tire="fiala")
    with pytest.raises(carpool.ConfigError, match="friction"):
        dynamics.simulate("dynamic", "sedan", np.zeros(5), u[:2], dt, tire="fiala", friction=-0.2)
    assert dynamics.axle_loads("sedan")[0] + dynamics.axle_loads("sedan")[1] == pytest.approx(1573.0 * 9.81)


def test_episode_metrics_by_hand():
    dt = 0.05
    e_y = np.array([0.1, -0.1, 0.1, -0.1])
    m = episode_metrics(dt, e_y, np.zeros(4))
    assert m["lateral_rms_m"] == pytest.approx(0.1)
    assert m["sdlp_m"] == pytest.approx(0.1)
    assert math.isnan(m["comfort_violation_fraction"])
    # 1 s at 4 m/s² (above 3), then 1 s at 0: the 0.5 s averages exceed while the window
    # lies in the first second; the jump to 0 is a jerk of 80 m/s³ (average 8 over 0.5 s).
    a_y = np.r_[np.full(20, 4.0), np.zeros(20)]
    m = episode_metrics(dt, np.zeros(40), np.zeros(40), a_y, np.zeros(40), np.r_[np.ones(10), np.zeros(30)])
    assert m["lateral_accel_exceed_fraction"] == pytest.approx(np.mean(np.abs(moving_average(a_y, 10)[1:]) > 3.0))
    assert 0 < m["lateral_jerk_exceed_fraction"] < 0.5
    assert m["rear_saturation_fraction"] == 0.25 and m["front_saturation_fraction"] == 0.0
    assert m["saturation_fraction"] == 0.25
    np.testing.assert_allclose(moving_average([1, 2, 3, 4], 2), [1.5, 2.5, 3.5])


def test_split_evaluations_are_fixed_and_independent_of_threads():
    lqr = lambda env: carpool.controllers.make("lqr", env)  # noqa: E731
    a = evaluate_split(None, HARD, "nominal", 16, num_threads=1, make_policy=lqr)
    b = evaluate_split(None, HARD, "nominal", 16, num_threads=2, make_policy=lqr)
    assert a.to_dict(per_episode=True) == b.to_dict(per_episode=True)
    assert a.episodes == 16
    assert not math.isnan(a.sdlp_m) and not math.isnan(a.saturation_fraction)


@pytest.mark.timeout(600)
def test_benchmark_runner_writes_json_markdown_and_plot(tmp_path):
    out = tmp_path / "bench"
    cmd = [
        sys.executable, "-m", "carpool.benchmark", "--episodes", "16", "--policies", "zero", "lqr",
        "--splits", "nominal", "extreme", "--out", str(out), "--no-progress", "--threads", "1",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=500)
    assert r.returncode == 0, r.stderr
    doc = json.loads((out / "results.json").read_text())
    res = doc["results"][HARD]
    assert set(res) == {"nominal", "extreme"}
    assert res["nominal"]["zero"]["lane_departure_fraction"] > res["nominal"]["lqr"]["lane_departure_fraction"]
    assert (out / "results.md").read_text().count("| nominal |") == 2
    assert (out / (HARD.replace("/", "_") + ".png")).stat().st_size > 1000
    assert "lqr" in markdown_table(doc)


def test_benchmark_rejects_unknown_policies():
    with pytest.raises(carpool.ConfigError, match="bogus"):
        run_benchmark(policies=["bogus"], episodes=1, progress=False)


def test_controllers_start_from_the_tasks_tuned_gains():
    hard = carpool.VectorEnv(2, config="carpool/LaneKeepingHard-v0")
    try:
        assert carpool.controllers.make("lqr", hard).gains["r_steer"] == 1000.0
        assert carpool.controllers.make("lqr", hard, r_steer=30.0).gains["r_steer"] == 30.0
    finally:
        hard.close()
    plain = carpool.VectorEnv(2)
    try:
        assert carpool.controllers.make("lqr", plain).gains["r_steer"] == 50.0
    finally:
        plain.close()


@pytest.mark.timeout(300)
def test_benchmark_scores_any_sb3_algorithm(tmp_path):
    sb3 = pytest.importorskip("stable_baselines3")
    from carpool.evaluation.benchmark import load_sb3_policy, sb3_algorithm
    from carpool.sb3 import CarpoolVecEnv

    venv = CarpoolVecEnv(carpool.VectorEnv(2, config=HARD, autoreset_mode=carpool.AutoresetMode.SAME_STEP))
    for algo in ("SAC", "TD3", "PPO", "A2C"):
        kw = {"buffer_size": 100} if algo in ("SAC", "TD3") else {"n_steps": 8}
        if algo == "PPO":
            kw["batch_size"] = 8
        path = tmp_path / algo / "model.zip"
        getattr(sb3, algo)("MlpPolicy", venv, **kw).save(path)
        assert sb3_algorithm(path) is getattr(sb3, algo)
        model, norm = load_sb3_policy(path)
        assert type(model).__name__ == algo and norm is None
    venv.close()
    doc = run_benchmark(policies=["zero"], models=[("sac", str(tmp_path / "SAC" / "model.zip"))],
                        splits=["nominal"], episodes=4, progress=False)
    assert set(doc["results"][HARD]["nominal"]) == {"zero", "sac"}
    (tmp_path / "junk.zip").write_bytes(b"not a zip")
    with pytest.raises(carpool.ConfigError, match="not a stable-baselines3 model file"):
        sb3_algorithm(tmp_path / "junk.zip")
