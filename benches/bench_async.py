"""A policy in the loop: synchronous ``step`` against asynchronous ``send``/``recv``.

    .venv/bin/python benches/bench_async.py [--num-envs 4096] [--threads 2] [--repeats 5]

The policy is a small torch MLP (obs -> 64 -> 64 -> action, tanh) evaluated on every
observation batch, as a learner's rollout would. Reported side by side in one run,
alternating the two loops ``--repeats`` times (this machine is shared and noisy):

* sync: ``obs = env.step(policy(obs))`` on all N envs;
* async: ``VectorEnv(N, batch_size=N/2)``, two halves in flight: ``recv`` one half,
  ``policy`` on it, ``send`` it; the engine steps that half (GIL released, on its
  threads) while the policy runs on the other.

Figures: env-steps/s (median and range of the repeats) and the ratio async / sync, for
torch on 1 thread and on ``--threads`` threads. Speed is measured here, never asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "python"))

import carpool  # noqa: E402


def make_policy(obs_dim: int, act_dim: int) -> Callable[[np.ndarray], np.ndarray]:
    import torch

    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(obs_dim, 64),
        torch.nn.Tanh(),
        torch.nn.Linear(64, 64),
        torch.nn.Tanh(),
        torch.nn.Linear(64, act_dim),
        torch.nn.Tanh(),
    )
    net.eval()

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return net(torch.from_numpy(obs)).numpy()

    return policy


def sync_loop(n: int, threads: int, steps: int, policy: Callable[[np.ndarray], np.ndarray]) -> float:
    env = carpool.VectorEnv(n, seed=0, num_threads=threads, copy=False)
    obs, _ = env.reset()
    for _ in range(5):
        obs = env.step(policy(obs))[0]
    t0 = time.perf_counter()
    for _ in range(steps):
        obs = env.step(policy(obs))[0]
    dt = time.perf_counter() - t0
    env.close()
    return steps * n / dt


def async_loop(n: int, threads: int, steps: int, policy: Callable[[np.ndarray], np.ndarray]) -> float:
    env = carpool.VectorEnv(n, seed=0, num_threads=threads, copy=False, batch_size=n // 2)
    env.async_reset()
    for _ in range(10):
        obs, *_, info = env.recv()
        env.send(policy(obs), info["env_id"])
    t0 = time.perf_counter()
    for _ in range(2 * steps):  # a half per recv: 2 recvs per step of every env
        obs, *_, info = env.recv()
        env.send(policy(obs), info["env_id"])
    dt = time.perf_counter() - t0
    env.close()
    return steps * n / dt


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    import torch

    probe = carpool.VectorEnv(8)
    od, ad = probe.single_observation_space.shape[0], probe.single_action_space.shape[0]
    probe.close()
    policy = make_policy(od, ad)
    results = {}
    for torch_threads in sorted({1, a.threads}):
        torch.set_num_threads(torch_threads)
        sync, asy = [], []
        for _ in range(a.repeats):
            sync.append(sync_loop(a.num_envs, a.threads, a.steps, policy))
            asy.append(async_loop(a.num_envs, a.threads, a.steps, policy))
        ratios = [y / x for x, y in zip(sync, asy, strict=True)]
        row = {
            "torch_threads": torch_threads,
            "sync_median": statistics.median(sync),
            "sync_range": [min(sync), max(sync)],
            "async_median": statistics.median(asy),
            "async_range": [min(asy), max(asy)],
            "ratio_median": statistics.median(ratios),
        }
        results[f"torch_threads_{torch_threads}"] = row
        print(
            f"N={a.num_envs}, engine threads {a.threads}, torch threads {torch_threads}: "
            f"sync {row['sync_median'] / 1e6:.3f} M env-steps/s ({min(sync) / 1e6:.3f}-{max(sync) / 1e6:.3f}), "
            f"async 2 halves {row['async_median'] / 1e6:.3f} M ({min(asy) / 1e6:.3f}-{max(asy) / 1e6:.3f}), "
            f"async/sync {row['ratio_median']:.2f}x (median of {a.repeats} paired runs)"
        )
    if a.json is not None:
        a.json.write_text(json.dumps({"num_envs": a.num_envs, "threads": a.threads, **results}, indent=2))


if __name__ == "__main__":
    main()
