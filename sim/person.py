"""The scripted people of the MuJoCo cell: where the person's hand is, as a function of sim time.

A person stands at the start line, brings the object to one of the handover locations, holds it
still (``hold``) or sways it sideways (``sway``), and lets go once the gripper holds it; then the
hand withdraws. ``withdraw`` pulls the object back once the gripper comes close; ``never`` stays
out of every camera's view. The plan of a trial (location, delay, speed, sway phase) is drawn
from the trial's seed, so a seed gives the same person; the events that depend on the robot
(touch, release, withdraw trigger) are stamped in sim time by the world.

The hand frame ("wrist"): origin at the wrist, x from the wrist to the fingers (horizontal,
towards the robot), z the palm normal (up: the object stands on the palm, the fingers curled up
round the back half of its foot), y = z x x. The object frame is the hand frame moved to the object's base centre.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from core.types import Mat4
from sim.config import SimConfig
from sim.objects import ObjectSpec

# The palm: a box from the wrist along x (length 0.09 m, width 0.084 m, thickness 0.024 m); its
# front edge ends 4 cm in front of the object's axis, so the hand is behind and below the object
# as the robot sees it and the object's sides are free above its foot.
PALM_HALF_M = (0.045, 0.042, 0.012)
PALM_CENTRE_W = np.array([0.045, 0.0, 0.0])
# The object's base centre in the wrist frame: standing on the palm centre.
OBJECT_BASE_W = np.array([0.05, 0.0, PALM_HALF_M[2] + 0.001])
# Where the person of style ``never`` waits: below the floor, out of every view.
HIDDEN_M = np.array([1.5, 0.0, -1.5])
# After letting go the hand waits this long, then withdraws this far back towards the start.
WITHDRAW_WAIT_S = 0.1
HAND_WITHDRAW_M = 0.35


@dataclass(frozen=True)
class PersonPlan:
    """One trial's person, drawn from its seed."""

    style: str
    location_index: int | None
    start_m: NDArray[np.float64]  # object centre at the start line
    handover_m: NDArray[np.float64]  # object centre at the handover
    delay_s: float
    speed_mps: float
    sway_m: float
    sway_hz: float
    sway_phase_rad: float

    @cached_property
    def travel_s(self) -> float:
        # Cached: the world reads it every physics step (500 Hz), where the norm was the largest
        # part of the step's Python time.
        return float(np.linalg.norm(self.handover_m - self.start_m)) / self.speed_mps


def draw_plan(cfg: SimConfig, *, style: str, location: int | None, seed: int) -> PersonPlan:
    """The person of one trial: location ``location`` (or one drawn from ``seed``), jittered by the seed."""
    rng = np.random.default_rng(seed)
    n = len(cfg.locations_m)
    idx = int(rng.integers(n)) if location is None else int(location)
    if not 0 <= idx < n:
        raise ValueError(f"location {idx} is not an index into sim.locations_m (0..{n - 1})")
    jitter = rng.uniform(-1.0, 1.0, size=3) * cfg.jitter_m
    handover = np.asarray(cfg.locations_m[idx], dtype=np.float64) + jitter
    start = np.asarray(cfg.start_m, dtype=np.float64).copy()
    start[1] += handover[1]  # walk straight in towards the chosen location
    delay = max(0.0, cfg.delay_s + rng.uniform(-1.0, 1.0) * cfg.jitter_s)
    speed = cfg.approach_speed_mps * (1.0 + rng.uniform(-1.0, 1.0) * cfg.jitter_speed)
    phase = float(rng.uniform(0.0, 2 * np.pi))
    return PersonPlan(style=style, location_index=idx, start_m=start, handover_m=handover, delay_s=delay,
                      speed_mps=speed, sway_m=cfg.sway_m, sway_hz=cfg.sway_hz, sway_phase_rad=phase)


def hand_rotation(at_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Wrist-frame axes in the base frame for a hand at ``at_m``: x towards the robot base, z up."""
    x = -np.array([at_m[0], at_m[1], 0.0])
    n = float(np.linalg.norm(x))
    x = x / n if n > 1e-6 else np.array([-1.0, 0.0, 0.0])
    z = np.array([0.0, 0.0, 1.0])
    return np.column_stack([x, np.cross(z, x), z])


def object_centre_in_wrist(spec: ObjectSpec) -> NDArray[np.float64]:
    return OBJECT_BASE_W + np.array(spec.centre_m)


class Person:
    """The state of one trial's person; every method takes sim time since the trial started."""

    def __init__(self, plan: PersonPlan, spec: ObjectSpec, cfg: SimConfig) -> None:
        self.plan = plan
        self.spec = spec
        self.cfg = cfg
        self._c_w = object_centre_in_wrist(spec)
        self.R = hand_rotation(plan.handover_m)
        self._R_c_w = self.R @ self._c_w  # the object centre's offset from the wrist, base frame
        self._T_hand = np.eye(4)
        self._T_hand[:3, :3] = self.R
        # Events, stamped by the world in trial time (s).
        self.t_touched: float | None = None  # the gripper first touched the object: stop swaying
        self.t_withdraw: float | None = None  # style withdraw: pulled back from here
        self.t_release: float | None = None  # let go of the object
        self._T_release: Mat4 | None = None

    @property
    def hidden(self) -> bool:
        return self.plan.style == "never"

    def arrived(self, t: float) -> bool:
        return t >= self.plan.delay_s + self.plan.travel_s

    def object_target(self, t: float) -> NDArray[np.float64]:
        """Where the person holds the object's centre at trial time ``t``."""
        p = self.plan
        if self.hidden:
            return HIDDEN_M + self._c_w
        tm = t - p.delay_s
        if tm <= 0:
            return p.start_m.copy()
        if tm < p.travel_s:
            return p.start_m + (p.handover_m - p.start_m) * (tm / p.travel_s)
        pos = p.handover_m.copy()
        if p.style == "sway":
            ts = tm - p.travel_s
            if self.t_touched is not None:
                ts = min(ts, self.t_touched - p.delay_s - p.travel_s)
            lateral = self.R[:, 1]
            # Starts at zero offset when the person arrives (no jump), then sways sideways.
            s = np.sin(2 * np.pi * p.sway_hz * ts + p.sway_phase_rad) - np.sin(p.sway_phase_rad)
            pos = pos + lateral * p.sway_m * s
        if p.style == "withdraw" and self.t_withdraw is not None:
            back = p.start_m - p.handover_m
            back /= max(float(np.linalg.norm(back)), 1e-9)
            pos = pos + back * min(p.speed_mps * (t - self.t_withdraw), self.cfg.withdraw_distance_m)
        return pos

    def wrist_pose(self, t: float) -> Mat4:
        """``T_base_wrist`` at trial time ``t`` (after the release: the hand withdrawing)."""
        if self.t_release is not None and self._T_release is not None:
            T = self._T_release.copy()
            back = self.plan.start_m - self.plan.handover_m
            back[2] = 0.0
            back /= max(float(np.linalg.norm(back)), 1e-9)
            moved = min(max(0.0, t - self.t_release - WITHDRAW_WAIT_S) * self.cfg.hand_withdraw_speed_mps,
                        HAND_WITHDRAW_M)
            T[:3, 3] = T[:3, 3] + back * moved + np.array([0.0, 0.0, -0.3 * moved])
            return T
        T = self._T_hand.copy()
        T[:3, 3] = self.object_target(t) - self._R_c_w
        return T

    def release(self, t: float) -> None:
        self._T_release = self.wrist_pose(t)
        self.t_release = t
