"""The command line from the Python package: the ``carpool`` console script and
``python -m carpool`` run the CLI compiled into the extension, with the same output,
files and exit status as the binary of a checkout (``target/release/carpool``); and a
wheel installed into a fresh venv carries it.

Servers use their own service names, bounded waits and are stopped in ``with``; nothing
binds to the network.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import numpy as np
import pytest
from support.servers import CARPOOL, ROOT, Server, unique

import carpool

MODULE = [sys.executable, "-m", "carpool"]
SCRIPT = Path(sysconfig.get_path("scripts")) / "carpool"
TASK = ROOT / "configs" / "tasks" / "lane_keeping.toml"
TIMEOUT_S = 120

needs_binary = pytest.mark.skipif(not CARPOOL.exists(), reason=f"{CARPOOL} not built (make build-cli)")


def run(cmd: list[str], *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=TIMEOUT_S, cwd=cwd)


def md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def test_version_is_the_package_version_from_the_module_and_the_script() -> None:
    want = f"carpool {carpool.__version__}"
    for cmd in (MODULE, [str(SCRIPT)]):
        r = run(cmd, "--version")
        assert (r.returncode, r.stdout.strip()) == (0, want), (cmd, r)


@needs_binary
def test_version_and_help_match_the_binary() -> None:
    for args in (["--version"], ["--help"], ["rollout", "--help"], ["serve", "--help"]):
        a, b = run(MODULE, *args), run([str(CARPOOL)], *args)
        assert (a.returncode, a.stdout) == (b.returncode, b.stdout), args


@needs_binary
def test_rollout_writes_the_binarys_bytes(tmp_path: Path) -> None:
    args = ["rollout", "--config", str(TASK), "--num-envs", "64", "--steps", "50", "--threads", "2", "-q"]
    a, b = tmp_path / "module.csv", tmp_path / "binary.csv"
    ra = run(MODULE, *args, "--out", str(a))
    rb = run([str(CARPOOL)], *args, "--out", str(b))
    assert ra.returncode == rb.returncode == 0, (ra.stderr, rb.stderr)
    assert md5(a) == md5(b)


@needs_binary
def test_a_bad_config_gives_the_binarys_error_and_exit_status(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("dt_s = -1.0\n")
    a, b = run([str(SCRIPT)], "check-config", str(bad)), run([str(CARPOOL)], "check-config", str(bad))
    assert a.returncode == b.returncode == 2, (a, b)
    assert a.stderr == b.stderr and "dt_s" in a.stderr, a.stderr
    # An unknown option: clap's message and status, not a Python traceback.
    a, b = run(MODULE, "rollout", "--no-such-option"), run([str(CARPOOL)], "rollout", "--no-such-option")
    assert (a.returncode, a.stderr) == (b.returncode, b.stderr) and a.returncode == 2
    assert "Traceback" not in a.stderr


def test_serve_from_the_console_script_serves_the_in_process_bits_and_stops_on_sigterm() -> None:
    shm = pytest.importorskip("carpool.shm")
    n = 8
    with Server(unique("cli-script"), n, command=[str(SCRIPT)]) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        ref = carpool.VectorEnv(n, num_threads=1)
        try:
            o1, _ = env.reset(seed=3)
            o2, _ = ref.reset(seed=3)
            np.testing.assert_array_equal(o1, o2)
            a = np.full((n, 1), 0.25, np.float32)
            np.testing.assert_array_equal(env.step(a)[0], ref.step(a)[0])
        finally:
            env.close()
            ref.close()
        srv.stop()
        assert srv.proc.wait(10) == 0, "".join(srv.log)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_wheel_in_a_fresh_venv_has_the_command_line(tmp_path: Path) -> None:
    maturin = Path(sys.executable).parent / "maturin"
    if not maturin.exists():
        pytest.skip("maturin is not installed")
    # The target dir `make build-py` builds the extension in: the wheel reuses it.
    env = {**os.environ, "CARGO_TARGET_DIR": str(ROOT / "target")}
    env.pop("VIRTUAL_ENV", None)
    wheels = tmp_path / "wheels"
    r = subprocess.run(
        [str(maturin), "build", "--release", "--interpreter", sys.executable, "--out", str(wheels)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=840,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    (wheel,) = wheels.glob("carpool-*.whl")
    with zipfile.ZipFile(wheel) as z:
        entry_points = next(n for n in z.namelist() if n.endswith("entry_points.txt"))
        assert "carpool=carpool.__main__:main" in z.read(entry_points).decode().replace(" ", "")
    fresh = tmp_path / "venv"
    venv.create(fresh, with_pip=True)
    py = fresh / "bin" / "python"
    r = run([str(py), "-m", "pip", "install", "--no-deps", "--no-index", str(wheel)])
    assert r.returncode == 0, r.stderr
    # carpool's own dependencies (numpy, gymnasium) from this venv, after the fresh
    # venv's site-packages: carpool itself comes from the wheel (this venv's editable
    # install is a .pth file there, which a path added this way does not run).
    fresh_site = Path(run([str(py), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"]).stdout.strip())
    (fresh_site / "zz-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    where = run([str(py), "-c", "import carpool; print(carpool.__file__)"])
    assert where.returncode == 0 and where.stdout.startswith(str(fresh)), where
    script = fresh / "bin" / "carpool"
    r = run([str(script), "--version"])
    assert (r.returncode, r.stdout.strip()) == (0, f"carpool {carpool.__version__}"), r
    out = tmp_path / "fresh.csv"
    r = run(
        [
            str(script),
            "rollout",
            "--config",
            "carpool/LaneKeeping-v0",
            "--num-envs",
            "16",
            "--steps",
            "20",
            "-q",
            "--out",
            str(out),
        ],
        cwd=tmp_path,
    )
    assert r.returncode == 0 and out.stat().st_size > 0, r.stderr
    shutil.rmtree(fresh)
