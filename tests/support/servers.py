"""The servers of the shared-memory tests: a `carpool serve` process (or another command)
killed on exit, and unique service names.

Nothing here binds to the network: iceoryx2 services live in shared memory.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Self


ROOT = Path(__file__).resolve().parents[2]
CARPOOL = Path(os.environ.get("CARPOOL_BIN", ROOT / "target" / "release" / "carpool"))
TOOL = ROOT / "target" / "release" / "carpool-shm-tool"

_counter = itertools.count()


def unique(tag: str) -> str:
    return f"carpool-pytest/{tag}/{os.getpid()}-{next(_counter)}"


class Server:
    """A `carpool serve` process; killed on exit."""

    def __init__(
        self,
        service: str,
        n: int,
        *extra: str,
        timeout_s: float = 20.0,
        command: list[str] | None = None,
        threads: int = 2,
        plain: bool = False,
    ) -> None:
        """``command`` runs the command line (default: the checkout's binary); with
        ``plain``, ``command`` is the whole command (no ``serve`` arguments added)."""
        self.service = service
        args = (
            list(command or [])
            if plain
            else [*(command or [str(CARPOOL)]), "serve", "--service", service, "--num-envs", str(n)]
            + ["--threads", str(threads), *extra]
        )
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        ready = threading.Event()
        self.lines: list[str] = []

        def read() -> None:
            assert self.proc.stdout is not None
            for line in self.proc.stdout:
                self.lines.append(line)
                if "ready" in line:
                    ready.set()

        # Its log is drained all along: a full pipe would block the server.
        self.log: list[str] = []

        def drain() -> None:
            assert self.proc.stderr is not None
            for line in self.proc.stderr:
                self.log.append(line)

        threading.Thread(target=read, daemon=True).start()
        self._drain = threading.Thread(target=drain, daemon=True)
        self._drain.start()
        if not ready.wait(timeout_s):
            self.kill()
            self._drain.join(5)
            raise RuntimeError(f"server on {service} not ready within {timeout_s} s: {''.join(self.log)}")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)

    def stop(self) -> str:
        """SIGTERM, wait, and return the server's stderr (its log)."""
        self.kill(signal.SIGTERM)
        self._drain.join(5)
        return "".join(self.log)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()
