"""The connection behind :class:`carpool.shm.ShmVectorEnv`: :class:`ShmCore` speaks the
shared-memory protocol (``docs/shm-protocol.md``) with a ``carpool serve`` server and
is a :class:`carpool._engine.ViewEngine`: the engine interface of
:class:`carpool.VectorEnv`, plus :meth:`ShmCore.step_views`, which returns read-only
views on the reply (owned by the core, valid until its next request). It is also a
:class:`carpool._async_steps.AsyncEngine` (steps of ranges of envs, two in flight:
``carpool._shm_steps``), for ``batch_size < num_envs``.
"""

from __future__ import annotations

import ctypes
import json
import logging
import secrets
import time
from typing import TYPE_CHECKING, Any

import iceoryx2 as iox2
import numpy as np

from carpool import _shm_layout as L
from carpool._engine import F32, Bools, StepViews, ViewEngine
from carpool._shm_errors import (
    NoServerError,
    ReplyTimeoutError,
    RequestNotDeliveredError,
    ServerBusyError,
    ServerDiedError,
    ShmError,
    ShmProtocolError,
    ShmVersionError,
    remote_error,
)
from carpool._shm_services import node_alive, open_services
from carpool._shm_steps import RangeSteps
from carpool.errors import ClosedError, InputError, InputTypeError

__all__ = ["ShmCore"]

iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
_log = logging.getLogger("carpool.shm")

# What iceoryx2's port calls raise; re-raised as ShmError (a carpool.CarpoolError).
_IOX_ERRORS = (
    iox2.AllocationGrowError,
    iox2.ListenerWaitError,
    iox2.LoanError,
    iox2.NotifierNotifyError,
    iox2.ReceiveError,
    iox2.SendError,
)


def _new_session_id() -> int:
    """A random nonzero 64-bit session id."""
    return secrets.randbits(64) or 1


def _text(s: Any, h: Any) -> str:
    """The message of an error reply: ``payload_bytes`` bytes, at most the sample's."""
    n = min(int(h.payload_bytes), int(s.header.number_of_elements) * L.ALIGN)
    return ctypes.string_at(s.payload_ptr, n).decode("utf-8", "replace")


