"""The ``swarm`` command.

Subcommands: ``run`` (the main job: one process per robot, live), ``allocate``
(one allocation, CBBA or a centralised baseline), ``sim`` (the deterministic
simulator), ``faults`` (seeded fault campaigns with safety checks), ``check``
(a trace), the live controls ``status``, ``net``, ``kill``, ``pause``,
``resume``, ``estop`` and ``submit``, and ``agent`` (one robot by hand).  A bad
scenario or argument prints one line naming the file and field and exits 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any

from consensus.errors import UsageError

EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
DEFAULT_TRACE = "swarm-trace.jsonl"
"""Where ``swarm run`` writes its merged trace unless ``--trace`` says."""
LIVE_ONLY = ("duration", "trace", "tasks")
"""``swarm run`` flags only a live run uses: ``--sim`` allocates once, in-process."""
DESCRIPTION = (
    "Decentralised task allocation for robot fleets: CBBA bundles, a Raft ledger of "
    "claims, a network emulator and a live swarm of robot processes.  "
    "`swarm run` starts the embedded warehouse."
)
"""What ``swarm --help`` says above the subcommands."""


def main(argv: Sequence[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args))
    except UsageError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return EXIT_USAGE


def _parser() -> argparse.ArgumentParser:
    from experiments.allocate import ALGORITHMS
    from experiments.flags import seconds

    parser = argparse.ArgumentParser(prog="swarm", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    alloc = sub.add_parser("allocate", help="allocate a scenario's tasks once")
    alloc.add_argument("scenario")
    alloc.add_argument("--algorithm", default="cbba", choices=ALGORITHMS)
    alloc.add_argument("--gain", default="standard", choices=("standard", "retimed"))
    alloc.add_argument("--json", action="store_true", help="one JSON object on stdout")
    alloc.set_defaults(handler=_allocate)
    sim = sub.add_parser("sim", help="run a scenario in the deterministic simulator")
    sim.add_argument("scenario")
    sim.add_argument("--seed", type=int, default=None, help="default: the scenario's seed")
    sim.add_argument("--until", type=seconds, default=None, help="virtual seconds")
    sim.add_argument("--trace", default=None, help="write the JSONL trace here")
    sim.add_argument("--json", action="store_true")
    sim.add_argument("--ledger", action="store_true", help="also run Raft + the claim ledger")
    sim.set_defaults(handler=_sim)
    faults = sub.add_parser("faults", help="fault-injection campaign with safety checks")
    where = faults.add_mutually_exclusive_group(required=True)
    where.add_argument("--sim", action="store_true", help="in the simulator")
    where.add_argument("--live", action="store_true", help="between real robot processes")
    faults.add_argument(
        "--seeds",
        type=int,
        default=None,
        help="how many seeds from --seed (100 sim, 3 live; 1 when --seed is given)",
    )
    faults.add_argument(
        "--seed", type=int, default=None, help="first seed (default 0; alone: replay it)"
    )
    faults.add_argument("--plant", default=None, help="sim, test only: turn on a planted bug")
    faults.add_argument(
        "--lies",
        action="store_true",
        default=None,  # None when absent, so --live can refuse it (``_only_with``)
        help="schedules may also make robots lie in CBBA (sim and live)",
    )
    faults.add_argument("--workers", type=int, default=None, help="sim: worker processes")
    faults.add_argument("--trace", default=None, help="sim, with one seed: write its trace")
    faults.add_argument("--scenario", default=None, help="live: scenario (default: embedded)")
    faults.add_argument("--robots", type=int, default=None, help="live: N robots, as swarm run")
    faults.add_argument("--duration", type=float, default=None, help="live: s per seed (40)")
    faults.add_argument("--out", default=None, help="live: traces dir (swarm-faults)")
    faults.add_argument("--json", action="store_true")
    faults.set_defaults(handler=_faults)
    run = sub.add_parser("run", help="run a swarm (default: the embedded warehouse)")
    run.add_argument("scenario", nargs="?")
    run.add_argument("--json", action="store_true")
    run.add_argument(
        "--sim", action="store_true", help="allocate in the in-process simulator instead"
    )
    run.add_argument(
        "--robots", type=int, default=None, help="N robots: the scenario's first N, or copies"
    )
    run.add_argument("--duration", type=float, default=None, help="seconds (live)")
    run.add_argument("--trace", default=None, help=f"merged trace (live; default {DEFAULT_TRACE})")
    run.add_argument(
        "--tasks", default=None, help="JSON list of tasks to submit (each with arrival_s)"
    )
    run.set_defaults(handler=_run)
    agent = sub.add_parser("agent", help="one robot process started by hand (multi-host)")
    agent.add_argument("--id", required=True, help="this robot's id in the scenario")
    agent.add_argument("--config", required=True, help="agent config TOML (swarm.standalone)")
    agent.set_defaults(handler=_agent)
    _control_commands(sub)
    from experiments.runner import register as register_experiments

    register_experiments(sub)
    check = sub.add_parser("check", help="check a trace for double execution and log divergence")
    check.add_argument("trace")
    check.set_defaults(handler=_check)
    return parser


def _planned_fleet(scenario: Any, command: str) -> Any:
    """The scenario's fleet priced on its floor (``roadmap_fleet``), after a note on
    stderr for each robot or task the floor leaves without a route: the plan leaves
    them out, and says so rather than silently."""
    from swarm.world import roadmap_fleet, unreachable

    fleet = roadmap_fleet(scenario)
    _floor_notes(command, unreachable(fleet))
    return fleet


def _floor_notes(command: str, problems: list[str]) -> None:
    for problem in problems:
        print(f"swarm {command}: note: {problem} on this floor", file=sys.stderr)


def _allocate(args: argparse.Namespace) -> int:
    from experiments.allocate import allocate
    from swarm.scenario import load

    scenario = load(args.scenario)
    fleet = _planned_fleet(scenario, "allocate")
    result = allocate(scenario, args.algorithm, args.gain, fleet)
    if args.json:
        print(json.dumps(result))
    else:
        _print_allocation(result)
    return 0


def _sim(args: argparse.Namespace) -> int:
    from consensus.robot import NodeConfig
    from netsim.sim import SimConfig
    from swarm.scenario import load
    from swarm.simulate import simulate, write_trace

    config = SimConfig(ledger=NodeConfig(), check=True) if args.ledger else None
    if args.trace:
        writable_file(args.trace, "--trace", [args.scenario])  # before the run, not after
    scenario = load(args.scenario).streamed(args.until)
    result, summary = simulate(scenario, seed=args.seed, until=args.until, config=config)
    _floor_notes("sim", summary["unreachable"])
    if args.trace:
        write_trace(result, args.trace)
    if args.json:
        print(json.dumps(summary))
        return 0
    if "ledger" in summary:
        _print_ledger_tasks(summary["ledger"])
    else:
        _print_allocation({**summary, "algorithm": "cbba (asynchronous, simulated)"})
    m = summary["messages"]
    print(
        f"seed {summary['seed']}  until {summary['until']} s  converged {summary['converged']} "
        f"at {summary['converged_at_s']} s  live {len(summary['live'])}  sent {m['sent']}  "
        f"delivered {m['delivered']}  dropped {m['dropped']}  digest {summary['trace_digest'][:12]}"
    )
    if "ledger" in summary:
        counts = {k: v for k, v in summary["ledger"].items() if k != "tasks"}
        print("ledger: " + "  ".join(f"{k} {v}" for k, v in counts.items()))
    return 0


def _print_ledger_tasks(ledger: dict[str, Any]) -> None:
    """``swarm sim --ledger``: each task's outcome by the ledger -- with it, claimed
    and finished tasks leave the auction, so CBBA's final table says little."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"tasks by the ledger (replica {ledger['replica'] or 'none'})")
    for column in ("task", "status", "robot"):
        table.add_column(column)
    for task, outcome in (ledger.get("tasks") or {}).items():
        table.add_row(task, str(outcome["status"]), outcome["robot"] or "-")
    Console().print(table)


