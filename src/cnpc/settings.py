"""The base class of every settings object (one frozen, validated model per component).

Settings are pydantic models that are frozen (hashable, so they can key caches
and be closed over by jit-compiled functions), strict (a string is not a
number, a boolean is not a number), forbid unknown keys and refuse NaN and
infinity.  TOML arrays arrive as lists; they are turned into tuples before
validation so that fixed-length fields such as poses can be typed as tuples.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, model_validator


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
