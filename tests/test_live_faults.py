"""The launcher's live player of a scenario's fault schedule (live issue, req. 2).

``LiveFaults`` is stepped here with made-up elapsed times: no processes, no
sockets; what it says to signal and what it puts in ``net.json`` is checked
against the schedule's semantics (``netsim.faults``).  The live campaign's
scenarios (``swarm.live_campaign.chaos_scenario``) are checked without running
them; one seed runs live in ``tests/test_live.py``.
"""

from __future__ import annotations

from importlib import resources

import pytest

from netsim.faults import FaultSchedule
from swarm.live_campaign import HEAL_FRACTION, chaos_scenario
from swarm.live_faults import LiveFaults

ROBOTS = ["r0", "r1", "r2"]


def player(*entries: dict) -> LiveFaults:
    return LiveFaults(FaultSchedule.from_config(list(entries), ROBOTS), ROBOTS)


def test_crash_restart_pause_resume_become_process_transitions_once():
    live = player(
        {"at": 1.0, "kind": "crash", "robot": "r1"},
        {"at": 2.0, "kind": "pause", "robot": "r2"},
        {"at": 3.0, "kind": "restart", "robot": "r1"},
        {"at": 4.0, "kind": "resume", "robot": "r2"},
        {"at": 5.0, "kind": "restart", "robot": "r0"},  # restarting a live robot: nothing
    )
    assert live.step(0.5) == []
    assert live.step(1.0) == [("crash", "r1")]
    assert live.step(1.5) == []
    assert live.step(3.5) == [("restart", "r1"), ("pause", "r2")]
    assert live.step(4.0) == [("resume", "r2")]
    assert live.step(9.0) == []
    assert [f.kind for f in live.applied] == ["crash", "pause", "restart", "resume", "restart"]


def test_a_crash_clears_a_pause_and_is_no_resume():
    live = player(
        {"at": 1.0, "kind": "pause", "robot": "r0"},
        {"at": 2.0, "kind": "crash", "robot": "r0"},
        {"at": 3.0, "kind": "resume", "robot": "r0"},
    )
    assert live.step(1.0) == [("pause", "r0")]
    assert live.step(2.0) == [("crash", "r0")]
    assert live.step(3.0) == []


def test_partitions_one_way_cuts_and_heal_become_blocked_pairs():
    live = player(
        {"at": 1.0, "kind": "partition", "groups": [["r0"], ["r1", "r2"]], "one_way": True},
        {"at": 2.0, "kind": "heal"},
    )
    live.step(1.0)
    assert live.net()["blocked"] == [["r0", "r1"], ["r0", "r2"]]
    live.step(2.0)
    assert live.net() == {"blocked": [], "extra_loss": [], "clock_rate": {}, "lies": {}}


def test_a_lie_reaches_net_json_for_its_window():
    live = player(
        {"at": 1.0, "kind": "lie", "robot": "r1", "lie": "grab", "until": 3.0},
        {"at": 2.0, "kind": "heal"},
    )
    live.step(0.5)
    assert live.net()["lies"] == {}
    live.step(2.5)
    assert live.net()["lies"] == {"r1": "grab"}, "a heal does not end a lie"
    assert live.step(3.5) == [] and live.net()["lies"] == {}


def test_flaps_follow_their_period_and_bursts_add_loss_per_link():
    live = player(
        {"at": 1.0, "kind": "flap", "src": "r0", "dst": "r1", "period": 2.0, "one_way": True},
        {"at": 1.0, "kind": "loss_burst", "until": 4.0, "loss": 0.5, "links": [["r2", "r0"]]},
        {"at": 1.0, "kind": "clock_skew", "robot": "r2", "rate": 0.004},
    )
    live.step(1.5)
    assert live.net()["blocked"] == [["r0", "r1"]]
    assert live.net()["extra_loss"] == [["r2", "r0", 0.5]]
    assert live.net()["clock_rate"] == {"r2": pytest.approx(0.004)}
    live.step(3.5)
    assert live.net()["blocked"] == [], "up during the second period"
    live.step(5.5)
    assert live.net()["blocked"] == [["r0", "r1"]] and live.net()["extra_loss"] == []


def test_a_live_campaign_seed_is_the_scenario_with_its_own_random_schedule():
    """Same seed, same schedule; another seed, another; the roster is cut as
    ``swarm run --robots`` cuts it, the run lasts the duration asked, the scenario's
    own faults are gone and every disruption is lifted with time left to recover."""
    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    text += '\n[[faults]]\nat = 1.0\nkind = "crash"\nrobot = "arm-1"\n'
    first, chaos = chaos_scenario(text, "default", 6, 4, 16.0)
    again, _ = chaos_scenario(text, "default", 6, 4, 16.0)
    other, _ = chaos_scenario(text, "default", 7, 4, 16.0)
    assert first.faults == again.faults != other.faults
    assert [r.id for r in first.robots] == ["amr-1", "amr-2", "amr-3", "drone-1"]
    assert first.duration_s == 16.0 and "arm-1" not in chaos
    assert {f.robot for f in first.faults.faults} <= {None, *(r.id for r in first.robots)}
    assert 0 < first.faults.last_heal_at <= HEAL_FRACTION * 16.0
    everyone, _ = chaos_scenario(text, "default", 6, None, 16.0)
    assert len(everyone.robots) == 5, "no --robots: the scenario's roster as listed"


def test_a_live_campaign_draws_lies_only_when_asked():
    """``swarm faults --live --lies``: the seeds' schedules may make robots lie, each
    lie ended by the heal fraction; without it no schedule holds one."""
    text = resources.files("swarm").joinpath("default.toml").read_text(encoding="utf-8")
    told = [
        f
        for seed in range(12)
        for f in chaos_scenario(text, "default", seed, 4, 16.0, lies=True)[0].faults.faults
        if f.kind == "lie"
    ]
    assert told and all(f.until is not None and f.until <= HEAL_FRACTION * 16.0 for f in told)
    honest = [chaos_scenario(text, "default", seed, 4, 16.0)[0] for seed in range(12)]
    assert not any(f.kind == "lie" for s in honest for f in s.faults.faults)
