"""``swarm run --robots N``: a scenario's roster cut or grown to N robots.

Theory of operation
-------------------
The scenario stays the user's in everything but its ``[[robots]]``:

* N no more than it lists: its first N robots, as they are.
* More: all of them and, for the rest, copies of its robots in turn -- the
  same kind, speed, skills, payload and battery -- the k-th copy of ``amr-1``
  named ``amr-1~k`` (as ``experiments.trial.scaled_fleet`` names its copies).
  A copy starts at the free spot nearest its original (``free_spot``): on
  rings around it, ``SPACING`` robot radii apart, the first point the floor's
  roadmap calls free (``swarm.world.Roadmap.free``: clear of walls and
  obstacles) that is ``SPACING`` radii from every robot already placed.  The
  search is deterministic, so the same command gives the same floor.

The document is written back as TOML (``tomli_w``) and parsed again, so every
check of the loader applies to the result: a fault, link or edge naming a robot
that the cut left out is refused, naming the field.  An ``edges`` topology
lists each robot's links by name, so a roster on one cannot grow: refused.
The processes of a run read this text, never the file.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Sequence
from typing import Any

import tomli_w

from consensus.errors import UsageError
from swarm.scenario import Scenario, loads
from swarm.schema import shown
from swarm.world import EPS, Point, Roadmap

SPACING = 3.0
"""Robot radii between the centres of two neighbouring starts (a copy's and any other's)."""


def with_robots(text: str, source: str, robots: int) -> tuple[Scenario, str]:
    """The scenario of ``text`` with ``robots`` robots (module doc), and its TOML text."""
    if type(robots) is not int or robots < 1:
        raise UsageError(f"--robots: expected a positive whole number, got {robots!r}")
    base = loads(text, source)
    document = tomllib.loads(text)
    listed: list[dict[str, Any]] = document["robots"]
    if robots > len(listed) and base.network.topology == "edges":
        raise UsageError(
            f"--robots {robots}: {source} names every link of its {len(listed)} robots "
            '([network] topology = "edges"); list the robots in the file instead'
        )
    document["robots"] = listed[:robots] + _copies(base, listed, robots, source)
    scaled = tomli_w.dumps(document)
    return loads(scaled, f"{source} with --robots {robots}"), scaled


def _copies(
    base: Scenario, listed: list[dict[str, Any]], robots: int, source: str
) -> list[dict[str, Any]]:
    """The entries of the robots beyond those listed: copies in turn, on free floor."""
    if robots <= len(listed):
        return []
    roadmap, placed = Roadmap(base.world), [r.position for r in base.robots]
    copies = []
    for n in range(len(listed), robots):
        original = listed[n % len(listed)]
        copy_id = _copy_id(base, n, source, robots)
        spot = free_spot(roadmap, base.robots[n % len(listed)].position, placed)
        copies.append({**original, "id": copy_id, "position": list(spot)})
        placed.append(spot)
    return copies


def _copy_id(base: Scenario, n: int, source: str, robots: int) -> str:
    """The id of robot ``n`` of the grown roster (module doc), unless a listed robot has it
    already: copies of different robots never share a name, but a listed ``amr-1~1``
    takes the first copy of ``amr-1``'s.  Refused, naming both, not renamed: the copies'
    names are how a reader finds their originals."""
    k, original = n // len(base.robots), n % len(base.robots)
    copy_id = f"{base.robots[original].id}~{k}"
    taken = next((j for j, r in enumerate(base.robots) if r.id == copy_id), None)
    if taken is not None:
        raise UsageError(
            f"--robots {robots}: copy {k} of robots[{original}] "
            f"({shown(base.robots[original].id)}) would be named {shown(copy_id)}, "
            f"the id of robots[{taken}] in {source}; rename that robot"
        )
    return copy_id


def free_spot(roadmap: Roadmap, origin: Point, placed: Sequence[Point]) -> Point:
    """The first free point on rings around ``origin`` (module doc), to the millimetre."""
    step = SPACING * roadmap.radius
    width, height = roadmap.world.size
    for ring in range(1, math.ceil(math.hypot(width, height) / step) + 1):
        around = 6 * ring  # neighbouring points of a ring about one step apart
        for k in range(around):
            angle = 2 * math.pi * k / around
            x = round(origin[0] + ring * step * math.cos(angle), 3)
            y = round(origin[1] + ring * step * math.sin(angle), 3)
            if roadmap.free((x, y)) and all(math.dist((x, y), q) >= step - EPS for q in placed):
                return x, y
    raise UsageError(
        f"--robots: no free place left on the {width:g} x {height:g} m floor for another "
        f"robot ({len(placed)} placed, {step:g} m apart)"
    )
