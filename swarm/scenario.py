"""Scenario files (TOML): the contract other programs write, read into core objects.

Tables and keys (DESIGN §5, the foundation issue): ``[scenario]`` name, seed,
duration_s, task_rate_per_s; ``[allocation]`` bundle_limit, failure_timeout_s; ``[world]`` size,
obstacles, docks, robot_radius; ``[network]`` topology, range_m, edges and the
link model keys of ``netsim.links``; ``[[robots]]``; ``[[tasks]]``;
``[[faults]]``.  Unknown keys, wrong types, missing or duplicate ids and edges
naming unknown robots are refused with ``ScenarioError``, whose message is one
line: ``FILE: robots[3].speed: expected a positive number, got "fast"``.

Robot kinds: ``kind`` names the robot's battery model on the live floor
(``ROBOT_KINDS``; ``swarm.world.DRAIN_PER_M`` per metre driven) and is kept in
``Scenario.kinds`` (robot id -> kind), not in ``consensus.fleet.Robot``: the
allocator never reads it.  A robot without one drains at the default (amr)
rate.  A kind the floor has no model for is refused, not drained at the
default rate: a typo (``"dron"``) would silently halve a drone's drain, just
as an unknown key would be a silently ignored setting.

Robot ids name files: a live run keeps ``DIR/<id>.log``, ``trace/<id>.jsonl``,
``status/<id>.json``, ``wal/<id>/`` and ``endpoints/<id>`` (``swarm.launch``,
``swarm.agent``), so an id must be one file name on its own
(``robot_id_problem``): no ``/`` or NUL, not starting with ``.`` (that is
``.``, ``..`` and the run's half-written ``.<name>`` files, which a robot
``.r1`` would overwrite), at most ``MAX_ID_BYTES``, and none of the names the
run gives its own processes (``RESERVED_ROBOT_IDS``).  Any other Unicode is
fine.  Task ids name no file (submissions are numbered), so they are free.

Obstacles: each is a simple polygon with positive area, as the floor builds it
(``convex_pieces``: pymunk's convex decomposition, the pieces ``swarm.world``
makes its static shapes of).  A zero-area outline (collinear corners) or a
spike decomposes into a degenerate piece whose pymunk queries block the whole
line through it, and a self-crossing one into its hull, so both are refused
at load, naming the obstacle, not found later as a task "inside" it far away.

Mappings (documented in ``consensus.fleet``): a task without ``value`` is
worth ``PRIORITY_VALUE * priority``; a task with ``deadline`` (finish by, in
seconds) instead of ``window`` gets ``[arrival_s, deadline - duration]``; a
task with neither may start any time after ``arrival_s``.

Task stream: with ``task_rate_per_s`` > 0 the listed tasks are also the
stations and kinds of a Poisson stream over ``[0, duration_s)``: arrivals
have exponential gaps of mean ``1 / task_rate_per_s``, each arrival copies a
listed task drawn uniformly (position, skill, value, discount, duration,
payload, priority; its window moves with the arrival) under the id
``s000``, ``s001``... (``stream_id``).  A scenario with a stream reserves
those ids: a listed task's id may not be ``s`` followed by digits
(``STREAM_ID``), refused at load whatever the horizon.  Refusing keeps a
stream id the same arrival under every file (``s007`` is always the eighth),
where renumbering around the listed ids would make it depend on them.  The
draw is seeded by the scenario's ``seed``, so the launcher and every robot
see the same stream.  Runs in time take it
(``Scenario.streamed``: the live swarm, ``swarm sim``); a one-shot
allocation (``swarm allocate``) allocates the listed tasks.

Stream size: a stream expected to hold more than ``MAX_STREAM_TASKS`` tasks
(``task_rate_per_s`` times ``duration_s`` at load, times the horizon a run
asks ``streamed`` for) is refused before it is drawn.  Every robot's CBBA
tables are as wide as the catalogue (listed tasks, the stream, submission
slots): a table costs about 10 bytes a column on the wire and is gossiped on
every change, Table 1 runs over every column of every table received, the
fleet's task-to-task arrays grow with the square of the width, and a live
agent computes the catalogue's roadmap distances before it starts (measured
on the default floor: about 1.5 s at 500 tasks, 5 s at 1,000 -- the visibility
checks, ``swarm.world.Roadmap.distances``).  500 is
twenty times the default run's catalogue; ``1e7`` per second used to draw
five million tasks for half a second, and hang.
"""

