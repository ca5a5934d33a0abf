"""``python -m carpool`` and the ``carpool`` console script: the command line
(``carpool serve | bench | rollout | check-config``), compiled into the extension, so that
a pip-installed carpool has it without a cargo build.

Same options, output and exit status as the ``carpool`` binary of a checkout
(``target/release/carpool``).
"""

from __future__ import annotations

import signal
import sys

from carpool import _core


def main() -> int:
    """Runs the command line on ``sys.argv[1:]``; returns its exit status."""
    # As the native binary: Ctrl-C ends a rollout or a bench at once (Python's handler
    # would only raise after the command returned). `serve` installs its own handler
    # for SIGINT and SIGTERM and ends cleanly, as the binary does.
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    return _core.cli_main(["carpool", *sys.argv[1:]])


if __name__ == "__main__":
    sys.exit(main())
