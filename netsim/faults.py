"""Fault schedules: what goes wrong and when, as data.

Theory of operation
-------------------
A ``FaultSchedule`` is a tuple of ``Fault`` records sorted by ``at`` (stable),
parsed and validated from the scenario's ``[[faults]]`` list or drawn by
``random_schedule``.  Partition shapes are resolved to explicit directed cuts
when parsed, against the scenario's robot order, so a ``Fault`` never needs the
roster again.  The simulator schedules each fault as an event and feeds it to a
``FaultState`` (``apply``); ``FaultState.at(now)`` returns the ``Cuts`` in force
at ``now``: directed pairs cut, robots down or paused, clock rates, extra loss.
``state_at(schedule, t)`` replays a schedule for tests.

Kinds and their keys (a contract; ``at`` and ``kind`` always)::

    partition   groups = [[...], [...]]  or  shape = isolate_one|minority_majority|bridge|ring
                (robot = pivot of a shape, default the first robot); one_way = false
    heal        removes every partition and every flap
    crash, restart, pause, resume      robot
    clock_skew  robot, rate            # local clock runs at (1 + rate) x real time
    loss_burst  until, loss; robots = [...] or links = [[src, dst], ...] (default: all links)
    flap        src, dst, period; until (default: until a heal); one_way = false
    lie         robot, lie = grab|frame|from_the_future; until (default: for good)

Semantics.  ``groups``: a message from a robot in one group to a robot in
another is cut; with ``one_way`` only from an earlier group to a later one;
robots in no group keep every link.  Shapes (n robots in scenario order, pivot
p): ``isolate_one`` = groups [[p], rest]; ``minority_majority`` = groups
[minority, majority], the minority being (n-1)//2 robots from p on (n >= 3),
cyclically; ``bridge`` = the others split into two halves in order, groups
[half, half], p in no group (it sees both sides); ``ring`` = each robot reaches
only its two neighbours in scenario order (n >= 4, no one_way, no robot).
Partitions add up until a heal.  A flap cuts its link during
[at + 2k period, at + (2k+1) period) and leaves it up in between.  A crash
clears a pause; pausing a crashed robot, restarting a live one or resuming an
unpaused one does nothing.  Overlapping loss bursts combine independently.
A ``lie`` makes the robot's CBBA tables false on the wire from ``at`` to
``until`` (``netsim.lies``); a heal does not end it, a later lie of the same
robot replaces it, and it is no network fault (``quiet`` ignores it).
``Cuts.blocked`` covers partitions and flaps only; down and paused robots are
reported separately (the simulator decides what they do with messages).

Invariants: faults are applied in time order (``apply`` refuses to go back);
a parsed ``Fault`` is valid (``from_config`` checks every field);
``random_schedule`` lifts every fault it starts by ``heal_by``; everything is
iterated in sorted or scenario order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy

from consensus.errors import UsageError
from netsim.lies import LIES
from netsim.links import expect_number, expect_probability

Pair = tuple[str, str]

FAULT_KEYS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "partition": ((), ("groups", "shape", "robot", "one_way")),
    "heal": ((), ()),
    "crash": (("robot",), ()),
    "restart": (("robot",), ()),
    "pause": (("robot",), ()),
    "resume": (("robot",), ()),
    "clock_skew": (("robot", "rate"), ()),
    "loss_burst": (("until", "loss"), ("robots", "links")),
    "flap": (("src", "dst", "period"), ("until", "one_way")),
    "lie": (("robot", "lie"), ("until",)),
}
"""kind -> (required keys, optional keys), besides ``at`` and ``kind``."""

ALL_KINDS: frozenset[str] = frozenset(FAULT_KEYS)
RANDOM_KINDS: frozenset[str] = frozenset(
    {"partition", "crash", "pause", "clock_skew", "loss_burst", "flap"}
)
"""The disruptions ``random_schedule`` draws by default; it adds their heals itself."""
DRAWABLE_KINDS: frozenset[str] = RANDOM_KINDS | {"lie"}
"""What ``random_schedule`` can draw when asked: lies only on request (``swarm faults
--lies``), so the default schedules, and every seed's run, stay what they were."""


