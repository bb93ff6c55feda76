"""The floor: planning around obstacles, ORCA between robots, batteries, determinism.

Every motion test checks its invariant after every physics step, against an
independent geometry reference (matplotlib's point-in-polygon and a plain
point-to-segment distance), not the module's own helpers.
"""

from __future__ import annotations

import itertools
import json
import math
import time

import networkx as nx
import numpy as np
import pytest
from matplotlib.path import Path

from consensus.errors import UsageError
from consensus.fleet import Fleet, Robot, Task
from swarm.floor import FloorProcess
from swarm.scenario import ROBOT_KINDS, World, load
from swarm.world import DEFAULT_DRAIN_PER_M, DRAIN_PER_M, DT, Floor, Roadmap

R = 0.4
BOX = ((8.0, 2.0), (12.0, 2.0), (12.0, 8.0), (8.0, 8.0))
U_SHAPE = (
    (8.0, 2.0),
    (12.0, 2.0),
    (12.0, 8.0),
    (8.0, 8.0),
    (8.0, 7.0),
    (11.0, 7.0),
    (11.0, 3.0),
    (8.0, 3.0),
)  # open toward -x: a trap for a greedy planner
WALL = ((10.0, 0.0), (12.0, 0.0), (12.0, 10.0), (10.0, 10.0))
EMPTY = World(size=(20.0, 10.0), obstacles=(), docks=((1.0, 1.0),), robot_radius=R)


def world(*obstacles: tuple[tuple[float, float], ...]) -> World:
    return World(size=(20.0, 10.0), obstacles=obstacles, docks=((1.0, 1.0),), robot_radius=R)


def robot(rid: str, x: float, y: float, speed: float = 1.0, battery: float = 100.0) -> Robot:
    return Robot(id=rid, position=(x, y), speed=speed, skills=frozenset({"pick"}), battery=battery)


def clearance(p: tuple[float, float], polygon: tuple[tuple[float, float], ...]) -> float:
    """Distance from p to the polygon; negative inside (reference geometry)."""
    edges = zip(polygon, polygon[1:] + polygon[:1])
    gap = min(_segment_distance(p, a, b) for a, b in edges)
    return -gap if Path(polygon).contains_point(p) else gap


def _segment_distance(p, a, b) -> float:
    ab, ap = np.subtract(b, a), np.subtract(p, a)
    t = np.clip(ap @ ab / (ab @ ab), 0.0, 1.0)
    return float(np.hypot(*(ap - t * ab)))


def drive(floor: Floor, seconds: float, check=lambda floor: None, tolerance=0.1) -> None:
    """Step until every robot arrived or ``seconds`` pass, checking after every step."""
    for _ in range(round(seconds / floor.dt)):
        floor.step()
        check(floor)
        if all(floor.arrived(r, tolerance) for r in floor.robot_ids):
            return


def outside_obstacles(floor: Floor) -> None:
    for rid in floor.robot_ids:
        x, y, _ = floor.pose(rid)
        for poly in floor.world.obstacles:
            assert clearance((x, y), poly) >= R - 1e-3, (rid, x, y, floor.time)


def apart(floor: Floor) -> None:
    for a, b in itertools.combinations(floor.robot_ids, 2):
        gap = math.dist(floor.pose(a)[:2], floor.pose(b)[:2])
        assert gap >= 2 * R - 0.01, (a, b, gap, floor.time)


# -- planning around obstacles ---------------------------------------------------


@pytest.mark.parametrize(
    "obstacles, start, goal",
    [
        ((BOX,), (2.0, 5.0), (18.0, 5.0)),
        ((U_SHAPE,), (2.0, 5.0), (18.0, 5.0)),
        ((U_SHAPE,), (9.5, 5.0), (18.0, 5.0)),  # start inside the U's pocket
        ((BOX,), (2.0, 5.0), (7.55, 5.0)),  # goal legal but inside the planning margin
    ],
    ids=["box", "u-shape", "out-of-pocket", "goal-in-margin"],
)
def test_robot_reaches_goal_around_obstacle_without_entering_it(obstacles, start, goal):
    floor = Floor(world(*obstacles), [robot("r0", *start)])
    path = floor.go_to("r0", goal)
    assert path[-1] == goal and len(path) >= 2
    drive(floor, 60.0, outside_obstacles, tolerance=0.02)
    assert floor.arrived("r0", tolerance=0.02), floor.pose("r0")


