"""Config errors seen from Python (issues 15 and 16): every error names the file, the key
and the value, as a ``carpool.ConfigError``; absurd values are rejected; nothing aborts."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

import carpool
from carpool import dynamics

ROOT = Path(__file__).resolve().parent.parent
SEDAN = (ROOT / "configs" / "vehicles" / "sedan.toml").read_text()
GENERATED = ('[road.spec]\nkind = "generated"\nlength_m = 1500.0\nmax_curvature_1pm = 0.01\n'
             "max_curvature_rate_1pm2 = 0.001\n")


def task_file(tmp_path: Path, text: str, name: str = "task.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def rejected(config, *parts: str, **overrides) -> str:
    with pytest.raises(carpool.ConfigError) as info:
        carpool.VectorEnv(2, config=config, **overrides)
    msg = str(info.value)
    assert isinstance(info.value, carpool.CarpoolError)
    for p in parts:
        assert p in msg, f"`{p}` not named: {msg}"
    return msg


# ---------------------------------------------------------------------------
# Road, vehicle, preset and CSV errors name the file.


def test_road_errors_name_the_task_file(tmp_path):
    seg = ('[road.spec]\nkind = "segments"\n[[road.spec.segments]]\nkind = "straight"\n'
           "length_m = -3.0\n")
    p = task_file(tmp_path, seg)
    rejected(p, str(p), "`road.spec.segments[0].length_m` = -3")
    p = task_file(tmp_path, GENERATED.replace("1500.0", "[1.0]"))
    rejected(p, str(p), "`road.spec.length_m` = [1.0]", "invalid type: sequence, expected f64")
    p = task_file(tmp_path, GENERATED + "lane_width_m = 1e-300\n")
    rejected(p, str(p), "`road.spec.lane_width_m` = 1e-300")
    p = task_file(tmp_path, '[road.spec]\nkind = "segments"\nclosed = true\n[[road.spec.segments]]\n'
                            'kind = "straight"\nlength_m = 10.0\n')
    rejected(p, str(p), "`road.spec.closed` = true", "does not close")


def test_csv_errors_name_the_task_file_and_the_csv_file(tmp_path):
    csv = tmp_path / "points.csv"
    csv.write_text("x_m,y_m\n0,0\n1,zz\n")
    p = task_file(tmp_path, f'[road.spec]\nkind = "csv"\npath = "{csv}"\n')
    rejected(p, str(p), "`road.spec.path`", str(csv), "line 3", "`y_m` = `zz`")
    p = task_file(tmp_path, '[road.spec]\nkind = "csv"\npath = "/nonexistent/road.csv"\n')
    rejected(p, str(p), "`road.spec.path`", "/nonexistent/road.csv")
    p = task_file(tmp_path, '[road.spec]\nkind = "csv"\npath = "/dev/zero"\n')
    rejected(p, str(p), "/dev/zero", "not a regular file")


def test_vehicle_and_preset_errors_name_the_task_file_the_key_and_the_preset_file(tmp_path):
    heavy = tmp_path / "heavy.toml"
    heavy.write_text(SEDAN.replace("mass_kg = 1573.0", "mass_kg = 1e300"))
    p = task_file(tmp_path, f'vehicle = "{heavy}"\n')
    rejected(p, str(p), "`vehicle`", str(heavy), "`mass_kg` = 1e300", "[0.1, 1000000] kg")
    typo = tmp_path / "typo.toml"
    typo.write_text(SEDAN.replace("lf_m", "lf"))
    p = task_file(tmp_path, f'[randomization]\npresets = [{{ name = "sedan" }}, {{ name = "{typo}" }}]\n')
    rejected(p, str(p), "`randomization.presets[1].name`", str(typo), "unknown field `lf`")
    p = task_file(tmp_path, 'vehicle = "hovercraft"\n')
    rejected(p, str(p), "`vehicle` = \"hovercraft\"", "unknown vehicle preset")


def test_overrides_are_named_as_such(tmp_path):
    p = task_file(tmp_path, "speed_mps = 12.0\n")
    msg = rejected(p, str(p), "(with overrides)", "`dt_s` = 1e300", dt_s=1e300)
    assert "[0.0001, 1]" in msg
    rejected({"road": {"pool_size": 2**63 - 1}}, "config", "`road.pool_size` = 9223372036854775807")


def test_a_task_file_that_is_a_device_is_an_error():
    rejected("/dev/zero", "/dev/zero", "not a regular file")


# ---------------------------------------------------------------------------
# Issue 15: tire and friction.


@pytest.mark.parametrize("friction, shown", [(0.0, "0"), (-1.0, "-1"), (math.nan, "NaN"), (math.inf, "inf"),
                                             (-math.inf, "-inf"), (1e-300, "1e-300"), (11.0, "11")])
@pytest.mark.parametrize("tire", ["linear", "fiala"])
def test_bad_friction_names_file_key_and_value(tmp_path, tire, friction, shown):
    # Python's repr of nan, inf, -inf is valid TOML.
    p = task_file(tmp_path, f'tire = "{tire}"\nfriction = {friction!r}\n')
    rejected(p, str(p), f"`friction` = {shown}", "[0.01, 10]")
    rejected(None, "config", f"`friction` = {shown}", tire=tire, friction=friction)


def test_unknown_tire_names_file_key_and_value(tmp_path):
    p = task_file(tmp_path, 'tire = "slicks"\n')
    rejected(p, str(p), "`tire` = \"slicks\"", "unknown variant `slicks`", "`linear`", "`fiala`")
    rejected(None, "`tire` = \"slicks\"", tire="slicks")
    rejected(None, "`tire` = 7", tire=7)


# ---------------------------------------------------------------------------
# Issue 16: absurd values, randomized ranges, simulate.


@pytest.mark.parametrize("key, value, shown", [
    ("dt_s", 1e300, "1e300"),
    ("speed_mps", 1e39, "1e39"),
    ("init.lateral_offset_m", 1e20, "1e20"),
    ("init.heading_offset_rad", 1e300, "1e300"),
    ("substeps", 4_000_000_000, "4000000000"),
    ("max_episode_steps", 4_000_000_000, "4000000000"),
    ("road.spec.ds_m", 1e-6, "1e-6"),
    ("road.spec.length_m", 1e9, "1000000000"),
    ("road.pool_size", 2**63 - 1, "9223372036854775807"),
])
def test_absurd_values_are_rejected(key, value, shown):
    # On the resolved default (a partial `road.spec` has no `kind`).
    default = tomllib.loads(carpool._core.BatchEngine(1).config_toml())
    rejected(default, f"`{key}` = {shown}", **{key: value})


@pytest.mark.parametrize("text, shown, why", [
    ("-1", "`observation.history_steps` = -1", "expected u32"),
    ("2.5", "`observation.history_steps` = 2.5", "expected u32"),
    ('"4"', '`observation.history_steps` = "4"', "expected u32"),
    ("true", "`observation.history_steps` = true", "expected u32"),
    ("65", "`observation.history_steps` = 65", "[0, 64]"),
    ("4000000000", "`observation.history_steps` = 4000000000", "[0, 64]"),
    ("99999999999", "`observation.history_steps` = 99999999999", "expected u32"),
])
def test_bad_history_steps_name_file_key_and_value(tmp_path, text, shown, why):
    p = task_file(tmp_path, f"[observation]\nhistory_steps = {text}\n")
    rejected(p, str(p), shown, why)
    value = tomllib.loads(f"v = {text}")["v"]
    rejected(None, "config", shown, why, **{"observation.history_steps": value})


def test_randomized_speed_obeys_the_speed_range():
    # The case: accepted before, get_params reported negative speeds.
    speed = {"dist": "uniform", "low": -5.0, "high": -1.0, "relative": False}
    rejected(None, "`randomization.speed` = [-5, -1]", "[0, 150] m/s", **{"randomization.speed": speed})
    ok = {"dist": "uniform", "low": 0.0, "high": 30.0, "relative": False}
    env = carpool.VectorEnv(8, **{"randomization.speed": ok})
    env.reset(seed=0)
    speeds = env.get_params()["speed_mps"]
    assert np.all((speeds >= 0) & (speeds <= 30)), speeds
    env.close()


def test_kinematic_simulate_rejects_negative_speeds():
    u = np.array([[5.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    with pytest.raises(carpool.InputError, match=r"`inputs`\[1, 0\] = -1: must be >= 0"):
        dynamics.simulate("kinematic", "sedan", np.zeros(3), u, 0.1)
    out = dynamics.simulate("kinematic", "sedan", np.zeros(3), np.zeros((2, 3)), 0.1)
    assert np.all(out == 0.0)
    with pytest.raises(carpool.InputError, match=r"`input`\[0, 0\] = -1: must be >= 0"):
        dynamics.derivative("kinematic", "sedan", np.zeros(3), [-1.0, 0.0, 0.0])


def test_simulate_bounds_substeps_and_friction():
    u = np.array([[10.0, 0.0]])
    with pytest.raises(carpool.ConfigError, match=r"`substeps` = 10001.*\[1, 10000\]"):
        dynamics.simulate("dynamic", "sedan", np.zeros(5), u, 0.1, substeps=10_001)
    with pytest.raises(carpool.ConfigError, match=r"`friction` = 1e-300"):
        carpool._core.simulate("dynamic", "sedan", np.zeros(5), u, 0.1, None, None, None, "fiala", 1e-300)
