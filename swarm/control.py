"""Live control of a running swarm: the launcher's control socket and its commands.

The launcher binds a REP socket on a free loopback port and writes its
endpoint to ``RUN/control`` and the run directory to ``~/.swarm/current`` (or
``$SWARM_HOME/current``), so ``swarm status``, ``swarm net ...``, ``swarm
kill|pause|resume ROBOT``, ``swarm estop`` and ``swarm submit TASKS.json``
(``swarm.submit``) find the newest swarm; ``--run
DIR`` names another.  Requests and replies are one JSON object each.

Network changes reach the agents through ``RUN/net.json`` (blocked directed
pairs, loss probability, emergency stop), which every agent re-reads when it
changes, on its next tick (100 ms).  Emergency stop does not wait for a
quorum: the launcher sets it in ``net.json`` *and* every agent that sees it
floods an ``EStop`` message to its peers, then stops at once.  kill, pause
and resume are signals to the agent's PID (SIGKILL, SIGSTOP, SIGCONT).
Every control action is recorded in ``RUN/trace/launcher.jsonl``.

A robot's health in ``swarm status`` (``Control.health``) is its status file's
word (operational, charging, stopped) unless the launcher knows better: a
robot whose process has ended is *failed*; one the launcher paused (SIGSTOP,
by ``swarm pause`` or the schedule) and has not resumed is *paused* -- a
stopped process cannot write its status, so its file still says what it was;
and one whose file says operational or charging but is older than
``STALE_STATUS_S`` (the agent replaces it every second) is *unresponsive*.
Only operational and charging robots are live; the rest hold orphaned claims.

The scenario's own ``[[faults]]`` schedule is played by the same loop
(``swarm.live_faults``): its cuts, loss bursts and clock skews are merged
into ``net.json`` beside the manual settings (``swarm net heal`` lifts the
manual partition only; a scheduled ``heal`` the scheduled ones), and its
crash, restart, pause and resume are the same signals, a restart starting the
agent again.
"""

from __future__ import annotations

import json
import os
import re
import time
from collections import Counter
from pathlib import Path
from typing import Any

import zmq

from consensus.errors import UsageError
from netsim.faults import FaultSchedule
from swarm.live_faults import LiveFaults
from swarm.submit import TaskSource

LIVE = ("operational", "charging")
"""The health words of a robot that is working; any other one's claims are orphaned."""
REQUEST_TIMEOUT_MS = 3000
STALE_STATUS_S = 5.0
"""A status file older than this (five missed one-second writes) is not trusted."""
TRANSITION_EVENTS = {
    "crash": "robot_crashed",
    "restart": "robot_restarted",
    "pause": "robot_paused",
    "resume": "robot_resumed",
}


def home() -> Path:
    return Path(os.environ.get("SWARM_HOME", Path.home() / ".swarm"))


