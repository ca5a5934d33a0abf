"""Teacher–student distillation of the MPC into a policy network (DAgger), on
carpool/LaneKeepingHard-v0's train split, checkpoints selected on the validation split
and held-in train episodes; then each split scored by the benchmark.

    python python/examples/distill_mpc.py                    # 3 seeds
    python python/examples/distill_mpc.py --seeds 0 --iterations 4 --out out/distill

The teacher is ``carpool.controllers.make("mpc", env)`` (nominal model, no privileged
information); the student a 64-64 MLP over the observation with its history
(``observation.history_steps``), saved as a plain SB3 ``PPO`` ``MlpPolicy`` (its mean
action; the value head unused) with its observation normalization, so the benchmark
scores it like any model. DAgger (Ross et al. 2011): iteration 0 rolls out the teacher,
every later one the student (each env follows the teacher with probability ``beta``
= 0.5^iteration), the teacher labels every visited state, the student is fitted to
all labels so far (mean-squared error of its mean action), and scored after each
iteration; the best score is kept (validation and train episodes of seed 5100, fewest
departures averaged, ties by return).

Writes ``--out``/seed<N>/{model.zip, vecnormalize.pkl, task_overrides.json,
training.json} and ``--out``/benchmark/.
"""

from __future__ import annotations

import argparse
import copy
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_robust  # noqa: E402

TASK = train_robust.TASK


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--history", type=int, default=8, help="observation.history_steps (default 8)")
    p.add_argument("--num-envs", type=int, default=128, help="envs rolled out per iteration (default 128)")
    p.add_argument("--rollout-steps", type=int, default=600, help="steps per iteration (default 600)")
    p.add_argument("--iterations", type=int, default=6, help="DAgger iterations (default 6)")
    p.add_argument("--epochs", type=int, default=15, help="passes over the labels per fit (default 15)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--net", default="64,64")
    p.add_argument("--eval-episodes", type=int, default=256)
    p.add_argument("--episodes", type=int, default=256, help="benchmark episodes per split")
    p.add_argument("--splits", nargs="+", default=["train", "nominal", "validation", "extreme"])
    p.add_argument("--out", default="out/distill")
    p.add_argument("--name", default="mpc_student")
    p.add_argument("--reuse", action="store_true")
    p.add_argument("--no-benchmark", dest="benchmark", action="store_false")
    return p.parse_args(argv)


