"""Round-trip step latency and throughput over shared memory, next to the in-process
``carpool.VectorEnv`` in the same run.

    .venv/bin/python benches/bench_shm.py [--threads 2] [--quick] [--spin-us 50] [--floor] [--json out.json]

Needs ``target/release/carpool`` and ``target/release/carpool-shm-tool``
(``cargo build --release -p carpool-cli -p carpool-shm``), and for the ``c-shm`` row
``target/c/shm_bench`` (``make c-examples``; the row is left out when it is missing).
For each N a fresh ``carpool serve`` is started; the one client, from each language,
steps it: from Rust (``carpool-shm-tool bench``), from Python (``carpool.shm.connect``,
``VectorEnv.step``, copy=True as the in-process default) and from C (the C API); and the
in-process env steps the same default task with the same thread count. Latency: one
``step`` call, median and p99; throughput: env-steps/s over the timed steps. ``--floor``
adds a bare iceoryx2 request/reply of a step's sizes from Rust (no carpool code).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

import carpool
import carpool.shm as shm

ROOT = Path(__file__).resolve().parents[1]
CARPOOL = ROOT / "target" / "release" / "carpool"
TOOL = ROOT / "target" / "release" / "carpool-shm-tool"
C_BENCH = ROOT / "target" / "c" / "shm_bench"


def steps_for(n: int, quick: bool) -> int:
    base = {1: 5000, 1024: 1000, 4096: 400, 65536: 40}.get(n, 200)
    return max(10, base // 4) if quick else base


def start_server(service: str, n: int, threads: int, spin_us: int = 0) -> subprocess.Popen:
    p = subprocess.Popen(
        [str(CARPOOL), "serve", "--service", service, "--num-envs", str(n), "--threads", str(threads), "--quiet",
         "--spin-us", str(spin_us)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    ready = threading.Event()

    def read() -> None:
        assert p.stdout is not None
        for line in p.stdout:
            if "ready" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(60):
        p.kill()
        raise RuntimeError("server not ready")
    return p


def stats(lat_s: list[float], n: int, total_s: float) -> dict:
    a = np.asarray(lat_s) * 1e6
    return {
        "median_us": float(np.median(a)),
        "p99_us": float(np.percentile(a, 99)),
        "env_steps_per_s": n * len(a) / total_s,
    }


def time_env(env, n: int, steps: int) -> dict:
    env.reset(seed=0)
    a = (0.02 * (np.arange(n, dtype=np.float32) % 7 - 3) / 3).reshape(n, 1)
    for _ in range(max(5, steps // 10)):
        env.step(a)
    lat = []
    t0 = time.perf_counter()
    for _ in range(steps):
        t = time.perf_counter()
        env.step(a)
        lat.append(time.perf_counter() - t)
    return stats(lat, n, time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--sizes", type=int, nargs="*", default=[1, 1024, 4096, 65536])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--spin-us", type=int, default=0,
                    help="busy-poll budget of the server and both clients, µs (default 0: block at once)")
    ap.add_argument("--floor", action="store_true",
                    help="also a bare iceoryx2 request/reply of the same sizes, from Rust (carpool-shm-tool floor)")
    args = ap.parse_args()
    rows = []
    for n in args.sizes:
        steps = steps_for(n, args.quick)
        service = f"carpool-bench/{os.getpid()}/{n}"
        srv = start_server(service, n, args.threads, args.spin_us)
        try:
            warmup = str(steps // 10 + 10)
            out = subprocess.run([str(TOOL), "bench", service, str(steps), warmup, str(args.spin_us)],
                                 capture_output=True, text=True, timeout=600)
            rust = json.loads(out.stdout.strip().splitlines()[-1])
            rows.append({"client": "rust-shm", "num_envs": n, **{k: rust[k] for k in ("median_us", "p99_us", "env_steps_per_s")}})
            env = shm.connect(service, timeout_s=10, spin_us=args.spin_us)
            rows.append({"client": "python-shm", "num_envs": n, **time_env(env, n, steps)})
            env.close()
            if C_BENCH.exists():
                out = subprocess.run([str(C_BENCH), service, str(steps), warmup, str(args.spin_us)],
                                     capture_output=True, text=True, timeout=600)
                c = json.loads(out.stdout.strip().splitlines()[-1])
                rows.append({"client": "c-shm", "num_envs": n, **{k: c[k] for k in ("median_us", "p99_us", "env_steps_per_s")}})
        finally:
            srv.terminate()
            srv.wait(10)
        env = carpool.VectorEnv(n, num_threads=args.threads)
        rows.append({"client": "in-process", "num_envs": n, **time_env(env, n, steps)})
        env.close()
        if args.floor:
            out = subprocess.run([str(TOOL), "floor", str(n), str(steps), str(args.spin_us)],
                                 capture_output=True, text=True, timeout=600)
            rust_floor = json.loads(out.stdout.strip().splitlines()[-1])
            rust_floor["env_steps_per_s"] = float("nan")
            rows.append(rust_floor)
    print(f"| client | N | median µs | p99 µs | env-steps/s | vs in-process |")
    print("|---|---|---|---|---|---|")
    inproc = {r["num_envs"]: r["env_steps_per_s"] for r in rows if r["client"] == "in-process"}
    for r in rows:
        rate = r["env_steps_per_s"]
        # The floor's rows carry no env steps (NaN): latency only.
        through = "— | —" if np.isnan(rate) else f"{rate:.3g} | {rate / inproc[r['num_envs']]:.0%}"
        print(f"| {r['client']} | {r['num_envs']} | {r['median_us']:.1f} | {r['p99_us']:.1f} | {through} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