def drawn_kinds(lies: bool) -> frozenset[str]:
    """The kinds a campaign's random schedules draw: the default, or with lies too."""
    return DRAWABLE_KINDS if lies else RANDOM_KINDS


SHAPES: dict[str, int] = {"isolate_one": 2, "minority_majority": 3, "bridge": 3, "ring": 4}
"""Partition shape -> the fewest robots it needs."""


@dataclass(frozen=True, slots=True, kw_only=True)
class Fault:
    """One scheduled fault; fields a kind does not use keep their defaults."""

    at: float
    kind: str
    robot: str | None = None
    groups: tuple[tuple[str, ...], ...] = ()
    one_way: bool = False
    shape: str | None = None
    until: float | None = None
    rate: float | None = None
    loss: float | None = None
    period: float | None = None
    src: str | None = None
    dst: str | None = None
    robots: tuple[str, ...] = ()
    links: tuple[Pair, ...] = ()
    lie: str | None = None
    cuts: frozenset[Pair] = frozenset()
    """Directed pairs a partition cuts, or a flap cuts while down (derived, not configured)."""

    def __post_init__(self) -> None:
        # ``from_config`` checks every field; direct construction checks what apply needs.
        if self.kind not in FAULT_KEYS:
            raise UsageError(
                f"fault.kind: expected one of {'|'.join(sorted(FAULT_KEYS))}, got {self.kind!r}"
            )
        expect_number(self.at, "fault.at", 0.0)

    def active(self, t: float) -> bool:
        """Whether a loss burst or flap is in force at ``t`` (ignoring heals)."""
        return self.at <= t and (self.until is None or t < self.until)

    def flap_down(self, t: float) -> bool:
        """Whether this flap holds its link down at ``t``."""
        assert self.period is not None
        return self.active(t) and math.floor((t - self.at) / self.period) % 2 == 0

    def covers(self, src: str, dst: str) -> bool:
        """Whether this loss burst applies to ``src -> dst``."""
        if self.links:
            return (src, dst) in self.links
        return not self.robots or src in self.robots or dst in self.robots

    def to_config(self) -> dict[str, Any]:
        """The ``[[faults]]`` entry that parses back to this fault."""
        required, optional = FAULT_KEYS[self.kind]
        table: dict[str, Any] = {"at": self.at, "kind": self.kind}
        for key in required + optional:
            value = getattr(self, key)
            if key in required or not (value is None or value is False or value == ()):
                table[key] = _plain(value)
        if self.shape is not None:
            table.pop("groups", None)
        return table


def _plain(value: Any) -> Any:
    """Tuples as lists, as a TOML or JSON writer expects them."""
    return [_plain(item) for item in value] if isinstance(value, tuple) else value


def cuts_between(groups: Sequence[Sequence[str]], one_way: bool = False) -> frozenset[Pair]:
    """Directed pairs cut by a partition into ``groups``."""
    cuts: set[Pair] = set()
    for index, earlier in enumerate(groups):
        for later in groups[index + 1 :]:
            cuts.update((a, b) for a in earlier for b in later)
            if not one_way:
                cuts.update((b, a) for a in earlier for b in later)
    return frozenset(cuts)


def resolve_shape(
    shape: str, robots: Sequence[str], pivot: str | None = None
) -> tuple[tuple[tuple[str, ...], ...], frozenset[Pair]]:
    """The groups (empty for a ring) and two-way cuts of a partition shape."""
    pivot = robots[0] if pivot is None else pivot
    others = tuple(r for r in robots if r != pivot)
    if shape == "ring":
        n = len(robots)
        near = {(robots[i], robots[(i + step) % n]) for i in range(n) for step in (1, n - 1)}
        return (), frozenset((a, b) for a in robots for b in robots if a != b) - near
    if shape == "isolate_one":
        groups: tuple[tuple[str, ...], ...] = ((pivot,), others)
    elif shape == "minority_majority":
        start, size = robots.index(pivot), (len(robots) - 1) // 2
        minority = {robots[(start + step) % len(robots)] for step in range(size)}
        groups = (
            tuple(r for r in robots if r in minority),
            tuple(r for r in robots if r not in minority),
        )
    else:
        half = (len(others) + 1) // 2
        groups = (others[:half], others[half:])
    return groups, cuts_between(groups)


