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
* a learned agent is its training seeds: ``--model NAME=PATH`` repeated with one NAME
  (``--model ppo=s0/model.zip --model ppo=s1/model.zip``), or a PATH glob
  (``--model 'ppo=out/ppo/seed*/model.zip'``), scores every file on the same episodes
  and pools them into one row;
* a model trained on another observation than the task's (``observation.history_steps``,
  ...) is scored on that observation: the config keys of :data:`OVERRIDES_FILE`
  beside the model file (``{"overrides": {"observation.history_steps": 8}}``, what the
  training set on top of the task; :func:`save_task_overrides` writes it) are set on
  top of each split;
* figures: those of :func:`carpool.evaluate` (return, lane departures, lateral RMS,
  SDLP, ISO 11270 comfort fractions, axle saturation), averaged over seeds × episodes;
  departures and return with a 95 % bootstrap confidence interval over seeds ×
  episodes (:mod:`carpool.evaluation.intervals`: a deterministic controller's interval
  is over episodes alone).

Writes ``results.json`` (every figure, with the protocol and versions),
``results.md`` (a table per task) and ``<task>.png`` (a plot per task: departures
and lateral RMS per split and policy) to ``--out``.
"""

from __future__ import annotations

import argparse
import glob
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
from carpool.evaluation.intervals import mean_interval

__all__ = [
    "DEFAULT_EPISODES",
    "DEFAULT_POLICIES",
    "INTERVAL_KEYS",
    "OVERRIDES_FILE",
    "TABLE_COLUMNS",
    "evaluate_split",
    "load_sb3_policy",
    "load_task_overrides",
    "main",
    "markdown_table",
    "plot",
    "pooled_row",
    "run_benchmark",
    "save_task_overrides",
    "sb3_algorithm",
    "write_results",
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

#: Figures reported with an interval: (key of the result, its per-episode list).
INTERVAL_KEYS = (("lane_departure_fraction", "departed"), ("mean_return", "returns"))

OVERRIDES_FILE = "task_overrides.json"
"""Beside a model file: ``{"overrides": {key: value}}``, the config keys (as
:class:`carpool.VectorEnv` takes them, e.g. ``"observation.history_steps": 8``) its
training set on top of the task, which its evaluation sets on top of every split."""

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


def save_task_overrides(model_path: str | os.PathLike[str], overrides: Mapping[str, Any]) -> Path:
    """Writes :data:`OVERRIDES_FILE` beside ``model_path``: the config keys its training
    set on top of the task (``{"observation.history_steps": 8}``), so that the benchmark
    scores it on the same observation. Returns the file written."""
    path = Path(model_path).with_name(OVERRIDES_FILE)
    path.write_text(json.dumps({"overrides": dict(overrides)}, indent=2, sort_keys=True) + "\n")
    return path


def load_task_overrides(model_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The config keys of :data:`OVERRIDES_FILE` beside ``model_path`` ({} without one)."""
    path = Path(model_path).with_name(OVERRIDES_FILE)
    if not path.is_file():
        return {}
    try:
        doc = json.loads(path.read_text())
        overrides = doc["overrides"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{str(path)!r}: expected {{\"overrides\": {{key: value}}}}: {e}") from e
    if not isinstance(overrides, dict) or not all(isinstance(k, str) for k in overrides):
        raise ConfigError(f"{str(path)!r}: \"overrides\" must map config keys to values, got {overrides!r}")
    return overrides


def evaluate_split(
    policy: Any,
    task: str,
    split: str,
    episodes: int = DEFAULT_EPISODES,
    *,
    normalize: Any = None,
    num_threads: int | None = None,
    make_policy: PolicyFactory | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> EvalResult:
    """The benchmark's evaluation of one (task, split): ``episodes`` envs reset with the
    split's ``eval_seed``, one episode each (see the module docs).

    ``policy`` is used as it is unless ``make_policy`` is given, which builds it from the
    evaluation env (controllers are designed for the env's task and nominal vehicle).
    ``overrides``: config keys set on top of the split (a model's training observation,
    :func:`load_task_overrides`); they must not change what the split draws.
    """
    env = carpool.VectorEnv(
        episodes, config=task, split=split, num_threads=num_threads, info_keys=("status",), **dict(overrides or {})
    )
    try:
        info = env.splits.get(split)
        if info is None:
            raise ConfigError(f"task {task!r} has no split {split!r}; it has {sorted(env.splits)}")
        if make_policy is not None:
            policy = make_policy(env)
        return evaluate(policy, env, episodes, seed=info["eval_seed"], normalize=normalize)
    finally:
        env.close()


_Seed = tuple[PolicyFactory | None, Any, Any, dict[str, Any], str | None]
"""One seed of a policy: (factory, model, normalization, overrides, model file)."""


def _expand_models(models: Sequence[tuple[str, str]]) -> dict[str, list[str]]:
    """``(name, path or glob)`` pairs → each name's files (its seeds), in order given."""
    out: dict[str, list[str]] = {}
    for name, pattern in models:
        paths = sorted(glob.glob(pattern)) if glob.has_magic(pattern) else [pattern]
        if not paths:
            raise ConfigError(f"--model {name}={pattern}: the pattern matches no file")
        files = out.setdefault(name, [])
        for path in paths:
            if path in files:
                raise ConfigError(f"model {name!r} lists {path!r} twice")
            files.append(path)
    return out


def _check_overrides(path: str, overrides: Mapping[str, Any]) -> None:
    bad = sorted(k for k in overrides if not k.startswith("observation."))
    if bad:
        raise ConfigError(
            f"{str(Path(path).with_name(OVERRIDES_FILE))!r} sets {bad}: the benchmark sets only observation keys "
            "(observation.*) on top of a split, so that every policy runs the same episodes"
        )


def _check_fits(model: Any, task: str, split: str, overrides: Mapping[str, Any], path: str) -> None:
    """A clear error for a model whose observation is not the split's (with its overrides)."""
    want: Any = getattr(getattr(model, "observation_space", None), "shape", None)
    env = carpool.VectorEnv(1, config=task, split=split, num_threads=1, **dict(overrides))
    try:
        got: Any = env.single_observation_space.shape
    finally:
        env.close()
    if want is not None and tuple(want) != tuple(got):
        hint = (f"with the overrides {dict(overrides)} of its {OVERRIDES_FILE}" if overrides
                else f"and no {OVERRIDES_FILE} beside the model (one trained with another observation needs it)")
        raise ConfigError(
            f"model {path!r} takes observations of shape {tuple(want)}, but {task} split {split!r} {hint} gives "
            f"{tuple(got)}"
        )


def pooled_row(results: Sequence[EvalResult], paths: Sequence[str] | None = None) -> dict[str, Any]:
    """One table row from the evaluations of a policy's seeds on one (task, split), every
    one on the same episodes: each figure the mean over seeds × episodes, ``seeds`` S,
    ``intervals`` (:data:`INTERVAL_KEYS`: the 95 % bootstrap interval over seeds ×
    episodes, :func:`carpool.evaluation.intervals.mean_interval`), ``per_seed`` (each
    seed's departures and return) and ``per_episode`` (S lists of each, in env order:
    entry e is env e's episode, the same episode for every seed)."""
    if not results:
        raise InputError("pooled_row needs at least one evaluation")
    counts = {r.episodes for r in results}
    if len(counts) != 1:
        raise InputError(f"the seeds ran different episode counts {sorted(counts)}: they cannot be pooled")
    rows = [r.to_dict() for r in results]
    row: dict[str, Any] = {}
    for key, value in rows[0].items():
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            vals = [float(x[key]) for x in rows]
            row[key] = math.nan if all(math.isnan(v) for v in vals) else float(np.nanmean(vals))
        else:
            row[key] = value
    row["episodes"] = results[0].episodes
    row["seeds"] = len(results)
    row["intervals"] = {}
    row["per_episode"] = {}
    # Episodes in env order (evaluate lists them as they end): cell (s, e) is episode e
    # for every seed s, as the crossed bootstrap needs.
    orders = [np.argsort(np.asarray(r.env_index), kind="stable") if r.env_index else np.arange(r.episodes)
              for r in results]
    for key, series in INTERVAL_KEYS:
        cells = np.asarray([np.asarray(getattr(r, series), np.float64)[o]
                            for r, o in zip(results, orders, strict=True)])
        row["intervals"][key] = mean_interval(cells).to_dict()
        row["per_episode"][series] = [[int(v) if series == "departed" else round(float(v), 4) for v in c]
                                      for c in cells]
    row["per_seed"] = [
        {"lane_departure_fraction": r.lane_departure_fraction, "mean_return": r.mean_return,
         **({"model": paths[i]} if paths is not None else {})}
        for i, r in enumerate(results)
    ]
    return row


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

    ``models``: ``(name, path)`` pairs; a name given several times (or a path with a
    glob) is one learned agent's seeds, pooled into one row per split (see the module
    docs); each file is scored with its :data:`OVERRIDES_FILE`. ``gains``: per
    controller name, keyword arguments for :func:`carpool.controllers.make` (e.g.
    ``{"mpc": {"horizon": 30}}``), recorded in the document's ``gains``.
    """
    gains = {k: dict(v) for k, v in (gains or {}).items()}
    # name -> one (factory, model, normalization, overrides, path) per seed
    factories: dict[str, list[_Seed]] = {}
    for name in policies:
        if name == "zero":
            factories[name] = [(_zero_policy, None, None, {}, None)]
        elif name in carpool.controllers.BASELINE_NAMES:
            factories[name] = [(_controller(name, gains.get(name)), None, None, {}, None)]
        else:
            known = ["zero", *carpool.controllers.BASELINE_NAMES]
            raise ConfigError(f"unknown policy {name!r}; expected one of {known} (or --model NAME=PATH)")
    unused = sorted(set(gains) - set(factories))
    if unused:
        raise ConfigError(f"gains given for {unused}, which are not among the policies {list(factories)}")
    model_files = _expand_models(models)
    for name, paths in model_files.items():
        if name in factories:
            raise ConfigError(f"policy name {name!r} is used twice")
        seeds: list[_Seed] = []
        for path in paths:
            overrides = load_task_overrides(path)
            _check_overrides(path, overrides)
            model, norm = load_sb3_policy(path)
            seeds.append((None, model, norm, overrides, path))
        factories[name] = seeds
    jobs = [(t, s, p) for t in tasks for s in splits for p in factories]
    bar = _progress(sum(len(factories[p]) for _, _, p in jobs), progress)
    results: dict[str, Any] = {}
    t0 = time.perf_counter()
    try:
        for task, split, name in jobs:
            bar.set_description(f"{task} {split} {name}")
            start = time.perf_counter()
            evals = []
            for make, model, norm, overrides, file in factories[name]:
                if model is not None:
                    _check_fits(model, task, split, overrides, str(file))
                evals.append(evaluate_split(model, task, split, episodes, normalize=norm, num_threads=num_threads,
                                            make_policy=make, overrides=overrides))
                bar.update(1)
            row = pooled_row(evals, model_files.get(name))
            row["seconds"] = round(time.perf_counter() - start, 2)
            results.setdefault(task, {}).setdefault(split, {})[name] = row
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
            "intervals": "95 % percentile bootstrap over seeds x episodes (crossed), carpool.evaluation.intervals",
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
        "models": model_files,
        "overrides": {name: [s[3] for s in seeds] for name, seeds in factories.items() if name in model_files},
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


def _cell(r: Mapping[str, Any], key: str, spec: str) -> str:
    """A figure, with its interval as ``mean [low, high]`` where the row has one."""
    text = _fmt(r.get(key), spec)
    ci = r.get("intervals", {}).get(key)
    if ci is None or text == "–":
        return text
    lo, hi = (spec.format(ci[k]).rstrip("%") for k in ("low", "high"))
    return f"{text} [{lo}, {hi}]"


def markdown_table(doc: dict[str, Any]) -> str:
    """The results document as markdown: a table per task, rows by split then policy;
    departures and return with their 95 % intervals ``[low, high]``, ``seeds`` the
    training seeds pooled (1: a deterministic controller, its interval over episodes)."""
    lines: list[str] = []
    for task, by_split in doc["results"].items():
        lines.append(f"### {task}\n")
        head = ["split", "policy", "seeds", *[c[1] for c in TABLE_COLUMNS]]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "|".join(["---"] * 2 + ["---:"] * (len(TABLE_COLUMNS) + 1)) + "|")
        for split, by_policy in by_split.items():
            for policy, r in by_policy.items():
                cells = [split, policy, str(r.get("seeds", 1)), *[_cell(r, k, f) for k, _, f in TABLE_COLUMNS]]
                lines.append("| " + " | ".join(cells) + " |")
        episodes = doc["protocol"]["episodes_per_split"]
        lines.append(
            f"\n{episodes} episodes per split, one per env, reset with the split's eval_seed. Departures and "
            "return: mean over seeds × episodes [95 % bootstrap confidence interval over seeds × episodes; "
            "over episodes for a controller] (carpool.evaluation.intervals).\n"
        )
    return "\n".join(lines)


def write_results(doc: dict[str, Any], out_dir: Path) -> list[Path]:
    """Writes a benchmark document to ``out_dir`` (made if missing): ``results.json`` (the
    whole document) and ``results.md`` (:func:`markdown_table`).

    Args:
        doc: What :func:`run_benchmark` returned (with any keys a caller added).
        out_dir: The folder.

    Returns:
        The two files' paths.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "results.json", out_dir / "results.md"]
    written[0].write_text(json.dumps(doc, indent=2))
    written[1].write_text(markdown_table(doc))
    return written


def plot(doc: dict[str, Any], out_dir: Path, title: str | None = None) -> list[Path]:
    """One PNG per task: lane departures and return, grouped by split, a bar per policy,
    each with its 95 % interval as an error bar. Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for task, by_split in doc["results"].items():
        splits = list(by_split)
        policies = list(dict.fromkeys(p for s in splits for p in by_split[s]))
        fig, axes = plt.subplots(1, 2, figsize=(12, 5.0))
        width = 0.8 / max(len(policies), 1)
        x = np.arange(len(splits))
        panels = [("lane_departure_fraction", "lane departures (share of episodes)"), ("mean_return", "return")]
        colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
        for ax, (key, panel_title) in zip(axes, panels, strict=True):
            for j, p in enumerate(policies):
                xs: list[float] = []
                vals: list[float] = []
                err: list[list[float]] = [[], []]
                for i, s in enumerate(splits):
                    r = by_split[s].get(p)
                    if r is None:
                        continue
                    xs.append(x[i] + (j - (len(policies) - 1) / 2) * width)
                    vals.append(r[key])
                    ci = r.get("intervals", {}).get(key)
                    err[0].append(r[key] - ci["low"] if ci else 0.0)
                    err[1].append(ci["high"] - r[key] if ci else 0.0)
                seeds = max((by_split[s][p].get("seeds", 1) for s in splits if p in by_split[s]), default=1)
                label = p if seeds <= 1 else f"{p} ({seeds} seeds)"
                ax.bar(xs, vals, width, yerr=err, capsize=2, label=label, color=colors[j % len(colors)],
                       error_kw={"elinewidth": 1})
            ax.set_xticks(x, splits)
            ax.set_title(panel_title)
            ax.grid(axis="y", alpha=0.3)
        axes[0].set_ylim(0, 1)
        axes[0].yaxis.set_major_formatter(matplotlib.ticker.PercentFormatter(1.0))
        handles, labels = axes[0].get_legend_handles_labels()
        rows = -(-len(policies) // 5)
        fig.legend(handles, labels, loc="lower center", ncol=min(len(policies), 5), fontsize=8, frameon=False)
        fig.suptitle(title or f"{task}: mean and 95 % bootstrap interval over seeds × episodes")
        fig.tight_layout(rect=(0.0, 0.04 + 0.045 * rows, 1.0, 1.0))
        out_dir.mkdir(parents=True, exist_ok=True)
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
                   help="a stable-baselines3 model file, any algorithm; repeat a NAME (or give a glob) for its "
                        "seeds, pooled into one row (repeatable)")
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
    doc["command"] = "python -m carpool.benchmark " + " ".join(sys.argv[1:] if argv is None else argv)
    written = write_results(doc, out)
    if args.plot:
        written += plot(doc, out)
    print(markdown_table(doc))
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
