"""``swarm agent --id r3 --config FILE``: one robot process started by hand, e.g. one per host.

Theory of operation
-------------------
``swarm run`` starts every robot on one machine and lets the OS pick their
ports.  Across machines nobody can, so the operator writes one agent config
that every host shares::

    scenario = "warehouse.toml"        # relative to this file
    seed = 7                           # optional (default: the scenario's)
    duration_s = 120                   # optional (default: the scenario's)
    start_at = 1765620000.0            # optional shared start, Unix seconds
    run_dir = "swarm-agents"           # optional, relative to this file
    [endpoints]                        # every robot of the scenario, exactly once
    r0 = "tcp://10.0.0.1:7100"
    r1 = "tcp://10.0.0.2:7100"

``prepare`` checks it (one-line errors naming the file and key, exit 2: a
``start_at`` more than ``MAX_AHEAD_S`` ahead, or whose run has already ended, is
refused too) and
lays out ``RUN_DIR/ID/`` as the launcher would for that one robot:
``config.json`` with ``bind`` set to the robot's own endpoint, and
``endpoints/`` already holding every peer's.  Then the ordinary agent
(``swarm.agent``) runs in this process: it binds its endpoint (any host; one it
cannot bind -- not an address of this host, a port in use -- exits 2 naming
the endpoint and the system's reason), and
connects to the peers (ZeroMQ reconnects by itself until they are up; sends
before that fail and are counted under ``ROUTER_MANDATORY``).  Without
``start_at`` the robot starts ``START_IN_S`` after it is launched; a start more
than ``NOTICE_S`` away is announced in one line, and SIGTERM or Ctrl-C ends the
wait.  There is
no floor process across hosts (``world`` is off: work takes the task's
duration), and live control (``swarm net``, ``swarm submit``) needs the
launcher, so a hand-started fleet runs its scenario's task stream.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from consensus.errors import UsageError
from swarm import schema as s
from swarm.scenario import load

START_IN_S = 3.0
MAX_AHEAD_S = 7 * 86400.0
"""The furthest ``start_at`` may lie ahead: a week, room for any planned start, while
a slip of units (milliseconds: 1000 times too far, decades) is refused at load."""
NOTICE_S = 5.0
"""A start further away than this is announced: the agent is silent while it waits."""
KEYS = {"scenario", "seed", "duration_s", "start_at", "run_dir", "endpoints"}


def prepare(config_path: str | Path, robot_id: str) -> Path:
    """The run directory for ``robot_id`` under the agent config; UsageError if bad."""
    path = Path(config_path)
    try:
        return _prepare(s.read_toml(path), path, robot_id)
    except UsageError as exc:
        raise s.in_file(path, exc) from None


def _prepare(raw: dict[str, Any], path: Path, robot_id: str) -> Path:
    s.closed(raw, KEYS, "")
    scenario_path = path.parent / s.string(raw, "scenario", "")
    scenario = load(scenario_path)
    endpoints = _endpoints(s.table(raw, "endpoints", ""), [r.id for r in scenario.robots])
    if robot_id not in endpoints:
        raise UsageError(f"--id: {robot_id!r} is not a robot of {scenario_path}")
    duration = s.number(raw, "duration_s", "", scenario.duration_s, positive=True)
    start = _start_at(raw, duration, time.time())  # before anything is made
    run = path.parent / s.string(raw, "run_dir", "", "swarm-agents") / robot_id
    for sub in ("endpoints", "trace", "wal", "status", "inbox"):
        (run / sub).mkdir(parents=True, exist_ok=True)
    for peer, endpoint in endpoints.items():
        if peer != robot_id:
            (run / "endpoints" / peer).write_text(endpoint)
    config = {
        "scenario": scenario_path.read_text(encoding="utf-8"),
        "seed": s.integer(raw, "seed", "", scenario.seed, minimum=0),
        "epoch": start,
        "duration_s": duration,
        "world": False,
        "stream": True,
        "bind": endpoints[robot_id],
    }
    (run / "config.json").write_text(json.dumps(config))
    return run


def _start_at(raw: Any, duration_s: float, now: float) -> float:
    """``start_at`` (default: ``START_IN_S`` from now), refused when it is more than
    ``MAX_AHEAD_S`` away -- milliseconds typed for seconds, say: the agent would wait
    for millennia -- or when its run would already have ended (the agent would exit
    at once without running, and its trace would collect empty runs)."""
    start = s.number(raw, "start_at", "", now + START_IN_S, positive=True)
    if start > now + MAX_AHEAD_S:
        raise UsageError(
            f"start_at: {start:.0f} is {(start - now) / 86400:.0f} days from now "
            f"(at most {MAX_AHEAD_S / 86400:.0f}); expected Unix seconds, not milliseconds"
        )
    if start + duration_s <= now:
        raise UsageError(
            f"start_at: a run from {_utc(start)} for duration_s {duration_s:g} "
            f"ended {now - start - duration_s:.0f} s ago; expected a start whose run has not ended"
        )
    return start


def start_notice(run: Path, robot_id: str, now: float) -> str | None:
    """One line saying when the agent starts, if that is more than ``NOTICE_S`` away."""
    start = float(json.loads((run / "config.json").read_text())["epoch"])
    if start - now <= NOTICE_S:
        return None
    return (
        f"swarm agent {robot_id}: starts at {_utc(start)} (in {start - now:.0f} s); "
        "Ctrl-C or SIGTERM ends the wait"
    )


def _utc(unix_s: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(unix_s))


PORTS = "a port from 1 to 65535"


def _fixed_port(port: str) -> bool:
    """A TCP port one can bind and others connect to: 1..65535 (0 would be the OS's pick)."""
    return port.isdigit() and 1 <= int(port) <= 65535


def _endpoints(table: Any, robots: list[str]) -> dict[str, str]:
    out = {}
    for robot in robots:
        endpoint = s.string(table, robot, "endpoints")
        host, _, port = endpoint.removeprefix("tcp://").rpartition(":")
        if not endpoint.startswith("tcp://") or not host or not _fixed_port(port):
            raise s.fail("endpoints", robot, f"tcp://HOST:PORT with {PORTS}", endpoint)
        out[robot] = endpoint
    s.closed(table, set(robots), "endpoints")
    if len(set(out.values())) != len(out):
        raise UsageError("endpoints: two robots share an endpoint")
    return out
