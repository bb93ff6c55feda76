"""argparse types shared by the benchmarks' flags.

Each converts one flag's text or raises ``argparse.ArgumentTypeError``, so a bad
value is argparse's one-line error naming the flag (exit 2), never a traceback
from deep inside a run.  ``from_usage`` adapts a parser that raises
``UsageError`` (the project's own, e.g. ``bench_live.parse_robots``).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from consensus.errors import UsageError


def whole(low: int) -> Callable[[str], int]:
    """An integer >= ``low``."""

    def parse(text: str) -> int:
        stripped = text.strip()
        digits = stripped[1:] if stripped.startswith("-") else stripped
        if not (digits.isdigit() and int(stripped) >= low):
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}")
        return int(stripped)

    return parse


def number(what: str, ok: Callable[[float], bool]) -> Callable[[str], float]:
    """A finite number that ``ok`` accepts; the error says it is expected to be ``what``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and ok(value)):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


seconds = number("a positive number of seconds", lambda value: value > 0)
milliseconds = number("a number of milliseconds >= 0", lambda value: value >= 0)
probability = number("a probability from 0 to 1", lambda value: 0 <= value <= 1)


def from_usage(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type from a parser raising UsageError (argparse prints its message)."""

    def convert(text: str) -> Any:
        try:
            return parse(text)
        except UsageError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert
