"""The shared-memory client: a ``carpool serve`` server as a ``carpool.VectorEnv``.

::

    $ target/release/carpool serve --num-envs 4096 --service lk0 &
    >>> import carpool.shm
    >>> env = carpool.shm.connect("lk0", timeout_s=10)
    >>> obs, info = env.reset(seed=0)
    >>> obs, rew, term, trunc, info = env.step(actions)

:func:`connect` returns a :class:`ShmVectorEnv`, a subclass of
:class:`carpool.VectorEnv` (so a ``gymnasium.vector.VectorEnv``) with the same
interface, infos and autoreset behaviour; only the engine lives in the server
process. It is built on the ``iceoryx2`` package (PyPI); the server creates every
service and this client only opens them.

Zero copy: the server's engine writes its outputs straight into a shared-memory
sample; with ``copy=False`` :meth:`~ShmVectorEnv.step` returns read-only numpy views
on that sample, valid until the next call (as the in-process env's buffers are
overwritten by the next step). ``copy=True`` (the default) copies them once.
Observations of :meth:`~ShmVectorEnv.reset` are always copied.

Failures: a server that dies while the client waits raises :class:`ServerDiedError`
within the client's poll slice; no reply within ``reply_timeout_s`` raises
:class:`ReplyTimeoutError`; no server on the name raises :class:`NoServerError`;
a server that already has a client raises :class:`ServerBusyError`. Rejected input
raises the same ``carpool.InputError`` as in process, naming the value.

Shared-memory segments are readable only by the user who runs the server: run
server and client as the same user.
"""

from __future__ import annotations

import ctypes
import json
import time
from typing import Any, Sequence

import iceoryx2 as iox2
import numpy as np
from gymnasium.vector import AutoresetMode

from carpool import _shm_layout as L
from carpool.errors import CarpoolError, ClosedError, InputError, InternalError
from carpool.vector_env import _MODES, VectorEnv

__all__ = [
    "NoServerError",
    "ReplyTimeoutError",
    "ServerBusyError",
    "ServerDiedError",
    "ShmError",
    "ShmProtocolError",
    "ShmVectorEnv",
    "connect",
]

iox2.set_log_level_from_env_or(iox2.LogLevel.Error)


class ShmError(CarpoolError, RuntimeError):
    """A shared-memory connection failed."""


class NoServerError(ShmError, TimeoutError):
    """No server appeared on the service name within the timeout."""


class ServerBusyError(ShmError):
    """The server already has a client (it serves one at a time)."""


class ServerDiedError(ShmError):
    """The server died or went away while the client waited."""


class ReplyTimeoutError(ShmError, TimeoutError):
    """The server (still alive) did not reply within the timeout."""


class ShmProtocolError(ShmError, ValueError):
    """The server rejected a malformed message (version, N, size)."""


def _sname(name: str) -> Any:
    return iox2.ServiceName.new(name)


