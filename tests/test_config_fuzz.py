"""Property-based fuzz tests of task configs (hypothesis).

Every mutated config is either rejected with a ``carpool.ConfigError`` whose message
names the mutated key (or its table), or accepted, and then a few steps give finite
observations and rewards: never an abort, a hang, or an exception outside
``carpool.CarpoolError``.

The keys are not listed here. They are read from the resolved default config
(``BatchEngine.config_toml()``) and from the "expected one of ..." list that an unknown
key's error gives for every table, so a key added to the config is fuzzed the day it
lands, with no change to this file.

Sizes that scale memory or time (pool size, road length / spacing, point files,
sub-steps) must be rejected before anything is allocated. That is tested twice: in this
process (an allocation abort would end the test run, which fails it loudly), and in a
child process with an address-space limit, whose exit status and output the parent
reads (so a regression is reported as a failing test, not a dead pytest).
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import textwrap
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import carpool
from carpool import _core

ROOT = Path(__file__).resolve().parent.parent
TASKS = ROOT / "configs" / "tasks"

# ---------------------------------------------------------------------------
# The keys, from the code itself.


@lru_cache(maxsize=None)
def default_config() -> dict[str, Any]:
    return tomllib.loads(_core.BatchEngine(1).config_toml())


def _leaves(table: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in table.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(_leaves(v, path + "."))
        else:
            out.append((path, v))
    return out


# Tables whose keys are names the user chooses, not fields: split names (and a split's
# `set`, which takes any config key) and controller names. Their keys come from the
# defaults' leaves, and their own checks have tests in test_tasks.py.
FREE_FORM_TABLES = ("splits", "controllers")


def _tables(table: dict[str, Any], prefix: str = "") -> list[str]:
    out = [prefix.rstrip(".")] if prefix else [""]
    for k, v in table.items():
        if isinstance(v, dict) and f"{prefix}{k}" not in FREE_FORM_TABLES:
            out.extend(_tables(v, f"{prefix}{k}."))
    return out


_EXPECTED = re.compile(r"expected (?:one of )?(.*)")


def _fields_of(table: str) -> list[str]:
    """Every key a table accepts, from the error an unknown key gets."""
    probe = f"{table}.zz_fuzz_probe" if table else "zz_fuzz_probe"
    try:
        _core.BatchEngine(1, overrides={probe: 1})
    except carpool.ConfigError as e:
        m = _EXPECTED.search(str(e))
        assert m, f"the unknown-key error of `{probe}` lists no fields: {e}"
        return re.findall(r"`([^`]+)`", m.group(1))
    raise AssertionError(f"unknown key `{probe}` was accepted")


@lru_cache(maxsize=None)
def all_keys() -> tuple[str, ...]:
    """Dotted paths of every leaf of the default config, and of every key the tables
    accept that the default leaves out (optional tables such as randomization.speed)."""
    cfg = default_config()
    keys = {path for path, _ in _leaves(cfg)}
    for table in _tables(cfg):
        for f in _fields_of(table):
            path = f"{table}.{f}" if table else f
            if not any(k == path or k.startswith(path + ".") for k in keys):
                keys.add(path)
    return tuple(sorted(keys))


def test_the_key_list_covers_the_config():
    keys = all_keys()
    # A few that must be there: from the defaults, and optional ones from the field lists.
    for k in ("dt_s", "tire", "friction", "road.pool_size", "road.spec.length_m", "road.spec.ds_m",
              "init.lateral_offset_m", "randomization.mass.low", "randomization.speed",
              "randomization.friction", "observation.preview_distances_m", "observation.history_steps",
              "reward.off_lane_penalty"):
        assert k in keys, k
    assert len(keys) >= 45


# ---------------------------------------------------------------------------
# Values.

MAGNITUDES = [0, -0.0, 1, -1, 2, 0.5, 1e-300, 5e-324, -1e-300, 1e300, -1e300, 1e39, 1e20, 1e9,
              1e7, 1e5, 1000, 100, 10, 0.001, 3.14159, 7.0, 2**31, 2**32, 4_000_000_000,
              2**63 - 1, -(2**63), math.inf, -math.inf, math.nan]
STRINGS = ["", "nan", "inf", "-inf", "1e300", "linear", "fiala", "rk4", "euler", "error", "zero",
           "uniform", "normal", "log_uniform", "segments", "csv", "generated", "sedan", "suv",
           "/dev/zero", "/nonexistent/x.toml", "x" * 300]
OTHERS = [True, False, [], [1.0], [1.0, "a"], [0.0, 10.0, 1e300], {}, {"a": 1},
          {"kind": "bogus"}, {"dist": "uniform", "low": 0.5, "high": 2.0}, [{"name": "suv"}]]

NEAR = [0, 0.01, 0.1, 0.5, 0.9, 1, 1.1, 2, 3, 10, 100, 1000, -1, 1e-3]
values = st.one_of(
    st.sampled_from(MAGNITUDES),
    st.sampled_from(STRINGS),
    st.sampled_from(OTHERS),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.builds(lambda s, v: s * v, st.sampled_from([-1.0, 1.0]), st.sampled_from([0.3, 0.9, 1.1, 3.0])),
)
dists = st.fixed_dictionaries(
    {"dist": st.sampled_from(["uniform", "normal", "log_uniform"]),
     "low": st.sampled_from(MAGNITUDES), "high": st.sampled_from(MAGNITUDES)},
    optional={"relative": st.booleans(), "std": st.sampled_from(MAGNITUDES),
              "mean": st.sampled_from(MAGNITUDES)},
)


@st.composite
def mutations(draw) -> dict[str, Any]:
    """1 to 3 keys set to odd values, sometimes a near-miss of the default, sometimes an
    unknown key or a table where a value goes."""
    keys = all_keys()
    defaults = dict(_leaves(default_config()))
    out: dict[str, Any] = {}
    for _ in range(draw(st.sampled_from([1, 1, 1, 2, 3]))):
        key = draw(st.sampled_from(keys))
        kind = draw(st.integers(0, 11))
        default = defaults.get(key)
        if kind == 0:
            key = key.rsplit(".", 1)[0] + ".zz_unknown" if "." in key else "zz_unknown"
            value = draw(values)
        elif kind == 1 or (kind < 8 and key not in defaults):
            value = draw(dists)
        elif kind < 8 and isinstance(default, (int, float)) and not isinstance(default, bool):
            # A near miss of the default: most are legal, some just past a bound.
            value = type(default)(default * draw(st.sampled_from(NEAR))) if default else draw(st.sampled_from(NEAR))
        elif kind < 8 and isinstance(default, list) and all(
            isinstance(x, (int, float)) and not isinstance(x, bool) for x in default
        ):  # a list of numbers (a list of tables, such as presets, gets other values)
            value = [x * draw(st.sampled_from(NEAR)) for x in default][: draw(st.integers(0, 20))]
        else:
            value = draw(values)
        out[key] = value
    return out


# ---------------------------------------------------------------------------
# The property.


def _names(key: str) -> list[str]:
    """What an error about `key` may name: its dotted path, its leaf, or its table."""
    leaf = key.rsplit(".", 1)[-1]
    names = [key, leaf]
    if "." in key:
        names.append(key.rsplit(".", 1)[0])
    return names


def check_config(overrides: dict[str, Any], steps: int = 4) -> str:
    """Builds and steps one config; returns "rejected" or "accepted"."""
    try:
        # On the resolved default, so that a key inside `road.spec` keeps its `kind`.
        env = carpool.VectorEnv(2, config=default_config(), **overrides)
    except carpool.ConfigError as e:
        msg = str(e)
        assert any(n in msg for k in overrides for n in _names(k)), (
            f"the error names none of the mutated keys {list(overrides)}: {msg}")
        return "rejected"
    try:
        obs, _ = env.reset(seed=0)
        assert np.isfinite(obs).all(), obs
        params = env.get_params()
        for name, v in params.items():
            assert np.isfinite(v).all(), (name, v)
        rng = np.random.default_rng(0)
        for _ in range(steps):
            action = rng.uniform(-1, 1, env.action_space.shape).astype(np.float32)
            obs, rew, _, _, _ = env.step(action)
            assert np.isfinite(obs).all(), obs
            assert np.isfinite(rew).all(), rew
    finally:
        env.close()
    return "accepted"


@pytest.mark.timeout(600)
@settings(max_examples=250, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mutations())
# Found by CI: a bad value a split sets is named by its key under `splits.<name>.set`.
@example({"splits.extreme.set.randomization.speed.high": 300.0})
def test_mutated_default_config_is_rejected_or_runs(overrides):
    check_config(overrides)


@pytest.mark.timeout(600)
@settings(max_examples=60, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(p.name for p in TASKS.glob("*.toml"))), mutations())
# Found by make test: a split override on a task without splits changes the default split.
@example("lane_keeping_nominal.toml", {"splits.nominal.eval_seed": 0})
def test_mutated_shipped_task_files_are_rejected_or_run(name, overrides):
    config = tomllib.loads((TASKS / name).read_text())
    try:
        env = carpool.VectorEnv(2, config=config, **overrides)
    except carpool.ConfigError as e:
        assert any(n in str(e) for k in overrides for n in _names(k)), str(e)
        return
    try:
        obs, _ = env.reset(seed=1)
        assert np.isfinite(obs).all()
        obs, rew, _, _, _ = env.step(np.zeros(env.action_space.shape, np.float32))
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
    finally:
        env.close()


def test_every_shipped_task_file_runs():
    for path in sorted(TASKS.glob("*.toml")):
        env = carpool.VectorEnv(2, config=path)
        obs, _ = env.reset(seed=0)
        assert np.isfinite(obs).all(), path
        env.close()


# ---------------------------------------------------------------------------
# Sizes that scale memory or time: rejected before allocation.


def _risky_cases(tmp: Path) -> list[tuple[str, dict[str, Any]]]:
    """(the key the error must name, overrides) for configs that would allocate without
    bound or run forever if they were accepted."""
    big = tmp / "big.csv"
    with open(big, "wb") as f:  # sparse: no disk used
        f.truncate((64 << 20) + 1)
    many = tmp / "many.csv"
    many.write_text("".join(f"{i}.0,0.0\n" for i in range(1_000_001)))
    csv = lambda p: {"road.spec": {"kind": "csv", "path": str(p)}}  # noqa: E731
    gen = {"kind": "generated", "max_curvature_1pm": 0.01, "max_curvature_rate_1pm2": 0.001}
    return [
        ("pool_size", {"road.pool_size": 2**63 - 1}),
        ("pool_size", {"road.pool_size": 100_000}),
        ("length_m", {"road.spec.length_m": 1e9}),
        ("length_m", {"road.spec.length_m": 1e7}),
        ("length_m", {"road.spec.length_m": 1e300}),
        ("ds_m", {"road.spec.ds_m": 1e-6}),
        ("min_segment_length_m", {"road.spec.min_segment_length_m": 1e-9}),
        ("path", csv("/dev/zero")),
        ("path", csv(big)),
        ("path", csv(many)),
        ("substeps", {"substeps": 4_000_000_000}),
        ("max_episode_steps", {"max_episode_steps": 4_000_000_000}),
        ("preview_distances_m", {"observation.preview_distances_m": [1e300]}),
        ("preview_distances_m", {"observation.preview_distances_m": [1.0] * 1000}),
        ("presets", {"randomization.presets": [{"name": "suv"}] * 5000}),
        ("history_steps", {"observation.history_steps": 4_000_000_000}),
        ("history_steps", {"observation.history_steps": 2**63 - 1}),
        ("angle_rad", {"road.spec": {"kind": "segments", "segments": [
            {"kind": "arc", "radius_m": 100.0, "angle_rad": 1e300, "direction": "left"}]}}),
        ("length_m", {"road.spec": dict(gen, length_m=1e9, ds_m=1000.0)}),
        ("vehicle", {"vehicle": "/dev/zero"}),
    ]


def _check_risky(key: str, overrides: dict[str, Any]) -> str:
    try:
        carpool.VectorEnv(2, config=default_config(), **overrides).close()
    except carpool.ConfigError as e:
        assert key in str(e), str(e)
        return "rejected"
    return "accepted"


def test_size_limits_reject_before_allocation_in_process(tmp_path):
    for key, overrides in _risky_cases(tmp_path):
        assert _check_risky(key, overrides) == "rejected", (key, overrides)
    with pytest.raises(carpool.ConfigError, match=r"/dev/zero.*not a regular file"):
        carpool.VectorEnv(2, config="/dev/zero")


CHILD = textwrap.dedent("""
    import json, resource, sys
    from pathlib import Path
    # An address-space cap: an unbounded allocation fails here instead of taking the box.
    cap = 6 << 30
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    sys.path.insert(0, sys.argv[1])
    import test_config_fuzz as t
    extra = json.loads(sys.argv[3])
    cases = t._risky_cases(Path(sys.argv[2])) + [tuple(c) for c in extra]
    for key, overrides in cases:
        print(json.dumps([key, t._check_risky(key, overrides)]), flush=True)
    print("done", flush=True)
