"""The MPC baseline (carpool.mpc, carpool.controllers.make("mpc", ...)): the model's
derivatives, the solver's descent, lane keeping against LQR, determinism, batch sizes,
errors."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import carpool
from carpool.evaluation.benchmark import evaluate_split
from carpool.controllers import BaselineController
from carpool.mpc import MpcController, _Preview

HARD = "carpool/LaneKeepingHard-v0"


def _env(n: int, split: str = "nominal", **kw: object) -> carpool.VectorEnv:
    return carpool.VectorEnv(n, config=HARD, split=split, num_threads=1, **kw)


def test_make_returns_the_mpc_with_the_common_interface() -> None:
    env = _env(4)
    pol = carpool.controllers.make("mpc", env, horizon=12, iterations=3, q_e_y=8.0)
    assert isinstance(pol, MpcController) and isinstance(pol, BaselineController)
    assert isinstance(carpool.controllers.make("lqr", env), BaselineController)
    assert pol.name == "mpc" and pol.vehicle == "sedan" and pol.horizon == 12 and pol.iterations == 3
    assert pol.gains["q_e_y"] == 8.0 and set(pol.gains) == set(carpool.mpc.DEFAULT_GAINS)
    assert carpool.controllers.make("mpc", env, vehicle="suv").vehicle == "suv"
    assert "mpc" in carpool.controllers.BASELINE_NAMES
    env.close()


def test_step_derivatives_match_finite_differences() -> None:
    """A, B of the composed step (actuator, vehicle, projection onto the arc) against
    central differences of the same step, away from the clip and at a curve (with the
    derivatives taken at the rollouts' own 5 sub-steps; the default 1 sub-step gives them
    to about 1 %)."""
    env = _env(1)
    pol = carpool.controllers.make("mpc", env, jacobian_substeps=5)
    coarse = carpool.controllers.make("mpc", env)
    rng = np.random.default_rng(3)
    m = 6
    x = np.column_stack(
        [
            rng.uniform(-0.8, 0.8, m),
            rng.uniform(-0.1, 0.1, m),
            rng.uniform(-0.5, 0.5, m),
            rng.uniform(-0.3, 0.3, m),
            rng.uniform(-0.2, 0.2, m),
        ]
    )
    u = rng.uniform(-0.8, 0.8, m)
    vx = rng.uniform(10.0, 30.0, m)
    kap = np.array([0.0, 0.01, -0.02, 0.03, -0.005, 1e-14])
    r = pol._step(x, u, vx, kap, jac=True)
    h = 1e-6
    for j in range(5):
        e = np.zeros(5)
        e[j] = h
        fd = (pol._step(x + e, u, vx, kap, False)["x_next"] - pol._step(x - e, u, vx, kap, False)["x_next"]) / (2 * h)
        np.testing.assert_allclose(r["A"][:, :, j], fd, rtol=1e-5, atol=1e-7, err_msg=f"column {j}")
    fd_u = (pol._step(x, u + h, vx, kap, False)["x_next"] - pol._step(x, u - h, vx, kap, False)["x_next"]) / (2 * h)
    np.testing.assert_allclose(r["B"], fd_u, rtol=1e-5, atol=1e-7)
    rc = coarse._step(x, u, vx, kap, jac=True)
    # At the task's sub-steps the linearized step is the rollout's step, bit for bit.
    np.testing.assert_array_equal(r["x_next"], pol._step(x, u, vx, kap, jac=False)["x_next"])
    np.testing.assert_allclose(rc["A"], r["A"], rtol=0, atol=0.03 * np.abs(r["A"]).max())
    np.testing.assert_allclose(rc["B"], r["B"], rtol=0, atol=0.03 * np.abs(r["B"]).max())
    # The projection: on a straight road the step is the world step itself.
    straight = pol._step(x, u, vx, np.zeros(m), False)
    world = carpool.dynamics.step(
        "dynamic",
        "sedan",
        np.column_stack([np.zeros(m), x[:, 0:4]]),
        np.column_stack([vx, straight["x_next"][:, 4]]),
        0.05,
        substeps=5,
        tire="fiala",
        friction=0.75,
    )
    np.testing.assert_allclose(straight["x_next"][:, :4], world[:, 1:5], rtol=0, atol=1e-12)
    np.testing.assert_allclose(straight["ds"], world[:, 0], rtol=0, atol=1e-12)
    env.close()


def test_ilqr_lowers_the_cost_on_an_offset_start() -> None:
    """A known problem: 16 vehicles of the hard task started 0.6 m off the centreline
    (the rate limit binds: many controls sit on the box). Each iteration lowers every
    env's cost (never raises it), 1 iteration lowers it below the initial guess's, and 8
    converge below the cost of holding the steer."""
    env = _env(16)
    obs, _ = env.reset(seed=5)
    obs = obs.copy()
    obs[:, 0] = np.where(np.arange(16) % 2 == 0, 0.6, -0.6)
    costs = []
    for it in (1, 2, 4, 8):
        pol = carpool.controllers.make("mpc", env, horizon=25, iterations=it)
        pol(obs)
        costs.append(pol.plan["cost"])
        start = pol.plan["cost_start"]
    assert np.all(costs[0] < start)
    for a, b in itertools.pairwise(costs):
        assert np.all(b <= a)
    assert float(np.sum(costs[-1])) < 0.5 * float(np.sum(start))
    # The cost of holding the current steer (u = 0) over the horizon.
    si = obs.astype(np.float64) * pol._inv_gain
    vx = si[:, pol._cols[5]]
    dss, hss = pol._refs(vx)
    road = _Preview(si[:, pol._preview_cols], pol._preview_m, 16)
    hold = pol._rollout(si[:, pol._cols[:5]], vx, road, dss, hss, u_open=np.zeros((25, 16))).cost
    assert np.all(np.isfinite(hold)) and np.all(costs[-1] < hold)
    env.close()


def test_one_iteration_solves_a_nearly_linear_quadratic_problem() -> None:
    """LaneKeeping-v0: linear tire, no rate limit, no lag, small errors on a straight: the
    problem is LQ but for the trigonometry, and Gauss-Newton iLQR solves it in one
    iteration: a second gains less than 1e-4 of the first's improvement."""
    env = carpool.VectorEnv(8, seed=0, num_threads=1, randomization={"enabled": False})
    obs, _ = env.reset(seed=3)
    obs = obs.copy()
    obs[:, 6:] = 0.0  # a straight road ahead
    one = carpool.controllers.make("mpc", env, iterations=1)
    two = carpool.controllers.make("mpc", env, iterations=2)
    one(obs)
    two(obs)
    start, c1, c2 = one.plan["cost_start"], one.plan["cost"], two.plan["cost"]
    assert np.all(c1 < start)
    assert np.all(c1 - c2 <= 1e-4 * (start - c1) + 1e-12)
    env.close()