def _faults(args: argparse.Namespace) -> int:
    from netsim.invariants import Violation
    from swarm.campaign import build, campaign
    from swarm.simulate import write_trace

    if args.seeds is not None and args.seeds < 1:
        raise UsageError(f"--seeds: expected a positive count, got {args.seeds}")
    if args.seed is not None and args.seed < 0:
        raise UsageError(f"--seed: expected a whole number >= 0, got {args.seed}")
    if args.seed is not None and args.seeds is None:
        args.seeds = 1  # a seed named alone is a replay of that seed
    args.seed = 0 if args.seed is None else args.seed
    if args.live:
        return _faults_live(args)
    _only_with(args, ("scenario", "robots", "duration", "out"), "--live")
    args.seeds = 100 if args.seeds is None else args.seeds
    if args.trace:
        if args.seeds != 1:
            raise UsageError("--trace: give it with --seeds 1 (one replayed seed)")
        writable_file(args.trace, "--trace")
        sim = build(args.seed, args.plant, bool(args.lies))
        try:
            sim.run()  # the trace ends with the replicas' applied logs
        except Violation:  # the campaign below reports it; the trace up to it matters,
            sim.trace.extend(sim.applied_logs())  # with the logs as they stood then
        write_trace(sim.trace, args.trace)
        print(f"trace of seed {args.seed}: {args.trace} ({len(sim.trace)} trace lines)")
    seeds = range(args.seed, args.seed + args.seeds)
    report = campaign(seeds, args.plant, args.workers, bool(args.lies))
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"{report['seeds']} seeds from {report['first_seed']}: {report['violations']} "
            f"violations, {report['tasks_completed']} tasks completed, "
            f"{report['events']} simulator events, {report['wall_s']:.1f} s"
            + (f" (planted bug: {report['plant']})" if report["plant"] else "")
            + (" (robots may lie)" if report["lies"] else "")
        )
        for failure in report["failures"][:20]:
            print(f"  seed {failure['seed']}: {failure['property']}: {failure['detail']}")
            print(f"    replay: {failure['replay']} --trace seed{failure['seed']}.jsonl")
    return 1 if report["violations"] else 0


