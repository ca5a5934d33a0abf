"""Shared-memory sessions (protocol 4): sessions and clients that leave, kept exceptions,
strict fields, queued requests, the status-to-exception map, the node limit, and a
server of another version.

Every test uses its own service name, bounds every wait, and shuts its server down in
a `with`/`finally`. Nothing binds to the network.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import carpool
import numpy as np
import pytest
from support import protocol as L

shm = pytest.importorskip("carpool.shm")

from support.servers import CARPOOL, TOOL, Server, unique
from support.raw_client import RawClient
from support.trajectories import assert_steps_equal

if not CARPOOL.exists():
    pytest.skip(f"{CARPOOL} not built (make build-cli)", allow_module_level=True)


def step_fields(session: int, seq: int, n: int, **kw: int) -> dict[str, int]:
    return RawClient.header(L.CMD_STEP, session, seq, num_envs=n, n_values=n, **kw)


# ------------------------------------------------------------------ sessions
def test_client_leaving_with_slow_steps_queued_never_disturbs_the_next_connect() -> None:
    # Large N: a step takes long enough that the next client subscribes while the
    # leaver's steps are still being answered. Protocol 1 matched replies by seq alone
    # and every client counted from 1, so the leaver's step 1 could answer the next
    # client's get-spec (2 of 4 trials failed).
    n = 65536
    local = carpool.VectorEnv(n, num_threads=1)
    want, _ = local.reset(seed=5)
    local.close()
    with Server(unique("leaver"), n) as srv:
        acts = np.zeros(n, np.float32).tobytes()
        for trial in range(6):
            raw = RawClient(srv.service)
            session = 1000 + trial
            assert raw.send(RawClient.header(L.CMD_GET_SPEC, session, 1)) == 1
            r = raw.receive(20)
            assert r is not None and r.header.status == L.STATUS_OK, r
            for seq in (1, 2):
                assert raw.send(step_fields(session, seq, n), acts) == 1
            raw.close()  # leaves without reading the replies
            env = shm.connect(srv.service, timeout_s=10, reply_timeout_s=30)
            try:
                assert env.num_envs == n, f"trial {trial}"
                assert env.core.session not in (0, session)
                obs, _ = env.reset(seed=5)
                np.testing.assert_array_equal(obs.view(np.uint32), want.view(np.uint32))
                env.step(np.zeros((n, 1), np.float32))
            finally:
                env.close()
        assert srv.proc.poll() is None


def test_replies_to_a_departed_client_never_fill_the_next_clients_queue() -> None:
    # A client leaves (without a close) with two slow steps queued; the next one, a raw
    # client such as one written in another language, sends get-spec and get-params back
    # to back and reads late: its queue must hold its own two replies, not the departed
    # client's (which once took both places, so that its own were "not delivered").
    n = 131072
    with Server(unique("departed"), n, threads=1) as srv:
        for trial in range(3):
            a = RawClient(srv.service)
            sa = 500 + trial
            assert a.send(RawClient.header(L.CMD_GET_SPEC, sa, 1)) == 1
            assert a.receive(20).header.status == L.STATUS_OK
            assert a.send(RawClient.header(L.CMD_RESET, sa, 2, num_envs=n)) == 1
            assert a.receive(30).header.status == L.STATUS_OK
            acts = np.zeros(n, np.float32).tobytes()
            for seq in (3, 4):
                assert a.send(step_fields(sa, seq, n), acts) == 1
            a.close()  # leaves with both steps queued
            t0 = time.monotonic()
            while True:
                try:
                    b = RawClient(srv.service, timeout_s=10)
                    break
                except Exception:  # noqa: BLE001 -- its ports are still taken: retry, bounded
                    assert time.monotonic() - t0 < 10, "the departed client's place was never freed"
                    time.sleep(0.01)
            try:
                sb = 900 + trial
                assert b.send(RawClient.header(L.CMD_GET_SPEC, sb, 1)) == 1
                assert b.send(RawClient.header(L.CMD_GET_PARAMS, sb, 2, num_envs=n)) == 1
                time.sleep(0.4)
                got = [b.receive(20), b.receive(20)]
                assert all(r is not None for r in got), f"trial {trial}: a reply did not arrive: {got}"
                assert [(r.header.session, r.header.seq, r.header.status) for r in got] == [
                    (sb, 1, L.STATUS_OK),
                    (sb, 2, L.STATUS_OK),
                ], f"trial {trial}"
                assert b.receive(0.2) is None
            finally:
                b.close()
        log = srv.stop()
        assert "not delivered" not in log, log


HOLDERS = """
import sys, time
import iceoryx2 as iox2
sys.path.insert(0, sys.argv[3])
from support import protocol as L
names = L.service_names(sys.argv[1])
held = []
for _ in range(int(sys.argv[2])):
    node = iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
    sb = node.service_builder
    held.append((node, [
        sb(iox2.ServiceName.new(names["to_server"])).event().open(),
        sb(iox2.ServiceName.new(names["to_client"])).event().open(),
        sb(iox2.ServiceName.new(names["request"])).publish_subscribe(iox2.Slice[L.Block64])
        .user_header(L.RequestHeader).open(),
        sb(iox2.ServiceName.new(names["response"])).publish_subscribe(iox2.Slice[L.Block64])
        .user_header(L.ResponseHeader).open(),
    ]))
