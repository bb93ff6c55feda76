"""Data-driven whole-swarm scenarios with golden output (Raft issue, requirement 9a).

The block format and the rewrite flag are those of ``tests/test_raft_scripts.py``
(etcd-raft's ``testdata/*.txt``): each file in ``tests/testdata/ledger/`` is a
list of ``command`` / ``----`` / expected output blocks, and
``SWARM_REWRITE=1 python -m pytest tests/test_ledger_scripts.py`` regenerates
the expected output from the code (then review the diff!).  Each script runs
the real simulator, ``netsim.sim.Simulator`` with
``SimConfig(ledger=NodeConfig(), check=True)``: CBBA + Raft + the claim
ledger in every robot, Raft's Figure 3 and the no-double-execution rule
checked after every event (a ``Violation`` fails the test).

The swarm (once, first):

``scenario PATH [faults=drop|keep] [link=ideal|scenario]``
    a shipped scenario file (path from the repository root); by default its
    own ``[[faults]]`` are dropped and its link model kept.
``robot ID X,Y skills=A,B [speed=S] [battery=B] [max_payload=P]`` and
``task ID X,Y skill=S duration=D [value=V] [arrival=A] [discount=Q] [payload=P]``
    an inline swarm instead (full topology, perfect links); it is validated by
    ``swarm.scenario.parse`` like any scenario file.
``seed N``  the simulator's seed (default 1).

Faults (validated by ``FaultSchedule.from_config``, the scenario contract):
``at T pause|resume|crash|restart ROBOT``, ``at T partition A,B / C,D,E``,
``at T heal``; further ``key=value`` pairs are passed through
(``at 4 clock_skew r1 rate=0.005``).  A fault may not be scheduled at or
before the time already run to.

Running and looking:

``run T``
    simulate from 0 to T seconds (virtual) and print the number of events.
    Each ``run`` replays the whole run from time 0 with every fault given so
    far; the trace up to the previous ``run`` must come out identical (a
    determinism check), so a script reads as one run observed in stages.
``show KIND,KIND,...``
    the trace events of those kinds recorded since the previous ``run``'s
    horizon, one line each: virtual time to the ms, robot (``-``: none), event,
    fields.  ``claims`` = ``claim_committed``; ``all`` = every kind but
    ``message_dropped`` and ``task_added``.  Identical events of several robots
    at the same instant (every replica applying one completion) share a line:
    ``r0,r1,r2``.
``ledger KIND,KIND,... [robots=A,B]``
    the ledger commands the most advanced replica applied since the previous
    ``run`` (log index > the longest applied log then), replayed on a fresh
    ``Ledger`` for their verdicts: index, kind, fields, accepted (with the
    claim's fencing token, the tasks an Expire reopened) or rejected (reason).
    Kinds: add_task, claim, complete, release, renew, expire, join,
    set_voters; ``robots`` keeps commands naming those robots (their own
    proposals, except Expire, which the leader proposes about them).
``status``
    every task as the most advanced replica (longest applied log) sees it --
    status, holder, token -- with that replica's leader and term; then one line
    per robot (paused, role, term, last log index, commit index, applied
    entries, ledger digest, commands it is still retrying) and whether the
    live replicas' ledgers agree.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from consensus.ledger import Applied, Ledger
from consensus.robot import NodeConfig, RobotNode
from netsim.faults import FaultSchedule
from netsim.links import LinkModel
from netsim.sim import SimConfig, Simulator
from swarm import wire
from swarm.scenario import Scenario, load, parse
from tests.test_raft_scripts import check_golden, render
from tests.test_raft_scripts import parse as parse_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted((Path(__file__).parent / "testdata" / "ledger").glob("*.txt"))
EVENTS = frozenset(
    {
        "claim_committed",
        "task_started",
        "task_completed",
        "task_released",
        "completion_committed",
        "fenced",
        "lease_expired",
        "leader_elected",
        "voter_replaced",
        "robot_crashed",
        "robot_restarted",
        "robot_paused",
        "robot_resumed",
        "estop",
        "partition",
        "heal",
        "task_added",
        "message_dropped",
    }
)
ALIASES = {"claims": ("claim_committed",)}
NOISE = frozenset({"message_dropped", "task_added"})
COMMANDS = frozenset(
    {"add_task", "claim", "complete", "release", "renew", "expire", "join", "set_voters"}
)
FAULT_ROBOT_KINDS = frozenset({"pause", "resume", "crash", "restart", "clock_skew"})


class SwarmRunner:
    """Executes ledger script commands against the simulator."""

    def __init__(self) -> None:
        self.scenario: Scenario | None = None
        self.inline: dict[str, list[dict[str, Any]]] = {"robots": [], "tasks": []}
        self.link: LinkModel | None = None
        self.overrides: dict[tuple[str, str], LinkModel] = {}
        self.seed = 1
        self.faults: list[dict[str, Any]] = []
        self.until = 0.0
        self.sim: Simulator | None = None
        self.since = (-1.0, 0)  # (time, log index) the previous `run` reached

    def run(self, command: str) -> list[str]:
        name, *args = command.split()
        handler = getattr(self, "do_" + name, None)
        if handler is None:
            raise ValueError(f"unknown script command {name!r}")
        out: list[str] = handler(*args)
        return out or ["ok"]

    # ---- the swarm -------------------------------------------------------------------

    def do_scenario(self, path: str, *args: str) -> list[str]:
        opts = options(args, {"faults": ("drop", "keep"), "link": ("scenario", "ideal")})
        scenario = load(ROOT / path)
        if opts.get("faults", "drop") == "drop":
            scenario = replace(scenario, faults=FaultSchedule())
        self.scenario = scenario
        if opts.get("link") != "ideal":
            self.link, self.overrides = scenario.network.link, dict(scenario.network.overrides)
        return describe_swarm(scenario)

    def do_robot(self, robot_id: str, at: str, *args: str) -> list[str]:
        opts = dict(a.split("=", 1) for a in args)
        table: dict[str, Any] = {"id": robot_id, "position": point(at)}
        table["skills"] = opts.pop("skills").split(",")
        table.update({k: float(v) for k, v in opts.items()})
        table.setdefault("speed", 1.0)
        self.inline["robots"].append(table)
        return []

    def do_task(self, task_id: str, at: str, *args: str) -> list[str]:
        opts = dict(a.split("=", 1) for a in args)
        table: dict[str, Any] = {"id": task_id, "position": point(at), "skill": opts.pop("skill")}
        if "arrival" in opts:
            table["arrival_s"] = float(opts.pop("arrival"))
        table.update({k: float(v) for k, v in opts.items()})
        self.inline["tasks"].append(table)
        return []

    def do_seed(self, seed: str) -> list[str]:
        self.seed = int(seed)
        return []

    def do_at(self, at: str, kind: str, *args: str) -> list[str]:
        time = float(at)
        if time <= self.until:
            raise ValueError(f"at {at}: the script already ran to {self.until:g}")
        entry: dict[str, Any] = {"at": time, "kind": kind}
        words = [a for a in args if "=" not in a]
        for pair in (a for a in args if "=" in a):
            key, value = pair.split("=", 1)
            entry[key] = scalar(value)
        if kind in FAULT_ROBOT_KINDS and words:
            entry["robot"] = words[0]
        elif kind == "partition" and words:
            entry["groups"] = [g.strip().split(",") for g in " ".join(words).split("/")]
        FaultSchedule.from_config([entry], self.robot_ids(), where="at")  # validate now
        self.faults.append(entry)
        return []

    # ---- running -----------------------------------------------------------------------

    def do_run(self, until: str) -> list[str]:
        horizon = float(until)
        if horizon <= self.until:
            raise ValueError(f"run {until}: the script already ran to {self.until:g}")
        before = self.sim.events() if self.sim is not None else []
        scenario = self.swarm()
        sim = Simulator(
            scenario.fleet(),
            scenario.graph(),
            scenario.bundle_limit,
            wire.encode,
            wire.decode,
            seed=self.seed,
            link=self.link,
            overrides=self.overrides,
            faults=FaultSchedule.from_config(self.faults, self.robot_ids()),
            config=SimConfig(until=horizon, ledger=NodeConfig(), check=True),
        )
        result = sim.run()
        if sim.events()[: len(before)] != before:
            raise AssertionError(f"run {until}: the replay from 0 diverged from the last run")
        if self.sim is not None:
            self.since = (self.until, len(self.most_advanced().applied))
        self.sim, self.until = sim, horizon
        return [f"ran to {horizon:g} s: {result.events} events"]

    def do_show(self, kinds: str) -> list[str]:
        wanted, after = event_kinds(kinds), self.since[0]
        fresh = [e for e in self.trace() if e["t"] > after and wanted(e["event"])]
        return trace_lines(fresh) or ["(none)"]

    def do_ledger(self, kinds: str, *args: str) -> list[str]:
        wanted = set(kinds.split(","))
        for kind in sorted(wanted - COMMANDS):
            raise ValueError(f"ledger: unknown command kind {kind!r}")
        opts = dict(a.split("=", 1) for a in args)
        robots = set(opts.pop("robots").split(",")) if "robots" in opts else None
        if opts:
            raise ValueError(f"ledger: unknown options {sorted(opts)}")
        best = self.most_advanced()
        out = [f"replica {best.id}:"]
        for index, command, verdict in replay(best):
            if index <= self.since[1] or verdict.kind.removeprefix("ledger.") not in wanted:
                continue
            if robots is None or command_robot(command) in robots:
                out.append(f"  {index:4d} {describe_command(command, verdict)}")
        return out if len(out) > 1 else [*out, "  (none)"]

    def do_status(self) -> list[str]:
        sim = self.simulated()
        live = [core for core in sim.robots if core is not None]
        best = self.most_advanced()
        head = f"replica {best.id} (applied {len(best.applied)}):"
        out = [f"{head} leader={best.raft.leader} term={best.raft.term}"]
        out += task_lines(best)
        out += [robot_line(sim, r) for r in range(len(sim.robots))]
        digests = {core.ledger.digest() for core in live}
        out.append(f"live ledgers agree: {'yes' if len(digests) == 1 else 'no'}")
        return out

    # ---- helpers -----------------------------------------------------------------------

    def swarm(self) -> Scenario:
        if self.scenario is not None:
            return self.scenario
        if not self.inline["robots"]:
            raise ValueError("the script must give `scenario PATH` or `robot` lines first")
        self.scenario = parse(dict(self.inline), "<script>")
        return self.scenario

    def robot_ids(self) -> list[str]:
        if self.scenario is not None:
            return [r.id for r in self.scenario.robots]
        return [str(t["id"]) for t in self.inline["robots"]]

    def most_advanced(self) -> RobotNode:
        """The live replica with the longest applied log (the first robot on a tie)."""
        live: list[RobotNode] = [core for core in self.simulated().robots if core is not None]
        if not live:
            raise ValueError("every robot is down")
        return max(live, key=lambda core: len(core.applied))

    def simulated(self) -> Simulator:
        if self.sim is None:
            raise ValueError("`run T` first")
        return self.sim

    def trace(self) -> list[dict[str, Any]]:
        return self.simulated().events()


def options(args: Sequence[str], allowed: Mapping[str, tuple[str, ...]]) -> dict[str, str]:
    opts = dict(a.split("=", 1) for a in args)
    for key, value in sorted(opts.items()):
        if value not in allowed.get(key, ()):
            raise ValueError(f"{key}={value}: expected one of {allowed.get(key, ())}")
    return opts


def scalar(text: str) -> Any:
    """A fault field as TOML would read it: true/false, a number, else a string."""
    if text in ("true", "false"):
        return text == "true"
    try:
        return float(text)
    except ValueError:
        return text


def point(text: str) -> list[float]:
    x, y = text.split(",")
    return [float(x), float(y)]


def event_kinds(text: str) -> Callable[[str], bool]:
    """``show``'s filter: ``all`` is every kind but the noise, even kinds added later."""
    if "all" in text.split(","):
        return lambda kind: kind not in NOISE
    wanted: set[str] = set()
    for word in text.split(","):
        if word in ALIASES:
            wanted.update(ALIASES[word])
        elif word in EVENTS:
            wanted.add(word)
        else:
            raise ValueError(f"show: unknown event kind {word!r}")
    return wanted.__contains__


