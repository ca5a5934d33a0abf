"""The shared-memory protocol written from its spec (``docs/shm-protocol.md``) in ctypes:
the layouts of the raw test client (``shm_helpers.RawClient``) and of the protocol
fuzzer, and a reference for people writing clients in other languages. carpool's own
client is the Rust one (``carpool_shm::Client``; Python and C use it). The definition
is ``crates/carpool-shm/src/protocol.rs``; ``tests/test_shm.py`` checks every size and
offset here against it (``carpool serve --print-layout`` and the get-spec reply).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from typing import Any

PROTOCOL_VERSION = 4
MAGIC = int.from_bytes(b"CPL1", "little")
ALIGN = 64

FLAG_SEED = 1
FLAG_PER_ENV_SEEDS = 2
FLAG_MASK = 4
RESET_FLAGS = FLAG_SEED | FLAG_PER_ENV_SEEDS | FLAG_MASK
FLAG_FINAL_OBS = 1

EVENT_MESSAGE = 1
EVENT_PEER_DIED = 2

CMD_GET_SPEC = 1
CMD_RESET = 2
CMD_STEP = 3
CMD_GET_PARAMS = 4
CMD_CLOSE = 5
CMD_STEP_ENVS = 6
COMMAND_NAMES = {1: "get-spec", 2: "reset", 3: "step", 4: "get-params", 5: "close", 6: "step-envs"}

STATUS_OK = 0
STATUS_VERSION_MISMATCH = 1
STATUS_BAD_REQUEST = 2
STATUS_INVALID_INPUT = 3
STATUS_INTERNAL = 4
STATUS_SESSION_MISMATCH = 5
STATUS_NOT_RESET = 6
STATUS_NAMES = {
    0: "ok",
    1: "version-mismatch",
    2: "bad-request",
    3: "invalid-input",
    4: "internal",
    5: "session-mismatch",
    6: "not-reset",
}

# Limits the server creates its services with (Rust ``protocol::limits``).
BUFFER = 2
MAX_IN_FLIGHT = BUFFER
BORROWED = 2
NODES = 8


class Block64(ctypes.Structure):
    """One payload element: 64 bytes (64-byte aligned on the Rust side; an opener
    may declare a smaller alignment)."""

    _fields_ = [("bytes", ctypes.c_uint8 * 64)]

    @staticmethod
    def type_name() -> str:
        return "carpool::Block64"


class RequestHeader(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("command", ctypes.c_uint32),
        ("flags", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("num_envs", ctypes.c_uint64),
        ("seed", ctypes.c_uint64),
        ("n_values", ctypes.c_uint64),
        ("session", ctypes.c_uint64),
        ("first_env", ctypes.c_uint32),
        ("env_count", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "carpool::RequestHeader"


class ResponseHeader(ctypes.Structure):
    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        ("command", ctypes.c_uint32),
        ("status", ctypes.c_uint32),
        ("seq", ctypes.c_uint64),
        ("num_envs", ctypes.c_uint64),
        ("payload_bytes", ctypes.c_uint64),
        ("flags", ctypes.c_uint32),
        ("obs_dim", ctypes.c_uint32),
        ("action_dim", ctypes.c_uint32),
        ("n_terms", ctypes.c_uint32),
        ("session", ctypes.c_uint64),
        ("first_env", ctypes.c_uint32),
        ("env_count", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "carpool::ResponseHeader"


def align_up(x: int) -> int:
    return -(-x // ALIGN) * ALIGN


def blocks_for(nbytes: int) -> int:
    return max(1, -(-nbytes // ALIGN))


@dataclass(frozen=True)
class StepLayout:
    """Byte offsets of a step reply's arrays (mirror of Rust ``StepLayout::new``)."""

    num_envs: int
    obs_dim: int
    n_terms: int
    obs: int
    reward: int
    terminated: int
    truncated: int
    terms: int
    status: int
    final_obs: int | None
    total_bytes: int
    reset_bytes: int

    @classmethod
    def new(cls, num_envs: int, obs_dim: int, n_terms: int, final_obs: bool) -> StepLayout:
        n = num_envs
        at = 0

        def place(nbytes: int) -> int:
            nonlocal at
            off = at
            at = align_up(at + nbytes)
            return off

        obs = place(n * obs_dim * 4)
        reward = place(n * 4)
        terminated = place(n)
        truncated = place(n)
        terms = place(n * n_terms * 4)
        status = place(n)
        fin = place(n * obs_dim * 4) if final_obs else None
        return cls(
            n, obs_dim, n_terms, obs, reward, terminated, truncated, terms, status, fin,
            align_up(max(at, 1)), align_up(max(n * obs_dim * 4, 1)),
        )

    def to_json(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class ResetLayout:
    seeds: int
    mask: int
    total_bytes: int

    @classmethod
    def new(cls, num_envs: int) -> ResetLayout:
        mask = align_up(num_envs * 8)
        return cls(0, mask, align_up(mask + num_envs))

    def to_json(self) -> dict[str, Any]:
        return {"seeds": self.seeds, "mask": self.mask, "total_bytes": self.total_bytes}


def step_request_bytes(num_envs: int, action_dim: int) -> int:
    return align_up(max(num_envs * action_dim * 4, 1))


def header_layout_json() -> dict[str, Any]:
    """Sizes and offsets of the ctypes types, in the form of Rust ``header_layout_json``."""

    def fields(t: type[ctypes.Structure]) -> dict[str, int]:
        return {f[0]: getattr(t, f[0]).offset for f in t._fields_}

    return {
        "Block64": {"size": ctypes.sizeof(Block64), "align": 64},
        "RequestHeader": {
            "size": ctypes.sizeof(RequestHeader),
            "align": ctypes.alignment(RequestHeader),
            "fields": fields(RequestHeader),
        },
        "ResponseHeader": {
            "size": ctypes.sizeof(ResponseHeader),
            "align": ctypes.alignment(ResponseHeader),
            "fields": fields(ResponseHeader),
        },
    }


def service_names(name: str) -> dict[str, str]:
    return {
        "request": f"{name}/request",
        "response": f"{name}/response",
        "to_server": f"{name}/to-server",
        "to_client": f"{name}/to-client",
    }
