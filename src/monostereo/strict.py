"""The base of every pydantic model of monostereo's files: strict about booleans and numbers.

pydantic (lax mode) reads ``true`` as 1 for an ``int`` or ``float`` field, so that
``focal_length_mm = true`` became f = 1 mm. :class:`StrictModel` refuses a boolean where the
field does not admit one (also inside lists and tuples), and NaN or infinity in any number,
while keeping the lax conversions a TOML or JSON file needs (a list for a tuple, an integer
for a float). Unknown keys are refused (``extra="forbid"``); models are frozen.

>>> from pydantic import ValidationError
>>> class Camera(StrictModel):
...     focal_length_mm: float
...     flip: bool = False
>>> Camera(focal_length_mm=100).focal_length_mm
100.0
>>> try:
...     Camera(focal_length_mm=True)
... except ValidationError as exc:
...     print(exc.errors()[0]["msg"])
Value error, true is a boolean, not a number: give a number
>>> Camera(focal_length_mm=1, flip=True).flip
True
>>> try:
...     Camera(focal_length_mm=1, flip=1)
... except ValidationError as exc:
...     print(exc.errors()[0]["msg"])
Value error, 1 is not a boolean: give true or false

A key that moved is named in :attr:`StrictModel.renamed_keys` (old key of this table -> its
new place, dotted from the top of the file): the old spelling is refused with the error type
``renamed_key``, whose context names both (``io.config_models`` turns it into a
:class:`~monostereo.errors.RenamedKeyError`):

>>> class Planet(StrictModel):
...     renamed_keys = {"body": "planet.name"}
...     name: str = "moon"
>>> try:
...     Planet(body="mars")
... except ValidationError as exc:
...     err = exc.errors()[0]
...     print(err["type"], err["ctx"]["old"], "->", err["ctx"]["new"])
renamed_key body -> planet.name
"""

from __future__ import annotations

import math
import typing
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

__all__ = ["StrictModel"]


def _admits_bool(annotation: Any) -> bool:
    if annotation is bool or annotation is Any:
        return True
    if typing.get_origin(annotation) is typing.Literal:
        return any(isinstance(a, bool) for a in typing.get_args(annotation))
    return any(_admits_bool(a) for a in typing.get_args(annotation))


def _only_bool(annotation: Any) -> bool:
    """``bool`` or ``bool | None``: lax pydantic would read 1, "yes" or "on" as true."""
    if annotation is bool:
        return True
    args = typing.get_args(annotation)
    return bool(args) and typing.get_origin(annotation) in (typing.Union, getattr(__import__("types"), "UnionType", None)) \
        and all(a is bool or a is type(None) for a in args)


def _bad_value(v: Any, depth: int = 0) -> str | None:
    """Why ``v`` (a scalar, or a list/tuple of them) is not a number a file may give, or None."""
    if isinstance(v, bool):
        return f"{str(v).lower()} is a boolean, not a number: give a number"
    if isinstance(v, float) and not math.isfinite(v):
        return f"{v} is not a finite number: give a finite number"
    if isinstance(v, (list, tuple)) and depth < 4:
        for x in v:
            why = _bad_value(x, depth + 1)
            if why:
                return why
    return None


class StrictModel(BaseModel):
    """Base class of file models: no unknown keys, frozen, no boolean as a number, no NaN/inf."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    #: Keys this table once had -> where they live now (dotted from the top of the file).
    renamed_keys: ClassVar[dict[str, str]] = {}

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if cls.renamed_keys and isinstance(data, dict):
            for old, new in cls.renamed_keys.items():
                if old in data:
                    raise PydanticCustomError("renamed_key", "{old} is now {new}: rename the key",
                                              {"old": old, "new": new})
        return data

    @field_validator("*", mode="before")
    @classmethod
    def _strict_numbers(cls, v: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name) if info.field_name else None
        if field is None:
            return v
        if v is not None and not isinstance(v, bool) and _only_bool(field.annotation):
            raise ValueError(f"{v!r} is not a boolean: give true or false")
        if isinstance(v, bool) or isinstance(v, (list, tuple)):
            if _admits_bool(field.annotation):
                return v
        why = _bad_value(v)
        if why and not (isinstance(v, float) and _admits_nonfinite(field)):
            raise ValueError(why)
        return v


def _admits_nonfinite(field) -> bool:
    """A field may declare ``json_schema_extra={"allow_nonfinite": True}`` (none does today)."""
    extra = field.json_schema_extra
    return isinstance(extra, dict) and bool(extra.get("allow_nonfinite"))