from __future__ import annotations

import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
import pymunk.autogeometry

from consensus.async_cbba import AsyncConfig
from consensus.errors import UsageError
from consensus.fleet import PRIORITY_VALUE, Fleet, Robot, Task
from netsim.faults import FaultSchedule
from netsim.links import LINK_KEYS as MODEL_KEYS
from netsim.links import LinkModel, parse_overrides
from netsim.topology import TOPOLOGIES, build_graph
from swarm import schema as s

STREAM_SALT = 0x5EED
"""Keeps the stream's draws apart from anything else seeded by the scenario seed."""
MAX_VALUE = 1e9
"""Largest task ``value``: a fleet's score is a sum of values, and two of 1e308
summed to inf (``"score": Infinity`` in the JSON summaries)."""
MAX_TIME_S = 1e9
"""Largest time a scenario may give (about 32 years): ``arrival_s``, ``duration``,
``available_at``, and each end of a ``window`` or a ``deadline`` (a window may stay
open, ``inf``).  ``window = [1e308, 1.7e308]`` or ``duration = 1e308`` overflowed
when the scoring added travel to them (numpy's overflow warning, start times of
1e308)."""
MAX_STREAM_TASKS = 500
"""Most tasks a stream may be expected to hold (rate x horizon; module doc)."""
STREAM_ID = re.compile(r"s[0-9]+")
"""Ids the stream may give (``stream_id``), so no listed task of a streaming scenario may."""
TOP_LEVEL = {"scenario", "allocation", "world", "network", "robots", "tasks", "faults"}
SCENARIO_KEYS = {"name", "seed", "duration_s", "task_rate_per_s"}
ALLOCATION_KEYS = {"bundle_limit", "failure_timeout_s"}
WORLD_KEYS = {"size", "obstacles", "docks", "robot_radius"}
TOPOLOGY_KEYS = {"topology", "range_m", "edges"}
LINK_KEYS = set(MODEL_KEYS) | {"links"}
ROBOT_KEYS = {"id", "position", "speed", "skills", "available_at", "max_payload", "battery", "kind"}
TASK_KEYS = {
    "id",
    "position",
    "skill",
    "value",
    "discount",
    "window",
    "deadline",
    "duration",
    "payload",
    "priority",
    "arrival_s",
}


ROBOT_KINDS = ("amr", "arm", "drone")
"""Robot kinds with a battery model on the floor (``swarm.world.DRAIN_PER_M``)."""


RESERVED_ROBOT_IDS = ("world", "world-pub", "world-cmd", "launcher")
"""Run-directory names of the world process (``world.log``, ``trace/world.jsonl``,
``endpoints/world-pub``, ``world-cmd``) and of the launcher (``trace/launcher.jsonl``)."""
MAX_ID_BYTES = 200
"""A robot id's UTF-8 length: a file name holds 255 bytes, less ``.<id>.json``'s 6."""


class ScenarioError(UsageError):
    """A scenario file that breaks the contract; the message names file and field."""


@dataclass(frozen=True)
class World:
    size: tuple[float, float] = (40.0, 25.0)
    obstacles: tuple[tuple[tuple[float, float], ...], ...] = ()
    docks: tuple[tuple[float, float], ...] = ()
    robot_radius: float = 0.4


@dataclass(frozen=True)
class Network:
    topology: str = "full"
    range_m: float | None = None
    edges: tuple[tuple[str, str], ...] = ()
    link: LinkModel = field(default_factory=LinkModel)
    """The default model of every directed link (``netsim.links``)."""
    overrides: Mapping[tuple[str, str], LinkModel] = field(default_factory=dict)
    """Per directed link, from ``[[network.links]]``."""


