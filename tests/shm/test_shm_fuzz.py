"""Property-based fuzzing of the shared-memory protocol (hypothesis).

A raw client (``shm_helpers.RawClient``, on the ``iceoryx2`` package, independent of the
one client behind ``carpool.shm``) sends batches of well-framed and malformed requests: random magic,
version, command (every command of ``shm_layout.COMMAND_NAMES`` is drawn, so a new
one is fuzzed the day it lands), flags, seq, session ids, N, seed, n_values, the env
range of a step-envs (first_env, env_count: mostly valid ranges, else anything), payload
sizes and bytes, and payloads of the right size for the command. Asserted:

* the server never crashes or hangs (each reply within a bound, the process alive);
* every request it reads gets exactly one reply, in order, echoing the request's
  session, seq and command, with a known status and an error text within the payload;
* with at most ``MAX_IN_FLIGHT`` requests in flight every request is delivered;
* a well-behaved ``carpool.shm.connect`` afterwards gives the in-process bits.

Bounded: ``max_examples`` and a pytest timeout; the server is shut down in ``with``.
"""

from __future__ import annotations

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
import carpool
from support import protocol as L
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

shm = pytest.importorskip("carpool.shm")

from support.servers import CARPOOL, Server, unique
from support.raw_client import RawClient

if not CARPOOL.exists():
    pytest.skip(f"{CARPOOL} not built (make build-cli)", allow_module_level=True)

N = 20  # ranges of whole 8-env blocks and one ending at N inside a block
ACTION_DIM = 1
RANGES = [(0, 8), (8, 8), (16, 4), (0, 16), (8, 12), (0, 20)]  # valid (first_env, env_count)
OWN_SESSION = 0x5EED
U32 = st.integers(0, 2**32 - 1)
U64 = st.integers(0, 2**64 - 1)
REPLY_BOUND_S = 20.0  # a reply later than this is a hang
KNOWN_STATUS = set(L.STATUS_NAMES)


def often(value: int, other: st.SearchStrategy[int], tries: int = 10) -> st.SearchStrategy[int]:
    """``value`` in about ``tries - 1`` of ``tries`` draws (so most requests get past the
    early checks and reach the later ones), anything from ``other`` in the rest."""
    return st.integers(0, tries - 1).flatmap(lambda i: other if i == 0 else st.just(value))


def payload_for(command: int, flags: int, env_count: int, draw: st.DrawFn) -> bytes:
    """A payload of the size the command expects, with fuzzed contents."""
    if command in (L.CMD_STEP, L.CMD_STEP_ENVS):
        k = (N if command == L.CMD_STEP else min(env_count, 4 * N)) * ACTION_DIM
        values = draw(st.lists(st.floats(width=32, allow_nan=True), min_size=k, max_size=k))
        return np.asarray(values, np.float32).tobytes()
    if command == L.CMD_RESET and flags & (L.FLAG_MASK | L.FLAG_PER_ENV_SEEDS):
        rl = L.ResetLayout.new(N)
        body = bytearray(draw(st.binary(min_size=rl.total_bytes, max_size=rl.total_bytes)))
        if draw(st.booleans()):
            body[rl.mask : rl.mask + N] = bytes(draw(st.lists(st.integers(0, 1), min_size=N, max_size=N)))
        return bytes(body)
    return b""


@st.composite
def frames(draw: st.DrawFn) -> tuple[dict[str, int], bytes, int | None]:
    command = draw(often(-1, U32, tries=6))
    if command == -1:
        command = draw(st.sampled_from(sorted(L.COMMAND_NAMES)))
    flags = draw(often(0, st.one_of(st.sampled_from(range(8)), U32), tries=3))
    if command == L.CMD_RESET and draw(st.booleans()):
        flags = draw(st.sampled_from([L.FLAG_SEED, L.FLAG_MASK, L.FLAG_PER_ENV_SEEDS, L.FLAG_MASK | L.FLAG_SEED]))
    first_env, env_count = 0, 0
    if command == L.CMD_STEP_ENVS:
        first_env, env_count = draw(st.sampled_from(RANGES))
    n_values = {L.CMD_STEP: N * ACTION_DIM, L.CMD_STEP_ENVS: env_count * ACTION_DIM}.get(command, 0)
    fields = {
        "magic": draw(often(L.MAGIC, U32, tries=20)),
        "version": draw(often(L.PROTOCOL_VERSION, st.one_of(st.just(1), U32), tries=20)),
        "command": command,
        "flags": flags,
        "seq": draw(U64),
        "num_envs": draw(often(N, st.one_of(st.just(0), U64))),
        "seed": draw(often(0, U64, tries=2 if flags & L.FLAG_SEED else 10)),
        "n_values": draw(often(n_values, U64)),
        "session": draw(often(OWN_SESSION, st.one_of(st.just(0), U64), tries=6)),
        "first_env": draw(often(first_env, st.one_of(st.sampled_from([0, 4, 8, 16, 24]), U32))),
        "env_count": draw(often(env_count, st.one_of(st.integers(0, 2 * N), U32))),
    }
    kind = draw(st.sampled_from(["fit", "fit", "fit", "random", "blocks"]))
    if kind == "fit":
        return fields, payload_for(command, flags, fields["env_count"], draw), None
    if kind == "random":
        return fields, draw(st.binary(max_size=64 * 6)), None
    return fields, draw(st.binary(max_size=64)), draw(st.integers(0, 40))


