"""The base class of every settings object (one frozen, validated model per component).

Settings are pydantic models that are frozen (hashable, so they can key caches
and be closed over by jit-compiled functions), strict (a string is not a
number, a boolean is not a number), forbid unknown keys and refuse NaN and
infinity.  TOML arrays arrive as lists; they are turned into tuples before
validation so that fixed-length fields such as poses can be typed as tuples.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

MAX_ECHO = 60  # characters of a bad value that an error message repeats
MAX_COORDINATE = 1000.0  # m: the workspace is within ±1 km of the origin

Coordinate = Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)]
Point = Annotated[tuple[Coordinate, ...], Field(min_length=2, max_length=2)]
"""``[x, y]``, m, each within ±`MAX_COORDINATE`."""
Pose = Annotated[
    tuple[Annotated[float, Field(ge=-MAX_COORDINATE, le=MAX_COORDINATE)], ...], Field(min_length=3, max_length=3)
]
"""``[x, y, θ]``, m, m, rad, each within ±1000."""


def _as_tuples(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_as_tuples(item) for item in value)
    return value


class Settings(BaseModel):
    """Frozen, strict settings model; see the module docstring."""

    model_config = ConfigDict(
        extra="forbid",
        frozen=True,
        strict=True,
        allow_inf_nan=False,
        validate_default=True,
    )

    @model_validator(mode="before")
    @classmethod
    def _lists_to_tuples(cls, data: Any) -> Any:
        if isinstance(data, dict):
            return {key: _as_tuples(value) for key, value in data.items()}
        return data


def echo(value: Any) -> str:
    """``repr(value)`` cut to `MAX_ECHO` characters, for error messages that quote a bad value."""
    text = repr(list(value) if isinstance(value, tuple) else value)
    return text if len(text) <= MAX_ECHO else text[: MAX_ECHO - 3] + "..."


_PLAIN_KEY = re.compile(r"^[\w+-]{1,40}$")


def key_path(parts: Any) -> str:
    """``a.b.0`` for a key path, with any part that is not a plain name quoted (and cut) so it fits one line."""
    return ".".join(str(p) if _PLAIN_KEY.match(str(p)) else repr(str(p))[:40] for p in parts)


def describe(error: dict[str, Any], tags: frozenset[str] = frozenset()) -> str:
    """One line for one pydantic error: ``key.path: problem``.

    ``tags`` are the discriminated unions' kinds, which pydantic puts in the
    error's path and a user never wrote.
    """
    loc = [p for p in error["loc"] if not (isinstance(p, str) and p in tags)]
    kind, ctx, value = error["type"], error.get("ctx") or {}, error.get("input")
    path = key_path(loc)
    if kind == "extra_forbidden":
        return f"{path}: unknown key"
    if kind == "union_tag_invalid":
        return f"{path}.kind: unknown kind {echo(ctx.get('tag'))} (expected one of {ctx.get('expected_tags')})"
    if kind == "missing":
        return f"{path}: required key is missing"
    if kind == "finite_number":
        return f"{path}: must be a finite number (got {echo(value)})"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}[kind]
        bound = ctx.get("gt", ctx.get("ge", ctx.get("lt", ctx.get("le"))))
        return f"{path}: must be {op} {bound} (got {echo(value)})"
    if kind == "too_short":
        return f"{path}: needs at least {ctx.get('min_length')} items (got {ctx.get('actual_length')})"
    if kind == "too_long":
        return f"{path}: takes at most {ctx.get('max_length')} items (got {ctx.get('actual_length')})"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"{path or 'scenario'}: must be a table (got {echo(value)})"
    if kind in ("tuple_type", "list_type"):
        return f"{path or 'value'}: must be an array (got {echo(value)})"
    if kind == "value_error":
        return f"{path or 'scenario'}: {error['msg'].removeprefix('Value error, ')}"
    return f"{path or 'value'}: {error['msg'].lower()} (got {echo(value)})"


def first_problem(exc: ValidationError, tags: frozenset[str] = frozenset()) -> str:
    """The first problem of a validation error as one line, with a count of the others."""
    errors = exc.errors()
    line = describe(errors[0], tags)
    if len(errors) > 1:
        line += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
    return line


def shape_problem(data: Any, max_depth: int, max_items: int) -> str | None:
    """Why ``data`` nests deeper than ``max_depth`` or holds more than ``max_items`` values, or None.

    Walked without recursion, so that it can guard everything that recurses
    (validation, copying, TOML writing) against input built to exhaust the stack.
    """
    stack: list[tuple[Any, int, str]] = [(data, 0, "")]
    items = 0
    while stack:
        value, depth, path = stack.pop()
        if isinstance(value, dict):
            children = [(v, f"{path}.{k}" if path else str(k)) for k, v in value.items()]
            bad = next((k for k in value if not isinstance(k, str)), None)
            if bad is not None:
                return f"{path or 'scenario'}: keys must be strings (got {bad!r:.40})"
        elif isinstance(value, (list, tuple)):
            children = [(v, f"{path}[{i}]") for i, v in enumerate(value)]
        else:
            continue
        if depth >= max_depth:
            return f"{path or 'scenario'}: tables and arrays nest deeper than {max_depth} levels"
        items += len(children)
        if items > max_items:
            return f"{path or 'scenario'}: more than {max_items} values"
        stack.extend((child, depth + 1, where) for child, where in children)
    return None


def non_finite_key(data: Any, path: str = "") -> str | None:
    """The dotted key of the first NaN or infinity in nested dicts and lists (``""`` for ``data`` itself), or None."""
    if isinstance(data, dict):
        items: Iterator[tuple[str, Any]] = ((str(k), v) for k, v in data.items())
    elif isinstance(data, (list, tuple)):
        items = ((str(i), v) for i, v in enumerate(data))
    else:
        return path if isinstance(data, float) and not math.isfinite(data) else None
    for key, value in items:
        found = non_finite_key(value, f"{path}.{key}" if path else key)
        if found is not None:
            return found
    return None