def distill_seed(args: argparse.Namespace, seed: int, run_dir: Path, log: Any = print) -> dict[str, Any]:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    from carpool.evaluation.benchmark import evaluate_split, save_task_overrides
    from carpool.sb3 import CarpoolVecEnv

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    overrides = train_robust.overrides_of(args)
    t0 = time.perf_counter()
    load = [round(x, 2) for x in os.getloadavg()]
    env = carpool.VectorEnv(args.num_envs, config=TASK, num_threads=1, **overrides)
    teacher = carpool.controllers.make("mpc", env)
    one = CarpoolVecEnv(1, config=TASK, num_threads=1, **overrides)
    net = [int(h) for h in args.net.split(",")]
    student = PPO("MlpPolicy", one, n_steps=8, batch_size=8, device="cpu", seed=seed,
                  policy_kwargs=dict(net_arch=net, log_std_init=-1.0))
    policy = student.policy
    params = [p for n, p in policy.named_parameters() if n.startswith(("mlp_extractor.policy_net", "action_net"))]
    opt = torch.optim.Adam(params, lr=args.lr)
    norm = VecNormalize(one, norm_obs=True, norm_reward=False, clip_obs=10.0)
    norm.training = False
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []

    # The student as the benchmark scores it: normalized, deterministic, clipped.
    student_act = carpool.evaluation.as_policy(student, norm)

    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {}
    for it in range(args.iterations):
        beta = 0.5**it
        obs, _ = env.reset(seed=seed * 1000 + it)
        teacher.reset()
        for _ in range(args.rollout_steps):
            label = np.asarray(teacher(obs), np.float32)
            xs.append(obs.copy())
            ys.append(label)
            if it == 0:
                a = label
            else:
                mine = student_act(obs)
                follow = rng.random(len(obs)) < beta
                a = np.where(follow[:, None], label, mine).astype(np.float32)
            obs, *_ = env.step(a)
        x = np.concatenate(xs)
        y = np.clip(np.concatenate(ys), -1.0, 1.0)
        if it == 0:
            rms = RunningMeanStd(shape=(x.shape[1],))
            rms.update(x.astype(np.float64))
            norm.obs_rms = rms
        xt = torch.as_tensor(norm.normalize_obs(x), dtype=torch.float32)
        yt = torch.as_tensor(y, dtype=torch.float32)
        for _ in range(args.epochs):
            perm = torch.randperm(len(xt))
            for k in range(0, len(xt), 4096):
                idx = perm[k:k + 4096]
                mean = policy.get_distribution(xt[idx]).distribution.mean
                loss = torch.mean((mean - yt[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
        row: dict[str, Any] = {"iteration": it, "labels": len(x), "loss": float(loss.item()), "beta": beta,
                               "wall_s": round(time.perf_counter() - t0, 1)}
        deps, rets = [], []
        r = evaluate_split(student_act, TASK, "validation", args.eval_episodes, num_threads=1, overrides=overrides)
        deps.append(r.lane_departure_fraction)
        rets.append(r.mean_return)
        row["validation_departures"], row["validation_return"] = r.lane_departure_fraction, r.mean_return
        tenv = carpool.VectorEnv(args.eval_episodes, config=TASK, num_threads=1, info_keys=("status",), **overrides)
        r = carpool.evaluate(student_act, tenv, args.eval_episodes, seed=train_robust.TRAIN_SELECTION_SEED)
        tenv.close()
        deps.append(r.lane_departure_fraction)
        rets.append(r.mean_return)
        row["train_departures"], row["train_return"] = r.lane_departure_fraction, r.mean_return
        history.append(row)
        key = (float(np.mean(deps)), -float(np.sum(rets)))
        improved = not best or key < best["key"]
        if improved:
            best.update(key=key, row=row, state=copy.deepcopy(policy.state_dict()))
        log(f"  seed {seed} [{row['wall_s']:6.0f} s] iteration {it}: {len(x)} labels, loss {row['loss']:.2e}, "
            f"validation departures {row['validation_departures']:.1%}, train {row['train_departures']:.1%}"
            + (" *" if improved else ""))
    policy.load_state_dict(best["state"])
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "model.zip"
    student.save(path)
    norm.save(str(run_dir / "vecnormalize.pkl"))
    save_task_overrides(path, overrides)
    train_s = time.perf_counter() - t0
    record = {"seed": seed, "task": TASK, "split": "train", "overrides": overrides, "teacher": "mpc",
              "timesteps": int(args.iterations * args.rollout_steps * args.num_envs),
              "train_seconds": round(train_s, 1),
              "kept": {"timesteps": best["row"]["labels"], **best["row"]}, "history": history,
              "load_average_start": load, "load_average_end": [round(x, 2) for x in os.getloadavg()],
              "args": {k: v for k, v in vars(args).items() if k not in ("seeds", "reuse")}}
    (run_dir / "training.json").write_text(json.dumps(record, indent=2))
    log(f"seed {seed}: {record['timesteps']} env steps in {train_s:.0f} s; kept iteration {best['row']['iteration']}")
    env.close()
    one.close()
    return record


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    t_all = time.perf_counter()
    models, records = [], []
    for seed in args.seeds:
        run_dir = out / f"seed{seed}"
        if not (args.reuse and (run_dir / "model.zip").is_file()):
            distill_seed(args, seed, run_dir)
        records.append(json.loads((run_dir / "training.json").read_text()))
        models.append((args.name, str(run_dir / "model.zip")))
    if not args.benchmark:
        return 0
    from carpool.evaluation.benchmark import markdown_table, run_benchmark, write_results

    doc = run_benchmark([TASK], splits=args.splits, policies=(), models=models, episodes=args.episodes,
                        num_threads=1, progress=False)
    doc["training"] = {args.name: records}
    write_results(doc, out / "benchmark")
    print(markdown_table(doc))
    print(f"wrote {out} ({time.perf_counter() - t_all:.0f} s in all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
