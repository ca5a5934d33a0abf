"""Train PPO (stable-baselines3) on carpool's lane keeping, evaluate it beside the
baseline controllers, and write the model, a results file and a plot.

    python python/examples/train_ppo.py                       # randomized vehicles
    python python/examples/train_ppo.py --no-randomize        # the nominal sedan only
    python python/examples/train_ppo.py --minutes 7 --out out/train/randomized
    python python/examples/train_ppo.py --task carpool/LaneKeepingHard-v0 --minutes 12   # the hard task

``--task`` picks any registered task; ``--no-randomize`` trains on its ``nominal``
split instead of its ``train`` split. For tasks other than LaneKeeping-v0 the final
evaluation is the benchmark's (:func:`carpool.benchmark.evaluate_split`) on each of
``--final-splits``.

Trains on ``carpool/LaneKeeping-v0`` (domain randomization of mass, yaw inertia and
cornering stiffnesses around the sedan) or, with ``--no-randomize``,
``carpool/LaneKeepingNominal-v0``, through :class:`carpool.sb3.CarpoolVecEnv` with
``VecMonitor`` and ``VecNormalize``. Every ``--eval-every`` steps the agent is evaluated
on the nominal sedan (:func:`carpool.evaluate`). At the end it is evaluated, with each
baseline controller (designed for the sedan), on each of ``--vehicles`` with
randomization off: the SUV and the light truck are held out (never trained on).

Writes to ``--out``: ``model.zip``, ``vecnormalize.pkl``, ``results.json``,
``results.md`` (the table) and ``plot.png`` (learning curve; lateral error against
distance of the agent and the LQR on one road).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

import carpool
from carpool.controllers import CONTROLLER_NAMES
from carpool.registration import ENV_IDS

RANDOMIZED_ID = "carpool/LaneKeeping-v0"
NOMINAL_ID = "carpool/LaneKeepingNominal-v0"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default=RANDOMIZED_ID, help=f"task id (default {RANDOMIZED_ID})")
    p.add_argument("--randomize", dest="randomize", action="store_true", default=True,
                   help="train with the task's domain randomization (its train split; default)")
    p.add_argument("--no-randomize", dest="randomize", action="store_false",
                   help="train on the task's nominal split (for LaneKeeping-v0: the nominal sedan, "
                        "as carpool/LaneKeepingNominal-v0)")
    p.add_argument("--final-splits", default="train,nominal,extreme",
                   help="splits of the final evaluation for tasks other than LaneKeeping-v0")
    p.add_argument("--net", default="64,64", help="hidden layer sizes of policy and value nets (default 64,64)")
    p.add_argument("--ent-coef", type=float, default=0.0, help="PPO entropy coefficient (default 0)")
    p.add_argument("--timesteps", type=int, default=3_000_000, help="training steps (upper bound; default 3e6)")
    p.add_argument("--minutes", type=float, default=7.0, help="wall-clock budget of the training, min (default 7)")
    p.add_argument("--num-envs", type=int, default=32, help="parallel envs (default 32)")
    p.add_argument("--n-steps", type=int, default=128, help="PPO rollout length per env (default 128)")
    p.add_argument("--batch-size", type=int, default=1024, help="PPO minibatch (default 1024)")
    p.add_argument("--epochs", type=int, default=5, help="PPO epochs per rollout (default 5)")
    p.add_argument("--lr", type=float, default=3e-4, help="learning rate (default 3e-4)")
    p.add_argument("--seed", type=int, default=0, help="seed of training and evaluation (default 0)")
    p.add_argument("--eval-every", type=int, default=200_000, help="steps between evaluations (default 2e5)")
    p.add_argument("--eval-episodes", type=int, default=16, help="episodes per periodic evaluation (default 16)")
    p.add_argument("--final-episodes", type=int, default=20, help="episodes per final evaluation (default 20)")
    p.add_argument("--vehicles", default="sedan,suv,light_truck", help="final evaluation vehicles")
    p.add_argument("--baselines", default=",".join(CONTROLLER_NAMES), help="baseline controllers to compare")
    p.add_argument("--threads", type=int, default=1, help="engine threads (default 1)")
    p.add_argument("--out", default=None, help="output folder (default out/train_ppo/<randomized|nominal>)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="no plot")
    return p.parse_args(argv)


def eval_env(vehicle: str = "sedan", n: int = 16, threads: int = 1) -> carpool.VectorEnv:
    """A nominal (randomization off) vector env of ``vehicle``, reporting status bits."""
    return carpool.VectorEnv(
        n, seed=0, num_threads=threads, info_keys=("status",), vehicle=vehicle, randomization={"enabled": False}
    )


def train(args: argparse.Namespace, log: Any = print) -> dict[str, Any]:
    """Trains PPO per ``args``; returns model, VecNormalize, history and timing."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from carpool.sb3 import CarpoolVecEnv

    torch.set_num_threads(1)
    split = None if args.randomize else "nominal"
    env_id = args.task if args.randomize or args.task != RANDOMIZED_ID else NOMINAL_ID
    kwargs = {k: v for k, v in ENV_IDS[env_id].items()}
    if env_id != NOMINAL_ID:
        kwargs["split"] = split
    venv = CarpoolVecEnv(args.num_envs, seed=args.seed, num_threads=args.threads, **kwargs)
    venv = VecNormalize(VecMonitor(venv), norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=args.n_steps,
        batch_size=args.batch_size,
        n_epochs=args.epochs,
        learning_rate=args.lr,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=args.ent_coef,
        policy_kwargs=dict(net_arch=[int(h) for h in args.net.split(",")], log_std_init=-1.0),
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    ev = carpool.VectorEnv(min(args.eval_episodes, 16), config=args.task, split="nominal", seed=0,
                           num_threads=args.threads, info_keys=("status",))
    history: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    budget_s = args.minutes * 60.0

    class Periodic(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = 0

        def _evaluate(self) -> None:
            r = carpool.evaluate(self.model, ev, args.eval_episodes, seed=10_000, normalize=venv)
            buf = self.model.ep_info_buffer
            row = {
                "timesteps": int(self.num_timesteps),
                "wall_s": round(time.perf_counter() - t0, 1),
                "eval_mean_return": r.mean_return,
                "eval_lateral_rms_m": r.lateral_rms_m,
                "eval_lane_departure_fraction": r.lane_departure_fraction,
                "train_episode_return": float(np.mean([e["r"] for e in buf])) if buf else None,
            }
            history.append(row)
            log(
                f"[{row['wall_s']:6.0f} s] {row['timesteps']:>9} steps: eval return {r.mean_return:8.1f}, "
                f"lateral RMS {r.lateral_rms_m:.3f} m, departures {r.lane_departure_fraction:.2f}"
            )

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self._evaluate()
                self.next_eval += args.eval_every
            return time.perf_counter() - t0 < budget_s

        def _on_training_end(self) -> None:
            if not history or history[-1]["timesteps"] != self.num_timesteps:
                self._evaluate()

    log(f"training PPO on {env_id}: {args.num_envs} envs, budget {args.minutes} min / {args.timesteps} steps")
    model.learn(args.timesteps, callback=Periodic(), progress_bar=args.progress)
    train_s = time.perf_counter() - t0
    steps = int(model.num_timesteps)
    log(f"trained {steps} steps in {train_s:.0f} s ({steps / train_s:.0f} steps/s)")
    ev.close()
    return {"model": model, "vecnorm": venv, "history": history, "train_s": train_s, "timesteps": steps,
            "env_id": env_id if split is None else f"{env_id} (split {split})"}


def compare(model: Any, vecnorm: Any, vehicles: list[str], baselines: list[str], episodes: int, seed: int,
            threads: int = 1, label: str = "ppo") -> list[dict[str, Any]]:
    """Evaluates the agent and each baseline (designed for the sedan) on each vehicle."""
    rows = []
    for veh in vehicles:
        env = eval_env(veh, min(episodes, 32), threads)
        policies: list[tuple[str, Any, Any]] = []
        if model is not None:
            policies.append((label, model, vecnorm))
        for b in baselines:
            policies.append((b, carpool.controllers.make(b, env, vehicle="sedan"), None))
        for name, pol, norm in policies:
            r = carpool.evaluate(pol, env, episodes, seed=seed, normalize=norm)
            rows.append({"policy": name, "vehicle": veh, **r.to_dict()})
        env.close()
    return rows


def compare_splits(model: Any, vecnorm: Any, task: str, splits: list[str], baselines: list[str], episodes: int,
                   threads: int = 1, label: str = "ppo") -> list[dict[str, Any]]:
    """The benchmark's evaluation (fixed seeds, one episode per env) of the agent and each
    baseline on each split of ``task``; rows keyed like :func:`compare` (``vehicle`` holds
    the split)."""
    from carpool.evaluation.benchmark import evaluate_split

    rows = []
    for split in splits:
        r = evaluate_split(model, task, split, episodes, normalize=vecnorm, num_threads=threads)
        rows.append({"policy": label, "vehicle": split, **r.to_dict()})
        for b in baselines:
            r = evaluate_split(None, task, split, episodes, num_threads=threads,
                               make_policy=lambda env, b=b: carpool.controllers.make(b, env))
            rows.append({"policy": b, "vehicle": split, **r.to_dict()})
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a markdown table."""
    head = ("| policy | vehicle | mean return | lateral RMS (m) | heading RMS (rad) | left lane | episodes |\n"
            "|---|---|---:|---:|---:|---:|---:|\n")
    body = "".join(
        f"| {r['policy']} | {r['vehicle']} | {r['mean_return']:.1f} | {r['lateral_rms_m']:.3f} | "
        f"{r['heading_rms_rad']:.4f} | {r['lane_departure_fraction']:.0%} | {r['episodes']} |\n"
        for r in rows
    )
    return head + body


def plot(path: Path, history: list[dict[str, Any]], trajs: dict[str, dict[str, np.ndarray]], title: str) -> None:
    """Learning curve and lateral error against distance."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 7.5))
    if history:
        t = [h["timesteps"] for h in history]
        a1.plot(t, [h["eval_mean_return"] for h in history], "o-", label="evaluation (nominal sedan)")
        tr = [(h["timesteps"], h["train_episode_return"]) for h in history if h["train_episode_return"] is not None]
        if tr:
            a1.plot(*zip(*tr), "s--", alpha=0.7, label="training episodes")
    a1.set_xlabel("training steps")
    a1.set_ylabel("episode return")
    a1.set_title(title)
    a1.grid(alpha=0.3)
    a1.legend()
    for name, tr in trajs.items():
        a2.plot(tr["distance_m"], tr["e_y_m"], label=name, lw=1.2)
    a2.axhline(1.75, color="k", lw=0.8, ls=":")
    a2.axhline(-1.75, color="k", lw=0.8, ls=":", label="lane edges")
    a2.set_xlabel("distance along the road (m)")
    a2.set_ylabel("lateral error e_y (m)")
    a2.set_title("one road, nominal sedan")
    a2.grid(alpha=0.3)
    a2.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectories(model: Any, vecnorm: Any, seed: int = 7, baseline: str = "lqr") -> dict[str, dict[str, np.ndarray]]:
    """Trajectories of the agent and a baseline on the same road and start."""
    out = {}
    env = eval_env("sedan", 1)
    if model is not None:
        out["PPO"] = carpool.evaluation.trajectory(model, env, seed=seed, normalize=vecnorm)
    out[baseline.upper() if baseline == "lqr" else baseline] = carpool.evaluation.trajectory(
        carpool.controllers.make(baseline, env), env, seed=seed)
    env.close()
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    name = "randomized" if args.randomize else "nominal"
    task_dir = "" if args.task == RANDOMIZED_ID else args.task.split("/")[-1] + "/"
    out = Path(args.out or f"out/train_ppo/{task_dir}{name}")
    out.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    tr = train(args)
    tr["model"].save(out / "model.zip")
    tr["vecnorm"].save(str(out / "vecnormalize.pkl"))
    vehicles = [v for v in args.vehicles.split(",") if v]
    baselines = [b for b in args.baselines.split(",") if b]
    if args.task == RANDOMIZED_ID:
        print(f"evaluating on {vehicles} ({args.final_episodes} episodes each, randomization off)...")
        rows = compare(tr["model"], tr["vecnorm"], vehicles, baselines, args.final_episodes, args.seed + 1000,
                       args.threads, label=f"ppo ({name})")
    else:
        splits = [s for s in args.final_splits.split(",") if s]
        print(f"evaluating on the splits {splits} of {args.task} ({args.final_episodes} episodes each)...")
        rows = compare_splits(tr["model"], tr["vecnorm"], args.task, splits, baselines, args.final_episodes,
                              args.threads, label=f"ppo ({name})")
    md = table(rows)
    print(md)
    results = {
        "env_id": tr["env_id"],
        "randomized": args.randomize,
        "timesteps": tr["timesteps"],
        "train_seconds": round(tr["train_s"], 1),
        "args": vars(args),
        "history": tr["history"],
        "evaluation": rows,
        "command": " ".join([sys.executable, *sys.argv]),
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(
        f"# PPO on {tr['env_id']} ({tr['timesteps']} steps, {tr['train_s']:.0f} s)\n\n{md}")
    if args.plot and args.task == RANDOMIZED_ID:
        plot(out / "plot.png", tr["history"], trajectories(tr["model"], tr["vecnorm"]),
             f"PPO on {tr['env_id']}")
    elif args.plot:
        plot(out / "plot.png", tr["history"], {}, f"PPO on {tr['env_id']}")
    print(f"wrote {out}/model.zip, vecnormalize.pkl, results.json, results.md"
          + (", plot.png" if args.plot else "") + f" ({time.perf_counter() - t_all:.0f} s in all)")
    tr["vecnorm"].close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