@dataclass(frozen=True)
class Scenario:
    name: str
    seed: int
    duration_s: float
    task_rate_per_s: float
    bundle_limit: int
    robots: tuple[Robot, ...]
    tasks: tuple[Task, ...]
    world: World
    network: Network
    faults: FaultSchedule
    source: str = "<scenario>"
    failure_timeout_s: float | None = None
    """CBBA's failure detector (``AsyncConfig.failure_timeout_s``) as the file sets it;
    None: the runner's default (``swarm sim`` sizes it for the graph:
    ``netsim.topology.failure_timeout_for``)."""
    kinds: Mapping[str, str] = field(default_factory=dict)
    """Robot id -> ``kind``, for the robots that name one (module doc)."""
    floor_given: bool = True
    """Did the file describe its floor (a ``[world]`` table)?  Without one, a live run
    uses the default floor; offline planning an open plane (``roadmap_fleet``)."""

    def fleet(self) -> Fleet:
        return Fleet(self.robots, self.tasks)

    def streamed(self, until: float | None = None) -> Scenario:
        """This scenario with its Poisson task stream over ``[0, until)`` appended
        (default: ``duration_s``; module doc)."""
        if self.task_rate_per_s <= 0:
            return self
        end = self.duration_s if until is None else until
        try:
            _stream_fits(self.task_rate_per_s, end)
        except UsageError as exc:
            raise ScenarioError(f"{self.source}: {exc}") from None
        stream = poisson_stream(self.tasks, self.task_rate_per_s, end, self.seed)
        tasks = (*self.tasks, *stream)
        _unique(tasks, "tasks")
        return replace(self, tasks=tasks)

    def graph(self) -> nx.Graph:
        index = {r.id: i for i, r in enumerate(self.robots)}
        return build_graph(
            self.network.topology,
            [r.position for r in self.robots],
            range_m=self.network.range_m,
            edges=[(index[a], index[b]) for a, b in self.network.edges],
        )


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file; ScenarioError names the file and field."""
    return parse(s.read_toml(path, ScenarioError), str(path))


def loads(text: str, source: str = "<scenario>") -> Scenario:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    return parse(raw, source)


def parse(raw: Mapping[str, Any], source: str = "<scenario>") -> Scenario:
    """Validate a decoded TOML document."""
    try:
        return _parse(raw, source)
    except ScenarioError:
        raise
    except UsageError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _parse(raw: Mapping[str, Any], source: str) -> Scenario:
    s.closed(raw, TOP_LEVEL, "")
    head = s.table(raw, "scenario", "")
    s.closed(head, SCENARIO_KEYS, "scenario")
    alloc = s.table(raw, "allocation", "")
    s.closed(alloc, ALLOCATION_KEYS, "allocation")
    robots, kinds = _roster(s.tables(raw, "robots"))
    if not robots:
        raise UsageError("robots: expected at least one [[robots]] entry, got nothing")
    _unique(robots, "robots")
    tasks = tuple(_task(t, f"tasks[{n}]") for n, t in enumerate(s.tables(raw, "tasks")))
    _unique(tasks, "tasks")
    seed = s.integer(head, "seed", "scenario", 0, minimum=0)
    duration = s.number(head, "duration_s", "scenario", 30.0, positive=True)
    rate = s.number(head, "task_rate_per_s", "scenario", 0.0, minimum=0.0)
    if rate > 0 and not tasks:
        raise UsageError("scenario.task_rate_per_s: a stream needs [[tasks]] to draw from")
    if rate > 0:
        _outside_stream(tasks)
        _stream_fits(rate, duration)
    return Scenario(
        name=s.string(head, "name", "scenario", "scenario"),
        seed=seed,
        duration_s=duration,
        task_rate_per_s=rate,
        bundle_limit=s.integer(alloc, "bundle_limit", "allocation", 3, minimum=1),
        robots=robots,
        tasks=tasks,
        world=_world(s.table(raw, "world", "")),
        network=_network(s.table(raw, "network", ""), [r.id for r in robots]),
        faults=FaultSchedule.from_config(s.tables(raw, "faults"), [r.id for r in robots]),
        source=source,
        failure_timeout_s=_failure_timeout(alloc),
        kinds=kinds,
        floor_given="world" in raw,
    )


def _failure_timeout(alloc: Mapping[str, Any]) -> float | None:
    """``[allocation] failure_timeout_s``: longer than CBBA's rebroadcast period."""
    if "failure_timeout_s" not in alloc:
        return None
    timeout = s.number(alloc, "failure_timeout_s", "allocation", positive=True)
    floor = AsyncConfig().rebroadcast_s
    if timeout <= floor:
        raise UsageError(
            f"allocation.failure_timeout_s: expected more than the rebroadcast period "
            f"({floor:g} s), got {timeout:g}"
        )
    return timeout


