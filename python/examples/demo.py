"""carpool's demo (``make demo``): the benchmark at a glance. Train an agent briefly on
carpool/LaneKeepingHard-v0's train split (the recipe of ``make robust``, a DAgger student
of the MPC, ``distill_mpc.py``, on a short budget: one seed, 128 envs, 4 iterations of 300
steps; ``--agent ppo``: PPO of ``train_robust.py`` instead), score it beside the zero
policy and the classical controllers (LQR, Stanley, pure pursuit, MPC) on every split,
and write to ``out/demo/``:

* ``benchmark.png``: lane departures and return per policy and split, with 95 %
  bootstrap intervals (the separation on the held-out ``extreme`` split);
* ``extreme.mp4``: one ``extreme`` episode driven by LQR, MPC and the agent side by side,
  each tile labelled with the policy, μ, the speed and the share of grip in use; the
  episode is the first of the benchmark's in which LQR leaves the lane and the agent
  keeps it (else MPC keeps it, else the first), chosen to show the difference, not a
  typical one (``benchmark.png`` is the typical);
* ``fleet.mp4``: the agent driving 16 randomized vehicles of the train split;
* ``results.json`` / ``results.md``: every figure, and the engine's throughput.

    python python/examples/demo.py [--agent student|ppo] [--episodes 64] [--out out/demo]

The single-vehicle video and the LaneKeeping-v0 table of earlier demos are gone: the
benchmark figure and the side-by-side extreme episode show what they showed (an agent
beside the controllers on held-out vehicles), on the task that separates them.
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
import distill_mpc  # noqa: E402
import train_robust  # noqa: E402

TASK = "carpool/LaneKeepingHard-v0"
CONTROLLERS = ("zero", "lqr", "stanley", "pure_pursuit", "mpc")


def throughput(num_envs: int = 4096, steps: int = 200) -> dict[str, float]:
    """Steps per second of a VectorEnv (no copies) with zero actions and under the LQR."""
    env = carpool.VectorEnv(num_envs, seed=0, copy=False)
    env.reset(seed=0)
    zeros = np.zeros((num_envs, 1), np.float32)
    for _ in range(10):
        env.step(zeros)
    t = time.perf_counter()
    for _ in range(steps):
        env.step(zeros)
    bare = num_envs * steps / (time.perf_counter() - t)
    lqr = carpool.controllers.make("lqr", env)
    obs, _ = env.reset(seed=1)
    act = np.zeros((num_envs, 1), np.float32)
    t = time.perf_counter()
    for _ in range(steps):
        lqr.core.act(obs, act)
        obs, *_ = env.step(act)
    controlled = num_envs * steps / (time.perf_counter() - t)
    out = {"num_envs": num_envs, "num_threads": env.num_threads, "env_steps_per_s": bare,
           "env_plus_lqr_steps_per_s": controlled}
    env.close()
    return out


def write_video(frames: list[np.ndarray], fps: int, path: Path) -> Path:
    """`frames` as an mp4 at `path` (a gif beside it if mp4 fails); returns the file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        from moviepy import ImageSequenceClip

        ImageSequenceClip(frames, fps=fps).write_videofile(str(path), codec="libx264", logger=None)
        return path
    except Exception as e:  # no ffmpeg, or an old moviepy
        from PIL import Image

        gif = path.with_suffix(".gif")
        print(f"mp4 failed ({e}); writing {gif}")
        imgs = [Image.fromarray(f) for f in frames[::2]]
        imgs[0].save(gif, save_all=True, append_images=imgs[1:], duration=int(2000 / fps), loop=0)
        return gif


def _font() -> Any:
    """DejaVu Sans (matplotlib ships it; it has μ), else Pillow's default font."""
    from PIL import ImageFont

    try:
        from matplotlib import font_manager

        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), 15)
    except Exception:  # noqa: BLE001 -- any failure: the default font will do
        return ImageFont.load_default()


