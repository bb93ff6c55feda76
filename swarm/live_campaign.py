"""Fault-injection campaigns between real processes: ``swarm faults --live --seeds N``.

Theory of operation
-------------------
The simulator's campaign (``swarm.campaign``) checks the protocol cores after
every event; this one checks the drivers around them -- a SIGKILL and the
restart that replays its WAL, a SIGSTOP past the lease and the SIGCONT, the
transport's cuts and added loss, a clock that drifts -- on the swarm a user
runs.  Each seed takes the scenario (the embedded default unless one is given;
``--robots`` cuts or grows its roster as ``swarm run --robots`` does), sets its
run to ``--duration`` seconds and replaces its ``[[faults]]`` with a schedule
drawn from the seed (``netsim.faults.random_schedule``: up to ``MAX_FAULTS``
disruptions of every kind it draws -- crash, partition of every shape or one
way, pause, clock skew, loss burst, flap -- each lifted by ``HEAL_FRACTION`` of
the run, so the swarm has the rest to recover in).  The swarm then runs live
(``swarm.launch``: one process per robot, the launcher playing the schedule,
``swarm.live_faults``) and its merged trace is checked (``swarm.trace.check``).

A seed fails when the check finds a violation -- two robots executing one
task at overlapping times, a task completed twice, applied logs that are not
prefixes of each other -- or an agent's last process did not exit 0: every
crash is restarted and every pause resumed before the end, so a non-zero code
is the agent's own failure.

Live timing is not reproducible: the seed fixes the scenario and the
schedule, not how the processes interleave, so a failure's replay command
runs the same schedule again, and the trace the campaign kept
(``OUT/seed-S.trace.jsonl``) is the evidence.  Seeds run one after another:
each is already one process per robot on this machine's cores.
"""

from __future__ import annotations

import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from netsim.faults import drawn_kinds, random_schedule
from swarm.launch import launch
from swarm.roster import with_robots
from swarm.scenario import Scenario, loads

MAX_FAULTS = 6
HEAL_FRACTION = 0.6
"""Every disruption is lifted by this share of the run."""
DEFAULT_DURATION_S = 40.0
DEFAULT_SEEDS = 3
"""A live seed takes its duration plus the processes' start: a few make a campaign."""


@dataclass(frozen=True)
class LiveOutcome:
    seed: int
    robots: int
    faults: tuple[str, ...]
    problems: tuple[str, ...]
    exit_codes: dict[str, int | None]
    tasks_completed: int
    trace: str
    world_failed: str | None = None
    """Why the world process ended before the run did (``swarm.launch``), if it did."""

    @property
    def failed(self) -> bool:
        codes = self.exit_codes.values()
        return bool(self.problems) or self.world_failed is not None or any(c != 0 for c in codes)


def chaos_scenario(
    text: str,
    source: str,
    seed: int,
    robots: int | None,
    duration_s: float,
    lies: bool = False,
) -> tuple[Scenario, str]:
    """The scenario of ``text`` with ``robots`` robots (None: as listed), a run of
    ``duration_s`` and, in place of its own faults, the seed's random schedule
    (``lies``: lies may be drawn too, ``netsim.faults.DRAWABLE_KINDS``).  Its own
    faults go first: one may name a robot the cut leaves out."""
    document = tomllib.loads(text)
    document.pop("faults", None)
    document.setdefault("scenario", {})["duration_s"] = duration_s
    text = tomli_w.dumps(document)
    scenario, text = (
        with_robots(text, source, robots) if robots is not None else (loads(text, source), text)
    )
    rng = np.random.default_rng([seed, 0x11FE])
    ids = [r.id for r in scenario.robots]
    heal_by = HEAL_FRACTION * duration_s
    kinds = drawn_kinds(lies)
    schedule = random_schedule(
        ids, rng, duration_s, max_faults=MAX_FAULTS, heal_by=heal_by, kinds=kinds
    )
    document = tomllib.loads(text)
    document["faults"] = schedule.to_config()
    chaos = tomli_w.dumps(document)
    return loads(chaos, f"{source} (faults of seed {seed})"), chaos


def run_live_seed(
    text: str,
    source: str,
    seed: int,
    robots: int | None,
    duration_s: float,
    out: Path,
    lies: bool = False,
) -> tuple[LiveOutcome, bool]:
    """One seed live; its outcome, and whether the run was interrupted (Ctrl-C)."""
    scenario, chaos = chaos_scenario(text, source, seed, robots, duration_s, lies)
    trace = out / f"seed-{seed}.trace.jsonl"
    summary = launch(scenario, chaos, duration_s=duration_s, trace_path=trace, show=False)
    outcome = LiveOutcome(
        seed=seed,
        robots=len(scenario.robots),
        faults=tuple(f.kind for f in scenario.faults.faults),
        problems=tuple(str(p) for p in summary["problems"]),
        exit_codes=summary["exit_codes"],
        tasks_completed=summary["tasks_completed"],
        trace=str(trace),
        world_failed=summary["world_failed"],
    )
    return outcome, bool(summary["interrupted"])


def live_campaign(
    text: str,
    source: str,
    seeds: range,
    *,
    robots: int | None,
    duration_s: float,
    out: Path,
    replay: str,
    progress: Callable[[LiveOutcome], None] | None = None,
    lies: bool = False,
) -> dict[str, Any]:
    """Run ``seeds`` one after another (module doc); the campaign's report.
    ``replay`` is the command line that reruns one seed, without its ``--seed``."""
    out.mkdir(parents=True, exist_ok=True)
    began, outcomes, interrupted = time.perf_counter(), [], False
    for seed in seeds:
        outcome, interrupted = run_live_seed(text, source, seed, robots, duration_s, out, lies)
        outcomes.append(outcome)
        if progress is not None:
            progress(outcome)
        if interrupted:
            break
    failures = [o for o in outcomes if o.failed]
    return {
        "seeds": len(outcomes),
        "first_seed": seeds.start,
        "failed": len(failures),
        "failures": [
            {
                "seed": o.seed,
                "problems": list(o.problems),
                "exit_codes": {r: c for r, c in o.exit_codes.items() if c != 0},
                "world_failed": o.world_failed,
                "trace": o.trace,
                "replay": f"{replay} --seed {o.seed} --seeds 1",
            }
            for o in failures
        ],
        "runs": [
            {"seed": o.seed, "robots": o.robots, "faults": list(o.faults), "trace": o.trace}
            for o in outcomes
        ],
        "tasks_completed": sum(o.tasks_completed for o in outcomes),
        "wall_s": time.perf_counter() - began,
        "interrupted": interrupted,
    }
