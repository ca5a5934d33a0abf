"""Steps of ranges of envs over shared memory (the protocol's step-envs command), for
``carpool.VectorEnv(..., batch_size=B)`` served by a ``carpool serve`` server: the
:class:`carpool._async_steps.AsyncEngine` half of :class:`carpool._shm_core.ShmCore`.

A step-envs request carries the actions of envs ``[first_env, first_env + env_count)``
alone and its reply their outputs alone, in the step layout for ``env_count`` rows (the
server's engine writes them into the reply, as for a whole step). Up to
``MAX_IN_FLIGHT`` = 2 requests may be in flight (sent, reply not yet received); the
server steps them in the order sent, so while it steps one group the caller computes
the next group's actions. A submit beyond that first receives the oldest reply into a
private copy (it waits for a step already running, never for the caller).

Errors: a step the server rejects (a non-finite action under the task's ``error``
policy: ``InputError``, the engine's message) is raised by :meth:`RangeSteps.collect`
of its ticket; the server stepped nothing of it. A failure of the connection itself
(server died, reply timeout) is raised by the call that meets it.
"""

from __future__ import annotations

import ctypes
from collections import deque
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import numpy.typing as npt

from carpool import _shm_layout as L
from carpool._shm_errors import REPLY_ERRORS, ShmProtocolError
from carpool._vector_infos import StepOutputs
from carpool.errors import InputError, InputTypeError, StateError

if TYPE_CHECKING:
    from carpool._shm_core import ShmCore

__all__ = ["RangeSteps"]


class _Sent(NamedTuple):
    seq: int
    first_env: int
    env_count: int


def _write(outs: StepOutputs, got: StepOutputs) -> None:
    """Copies ``got`` into the arrays of ``outs`` (the caller's arrays to fill) that the
    caller wants (not None)."""
    for dst, src in zip(outs, got, strict=True):
        if dst is not None and src is not None:
            np.copyto(dst, src)


