"""Python-side throughput of carpool, against the Rust engine and other vector envs.

    .venv/bin/python benches/bench_python.py [--quick] [--json out.json]

Reports, in one run on one machine:

1. env-steps/s of ``carpool.VectorEnv.step`` (copy=False and copy=True) at
   N in {64, 1024, 4096, 65536}, next to the engine's own figure: the Rust CLI
   (``target/release/carpool bench --json``, when built) and the bare core call
   (``_core.BatchEngine.step`` into preallocated arrays, from Python); the Python
   overhead is 1 - VectorEnv / core.
2. gymnasium's ``SyncVectorEnv`` over ``carpool.LaneKeepingEnv`` (N in {64, 1024},
   stepped for a capped time) and EnvPool's ``Pendulum-v1`` at the same N (when
   ``envpool`` is installed; it is not a project dependency).
3. The cost of SB3's per-env info list: ``CarpoolVecEnv.step`` vs the underlying
   SAME_STEP ``VectorEnv.step`` at N = 4096, µs per step.
4. SB3 PPO training steps/s with ``CarpoolVecEnv`` vs the same PPO settings on a
   trivial constant env with the same spaces: the fraction of training time the
   env costs.

Speed is measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "python"))

import carpool  # noqa: E402
from carpool import _core  # noqa: E402


def timed(step, n_envs: int, min_s: float, min_steps: int = 5, warmup: int = 5) -> float:
    """env-steps/s of calling ``step()`` repeatedly for at least ``min_s`` seconds."""
    for _ in range(warmup):
        step()
    k = 0
    t0 = time.perf_counter()
    while True:
        step()
        k += 1
        dt = time.perf_counter() - t0
        if k >= min_steps and dt >= min_s:
            return k * n_envs / dt


def cli_figure(n: int, min_s: float) -> float | None:
    exe = REPO / "target" / "release" / "carpool"
    if not exe.exists():
        exe = shutil.which("carpool")  # type: ignore[assignment]
        if exe is None:
            return None
    try:
        out = subprocess.run(
            [str(exe), "bench", "--num-envs", str(n), "--steps", "10", "--min-seconds", str(min_s), "--json"],
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        ).stdout
        return float(json.loads(out.strip().splitlines()[-1])["env_steps_per_s"])
    except Exception as e:  # the CLI is optional here
        print(f"  (carpool bench failed: {e})", file=sys.stderr)
        return None


def bench_vector(ns: list[int], min_s: float) -> list[dict]:
    rows = []
    for n in ns:
        core = _core.BatchEngine(n)
        od = len(core.obs_names)
        obs = np.zeros((n, od), np.float32)
        rew = np.zeros(n, np.float32)
        te = np.zeros(n, bool)
        tr = np.zeros(n, bool)
        core.reset(obs, seed=0)
        rng = np.random.default_rng(0)
        a = (0.05 * rng.standard_normal((n, 1))).astype(np.float32)
        env_nc = carpool.VectorEnv(n, seed=0, copy=False)
        env_nc.reset()
        env_c = carpool.VectorEnv(n, seed=0, copy=True)
        env_c.reset()
        # Interleave the measurements (two rounds, best of each) to share the noise.
        res: dict[str, float] = {"core": 0.0, "vector_copy_false": 0.0, "vector_copy_true": 0.0}
        for _ in range(2):
            res["core"] = max(res["core"], timed(lambda: core.step(a, obs, rew, te, tr), n, min_s / 2))
            res["vector_copy_false"] = max(res["vector_copy_false"], timed(lambda: env_nc.step(a), n, min_s / 2))
            res["vector_copy_true"] = max(res["vector_copy_true"], timed(lambda: env_c.step(a), n, min_s / 2))
        cli = cli_figure(n, min_s)
        row = {"num_envs": n, "threads": core.num_threads, "rust_cli": cli, **res}
        row["overhead_copy_false"] = 1.0 - res["vector_copy_false"] / res["core"]
        row["overhead_copy_true"] = 1.0 - res["vector_copy_true"] / res["core"]
        rows.append(row)
        print(
            f"N={n:6d}  rust-cli {cli or float('nan'):12,.0f}  core {res['core']:12,.0f}  "
            f"VectorEnv(copy=False) {res['vector_copy_false']:12,.0f} ({100 * row['overhead_copy_false']:+.1f}%)  "
            f"VectorEnv(copy=True) {res['vector_copy_true']:12,.0f} ({100 * row['overhead_copy_true']:+.1f}%)  "
            "env-steps/s",
            flush=True,
        )
        env_nc.close()
        env_c.close()
        core.close()
    return rows


def bench_sync(ns: list[int], min_s: float) -> list[dict]:
    from gymnasium.vector import SyncVectorEnv

    rows = []
    for n in ns:
        env = SyncVectorEnv([lambda: carpool.LaneKeepingEnv() for _ in range(n)])
        env.reset(seed=0)
        a = np.zeros((n, 1), np.float32)
        sps = timed(lambda: env.step(a), n, min_s, min_steps=3, warmup=1)
        rows.append({"num_envs": n, "sync_vector_env": sps})
        print(f"N={n:6d}  gymnasium SyncVectorEnv(LaneKeepingEnv) {sps:12,.0f} env-steps/s", flush=True)
        env.close()
    return rows


def bench_envpool(ns: list[int], min_s: float) -> list[dict]:
    try:
        import envpool
    except ImportError:
        print("envpool: not installed (pip install envpool), skipped")
        return []
    import warnings

    warnings.filterwarnings("ignore", message=".*precision lowered.*")
    rows = []
    for n in ns:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = envpool.make("Pendulum-v1", env_type="gymnasium", num_envs=n, num_threads=os.cpu_count() or 1)
        env.reset()
        a = np.zeros((n, 1), np.float32)
        sps = timed(lambda: env.step(a), n, min_s)
        rows.append({"num_envs": n, "envpool_pendulum": sps, "envpool_version": envpool.__version__})
        print(f"N={n:6d}  EnvPool {envpool.__version__} Pendulum-v1 {sps:12,.0f} env-steps/s", flush=True)
        env.close()
    return rows


def bench_sb3_infos(n: int, min_s: float) -> dict | None:
    try:
        from carpool.sb3 import CarpoolVecEnv
    except ImportError:
        print("stable-baselines3 not installed: SB3 benchmarks skipped")
        return None
    a = np.zeros((n, 1), np.float32)
    venv = CarpoolVecEnv(n, seed=0)
    venv.reset()
    inner = carpool.VectorEnv(n, seed=0, autoreset_mode="same_step")
    inner.reset()
    t_sb3 = t_vec = 0.0
    for _ in range(3):
        t_vec = max(t_vec, timed(lambda: inner.step(a), n, min_s / 3))
        t_sb3 = max(t_sb3, timed(lambda: (venv.step_async(a), venv.step_wait()), n, min_s / 3))
    us_vec, us_sb3 = n / t_vec * 1e6, n / t_sb3 * 1e6
    row = {"num_envs": n, "vector_step_us": us_vec, "sb3_step_us": us_sb3, "info_list_us": us_sb3 - us_vec}
    print(
        f"SB3 infos at N={n}: VectorEnv(same_step).step {us_vec:.0f} µs, CarpoolVecEnv.step {us_sb3:.0f} µs "
        f"-> the info list and done handling cost {us_sb3 - us_vec:.0f} µs/step "
        f"({100 * (us_sb3 - us_vec) / us_sb3:.1f}% of the step)",
        flush=True,
    )
    return row


def bench_ppo(num_envs: int, total: int) -> dict | None:
    try:
        import torch
        from gymnasium import spaces
        from stable_baselines3 import PPO
        from stable_baselines3.common.vec_env import VecEnv, VecMonitor

        from carpool.sb3 import CarpoolVecEnv
    except ImportError:
        return None
    torch.set_num_threads(1)

    class ConstantVecEnv(VecEnv):
        """Constant observations, zero reward, an episode end every 1000 steps."""

        def __init__(self, n: int, obs_space: spaces.Box, act_space: spaces.Box):
            self.render_mode = None
            super().__init__(n, obs_space, act_space)
            self._obs = np.zeros((n, *obs_space.shape), np.float32)
            self._t = 0

        def reset(self):
            self._t = 0
            return self._obs.copy()

        def step_async(self, actions):
            pass

        def step_wait(self):
            self._t += 1
            done = self._t % 1000 == 0
            infos = [{} for _ in range(self.num_envs)]
            if done:
                for d in infos:
                    d["terminal_observation"] = self._obs[0]
                    d["TimeLimit.truncated"] = True
            return self._obs.copy(), np.zeros(self.num_envs, np.float32), np.full(self.num_envs, done), infos

        def close(self):
            pass

        def get_attr(self, name, indices=None):
            return [getattr(self, name) for _ in self._get_indices(indices)]

        def set_attr(self, name, value, indices=None):
            setattr(self, name, value)

        def env_method(self, name, *args, indices=None, **kw):
            return [None for _ in self._get_indices(indices)]

        def env_is_wrapped(self, cls, indices=None):
            return [False for _ in self._get_indices(indices)]

    settings = dict(n_steps=16, batch_size=256, n_epochs=4, device="cpu", seed=0, verbose=0)
    carpool_env = CarpoolVecEnv(num_envs, seed=0)
    const_env = ConstantVecEnv(num_envs, carpool_env.observation_space, carpool_env.action_space)
    out = {"num_envs": num_envs, "total_timesteps": total, **{k: v for k, v in settings.items() if k != "device"}}
    for name, env in [("carpool", carpool_env), ("constant", const_env)]:
        model = PPO("MlpPolicy", VecMonitor(env), **settings)
        model.learn(num_envs * settings["n_steps"])  # warm-up (torch init)
        t0 = time.perf_counter()
        model.learn(total)
        out[f"{name}_steps_per_s"] = total / (time.perf_counter() - t0)
    t_c, t_k = 1 / out["carpool_steps_per_s"], 1 / out["constant_steps_per_s"]
    out["env_fraction_of_training_time"] = max(0.0, (t_c - t_k) / t_c)
    print(
        f"SB3 PPO (N={num_envs}, n_steps=16, batch 256, 4 epochs, 1 torch thread): "
        f"CarpoolVecEnv {out['carpool_steps_per_s']:,.0f} steps/s, constant env "
        f"{out['constant_steps_per_s']:,.0f} steps/s -> the env costs "
        f"{100 * out['env_fraction_of_training_time']:.1f}% of training time",
        flush=True,
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="shorter timings")
    ap.add_argument("--json", type=Path, help="write all figures to this file")
    ap.add_argument("--no-ppo", action="store_true")
    ap.add_argument("--only", choices=["vector", "sync_vector_env", "envpool", "sb3_infos", "ppo"],
                    help="run just this benchmark")
    args = ap.parse_args()
    min_s = 0.6 if args.quick else 2.0
    print(f"carpool {carpool.__version__}, {os.cpu_count()} CPUs, python {sys.version.split()[0]}", flush=True)
    benches = {
        "vector": lambda: bench_vector([64, 1024, 4096, 65536], min_s),
        "sync_vector_env": lambda: bench_sync([64, 1024], min_s),
        "envpool": lambda: bench_envpool([64, 1024, 4096, 65536], min_s),
        "sb3_infos": lambda: bench_sb3_infos(4096, min_s),
        "ppo": lambda: None if args.no_ppo else bench_ppo(64, 8192 if args.quick else 32768),
    }
    result = {"cpus": os.cpu_count()}
    for name, run in benches.items():
        if args.only in (None, name):
            result[name] = run()
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