@dataclass(frozen=True, slots=True)
class Cuts:
    """The network and fleet state a schedule implies at time ``at``."""

    at: float = 0.0
    partition_cuts: frozenset[Pair] = frozenset()
    flaps: tuple[Fault, ...] = ()
    down: frozenset[str] = frozenset()
    paused: frozenset[str] = frozenset()
    clock_rates: tuple[tuple[str, float], ...] = ()
    loss_bursts: tuple[Fault, ...] = ()
    lies: tuple[Fault, ...] = ()

    def blocked(self, src: str, dst: str) -> bool:
        """Whether a partition or a flap cuts ``src -> dst`` now."""
        pair = (src, dst)
        return pair in self.partition_cuts or any(
            pair in flap.cuts and flap.flap_down(self.at) for flap in self.flaps
        )

    def is_down(self, robot: str) -> bool:
        return robot in self.down

    def is_paused(self, robot: str) -> bool:
        return robot in self.paused

    def clock_rate(self, robot: str) -> float:
        """Seconds of ``robot``'s clock per real second."""
        return 1.0 + dict(self.clock_rates).get(robot, 0.0)

    def extra_loss(self, src: str, dst: str) -> float:
        """Loss the active loss bursts add to ``src -> dst`` (independent, combined)."""
        survive = 1.0
        for burst in self.loss_bursts:
            if burst.active(self.at) and burst.covers(src, dst):
                survive *= 1.0 - (burst.loss or 0.0)
        return 1.0 - survive

    def lie_of(self, robot: str, at: float | None = None) -> str | None:
        """The lie ``robot`` tells now (or ``at``; the latest in force), or None."""
        at = self.at if at is None else at
        told = [f.lie for f in self.lies if f.robot == robot and f.active(at)]
        return told[-1] if told else None

    @property
    def quiet(self) -> bool:
        """No partition, flap, pause or loss burst in force (robots may be down, clocks drift)."""
        return not (self.partition_cuts or self.paused or self._active_flaps or self._bursts)

    @property
    def _active_flaps(self) -> tuple[Fault, ...]:
        return tuple(f for f in self.flaps if f.active(self.at))

    @property
    def _bursts(self) -> tuple[Fault, ...]:
        return tuple(b for b in self.loss_bursts if b.active(self.at))

    @property
    def _told(self) -> tuple[Fault, ...]:
        return tuple(f for f in self.lies if f.active(self.at))

    def signature(self) -> tuple[Any, ...]:
        """Everything but the time and flap phases: equal signatures, same faults."""
        rates = tuple((r, rate) for r, rate in self.clock_rates if rate != 0.0)
        return (
            self.partition_cuts,
            self._active_flaps,
            self.down,
            self.paused,
            rates,
            self._bursts,
            self._told,
        )


class FaultState:
    """The incremental applier: feed it faults in time order, ask it ``at(now)``."""

    def __init__(self) -> None:
        self._cuts = Cuts()
        self._last_at = 0.0

    def apply(self, fault: Fault) -> None:
        """Put ``fault`` into force (at ``fault.at``, which must not go back in time)."""
        if fault.at < self._last_at:
            raise UsageError(f"fault.at: {fault.at} is before the last fault applied")
        self._last_at = fault.at
        now = replace(self._cuts, at=fault.at)
        now = replace(now, flaps=now._active_flaps, loss_bursts=now._bursts, lies=now._told)
        self._cuts = _APPLIERS[fault.kind](now, fault)

    def at(self, now: float) -> Cuts:
        """The cuts in force at ``now`` (>= the last fault applied)."""
        return replace(self._cuts, at=now)

    def lie_of(self, robot: str, now: float) -> str | None:
        """``at(now).lie_of(robot)`` without building the ``Cuts`` (a simulator asks
        before every table a robot sends while a lie is in the schedule)."""
        return self._cuts.lie_of(robot, now)


def _pause(cuts: Cuts, fault: Fault) -> Cuts:
    robot = str(fault.robot)
    return cuts if robot in cuts.down else replace(cuts, paused=cuts.paused | {robot})


def _set_rate(cuts: Cuts, fault: Fault) -> Cuts:
    rates = dict(cuts.clock_rates) | {str(fault.robot): fault.rate or 0.0}
    return replace(cuts, clock_rates=tuple(sorted(rates.items())))


