"""carpool.evaluation.intervals and the benchmark's pooling of a learned agent's seeds:
the crossed seed × episode bootstrap, several model files per name, and the training
observation (task_overrides.json) applied on top of each split."""

from __future__ import annotations

import json

import numpy as np
import pytest

import carpool
from carpool.evaluation import EvalResult
from carpool.evaluation.benchmark import (
    OVERRIDES_FILE,
    load_task_overrides,
    markdown_table,
    pooled_row,
    run_benchmark,
    save_task_overrides,
)
from carpool.evaluation.intervals import mean_interval

HARD = "carpool/LaneKeepingHard-v0"


def test_interval_of_a_single_seed_is_over_episodes_and_reproducible():
    rng = np.random.default_rng(1)
    x = (rng.random(256) < 0.3).astype(float)
    a = mean_interval(x)
    assert a == mean_interval(x[None, :])  # (E,) is one seed
    assert a == mean_interval(x)  # fixed RNG seed: the same bounds
    assert a.mean == pytest.approx(x.mean()) and a.seeds == 1 and a.episodes == 256
    assert a.low < a.mean < a.high
    # The binomial standard error: the 95 % interval is about ±1.96·sqrt(p(1-p)/E).
    half = 1.96 * np.sqrt(x.mean() * (1 - x.mean()) / 256)
    assert (a.high - a.low) / 2 == pytest.approx(half, rel=0.15)
    c = mean_interval(np.full((3, 10), 0.25))
    assert (c.mean, c.low, c.high) == (0.25, 0.25, 0.25)
    assert a.to_dict()["confidence"] == 0.95


def test_interval_covers_the_truth_at_about_its_level():
    rng = np.random.default_rng(2)
    p, hits, trials = 0.2, 0, 200
    for t in range(trials):
        x = (rng.random(128) < p).astype(float)
        ci = mean_interval(x, replicates=400, seed=t)
        hits += ci.low <= p <= ci.high
    assert 0.88 <= hits / trials <= 0.99


def test_seed_spread_widens_the_interval_and_episodes_are_shared_across_seeds():
    rng = np.random.default_rng(3)
    episodes = (rng.random(256) < 0.3).astype(float)
    same = np.stack([episodes] * 3)  # three seeds that agree on every episode
    assert mean_interval(same).high - mean_interval(same).low == pytest.approx(
        mean_interval(episodes).high - mean_interval(episodes).low, rel=0.1)
    # Seeds that differ (0 %, 30 %, 60 % departures) add their spread to the episodes'.
    spread = np.stack([np.zeros(256), episodes, np.maximum(episodes, rng.random(256) < 0.45)])
    wide = mean_interval(spread)
    assert wide.high - wide.low > 2 * (mean_interval(episodes).high - mean_interval(episodes).low)
    assert wide.seeds == 3


def test_interval_rejects_bad_input():
    for bad in ([], [[np.nan, 1.0]], np.zeros((2, 2, 2))):
        with pytest.raises(carpool.InputError):
            mean_interval(bad)
    with pytest.raises(carpool.InputError, match="confidence"):
        mean_interval([1.0, 0.0], confidence=1.5)
    with pytest.raises(carpool.InputError, match="replicates"):
        mean_interval([1.0, 0.0], replicates=10)


def _result(departed: list[bool], returns: list[float]) -> EvalResult:
    r = EvalResult(len(departed), float(np.mean(returns)), 0.0, 0.1, 0.01, float(np.mean(departed)), 0.0, 100.0)
    r.departed, r.returns = departed, returns
    return r


def test_pooled_row_averages_seeds_and_reports_intervals():
    a = _result([True, False, False, False], [1.0, 2.0, 3.0, 4.0])
    b = _result([True, True, False, False], [3.0, 4.0, 5.0, 6.0])
    row = pooled_row([a, b], ["a.zip", "b.zip"])
    assert row["seeds"] == 2 and row["episodes"] == 4
    assert row["lane_departure_fraction"] == pytest.approx(0.375)
    assert row["mean_return"] == pytest.approx(3.5)
    ci = row["intervals"]["lane_departure_fraction"]
    assert ci["low"] <= 0.375 <= ci["high"] and ci["seeds"] == 2
    assert [s["model"] for s in row["per_seed"]] == ["a.zip", "b.zip"]
    assert row["per_episode"]["departed"] == [[1, 0, 0, 0], [1, 1, 0, 0]]
    with pytest.raises(carpool.InputError, match="episode counts"):
        pooled_row([a, _result([True], [1.0])])
    # evaluate lists episodes as they end; the row puts them in env order.
    b.env_index = [3, 2, 1, 0]
    assert pooled_row([b])["per_episode"]["departed"] == [[0, 0, 1, 1]]


