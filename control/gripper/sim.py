"""A simulated 2F-85: fingers travel at the stroke speed and stop on whatever the scene says is
between them. Time comes from the injected ``clock``/``sleep`` so a scripted scene can run it."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from control.config import SimGripperConfig
from core.errors import HardwareError
from control.interface import Gripper, GripResult

logger = logging.getLogger(__name__)


class SimGripper(Gripper):
    """``object_probe()`` returns the width in m of an object between the fingers, or None."""

    def __init__(
        self,
        cfg: SimGripperConfig,
        *,
        object_probe: Callable[[], float | None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self.name = "SimGripper"
        self._probe = object_probe
        self._clock = clock
        self._sleep = sleep
        self._lock = threading.Lock()
        self._active = False
        # The current move: width goes from _w0 to _w1 between _t0 and _t1 (clock seconds).
        self._w0 = self._w1 = cfg.stroke_m
        self._t0 = self._t1 = clock()

    def closing_speed_mps(self) -> float:
        return self.cfg.closing_speed_mps

    def activate(self) -> None:
        self._active = True

    def width_m(self) -> float:
        now = self._clock()
        with self._lock:
            if now >= self._t1 or self._t1 <= self._t0:
                return self._w1
            frac = (now - self._t0) / (self._t1 - self._t0)
            return self._w0 + frac * (self._w1 - self._w0)

    def _move(self, target_m: float, closing: bool) -> GripResult:
        if not self._active:
            raise HardwareError("The simulated gripper was asked to move before activate(): activate it first.")
        w_start = self.width_m()
        stop_m, detected = target_m, False
        if closing and self._probe is not None:
            w_obj = self._probe()
            if w_obj is not None and target_m < w_obj < w_start:
                stop_m, detected = w_obj, True
        duration_s = abs(w_start - stop_m) / self.cfg.stroke_m * self.cfg.sim_stroke_time_s
        if duration_s > self.cfg.timeout_s:
            raise HardwareError(f"The simulated gripper would take {duration_s:.2f} s, over gripper.timeout_s: raise it or sim_stroke_time_s down.")
        now = self._clock()
        with self._lock:
            self._w0, self._w1, self._t0, self._t1 = w_start, stop_m, now, now + duration_s
        if duration_s > 0:
            self._sleep(duration_s)
        with self._lock:
            # The move is over once the call returns, whatever the injected clock says.
            self._w0 = self._w1 = stop_m
            self._t0 = self._t1 = self._clock()
        logger.debug("simulated gripper at %.4f m, object %s", stop_m, detected)
        return GripResult(object_detected=detected, width_m=stop_m)

    def open(self) -> GripResult:
        return self._move(self.cfg.stroke_m, closing=False)

    def grasp(self) -> GripResult:
        return self._move(0.0, closing=True)

    def close(self) -> None:
        pass
