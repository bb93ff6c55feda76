"""``swarm status``'s fleet view, from status files alone (live issue, req. 5)."""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import pytest

from consensus.errors import UsageError
from swarm.cli import main
from swarm.control import STALE_STATUS_S, TRANSITION_EVENTS, Control, fleet_health


def status(health: str, applied: int, leader: str | None, term: int, **more) -> dict:
    return {"health": health, "applied": applied, "leader": leader, "term": term, **more}


def test_fleet_health_names_leader_term_counts_and_orphans():
    robots = {
        "r0": status(
            "operational",
            40,
            "r1",
            3,
            tasks={"open": 2, "claimed": 2, "done": 1},
            claims=[["a", "r2"], ["b", "r0"]],
        ),
        "r1": status(
            "charging",
            41,
            "r1",
            3,
            tasks={"open": 2, "claimed": 2, "done": 2},
            claims=[["a", "r2"], ["c", "r3"]],
        ),
        "r2": status("failed", 30, "r0", 2, tasks={}, claims=[]),
        "r3": status("stopped", 41, None, 3),
        "r4": status("operational", 12, "r0", 2),
    }
    view = fleet_health(robots)
    assert view["health"] == {"operational": 2, "charging": 1, "failed": 1, "stopped": 1}
    assert view["leader"] == "r1", "the leader most live robots follow"
    assert view["term"] == 3
    assert view["tasks"] == {"open": 2, "claimed": 2, "done": 2}, "the longest live log"
    assert view["orphaned"] == ["a", "c"], "claimed by a failed or stopped robot"


def test_fleet_health_with_every_robot_down():
    view = fleet_health({"r0": status("failed", 5, "r0", 1)})
    assert (view["leader"], view["term"], view["tasks"], view["orphaned"]) == (None, None, {}, [])


def test_after_an_estop_the_ledger_and_the_orphans_come_from_the_last_known_state():
    """Every robot stopped: no live replica is left, so the counts are the newest
    stopped replica's and every claim it shows is stranded (before: 0 / 0 / 0 and
    "orphaned: none" while the table still listed each robot's path)."""
    ledger = {"tasks": {"open": 3, "claimed": 2, "done": 4}, "claims": [["a", "r0"], ["b", "r1"]]}
    robots = {
        "r0": status("stopped", 88, None, 3, **ledger),
        "r1": status("stopped", 80, None, 3, tasks={"open": 9}, claims=[["a", "r0"]]),
    }
    view = fleet_health(robots)
    assert view["tasks"] == {"open": 3, "claimed": 2, "done": 4}, "the longest log"
    assert view["orphaned"] == ["a", "b"]
    assert view["health"] == {"stopped": 2} and view["leader"] is None


class Proc:
    def __init__(self, code: int | None = None) -> None:
        self.code = code

    def poll(self) -> int | None:
        return self.code


def health_of(tmp_path: Path, ages: dict[str, float], procs: dict, statuses: dict) -> Control:
    """A Control over a fake run: status files ``ages`` seconds old, ``procs``."""
    (tmp_path / "status").mkdir()
    for robot, age in ages.items():
        path = tmp_path / "status" / f"{robot}.json"
        path.write_text("{}")
        os.utime(path, (time.time() - age, time.time() - age))

    class Launch:
        epoch = time.time()

        def __init__(self) -> None:
            self.procs, self.signals = procs, []

        def statuses(self) -> dict:
            return statuses

        def transition(self, kind: str, robot: str) -> None:
            self.signals.append((kind, robot))

    control = object.__new__(Control)  # health and transitions only, no sockets
    control.launch, control.run, control.paused = Launch(), tmp_path, {}
    control.log = open(tmp_path / "launcher.jsonl", "a", encoding="utf-8")  # noqa: SIM115
    return control


