"""Live multi-process runs on loopback (live-runtime issue, requirement 8, part).

Few, bounded in time, marked ``slow``; each stops and reaps every process it
starts and then checks by PID that none is left.  They check wiring -- the
logic is proven in the simulator.
"""

from __future__ import annotations

import json
import os
import signal
import time
from importlib import resources
from pathlib import Path

import pytest
import zmq

from swarm import trace as traces
from swarm.launch import Launch
from swarm.scenario import loads

pytestmark = pytest.mark.slow


def default_text() -> str:
    return resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")


def default_run(duration: float) -> Launch:
    text = default_text()
    scenario = loads(text, "<embedded default>")
    return Launch(scenario, text, duration, scenario.seed)


def finish(run: Launch, tmp_path: Path, show: bool = False) -> dict:
    try:
        run.wait(show=show)
    finally:
        run.stop()
    summary = run.summary(tmp_path / "trace.jsonl")
    for robot, proc in run.procs.items():
        assert proc.returncode is not None, f"{robot} still running"
        with pytest.raises(ProcessLookupError):
            os.kill(proc.pid, 0)
    return summary


def until(condition, limit_s: float) -> bool:
    end = time.time() + limit_s
    while time.time() < end:
        if condition():
            return True
        time.sleep(0.2)
    return False


def test_five_robots_agree_claim_and_complete_tasks(tmp_path):
    run = default_run(35.0)  # robots drive on the floor: travel plus service time
    run.start()
    summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    assert summary["tasks_completed"] >= 2
    assert summary["distance_driven_m"] > 10.0, "robots drove to their tasks"
    assert summary["claim_latency_s"]["p50"] is not None
    assert all(code == 0 for code in summary["exit_codes"].values()), summary["exit_codes"]
    events = traces.read(summary["trace"])
    assert {e["robot"] for e in events if e["event"] == "applied_log"} == set(run.procs)


def test_sigkill_the_leader_a_new_leader_takes_over(tmp_path):
    run = default_run(20.0)
    run.start()
    try:
        assert until(lambda: any(s.get("role") == "leader" for s in run.statuses().values()), 12)
        leader = next(r for r, s in run.statuses().items() if s.get("role") == "leader")
        term = run.statuses()[leader]["term"]
        run.kill(leader, signal.SIGKILL)

        def new_leader() -> bool:
            return any(
                s.get("role") == "leader" and s.get("term", 0) > term and r != leader
                for r, s in run.statuses().items()
            )

        assert until(new_leader, 10), "no new leader within 10 s of the SIGKILL"
    finally:
        summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    assert summary["exit_codes"][leader] == -signal.SIGKILL


def test_garbage_frames_are_counted_and_the_robot_keeps_working(tmp_path):
    run = default_run(12.0)
    run.start()
    victim = "amr-1"
    context = zmq.Context.instance()
    intruder = context.socket(zmq.DEALER)
    intruder.setsockopt(zmq.LINGER, 2000)  # let queued junk reach the robot before close
    try:
        endpoint = run.run / "endpoints" / victim
        status = run.run / "status" / f"{victim}.json"
        assert until(status.exists, 20), "the robot's loop must be running first"
        intruder.connect(endpoint.read_text())
        for n in range(200):
            intruder.send(os.urandom(n % 97 + 1))
            intruder.send_multipart([b"x", b"y"])
        time.sleep(1.0)
    finally:
        intruder.close()
        summary = finish(run, tmp_path)
    counts = next(
        e["counts"]
        for e in traces.read(summary["trace"])
        if e["event"] == "applied_log" and e["robot"] == victim
    )
    assert counts.get("dropped:unknown_sender", 0) + counts.get("dropped:framing", 0) >= 200
    assert summary["violations"] == 0
    assert summary["exit_codes"][victim] == 0
    status = json.loads((run.run / "status" / f"{victim}.json").read_text())
    assert status["applied"] > 0, "the robot kept applying the log"


