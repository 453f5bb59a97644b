"""What every config section shares: the strict, frozen :class:`Section` base (a misspelt key, NaN, inf or
a boolean for a number is an error where it is read) and the field types of vectors, quaternions and
planner-variant names.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationInfo,
    field_validator,
)


def _length(n: int, what: str) -> BeforeValidator:
    """A vector of ``n`` numbers, or the message ``3 coordinates [m], got 2`` (the field is named by the
    caller: ``campaign.starts_m[0]: ...``)."""

    def check(value: Any) -> Any:
        if isinstance(value, list | tuple):
            if len(value) != n:
                raise ValueError(f"{n} {what}, got {len(value)}")
        elif not isinstance(value, dict):
            raise ValueError(f"a list of {n} {what}, got {value!r}")
        return value

    return BeforeValidator(check)


Vec3 = Annotated[tuple[float, float, float], _length(3, "coordinates [m]"), Field(description="3-vector [m]")]
Quat = Annotated[
    tuple[float, float, float, float],
    _length(4, "components x, y, z, w"),
    Field(description="unit quaternion x, y, z, w"),
]


def _registered_variant(name: str) -> str:
    """A planner variant the registry knows (:mod:`branchbench.variants`; plugins included)."""
    from branchbench.config import variants

    if name not in variants.registry():
        raise ValueError(f"unknown planner variant {name!r} (valid: {', '.join(variants.names())})")
    return name


VariantName = Annotated[str, AfterValidator(_registered_variant)]


class Section(BaseModel):
    # allow_inf_nan=False: NaN or inf is an error where it is read, rather than "unset" (JSON null) later.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _strict_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        """``true`` is not 1: a boolean is accepted only where the field is a boolean. A whole float for an
        integer field (``1e20``) is passed on as an integer, so that its bound names the problem."""
        field = cls.model_fields.get(info.field_name or "")
        if field is None or bool in (field.annotation, *get_args(field.annotation)):
            return value
        is_int = int in (field.annotation, *get_args(field.annotation))
        if is_int and isinstance(value, float) and math.isfinite(value) and value.is_integer():
            return int(value)
        items = value if isinstance(value, list | tuple) else [value]
        flat = [y for x in items for y in (x if isinstance(x, list | tuple) else [x])]
        if any(isinstance(x, bool) for x in flat):
            raise ValueError("true/false given where a number is expected")
        return value
