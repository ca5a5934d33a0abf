"""The benchmark runner: every policy on every task × split, with fixed evaluation seeds.

    python -m carpool.benchmark                                  # controllers, LaneKeepingHard-v0
    python -m carpool.benchmark --policies zero lqr stanley pure_pursuit mpc   # and the MPC
    python -m carpool.benchmark --policies mpc --gains mpc:horizon=30 --gains mpc:q_e_y=8
    python -m carpool.benchmark --tasks carpool/LaneKeeping-v0 carpool/LaneKeepingHard-v0 \\
        --model ppo=out/train/hard/model.zip --out out/benchmark

The protocol (the same for everyone, so that results compare):

* a split's evaluation runs ``--episodes`` episodes (default 256) on a
  :class:`carpool.VectorEnv` of exactly that many envs, reset once with the split's
  ``eval_seed``: env i runs one episode, the first of the stream (eval_seed, i). The
  episodes are thus fixed by (task, split, episodes) alone, whatever the thread count
  or machine, and two evaluations give the same numbers for a deterministic policy;
* policies: ``zero`` (no steering), the baseline controllers of
  :mod:`carpool.controllers` (``lqr`` designed on the linear model at the task's
  nominal vehicle, ``stanley``, ``pure_pursuit``; ``mpc``, the iLQR MPC on the
  nonlinear model, opt-in: it costs some hundred times LQR per step,
  ``benches/bench_mpc.py``), and any stable-baselines3 model file
  (``--model name=path.zip``; its ``VecNormalize`` statistics are read from
  ``vecnormalize.pkl`` beside it when present; deterministic actions);
* figures: those of :func:`carpool.evaluate` (return, lane departures, lateral RMS,
  SDLP, ISO 11270 comfort fractions, axle saturation).

Writes ``results.json`` (every figure, with the protocol and versions),
``results.md`` (a table per task) and ``<task>.png`` (a plot per task: departures
and lateral RMS per split and policy) to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import carpool
from carpool.errors import ConfigError, InputError
from carpool.evaluation import EvalResult, evaluate

__all__ = [
    "DEFAULT_EPISODES",
    "DEFAULT_POLICIES",
    "TABLE_COLUMNS",
    "evaluate_split",
    "load_sb3_policy",
    "main",
    "markdown_table",
    "run_benchmark",
    "sb3_algorithm",
]

DEFAULT_EPISODES = 256
"""Episodes per (task, split) evaluation."""

DEFAULT_POLICIES = ("zero", "lqr", "stanley", "pure_pursuit")
"""Policies run when ``--policies`` is not given (``mpc`` is opt-in: name it)."""

DEFAULT_TASKS = ("carpool/LaneKeepingHard-v0",)
"""Tasks run when ``--tasks`` is not given."""

#: (key of the result, column title, format) of the markdown table.
TABLE_COLUMNS = (
    ("lane_departure_fraction", "departures", "{:.1%}"),
    ("lateral_rms_m", "lateral RMS [m]", "{:.3f}"),
    ("sdlp_m", "SDLP [m]", "{:.3f}"),
    ("mean_return", "return", "{:.1f}"),
    ("comfort_violation_fraction", "ISO 11270 violations", "{:.1%}"),
    ("saturation_fraction", "axle saturated", "{:.1%}"),
    ("mean_length", "length [steps]", "{:.0f}"),
)

Policy = Callable[[np.ndarray], np.ndarray]
PolicyFactory = Callable[[carpool.VectorEnv], Any]


def _zero_policy(env: carpool.VectorEnv) -> Policy:
    ad = len(env.action_names)
    return lambda obs: np.zeros((obs.shape[0], ad), np.float32)


def _controller(name: str, gains: Mapping[str, float] | None = None) -> PolicyFactory:
    g: dict[str, Any] = dict(gains or {})
    return lambda env: carpool.controllers.make(name, env, **g)


def sb3_algorithm(path: str | os.PathLike[str]) -> type[Any]:
    """The stable-baselines3 (or sb3-contrib) algorithm class that saved the model file
    ``path``, read from the file's own record of its policy class
    (``stable_baselines3.sac.policies`` → ``stable_baselines3.SAC``)."""
    import importlib
    import json
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
        module = str(data["policy_class"]["__module__"])
    except (OSError, KeyError, TypeError, ValueError, zipfile.BadZipFile) as e:
        raise ConfigError(f"{str(path)!r} is not a stable-baselines3 model file: {e}") from e
    package, _, rest = module.partition(".")
    algo = rest.partition(".")[0]
    if package not in ("stable_baselines3", "sb3_contrib") or not algo:
        raise ConfigError(f"{str(path)!r} was saved by {module!r}, not a stable-baselines3 algorithm")
    if algo == "common":
        # The on-policy algorithms share their policy module: PPO saves its clip range.
        kind = rest.split(".")[1] if rest.count(".") >= 1 else ""
        algo = {"recurrent": "recurrentppo", "maskable": "maskableppo"}.get(kind, "")
        if package == "stable_baselines3":
            algo = "ppo" if "clip_range" in data else "a2c"
    try:
        mod = importlib.import_module(package)
    except ImportError as e:
        raise ConfigError(f"{str(path)!r} needs {package} (not installed)") from e
    for name in getattr(mod, "__all__", dir(mod)):
        if name.lower() == algo.replace("_", ""):
            return getattr(mod, name)  # type: ignore[no-any-return]
    raise ConfigError(f"{str(path)!r}: no algorithm of {package} matches {algo!r}")


def load_sb3_policy(path: str | os.PathLike[str], algo: str | None = None) -> tuple[Any, Any]:
    """A stable-baselines3 model from ``path`` (``model.zip``) and its observation
    normalization (``vecnormalize.pkl`` in the same folder, or None).

    ``algo`` names the algorithm class (``"PPO"``, ``"SAC"``, ...); by default it is
    read from the file (:func:`sb3_algorithm`), so any stable-baselines3 (or
    sb3-contrib) model loads. The normalization is read back as a plain ``VecNormalize``
    of the statistics only (no env), used by :func:`carpool.evaluate` through its
    ``normalize_obs``.
    """
    import pickle

    import stable_baselines3

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"model file {str(path)!r} does not exist")
    named = None if algo is None else getattr(stable_baselines3, algo, None)
    if algo is not None and named is None:
        raise ConfigError(f"unknown stable-baselines3 algorithm {algo!r}")
    cls = sb3_algorithm(path) if named is None else named
    model = cls.load(str(path), device="cpu")
    norm = None
    stats = path.with_name("vecnormalize.pkl")
    if stats.is_file():
        with stats.open("rb") as f:
            norm = pickle.load(f)
        norm.training = False
    return model, norm


def evaluate_split(
    policy: Any,
    task: str,
    split: str,
    episodes: int = DEFAULT_EPISODES,
    *,
    normalize: Any = None,
    num_threads: int | None = None,
    make_policy: PolicyFactory | None = None,
) -> EvalResult:
    """The benchmark's evaluation of one (task, split): ``episodes`` envs reset with the
    split's ``eval_seed``, one episode each (see the module docs).

    ``policy`` is used as it is unless ``make_policy`` is given, which builds it from the
    evaluation env (controllers are designed for the env's task and nominal vehicle).
    """
    env = carpool.VectorEnv(episodes, config=task, split=split, num_threads=num_threads, info_keys=("status",))
    try:
        info = env.splits.get(split)
        if info is None:
            raise ConfigError(f"task {task!r} has no split {split!r}; it has {sorted(env.splits)}")
        if make_policy is not None:
            policy = make_policy(env)
        return evaluate(policy, env, episodes, seed=info["eval_seed"], normalize=normalize)
    finally:
        env.close()


def run_benchmark(
    tasks: Sequence[str] = DEFAULT_TASKS,
    splits: Sequence[str] = ("train", "nominal", "extreme"),
    policies: Sequence[str] = DEFAULT_POLICIES,
    models: Sequence[tuple[str, str]] = (),
    episodes: int = DEFAULT_EPISODES,
    num_threads: int | None = None,
    progress: bool = True,
    gains: Mapping[str, Mapping[str, float]] | None = None,
) -> dict[str, Any]:
    """Evaluates every policy and model on every task × split; returns the results
    document that ``results.json`` holds.

    ``gains``: per controller name, keyword arguments for
    :func:`carpool.controllers.make` (e.g. ``{"mpc": {"horizon": 30}}``), recorded in
    the document's ``gains``.
    """
    gains = {k: dict(v) for k, v in (gains or {}).items()}
    factories: dict[str, tuple[PolicyFactory | None, Any, Any]] = {}
    for name in policies:
        if name == "zero":
            factories[name] = (_zero_policy, None, None)
        elif name in carpool.controllers.BASELINE_NAMES:
            factories[name] = (_controller(name, gains.get(name)), None, None)
        else:
            known = ["zero", *carpool.controllers.BASELINE_NAMES]
            raise ConfigError(f"unknown policy {name!r}; expected one of {known} (or --model NAME=PATH)")
    unused = sorted(set(gains) - set(factories))
    if unused:
        raise ConfigError(f"gains given for {unused}, which are not among the policies {list(factories)}")
    for name, path in models:
        if name in factories:
            raise ConfigError(f"policy name {name!r} is used twice")
        model, norm = load_sb3_policy(path)
        factories[name] = (None, model, norm)
    jobs = [(t, s, p) for t in tasks for s in splits for p in factories]
    bar = _progress(len(jobs), progress)
    results: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        for task, split, name in jobs:
            bar.set_description(f"{task} {split} {name}")
            make, model, norm = factories[name]
            start = time.perf_counter()
            r = evaluate_split(model, task, split, episodes, normalize=norm, num_threads=num_threads, make_policy=make)
            row = r.to_dict()
            row["seconds"] = round(time.perf_counter() - start, 2)
            results.setdefault(task, {}).setdefault(split, {})[name] = row
            bar.update(1)
    finally:
        bar.close()
    splits_info = {}
    for task in tasks:
        env = carpool.VectorEnv(1, config=task)
        splits_info[task] = env.splits
        env.close()
    return {
        "protocol": {
            "episodes_per_split": episodes,
            "one_episode_per_env": True,
            "seed": "each split's eval_seed",
            "deterministic_policies": True,
            "splits": splits_info,
        },
        "versions": {
            "carpool": carpool.__version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "seconds": round(time.perf_counter() - t0, 1),
        "policies": list(factories),
        "gains": gains,
        "models": dict(models),
        "results": results,
    }


class _NoBar:
    def set_description(self, _: str) -> None: ...

    def update(self, _: int) -> None: ...

    def close(self) -> None: ...


def _progress(total: int, enabled: bool) -> Any:
    if not enabled:
        return _NoBar()
    try:
        from tqdm import tqdm
    except ImportError:  # the progress bar is optional
        return _NoBar()
    return tqdm(total=total, unit="eval", file=sys.stderr)


def _fmt(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return spec.format(value)


def markdown_table(doc: dict[str, Any]) -> str:
    """The results document as markdown: a table per task, rows by split then policy."""
    lines: list[str] = []
    for task, by_split in doc["results"].items():
        lines.append(f"### {task}\n")
        head = ["split", "policy", *[c[1] for c in TABLE_COLUMNS]]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] * 2 + ["---:"] * len(TABLE_COLUMNS)) + "|")
        for split, by_policy in by_split.items():
            for policy, r in by_policy.items():
                cells = [split, policy, *[_fmt(r.get(k), f) for k, _, f in TABLE_COLUMNS]]
                lines.append("| " + " | ".join(cells) + " |")
        episodes = doc["protocol"]["episodes_per_split"]
        lines.append(f"\n{episodes} episodes per split, one per env, reset with the split's eval_seed.\n")
    return "\n".join(lines)


def plot(doc: dict[str, Any], out_dir: Path) -> list[Path]:
    """One PNG per task: lane departures and lateral RMS, grouped by split, a bar per
    policy. Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for task, by_split in doc["results"].items():
        splits = list(by_split)
        policies = list(next(iter(by_split.values())))
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        width = 0.8 / max(len(policies), 1)
        x = np.arange(len(splits))
        panels = [("lane_departure_fraction", "lane departures"), ("lateral_rms_m", "lateral RMS [m]")]
        for ax, (key, title) in zip(axes, panels, strict=True):
            for j, p in enumerate(policies):
                vals = [by_split[s][p][key] for s in splits]
                ax.bar(x + (j - (len(policies) - 1) / 2) * width, vals, width, label=p)
            ax.set_xticks(x, splits)
            ax.set_title(title)
            ax.grid(axis="y", alpha=0.3)
        axes[0].set_ylim(0, 1)
        axes[1].legend(fontsize=8)
        fig.suptitle(task)
        fig.tight_layout()
        path = out_dir / (task.replace("/", "_") + ".png")
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def _parse_model(text: str) -> tuple[str, str]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise InputError(f"--model takes NAME=PATH (a stable-baselines3 .zip), got {text!r}")
    return name, path


def _parse_gain(text: str) -> tuple[str, str, float]:
    name, sep, rest = text.partition(":")
    key, sep2, value = rest.partition("=")
    if not sep or not sep2 or not name or not key:
        raise InputError(f"--gains takes NAME:KEY=VALUE (e.g. mpc:horizon=30), got {text!r}")
    try:
        number = float(value)
    except ValueError:
        raise InputError(f"--gains {text!r}: {value!r} is not a number") from None
    return name, key, number


_INT_GAINS = ("horizon", "iterations", "threads")
"""The MPC's integer options: ``--gains`` passes their whole values as ints."""


def _gain_table(items: Sequence[tuple[str, str, float]]) -> dict[str, dict[str, float]]:
    """``--gains`` entries by controller; whole numbers of :data:`_INT_GAINS` become ints."""
    out: dict[str, dict[str, float]] = {}
    for name, key, value in items:
        out.setdefault(name, {})[key] = int(value) if value.is_integer() and key in _INT_GAINS else value
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """The command line (``python -m carpool.benchmark --help``)."""
    p = argparse.ArgumentParser(prog="python -m carpool.benchmark", description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), help="task ids (default: LaneKeepingHard-v0)")
    p.add_argument("--splits", nargs="+", default=["train", "nominal", "extreme"], help="splits (default: all three)")
    p.add_argument("--policies", nargs="+", default=list(DEFAULT_POLICIES),
                   help="zero and controller names (default: zero lqr stanley pure_pursuit; add mpc to run the MPC)")
    p.add_argument("--gains", action="append", default=[], type=_parse_gain, metavar="NAME:KEY=VALUE",
                   help="a controller option, e.g. mpc:horizon=30 or lqr:r_steer=500 (repeatable)")
    p.add_argument("--model", action="append", default=[], type=_parse_model, metavar="NAME=PATH",
                   help="a stable-baselines3 model file, any algorithm (repeatable)")
    p.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="episodes per split (default 256)")
    p.add_argument("--threads", type=int, default=None, help="engine threads (default: one per core)")
    p.add_argument("--out", default="out/benchmark", help="output folder (default out/benchmark)")
    p.add_argument("--no-plot", dest="plot", action="store_false", help="skip the plots")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    args = p.parse_args(argv)
    if args.episodes < 1:
        p.error(f"--episodes must be >= 1, got {args.episodes}")
    doc = run_benchmark(
        args.tasks,
        args.splits,
        args.policies,
        args.model,
        args.episodes,
        args.threads,
        args.progress,
        gains=_gain_table(args.gains),
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    doc["command"] = "python -m carpool.benchmark " + " ".join(sys.argv[1:] if argv is None else argv)
    (out / "results.json").write_text(json.dumps(doc, indent=2))
    (out / "results.md").write_text(markdown_table(doc))
    written = [out / "results.json", out / "results.md"]
    if args.plot:
        written += plot(doc, out)
    print(markdown_table(doc))
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