class ShmCore:
    """The engine behind a server: a :class:`carpool._engine.ViewEngine` (the methods of
    ``carpool._core.BatchEngine`` that :class:`carpool.VectorEnv` uses, plus
    :meth:`step_views`, zero copy).

    Args:
        service: the server's service name.
        timeout_s: how long to wait for the server to appear.
        reply_timeout_s: how long one request waits for its reply (None: timeout_s,
            at least 30 s).
        poll_s: longest single block on the event; between blocks the client checks
            that the server node is still alive.
        spin_us: poll for the reply this long before blocking (0: block at once).
    """

    def __init__(
        self,
        service: str,
        timeout_s: float = 10.0,
        reply_timeout_s: float | None = None,
        poll_s: float = 0.05,
        spin_us: float = 0.0,
    ) -> None:
        self.service = service
        self.closed = False
        self._poll = iox2.Duration.from_secs_f64(poll_s)
        self._spin_s = spin_us * 1e-6
        self._reply_timeout = max(30.0, timeout_s) if reply_timeout_s is None else float(reply_timeout_s)
        self._seq = 0
        #: This connection's session id (nonzero, random); every request carries it.
        self.session = _new_session_id()
        #: Replies received and dropped: of another session, or of another request.
        self.dropped_replies = 0
        self._last: Any = None  # the sample the current views point into
        self._views: dict[tuple[int, str], Any] = {}
        self._step_views: dict[int, StepViews] = {}
        self._req_headers: dict[int, Any] = {}
        self._act_views: dict[int, np.ndarray] = {}
        # iceoryx2's Python wrappers re-check the payload type on every call; the hot
        # path calls the underlying methods (the types are fixed here).
        self._loan = getattr(iox2.Publisher, "__loan_slice_uninit", iox2.Publisher.loan_slice_uninit)
        self._assume_init = getattr(iox2.SampleMutUninit, "__assume_init", iox2.SampleMutUninit.assume_init)
        names = L.service_names(service)
        self._node = (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new("carpool-client-py"))
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )
        t0 = time.monotonic()
        while True:
            opened = open_services(self._node, names)
            if opened is not None:
                break
            if time.monotonic() - t0 >= timeout_s:
                raise NoServerError(
                    f"no carpool server on service {service!r} (waited {timeout_s:.1f} s); "
                    f"start one with `carpool serve --service {service} ...`"
                )
            time.sleep(0.01)
        req_svc, resp_svc, to_server, to_client = opened
        self._services: tuple[Any, Any, Any, Any] | None = opened
        try:
            self._pub = (
                req_svc.publisher_builder()
                .initial_max_slice_len(1)
                .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                .max_loaned_samples(1)
                # A full server queue refuses the request at once (send returns 0).
                .backpressure_strategy(iox2.BackpressureStrategy.DiscardData)
                .create()
            )
            self._sub = resp_svc.subscriber_builder().create()
            self._notifier = to_server.notifier_builder().default_event_id(iox2.EventId.new(L.EVENT_MESSAGE)).create()
            self._listener = to_client.listener_builder().create()
        except Exception as e:  # iceoryx2's create errors carry the variant in their text
            if "ExceedsMax" in repr(e) or "ExceedsMax" in str(e):
                raise ServerBusyError(
                    f"the carpool server on {service!r} already has a client (it serves one at a time); "
                    "close that client or start another server"
                ) from None
            raise ShmError(f"could not attach to the carpool server on {service!r}: {e!r}") from e
        self._server_node: int | None = None
        self._ranges = RangeSteps(self)
        try:
            self._handshake(service)
        except BaseException:
            # A failed connect leaves no ports behind (an exception kept by the caller
            # must not keep the server busy).
            self._drop_ports()
            raise

    def _handshake(self, service: str) -> None:
        """get-spec: opens this session and reads the server's spec and layouts."""
        _, payload = self._roundtrip_bytes(L.CMD_GET_SPEC, 0, 1, None)
        try:
            info = json.loads(payload.decode())
        except ValueError as e:  # JSONDecodeError and UnicodeDecodeError
            raise ShmProtocolError(f"the get-spec reply of the server on {service!r} is not JSON: {e}") from None
        if info.get("protocol_version") != L.PROTOCOL_VERSION:
            raise self._version_error(info.get("protocol_version"), "")
        try:
            self._read_info(info)
        except (KeyError, TypeError, ValueError) as e:
            raise ShmProtocolError(f"the get-spec reply of the server on {service!r} lacks or garbles {e}") from None

    def _read_info(self, info: dict[str, Any]) -> None:
        self.info = info
        self._server_node = int(info["server_node_id"])
        self.num_envs = int(info["num_envs"])
        self.obs_names = list(info["obs_names"])
        self.action_names = list(info["action_names"])
        self.reward_terms = list(info["reward_terms"])
        self.param_names = list(info["param_names"])
        self.obs_low = [float(v) for v in info["obs_low"]]
        self.obs_high = [float(v) for v in info["obs_high"]]
        self.action_low = [float(v) for v in info["action_low"]]
        self.action_high = [float(v) for v in info["action_high"]]
        self.dt_s = float(info["dt_s"])
        self.max_episode_steps = int(info["max_episode_steps"])
        self.num_threads = int(info["num_threads"])
        self.env_index_offset = 0
        self.id = info["id"]
        self.autoreset = info["autoreset"]
        self.server_pid = int(info["server_pid"])
        n, od, nt = self.num_envs, len(self.obs_names), len(self.reward_terms)
        self.layout = L.StepLayout.new(n, od, nt, self.autoreset == "same_step")
        self.reset_layout = L.ResetLayout.new(n)
        self._ad = len(self.action_names)
        self._step_blocks = L.step_request_bytes(n, self._ad) // L.ALIGN
        self._step_nbytes = n * self._ad * 4
        self._step_values = n * self._ad

    # ------------------------------------------------------------- plumbing
    def server_alive(self) -> bool:
        """Whether the server's iceoryx2 node is alive."""
        return self._server_node is None or node_alive(self._server_node)

    def _check_open(self) -> None:
        if self.closed:
            raise ClosedError(f"the shared-memory client of {self.service!r} is closed")

    def _release(self) -> None:
        """Releases the sample of the last reply (the views on it become invalid)."""
        last, self._last = self._last, None
        if last is not None:
            # Explicitly: a reference left elsewhere (a traceback) must not keep the
            # sample borrowed. Nothing reads it afterwards (views hold addresses only).
            last.delete()

    def _fill_header(self, h: Any, command: int, flags: int, seq: int, fields: dict[str, int]) -> None:
        h.magic = fields.pop("magic", L.MAGIC)
        h.version = fields.pop("version", L.PROTOCOL_VERSION)
        h.command = command
        h.flags = flags
        h.seq = seq
        h.num_envs = fields.pop("num_envs", getattr(self, "num_envs", 0))
        h.seed = fields.pop("seed", 0)
        h.n_values = fields.pop("n_values", 0)
        h.session = fields.pop("session", self.session)
        h.first_env = fields.pop("first_env", 0)
        h.env_count = fields.pop("env_count", 0)
        if fields:
            raise InputTypeError(f"unknown request header fields {sorted(fields)}")

    def _send(self, command: int, flags: int, blocks: int, fill: Any, **fields: int) -> tuple[int, int]:
        """Sends one request (after receiving the step-envs replies still due: its wait
        would drop them as strays); returns its (session, seq)."""
        if not self.closed:
            self._ranges.wait()
        return self._post(command, flags, blocks, fill, **fields)

    def _post(self, command: int, flags: int, blocks: int, fill: Any, **fields: int) -> tuple[int, int]:
        """Sends one request as it is, whatever is in flight; returns its (session, seq)."""
        self._check_open()
        # The previous reply (and every view on it) is released now, as documented.
        self._release()
        self._seq += 1
        seq = fields.pop("seq", self._seq)
        try:
            s = self._pub.loan_slice_uninit(blocks)
            try:
                h = L.RequestHeader.from_address(s.user_header_ptr)
                self._fill_header(h, command, flags, seq, fields)
                session = h.session
                if fill is not None:
                    fill(s.payload_ptr, blocks * L.ALIGN)
            except BaseException:
                s.delete()  # the loan must not outlive a failed fill
                raise
            receivers = s.assume_init().send()
            self._check_sent(receivers, command)
            self._notifier.notify()
        except _IOX_ERRORS as e:
            raise self._ipc_error(e, "sending", command) from None
        return session, seq

    def _ipc_error(self, e: Exception, doing: str, command: int) -> ShmError:
        what = L.COMMAND_NAMES.get(command, f"command {command}")
        return ShmError(f"iceoryx2 failed {doing} {what} on {self.service!r}: {e!r}")

    def _check_sent(self, receivers: int, command: int) -> None:
        if receivers > 0:
            return
        what = L.COMMAND_NAMES.get(command, f"command {command}")
        if not self.server_alive():
            raise ServerDiedError(f"the carpool server on {self.service!r} died or went away before {what}")
        raise RequestNotDeliveredError(
            f"the {what} request was not delivered to the carpool server on {self.service!r}: its request "
            f"queue is full (at most {L.MAX_IN_FLIGHT} requests may be in flight) or it went away"
        )

    def _version_error(self, version: Any, msg: str) -> ShmVersionError:
        tail = f" (server: {msg})" if msg else ""
        return ShmVersionError(
            f"the carpool server on {self.service!r} speaks protocol version {version}, this client version "
            f"{L.PROTOCOL_VERSION}; use a client and a server of the same carpool release{tail}"
        )

    def _wait(self, session: int, seq: int, command: int) -> tuple[Any, Any]:
        """Waits for the reply to (``session``, ``seq``); returns (header view, sample): the
        header view is valid while the sample is. Other replies are dropped; an error
        reply raises after its sample is released."""
        try:
            return self._wait_loop(session, seq, command)
        except _IOX_ERRORS as e:
            raise self._ipc_error(e, "waiting for the reply to", command) from None

    def _wait_loop(self, session: int, seq: int, command: int) -> tuple[Any, Any]:
        sub, listener = self._sub, self._listener
        deadline = None
        while True:
            s = sub.receive()
            while s is not None:
                h = L.ResponseHeader.from_address(s.user_header_ptr)
                if h.magic == L.MAGIC and h.version != L.PROTOCOL_VERSION:
                    # `status`, `seq` and `payload_bytes` keep their offsets in every version.
                    version = h.version
                    msg = _text(s, h) if h.status else ""
                    s.delete()
                    del s, h
                    raise self._version_error(version, msg)
                if h.magic != L.MAGIC or h.session != session or h.seq != seq:
                    self.dropped_replies += 1
                    _log.debug(
                        "dropped a reply of session %#x seq %d (waiting for session %#x seq %d)",
                        h.session, h.seq, session, seq,
                    )
                    s.delete()
                    s = sub.receive()
                    continue
                if h.status != L.STATUS_OK:
                    what = L.COMMAND_NAMES.get(command, f"command {command}")
                    status = h.status
                    msg = _text(s, h)
                    # Released before raising: the traceback keeps this frame alive.
                    s.delete()
                    del s, h
                    raise remote_error(status, what, msg)
                self._last = s  # keeps the views' memory alive until the next request
                return h, s
            if self._spin_s > 0:
                t_end = time.perf_counter() + self._spin_s
                while time.perf_counter() < t_end and not sub.has_samples():
                    pass
                if sub.has_samples():
                    continue
            if deadline is None:
                deadline = time.monotonic() + self._reply_timeout
            what = L.COMMAND_NAMES.get(command, f"command {command}")
            events = listener.timed_wait(self._poll)
            died = any(e.id.as_value == L.EVENT_PEER_DIED for e in events)
            if died or (not events and not self.server_alive()):
                if sub.has_samples():
                    continue
                raise ServerDiedError(
                    f"the carpool server on {self.service!r} died or went away while this client "
                    f"waited for its reply to {what}"
                )
            if not events and time.monotonic() >= deadline:
                raise ReplyTimeoutError(
                    f"no reply from the carpool server on {self.service!r} to {what} within {self._reply_timeout:.1f} s"
                )

    def _roundtrip_bytes(self, command: int, flags: int, blocks: int, fill: Any, **fields: int) -> tuple[Any, bytes]:
        session, seq = self._send(command, flags, blocks, fill, **fields)
        h, s = self._wait(session, seq, command)
        hdr = L.ResponseHeader.from_buffer_copy(h)
        data = ctypes.string_at(s.payload_ptr, min(int(hdr.payload_bytes), int(s.header.number_of_elements) * L.ALIGN))
        self._release()
        return hdr, data

    def raw_request(self, command: int, payload: bytes = b"", flags: int = 0, **fields: int) -> tuple[Any, bytes]:
        """Sends any header fields (``session``, ``seq``, ``version``, ...) and payload
        bytes and waits for the reply to them; for tests of the server's checks."""
        blocks = L.blocks_for(len(payload))

        def fill(ptr: int, _cap: int) -> None:
            ctypes.memmove(ptr, payload, len(payload))

        return self._roundtrip_bytes(command, flags, blocks, fill, **fields)

    def _array(self, s: Any, offset: int, dtype: Any, shape: tuple[int, ...]) -> np.ndarray:
        key = (s.payload_ptr + offset, np.dtype(dtype).str + str(shape))
        v = self._views.get(key)
        if v is None:
            if len(self._views) > 64:
                self._views.clear()
            count = int(np.prod(shape))
            nbytes = count * np.dtype(dtype).itemsize
            buf = (ctypes.c_uint8 * nbytes).from_address(s.payload_ptr + offset)
            v = np.frombuffer(buf, dtype=dtype, count=count).reshape(shape)
            v.flags.writeable = False
            self._views[key] = v
        return v

    # ------------------------------------------------ BatchEngine interface
    def reset(
        self,
        obs: np.ndarray,
        /,
        seed: int | None = None,
        seeds: np.ndarray | None = None,
        mask: np.ndarray | None = None,
    ) -> None:
        """Resets (all or ``mask``) and writes the new rows into ``obs``."""
        n = self.num_envs
        flags = 0
        if seed is not None:
            flags |= L.FLAG_SEED
        if seeds is not None:
            flags |= L.FLAG_PER_ENV_SEEDS
            seeds = np.ascontiguousarray(seeds, dtype=np.uint64)
            if seeds.shape != (n,):
                raise InputError(f"seeds must have shape ({n},), got {seeds.shape}")
        if mask is not None:
            flags |= L.FLAG_MASK
            mask = np.ascontiguousarray(mask, dtype=np.bool_)
            if mask.shape != (n,):
                raise InputError(f"reset_mask must have shape ({n},), got {mask.shape}")
        rl = self.reset_layout
        blocks = rl.total_bytes // L.ALIGN if flags & (L.FLAG_PER_ENV_SEEDS | L.FLAG_MASK) else 1

        def fill(ptr: int, _cap: int) -> None:
            if seeds is not None:
                ctypes.memmove(ptr + rl.seeds, seeds.ctypes.data, n * 8)
            if mask is not None:
                ctypes.memmove(ptr + rl.mask, mask.view(np.uint8).ctypes.data, n)

        session, seq = self._send(L.CMD_RESET, flags, blocks, fill, seed=0 if seed is None else int(seed))
        _, s = self._wait(session, seq, L.CMD_RESET)
        new = self._array(s, self.layout.obs, np.float32, (n, len(self.obs_names)))
        if mask is None:
            np.copyto(obs, new)
        else:
            obs[mask] = new[mask]

    def step_views(self, actions: np.ndarray, /) -> StepViews:
        """Steps; returns read-only views (:class:`carpool._engine.StepViews`: obs,
        reward, terminated, truncated, terms, status, final_obs or None) on the reply,
        owned by this core and valid until its next request."""
        nbytes = actions.nbytes
        if nbytes != self._step_nbytes:
            raise InputError(f"actions must have shape ({self.num_envs}, {self._ad}), got {actions.shape}")
        if self.closed:
            self._check_open()
        if self._ranges.in_flight():
            self._ranges.wait()
        # Fast path of _send/_wait: the step is the hot loop.
        self._release()
        self._seq += 1
        seq = self._seq
        try:
            u = self._loan(self._pub, self._step_blocks)
        except _IOX_ERRORS as e:
            raise self._ipc_error(e, "loaning", L.CMD_STEP) from None
        h = self._req_headers.get(u.user_header_ptr)
        if h is None:
            h = L.RequestHeader.from_address(u.user_header_ptr)
            self._req_headers[u.user_header_ptr] = h
        h.magic = L.MAGIC
        h.version = L.PROTOCOL_VERSION
        h.command = L.CMD_STEP
        h.flags = 0
        h.seq = seq
        h.num_envs = self.num_envs
        h.seed = 0
        h.n_values = self._step_values
        h.session = self.session
        h.first_env = 0
        h.env_count = 0
        dst = self._act_views.get(u.payload_ptr)
        if dst is None:
            if len(self._act_views) > 16:
                self._act_views.clear()
            buf = (ctypes.c_uint8 * nbytes).from_address(u.payload_ptr)
            dst = np.frombuffer(memoryview(buf), dtype=np.float32, count=self._step_values).reshape(actions.shape)
            self._act_views[u.payload_ptr] = dst
        if actions.shape != dst.shape:
            dst = dst.reshape(actions.shape)
        try:
            np.copyto(dst, actions, casting="no")
        except BaseException:
            u.delete()
            raise
        try:
            receivers = self._assume_init(u).send()
            self._check_sent(receivers, L.CMD_STEP)
            self._notifier.notify()
        except _IOX_ERRORS as e:
            raise self._ipc_error(e, "sending", L.CMD_STEP) from None
        _, s = self._wait(self.session, seq, L.CMD_STEP)
        views = self._step_views.get(s.payload_ptr)
        if views is None:
            views = self._make_step_views(s)
        return views

    def _make_step_views(self, s: Any) -> StepViews:
        if len(self._step_views) > 16:
            self._step_views.clear()
        lay = self.layout
        n, od = self.num_envs, lay.obs_dim
        fin = None if lay.final_obs is None else self._array(s, lay.final_obs, np.float32, (n, od))
        views = StepViews(
            self._array(s, lay.obs, np.float32, (n, od)),
            self._array(s, lay.reward, np.float32, (n,)),
            self._array(s, lay.terminated, np.bool_, (n,)),
            self._array(s, lay.truncated, np.bool_, (n,)),
            self._array(s, lay.terms, np.float32, (n, lay.n_terms)),
            self._array(s, lay.status, np.uint8, (n,)),
            fin,
        )
        self._step_views[s.payload_ptr] = views
        return views

    def step(
        self,
        actions: np.ndarray,
        obs: np.ndarray,
        rew: np.ndarray,
        term: np.ndarray,
        trunc: np.ndarray,
        terms: np.ndarray | None = None,
        status: np.ndarray | None = None,
        final_obs: np.ndarray | None = None,
        /,
    ) -> None:
        """BatchEngine-style step (:meth:`carpool._engine.Engine.step`): copies the reply
        into the caller's arrays."""
        o, r, te, tr, tm, st, fo = self.step_views(actions)
        np.copyto(obs, o)
        np.copyto(rew, r)
        np.copyto(term, te)
        np.copyto(trunc, tr)
        if terms is not None:
            np.copyto(terms, tm)
        if status is not None:
            np.copyto(status, st)
        if final_obs is not None and fo is not None:
            np.copyto(final_obs, fo)

    # ------------------------------------------- AsyncEngine (step-envs)
    def submit_step(self, actions: F32, first_env: int, env_count: int, /) -> int:
        """Sends the step of envs ``[first_env, first_env + env_count)`` (actions float32
        (env_count, A)); its ticket, at once (:meth:`carpool._shm_steps.RangeSteps.submit`)."""
        return self._ranges.submit(actions, first_env, env_count)

    def collect_step(
        self,
        ticket: int,
        obs_out: F32,
        reward_out: F32,
        terminated_out: Bools,
        truncated_out: Bools,
        terms_out: F32 | None = None,
        status_out: np.ndarray | None = None,
        final_obs_out: F32 | None = None,
        /,
    ) -> None:
        """Waits for the step of ``ticket`` and writes its outputs (env_count rows)."""
        self._check_open()
        self._ranges.collect(
            ticket, obs_out, reward_out, terminated_out, truncated_out, terms_out, status_out, final_obs_out
        )

    def wait_steps(self, discard: bool = False, /) -> None:
        """Waits until no step is in flight; ``discard``: drops uncollected outputs."""
        if not self.closed:
            self._ranges.wait(discard)

    # ------------------------------------------------ more of the engine
    def params(self, out: np.ndarray, /) -> None:
        """Every env's parameters into ``out`` (N × len(param_names), float64)."""
        _, data = self._roundtrip_bytes(L.CMD_GET_PARAMS, 0, 1, None)
        k = self.num_envs * len(self.param_names)
        out[...] = np.frombuffer(data, dtype=np.float64, count=k).reshape(out.shape)

    def config_toml(self) -> str:
        return str(self.info.get("config_toml", ""))

    def close(self) -> None:
        """Ends the session (the server keeps serving) and drops the ports."""
        if self.closed:
            return
        try:
            if self.server_alive():
                saved = self._reply_timeout
                self._reply_timeout = min(saved, 2.0)
                self._ranges.wait(discard=True)
                self._roundtrip_bytes(L.CMD_CLOSE, 0, 1, None)
        except ShmError:
            pass
        finally:
            self._ranges.abandon()
            self._drop_ports()

    def _drop_ports(self) -> None:
        self._release()
        self.closed = True
        self._views.clear()
        for attr in ("_listener", "_notifier", "_sub", "_pub"):
            port = getattr(self, attr, None)
            if port is not None:
                port.delete()
        self._services = None


if TYPE_CHECKING:  # mypy checks that ShmCore satisfies the interfaces VectorEnv reads it through
    from carpool._async_steps import AsyncEngine

    def _shm_core_is_a_view_engine(core: ShmCore) -> ViewEngine:
        return core

    def _shm_core_is_an_async_engine(core: ShmCore) -> AsyncEngine:
        return core