""")


def _run_child(tmp: Path, extra: list[Any]) -> list[str]:
    env = dict(os.environ, OMP_NUM_THREADS="1", RAYON_NUM_THREADS="2")
    out = subprocess.run([sys.executable, "-c", CHILD, str(Path(__file__).parent), str(tmp), json.dumps(extra)],
                         capture_output=True, text=True, timeout=240, env=env)
    assert out.returncode == 0, f"child died (status {out.returncode}):\n{out.stdout}\n{out.stderr[-4000:]}"
    lines = out.stdout.splitlines()
    assert lines and lines[-1] == "done", out.stdout + out.stderr[-4000:]
    return lines[:-1]


@pytest.mark.timeout(300)
def test_size_limits_reject_before_allocation_in_a_child_process(tmp_path):
    lines = _run_child(tmp_path, [])
    assert len(lines) == len(_risky_cases(tmp_path))
    for line in lines:
        key, outcome = json.loads(line)
        assert outcome == "rejected", line


SIZE_KEYS = ["road.pool_size", "road.spec.length_m", "road.spec.ds_m", "road.spec.min_segment_length_m",
             "substeps", "max_episode_steps", "observation.history_steps"]
huge = st.sampled_from([2**31, 2**32, 4_000_000_000, 2**62, 1e9, 1e12, 1e300, 1e-6, 1e-9, 1e-300])


@pytest.mark.timeout(600)
@settings(max_examples=3, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(SIZE_KEYS), huge), min_size=6, max_size=6))
def test_random_huge_sizes_in_a_child_process(tmp_path, picks):
    # Each pick alone, then all of them at once: the child must survive them all, and
    # reject each (a tiny road length is the one legal value here).
    extra = [[k.rsplit(".", 1)[-1], {k: v}] for k, v in picks] + [["", dict(picks)]]
    lines = _run_child(tmp_path, extra)
    outcomes = [json.loads(line)[1] for line in lines[len(_risky_cases(tmp_path)):]]
    assert len(outcomes) == len(extra), lines
    for (k, v), outcome in zip(picks, outcomes):
        legal = k == "road.spec.length_m" and v < 1
        assert outcome == "rejected" or legal, (k, v, outcome)