class ShmCore:
    """The engine behind a server, with the methods of ``carpool._core.BatchEngine``
    that :class:`carpool.VectorEnv` uses, plus :meth:`step_views` (zero copy).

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
        self._last: Any = None  # the sample the current views point into
        self._views: dict[tuple[int, str], Any] = {}
        self._step_views: dict[int, tuple[Any, ...]] = {}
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
            opened = self._try_open(names)
            if opened is not None:
                break
            if time.monotonic() - t0 >= timeout_s:
                raise NoServerError(
                    f"no carpool server on service {service!r} (waited {timeout_s:.1f} s); "
                    f"start one with `carpool serve --service {service} ...`"
                )
            time.sleep(0.01)
        req_svc, resp_svc, to_server, to_client = opened
        self._services = opened
        try:
            self._pub = (
                req_svc.publisher_builder()
                .initial_max_slice_len(1)
                .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                .max_loaned_samples(1)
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
        hdr, payload = self._roundtrip_bytes(L.CMD_GET_SPEC, 0, 1, None)
        info = json.loads(payload[: hdr.payload_bytes].decode())
        if info.get("protocol_version") != L.PROTOCOL_VERSION:
            raise ShmProtocolError(
                f"server speaks protocol {info.get('protocol_version')}, this client {L.PROTOCOL_VERSION}"
            )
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
    def _try_open(self, names: dict[str, str]) -> tuple[Any, Any, Any, Any] | None:
        try:
            to_server = self._node.service_builder(_sname(names["to_server"])).event().open()
            to_client = self._node.service_builder(_sname(names["to_client"])).event().open()
            req = (
                self._node.service_builder(_sname(names["request"]))
                .publish_subscribe(iox2.Slice[L.Block64])
                .user_header(L.RequestHeader)
                .open()
            )
            resp = (
                self._node.service_builder(_sname(names["response"]))
                .publish_subscribe(iox2.Slice[L.Block64])
                .user_header(L.ResponseHeader)
                .open()
            )
        except Exception:
            return None
        ready = (
            to_server.dynamic_config.number_of_listeners >= 1
            and req.dynamic_config.number_of_subscribers >= 1
            and resp.dynamic_config.number_of_publishers >= 1
        )
        return (req, resp, to_server, to_client) if ready else None

    def server_alive(self) -> bool:
        """Whether the server's iceoryx2 node is alive."""
        if self._server_node is None:
            return True
        for s in iox2.Node.list(iox2.ServiceType.Ipc, iox2.config.global_config()):
            if isinstance(s, iox2.NodeState.Alive) and s._0.id.value == self._server_node:
                return True
        return False

    def _check_open(self) -> None:
        if self.closed:
            raise ClosedError(f"the shared-memory client of {self.service!r} is closed")

    def _send(self, command: int, flags: int, blocks: int, fill: Any, **fields: int) -> int:
        self._check_open()
        # The previous reply (and every view on it) is released now, as documented.
        self._last = None
        self._seq += 1
        s = self._pub.loan_slice_uninit(blocks)
        h = L.RequestHeader.from_address(s.user_header_ptr)
        h.magic = fields.pop("magic", L.MAGIC)
        h.version = fields.pop("version", L.PROTOCOL_VERSION)
        h.command = command
        h.flags = flags
        h.seq = self._seq
        h.num_envs = fields.pop("num_envs", getattr(self, "num_envs", 0))
        h.seed = fields.pop("seed", 0)
        h.n_values = fields.pop("n_values", 0)
        if fill is not None:
            fill(s.payload_ptr, blocks * L.ALIGN)
        s.assume_init().send()
        self._notifier.notify()
        return self._seq

    def _wait(self, seq: int, command: int) -> tuple[Any, Any]:
        """Waits for the reply to ``seq``; returns (header, sample)."""
        sub, listener = self._sub, self._listener
        deadline = None
        while True:
            s = sub.receive()
            while s is not None:
                h = L.ResponseHeader.from_address(s.user_header_ptr)
                if h.seq == seq:
                    if h.status != L.STATUS_OK:
                        what = L.COMMAND_NAMES.get(command, f"command {command}")
                        n = h.payload_bytes
                        msg = ctypes.string_at(s.payload_ptr, n).decode("utf-8", "replace")
                        status = h.status
                        raise self._remote_error(status, what, msg)
                    self._last = s  # keeps the views' memory alive
                    return h, s
                s = None  # release a stale reply before taking the next
                s = sub.receive()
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

    @staticmethod
    def _remote_error(status: int, what: str, msg: str) -> Exception:
        text = f"server rejected {what}: {msg}"
        if status == L.STATUS_INVALID_INPUT:
            return InputError(msg)
        if status == L.STATUS_INTERNAL:
            return InternalError(text)
        return ShmProtocolError(f"{text} ({L.STATUS_NAMES.get(status, status)})")

    def _roundtrip_bytes(self, command: int, flags: int, blocks: int, fill: Any, **fields: int) -> tuple[Any, bytes]:
        seq = self._send(command, flags, blocks, fill, **fields)
        h, s = self._wait(seq, command)
        n = max(int(h.payload_bytes), 0)
        data = ctypes.string_at(s.payload_ptr, n)
        hdr = L.ResponseHeader.from_buffer_copy(h)
        self._last = None
        return hdr, data

    def raw_request(self, command: int, payload: bytes = b"", flags: int = 0, **fields: int) -> tuple[Any, bytes]:
        """Sends any header fields and payload bytes; for tests of the server's checks."""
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

        seq = self._send(L.CMD_RESET, flags, blocks, fill, seed=0 if seed is None else int(seed))
        _, s = self._wait(seq, L.CMD_RESET)
        new = self._array(s, self.layout.obs, np.float32, (n, len(self.obs_names)))
        if mask is None:
            np.copyto(obs, new)
        else:
            obs[mask] = new[mask]

    def step_views(self, actions: np.ndarray) -> tuple[np.ndarray, ...]:
        """Steps; returns read-only views (obs, reward, terminated, truncated, terms,
        status, final_obs or None) on the reply, valid until the next request."""
        nbytes = actions.nbytes
        if nbytes != self._step_nbytes:
            raise InputError(f"actions must have shape ({self.num_envs}, {self._ad}), got {actions.shape}")
        if self.closed:
            self._check_open()
        # Fast path of _send/_wait: the step is the hot loop.
        self._last = None
        self._seq += 1
        seq = self._seq
        u = self._loan(self._pub, self._step_blocks)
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
        dst = self._act_views.get(u.payload_ptr)
        if dst is None:
            if len(self._act_views) > 16:
                self._act_views.clear()
            buf = (ctypes.c_uint8 * nbytes).from_address(u.payload_ptr)
            dst = np.frombuffer(buf, dtype=np.float32, count=self._step_values).reshape(actions.shape)
            self._act_views[u.payload_ptr] = dst
        if actions.shape != dst.shape:
            dst = dst.reshape(actions.shape)
        np.copyto(dst, actions, casting="no")
        self._assume_init(u).send()
        self._notifier.notify()
        _, s = self._wait(seq, L.CMD_STEP)
        views = self._step_views.get(s.payload_ptr)
        if views is None:
            views = self._make_step_views(s)
        return views

    def _make_step_views(self, s: Any) -> tuple[Any, ...]:
        if len(self._step_views) > 16:
            self._step_views.clear()
        lay = self.layout
        n, od = self.num_envs, lay.obs_dim
        fin = None if lay.final_obs is None else self._array(s, lay.final_obs, np.float32, (n, od))
        views = (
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

    def step(self, actions, obs, rew, term, trunc, terms=None, status=None, final_obs=None) -> None:
        """BatchEngine-style step: copies the reply into the given arrays."""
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

    def params(self, out: np.ndarray) -> None:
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
                self._roundtrip_bytes(L.CMD_CLOSE, 0, 1, None)
        except ShmError:
            pass
        finally:
            self.closed = True
            self._views.clear()
            self._last = None
            for attr in ("_listener", "_notifier", "_sub", "_pub"):
                port = getattr(self, attr, None)
                if port is not None:
                    port.delete()
            self._services = None


class ShmVectorEnv(VectorEnv):
    """:class:`carpool.VectorEnv` whose engine runs in a ``carpool serve`` process.

    Same interface, spaces, infos, seeding and autoreset as the in-process env (the
    autoreset mode is the server's). ``copy=False``: ``step`` returns read-only views
    on the shared-memory reply, valid until the next call.
    """

    def __init__(
        self,
        core: ShmCore,
        copy: bool = True,
        seed: int | None = None,
        info_keys: Sequence[str] | None = (),
    ) -> None:
        mode = _MODES[core.autoreset]
        super().__init__(core.num_envs, seed=seed, autoreset_mode=mode, copy=copy, info_keys=info_keys, _core=core)
        # The step outputs are views on the reply (set by each step), not buffers.
        self._want_terms = self._terms_buf is not None
        self._want_status = self._status_buf is not None
        self._terms_buf = None
        self._status_buf = None
        self._final_obs = None

    @property
    def core(self) -> ShmCore:  # type: ignore[override]
        """The shared-memory connection (:class:`ShmCore`)."""
        return self._core  # type: ignore[return-value]

    def reset(self, *, seed: Any = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        # The base class may write rows into self._obs: make sure it is ours, not a
        # read-only view on a reply.
        if not self._obs.flags.writeable:
            self._obs = np.array(self._obs)
        return super().reset(seed=seed, options=options)

    def _step_outputs(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not a.flags.c_contiguous:
            a = np.ascontiguousarray(a)
        obs, rew, term, trunc, terms, status, fin = self.core.step_views(a)
        if self.copy:
            obs, rew, term, trunc = obs.copy(), rew.copy(), term.copy(), trunc.copy()
        # The info helpers of VectorEnv read these (they copy what they keep).
        self._terms_buf = terms if self._want_terms else None
        self._status_buf = status if self._want_status else None
        self._final_obs = fin
        return obs, rew, term, trunc

    def __repr__(self) -> str:
        return (
            f"carpool.shm.ShmVectorEnv(service={self.core.service!r}, num_envs={self.num_envs}, "
            f"autoreset_mode={self.autoreset_mode.name}, copy={self.copy}, id={self.core.id!r})"
        )


def connect(
    service: str,
    timeout_s: float = 10.0,
    *,
    copy: bool = True,
    seed: int | None = None,
    info_keys: Sequence[str] | None = (),
    reply_timeout_s: float | None = None,
    poll_s: float = 0.05,
    spin_us: float = 0.0,
) -> ShmVectorEnv:
    """Connects to the ``carpool serve`` server on ``service``.

    Args:
        service: the server's ``--service`` name.
        timeout_s: how long to wait for the server to appear (:class:`NoServerError`).
        copy, seed, info_keys: as for :class:`carpool.VectorEnv`.
        reply_timeout_s: how long one request waits for its reply (default
            ``max(timeout_s, 30)``); a server that dies is reported sooner, within
            ``poll_s``.
        poll_s: longest single block on the event between liveness checks.
        spin_us: poll this long for a reply before blocking (0: block at once).
    """
    core = ShmCore(service, timeout_s=timeout_s, reply_timeout_s=reply_timeout_s, poll_s=poll_s, spin_us=spin_us)
    return ShmVectorEnv(core, copy=copy, seed=seed, info_keys=info_keys)
