"""How every process the launcher starts (robot, floor, central allocator) runs and ends.

``run_until_stopped(node, body)``: SIGTERM and SIGINT set ``node.stop`` (the
node's loop checks it and returns), ``body`` runs, and ``node.close()`` runs
whatever happened.  After a clean close a late SIGTERM is ignored: Python
restores default handlers while the interpreter shuts down, which would turn
a clean exit into -15 on a loaded machine.

A process the launcher started also ends when its launcher does, whatever
killed it (SIGKILL included): the launcher names itself in the child's
environment (``launched_env``: ``SWARM_LAUNCHER_PID``), and a watcher thread
in the child sends the main thread SIGTERM once ``os.getppid()`` is no longer
that PID (the child was re-parented), checked every ``ORPHAN_POLL_S`` -- the
same clean stop as a SIGTERM from the launcher: trace flushed, applied log
written.  A paused sibling (``swarm pause``: SIGSTOP) cannot notice anything,
so the watcher first sends SIGCONT to its process group -- the launcher's,
which all its children share; continuing a process that runs is a no-op.
SIGHUP is a stop signal too for such a child: when the launcher dies, the
kernel itself sends SIGHUP and SIGCONT to a newly orphaned process group with
a stopped member (``swarm run &`` from an interactive shell), and SIGHUP's
default would kill every child without closing.  A process without that variable (``swarm agent`` by
hand, ``swarm.standalone``) has no launcher and is not watched.

Why a ``getppid`` watch rather than ``prctl(PR_SET_PDEATHSIG)``: the death
signal fires when the parent *thread* that forked the child exits, so a
``Launch`` driven from a worker thread (or a restart spawned from one) would
kill live children while the launcher runs on; it is also Linux only and
needs this very ``getppid`` check against the race of a launcher dying
before the child sets it.  The watch works for every child, in every phase
(waiting for its start, for its peers, or looping), for half a second of
latency and one sleeping thread.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

LAUNCHER_ENV = "SWARM_LAUNCHER_PID"
ORPHAN_POLL_S = 0.5
WATCH_THREAD = "launcher-watch"


def launched_env() -> dict[str, str]:
    """The environment for a child of this process: ours, naming us as its launcher."""
    return {**os.environ, LAUNCHER_ENV: str(os.getpid())}


def run_until_stopped(node: Any, body: Callable[[], None]) -> int:
    def stop(signum: int, frame: Any) -> None:
        node.stop = True

    launched = bool(os.environ.get(LAUNCHER_ENV))
    for sig in (signal.SIGTERM, signal.SIGINT, *([signal.SIGHUP] if launched else [])):
        signal.signal(sig, stop)
    follow_launcher()  # after the handlers: its SIGTERM must find them
    try:
        body()
    finally:
        node.close()
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return 0


def follow_launcher() -> bool:
    """Watch this process's launcher, if one started it (``LAUNCHER_ENV``); True if so.
    Once per process: a node that waits while it is built (an agent, for the floor's
    endpoints) calls it first, and ``run_until_stopped`` again -- an orphan still
    being built ends at once (SIGTERM's default: nothing is recorded yet)."""
    launcher = os.environ.get(LAUNCHER_ENV)
    if launcher and not any(t.name == WATCH_THREAD for t in threading.enumerate()):
        watch_launcher(int(launcher))
    return bool(launcher)


def watch_launcher(launcher: int) -> threading.Thread:
    """Send the main thread SIGTERM once this process's parent is no longer
    ``launcher`` (it died and we were re-parented); a daemon thread."""
    main = threading.main_thread().ident
    assert main is not None

    def watch() -> None:
        while os.getppid() == launcher:
            time.sleep(ORPHAN_POLL_S)
        os.killpg(os.getpgrp(), signal.SIGCONT)  # a paused sibling must be able to stop too
        signal.pthread_kill(main, signal.SIGTERM)  # interrupts the main thread's wait

    thread = threading.Thread(target=watch, name=WATCH_THREAD, daemon=True)
    thread.start()
    return thread