def _label(frame: np.ndarray, lines: list[str], alert: str | None = None) -> np.ndarray:
    """``frame`` with ``lines`` drawn on a dark band at the top (and ``alert`` in red)."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    font = _font()
    band = 8 + 18 * len(lines)
    draw.rectangle([0, 0, img.width, band], fill=(20, 20, 20))
    for k, text in enumerate(lines):
        draw.text((6, 4 + 18 * k), text, fill=(255, 255, 255) if k == 0 else (200, 220, 255), font=font)
    if alert:
        draw.rectangle([0, img.height - 28, img.width, img.height], fill=(170, 20, 20))
        draw.text((6, img.height - 24), alert, fill=(255, 255, 255), font=font)
    return np.asarray(img)


def side_by_side(drivers: list[tuple[str, Any, Any, dict[str, Any]]], episode: int, path: Path,
                 size: int = 320, max_steps: int = 600) -> tuple[Path, dict[str, int | None]]:
    """The ``extreme`` split's benchmark episode ``episode`` (the stream (eval_seed,
    episode)) driven by each of ``drivers`` — ``(label, make_policy(env), normalization,
    overrides)`` — in a row of labelled tiles; a tile freezes, marked, when its car leaves
    the lane. Returns the video and each driver's departure step (None: stayed in)."""
    from carpool.evaluation import as_policy

    envs, acts = [], []
    for _label_text, make_policy, norm, overrides in drivers:
        env = carpool.VectorEnv(1, config=TASK, split="extreme", env_index_offset=episode, num_threads=1,
                                render_mode="rgb_array", render_size=(size, size), render_view_m=45.0, **overrides)
        envs.append(env)
        acts.append(as_policy(make_policy(env), norm))
    seed = envs[0].splits["extreme"]["eval_seed"]
    obs = [env.reset(seed=seed)[0] for env in envs]
    frozen: list[np.ndarray | None] = [None] * len(envs)
    left: dict[str, int | None] = {d[0]: None for d in drivers}
    frames = []
    for step in range(max_steps + 1):
        tiles = []
        for k, (env, (label, *_)) in enumerate(zip(envs, drivers, strict=True)):
            if frozen[k] is not None:
                tiles.append(frozen[k])
                continue
            p = env.get_params()
            d = env.get_diagnostics()
            grip = max(float(d["front_utilization"][0]), float(d["rear_utilization"][0]))
            lines = [label, f"μ {p['friction'][0]:.2f}   {p['speed_mps'][0]:.1f} m/s",
                     f"grip in use {grip:4.0%}   t {step * env.dt_s:4.1f} s"]
            tiles.append(_label(env.render(0), lines))
        frames.append(np.concatenate(tiles, axis=1))
        if step == max_steps or all(f is not None for f in frozen):
            break
        for k, env in enumerate(envs):
            if frozen[k] is not None:
                continue
            a = np.asarray(acts[k](obs[k]), np.float32).reshape(1, -1)
            obs[k], _, term, trunc, _ = env.step(a)
            if term[0] or trunc[0]:
                label = drivers[k][0]
                last = frames[-1][:, k * size:(k + 1) * size]
                if term[0]:
                    left[label] = step + 1
                    frozen[k] = _label(last, [label], f"left the lane at {(step + 1) * env.dt_s:.1f} s")
                else:
                    frozen[k] = _label(last, [label], "kept the lane to the end")
    fps = envs[0].metadata["render_fps"]
    for env in envs:
        env.close()
    return write_video(frames, fps, path), left


def fleet_video(model: Any, norm: Any, overrides: dict[str, Any], path: Path, num_envs: int = 16,
                steps: int = 200, seed: int = 11) -> Path:
    """A video of the agent driving ``num_envs`` randomized vehicles of the train split
    side by side (``VectorEnv.render_mosaic``)."""
    from carpool.evaluation import as_policy

    env = carpool.VectorEnv(num_envs, config=TASK, render_mode="rgb_array", render_size=(160, 160),
                            render_view_m=50.0, num_threads=1, **overrides)
    act = as_policy(model, norm)
    obs, _ = env.reset(seed=seed)
    frames = [env.render_mosaic(num_envs)]
    for _ in range(steps):
        obs, *_ = env.step(np.asarray(act(obs), np.float32))
        frames.append(env.render_mosaic(num_envs))
    fps = env.metadata["render_fps"]
    env.close()
    return write_video(frames, fps, path)