def file_name_problem(name: str) -> str | None:
    """What keeps ``name`` from naming one file inside a directory (no path out of
    it, no hidden file), as the loader's "expected ..." words, or None."""
    if "/" in name or "\0" in name:
        return 'a name usable as a file name (no "/" or NUL)'
    if not name:
        return "a name usable as a file name (not empty)"
    if name.startswith("."):
        return 'a name usable as a file name (not starting with ".")'
    if len(name.encode("utf-8")) > MAX_ID_BYTES:
        return f"a name usable as a file name (at most {MAX_ID_BYTES} bytes in UTF-8)"
    return None


def robot_id_problem(robot_id: str) -> str | None:
    """What keeps ``robot_id`` from naming a robot's files in a run (module doc), as
    the loader's "expected ..." words, or None when it can."""
    problem = file_name_problem(robot_id)
    if problem is not None:
        return problem
    if robot_id in RESERVED_ROBOT_IDS:
        return "a name the run does not use for itself (not " + ", ".join(RESERVED_ROBOT_IDS) + ")"
    return None


def _robot_id(t: Mapping[str, Any], where: str) -> str:
    robot_id = s.string(t, "id", where)
    problem = robot_id_problem(robot_id)
    if problem is not None:
        raise s.fail(where, "id", problem, robot_id)
    return robot_id


def _robot(t: Mapping[str, Any], where: str) -> Robot:
    s.closed(t, ROBOT_KEYS, where)
    return Robot(
        id=_robot_id(t, where),
        position=s.point(t, "position", where),
        speed=s.number(t, "speed", where, positive=True),
        skills=frozenset(s.strings(t, "skills", where)),
        available_at=s.number(t, "available_at", where, 0.0, minimum=0.0, maximum=MAX_TIME_S),
        max_payload=s.number(t, "max_payload", where, math.inf, minimum=0.0, allow_inf=True),
        battery=s.number(t, "battery", where, 100.0, minimum=0.0, maximum=100.0),
    )


def _roster(tables: list[Mapping[str, Any]]) -> tuple[tuple[Robot, ...], dict[str, str]]:
    """The ``[[robots]]`` in file order, and the kind of each that names one (module
    doc: a kind without a battery model is refused)."""
    robots, kinds = [], {}
    for n, t in enumerate(tables):
        robot = _robot(t, f"robots[{n}]")
        if "kind" in t:
            kinds[robot.id] = s.string(t, "kind", f"robots[{n}]", choices=ROBOT_KINDS)
        robots.append(robot)
    return tuple(robots), kinds


def robot_table(robot: Robot) -> dict[str, Any]:
    """The ``[[robots]]`` entry that parses back to ``robot`` (for generated scenarios)."""
    return {
        "id": robot.id,
        "position": list(robot.position),
        "speed": robot.speed,
        "skills": sorted(robot.skills),
        "available_at": robot.available_at,
        "battery": robot.battery,
        "max_payload": robot.max_payload,
    }


def task_table(task: Task) -> dict[str, Any]:
    """The ``[[tasks]]`` entry that parses back to ``task`` (for generated scenarios)."""
    return {
        "id": task.id,
        "position": list(task.position),
        "skill": task.skill,
        "value": task.value,
        "discount": task.discount,
        "window": [task.earliest, task.latest],
        "duration": task.duration,
        "payload": task.payload,
        "priority": task.priority,
        "arrival_s": task.arrival,
    }


def parse_task(t: Mapping[str, Any], where: str) -> Task:
    """One task table (``[[tasks]]`` or a submitted task); UsageError names ``where``."""
    return _task(t, where)


