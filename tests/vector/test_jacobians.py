"""carpool.dynamics.step / step_jacobians and VectorEnv.jacobians: exact derivatives
against central finite differences of simulate and of the real env."""

from __future__ import annotations

import numpy as np
import pytest

import carpool
from carpool import dynamics

SEDAN = dynamics.load_vehicle("sedan")


def _batch(model: str, tire: str = "linear") -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    n = 9
    if model == "kinematic":
        x = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-2, 2, n)])
        u = np.column_stack([rng.uniform(1, 20, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-0.05, 0.05, n)])
        return x, u
    vx = rng.uniform(6, 25, n)
    steer = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * rng.uniform(0.01, 0.04, n)
    if tire == "fiala":
        # Slips of one sign within the period, away from zero and from full sliding.
        vy, r = -0.02 * np.sign(steer) * vx / 10, 0.6 * vx * steer / 2.68
    else:
        vy, r = rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n)
    x = np.column_stack([rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-2, 2, n), vy, r])
    return x, np.column_stack([vx, steer])


def _sim1(model, vehicle, x, u, dt, friction=1.0, **kw):
    return dynamics.simulate(model, vehicle, x, u[None, :], dt, friction=friction, **kw)[1]


def _fd_close(exact, f, v0, x_next):
    h = 1e-6 * max(abs(v0), 1.0)
    fd = (f(v0 + h) - f(v0 - h)) / (2 * h)
    noise = 8 * np.finfo(float).eps * np.maximum(np.abs(x_next), 1e-300) / (2 * h)
    scale = max(1e-3, np.max(np.abs(fd)))
    err = np.max(np.maximum(np.abs(exact - fd) - noise, 0.0)) / scale
    assert err < 1e-6, (exact, fd)


CASES = [
    ("kinematic", "linear", "euler"),
    ("kinematic", "linear", "rk4"),
    ("linear", "linear", "euler"),
    ("linear", "linear", "rk4"),
    ("dynamic", "linear", "euler"),
    ("dynamic", "linear", "rk4"),
    ("dynamic", "fiala", "euler"),
    ("dynamic", "fiala", "rk4"),
]


@pytest.mark.parametrize(("model", "tire", "integrator"), CASES)
def test_step_jacobians_match_finite_differences_of_simulate(model, tire, integrator):
    x, u = _batch(model, tire)
    n = len(x)
    friction = np.linspace(0.6, 1.0, n)
    mass = np.linspace(1200.0, 1800.0, n)
    vehicle = {**SEDAN, "mass_kg": mass}
    kw = {"integrator": integrator, "substeps": 2, "tire": tire}
    dt = 0.05
    j = dynamics.step_jacobians(model, vehicle, x, u, dt, friction=friction, **kw)
    ns, ni = x.shape[1], u.shape[1]
    assert j["x_next"].shape == (n, ns) and j["dx"].shape == (n, ns, ns) and j["du"].shape == (n, ns, ni)
    assert set(j["dparams"]) == set(dynamics.JACOBIAN_PARAMS)
    np.testing.assert_array_equal(dynamics.step(model, vehicle, x, u, dt, friction=friction, **kw), j["x_next"])
    for i in range(n):
        veh = {**SEDAN, "mass_kg": float(mass[i])}
        f_i = float(friction[i])
        base = _sim1(model, veh, x[i], u[i], dt, f_i, **kw)
        np.testing.assert_array_equal(j["x_next"][i], base)  # bit for bit
        for c in range(ns):

            def fx(v, c=c):
                xs = x[i].copy()
                xs[c] = v
                return _sim1(model, veh, xs, u[i], dt, f_i, **kw)

            _fd_close(j["dx"][i, :, c], fx, x[i, c], base)
        for c in range(ni):

            def fu(v, c=c):
                us = u[i].copy()
                us[c] = v
                return _sim1(model, veh, x[i], us, dt, f_i, **kw)

            _fd_close(j["du"][i, :, c], fu, u[i, c], base)
        for name in dynamics.JACOBIAN_PARAMS:
            if name == "friction":
                _fd_close(j["dparams"][name][i], lambda f: _sim1(model, veh, x[i], u[i], dt, f, **kw), f_i, base)
            else:

                def fp(v, name=name):
                    return _sim1(model, {**veh, name: v}, x[i], u[i], dt, f_i, **kw)

                _fd_close(j["dparams"][name][i], fp, veh[name], base)


