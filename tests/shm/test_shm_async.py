"""Asynchronous stepping over shared memory: ``carpool.shm.connect(..., batch_size=B)``.

Each ``send`` is one step-envs request (that group's actions alone), up to two in
flight. Asserted: every env's trajectory is the bits of synchronous in-process steps
(shuffled send orders, two and four groups, a last group holding the rest, every
autoreset mode the server has); a rejected step raises at its ``send``, as in process,
and changes nothing; reads and close with steps in flight neither lose replies nor hang.

Each server runs in ``with Server(...)`` (killed even when a test fails) and every
wait is bounded (reply timeouts, pytest timeout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import carpool

shm = pytest.importorskip("carpool.shm")

from support.servers import CARPOOL, Server, unique
from support.trajectories import N, SHORT, TASK, assert_same, async_trajectories, per_env_actions, sync_trajectories

if not CARPOOL.exists():
    pytest.skip(f"{CARPOOL} not built (make build-cli)", allow_module_level=True)

pytestmark = pytest.mark.timeout(120)
STEPS = 24


@pytest.fixture
def task_file(tmp_path: Path) -> Path:
    """The task of the in-process tests (hard task, short episodes) as a file to serve."""
    env = carpool.VectorEnv(1, TASK, **SHORT)
    path = tmp_path / "task.toml"
    path.write_text(env.config_toml())
    env.close()
    return path


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_async_over_shm_is_the_sync_bits(mode: AutoresetMode, task_file: Path) -> None:
    acts = per_env_actions(STEPS, N)
    ref = sync_trajectories(mode, acts)
    assert ref["term"].any() or ref["trunc"].any(), "the test must cross episode ends"
    with Server(unique("async"), N, "--config", str(task_file), "--autoreset", mode.value) as srv:
        # Two groups (both in flight at once), then four (more than two in flight: the
        # client receives the oldest reply before it sends a third).
        for batch_size, order_seed in ((N // 2, 0), (N // 4, 1)):

            def make(b: int = batch_size) -> carpool.VectorEnv:
                return shm.connect(srv.service, timeout_s=10, seed=3, batch_size=b)

            assert_same(async_trajectories(mode, acts, order_seed, batch_size, make=make), ref)
            # B = 24 does not divide N = 64: the last group is envs [48, 64), the rule
            # the engine (and so the server) applies to a range of envs.
        assert_same(async_trajectories(mode, acts, 2, 24, make=lambda: shm.connect(srv.service, seed=3, batch_size=24)), ref)
        # The server served every session and stays up.
        assert srv.proc.poll() is None


def test_batch_size_8_of_37_envs_steps_the_tail_range() -> None:
    # Groups [0, 8), ..., [32, 37): the server serves the tail range, and so does the one
    # client (it once refused it).
    n = 37
    with Server(unique("async-37"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10, seed=5, batch_size=8)
        ref = carpool.VectorEnv(n, seed=5, num_threads=1)
        try:
            env.async_reset()
            ref_obs, _ = ref.reset()
            got = np.zeros_like(ref_obs)
            for _ in range(5):
                o, *_, info = env.recv()
                got[info["env_id"]] = o
            np.testing.assert_array_equal(got, ref_obs)
            a = np.linspace(-0.5, 0.5, n, dtype=np.float32).reshape(n, 1)
            for g in range(5):
                ids = np.arange(8 * g, min(8 * g + 8, n))
                env.send(a[ids], ids)
            ro, rr, *_ = ref.step(a)
            for _ in range(5):
                o, r, *_, info = env.recv()
                np.testing.assert_array_equal(o, ro[info["env_id"]])
                np.testing.assert_array_equal(r, rr[info["env_id"]])
            assert len(info["env_id"]) == 5
        finally:
            env.close()
            ref.close()


def test_rejected_steps_raise_at_send_and_reads_and_close_wait_for_steps_in_flight(task_file: Path) -> None:
    b = N // 4
    with Server(unique("async-bad"), N, "--config", str(task_file)) as srv:
        env = shm.connect(srv.service, timeout_s=10, seed=3, batch_size=b, info_keys=("reward_terms",))
        ref = carpool.VectorEnv(N, TASK, seed=3, batch_size=b, info_keys=("reward_terms",), **SHORT)
        try:
            env.async_reset()
            ref.async_reset()
            got = [env.recv() for _ in range(4)]
            want = [ref.recv() for _ in range(4)]
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g[0], w[0])
            zeros = np.zeros((b, 1), np.float32)
            # A NaN action is refused at send, as in process (the client checks it by the
            # engine's rule): nothing is sent, the other groups in flight step on. The
            # error names the env.
            bad = zeros.copy()
            bad[5, 0] = np.nan
            env.send(zeros, np.arange(0, b))
            with pytest.raises(carpool.InputError, match=f"env {b + 5}"):
                env.send(bad, np.arange(b, 2 * b))
            with pytest.raises(carpool.InputError, match=f"env {b + 5}"):
                ref.send(bad, np.arange(b, 2 * b))
            env.send(zeros, np.arange(2 * b, 3 * b))
            ref.send(zeros, np.arange(0, b))
            ref.send(zeros, np.arange(2 * b, 3 * b))
            o, *_ = env.recv()
            np.testing.assert_array_equal(o, ref.recv()[0])
            o, r, *_, info = env.recv()
            o_ref, r_ref, *_, info_ref = ref.recv()
            np.testing.assert_array_equal(o, o_ref)
            np.testing.assert_array_equal(r, r_ref)
            np.testing.assert_array_equal(info["env_id"], np.arange(2 * b, 3 * b))
            np.testing.assert_array_equal(info["reward_terms"]["lateral"], info_ref["reward_terms"]["lateral"])
            # The rejected group is idle again, not stepped: a resend steps it once.
            env.send(zeros, np.arange(b, 2 * b))
            ref.send(zeros, np.arange(b, 2 * b))
            np.testing.assert_array_equal(env.recv()[0], ref.recv()[0])
            # A read with steps in flight waits for them, and their results stay due.
            env.send(zeros, np.arange(0, b))
            env.send(zeros, np.arange(3 * b, 4 * b))
            ref.send(zeros, np.arange(0, b))
            ref.send(zeros, np.arange(3 * b, 4 * b))
            for k, v in ref.get_params().items():
                np.testing.assert_array_equal(env.get_params()[k], v)
            for _ in range(2):
                np.testing.assert_array_equal(env.recv()[0], ref.recv()[0])
            with pytest.raises(carpool.StateError, match="send"):
                env.recv()
            # Close with steps in flight: no hang, and the server takes the next client.
            env.send(zeros, np.arange(0, b))
            env.send(zeros, np.arange(b, 2 * b))
        finally:
            env.close()
            ref.close()
        # A refused batch_size names the value and leaves the server free.
        with pytest.raises(carpool.InputError, match="batch_size=12"):
            shm.connect(srv.service, timeout_s=10, batch_size=12)
        again = shm.connect(srv.service, timeout_s=10, seed=3)
        try:
            o, _ = again.reset()
            assert o.shape == (N, len(again.obs_names))
        finally:
            again.close()
        assert srv.proc.poll() is None
