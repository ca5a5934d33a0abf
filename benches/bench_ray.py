"""carpool on Ray: fleet throughput and RLlib sampling throughput, in one run.

    .venv/bin/python benches/bench_ray.py [--quick] [--json out.json]

Reports env-steps/s of:

1. one ``carpool.VectorEnv`` of 4096 envs in this process (default threads: one
   per core), stepped with a linear policy computed in the loop (the baseline);
2. ``RolloutFleet(2 actors x 2048 envs)`` on one local Ray node (one CPU and one
   engine thread per actor): pipelined ``iter_samples`` (the policy runs in the
   actors, the next batch is in flight while the driver takes the current one),
   and driver-side stepping (``step`` with the driver computing the actions from
   the last observations, one round trip per step);
3. the same fleet across a local three-node cluster (a head with no CPUs and two
   one-CPU worker nodes, all on 127.0.0.1): one actor per worker node;
4. RLlib's sampling (``SingleAgentEnvRunner.sample`` of the local env runner, PPO's
   default RLModule, exploration on, torch on one thread) with ``carpool/LaneKeeping-v0`` next to
   Gymnasium's native vector ``CartPole-v1``, both with
   ``gym_env_vectorize_mode="vector_entry_point"`` and the same runner settings.

Speed is measured here, never asserted in tests. Ray's start-up is not timed.
"""

from __future__ import annotations

import os

os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"  # before Ray is imported

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "python"))

import carpool  # noqa: E402
from carpool.ray import LinearPolicy, RolloutFleet  # noqa: E402
from carpool.ray.local import local_cluster, local_ray  # noqa: E402


def make_policy(obs_names) -> LinearPolicy:
    w = np.zeros((len(obs_names), 1), np.float32)
    w[list(obs_names).index("e_y_m"), 0] = -0.3
    w[list(obs_names).index("e_psi_rad"), 0] = -1.0
    return LinearPolicy(w)


def bench_single(n: int, seconds: float) -> dict:
    env = carpool.VectorEnv(n, seed=0, copy=False)
    pol = make_policy(env.obs_names)
    obs, _ = env.reset()
    for _ in range(5):
        obs = env.step(pol(obs))[0]
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(20):
            obs = env.step(pol(obs))[0]
        steps += 20
    dt = time.perf_counter() - t0
    out = {"num_envs": n, "num_threads": env.num_threads, "env_steps_per_s": steps * n / dt}
    env.close()
    return out


def bench_fleet(num_actors: int, envs_per_actor: int, k: int, seconds: float) -> dict:
    fleet = RolloutFleet(num_actors, envs_per_actor, seed=0)
    try:
        desc = fleet.describe()
        pol = make_policy(fleet.obs_names)
        fleet.reset()
        fleet.sample(pol, k)  # warm-up
        n = fleet.num_envs
        # Pipelined: batches of k steps, the next one in flight while one is taken.
        batches, t0 = 0, time.perf_counter()
        for ro in fleet.iter_samples(pol, num_steps=k):
            batches += 1
            _ = float(ro.rewards.mean())  # the driver consumes the batch
            if time.perf_counter() - t0 >= seconds:
                break
        dt = time.perf_counter() - t0
        pipelined = batches * k * n / dt
        # Not pipelined: one sample() at a time.
        batches, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            ro = fleet.sample(pol, k)
            _ = float(ro.rewards.mean())
            batches += 1
        sequential = batches * k * n / (time.perf_counter() - t0)
        # Driver-side stepping: the driver computes every action batch.
        obs = fleet.step(pol(fleet._last_obs))[0]
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            obs = fleet.step(pol(obs))[0]
            steps += 1
        stepping = steps * n / (time.perf_counter() - t0)
    finally:
        fleet.close()
    return {
        "num_actors": num_actors,
        "envs_per_actor": envs_per_actor,
        "steps_per_batch": k,
        "nodes": len({d["node_id"] for d in desc}),
        "threads_per_actor": [d["num_threads"] for d in desc],
        "sample_pipelined_env_steps_per_s": pipelined,
        "sample_sequential_env_steps_per_s": sequential,
        "step_driver_actions_env_steps_per_s": stepping,
    }


