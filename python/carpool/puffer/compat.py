"""PufferLib 3.0.0 workarounds behind :mod:`carpool.puffer`: importing PufferLib (and its
trainer) without the side effects of the import, a missing PufferLib as a carpool error,
the fix of ``pufferlib.vector.Multiprocessing``'s reset hang, and the end of worker
processes whose owner died.

The public names here (:class:`PufferLibMissingError`, :class:`Multiprocessing`,
:func:`import_pufferl`) are ``carpool.puffer``'s: import them from there.
"""

from __future__ import annotations

import contextlib
import io
import os
import signal
import threading
import time
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np

from carpool.errors import CarpoolError, InputTypeError
from carpool.vector.args import is_int


class PufferLibMissingError(CarpoolError, ImportError):
    """PufferLib (or a module it imports) is not installed: ``carpool.puffer`` needs
    ``pufferlib==3.0.0``, installed by ``scripts/install_pufferlib.sh``."""


PufferLibMissingError.__module__ = "carpool.puffer"  # its public home (this module's own import raises it)


_INSTALL_HINT = (
    "carpool.puffer needs PufferLib 3.0 (pufferlib==3.0.0) and the modules it imports (psutil; its "
    "trainer also torch, rich, rich-argparse, pyro-ppl). Its PyPI sdist cannot be installed by a plain "
    "`pip install` beside carpool (it downloads raylib from GitHub and pins numpy<2, gymnasium<=0.29.1): "
    "run `bash scripts/install_pufferlib.sh PYTHON` from a carpool checkout (`make puffer` for the dev "
    "venv; docs/puffer.md)"
)


@contextlib.contextmanager
def pufferlib_import(what: str) -> Iterator[None]:
    """Imports PufferLib modules (``what`` names them in the error) without their side
    effects on this process: PufferLib's import adds a global ``ignore
    DeprecationWarning`` filter and a ``resources`` symlink in the current directory,
    and an old ``gym`` (which it imports if present) prints a notice to stderr. An
    ``ImportError`` becomes a :class:`PufferLibMissingError` with the install hint."""
    had_link = os.path.lexists("resources")
    try:
        with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
            warnings.simplefilter("ignore", DeprecationWarning)
            yield
    except ImportError as e:
        raise PufferLibMissingError(f"{_INSTALL_HINT}; importing {what} failed with: {e}") from e
    finally:
        if not had_link and os.path.islink("resources"):
            target = os.readlink("resources")
            if os.path.normpath(target).endswith(os.path.join("pufferlib", "resources")):
                with contextlib.suppress(OSError):
                    os.remove("resources")


with pufferlib_import("pufferlib"):
    import pufferlib
    import pufferlib.vector


def import_pufferl() -> Any:
    """``pufferlib.pufferl``, PufferLib's trainer module, imported without the side
    effects of its import on this process: it turns every ``RuntimeWarning`` into an
    error (a global warnings filter) and makes SIGINT end the process at once with
    status 0 (``os._exit(0)``); both are undone (the SIGINT handler only when called
    from the main thread, the only one PufferLib's import works in). Needs torch and
    PufferLib's compiled ``pufferlib._C``.

    Returns:
        The module (``pufferl.PuffeRL(config, vecenv, policy)`` is the trainer).
    """
    main = threading.current_thread() is threading.main_thread()
    handler = signal.getsignal(signal.SIGINT) if main else None
    try:
        with pufferlib_import("pufferlib.pufferl"):
            import pufferlib.pufferl
    finally:
        if main and handler is not None:
            signal.signal(signal.SIGINT, handler)
    return pufferlib.pufferl


class Multiprocessing(pufferlib.vector.Multiprocessing):  # type: ignore[misc]  # pufferlib is untyped
    """``pufferlib.vector.Multiprocessing`` (PufferLib 3.0.0) with one fix, which
    :func:`carpool.puffer.make_vecenv` uses.

    The fix: a ``reset`` after a ``recv`` (so after ``step``, or after another
    ``reset``) whose batch brought infos hung for ever. The workers of that batch still
    show the "infos sent" state that ``recv`` already consumed, and ``async_reset``
    waited on their pipes for infos that never came. Here those workers are marked idle
    first. Arguments as PufferLib's.
    """

    def async_reset(self, seed: int = 0) -> None:
        """Resets every worker's envs (worker w with ``seed + w``); see PufferLib."""
        v = pufferlib.vector
        if self.flag == v.SEND and getattr(self, "w_slice", None) is not None:
            sem = self.buf["semaphores"]
            done = sem[self.w_slice]
            sem[self.w_slice] = np.where(done == v.INFO, v.MAIN, done)
        super().async_reset(seed)


Multiprocessing.__module__ = "carpool.puffer"


def exit_with_owner(owner_pid: Any) -> None:
    """In a child process of ``owner_pid``: a daemon thread that ends this process once
    its parent is no longer ``owner_pid`` (the owner died; polled every second).
    PufferLib's workers would otherwise outlive it, spinning."""
    if not is_int(owner_pid):
        raise InputTypeError(f"owner_pid must be an int or None, got {type(owner_pid).__name__} {owner_pid!r}")
    owner = int(owner_pid)
    if os.getpid() == owner or os.getppid() != owner:
        return

    def watch() -> None:
        while os.getppid() == owner:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="carpool-puffer-owner-watch", daemon=True).start()