print("holding", flush=True)
sys.stdin.read()
"""


def test_half_connected_clients_beyond_the_node_limit_give_a_clear_error() -> None:
    # Processes that opened the server's services (attached, connected or not) count
    # against its node limit; past it the next connect is refused at once, naming it.
    # The holders live in another process: iceoryx2 takes nodes of its own process
    # whose library copy is another (the iceoryx2 package here) for dead ones.
    with Server(unique("nodes"), 4) as srv:
        holders = subprocess.Popen(
            [sys.executable, "-c", HOLDERS, srv.service, str(L.NODES - 1), str(Path(__file__).parents[1])],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert holders.stdout is not None and "holding" in holders.stdout.readline()
            t0 = time.monotonic()
            with pytest.raises(shm.ServerBusyError, match=f"limit of {L.NODES} attached processes"):
                shm.connect(srv.service, timeout_s=5)
            assert time.monotonic() - t0 < 3
        finally:
            holders.kill()
            holders.wait(5)
        t0 = time.monotonic()
        while True:  # the killed holders' nodes are cleaned up by the next node made
            try:
                env = shm.connect(srv.service, timeout_s=10)
                break
            except shm.ServerBusyError:
                assert time.monotonic() - t0 < 10
                time.sleep(0.05)
        env.reset(seed=0)
        env.close()


def test_requests_of_another_session_are_refused_and_change_nothing() -> None:
    n = 8
    with Server(unique("session"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        ref = carpool.VectorEnv(n, num_threads=1)
        try:
            env.reset(seed=1)
            ref.reset(seed=1)
            core = env.core
            acts = np.zeros(n, np.float32).tobytes()
            other = core.session ^ 0xFFFF
            with pytest.raises(shm.SessionError, match=f"{other:#x}.*current one is {core.session:#x}"):
                core.raw_request(L.CMD_STEP, acts, n_values=n, session=other)
            # Another session's get-spec takes over; this client is refused until it
            # sends its own get-spec again, which opens a new session: un-reset, as a new
            # in-process env, so a step is refused (StateError) until a reset.
            core.raw_request(L.CMD_GET_SPEC, session=other)
            with pytest.raises(shm.SessionError, match="session-mismatch"):
                env.step(np.zeros((n, 1), np.float32))
            core.raw_request(L.CMD_GET_SPEC)
            with pytest.raises(carpool.StateError, match=r"reset\(\)"):
                env.step(np.zeros((n, 1), np.float32))
            env.reset(seed=1)
            ref.reset(seed=1)
            assert_steps_equal(env, ref, steps=3, seed=2)
        finally:
            env.close()
            ref.close()


# --------------------------------------------------------- kept exceptions
def test_kept_exceptions_never_wedge_the_client() -> None:
    n = 8
    with Server(unique("kept"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        ref = carpool.VectorEnv(n, num_threads=1)
        try:
            env.reset(seed=3)
            ref.reset(seed=3)
            bad = np.zeros((n, 1), np.float32)
            bad[1, 0] = np.nan
            kept: list[BaseException] = []
            for _ in range(3 * L.BORROWED + 1):
                with pytest.raises(carpool.InputError, match="env 1") as e:
                    env.step(bad)
                kept.append(e.value)
                try:
                    env.core.raw_request(L.CMD_GET_PARAMS, flags=L.FLAG_MASK)
                except shm.ShmProtocolError as err:
                    kept.append(err)
            assert len(kept) == 2 * (3 * L.BORROWED + 1)
            assert all(e.__traceback__ is not None for e in kept)
            # More kept errors than the subscriber may borrow samples: calls still work.
            assert_steps_equal(env, ref, steps=5, seed=4)
            env.reset(seed=9)
            assert env.get_params().keys() == ref.get_params().keys()
        finally:
            env.close()
            ref.close()


# ------------------------------------------------------- same as in process
def test_zero_mask_and_stray_flags_are_rejected_like_in_process() -> None:
    n = 8
    with Server(unique("strict"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        ref = carpool.VectorEnv(n, num_threads=1)
        try:
            env.reset(seed=6)
            ref.reset(seed=6)
            zeros = np.zeros(n, np.bool_)
            with pytest.raises(carpool.InputError, match="at least one True") as local_err:
                ref.reset(options={"reset_mask": zeros})
            with pytest.raises(carpool.InputError, match="at least one True") as env_err:
                env.reset(options={"reset_mask": zeros})
            assert type(env_err.value) is type(local_err.value)
            # The server itself (a client that skips VectorEnv's check): the same class.
            obs = np.zeros((n, len(env.obs_names)), np.float32)
            with pytest.raises(carpool.InputError, match="at least one true") as core_err:
                env.core.reset(obs, mask=zeros)
            assert type(core_err.value) is type(local_err.value)
            acts = np.zeros(n, np.float32).tobytes()
            with pytest.raises(shm.ShmProtocolError, match=r"step takes no flags, got flags 0x4 \(FLAG_MASK\)"):
                env.core.raw_request(L.CMD_STEP, acts, flags=L.FLAG_MASK, n_values=n)
            with pytest.raises(shm.ShmProtocolError, match="get-spec takes no flags.*unknown bits 0x80"):
                env.core.raw_request(L.CMD_GET_SPEC, flags=0x80)
            with pytest.raises(shm.ShmProtocolError, match="seed = 5 without FLAG_SEED"):
                env.core.raw_request(L.CMD_GET_PARAMS, seed=5)
            with pytest.raises(shm.ShmProtocolError, match="get-params carries first_env = 8, env_count = 3"):
                env.core.raw_request(L.CMD_GET_PARAMS, first_env=8, env_count=3)
            with pytest.raises(shm.ShmProtocolError, match=r"env range 0\.\.4 of an engine of 8 envs must start at"):
                env.core.raw_request(L.CMD_STEP_ENVS, acts[:16], n_values=4, first_env=0, env_count=4)
            assert_steps_equal(env, ref, steps=3, seed=7)
        finally:
            env.close()
            ref.close()


def test_every_status_maps_to_a_carpool_error() -> None:
    n = 4
    with Server(unique("status"), n) as srv:
        env = shm.connect(srv.service, timeout_s=10)
        try:
            core = env.core
            cases = [
                ({"version": 1}, shm.ShmVersionError, "protocol version 1"),
                ({"num_envs": 3}, shm.ShmProtocolError, "bad-request"),
                ({"session": core.session + 1, "num_envs": n}, shm.SessionError, "session-mismatch"),
            ]
            for fields, cls, text in cases:
                with pytest.raises(cls, match=text) as e:
                    core.raw_request(L.CMD_GET_PARAMS, **fields)
                assert isinstance(e.value, carpool.CarpoolError)
            # A step before this session's first reset: not-reset, a StateError as in process.
            acts = np.zeros(n, np.float32).tobytes()
            with pytest.raises(carpool.StateError, match=r"step before reset: call reset\(\)"):
                core.raw_request(L.CMD_STEP, acts, n_values=n, num_envs=n)
            env.reset(seed=0)
            bad = np.full((n, 1), np.inf, np.float32)
            with pytest.raises(carpool.InputError, match="env 0"):
                env.step(bad)  # refused by the client, by the engine's rule
            with pytest.raises(carpool.InputError, match="env 0"):
                core.raw_request(L.CMD_STEP, bad.tobytes(), n_values=n, num_envs=n)  # and by the server
            # Every status a reply can carry, unknown ones too, maps to a CarpoolError.
            from carpool._core import _shm_status_error

            classes = {s: type(_shm_status_error(s, "m")) for s in range(8)}
            assert all(issubclass(c, carpool.CarpoolError) for c in classes.values())
            assert classes[L.STATUS_VERSION_MISMATCH] is shm.ShmVersionError
            assert classes[L.STATUS_BAD_REQUEST] is shm.ShmProtocolError
            assert classes[L.STATUS_INVALID_INPUT] is carpool.InputError
            assert classes[L.STATUS_INTERNAL] is carpool.InternalError
            assert classes[L.STATUS_SESSION_MISMATCH] is shm.SessionError
            assert classes[L.STATUS_NOT_RESET] is carpool.StateError
            assert classes[7] is shm.ShmProtocolError and "unknown to protocol" in str(_shm_status_error(7, "m"))
        finally:
            env.close()


# ---------------------------------------------------------- queued requests
def test_queued_requests_are_answered_in_order() -> None:
    n = 16
    with Server(unique("queued"), n) as srv:
        raw = RawClient(srv.service)
        try:
            s = 42
            assert raw.send(RawClient.header(L.CMD_GET_SPEC, s, 1)) == 1
            assert raw.receive(10).header.status == L.STATUS_OK
            assert raw.send(RawClient.header(L.CMD_RESET, s, 2, num_envs=n, flags=L.FLAG_SEED, seed=1)) == 1
            assert raw.receive(10).header.status == L.STATUS_OK
            acts = np.zeros(n, np.float32).tobytes()
            seq = 2
            for _ in range(10):
                sent = [step_fields(s, seq + 1, n), RawClient.header(L.CMD_GET_PARAMS, s, seq + 2, num_envs=n)]
                seq += 2
                assert raw.send(sent[0], acts) == 1
                assert raw.send(sent[1]) == 1
                got = [raw.receive(10), raw.receive(10)]
                assert all(r is not None for r in got)
                assert [(r.header.session, r.header.seq, r.header.command, r.header.status) for r in got] == [
                    (s, h["seq"], h["command"], L.STATUS_OK) for h in sent
                ]
        finally:
            raw.close()


def test_requests_beyond_the_limit_are_refused_or_counted_never_lost_silently() -> None:
    n = 4096
    with Server(unique("flood"), n) as srv:
        raw = RawClient(srv.service)
        delivered = received = 0
        try:
            s = 7
            assert raw.send(RawClient.header(L.CMD_GET_SPEC, s, 1)) == 1
            assert raw.receive(10) is not None
            assert raw.send(RawClient.header(L.CMD_RESET, s, 2, num_envs=n)) == 1
            assert raw.receive(10).header.status == L.STATUS_OK
            acts = np.zeros(n, np.float32).tobytes()
            seqs = []
            for seq in range(3, 13):  # 10 requests, no reply read in between
                if raw.send(step_fields(s, seq, n), acts) == 1:
                    delivered += 1
                    seqs.append(seq)
            got = []
            while True:
                r = raw.receive(2.0 if len(got) < delivered else 0.2)
                if r is None:
                    break
                got.append(r.header.seq)
            received = len(got)
            # Replies come in order, each for a delivered request, none twice.
            assert got == sorted(set(got)) and set(got) <= set(seqs)
            assert delivered >= L.MAX_IN_FLIGHT
        finally:
            raw.close()
        log = srv.stop()
        m = re.search(r"after (\d+) requests \((\d+) errors, (\d+) undelivered", log)
        assert m, log
        assert int(m.group(1)) == delivered + 2
        # Every request the server read was answered; what did not arrive was counted.
        assert int(m.group(3)) == delivered - received, log


# --------------------------------------------------- server of another version
def test_a_server_of_another_version_gives_a_clear_error() -> None:
    # carpool-shm-tool's server answering every request as one of the next version would.
    v = L.PROTOCOL_VERSION
    service = unique("v-next")
    fake = Server(service, 4, command=[str(TOOL), "serve-as-version", service, str(v + 1)], plain=True)
    try:
        with pytest.raises(shm.ShmVersionError, match=f"speaks protocol version {v + 1}, this client version {v}"):
            shm.connect(service, timeout_s=10, reply_timeout_s=10)
    finally:
        fake.kill()