def _control_commands(sub: Any) -> None:
    """status, net partition|heal|loss, kill, pause, resume, estop (live swarms)."""
    status = sub.add_parser("status", help="fleet health of the running swarm")
    status.add_argument("--json", action="store_true", help="the launcher's reply as JSON")
    status.set_defaults(handler=_status)
    net = sub.add_parser("net", help="change the running swarm's network")
    net.add_argument("action", choices=("partition", "heal", "loss"))
    net.add_argument("words", nargs="*", help="partition: r0,r1 / r2,r3 ; loss: P")
    net.set_defaults(handler=_net)
    for name in ("kill", "pause", "resume"):
        cmd = sub.add_parser(name, help=f"{name} one robot process (live)")
        cmd.add_argument("robot")
        cmd.set_defaults(handler=lambda a, n=name: _control(a, {"cmd": n, "robot": a.robot}))
    estop = sub.add_parser("estop", help="emergency stop: every robot stops at once")
    estop.set_defaults(handler=lambda a: _control(a, {"cmd": "estop"}))
    submit = sub.add_parser("submit", help="add tasks (a JSON list) to the running swarm")
    submit.add_argument("tasks", help="JSON file: [{id, position, skill, ...}, ...]")
    submit.add_argument("--json", action="store_true", help="the reply as one JSON object")
    submit.set_defaults(handler=_submit)
    controls = ("kill", "pause", "resume")
    for parser in (status, net, estop, submit, *(sub.choices[n] for n in controls)):
        parser.add_argument("--run", default=None, help="run directory (default: the newest)")


def _net(args: argparse.Namespace) -> int:
    if args.action == "partition":
        text = " ".join(args.words)
        groups = [[r.strip() for r in g.split(",") if r.strip()] for g in text.split("/")]
        if len(groups) < 2 or not all(groups):
            raise UsageError("net partition: expected groups like r0,r1 / r2,r3,r4")
        return _control(args, {"cmd": "partition", "groups": groups})
    if args.action == "loss":
        if len(args.words) != 1:
            raise UsageError("net loss: expected one probability, e.g. swarm net loss 0.2")
        try:
            p = float(args.words[0])
        except ValueError:
            raise UsageError(f"net loss: expected a number, got {args.words[0]!r}") from None
        if not 0 <= p <= 1:
            raise UsageError(f"net loss: expected a probability from 0 to 1, got {p:g}")
        return _control(args, {"cmd": "loss", "p": p})
    if args.words:
        raise UsageError(f"net heal: takes no arguments, got {' '.join(args.words)!r}")
    return _control(args, {"cmd": "heal"})


