"""Every message that crosses between robots: frozen, slotted, keyword-only dataclasses.

Theory of operation
-------------------
A message class is declared with ``@message("kind")`` on top of a plain class
body with annotated fields.  The decorator makes it a frozen, slotted,
keyword-only dataclass, registers it under ``kind`` (the wire codec looks
classes up there, so ``swarm.wire`` never needs to know them), and gives it a
``__post_init__`` that checks every field against its annotation.  Supported
annotations: ``str``, ``int``, ``float``, ``bool``, ``bytes``, ``X | None``,
``tuple[X, ...]`` and other registered message classes.  A class may define
``_check(self)`` for rules beyond types (lengths that must match, ranges); it
runs after the type check.  A class may also define a classmethod
``of_fields(*values)``, the codec's constructor from decoded fields (``MAKERS``):
it must accept and refuse exactly what the checks do, only faster (``BidTable``'s,
most of what a robot receives, checks its fields in one compiled pass).

Invariant: a message object that exists is well formed.  Construction with bad
fields raises ``UsageError`` (our own code built it wrong); the codec turns
that into ``MalformedMessage`` when the fields came from a peer.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from typing import Any, TypeVar, dataclass_transform

import numpy as np
import numpy.typing as npt

from consensus.compiled import table_check
from consensus.errors import UsageError

T = TypeVar("T")

REGISTRY: dict[str, type[Any]] = {}
"""kind -> message class, filled by ``@message``."""

KIND_OF: dict[type[Any], str] = {}
"""message class -> kind."""

MAKERS: dict[type[Any], Callable[..., Any]] = {}
"""message class -> its own constructor of decoded fields in declaration order, for
the classes that define one (a classmethod ``of_fields``: the same checks, faster)."""


@dataclass_transform(frozen_default=True, kw_only_default=True)
def message(kind: str) -> Callable[[type[T]], type[T]]:
    """Class decorator: make a validated frozen message dataclass and register it."""

    def register(cls: type[T]) -> type[T]:
        if kind in REGISTRY:
            raise UsageError(f"message kind {kind!r} registered twice")
        user_check = cls.__dict__.get("_check")
        checkers: list[tuple[str, Callable[[Any], bool]]] = []

        def post_init(self: Any) -> None:
            if not checkers:
                hints = typing.get_type_hints(type(self))
                for f in dataclasses.fields(self):
                    checkers.append((f.name, _checker(hints[f.name])))
            for name, ok in checkers:
                if not ok(getattr(self, name)):
                    raise UsageError(
                        f"{kind}.{name}: expected {_describe(type(self), name)}, "
                        f"got {_short(getattr(self, name))}"
                    )
            if user_check is not None:
                user_check(self)

        cls.__post_init__ = post_init  # type: ignore[attr-defined]
        made = dataclasses.dataclass(frozen=True, slots=True, kw_only=True)(cls)
        REGISTRY[kind] = made
        KIND_OF[made] = kind
        if "of_fields" in cls.__dict__:
            MAKERS[made] = made.of_fields  # type: ignore[attr-defined]
        return made

    return register


def _checker(hint: Any) -> Callable[[Any], bool]:
    """A predicate that accepts exactly the values of the annotated type."""
    origin = typing.get_origin(hint)
    if hint is float:
        return _is_finite_number
    if hint is int:
        return _is_wire_int
    if hint in (str, bool, bytes, type(None)):
        return _exactly(hint)
    if origin in (typing.Union, types.UnionType):
        options = [_checker(a) for a in typing.get_args(hint)]
        return lambda v: any(ok(v) for ok in options)
    if origin is tuple:
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return _homogeneous(args[0])
        items = [_checker(a) for a in args]
        return lambda v: (
            type(v) is tuple and len(v) == len(items) and all(ok(x) for ok, x in zip(items, v))
        )
    if isinstance(hint, type) and hint in KIND_OF:
        return _exactly(hint)
    raise UsageError(f"unsupported message field type {hint!r}")


def _homogeneous(hint: Any) -> Callable[[Any], bool]:
    """``tuple[X, ...]``; flat tuples of numbers are checked in C-speed passes."""
    if hint is float:
        return lambda v: type(v) is tuple and _finite_numbers(v)
    if hint is int:
        return lambda v: type(v) is tuple and _wire_ints(v)
    if hint is str:
        return lambda v: type(v) is tuple and set(map(type, v)) <= {str}
    item = _checker(hint)
    return lambda v: type(v) is tuple and all(map(item, v))


def _wire_ints(values: tuple[Any, ...]) -> bool:
    if not values:
        return True
    if not set(map(type, values)) <= {int}:
        return False
    return bool(INT_RANGE[0] <= min(values) and max(values) < INT_RANGE[1])


def _finite_numbers(values: tuple[Any, ...]) -> bool:
    """All ints in wire range or finite floats, checked in C-speed passes.

    Floats only: their sum is finite only if every one is (an inf or nan makes
    the sum inf or nan); a sum that overflows is checked item by item."""
    kinds = set(map(type, values))
    if not kinds <= {float, int}:
        return False
    if int in kinds:
        return all(map(_is_finite_number, values))
    return math.isfinite(sum(values)) or all(map(math.isfinite, values))


def _exactly(kind: type[Any]) -> Callable[[Any], bool]:
    return lambda v: type(v) is kind


_ARRAY_KINDS = (np.dtype(np.float64), np.dtype(np.int64), np.dtype(np.float64))

INT_RANGE = (-(2**63), 2**64)
"""Integers msgpack can carry: signed 64-bit up to unsigned 64-bit."""


def _is_finite_number(value: Any) -> bool:
    if type(value) is int:
        return INT_RANGE[0] <= value < INT_RANGE[1]
    return type(value) is float and math.isfinite(value)


def _is_wire_int(value: Any) -> bool:
    return type(value) is int and INT_RANGE[0] <= value < INT_RANGE[1]


def _describe(cls: type[Any], name: str) -> str:
    return str(typing.get_type_hints(cls)[name]).replace("typing.", "")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


@message("cbba.bids")
class BidTable:
    """CBBA phase-2 message: the sender's view of every task, aligned to a task catalogue.

    ``winning_bids[j]`` is y_kj, ``winners[j]`` is z_kj as a robot index (-1: none),
    ``timestamps[m]`` is s_km, the time of the sender's latest information from robot m.
    Task and robot indices follow the scenario's order, which every robot shares.
    """

    sender: int
    winning_bids: tuple[float, ...]
    winners: tuple[int, ...]
    timestamps: tuple[float, ...]

    @classmethod
    def of_arrays(
        cls,
        sender: int,
        winning_bids: npt.NDArray[np.float64],
        winners: npt.NDArray[np.int64],
        timestamps: npt.NDArray[np.float64],
    ) -> BidTable:
        """The table whose fields are these arrays' ``tolist()`` tuples, validated on the
        arrays: a 1-D float64 array lists exactly Python floats and an int64 one exactly
        Python ints in wire range, so finite bids and stamps and winners in the roster
        are the same rules as the field checks, item by item.  ``table_check.tuples_of``
        checks and builds a valid table in one compiled pass; the numpy checks after it
        name what is wrong with one that is not."""
        kinds = (winning_bids.dtype, winners.dtype, timestamps.dtype)
        if kinds != _ARRAY_KINDS or {winning_bids.ndim, winners.ndim, timestamps.ndim} != {1}:
            raise UsageError(f"cbba.bids: expected 1-D float64, int64, float64 arrays, got {kinds}")
        fields = table_check.tuples_of(sender, winning_bids, winners, timestamps)
        if fields is not None:  # checked and built in one compiled pass
            return cls._checked(sender, *fields)
        if type(sender) is not int or not (
            np.isfinite(winning_bids).all() and np.isfinite(timestamps).all()
        ):
            raise UsageError("cbba.bids: a sender that is not an int, or a bid or stamp not finite")
        _check_roster(sender, len(winning_bids), len(winners), len(timestamps))
        if winners.size:
            _check_winners(int(winners.min()), int(winners.max()), len(timestamps))
        return cls._checked(
            sender,
            tuple(winning_bids.tolist()),
            tuple(winners.tolist()),
            tuple(timestamps.tolist()),
        )

    @classmethod
    def of_fields(cls, sender: Any, winning_bids: Any, winners: Any, timestamps: Any) -> BidTable:
        """The table of these fields (in declaration order) as a peer sent them: the
        codec's constructor (``swarm.wire``).  Fields as our codec sends them -- float
        bids and stamps, int winners in the roster -- are checked in one compiled pass
        (``consensus.table_check``), the same rules as the field checks and
        ``_check``; anything else goes through those, which accept what is legal but
        rarer and raise ``UsageError`` naming what is not."""
        if not table_check.valid_fields(sender, winning_bids, winners, timestamps):
            return cls(
                sender=sender, winning_bids=winning_bids, winners=winners, timestamps=timestamps
            )
        return cls._checked(sender, winning_bids, winners, timestamps)

    @classmethod
    def _checked(
        cls,
        sender: int,
        winning_bids: tuple[float, ...],
        winners: tuple[int, ...],
        timestamps: tuple[float, ...],
    ) -> BidTable:
        """The table of fields its caller has checked by the same rules (``of_arrays``,
        ``of_fields``): built without running the checks again."""
        table = object.__new__(cls)
        object.__setattr__(table, "sender", sender)
        object.__setattr__(table, "winning_bids", winning_bids)
        object.__setattr__(table, "winners", winners)
        object.__setattr__(table, "timestamps", timestamps)
        return table

    def _check(self) -> None:
        winners = self.winners
        lowest, highest = (min(winners), max(winners)) if winners else (0, 0)
        _check_roster(self.sender, len(self.winning_bids), len(winners), len(self.timestamps))
        _check_winners(lowest, highest, len(self.timestamps))


def _check_roster(sender: int, n_bids: int, n_winners: int, n_robots: int) -> None:
    if n_bids != n_winners:
        raise UsageError("cbba.bids: winning_bids and winners differ in length")
    if sender < 0 or sender >= n_robots:
        raise UsageError(f"cbba.bids.sender: {sender} outside the robot roster")


def _check_winners(lowest: int, highest: int, n_robots: int) -> None:
    if lowest < -1 or highest >= n_robots:
        raise UsageError("cbba.bids.winners: a winner outside the robot roster")
