"""The floor: pymunk bodies, a roadmap planner, ORCA avoidance and batteries. No sockets.

Theory of operation
-------------------
``Floor`` owns a pymunk ``Space`` stepped at a fixed ``dt`` (``DT`` = 1/60 s;
``step(k * dt)`` runs k sub-steps, other values are refused) with fixed solver
iterations, robots added in scenario order and no clock or global RNG, so the
same inputs give the same trajectory bit for bit.  Obstacles are static convex
pieces of each polygon (pymunk's convex decomposition, so concave racks work),
the walls static segments.  A robot is a dynamic circle (``MASS_KG``, the world's
``robot_radius``) dragged by a kinematic control body through a pivot joint whose
force is capped at ``MASS_KG * MAX_ACCEL_MS2`` (pymunk's top-down pattern): the
control body carries the command, the robot follows as traction and contacts
allow.  Bases are holonomic; a gear joint turns the heading toward the travel.

Layers, slowest first:

1. Planning, on request.  ``Roadmap`` is a visibility graph (networkx; exact and
   tiny for warehouse floors, with no grid resolution to tune): nodes are the
   mitred corners of each obstacle inflated by ``clearance = robot_radius +
   margin``, edges join corners whose connecting segment, swept by a disc of
   radius ``clearance``, touches no obstacle.  A query point joins the nodes it
   sees; one in the margin band (legal but nearer than ``clearance``) first
   steps straight out of the band.  Query points are terminals (no path runs
   through another one), so ``go_to`` (Dijkstra) and ``roadmap_distances`` (a
   min-plus product over the corners, for ``consensus.fleet.Fleet``) agree: bids
   use the travel model the robots drive (``roadmap_fleet``, also for offline
   planning on a floor with obstacles).  A clear straight line is its own shortest path;
   unreachable pairs (a task on a rack, a walled-off room) are ``inf``.
2. Avoidance, every ``floor(1 / (dt * avoidance_hz))`` steps (20 Hz by default,
   >= 10 Hz enforced): the preferred velocity points at the next waypoint at
   full speed, braking at ``BRAKE_MS2`` onto the goal; ORCA (RVO2 through
   ``pyrvo``; van den Berg et al., ISRR 2009) makes it collision-free given every
   robot's actual position and velocity, the obstacles and the walls.  A robot
   ORCA deflected last update gets a deterministic jitter of ``PERTURB`` of its
   preferred speed, which breaks the deadlock of perfectly symmetric meets (as
   the RVO2 examples do with rand()).  ``avoidance=False`` skips ORCA.
3. Physics, every step: pymunk resolves contacts if all else fails.

Batteries (percent) drain with the distance the centre moves: ``DRAIN_PER_M``
percent per metre by kind (amr 0.5, arm 0.8, drone 1.0, else 0.5; ``kinds`` maps
robot id to kind, ``drain_per_m`` overrides per kind; ``Floor.for_scenario``
takes the scenario's ``kinds``, so a live drone drains as a drone) and charge at
``CHARGE_PER_S`` within ``DOCK_RADIUS_M`` of a dock, up to 100.  Below
``consensus.fleet.BATTERY_FLOOR`` (20 %) ``needs_charge`` holds and
``go_to_dock`` sends the robot to the dock nearest by roadmap; at 0 % it stops.

Invariants: a centre never comes nearer an obstacle than the radius; ORCA aims to keep
robots ``2 * (radius + ORCA_PADDING_M)`` apart; a goal is refused (``UsageError``)
only where a robot would overlap an obstacle or a wall.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any

import networkx as nx
import numpy as np
import numpy.typing as npt
import pymunk
import pyrvo

from consensus.errors import UsageError
from consensus.fleet import BATTERY_FLOOR, Fleet, Robot
from swarm.scenario import Scenario, World, ccw, convex_pieces

Point = tuple[float, float]
FloatArray = npt.NDArray[np.float64]

DT = 1.0 / 60.0
AVOIDANCE_HZ, MIN_AVOIDANCE_HZ = 20.0, 10.0
MARGIN_M = 0.1  # planning clearance beyond the robot radius
MASS_KG, MAX_ACCEL_MS2, BRAKE_MS2, TURN_RATE_RADS = 20.0, 4.0, 2.0, 4.0
WAYPOINT_TOLERANCE_M = 0.15  # an intermediate waypoint counts as passed this close
ITERATIONS, COLLISION_SLOP_M = 10, 0.005
DRAIN_PER_M = {"amr": 0.5, "arm": 0.8, "drone": 1.0}  # percent per metre driven
DEFAULT_DRAIN_PER_M, CHARGE_PER_S, DOCK_RADIUS_M = 0.5, 5.0, 0.5
ORCA_AGENT = (4.0, 10, 2.0, 0.5)  # neighbour range m, max neighbours, horizons s (robots, walls)
ORCA_PADDING_M, PERTURB = 0.05, 0.2
EPS = 1e-6


class Roadmap:
    """Visibility graph over inflated obstacle corners, with networkx shortest paths."""

    def __init__(self, world: World, margin: float = MARGIN_M) -> None:
        if not margin >= 0:
            raise UsageError(f"margin: expected a number >= 0, got {margin!r}")
        self.world, self.radius = world, world.robot_radius
        self.clearance = world.robot_radius + margin
        self.space, self.shapes, self._owner = pymunk.Space(), [], []
        for n, pieces in enumerate(_pieces(world)):
            self.shapes += [pymunk.Poly(self.space.static_body, piece) for piece in pieces]
            self._owner += [n] * len(pieces)
        self.space.add(*self.shapes)
        corners = [c for poly in world.obstacles for c in inflate(poly, self.clearance)]
        self.graph = nx.Graph()
        self.graph.add_nodes_from(c for c in corners if self.free(c))
        for a, b in combinations(list(self.graph.nodes), 2):
            if self.visible(a, b):
                self.graph.add_edge(a, b, weight=math.dist(a, b))
        self.corner_lengths = np.asarray(
            nx.floyd_warshall_numpy(self.graph, list(self.graph.nodes)), dtype=float
        ).reshape(len(self.graph), len(self.graph))
        """Shortest lengths between corners (all pairs, ``inf`` if apart; 0 on the diagonal)."""

    def check(self, value: Any, what: str) -> Point:
        """``value`` as a point where a robot may stand, else UsageError naming ``what``."""
        p = _point(value, what)
        (w, h), r = self.world.size, self.radius
        if not (r <= p[0] <= w - r and r <= p[1] <= h - r):
            raise UsageError(
                f"{what}: {p} is off the floor (a robot's centre must stay "
                f"{r:g} m inside the {w:g} x {h:g} m walls)"
            )
        near = self._nearest(p)
        if near is not None and near.distance < r - EPS:
            n = self._owner[self.shapes.index(near.shape)]
            raise UsageError(
                f"{what}: {p} is inside obstacle {n} inflated by the robot "
                f"radius {r:g} m (a robot there would overlap it)"
            )
        return p

    def free(self, p: Point) -> bool:
        """At least ``clearance`` from every obstacle and wall."""
        (w, h), c = self.world.size, self.clearance - EPS
        near = self._nearest(p)
        return (c <= p[0] <= w - c and c <= p[1] <= h - c) and (near is None or near.distance >= c)

    def visible(self, p: Point, q: Point) -> bool:
        """A disc of radius ``clearance`` slides from p to q touching no obstacle."""
        radius = self.clearance - 2 * EPS
        return all(
            getattr(s.segment_query(p, q, radius), "shape", None) is None for s in self.shapes
        )

    def path(self, start: Point, goal: Point) -> list[Point]:
        """Waypoints after ``start`` up to ``goal`` along the shortest roadmap path."""
        if start == goal:
            return [goal]
        try:
            nodes = nx.shortest_path(self._graph([start], [goal]), "s0", "t0", "weight")
        except nx.NetworkXNoPath:
            raise UsageError(f"goal {goal}: no path from {start} around the obstacles") from None
        (a, _), (b, _) = self._anchor(start), self._anchor(goal)
        return [p for p in [a, *nodes[1:-1], b] if p not in (start, goal)] + [goal]

    def distances(self, sources: Sequence[Point], targets: Sequence[Point]) -> FloatArray:
        """Shortest roadmap lengths in metres, ``inf`` where there is no path.

        The graph of ``_graph`` without building it: query points are terminals, so a
        path from source ``s`` to target ``t`` is the straight leg between their
        anchors when that is clear, or ``s`` to a corner it sees, on between corners
        (``corner_lengths``, all pairs), and from a corner ``t``'s anchor sees to ``t``.
        So the lengths are a min-plus product, ``(S x C) (C x C) (C x T)`` with
        ``C`` corners, against the direct legs: ``O(S T C)`` rather than
        Floyd-Warshall's ``O((S + T + C)^3)`` over the whole graph, which took about
        a minute for the 1,000 x 1,000 task-to-task lengths of a large catalogue."""
        corners = list(self.graph.nodes)
        starts = [self._anchor(p) for p in sources]
        ends = [self._anchor(q) for q in targets]
        leave = np.array([[self._leg(a, off, c, 0.0) for c in corners] for a, off in starts])
        arrive = np.array([[self._leg(c, 0.0, *end) for end in ends] for c in corners])
        lengths = np.array(
            [
                [
                    0.0 if a is not None and p == q else self._leg(a, off, *end)
                    for q, end in zip(targets, ends)
                ]
                for p, (a, off) in zip(sources, starts)
            ]
        ).reshape(len(sources), len(targets))
        if corners and sources and targets:
            via = np.min(leave[:, :, None] + self.corner_lengths[None, :, :], axis=1)
            for k in range(len(corners)):
                np.minimum(lengths, via[:, k, None] + arrive[None, k, :], out=lengths)
        return lengths

    def _leg(self, a: Point | None, before: float, b: Point | None, after: float) -> float:
        """``before`` + the straight leg ``a`` -> ``b`` + ``after`` if the leg is clear."""
        if a is None or b is None or not self.visible(a, b):
            return math.inf
        return before + math.dist(a, b) + after

    def _graph(self, sources: Sequence[Point], targets: Sequence[Point]) -> nx.DiGraph:
        """Corners both ways; sources ``s<i>`` only leave, targets ``t<j>`` only end paths."""
        g, corners = nx.DiGraph(self.graph), list(self.graph.nodes)
        ends = [(f"t{j}", q, *self._anchor(q)) for j, q in enumerate(targets)]
        g.add_nodes_from([f"s{i}" for i in range(len(sources))] + [e[0] for e in ends])
        for name, _, anchor, extra in ends:
            for c in corners if anchor is not None else ():
                if self.visible(c, anchor):
                    g.add_edge(c, name, weight=math.dist(c, anchor) + extra)
        for i, p in enumerate(sources):
            anchor, off = self._anchor(p)
            for c in corners if anchor is not None else ():
                if self.visible(anchor, c):
                    g.add_edge(f"s{i}", c, weight=off + math.dist(anchor, c))
            for name, q, end, extra in ends if anchor is not None else ():
                if q == p:
                    g.add_edge(f"s{i}", name, weight=0.0)
                elif end is not None and self.visible(anchor, end):
                    g.add_edge(f"s{i}", name, weight=off + math.dist(anchor, end) + extra)
        return g

    def _anchor(self, p: Point) -> tuple[Point | None, float]:
        """Where ``p`` joins the free space, and how far that is from ``p``."""
        anchor = p if self.free(p) else self._escape(p)
        return anchor, 0.0 if anchor is None else math.dist(p, anchor)

    def _escape(self, p: Point) -> Point | None:
        """The free point straight out of the margin band from ``p``, if there is one."""
        (w, h), c = self.world.size, self.clearance + EPS
        q = (min(max(p[0], c), w - c), min(max(p[1], c), h - c))
        near = self._nearest(q)
        if near is not None and 0 < near.distance < c:
            (x, y), k = near.point, c / near.distance
            q = (x + k * (q[0] - x), y + k * (q[1] - y))
        return q if self.free(q) else None

    def _nearest(self, p: Point) -> pymunk.PointQueryInfo | None:
        infos = [s.point_query(p) for s in self.shapes]
        return min(infos, key=lambda i: i.distance, default=None)


def roadmap_fleet(scenario: Scenario, roadmap: Roadmap | None = None) -> Fleet:
    """The scenario's fleet with travel along a floor's roadmap: the routes robots
    drive, around racks and out of the margin band by the walls.  ``roadmap``: the
    floor a live agent drives on; default: the floor the scenario describes, and
    none -- an open plane, straight lines -- if it describes none
    (``Scenario.floor_given``).  What the live agents bid with, and so what ``swarm
    allocate`` and ``swarm sim`` plan with: a bid priced through a rack is one no
    robot can drive.  Straight lines (``Scenario.fleet``) also where they are the
    routes -- no obstacles, and every robot and task clear of the walls' margin --
    so there both are the same numbers, bit for bit, offline and live."""
    if roadmap is None and not scenario.floor_given:
        return scenario.fleet()
    roadmap = roadmap or Roadmap(scenario.world)
    starts = [r.position for r in scenario.robots]
    ends = [t.position for t in scenario.tasks]
    if not scenario.world.obstacles and all(map(roadmap.free, starts + ends)):
        return scenario.fleet()
    return Fleet(
        scenario.robots,
        scenario.tasks,
        roadmap_robot_task=roadmap.distances(starts, ends),
        roadmap_task_task=roadmap.distances(ends, ends),
    )


def unreachable(fleet: Fleet) -> list[str]:
    """What a plan on this fleet's floor leaves out for want of a route, as sentences:
    robots that can reach no task they are able to do, tasks that no able robot can
    reach (inside an inflated rack, or walled off: ``inf`` travel)."""
    able, reach = fleet.capability, np.isfinite(fleet.robot_task_distance)
    out = [
        f"{robot.id} can reach none of the {int(able[r].sum())} tasks it is able to do"
        for r, robot in enumerate(fleet.robots)
        if able[r].any() and not (able[r] & reach[r]).any()
    ]
    out += [
        f"{task.id}: no robot able to do it can reach it"
        for j, task in enumerate(fleet.tasks)
        if able[:, j].any() and not (able[:, j] & reach[:, j]).any()
    ]
    return out


@dataclass(slots=True, eq=False)
class _Drive:
    index: int
    speed: float
    drain_per_m: float
    body: pymunk.Body
    control: pymunk.Body
    battery: float
    last: Point
    driven: float = 0.0
    path: list[Point] = field(default_factory=list)
    manual: Point | None = None
    command: Point = (0.0, 0.0)
    deflected: bool = False


class Floor:
    """The simulated warehouse floor; see the module docstring."""

    def __init__(
        self,
        world: World,
        robots: Sequence[Robot],
        *,
        dt: float = DT,
        avoidance_hz: float = AVOIDANCE_HZ,
        avoidance: bool = True,
        margin: float = MARGIN_M,
        kinds: Mapping[str, str] | None = None,
        drain_per_m: Mapping[str, float] | None = None,
        charge_per_s: float = CHARGE_PER_S,
        dock_radius: float = DOCK_RADIUS_M,
    ) -> None:
        if not (dt > 0 and avoidance_hz >= MIN_AVOIDANCE_HZ and dt * MIN_AVOIDANCE_HZ <= 1):
            raise UsageError(
                f"dt, avoidance_hz: need dt in (0, 0.1] s and avoidance_hz >= "
                f"{MIN_AVOIDANCE_HZ:g}, got {dt!r}, {avoidance_hz!r}"
            )
        self.dt, self.world, self.radius = dt, world, world.robot_radius
        self._every = max(1, int(1.0 / (dt * avoidance_hz) + 1e-9))
        self.roadmap = Roadmap(world, margin)
        self.charge_per_s, self.dock_radius = charge_per_s, dock_radius
        self.space = _space(world)
        rates = {**DRAIN_PER_M, **(drain_per_m or {})}
        self._drives: dict[str, _Drive] = {}
        for n, robot in enumerate(robots):
            if robot.id in self._drives:
                raise UsageError(f"robots[{n}].id: {robot.id!r} is used twice")
            self.roadmap.check(robot.position, f"robot {robot.id}: position")
            rate = rates.get((kinds or {}).get(robot.id, ""), DEFAULT_DRAIN_PER_M)
            self._drives[robot.id] = self._add(robot, n, rate)
        self._orca = _orca(world, robots, self._every * dt) if avoidance else None
        self.steps = self.avoidance_updates = 0

    @classmethod
    def for_scenario(cls, scenario: Scenario, **options: Any) -> Floor:
        """The floor of ``scenario``: its world and robots, each draining by its kind."""
        return cls(scenario.world, scenario.robots, kinds=scenario.kinds, **options)

    def step(self, dt: float | None = None) -> None:
        """Advance by ``dt`` (default: one fixed step); must be a multiple of the fixed dt."""
        for _ in range(self._substeps(dt)):
            self._tick()

    @property
    def time(self) -> float:
        return self.steps * self.dt

    @property
    def avoidance_rate_hz(self) -> float:
        """Avoidance updates per second of simulated time, as measured."""
        return self.avoidance_updates / self.time if self.steps else 0.0

    @property
    def robot_ids(self) -> tuple[str, ...]:
        return tuple(self._drives)

    def set_path(self, robot_id: str, waypoints: Sequence[Point]) -> tuple[Point, ...]:
        """Drive through ``waypoints`` in order, each leg planned around obstacles."""
        d = self._drive(robot_id)
        if len(waypoints) == 0:
            raise UsageError(f"robot {robot_id}: waypoints: expected at least one point")
        goals = [
            self.roadmap.check(p, f"robot {robot_id}: waypoints[{n}]")
            for n, p in enumerate(waypoints)
        ]
        route: list[Point] = []
        for goal in goals:
            route += self.roadmap.path(route[-1] if route else _xy(d.body), goal)
        d.path, d.manual = route, None
        return tuple(route)

    def go_to(self, robot_id: str, point: Point) -> tuple[Point, ...]:
        return self.set_path(robot_id, [point])

    def go_to_dock(self, robot_id: str) -> Point:
        """Send the robot to the dock nearest by roadmap; returns the dock."""
        docks, here = list(self.world.docks), _xy(self._drive(robot_id).body)
        lengths = self.roadmap.distances([here], docks)[0] if docks else np.full(1, np.inf)
        if not np.isfinite(lengths.min()):
            raise UsageError(f"robot {robot_id}: no reachable dock in world.docks")
        dock = docks[int(np.argmin(lengths))]
        self.go_to(robot_id, dock)
        return dock

    def command_velocity(self, robot_id: str, velocity: Point) -> None:
        """Preferred velocity (m/s, world frame) instead of a path; capped, ORCA-filtered."""
        d = self._drive(robot_id)
        vx, vy = _point(velocity, f"robot {robot_id}: velocity")
        scale = min(1.0, d.speed / math.hypot(vx, vy)) if (vx or vy) else 1.0
        d.manual, d.path = (vx * scale, vy * scale), []

    def stop(self, robot_id: str) -> None:
        self.command_velocity(robot_id, (0.0, 0.0))

    def pose(self, robot_id: str) -> tuple[float, float, float]:
        """``(x, y, heading)``: metres, and radians in (-pi, pi] from the +x axis."""
        body = self._drive(robot_id).body
        return (body.position.x, body.position.y, _wrap(body.angle))

    def velocity(self, robot_id: str) -> Point:
        return _xy(self._drive(robot_id).body.velocity)

    def battery(self, robot_id: str) -> float:
        return self._drive(robot_id).battery

    def distance_driven(self, robot_id: str) -> float:
        return self._drive(robot_id).driven

    def needs_charge(self, robot_id: str) -> bool:
        return self._drive(robot_id).battery < BATTERY_FLOOR

    def at_dock(self, robot_id: str) -> bool:
        return self._at_dock(_xy(self._drive(robot_id).body))

    def path(self, robot_id: str) -> tuple[Point, ...]:
        """Waypoints still ahead; the last is the goal."""
        return tuple(self._drive(robot_id).path)

    def arrived(self, robot_id: str, tolerance: float = 0.1) -> bool:
        """Within ``tolerance`` metres of the goal (true when there is no goal)."""
        d = self._drive(robot_id)
        return not d.path or math.dist(_xy(d.body), d.path[-1]) <= tolerance

    def roadmap_distances(
        self, robots: Sequence[Any], tasks: Sequence[Any]
    ) -> tuple[FloatArray, FloatArray]:
        """``(robot_task, task_task)`` metres for ``Fleet(roadmap_robot_task=...)``.

        Items are points, objects with ``.position`` (``Robot``, ``Task``), or ids
        of robots on this floor (meaning their current position).
        """
        starts = [self._locate(r, f"robots[{n}]") for n, r in enumerate(robots)]
        ends = [self._locate(t, f"tasks[{n}]") for n, t in enumerate(tasks)]
        return self.roadmap.distances(starts, ends), self.roadmap.distances(ends, ends)

    def _drive(self, robot_id: str) -> _Drive:
        try:
            return self._drives[robot_id]
        except (KeyError, TypeError):
            raise UsageError(f"robot_id: {robot_id!r} is not a robot on this floor") from None

    def _locate(self, item: Any, what: str) -> Point:
        if isinstance(item, str):
            return _xy(self._drive(item).body)
        return _point(getattr(item, "position", item), what)

    def _add(self, robot: Robot, index: int, drain: float) -> _Drive:
        body = pymunk.Body(MASS_KG, pymunk.moment_for_circle(MASS_KG, 0, self.radius))
        control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        body.position = control.position = robot.position
        pivot = pymunk.PivotJoint(control, body, (0, 0), (0, 0))
        pivot.max_bias, pivot.max_force = 0.0, MASS_KG * MAX_ACCEL_MS2
        gear = pymunk.GearJoint(control, body, 0.0, 1.0)
        gear.error_bias, gear.max_bias, gear.max_force = 0.0, TURN_RATE_RADS, body.moment * 50
        self.space.add(body, pymunk.Circle(body, self.radius), control, pivot, gear)
        return _Drive(index, robot.speed, drain, body, control, robot.battery, _xy(body))

    def _substeps(self, dt: float | None) -> int:
        if dt is None:
            return 1
        n = round(dt / self.dt) if dt > 0 else 0
        if n < 1 or abs(n * self.dt - dt) > 1e-9 * max(1.0, dt):
            raise UsageError(
                f"dt: expected a positive multiple of the fixed step {self.dt!r} s, got {dt!r}"
            )
        return n

    def _tick(self) -> None:
        if self.steps % self._every == 0:
            self._avoid()
        for d in self._drives.values():
            _steer(d)
        self.space.step(self.dt)
        self.steps += 1
        for d in self._drives.values():
            self._account(d)

    def _avoid(self) -> None:
        wanted = [self._preferred(d) for d in self._drives.values()]
        if self._orca is not None:
            wanted = self._orca_velocities(wanted)
        for d, v in zip(self._drives.values(), wanted):
            d.command = v
        self.avoidance_updates += 1

    def _preferred(self, d: _Drive) -> Point:
        if d.battery <= 0 or not (d.path or d.manual):
            return (0.0, 0.0)
        if d.manual is not None:
            return d.manual
        (x, y), (tx, ty) = _xy(d.body), d.path[0]
        gap = math.hypot(tx - x, ty - y)
        if gap < 1e-3:
            return (0.0, 0.0)
        speed = d.speed
        if len(d.path) == 1:  # brake to stop on the goal, not beyond it
            speed = min(speed, math.sqrt(2 * BRAKE_MS2 * gap), gap / (self._every * self.dt))
        return (speed * (tx - x) / gap, speed * (ty - y) / gap)

    def _orca_velocities(self, wanted: list[Point]) -> list[Point]:
        sim, drives = self._orca, list(self._drives.values())
        assert sim is not None
        prefs = [self._perturb(d, v) if d.deflected else v for d, v in zip(drives, wanted)]
        for d, v in zip(drives, prefs):
            sim.set_agent_position(d.index, _xy(d.body))
            sim.set_agent_velocity(d.index, _xy(d.body.velocity))
            sim.set_agent_pref_velocity(d.index, v)
            sim.set_agent_max_speed(d.index, d.speed if d.battery > 0 else 0.0)
        sim.do_step()
        out = [sim.get_agent_velocity(d.index).to_tuple() for d in drives]
        for d, v, new in zip(drives, prefs, out):
            d.deflected = math.dist(v, new) > 0.01
        return out

    def _perturb(self, d: _Drive, v: Point) -> Point:
        turn = 2 * math.pi * (((d.index + 1) * 0.618034 + self.avoidance_updates * 0.754878) % 1)
        size = PERTURB * math.hypot(*v)
        return (v[0] + size * math.cos(turn), v[1] + size * math.sin(turn))

    def _account(self, d: _Drive) -> None:
        here = _xy(d.body)
        moved = math.dist(here, d.last)
        d.last, d.driven = here, d.driven + moved
        d.battery = max(0.0, d.battery - moved * d.drain_per_m)
        if self._at_dock(here):
            d.battery = min(100.0, d.battery + self.charge_per_s * self.dt)
        if len(d.path) > 1 and math.dist(here, d.path[0]) <= WAYPOINT_TOLERANCE_M:
            d.path.pop(0)

    def _at_dock(self, p: Point) -> bool:
        return any(math.dist(p, dock) <= self.dock_radius for dock in self.world.docks)


def _steer(d: _Drive) -> None:
    d.control.velocity = d.command
    vx, vy = d.command
    if math.hypot(vx, vy) > 0.05:  # turn toward travel, the short way round
        d.control.angle = d.body.angle + _wrap(math.atan2(vy, vx) - d.body.angle)


def _space(world: World) -> pymunk.Space:
    space = pymunk.Space()
    space.iterations, space.collision_slop = ITERATIONS, COLLISION_SLOP_M
    (w, h), static = world.size, space.static_body
    walls = ((0.0, 0.0), (w, 0.0), (w, h), (0.0, h))
    space.add(*(pymunk.Segment(static, a, b, 0.0) for a, b in zip(walls, walls[1:] + walls[:1])))
    space.add(*(pymunk.Poly(static, piece) for pieces in _pieces(world) for piece in pieces))
    return space


def _orca(world: World, robots: Sequence[Robot], period: float) -> pyrvo.RVOSimulator:
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(period)
    for r in robots:
        sim.add_agent(r.position, *ORCA_AGENT, world.robot_radius + ORCA_PADDING_M, r.speed)
    for poly in world.obstacles:
        sim.add_obstacle(list(ccw(poly)))
    w, h = world.size
    sim.add_obstacle([(0.0, 0.0), (0.0, h), (w, h), (w, 0.0)])  # clockwise: walls from inside
    sim.process_obstacles()
    return sim


def inflate(polygon: Sequence[Point], distance: float) -> tuple[Point, ...]:
    """Mitred outward offset of a simple polygon (contains its Minkowski sum with a disc)."""
    poly = ccw(polygon)
    out = []
    for prev, here, nxt in zip(poly[-1:] + poly[:-1], poly, poly[1:] + poly[:1]):
        (ax, ay), (bx, by) = _normal(prev, here), _normal(here, nxt)
        k = distance / max(1.0 + ax * bx + ay * by, 1e-6)
        out.append((here[0] + k * (ax + bx), here[1] + k * (ay + by)))
    return tuple(out)


def _pieces(world: World) -> list[list[list[Point]]]:
    """The convex pieces of each obstacle; UsageError unless each is a simple polygon
    with positive area (``swarm.scenario.convex_pieces``, the loader's rule too)."""
    return [convex_pieces(poly, n) for n, poly in enumerate(world.obstacles)]


def _normal(a: Point, b: Point) -> Point:
    """Outward unit normal of edge a->b of a counter-clockwise polygon."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    length = math.hypot(dx, dy) or 1.0
    return (dy / length, -dx / length)


def _point(value: Any, what: str) -> Point:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise UsageError(f"{what}: expected a point [x, y] in metres, got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise UsageError(f"{what}: expected finite coordinates, got {value!r}")
    return (x, y)


def _xy(thing: pymunk.Body | pymunk.Vec2d) -> Point:
    """A body's position, or a vector, as a plain tuple."""
    v = thing.position if isinstance(thing, pymunk.Body) else thing
    return (v.x, v.y)


def _wrap(angle: float) -> float:
    return math.pi - (math.pi - angle) % (2 * math.pi)