class RangeSteps:
    """The step-envs requests of one :class:`ShmCore` (see the module docs).

    Args:
        core: the connected core (its spec read); this object sends through it.
    """

    def __init__(self, core: ShmCore) -> None:
        self._core = core
        self._sent: deque[_Sent] = deque()  # in flight, oldest first
        # Received before they were collected (or their error), by ticket.
        self._done: dict[int, StepOutputs | Exception] = {}
        self._layouts: dict[int, L.StepLayout] = {}

    def in_flight(self) -> int:
        """Requests sent and not yet received."""
        return len(self._sent)

    def _layout(self, count: int) -> L.StepLayout:
        lay = self._layouts.get(count)
        if lay is None:
            c = self._core
            lay = L.StepLayout.new(count, len(c.obs_names), len(c.reward_terms), c.autoreset == "same_step")
            self._layouts[count] = lay
        return lay

    def submit(self, actions: Any, first_env: int, env_count: int) -> int:
        """Sends the step of envs ``[first_env, first_env + env_count)`` with ``actions``
        (float32 (env_count, A), C order); returns its ticket at once (after receiving
        the oldest reply, when ``MAX_IN_FLIGHT`` are in flight). ``InputError`` /
        ``InputTypeError`` for a bad array, nothing sent. The range is the server's to
        check (the engine's one rule, whole SIMD blocks): a bad one is a bad-request,
        raised by :meth:`collect`."""
        c = self._core
        ad = len(c.action_names)
        first, count = int(first_env), int(env_count)
        if not isinstance(actions, np.ndarray) or actions.dtype != np.float32:
            raise InputTypeError(f"actions must be a float32 numpy array, got {type(actions).__name__}")
        if actions.shape != (count, ad):
            raise InputError(
                f"actions must have shape ({count}, {ad}) for envs {first}..{first + count}, got {actions.shape}"
            )
        if len(self._sent) >= L.MAX_IN_FLIGHT:
            self._receive_oldest(None)
        data = np.ascontiguousarray(actions)

        def fill(ptr: int, _cap: int) -> None:
            ctypes.memmove(ptr, data.ctypes.data, data.nbytes)

        _, seq = c._post(
            L.CMD_STEP_ENVS,
            0,
            L.step_request_bytes(count, ad) // L.ALIGN,
            fill,
            n_values=count * ad,
            first_env=first,
            env_count=count,
        )
        self._sent.append(_Sent(seq, first, count))
        return seq

    def collect(
        self,
        ticket: int,
        obs_out: npt.NDArray[np.float32],
        reward_out: npt.NDArray[np.float32],
        terminated_out: npt.NDArray[np.bool_],
        truncated_out: npt.NDArray[np.bool_],
        terms_out: npt.NDArray[np.float32] | None = None,
        status_out: npt.NDArray[np.uint8] | None = None,
        final_obs_out: npt.NDArray[np.float32] | None = None,
    ) -> None:
        """Waits for the reply of ``ticket`` (receiving older ones first, into copies)
        and writes its outputs (env_count rows) straight from the reply; raises the
        server's error for a rejected step. ``StateError`` for a ticket that is not
        outstanding."""
        outs = StepOutputs(obs_out, reward_out, terminated_out, truncated_out, terms_out, status_out, final_obs_out)
        while ticket not in self._done:
            if not self._sent or all(s.seq != ticket for s in self._sent):
                raise StateError(f"step ticket {ticket} is not in flight (collected already, or never sent)")
            if self._sent[0].seq == ticket:
                self._receive_oldest(outs)
                return
            self._receive_oldest(None)
        got = self._done.pop(ticket)
        if isinstance(got, Exception):
            raise got
        _write(outs, got)

    def wait(self, discard: bool = False) -> None:
        """Receives every reply in flight (kept for :meth:`collect`; ``discard``: dropped,
        with the ones kept already)."""
        while self._sent:
            self._receive_oldest(None, keep=not discard)
        if discard:
            self._done.clear()

    def abandon(self) -> None:
        """Forgets every request (the connection is closing)."""
        self._sent.clear()
        self._done.clear()

    def _receive_oldest(self, outs: StepOutputs | None, keep: bool = True) -> None:
        """Waits for the oldest request's reply and writes its outputs into ``outs``
        (raising the server's error), or, without ``outs``, keeps a copy of them (or the
        error) for its :meth:`collect` (``keep`` False: drops them)."""
        c = self._core
        sent = self._sent[0]
        try:
            h, s = c._wait(c.session, sent.seq, L.CMD_STEP_ENVS)
        except REPLY_ERRORS as e:  # the server answered: with an error, nothing stepped
            self._sent.popleft()
            if outs is not None:
                raise
            if keep:
                self._done[sent.seq] = e
            return
        self._sent.popleft()
        try:
            if (h.first_env, h.env_count) != (sent.first_env, sent.env_count):
                raise ShmProtocolError(
                    f"the reply to step-envs seq {sent.seq} is for envs {h.first_env}+{h.env_count}, the request "
                    f"for {sent.first_env}+{sent.env_count}"
                )
            lay = self._layout(sent.env_count)
            got_bytes = int(s.header.number_of_elements) * L.ALIGN
            if got_bytes < lay.total_bytes:
                raise ShmProtocolError(
                    f"a step-envs reply of {got_bytes} bytes; its layout for {sent.env_count} envs needs "
                    f"{lay.total_bytes}"
                )
            if outs is None and not keep:
                return
            k, d, t = sent.env_count, lay.obs_dim, lay.n_terms
            views = StepOutputs(
                c._array(s, lay.obs, np.float32, (k, d)),
                c._array(s, lay.reward, np.float32, (k,)),
                c._array(s, lay.terminated, np.bool_, (k,)),
                c._array(s, lay.truncated, np.bool_, (k,)),
                c._array(s, lay.terms, np.float32, (k, t)),
                c._array(s, lay.status, np.uint8, (k,)),
                None if lay.final_obs is None else c._array(s, lay.final_obs, np.float32, (k, d)),
            )
            if outs is None:
                fin = views.final_obs
                self._done[sent.seq] = StepOutputs(
                    views.obs.copy(),
                    views.reward.copy(),
                    views.terminated.copy(),
                    views.truncated.copy(),
                    None if views.terms is None else views.terms.copy(),
                    None if views.status is None else views.status.copy(),
                    None if fin is None else fin.copy(),
                )
            else:
                _write(outs, views)
        finally:
            c._release()
