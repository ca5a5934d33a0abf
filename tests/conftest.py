"""Fixtures shared by the tests of every part of the package (``tests/`` mirrors
``python/carpool``: ``vector/``, ``shm/``, ``capi/``, ``control/``, ``evaluation/``,
``puffer/``, ``ray/``; helpers in ``support/``).

* :func:`serve`: ``carpool serve`` processes, killed when the test ends, even when it
  fails (every wait bounded);
* :func:`connect`: shared-memory envs (``carpool.shm.connect``), closed when it ends;
* :func:`reference`: in-process ``carpool.VectorEnv``\\ s, closed when it ends: what a
  test compares the other front ends with, bit for bit.

Nothing binds to the network: iceoryx2 services live in shared memory.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest

import carpool
from support.servers import CARPOOL, Server, unique


@pytest.fixture
def serve() -> Iterator[Callable[..., Server]]:
    """``serve(n, *extra, tag="srv", **kw)``: a started ``carpool serve`` of ``n`` envs
    (extra command-line arguments, ``threads=``...) on a fresh service name; killed at the
    end of the test. Skips when the binary is not built."""
    if not CARPOOL.exists():
        pytest.skip(f"{CARPOOL} not built (make build-cli)")
    started: list[Server] = []

    def start(n: int, *extra: str, tag: str = "srv", **kw: Any) -> Server:
        srv = Server(unique(tag), n, *extra, **kw)
        started.append(srv)
        return srv

    yield start
    for srv in started:
        srv.kill()


@pytest.fixture
def connect() -> Iterator[Callable[..., Any]]:
    """``connect(service, **kw)``: ``carpool.shm.connect(service, timeout_s=10, **kw)``,
    closed at the end of the test."""
    import carpool.shm

    envs: list[Any] = []

    def open_env(service: str, **kw: Any) -> Any:
        kw.setdefault("timeout_s", 10)
        env = carpool.shm.connect(service, **kw)
        envs.append(env)
        return env

    yield open_env
    for env in envs:
        env.close()


@pytest.fixture
def reference() -> Iterator[Callable[..., carpool.VectorEnv]]:
    """``reference(n, **kw)``: an in-process ``carpool.VectorEnv(n, num_threads=1, **kw)``,
    closed at the end of the test."""
    envs: list[carpool.VectorEnv] = []

    def make(n: int, **kw: Any) -> carpool.VectorEnv:
        kw.setdefault("num_threads", 1)
        env = carpool.VectorEnv(n, **kw)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.close()


@pytest.fixture(autouse=True, scope="session")
def _sb3_logs_in_pytest_tmp(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    """stable-baselines3 makes a log directory for every ``learn`` (``$TMPDIR/SB3-<date>``
    unless ``SB3_LOGDIR`` is set): point it at pytest's own temporary directory, which
    pytest prunes, so the suite leaves nothing behind in /tmp."""
    mp = pytest.MonkeyPatch()
    mp.setenv("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3-logs")))
    yield
    mp.undo()