@pytest.mark.timeout(400)
def test_fuzzed_requests_each_get_exactly_one_reply_and_the_server_survives() -> None:
    with Server(unique("fuzz"), N) as srv:
        # Room for the largest fuzzed request (40 blocks) from the start: growing the
        # publisher's segment mid-run made a later 1-block loan fail now and then with
        # iceoryx2's OutOfMemory (a client-side limit of iceoryx2 0.10, not the server's).
        raw = RawClient(srv.service, max_blocks=64)
        try:
            assert raw.send(RawClient.header(L.CMD_GET_SPEC, OWN_SESSION, 1)) == 1
            assert raw.receive(REPLY_BOUND_S).header.status == L.STATUS_OK

            @settings(
                max_examples=400,
                deadline=None,
                database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
            )
            @given(batch=st.lists(frames(), min_size=1, max_size=L.MAX_IN_FLIGHT))
            def exchange(batch: list[tuple[dict[str, int], bytes, int | None]]) -> None:
                for fields, payload, blocks in batch:
                    # At most MAX_IN_FLIGHT unanswered: every request is delivered.
                    assert raw.send(fields, payload, blocks) == 1
                for fields, payload, blocks in batch:
                    r = raw.receive(REPLY_BOUND_S)
                    assert r is not None, f"no reply within {REPLY_BOUND_S} s to {fields}"
                    h = r.header
                    assert srv.proc.poll() is None, "server died"
                    assert (h.magic, h.version) == (L.MAGIC, L.PROTOCOL_VERSION)
                    assert (h.session, h.seq, h.command) == (fields["session"], fields["seq"], fields["command"])
                    assert (h.first_env, h.env_count) == (fields["first_env"], fields["env_count"])
                    assert h.status in KNOWN_STATUS, h.status
                    event(f"{L.COMMAND_NAMES.get(h.command, 'unknown command')}: {L.STATUS_NAMES[h.status]}")
                    assert h.payload_bytes <= len(r.payload)
                    if h.status != L.STATUS_OK:
                        assert r.text, f"error reply without a message to {fields}"
                    elif h.command == L.CMD_STEP_ENVS:  # the layout of the range's rows
                        lay = L.StepLayout.new(h.env_count, h.obs_dim, h.n_terms, False)
                        assert h.payload_bytes == lay.total_bytes == len(r.payload)
                    assert h.num_envs == N and h.action_dim == ACTION_DIM

            exchange()
            # Nothing left over: exactly one reply per request.
            assert raw.receive(0.3) is None
        finally:
            raw.close()
        assert srv.proc.poll() is None
        # A well-behaved client afterwards: its own session, the in-process bits.
        env = shm.connect(srv.service, timeout_s=10)
        ref = carpool.VectorEnv(N, num_threads=1)
        try:
            o1, _ = env.reset(seed=21)
            o2, _ = ref.reset(seed=21)
            np.testing.assert_array_equal(o1.view(np.uint32), o2.view(np.uint32))
            rng = np.random.default_rng(5)
            for _ in range(10):
                a = rng.uniform(-1, 1, (N, ACTION_DIM)).astype(np.float32)
                for x, y in zip(env.step(a)[:4], ref.step(a)[:4]):
                    np.testing.assert_array_equal(x.view(np.uint8), y.view(np.uint8))
        finally:
            env.close()
            ref.close()
