"""Shared pieces of the schema: the strict base model, the error types, constrained
number types and the small cross-field helpers every section uses."""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Annotated, Any, Union

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, WrapValidator
from pydantic_core import InitErrorDetails

SCENARIO_DIR = Path(__file__).resolve().parent.parent / "scenarios"
BUILTIN_SCENARIOS = ("pool", "lake", "sea")
SAME_POINT_M = 1e-6
"""Two positions closer than this (m) are the same point."""
MAX_OBSTACLE_RADIUS_M = 5.0
"""Largest obstacle radius (m) the schema accepts."""
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")
"""A scenario ``name`` is a directory under ``--out``: no separators, not ``..``, not empty."""


class ConfigError(ValueError):
    """A scenario file or override that cannot be used; the message names the field."""


PositiveFloat = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegFloat = Annotated[float, Field(ge=0, allow_inf_nan=False)]
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
PositiveVec4 = Annotated[list[PositiveFloat], Field(min_length=4, max_length=4)]
NonNegVec4 = Annotated[list[NonNegFloat], Field(min_length=4, max_length=4)]


class Strict(BaseModel):
    """Base model: unknown keys are errors, the section is frozen, types are strict, floats finite.

    Frozen: a section is the settings the library receives, so nothing may assign to it (build a
    changed copy with ``model_copy(update=...)``). Strict: ``true`` is not the number 1.0 and
    ``6.0`` is not the integer 6 (an integer is still accepted for a float). Finite: ``.inf`` and
    ``.nan`` are refused everywhere.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class FieldRuleError(ValueError):
    """A cross-field rule broken at ``field`` (dotted, relative to the model that checks it)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message



Bounds = Annotated[list[FiniteFloat], Field(min_length=2, max_length=2)]


def _ordered_bounds(name: str, bounds: list[float], low: float, high: float | None) -> None:
    """``bounds = [lo, hi]`` with ``low <= lo <= hi (<= high)``; else :class:`FieldRuleError`."""
    lo, hi = bounds
    if not (low <= lo <= hi and (high is None or hi <= high)):
        upper = "" if high is None else f" <= {high:g}"
        raise FieldRuleError(name, f"[{lo:g}, {hi:g}] must satisfy {low:g} <= lo <= hi{upper}")


def _distinct_points(field: str, points: list, what: str) -> None:
    """Raise :class:`FieldRuleError` on ``field.j`` if points i < j lie within SAME_POINT_M."""
    for j, q in enumerate(points):
        for i in range(j):
            if math.dist(points[i], q) < SAME_POINT_M:
                index = j - 1 if field == "ring_offsets_m" else j
                raise FieldRuleError(f"{field}.{index}", f"{what} as AUV {i + 1} ({list(q)})")


def untag_kind(value: Any, handler):
    """Validate a ``kind`` union member; on failure drop the member's tag from each error path.

    Used by :func:`kind_union`, the type of a section with alternatives.

    Pydantic reports an error in a discriminated union at ``<field>.<tag>.<key>``; the key a user
    writes (YAML, ``--set``) is ``<field>.<key>``, so the tag is removed and the errors re-raised
    unchanged otherwise.
    """
    try:
        return handler(value)
    except ValidationError as exc:
        tag = value.get("kind") if isinstance(value, dict) else None
        errors = [
            InitErrorDetails(
                type=e["type"],
                loc=e["loc"][1:] if e["loc"][:1] == (tag,) else e["loc"],
                input=e["input"],
                ctx=e.get("ctx", {}),
            )
            for e in exc.errors()
        ]
        raise ValidationError.from_exception_data(exc.title, errors) from None


def default_kind(tag: str):
    """A before-validator giving a ``kind`` union's mapping without ``kind`` the tag ``tag``.

    Used by :func:`kind_union` with ``default="a"``: a mapping that names no ``kind``
    (``policy: {rollouts: 10}``) is validated as alternative ``a``, the default, as ``--set``
    walks it (:func:`dtrepro.config.loading._union_member`).
    """

    def with_kind(value: Any) -> Any:
        if isinstance(value, dict) and "kind" not in value:
            return {"kind": tag, **value}
        return value

    return with_kind


def kind_union(*members: type[BaseModel], default: str | None = None) -> Any:
    """The type of a section with alternatives told apart by ``kind``.

    Each member is a :class:`Strict` model with a one-value ``kind: Literal[...]`` tag, so a
    knob of another alternative is an unknown key; an error inside a member names the path a
    user writes (:func:`untag_kind`); with ``default``, a mapping that names no ``kind`` is that
    alternative (:func:`default_kind`).
    """
    parts: list[Any] = [Field(discriminator="kind"), WrapValidator(untag_kind)]
    if default is not None:
        parts.append(BeforeValidator(default_kind(default)))
    return Annotated[(Union[members], *parts)]  # noqa: UP007 - a runtime union of classes