def _task(t: Mapping[str, Any], where: str) -> Task:
    s.closed(t, TASK_KEYS, where)
    priority = s.integer(t, "priority", where, 3, minimum=1, maximum=5)
    arrival = s.number(t, "arrival_s", where, 0.0, minimum=0.0, maximum=MAX_TIME_S)
    duration = s.number(t, "duration", where, 0.0, minimum=0.0, maximum=MAX_TIME_S)
    earliest, latest = _window(t, where, arrival, duration)
    if earliest > MAX_TIME_S or MAX_TIME_S < latest < math.inf:
        key = "window" if "window" in t else "deadline"
        raise s.fail(where, key, f"times of at most {MAX_TIME_S:g} s (or inf)", t[key])
    return Task(
        id=s.string(t, "id", where),
        position=s.point(t, "position", where),
        skill=s.string(t, "skill", where),
        value=s.number(
            t, "value", where, PRIORITY_VALUE * priority, positive=True, maximum=MAX_VALUE
        ),
        discount=s.number(t, "discount", where, 0.0, minimum=0.0),
        earliest=earliest,
        latest=latest,
        duration=duration,
        payload=s.number(t, "payload", where, 0.0, minimum=0.0),
        priority=priority,
        arrival=arrival,
    )


def poisson_stream(
    kinds: tuple[Task, ...], rate: float, duration: float, seed: int
) -> tuple[Task, ...]:
    """Arrivals at ``rate`` per second over ``[0, duration)``, each a copy of a kind."""
    rng = np.random.default_rng([seed, STREAM_SALT])
    out: list[Task] = []
    t = float(rng.exponential(1.0 / rate))
    while t < duration:
        kind = kinds[int(rng.integers(len(kinds)))]
        shift = t - kind.arrival
        out.append(
            replace(
                kind,
                id=stream_id(len(out)),
                arrival=t,
                earliest=kind.earliest + shift,
                latest=kind.latest + shift,
            )
        )
        t += float(rng.exponential(1.0 / rate))
    return tuple(out)


def stream_id(n: int) -> str:
    """The id of the stream's ``n``-th arrival (counting from 0): ``s000``, ``s001``..."""
    return f"s{n:03d}"


def _stream_fits(rate: float, horizon: float) -> None:
    """Refuse a stream expected to hold more than ``MAX_STREAM_TASKS`` (module doc)."""
    if rate * horizon > MAX_STREAM_TASKS:
        raise s.fail(
            "scenario",
            "task_rate_per_s",
            f"a stream of at most {MAX_STREAM_TASKS} tasks over the {horizon:g} s run "
            f"(a rate <= {MAX_STREAM_TASKS / horizon:.3g})",
            rate,
        )


def _outside_stream(tasks: tuple[Task, ...]) -> None:
    """Refuse a listed id the stream may also give (module doc)."""
    for n, task in enumerate(tasks):
        if STREAM_ID.fullmatch(task.id):
            raise s.fail(
                f"tasks[{n}]",
                "id",
                "an id outside the task stream's s000, s001, ... (scenario.task_rate_per_s > 0)",
                task.id,
            )


def _window(
    t: Mapping[str, Any], where: str, arrival: float, duration: float
) -> tuple[float, float]:
    if "window" in t and "deadline" in t:
        raise UsageError(f"{where}.deadline: give either window or deadline, not both")
    if "window" in t:
        return _given_window(t, where, arrival)
    if "deadline" in t:
        deadline = s.number(t, "deadline", where, minimum=0.0, allow_inf=True)
        latest = deadline - duration
        if latest < arrival - 1e-9:
            raise s.fail(
                where,
                "deadline",
                f"a number >= {arrival + duration:g}",
                deadline,
            )
        return (arrival, max(arrival, latest))
    return (arrival, math.inf)


def _given_window(t: Mapping[str, Any], where: str, arrival: float) -> tuple[float, float]:
    """``window`` as written, if a robot could ever start in it: times are seconds after
    the run's start, so neither end is negative, and service starts after the task
    arrives, so the latest start is not before ``arrival_s`` (the rule ``deadline``
    keeps too).  Otherwise ``swarm allocate`` would schedule the task before it
    exists and ``swarm sim`` never could."""
    earliest, latest = s.interval(t, "window", where)
    if earliest < 0:
        raise s.fail(
            where, "window", "[earliest, latest] with 0 <= earliest <= latest", t["window"]
        )
    if latest < arrival:
        raise s.fail(
            where,
            "window",
            f"[earliest, latest] with latest >= arrival_s ({arrival:g})",
            t["window"],
        )
    return earliest, latest


def ccw(polygon: Sequence[tuple[float, float]]) -> tuple[tuple[float, float], ...]:
    """``polygon`` counter-clockwise (reversed if its signed area is not positive)."""
    poly = tuple((float(x), float(y)) for x, y in polygon)
    return poly if _signed_area(poly) > 0 else poly[::-1]


