"""carpool.sysid.fit: parameters recovered from logs (noise-free, noisy, at the grip
limit, many logs at once, a VectorEnv rollout against get_params()), and the errors of
logs that cannot determine them."""

from __future__ import annotations

import numpy as np
import pytest

import carpool
from carpool import dynamics, sysid

DT_S = 0.05
STEPS = 400  # 20 s
SEDAN = dynamics.load_vehicle("sedan")
LATERAL = ("c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad", "yaw_inertia_kgm2")


def perturbed(front: float = 1.12, rear: float = 0.9, inertia: float = 1.15) -> dict[str, float]:
    v = dict(SEDAN)
    v["c_alpha_front_n_per_rad"] *= front
    v["c_alpha_rear_n_per_rad"] *= rear
    v["yaw_inertia_kgm2"] *= inertia
    return v


def random_steering(seed: int, amplitude_rad: float, hold: int = 5, speed_mps: float = 20.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    steer = np.repeat(rng.uniform(-amplitude_rad, amplitude_rad, STEPS // hold), hold)
    return np.stack([np.full(STEPS, speed_mps), steer], axis=1)


def log(vehicle: dict[str, float], u: np.ndarray, tire: str = "linear", friction: float = 1.0) -> np.ndarray:
    return dynamics.simulate("dynamic", vehicle, np.zeros(5), u, DT_S, tire=tire, friction=friction)


def rel_errors(result: sysid.FitResult, truth: dict[str, float]) -> dict[str, float]:
    return {k: abs(result[k] / truth[k] - 1.0) for k in LATERAL}


@pytest.mark.parametrize("tire", ["linear", "fiala"])
def test_noise_free_logs_give_the_stiffnesses_and_inertia_back(tire: str) -> None:
    truth = perturbed()
    u = random_steering(0, 0.04)
    r = sysid.fit(log(truth, u, tire, 0.8), u, DT_S, vehicle="sedan", tire=tire, friction=0.8)
    assert r.converged and set(r) == set(LATERAL)
    errors = rel_errors(r, truth)
    assert max(errors.values()) < 1e-6, errors  # the bar is 2 %; exact data fits exactly
    assert r.rms_residual < 1e-9
    assert all(0 <= r.std_errors[k] < 1e-6 * truth[k] for k in LATERAL), r.std_errors


def test_observation_noise_grows_the_error_and_the_standard_errors_cover_it() -> None:
    truth = perturbed()
    u = random_steering(1, 0.04)
    xs = log(truth, u)
    # Sensor-like noise: 1 cm position, 1 mrad heading, 0.01 m/s Vy, 1 mrad/s yaw rate.
    sigma = np.array([0.01, 0.01, 1e-3, 0.01, 1e-3])
    worst = []
    for k, scale in enumerate((0.1, 1.0)):
        noisy = xs + np.random.default_rng(10 + k).normal(0, 1, xs.shape) * sigma * scale
        r = sysid.fit(noisy, u, DT_S, vehicle="sedan")
        errors = rel_errors(r, truth)
        worst.append(max(errors.values()))
        for name in LATERAL:
            assert abs(r[name] - truth[name]) < 5 * r.std_errors[name] + 1e-9 * truth[name], (name, scale)
    assert worst[0] < worst[1] < 0.05, worst


def test_friction_is_recovered_when_the_log_reaches_the_grip_limit() -> None:
    truth = perturbed()
    u = random_steering(2, 0.12, hold=10)
    xs = log(truth, u, "fiala", 0.6)
    # The log does reach the limit: the front axle slides fully (|tan α| past
    # 3μFz/Cα, the Fiala model's sliding slip) in some periods.
    lf, lr = truth["lf_m"], truth["lr_m"]
    fz_front = truth["mass_kg"] * 9.81 * lr / (lf + lr)
    vy, r = xs[:-1, 3], xs[:-1, 4]
    tan_alpha = np.tan(u[:, 1] - np.arctan((vy + lf * r) / u[:, 0]))
    assert np.max(np.abs(tan_alpha)) > 3 * 0.6 * fz_front / truth["c_alpha_front_n_per_rad"]
    r = sysid.fit(xs, u, DT_S, vehicle="sedan", tire="fiala", friction=1.0, params=(*LATERAL, "friction"))
    assert r.converged
    assert abs(r["friction"] / 0.6 - 1) < 1e-6, r["friction"]
    assert max(rel_errors(r, truth).values()) < 1e-6


def test_many_logs_are_fitted_at_once_each_with_its_own_parameters() -> None:
    factors = [(1.1, 0.9, 1.2), (0.85, 1.15, 0.9), (1.0, 1.0, 1.0)]
    truths = [perturbed(*f) for f in factors]
    us = np.stack([random_steering(3 + i, 0.04) for i in range(3)])
    xs = np.stack([log(t, u) for t, u in zip(truths, us)])
    r = sysid.fit(xs, us, DT_S, vehicle="sedan")
    assert r["c_alpha_front_n_per_rad"].shape == (3,) and np.all(r.converged)
    for i, truth in enumerate(truths):
        for name in LATERAL:
            assert abs(r[name][i] / truth[name] - 1) < 1e-6, (i, name)
        one = sysid.fit(xs[i], us[i], DT_S, vehicle="sedan")
        assert abs(one["yaw_inertia_kgm2"] - r["yaw_inertia_kgm2"][i]) < 1e-6 * truth["yaw_inertia_kgm2"]


def test_a_vector_env_rollout_gives_every_envs_drawn_parameters_back() -> None:
    n, steps = 8, 160
    env = carpool.VectorEnv(n, seed=4)
    obs, _ = env.reset(seed=4)
    params = env.get_params()
    lqr = carpool.controllers.make("lqr", env)
    rng = np.random.default_rng(4)
    xs, us, ok = [], [], np.ones(n, np.bool_)
    for _ in range(steps):
        # Excitation around the controller's command.
        act = (lqr(obs) + rng.uniform(-0.3, 0.3, (n, 1))).astype(np.float32)
        jac = env.jacobians(act)
        xs.append(jac["x"])
        us.append(jac["u"])
        obs, _, term, trunc, _ = env.step(act)
        ok &= ~(term | trunc)
    assert ok.all(), "an episode ended inside the log (its parameters changed)"
    states = np.stack(xs, axis=1)  # (n, steps, 5): the last state ends the log
    inputs = np.stack(us, axis=1)[:, :-1]
    vehicle = {k: params[k] for k in dynamics.VEHICLE_KEYS}
    cfg = env._model_config()
    r = sysid.fit(
        states, inputs, env.dt_s, vehicle=vehicle, tire=cfg["tire"], friction=1.0,
        integrator=cfg["integrator"], substeps=cfg["substeps"],
        blend_speed_mps=cfg["blend_speed_mps"], relaxation_s=cfg["relaxation_s"],
    )
    assert np.all(r.converged)
    for name in LATERAL:
        np.testing.assert_allclose(r[name], params[name], rtol=1e-6, err_msg=name)
    env.close()


def test_logs_that_cannot_determine_the_parameters_are_refused() -> None:
    u = random_steering(5, 0.04)
    xs = log(perturbed(), u)
    with pytest.raises(carpool.InputError, match="too short a log: 5 transitions"):
        sysid.fit(xs[:6], u[:5], DT_S)
    bad = xs.copy()
    bad[7, 3] = np.nan
    with pytest.raises(carpool.InputError, match=r"states\[7, 3\] = nan"):
        sysid.fit(bad, u, DT_S)
    with pytest.raises(carpool.InputError, match="inputs must have shape"):
        sysid.fit(xs, u[:-1], DT_S)
    with pytest.raises(carpool.ConfigError, match="cannot fit 'lf_m'"):
        sysid.fit(xs, u, DT_S, params=("lf_m",))
    with pytest.raises(carpool.ConfigError, match="twice"):
        sysid.fit(xs, u, DT_S, params=("mass_kg", "mass_kg"))
    # With the linear tire friction only scales the stiffnesses: not separable from them.
    with pytest.raises(carpool.InputError, match="not identifiable together"):
        sysid.fit(xs, u, DT_S, params=("c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad", "friction"))
    # Driving straight excites nothing lateral.
    straight = np.stack([np.full(STEPS, 20.0), np.zeros(STEPS)], axis=1)
    with pytest.raises(carpool.InputError, match="do not depend on them"):
        sysid.fit(log(SEDAN, straight), straight, DT_S)
    # The kinematic model has no stiffness at all.
    kin_u = np.stack([np.full(STEPS, 20.0), u[:, 1], np.zeros(STEPS)], axis=1)
    kin = dynamics.simulate("kinematic", SEDAN, np.zeros(3), kin_u, DT_S)
    with pytest.raises(carpool.InputError, match="not identifiable"):
        sysid.fit(kin, kin_u, DT_S, model="kinematic")
