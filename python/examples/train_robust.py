"""PPO for robustness: PPO on carpool/LaneKeepingHard-v0's train split with an
observation history, a privileged critic and training-only reward weights, checkpoints
selected on the validation split and held-in train episodes, several seeds; then each
split scored by the benchmark. (The recipe of ``make robust``, which reached the MPC on
the extreme split, is ``distill_mpc.py``; this is the best PPO attempt: docs/tasks.md,
"A learned agent at the limit".)

    python python/examples/train_robust.py                          # 3 seeds, the defaults below
    python python/examples/train_robust.py --seeds 0 1 2 3 4 --out out/robust
    python python/examples/train_robust.py --history 0 --no-privileged   # the memoryless baseline
    python python/examples/train_robust.py --reuse                  # score the models found in --out

What it does, per seed (docs/tasks.md, "A learned agent at the limit", has the numbers):

* **Train split only.** The envs are ``carpool.sb3.CarpoolVecEnv`` of the task's train
  split with ``observation.history_steps = --history`` set on top (the engine appends
  the last k observations and actions: docs/tasks.md, "Observation history"); the same
  key is saved beside the model (``task_overrides.json``) so that the benchmark scores
  it on the same observation.
* **Privileged critic** (asymmetric actor–critic, Pinto et al. 2017): the value network
  also sees each env's drawn parameters (friction, cornering stiffnesses, mass, yaw
  inertia, actuator lag, noise level: ``CarpoolVecEnv.get_param_array`` and, for the
  ended episodes, the infos' ``terminal_params``), which the policy network never sees.
  Only the policy network is kept: the saved ``model.zip`` is a plain SB3 ``PPO``
  ``MlpPolicy`` of the observation alone (its value head is untrained and unused when
  acting).
* **Checkpoint selection on the validation split and held-in train episodes** (never on
  extreme): every ``--eval-every`` steps the policy is scored on the validation split
  (256 episodes, its eval seed, the benchmark's protocol) and on 256 train-split
  episodes of seed 5100 (not the benchmark's 1100); the checkpoint with the fewest
  departures averaged over the two (ties: the higher return) is kept, and training stops
  after ``--patience`` scores without improvement, at ``--timesteps`` or at
  ``--minutes``. (Validation alone kept checkpoints that left the lane in 20 % of train
  episodes: its high speeds on low μ reward a timid policy that has not learned the
  tight roads.)
* **Training reward** (``--reward TERM=WEIGHT``, training envs only; every score uses
  the task's reward): the default recipe weights the heading error 200 and the steering
  rate 300 (the task: 1 and 1), the proportions that made the MPC robust (docs/tasks.md,
  "The MPC baseline": a heading weight 400–800 times the lateral one, a heavy
  steering-rate weight).
* After all seeds, :func:`carpool.benchmark.run_benchmark` scores the kept checkpoints
  on every split (seeds pooled, 95 % intervals), once.

torch runs on one thread (2 cores: the engine and the learner). Writes to ``--out``:
``seed<N>/{model.zip, vecnormalize.pkl, task_overrides.json, training.json}`` and
``benchmark/{results.json, results.md}``.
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

TASK = "carpool/LaneKeepingHard-v0"

DEFAULT_REWARD = ("heading=200", "steer_rate=300")
"""The recipe's training reward weights (``--reward``; the task's are 1 and 1)."""

TRAIN_SELECTION_SEED = 5100
"""Seed of the train-split episodes a checkpoint is scored on (the benchmark's train
split uses its eval seed, 1100: other episodes)."""

#: The drawn parameters the critic sees (the speed is observed already; the preset and
#: road indices are labels, not quantities).
PRIVILEGED = ("friction", "c_alpha_front_n_per_rad", "c_alpha_rear_n_per_rad", "mass_kg", "yaw_inertia_kgm2",
              "lf_m", "lr_m", "actuator_lag_s", "obs_noise")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds (default 0 1 2)")
    p.add_argument("--history", type=int, default=8, help="observation.history_steps (default 8; 0: none)")
    p.add_argument("--privileged", action=argparse.BooleanOptionalAction, default=True,
                   help="the critic sees the drawn parameters (default on)")
    p.add_argument("--timesteps", type=int, default=3_000_000, help="training steps per seed, at most (default 3e6)")
    p.add_argument("--minutes", type=float, default=9.5, help="wall-clock cap per seed, min (default 9.5)")
    p.add_argument("--eval-every", type=int, default=250_000, help="steps between validation scores (default 2.5e5)")
    p.add_argument("--eval-episodes", type=int, default=256, help="validation episodes (default 256)")
    p.add_argument("--select-on", nargs="+", default=["validation", "train"], choices=["validation", "train"],
                   help="splits a checkpoint is scored on (default both: validation with its eval seed, train with "
                        f"seed {TRAIN_SELECTION_SEED}, not the benchmark's); the kept one has the fewest departures "
                        "averaged over them (ties: the higher return)")
    p.add_argument("--patience", type=int, default=6,
                   help="stop after this many validation scores without improvement (default 6)")
    p.add_argument("--num-envs", type=int, default=32, help="parallel envs (default 32)")
    p.add_argument("--n-steps", type=int, default=256, help="rollout length per env (default 256)")
    p.add_argument("--batch-size", type=int, default=2048, help="minibatch (default 2048)")
    p.add_argument("--epochs", type=int, default=5, help="epochs per rollout (default 5)")
    p.add_argument("--lr", type=float, default=3e-4, help="learning rate (default 3e-4)")
    p.add_argument("--ent-coef", type=float, default=0.0, help="entropy coefficient (default 0)")
    p.add_argument("--reward", action="append", default=None, metavar="TERM=WEIGHT",
                   help="a training-only reward weight (the task's [reward] keys: lateral, heading, steer_rate, "
                        "progress, off_lane_penalty; repeatable; 'task' for the task's own). Default: "
                        + " ".join(DEFAULT_REWARD) + ". Scores use the task's reward")
    p.add_argument("--net", default="64,64", help="hidden layers of the policy and the value net (default 64,64)")
    p.add_argument("--episodes", type=int, default=256, help="benchmark episodes per split (default 256)")
    p.add_argument("--splits", nargs="+", default=["train", "nominal", "validation", "extreme"],
                   help="splits of the final benchmark (default: all four)")
    p.add_argument("--threads", type=int, default=1, help="engine threads (default 1)")
    p.add_argument("--out", default="out/robust", help="output folder (default out/robust)")
    p.add_argument("--name", default="ppo_robust", help="the agent's name in the tables (default ppo_robust)")
    p.add_argument("--reuse", action="store_true", help="skip the seeds whose model exists in --out")
    p.add_argument("--no-benchmark", dest="benchmark", action="store_false", help="train only")
    return p.parse_args(argv)


def overrides_of(args: argparse.Namespace) -> dict[str, Any]:
    """The config keys the training sets on top of the train split (and the benchmark on
    top of every split)."""
    return {"observation.history_steps": args.history} if args.history else {}


def reward_overrides(args: argparse.Namespace) -> dict[str, float]:
    """``--reward TERM=WEIGHT`` as config keys (``reward.heading``): set on the training
    envs only, never saved beside the model (the benchmark scores the task's reward)."""
    out: dict[str, float] = {}
    for item in DEFAULT_REWARD if args.reward is None else args.reward:
        if item == "task":
            continue
        term, sep, value = item.partition("=")
        if not sep or not term:
            raise SystemExit(f"--reward takes TERM=WEIGHT, got {item!r}")
        out[f"reward.{term}"] = float(value)
    return out


def _asymmetric_policy() -> tuple[type[Any], type[Any]]:
    """(the privileged-critic policy class, its extractor), built on first use (torch)."""
    import torch as th
    from stable_baselines3.common.policies import ActorCriticPolicy
    from torch import nn

    class AsymmetricExtractor(nn.Module):  # type: ignore[misc]
        """Policy MLP on the first ``actor_dim`` features (the observation), value MLP on
        all of them (the observation and the privileged parameters)."""

        def __init__(self, feature_dim: int, actor_dim: int, net: list[int], activation: type[nn.Module]) -> None:
            super().__init__()
            self.actor_dim = actor_dim

            def mlp(d_in: int) -> nn.Sequential:
                layers: list[nn.Module] = []
                for h in net:
                    layers += [nn.Linear(d_in, h), activation()]
                    d_in = h
                return nn.Sequential(*layers)

            self.policy_net = mlp(actor_dim)
            self.value_net = mlp(feature_dim)
            self.latent_dim_pi = self.latent_dim_vf = net[-1]

        def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
            return self.forward_actor(features), self.forward_critic(features)

        def forward_actor(self, features: th.Tensor) -> th.Tensor:
            return self.policy_net(features[:, : self.actor_dim])

        def forward_critic(self, features: th.Tensor) -> th.Tensor:
            return self.value_net(features)

    class AsymmetricPolicy(ActorCriticPolicy):  # type: ignore[misc]
        def __init__(self, *a: Any, actor_dim: int, hidden: list[int], **kw: Any) -> None:
            self.actor_dim = actor_dim
            self.hidden = hidden
            super().__init__(*a, **kw)

        def _build_mlp_extractor(self) -> None:
            self.mlp_extractor = AsymmetricExtractor(self.features_dim, self.actor_dim, self.hidden, self.activation_fn)

    return AsymmetricPolicy, AsymmetricExtractor


def privileged_obs_wrapper(venv: Any, base: Any, names: tuple[str, ...]) -> Any:
    """A VecEnv wrapper of ``venv`` (whose innermost env is the ``CarpoolVecEnv``
    ``base``, made with ``terminal_params=True``) that appends the parameters ``names``
    to every observation, and to each ``terminal_observation`` those of its episode."""
    import gymnasium
    from stable_baselines3.common.vec_env import VecEnvWrapper

    cols = [base.param_names.index(n) for n in names]

    class PrivilegedObs(VecEnvWrapper):  # type: ignore[misc]
        def __init__(self) -> None:
            space = venv.observation_space
            k = len(cols)
            obs_space = gymnasium.spaces.Box(
                np.concatenate([space.low, np.full(k, -np.inf, np.float32)]),
                np.concatenate([space.high, np.full(k, np.inf, np.float32)]),
                dtype=np.float32,
            )
            super().__init__(venv, observation_space=obs_space)

        def reset(self) -> np.ndarray:
            obs = self.venv.reset()
            return np.concatenate([obs, base.get_param_array()[:, cols]], axis=1)

        def step_wait(self) -> Any:
            obs, rew, dones, infos = self.venv.step_wait()
            for i in np.flatnonzero(dones).tolist():
                info = infos[i]
                info["terminal_observation"] = np.concatenate([info["terminal_observation"],
                                                               info["terminal_params"][cols]])
            return np.concatenate([obs, base.get_param_array()[:, cols]], axis=1), rew, dones, infos

    return PrivilegedObs()


def train_seed(args: argparse.Namespace, seed: int, log: Any = print) -> dict[str, Any]:
    """Trains one seed; returns the kept checkpoint (policy state, normalization) and
    the training record."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    import carpool
    from carpool.evaluation.benchmark import evaluate_split
    from carpool.sb3 import CarpoolVecEnv

    torch.set_num_threads(1)
    overrides = overrides_of(args)
    shaping = reward_overrides(args)
    base = CarpoolVecEnv(args.num_envs, config=TASK, seed=seed, num_threads=args.threads,
                         terminal_params=args.privileged, **overrides, **shaping)
    obs_dim = int(base.observation_space.shape[0])
    names = PRIVILEGED if args.privileged else ()
    venv: Any = VecMonitor(base)
    if names:
        venv = privileged_obs_wrapper(venv, base, names)
    venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    net = [int(h) for h in args.net.split(",")]
    if names:
        policy, _ = _asymmetric_policy()
        policy_kwargs: dict[str, Any] = dict(actor_dim=obs_dim, hidden=net, log_std_init=-1.0)
    else:
        policy = "MlpPolicy"
        policy_kwargs = dict(net_arch=net, log_std_init=-1.0)
    model = PPO(policy, venv, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.epochs,
                learning_rate=args.lr, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=args.ent_coef,
                policy_kwargs=policy_kwargs, seed=seed, device="cpu", verbose=0)
    pad = np.zeros((args.eval_episodes, len(names)), np.float32)

    def act(obs: np.ndarray) -> np.ndarray:
        o = venv.normalize_obs(np.concatenate([obs, pad[: obs.shape[0]]], axis=1) if names else obs)
        return model.predict(o, deterministic=True)[0]

    history: list[dict[str, Any]] = []
    best: dict[str, Any] = {}
    t0 = time.perf_counter()
    budget_s = args.minutes * 60.0
    load = [round(x, 2) for x in os.getloadavg()]

    class Select(BaseCallback):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.next_eval = args.eval_every
            self.stale = 0

        def _score(self) -> None:
            t = time.perf_counter()
            buf = self.model.ep_info_buffer
            row: dict[str, Any] = {"timesteps": int(self.num_timesteps), "wall_s": round(time.perf_counter() - t0, 1),
                                   "train_episode_return": float(np.mean([e["r"] for e in buf])) if buf else None}
            deps, rets = [], []
            for split in args.select_on:
                if split == "validation":
                    r = evaluate_split(act, TASK, "validation", args.eval_episodes, num_threads=args.threads,
                                       overrides=overrides)
                else:
                    env = carpool.VectorEnv(args.eval_episodes, config=TASK, split="train", num_threads=args.threads,
                                            info_keys=("status",), **overrides)
                    r = carpool.evaluate(act, env, args.eval_episodes, seed=TRAIN_SELECTION_SEED)
                    env.close()
                row[f"{split}_departures"] = r.lane_departure_fraction
                row[f"{split}_return"] = r.mean_return
                deps.append(r.lane_departure_fraction)
                rets.append(r.mean_return)
            row["eval_s"] = round(time.perf_counter() - t, 1)
            history.append(row)
            key = (float(np.mean(deps)), -float(np.sum(rets)))
            if not best or key < best["key"]:
                best.update(key=key, row=row, policy=copy.deepcopy(self.model.policy.state_dict()),
                            obs_rms=copy.deepcopy(venv.obs_rms), ret_rms=copy.deepcopy(venv.ret_rms))
                self.stale = 0
            else:
                self.stale += 1
            scores = ", ".join(f"{s} departures {row[s + '_departures']:6.1%}, return {row[s + '_return']:7.1f}"
                               for s in args.select_on)
            log(f"  seed {seed} [{row['wall_s']:6.0f} s] {row['timesteps']:>9} steps: {scores}"
                + (" *" if self.stale == 0 else ""))

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next_eval:
                self.next_eval += args.eval_every
                self._score()
                if self.stale >= args.patience:
                    log(f"  seed {seed}: no improvement in {args.patience} validation scores, stopping")
                    return False
            return time.perf_counter() - t0 < budget_s

    log(f"seed {seed}: PPO on {TASK} (train split) with {overrides or 'the task observation'}, privileged critic "
        f"{'on' if names else 'off'}, training reward weights {shaping or 'of the task'}; {args.num_envs} envs, "
        f"<= {args.timesteps} steps, <= {args.minutes} min")
    cb = Select()
    model.learn(args.timesteps, callback=cb, progress_bar=False)
    if not history or history[-1]["timesteps"] != model.num_timesteps:
        cb._score()
    train_s = time.perf_counter() - t0
    record = {
        "seed": seed, "task": TASK, "split": "train", "overrides": overrides, "reward_shaping": shaping,
        "privileged": list(names),
        "timesteps": int(model.num_timesteps), "train_seconds": round(train_s, 1),
        "steps_per_s": round(model.num_timesteps / train_s), "kept": best["row"], "history": history,
        "load_average_start": load, "load_average_end": [round(x, 2) for x in os.getloadavg()],
        "args": {k: v for k, v in vars(args).items() if k not in ("seeds", "reuse")},
    }
    kept = ", ".join(f"{s} departures {best['row'][s + '_departures']:.1%}" for s in args.select_on)
    log(f"seed {seed}: {model.num_timesteps} steps in {train_s:.0f} s; kept the checkpoint of "
        f"{best['row']['timesteps']} steps ({kept})")
    out = {"model": model, "venv": venv, "best": best, "record": record, "obs_dim": obs_dim, "net": net,
           "overrides": overrides}
    return out


def export(run: dict[str, Any], run_dir: Path) -> Path:
    """Writes the kept checkpoint as a plain PPO ``MlpPolicy`` of the observation alone
    (the policy network's weights; the privileged columns of the normalization dropped),
    its ``vecnormalize.pkl`` and ``task_overrides.json``; returns the model file."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    from carpool.evaluation.benchmark import save_task_overrides
    from carpool.sb3 import CarpoolVecEnv

    d = run["obs_dim"]
    best = run["best"]
    one = CarpoolVecEnv(1, config=TASK, num_threads=1, **run["overrides"])
    deploy = PPO("MlpPolicy", one, n_steps=8, batch_size=8, device="cpu",
                 policy_kwargs=dict(net_arch=run["net"], log_std_init=-1.0))
    state = deploy.policy.state_dict()
    for k in state:
        if k.startswith(("mlp_extractor.policy_net.", "action_net.", "log_std")):
            state[k] = best["policy"][k].clone()
    deploy.policy.load_state_dict(state)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "model.zip"
    deploy.save(path)
    norm = VecNormalize(one, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=0.99)
    rms = RunningMeanStd(shape=(d,))
    rms.mean = best["obs_rms"].mean[:d].copy()
    rms.var = best["obs_rms"].var[:d].copy()
    rms.count = best["obs_rms"].count
    norm.obs_rms = rms
    norm.ret_rms = best["ret_rms"]
    norm.training = False
    norm.save(str(run_dir / "vecnormalize.pkl"))
    save_task_overrides(path, run["overrides"])
    (run_dir / "training.json").write_text(json.dumps(run["record"], indent=2))
    one.close()
    return path


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    out = Path(args.out)
    t_all = time.perf_counter()
    models: list[tuple[str, str]] = []
    records = []
    for seed in args.seeds:
        run_dir = out / f"seed{seed}"
        if args.reuse and (run_dir / "model.zip").is_file():
            print(f"seed {seed}: reusing {run_dir / 'model.zip'}")
        else:
            run = train_seed(args, seed)
            export(run, run_dir)
            run["venv"].close()
        records.append(json.loads((run_dir / "training.json").read_text()))
        models.append((args.name, str(run_dir / "model.zip")))
    steps = [r["timesteps"] for r in records]
    secs = [r["train_seconds"] for r in records]
    print(f"trained {len(records)} seeds: {steps} steps, {secs} s ({sum(secs) / 60:.1f} min in all)")
    if not args.benchmark:
        return 0
    from carpool.evaluation.benchmark import markdown_table, run_benchmark, write_results

    doc = run_benchmark([TASK], splits=args.splits, policies=(), models=models, episodes=args.episodes,
                        num_threads=args.threads, progress=False)
    doc["training"] = {args.name: records}
    doc["command"] = "python python/examples/train_robust.py " + " ".join(sys.argv[1:] if argv is None else argv)
    write_results(doc, out / "benchmark")
    print(markdown_table(doc))
    print(f"wrote {out} ({time.perf_counter() - t_all:.0f} s in all)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
