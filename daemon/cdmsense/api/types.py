"""Request field types that accept exactly what JSON Schema says they accept."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BeforeValidator


def _json_number_only(value: Any) -> Any:
    # Lax pydantic would read "720" as 720; JSON Schema's integer is a number, never a string.
    if isinstance(value, str | bool | bytes):
        raise ValueError("must be a JSON number, not a string or boolean")
    return value


JsonInt = Annotated[int, BeforeValidator(_json_number_only)]
"""An integer that may arrive as ``1373`` or ``1373.0`` (both valid JSON Schema integers)."""

JsonFloat = Annotated[float, BeforeValidator(_json_number_only)]
