"""Experiment configs: the TOML an experiment is written in, and the trials it expands to.

Config (TOML; the keys are a contract, issue 6)::

    [experiment]
    name = "loss-sweep"
    scenario = "experiments/scenarios/warehouse.toml"   # base scenario; the grid overrides it
    seeds = [1, 2, 3]
    until_s = 60.0          # optional: virtual horizon (default: the scenario's duration_s)
    range_m = 12.0          # optional: radio range for topology "range"
    bundle_limit = 3        # optional (default: the scenario's)
    [grid]                  # every key optional; a missing key keeps the base scenario's value
    robots = [5, 10]        # generated from the base scenario's kinds (experiments.trial)
    tasks = [10, 20]        # or tasks_per_robot = [2] (tasks scale with robots)
    topology = ["full", "ring"]
    loss = [0.0, 0.2]
    latency_ms = [10]
    faults = ["none", "crash_allocator"]   # "none", "base" (the scenario's), or defined below
    algorithm = ["cbba", "hungarian", "sga"]
    [[faults.crash_allocator]]             # a named schedule: [[faults]] entries of a scenario
    at = 10.0
    kind = "crash"
    robot = "@allocator"                   # or "@robot", "@robot:K", a robot id

``scenario`` is resolved against the working directory, then the config's
directory, then the repository.  ``trials`` is every combination of grid
values times every seed, in a fixed order.  A bad file is refused with
``UsageError`` naming the file and the field -- at load, before any trial runs:
a value listed twice in a grid axis or in ``seeds`` (it would only write the
same rows twice), a topology a generated fleet cannot have (``edges`` needs the
scenario's own edge list), and a fault schedule used by the grid that does not
resolve against the roster of every robot count of the grid (unknown kind or
key, unknown robot, ``@robot:K`` beyond the roster).
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from consensus.errors import UsageError
from experiments.trial import ALGORITHMS, Trial, base_scenario, resolve_faults, scaled_fleet
from netsim.topology import TOPOLOGIES
from swarm import schema as s
from swarm.scenario import Scenario, file_name_problem

REPO = Path(__file__).resolve().parents[1]
GRID_KEYS = (
    "robots",
    "tasks",
    "tasks_per_robot",
    "topology",
    "loss",
    "latency_ms",
    "faults",
    "algorithm",
)
EXPERIMENT_KEYS = {"name", "scenario", "seeds", "until_s", "range_m", "bundle_limit"}
GRID_TOPOLOGIES = tuple(t for t in TOPOLOGIES if t != "edges")
"""``edges`` is a scenario's own edge list, which a generated fleet does not have."""


@dataclass(frozen=True)
class Experiment:
    name: str
    scenario: Path
    seeds: tuple[int, ...]
    until_s: float
    range_m: float | None
    bundle_limit: int
    grid: dict[str, tuple[Any, ...]]
    schedules: dict[str, tuple[Mapping[str, Any], ...]]
    source: str


# -- the config ---------------------------------------------------------------------------
def load_experiment(path: str | Path) -> Experiment:
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: not valid TOML: {exc}") from None
    try:
        return _parse(raw, path)
    except UsageError as exc:
        raise UsageError(f"{path}: {exc}") from None


def _parse(raw: Mapping[str, Any], path: Path) -> Experiment:
    s.closed(raw, {"experiment", "grid", "faults"}, "")
    head = s.table(raw, "experiment", "")
    s.closed(head, EXPERIMENT_KEYS, "experiment")
    scenario = _scenario_path(s.string(head, "scenario", "experiment"), path)
    base = base_scenario(str(scenario))
    seeds = head.get("seeds", [base.seed])
    if not (isinstance(seeds, list) and seeds and all(_is_int(x) and x >= 0 for x in seeds)):
        raise s.fail("experiment", "seeds", "a non-empty list of integers >= 0", seeds)
    _distinct(seeds, "experiment.seeds")
    until = s.number(head, "until_s", "experiment", base.duration_s, positive=True)
    range_m = (
        s.number(head, "range_m", "experiment", None, positive=True) if "range_m" in head else None
    )
    limit = s.integer(head, "bundle_limit", "experiment", base.bundle_limit, minimum=1)
    schedules = _schedules(s.table(raw, "faults", ""), base)
    grid = _grid(s.table(raw, "grid", ""), base, schedules)
    name = s.string(head, "name", "experiment", path.stem)
    problem = file_name_problem(name)  # the CSV is OUT/NAME.csv, inside --out
    if problem is not None:
        raise UsageError(f"experiment.name: expected {problem}, got {s.shown(name)}")
    exp = Experiment(
        name, scenario, tuple(seeds), until, range_m, limit, grid, schedules, str(path)
    )
    _check_schedules(exp, base)
    return exp


def _distinct(values: Any, where: str) -> None:
    """Refuse a value listed twice: every combination would run (and be written) twice."""
    for n, value in enumerate(values):
        if value in values[:n]:
            raise UsageError(f"{where}[{n}]: {s.shown(value)} is listed twice")