def test_a_paused_or_silent_robot_is_not_operational_and_its_claims_are_orphaned(tmp_path):
    """``swarm pause amr-1`` then ``swarm status``: a SIGSTOPped agent cannot write its
    status, whose file still said operational (applied count frozen, claims not
    orphaned).  The launcher knows it paused it; a file older than
    ``STALE_STATUS_S`` is not trusted either.  A resume makes it operational again."""
    ledger = {"tasks": {"open": 1, "claimed": 2, "done": 0}, "claims": [["a", "r1"], ["b", "r2"]]}
    statuses = {
        "r0": status("operational", 88, "r0", 2, **ledger),
        "r1": status("operational", 64, "r0", 2, **ledger),
        "r2": status("charging", 70, "r0", 2, **ledger),
        "r3": status("stopped", 70, None, 2),
    }
    procs = {r: Proc() for r in statuses}
    old = STALE_STATUS_S + 2
    control = health_of(tmp_path, {"r0": 0.5, "r1": 0.5, "r2": old, "r3": old}, procs, statuses)
    with control.log:
        control._transition("pause", "r1")
        health = {r: s["health"] for r, s in control.health().items()}
        assert health == {
            "r0": "operational",
            "r1": "paused",
            "r2": "unresponsive",
            "r3": "stopped",
        }
        assert fleet_health(control.health())["orphaned"] == ["a", "b"]
        control._transition("resume", "r1")
        assert control.health()["r1"]["health"] == "operational"
        control._transition("pause", "r1")
        procs["r1"] = Proc()  # crashed and restarted: a new process, not paused
        assert control.health()["r1"]["health"] == "operational"
        procs["r1"].code = -9
        assert control.health()["r1"]["health"] == "failed"


def test_a_resume_is_stamped_before_its_signal_and_a_pause_after(tmp_path):
    """The trace checker reads the launcher's records against the robot's own
    events: a robot can log nothing after its pause's record nor before its
    resume's.  A resume stamped after SIGCONT let a robot that fenced itself at
    once appear to have fenced while still paused (a CI failure of
    ``test_sigstop_past_the_lease_fences_and_does_not_resume``)."""

    class Launch:
        epoch = time.time()
        signalled: dict[str, float] = {}
        procs = {"r0": object()}

        def transition(self, kind: str, robot: str) -> None:
            time.sleep(0.02)
            self.signalled[kind] = time.time() - self.epoch
            time.sleep(0.02)

    control = object.__new__(Control)  # only the recording half, no sockets
    control.launch, control.paused = (launch := Launch()), {}
    with open(tmp_path / "launcher.jsonl", "a", encoding="utf-8") as control.log:
        for kind in ("pause", "resume", "crash", "restart"):
            control._transition(kind, "r0")
    records = [json.loads(line) for line in (tmp_path / "launcher.jsonl").read_text().splitlines()]
    stamped = {r["event"]: r["t"] for r in records}
    for kind in ("resume", "restart"):
        assert stamped[TRANSITION_EVENTS[kind]] < launch.signalled[kind], kind
    for kind in ("pause", "crash"):
        assert stamped[TRANSITION_EVENTS[kind]] > launch.signalled[kind], kind
    assert all(r["robot"] == "r0" for r in records)


def test_a_loss_that_is_not_a_probability_is_refused_by_both_sides(capsys):
    """``swarm net loss 2``: the command refuses it before asking any swarm, and a
    launcher asked anyway refuses it too, its settings unchanged."""
    assert main(["net", "loss", "2"]) == 2
    assert capsys.readouterr().err == "swarm: net loss: expected a probability from 0 to 1, got 2\n"
    control = object.__new__(Control)  # only the request handler, no sockets
    control.net = {"blocked": [], "loss": None, "estop": False, "version": 0}
    for p in (2.0, -0.1, math.nan):
        with pytest.raises(UsageError, match="loss: expected a probability from 0 to 1"):
            control.handle({"cmd": "loss", "p": p})
    assert control.net["loss"] is None and control.net["version"] == 0


class FakeLauncher:
    """A launcher's control socket in a thread: records each request, answers ``reply``
    (at most ``limit`` requests, none waited for longer than 5 s)."""

    def __init__(self, run: Path, reply: dict, limit: int) -> None:
        import threading

        import zmq

        self.requests: list[dict] = []
        self.socket = zmq.Context.instance().socket(zmq.REP)
        self.socket.setsockopt(zmq.LINGER, 0)
        port = self.socket.bind_to_random_port("tcp://127.0.0.1")
        (run / "control").write_text(f"tcp://127.0.0.1:{port}")
        self.thread = threading.Thread(target=self._serve, args=(reply, limit), daemon=True)
        self.thread.start()

    def _serve(self, reply: dict, limit: int) -> None:
        for _ in range(limit):
            if not self.socket.poll(5000):
                break
            self.requests.append(json.loads(self.socket.recv()))
            self.socket.send(json.dumps(reply).encode())

    def close(self) -> None:
        self.thread.join(timeout=10)
        self.socket.close(linger=0)


