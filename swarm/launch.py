"""The launcher: starts one process per robot, watches them, stops them, checks the trace.

Theory of operation
-------------------
``launch`` makes a run directory (``config.json``, and ``endpoints/``,
``trace/``, ``wal/``, ``status/`` below it), writes the scenario and a start
epoch a moment in the future, and starts ``python3 -m swarm.agent`` once per
robot.  Agents bind free loopback ports (the OS picks them, so two swarms on
one machine never collide) and find each other through ``endpoints/``.

The launcher owns every process it starts and leaves none behind: on
success, on error and on Ctrl-C it sends SIGTERM to each child by PID, waits
``GRACE_S``, then SIGKILLs whatever is left, and reaps them all.  If the
launcher itself is killed (SIGKILL: no chance to stop anyone), each child
notices it has lost its parent and stops itself as on SIGTERM
(``swarm.lifecycle``).  While the
run lasts it shows a live dashboard (rich) from the agents' status files.
At the end it merges the traces, runs the checker (``swarm.trace``) and
returns the summary: ``tasks_completed``, ``tasks_total`` (the tasks that arrived
before the run ended -- a listed or streamed task due later is counted in
``tasks_not_arrived`` instead -- and those submitted),
``claim_latency_s`` {p50, p95}, ``messages``, ``violations``, ``trace`` -- and
``tasks_claimed`` (tasks with a committed claim: on a large floor and a short
run most are still being driven to or worked on when it ends) -- and with
``--tasks FILE``, ``tasks_submitted`` and ``tasks_not_submitted`` (entries whose
``arrival_s`` came after the run's end, or after a Ctrl-C).  Every entry of the file
is checked as ``swarm submit`` checks one before anything starts
(``check_timed_tasks``).

A run on the floor is refused before anything starts if the floor cannot
hold it (``check_floor``): every robot must stand, and every task and dock lie, where
the floor's roadmap lets a robot's centre be -- the world process would
otherwise fail at once and leave the agents waiting for it.  If the world
process still ends before the run does, the run stops there and says so
(``world_failed``: its exit code and the last line of its log), rather than
finishing with nobody moving and nothing to check.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from consensus.errors import UsageError
from consensus.fleet import Task
from swarm import trace as traces
from swarm.control import Control
from swarm.lifecycle import launched_env
from swarm.scenario import Scenario
from swarm.submit import DEFAULT_SLOTS, TaskSource

START_DELAY_S = 1.5
GRACE_S = 3.0


class Launch:
    """One live run: its directory and the processes it owns."""

    def __init__(
        self,
        scenario: Scenario,
        text: str,
        duration_s: float,
        seed: int,
        world: bool = True,
        start_delay_s: float = START_DELAY_S,
        tasks: list[Any] | None = None,
        slots: int | None = None,
    ) -> None:
        self.scenario, self.duration = scenario.streamed(duration_s), duration_s
        self.ended_s = duration_s
        """Seconds from the epoch the run lasted: the duration, or less after a Ctrl-C."""
        if world:
            check_floor(scenario)  # as written (not streamed), before anything is made
        self.timed_tasks = sorted(tasks or [], key=lambda t: _arrival(t))
        """``--tasks FILE`` entries not yet submitted, by ``arrival_s``."""
        self.slots = max(DEFAULT_SLOTS, len(self.timed_tasks)) if slots is None else slots
        self.run = Path(tempfile.mkdtemp(prefix="swarm-run-"))
        for sub in ("endpoints", "trace", "wal", "status"):
            (self.run / sub).mkdir()
        self.epoch = time.time() + start_delay_s  # more processes need longer to start
        config = {
            "scenario": text,
            "seed": seed,
            "epoch": self.epoch,
            "duration_s": duration_s,
            "world": world,
            "submit_slots": self.slots,
            "stream": True,
        }
        self.world = world
        (self.run / "config.json").write_text(json.dumps(config))
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.floor: subprocess.Popen[bytes] | None = None
        self.world_failed: str | None = None
        """Why the world process ended before the run did (None: it did not)."""
        self.control = Control(self)

    def start(self) -> None:
        if self.world:
            self.floor = self._spawn("world", "swarm.floor")
        for robot in self.scenario.robots:
            self.respawn(robot.id)

    def respawn(self, name: str) -> None:
        """Start (or start again, after a crash) one robot's process; the launch owns it."""
        self.procs[name] = self._spawn(name, "swarm.agent", "--id", name)

    def _spawn(self, name: str, module: str, *args: str) -> subprocess.Popen[bytes]:
        with open(self.run / f"{name}.log", "ab") as log:  # a restart appends
            return subprocess.Popen(
                [sys.executable, "-m", module, *args, "--run", str(self.run)],
                stdout=log,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=launched_env(),  # it ends when we do, even by SIGKILL (swarm.lifecycle)
            )

    def wait(self, show: bool) -> None:
        end = self.epoch + self.duration + 1.0
        if show:
            from swarm.dashboard import watch

            watch(self, end)
        while self.running(end):
            self.control.serve(0.2)

    def running(self, end: float) -> bool:
        """Is the run still on: before ``end``, an agent alive, and the world process
        (if any) not ended early -- when it has, ``world_failed`` says why."""
        if self.world_failed is None and self._world_ended_early():
            self.world_failed = self._world_failure()
        alive = any(p.poll() is None for p in self.procs.values())
        return self.world_failed is None and time.time() < end and alive

    def _world_ended_early(self) -> bool:
        """Has the world process failed, or ended before the run's end?  (It ends by
        itself at ``epoch + duration``, by the same clock; the launcher waits a second
        longer for the agents.)"""
        code = self.floor.poll() if self.floor is not None else None
        return code is not None and (code != 0 or time.time() < self.epoch + self.duration)

    def _world_failure(self) -> str:
        assert self.floor is not None
        lines = (self.run / "world.log").read_text(errors="replace").strip().splitlines()
        last = lines[-1] if lines else "(its log is empty)"
        return f"the world process exited {self.floor.returncode} during the run: {last}"

    def due_tasks(self) -> list[Any]:
        """``--tasks FILE`` entries whose ``arrival_s`` has come (taken off the list)."""
        elapsed = time.time() - self.epoch
        due = [t for t in self.timed_tasks if _arrival(t) <= elapsed]
        self.timed_tasks = self.timed_tasks[len(due) :]
        return [_untimed(t) for t in due]

    def stop(self) -> None:
        """SIGTERM every child by PID, then SIGKILL stragglers; reap all.  After the
        run's end, children get ``GRACE_S`` to finish on their own first."""
        self.control.close()
        self.ended_s = min(time.time() - self.epoch, self.duration)
        children = [*self.procs.values(), *([self.floor] if self.floor else [])]
        if time.time() >= self.epoch + self.duration:
            _wait_all(children, time.time() + GRACE_S)
        for proc in children:
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)  # a paused child must be able to exit
        for proc in children:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        _wait_all(children, time.time() + GRACE_S)
        for proc in children:
            if proc.poll() is None:
                proc.kill()
                proc.wait()

    def kill(self, robot: str, sig: int = signal.SIGKILL) -> None:
        os.kill(self.procs[robot].pid, sig)

    def transition(self, kind: str, robot: str) -> None:
        """crash (SIGKILL, reaped), restart (a new agent process, if it is down),
        pause (SIGSTOP) or resume (SIGCONT) one robot."""
        proc = self.procs[robot]
        if kind == "restart":
            if proc.poll() is not None:
                self.respawn(robot)
            return
        if proc.poll() is not None:
            return  # already gone: nothing to signal
        sig = {"crash": signal.SIGKILL, "pause": signal.SIGSTOP, "resume": signal.SIGCONT}[kind]
        self.kill(robot, sig)
        if kind == "crash":
            proc.wait()

    def statuses(self) -> dict[str, dict[str, Any]]:
        out = {}
        for path in sorted((self.run / "status").glob("*.json")):
            try:
                out[path.stem] = json.loads(path.read_text())
            except (OSError, json.JSONDecodeError):
                continue  # being replaced right now; next refresh reads it
        return out

    def summary(self, trace_path: Path) -> dict[str, Any]:
        events = traces.merge((self.run / "trace").glob("*.jsonl"))
        traces.write(events, trace_path)
        problems = traces.check(events)
        done = {e["task"] for e in events if e["event"] == "completion_committed"}
        submitted = self.control.source.accepted
        latencies = _claim_latencies(events, [*self.scenario.tasks, *submitted])
        counts: dict[str, int] = {}
        for e in events:
            if e["event"] == "applied_log":
                for key, n in e["counts"].items():
                    counts[key] = counts.get(key, 0) + n
        late = sum(1 for t in self.scenario.tasks if t.arrival > self.ended_s)
        final = next((e for e in events if e["event"] == "world_final"), None)
        distance = sum(r["distance_m"] for r in final["robots"].values()) if final else None
        return {
            "distance_driven_m": distance,
            "tasks_completed": len(done),
            "tasks_claimed": len(latencies),
            "tasks_total": len(self.scenario.tasks) - late + len(submitted),
            "tasks_not_arrived": late,
            "tasks_submitted": len(submitted),
            "tasks_not_submitted": len(self.timed_tasks),
            "claim_latency_s": _percentiles(latencies),
            "messages": counts,
            "violations": len(problems),
            "problems": problems,
            "trace": str(trace_path),
            "run_dir": str(self.run),
            "exit_codes": {r: p.returncode for r, p in self.procs.items()},
            "world_failed": self.world_failed,
        }


