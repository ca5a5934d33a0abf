"""The learned-agent recipes of python/examples (train_robust.py, distill_mpc.py), on tiny
budgets: what they save is a plain model file the benchmark scores on the training
observation, and the privileged critic's export keeps the policy it trained."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

import carpool  # noqa: E402
from carpool.evaluation.benchmark import load_sb3_policy, load_task_overrides, run_benchmark  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "python" / "examples"))
import distill_mpc  # noqa: E402
import train_robust  # noqa: E402

HARD = "carpool/LaneKeepingHard-v0"


@pytest.mark.timeout(120)
def test_privileged_critic_export_acts_as_the_trained_policy(tmp_path):
    args = train_robust.parse_args(["--seeds", "0", "--timesteps", "256", "--num-envs", "4", "--n-steps", "64",
                                    "--batch-size", "64", "--epochs", "1", "--eval-every", "128",
                                    "--eval-episodes", "4", "--history", "2", "--out", str(tmp_path)])
    run = train_robust.train_seed(args, 0, log=lambda *_: None)
    path = train_robust.export(run, tmp_path / "seed0")
    model, norm = load_sb3_policy(path)
    assert load_task_overrides(path) == {"observation.history_steps": 2}
    env = carpool.VectorEnv(8, config=HARD, split="extreme", num_threads=1, **load_task_overrides(path))
    obs, _ = env.reset(seed=1)
    env.close()
    assert model.observation_space.shape == obs.shape[1:]
    # The trained policy (fed the observation and zeros where the critic's parameters go)
    # and the exported one (the observation alone) give the same actions.
    run["model"].policy.load_state_dict(run["best"]["policy"])
    venv = run["venv"]
    venv.obs_rms = run["best"]["obs_rms"]
    k = len(train_robust.PRIVILEGED)
    trained = run["model"].predict(venv.normalize_obs(np.concatenate([obs, np.zeros((8, k), np.float32)], 1)),
                                   deterministic=True)[0]
    exported = model.predict(norm.normalize_obs(obs), deterministic=True)[0]
    np.testing.assert_allclose(exported, trained, atol=1e-6)
    venv.close()
    assert set(run["record"]["kept"]) >= {"validation_departures", "train_departures"}


@pytest.mark.timeout(120)
def test_mpc_student_is_a_model_the_benchmark_scores(tmp_path):
    args = distill_mpc.parse_args(["--num-envs", "4", "--rollout-steps", "10", "--iterations", "2", "--epochs", "1",
                                   "--eval-episodes", "2", "--history", "2", "--out", str(tmp_path)])
    record = distill_mpc.distill_seed(args, 0, tmp_path / "seed0", log=lambda *_: None)
    # Every state the rollouts visited was labelled, and the last fit used them all.
    assert [row["labels"] for row in record["history"]] == [10 * 4, 2 * 10 * 4]
    doc = run_benchmark(policies=[], models=[("student", str(tmp_path / "seed0" / "model.zip"))],
                        splits=["nominal"], episodes=2, progress=False)
    assert doc["results"][HARD]["nominal"]["student"]["episodes"] == 2
