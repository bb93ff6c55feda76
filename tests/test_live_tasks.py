"""Live runs: the task API, batteries, hand-started agents, scheduled faults (live issue).

Marked ``slow`` and bounded like ``tests/test_live.py``: every process started
is stopped and reaped, then checked gone by PID.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from swarm import trace as traces
from swarm.control import request
from swarm.launch import Launch
from swarm.scenario import loads
from tests.test_live import finish, until

pytestmark = pytest.mark.slow

FLOOR = """
[scenario]
name = "{name}"
seed = 3
duration_s = {duration}
[allocation]
bundle_limit = 2
[world]
size = [30.0, 20.0]
obstacles = [[[14.0, 4.0], [16.0, 4.0], [16.0, 16.0], [14.0, 16.0]]]
docks = [[1.0, 1.0]]
[network]
topology = "full"
"""

ROBOT = """
[[robots]]
id = "{id}"
kind = "amr"
position = [{x}, {y}]
speed = 1.5
skills = ["transport"]
battery = {battery}
"""

TASK = """
[[tasks]]
id = "{id}"
position = [{x}, {y}]
skill = "transport"
duration = 1.0
discount = 0.05
arrival_s = {arrival}
"""


def scenario_text(name: str, duration: float, robots: list[dict], tasks: list[dict]) -> str:
    return (
        FLOOR.format(name=name, duration=duration)
        + "".join(ROBOT.format(**r) for r in robots)
        + "".join(TASK.format(**t) for t in tasks)
    )


def test_swarm_submit_adds_tasks_that_are_claimed_and_done(tmp_path, monkeypatch):
    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    robots = [
        {"id": "a", "x": 3.0, "y": 3.0, "battery": 100},
        {"id": "b", "x": 27.0, "y": 3.0, "battery": 100},
        {"id": "c", "x": 3.0, "y": 17.0, "battery": 100},
    ]
    text = scenario_text("submit", 24.0, robots, [])
    run = Launch(loads(text), text, 24.0, 3)
    run.start()
    try:
        assert until(lambda: any(s.get("role") == "leader" for s in run.statuses().values()), 12)
        soon = {"skill": "transport", "discount": 0.05}  # nearer is worth more
        tasks = [
            {"id": "s-near-b", "position": [25.0, 5.0], "priority": 5, **soon},
            {"id": "s-near-c", "position": [5.0, 15.0], "window": [0, 60], **soon},
            {"id": "s-behind", "position": [18.0, 10.0], "duration": 0.5, **soon},
            {"id": "s-rack", "position": [15.0, 10.0], "skill": "transport"},
            {"id": "s-weld", "position": [5.0, 5.0], "skill": "weld"},
        ]
        replies: list[dict] = []  # the CLI's request, answered by the launcher's loop
        asking = threading.Thread(
            target=lambda: replies.append(request({"cmd": "submit", "tasks": tasks}, str(run.run)))
        )
        asking.start()
        while asking.is_alive():
            run.control.serve(0.1)
        reply = replies[0]
    finally:
        summary = finish(run, tmp_path)
    assert reply["accepted"] == ["s-near-b", "s-near-c", "s-behind"]
    reasons = {r["id"]: r["reason"] for r in reply["refused"]}
    assert "inside obstacle" in reasons["s-rack"] and "skill 'weld'" in reasons["s-weld"]
    assert summary["violations"] == 0, summary["problems"]
    assert summary["tasks_total"] == 3 and summary["tasks_submitted"] == 3
    events = traces.read(summary["trace"])
    done = {e["task"]: e["robot"] for e in events if e["event"] == "completion_committed"}
    assert {"s-near-b", "s-near-c", "s-behind"} <= set(done)
    claimed = {e["task"]: e["robot"] for e in events if e["event"] == "claim_committed"}
    assert claimed["s-near-b"] == "b" and claimed["s-near-c"] == "c"
    slots = {(e["robot"], e["task"]): e["slot"] for e in events if e["event"] == "task_added"}
    for task in reply["accepted"]:
        assert len({slots[(r["id"], task)] for r in robots}) == 1, "one slot on every robot"


def test_a_robot_below_the_battery_floor_finishes_its_task_then_charges(tmp_path):
    robots = [
        {"id": "low", "x": 2.0, "y": 3.0, "battery": 21.0},
        {"id": "far", "x": 26.0, "y": 17.0, "battery": 100},
    ]
    tasks = [
        {"id": "first", "x": 8.0, "y": 3.0, "arrival": 0.0},
        {"id": "later", "x": 7.0, "y": 5.0, "arrival": 9.0},
    ]
    text = scenario_text("battery", 34.0, robots, tasks)
    run = Launch(loads(text), text, 34.0, 3)
    run.start()
    summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    events = traces.read(summary["trace"])
    low = [e["event"] for e in events if e["robot"] == "low"]
    assert "charging" in low and "charged" in low, "went below 20 %, then back to 80 %"
    claimed = {e["task"]: e["robot"] for e in events if e["event"] == "claim_committed"}
    assert claimed["first"] == "low", "it was at 21 % and nearest when it bid"
    assert claimed["later"] == "far", "charging robots do not bid, however near"
    charging_at = next(e["t"] for e in events if e["robot"] == "low" and e["event"] == "charging")
    started = [e["t"] for e in events if e["robot"] == "low" and e["event"] == "claim_committed"]
    assert all(t < charging_at for t in started), "no new claim while charging"
    final = next(e for e in events if e["event"] == "world_final")
    assert final["robots"]["low"]["battery"] >= 80.0, "it charged at the dock"


def free_ports(n: int) -> list[int]:
    sockets = [socket.socket() for _ in range(n)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


def test_agents_started_by_hand_with_fixed_endpoints_work_together(tmp_path):
    robots = [{"id": f"h{n}", "x": 3.0 + 10 * n, "y": 3.0, "battery": 100} for n in range(3)]
    tasks = [{"id": f"t{n}", "x": 5.0 + 10 * n, "y": 6.0, "arrival": 0.0} for n in range(3)]
    (tmp_path / "fleet.toml").write_text(scenario_text("by-hand", 14.0, robots, tasks))
    ports = free_ports(3)
    endpoints = "".join(f'h{n} = "tcp://127.0.0.1:{p}"\n' for n, p in enumerate(ports))
    config = tmp_path / "agents.toml"
    config.write_text(
        f'scenario = "fleet.toml"\nstart_at = {time.time() + 4.0}\nrun_dir = "runs"\n'
        f"[endpoints]\n{endpoints}"
    )
    command = [sys.executable, "-m", "swarm.cli", "agent", "--config", str(config), "--id"]
    procs = [
        subprocess.Popen([*command, r["id"]], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        for r in robots
    ]
    try:
        codes = [p.wait(timeout=40) for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    for p in procs:
        with pytest.raises(ProcessLookupError):
            os.kill(p.pid, 0)
    assert codes == [0, 0, 0], [p.stderr.read().decode()[-500:] for p in procs]
    events = traces.merge((tmp_path / "runs").glob("*/trace/*.jsonl"))
    assert traces.check(events) == []
    done = {e["task"] for e in events if e["event"] == "completion_committed"}
    assert done == {"t0", "t1", "t2"}
    statuses = [json.loads(p.read_text()) for p in (tmp_path / "runs").glob("*/status/*.json")]
    assert len(statuses) == 3 and all(s["counts"].get("received", 0) > 0 for s in statuses)


def test_swarm_agent_refuses_a_bad_config_in_one_line(tmp_path):
    (tmp_path / "fleet.toml").write_text(
        scenario_text("x", 5.0, [{"id": "h0", "x": 3.0, "y": 3.0, "battery": 100}], [])
    )
    config = tmp_path / "agents.toml"
    config.write_text('scenario = "fleet.toml"\n[endpoints]\nh0 = "tcp://127.0.0.1:0"\n')
    out = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "agent", "--config", str(config), "--id", "h0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == (
        f"swarm: {config}: endpoints.h0: expected tcp://HOST:PORT with a port from 1 to 65535, "
        f'got "tcp://127.0.0.1:0"'
    )
    config.write_text('scenario = "fleet.toml"\n[endpoints]\nh0 = "tcp://127.0.0.1:7000"\n')
    out = subprocess.run(
        [sys.executable, "-m", "swarm.cli", "agent", "--config", str(config), "--id", "zz"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "--id: 'zz' is not a robot" in out.stderr


SCHEDULE = """
[[faults]]
at = 1.0
kind = "clock_skew"
robot = "a"
rate = 0.005
[[faults]]
at = 3.0
kind = "partition"
groups = [["a"], ["b", "c"]]
[[faults]]
at = 7.0
kind = "heal"
[[faults]]
at = 8.0
kind = "crash"
robot = "b"
[[faults]]
at = 12.0
kind = "restart"
robot = "b"
[[faults]]
at = 2.0
kind = "lie"
robot = "c"
lie = "grab"
until = 10.0
"""


def test_the_scenarios_fault_schedule_is_played_live(tmp_path):
    robots = [
        {"id": "a", "x": 3.0, "y": 3.0, "battery": 100},
        {"id": "b", "x": 27.0, "y": 3.0, "battery": 100},
        {"id": "c", "x": 3.0, "y": 17.0, "battery": 100},
    ]
    tasks = [{"id": f"t{n}", "x": 4.0 + 7 * n, "y": 8.0, "arrival": 2.0 * n} for n in range(4)]
    text = scenario_text("faults", 22.0, robots, tasks) + SCHEDULE
    run = Launch(loads(text), text, 22.0, 3)
    run.start()
    first_b = run.procs["b"].pid
    summary = finish(run, tmp_path)
    assert summary["violations"] == 0, summary["problems"]
    assert run.procs["b"].pid != first_b, "b was started again"
    assert summary["exit_codes"]["b"] == 0, "its second life ended cleanly"
    events = traces.read(summary["trace"])
    launcher = [(e["event"], e["robot"]) for e in events if e.get("scheduled")]
    crashes = [(e["event"], e["robot"]) for e in events if e["event"].startswith("robot_")]
    assert ("partition", None) in launcher and ("heal", None) in launcher
    assert crashes == [("robot_crashed", "b"), ("robot_restarted", "b")]
    final = {e["robot"]: e for e in events if e["event"] == "applied_log"}
    assert final["a"]["counts"].get("dropped:partition", 0) > 0, "a was cut off"
    assert final["c"]["counts"].get("dropped:partition", 0) > 0
    assert len(final["b"]["entries"]) > 0, "the restarted b replays and follows the log"
    assert summary["tasks_completed"] >= 1
    lying = [(e["lie"], e["t"]) for e in events if e["event"] == "lying" and e["robot"] == "c"]
    assert [lie for lie, _ in lying] == ["grab", None], "c lied from 2 s to 10 s"
    assert 2.0 <= lying[0][1] < 3.0 and 10.0 <= lying[1][1] < 11.0


def children_of(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(p) for p in path.read_text().split()] if path.exists() else []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_on_swarm_run_stops_every_process_it_started(tmp_path, sig):
    home = tmp_path / "home"
    env = {**os.environ, "SWARM_HOME": str(home)}
    trace = tmp_path / "t.jsonl"
    command = [sys.executable, "-m", "swarm.cli", "run", "--json", "--duration", "60"]
    launcher = subprocess.Popen(
        [*command, "--trace", str(trace)], env=env, stdout=subprocess.PIPE, text=True
    )
    try:

        def all_up() -> bool:
            if not (home / "current").exists():
                return False
            run = Path((home / "current").read_text())
            return len(list((run / "status").glob("*.json"))) == 5

        assert until(all_up, 40), "the swarm came up"
        children = children_of(launcher.pid)
        assert len(children) == 6, "five robots and the floor"
        launcher.send_signal(sig)
        out, _ = launcher.communicate(timeout=30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    assert launcher.returncode == 130
    for pid in children:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    summary = json.loads(out)
    assert summary["interrupted"] is True and summary["violations"] == 0
    assert trace.exists()


def test_swarm_agent_says_when_it_starts_and_sigterm_ends_the_wait(tmp_path):
    """A start a minute away: one line says when; SIGTERM ends the wait at once, exit 0,
    and the trace holds the (empty) applied log."""
    (tmp_path / "fleet.toml").write_text(
        scenario_text("x", 5.0, [{"id": "h0", "x": 3.0, "y": 3.0, "battery": 100}], [])
    )
    (port,) = free_ports(1)
    config = tmp_path / "agents.toml"
    config.write_text(
        f'scenario = "fleet.toml"\nstart_at = {time.time() + 60.0}\n'
        f'[endpoints]\nh0 = "tcp://127.0.0.1:{port}"\n'
    )
    command = [sys.executable, "-m", "swarm.cli", "agent", "--config", str(config), "--id", "h0"]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert until(lambda: (tmp_path / "swarm-agents" / "h0" / "endpoints" / "h0").exists(), 20)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)
    err = proc.stderr.read()
    assert code == 0, err
    assert "swarm agent h0: starts at " in err and "Ctrl-C or SIGTERM ends the wait" in err
    events = traces.read(tmp_path / "swarm-agents" / "h0" / "trace" / "h0.jsonl")
    assert [e["event"] for e in events] == ["applied_log"]


def test_swarm_run_tasks_says_how_many_arrive_after_the_end(tmp_path, monkeypatch):
    """``--tasks``: an entry due after the run's end is never submitted, and the summary
    counts it instead of saying nothing."""
    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    tasks = tmp_path / "tasks.json"
    tasks.write_text(
        json.dumps(
            [
                {"id": "early", "position": [5, 5], "skill": "pick", "arrival_s": 1},
                {"id": "late", "position": [6, 5], "skill": "pick", "arrival_s": 100},
            ]
        )
    )
    command = [sys.executable, "-m", "swarm.cli", "run", "--json", "--duration", "6"]
    command += ["--tasks", str(tasks), "--trace", str(tmp_path / "run.jsonl")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=90, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    summary = json.loads(done.stdout)
    assert (summary["tasks_submitted"], summary["tasks_not_submitted"]) == (1, 1)
