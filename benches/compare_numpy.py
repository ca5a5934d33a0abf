#!/usr/bin/env python3
"""Side by side: the plain-numpy lane-keeping baseline (benches/numpy_lane_keeping.py)
and the carpool engine (`target/release/carpool bench --json`), on the same task.

For N in {1, 64, 1024, 4096, 65536}: numpy env-steps/s, the engine with 1 and 2 threads,
the full step and the bare physics (`--mode integrate`), and the memory per env of the
engine (VmHWM at N=65536 against N=1024, so the road tables cancel).

Each point runs for at least --min-seconds and at least --min-steps steps; --repeat runs
each engine point several times and keeps the median.

Usage (from the repository root, after `cargo build --release -p carpool-cli`):
    .venv/bin/python benches/compare_numpy.py [--sizes 1,64,1024,4096,65536] [--simd avx2] [--json FILE]

OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE, where set on this machine, slow a current numpy;
they are removed from the numpy subprocess's environment only (numpy's elementwise ops,
all this baseline uses, do not call BLAS anyway).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CARPOOL = ROOT / "target" / "release" / "carpool"
NUMPY_BENCH = ROOT / "benches" / "numpy_lane_keeping.py"
OPENBLAS_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")
# Caller-owned buffers of `carpool bench` per env: obs (10 x f32), reward (f32),
# terminated + truncated (2 x bool), action (f32).
CALLER_BYTES_PER_ENV = 10 * 4 + 4 + 2 + 4


def run_json(cmd, env=None):
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env, cwd=ROOT)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def numpy_env():
    env = dict(os.environ)
    for v in OPENBLAS_VARS:
        env.pop(v, None)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def numpy_bench(sizes, mode, min_seconds, min_steps):
    cmd = [sys.executable, str(NUMPY_BENCH), "--bench", ",".join(map(str, sizes)), "--mode", mode]
    cmd += ["--min-seconds", str(min_seconds), "--min-steps", str(min_steps), "--json"]
    return {r["num_envs"]: r for r in run_json(cmd, numpy_env())}


def engine_bench(sizes, threads, modes, min_seconds, min_steps, repeat, simd=None):
    """{mode: {(N, threads): median env-steps/s}} and one raw record. The modes alternate
    within each repeat, so load from elsewhere on the machine hits them alike."""
    runs: dict[str, dict[tuple[int, int], list[float]]] = {m: {} for m in modes}
    raw = None
    for _ in range(repeat):
        for mode in modes:
            cmd = [str(CARPOOL), "bench", "--num-envs", ",".join(map(str, sizes))]
            cmd += ["--threads", ",".join(map(str, threads)), "--mode", mode, "--steps", str(min_steps)]
            cmd += ["--min-seconds", str(min_seconds), "--json"]
            if simd:
                cmd += ["--simd", simd]
            for r in run_json(cmd):
                runs[mode].setdefault((r["num_envs"], r["threads"]), []).append(r["env_steps_per_s"])
                raw = r
    return {m: {k: statistics.median(v) for k, v in d.items()} for m, d in runs.items()}, raw


def engine_memory(n):
    cmd = [str(CARPOOL), "bench", "--num-envs", str(n), "--threads", "1", "--steps", "5", "--warmup", "5"]
    cmd += ["--report-memory", "--json"]
    return run_json(cmd)[0]


def numpy_memory(n):
    cmd = [sys.executable, str(NUMPY_BENCH), "--bench", str(n), "--min-seconds", "0", "--min-steps", "3", "--json"]
    return run_json(cmd, numpy_env())[0]


def fmt_rate(v):
    return f"{v / 1e6:8.3f}M" if v >= 1e5 else f"{v / 1e3:8.2f}k"


def cpu_name():
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1,64,1024,4096,65536")
    ap.add_argument("--min-seconds", type=float, default=1.0)
    ap.add_argument("--min-steps", type=int, default=20)
    ap.add_argument("--numpy-min-steps", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=1, help="engine runs per point (median)")
    ap.add_argument("--json", type=Path, help="also write every number to this file")
    ap.add_argument(
        "--simd",
        choices=["baseline", "avx2", "avx512"],
        help="force the engine's SIMD level (capped at what the CPU has; default: the widest)",
    )
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    if not CARPOOL.exists():
        sys.exit(f"{CARPOOL} not found: run `cargo build --release -p carpool-cli` first")

    t0 = time.perf_counter()
    set_vars = [v for v in OPENBLAS_VARS if v in os.environ]
    print(f"machine: {cpu_name()}, {os.cpu_count()} logical CPUs, load average {os.getloadavg()[0]:.2f}")
    print(
        "numpy subprocess: "
        + (f"unset {', '.join(set_vars)} (set here; they slow numpy)" if set_vars else "no OPENBLAS_* overrides were set")
        + "; elementwise ops only, no BLAS"
    )

    np_full = numpy_bench(sizes, "full", args.min_seconds, args.numpy_min_steps)
    np_int = numpy_bench(sizes, "integrate", args.min_seconds, args.numpy_min_steps)
    eng, raw = engine_bench(sizes, [1, 2], ["full", "integrate"], args.min_seconds, args.min_steps, args.repeat, args.simd)
    eng_full, eng_int = eng["full"], eng["integrate"]
    simd, substeps = raw["simd"], raw["substeps"]

    print(f"\nengine SIMD level: {simd}; env-step = {substeps} RK4 sub-steps; rates in env-steps/s (M = 1e6, k = 1e3)")
    print("\nFull step (physics + projection + observation + reward + autoreset):")
    hdr = f"{'N':>6} | {'numpy':>9} | {'engine 1t':>9} | {'engine 2t':>9} | {'2t/numpy':>8} | {'2t/1t':>5} | {'full/integ 1t':>13} | {'full/integ 2t':>13}"
    print(hdr)
    print("-" * len(hdr))
    rows = []
    for n in sizes:
        npv = np_full[n]["env_steps_per_s"]
        e1, e2 = eng_full[(n, 1)], eng_full[(n, 2)]
        i1, i2 = eng_int[(n, 1)], eng_int[(n, 2)]
        # Cost ratio: time per full step over time per bare-physics step.
        c1, c2 = i1 / e1, i2 / e2
        rows.append(dict(num_envs=n, numpy=npv, engine_1t=e1, engine_2t=e2, integrate_1t=i1, integrate_2t=i2,
                         numpy_integrate=np_int[n]["env_steps_per_s"]))
        print(
            f"{n:>6} | {fmt_rate(npv):>9} | {fmt_rate(e1):>9} | {fmt_rate(e2):>9} | {e2 / npv:7.1f}x | {e2 / e1:4.2f}x"
            f" | {c1:12.2f}x | {c2:12.2f}x"
        )

    print("\nBare physics only (5 RK4 sub-steps of the dynamic model per env-step):")
    hdr2 = f"{'N':>6} | {'numpy':>9} | {'engine 1t':>9} | {'engine 2t':>9} | {'2t/numpy':>8} | {'2t/1t':>5}"
    print(hdr2)
    print("-" * len(hdr2))
    for r in rows:
        n = r["num_envs"]
        print(
            f"{n:>6} | {fmt_rate(r['numpy_integrate']):>9} | {fmt_rate(r['integrate_1t']):>9} |"
            f" {fmt_rate(r['integrate_2t']):>9} | {r['integrate_2t'] / r['numpy_integrate']:7.1f}x |"
            f" {r['integrate_2t'] / r['integrate_1t']:4.2f}x"
        )

    lo, hi = 1024, 65536
    m_lo, m_hi = engine_memory(lo), engine_memory(hi)
    per_env = (m_hi["hwm_kib"] - m_lo["hwm_kib"]) * 1024 / (hi - lo)
    nm_lo, nm_hi = numpy_memory(lo), numpy_memory(hi)
    np_per_env = (nm_hi["hwm_kib"] - nm_lo["hwm_kib"]) * 1024 / (hi - lo)
    print(
        f"\nMemory per env (peak RSS, N={hi} vs N={lo}; road tables and code cancel):\n"
        f"  engine: {m_lo['hwm_kib']} KiB -> {m_hi['hwm_kib']} KiB = {per_env:.0f} B/env, of which"
        f" {CALLER_BYTES_PER_ENV} B the caller's buffers (obs, reward, flags, action):"
        f" {per_env - CALLER_BYTES_PER_ENV:.0f} B/env inside the engine\n"
        f"  numpy:  {nm_lo['hwm_kib']} KiB -> {nm_hi['hwm_kib']} KiB = {np_per_env:.0f} B/env (state, parameters and"
        f" the temporaries of one step)"
    )
    print(f"\n(total {time.perf_counter() - t0:.0f} s; load average now {os.getloadavg()[0]:.2f})")
    if args.json:
        args.json.write_text(
            json.dumps(
                dict(simd=simd, rows=rows, engine_bytes_per_env=per_env, numpy_bytes_per_env=np_per_env,
                     memory=dict(engine=[m_lo, m_hi], numpy=[nm_lo, nm_hi])),
                indent=2,
            )
        )


if __name__ == "__main__":
    main()