def replay(replica: RobotNode) -> list[tuple[int, Any, Applied]]:
    """The replica's applied ledger commands with their verdicts, replayed on a fresh Ledger."""
    ledger, out = Ledger(), []
    for entry in replica.applied:
        if entry.kind == "command":
            verdict = ledger.apply_encoded(entry.index, entry.command, wire.decode)
            out.append((entry.index, wire.decode(entry.command), verdict))
    assert ledger.digest() == replica.ledger.digest(), f"{replica.id}: replay differs"
    return out


def command_robot(command: Any) -> str | None:
    """The robot a command names (its proposer, except for the leader's Expire)."""
    robot = getattr(command, "robot", None)
    return robot if isinstance(robot, str) or robot is None else str(robot.id)


def describe_command(command: Any, verdict: Applied) -> str:
    kind = verdict.kind.removeprefix("ledger.")
    fields = []
    for name in ("task", "robot", "token", "at", "sent_at"):
        value = getattr(command, name, None)
        if isinstance(value, float):
            fields.append(f"{name}={value:.3f}")
        elif isinstance(value, str | int):
            fields.append(f"{name}={value}")
    if kind == "add_task":
        fields.append(f"task={command.task.id}")
    if kind == "join":
        fields.append(f"robot={command.robot.id}")
    outcome = "accepted" if verdict.accepted else f"rejected ({verdict.reason})"
    if verdict.accepted and verdict.token is not None and kind == "claim":
        outcome += f" token={verdict.token}"
    if verdict.reopened:
        outcome += f" reopened={','.join(verdict.reopened)}"
    return f"{kind} {' '.join(fields)}: {outcome}"


