"""The scenario file contract (DESIGN §5, ``swarm.scenario``), row by row.

Bad files: each row writes a small scenario to disk, loads it, and expects the
exact one-line ``ScenarioError`` naming the file, the field and what was
expected (``FILE: robots[3].speed: expected a positive number, got "fast"``).
Good files: every shipped scenario loads; the documented mappings (priority ->
value, deadline -> window) and defaults hold; file order is kept; ``graph()``
builds each topology over robot indices in file order.

Documents are written as TOML text, as the other programs that produce them
would; ``doc()`` assembles one from per-table ``{key: TOML literal}`` dicts so
that a row changes exactly one thing in an otherwise valid file.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources
from pathlib import Path

import networkx as nx
import pytest

from consensus.async_cbba import AsyncConfig
from consensus.errors import UsageError
from consensus.fleet import PRIORITY_VALUE
from netsim.links import LinkModel
from swarm.scenario import (
    MAX_STREAM_TASKS,
    STREAM_ID,
    Scenario,
    ScenarioError,
    load,
    loads,
    stream_id,
)
from tests.fleets import TWO_ROBOTS

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "experiments" / "scenarios").glob("*.toml"))

Table = dict[str, str | None]
"""A TOML table as {key: TOML literal}; None removes the key."""

ROBOT: Table = {"id": '"r0"', "position": "[0.0, 0.0]", "speed": "1.0", "skills": '["lift"]'}
TASK: Table = {"id": '"t0"', "position": "[3.0, 4.0]", "skill": '"lift"'}


def robot(n: int = 0, **changes: str | None) -> Table:
    return {**ROBOT, "id": f'"r{n}"', **changes}


def task(n: int = 0, **changes: str | None) -> Table:
    return {**TASK, "id": f'"t{n}"', **changes}


def _body(table: Table) -> str:
    return "".join(f"{k} = {v}\n" for k, v in table.items() if v is not None)


def doc(
    robots: list[Table] | None = None,
    tasks: list[Table] | None = None,
    top: str = "",
    **sections: Table,
) -> str:
    """A scenario document: ``top`` lines, then [section]s, [[robots]], [[tasks]]."""
    robots = [robot(0), robot(1)] if robots is None else robots
    tasks = [task(0)] if tasks is None else tasks
    parts = [top]
    parts += [f"[{name}]\n{_body(t)}" for name, t in sections.items()]
    parts += [f"[[robots]]\n{_body(r)}" for r in robots]
    parts += [f"[[tasks]]\n{_body(t)}" for t in tasks]
    return "\n".join(parts)


def load_text(tmp_path: Path, text: str) -> Scenario:
    path = tmp_path / "scenario.toml"
    path.write_text(text, encoding="utf-8")
    return load(path)


def error_of(tmp_path: Path, text: str) -> str:
    with pytest.raises(ScenarioError) as caught:
        load_text(tmp_path, text)
    return str(caught.value)


ROBOT_KEYS = "available_at, battery, id, kind, max_payload, position, skills, speed"
TASK_KEYS = (
    "arrival_s, deadline, discount, duration, id, payload, position, priority, skill, value, window"
)
NETWORK_KEYS = (
    "bandwidth_kbps, burst, corrupt, duplicate, edges, jitter_ms, latency_ms, links, loss, "
    "range_m, reorder, reorder_delay_ms, topology"
)
TOPOLOGY_WORDS = "one of full | line | ring | grid | range | edges"

BAD = [
    # -- unknown keys, at every level below the top (the top is an xfail below)
    pytest.param(
        doc(scenario={"name": '"x"', "colour": '"red"'}),
        "scenario.colour: unknown key (expected one of duration_s, name, seed, task_rate_per_s)",
        id="unknown-scenario-key",
    ),
    pytest.param(
        doc(allocation={"limit": "2"}),
        "allocation.limit: unknown key (expected one of bundle_limit, failure_timeout_s)",
        id="unknown-allocation-key",
    ),
    pytest.param(
        doc(world={"height": "3.0"}),
        "world.height: unknown key (expected one of docks, obstacles, robot_radius, size)",
        id="unknown-world-key",
    ),
    pytest.param(
        doc(network={"latency": "5"}),
        f"network.latency: unknown key (expected one of {NETWORK_KEYS})",
        id="unknown-network-key",
    ),
    pytest.param(
        doc([robot(0), robot(1, colour='"red"')]),
        f"robots[1].colour: unknown key (expected one of {ROBOT_KEYS})",
        id="unknown-robot-key",
    ),
    pytest.param(
        doc(tasks=[task(0, reward="5.0")]),
        f"tasks[0].reward: unknown key (expected one of {TASK_KEYS})",
        id="unknown-task-key",
    ),
    # -- tables of the wrong shape
    pytest.param(
        doc(top="scenario = 5"), "scenario: expected a table, got 5", id="scenario-not-table"
    ),
    pytest.param(
        doc(top='world = "big"'), 'world: expected a table, got "big"', id="world-not-table"
    ),
    pytest.param(
        doc(top='network = "full"'), 'network: expected a table, got "full"', id="network-not-table"
    ),
    pytest.param(
        doc(robots=[], top="robots = 5"),
        "robots: expected an array of tables ([[robots]]), got 5",
        id="robots-not-array",
    ),
    pytest.param(
        doc(tasks=[], top="tasks = [1, 2]"),
        "tasks: expected an array of tables ([[tasks]]), got [1, 2]",
        id="tasks-not-tables",
    ),
    pytest.param(
        doc(top="faults = 1"),
        "faults: expected an array of tables ([[faults]]), got 1",
        id="faults-not-array",
    ),
    pytest.param(
        doc(robots=[]),
        "robots: expected at least one [[robots]] entry, got nothing",
        id="no-robots",
    ),
    # -- [scenario] and [allocation]
    pytest.param(
        doc(scenario={"name": "5"}), "scenario.name: expected a string, got 5", id="name-int"
    ),
    pytest.param(
        doc(scenario={"name": '""'}),
        'scenario.name: expected a non-empty string, got ""',
        id="name-empty",
    ),
    pytest.param(
        doc(scenario={"seed": '"x"'}),
        'scenario.seed: expected an integer >= 0, got "x"',
        id="seed-str",
    ),
    pytest.param(
        doc(scenario={"seed": "-1"}),
        "scenario.seed: expected an integer >= 0, got -1",
        id="seed-neg",
    ),
    pytest.param(
        doc(scenario={"seed": "1.5"}),
        "scenario.seed: expected an integer >= 0, got 1.5",
        id="seed-float",
    ),
    pytest.param(
        doc(scenario={"duration_s": "0"}),
        "scenario.duration_s: expected a positive number, got 0",
        id="duration_s-zero",
    ),
    pytest.param(
        doc(scenario={"task_rate_per_s": "-0.5"}),
        "scenario.task_rate_per_s: expected a number >= 0, got -0.5",
        id="task_rate-neg",
    ),
    pytest.param(
        doc(scenario={"duration_s": "inf"}),
        "scenario.duration_s: expected a positive number, got Infinity",
        id="duration_s-inf",
    ),
    pytest.param(
        doc(scenario={"duration_s": "nan"}),
        "scenario.duration_s: expected a positive number, got NaN",
        id="duration_s-nan",
    ),
    pytest.param(
        doc(scenario={"task_rate_per_s": "nan"}),
        "scenario.task_rate_per_s: expected a number >= 0, got NaN",
        id="task_rate-nan",
    ),
    pytest.param(
        doc(scenario={"task_rate_per_s": "1e7", "duration_s": "0.5"}),
        "scenario.task_rate_per_s: expected a stream of at most 500 tasks over the 0.5 s run "
        "(a rate <= 1e+03), got 10000000.0",
        id="task_rate-beyond-the-tables",
    ),
    pytest.param(
        doc(scenario={"task_rate_per_s": "16.7"}),
        "scenario.task_rate_per_s: expected a stream of at most 500 tasks over the 30 s run "
        "(a rate <= 16.7), got 16.7",
        id="task_rate-just-beyond-the-tables",
    ),
    pytest.param(
        doc(allocation={"bundle_limit": "0"}),
        "allocation.bundle_limit: expected an integer >= 1, got 0",
        id="bundle_limit-zero",
    ),
    pytest.param(
        doc(allocation={"bundle_limit": "true"}),
        "allocation.bundle_limit: expected an integer >= 1, got true",
        id="bundle_limit-bool",
    ),
    # -- [[robots]]
    pytest.param(
        doc([robot(0), robot(1), robot(2), robot(3, speed='"fast"')]),
        'robots[3].speed: expected a positive number, got "fast"',
        id="speed-str-docstring-example",
    ),
    pytest.param(
        doc([robot(0, speed="0")]),
        "robots[0].speed: expected a positive number, got 0",
        id="speed-0",
    ),
    pytest.param(
        doc([robot(0, speed="-1.5")]),
        "robots[0].speed: expected a positive number, got -1.5",
        id="speed-neg",
    ),
    pytest.param(
        doc([robot(0, speed="inf")]),
        "robots[0].speed: expected a positive number, got Infinity",
        id="speed-inf",
    ),
    pytest.param(
        doc([robot(0, speed="nan")]),
        "robots[0].speed: expected a positive number, got NaN",
        id="speed-nan",
    ),
    pytest.param(
        doc([robot(0, speed=None)]),
        "robots[0].speed: expected a positive number, got nothing",
        id="speed-missing",
    ),
    pytest.param(
        doc([robot(0, id=None)]),
        "robots[0].id: expected a string, got nothing",
        id="robot-id-missing",
    ),
    pytest.param(
        doc([robot(0, id="7")]), "robots[0].id: expected a string, got 7", id="robot-id-int"
    ),
    pytest.param(
        doc([robot(0, id='""')]),
        'robots[0].id: expected a non-empty string, got ""',
        id="robot-id-empty",
    ),
    pytest.param(
        doc([robot(0), robot(1, id='"amr/1"')]),
        'robots[1].id: expected a name usable as a file name (no "/" or NUL), got "amr/1"',
        id="robot-id-slash",
    ),
    pytest.param(
        doc([robot(0, id='"a\\u0000b"')]),
        'robots[0].id: expected a name usable as a file name (no "/" or NUL), got "a\\u0000b"',
        id="robot-id-nul",
    ),
    pytest.param(
        doc([robot(0, id='".."')]),
        'robots[0].id: expected a name usable as a file name (not starting with "."), got ".."',
        id="robot-id-dotdot",
    ),
    pytest.param(
        doc([robot(0, id='"."')]),
        'robots[0].id: expected a name usable as a file name (not starting with "."), got "."',
        id="robot-id-dot",
    ),
    pytest.param(
        doc([robot(0), robot(1, id='".r0"')]),
        'robots[1].id: expected a name usable as a file name (not starting with "."), got ".r0"',
        id="robot-id-hidden-temp-name",
    ),
    pytest.param(
        doc([robot(0, id=f'"{"é" * 101}"')]),
        "robots[0].id: expected a name usable as a file name (at most 200 bytes in UTF-8), "
        'got "' + "\\u00e9" * 101 + '"',
        id="robot-id-too-long",
    ),
    pytest.param(
        doc([robot(0), robot(1, id='"world"')]),
        "robots[1].id: expected a name the run does not use for itself "
        '(not world, world-pub, world-cmd, launcher), got "world"',
        id="robot-id-world",
    ),
    pytest.param(
        doc([robot(0, id='"launcher"')]),
        "robots[0].id: expected a name the run does not use for itself "
        '(not world, world-pub, world-cmd, launcher), got "launcher"',
        id="robot-id-launcher",
    ),
    pytest.param(
        doc([robot(0), robot(1), robot(0)]),
        'robots[2].id: expected an id not used before, got "r0"',
        id="robot-id-duplicate",
    ),
    pytest.param(
        doc([robot(0, position="[1.0]")]),
        "robots[0].position: expected a point [x, y] of two numbers, got [1.0]",
        id="position-short",
    ),
    pytest.param(
        doc([robot(0, position='"dock"')]),
        'robots[0].position: expected a point [x, y] of two numbers, got "dock"',
        id="position-str",
    ),
    pytest.param(
        doc([robot(0, position="[nan, 0.0]")]),
        "robots[0].position: expected a point [x, y] of two numbers, got [NaN, 0.0]",
        id="position-nan",
    ),
    pytest.param(
        doc([robot(0, position="[1e308, 0.0]")]),
        "robots[0].position: expected a point [x, y] within 1e+06 m on each axis, "
        "got [1e+308, 0.0]",
        id="position-beyond-any-floor",
    ),
    pytest.param(
        doc(tasks=[task(0, value="1e308")]),
        "tasks[0].value: expected a positive number <= 1e+09, got 1e+308",
        id="value-beyond-a-sum",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[1e308, 1.7e308]")]),
        "tasks[0].window: expected times of at most 1e+09 s (or inf), got [1e+308, 1.7e+308]",
        id="window-beyond-a-sum",
    ),
    pytest.param(
        doc(tasks=[task(0, duration="1e308")]),
        "tasks[0].duration: expected a number from 0 to 1e+09, got 1e+308",
        id="duration-beyond-a-sum",
    ),
    pytest.param(
        doc(tasks=[task(0, deadline="1e300")]),
        "tasks[0].deadline: expected times of at most 1e+09 s (or inf), got 1e+300",
        id="deadline-beyond-a-sum",
    ),
    pytest.param(
        doc([robot(0, position="[true, 0.0]")]),
        "robots[0].position: expected a point [x, y] of two numbers, got [true, 0.0]",
        id="position-bool",
    ),
    pytest.param(
        doc([robot(0, skills='"lift"')]),
        'robots[0].skills: expected an array of strings, got "lift"',
        id="skills-str",
    ),
    pytest.param(
        doc([robot(0, skills='["lift", 3]')]),
        'robots[0].skills: expected an array of strings, got ["lift", 3]',
        id="skills-mixed",
    ),
    pytest.param(
        doc([robot(0, skills='[""]')]),
        'robots[0].skills: expected an array of strings, got [""]',
        id="skills-empty-name",
    ),
    pytest.param(
        doc([robot(0, skills=None)]),
        "robots[0].skills: expected an array of strings, got nothing",
        id="skills-missing",
    ),
    pytest.param(
        doc([robot(0, available_at="-1.0")]),
        "robots[0].available_at: expected a number from 0 to 1e+09, got -1.0",
        id="available_at-neg",
    ),
    pytest.param(
        doc([robot(0, max_payload="-5")]),
        "robots[0].max_payload: expected a number >= 0, got -5",
        id="max_payload-neg",
    ),
    pytest.param(
        doc([robot(0, battery="100.5")]),
        "robots[0].battery: expected a number from 0 to 100, got 100.5",
        id="battery-over",
    ),
    pytest.param(
        doc([robot(0, battery="-1")]),
        "robots[0].battery: expected a number from 0 to 100, got -1",
        id="battery-under",
    ),
    pytest.param(
        doc([robot(0, battery="inf")]),
        "robots[0].battery: expected a number from 0 to 100, got Infinity",
        id="battery-inf",
    ),
    pytest.param(
        doc([robot(0, battery='"full"')]),
        'robots[0].battery: expected a number from 0 to 100, got "full"',
        id="battery-str",
    ),
    pytest.param(
        doc([robot(0, battery="true")]),
        "robots[0].battery: expected a number from 0 to 100, got true",
        id="battery-bool",
    ),
    pytest.param(
        doc([robot(0, kind="5")]),
        "robots[0].kind: expected one of amr | arm | drone, got 5",
        id="kind-int",
    ),
    pytest.param(
        doc([robot(0), robot(1, kind='"dron"')]),
        'robots[1].kind: expected one of amr | arm | drone, got "dron"',
        id="kind-unknown",
    ),
    # -- [[tasks]]
    pytest.param(
        doc(tasks=[task(0, id=None)]),
        "tasks[0].id: expected a string, got nothing",
        id="task-id-missing",
    ),
    pytest.param(
        doc(tasks=[task(0), task(1), task(1)]),
        'tasks[2].id: expected an id not used before, got "t1"',
        id="task-id-duplicate",
    ),
    pytest.param(
        doc(tasks=[task(0), task(1, id='"s001"')], scenario={"task_rate_per_s": "0.3"}),
        "tasks[1].id: expected an id outside the task stream's s000, s001, ... "
        '(scenario.task_rate_per_s > 0), got "s001"',
        id="task-id-of-the-stream",
    ),
    pytest.param(
        doc(tasks=[task(0, skill=None)]),
        "tasks[0].skill: expected a string, got nothing",
        id="skill-missing",
    ),
    pytest.param(
        doc(tasks=[task(0, skill='["lift"]')]),
        'tasks[0].skill: expected a string, got ["lift"]',
        id="skill-array",
    ),
    pytest.param(
        doc(tasks=[task(0, position=None)]),
        "tasks[0].position: expected a point [x, y] of two numbers, got nothing",
        id="task-position-missing",
    ),
    pytest.param(
        doc(tasks=[task(0, value="0")]),
        "tasks[0].value: expected a positive number <= 1e+09, got 0",
        id="value-zero",
    ),
    pytest.param(
        doc(tasks=[task(0, value='"high"')]),
        'tasks[0].value: expected a positive number <= 1e+09, got "high"',
        id="value-str",
    ),
    pytest.param(
        doc(tasks=[task(0, discount="-0.1")]),
        "tasks[0].discount: expected a number >= 0, got -0.1",
        id="discount-neg",
    ),
    pytest.param(
        doc(tasks=[task(0, duration="-1")]),
        "tasks[0].duration: expected a number from 0 to 1e+09, got -1",
        id="duration-neg",
    ),
    pytest.param(
        doc(tasks=[task(0, payload="-2.5")]),
        "tasks[0].payload: expected a number >= 0, got -2.5",
        id="payload-neg",
    ),
    pytest.param(
        doc(tasks=[task(0, arrival_s="-3")]),
        "tasks[0].arrival_s: expected a number from 0 to 1e+09, got -3",
        id="arrival-neg",
    ),
    pytest.param(
        doc(tasks=[task(0, priority="0")]),
        "tasks[0].priority: expected an integer from 1 to 5, got 0",
        id="priority-0",
    ),
    pytest.param(
        doc(tasks=[task(0, priority="6")]),
        "tasks[0].priority: expected an integer from 1 to 5, got 6",
        id="priority-6",
    ),
    pytest.param(
        doc(tasks=[task(0, priority="2.5")]),
        "tasks[0].priority: expected an integer from 1 to 5, got 2.5",
        id="priority-float",
    ),
    pytest.param(
        doc(tasks=[task(0, priority='"high"')]),
        'tasks[0].priority: expected an integer from 1 to 5, got "high"',
        id="priority-str",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[5.0, 1.0]")]),
        "tasks[0].window: expected [earliest, latest] with earliest <= latest, got [5.0, 1.0]",
        id="window-reversed",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[1.0]")]),
        "tasks[0].window: expected [earliest, latest] with earliest <= latest, got [1.0]",
        id="window-short",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[1.0, 2.0, 3.0]")]),
        "tasks[0].window: expected [earliest, latest] with earliest <= latest, got [1.0, 2.0, 3.0]",
        id="window-long",
    ),
    pytest.param(
        doc(tasks=[task(0, window='"soon"')]),
        'tasks[0].window: expected [earliest, latest] with earliest <= latest, got "soon"',
        id="window-str",
    ),
    pytest.param(
        doc(tasks=[task(0, window='[1.0, "later"]')]),
        'tasks[0].window: expected [earliest, latest] with earliest <= latest, got [1.0, "later"]',
        id="window-mixed",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[inf, inf]")]),
        "tasks[0].window: expected [earliest, latest] with earliest <= latest, "
        "got [Infinity, Infinity]",
        id="window-earliest-inf",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[0.0, nan]")]),
        "tasks[0].window: expected [earliest, latest] with earliest <= latest, got [0.0, NaN]",
        id="window-latest-nan",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[0.0, 10.0]", arrival_s="50.0")]),
        "tasks[0].window: expected [earliest, latest] with latest >= arrival_s (50), "
        "got [0.0, 10.0]",
        id="window-closes-before-arrival",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[-100, -50]")]),
        "tasks[0].window: expected [earliest, latest] with 0 <= earliest <= latest, "
        "got [-100, -50]",
        id="window-negative",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[-5.0, 10.0]")]),
        "tasks[0].window: expected [earliest, latest] with 0 <= earliest <= latest, "
        "got [-5.0, 10.0]",
        id="window-starts-negative",
    ),
    pytest.param(
        doc(tasks=[task(0, window="[0.0, 9.0]", deadline="9.0")]),
        "tasks[0].deadline: give either window or deadline, not both",
        id="window-and-deadline",
    ),
    pytest.param(
        doc(tasks=[task(0, arrival_s="2.0", duration="3.0", deadline="4.0")]),
        "tasks[0].deadline: expected a number >= 5, got 4.0",
        id="deadline-before-arrival-plus-duration",
    ),
    pytest.param(
        doc(tasks=[task(0, deadline='"noon"')]),
        'tasks[0].deadline: expected a number >= 0, got "noon"',
        id="deadline-str",
    ),
    # -- [network]
    pytest.param(
        doc(network={"topology": '"star"'}),
        f'network.topology: expected {TOPOLOGY_WORDS}, got "star"',
        id="topology-unknown",
    ),
    pytest.param(
        doc(network={"topology": "3"}),
        f"network.topology: expected {TOPOLOGY_WORDS}, got 3",
        id="topology-int",
    ),
    pytest.param(
        doc(network={"topology": '"range"'}),
        "network.range_m: expected a positive number, got nothing",
        id="range-without-range_m",
    ),
    pytest.param(
        doc(network={"topology": '"range"', "range_m": "0"}),
        "network.range_m: expected a positive number, got 0",
        id="range_m-zero",
    ),
    pytest.param(
        doc(network={"range_m": '"far"'}),
        'network.range_m: expected a positive number, got "far"',
        id="range_m-str-any-topology",
    ),
    pytest.param(
        doc(network={"topology": '"edges"', "edges": '[["r0", "r1"], ["r1", "ghost"]]'}),
        'network.edges[1]: expected ids of robots in [[robots]], got ["r1", "ghost"]',
        id="edge-unknown-robot",
    ),
    pytest.param(
        doc(network={"topology": '"edges"', "edges": '"r0-r1"'}),
        'network.edges: expected an array of ["robot", "robot"] pairs, got "r0-r1"',
        id="edges-str",
    ),
    pytest.param(
        doc(network={"topology": '"edges"', "edges": '[["r0"]]'}),
        'network.edges[0]: expected a pair ["robot", "robot"], got ["r0"]',
        id="edge-single",
    ),
    pytest.param(
        doc(network={"topology": '"edges"', "edges": '[["r0", 1]]'}),
        'network.edges[0]: expected a pair ["robot", "robot"], got ["r0", 1]',
        id="edge-int",
    ),
    # -- [world]
    pytest.param(
        doc(world={"size": "[0.0, 5.0]"}),
        "world.size: expected a positive [width, height], got [0.0, 5.0]",
        id="size-zero",
    ),
    pytest.param(
        doc(world={"size": '"big"'}),
        'world.size: expected a point [x, y] of two numbers, got "big"',
        id="size-str",
    ),
    pytest.param(
        doc(world={"obstacles": "5"}),
        "world.obstacles: expected an array of polygons, got 5",
        id="obstacles-int",
    ),
    pytest.param(
        doc(world={"obstacles": "[[[20.0, 5.0], [21.0, 6.0], [22.0, 7.0]]]"}),
        "world.obstacles[0]: expected a simple polygon with positive area, "
        "got [[20.0, 5.0], [21.0, 6.0], [22.0, 7.0]]",
        id="obstacle-collinear",
    ),
    pytest.param(
        doc(world={"obstacles": "[[[1, 1], [2, 1], [2, 2]], [[0, 0], [2, 2], [2, 0], [0, 2]]]"}),
        "world.obstacles[1]: expected a simple polygon with positive area, "
        "got [[0, 0], [2, 2], [2, 0], [0, 2]]",
        id="obstacle-self-crossing",
    ),
    pytest.param(
        doc(world={"obstacles": "[[[0, 0], [2, 0], [1, 0], [1, 1]]]"}),
        "world.obstacles[0]: expected a simple polygon with positive area, "
        "got [[0, 0], [2, 0], [1, 0], [1, 1]]",
        id="obstacle-spike",
    ),
    pytest.param(
        doc(world={"docks": "[[1.0]]"}),
        "world.docks: expected an array of points [x, y], got [[1.0]]",
        id="docks-bad-point",
    ),
    pytest.param(
        doc(world={"robot_radius": "0"}),
        "world.robot_radius: expected a positive number, got 0",
        id="robot_radius-zero",
    ),
    pytest.param(
        doc(allocation={"failure_timeout_s": '"long"'}),
        'allocation.failure_timeout_s: expected a positive number, got "long"',
        id="failure_timeout-str",
    ),
    pytest.param(
        doc(allocation={"failure_timeout_s": "0.5"}),
        "allocation.failure_timeout_s: expected more than the rebroadcast period (0.5 s), got 0.5",
        id="failure_timeout-within-a-period",
    ),
]


@pytest.mark.parametrize(("text", "expected"), BAD)
def test_bad_file_is_refused_with_file_field_and_expectation(
    tmp_path: Path, text: str, expected: str
) -> None:
    message = error_of(tmp_path, text)
    assert message == f"{tmp_path / 'scenario.toml'}: {expected}"
    assert "\n" not in message


def test_scenario_error_is_a_usage_error_so_the_cli_reports_it(tmp_path: Path) -> None:
    with pytest.raises(UsageError):
        load_text(tmp_path, doc(robots=[]))


def test_loads_names_the_given_source() -> None:
    with pytest.raises(ScenarioError) as caught:
        loads(doc([robot(0, speed='"fast"')]), "inline.toml")
    assert (
        str(caught.value) == 'inline.toml: robots[0].speed: expected a positive number, got "fast"'
    )


@pytest.mark.parametrize(
    "text",
    [
        pytest.param("[scenario\nname = 1\n", id="unclosed-header"),
        pytest.param("x = [\n", id="unclosed-array"),
        pytest.param('[[robots]]\nid = "r0"\nid = "r1"\n', id="duplicate-key"),
        pytest.param("speed = fast\n", id="bare-word"),
    ],
)
def test_invalid_toml_is_one_line_naming_the_file(tmp_path: Path, text: str) -> None:
    message = error_of(tmp_path, text)
    assert message.startswith(f"{tmp_path / 'scenario.toml'}: not valid TOML: ")
    assert "\n" not in message


def test_non_utf8_file_is_invalid_toml_not_a_crash(tmp_path: Path) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(doc(scenario={"name": '"caf\xe9"'}).encode("latin-1"))
    with pytest.raises(ScenarioError) as caught:
        load(path)
    assert str(caught.value).startswith(f"{path}: not valid TOML: ")


def test_missing_file_says_it_cannot_be_read(tmp_path: Path) -> None:
    path = tmp_path / "absent.toml"
    with pytest.raises(ScenarioError) as caught:
        load(path)
    assert str(caught.value) == f"{path}: cannot read: No such file or directory"


def test_directory_cannot_be_read(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as caught:
        load(tmp_path)
    assert str(caught.value) == f"{tmp_path}: cannot read: Is a directory"


# -- known bugs: strict xfails, so a fix shows up as XPASS --------------------


def test_unknown_top_level_key_is_named_without_a_leading_dot(tmp_path: Path) -> None:
    message = error_of(tmp_path, doc(top="bogus = 1"))
    assert message == (
        f"{tmp_path / 'scenario.toml'}: bogus: unknown key (expected one of allocation, faults, "
        "network, robots, scenario, tasks, world)"
    )


def test_unknown_top_level_key_is_refused(tmp_path: Path) -> None:
    message = error_of(tmp_path, doc(top="bogus = 1"))
    assert "bogus: unknown key (expected one of allocation, faults, network" in message


def test_bad_obstacle_polygon_names_the_obstacle(tmp_path: Path) -> None:
    message = error_of(tmp_path, doc(world={"obstacles": "[[1.0, 2.0]]"}))
    assert message == (
        f"{tmp_path / 'scenario.toml'}: world.obstacles[0]: expected an array of points [x, y], "
        "got [1.0, 2.0]"
    )


def test_bad_obstacle_polygon_is_refused(tmp_path: Path) -> None:
    message = error_of(tmp_path, doc(world={"obstacles": "[[1.0, 2.0]]"}))
    assert "world.obstacles[0]" in message and "got [1.0, 2.0]" in message


@pytest.mark.parametrize(
    "obstacle",
    [
        "[[8, 2], [12, 2], [12, 8], [8, 8], [8, 7], [11, 7], [11, 3], [8, 3]]",  # concave U
        "[[2, 2], [2, 1], [1, 1]]",  # clockwise
        "[[0, 0], [4, 0], [4, 4], [2, 0.001], [0, 4]]",  # a deep notch
    ],
    ids=["concave", "clockwise", "notch"],
)
def test_simple_obstacles_load(tmp_path: Path, obstacle: str) -> None:
    text = doc(world={"obstacles": f"[{obstacle}]"}, tasks=[task(0, position="[30.0, 15.0]")])
    assert len(load_text(tmp_path, text).world.obstacles) == 1


def test_bad_world_size_is_shown_as_written(tmp_path: Path) -> None:
    message = error_of(tmp_path, doc(world={"size": "[0, 5]"}))
    assert message.endswith("world.size: expected a positive [width, height], got [0, 5]")


@pytest.mark.parametrize(
    ("text", "field"),
    [
        pytest.param(doc(tasks=[task(0, duration="inf")]), "tasks[0].duration", id="duration"),
        pytest.param(doc(tasks=[task(0, arrival_s="inf")]), "tasks[0].arrival_s", id="arrival_s"),
        pytest.param(doc(tasks=[task(0, discount="inf")]), "tasks[0].discount", id="discount"),
        pytest.param(
            doc(scenario={"task_rate_per_s": "inf"}), "scenario.task_rate_per_s", id="task_rate"
        ),
    ],
)
def test_infinite_quantities_are_refused(tmp_path: Path, text: str, field: str) -> None:
    error = error_of(tmp_path, text)
    assert f": {field}: expected a number" in error and error.endswith("got Infinity")


def test_deadline_mapping_never_yields_a_nan_window(tmp_path: Path) -> None:
    text = doc(tasks=[task(0, duration="inf", deadline="inf")])
    try:
        loaded = load_text(tmp_path, text)
    except ScenarioError:
        return
    assert not math.isnan(loaded.tasks[0].latest)


def test_deadline_exactly_at_arrival_plus_duration_is_accepted(tmp_path: Path) -> None:
    text = doc(tasks=[task(0, arrival_s="0.1", duration="0.2", deadline="0.3")])
    loaded = load_text(tmp_path, text)
    assert loaded.tasks[0].earliest == 0.1
    assert loaded.tasks[0].latest == pytest.approx(0.1)


def test_zero_slack_deadline_does_not_break_the_window(tmp_path: Path) -> None:
    text = doc(tasks=[task(0, arrival_s="55.1", duration="17.22", deadline="72.32")])
    loaded = load_text(tmp_path, text)
    assert loaded.tasks[0].earliest == 55.1
    assert loaded.tasks[0].latest == pytest.approx(55.1)


# -- good files ---------------------------------------------------------------


def test_the_examples_ship() -> None:
    assert {p.name for p in SHIPPED} >= {"demo.toml", "fleet-course.toml", "warehouse.toml"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_scenario_loads(path: Path) -> None:
    scenario = load(path)
    assert scenario.source == str(path)
    raw = tomllib.loads(path.read_text(encoding="utf-8"))
    assert [r.id for r in scenario.robots] == [r["id"] for r in raw["robots"]]
    assert [t.id for t in scenario.tasks] == [t["id"] for t in raw.get("tasks", [])]
    assert scenario.fleet().n_tasks == len(scenario.tasks)
    graph = scenario.graph()
    assert sorted(graph.nodes) == list(range(len(scenario.robots)))
    assert nx.is_connected(graph)


def test_embedded_default_loads_and_matches_the_shipped_copy() -> None:
    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    embedded = loads(text, "<embedded default>")
    shipped = load(REPO / "experiments" / "scenarios" / "warehouse.toml")
    assert embedded.source == "<embedded default>"
    assert (len(embedded.robots), len(embedded.tasks)) == (5, 15)
    assert dataclasses.replace(shipped, source=embedded.source) == embedded


def test_fleet_course_maps_priority_and_deadline_as_documented() -> None:
    path = REPO / "experiments" / "scenarios" / "fleet-course.toml"
    raw = {t["id"]: t for t in tomllib.loads(path.read_text(encoding="utf-8"))["tasks"]}
    for loaded in load(path).tasks:
        written = raw[loaded.id]
        assert "value" not in written and "window" not in written
        assert loaded.value == 20.0 * written["priority"]
        assert (loaded.earliest, loaded.latest) == (0.0, written["deadline"] - written["duration"])


@pytest.mark.parametrize("priority", [1, 2, 3, 4, 5])
def test_value_defaults_to_twenty_times_priority(tmp_path: Path, priority: int) -> None:
    loaded = load_text(tmp_path, doc(tasks=[task(0, priority=str(priority))])).tasks[0]
    assert PRIORITY_VALUE == 20.0
    assert (loaded.value, loaded.priority) == (20.0 * priority, priority)


def test_explicit_value_wins_over_priority(tmp_path: Path) -> None:
    loaded = load_text(tmp_path, doc(tasks=[task(0, priority="5", value="7.5")])).tasks[0]
    assert (loaded.value, loaded.priority) == (7.5, 5)


@pytest.mark.parametrize(
    ("fields", "window"),
    [
        pytest.param({"deadline": "40.0", "duration": "5.0"}, (0.0, 35.0), id="deadline"),
        pytest.param(
            {"arrival_s": "10.0", "deadline": "40.0", "duration": "5.0"},
            (10.0, 35.0),
            id="deadline-after-arrival",
        ),
        pytest.param(
            {"arrival_s": "10.0", "deadline": "15.0", "duration": "5.0"},
            (10.0, 10.0),
            id="deadline-no-slack",
        ),
        pytest.param({"arrival_s": "4.0", "deadline": "inf"}, (4.0, math.inf), id="deadline-inf"),
        pytest.param({"arrival_s": "4.0"}, (4.0, math.inf), id="neither"),
        pytest.param({"window": "[2.0, 8.0]", "arrival_s": "1.0"}, (2.0, 8.0), id="window"),
        pytest.param({"window": "[2.0, inf]"}, (2.0, math.inf), id="window-open"),
        pytest.param({"window": "[3, 3]"}, (3.0, 3.0), id="window-point-ints"),
        pytest.param(
            {"window": "[0.0, 50.0]", "arrival_s": "50.0"}, (0.0, 50.0), id="window-ends-at-arrival"
        ),
        pytest.param(
            {"window": "[0.0, inf]", "arrival_s": "50.0"}, (0.0, math.inf), id="window-open-late"
        ),
    ],
)
def test_start_window_mapping(
    tmp_path: Path, fields: dict[str, str], window: tuple[float, float]
) -> None:
    loaded = load_text(tmp_path, doc(tasks=[task(0, **fields)])).tasks[0]
    assert (loaded.earliest, loaded.latest) == window


def test_defaults(tmp_path: Path) -> None:
    scenario = load_text(tmp_path, doc([robot(0)], [task(0)]))
    (r,), (t,) = scenario.robots, scenario.tasks
    assert (r.available_at, r.battery, r.max_payload) == (0.0, 100.0, math.inf)
    assert (r.position, r.speed, r.skills) == ((0.0, 0.0), 1.0, frozenset({"lift"}))
    assert (t.discount, t.duration, t.payload, t.priority, t.arrival) == (0.0, 0.0, 0.0, 3, 0.0)
    assert (t.value, t.earliest, t.latest) == (60.0, 0.0, math.inf)
    assert (scenario.name, scenario.seed, scenario.duration_s) == ("scenario", 0, 30.0)
    assert (scenario.task_rate_per_s, scenario.bundle_limit) == (0.0, 3)
    assert scenario.failure_timeout_s is None
    assert scenario.network.topology == "full"
    assert (scenario.network.range_m, scenario.network.edges) == (None, ())
    assert scenario.network.link == LinkModel() and dict(scenario.network.overrides) == {}
    assert scenario.world.size == (40.0, 25.0) and scenario.world.robot_radius == 0.4
    assert (scenario.world.obstacles, scenario.world.docks) == ((), ())
    assert scenario.faults.faults == ()


def test_a_scenario_may_have_no_tasks(tmp_path: Path) -> None:
    assert load_text(tmp_path, doc(tasks=[])).tasks == ()


def test_written_values_are_read(tmp_path: Path) -> None:
    text = doc(
        [robot(0, available_at="2", battery="55.5", max_payload="12", kind='"amr"')],
        [task(0, payload="3", discount="0.25", duration="4", arrival_s="1")],
        scenario={"name": '"s"', "seed": "9", "duration_s": "12", "task_rate_per_s": "0.5"},
        allocation={"bundle_limit": "2", "failure_timeout_s": "20"},
        world={
            "size": "[10, 20]",
            "obstacles": "[[[1, 1], [2, 1], [2, 2]]]",
            "docks": "[[0.5, 0.5]]",
            "robot_radius": "0.25",
        },
        network={"latency_ms": "5", "loss": "0.1"},
    )
    s = load_text(tmp_path, text)
    (r,), (t,) = s.robots, s.tasks
    assert (r.available_at, r.battery, r.max_payload) == (2.0, 55.5, 12.0)
    assert (t.payload, t.discount, t.duration, t.arrival, t.earliest) == (3.0, 0.25, 4.0, 1.0, 1.0)
    assert (s.name, s.seed, s.duration_s, s.task_rate_per_s, s.bundle_limit) == (
        "s",
        9,
        12.0,
        0.5,
        2,
    )
    assert s.failure_timeout_s == 20.0
    assert s.world.size == (10.0, 20.0) and s.world.robot_radius == 0.25
    assert s.world.obstacles == (((1.0, 1.0), (2.0, 1.0), (2.0, 2.0)),)
    assert s.world.docks == ((0.5, 0.5),)
    assert s.network.link == LinkModel.from_config({"latency_ms": 5, "loss": 0.1})
    assert s.network.link.loss == 0.1 and s.network.link.latency.mean_ms == 5.0


def test_robot_kinds_are_kept_by_id_for_the_robots_that_name_one(tmp_path: Path) -> None:
    text = doc([robot(0, kind='"drone"'), robot(1), robot(2, kind='"arm"')])
    assert load_text(tmp_path, text).kinds == {"r0": "drone", "r2": "arm"}
    assert load_text(tmp_path, doc([robot(0)])).kinds == {}


@pytest.mark.parametrize(
    "robot_id", ["röbot-1", "機械-7", "amr-1~1", "a.b", "x" * 200, "world-2", "trace"]
)
def test_robot_ids_that_are_file_names_are_accepted(tmp_path: Path, robot_id: str) -> None:
    text = doc([robot(0, id=f'"{robot_id}"')])
    assert load_text(tmp_path, text).robots[0].id == robot_id


def test_swarm_run_refuses_a_robot_id_with_a_slash_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from swarm.cli import main

    path = tmp_path / "scenario.toml"
    path.write_text(doc([robot(0), robot(1, id='"amr/1"')]), encoding="utf-8")
    assert main(["run", "--sim", str(path)]) == 2  # --sim: nothing is started either way
    assert capsys.readouterr().err == (
        f"swarm: {path}: robots[1].id: expected a name usable as a file name "
        '(no "/" or NUL), got "amr/1"\n'
    )


def test_task_ids_name_no_file_and_are_free(tmp_path: Path) -> None:
    tasks = [task(0, id='"bay/3"'), task(1, id='".."'), task(2, id='"world"')]
    assert [t.id for t in load_text(tmp_path, doc(tasks=tasks)).tasks] == ["bay/3", "..", "world"]


def test_max_payload_may_be_written_as_inf(tmp_path: Path) -> None:
    assert load_text(tmp_path, doc([robot(0, max_payload="inf")])).robots[0].max_payload == math.inf


def test_faults_are_passed_through_in_order(tmp_path: Path) -> None:
    text = doc() + '\n[[faults]]\nat = 5.0\nkind = "crash"\nrobot = "r1"\n'
    text += '\n[[faults]]\nat = 1.0\nkind = "heal"\n'
    faults = load_text(tmp_path, text).faults
    assert [(f.at, f.kind, f.robot) for f in faults.faults] == [
        (1.0, "heal", None),
        (5.0, "crash", "r1"),
    ]


def test_file_order_of_robots_and_tasks_is_kept(tmp_path: Path) -> None:
    robots = [robot(0, id=f'"{n}"') for n in ("zeta", "alpha", "mid", "beta")]
    tasks = [task(0, id=f'"{n}"') for n in ("t9", "t1", "t5")]
    scenario = load_text(tmp_path, doc(robots, tasks))
    assert [r.id for r in scenario.robots] == ["zeta", "alpha", "mid", "beta"]
    assert [t.id for t in scenario.tasks] == ["t9", "t1", "t5"]
    fleet = scenario.fleet()
    assert [r.id for r in fleet.robots] == ["zeta", "alpha", "mid", "beta"]
    assert [t.id for t in fleet.tasks] == ["t9", "t1", "t5"]


# -- graph(): robot indices in file order --------------------------------------

NAMES = ("d", "b", "e", "a", "c")
"""Robot ids deliberately not in sorted order: indices must follow the file."""


def graph_of(
    tmp_path: Path, n: int, network: Table, positions: list[str] | None = None
) -> nx.Graph:
    positions = positions or [f"[{i}.0, 0.0]" for i in range(n)]
    robots = [robot(0, id=f'"{NAMES[i]}"', position=positions[i]) for i in range(n)]
    return load_text(tmp_path, doc(robots, network=network)).graph()


def edges(graph: nx.Graph) -> set[frozenset[int]]:
    return {frozenset(e) for e in graph.edges}


@pytest.mark.parametrize(
    ("n", "network", "expected"),
    [
        pytest.param(4, {}, {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)}, id="default-full"),
        pytest.param(
            4, {"topology": '"full"'}, {(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)}, id="full"
        ),
        pytest.param(5, {"topology": '"line"'}, {(0, 1), (1, 2), (2, 3), (3, 4)}, id="line"),
        pytest.param(
            5, {"topology": '"ring"'}, {(0, 1), (1, 2), (2, 3), (3, 4), (4, 0)}, id="ring"
        ),
        pytest.param(2, {"topology": '"ring"'}, {(0, 1)}, id="ring-of-two"),
        pytest.param(1, {"topology": '"line"'}, set(), id="line-of-one"),
        pytest.param(4, {"topology": '"grid"'}, {(0, 1), (2, 3), (0, 2), (1, 3)}, id="grid-2x2"),
        pytest.param(
            5, {"topology": '"grid"'}, {(0, 1), (1, 2), (3, 4), (0, 3), (1, 4)}, id="grid-3-cols"
        ),
        pytest.param(
            4,
            {"topology": '"edges"', "edges": '[["a", "d"], ["e", "b"]]'},
            {(3, 0), (2, 1)},
            id="edges-by-id",
        ),
        pytest.param(3, {"topology": '"edges"'}, set(), id="edges-none"),
    ],
)
def test_graph_builds_each_topology_in_file_order(
    tmp_path: Path, n: int, network: Table, expected: set[tuple[int, int]]
) -> None:
    graph = graph_of(tmp_path, n, network)
    assert sorted(graph.nodes) == list(range(n))
    assert edges(graph) == {frozenset(e) for e in expected}


def test_range_graph_links_robots_within_range_m_inclusive(tmp_path: Path) -> None:
    positions = ["[0.0, 0.0]", "[3.0, 4.0]", "[100.0, 0.0]", "[3.0, 9.01]"]
    network = {"topology": '"range"', "range_m": "5.0"}
    graph = graph_of(tmp_path, 4, network, positions)
    assert edges(graph) == {frozenset({0, 1})}  # 0-1 is exactly 5 m; 1-3 is 5.01 m
    scenario = load_text(tmp_path, doc([robot(0), robot(1)], network=network))
    assert scenario.network.range_m == 5.0


def test_edges_are_kept_by_id_whatever_the_topology(tmp_path: Path) -> None:
    scenario = load_text(
        tmp_path, doc(network={"topology": '"line"', "edges": '[["r1", "r0"]]', "range_m": "2"})
    )
    assert scenario.network.edges == (("r1", "r0"),)
    assert scenario.network.range_m == 2.0
    assert edges(scenario.graph()) == {frozenset({0, 1})}


def test_the_poisson_stream_copies_listed_kinds_at_exponential_gaps() -> None:
    shipped = load(REPO / "experiments" / "scenarios" / "warehouse.toml")
    assert shipped.task_rate_per_s == 0.3 and len(shipped.tasks) == 15, "allocate: listed only"
    long = dataclasses.replace(shipped, duration_s=1600.0).streamed()
    stream = long.tasks[15:]
    assert [t.id for t in stream[:3]] == ["s000", "s001", "s002"]
    arrivals = [t.arrival for t in stream]
    assert arrivals == sorted(arrivals) and 0 < arrivals[0] and arrivals[-1] < 1600.0
    gaps = [b - a for a, b in zip([0.0, *arrivals], arrivals)]
    assert len(stream) == pytest.approx(0.3 * 1600, rel=0.1)
    assert sum(gaps) / len(gaps) == pytest.approx(1 / 0.3, rel=0.1)
    kinds = {t.id: t for t in shipped.tasks}
    for t in stream[:50]:
        kind = next(k for k in kinds.values() if k.position == t.position and k.skill == t.skill)
        assert (t.value, t.duration, t.payload) == (kind.value, kind.duration, kind.payload)
        assert t.earliest - t.arrival == pytest.approx(kind.earliest - kind.arrival)
    assert dataclasses.replace(shipped, duration_s=1600.0).streamed() == long, "seeded"
    other = dataclasses.replace(shipped, duration_s=1600.0, seed=43).streamed()
    assert [t.arrival for t in other.tasks[15:25]] != arrivals[:10]
    assert shipped.streamed(0.0).tasks == shipped.tasks
    still = dataclasses.replace(shipped, task_rate_per_s=0.0)
    assert still.streamed() is still


STREAM_CLASH = (
    "[scenario]\ntask_rate_per_s = 0.3\n"
    + TWO_ROBOTS
    + '[[tasks]]\nid = "s001"\nposition = [12.0, 10.0]\nskill = "pick"\n'
)


@pytest.mark.parametrize("until", [[], ["--until", "2"]], ids=["horizon", "until-2"])
def test_swarm_sim_refuses_a_listed_stream_id_naming_file_and_task_whatever_the_horizon(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], until: list[str]
) -> None:
    from swarm.cli import main

    path = tmp_path / "m.toml"
    path.write_text(STREAM_CLASH, encoding="utf-8")
    assert main(["sim", str(path), *until]) == 2
    assert capsys.readouterr().err == (
        f"swarm: {path}: tasks[1].id: expected an id outside the task stream's s000, s001, "
        '... (scenario.task_rate_per_s > 0), got "s001"\n'
    )


def test_stream_ids_are_free_without_a_stream_and_the_stream_keeps_to_its_own() -> None:
    still = loads(STREAM_CLASH.replace("task_rate_per_s = 0.3", "task_rate_per_s = 0.0"))
    assert [t.id for t in still.tasks] == ["t0", "s001"]
    assert all(STREAM_ID.fullmatch(stream_id(n)) for n in (0, 7, 999, 1000, 123456))
    assert not any(STREAM_ID.fullmatch(i) for i in ("t0", "s", "s01a", "S001", "s-1", "x001"))


def test_a_stream_as_wide_as_the_cap_is_drawn_and_a_longer_horizon_refused() -> None:
    text = doc(scenario={"task_rate_per_s": "50", "duration_s": "10"})
    scenario = loads(text, "cap.toml")  # 50 / s over 10 s: 500 expected, the cap
    assert len(scenario.streamed().tasks) == pytest.approx(1 + MAX_STREAM_TASKS, rel=0.1)
    with pytest.raises(ScenarioError) as caught:
        scenario.streamed(10.1)  # a horizon asked for by a run (swarm sim --until)
    assert str(caught.value) == (
        "cap.toml: scenario.task_rate_per_s: expected a stream of at most 500 tasks over "
        "the 10.1 s run (a rate <= 49.5), got 50.0"
    )


def test_a_stream_without_tasks_to_copy_is_refused(tmp_path: Path) -> None:
    text = doc([robot(0)], [], scenario={"task_rate_per_s": "0.5"})
    with pytest.raises(ScenarioError, match="task_rate_per_s: a stream needs"):
        load_text(tmp_path, text)


def agent_cbba(scenario: Scenario) -> AsyncConfig:
    """The live agents' CBBA for ``scenario``, on its own graph (as ``Agent`` builds it)."""
    from swarm.agent import cbba_config

    return cbba_config(scenario, scenario.graph())


