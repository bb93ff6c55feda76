"""How every process the launcher starts (robot, floor, central allocator) runs and ends.

``run_until_stopped(node, body)``: SIGTERM and SIGINT set ``node.stop`` (the
node's loop checks it and returns), ``body`` runs, and ``node.close()`` runs
whatever happened.  After a clean close a late SIGTERM is ignored: Python
restores default handlers while the interpreter shuts down, which would turn
a clean exit into -15 on a loaded machine.
"""

from __future__ import annotations

import signal
from collections.abc import Callable
from typing import Any


def run_until_stopped(node: Any, body: Callable[[], None]) -> int:
    def stop(signum: int, frame: Any) -> None:
        node.stop = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        body()
    finally:
        node.close()
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return 0