def pick_episode(doc: dict[str, Any]) -> int:
    """An extreme episode that shows the separation: the first where LQR leaves the lane
    and the agent keeps it, else where LQR leaves and MPC keeps it, else episode 0."""
    rows = doc["results"][TASK]["extreme"]
    dep = {name: np.asarray(r["per_episode"]["departed"][0], bool) for name, r in rows.items()}
    for keep in ("agent", "mpc"):
        if keep in dep:
            hits = np.flatnonzero(dep["lqr"] & ~dep[keep])
            if hits.size:
                return int(hits[0])
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agent", choices=["student", "ppo"], default="student",
                   help="student (default): DAgger of the MPC, 4 iterations of 128 envs x 300 steps; ppo: PPO with "
                        "history and a privileged critic, --steps steps")
    p.add_argument("--steps", type=int, default=600_000, help="PPO's training steps (default 6e5)")
    p.add_argument("--episodes", type=int, default=64, help="benchmark episodes per split (default 64)")
    p.add_argument("--splits", nargs="+", default=["train", "nominal", "validation", "extreme"],
                   help="splits scored (default: all four)")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    print(f"carpool {carpool.__version__}")

    tp = throughput()
    print(f"engine: {tp['num_envs']} envs on {tp['num_threads']} threads: {tp['env_steps_per_s'] / 1e6:.2f} M "
          f"env-steps/s (zero actions), {tp['env_plus_lqr_steps_per_s'] / 1e6:.2f} M env-steps/s with the LQR "
          "controller in the loop")
    timings["throughput_s"] = time.perf_counter() - t0

    t = time.perf_counter()
    if a.agent == "student":
        dargs = distill_mpc.parse_args(["--seeds", "0", "--num-envs", "128", "--rollout-steps", "300",
                                        "--iterations", "4", "--eval-episodes", "64", "--out", str(out / "agent")])
        record = distill_mpc.distill_seed(dargs, 0, out / "agent")
        model_path = out / "agent" / "model.zip"
        what = f"a DAgger student of the MPC, {record['timesteps']:,} labelled steps"
    else:
        args = train_robust.parse_args(["--seeds", "0", "--timesteps", str(a.steps), "--eval-every", "200000",
                                        "--eval-episodes", "64", "--out", str(out / "agent")])
        run = train_robust.train_seed(args, 0)
        model_path = train_robust.export(run, out / "agent")
        run["venv"].close()
        record = run["record"]
        what = f"PPO, {record['timesteps']:,} steps"
    timings["training_s"] = time.perf_counter() - t

    from carpool.evaluation.benchmark import load_sb3_policy, load_task_overrides, markdown_table, plot, run_benchmark

    t = time.perf_counter()
    print(f"scoring the agent, zero, LQR, Stanley, pure pursuit and MPC on {a.splits}, {a.episodes} episodes each "
          "(the MPC takes most of it)...")
    doc = run_benchmark([TASK], splits=a.splits, policies=CONTROLLERS, models=[("agent", str(model_path))],
                        episodes=a.episodes, num_threads=1, progress=False)
    timings["benchmark_s"] = time.perf_counter() - t
    md = markdown_table(doc)
    print(md)
    png = plot(doc, out, title=f"{TASK}: the agent ({what}) and the controllers\n"
               f"{a.episodes} episodes per split; mean and 95 % bootstrap interval")[0]
    figure = png.rename(out / "benchmark.png")

    t = time.perf_counter()
    model, norm = load_sb3_policy(model_path)
    overrides = load_task_overrides(model_path)
    episode = pick_episode(doc)
    drivers = [
        ("LQR", lambda env: carpool.controllers.make("lqr", env), None, {}),
        ("MPC", lambda env: carpool.controllers.make("mpc", env), None, {}),
        ("agent", lambda env: model, norm, overrides),
    ]
    video, left = side_by_side(drivers, episode, out / "extreme.mp4")
    fleet = fleet_video(model, norm, overrides, out / "fleet.mp4")
    timings["videos_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0
    (out / "results.json").write_text(json.dumps(
        {"throughput": tp, "agent": a.agent, "training": record, "benchmark": doc, "video_episode": episode,
         "video_departures_step": left, "timings_s": {k: round(v, 1) for k, v in timings.items()}}, indent=2))
    (out / "results.md").write_text(md)
    print(f"extreme episode {episode} in the video: " + ", ".join(
        f"{k} {'left the lane at step ' + str(v) if v else 'kept the lane'}" for k, v in left.items()))
    print(f"wrote {figure}, {video}, {fleet}, {out / 'results.json'} ("
          + ", ".join(f"{k[:-2]} {v:.0f} s" for k, v in timings.items()) + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
