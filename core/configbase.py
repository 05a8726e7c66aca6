"""The base class of every config section: strict types, no unknown keys, ranges declared.

A section with several backends is a discriminated union on its ``type`` key (``backends(...)``):
each backend's class holds only its own keys, so a key of another backend is an unknown key.
"""

from __future__ import annotations

import typing
from typing import Annotated, Any, TypeVar, Union

from pydantic import BaseModel, ConfigDict, Discriminator, Tag, TypeAdapter


class Section(BaseModel):
    """A config section. Unknown keys and wrong types are errors; ranges are declared with Field."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, validate_default=True)


S = TypeVar("S", bound=Section)


def _tag(cls: type[Section]) -> str:
    (tag,) = typing.get_args(cls.model_fields["type"].annotation)
    return str(tag)


def backends(*classes: type[Section]) -> Any:
    """The type of a section with several backends: one of ``classes``, chosen by its ``type``
    key; a section that leaves ``type`` out is the first class's backend (its default)."""
    default = _tag(classes[0])

    def pick(value: Any) -> Any:
        if isinstance(value, dict):
            return value.get("type", default)
        return getattr(value, "type", None)

    members = tuple(Annotated[cls, Tag(_tag(cls))] for cls in classes)
    return Annotated[Union[members], Discriminator(pick)]  # noqa: UP007  (a runtime tuple)


def backend_classes(annotation: Any) -> dict[str, type[Section]] | None:
    """``{type: class}`` of a ``backends(...)`` type, or of the union pydantic keeps as a field's
    annotation; None for anything else."""
    if typing.get_origin(annotation) is Annotated:
        annotation = typing.get_args(annotation)[0]
    if typing.get_origin(annotation) is not Union:
        return None
    out: dict[str, type[Section]] = {}
    for member in typing.get_args(annotation):
        cls = typing.get_args(member)[0] if typing.get_origin(member) is Annotated else member
        if not (isinstance(cls, type) and issubclass(cls, Section) and "type" in cls.model_fields):
            return None
        out[_tag(cls)] = cls
    return out


_ADAPTERS: dict[int, TypeAdapter[Any]] = {}


def _adapter(annotation: Any) -> TypeAdapter[Any]:
    adapter = _ADAPTERS.get(id(annotation))
    if adapter is None:
        adapter = _ADAPTERS[id(annotation)] = TypeAdapter(annotation)
    return adapter


def backend_config(annotation: Any, /, **keys: Any) -> Any:
    """Validate ``keys`` (with their ``type``) as the backend of ``annotation`` they name."""
    return _adapter(annotation).validate_python(keys)


def prune(data: dict[str, Any], cls: type[Section], *, keep: frozenset[str] = frozenset(),
          prefix: str = "") -> list[str]:
    """Delete from ``data`` (in place) the keys ``cls`` - and its sub-sections, and lists of them -
    does not have, but those in ``keep``; returns the dotted keys deleted."""
    dropped: list[str] = []
    for key in list(data):
        field = cls.model_fields.get(key)
        if field is None:
            if key not in keep:
                del data[key]
                dropped.append(prefix + key)
            continue
        value, ann = data[key], field.annotation
        elem = typing.get_args(ann)[0] if typing.get_origin(ann) is list and typing.get_args(ann) else None
        if isinstance(ann, type) and issubclass(ann, Section) and isinstance(value, dict):
            dropped += prune(value, ann, prefix=f"{prefix}{key}.")
        elif isinstance(elem, type) and issubclass(elem, Section) and isinstance(value, list):
            for i, item in enumerate(value):
                if isinstance(item, dict):
                    dropped += prune(item, elem, prefix=f"{prefix}{key}.{i}.")
    return dropped


def retype(section: Section, cls: type[S], **updates: Any) -> S:
    """``section`` as backend ``cls`` of its section (``model_copy`` cannot change a section's
    backend): the keys set in ``section`` that ``cls`` also has (another backend's are dropped,
    in sub-sections and lists of them too), then ``updates``, validated."""
    keys = section.model_dump(exclude_unset=True)
    prune(keys, cls)
    keys.pop("type", None)
    keys.update(updates)
    return cls.model_validate(keys)
