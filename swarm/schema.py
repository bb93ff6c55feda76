"""Field readers for TOML tables that fail with the field's path and what was expected.

Every reader takes the table, the key and ``where`` (the path so far, e.g.
``robots[3]``) and raises ``UsageError("robots[3].speed: expected a positive
number, got \\"fast\\"")``.  ``closed`` rejects keys nobody reads, so a typo in a
scenario is an error, not a silently ignored setting.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from consensus.errors import UsageError

MISSING: Any = object()
MAX_COORD_M = 1e6
"""Largest |x| or |y| of a point, in metres: beyond any floor, and far enough from
the floats' limits that distances, travel times and scores stay finite."""


def read_toml(path: str | Path, error: type[UsageError] = UsageError) -> dict[str, Any]:
    """A TOML file's tables; ``error`` names the file when it is unreadable or not TOML."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None


def in_file(path: str | Path, exc: UsageError) -> UsageError:
    """``exc`` with the file named in front, unless it names it already."""
    message = str(exc)
    return UsageError(message if message.startswith(str(path)) else f"{path}: {message}")


def shown(value: Any) -> str:
    """A value as the user wrote it (JSON spelling: strings in double quotes)."""
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def path(where: str, key: str) -> str:
    """``where.key``, or just ``key`` at the top level."""
    return f"{where}.{key}" if where else key


def fail(where: str, key: str, expected: str, value: Any = MISSING) -> UsageError:
    got = "nothing" if value is MISSING else shown(value)
    return UsageError(f"{path(where, key)}: expected {expected}, got {got}")


def closed(table: Mapping[str, Any], allowed: Collection[str], where: str) -> None:
    """Reject keys that are not in ``allowed``."""
    for key in sorted(table):
        if key not in allowed:
            raise UsageError(
                f"{path(where, key)}: unknown key (expected one of {', '.join(sorted(allowed))})"
            )


def table(parent: Mapping[str, Any], key: str, where: str) -> Mapping[str, Any]:
    value = parent.get(key, {})
    if not isinstance(value, Mapping):
        raise fail(where, key, "a table", value)
    return value


def tables(parent: Mapping[str, Any], key: str) -> list[Mapping[str, Any]]:
    value = parent.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
        raise fail("", key, "an array of tables ([[" + key + "]])", value)
    return value


def number(
    t: Mapping[str, Any],
    key: str,
    where: str,
    default: Any = MISSING,
    *,
    positive: bool = False,
    minimum: float | None = None,
    maximum: float | None = None,
    allow_inf: bool = False,
) -> float:
    """A finite int or float (``inf`` only with ``allow_inf``), optionally bounded."""
    value = t.get(key, default)
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    ok = ok and (math.isfinite(value) or (allow_inf and value == math.inf))
    if ok and positive:
        ok = value > 0
    if ok and minimum is not None:
        ok = value >= minimum
    if ok and maximum is not None:
        ok = value <= maximum
    if not ok:
        words = _number_words(positive, minimum, maximum)
        raise fail(where, key, words, _raw(t, key))
    return float(value)


def integer(
    t: Mapping[str, Any],
    key: str,
    where: str,
    default: Any = MISSING,
    *,
    minimum: int | None = None,
    maximum: int | None = None,
) -> int:
    value = t.get(key, default)
    ok = isinstance(value, int) and not isinstance(value, bool)
    ok = ok and (minimum is None or value >= minimum) and (maximum is None or value <= maximum)
    if not ok:
        bounds = _bounds(minimum, maximum)
        raise fail(where, key, f"an integer{bounds}", _raw(t, key))
    return int(value)


def string(
    t: Mapping[str, Any],
    key: str,
    where: str,
    default: Any = MISSING,
    *,
    choices: Collection[str] | None = None,
) -> str:
    value = t.get(key, default)
    if not isinstance(value, str) or (choices is not None and value not in choices):
        expected = "a string" if choices is None else "one of " + " | ".join(choices)
        raise fail(where, key, expected, _raw(t, key))
    if not value and choices is None:
        raise fail(where, key, "a non-empty string", value)
    return value


def strings(t: Mapping[str, Any], key: str, where: str, default: Any = MISSING) -> list[str]:
    value = t.get(key, default)
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise fail(where, key, "an array of strings", _raw(t, key))
    return list(value)


def point(
    t: Mapping[str, Any], key: str, where: str, default: Any = MISSING
) -> tuple[float, float]:
    value = t.get(key, default)
    if not _is_point(value):
        raise fail(where, key, "a point [x, y] of two numbers", _raw(t, key))
    _near(value, where, key)
    return (float(value[0]), float(value[1]))


def points(
    t: Mapping[str, Any], key: str, where: str, default: Any = MISSING
) -> list[tuple[float, float]]:
    value = t.get(key, default)
    if not isinstance(value, list) or not all(_is_point(v) for v in value):
        raise fail(where, key, "an array of points [x, y]", _raw(t, key))
    for n, v in enumerate(value):
        _near(v, where, f"{key}[{n}]")
    return [(float(v[0]), float(v[1])) for v in value]


def polygons(t: Mapping[str, Any], key: str, where: str) -> list[tuple[tuple[float, float], ...]]:
    """An array of polygons, each an array of at least three points [x, y]."""
    value = t.get(key, [])
    if not isinstance(value, list):
        raise fail(where, key, "an array of polygons", value)
    out = []
    for n, poly in enumerate(value):
        if not isinstance(poly, list) or len(poly) < 3 or not all(map(_is_point, poly)):
            raise fail(where, f"{key}[{n}]", "an array of points [x, y]", poly)
        for v in poly:
            _near(v, where, f"{key}[{n}]")
        out.append(tuple((float(x), float(y)) for x, y in poly))
    return out


def interval(t: Mapping[str, Any], key: str, where: str) -> tuple[float, float]:
    """A pair [low, high] with low <= high (high may be inf)."""
    value = t.get(key, MISSING)
    ok = isinstance(value, list) and len(value) == 2
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ok = ok and math.isfinite(value[0]) and not math.isnan(value[1]) and value[0] <= value[1]
    if not ok:
        raise fail(where, key, "[earliest, latest] with earliest <= latest", _raw(t, key))
    return (float(value[0]), float(value[1]))


def _is_point(value: Any) -> bool:
    return (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        and all(math.isfinite(v) for v in value)
    )


def _near(point: list[Any], where: str, key: str) -> None:
    """Refuse a point farther than ``MAX_COORD_M`` from the origin on either axis."""
    if max(abs(point[0]), abs(point[1])) > MAX_COORD_M:
        raise fail(where, key, f"a point [x, y] within {MAX_COORD_M:g} m on each axis", point)


def _raw(t: Mapping[str, Any], key: str) -> Any:
    return t.get(key, MISSING)


def _bounds(minimum: float | None, maximum: float | None) -> str:
    if minimum is not None and maximum is not None:
        return f" from {minimum:g} to {maximum:g}"
    if minimum is not None:
        return f" >= {minimum:g}"
    if maximum is not None:
        return f" <= {maximum:g}"
    return ""


def _number_words(positive: bool, minimum: float | None, maximum: float | None) -> str:
    if positive:
        return "a positive number" + _bounds(None, maximum)
    return "a number" + _bounds(minimum, maximum)