def _split(policy: str, split: str, episodes: int = 32) -> carpool.EvalResult:
    return evaluate_split(
        None, HARD, split, episodes, num_threads=1, make_policy=lambda e: carpool.controllers.make(policy, e)
    )


def test_nominal_split_against_lqr() -> None:
    """The hard task's nominal split (32 episodes, the benchmark's protocol): the MPC
    keeps every episode in the lane, with a lateral RMS within 10 % of LQR's (measured:
    0.048 m against 0.046 m; its defaults trade nominal tracking for robustness, see the
    extreme split)."""
    mpc, lqr = _split("mpc", "nominal"), _split("lqr", "nominal")
    assert mpc.lane_departure_fraction == 0.0 and mpc.failure_fraction == 0.0
    assert np.isfinite(mpc.lateral_rms_m) and np.isfinite(mpc.mean_return)
    assert mpc.lateral_rms_m <= 1.1 * lqr.lateral_rms_m, (mpc.lateral_rms_m, lqr.lateral_rms_m)


def test_extreme_split_against_lqr() -> None:
    """The extreme split (32 episodes: μ 0.25-0.45, the held-out light truck, slow
    actuator, noisy sensors) with the nominal model: fewer departures and a higher
    return than LQR (measured: 37.5 % against 56 %, 516 against 328)."""
    mpc, lqr = _split("mpc", "extreme"), _split("lqr", "extreme")
    assert mpc.failure_fraction == 0.0 and np.isfinite(mpc.lateral_rms_m)
    assert mpc.lane_departure_fraction < lqr.lane_departure_fraction
    assert mpc.mean_return > lqr.mean_return