_APPLIERS: dict[str, Callable[[Cuts, Fault], Cuts]] = {
    "partition": lambda c, f: replace(c, partition_cuts=c.partition_cuts | f.cuts),
    "heal": lambda c, f: replace(c, partition_cuts=frozenset(), flaps=()),
    "crash": lambda c, f: replace(c, down=c.down | {str(f.robot)}, paused=c.paused - {f.robot}),
    "restart": lambda c, f: replace(c, down=c.down - {f.robot}),
    "pause": _pause,
    "resume": lambda c, f: replace(c, paused=c.paused - {f.robot}),
    "clock_skew": _set_rate,
    "loss_burst": lambda c, f: replace(c, loss_bursts=(*c.loss_bursts, f)),
    "flap": lambda c, f: replace(c, flaps=(*c.flaps, f)),
    "lie": lambda c, f: replace(c, lies=(*(x for x in c.lies if x.robot != f.robot), f)),
}


@dataclass(frozen=True, slots=True)
class FaultSchedule:
    """Faults sorted by ``at`` (stable: equal times keep their configured order)."""

    faults: tuple[Fault, ...] = field(default=())

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", tuple(sorted(self.faults, key=lambda f: f.at)))

    @classmethod
    def from_config(
        cls, entries: Sequence[Mapping[str, Any]], robots: Sequence[str], where: str = "faults"
    ) -> FaultSchedule:
        """Parse and validate ``[[faults]]`` entries against the scenario's robots."""
        roster = tuple(robots)
        return cls(tuple(_parse(e, roster, f"{where}[{i}]") for i, e in enumerate(entries)))

    def to_config(self) -> list[dict[str, Any]]:
        return [fault.to_config() for fault in self.faults]

    @property
    def last_heal_at(self) -> float:
        """The earliest T after which the fault state never changes and is ``quiet``.

        After T no partition, flap, pause or loss burst is in force and nothing
        is applied that changes anything; robots crashed and never restarted
        may stay down, and a clock skew may stay (a skew change counts as a
        change).  0.0 for a schedule that changes nothing; ``math.inf`` if a
        partition, flap or pause is never lifted.
        """
        times = sorted(
            {f.at for f in self.faults} | {f.until for f in self.faults if f.until is not None}
        )
        state, before, last, pending = FaultState(), Cuts().signature(), 0.0, list(self.faults)
        for t in times:
            while pending and pending[0].at <= t:
                state.apply(pending.pop(0))
            if state.at(t).signature() != before:
                before, last = state.at(t).signature(), t
        return last if state.at(times[-1] if times else 0.0).quiet else math.inf


def state_at(schedule: FaultSchedule, t: float) -> Cuts:
    """The cuts in force at ``t``: every fault with ``at <= t`` applied."""
    state = FaultState()
    for fault in schedule.faults:
        if fault.at <= t:
            state.apply(fault)
    return state.at(t)


@dataclass(frozen=True, slots=True)
class _Entry:
    """One ``[[faults]]`` table being parsed, with the helpers that name its fields."""

    table: Mapping[str, Any]
    robots: tuple[str, ...]
    where: str
    at: float

    def here(self, key: str) -> str:
        return f"{self.where}.{key}"

    def robot(self, key: str = "robot") -> str:
        return _known_robot(self.table[key], self.robots, self.here(key))

    def flag(self, key: str) -> bool:
        value = self.table.get(key, False)
        if type(value) is not bool:
            raise UsageError(f"{self.here(key)}: expected true or false, got {value!r}")
        return value

    def until(self) -> float | None:
        if "until" not in self.table:
            return None
        until = expect_number(self.table["until"], self.here("until"), 0.0)
        if until <= self.at:
            raise UsageError(
                f"{self.here('until')}: expected a time after at ({self.at:g}), got {until:g}"
            )
        return until

    def robot_list(self, value: Any, where: str) -> tuple[str, ...]:
        """A non-empty list of distinct known robots."""
        if isinstance(value, str) or not isinstance(value, Sequence) or not value:
            raise UsageError(f"{where}: expected a non-empty list of robot ids, got {value!r}")
        members = tuple(_known_robot(r, self.robots, f"{where}[{i}]") for i, r in enumerate(value))
        if len(set(members)) != len(members):
            raise UsageError(f"{where}: a robot is listed twice in {list(members)}")
        return members

    def pair(self, first: str, second: str) -> Pair:
        src, dst = self.robot(first), self.robot(second)
        if src == dst:
            raise UsageError(f"{self.here(second)}: expected a robot other than {first} {src!r}")
        return src, dst


