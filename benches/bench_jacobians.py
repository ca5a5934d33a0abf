"""Cost of exact step Jacobians against plain stepping, side by side in one run.

    .venv/bin/python benches/bench_jacobians.py [--n 4096] [--repeats 20]

For N vehicles of the dynamic model (sedan, RK4, one sub-step, dt = 0.05 s) times:

* ``carpool.dynamics.step``: one period of the batch (lane groups of eight, SIMD);
* ``carpool.dynamics.step_jacobians``: the same period with ∂x_next/∂x, ∂x_next/∂u and
  the five parameter derivatives (duals with 12 tangents, one vehicle at a time);
* ``carpool.dynamics.simulate`` one period per vehicle, in a Python loop (what one would
  do without the batch call), for reference;

with the linear and the Fiala tire, and prints the median time per call and the ratio
step_jacobians / step. Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from carpool import dynamics


def _median_s(f, repeats: int) -> float:
    f()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=20)
    args = ap.parse_args()
    n = args.n
    rng = np.random.default_rng(0)
    pose = [rng.uniform(-50, 50, n), rng.uniform(-50, 50, n), rng.uniform(-3, 3, n)]
    x = np.column_stack([*pose, rng.uniform(-0.3, 0.3, n), rng.uniform(-0.3, 0.3, n)])
    u = np.column_stack([rng.uniform(5, 30, n), rng.uniform(-0.05, 0.05, n)])
    vehicle = dynamics.load_vehicle("sedan")
    print(f"N = {n}, dynamic model, sedan, RK4, 1 sub-step, dt = 0.05 s; median of {args.repeats}")
    rows = min(n, 512)
    for tire in ("linear", "fiala"):
        kw = {"tire": tire, "friction": 0.8}

        def plain(kw=kw):
            return dynamics.step("dynamic", vehicle, x, u, 0.05, **kw)

        def jac(kw=kw):
            return dynamics.step_jacobians("dynamic", vehicle, x, u, 0.05, **kw)

        def loop(kw=kw):
            return [dynamics.simulate("dynamic", vehicle, x[i], u[i : i + 1], 0.05, **kw) for i in range(rows)]

        t_step = _median_s(plain, args.repeats)
        t_jac = _median_s(jac, args.repeats)
        t_sim = _median_s(loop, max(3, args.repeats // 4)) * (n / rows)
        print(
            f"  {tire:6s}: step {t_step * 1e3:8.3f} ms   step_jacobians {t_jac * 1e3:8.3f} ms   "
            f"ratio {t_jac / t_step:6.1f}x   simulate loop {t_sim * 1e3:8.1f} ms "
            f"({t_sim / t_jac:.1f}x step_jacobians)"
        )


if __name__ == "__main__":
    main()