def test_per_episode_entries_are_the_episodes_of_their_envs():
    """Entry e of a row's per-episode lists is env e's episode (the stream (eval_seed, e)),
    whatever order the episodes ended in: what a single env with env_index_offset=e runs."""
    from carpool.evaluation import evaluate
    from carpool.evaluation.benchmark import evaluate_split

    lqr = lambda env: carpool.controllers.make("lqr", env)  # noqa: E731
    r = evaluate_split(None, HARD, "extreme", 12, num_threads=1, make_policy=lqr)
    assert sorted(r.env_index) == list(range(12)) and r.env_index != list(range(12))  # they end out of order
    row = pooled_row([r])
    for e in (0, 7):
        env = carpool.VectorEnv(1, config=HARD, split="extreme", num_threads=1, env_index_offset=e,
                                info_keys=("status",))
        one = evaluate(carpool.controllers.make("lqr", env), env, 1, seed=env.splits["extreme"]["eval_seed"])
        env.close()
        assert row["per_episode"]["returns"][0][e] == pytest.approx(one.mean_return, abs=1e-3)
        assert row["per_episode"]["departed"][0][e] == int(one.departed[0])


def test_overrides_file_round_trip_and_errors(tmp_path):
    model = tmp_path / "m" / "model.zip"
    model.parent.mkdir()
    assert load_task_overrides(model) == {}
    written = save_task_overrides(model, {"observation.history_steps": 4})
    assert written.name == OVERRIDES_FILE
    assert json.loads(written.read_text()) == {"overrides": {"observation.history_steps": 4}}
    assert load_task_overrides(model) == {"observation.history_steps": 4}
    written.write_text("[1, 2]")
    with pytest.raises(carpool.ConfigError, match="overrides"):
        load_task_overrides(model)


@pytest.mark.timeout(120)
def test_benchmark_pools_seeds_and_scores_each_on_its_training_observation(tmp_path):
    pytest.importorskip("stable_baselines3")
    import torch
    from stable_baselines3 import PPO

    from carpool.sb3 import CarpoolVecEnv

    torch.set_num_threads(1)
    hist = {"observation.history_steps": 3}
    venv = CarpoolVecEnv(2, config=HARD, num_threads=1, **hist)
    paths = []
    for seed in range(3):
        path = tmp_path / f"seed{seed}" / "model.zip"
        path.parent.mkdir()
        PPO("MlpPolicy", venv, n_steps=8, batch_size=8, seed=seed, device="cpu").save(path)
        save_task_overrides(path, hist)
        paths.append(str(path))
    venv.close()
    # Two of the seeds named one by one, the third by a glob: one agent of three files.
    models = [("ppo", paths[0]), ("ppo", paths[1]), ("ppo", str(tmp_path / "seed2" / "*.zip"))]
    doc = run_benchmark(policies=["zero", "lqr"], models=models, splits=["nominal"], episodes=4, progress=False)
    rows = doc["results"][HARD]["nominal"]
    assert rows["ppo"]["seeds"] == 3 and len(rows["ppo"]["per_seed"]) == 3
    assert doc["models"]["ppo"] == paths and doc["overrides"]["ppo"] == [hist] * 3
    assert rows["lqr"]["seeds"] == 1 and rows["lqr"]["intervals"]["mean_return"]["episodes"] == 4
    table = markdown_table(doc)
    assert "| nominal | ppo | 3 |" in table and "[" in table
    # A history model without its overrides file cannot be scored on the plain observation.
    (tmp_path / "seed0" / OVERRIDES_FILE).unlink()
    with pytest.raises(carpool.ConfigError, match="shape"):
        run_benchmark(policies=[], models=[("ppo", paths[0])], splits=["nominal"], episodes=2, progress=False)
    # Only observation keys may be set on top of a split (the episodes must stay the same).
    save_task_overrides(paths[0], {"randomization.enabled": False})
    with pytest.raises(carpool.ConfigError, match="observation keys"):
        run_benchmark(policies=[], models=[("ppo", paths[0])], splits=["nominal"], episodes=2, progress=False)
    with pytest.raises(carpool.ConfigError, match="matches no file"):
        run_benchmark(policies=[], models=[("ppo", str(tmp_path / "none*" / "model.zip"))], episodes=2,
                      progress=False)


def test_history_overrides_leave_the_episodes_unchanged():
    """The benchmark sets a model's observation keys on top of a split: the same episodes
    (a controller, which reads the observation proper, scores the same bits)."""
    from carpool.evaluation.benchmark import evaluate_split

    lqr = lambda env: carpool.controllers.make("lqr", env)  # noqa: E731
    a = evaluate_split(None, HARD, "extreme", 8, num_threads=1, make_policy=lqr)
    b = evaluate_split(None, HARD, "extreme", 8, num_threads=1, make_policy=lqr,
                       overrides={"observation.history_steps": 4})
    assert a.to_dict(per_episode=True) == b.to_dict(per_episode=True)
