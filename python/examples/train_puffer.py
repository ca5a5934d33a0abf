"""Train PPO with PufferLib's own trainer on carpool's lane keeping, then stable-baselines3
PPO with the same network size for the same wall-clock budget, and compare steps/s.

    python python/examples/train_puffer.py                        # 90 s each, 32 envs
    python python/examples/train_puffer.py --seconds 60 --no-sb3  # PufferLib only
    python python/examples/train_puffer.py --backend multiprocessing --workers 2

Needs PufferLib 3.0 (``bash scripts/install_pufferlib.sh .venv/bin/python``, or ``make
puffer``; ``docs/puffer.md``). The env is :class:`carpool.puffer.CarpoolPufferEnv`
(``--backend native``: one env in this process, the engine writing into PufferLib's
buffers; ``serial`` / ``multiprocessing``: ``pufferlib.vector``, ``--workers`` envs or
processes with their own env-index ranges). The trainer is ``pufferlib.pufferl.PuffeRL``
with :func:`carpool.puffer.train_config` (PufferLib's defaults, on the CPU, Adam) and the
hyperparameters both runs share set alike: rollout ``--horizon`` steps per env,
``--minibatch``, ``--epochs``, ``--lr``, gamma 0.99, GAE lambda 0.95, clip 0.2, value
coefficient 0.5, gradient norm 0.5, no entropy bonus. The rest is each library's own:
PufferLib clips rewards to [-1, 1], samples minibatches by advantage (prio_alpha) and
corrects with V-trace, and has no observation normalization, so its env normalizes
observations by their natural scales (``observation.normalize``); SB3 runs as
``train_ppo.py`` does (``VecNormalize``). Policy and value: separate tanh MLPs of
``--net`` (SB3's ``MlpPolicy`` with ``net_arch``; :func:`carpool.puffer.mlp_policy`), the
same parameter count.

Steps/s are env-steps (agent steps) per wall-clock second of each training run, rollout
and learning together, one torch thread each. At the end both policies (deterministic)
are evaluated on the nominal sedan (:func:`carpool.evaluate`). Writes
``--out``/results.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

import carpool

TASK = "carpool/LaneKeeping-v0"
NORMALIZE = {"observation.normalize": True}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=90.0, help="training budget of each library, s (default 90)")
    p.add_argument("--num-envs", type=int, default=32, help="parallel envs (default 32)")
    p.add_argument("--horizon", type=int, default=128, help="rollout steps per env per update (default 128)")
    p.add_argument("--minibatch", type=int, default=1024, help="minibatch (default 1024)")
    p.add_argument("--epochs", type=int, default=5, help="epochs per rollout (default 5)")
    p.add_argument("--lr", type=float, default=3e-4, help="learning rate (default 3e-4)")
    p.add_argument("--net", default="64,64", help="hidden layers of policy and value (default 64,64)")
    p.add_argument("--backend", default="native", choices=["native", "serial", "multiprocessing"])
    p.add_argument("--workers", type=int, default=1, help="PufferLib envs / processes (default 1)")
    p.add_argument("--threads", type=int, default=1, help="engine threads per PufferLib env (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-episodes", type=int, default=16)
    p.add_argument("--no-sb3", dest="sb3", action="store_false", help="skip the SB3 run")
    p.add_argument("--dashboard", action="store_true", help="show PufferLib's dashboard")
    p.add_argument("--out", default="out/train_puffer", help="output folder (default out/train_puffer)")
    return p.parse_args(argv)


def train_puffer(args: argparse.Namespace, net: tuple[int, ...]) -> dict[str, Any]:
    """PufferLib's trainer for ``args.seconds``; returns its policy and figures."""
    import torch

    import carpool.puffer

    # PufferLib's modules through carpool.puffer, which undoes the side effects of their
    # imports (a `resources` symlink in the cwd, warnings filters, os._exit on Ctrl+C).
    pufferl = carpool.puffer.import_pufferl()

    torch.set_num_threads(1)
    torch.manual_seed(args.seed)
    vecenv = carpool.puffer.make_vecenv(
        args.num_envs,
        args.workers,
        TASK,
        backend=args.backend,
        num_threads=args.threads,
        seed=args.seed,
        **NORMALIZE,
    )
    policy = carpool.puffer.mlp_policy(vecenv, hidden=net, log_std_init=-1.0)
    config = carpool.puffer.train_config(
        total_timesteps=10**12,
        bptt_horizon=args.horizon,
        minibatch_size=args.minibatch,
        update_epochs=args.epochs,
        learning_rate=args.lr,
        gamma=0.99,
        gae_lambda=0.95,
        clip_coef=0.2,
        vf_coef=0.5,
        max_grad_norm=0.5,
        ent_coef=0.0,
        anneal_lr=False,
        seed=args.seed,
        data_dir=str(Path(args.out) / "puffer"),
        checkpoint_interval=10**9,
    )

    class Trainer(pufferl.PuffeRL):  # type: ignore[misc]
        def print_dashboard(self, *a: Any, **k: Any) -> None:
            if args.dashboard:
                super().print_dashboard(*a, **k)

    returns: list[float] = []
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*CUDA is not available.*")  # autocast(device_type="cuda")
        trainer = Trainer(config, vecenv, policy)
        t0 = time.perf_counter()
        next_log = 10.0
        while time.perf_counter() - t0 < args.seconds:
            stats = trainer.evaluate()
            returns = list(stats.get("episode_return", [])) or returns
            trainer.train()
            elapsed = time.perf_counter() - t0
            if elapsed >= next_log:
                print(
                    f"  pufferl [{elapsed:5.0f} s] {trainer.global_step:>8} steps, "
                    f"{trainer.global_step / elapsed:7.0f} steps/s, episode return {np.mean(returns):8.1f}"
                )
                next_log += 10.0
        train_s = time.perf_counter() - t0
        trainer.utilization.stop()
        vecenv.close()
    steps = int(trainer.global_step)
    return {
        "policy": policy,
        "steps": steps,
        "train_s": train_s,
        "steps_per_s": steps / train_s,
        "train_episode_return": float(np.mean(returns)) if returns else None,
        "params": sum(p.numel() for p in policy.parameters()),
    }