def _control(args: argparse.Namespace, message: dict[str, Any]) -> int:
    """Send one command to the swarm; print "ok" once it is done, with the launcher's
    note when the command had nothing to do (a robot already down, not paused)."""
    reply = _request(args, message)
    print(f"ok: {reply['note']}" if reply.get("note") else "ok")
    return 0


def _status(args: argparse.Namespace) -> int:
    """The fleet's health: a table and a line, or with ``--json`` the launcher's reply."""
    reply = _request(args, {"cmd": "status"})
    if args.json:
        print(json.dumps(reply))
    else:
        from rich.console import Console

        from swarm.dashboard import status_view

        console = Console()
        if not console.is_terminal:  # a pipe or a file: no terminal width to keep to
            console = Console(width=200)
        console.print(status_view(reply))
    return 0


def _request(args: argparse.Namespace, message: dict[str, Any]) -> dict[str, Any]:
    from swarm.control import request

    return request(message, args.run)  # a bad or missing run directory: UsageError


def _submit(args: argparse.Namespace) -> int:
    """Exit 0 if every task was accepted, 1 if any was refused (each with its reason)."""
    from swarm.submit import read_tasks

    reply = _request(args, {"cmd": "submit", "tasks": read_tasks(args.tasks)})
    if args.json:
        print(json.dumps(reply))
    else:
        print(f"accepted {len(reply['accepted'])}: {', '.join(reply['accepted']) or '-'}")
        for refusal in reply["refused"]:
            print(f"refused {refusal['id'] or '#' + str(refusal['index'])}: {refusal['reason']}")
    return 1 if reply["refused"] else 0


def _agent(args: argparse.Namespace) -> int:
    import time

    from swarm import agent
    from swarm.standalone import prepare, start_notice
    from swarm.transport import BindError

    run = prepare(args.config, args.id)
    print(f"swarm agent {args.id}: run directory {run}", file=sys.stderr)
    notice = start_notice(run, args.id, time.time())
    if notice:
        print(notice, file=sys.stderr)
    try:
        return agent.main(["--id", args.id, "--run", str(run)])
    except BindError as exc:  # the config's own endpoint: say which key to fix
        raise UsageError(f"{args.config}: endpoints.{args.id}: {exc}") from None


def _check(args: argparse.Namespace) -> int:
    from swarm import trace

    problems = trace.check_file(args.trace)
    for problem in problems:
        print(f"VIOLATION {problem}")
    print(f"{args.trace}: {len(problems)} violations")
    return 1 if problems else 0


def _run_live(args: argparse.Namespace, scenario: Any, text: str) -> int:
    from swarm.launch import check_floor, check_timed_tasks, launch
    from swarm.submit import read_tasks

    duration = _seconds_of_run(scenario.duration_s if args.duration is None else args.duration)
    trace_path = writable_file(args.trace or DEFAULT_TRACE, "--trace", [args.scenario, args.tasks])
    check_floor(scenario)  # refused before it says what it will run
    scenario.streamed(duration)  # so is a task stream too long for the tables
    tasks = read_tasks(args.tasks, timed=True) if args.tasks else None
    if tasks:
        check_timed_tasks(scenario, duration, tasks, args.tasks)
    if not args.json:
        print(
            f"swarm run: '{scenario.name}': {len(scenario.robots)} robot processes over ZeroMQ "
            f"on loopback and the pymunk floor for {duration:g} s."
        )
    _stop_on_signals()
    summary = launch(
        scenario,
        text,
        duration_s=duration,
        trace_path=trace_path,
        show=not args.json,
        tasks=tasks,
    )
    if args.json:
        print(json.dumps(summary))
    else:
        lat = summary["claim_latency_s"]
        print()
        print(
            f"tasks completed {summary['tasks_completed']}/{summary['tasks_total']} "
            f"({summary['tasks_claimed']} claimed, {summary['tasks_submitted']} submitted"
            f"{_not_submitted(summary['tasks_not_submitted'])}"
            f"{_not_arrived(summary['tasks_not_arrived'])})  "
            f"distance driven {summary['distance_driven_m'] or 0:.1f} m  "
            f"time-to-claim p50 {_seconds(lat['p50'])} p95 {_seconds(lat['p95'])}  "
            f"violations {summary['violations']}  trace {summary['trace']}"
        )
        for problem in summary["problems"]:
            print(f"VIOLATION {problem}")
    if summary["interrupted"]:
        return _stopped("swarm run")
    if summary["world_failed"]:
        print(
            f"swarm run: {summary['world_failed']} (run directory {summary['run_dir']})",
            file=sys.stderr,
        )
        return 1
    return 0 if summary["violations"] == 0 else 1