def _known_robot(value: Any, robots: tuple[str, ...], where: str) -> str:
    if type(value) is not str or value not in robots:
        raise UsageError(f"{where}: unknown robot {value!r}")
    return value


def _parse(table: Any, robots: tuple[str, ...], where: str) -> Fault:
    if not isinstance(table, Mapping):
        raise UsageError(f"{where}: expected a table with at and kind, got {table!r}")
    kind = table.get("kind")
    if kind not in FAULT_KEYS:
        expected = "|".join(sorted(FAULT_KEYS))
        raise UsageError(f"{where}.kind: expected one of {expected}, got {kind!r}")
    required, optional = FAULT_KEYS[kind]
    for key in sorted(set(table) - set(required) - set(optional) - {"at", "kind"}):
        allowed = ", ".join(required + optional) or "only at and kind"
        raise UsageError(f"{where}.{key}: unknown key for kind {kind!r} (expected {allowed})")
    for key in ("at", *required):
        if key not in table:
            raise UsageError(f"{where}.{key}: missing (required for kind {kind!r})")
    entry = _Entry(table, robots, where, expect_number(table["at"], f"{where}.at", 0.0))
    return Fault(at=entry.at, kind=kind, **_FIELD_PARSERS[kind](entry))


def _partition(entry: _Entry) -> dict[str, Any]:
    if ("groups" in entry.table) == ("shape" in entry.table):
        raise UsageError(f"{entry.here('groups')}: give exactly one of groups or shape")
    one_way = entry.flag("one_way")
    if "groups" in entry.table:
        if "robot" in entry.table:
            raise UsageError(f"{entry.here('robot')}: only used with a shape, not with groups")
        groups = _groups(entry)
        return {"groups": groups, "one_way": one_way, "cuts": cuts_between(groups, one_way)}
    shape = entry.table["shape"]
    if shape not in SHAPES:
        expected = "|".join(SHAPES)
        raise UsageError(f"{entry.here('shape')}: expected one of {expected}, got {shape!r}")
    if len(entry.robots) < SHAPES[shape]:
        raise UsageError(
            f"{entry.here('shape')}: {shape!r} needs at least {SHAPES[shape]} robots, "
            f"the scenario has {len(entry.robots)}"
        )
    if shape == "ring" and (one_way or "robot" in entry.table):
        key = "one_way" if one_way else "robot"
        raise UsageError(f"{entry.here(key)}: not defined for shape 'ring'")
    robot = entry.robot() if "robot" in entry.table else None
    groups, cuts = resolve_shape(shape, entry.robots, robot)
    cuts = cuts_between(groups, one_way) if groups else cuts
    return {"shape": shape, "robot": robot, "groups": groups, "one_way": one_way, "cuts": cuts}


def _groups(entry: _Entry) -> tuple[tuple[str, ...], ...]:
    value, where = entry.table["groups"], entry.here("groups")
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) < 2:
        raise UsageError(f"{where}: expected at least two groups of robots, got {value!r}")
    groups = tuple(entry.robot_list(group, f"{where}[{i}]") for i, group in enumerate(value))
    members = [robot for group in groups for robot in group]
    for robot in sorted(members):
        if members.count(robot) > 1:
            raise UsageError(f"{where}: robot {robot!r} is in two groups")
    return groups


def _clock_skew(entry: _Entry) -> dict[str, Any]:
    rate = expect_number(entry.table["rate"], entry.here("rate"), -1.0, above=True)
    if rate >= 1.0:
        raise UsageError(f"{entry.here('rate')}: expected a drift rate in (-1, 1), got {rate:g}")
    return {"robot": entry.robot(), "rate": rate}


