"""Cost per control step of the MPC baseline beside LQR's, its floor and a plain env step,
in one run.

    .venv/bin/python benches/bench_mpc.py [--n 4096] [--steps 20] [--repeats 5]
        [--horizon 20] [--iterations 1] [--threads 2] [--mpc-threads 2] [--json FILE]

On ``carpool/LaneKeepingHard-v0`` (train split) with N envs: a closed loop driven by the
MPC (so that its warm start is what a real run has) in which each control step times,
on the same observations:

* ``mpc``: ``mpc(obs)`` on ``--mpc-threads`` threads;
* ``mpc_1thr``: the same MPC on one thread (a second controller fed the same
  observations: it must give the same actions, bit for bit);
* ``forward`` and ``jacobians``: the parts of an iteration that it cannot go below, on
  ``--mpc-threads`` threads: the rollout of the warm start over the horizon, plain, and
  the same rollout on dual numbers with every stage's exact derivatives (their sum is
  the floor: one iteration's forward pass and Jacobians);
* ``lqr``: ``lqr(obs)`` (the Rust controller);
* ``env_step``: ``env.step(actions)`` (``copy=False``, ``--threads`` engine threads).

Each repeat runs ``--steps`` timed steps after 3 untimed ones and takes the median per
step; the script prints the median over ``--repeats`` repeats (and the spread), in ms per
control step for the whole batch, and the ratios. The machine is shared and noisy:
compare the figures of one run. Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

import carpool


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096, help="envs (default 4096)")
    ap.add_argument("--steps", type=int, default=20, help="timed control steps per repeat (default 20)")
    ap.add_argument("--repeats", type=int, default=5, help="repeats (default 5)")
    ap.add_argument("--horizon", type=int, default=carpool._core.MPC_DEFAULT_HORIZON)
    ap.add_argument("--iterations", type=int, default=carpool._core.MPC_DEFAULT_ITERATIONS)
    ap.add_argument("--threads", type=int, default=2, help="engine threads for env.step (default 2)")
    ap.add_argument("--mpc-threads", type=int, default=2, help="threads of the MPC (default 2)")
    ap.add_argument("--task", default="carpool/LaneKeepingHard-v0")
    ap.add_argument("--json", default=None, help="write the figures to this file")
    args = ap.parse_args()
    env = carpool.VectorEnv(args.n, config=args.task, split="train", num_threads=args.threads, copy=False)
    opts = {"horizon": args.horizon, "iterations": args.iterations}
    mpc = carpool.controllers.make("mpc", env, threads=args.mpc_threads, **opts)
    mpc_1 = carpool.controllers.make("mpc", env, threads=1, **opts)
    lqr = carpool.controllers.make("lqr", env)
    print(
        f"{args.task} (train split), N = {args.n}, MPC horizon {args.horizon}, {args.iterations} iterations, "
        f"{args.mpc_threads} threads; env.step on {args.threads} threads; "
        f"median of {args.repeats} repeats x {args.steps} steps"
    )
    obs, _ = env.reset(seed=0)
    keys = ("mpc", "mpc_1thr", "forward", "jacobians", "lqr", "env_step")
    per: dict[str, list[float]] = {k: [] for k in keys}
    for _ in range(args.repeats):
        times: dict[str, list[float]] = {k: [] for k in keys}
        for i in range(3 + args.steps):
            o = obs.copy()
            t = [time.perf_counter()]
            a = mpc(o)
            t.append(time.perf_counter())
            b = mpc_1(o)
            t.append(time.perf_counter())
            mpc.time_pass(o, "forward")
            t.append(time.perf_counter())
            mpc.time_pass(o, "jacobians")
            t.append(time.perf_counter())
            lqr(o)
            t.append(time.perf_counter())
            obs, *_ = env.step(a)
            t.append(time.perf_counter())
            if not np.array_equal(a, b):
                raise SystemExit("the MPC on one thread gave other actions")
            if i >= 3:
                for k, t0, t1 in zip(keys, t[:-1], t[1:], strict=True):
                    times[k].append(t1 - t0)
        for k in keys:
            per[k].append(statistics.median(times[k]) * 1e3)
    med = {k: statistics.median(v) for k, v in per.items()}
    print(f"{'what':<12} {'ms / control step':>18} {'min..max of repeats':>22} {'per env, us':>12}")
    for k, v in per.items():
        print(f"{k:<12} {med[k]:>18.3f} {min(v):>10.3f}..{max(v):<10.3f} {med[k] * 1e3 / args.n:>12.3f}")
    floor = med["forward"] + med["jacobians"]
    print(
        f"floor (forward + jacobians) = {floor:.3f} ms; mpc / floor = {med['mpc'] / floor:.2f}, "
        f"mpc / lqr = {med['mpc'] / med['lqr']:.0f}x, mpc / env_step = {med['mpc'] / med['env_step']:.1f}x, "
        f"mpc_1thr / mpc = {med['mpc_1thr'] / med['mpc']:.2f}"
    )
    if args.json:
        doc = {
            "args": vars(args),
            "ms_per_step_median": med,
            "ms_per_step_repeats": per,
            "floor_ms": floor,
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        }
        with open(args.json, "w") as f:
            json.dump(doc, f, indent=2)
    env.close()


if __name__ == "__main__":
    main()