class Control:
    """The launcher's side: serve requests, change ``net.json``, signal agents."""

    def __init__(self, launch: Any) -> None:
        self.launch, self.run = launch, launch.run
        self.socket = zmq.Context.instance().socket(zmq.REP)
        self.socket.setsockopt(zmq.LINGER, 0)
        port = self.socket.bind_to_random_port("tcp://127.0.0.1")
        write_whole(self.run / "control", f"tcp://127.0.0.1:{port}")
        home().mkdir(parents=True, exist_ok=True)
        write_whole(home() / "current", str(self.run))
        self.paused: dict[str, Any] = {}
        """Robot -> the process the launcher stopped with SIGSTOP and has not resumed
        (a restart's new process is not paused; a killed one is failed)."""
        self.net: dict[str, Any] = {"blocked": [], "loss": None, "estop": False, "version": 0}
        """The manual settings (``swarm net ...``); ``net.json`` adds the schedule's."""
        self.faults = LiveFaults(launch.scenario.faults, [r.id for r in launch.scenario.robots])
        self.scheduled = self.faults.net() if self.faults.waiting else {}
        self._write_net()
        self.log = open(self.run / "trace" / "launcher.jsonl", "a", encoding="utf-8")  # noqa: SIM115
        self.source = TaskSource(self.run, launch.scenario, launch.slots)

    def serve(self, timeout_s: float) -> None:
        """Submit file tasks now due, then answer one request if it comes in time."""
        due = self.launch.due_tasks()
        if due:
            self.submit(due)
        if self.scheduled:
            self._play()
        if not self.socket.poll(int(timeout_s * 1000)):
            return
        try:
            request = json.loads(self.socket.recv())
            reply = self.handle(request)
        except (UsageError, ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": str(exc)}
        self.socket.send(json.dumps(reply).encode())

    def handle(self, request: dict[str, Any]) -> dict[str, Any]:
        command = request.get("cmd")
        if command == "status":
            return {"ok": True, **fleet_health(self.health()), "run": str(self.run)}
        if command == "partition":
            return self._partition([list(g) for g in request["groups"]])
        if command == "heal":
            self.net["blocked"] = []
            return self._changed("heal")
        if command == "loss":
            p = float(request["p"])
            if not 0 <= p <= 1:
                raise UsageError(f"loss: expected a probability from 0 to 1, got {p}")
            self.net["loss"] = p
            return self._changed("net_loss", loss=p)
        if command == "estop":
            self.net["estop"] = True
            self.source.closed = "the swarm is emergency-stopped (swarm estop): no robot will do it"
            return self._changed("estop")
        if command in ("kill", "pause", "resume"):
            return self._signal(command, str(request["robot"]))
        if command == "submit":
            return self.submit(request["tasks"])
        raise UsageError(f"unknown control command {command!r}")

    def submit(self, tasks: Any) -> dict[str, Any]:
        """Tasks for the running swarm (``swarm.submit``): accepted ones go to the inbox."""
        reply = self.source.submit(tasks, self._now())
        for tid in reply["accepted"]:
            self._record("task_submitted", task=tid)
        for refusal in reply["refused"]:
            self._record("task_refused", task=refusal["id"], reason=refusal["reason"])
        return reply

    def health(self) -> dict[str, Any]:
        """Each robot's status, its health as the launcher knows it (module docstring)."""
        statuses, now = self.launch.statuses(), time.time()
        out = {}
        for robot, proc in sorted(self.launch.procs.items()):
            s = statuses.get(robot, {})
            out[robot] = {**s, "health": self._health(robot, proc, s, now)}
        return out

    def _health(self, robot: str, proc: Any, status: dict[str, Any], now: float) -> str:
        if proc.poll() is not None:
            return "failed"
        if self.paused.get(robot) is proc:
            return "paused"
        word = str(status.get("health", "operational"))
        if word in LIVE and self._status_age(robot, now) > STALE_STATUS_S:
            return "unresponsive"
        return word

    def _status_age(self, robot: str, now: float) -> float:
        """Seconds since the robot last wrote its status (0 before its first write)."""
        try:
            return now - (self.run / "status" / f"{robot}.json").stat().st_mtime
        except FileNotFoundError:
            return 0.0

    def _partition(self, groups: list[list[str]]) -> dict[str, Any]:
        """Block every pair across the groups; the groups are checked by the scenario's
        own rule for a partition fault (``netsim.faults``: known robots, each in one
        group only), so a robot cannot be cut off from itself."""
        robots = set(self.launch.procs)
        for robot in (r for g in groups for r in g):
            if robot not in robots:
                raise UsageError(f"partition: unknown robot {robot!r}")
        partition = {"at": 0.0, "kind": "partition", "groups": groups}
        FaultSchedule.from_config([partition], sorted(robots), where="net partition")
        self.net["blocked"] = sorted(
            [a, b] for g in groups for h in groups if g is not h for a in g for b in h
        )
        return self._changed("partition", groups=groups)

    def _signal(self, command: str, robot: str) -> dict[str, Any]:
        """Signal one robot; a command with nothing to do (kill or pause a robot that is
        down, pause a paused one, resume one not paused) is done as asked and says so
        (``note``), since a bare "ok" read as if it had acted."""
        if robot not in self.launch.procs:
            raise UsageError(f"{command}: unknown robot {robot!r}")
        note = self._idle_note(command, robot)
        self._transition({"kill": "crash"}.get(command, command), robot)
        return {"ok": True} if note is None else {"ok": True, "note": note}

    def _idle_note(self, command: str, robot: str) -> str | None:
        """Why ``command`` has nothing to do to ``robot``, or None if it has."""
        if command in ("kill", "pause") and self.launch.procs[robot].poll() is not None:
            return f"{robot} is down already: nothing to {command}"
        if command == "pause" and robot in self.paused:
            return f"{robot} is paused already"
        if command == "resume" and robot not in self.paused:
            return f"{robot} was not paused: nothing to resume"
        return None

    def _play(self) -> None:
        """The scenario's fault schedule (``swarm.live_faults``): signal, respawn, cut."""
        done = len(self.faults.applied)
        for kind, robot in self.faults.step(self._now()):
            self._transition(kind, robot)
        for fault in self.faults.applied[done:]:
            if fault.kind not in TRANSITION_EVENTS:
                self._record(fault.kind, robot=fault.robot, scheduled=True)
        net = self.faults.net()
        if net != self.scheduled:
            self.scheduled = net
            self.net["version"] += 1
            self._write_net()

    def _transition(self, kind: str, robot: str) -> None:
        """Signal (or respawn) one robot and record it, stamped so that the robot's
        own events fall on the right side of the record: a resume or restart is
        stamped *before* the signal (the robot can log nothing earlier), a crash or
        pause after it (nothing later).  Stamped after a SIGCONT, a robot that
        fenced itself at once could appear to have fenced while still paused."""
        before = self._now()
        self.launch.transition(kind, robot)
        if kind == "pause":
            self.paused[robot] = self.launch.procs[robot]
        elif kind == "resume":
            self.paused.pop(robot, None)
        at = before if kind in ("resume", "restart") else self._now()
        self._record(TRANSITION_EVENTS[kind], robot=robot, at=at)

    def _now(self) -> float:
        return time.time() - self.launch.epoch

    def _changed(self, event: str, **fields: Any) -> dict[str, Any]:
        self.net["version"] += 1
        self._write_net()
        self._record(event, **fields)
        return {"ok": True}

    def _write_net(self) -> None:
        blocked = {tuple(p) for p in self.net["blocked"] + self.scheduled.get("blocked", [])}
        net = {
            **self.net,
            "blocked": sorted(list(p) for p in blocked),
            "extra_loss": self.scheduled.get("extra_loss", []),
            "clock_skew": self.scheduled.get("clock_rate", {}),
            "lies": self.scheduled.get("lies", {}),
        }
        write_whole(self.run / "net.json", json.dumps(net))

    def _record(
        self, event: str, robot: str | None = None, at: float | None = None, **fields: Any
    ) -> None:
        t = self._now() if at is None else at
        line = {"t": round(t, 6), "robot": robot, "event": event}
        self.log.write(json.dumps({**line, **fields}, sort_keys=True) + "\n")
        self.log.flush()

    def close(self) -> None:
        self.socket.close(linger=0)
        self.log.close()


def write_whole(path: Path, text: str) -> None:
    """Write ``path`` through a temporary file renamed over it, so a reader (a control
    command, an agent) sees the old text or the new, never an empty or half file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def fleet_health(robots: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """``swarm status``: each robot's health, the leader most live robots follow and
    the highest term, the ledger's task counts and the *orphaned* tasks -- claimed
    by a robot that is not live (failed, paused, unresponsive, stopped) -- as the
    most up-to-date replica (longest applied log) sees them.  That replica is a live
    one while any is live; with none (after an estop, say) it is the newest last
    known state, so a stopped fleet still shows its ledger and whose claims it strands."""
    live = {r: s for r, s in robots.items() if s["health"] in LIVE}
    leaders = Counter(s.get("leader") for s in live.values() if s.get("leader"))
    replicas = live or robots
    newest = max(replicas.values(), key=lambda s: s.get("applied") or 0, default={})
    down = {r for r in robots if r not in live}
    return {
        "robots": robots,
        "health": dict(Counter(s["health"] for s in robots.values())),
        "leader": leaders.most_common(1)[0][0] if leaders else None,
        "term": max((s.get("term", 0) for s in live.values()), default=None),
        "tasks": newest.get("tasks", {}),
        "orphaned": sorted(t for t, holder in newest.get("claims", []) if holder in down),
    }


def request(message: dict[str, Any], run: str | None = None) -> dict[str, Any]:
    """Send one request to the newest (or the given) swarm's launcher; bounded wait."""
    endpoint = control_endpoint(run)
    socket = zmq.Context.instance().socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    try:
        socket.connect(endpoint)
        socket.send(json.dumps(message).encode())
        if not socket.poll(REQUEST_TIMEOUT_MS):
            raise UsageError(f"no answer from the swarm at {endpoint} (is it still running?)")
        reply: dict[str, Any] = json.loads(socket.recv())
    except zmq.ZMQError as exc:
        raise UsageError(f"cannot reach the swarm at {endpoint}: {exc}") from None
    finally:
        socket.close(linger=0)
    if not reply.get("ok"):
        raise UsageError(str(reply.get("error")))
    return reply


NO_SWARM = "no running swarm found (start one with: swarm run)"


def control_endpoint(run: str | None) -> str:
    """The launcher's endpoint in ``RUN/control``, from ``--run RUN`` or the newest run;
    a UsageError in one line for anything that is not a run directory naming one
    (a file, a directory without it, an empty or garbled endpoint)."""
    run_dir, named = (Path(run), f"--run {run}") if run else (newest_run(), None)
    path = run_dir / "control"
    try:
        text = path.read_text(encoding="utf-8").strip()
    except (FileNotFoundError, NotADirectoryError):
        raise UsageError(f"{named}: not a run directory" if named else NO_SWARM) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read the control endpoint: {_why(exc)}") from None
    if not re.fullmatch(r"tcp://[^\s/:]+:\d{1,5}", text):
        raise UsageError(f"{path}: expected an endpoint like tcp://127.0.0.1:PORT, got {text!r}")
    return text


def newest_run() -> Path:
    """The run directory ``home()/current`` names (written by each launcher)."""
    current = home() / "current"
    try:
        text = current.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise UsageError(NO_SWARM) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(
            f"{current}: cannot read the newest run's directory: {_why(exc)}"
        ) from None
    if not text:
        raise UsageError(f"{current}: empty, expected the newest run's directory")
    return Path(text)


def _why(exc: Exception) -> str:
    return exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