COMMANDS = [
    (["kill", "r2"], {"cmd": "kill", "robot": "r2"}),
    (["pause", "r2"], {"cmd": "pause", "robot": "r2"}),
    (["resume", "r2"], {"cmd": "resume", "robot": "r2"}),
    (
        ["net", "partition", "r0,r1", "/", "r2"],
        {"cmd": "partition", "groups": [["r0", "r1"], ["r2"]]},
    ),
    (["net", "heal"], {"cmd": "heal"}),
    (["net", "loss", "0.2"], {"cmd": "loss", "p": 0.2}),
    (["estop"], {"cmd": "estop"}),
]


def test_every_control_command_reaches_the_launcher(tmp_path, capsys):
    """Each command sends its request and prints "ok" only once the launcher answered.
    (Until this test, only ``swarm status`` sent anything: the rest printed "ok" and
    exited 0 without a word to the swarm.)"""
    launcher = FakeLauncher(tmp_path, {"ok": True}, limit=len(COMMANDS))
    try:
        for argv, _ in COMMANDS:
            assert main([*argv, "--run", str(tmp_path)]) == 0
            assert capsys.readouterr().out == "ok\n"
    finally:
        launcher.close()
    assert launcher.requests == [request for _, request in COMMANDS]


def test_a_command_the_launcher_refuses_exits_2_with_its_reason(tmp_path, capsys):
    launcher = FakeLauncher(tmp_path, {"ok": False, "error": "kill: unknown robot 'r9'"}, 1)
    try:
        assert main(["kill", "r9", "--run", str(tmp_path)]) == 2
    finally:
        launcher.close()
    out, err = capsys.readouterr()
    assert (out, err) == ("", "swarm: kill: unknown robot 'r9'\n")


def test_swarm_status_prints_a_table_and_the_fleet_line_or_the_reply_as_json(tmp_path, capsys):
    robots = {
        "r0": status(
            "operational",
            40,
            "r1",
            3,
            battery=71.6,
            role="follower",
            task="a",
            path=["a", "b"],
            counts={"sent": 9, "dropped:loss": 2},
            tasks={"open": 2, "claimed": 1, "done": 4},
            claims=[["a", "r0"], ["c", "r2"]],
        ),
        "r1": status("operational", 39, "r1", 3, role="leader", tasks={}, claims=[]),
        "r2": status("failed", 30, "r1", 2),
    }
    reply = {"ok": True, **fleet_health(robots), "run": str(tmp_path)}
    launcher = FakeLauncher(tmp_path, reply, limit=2)
    try:
        assert main(["status", "--run", str(tmp_path)]) == 0
        table = capsys.readouterr().out
        assert main(["status", "--run", str(tmp_path), "--json"]) == 0
        as_json = capsys.readouterr().out
    finally:
        launcher.close()
    assert json.loads(as_json) == reply
    row = next(line for line in table.splitlines() if " r0 " in line)
    assert all(cell in row for cell in ("operational", "72%", "follower", "a b", "loss 2"))
    assert any(" r2 " in line and "failed" in line for line in table.splitlines())
    assert (
        "leader r1, term 3 | 1 failed, 2 operational | tasks 2 open / 1 claimed / 4 done | "
        "orphaned: c"
    ) in " ".join(table.split())