def test_deterministic_and_finite_over_an_episode_with_noise() -> None:
    """Train split (observation noise, randomized vehicles): two controllers fed the same
    observations give the same actions, bit for bit; all finite and in [-1, 1]."""
    env = _env(24, split="train")
    a_pol = carpool.controllers.make("mpc", env, horizon=10)
    b_pol = carpool.controllers.make("mpc", env, horizon=10)
    obs, _ = env.reset(seed=11)
    for _ in range(60):
        a = a_pol(obs)
        b = b_pol(obs.copy())
        assert a.dtype == np.float32 and a.shape == (24, 1)
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0)
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)
    assert np.all(np.isfinite(a_pol.plan["x"]))
    # A fresh controller on the same observation gives the same action twice.
    c1 = carpool.controllers.make("mpc", env)(obs)
    c2 = carpool.controllers.make("mpc", env)(obs)
    np.testing.assert_array_equal(c1, c2)
    env.close()


@pytest.mark.parametrize("n", [1, 256])
def test_batch_sizes(n: int) -> None:
    env = _env(n, split="train")
    pol = carpool.controllers.make("mpc", env, horizon=8, iterations=1)
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        a = pol(obs)
        assert a.shape == (n, 1) and np.all(np.isfinite(a))
        obs, *_ = env.step(a)
    single = pol(obs[0])
    assert single.shape == (1,)
    act, state = pol.predict(obs, episode_start=np.zeros(n, bool))
    assert act.shape == (n, 1) and state is None
    pol.reset(np.ones(n, bool))
    pol.reset()
    assert pol(obs).shape == (n, 1)
    env.close()


def test_episode_restart_starts_cold() -> None:
    """The warm start follows each env: after an explicit reset (or an observation the
    plan cannot explain) the env's plan equals a fresh controller's."""
    env = _env(4)
    obs, _ = env.reset(seed=1)
    pol = carpool.controllers.make("mpc", env)
    for _ in range(10):
        obs, *_ = env.step(pol(obs))
    fresh = carpool.controllers.make("mpc", env)
    jumped = obs.copy()
    jumped[:, 0] += 1.0  # 1 m of lateral error from one step to the next: a new episode
    np.testing.assert_array_equal(pol(jumped), fresh(jumped))
    env.close()


def test_engine_episode_counter_restarts_the_env_it_resets(monkeypatch: pytest.MonkeyPatch) -> None:
    """An env reset by the engine (its episode step count goes back) starts cold, with
    the observation-jump detection off: its action equals a fresh controller's; the
    others keep their warm start."""
    for name in ("_RESET_SPEED_MPS", "_RESET_E_Y_M", "_RESET_E_PSI_RAD"):
        monkeypatch.setattr(carpool.mpc, name, 1e9)
    env = _env(4, split="train")
    obs, _ = env.reset(seed=1)
    pol = carpool.controllers.make("mpc", env)
    for _ in range(10):
        obs, *_ = env.step(pol(obs))
    obs, _ = env.reset(options={"reset_mask": np.array([True, False, False, False])})
    fresh = carpool.controllers.make("mpc", env)
    a, f = pol(obs), fresh(obs)
    assert a[0, 0] == f[0, 0]
    assert np.all(a[1:, 0] != f[1:, 0])
    env.close()


def test_threads_give_the_same_actions() -> None:
    env = _env(600, split="train")
    one = carpool.controllers.make("mpc", env, horizon=6)
    two = carpool.controllers.make("mpc", env, horizon=6, threads=2)
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        a = one(obs)
        np.testing.assert_array_equal(a, two(obs))
        obs, *_ = env.step(a)
    two.close()
    np.testing.assert_array_equal(one(obs), two(obs))  # the pool restarts on demand
    two.close()
    env.close()