def test_preset_name_and_shared_friction():
    x, u = _batch("dynamic")
    a = dynamics.step_jacobians("dynamic", "sedan", x, u, 0.02)
    b = dynamics.step_jacobians("dynamic", SEDAN, x, u, 0.02, friction=np.ones(len(x)))
    for k in ("x_next", "dx", "du"):
        np.testing.assert_array_equal(a[k], b[k])


@pytest.mark.parametrize(
    ("kwargs", "exc", "words"),
    [
        ({"x": np.zeros((3, 4))}, carpool.InputError, ["x", "(N, 5)"]),
        ({"u": np.zeros((2, 2))}, carpool.InputError, ["u", "rows"]),
        ({"x": np.array([["a"] * 5] * 3)}, carpool.InputTypeError, ["x", "dtype"]),
        ({"x": np.full((3, 5), np.nan)}, carpool.InputError, ["x", "nan"]),
        ({"model": "bicycle"}, carpool.ConfigError, ["bicycle"]),
        ({"tire": "pacejka"}, carpool.ConfigError, ["pacejka"]),
        ({"vehicle": {**SEDAN, "mass_kg": np.array([1500.0, -1.0, 1500.0])}}, carpool.ConfigError, ["mass_kg", "[1]"]),
        ({"vehicle": {**SEDAN, "mass_kg": np.ones(4)}}, carpool.InputError, ["mass_kg", "(3,)"]),
        ({"friction": np.array([1.0, 0.0, 1.0])}, carpool.ConfigError, ["friction", "[1]"]),
    ],
)
def test_bad_input_names_the_value(kwargs, exc, words):
    args = {"model": "dynamic", "vehicle": SEDAN, "x": np.zeros((3, 5)), "u": np.full((3, 2), 10.0)}
    args.update(kwargs)
    with pytest.raises(exc) as e:
        dynamics.step_jacobians(args.pop("model"), args.pop("vehicle"), args.pop("x"), args.pop("u"), 0.05, **args)
    assert isinstance(e.value, carpool.CarpoolError)
    for w in words:
        assert w.lower() in str(e.value).lower(), str(e.value)


def _states(env):
    buf = np.empty((env.num_envs, len(env.core.model_state_names)))
    env.core.model_states(buf)
    return buf


@pytest.mark.parametrize("task", ["carpool/LaneKeeping-v0", "carpool/LaneKeepingHard-v0"])
def test_env_jacobians_predict_the_engine_step_and_its_action_derivative(task):
    env = carpool.VectorEnv(6, task, num_threads=1)
    env.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(3):
        env.step(rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32))
    a = rng.uniform(-0.3, 0.3, env.action_space.shape).astype(np.float32)
    j = env.jacobians(a)
    assert not j["will_reset"].any()
    env.step(a)
    after = _states(env)[:, :5]
    np.testing.assert_allclose(j["x_next"], after, rtol=1e-14, atol=1e-14)

    # ∂x_next/∂action[0] against central differences of the real env (same seed twice).
    h = 1e-3
    outs = []
    for sign in (1, -1):
        e2 = carpool.VectorEnv(6, task, num_threads=1)
        e2.reset(seed=11)
        rng2 = np.random.default_rng(0)
        for _ in range(3):
            e2.step(rng2.uniform(-0.3, 0.3, e2.action_space.shape).astype(np.float32))
        a2 = a.copy()
        a2[:, 0] = (a[:, 0].astype(np.float64) + sign * h).astype(np.float32)
        e2.step(a2)
        outs.append((_states(e2)[:, :5], a2[:, 0].astype(np.float64)))
        e2.close()
    (xp, ap), (xm, am) = outs
    fd = (xp - xm) / (ap - am)[:, None]
    exact = j["du"][:, :, 1] * j["dsteer_daction"][:, None]
    scale = np.maximum(np.abs(fd).max(axis=1, keepdims=True), 1e-3)
    assert np.all(np.abs(exact - fd) / scale < 1e-4), (exact, fd)
    env.close()


def test_env_jacobians_reject_non_finite_actions():
    env = carpool.VectorEnv(2, num_threads=1)
    env.reset(seed=0)
    with pytest.raises(carpool.InputError, match="not finite"):
        env.jacobians(np.array([[np.nan], [0.0]], np.float32))
    env.close()
