"""A raw protocol client on the ``iceoryx2`` package, written from the spec
(``docs/shm-protocol.md``) and independent of carpool's own client: it sends any header
fields and payload bytes, any number of requests before reading replies. The protocol
fuzzer's and the session tests' client; a reference for client writers.

Nothing here binds to the network: iceoryx2 services live in shared memory.
"""

from __future__ import annotations

import ctypes
import time
from dataclasses import dataclass
from typing import Any

import iceoryx2 as iox2

from support import protocol as L


@dataclass
class Reply:
    """A received reply, copied out of its sample."""

    header: Any  # L.ResponseHeader (a copy)
    payload: bytes  # every byte of the sample's payload

    @property
    def text(self) -> str:
        return self.payload[: self.header.payload_bytes].decode("utf-8", "replace")


def _payload_len(s: Any) -> int:
    """Bytes of a received sample: its number of Block64 elements × 64."""
    return int(s.header.number_of_elements) * L.ALIGN


class RawClient:
    """A protocol client that sends whatever it is told: any header fields, any payload
    bytes, any number of requests before reading replies."""

    def __init__(self, service: str, timeout_s: float = 10.0, max_blocks: int = 1) -> None:
        """``max_blocks``: the largest request (64-byte blocks) the publisher starts with;
        larger ones grow it (iceoryx2's PowerOfTwo strategy)."""
        names = L.service_names(service)
        self.node = iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(
            iox2.ServiceType.Ipc
        )
        t0 = time.monotonic()
        while True:
            try:
                to_server = self.node.service_builder(iox2.ServiceName.new(names["to_server"])).event().open()
                to_client = self.node.service_builder(iox2.ServiceName.new(names["to_client"])).event().open()
                req = (
                    self.node.service_builder(iox2.ServiceName.new(names["request"]))
                    .publish_subscribe(iox2.Slice[L.Block64])
                    .user_header(L.RequestHeader)
                    .open()
                )
                resp = (
                    self.node.service_builder(iox2.ServiceName.new(names["response"]))
                    .publish_subscribe(iox2.Slice[L.Block64])
                    .user_header(L.ResponseHeader)
                    .open()
                )
                if (
                    to_server.dynamic_config.number_of_listeners >= 1
                    and req.dynamic_config.number_of_subscribers >= 1
                ):
                    break
            except Exception:  # noqa: BLE001, S110 -- not there yet: retry until the timeout
                pass
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"no server on {service}")
            time.sleep(0.01)
        self._services = (req, resp, to_server, to_client)
        self.pub = (
            req.publisher_builder()
            .initial_max_slice_len(max_blocks)
            .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
            .max_loaned_samples(1)
            .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
            .create()
        )
        self.sub = resp.subscriber_builder().create()
        self.notifier = to_server.notifier_builder().default_event_id(iox2.EventId.new(L.EVENT_MESSAGE)).create()
        self.listener = to_client.listener_builder().create()

    @staticmethod
    def header(command: int, session: int, seq: int, **fields: int) -> dict[str, int]:
        h = {
            "magic": L.MAGIC,
            "version": L.PROTOCOL_VERSION,
            "command": command,
            "flags": 0,
            "seq": seq,
            "num_envs": 0,
            "seed": 0,
            "n_values": 0,
            "session": session,
            "first_env": 0,
            "env_count": 0,
        }
        h.update(fields)
        return h

    def send(self, fields: dict[str, int], payload: bytes = b"", blocks: int | None = None) -> int:
        """Sends one request of ``blocks`` blocks (default: enough for ``payload``);
        returns the number of receivers iceoryx2 delivered it to (0 or 1)."""
        nblocks = L.blocks_for(len(payload)) if blocks is None else blocks
        s = self.pub.loan_slice_uninit(nblocks)
        h = L.RequestHeader.from_address(s.user_header_ptr)
        for k, _ in L.RequestHeader._fields_:
            setattr(h, k, fields[k])
        nbytes = min(len(payload), nblocks * L.ALIGN)
        ctypes.memset(s.payload_ptr, 0, nblocks * L.ALIGN)
        ctypes.memmove(s.payload_ptr, payload, nbytes)
        n = int(s.assume_init().send())
        self.notifier.notify()
        return n

    def receive(self, timeout_s: float) -> Reply | None:
        """The next reply (of any session), waiting at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            s = self.sub.receive()
            if s is not None:
                hdr = L.ResponseHeader.from_buffer_copy(L.ResponseHeader.from_address(s.user_header_ptr))
                data = ctypes.string_at(s.payload_ptr, _payload_len(s))
                s.delete()
                return Reply(hdr, data)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.listener.timed_wait(iox2.Duration.from_secs_f64(min(left, 0.05)))

    def close(self) -> None:
        """Leaves: drops the ports (no close request)."""
        for port in (self.listener, self.notifier, self.sub, self.pub):
            port.delete()
        self._services = None