def train_sb3(args: argparse.Namespace, net: tuple[int, ...]) -> dict[str, Any]:
    """SB3 PPO as train_ppo.py runs it, with the shared hyperparameters, for ``args.seconds``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from carpool.sb3 import CarpoolVecEnv

    torch.set_num_threads(1)
    venv = VecNormalize(
        VecMonitor(CarpoolVecEnv(args.num_envs, TASK, seed=args.seed, num_threads=args.threads)),
        norm_obs=True,
        norm_reward=True,
        clip_obs=10.0,
        gamma=0.99,
    )
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.horizon,
        batch_size=args.minibatch,
        n_epochs=args.epochs,
        learning_rate=args.lr,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs=dict(net_arch=list(net), log_std_init=-1.0),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()

    class Budget(BaseCallback):  # type: ignore[misc]
        next_log = 10.0

        def _on_step(self) -> bool:
            elapsed = time.perf_counter() - t0
            if elapsed >= self.next_log:
                buf = self.model.ep_info_buffer
                ret = np.mean([e["r"] for e in buf]) if buf else float("nan")
                print(
                    f"  sb3     [{elapsed:5.0f} s] {self.num_timesteps:>8} steps, "
                    f"{self.num_timesteps / elapsed:7.0f} steps/s, episode return {ret:8.1f}"
                )
                self.next_log += 10.0
            return elapsed < args.seconds

    model.learn(10**12, callback=Budget())
    train_s = time.perf_counter() - t0
    buf = model.ep_info_buffer
    steps = int(model.num_timesteps)
    return {
        "model": model,
        "vecnorm": venv,
        "steps": steps,
        "train_s": train_s,
        "steps_per_s": steps / train_s,
        "train_episode_return": float(np.mean([e["r"] for e in buf])) if buf else None,
        "params": sum(p.numel() for p in model.policy.parameters()),
    }


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    net = tuple(int(h) for h in args.net.split(","))
    Path(args.out).mkdir(parents=True, exist_ok=True)
    print(
        f"PufferLib trainer on {TASK}: {args.num_envs} envs ({args.backend}, {args.workers} worker(s)), "
        f"net {list(net)}, {args.seconds:.0f} s"
    )
    puffer = train_puffer(args, net)
    runs = {"pufferlib": puffer}
    if args.sb3:
        print(f"SB3 PPO on {TASK}: {args.num_envs} envs, net {list(net)}, {args.seconds:.0f} s")
        runs["sb3"] = train_sb3(args, net)

    import torch

    pol = puffer["policy"]

    def puffer_act(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            dist, _ = pol.forward_eval(torch.as_tensor(obs))
            return np.clip(dist.mean.numpy(), -1.0, 1.0).astype(np.float32)

    n = min(args.eval_episodes, 16)
    env = carpool.VectorEnv(n, config=TASK, split="nominal", seed=0, info_keys=("status",), **NORMALIZE)
    puffer["eval"] = carpool.evaluate(puffer_act, env, args.eval_episodes, seed=10_000).to_dict()
    env.close()
    if "sb3" in runs:
        env = carpool.VectorEnv(n, config=TASK, split="nominal", seed=0, info_keys=("status",))
        sb3 = runs["sb3"]
        sb3["eval"] = carpool.evaluate(
            sb3["model"], env, args.eval_episodes, seed=10_000, normalize=sb3["vecnorm"]
        ).to_dict()
        env.close()

    print(
        f"\n{'trainer':<10} {'params':>7} {'steps':>9} {'s':>6} {'steps/s':>9} {'train return':>13} "
        f"{'eval return':>12} {'eval lat. RMS m':>16}"
    )
    results = {}
    for name, r in runs.items():
        ev = r["eval"]
        ret = r["train_episode_return"]
        print(
            f"{name:<10} {r['params']:>7} {r['steps']:>9} {r['train_s']:>6.0f} {r['steps_per_s']:>9.0f} "
            f"{ret if ret is not None else float('nan'):>13.1f} {ev['mean_return']:>12.1f} "
            f"{ev['lateral_rms_m']:>16.3f}"
        )
        results[name] = {k: v for k, v in r.items() if k not in ("policy", "model", "vecnorm")}
        results[name]["eval"] = {
            k: ev[k] for k in ("mean_return", "lateral_rms_m", "lane_departure_fraction", "mean_length")
        }
    if "sb3" in runs:
        print(f"PufferLib / SB3 steps/s: {puffer['steps_per_s'] / runs['sb3']['steps_per_s']:.2f}")
    results["args"] = vars(args)
    path = Path(args.out) / "results.json"
    path.write_text(json.dumps(results, indent=2))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
