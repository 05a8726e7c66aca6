"""The real ur-rtde classes' signatures, read from the installed wheel, and a checker built on them.

ur-rtde is a pybind11 extension: ``inspect.signature`` cannot see into it, but pybind11 writes
every overload's signature as the first line(s) of the method's docstring, e.g.::

    servoL(self: rtde_control.RTDEControlInterface, arg0: list[float], arg1: float, ...) -> bool

``overloads`` parses those lines; ``check_call`` accepts or rejects a call the way pybind11's
overload resolution does (arity, keyword names, argument types), and ``check_return`` says
whether a value has the documented return type. The fakes in ``fake_rtde`` run every call
through both, so a backend that calls a method the real class lacks, with the wrong number of
arguments or the wrong types, fails in the tests exactly as it would on the robot.
"""

from __future__ import annotations

import datetime
import numbers
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Param:
    name: str
    type: str
    has_default: bool


@dataclass(frozen=True)
class Overload:
    params: tuple[Param, ...]  # without self
    returns: str

    @property
    def required(self) -> int:
        return sum(1 for p in self.params if not p.has_default)


def _split_top(text: str) -> list[str]:
    """Split at the commas that are not inside brackets (types like list[list[float]], defaults like <Flags.X: 1>)."""
    out, depth, cur = [], 0, []
    for ch in text:
        if ch in "[(<{":
            depth += 1
        elif ch in "])>}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    if "".join(cur).strip():
        out.append("".join(cur).strip())
    return out


def _parse_signature(line: str, name: str) -> Overload | None:
    m = re.match(rf"^(?:\d+\.\s+)?{re.escape(name)}\((.*)\)\s*->\s*(.+)$", line.strip())
    if m is None:
        return None
    params = []
    for i, part in enumerate(_split_top(m.group(1))):
        head, _, default = part.partition(" = ")
        pname, _, ptype = head.partition(": ")
        if i == 0 and pname == "self":
            continue
        params.append(Param(pname.strip(), ptype.strip(), bool(default)))
    return Overload(tuple(params), m.group(2).strip())


def overloads(cls: type, name: str) -> list[Overload]:
    """Every overload of ``cls.name`` as its docstring states it. Raises ``AttributeError`` if missing."""
    fn = getattr(cls, name)
    doc = fn.__doc__ or ""
    found = [o for o in (_parse_signature(line, name) for line in doc.splitlines()) if o is not None]
    if not found:
        raise ValueError(f"{cls.__name__}.{name} has no pybind11 signature in its docstring")
    return found


def public_methods(cls: type) -> list[str]:
    return sorted(n for n in dir(cls) if not n.startswith("_") and callable(getattr(cls, n)))


def matches_type(value: Any, type_str: str) -> bool:
    """Whether pybind11 would convert ``value`` to the C++ type behind ``type_str``."""
    if type_str == "float":
        return isinstance(value, numbers.Real) and not isinstance(value, (str, bytes))
    if type_str == "int":
        return isinstance(value, numbers.Integral) and not isinstance(value, bool) or isinstance(value, np.integer)
    if type_str == "bool":
        return isinstance(value, (bool, np.bool_))
    if type_str == "str":
        return isinstance(value, str)
    if type_str == "None":
        return value is None
    if type_str == "datetime.timedelta":  # pybind11's chrono caster also takes a float (seconds)
        return isinstance(value, (datetime.timedelta, float))
    m = re.match(r"^list\[(.+)\]$", type_str)
    if m is not None:  # pybind11's list caster takes any sequence but a string
        if isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray)):
            return False
        return all(matches_type(v, m.group(1)) for v in value)
    # An enum or a bound class: the value must be of a class with that name.
    return type(value).__name__ == type_str.rsplit(".", 1)[-1]


def _binds(o: Overload, args: tuple[Any, ...], kwargs: dict[str, Any]) -> bool:
    if len(args) > len(o.params):
        return False
    bound = {p.name: v for p, v in zip(o.params, args)}
    for k, v in kwargs.items():
        if k in bound or k not in {p.name for p in o.params}:
            return False
        bound[k] = v
    for p in o.params:
        if p.name not in bound:
            if not p.has_default:
                return False
            continue
        if not matches_type(bound[p.name], p.type):
            return False
    return True


def check_call(cls: type, name: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Overload:
    """The overload pybind11 would pick; ``TypeError`` (pybind11's own) when none accepts the call,
    ``AttributeError`` when the real class has no such method."""
    if not hasattr(cls, name):
        raise AttributeError(f"'{cls.__module__}.{cls.__name__}' object has no attribute '{name}'")
    cands = overloads(cls, name)
    for o in cands:
        if _binds(o, args, kwargs):
            return o
    given = ", ".join([type(a).__name__ for a in args] + [f"{k}={type(v).__name__}" for k, v in kwargs.items()])
    accepted = "; ".join(f"({', '.join(f'{p.name}: {p.type}' for p in o.params)}) -> {o.returns}" for o in cands)
    raise TypeError(f"{name}(): incompatible function arguments. The following argument types are supported: "
                    f"{accepted}. Invoked with: ({given})")


def check_return(value: Any, overload: Overload) -> bool:
    return matches_type(value, overload.returns)
