"""A policy in the loop: synchronous ``step`` against asynchronous ``send``/``recv``.

    .venv/bin/python benches/bench_async.py [--num-envs 4096] [--threads 2] [--repeats 5]

The policy is a small torch MLP (obs -> 64 -> 64 -> action, tanh) evaluated on every
observation batch, as a learner's rollout would. Reported side by side in one run,
alternating the two loops ``--repeats`` times (this machine is shared and noisy):

* sync: ``obs = env.step(policy(obs))`` on all N envs;
* async: ``VectorEnv(N, batch_size=N/2)``, two halves in flight: ``recv`` one half,
  ``policy`` on it, ``send`` it; the engine steps that half (GIL released, on its
  threads) while the policy runs on the other.

``--sleep-us X`` replaces the MLP by a policy that sleeps X µs per 1000 envs, leaving
the CPU and the GIL free, as a policy on an accelerator would: then the async loop can
hide the env step entirely.

Figures: env-steps/s (median and range of the repeats) and the ratio to sync, with the
async loop's engine on ``--threads`` threads and on one (the policy then keeps a core
to itself), torch on ``--torch-threads``. Speed is measured here, never asserted.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "python"))

import carpool  # noqa: E402


def sleep_policy(us_per_1000_envs: float, act_dim: int) -> Callable[[np.ndarray], np.ndarray]:
    """A stand-in for a policy on an accelerator: it takes time in proportion to the batch
    but leaves the CPU (and the GIL) free, as a GPU forward pass would."""

    def policy(obs: np.ndarray) -> np.ndarray:
        time.sleep(us_per_1000_envs * 1e-6 * obs.shape[0] / 1000)
        return np.zeros((obs.shape[0], act_dim), np.float32)

    return policy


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
    p.add_argument("--threads", type=int, default=2, help="the engine's threads in the sync loop")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--torch-threads", type=int, nargs="+", default=[1])
    p.add_argument(
        "--sleep-us",
        type=float,
        default=None,
        help="instead of the MLP, a policy that sleeps this many us per 1000 envs (an accelerator's stand-in)",
    )
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    import torch

    probe = carpool.VectorEnv(8)
    od, ad = probe.single_observation_space.shape[0], probe.single_action_space.shape[0]
    probe.close()
    policy = make_policy(od, ad) if a.sleep_us is None else sleep_policy(a.sleep_us, ad)
    # The async loop with the engine on all threads, and on one (the policy then has a
    # core to itself while the other half steps).
    loops: dict[str, Callable[[], float]] = {
        f"sync, engine {a.threads} threads": lambda: sync_loop(a.num_envs, a.threads, a.steps, policy),
        f"async 2 halves, engine {a.threads} threads": lambda: async_loop(a.num_envs, a.threads, a.steps, policy),
        "async 2 halves, engine 1 thread": lambda: async_loop(a.num_envs, 1, a.steps, policy),
    }
    results: dict[str, Any] = {}
    for torch_threads in a.torch_threads if a.sleep_us is None else [1]:
        torch.set_num_threads(torch_threads)
        runs: dict[str, list[float]] = {name: [] for name in loops}
        for _ in range(a.repeats):  # alternate the loops, so drifts in the machine's load hit all
            for name, loop in loops.items():
                runs[name].append(loop())
        base = runs[next(iter(loops))]
        what = f"torch threads {torch_threads}"
        if a.sleep_us is not None:
            what = f"sleeping policy {a.sleep_us:g} us/1000 envs"
        print(f"N={a.num_envs}, {what}, median of {a.repeats} alternating runs:")
        rows = {}
        for name, r in runs.items():
            ratio = statistics.median([x / y for x, y in zip(r, base, strict=True)])
            rows[name] = {"median": statistics.median(r), "range": [min(r), max(r)], "ratio_to_sync": ratio}
            print(
                f"  {name:40s} {statistics.median(r) / 1e6:.3f} M env-steps/s "
                f"({min(r) / 1e6:.3f}-{max(r) / 1e6:.3f}), x{ratio:.2f} of sync"
            )
        results[f"torch_threads_{torch_threads}"] = rows
    if a.json is not None:
        a.json.write_text(json.dumps({"num_envs": a.num_envs, "steps": a.steps, **results}, indent=2))


if __name__ == "__main__":
    main()