def launch(
    scenario: Scenario,
    text: str,
    *,
    duration_s: float,
    trace_path: Path,
    show: bool,
    tasks: list[Any] | None = None,
) -> dict[str, Any]:
    """Run the swarm live; always stops every process it started.  Ctrl-C ends the
    run early: the processes are stopped, and the summary (``interrupted``) and
    checked trace cover what ran."""
    run = Launch(scenario, text, duration_s, scenario.seed, tasks=tasks)
    interrupted = False
    try:
        run.start()
        run.wait(show)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        run.stop()
    return {**run.summary(trace_path), "interrupted": interrupted}


def check_floor(scenario: Scenario) -> None:
    """UsageError, naming the scenario and the field, unless every robot stands, and every
    task and dock lies, where the floor's roadmap lets a robot's centre be (inside the
    walls by a robot radius, clear of the obstacles): what the world process requires
    of robots, ``swarm submit`` of tasks, and a robot that must reach a dock to charge;
    and no two robots overlapping at the start."""
    from swarm.world import Roadmap  # pymunk: only where a floor is checked

    roadmap = Roadmap(scenario.world)
    for n, robot in enumerate(scenario.robots):
        roadmap.check(robot.position, f"{scenario.source}: robots[{n}] ({robot.id}).position")
    apart = 2 * scenario.world.robot_radius  # two bodies cannot start inside each other
    for n, robot in enumerate(scenario.robots):
        for other in scenario.robots[:n]:
            if math.dist(robot.position, other.position) < apart:
                raise UsageError(
                    f"{scenario.source}: robots[{n}] ({robot.id}).position: {robot.position} "
                    f"overlaps {other.id} at {other.position} (robots of radius "
                    f"{scenario.world.robot_radius:g} m need {apart:g} m between centres)"
                )
    for n, task in enumerate(scenario.tasks):
        roadmap.check(task.position, f"{scenario.source}: tasks[{n}] ({task.id}).position")
    for n, dock in enumerate(scenario.world.docks):
        roadmap.check(dock, f"{scenario.source}: world.docks[{n}]")


