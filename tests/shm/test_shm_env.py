"""carpool over shared memory: `carpool serve` + `carpool.shm.connect`.

Every test uses its own service name (pid + counter), bounds every wait, and
kills its subprocesses in a `finally`. Nothing binds to the network.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import carpool
from support import protocol as L

shm = pytest.importorskip("carpool.shm")

from support.servers import CARPOOL, Server, unique  # noqa: E402
from support.raw_client import RawClient
from support.trajectories import assert_steps_equal

if not CARPOOL.exists():
    pytest.skip(f"{CARPOOL} not built (make build-cli)", allow_module_level=True)

ALL_INFO = ("reward_terms", "params", "status")


@pytest.fixture
def short_config(tmp_path: Path) -> Path:
    p = tmp_path / "short.toml"
    p.write_text("max_episode_steps = 30\n")
    return p


def print_layout(n: int, autoreset: str) -> dict:
    out = subprocess.run(
        [str(CARPOOL), "serve", "--print-layout", "--num-envs", str(n), "--autoreset", autoreset],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    return json.loads(out.stdout)


# --------------------------------------------------------------------- layout
@pytest.mark.parametrize("n", [1, 37, 4096])
@pytest.mark.parametrize("autoreset", ["next_step", "same_step"])
def test_python_layout_matches_rust(n: int, autoreset: str) -> None:
    rust = print_layout(n, autoreset)
    assert rust["protocol_version"] == L.PROTOCOL_VERSION
    lay = rust["layout"]
    py = L.StepLayout.new(n, lay["obs_dim"], lay["n_terms"], autoreset == "same_step")
    assert py.to_json() == lay
    assert L.ResetLayout.new(n).to_json() == rust["reset_layout"]
    ours = L.header_layout_json()
    for name in ("RequestHeader", "ResponseHeader"):
        assert ours[name] == rust["headers"][name], name
    assert rust["headers"]["Block64"] == {"size": 64, "align": 64}
    assert ours["Block64"]["size"] == 64
    for k in ("obs", "reward", "terminated", "truncated", "terms", "status", "final_obs"):
        assert lay[k] is None or lay[k] % 64 == 0


# ------------------------------------------------------------------ same bits
@pytest.mark.parametrize("mode", ["next_step", "same_step"])
def test_same_seed_same_bits_as_in_process(mode: str, short_config: Path) -> None:
    n = 33
    with Server(unique("bits"), n, "--config", str(short_config), "--autoreset", mode) as srv:
        remote = shm.connect(srv.service, timeout_s=10, info_keys=ALL_INFO)
        local = carpool.VectorEnv(n, config=str(short_config), autoreset_mode=mode, num_threads=1, info_keys=ALL_INFO)
        try:
            lay = remote.core.layout
            assert lay == L.StepLayout.new(n, lay["obs_dim"], lay["n_terms"], mode == "same_step").to_json()
            assert remote.single_observation_space == local.single_observation_space
            assert remote.single_action_space == local.single_action_space
            assert remote.obs_names == local.obs_names and remote.param_names == local.param_names
            assert remote.autoreset_mode == local.autoreset_mode
            o1, i1 = remote.reset(seed=11)
            o2, i2 = local.reset(seed=11)
            np.testing.assert_array_equal(o1.view(np.uint32), o2.view(np.uint32))
            rng = np.random.default_rng(0)
            ended = 0
            for _ in range(70):
                a = rng.uniform(-1, 1, size=(n, 1)).astype(np.float32)
                r1 = remote.step(a)
                r2 = local.step(a)
                for x, y in zip(r1[:4], r2[:4]):
                    assert x.dtype == y.dtype and x.shape == y.shape
                    np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8))
                assert_infos_equal(r1[4], r2[4])
                ended += int((r2[2] | r2[3]).sum())
            assert ended > 0
            mask = np.arange(n) % 4 == 0
            o1, _ = remote.reset(seed=[100 + i for i in range(n)], options={"reset_mask": mask})
            o2, _ = local.reset(seed=[100 + i for i in range(n)], options={"reset_mask": mask})
            np.testing.assert_array_equal(o1, o2)
            for k, v in local.get_params().items():
                np.testing.assert_array_equal(remote.get_params()[k], v)
        finally:
            remote.close()
            local.close()


def assert_infos_equal(a: dict, b: dict, path: str = "infos") -> None:
    assert set(a) == set(b), f"{path}: {sorted(a)} != {sorted(b)}"
    for k, v in b.items():
        if isinstance(v, dict):
            assert_infos_equal(a[k], v, f"{path}.{k}")
        elif isinstance(v, np.ndarray) and v.dtype == object:
            for x, y in zip(a[k], v):
                assert (x is None and y is None) or np.array_equal(x, y), f"{path}.{k}"
        else:
            np.testing.assert_array_equal(a[k], v, err_msg=f"{path}.{k}")


def mapping_of(address: int) -> str:
    """The path of the memory mapping of this process that holds ``address``."""
    with open("/proc/self/maps") as f:
        for line in f:
            parts = line.split()
            lo, hi = (int(x, 16) for x in parts[0].split("-"))
            if lo <= address < hi:
                return parts[5] if len(parts) > 5 else ""
    return ""


def test_copy_false_returns_views_and_wrappers_work() -> None:
    n = 16
    with Server(unique("views"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10, copy=False, info_keys=("reward_terms", "status"))
        try:
            env.reset(seed=0)
            a = np.zeros((n, 1), np.float32)
            obs, rew, term, trunc, _ = env.step(a)
            assert not obs.flags.writeable and not obs.flags.owndata
            # Zero copy: the arrays are views on the reply sample, in the server's
            # shared-memory segment (iceoryx2 maps it from /dev/shm), not copies.
            for arr in (obs, rew, term, trunc):
                assert mapping_of(arr.ctypes.data).startswith("/dev/shm/"), mapping_of(arr.ctypes.data)
            assert mapping_of(np.zeros(1).ctypes.data) == "" or not mapping_of(np.zeros(1).ctypes.data).startswith(
                "/dev/shm/"
            )
            with pytest.raises(ValueError, match="read-only"):
                obs[0, 0] = 1.0
            kept = obs.copy()
            env.step(a)
            env.step(a)
            env.close()
            # copy=True: a result stays as it was.
            env = shm.connect(srv.service, timeout_s=10, copy=True)
            env.reset(seed=0)
            obs, *_ = env.step(a)
            np.testing.assert_array_equal(obs, kept)
            snap = obs.copy()
            env.step(a + 0.5)
            np.testing.assert_array_equal(obs, snap)
            env.close()
            # Gymnasium's vector wrappers over shared memory.
            env = RecordEpisodeStatistics(shm.connect(srv.service, timeout_s=10))
            env.reset(seed=1)
            for _ in range(5):
                env.step(env.action_space.sample())
            env.close()
        finally:
            env.close()


def test_sb3_adapter_over_shm() -> None:
    sb3 = pytest.importorskip("carpool.sb3")
    n = 4
    with Server(unique("sb3"), n, "--autoreset", "same_step") as srv:
        venv = sb3.CarpoolVecEnv(shm.connect(srv.service, timeout_s=10))
        try:
            obs = venv.reset()
            assert obs.shape == (n, len(venv.venv.obs_names))
            obs, rew, done, infos = venv.step(np.zeros((n, 1), np.float32))
            assert rew.shape == (n,) and len(infos) == n
        finally:
            venv.close()


# ----------------------------------------------------------------- bad input
def test_bad_messages_get_error_replies_and_change_nothing() -> None:
    n = 8
    with Server(unique("bad"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        ref = carpool.VectorEnv(n, num_threads=1)
        try:
            env.reset(seed=4)
            ref.reset(seed=4)
            core = env.core
            acts = np.zeros((n, 1), np.float32).tobytes()
            with pytest.raises(shm.ShmProtocolError, match="protocol version 7"):
                core.raw_request(L.CMD_STEP, acts, version=7, n_values=n)
            with pytest.raises(shm.ShmProtocolError, match="num_envs = 9"):
                core.raw_request(L.CMD_STEP, acts, num_envs=9, n_values=9)
            with pytest.raises(shm.ShmProtocolError, match="oversized"):
                core.raw_request(L.CMD_STEP, bytes(64 * 50), n_values=n)
            with pytest.raises(shm.ShmProtocolError, match="unknown command 42"):
                core.raw_request(42)
            bad = np.zeros((n, 1), np.float32)
            bad[2, 0] = np.inf
            with pytest.raises(carpool.InputError, match="inf for env 2"):
                env.step(bad)
            assert_steps_equal(env, ref, steps=5, seed=1)
        finally:
            env.close()
            ref.close()


# -------------------------------------------------------------------- faults
def test_the_gil_is_released_while_a_step_waits() -> None:
    # A slow server (a large N on one thread); another Python thread notes the time as
    # often as it can meanwhile. A step that held the GIL would leave a gap in its notes
    # as long as the step; a released GIL leaves gaps of a switch interval at most.
    n = 262144
    with Server(unique("gil"), n, threads=1) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        interval = sys.getswitchinterval()
        sys.setswitchinterval(0.001)
        try:
            env.reset(seed=0)
            a = np.zeros((n, 1), np.float32)
            env.step(a)
            notes: list[float] = []
            stop = threading.Event()

            def note() -> None:
                while not stop.is_set():
                    notes.append(time.perf_counter())

            t = threading.Thread(target=note)
            t.start()
            try:
                spans = []
                for _ in range(5):
                    t0 = time.perf_counter()
                    env.step(a)
                    spans.append((t0, time.perf_counter()))
            finally:
                stop.set()
                t.join(5)
            times = np.asarray(notes)
            step_s = min(b - a for a, b in spans)
            assert step_s > 0.005, f"the server's step is too fast for this test: {step_s:.4f} s"
            for t0, t1 in spans:
                inside = times[(times > t0) & (times < t1)]
                assert inside.size > 1, "the other thread never ran during a step"
                gaps = np.diff(np.concatenate([[t0], inside, [t1]]))
                assert gaps.max() < 0.5 * step_s, (gaps.max(), step_s)
        finally:
            sys.setswitchinterval(interval)
            env.close()


def test_second_server_fails_at_once() -> None:
    with Server(unique("dup"), 4) as srv:
        t0 = time.monotonic()
        out = subprocess.run(
            [str(CARPOOL), "serve", "--service", srv.service, "--num-envs", "4"],
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert out.returncode == 1
        assert "already served" in out.stderr
        assert time.monotonic() - t0 < 10


def test_second_client_is_refused() -> None:
    with Server(unique("busy"), 4) as srv:
        a = shm.connect(srv.service, timeout_s=10)
        try:
            with pytest.raises(shm.ServerBusyError, match="already has a client"):
                shm.connect(srv.service, timeout_s=10)
        finally:
            a.close()
        b = shm.connect(srv.service, timeout_s=10)
        b.reset(seed=0)
        b.close()


def test_no_server_raises_within_timeout() -> None:
    t0 = time.monotonic()
    with pytest.raises(shm.NoServerError, match="no carpool server"):
        shm.connect(unique("nobody"), timeout_s=0.3)
    assert time.monotonic() - t0 < 3


CLIENT_LOOP = """
import sys, numpy as np, carpool.shm as shm
env = shm.connect(sys.argv[1], timeout_s=10, spin_us=float(sys.argv[2]))
env.reset(seed=0)
a = np.zeros((env.num_envs, 1), np.float32)
print("stepping", flush=True)
while True:
    env.step(a)
