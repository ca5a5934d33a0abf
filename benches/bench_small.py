"""Small batches in process: the cost of one step at N = 1 through each Python face, next
to the engine's own step, in one run.

    .venv/bin/python benches/bench_small.py [--steps 20000] [--repeats 5] [--json out.json]

Rows (µs per step, the best of ``--repeats`` runs of ``--steps`` steps each, after a
warm-up; the machine is shared and noisy, so compare rows of one run):

* ``engine`` — the Rust engine's own step of one env on one thread, no Python
  (``target/release/carpool bench --num-envs 1 --threads 1``);
* ``VectorEnv(1).step copy=True`` / ``copy=False`` — ``carpool.VectorEnv(1, num_threads=1)``;
* ``LaneKeepingEnv.step`` — the single env;
* ``gym.make(...).step`` — the same through Gymnasium's wrappers (order enforcing, the
  passive checker, the time limit), what SB3's ``DummyVecEnv`` and CleanRL step.

Episodes end and autoreset along the way (the envs' own rule), as in training. Speed is
measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym
import numpy as np

import carpool

ROOT = Path(__file__).resolve().parents[1]
CARPOOL = ROOT / "target" / "release" / "carpool"


def best_us(step: Callable[[], object], steps: int, repeats: int) -> float:
    """The fastest of ``repeats`` runs of ``steps`` calls, µs per call."""
    for _ in range(max(100, steps // 10)):
        step()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        best = min(best, (time.perf_counter() - t0) / steps * 1e6)
    return best


def engine_us(steps: int, repeats: int) -> float:
    """The CLI's own step of one env on one thread, µs (best of ``repeats``)."""
    best = float("inf")
    for _ in range(repeats):
        out = subprocess.run(
            [str(CARPOOL), "bench", "--num-envs", "1", "--threads", "1", "--steps", str(steps), "--min-seconds", "0.3"],
            capture_output=True,
            text=True,
            timeout=300,
            check=True,
        )
        rate = float(re.search(r"([0-9.e+]+) env-steps/s", out.stdout + out.stderr).group(1))
        best = min(best, 1e6 / rate)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    rows: dict[str, float] = {"engine": engine_us(args.steps, args.repeats)}
    a = np.zeros((1, 1), np.float32)
    for copy in (True, False):
        v = carpool.VectorEnv(1, seed=0, num_threads=1, copy=copy)
        v.reset(seed=0)
        rows[f"VectorEnv(1).step copy={copy}"] = best_us(lambda v=v: v.step(a), args.steps, args.repeats)
        v.close()
    a1 = np.zeros(1, np.float32)
    single = carpool.LaneKeepingEnv()
    single.reset(seed=0)

    def single_step() -> None:
        _, _, term, trunc, _ = single.step(a1)
        if term or trunc:
            single.reset()

    rows["LaneKeepingEnv.step"] = best_us(single_step, args.steps, args.repeats)
    wrapped = gym.make("carpool/LaneKeeping-v0")
    wrapped.reset(seed=0)

    def wrapped_step() -> None:
        _, _, term, trunc, _ = wrapped.step(a1)
        if term or trunc:
            wrapped.reset()

    rows["gym.make(...).step"] = best_us(wrapped_step, args.steps, args.repeats)
    print(f"N = 1, {platform.processor() or platform.machine()}, best of {args.repeats} x {args.steps} steps")
    print("| path | µs per step | over the engine's |")
    print("|---|---:|---:|")
    for name, us in rows.items():
        print(f"| {name} | {us:.2f} | {us - rows['engine']:+.2f} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