def _loss_burst(entry: _Entry) -> dict[str, Any]:
    fields: dict[str, Any] = {"until": entry.until(), "loss": 0.0, "robots": (), "links": ()}
    fields["loss"] = expect_probability(entry.table["loss"], entry.here("loss"))
    if "robots" in entry.table and "links" in entry.table:
        raise UsageError(f"{entry.here('links')}: give robots or links, not both")
    if "robots" in entry.table:
        fields["robots"] = entry.robot_list(entry.table["robots"], entry.here("robots"))
    if "links" in entry.table:
        fields["links"] = _links(entry)
    return fields


def _links(entry: _Entry) -> tuple[Pair, ...]:
    value, where = entry.table["links"], entry.here("links")
    if isinstance(value, str) or not isinstance(value, Sequence) or not value:
        raise UsageError(f"{where}: expected a non-empty list of [src, dst] pairs, got {value!r}")
    pairs = []
    for index, item in enumerate(value):
        ends = entry.robot_list(item, f"{where}[{index}]")
        if len(ends) != 2:
            raise UsageError(f"{where}[{index}]: expected [src, dst] of two robots, got {item!r}")
        pairs.append((ends[0], ends[1]))
    return tuple(pairs)


def _flap(entry: _Entry) -> dict[str, Any]:
    src, dst = entry.pair("src", "dst")
    one_way = entry.flag("one_way")
    period = expect_number(entry.table["period"], entry.here("period"), 0.0, above=True)
    cuts = {(src, dst)} if one_way else {(src, dst), (dst, src)}
    return {
        "src": src,
        "dst": dst,
        "period": period,
        "until": entry.until(),
        "one_way": one_way,
        "cuts": frozenset(cuts),
    }


_FIELD_PARSERS: dict[str, Callable[[_Entry], dict[str, Any]]] = {
    "partition": _partition,
    "heal": lambda entry: {},
    "crash": lambda entry: {"robot": entry.robot()},
    "restart": lambda entry: {"robot": entry.robot()},
    "pause": lambda entry: {"robot": entry.robot()},
    "resume": lambda entry: {"robot": entry.robot()},
    "clock_skew": _clock_skew,
    "loss_burst": _loss_burst,
    "flap": _flap,
    "lie": lambda entry: {"robot": entry.robot(), "lie": _lie(entry), "until": entry.until()},
}


def _lie(entry: _Entry) -> str:
    lie = entry.table["lie"]
    if lie not in LIES:
        raise UsageError(f"{entry.here('lie')}: expected one of {'|'.join(LIES)}, got {lie!r}")
    return str(lie)


def random_schedule(
    robots: Sequence[str],
    rng: numpy.random.Generator,
    horizon: float,
    *,
    kinds: Collection[str] = RANDOM_KINDS,
    max_faults: int = 6,
    heal_by: float | None = None,
) -> FaultSchedule:
    """1..``max_faults`` random disruptions of ``kinds``, each lifted by ``heal_by``.

    Each disruption gets a window [start, end] with start in [0, 0.9 heal_by)
    and end in (start, heal_by]: a partition is healed (``heal``) at end, a
    crash restarted, a pause resumed, a clock skew set back to 0; a loss burst,
    flap or lie (drawn only when ``kinds`` asks for it) has ``until = end``.
    ``heal_by`` defaults to 0.7 x ``horizon``.
    Kinds the fleet is too small for (partition and flap need two robots) are
    skipped.  ``last_heal_at <= heal_by`` always holds.
    """
    heal_by = _random_options(horizon, heal_by, max_faults, kinds)
    roster = tuple(robots)
    usable = [k for k in sorted(kinds) if len(roster) >= (2 if k in ("partition", "flap") else 1)]
    if not usable or max_faults == 0:
        return FaultSchedule()
    entries: list[dict[str, Any]] = []
    for _ in range(int(rng.integers(1, max_faults + 1))):
        kind = usable[int(rng.integers(len(usable)))]
        start = float(rng.uniform(0.0, 0.9 * heal_by))
        end = min(heal_by, start + (heal_by - start) * float(rng.uniform(0.1, 1.0)))
        entries.extend(_RANDOM[kind](roster, rng, start, end))
    return FaultSchedule.from_config(entries, roster, where="random_schedule")


Entries = list[dict[str, Any]]
Rng = numpy.random.Generator


