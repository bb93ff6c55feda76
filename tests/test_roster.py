"""``swarm run --robots N`` (``swarm.roster``): the roster cut or grown, the rest kept."""

from __future__ import annotations

import json
import math
import tomllib
from importlib import resources
from itertools import combinations

import pytest

from consensus.errors import UsageError
from swarm.cli import main
from swarm.roster import SPACING, with_robots
from swarm.scenario import ScenarioError, loads
from swarm.world import Roadmap

DEFAULT = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")


def test_fewer_robots_are_the_first_ones_unchanged():
    base = loads(DEFAULT)
    scenario, _ = with_robots(DEFAULT, "default", 3)
    assert scenario.robots == base.robots[:3]
    assert scenario.tasks == base.tasks and scenario.world == base.world


def test_more_robots_are_copies_in_turn_on_free_floor_apart_from_everyone():
    base = loads(DEFAULT)
    scenario, text = with_robots(DEFAULT, "default", 23)
    robots = scenario.robots
    assert len(robots) == 23 and robots[:5] == base.robots
    assert [r.id for r in robots[5:8]] == ["amr-1~1", "amr-2~1", "amr-3~1"]
    assert robots[22].id == "amr-3~4"
    for n, copy in enumerate(robots[5:], 5):
        original = base.robots[n % 5]
        assert (copy.speed, copy.skills, copy.battery, copy.max_payload) == (
            original.speed,
            original.skills,
            original.battery,
            original.max_payload,
        )
    roadmap = Roadmap(scenario.world)
    step = SPACING * scenario.world.robot_radius
    assert all(roadmap.free(r.position) for r in robots[5:])
    for a, b in combinations(range(23), 2):
        if b >= 5:  # the file's own robots stand where it puts them
            assert math.dist(robots[a].position, robots[b].position) >= step - 1e-6, (a, b)
    kinds = [t.get("kind") for t in tomllib.loads(text)["robots"]]
    assert kinds[5:10] == kinds[:5]
    assert with_robots(DEFAULT, "default", 23)[1] == text  # deterministic


def test_everything_but_the_roster_is_kept():
    _, text = with_robots(DEFAULT, "default", 9)
    original, scaled = tomllib.loads(DEFAULT), tomllib.loads(text)
    assert {k: v for k, v in scaled.items() if k != "robots"} == {
        k: v for k, v in original.items() if k != "robots"
    }


@pytest.mark.parametrize("robots", [0, -3, 2.5, True])
def test_a_count_that_is_not_a_positive_whole_number_is_refused(robots):
    with pytest.raises(UsageError, match="--robots: expected a positive whole number"):
        with_robots(DEFAULT, "default", robots)


def test_a_fault_naming_a_robot_the_cut_leaves_out_is_refused_naming_the_field():
    text = DEFAULT + '\n[[faults]]\nat = 5.0\nkind = "crash"\nrobot = "arm-1"\n'
    loads(text)  # the file itself is fine
    with pytest.raises(ScenarioError, match=r"with --robots 2: faults\[0\]"):
        with_robots(text, "mine.toml", 2)


def test_an_edges_topology_cannot_grow():
    text = DEFAULT.replace('topology = "full"', 'topology = "edges"\nedges = [["amr-1", "amr-2"]]')
    assert len(with_robots(text, "mine.toml", 4)[0].robots) == 4  # shrinking is fine...
    with pytest.raises(UsageError, match='topology = "edges"'):
        with_robots(text, "mine.toml", 6)  # ...growing is not


def test_a_full_floor_is_refused():
    tiny = (
        '[scenario]\nname = "tiny"\n[world]\nsize = [6.0, 5.0]\n'
        '[[robots]]\nid = "r0"\nposition = [1.0, 1.0]\nspeed = 1.0\nskills = ["pick"]\n'
    )
    assert len(with_robots(tiny, "tiny", 4)[0].robots) == 4
    with pytest.raises(UsageError, match="no free place left on the 6 x 5 m floor"):
        with_robots(tiny, "tiny", 40)


def test_swarm_run_sim_allocates_for_the_scaled_roster(capsys):
    assert main(["run", "--sim", "--robots", "8", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert len(result["paths"]) == 8 and "amr-3~1" in result["paths"]


def test_swarm_run_refuses_a_bad_count_in_one_line(capsys):
    assert main(["run", "--sim", "--robots", "0"]) == 2
    assert capsys.readouterr().err.strip() == (
        "swarm: --robots: expected a positive whole number, got 0"
    )


def test_a_copy_named_like_a_listed_robot_is_refused_naming_both(tmp_path, capsys):
    robot = '[[robots]]\nid = "{}"\nposition = [{}, 5.0]\nspeed = 1.0\nskills = ["pick"]\n'
    path = tmp_path / "mine.toml"
    path.write_text(robot.format("amr-1", 5.0) + robot.format("amr-1~1", 8.0), encoding="utf-8")
    assert main(["run", "--sim", str(path), "--robots", "3"]) == 2
    assert capsys.readouterr().err == (
        f'swarm: --robots 3: copy 1 of robots[0] ("amr-1") would be named "amr-1~1", '
        f"the id of robots[1] in {path}; rename that robot\n"
    )
    assert len(with_robots(path.read_text(), str(path), 2)[0].robots) == 2  # no copy, no clash