def bad_run(tmp_path: Path, kind: str) -> tuple[list[str], str]:
    """A run directory (or newest-run pointer) that is wrong in one way: argv, message."""
    run = tmp_path / "run"
    run.mkdir()
    if kind == "no-control":
        return ["--run", str(run)], f"--run {run}: not a run directory"
    if kind in ("empty", "garbage"):
        (run / "control").write_text("" if kind == "empty" else "garbage\n")
        shown = "''" if kind == "empty" else "'garbage'"
        expected = f"{run / 'control'}: expected an endpoint like tcp://127.0.0.1:PORT, got {shown}"
        return ["--run", str(run)], expected
    if kind == "control-is-a-directory":
        (run / "control").mkdir()
        return [
            "--run",
            str(run),
        ], f"{run / 'control'}: cannot read the control endpoint: Is a directory"
    (tmp_path / "current").mkdir()  # kind == "current-is-a-directory"
    current = tmp_path / "current"
    return [], f"{current}: cannot read the newest run's directory: Is a directory"


@pytest.mark.parametrize(
    "kind", ["no-control", "empty", "garbage", "control-is-a-directory", "current-is-a-directory"]
)
@pytest.mark.parametrize("command", [["status"], ["estop"], ["kill", "r1"]])
def test_a_bad_run_directory_exits_2_with_one_line(tmp_path, monkeypatch, capsys, kind, command):
    """Before: NotADirectoryError, ``zmq.error.ZMQError: Invalid argument`` (an empty or
    garbled ``control`` file) and IsADirectoryError (``$SWARM_HOME/current`` a directory)."""
    monkeypatch.setenv("SWARM_HOME", str(tmp_path))
    argv, message = bad_run(tmp_path, kind)
    assert main([*command, *argv]) == 2
    assert capsys.readouterr() == ("", f"swarm: {message}\n")


@pytest.mark.parametrize(
    ("groups", "robot"),
    [
        ([["r0", "r1"], ["r1", "r2"]], "r1"),
        ([["r0"], ["r0"]], "r0"),
        ([["r2"], ["r0"], ["r2"]], "r2"),
    ],
)
def test_a_partition_with_a_robot_in_two_groups_is_refused(groups, robot):
    """``swarm net partition r0,r1 / r1,r2`` and ``r0 / r0`` printed "ok" (and blocked
    a robot from itself); the scenario loader's rule for a partition refuses them."""
    control = object.__new__(Control)  # only the request handler, no sockets
    control.launch = type("Launch", (), {"procs": {"r0": None, "r1": None, "r2": None}})()
    control.net = {"blocked": [], "loss": None, "estop": False, "version": 0}
    with pytest.raises(UsageError, match=f"net partition.*robot '{robot}' is in two groups"):
        control.handle({"cmd": "partition", "groups": groups})
    assert control.net == {"blocked": [], "loss": None, "estop": False, "version": 0}


def test_a_submission_after_an_estop_is_refused_with_the_reason(tmp_path):
    """``swarm estop`` then ``swarm submit``: accepted before (exit 0), though a
    stopped swarm will never do the task.  Now each task is refused, the reason
    given (``swarm submit`` exits 1 on any refusal), and nothing reaches the inbox."""
    from importlib import resources

    from swarm.scenario import loads
    from swarm.submit import TaskSource

    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    control = object.__new__(Control)  # the request handler and its task source, no sockets
    control.launch = type("Launch", (), {"epoch": time.time(), "procs": {}})()
    control.run, control.scheduled = tmp_path, {}
    control.net = {"blocked": [], "loss": None, "estop": False, "version": 0}
    control.source = TaskSource(tmp_path, loads(text, "<embedded default>"), 32)
    new = {"position": [30.4, 11.1], "skill": "transport", "window": [0, 60], "duration": 5}
    (tmp_path / "trace").mkdir()
    with open(tmp_path / "trace" / "launcher.jsonl", "a", encoding="utf-8") as control.log:
        before = control.handle({"cmd": "submit", "tasks": [{**new, "id": "x1"}]})
        control.handle({"cmd": "estop"})
        after = control.handle({"cmd": "submit", "tasks": [{**new, "id": "x2"}]})
    assert (before["accepted"], before["refused"]) == (["x1"], [])
    reason = "tasks[0]: the swarm is emergency-stopped (swarm estop): no robot will do it"
    assert after["accepted"] == [] and after["refused"] == [
        {"index": 0, "id": "x2", "reason": reason}
    ]
    assert [t.id for t in control.source.accepted] == ["x1"]


