"""carpool's demo (``make demo``): train a PPO agent briefly on randomized vehicles,
evaluate it beside the LQR baseline, print the figures and the engine's throughput, and
write a plot, a short video and a video of 16 randomized vehicles side by side to
``out/demo/``.

    python python/examples/demo.py [--minutes 2.5] [--out out/demo]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

import carpool

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_ppo  # noqa: E402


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


def fleet_video(model, vecnorm, path: Path, num_envs: int = 16, steps: int = 200, seed: int = 11) -> Path:
    """A video of the agent driving `num_envs` randomized vehicles side by side (a 4 x 4
    mosaic of their pictures, `VectorEnv.render_mosaic`)."""
    env = carpool.VectorEnv(num_envs, render_mode="rgb_array", render_size=(200, 200), render_view_m=50.0)
    obs, _ = env.reset(seed=seed)
    frames = [env.render_mosaic(num_envs)]
    for _ in range(steps):
        a, _ = model.predict(vecnorm.normalize_obs(obs), deterministic=True)
        obs, *_ = env.step(a.astype(np.float32))
        frames.append(env.render_mosaic(num_envs))
    fps = env.metadata["render_fps"]
    env.close()
    return write_video(frames, fps, path)


def video(model, vecnorm, path: Path, steps: int = 300, seed: int = 7) -> Path:
    """A short top-down video of the agent on the SUV (held out), mp4 (gif if mp4 fails)."""
    env = carpool.LaneKeepingEnv(render_mode="rgb_array", vehicle="suv", randomization={"enabled": False})
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    for _ in range(steps):
        a, _ = model.predict(vecnorm.normalize_obs(obs[None]), deterministic=True)
        obs, _, term, trunc, _ = env.step(a[0])
        frames.append(env.render())
        if term or trunc:
            break
    fps = env.metadata["render_fps"]
    env.close()
    return write_video(frames, fps, path)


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


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=2.5, help="training budget, min (default 2.5)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes per vehicle (default 10)")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--no-progress", dest="progress", action="store_false")
    a = p.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(f"carpool {carpool.__version__}")

    tp = throughput()
    print(f"engine: {tp['num_envs']} envs on {tp['num_threads']} threads: {tp['env_steps_per_s'] / 1e6:.2f} M "
          f"env-steps/s (zero actions), {tp['env_plus_lqr_steps_per_s'] / 1e6:.2f} M env-steps/s with the LQR "
          "controller in the loop")

    args = train_ppo.parse_args(["--minutes", str(a.minutes), "--eval-every", "100000", "--eval-episodes", "8"]
                                + ([] if a.progress else ["--no-progress"]))
    tr = train_ppo.train(args)
    print(f"evaluating the agent and the LQR baseline (designed for the sedan), {a.episodes} episodes each, "
          "randomization off; the SUV and the light truck were never trained on:")
    rows = train_ppo.compare(tr["model"], tr["vecnorm"], ["sedan", "suv", "light_truck"], ["lqr"], a.episodes,
                             seed=1000, label="ppo (randomized)")
    md = train_ppo.table(rows)
    print(md)
    tr["model"].save(out / "model.zip")
    tr["vecnorm"].save(str(out / "vecnormalize.pkl"))
    train_ppo.plot(out / "plot.png", tr["history"], train_ppo.trajectories(tr["model"], tr["vecnorm"]),
                   f"PPO on {tr['env_id']} ({tr['timesteps']} steps)")
    vid = video(tr["model"], tr["vecnorm"], out / "video.mp4")
    fleet = fleet_video(tr["model"], tr["vecnorm"], out / "fleet.mp4")
    (out / "results.json").write_text(json.dumps(
        {"throughput": tp, "timesteps": tr["timesteps"], "train_seconds": tr["train_s"], "history": tr["history"],
         "evaluation": rows}, indent=2))
    (out / "results.md").write_text(md)
    print(f"wrote {out / 'plot.png'}, {vid}, {fleet}, {out / 'results.json'} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