def test_benchmark_runs_the_mpc_with_gains() -> None:
    from carpool.evaluation.benchmark import _gain_table, _parse_gain, run_benchmark

    assert _gain_table([_parse_gain("mpc:horizon=3"), _parse_gain("mpc:q_e_y=2")]) == {
        "mpc": {"horizon": 3, "q_e_y": 2.0}
    }
    with pytest.raises(carpool.InputError, match="horizon3"):
        _parse_gain("mpc:horizon3")
    doc = run_benchmark(
        [HARD], ["extreme"], ["mpc"], episodes=2, num_threads=1, progress=False, gains={"mpc": {"horizon": 3}}
    )
    row = doc["results"][HARD]["extreme"]["mpc"]
    assert row["episodes"] == 2 and np.isfinite(row["lateral_rms_m"])
    assert doc["gains"] == {"mpc": {"horizon": 3}}
    with pytest.raises(carpool.ConfigError, match="stanley"):
        run_benchmark([HARD], ["extreme"], ["mpc"], episodes=1, progress=False, gains={"stanley": {"k": 1.0}})


def test_other_tasks_linear_tire_no_rate_limit_and_two_actions() -> None:
    """LaneKeeping-v0 (linear tire, no rate limit or lag: the control is the action
    itself) keeps the lane; a longitudinal task gets 0 acceleration."""
    env = carpool.VectorEnv(8, seed=0, num_threads=1, randomization={"enabled": False}, max_episode_steps=200)
    pol = carpool.controllers.make("mpc", env, horizon=10)
    obs, _ = env.reset(seed=2)
    for _ in range(200):
        obs, _, term, _, _ = env.step(pol(obs))
        assert not term.any()
    env.close()
    two = carpool.VectorEnv(3, seed=0, num_threads=1, action={"longitudinal": True})
    obs, _ = two.reset(seed=0)
    a = carpool.controllers.make("mpc", two, horizon=5)(obs)
    assert a.shape == (3, 2) and np.all(a[:, 1] == 0)
    two.close()


def test_normalized_observations_give_the_same_actions() -> None:
    raw = _env(8)
    norm = _env(8, observation={"normalize": True})
    o1, _ = raw.reset(seed=4)
    o2, _ = norm.reset(seed=4)
    a1 = carpool.controllers.make("mpc", raw)(o1)
    a2 = carpool.controllers.make("mpc", norm)(o2)
    np.testing.assert_allclose(a1, a2, atol=1e-4)
    raw.close()
    norm.close()


@pytest.mark.parametrize(
    ("kwargs", "cls", "named"),
    [
        ({"horizon": 0}, carpool.ConfigError, "0"),
        ({"horizon": -3}, carpool.ConfigError, "-3"),
        ({"horizon": 2.5}, carpool.InputTypeError, "2.5"),
        ({"horizon": "10"}, carpool.InputTypeError, "'10'"),
        ({"horizon": True}, carpool.InputTypeError, "True"),
        ({"iterations": 0}, carpool.ConfigError, "0"),
        ({"q_lateral": 1.0}, carpool.ConfigError, "q_lateral"),
        ({"q_e_y": -1.0}, carpool.ConfigError, "-1.0"),
        ({"q_e_y": 0.0}, carpool.ConfigError, "q_e_y"),
        ({"q_steer": float("nan")}, carpool.ConfigError, "nan"),
        ({"terminal": "big"}, carpool.InputTypeError, "big"),
    ],
)
def test_bad_options_raise_naming_the_value(kwargs: dict[str, object], cls: type, named: str) -> None:
    env = _env(1)
    with pytest.raises(cls, match=None) as info:
        carpool.controllers.make("mpc", env, **kwargs)  # type: ignore[arg-type]
    assert isinstance(info.value, carpool.CarpoolError)
    assert named in str(info.value)
    env.close()


def test_bad_observations_raise() -> None:
    env = _env(2)
    pol = carpool.controllers.make("mpc", env)
    with pytest.raises(carpool.InputError, match="shape"):
        pol(np.zeros((2, 3), np.float32))
    with pytest.raises(carpool.InputTypeError, match="dtype"):
        pol(np.zeros((2, len(env.obs_names)), np.bool_))
    obs, _ = env.reset(seed=0)
    pol(obs)
    with pytest.raises(carpool.InputError, match="mask"):
        pol.reset(np.ones(5, bool))
    bad = obs.copy()
    bad[0, 0] = np.nan  # non-finite components read as 0, as the Rust controllers do
    assert np.all(np.isfinite(pol(bad)))
    env.close()