def check_timed_tasks(
    scenario: Scenario, duration_s: float, entries: list[Any], source: str
) -> None:
    """UsageError naming ``source`` and the entry's own index in it unless every
    ``--tasks`` entry would be accepted at its ``arrival_s`` as ``swarm submit`` accepts
    one (``swarm.submit.TaskSource``: its fields, a free id, a capable robot, a point of
    the floor), checked in file order against a scratch inbox before anything starts.
    Mid-run, a refusal was only written to the trace, numbered within its batch."""
    scenario = scenario.streamed(duration_s)  # the ids the run will have taken
    with tempfile.TemporaryDirectory(prefix="swarm-tasks-check-") as scratch:
        tasks = TaskSource(Path(scratch), scenario, max(DEFAULT_SLOTS, len(entries)))
        for n, entry in enumerate(entries):
            tasks.take(_untimed(entry), f"{source}: tasks[{n}]", _arrival(entry))


def _wait_all(procs: Sequence[subprocess.Popen[bytes]], deadline: float) -> None:
    """Reap every process that exits before ``deadline`` (wall clock)."""
    for proc in procs:
        try:
            proc.wait(timeout=max(0.0, deadline - time.time()))
        except subprocess.TimeoutExpired:
            continue


def _arrival(entry: Any) -> float:
    return float(entry.get("arrival_s", 0.0)) if isinstance(entry, dict) else 0.0


def _untimed(entry: Any) -> Any:
    """A ``--tasks`` entry as ``swarm submit`` takes it: without its ``arrival_s``."""
    return (
        {k: v for k, v in entry.items() if k != "arrival_s"} if isinstance(entry, dict) else entry
    )


def _claim_latencies(events: list[dict[str, Any]], tasks: Sequence[Task]) -> list[float]:
    """Arrival to first committed claim, one per task that was ever claimed."""
    arrival = {t.id: t.arrival for t in tasks}
    first: dict[str, float] = {}
    for e in events:
        if e["event"] == "claim_committed" and e["task"] not in first:
            first[e["task"]] = float(e["t"]) - arrival.get(e["task"], 0.0)
    return list(first.values())


def _percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p95": None}
    return {"p50": float(np.percentile(values, 50)), "p95": float(np.percentile(values, 95))}