def test_the_launcher_writes_its_control_files_whole(tmp_path, monkeypatch):
    """``RUN/control`` and ``$SWARM_HOME/current`` were written in place, so a control
    command reading them at that moment could find them empty (refused, since
    ``control_endpoint``, but wrongly); now each goes through a renamed temporary file."""
    from importlib import resources
    from types import SimpleNamespace

    from swarm.scenario import loads

    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    scenario = loads(text, "<embedded default>")
    monkeypatch.setenv("SWARM_HOME", str(tmp_path / "home"))
    (tmp_path / "trace").mkdir()
    written: list[str] = []
    write_text = Path.write_text

    def recording(self: Path, *args, **kwargs):
        written.append(self.name)
        return write_text(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", recording)
    launch = SimpleNamespace(run=tmp_path, scenario=scenario, slots=32, epoch=time.time())
    Control(launch).close()
    assert written and not {"control", "current", "net.json"} & set(written), written
    assert (tmp_path / "control").read_text().startswith("tcp://127.0.0.1:")
    assert (tmp_path / "home" / "current").read_text() == str(tmp_path)
    assert sorted(p.name for p in tmp_path.glob(".*")) == [], "no temporary file left"


def test_a_submitted_deadline_is_judged_as_written_from_now(tmp_path):
    """``deadline: 3`` with ``duration: 5`` was refused as 'expected a number >=
    10.7268, got 8.7268': the run-clock values, not what the user wrote (the bug
    hunt).  The refusal now quotes the entry's own seconds from now."""
    from importlib import resources

    from swarm.scenario import loads
    from swarm.submit import TaskSource

    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    source = TaskSource(tmp_path, loads(text, "<embedded default>"), 32)
    entry = {"id": "d1", "position": [30.4, 11.1], "skill": "transport", "duration": 5}
    with pytest.raises(UsageError) as refused:
        source.take({**entry, "deadline": 3}, "tasks[0]", 5.7268)
    assert str(refused.value) == (
        "tasks[0].deadline: expected a number >= the duration (5 s from now), got 3"
    )
    task = source.take({**entry, "deadline": 9}, "tasks[0]", 5.7268)
    assert (task.earliest, task.latest) == pytest.approx((5.7268, 5.7268 + 9 - 5))


def test_a_signal_with_nothing_to_do_says_so(tmp_path, capsys):
    """``swarm kill`` twice, ``pause`` of a killed robot, ``resume`` of one never
    paused all printed a bare "ok" (the bug hunt).  The launcher still does what it is
    asked, and its reply notes that there was nothing to do; the CLI prints the note."""

    class Proc:
        def __init__(self, code):
            self.code = code

        def poll(self):
            return self.code

    control = object.__new__(Control)
    done = []
    control.launch = type("Launch", (), {"procs": {"r0": Proc(None), "r1": Proc(-9)}})()
    control.paused = {}
    control._transition = lambda kind, robot: done.append((kind, robot))
    assert control._signal("kill", "r1") == {
        "ok": True,
        "note": "r1 is down already: nothing to kill",
    }
    assert control._signal("pause", "r1")["note"] == "r1 is down already: nothing to pause"
    assert control._signal("resume", "r0")["note"] == "r0 was not paused: nothing to resume"
    assert control._signal("pause", "r0") == {"ok": True}
    control.paused["r0"] = object()
    assert control._signal("pause", "r0")["note"] == "r0 is paused already"
    assert control._signal("resume", "r0") == {"ok": True}
    assert [kind for kind, _ in done] == ["crash", "pause", "resume", "pause", "pause", "resume"]
    launcher = FakeLauncher(
        tmp_path, {"ok": True, "note": "r1 is down already: nothing to kill"}, 1
    )
    try:
        assert main(["kill", "r1", "--run", str(tmp_path)]) == 0
    finally:
        launcher.close()
    assert capsys.readouterr().out == "ok: r1 is down already: nothing to kill\n"


def test_net_heal_refuses_words_it_would_ignore(capsys):
    assert main(["net", "heal", "extra"]) == 2
    assert capsys.readouterr().err == "swarm: net heal: takes no arguments, got 'extra'\n"