def describe_swarm(scenario: Scenario) -> list[str]:
    out = []
    for r in scenario.robots:
        skills = ",".join(sorted(r.skills))
        out.append(f"robot {r.id} at ({r.position[0]:g},{r.position[1]:g}) skills={skills}")
    for t in scenario.tasks:
        arrival = f" arrival={t.arrival:g}" if t.arrival else ""
        pos = f"({t.position[0]:g},{t.position[1]:g})"
        out.append(f"task {t.id} at {pos} skill={t.skill} duration={t.duration:g}{arrival}")
    return out


def trace_lines(events: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per event; identical events of several robots at one instant share one."""
    rows: list[tuple[float, list[str], str]] = []
    for e in events:
        data = " ".join(f"{k}={shown(v)}" for k, v in e.items() if k not in ("t", "robot", "event"))
        fields = f"{e['event']} {data}".rstrip()
        robot = "-" if e["robot"] is None else str(e["robot"])
        if rows and rows[-1][0] == e["t"] and rows[-1][2] == fields:
            rows[-1][1].append(robot)
        else:
            rows.append((e["t"], [robot], fields))
    return [f"{t:8.3f} {','.join(robots)} {fields}" for t, robots, fields in rows]


def shown(value: Any) -> str:
    """Lists of groups as ``a,b / c,d``; everything else as is."""
    if isinstance(value, list) and all(isinstance(g, list) for g in value):
        return " / ".join(",".join(g) for g in value)
    return str(value)


def task_lines(replica: RobotNode) -> list[str]:
    tasks: dict[str, dict[str, Any]] = replica.ledger.to_state()["tasks"]
    return [
        f"  {task}: {rec['status']} holder={rec['holder']} token={rec['token']}"
        for task, rec in sorted(tasks.items())
    ]


def robot_line(sim: Simulator, robot: int) -> str:
    core, robot_id = sim.robots[robot], sim.fleet.robots[robot].id
    if core is None:
        return f"{robot_id}: down"
    paused = "paused " if sim.paused[robot] is not None else ""
    raft = core.raft
    retrying = f" retrying={','.join(sorted(core.pending))}" if core.pending else ""
    return (
        f"{robot_id}: {paused}{raft.role} term={raft.term} last={raft.last_index} "
        f"commit={raft.commit_index} applied={len(core.applied)} "
        f"ledger={core.ledger.digest()[:8]}{retrying}"
    )


@pytest.mark.parametrize("path", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_script(path: Path) -> None:
    blocks, runner = parse_script(path.read_text()), SwarmRunner()
    outputs = [runner.run(block.command) for block in blocks]
    check_golden(path, blocks, outputs)


def test_a_shipped_scenario_and_its_faults_run_too() -> None:
    runner = SwarmRunner()
    described = runner.run("scenario experiments/scenarios/demo.toml faults=keep")
    assert described[0].startswith("robot r0 at (51.2,95)") and len(described) == 7
    runner.run("at 2 partition r0 / r1,r2 one_way=true")
    assert runner.faults[-1] == {
        "at": 2.0, "kind": "partition", "groups": [["r0"], ["r1", "r2"]], "one_way": True
    }  # fmt: skip
    assert runner.run("run 3")[0].startswith("ran to 3 s: ")
    assert runner.run("status")[-1] in ("live ledgers agree: yes", "live ledgers agree: no")
    with pytest.raises(ValueError, match="already ran to 3"):
        runner.run("at 2.5 heal")


def test_scripts_exist_and_round_trip() -> None:
    assert {p.stem for p in SCRIPTS} >= {"lease_expiry", "minority_partition"}
    for path in SCRIPTS:
        text = path.read_text()
        assert render(parse_script(text)) == text, f"{path.name} is not in canonical form"


def test_a_completed_task_does_not_block_the_next_claim() -> None:
    """r0 completes t0 at 3.2 s; t1 arrives at 6 s and only r0 can do it.

    ``RobotNode._leave_auction`` drops the done t0 from r0's bundle by clearing
    ``known[t0]``, but r1's next BidTable still names r0 the winner of t0 and
    ``AsyncBidder.on_message`` sets ``known |= winners != NONE``: t0 is known
    again and r0 wins it back (its path becomes [t0, t1]).  ``_track_wins``
    only ever claims ``path[0]``, which the ledger shows done, so t1 stays
    open for ever.  Alone (no peer tables) r0 claims t1 at 7.1 s.  Seen in the
    shipped lossy-partition scenario too: t4 (arrival 10 s) is never claimed.
    """
    runner = SwarmRunner()
    for command in (
        "robot r0 0,0 skills=pick",
        "robot r1 50,0 skills=inspect",
        "task t0 2,0 skill=pick duration=2",
        "task t1 4,0 skill=pick duration=2 arrival=6",
        "run 20",
    ):
        runner.run(command)
    statuses = {
        t: rec["status"] for t, rec in runner.most_advanced().ledger.to_state()["tasks"].items()
    }
    assert statuses == {"t0": "done", "t1": "done"}, f"seed {runner.seed}: {statuses}"
