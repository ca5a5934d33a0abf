"""Train the learned agents of carpool/LaneKeepingHard-v0, each with several seeds, run
the benchmark (every split, fixed episodes) on them beside the classical controllers
and the zero policy, and write the leaderboard into docs/.

    python python/examples/leaderboard.py                    # train every seed, then the benchmark
    python python/examples/leaderboard.py --seeds 0 1 2 3 4  # five seeds per agent
    python python/examples/leaderboard.py --reuse            # skip training where a model exists
    python python/examples/leaderboard.py --reuse --no-mpc   # without the MPC baseline

The agents (each trained with every seed of ``--seeds``, default 0 1 2; one seed settles
nothing):

* ``ppo_randomized``: stable-baselines3 PPO on the task's train split, memoryless: 32
  envs × 256 steps per rollout, minibatch 2048, 5 epochs, lr 3e-4, γ 0.99, λ 0.95, a
  64-64 MLP for policy and value, VecNormalize on observations and rewards,
  ``--timesteps`` steps (default 2 M), the last checkpoint;
* ``ppo_nominal``: the same on the nominal split only (no randomization);
* ``ppo_robust``: ``python/examples/train_robust.py``: PPO with observation history, a
  privileged critic, training-only reward weights, checkpoints selected on the validation
  split and held-in train episodes (docs/tasks.md, "A learned agent at the limit");
* ``mpc_student``: the recipe of ``python/examples/distill_mpc.py`` (``make robust``): a
  policy network over the observation and its history, distilled from the MPC by DAgger
  on the train split, the iteration kept selected the same way.

The seeds found in ``--robust-dir`` / ``--distill-dir`` are reused (delete a folder to
train them anew), the missing ones trained.

Each split's row pools an agent's seeds: mean over seeds × episodes with the 95 %
bootstrap interval over seeds × episodes (carpool.evaluation.intervals); a controller's
interval is over episodes.

Writes out/leaderboard/<agent>/seed<N>/ (model, VecNormalize statistics, training
record), out/leaderboard/benchmark/ (results.json, results.md, the plot) and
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
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import distill_mpc  # noqa: E402
import train_ppo  # noqa: E402
import train_robust  # noqa: E402

from carpool.evaluation.benchmark import DEFAULT_POLICIES, markdown_table, plot, run_benchmark, write_results  # noqa: E402

TASK = "carpool/LaneKeepingHard-v0"
ROOT = Path(__file__).resolve().parents[2]
SPLITS = ("train", "nominal", "validation", "extreme")


def train_plain(name: str, randomize: bool, seed: int, run_dir: Path, args: argparse.Namespace) -> dict[str, Any]:
    """One seed of ``ppo_randomized`` / ``ppo_nominal``; returns its training record."""
    targs = train_ppo.parse_args([
        "--task", TASK, "--minutes", str(args.minutes), "--timesteps", str(args.timesteps), "--seed", str(seed),
        "--num-envs", "32", "--n-steps", "256", "--batch-size", "2048", "--epochs", "5",
        "--eval-every", "1000000", "--eval-episodes", "16", "--threads", str(args.threads),
        "--no-progress", *([] if randomize else ["--no-randomize"]),
    ])
    load = [round(x, 2) for x in os.getloadavg()]
    tr = train_ppo.train(targs)
    run_dir.mkdir(parents=True, exist_ok=True)
    tr["model"].save(run_dir / "model.zip")
    tr["vecnorm"].save(str(run_dir / "vecnormalize.pkl"))
    record = {
        "agent": name, "seed": seed, "env": tr["env_id"], "timesteps": tr["timesteps"],
        "train_seconds": round(tr["train_s"], 1), "steps_per_s": round(tr["timesteps"] / tr["train_s"]),
        "checkpoint": "last", "history": tr["history"], "load_average_start": load,
        "load_average_end": [round(x, 2) for x in os.getloadavg()],
    }
    (run_dir / "training.json").write_text(json.dumps(record, indent=2))
    tr["vecnorm"].close()
    return record


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds per agent (default 0 1 2)")
    p.add_argument("--timesteps", type=int, default=2_000_000,
                   help="training steps of each ppo_randomized / ppo_nominal run (default 2e6)")
    p.add_argument("--minutes", type=float, default=10.0,
                   help="wall-clock cap of each of those runs, min (default 10: a loaded machine stops early)")
    p.add_argument("--episodes", type=int, default=256, help="benchmark episodes per split (default 256)")
    p.add_argument("--out", default="out/leaderboard", help="output folder (default out/leaderboard)")
    p.add_argument("--robust-dir", default="out/robust",
                   help="where the ppo_robust recipe's seeds are (default out/robust, as `make robust` writes)")
    p.add_argument("--no-robust", dest="robust", action="store_false", help="leave out ppo_robust")
    p.add_argument("--distill-dir", default="out/distill",
                   help="where the mpc_student recipe's seeds are (default out/distill, as `make robust` writes)")
    p.add_argument("--no-distill", dest="distill", action="store_false", help="leave out mpc_student")
    p.add_argument("--docs", default=str(ROOT / "docs"), help="where leaderboard.md goes (default docs/)")
    p.add_argument("--reuse", action="store_true", help="reuse the ppo_randomized / ppo_nominal models found in --out")
    p.add_argument("--threads", type=int, default=1, help="engine threads (default 1)")
    p.add_argument("--no-mpc", dest="mpc", action="store_false",
                   help="leave out the MPC baseline (carpool.controllers.make('mpc', ...))")
    args = p.parse_args(argv)
    out = Path(args.out)
    t_all = time.perf_counter()
    trained: dict[str, list[dict[str, Any]]] = {}
    models: list[tuple[str, str]] = []
    for name, randomize in (("ppo_randomized", True), ("ppo_nominal", False)):
        for seed in args.seeds:
            run_dir = out / name / f"seed{seed}"
            if args.reuse and (run_dir / "model.zip").is_file():
                record = json.loads((run_dir / "training.json").read_text())
            else:
                record = train_plain(name, randomize, seed, run_dir, args)
            trained.setdefault(name, []).append(record)
            models.append((name, str(run_dir / "model.zip")))
            print(f"{name} seed {seed}: {record['timesteps']} steps in {record['train_seconds']} s")
    if args.robust:
        rdir = Path(args.robust_dir)
        # The recipe's own seeds (`make robust`) are reused where they exist: delete the
        # folder to train them anew.
        train_robust.main(["--out", str(rdir), "--seeds", *map(str, args.seeds), "--threads", str(args.threads),
                           "--no-benchmark", "--reuse"])
        for seed in args.seeds:
            record = json.loads((rdir / f"seed{seed}" / "training.json").read_text())
            trained.setdefault("ppo_robust", []).append(record)
            models.append(("ppo_robust", str(rdir / f"seed{seed}" / "model.zip")))
    if args.distill:
        ddir = Path(args.distill_dir)
        distill_mpc.main(["--out", str(ddir), "--seeds", *map(str, args.seeds), "--no-benchmark", "--reuse"])
        for seed in args.seeds:
            record = json.loads((ddir / f"seed{seed}" / "training.json").read_text())
            trained.setdefault("mpc_student", []).append(record)
            models.append(("mpc_student", str(ddir / f"seed{seed}" / "model.zip")))
    train_s = time.perf_counter() - t_all

    t0 = time.perf_counter()
    policies = (*DEFAULT_POLICIES, "mpc") if args.mpc else DEFAULT_POLICIES
    doc = run_benchmark([TASK], splits=SPLITS, policies=policies, models=models, episodes=args.episodes,
                        num_threads=args.threads)
    bench_s = time.perf_counter() - t0
    bench_dir = out / "benchmark"
    command = "python python/examples/leaderboard.py " + " ".join(sys.argv[1:] if argv is None else argv)
    doc["command"] = command
    doc["training"] = trained
    write_results(doc, bench_dir)
    pngs = plot(doc, bench_dir, title=f"{TASK}: lane departures and return per split, "
                "mean and 95 % bootstrap interval over seeds × episodes")
    docs = Path(args.docs)
    docs.mkdir(parents=True, exist_ok=True)
    shutil.copy(pngs[0], docs / "leaderboard_hard.png")
    load = os.getloadavg()
    lines = [
        "# Leaderboard: carpool/LaneKeepingHard-v0",
        "",
        f"Generated by `{command.strip()}` (also `make leaderboard`) on "
        f"{datetime.date.today().isoformat()}, {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}, "
        f"shared; load average {load[0]:.1f} at the end), carpool {doc['versions']['carpool']}; training "
        + (f"{train_s / 60:.0f} min" if train_s > 60 else "reused from the runs the agents' table times")
        + f", the benchmark {bench_s / 60:.1f} min.",
        "",
        "Protocol: `python -m carpool.benchmark` (docs/tasks.md): per split, "
        f"{args.episodes} episodes, one per env, reset with the split's eval seed; deterministic policies. "
        "Controllers are designed for the task's nominal sedan (`mpc`: `carpool.controllers.make(\"mpc\", env)` "
        "with its defaults, horizon 20 steps). A learned agent is trained with each of its seeds and scored on "
        "the same episodes; its row pools them: the mean over seeds × episodes and, in brackets, the 95 % "
        "bootstrap confidence interval over seeds × episodes (after Agarwal et al. 2021; "
        "`carpool.evaluation.intervals`). A controller's interval is over episodes alone.",
        "",
        "Learned agents (training times on the machine above, which they vary with: each seed's training.json "
        "records the load average at its start and end; docs/tasks.md, \"A learned agent at the limit\", has "
        "every attempt):",
        "",
        "| agent | trained on | seeds | steps per seed | training time per seed | checkpoint |",
        "|---|---|---|---:|---:|---|",
    ]
    for name, recs in trained.items():
        r0 = recs[0]
        hist = (r0.get("overrides") or {}).get("observation.history_steps")
        if r0.get("env"):
            env = ("nominal split" if "nominal" in r0["env"] else "train split") + "; memoryless"
        elif r0.get("teacher"):
            env = f"train split; history {hist}; DAgger student of the MPC"
        else:
            shaping = ", ".join(f"{k.split('.')[-1]} {v:g}" for k, v in (r0.get("reward_shaping") or {}).items())
            env = (f"train split; history {hist}; privileged critic; training reward weights "
                   f"{shaping or 'of the task'}")
        steps = sorted({r["timesteps"] for r in recs})
        secs = [r["train_seconds"] for r in recs]
        step_text = f"{steps[0]:,}" if len(steps) == 1 else f"{steps[0]:,}–{steps[-1]:,}"
        if r0.get("teacher"):
            ckpt = "best DAgger iteration by validation + train (" + ", ".join(
                str(r["kept"]["iteration"]) for r in recs) + f" of {r0['args']['iterations']})"
        elif "kept" in r0:
            kept = sorted(r["kept"]["timesteps"] for r in recs)
            ckpt = f"best by validation + train, at {kept[0] / 1e6:.2f}–{kept[-1] / 1e6:.2f} M steps"
        else:
            ckpt = "last"
        lines.append(f"| {name} | {env} | {', '.join(str(r['seed']) for r in recs)} | {step_text} | "
                     f"{min(secs):.0f}–{max(secs):.0f} s | {ckpt} |")
    lines += ["", markdown_table(doc), "",
              "![departures and return per split, with 95 % intervals](leaderboard_hard.png)", ""]
    (docs / "leaderboard.md").write_text("\n".join(lines))
    print(markdown_table(doc))
    print(f"wrote {docs / 'leaderboard.md'} ({(time.perf_counter() - t_all) / 60:.1f} min in all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
