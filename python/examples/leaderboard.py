"""Train PPO on carpool/LaneKeepingHard-v0 with and without domain randomization, then
run the benchmark (every split, fixed seeds) on both agents beside the classical
controllers and the zero policy, and write the leaderboard into docs/.

    python python/examples/leaderboard.py                    # both trainings, then the benchmark
    python python/examples/leaderboard.py --timesteps 4000000 --episodes 256
    python python/examples/leaderboard.py --reuse            # skip training where a model exists
    python python/examples/leaderboard.py --reuse --no-mpc   # without the MPC baseline (saves ~5 min)

The recipe (one run each, on the 2-core CI-sized machine): PPO from stable-baselines3,
32 envs × 256 steps per rollout, minibatch 2048, 5 epochs, lr 3e-4, γ 0.99, λ 0.95, a
64-64 MLP for policy and value, VecNormalize on observations and rewards, `--timesteps`
of training (default 4 M: 184 s and 168 s on 2 idle cores, 2026-12-18) capped at `--minutes` (default 14).
"randomized" trains on the task's train split, "nominal" on its
nominal split (no randomization: the sedan at 20 m/s on μ = 0.75). Both are then
evaluated on train, nominal and extreme by :mod:`carpool.benchmark`.

Writes out/leaderboard/{randomized,nominal}/ (model, VecNormalize statistics,
training history), out/leaderboard/benchmark/ (results.json, results.md, the plot) and
docs/leaderboard.md with the plot docs/leaderboard_hard.png.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import train_ppo  # noqa: E402

from carpool.evaluation.benchmark import DEFAULT_POLICIES, markdown_table, plot, run_benchmark  # noqa: E402

TASK = "carpool/LaneKeepingHard-v0"
ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--timesteps", type=int, default=4_000_000,
                   help="training steps of each run (default 4e6; the same count on any machine)")
    p.add_argument("--minutes", type=float, default=14.0,
                   help="wall-clock cap of each run, min (default 14: a loaded machine stops early, and says so)")
    p.add_argument("--episodes", type=int, default=256, help="benchmark episodes per split (default 256)")
    p.add_argument("--out", default="out/leaderboard", help="output folder (default out/leaderboard)")
    p.add_argument("--docs", default=str(ROOT / "docs"), help="where leaderboard.md goes (default docs/)")
    p.add_argument("--reuse", action="store_true", help="reuse trained models found in --out")
    p.add_argument("--threads", type=int, default=1, help="engine threads (default 1)")
    p.add_argument("--no-mpc", dest="mpc", action="store_false",
                   help="leave out the MPC baseline (carpool.mpc: ~5 min of the benchmark on 2 cores)")
    args = p.parse_args(argv)
    out = Path(args.out)
    trained = {}
    for name, randomize in (("randomized", True), ("nominal", False)):
        run_dir = out / name
        if args.reuse and (run_dir / "model.zip").is_file():
            summary = json.loads((run_dir / "training.json").read_text())
        else:
            targs = train_ppo.parse_args([
                "--task", TASK, "--minutes", str(args.minutes), "--timesteps", str(args.timesteps),
                "--num-envs", "32", "--n-steps", "256", "--batch-size", "2048", "--epochs", "5",
                "--eval-every", "1000000", "--eval-episodes", "16", "--threads", str(args.threads),
                "--no-progress", *([] if randomize else ["--no-randomize"]),
            ])
            tr = train_ppo.train(targs)
            run_dir.mkdir(parents=True, exist_ok=True)
            tr["model"].save(run_dir / "model.zip")
            tr["vecnorm"].save(str(run_dir / "vecnormalize.pkl"))
            summary = {
                "env": tr["env_id"],
                "timesteps": tr["timesteps"],
                "train_seconds": round(tr["train_s"], 1),
                "steps_per_s": round(tr["timesteps"] / tr["train_s"]),
                "history": tr["history"],
            }
            (run_dir / "training.json").write_text(json.dumps(summary, indent=2))
            tr["vecnorm"].close()
        trained[name] = summary
        print(f"{name}: {summary['timesteps']} steps in {summary['train_seconds']} s")

    t0 = time.perf_counter()
    models = [(f"ppo_{name}", str(out / name / "model.zip")) for name in trained]
    policies = (*DEFAULT_POLICIES, "mpc") if args.mpc else DEFAULT_POLICIES
    doc = run_benchmark([TASK], policies=policies, models=models, episodes=args.episodes, num_threads=args.threads)
    bench_dir = out / "benchmark"
    bench_dir.mkdir(parents=True, exist_ok=True)
    command = "python python/examples/leaderboard.py " + " ".join(sys.argv[1:] if argv is None else argv)
    doc["command"] = command
    doc["training"] = trained
    (bench_dir / "results.json").write_text(json.dumps(doc, indent=2))
    (bench_dir / "results.md").write_text(markdown_table(doc))
    pngs = plot(doc, bench_dir)
    docs = Path(args.docs)
    docs.mkdir(parents=True, exist_ok=True)
    shutil.copy(pngs[0], docs / "leaderboard_hard.png")
    lines = [
        "# Leaderboard: carpool/LaneKeepingHard-v0",
        "",
        f"Generated by `{command.strip()}` (also `make leaderboard`) on "
        f"{datetime.date.today().isoformat()}, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
        f"carpool {doc['versions']['carpool']}; the benchmark took {time.perf_counter() - t0:.0f} s.",
        "",
        "Protocol: `python -m carpool.benchmark` (docs/tasks.md): per split, "
        f"{args.episodes} episodes, one per env, reset with the split's eval seed; deterministic policies. "
        "Controllers are designed for the task's nominal sedan (`mpc`: the iLQR MPC of carpool.mpc with its "
        "defaults, horizon 20 steps, 1 iteration per step); `ppo_randomized` trained on the train split, "
        "`ppo_nominal` on the nominal split only.",
        "",
        "| agent | trained on | steps | training time | steps/s |",
        "|---|---|---:|---:|---:|",
    ]
    for name, s in trained.items():
        lines.append(f"| ppo_{name} | {s['env']} | {s['timesteps']:,} | {s['train_seconds']:.0f} s | {s['steps_per_s']:,} |")
    lines += ["", markdown_table(doc), "", "![departures and lateral RMS per split](leaderboard_hard.png)", ""]
    (docs / "leaderboard.md").write_text("\n".join(lines))
    print(markdown_table(doc))
    print(f"wrote {docs / 'leaderboard.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