def _check_schedules(exp: Experiment, base: Scenario) -> None:
    """Resolve each schedule the grid uses as its trials will (``resolve_faults``),
    against the roster of each robot count, so a bad kind, key or robot is refused
    at load rather than by every trial.  ``@allocator`` stands for a robot here
    (a ledger run's leader), so its fault is checked too."""
    for robots in exp.grid["robots"]:
        ids = [r.id for r in scaled_fleet(base, robots, 1, 0).robots]
        for name in exp.grid["faults"]:
            trial = Trial(
                scenario=str(exp.scenario),
                algorithm="cbba-ledger",
                robots=robots,
                tasks=1,
                topology="full",
                loss=0.0,
                latency_ms=0.0,
                faults=name,
                schedule=exp.schedules[name],
                seed=0,
                until_s=exp.until_s,
                bundle_limit=exp.bundle_limit,
            )
            resolve_faults(trial, ids, lambda at, earlier, leader=ids[0]: leader)


def _is_int(value: Any) -> bool:
    return type(value) is int


def _scenario_path(value: str, config: Path) -> Path:
    for root in (Path.cwd(), config.parent, REPO):
        candidate = (root / value).resolve()
        if candidate.is_file():
            return candidate
    raise s.fail("experiment", "scenario", "a scenario file that exists", value)


def _schedules(
    table: Mapping[str, Any], base: Scenario
) -> dict[str, tuple[Mapping[str, Any], ...]]:
    out: dict[str, tuple[Mapping[str, Any], ...]] = {
        "none": (),
        "base": tuple(base.faults.to_config()),
    }
    for name, entries in table.items():
        if name in ("none", "base"):
            raise s.fail("faults", name, "a schedule name other than none and base", name)
        if not isinstance(entries, list) or not all(isinstance(e, Mapping) for e in entries):
            raise s.fail("faults", name, f"an array of tables ([[faults.{name}]])", entries)
        out[name] = tuple(dict(e) for e in entries)
    return out


def _grid(
    table: Mapping[str, Any], base: Scenario, schedules: Mapping[str, Any]
) -> dict[str, tuple[Any, ...]]:
    s.closed(table, set(GRID_KEYS), "grid")
    if "tasks" in table and "tasks_per_robot" in table:
        raise UsageError("grid.tasks_per_robot: give either tasks or tasks_per_robot, not both")
    link = base.network.link
    defaults: dict[str, list[Any]] = {
        "robots": [len(base.robots)],
        "topology": [base.network.topology],
        "loss": [link.loss],
        "latency_ms": [link.latency.mean_ms],
        "faults": ["base" if base.faults.faults else "none"],
        "algorithm": ["cbba"],
    }
    if "tasks_per_robot" not in table:
        defaults["tasks"] = [len(base.tasks)]
    grid: dict[str, tuple[Any, ...]] = {}
    for key in GRID_KEYS:
        values = table.get(key, defaults.get(key))
        if values is None:
            continue
        if not isinstance(values, list) or not values:
            raise s.fail("grid", key, "a non-empty list", values)
        grid[key] = tuple(_value(key, v, n, schedules) for n, v in enumerate(values))
        _distinct(grid[key], f"grid.{key}")
    return grid


GRID_MOST = {"robots": 1000, "tasks": 5000}
"""The largest fleet a grid point may ask for: ``robots = [100000]`` was accepted and
never finished (every CBBA table has a timestamp per robot, and the fleet keeps a
distance for every pair of tasks, as ``swarm.simulate.MAX_TASKS`` says)."""


def _value(key: str, value: Any, n: int, schedules: Mapping[str, Any]) -> Any:
    where = f"grid.{key}[{n}]"
    if key in ("robots", "tasks") and not (_is_int(value) and 1 <= value <= GRID_MOST[key]):
        most = GRID_MOST[key]
        raise UsageError(f"{where}: expected an integer in 1..{most}, got {s.shown(value)}")
    if key in ("loss", "latency_ms", "tasks_per_robot"):
        if type(value) not in (int, float) or not math.isfinite(value) or value < 0:
            raise UsageError(f"{where}: expected a number >= 0, got {s.shown(value)}")
        if key == "loss" and value > 1:
            raise UsageError(f"{where}: expected a probability in [0, 1], got {value}")
        return float(value)
    if key == "algorithm" and value not in ALGORITHMS:
        raise UsageError(f"{where}: expected one of {', '.join(ALGORITHMS)}, got {s.shown(value)}")
    if key == "faults" and value not in schedules:
        names = ", ".join(sorted(schedules))
        raise UsageError(f"{where}: expected a schedule name ({names}), got {s.shown(value)}")
    if key == "topology" and value not in GRID_TOPOLOGIES:
        allowed = ", ".join(GRID_TOPOLOGIES)
        raise UsageError(f"{where}: expected one of {allowed}, got {s.shown(value)}")
    return value


def trials(exp: Experiment) -> list[Trial]:
    """Every grid point times every seed, in a fixed order."""
    keys = list(exp.grid)
    out = []
    for values in itertools.product(*(exp.grid[k] for k in keys)):
        point = dict(zip(keys, values))
        robots = point["robots"]
        tasks = (
            point["tasks"] if "tasks" in point else max(1, round(point["tasks_per_robot"] * robots))
        )
        for seed in exp.seeds:
            out.append(
                Trial(
                    scenario=str(exp.scenario),
                    algorithm=point["algorithm"],
                    robots=robots,
                    tasks=tasks,
                    topology=point["topology"],
                    loss=point["loss"],
                    latency_ms=point["latency_ms"],
                    faults=point["faults"],
                    schedule=exp.schedules[point["faults"]],
                    seed=seed,
                    until_s=exp.until_s,
                    bundle_limit=exp.bundle_limit,
                    range_m=exp.range_m,
                )
            )
    return out
