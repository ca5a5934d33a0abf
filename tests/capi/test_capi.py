"""The C API (crates/carpool-capi, include/carpool.h) from C and C++ programs.

`make c-examples` builds them into target/c/ (this module runs it, a no-op when they are
current): the lane-keeping examples must print, bit for bit, the reward sum of the same
law stepped in process through `carpool.VectorEnv`; the bad-input program asserts every
error code itself. Each test starts its own `carpool serve`, bounds every wait, and kills
it in a `finally` (the `Server` context).
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import carpool

shm = pytest.importorskip("carpool.shm")

from support.servers import CARPOOL, ROOT, Server, unique  # noqa: E402

if shutil.which("cc") is None or shutil.which("c++") is None:
    pytest.skip("no C/C++ compiler (cc, c++) on PATH: the C API's programs cannot be built", allow_module_level=True)
if not CARPOOL.exists():
    pytest.skip(f"{CARPOOL} not built (make build-cli)", allow_module_level=True)

C_DIR = ROOT / "target" / "c"
N = 16
STEPS = 300


@pytest.fixture(scope="module")
def programs() -> Path:
    """target/c/, built (or found current) by `make c-examples`."""
    out = subprocess.run(
        ["make", "--no-print-directory", "c-examples"], cwd=ROOT, capture_output=True, text=True, timeout=1800
    )
    assert out.returncode == 0, f"make c-examples failed:\n{out.stdout}\n{out.stderr}"
    return C_DIR


@pytest.fixture
def short_config(tmp_path: Path) -> Path:
    """Episodes of 50 steps, so that the run crosses autoresets."""
    p = tmp_path / "short.toml"
    p.write_text("max_episode_steps = 50\n")
    return p


def in_process_sum(config: Path, n: int, steps: int) -> float:
    """The examples' law through carpool.VectorEnv: float32 arithmetic as the C does
    (no FMA), rewards summed as doubles step by step, env by env in index order."""
    env = carpool.VectorEnv(n, config=str(config), num_threads=1)
    try:
        ey, epsi = env.obs_names.index("e_y_m"), env.obs_names.index("e_psi_rad")
        obs, _ = env.reset(seed=0)
        half, one = np.float32(0.5), np.float32(1.0)
        total = 0.0
        for _ in range(steps):
            u = -(half * obs[:, ey] + one * obs[:, epsi])
            a = np.clip(u, np.float32(-1.0), np.float32(1.0)).astype(np.float32).reshape(n, 1)
            obs, reward, *_ = env.step(a)
            assert reward.dtype == np.float32
            for r in reward:
                total += float(r)
        return total
    finally:
        env.close()


@pytest.mark.parametrize("program", ["lane_keeping", "lane_keeping_cpp"])
def test_lane_keeping_matches_in_process_bits(programs: Path, short_config: Path, program: str) -> None:
    with Server(unique("capi"), N, "--config", str(short_config)) as srv:
        out = subprocess.run(
            [str(programs / program), srv.service, str(STEPS)], capture_output=True, text=True, timeout=120
        )
    assert out.returncode == 0, out.stderr
    printed = out.stdout.strip().splitlines()[-1]
    want = in_process_sum(short_config, N, STEPS)
    # %.17g round-trips a double: the text and the value agree, exactly.
    assert (printed, float(printed)) == (f"{want:.17g}", want)


def test_lane_keeping_reports_a_busy_server(programs: Path) -> None:
    with Server(unique("capi-busy"), 8) as srv:
        holder = shm.connect(srv.service, timeout_s=10)
        try:
            for program in ("lane_keeping", "lane_keeping_cpp"):
                out = subprocess.run(
                    [str(programs / program), srv.service, "5"], capture_output=True, text=True, timeout=60
                )
                assert out.returncode == 1, out
                assert "already has a client" in out.stderr and "SERVER_BUSY" in out.stderr, out.stderr
                assert out.stdout == ""
        finally:
            holder.close()


def test_bad_inputs(programs: Path) -> None:
    # The program stops and kills the server itself (its last checks).
    with Server(unique("capi-bad"), N) as srv, Server(unique("capi-same"), N, "--autoreset", "same_step") as same:
        out = subprocess.run(
            [str(programs / "bad_inputs"), srv.service, same.service], capture_output=True, text=True, timeout=120
        )
    lines = out.stdout.strip().splitlines()
    assert out.returncode == 0, out.stdout + out.stderr
    assert lines and lines[-1].endswith(" 0 failed"), out.stdout
    assert not any(line.startswith("FAIL") for line in lines), out.stdout
    assert "final_obs is there" in out.stdout
    for code in ("NULL_ARGUMENT", "WRONG_LENGTH", "CLOSED", "NO_SERVER", "SERVER_BUSY", "TIMEOUT", "SERVER_DIED"):
        assert f"CARPOOL_STATUS_{code}" in out.stdout, code


def test_shm_bench_prints_json(programs: Path) -> None:
    with Server(unique("capi-bench"), 1) as srv:
        out = subprocess.run(
            [str(programs / "shm_bench"), srv.service, "50", "5", "0"], capture_output=True, text=True, timeout=60
        )
    assert out.returncode == 0, out.stderr
    row = json.loads(out.stdout.strip().splitlines()[-1])
    assert row["client"] == "c-shm" and row["num_envs"] == 1 and row["steps"] == 50
    assert 0 < row["median_us"] <= row["p99_us"]


def test_the_guides_program_builds_and_runs(programs: Path, tmp_path: Path) -> None:
    """docs/c-api.md's complete program, compiled and linked as the guide says."""
    guide = (ROOT / "docs" / "c-api.md").read_text()
    block = re.search(r"## A complete program.*?```c\n(.*?)```", guide, re.S)
    assert block, "docs/c-api.md has no C block under 'A complete program'"
    src = tmp_path / "prog.c"
    src.write_text(block.group(1))
    exe = tmp_path / "prog"
    libs = ["-lgcc_s", "-lutil", "-lrt", "-lpthread", "-lm", "-ldl"]
    cc = ["cc", "-std=c11", "-O2", f"-I{ROOT / 'include'}", str(src), str(ROOT / "target/release/libcarpool_capi.a")]
    out = subprocess.run([*cc, *libs, "-o", str(exe)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    with Server(unique("capi-guide"), 8) as srv:
        run = subprocess.run([str(exe), srv.service], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("reward sum "), run.stdout