def test_partitioned_minority_commits_nothing_and_all_converge_after_heal(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    run = default_run(24.0)
    run.start()
    minority = ["amr-1", "amr-2"]
    try:
        assert until(lambda: time.time() > run.epoch + 4.0, 10)
        run.control.handle(
            {"cmd": "partition", "groups": [minority, ["amr-3", "drone-1", "arm-1"]]}
        )
        cut = time.time() - run.epoch
        assert until(lambda: time.time() > run.epoch + 14.0, 15)
        run.control.handle({"cmd": "heal"})
        healed = time.time() - run.epoch
    finally:
        summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    events = traces.read(summary["trace"])
    inside = [
        e
        for e in events
        if e["event"] == "claim_committed"
        and e["robot"] in minority
        and cut + 1.0 < e["t"] < healed
    ]
    majority = {e["robot"] for e in events if e["event"] == "leader_elected" and e["t"] > cut}
    assert not inside, f"a minority claim committed during the partition: {inside[:2]}"
    logs = [e["entries"] for e in events if e["event"] == "applied_log"]
    longest = max(logs, key=len)
    assert all(log == longest[: len(log)] for log in logs)
    assert min(len(log) for log in logs) > 0.8 * len(longest), "after heal every replica caught up"
    assert majority <= {"amr-3", "drone-1", "arm-1"} | set(minority)


def working(run: Launch, robot: str) -> str | None:
    """The task ``robot`` is executing, by its own trace -- written and flushed event by
    event, where its status file is up to a second old (a task finished since)."""
    path, task = run.run / "trace" / f"{robot}.jsonl", None
    for line in path.read_text().splitlines() if path.exists() else ():
        if not line.endswith("}"):
            break  # the line being written now: the events before it are all there are
        event = json.loads(line)
        if event["event"] == "task_started":
            task = event["task"]
        elif event["event"] in ("task_completed", "fenced", "lease_expired", "estop"):
            task = None
    return task


def test_sigstop_past_the_lease_fences_and_does_not_resume(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    run = default_run(36.0)
    run.start()
    victim = task = None
    try:
        assert until(lambda: any(working(run, r) for r in run.procs), 15), "no robot started a task"
        victim, task = next((r, t) for r in run.procs if (t := working(run, r)))
        run.control.handle({"cmd": "pause", "robot": victim})
        time.sleep(8.0)  # lease 3 s, plus drift margin and expiry: long past
        run.control.handle({"cmd": "resume", "robot": victim})
    finally:
        summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    events = traces.read(summary["trace"])
    resumed = next(e["t"] for e in events if e["event"] == "robot_resumed" and e["robot"] == victim)
    mine_after = [
        e for e in events if e["robot"] == victim and e["t"] >= resumed and e.get("task") == task
    ]
    assert mine_after and mine_after[0]["event"] in ("fenced", "lease_expired"), mine_after[:3]
    old_token = mine_after[0]["token"]
    # It never resumes the old claim; it may win the reopened task afresh (a new token).
    assert not any(e["event"] == "task_started" and e["token"] == old_token for e in mine_after)
    moved = [e for e in events if e["event"] == "claim_committed" and e["task"] == task]
    assert any(e["token"] > old_token for e in moved), "the task went back to the auction"


def test_swarm_run_main_job_json_summary(tmp_path, monkeypatch):
    """The README's main job, as a user runs it (shortened): exit 0 only if the check passes."""
    import subprocess
    import sys

    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    trace = tmp_path / "run.jsonl"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarm.cli",
            "run",
            "--json",
            "--duration",
            "10",
            "--trace",
            str(trace),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    summary = json.loads(done.stdout)
    assert done.returncode == 0, done.stderr[-2000:]
    for key in (
        "tasks_completed",
        "tasks_total",
        "claim_latency_s",
        "messages",
        "violations",
        "trace",
    ):
        assert key in summary
    tasks = loads(default_text()).streamed(10.0).tasks
    arrived = sum(1 for t in tasks if t.arrival <= 10.0)
    assert summary["violations"] == 0 and summary["tasks_total"] == arrived > 5
    assert summary["tasks_not_arrived"] == len(tasks) - arrived > 0, "listed ones due later"
    assert summary["tasks_completed"] <= summary["tasks_claimed"] <= summary["tasks_total"]
    claimed = {e["task"] for e in traces.read(trace) if e["event"] == "claim_committed"}
    assert summary["tasks_claimed"] == len(claimed) > 0
    assert trace.exists() and traces.check(traces.read(trace)) == []
    check = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "check", str(trace)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert check.returncode == 0 and "0 violations" in check.stdout


def test_swarm_run_grows_the_default_roster_with_robots(tmp_path, monkeypatch):
    """``swarm run --robots 7``: the default's five and two copies, each its own process
    on the floor; the copies claim tasks, and the run's trace passes the check.  (In
    10 s few tasks finish: they are driven to first, as the main job's test knows.)"""
    import subprocess
    import sys

    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    trace = tmp_path / "run.jsonl"
    command = ["run", "--robots", "7", "--json", "--duration", "10", "--trace", str(trace)]
    done = subprocess.run(
        [sys.executable, "-m", "swarm.cli", *command],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert summary["violations"] == 0
    events = traces.read(trace)
    claimers = {e["robot"] for e in events if e["event"] == "claim_committed"}
    robots = {e["robot"] for e in events if e["event"] == "applied_log"}
    assert robots == {"amr-1", "amr-2", "amr-3", "drone-1", "arm-1", "amr-1~1", "amr-2~1"}
    assert claimers & {"amr-1~1", "amr-2~1"}, f"no copy claimed a task: {sorted(claimers)}"


def test_swarm_faults_live_plays_a_random_schedule_and_checks_its_trace(tmp_path, monkeypatch):
    """``swarm faults --live``: seed 6's schedule on 4 robots -- a crash and its
    restart, a partition and its heal, a flap -- played between real processes; the
    report names the schedule, and the trace it kept passes the checker."""
    import subprocess
    import sys

    from swarm.live_campaign import chaos_scenario

    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    out = tmp_path / "campaign"
    command = [sys.executable, "-m", "swarm.cli", "faults", "--live", "--json"]
    command += ["--seed", "6", "--seeds", "1", "--robots", "4", "--duration", "16"]
    done = subprocess.run(
        [*command, "--out", str(out)], capture_output=True, text=True, timeout=150, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout)
    assert report["seeds"] == 1 and report["failed"] == 0 and not report["interrupted"]
    (run,) = report["runs"]
    schedule = chaos_scenario(default_text(), "<embedded default>", 6, 4, 16.0)[0].faults.faults
    assert run["faults"] == [f.kind for f in schedule] and run["robots"] == 4
    events = traces.read(run["trace"])
    assert traces.check(events) == []
    crashed = [f.robot for f in schedule if f.kind == "crash"]
    assert crashed and [e["robot"] for e in events if e["event"] == "robot_crashed"] == crashed
    assert [e["robot"] for e in events if e["event"] == "robot_restarted"] == crashed
    assert {"partition", "heal", "flap"} <= {e["event"] for e in events if e.get("scheduled")}


class BrokenWorldLaunch(Launch):
    """A run whose world process fails the moment it starts."""

    def start(self) -> None:
        self.floor = self._spawn("world", "swarm.no_such_world")
        for robot in self.scenario.robots:
            self.respawn(robot.id)


@pytest.mark.parametrize("show", [False, True], ids=["json", "dashboard"])
def test_a_world_process_that_dies_ends_the_run_and_says_why(tmp_path, show):
    """The agents would wait for the floor's endpoints until their deadline and the run
    would end with nobody moving; the launcher stops it as soon as the world is gone,
    with or without the live dashboard."""
    text = default_text()
    scenario = loads(text, "<embedded default>")
    run = BrokenWorldLaunch(scenario, text, 20.0, scenario.seed)
    began = time.monotonic()
    run.start()
    summary = finish(run, tmp_path, show=show)
    assert time.monotonic() - began < 15.0, "the run did not stop when its world died"
    assert summary["world_failed"] is not None
    assert "exited 1 during the run" in summary["world_failed"]
    assert "No module named swarm.no_such_world" in summary["world_failed"]
    assert run.floor is not None and run.floor.returncode == 1


def children_of(pid: int) -> list[int]:
    """The PIDs of ``pid``'s children, by /proc (Linux)."""
    try:
        return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except FileNotFoundError:
        return []


def gone(pid: int) -> bool:
    """Has ``pid`` exited?  A zombie has: re-parented to an init that does not reap."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


@pytest.mark.parametrize("when", ["starting", "running", "paused"])
def test_the_children_of_a_sigkilled_launcher_stop_themselves(tmp_path, monkeypatch, when):
    """SIGKILL leaves the launcher no chance to stop anyone: each child notices it lost
    its parent and stops as on SIGTERM (``swarm.lifecycle``), its trace closed with the
    applied log -- within seconds, not at the scenario's end; also while the children
    are still starting (waiting for the floor, their peers or the epoch), and a paused
    one (SIGSTOP, ``swarm pause``): its siblings continue it."""
    import subprocess
    import sys

    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    command = [sys.executable, "-m", "swarm.cli", "run", "--json", "--duration", "60"]
    launcher = subprocess.Popen(
        [*command, "--trace", str(tmp_path / "run.jsonl")],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    children: list[int] = []
    try:
        assert until(lambda: len(children_of(launcher.pid)) == 6, 30), "five agents and a world"
        children = children_of(launcher.pid)
        cmdline = Path(f"/proc/{children[-1]}/cmdline").read_bytes().split(b"\0")
        run_dir = Path(cmdline[cmdline.index(b"--run") + 1].decode())
        statuses = run_dir / "status"
        if when != "starting":
            assert until(lambda: len(list(statuses.glob("[!.]*.json"))) == 5, 30), "looping"
        if when == "paused":
            agent = next(
                p for p in children if b"swarm.agent" in Path(f"/proc/{p}/cmdline").read_bytes()
            )
            os.kill(agent, signal.SIGSTOP)
        launcher.kill()
        launcher.wait()
        limit = 15 if when == "starting" else 5  # starting: imports first, ~3 s on 2 cores
        assert until(lambda: all(gone(pid) for pid in children), limit), "children outlived it"
    finally:
        launcher.kill()
        launcher.wait()
        for pid in children:
            if not gone(pid):
                os.kill(pid, signal.SIGKILL)
    if when == "starting":  # one still being built ends at once: nothing to record yet
        for path in (run_dir / "trace").glob("*.jsonl"):
            events = traces.read(path)
            assert not events or events[-1]["event"] in ("applied_log", "world_final"), path
        return
    for robot in ("amr-1", "amr-2", "amr-3", "drone-1", "arm-1"):
        events = traces.read(run_dir / "trace" / f"{robot}.jsonl")
        assert events[-1]["event"] == "applied_log", robot
    assert (run_dir / "trace" / "world.jsonl").exists(), "the world process closed too"


RANGED = """
[scenario]
name = "ranged"
seed = 1
duration_s = 16.0
[world]
size = [40.0, 10.0]
docks = [[1.0, 8.0]]
[network]
topology = "range"
range_m = 6.0
[[robots]]
id = "r0"
position = [2.0, 2.0]
speed = 2.0
skills = ["weld"]
[[robots]]
id = "r1"
position = [4.0, 2.0]
speed = 1.0
skills = ["pick"]
[[robots]]
id = "r2"
position = [4.0, 5.0]
speed = 1.0
skills = ["pick"]
[[tasks]]
id = "far"
position = [37.0, 2.0]
skill = "weld"
value = 10.0
duration = 1.0
"""


def test_on_a_range_topology_the_links_follow_the_robots_as_they_drive(tmp_path):
    """Three robots start within 6 m of each other; r0, the only welder, claims a
    task 35 m away and drives there.  Its CBBA neighbours follow its pose: the
    ``in_range`` events of r0 end with nobody, and r1's and r2's with each other
    alone, once r0 has driven past the range -- where the range graph built from
    the scenario would have kept them linked for the whole run."""
    scenario = loads(RANGED, "<ranged>")
    run = Launch(scenario, RANGED, scenario.duration_s, scenario.seed)
    run.start()
    summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    events = traces.read(summary["trace"])
    ranges = {
        robot: [e["robots"] for e in events if e["event"] == "in_range" and e["robot"] == robot]
        for robot in ("r0", "r1", "r2")
    }
    assert ranges["r0"] and ranges["r0"][-1] == [], ranges
    assert ranges["r1"][-1] == ["r2"] and ranges["r2"][-1] == ["r1"], ranges
    started = [e for e in events if e["event"] == "task_started" and e["task"] == "far"]
    assert started and started[0]["robot"] == "r0", "r0 drove to its task"