def bench_rllib(env_id: str, n: int, timesteps: int, repeats: int) -> dict:
    import torch
    from ray.rllib.algorithms.ppo import PPOConfig

    from carpool.ray import rllib as carpool_rllib

    # Two torch threads on a 2-core box fight the env (and Ray) for the cores.
    torch.set_num_threads(1)

    config = (
        PPOConfig()
        .environment(env_id, env_config={"num_threads": 1} if env_id.startswith("carpool") else {})
        .env_runners(
            num_env_runners=0,
            num_envs_per_env_runner=n,
            gym_env_vectorize_mode="vector_entry_point",
            rollout_fragment_length=max(1, timesteps // n),
        )
        .training(train_batch_size_per_learner=timesteps)
        .debugging(seed=0)
    )
    if env_id.startswith("carpool"):
        carpool_rllib.configure(config, n, env=env_id, num_threads_per_env_runner=1)
    algo = config.build_algo()
    try:
        runner = algo.env_runner
        runner.sample(num_timesteps=timesteps)  # warm-up (first reset)
        rates = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            eps = runner.sample(num_timesteps=timesteps)
            dt = time.perf_counter() - t0
            rates.append(sum(len(e) for e in eps) / dt)
        env_name = type(runner.env.unwrapped).__name__
    finally:
        algo.stop()
    return {"env": env_id, "vector_env": env_name, "num_envs": n, "env_steps_per_s": float(np.median(rates))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    ap.add_argument("--json", type=Path, help="write all figures to this file")
    ap.add_argument("--no-rllib", action="store_true")
    args = ap.parse_args()
    sec = 1.5 if args.quick else 4.0
    k = 32
    res: dict = {"cpus": os.cpu_count()}

    print("1. one carpool.VectorEnv in this process", flush=True)
    res["single_process"] = bench_single(4096, sec)
    print(f"   4096 envs, {res['single_process']['num_threads']} threads: "
          f"{res['single_process']['env_steps_per_s']:.3e} env-steps/s", flush=True)

    def show(tag: str, r: dict) -> None:
        print(
            f"   {tag}: {r['num_actors']}x{r['envs_per_actor']} on {r['nodes']} node(s), k={k}: "
            f"pipelined {r['sample_pipelined_env_steps_per_s']:.3e}, "
            f"sequential {r['sample_sequential_env_steps_per_s']:.3e}, "
            f"driver step() {r['step_driver_actions_env_steps_per_s']:.3e} env-steps/s",
            flush=True,
        )

    print("2. RolloutFleet on one local Ray node", flush=True)
    with local_ray(num_cpus=2, log_to_driver=False):
        res["fleet_local_node"] = bench_fleet(2, 2048, k, sec)
        show("local node", res["fleet_local_node"])
        if not args.no_rllib:
            print("4. RLlib sampling (local env runner)", flush=True)
            res["rllib"] = []
            for n in (8, 64):
                for env_id in ("carpool/LaneKeeping-v0", "CartPole-v1"):
                    r = bench_rllib(env_id, n, timesteps=2048 if args.quick else 8192, repeats=3)
                    res["rllib"].append(r)
                    print(f"   {env_id} ({r['vector_env']}) x {n}: {r['env_steps_per_s']:.3e} env-steps/s", flush=True)

    print("3. RolloutFleet across a local three-node cluster", flush=True)
    with local_cluster(num_workers=2, cpus_per_worker=1, log_to_driver=False):
        res["fleet_three_nodes"] = bench_fleet(2, 2048, k, sec)
        show("3 nodes", res["fleet_three_nodes"])

    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
