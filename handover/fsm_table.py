"""The handover state machine as data: its states, triggers, outcomes and transition table.

The enums are ``str``-valued, so a state, trigger or outcome compares equal to (and is written
into ``events.jsonl`` and ``summary.json`` as) the same string as before they were enums.
The set-down is part of the table: ``delivering`` is the carry to the pose above the table, then
``lowering`` (the guarded descent), ``unloading`` (easing off a press) and ``releasing`` (the
fingers open). ``handover fsm --diagram`` draws this table (``mermaid_diagram``).
"""

from __future__ import annotations

import enum
from typing import Any


class State(enum.StrEnum):
    IDLE = "idle"
    WAITING_FOR_OBJECT = "waiting_for_object"
    APPROACHING = "approaching"
    STANDOFF = "standoff"
    GRASPING = "grasping"
    RETRACTING = "retracting"
    DELIVERING = "delivering"  # the carry to the pose above the set-down spot
    LOWERING = "lowering"  # the guarded descent until the table pushes back
    UNLOADING = "unloading"  # pressed too hard: easing off upwards until the push falls
    RELEASING = "releasing"  # the fingers open on the table (or above it)
    HOMING = "homing"
    DONE = "done"
    ABORTED = "aborted"
    STOPPED = "stopped"


class Trigger(enum.StrEnum):
    BEGIN = "begin"
    OBJECT_SEEN = "object_seen"
    REACHED_STANDOFF = "reached_standoff"
    STABLE = "stable"
    GRASP_MISSED = "grasp_missed"
    GRASPED = "grasped"
    RETRACTED = "retracted"
    DESCEND = "descend"  # at the pose above the table, with a force reading: the guarded descent
    EASE_OFF = "ease_off"  # the arm stopped with the table still pushing back hard
    RELEASE = "release"  # the object is on the table (or no force reading: above it)
    DELIVERED = "delivered"
    HOMED = "homed"
    ABORT = "abort"
    GO_HOME = "go_home"
    SAFETY_STOP = "safety_stop"


class Outcome(enum.StrEnum):
    """What a trial ended as (``TrialOutcome.outcome``)."""

    DELIVERED = "delivered"
    DROPPED = "dropped"
    ABORTED = "aborted"
    FAILED = "failed"


STATES: list[State] = list(State)
# The states that follow the hand with _tracked_target, and so watch for a withdrawn object.
TRACKING_STATES = (State.APPROACHING, State.STANDOFF, State.GRASPING)
# The set-down, from the carry to the fingers opening: one "delivering" phase in the time budget.
SET_DOWN_STATES = (State.DELIVERING, State.LOWERING, State.UNLOADING, State.RELEASING)
# States from which a trial can still be aborted.
ACTIVE_STATES = [State.WAITING_FOR_OBJECT, *TRACKING_STATES, State.RETRACTING, *SET_DOWN_STATES]
# The states whose move gets one fresh start after the arm fell behind its trajectory.
RESTARTABLE_STATES = (State.RETRACTING, State.DELIVERING, State.LOWERING, State.UNLOADING, State.HOMING)


def _t(trigger: Trigger, source: State | list[State], dest: State) -> dict[str, Any]:
    src: str | list[str] = [s.value for s in source] if isinstance(source, list) else source.value
    return {"trigger": trigger.value, "source": src, "dest": dest.value}


TRANSITIONS: list[dict[str, Any]] = [
    _t(Trigger.BEGIN, State.IDLE, State.WAITING_FOR_OBJECT),
    _t(Trigger.OBJECT_SEEN, State.WAITING_FOR_OBJECT, State.APPROACHING),
    _t(Trigger.REACHED_STANDOFF, State.APPROACHING, State.STANDOFF),
    _t(Trigger.STABLE, State.STANDOFF, State.GRASPING),
    _t(Trigger.GRASP_MISSED, State.GRASPING, State.STANDOFF),
    _t(Trigger.GRASPED, State.GRASPING, State.RETRACTING),
    _t(Trigger.RETRACTED, State.RETRACTING, State.DELIVERING),
    _t(Trigger.DESCEND, State.DELIVERING, State.LOWERING),
    _t(Trigger.EASE_OFF, [State.DELIVERING, State.LOWERING], State.UNLOADING),
    _t(Trigger.RELEASE, [State.DELIVERING, State.LOWERING, State.UNLOADING], State.RELEASING),
    _t(Trigger.DELIVERED, State.RELEASING, State.HOMING),
    _t(Trigger.HOMED, State.HOMING, State.DONE),
    _t(Trigger.ABORT, list(ACTIVE_STATES), State.ABORTED),
    _t(Trigger.GO_HOME, State.ABORTED, State.HOMING),
    _t(Trigger.SAFETY_STOP, [s for s in STATES if s not in (State.DONE, State.STOPPED)], State.STOPPED),
]


def mermaid_diagram() -> str:
    """The machine as a Mermaid state diagram (``handover fsm --diagram``)."""
    lines = ["stateDiagram-v2", f"    [*] --> {State.IDLE.value}"]
    for t in TRANSITIONS:
        sources = t["source"] if isinstance(t["source"], list) else [t["source"]]
        for src in sources:
            lines.append(f"    {src} --> {t['dest']}: {t['trigger']}")
    lines += [f"    {State.DONE.value} --> [*]", f"    {State.STOPPED.value} --> [*]"]
    return "\n".join(lines)