def _random_options(
    horizon: float, heal_by: float | None, max_faults: int, kinds: Collection[str]
) -> float:
    """Validate ``random_schedule``'s options; the effective ``heal_by``."""
    horizon = expect_number(horizon, "horizon", 0.0, above=True)
    heal_by = (
        0.7 * horizon if heal_by is None else expect_number(heal_by, "heal_by", 0.0, above=True)
    )
    if heal_by > horizon:
        raise UsageError(f"heal_by: expected at most the horizon ({horizon:g}), got {heal_by:g}")
    if type(max_faults) is not int or max_faults < 0:
        raise UsageError(f"max_faults: expected an integer >= 0, got {max_faults!r}")
    for kind in sorted(set(kinds) - DRAWABLE_KINDS):
        expected = "|".join(sorted(DRAWABLE_KINDS))
        raise UsageError(f"kinds: expected a subset of {expected}, got {kind!r}")
    return heal_by


def _pick(robots: Sequence[str], rng: Rng, count: int = 1) -> list[str]:
    return [robots[int(i)] for i in rng.choice(len(robots), count, replace=False)]


def _random_partition(robots: tuple[str, ...], rng: Rng, start: float, end: float) -> Entries:
    shapes = [s for s in SHAPES if len(robots) >= SHAPES[s]] + ["groups"]
    shape = shapes[int(rng.integers(len(shapes)))]
    entry: dict[str, Any] = {"at": start, "kind": "partition", "one_way": bool(rng.random() < 0.25)}
    if shape == "groups":
        order = _pick(robots, rng, len(robots))
        split = int(rng.integers(1, len(robots)))
        entry["groups"] = [order[:split], order[split:]]
    elif shape == "ring":
        entry.update(shape=shape, one_way=False)
    else:
        entry.update(shape=shape, robot=_pick(robots, rng)[0])
    return [entry, {"at": end, "kind": "heal"}]


def _random_outage(
    kind: str, robots: tuple[str, ...], rng: Rng, start: float, end: float
) -> Entries:
    (robot,) = _pick(robots, rng)
    undo = {"crash": "restart", "pause": "resume"}[kind]
    return [{"at": start, "kind": kind, "robot": robot}, {"at": end, "kind": undo, "robot": robot}]


def _random_clock_skew(robots: tuple[str, ...], rng: Rng, start: float, end: float) -> Entries:
    (robot,), rate = _pick(robots, rng), float(rng.uniform(-0.005, 0.005))
    return [
        {"at": start, "kind": "clock_skew", "robot": robot, "rate": rate},
        {"at": end, "kind": "clock_skew", "robot": robot, "rate": 0.0},
    ]


def _random_loss_burst(robots: tuple[str, ...], rng: Rng, start: float, end: float) -> Entries:
    entry = {"at": start, "kind": "loss_burst", "until": end, "loss": float(rng.uniform(0.2, 0.9))}
    if rng.random() < 0.5:
        entry["robots"] = sorted(_pick(robots, rng, int(rng.integers(1, len(robots) + 1))))
    return [entry]


def _random_flap(robots: tuple[str, ...], rng: Rng, start: float, end: float) -> Entries:
    src, dst = _pick(robots, rng, 2)
    period = (end - start) / int(rng.integers(2, 9))
    one_way = bool(rng.random() < 0.25)
    return [
        {
            "at": start,
            "kind": "flap",
            "src": src,
            "dst": dst,
            "period": period,
            "until": end,
            "one_way": one_way,
        }
    ]


_RANDOM: dict[str, Callable[[tuple[str, ...], Rng, float, float], Entries]] = {
    "partition": _random_partition,
    "crash": lambda robots, rng, start, end: _random_outage("crash", robots, rng, start, end),
    "pause": lambda robots, rng, start, end: _random_outage("pause", robots, rng, start, end),
    "clock_skew": _random_clock_skew,
    "loss_burst": _random_loss_burst,
    "flap": _random_flap,
    "lie": lambda robots, rng, start, end: [
        {"at": start, "kind": "lie", "robot": _pick(robots, rng)[0], "until": end}
        | {"lie": LIES[int(rng.integers(len(LIES)))]}
    ],
}