def output_dir(value: str, flag: str = "--out") -> Path:
    """The directory ``flag`` names, made now if missing: a path that cannot hold the
    output (a file, below a file, not writable) is refused before any work is done,
    not after it, when the results would be lost."""
    path = Path(value)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag}: {value}: not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{flag}: {value}: cannot make the directory: {exc.strerror}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{flag}: {value}: not writable")
    return path


def _not_arrived(count: int) -> str:
    """The summary's word on the scenario's tasks due after the run ended."""
    return f", {count} more due after the end" if count else ""


def _not_submitted(count: int) -> str:
    """The summary's word on ``--tasks`` entries the run ended before (none: nothing)."""
    return f", {count} not submitted: due after the run's end" if count else ""


def _seconds_of_run(duration: float) -> float:
    """``--duration`` of a live run: positive and finite (0 is refused, not taken as unset)."""
    if not (math.isfinite(duration) and duration > 0):
        raise UsageError(f"--duration: expected a positive number of seconds, got {duration}")
    return duration


def writable_file(path: str, flag: str, inputs: Sequence[str | None] = ()) -> Path:
    """``path`` as a file this process may create or replace, else UsageError naming
    ``flag`` and the reason: its directory missing, not a directory or not writable, or
    ``path`` a directory, an unwritable file or one of the command's ``inputs`` (the
    scenario: ``--trace`` over it replaced the scenario with the trace).  Checked
    before a command that ends by writing it runs -- a whole live run lost to a typo
    in ``--trace`` otherwise."""
    file = Path(path)
    for given in inputs:  # an input that does not exist is refused by its own reader
        if given is not None and file.exists() and Path(given).exists() and file.samefile(given):
            raise UsageError(f"{flag}: {path}: is the input {given}; it would be overwritten")
    parent = file.parent  # "t.jsonl": the current directory
    if file.is_dir():
        raise UsageError(f"{flag}: {path}: is a directory")
    if not parent.exists():
        raise UsageError(f"{flag}: {path}: directory {parent} does not exist")
    if not parent.is_dir():
        raise UsageError(f"{flag}: {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag}: {path}: directory {parent} is not writable")
    if file.exists() and not os.access(file, os.W_OK):
        raise UsageError(f"{flag}: {path}: not writable")
    return file


def _only_with(args: argparse.Namespace, flags: Sequence[str], mode: str) -> None:
    """Refuse flags given (not None) that belong to the other ``mode``: ``swarm faults
    --sim`` and ``--live``, ``swarm run --sim`` and a live run."""
    for flag in flags:
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag}: only with {mode}")