def convex_pieces(
    polygon: Sequence[tuple[float, float]], n: int, written: Any = s.MISSING
) -> list[list[tuple[float, float]]]:
    """The convex pieces of obstacle ``n``; UsageError naming ``world.obstacles[n]``
    (and showing ``written``, default ``polygon``) unless it is a simple polygon with
    positive area (module doc)."""
    pieces = _simple_pieces(polygon)
    if pieces is None:
        shown = [list(p) for p in polygon] if written is s.MISSING else written
        raise s.fail("world", f"obstacles[{n}]", "a simple polygon with positive area", shown)
    return pieces


def _simple_pieces(
    polygon: Sequence[tuple[float, float]],
) -> list[list[tuple[float, float]]] | None:
    """pymunk's convex decomposition of ``polygon``, or None unless every piece has
    positive area and the pieces cover exactly the outline's area (a simple polygon)."""
    poly = ccw(polygon)
    try:
        hulls = pymunk.autogeometry.convex_decomposition([*poly, poly[0]], 0.0)
    except AssertionError:
        return None
    pieces = [[(v.x, v.y) for v in hull[:-1]] for hull in hulls]
    areas = [_signed_area(piece) for piece in pieces]
    area = _signed_area(poly)
    simple = area > 0 and bool(areas) and min(areas) > 0 and math.isclose(sum(areas), area)
    return pieces if simple else None


def _signed_area(poly: Sequence[tuple[float, float]]) -> float:
    """Shoelace area, positive when counter-clockwise."""
    pairs = zip(poly, [*poly[1:], *poly[:1]])
    return sum(a[0] * b[1] - b[0] * a[1] for a, b in pairs) / 2


def _world(t: Mapping[str, Any]) -> World:
    s.closed(t, WORLD_KEYS, "world")
    polygons = tuple(s.polygons(t, "obstacles", "world"))
    for n, polygon in enumerate(polygons):
        convex_pieces(polygon, n, t["obstacles"][n])
    size = s.point(t, "size", "world", [40.0, 25.0])
    if size[0] <= 0 or size[1] <= 0:
        raise s.fail("world", "size", "a positive [width, height]", t.get("size"))
    return World(
        size=size,
        obstacles=polygons,
        docks=tuple(s.points(t, "docks", "world", [])),
        robot_radius=s.number(t, "robot_radius", "world", 0.4, positive=True),
    )


def _network(t: Mapping[str, Any], robot_ids: list[str]) -> Network:
    s.closed(t, TOPOLOGY_KEYS | LINK_KEYS, "network")
    topology = s.string(t, "topology", "network", "full", choices=TOPOLOGIES)
    range_m = None
    if topology == "range" or "range_m" in t:
        range_m = s.number(t, "range_m", "network", positive=True)
    edges = _edges(t.get("edges", []), set(robot_ids))
    link = LinkModel.from_config(t, "network")
    links = t.get("links", [])
    if not isinstance(links, list):
        raise s.fail("network", "links", "an array of tables ([[network.links]])", links)
    overrides = parse_overrides(links, robot_ids, link)
    return Network(topology, range_m, edges, link, overrides)


def _edges(value: Any, robot_ids: set[str]) -> tuple[tuple[str, str], ...]:
    if not isinstance(value, list):
        raise s.fail("network", "edges", 'an array of ["robot", "robot"] pairs', value)
    out = []
    for n, pair in enumerate(value):
        ok = isinstance(pair, list) and len(pair) == 2 and all(isinstance(p, str) for p in pair)
        if not ok:
            raise s.fail("network", f"edges[{n}]", 'a pair ["robot", "robot"]', pair)
        for robot in pair:
            if robot not in robot_ids:
                raise s.fail("network", f"edges[{n}]", "ids of robots in [[robots]]", pair)
        out.append((pair[0], pair[1]))
    return tuple(out)


def _unique(items: tuple[Robot, ...] | tuple[Task, ...], where: str) -> None:
    seen: set[str] = set()
    for n, item in enumerate(items):
        if item.id in seen:
            raise s.fail(f"{where}[{n}]", "id", "an id not used before", item.id)
        seen.add(item.id)
