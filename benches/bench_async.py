"""A policy in the loop: synchronous ``step`` against asynchronous ``send``/``recv``.

    .venv/bin/python benches/bench_async.py [--num-envs 4096] [--threads 2] [--repeats 5]

The policy is a small torch MLP (obs -> 64 -> 64 -> action, tanh) evaluated on every
observation batch, as a learner's rollout would. Reported side by side in one run,
alternating the two loops ``--repeats`` times (this machine is shared and noisy):

* sync: ``obs = env.step(policy(obs))`` on all N envs;
* async: ``VectorEnv(N, batch_size=N/2)``, two halves in flight: ``recv`` one half,
  ``policy`` on it, ``send`` it; the engine steps that half (GIL released, on its
  threads) while the policy runs on the other.

``--shm`` adds the same two loops over shared memory, against a ``carpool serve``
server this script starts (engine on ``--threads`` threads) and stops: sync ``step``
is one request per step; async sends each half as a step-envs request, two in flight.

``--sleep-us X`` replaces the MLP by a policy that sleeps X µs per 1000 envs, leaving
the CPU and the GIL free, as a policy on an accelerator would: then the async loop can
hide the env step entirely.

Figures: env-steps/s (median and range of the repeats) and the ratio to sync, with the
async loop's engine on ``--threads`` threads and on one (the policy then keeps a core
to itself), torch on ``--torch-threads``. Speed is measured here, never asserted.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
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


Make = Callable[[int | None], carpool.VectorEnv]
"""An env of the bench's N envs, copy=False, seed 0, with this batch_size (None: N)."""


def in_process(n: int, threads: int) -> Make:
    return lambda b: carpool.VectorEnv(n, seed=0, num_threads=threads, copy=False, batch_size=b)


@contextlib.contextmanager
def shm_server(n: int, threads: int) -> Iterator[Make]:
    """A ``carpool serve`` of N envs on ``threads`` threads, stopped on exit."""
    import carpool.shm

    service = f"carpool-bench-async/{os.getpid()}"
    cmd = [str(REPO / "target" / "release" / "carpool"), "serve", "--service", service, "--num-envs", str(n)]
    proc = subprocess.Popen(
        [*cmd, "--threads", str(threads), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if "ready" in line:
                break
        yield lambda b: carpool.shm.connect(service, timeout_s=20, seed=0, copy=False, batch_size=b)
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


def sync_loop(make: Make, steps: int, policy: Callable[[np.ndarray], np.ndarray]) -> float:
    env = make(None)
    n = env.num_envs
    obs, _ = env.reset()
    for _ in range(5):
        obs = env.step(policy(obs))[0]
    t0 = time.perf_counter()
    for _ in range(steps):
        obs = env.step(policy(obs))[0]
    dt = time.perf_counter() - t0
    env.close()
    return steps * n / dt


def async_loop(make: Make, n: int, steps: int, policy: Callable[[np.ndarray], np.ndarray]) -> float:
    env = make(n // 2)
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
    p.add_argument("--shm", action="store_true", help="also the two loops over shared memory (carpool serve)")
    p.add_argument("--json", type=Path, default=None)
    a = p.parse_args()
    probe = carpool.VectorEnv(8)
    od, ad = probe.single_observation_space.shape[0], probe.single_action_space.shape[0]
    probe.close()
    policy = make_policy(od, ad) if a.sleep_us is None else sleep_policy(a.sleep_us, ad)
    # The async loop with the engine on all threads, and on one (the policy then has a
    # core to itself while the other half steps).
    n, t = a.num_envs, a.threads
    loops: dict[str, Callable[[], float]] = {
        f"sync, engine {t} threads": lambda: sync_loop(in_process(n, t), a.steps, policy),
        f"async 2 halves, engine {t} threads": lambda: async_loop(in_process(n, t), n, a.steps, policy),
        "async 2 halves, engine 1 thread": lambda: async_loop(in_process(n, 1), n, a.steps, policy),
    }
    with contextlib.ExitStack() as stack:
        if a.shm:
            served = stack.enter_context(shm_server(n, t))
            loops[f"shm sync, server {t} threads"] = lambda: sync_loop(served, a.steps, policy)
            loops[f"shm async 2 halves, server {t} threads"] = lambda: async_loop(served, n, a.steps, policy)
        run_all(a, loops)


def run_all(a: argparse.Namespace, loops: dict[str, Callable[[], float]]) -> None:
    """Runs ``loops`` alternating, ``a.repeats`` times per torch thread count; prints
    and (``a.json``) writes the medians and the ratios to the first loop."""
    import torch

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
