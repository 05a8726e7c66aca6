"""The base class of every config section: strict types, no unknown keys, ranges declared."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Section(BaseModel):
    """A config section. Unknown keys and wrong types are errors; ranges are declared with Field."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, validate_default=True)