def test_default_warehouse_robots_reach_tasks_past_the_racks():
    scenario = load("swarm/default.toml")
    floor = Floor(scenario.world, scenario.robots)
    reachable = [t for t in scenario.tasks if t.id != "t04"]  # t04 sits on rack 1
    for rob, task in zip(scenario.robots, reversed(reachable)):
        floor.go_to(rob.id, task.position)
    drive(floor, 120.0, lambda f: (outside_obstacles(f), apart(f)))
    assert all(floor.arrived(r) for r in floor.robot_ids)


# -- reactive avoidance (ORCA) ---------------------------------------------------


def crossing(n: int, avoidance: bool = True) -> Floor:
    """n robots on a circle, each bound for the opposite point: all meet in the middle."""
    points = [
        (10 + 4 * math.cos(2 * math.pi * k / n), 5 + 4 * math.sin(2 * math.pi * k / n))
        for k in range(n)
    ]
    floor = Floor(EMPTY, [robot(f"r{k}", *p) for k, p in enumerate(points)], avoidance=avoidance)
    for k in range(n):
        floor.go_to(f"r{k}", points[(k + n // 2) % n])
    return floor


@pytest.mark.parametrize("n", [2, 3, 4, 6, 8])
def test_robots_crossing_never_overlap(n):
    floor = crossing(n)
    drive(floor, 40.0, apart)
    assert all(floor.arrived(r) for r in floor.robot_ids)


def test_head_on_without_avoidance_the_robots_block_each_other():
    floor = crossing(2, avoidance=False)
    drive(floor, 20.0)
    assert not any(floor.arrived(r) for r in floor.robot_ids)


def test_avoidance_runs_at_least_ten_times_a_simulated_second():
    floor = crossing(2)
    floor.step(3.0)
    assert floor.avoidance_rate_hz == pytest.approx(20.0)
    assert Floor(EMPTY, [], dt=0.1).dt == 0.1
    with pytest.raises(UsageError, match="avoidance_hz"):
        Floor(EMPTY, [], avoidance_hz=5.0)


# -- batteries -------------------------------------------------------------------


def test_battery_falls_with_distance_driven_at_the_kind_rate():
    floor = Floor(EMPTY, [robot("a", 5, 5), robot("d", 5, 8)], kinds={"a": "amr", "d": "drone"})
    floor.go_to("a", (15.0, 5.0))
    floor.go_to("d", (15.0, 8.0))
    drive(floor, 30.0, tolerance=0.01)
    for rid, kind in (("a", "amr"), ("d", "drone")):
        assert floor.distance_driven(rid) == pytest.approx(10.0, abs=0.05)
        spent = 100.0 - floor.battery(rid)
        assert spent == pytest.approx(DRAIN_PER_M[kind] * floor.distance_driven(rid))


KINDS_TOML = """
[world]
size = [20.0, 12.0]
[[robots]]
id = "d"
kind = "drone"
position = [5.0, 2.0]
speed = 1.0
skills = ["pick"]
[[robots]]
id = "a"
kind = "arm"
position = [5.0, 6.0]
speed = 1.0
skills = ["pick"]
[[robots]]
id = "n"
position = [5.0, 10.0]
speed = 1.0
skills = ["pick"]
"""


def test_every_robot_kind_the_loader_accepts_has_a_battery_model():
    assert set(DRAIN_PER_M) == set(ROBOT_KINDS)


def test_the_world_process_drains_each_robot_at_its_scenario_kind_rate(tmp_path):
    for sub in ("endpoints", "trace"):
        (tmp_path / sub).mkdir()
    config = {"scenario": KINDS_TOML, "epoch": time.time(), "duration_s": 1.0}
    (tmp_path / "config.json").write_text(json.dumps(config))
    world = FloorProcess(tmp_path)  # binds two loopback sockets, starts no process
    try:
        for rid in ("d", "a", "n"):
            x, y, _ = world.floor.pose(rid)
            world.floor.go_to(rid, (x + 10.0, y))
        drive(world.floor, 30.0, tolerance=0.01)
    finally:
        world.close()
    final = json.loads((tmp_path / "trace" / "world.jsonl").read_text())["robots"]
    for rid, rate in (("d", DRAIN_PER_M["drone"]), ("a", DRAIN_PER_M["arm"])):
        assert final[rid]["distance_m"] == pytest.approx(10.0, abs=0.05)
        assert 100.0 - final[rid]["battery"] == pytest.approx(rate * final[rid]["distance_m"])
    assert 100.0 - final["n"]["battery"] == pytest.approx(
        DEFAULT_DRAIN_PER_M * final["n"]["distance_m"]
    )


def test_low_battery_robot_needs_charge_goes_to_nearest_dock_and_recharges():
    two_docks = World(size=(20.0, 10.0), docks=((1.0, 1.0), (19.0, 9.0)), robot_radius=R)
    floor = Floor(two_docks, [robot("r", 14.0, 6.0, battery=21.0)])
    assert not floor.needs_charge("r")
    floor.go_to("r", (17.0, 6.0))
    drive(floor, 10.0, tolerance=0.01)
    assert floor.needs_charge("r") and floor.battery("r") < 20.0
    assert floor.go_to_dock("r") == (19.0, 9.0)
    drive(floor, 20.0)
    assert floor.at_dock("r")
    low = floor.battery("r")
    floor.step(2.0)
    assert floor.battery("r") > low and not floor.needs_charge("r")
    floor.step(30.0)
    assert floor.battery("r") == 100.0


# -- roadmap distances -----------------------------------------------------------


def test_roadmap_distance_is_the_straight_line_when_clear_and_longer_around_obstacles():
    floor = Floor(world(BOX), [])
    clear, blocked = ((2.0, 1.0), (18.0, 1.0)), ((2.0, 5.0), (18.0, 5.0))
    rt, _ = floor.roadmap_distances([clear[0], blocked[0]], [clear[1], blocked[1]])
    assert rt[0, 0] == pytest.approx(16.0)
    corner = math.hypot(5.5, 3.5)  # (2, 5) -> inflated corner (7.5, 1.5)
    assert rt[1, 1] == pytest.approx(2 * corner + 5.0)


@pytest.mark.parametrize(
    "obstacles", [(BOX,), (U_SHAPE,), (BOX, ((14.0, 1.0), (15.0, 1.0), (15.0, 9.0)))]
)
def test_roadmap_distance_never_beats_the_straight_line_and_matches_planned_paths(obstacles):
    floor = Floor(world(*obstacles), [])
    rng = np.random.default_rng(7)
    points = []
    while len(points) < 25:
        p = (float(rng.uniform(0.5, 19.5)), float(rng.uniform(0.5, 9.5)))
        if all(clearance(p, poly) >= R for poly in obstacles):
            points.append(p)
    rt, tt = floor.roadmap_distances(points[:5], points)
    straight = np.array([[math.dist(a, b) for b in points] for a in points])
    assert np.all(rt >= straight[:5] - 1e-9) and np.all(tt >= straight - 1e-9)
    assert np.allclose(tt, tt.T) and np.allclose(np.diag(tt), 0.0)
    for a, b in itertools.product(range(5), range(25)):
        length = _length(points[a], floor.roadmap.path(points[a], points[b]))
        assert length == pytest.approx(rt[a, b])


def _whole_graph_lengths(roadmap: Roadmap, sources, targets) -> np.ndarray:
    """The oracle: Floyd-Warshall over the whole query graph (``Roadmap._graph``)."""
    g = roadmap._graph(sources, targets)
    nodes = list(g.nodes)
    full = nx.floyd_warshall_numpy(g, nodes)
    index = {p: i for i, p in enumerate(nodes)}
    rows = [index[f"s{i}"] for i in range(len(sources))]
    cols = [index[f"t{j}"] for j in range(len(targets))]
    return np.asarray(full[np.ix_(rows, cols)], dtype=float)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "obstacles", [(), (BOX,), (U_SHAPE,), (WALL,), (BOX, ((14.0, 1.0), (15.0, 1.0), (15.0, 9.0)))]
)
def test_roadmap_distances_equal_floyd_warshall_over_the_whole_graph(obstacles, seed):
    """Any points -- off the floor, inside an obstacle, in its margin band, repeated --
    get the lengths of the explicit graph's all-pairs shortest paths, and the same
    unreachable pairs; only the order of the float additions may differ."""
    roadmap = Roadmap(world(*obstacles))
    rng = np.random.default_rng(seed)
    points = [(float(x), float(y)) for x, y in rng.uniform((-1.0, -1.0), (21.0, 11.0), (30, 2))]
    points += [points[3], (8.0 - R / 2, 5.0), (10.0, 5.0)]  # repeated, margin band, inside
    sources = points[:12] + points[-3:]
    got, want = roadmap.distances(sources, points), _whole_graph_lengths(roadmap, sources, points)
    assert got.shape == want.shape == (15, 33)
    assert np.array_equal(np.isinf(got), np.isinf(want))
    reachable = ~np.isinf(want)
    assert np.allclose(got[reachable], want[reachable], rtol=1e-12, atol=1e-12)
    assert reachable.sum() >= 100  # not vacuous: most pairs have a path


def _length(start, waypoints) -> float:
    return sum(math.dist(p, q) for p, q in itertools.pairwise([start, *waypoints]))


def test_roadmap_distances_feed_the_fleet_and_unreachable_is_infinite():
    floor = Floor(world(WALL), [robot("r0", 2.0, 5.0)])
    tasks = tuple(
        Task(
            id=f"t{k}",
            position=p,
            skill="pick",
            value=10.0,
            discount=0.0,
            earliest=0.0,
            latest=math.inf,
            duration=1.0,
        )
        for k, p in enumerate([(5.0, 5.0), (15.0, 5.0)])
    )
    rt, tt = floor.roadmap_distances(["r0"], tasks)
    assert rt[0, 0] == pytest.approx(3.0) and math.isinf(rt[0, 1]) and math.isinf(tt[0, 1])
    fleet = Fleet((robot("r0", 2.0, 5.0),), tasks, roadmap_robot_task=rt, roadmap_task_task=tt)
    assert fleet.robot_task_distance is rt
    with pytest.raises(UsageError, match="no path"):
        floor.go_to("r0", (15.0, 5.0))


# -- determinism -----------------------------------------------------------------


def trajectory() -> list[tuple[float, ...]]:
    floor = crossing(4)
    floor.go_to("r1", (2.0, 8.0))
    out = []
    for _ in range(600):
        floor.step()
        out.append(tuple(v for r in floor.robot_ids for v in floor.pose(r)))
    return out


def test_same_inputs_same_trajectory():
    assert trajectory() == trajectory()


# -- usage errors ----------------------------------------------------------------


@pytest.mark.parametrize(
    "goal, message",
    [
        ((10.0, 5.0), "inside obstacle 0"),
        ((7.7, 5.0), "inside obstacle 0"),  # outside the box but closer than the radius
        ((0.2, 5.0), "off the floor"),
        ((25.0, 5.0), "off the floor"),
        ("here", "expected a point"),
    ],
)
def test_goal_a_robot_cannot_occupy_is_refused(goal, message):
    floor = Floor(world(BOX), [robot("r0", 2.0, 5.0)])
    with pytest.raises(UsageError, match=message):
        floor.go_to("r0", goal)
    assert floor.path("r0") == ()


def test_other_usage_errors_name_the_field():
    floor = Floor(world(BOX), [robot("r0", 2.0, 5.0)])
    with pytest.raises(UsageError, match="robot_id"):
        floor.go_to("nobody", (3.0, 3.0))
    with pytest.raises(UsageError, match="multiple of the fixed step"):
        floor.step(0.01)
    with pytest.raises(UsageError, match="position"):
        Floor(world(BOX), [robot("r1", 10.0, 5.0)])
    floor.step(2 * DT)
    assert floor.steps == 2


def test_a_zero_area_obstacle_is_refused_not_left_to_block_its_whole_line():
    line = ((20.0, 5.0), (21.0, 6.0), (22.0, 7.0))
    flat = World(size=(40.0, 25.0), obstacles=(line,), robot_radius=R)
    with pytest.raises(UsageError) as caught:
        Roadmap(flat)
    assert str(caught.value) == (
        "world.obstacles[0]: expected a simple polygon with positive area, "
        "got [[20.0, 5.0], [21.0, 6.0], [22.0, 7.0]]"
    )


def test_velocity_command_is_capped_at_speed_and_heading_follows():
    floor = Floor(EMPTY, [robot("r0", 5.0, 5.0, speed=1.0)])
    floor.command_velocity("r0", (0.0, 3.0))
    floor.step(2.0)
    vx, vy = floor.velocity("r0")
    assert vx == pytest.approx(0.0, abs=1e-6) and vy == pytest.approx(1.0, abs=1e-3)
    assert floor.pose("r0")[2] == pytest.approx(math.pi / 2, abs=1e-3)
    assert Roadmap(EMPTY).distances([(1.0, 1.0)], []).shape == (1, 0)
