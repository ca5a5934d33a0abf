"""Two batch engines side by side in one process: does either starve the other?

    .venv/bin/python benches/bench_two_engines.py [--num-envs 1024,8192] [--threads 1,2]
        [--spin-us default,0] [--seconds 2] [--repeats 3] [--json out.json]

Ray actors on one node, or two learners in one process, each own an engine whose
threads spin for a while at each hand-off (``spin_us``) before they sleep. This steps
two ``_core.BatchEngine`` s of the same configuration from two Python threads at once
(each call releases the GIL) and reports each engine's env-steps/s next to each engine
stepped alone, for every (N, threads per engine, spin budget); the runs are
interleaved (alone A, alone B, together, repeated) so that a noisy machine hits all
alike, and the median over repeats is reported.

Fair share: half of what the two engines did together. An engine is reported as
starved when it got under 25% of its fair share. ``together/alone`` says how much of
its solo speed each engine kept; with ``threads`` x 2 above the core count it cannot
keep more than cores / (2 x threads).

Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "python"))

from carpool import _core

# The CLI bench's steering command (crates/carpool-cli/src/bench.rs).
STEER_AMPLITUDE = 0.02
STEER_PHASE = 0.37


class Stepper:
    """One engine with its preallocated arrays."""

    def __init__(self, n: int, threads: int, spin_us: float | None, seed: int) -> None:
        self.n = n
        # (No spin_us argument for the default, so that the script also runs against a
        # build from before the option existed.)
        kw = {} if spin_us is None else {"spin_us": spin_us}
        self.core = _core.BatchEngine(n, num_threads=threads, **kw)
        od = len(self.core.obs_names)
        self.actions = (
            STEER_AMPLITUDE * np.sin(STEER_PHASE * np.arange(n, dtype=np.float32))
        )[:, None].astype(np.float32)
        self.obs = np.zeros((n, od), np.float32)
        self.rew = np.zeros(n, np.float32)
        self.term = np.zeros(n, np.bool_)
        self.trunc = np.zeros(n, np.bool_)
        self.core.reset(self.obs, seed=seed)

    def step(self) -> None:
        self.core.step(self.actions, self.obs, self.rew, self.term, self.trunc)

    def run_until(self, t_end: float) -> tuple[int, float]:
        """Steps until ``t_end`` (perf_counter); (steps, seconds)."""
        k = 0
        t0 = time.perf_counter()
        while True:
            self.step()
            k += 1
            t = time.perf_counter()
            if t >= t_end:
                return k, t - t0


def alone(s: Stepper, seconds: float) -> float:
    for _ in range(5):
        s.step()
    k, dt = s.run_until(time.perf_counter() + seconds)
    return k * s.n / dt


def together(a: Stepper, b: Stepper, seconds: float) -> tuple[float, float]:
    """Both engines stepped at once, each from its own thread, over the same window."""
    for _ in range(5):
        a.step()
        b.step()
    barrier = threading.Barrier(2)
    rates = [0.0, 0.0]
    errors: list[Exception] = []

    def worker(i: int, s: Stepper) -> None:
        try:
            barrier.wait(timeout=30)
            k, dt = s.run_until(t_end_box[0])
            rates[i] = k * s.n / dt
        except Exception as e:  # reported below, in the main thread
            errors.append(e)

    t_end_box = [time.perf_counter() + seconds + 0.01]
    threads = [
        threading.Thread(target=worker, args=(i, s)) for i, s in enumerate((a, b))
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=seconds + 60)
    if errors:
        raise errors[0]
    return rates[0], rates[1]


def parse_spin(text: str) -> float | None:
    return None if text == "default" else float(text)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--num-envs", default="1024,8192")
    p.add_argument(
        "--threads", default="1,2", help="threads per engine, comma-separated"
    )
    p.add_argument(
        "--spin-us",
        default="default,0",
        help="spin budgets to compare: 'default' or µs for both sides",
    )
    p.add_argument(
        "--seconds", type=float, default=2.0, help="length of each timed window"
    )
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()

    rows = []
    print(
        f"# {time.strftime('%Y-%m-%d %H:%M')}  {platform.machine()} {os.cpu_count()} cores  "
        f"load average {os.getloadavg()[0]:.1f}  (median of {args.repeats}, {args.seconds:.1f} s windows)"
    )
    hdr = (
        f"{'N':>6} {'thr':>3} {'spin_us':>8} | {'alone A':>9} {'alone B':>9} | {'with B':>9} {'with A':>9} |"
        f" {'A/alone':>7} {'B/alone':>7} | {'A/fair':>6} {'B/fair':>6} | {'sum/alone':>9} starved"
    )
    print(hdr)
    print("-" * len(hdr))
    for n in [int(x) for x in args.num_envs.split(",")]:
        for th in [int(x) for x in args.threads.split(",")]:
            for spin_text in args.spin_us.split(","):
                spin = parse_spin(spin_text)
                a = Stepper(n, th, spin, seed=1)
                b = Stepper(n, th, spin, seed=2)
                al_a, al_b, to_a, to_b = [], [], [], []
                for _ in range(args.repeats):
                    al_a.append(alone(a, args.seconds))
                    al_b.append(alone(b, args.seconds))
                    ra, rb = together(a, b, args.seconds)
                    to_a.append(ra)
                    to_b.append(rb)
                m = statistics.median
                row = {
                    "num_envs": n,
                    "threads_per_engine": th,
                    "spin_us": list(getattr(a.core, "spin_us", (200, 50))),
                    "alone_a": m(al_a),
                    "alone_b": m(al_b),
                    "together_a": m(to_a),
                    "together_b": m(to_b),
                    "raw": {
                        "alone_a": al_a,
                        "alone_b": al_b,
                        "together_a": to_a,
                        "together_b": to_b,
                    },
                }
                fair = (row["together_a"] + row["together_b"]) / 2
                row["a_over_fair"] = row["together_a"] / fair
                row["b_over_fair"] = row["together_b"] / fair
                # Worst single window, not only the median.
                row["worst_over_fair"] = min(
                    min(x, y) / ((x + y) / 2) for x, y in zip(to_a, to_b)
                )
                row["starved"] = row["worst_over_fair"] < 0.25
                solo = (row["alone_a"] + row["alone_b"]) / 2
                row["sum_over_alone"] = (row["together_a"] + row["together_b"]) / solo
                rows.append(row)
                print(
                    f"{n:>6} {th:>3} {spin_text:>8} | {row['alone_a']:9.3e} {row['alone_b']:9.3e} |"
                    f" {row['together_a']:9.3e} {row['together_b']:9.3e} |"
                    f" {row['together_a'] / row['alone_a']:7.2f} {row['together_b'] / row['alone_b']:7.2f} |"
                    f" {row['a_over_fair']:6.2f} {row['b_over_fair']:6.2f} | {row['sum_over_alone']:9.2f}"
                    f" {'YES' if row['starved'] else 'no'} (worst window {row['worst_over_fair']:.2f})",
                    flush=True,
                )
                a.core.close()
                b.core.close()
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
