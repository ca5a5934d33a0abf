"""The engine's Python interface is written once: ``python/carpool/_core.pyi`` describes
the compiled module, and everything else is checked against it.

* mypy's stubtest compares the stub with the compiled ``carpool._core``: a function,
  class, method or argument added in Rust and not described in the stub (or described
  and gone) fails here;
* mypy (strict, the package's settings) checks the package against the stub, including
  that both Rust engines satisfy the Protocols of :mod:`carpool.engine`
  (``_batch_engine_is_an_engine``, ``_shm_client_is_an_engine``): a Protocol member the
  stub lacks fails here.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytest.importorskip("mypy")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=ROOT, capture_output=True, text=True, timeout=600, check=False
    )


def test_the_stub_describes_the_compiled_module() -> None:
    out = run("mypy.stubtest", "carpool._core", "--mypy-config-file", "pyproject.toml")
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_package_and_its_engine_protocols_check_against_the_stub() -> None:
    out = run("mypy")
    assert out.returncode == 0, out.stdout + out.stderr