"""


# Busy-poll (spin) on both sides or none: a watching side must notice the fault too.
@pytest.mark.parametrize("spin_us", [0, 50])
def test_client_killed_mid_step_server_serves_next(spin_us: int) -> None:
    n = 512
    with Server(unique("killc"), n, "--spin-us", str(spin_us)) as srv:
        client = subprocess.Popen(
            [sys.executable, "-c", CLIENT_LOOP, srv.service, str(spin_us)], stdout=subprocess.PIPE, text=True
        )
        try:
            assert client.stdout is not None
            line = client.stdout.readline()
            assert "stepping" in line
            time.sleep(0.2)
            client.send_signal(signal.SIGKILL)
            client.wait(5)
        finally:
            if client.poll() is None:
                client.kill()
                client.wait(5)
        t0 = time.monotonic()
        while True:
            try:
                env = shm.connect(srv.service, timeout_s=5, spin_us=spin_us)
                break
            except shm.ServerBusyError:
                assert time.monotonic() - t0 < 10, "dead client never cleaned up"
                time.sleep(0.05)
        try:
            env.reset(seed=0)
            for _ in range(3):
                env.step(np.zeros((n, 1), np.float32))
        finally:
            env.close()
        assert srv.proc.poll() is None


@pytest.mark.parametrize("spin_us", [0, 50])
def test_server_killed_client_raises_then_restart_serves(spin_us: int) -> None:
    service = unique("kills")
    n = 64
    srv = Server(service, n, "--spin-us", str(spin_us))
    try:
        env = shm.connect(service, timeout_s=10, reply_timeout_s=20, spin_us=spin_us)
        env.reset(seed=0)
        srv.kill(signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(shm.ServerDiedError, match="died"):
            env.step(np.zeros((n, 1), np.float32))
        assert time.monotonic() - t0 < 5
        env.close()
    finally:
        srv.kill()
    with Server(service, n, "--spin-us", str(spin_us)) as srv2:
        env = shm.connect(service, timeout_s=10, spin_us=spin_us)
        env.reset(seed=0)
        env.step(np.zeros((n, 1), np.float32))
        env.close()
        srv2.kill(signal.SIGTERM)
        assert srv2.proc.returncode == 0
    with pytest.raises(shm.NoServerError):
        shm.connect(service, timeout_s=0.3)