def test_live_agents_take_the_failure_timeout_the_scenario_sets(tmp_path: Path) -> None:
    from swarm.agent import REPAIR_FANOUT

    default = agent_cbba(load_text(tmp_path, doc([robot(0)])))
    assert default == AsyncConfig(repair_fanout=REPAIR_FANOUT)
    chosen = agent_cbba(
        load_text(tmp_path, doc([robot(0)], allocation={"failure_timeout_s": "20"}))
    )
    assert (chosen.failure_timeout_s, chosen.repair_fanout) == (20.0, REPAIR_FANOUT)


def test_live_agents_hold_off_longer_on_a_mesh_beyond_twenty_robots(tmp_path: Path) -> None:
    base = AsyncConfig().holdoff_s
    twenty = doc([robot(n) for n in range(20)])
    assert agent_cbba(load_text(tmp_path, twenty)).holdoff_s == base
    forty = doc([robot(n) for n in range(39)])
    assert agent_cbba(load_text(tmp_path, forty)).holdoff_s == pytest.approx(2 * base)
    line = doc([robot(n) for n in range(39)], network={"topology": '"line"'})
    assert agent_cbba(load_text(tmp_path, line)).holdoff_s == base


def test_live_agents_narrow_relayed_changes_on_a_full_mesh_only(tmp_path: Path) -> None:
    mesh = doc([robot(n) for n in range(6)])
    assert agent_cbba(load_text(tmp_path, mesh)).narrow_relays
    line = doc([robot(n) for n in range(6)], network={"topology": '"line"'})
    assert not agent_cbba(load_text(tmp_path, line)).narrow_relays
    assert not agent_cbba(load_text(tmp_path, doc([robot(0)]))).narrow_relays
