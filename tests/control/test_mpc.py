"""The MPC baseline (carpool.controllers.make("mpc", ...), the Rust
carpool_env::controllers::Mpc): the solver's descent, lane keeping against LQR,
determinism over threads, batch sizes, restarts, errors. The model's prediction against
the engine's step and its derivatives against finite differences are tested in Rust
(crates/carpool-env/tests/it/mpc.rs)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import carpool
from carpool.controllers import MPC_DEFAULT_GAINS, BaselineController, MpcController
from carpool.evaluation.benchmark import evaluate_split

HARD = "carpool/LaneKeepingHard-v0"


def _env(n: int, split: str = "nominal", **kw: object) -> carpool.VectorEnv:
    return carpool.VectorEnv(n, config=HARD, split=split, num_threads=1, **kw)


def test_make_returns_the_mpc_with_the_common_interface() -> None:
    env = _env(4)
    pol = carpool.controllers.make("mpc", env, horizon=12, iterations=3, q_e_y=8.0)
    assert isinstance(pol, MpcController) and isinstance(pol, BaselineController)
    assert isinstance(carpool.controllers.make("lqr", env), BaselineController)
    assert pol.name == "mpc" and pol.vehicle == "sedan" and pol.horizon == 12 and pol.iterations == 3
    assert pol.gains["q_e_y"] == 8.0 and pol.gains["horizon"] == 12 and set(pol.gains) == set(MPC_DEFAULT_GAINS)
    assert carpool.controllers.make("mpc", env, vehicle="suv").vehicle == "suv"
    assert "mpc" in carpool.controllers.BASELINE_NAMES
    assert "mpc" not in carpool.controllers.CONTROLLER_NAMES  # not a stateless Controller
    env.close()


def test_a_task_tunes_the_mpc() -> None:
    """A task's ``[controllers.mpc]`` table sets the MPC's options; gains given win."""
    env = carpool.VectorEnv(2, config=HARD, split="nominal", num_threads=1, controllers={"mpc": {"horizon": 9}})
    assert carpool.controllers.make("mpc", env).horizon == 9
    assert carpool.controllers.make("mpc", env, horizon=11).horizon == 11
    env.close()


def test_ilqr_lowers_the_cost_on_an_offset_start() -> None:
    """A known problem: 16 vehicles of the hard task started 0.6 m off the centreline
    (the rate limit binds: many controls sit on the box). Each iteration lowers every
    env's cost (never raises it), 1 iteration lowers it below the initial guess's, and 8
    converge below half of it."""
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
    assert np.all(np.isfinite(costs[-1]))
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
    return than LQR."""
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


def test_engine_episode_counter_restarts_the_env_it_resets() -> None:
    """An env reset by the engine (its episode step count goes back) starts cold: its
    action equals a fresh controller's; the others keep their warm start. The counter
    alone (the same observations, no jump) restarts the env whose count goes back."""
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
    # The counter alone, given to the Rust controller: env 1's count goes back.
    obs, *_ = env.step(a)
    steps = np.full(4, 20, np.uint32)
    pol.core.act(obs, episode_steps=steps)
    obs, *_ = env.step(a)
    steps[:] = 21
    steps[1] = 0
    twin = carpool.controllers.make("mpc", env)
    got = pol.core.act(obs, episode_steps=steps)
    ref = twin.core.act(obs)
    assert got[1, 0] == ref[1, 0]
    assert np.all(got[[0, 2, 3], 0] != ref[[0, 2, 3], 0])
    env.close()


def test_threads_give_the_same_actions() -> None:
    env = _env(600, split="train")
    one = carpool.controllers.make("mpc", env, horizon=6, threads=1)
    two = carpool.controllers.make("mpc", env, horizon=6, threads=2)
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        a = one(obs)
        np.testing.assert_array_equal(a, two(obs))
        obs, *_ = env.step(a)
    two.close()
    np.testing.assert_array_equal(one(obs), two(obs))  # close() changes nothing
    assert one.threads == 1 and two.threads == 2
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
        ({"q_e_y": -1.0}, carpool.ConfigError, "-1"),
        ({"q_e_y": 0.0}, carpool.ConfigError, "q_e_y"),
        ({"q_steer": float("nan")}, carpool.ConfigError, "NaN"),
        ({"terminal": "big"}, carpool.InputTypeError, "big"),
        ({"steer_filter": 1.5}, carpool.ConfigError, "1.5"),
        ({"substeps": 5}, carpool.ConfigError, "substeps"),
        ({"threads": 0}, carpool.ConfigError, "0"),
        ({"threads": 1.5}, carpool.InputTypeError, "1.5"),
    ],
)
def test_bad_options_raise_naming_the_value(kwargs: dict[str, object], cls: type, named: str) -> None:
    env = _env(1)
    with pytest.raises(cls, match=None) as info:
        carpool.controllers.make("mpc", env, **kwargs)  # type: ignore[arg-type]
    assert isinstance(info.value, carpool.CarpoolError)
    assert named in str(info.value)
    key = next(iter(kwargs))
    assert "mpc" in str(info.value) and key in str(info.value)  # names the controller and the option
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
