"""The ``swarm`` command: the allocation-result contract (DESIGN §5) and its errors.

Most checks run ``swarm.cli.main([...])`` in-process and read stdout/stderr
with ``capsys``.  A few run ``python -m swarm.cli`` for real, for the process
exit code and for determinism across interpreters with different hash seeds
(set and dict orders of strings change with ``PYTHONHASHSEED``).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.allocate import ALGORITHMS
from swarm.cli import main
from swarm.scenario import load

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "experiments" / "scenarios"
FLEET_COURSE = SCENARIOS / "fleet-course.toml"
WAREHOUSE = SCENARIOS / "warehouse.toml"

RESULT_KEYS = {
    "algorithm",
    "assignment",
    "paths",
    "start_times",
    "score",
    "rounds",
    "messages",
    "bytes",
    "converged",
    "wall_s",
}
CENTRAL = [a for a in ALGORITHMS if a != "cbba"]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def without_wall_time(out: str) -> str:
    """The JSON text with the one legitimately varying value blanked."""
    blanked, count = re.subn(r'"wall_s": [0-9.e+-]+', '"wall_s": 0', out)
    assert count == 1
    return blanked


def one_json_object(out: str) -> dict:
    assert out.endswith("\n") and out.count("\n") == 1, "expected exactly one line of JSON"
    result = json.loads(out)
    assert isinstance(result, dict)
    return result


def check_result(result: dict, scenario_path: Path, algorithm: str) -> None:
    """The allocation-result record, internally consistent with the scenario."""
    scenario = load(scenario_path)
    robots, tasks = [r.id for r in scenario.robots], [t.id for t in scenario.tasks]
    assert RESULT_KEYS <= set(result)
    assert result["algorithm"] == algorithm
    assert list(result["assignment"]) == tasks
    assert list(result["paths"]) == robots
    assert set(result["assignment"].values()) <= set(robots) | {None}
    for robot, path in result["paths"].items():
        assert len(path) <= scenario.bundle_limit
        assert all(result["assignment"][t] == robot for t in path)
    served = {t for t, r in result["assignment"].items() if r is not None}
    assert served == {t for path in result["paths"].values() for t in path}
    assert set(result["start_times"]) == served
    assert all(isinstance(v, float) for v in result["start_times"].values())
    assert isinstance(result["score"], float) and result["score"] >= 0
    assert all(type(result[k]) is int and result[k] >= 0 for k in ("rounds", "messages", "bytes"))
    assert result["converged"] is True
    assert isinstance(result["wall_s"], float) and result["wall_s"] >= 0


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_allocate_json_is_one_result_object(
    capsys: pytest.CaptureFixture[str], algorithm: str
) -> None:
    code, out, err = run(capsys, "allocate", str(FLEET_COURSE), "--algorithm", algorithm, "--json")
    assert (code, err) == (0, "")
    result = one_json_object(out)
    check_result(result, FLEET_COURSE, algorithm)
    if algorithm == "cbba":
        assert result["rounds"] >= 1 and result["messages"] > 0 and result["bytes"] > 0
    else:
        assert (result["rounds"], result["messages"], result["bytes"]) == (0, 0, 0)


def test_algorithm_defaults_to_cbba(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "allocate", str(FLEET_COURSE), "--json")
    assert code == 0 and one_json_object(out)["algorithm"] == "cbba"


def test_fleet_course_serves_every_task_under_cbba(capsys: pytest.CaptureFixture[str]) -> None:
    _, out, _ = run(capsys, "allocate", str(FLEET_COURSE), "--json")
    result = one_json_object(out)
    assert None not in result["assignment"].values()
    assert result["assignment"]["T003"] == "DRONE-01"  # the only robot that inspects


def test_optimal_is_at_least_as_good_as_every_other_algorithm(
    capsys: pytest.CaptureFixture[str],
) -> None:
    scores = {}
    for algorithm in ALGORITHMS:
        _, out, _ = run(capsys, "allocate", str(FLEET_COURSE), "--algorithm", algorithm, "--json")
        scores[algorithm] = one_json_object(out)["score"]
    assert all(scores["optimal"] >= s - 1e-9 for s in scores.values()), scores


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_two_runs_give_identical_json_apart_from_wall_time(
    capsys: pytest.CaptureFixture[str], algorithm: str
) -> None:
    argv = ("allocate", str(FLEET_COURSE), "--algorithm", algorithm, "--json")
    first, second = run(capsys, *argv)[1], run(capsys, *argv)[1]
    assert without_wall_time(first) == without_wall_time(second)


def test_retimed_gain_is_accepted(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "allocate", str(FLEET_COURSE), "--gain", "retimed", "--json")
    assert code == 0
    check_result(one_json_object(out), FLEET_COURSE, "cbba")


def bad_scenario(tmp_path: Path) -> Path:
    text = FLEET_COURSE.read_text(encoding="utf-8").replace("speed = 8.0", 'speed = "fast"')
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_bad_scenario_exits_2_with_one_line_naming_file_and_field(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    path = bad_scenario(tmp_path)
    code, out, err = run(capsys, "allocate", str(path), "--json")
    assert (code, out) == (2, "")
    assert err == f'swarm: {path}: robots[2].speed: expected a positive number, got "fast"\n'


@pytest.mark.parametrize(
    ("text", "tail"),
    [
        pytest.param(None, "cannot read: No such file or directory", id="missing"),
        pytest.param("[[robots]\n", "not valid TOML: ", id="invalid-toml"),
        pytest.param(
            '[scenario]\nname = "x"\n',
            "robots: expected at least one [[robots]] entry, got nothing",
            id="no-robots",
        ),
    ],
)
def test_unusable_scenario_exits_2_with_one_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, text: str | None, tail: str
) -> None:
    path = tmp_path / "s.toml"
    if text is not None:
        path.write_text(text, encoding="utf-8")
    for command in ("allocate", "run"):
        code, out, err = run(capsys, command, str(path), "--json")
        assert (code, out) == (2, "")
        assert err.startswith(f"swarm: {path}: ") and tail in err
        assert err.count("\n") == 1 and err.endswith("\n")


def first_tasks(tmp_path: Path, n: int) -> Path:
    """The warehouse with only its first ``n`` tasks."""
    head, *blocks = WAREHOUSE.read_text(encoding="utf-8").split("[[tasks]]")
    path = tmp_path / f"warehouse-{n}.toml"
    path.write_text(head + "".join("[[tasks]]" + b for b in blocks[:n]), encoding="utf-8")
    assert len(load(path).tasks) == n
    return path


@pytest.mark.parametrize("n", [11, 15])
def test_optimal_refuses_more_than_ten_tasks(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, n: int
) -> None:
    path = WAREHOUSE if n == 15 else first_tasks(tmp_path, n)
    code, out, err = run(capsys, "allocate", str(path), "--algorithm", "optimal", "--json")
    assert (code, out) == (2, "")
    assert err == (
        f"swarm: optimal: exact search is limited to 10 tasks, this scenario has {n}; "
        "use sga or hungarian\n"
    )


def test_optimal_accepts_ten_tasks(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    path = first_tasks(tmp_path, 10)
    code, out, err = run(capsys, "allocate", str(path), "--algorithm", "optimal", "--json")
    assert (code, err) == (0, "")
    check_result(one_json_object(out), path, "optimal")


def test_unknown_algorithm_is_an_argparse_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as caught:
        main(["allocate", str(FLEET_COURSE), "--algorithm", "auction"])
    assert caught.value.code == 2
    out, err = capsys.readouterr()
    assert out == "" and "invalid choice: 'auction'" in err


@pytest.mark.parametrize("path", [FLEET_COURSE, WAREHOUSE, SCENARIOS / "demo.toml"], ids=str)
def test_table_mode_prints_every_robot_id(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, path: Path
) -> None:
    monkeypatch.delenv("COLUMNS", raising=False)  # rich's default width: 80, not a terminal
    code, out, err = run(capsys, "allocate", str(path))
    assert (code, err) == (0, "")
    for robot in load(path).robots:
        assert re.search(rf"(^|\W){re.escape(robot.id)}(\W|$)", out, re.M), robot.id
    assert "cbba: score " in out and "converged True" in out
    with pytest.raises(json.JSONDecodeError):
        json.loads(out)


def test_table_mode_names_unassigned_tasks(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("COLUMNS", raising=False)
    _, out, _ = run(capsys, "allocate", str(FLEET_COURSE), "--algorithm", "greedy", "--json")
    unassigned = sorted(t for t, r in one_json_object(out)["assignment"].items() if r is None)
    _, table, _ = run(capsys, "allocate", str(FLEET_COURSE), "--algorithm", "greedy")
    assert f"unassigned {', '.join(unassigned) or 'none'}" in table


def test_run_json_uses_the_embedded_default_and_converges(
    capsys: pytest.CaptureFixture[str],
) -> None:
    code, out, err = run(capsys, "run", "--sim", "--json")
    assert (code, err) == (0, "")
    result = one_json_object(out)
    check_result(result, WAREHOUSE, "cbba")  # warehouse.toml is the default's shipped copy
    assert result["converged"] is True


def test_run_readable_says_what_it_ran(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("COLUMNS", raising=False)
    code, out, err = run(capsys, "run", "--sim")
    assert (code, err) == (0, "")
    assert out.startswith("swarm run: 'warehouse-default' (5 robots, 15 tasks)")
    for robot in ("amr-1", "amr-2", "amr-3", "drone-1", "arm-1"):
        assert robot in out


def test_run_accepts_a_scenario_file(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "run", str(FLEET_COURSE), "--sim", "--json")
    assert code == 0
    check_result(one_json_object(out), FLEET_COURSE, "cbba")


# -- the real process ---------------------------------------------------------


def swarm_process(*argv: str, hash_seed: str = "0") -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    return subprocess.run(
        [sys.executable, "-m", "swarm.cli", *argv],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )


def test_process_exit_code_is_2_for_a_bad_scenario(tmp_path: Path) -> None:
    path = bad_scenario(tmp_path)
    done = swarm_process("allocate", str(path), "--json")
    assert (done.returncode, done.stdout) == (2, "")
    assert (
        done.stderr == f'swarm: {path}: robots[2].speed: expected a positive number, got "fast"\n'
    )


def test_process_output_does_not_depend_on_the_hash_seed() -> None:
    argv = ("allocate", str(FLEET_COURSE), "--json")
    first, second = swarm_process(*argv, hash_seed="1"), swarm_process(*argv, hash_seed="2")
    assert (first.returncode, first.stderr) == (0, "")
    assert (second.returncode, second.stderr) == (0, "")
    check_result(one_json_object(first.stdout), FLEET_COURSE, "cbba")
    assert without_wall_time(first.stdout) == without_wall_time(second.stdout)


def test_the_run_summary_gives_latencies_to_the_millisecond():
    from swarm.cli import _seconds

    assert _seconds(0.12886949999999975) == "0.129 s"
    assert _seconds(None) == "-"


DURATION = "--duration: expected a positive number of seconds, got "
SIM_ONLY = "--{}: only with a live run (not --sim)"
REFUSALS = {
    "sim-seed": (
        ["sim", str(SCENARIOS / "demo.toml"), "--seed", "-1"],
        "seed: expected a whole number >= 0, got -1",
    ),
    "faults-seed": (
        ["faults", "--sim", "--seed", "-1"],
        "--seed: expected a whole number >= 0, got -1",
    ),
    "faults-workers": (
        ["faults", "--sim", "--seeds", "2", "--workers", "0"],
        "--workers: expected a positive count, got 0",
    ),
    "faults-live-plant": (
        ["faults", "--live", "--plant", "claim_without_open_check"],
        "--plant: only with --sim",
    ),
    "faults-sim-robots": (["faults", "--sim", "--robots", "3"], "--robots: only with --live"),
    "faults-live-duration": (["faults", "--live", "--duration", "0"], DURATION + "0.0"),
    "faults-live-duration-inf": (["faults", "--live", "--duration", "inf"], DURATION + "inf"),
    "run-duration-zero": (["run", "--duration", "0"], DURATION + "0.0"),
    "run-duration-inf": (["run", "--duration", "inf"], DURATION + "inf"),
    "status-run-a-file": (
        ["status", "--run", "/etc/passwd"],
        "--run /etc/passwd: not a run directory",
    ),
    "net-run-missing": (
        ["net", "heal", "--run", "/nonexistent/run"],
        "--run /nonexistent/run: not a run directory",
    ),
    "experiment-out-a-file": (
        [
            "experiment",
            str(REPO / "experiments" / "studies" / "scaling.toml"),
            "--out",
            "/etc/passwd",
        ],
        "--out: /etc/passwd: not a directory",
    ),
    "plot-out-below-a-file": (
        ["plot", str(REPO / "docs" / "data" / "scaling.csv"), "--out", "/etc/passwd/x"],
        "--out: /etc/passwd/x: cannot make the directory: Not a directory",
    ),
    "run-trace-no-dir": (
        ["run", "--trace", "/nonexistent/t.jsonl"],
        "--trace: /nonexistent/t.jsonl: directory /nonexistent does not exist",
    ),
    "run-trace-a-dir": (["run", "--trace", str(REPO)], f"--trace: {REPO}: is a directory"),
    "run-trace-under-a-file": (
        ["run", "--trace", f"{REPO}/README.md/t.jsonl"],
        f"--trace: {REPO}/README.md/t.jsonl: {REPO}/README.md is not a directory",
    ),
    "run-sim-duration": (["run", "--sim", "--duration", "5"], SIM_ONLY.format("duration")),
    "run-sim-tasks": (["run", "--sim", "--tasks", "t.json"], SIM_ONLY.format("tasks")),
    "run-sim-trace": (["run", "--sim", "--trace", "/no/dir/t.jsonl"], SIM_ONLY.format("trace")),
    "sim-trace-no-dir": (
        [
            "sim",
            str(REPO / "experiments" / "scenarios" / "demo.toml"),
            "--trace",
            "/no/dir/t.jsonl",
        ],
        "--trace: /no/dir/t.jsonl: directory /no/dir does not exist",
    ),
    "sim-trace-over-its-scenario": (
        ["sim", str(SCENARIOS / "demo.toml"), "--trace", str(SCENARIOS / "demo.toml")],
        f"--trace: {SCENARIOS / 'demo.toml'}: is the input {SCENARIOS / 'demo.toml'}; "
        "it would be overwritten",
    ),
    "run-trace-over-its-scenario": (
        ["run", str(WAREHOUSE), "--trace", str(WAREHOUSE)],
        f"--trace: {WAREHOUSE}: is the input {WAREHOUSE}; it would be overwritten",
    ),
    "faults-sim-trace-a-dir": (
        ["faults", "--sim", "--seeds", "1", "--trace", str(REPO)],
        f"--trace: {REPO}: is a directory",
    ),
    "faults-live-out-a-file": (
        ["faults", "--live", "--out", str(REPO / "README.md")],
        f"--out: {REPO / 'README.md'}: not a directory",
    ),
    "run-tasks-missing": (
        ["run", "--tasks", "/nonexistent/tasks.json"],
        "/nonexistent/tasks.json: cannot read: No such file or directory",
    ),
}
"""Command lines refused before anything runs: id -> (argv, the one line of stderr)."""


@pytest.mark.parametrize(
    ("argv", "message"), [pytest.param(*case, id=name) for name, case in REFUSALS.items()]
)
def test_a_bad_flag_exits_2_with_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], message: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert (code, out, err) == (2, "", f"swarm: {message}\n")


def test_a_missing_tasks_file_is_named_even_beside_an_old_default_trace(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """After a first ``swarm run`` its ``swarm-trace.jsonl`` stands in the directory;
    ``swarm run --tasks missing.json`` then crashed comparing the trace with the
    missing tasks file (found running the README's commands in a fresh clone)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "swarm-trace.jsonl").write_text("")
    code, out, err = run(capsys, "run", "--tasks", "/nonexistent/tasks.json")
    assert (code, out) == (2, "")
    assert err == "swarm: /nonexistent/tasks.json: cannot read: No such file or directory\n"


def warehouse_with(tmp_path: Path, old: str, new: str) -> Path:
    """The warehouse with one position line replaced."""
    text = WAREHOUSE.read_text(encoding="utf-8")
    assert text.count(old) == 1
    path = tmp_path / "moved.toml"
    path.write_text(text.replace(old, new), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("scenario", "field"),
    [
        pytest.param(SCENARIOS / "lossy-partition.toml", "robots[0] (r0).position", id="sim-only"),
        pytest.param(SCENARIOS / "demo.toml", "robots[0] (r0).position", id="demo"),
        pytest.param(
            ("position = [30.4, 11.1]", "position = [11.0, 12.0]"),
            "tasks[0] (t00).position",
            id="task-in-a-rack",
        ),
        pytest.param(
            ("docks = [[1.0, 1.0], [39.0, 1.0]]", "docks = [[1.0, 1.0], [27.0, 9.0]]"),
            "world.docks[1]",
            id="dock-in-a-rack",
        ),
        pytest.param(
            ("position = [38.0, 2.0]", "position = [2.5, 2.0]"),
            "robots[1] (amr-2).position",
            id="robots-overlapping",
        ),
    ],
)
def test_a_live_run_the_floor_cannot_hold_is_refused_before_anything_starts(
    tmp_path: Path, scenario: Path | tuple[str, str], field: str
) -> None:
    """Robots standing on or beyond the walls, a task or dock inside an obstacle, two
    robots inside each other: the world process would fail at once and leave the
    agents waiting, robots would never reach the task or the dock, or pymunk would
    fling the two apart.  Refused in one line,
    exit 2, with no run directory made and no process started -- for swarm run and
    for the live campaign."""
    path = warehouse_with(tmp_path, *scenario) if isinstance(scenario, tuple) else scenario
    runs = tmp_path / "runs"
    runs.mkdir()
    env = {**os.environ, "TMPDIR": str(runs), "SWARM_HOME": str(tmp_path / "home")}
    for argv in (["run", str(path)], ["faults", "--live", "--scenario", str(path)]):
        done = subprocess.run(
            [sys.executable, "-m", "swarm.cli", *argv, "--out", str(tmp_path / "out")]
            if argv[0] == "faults"
            else [sys.executable, "-m", "swarm.cli", *argv],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
            check=False,
        )
        assert done.returncode == 2, done.stderr
        assert done.stdout == ""
        assert done.stderr.count("\n") == 1
        assert f"{field}: " in done.stderr
        assert any(why in done.stderr for why in ("off the floor", "inside obstacle", "overlaps"))
        assert list(runs.iterdir()) == []


def agent_config(tmp_path: Path, lines: str = "", r0: str = "tcp://127.0.0.1:17300") -> Path:
    """An agent config (``swarm.standalone``) for demo.toml's three robots."""
    others = "".join(f'r{n} = "tcp://127.0.0.1:{17300 + n}"\n' for n in (1, 2))
    ends = f'r0 = "{r0}"\n{others}'
    path = tmp_path / "agents.toml"
    scenario = SCENARIOS / "demo.toml"
    path.write_text(f'scenario = "{scenario}"\n{lines}\n[endpoints]\n{ends}', encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("lines", "message"),
    [
        pytest.param(
            "start_at = 1765620000000.0",
            "start_at: 1765620000000 is 20414972 days from now (at most 7); "
            "expected Unix seconds, not milliseconds",
            id="milliseconds",
        ),
        pytest.param(
            "start_at = 1.0\nduration_s = 60",
            "start_at: a run from 1970-01-01 00:00:01 UTC for duration_s 60 ended ",
            id="long-past",
        ),
    ],
)
def test_swarm_agent_refuses_a_start_too_far_or_already_over(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    lines: str,
    message: str,
) -> None:
    monkeypatch.setattr("time.time", lambda: 1766400000.0)  # 2026-12-22 10:40 UTC
    path = agent_config(tmp_path, lines)
    code, out, err = run(capsys, "agent", "--id", "r0", "--config", str(path))
    assert (code, out) == (2, "")
    assert err.startswith(f"swarm: {path}: {message}") and err.count("\n") == 1, err
    assert not (tmp_path / "swarm-agents").exists(), "refused before the run directory"


@pytest.mark.parametrize(
    ("endpoint", "tail"),
    [
        pytest.param(
            "tcp://127.0.0.1:99999",
            'expected tcp://HOST:PORT with a port from 1 to 65535, got "tcp://127.0.0.1:99999"',
            id="port-out-of-range",
        ),
        pytest.param(
            "tcp://10.99.0.1:17101",
            "cannot bind tcp://10.99.0.1:17101: Cannot assign requested address",
            id="not-this-host",
        ),
        pytest.param(
            "tcp://nonexistent.invalid:17101",
            "cannot bind tcp://nonexistent.invalid:17101: No such device",
            id="no-such-host",
        ),
        pytest.param(None, "Address already in use", id="port-in-use"),
    ],
)
def test_swarm_agent_refuses_an_endpoint_it_cannot_bind(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, endpoint: str | None, tail: str
) -> None:
    """Exit 2 with one line naming the config, the robot's endpoint and the reason --
    an impossible port at load, a bind the system refuses when the agent starts."""
    import socket

    taken = socket.socket()
    taken.bind(("127.0.0.1", 0))
    taken.listen()
    try:
        busy = f"tcp://127.0.0.1:{taken.getsockname()[1]}"
        path = agent_config(tmp_path, r0=endpoint or busy)
        code, out, err = run(capsys, "agent", "--id", "r0", "--config", str(path))
    finally:
        taken.close()
    assert (code, out) == (2, "")
    lines = err.splitlines()
    assert (
        lines[0].startswith("swarm agent r0: run directory ") or endpoint == "tcp://127.0.0.1:99999"
    )
    assert lines[-1].startswith(f"swarm: {path}: endpoints.r0: ") and lines[-1].endswith(tail)
    assert len(lines) <= 2, err


def pick(tid: str, x: float, arrival: float) -> dict:
    return {"id": tid, "position": [x, 5], "skill": "pick", "arrival_s": arrival}


@pytest.mark.parametrize(
    ("entries", "tail"),
    [
        pytest.param(
            [pick("early", 5, 2), pick("late", 6, 100), pick("bad", 500, 1)],
            "tasks[2].position: (500.0, 5.0) is off the floor",
            id="off-the-floor",
        ),
        pytest.param(
            [pick("early", 5, 2), {**pick("heavy", 5, 1), "skill": "weld"}],
            "tasks[1]: no robot has skill 'weld'",
            id="no-capable-robot",
        ),
        pytest.param(
            [pick("twice", 5, 2), pick("twice", 6, 3)],
            "tasks[1].id: 'twice' is already a task of this swarm",
            id="duplicate-id",
        ),
        pytest.param(
            [{**pick("odd", 5, 2), "colour": "red"}], "tasks[0].colour: unknown key", id="field"
        ),
    ],
)
def test_run_tasks_are_checked_before_anything_starts_naming_the_files_index(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, entries: list, tail: str
) -> None:
    """As ``swarm submit`` would refuse them, each at its arrival; mid-run such a
    refusal was only in the trace, numbered within its batch."""
    path = tmp_path / "tasks.json"
    path.write_text(json.dumps(entries), encoding="utf-8")
    code, out, err = run(capsys, "run", "--duration", "8", "--tasks", str(path))
    assert (code, out) == (2, "")
    assert err.startswith(f"swarm: {path}: {tail}") and err.count("\n") == 1, err


SUBCOMMANDS = (
    "allocate sim faults run agent status net kill pause resume estop submit experiment plot "
    "check".split()
)


@pytest.mark.parametrize("argv", [[], *([name] for name in SUBCOMMANDS)])
def test_help_is_plain_text_for_every_subcommand(capsys, argv):
    """``--help`` is read in a terminal: no reStructuredText markup from docstrings."""
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--help"])
    out = capsys.readouterr().out
    assert stop.value.code == 0 and out.startswith("usage: swarm")
    assert "``" not in out, out


def test_allocate_and_sim_price_travel_along_the_floors_roadmap(capsys):
    """On a floor with racks, ``swarm allocate`` and ``swarm sim`` plan with the routes
    the robots drive (``roadmap_fleet``), as the live agents bid -- not with straight
    lines through the racks, which differ here by metres."""
    import numpy as np

    from consensus.allocation import Allocation
    from experiments.baselines import sga
    from netsim.sim import SimConfig
    from swarm.simulate import simulator
    from swarm.world import roadmap_fleet

    scenario = load(WAREHOUSE)
    fleet, straight = roadmap_fleet(scenario), scenario.fleet()
    assert np.nanmax(np.abs(fleet.robot_task_distance - straight.robot_task_distance)) > 1.0
    code, out, _ = run(capsys, "allocate", str(WAREHOUSE), "--algorithm", "sga", "--json")
    result = one_json_object(out)
    want = Allocation.from_paths(fleet, sga(fleet, scenario.bundle_limit))
    assert code == 0 and result["paths"] == {r: list(p) for r, p in want.paths.items()}
    assert result["score"] == pytest.approx(want.score)
    config = SimConfig(until=1.0)
    priced = simulator(scenario, seed=1, config=config).fleet.robot_task_distance
    assert np.array_equal(priced, fleet.robot_task_distance)
    bare = simulator(scenario, seed=1, config=config, floor=False).fleet.robot_task_distance
    assert np.array_equal(bare, straight.robot_task_distance)


def test_travel_is_straight_only_where_straight_lines_are_the_routes_robots_drive():
    """No obstacles and every point clear of the walls' margin: straight lines, bit for
    bit.  A robot in the margin band steps out of it first, as it drives live
    (``Roadmap.path``), so its travel is the roadmap's even on an empty floor."""
    import numpy as np

    from swarm.scenario import loads
    from swarm.world import Roadmap, roadmap_fleet

    def scenario(x: float):
        return loads(
            "[scenario]\nname = 'band'\nseed = 1\nduration_s = 30.0\n"
            "[world]\nsize = [10.0, 10.0]\n"
            f"[[robots]]\nid = 'r0'\nposition = [{x}, 2.0]\nspeed = 1.0\nskills = ['pick']\n"
            "[[tasks]]\nid = 't0'\nposition = [5.0, 8.0]\nskill = 'pick'\nvalue = 100.0\n"
        )

    clear = scenario(2.0)
    assert np.array_equal(
        roadmap_fleet(clear).robot_task_distance, clear.fleet().robot_task_distance
    )
    band = scenario(0.45)
    roadmap = Roadmap(band.world)
    assert not roadmap.free((0.45, 2.0))
    priced = roadmap_fleet(band).robot_task_distance
    assert np.array_equal(priced, roadmap.distances([(0.45, 2.0)], [(5.0, 8.0)]))
    assert priced[0, 0] > band.fleet().robot_task_distance[0, 0] + 0.01
    course = load(FLEET_COURSE)  # no [world] table: an open plane offline, as ever
    assert not course.floor_given and band.floor_given
    assert np.array_equal(
        roadmap_fleet(course).robot_task_distance, course.fleet().robot_task_distance
    )
    on_floor = roadmap_fleet(course, Roadmap(course.world))  # live: the default floor
    assert not np.array_equal(on_floor.robot_task_distance, course.fleet().robot_task_distance)


def test_allocate_says_which_robots_and_tasks_the_floor_leaves_without_a_route(capsys, tmp_path):
    """A task inside an inflated rack, a robot inside one: the plan leaves them out
    (unassigned, nothing planned), and ``swarm allocate``, ``swarm run --sim`` and
    ``swarm sim`` say so on stderr (``swarm sim``'s summary lists them too, as
    ``unreachable``).  The shipped warehouse and the embedded default get no note."""
    text = WAREHOUSE.read_text()
    assert "position = [30.4, 11.1]" in text and "position = [2.0, 2.0]" in text
    racked = tmp_path / "racked.toml"
    racked.write_text(
        text.replace("position = [30.4, 11.1]", "position = [11.0, 11.1]").replace(
            "position = [2.0, 2.0]", "position = [27.0, 12.0]"
        )
    )
    code, out, err = run(capsys, "allocate", str(racked), "--algorithm", "sga", "--json")
    result = one_json_object(out)
    assert code == 0 and RESULT_KEYS <= set(result)
    assert result["assignment"]["t00"] is None and result["paths"]["amr-1"] == []
    assert "t00: no robot able to do it can reach it" in err
    assert "amr-1 can reach none of the" in err and err.count("\n") == 2
    code, out, err = run(capsys, "run", str(racked), "--sim", "--json")
    assert one_json_object(out)["assignment"]["t00"] is None
    assert "swarm run: note: t00: no robot able to do it can reach it on this floor" in err
    assert "swarm run: note: amr-1 can reach none of the" in err and err.count("\n") == 2
    code, out, err = run(capsys, "sim", str(racked), "--until", "5", "--json")
    summary = one_json_object(out)
    assert summary["assignment"]["t00"] is None and len(summary["unreachable"]) == 2
    assert "swarm sim: note: t00: no robot able to do it can reach it on this floor" in err
    for command in (
        ("allocate", str(WAREHOUSE), "--json"),
        ("run", "--sim", "--json"),
        ("sim", str(WAREHOUSE), "--until", "5", "--json"),
    ):
        code, out, err = run(capsys, *command)
        assert code == 0 and err == ""