def _stop_on_signals() -> None:
    """Ctrl-C or SIGTERM on the launcher stop a live run the way Ctrl-C does -- also
    when it was started with SIGINT ignored (``&``)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _interrupted)


def _interrupted(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _stopped(command: str) -> int:
    print(f"{command}: interrupted; every process it started is stopped", file=sys.stderr)
    return EXIT_INTERRUPTED


def _read_scenario(path: str | None) -> tuple[Any, str]:
    """The scenario at ``path`` (None: the embedded default) and its text."""
    from swarm.scenario import load, loads

    if path:
        scenario = load(path)  # refuses a missing or bad file with exit 2
        return scenario, open(path, encoding="utf-8").read()
    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    return loads(text, "<embedded default>"), text


def _faults_live(args: argparse.Namespace) -> int:
    from swarm.live_campaign import DEFAULT_DURATION_S, DEFAULT_SEEDS, LiveOutcome, live_campaign

    _only_with(args, ("plant", "workers", "trace"), "--sim")
    duration = _seconds_of_run(DEFAULT_DURATION_S if args.duration is None else args.duration)
    scenario, text = _read_scenario(args.scenario)
    replay = " ".join(
        ["swarm faults --live"]
        + ([f"--scenario {args.scenario}"] if args.scenario else [])
        + ([f"--robots {args.robots}"] if args.robots is not None else [])
        + [f"--duration {duration:g}"]
        + (["--lies"] if args.lies else [])
    )

    def progress(o: LiveOutcome) -> None:
        if not args.json:
            print(
                f"seed {o.seed}: {o.robots} robots, faults {', '.join(o.faults) or 'none'}: "
                f"{'FAILED' if o.failed else 'ok'}, {len(o.problems)} violations, "
                f"{o.tasks_completed} tasks completed, trace {o.trace}",
                flush=True,
            )

    _stop_on_signals()
    report = live_campaign(
        text,
        scenario.source,
        range(args.seed, args.seed + (DEFAULT_SEEDS if args.seeds is None else args.seeds)),
        robots=args.robots,
        duration_s=duration,
        out=output_dir(args.out or "swarm-faults"),
        replay=replay,
        progress=progress,
        lies=bool(args.lies),
    )
    if args.json:
        print(json.dumps(report))
    else:
        _print_live_report(report)
    if report["interrupted"]:
        return _stopped("swarm faults")
    return 1 if report["failed"] else 0


def _print_live_report(report: dict[str, Any]) -> None:
    print(
        f"{report['seeds']} live seeds from {report['first_seed']}: {report['failed']} "
        f"failed, {report['tasks_completed']} tasks completed, {report['wall_s']:.0f} s"
    )
    for failure in report["failures"]:
        for problem in failure["problems"]:
            print(f"  seed {failure['seed']}: VIOLATION {problem}")
        if failure["world_failed"]:
            print(f"  seed {failure['seed']}: {failure['world_failed']}")
        for robot, code in failure["exit_codes"].items():
            print(f"  seed {failure['seed']}: {robot} exited {code}")
        print(f"    trace: {failure['trace']}  replay: {failure['replay']}")


def _run(args: argparse.Namespace) -> int:
    from experiments.allocate import allocate

    if args.sim:
        _only_with(args, LIVE_ONLY, "a live run (not --sim)")
    scenario, text = _read_scenario(args.scenario)
    if args.robots is not None:
        from swarm.roster import with_robots

        scenario, text = with_robots(text, scenario.source, args.robots)
    if not args.sim:
        return _run_live(args, scenario, text)
    if not args.json:
        print(
            f"swarm run: '{scenario.name}' ({len(scenario.robots)} robots, "
            f"{len(scenario.tasks)} tasks) through the in-process synchronous simulator."
        )
    result = allocate(scenario, "cbba", fleet=_planned_fleet(scenario, "run"))
    print(json.dumps(result) if args.json else "", end="\n" if args.json else "")
    if not args.json:
        _print_allocation(result)
    return 0 if result["converged"] else 1


def _print_allocation(result: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{result['algorithm']}: score {result['score']:.3f}")
    for column in ("robot", "path (service order)", "starts (s)"):
        table.add_column(column)
    for robot, path in result["paths"].items():
        starts = ", ".join(f"{result['start_times'][t]:.1f}" for t in path)
        table.add_row(robot, " -> ".join(path) or "-", starts or "-")
    console = Console()
    console.print(table)
    unassigned = [t for t, r in result["assignment"].items() if r is None]
    if "rounds" in result:
        console.print(
            f"rounds {result['rounds']}  messages {result['messages']}  bytes {result['bytes']}  "
            f"converged {result['converged']}  wall {result['wall_s'] * 1e3:.1f} ms"
        )
    console.print(f"unassigned {', '.join(unassigned) or 'none'}")


def _seconds(value: float | None) -> str:
    """A latency for the summary line, to the millisecond ("-" when there is none)."""
    return "-" if value is None else f"{value:.3f} s"


if __name__ == "__main__":
    sys.exit(main())
