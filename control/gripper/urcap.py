"""Robotiq 2F-85 through the Robotiq Grippers URCap's socket (TCP port 63352 on the robot).

Protocol: a request is one line, ``SET VAR v [VAR v ...]\\n`` or ``GET VAR\\n``; the URCap answers
each with one reply and no line end: the three bytes ``ack``, or ``VAR value`` (public clients
check ``data == b'ack'`` on one ``recv``). Replies are parsed by that content, so a server that
does end them with ``\\n`` works too. Registers: ACT (activate), GTO (go to), ATR (automatic
release), POS, SPE, FOR (0-255, POS 0 = open), STA (0 reset, 1 activating, 3 active), PRE (echo of
the requested position), OBJ (0 moving, 1 stopped on an object while opening, 2 while closing, 3 at
the target with no object), FLT (fault code).
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from collections.abc import Callable

from control.config import RobotiqURCapConfig
from core.errors import HardwareError
from control.gripper.stroke import width_from_pos
from control.interface import Gripper, GripResult

logger = logging.getLogger(__name__)

STA_RESET = 0
STA_ACTIVE = 3
OBJ_MOVING = 0
OBJ_ON_OBJECT = (1, 2)
# After a reply that looks complete but has no line end, how long to wait for more of it. The URCap
# writes each reply in one send, so on its link the rest would already be there.
REPLY_SETTLE_S = 0.002

_PARTIAL, _SETTLE, _COMPLETE = "partial", "settle", "complete"
_GET_REPLY = re.compile(rb"[A-Z]{3} -?\d+")
_GET_PREFIX = re.compile(rb"[A-Z]{0,3}|[A-Z]{3} -?")


def _reply_state(buf: bytes, register: str | None) -> str:
    """Whether ``buf`` (no line end in it) is a whole reply, may be one, or needs more bytes."""
    if register is None:  # a SET: ``ack``, three bytes
        if buf == b"ack":
            return _COMPLETE
        return _PARTIAL if b"ack".startswith(buf) else _SETTLE
    if _GET_REPLY.fullmatch(buf):
        return _SETTLE
    return _PARTIAL if _GET_PREFIX.fullmatch(buf) else _SETTLE

# FLT codes of the 2F-85 manual (major faults 0x05-0x0F) -> what to do about them.
FAULTS: dict[int, str] = {
    5: "an action was delayed: the gripper must finish activating first",
    7: "the gripper was asked to move before it was activated",
    8: "the gripper is over its maximum operating temperature: let it cool down",
    9: "the gripper lost communication for over 1 s: check its cable",
    10: "the gripper's supply voltage is too low: check the tool power",
    11: "an automatic release is in progress",
    12: "internal fault: power-cycle the gripper, and contact Robotiq if it returns",
    13: "activation fault: make sure nothing blocks the fingers, then reactivate",
    14: "overcurrent: make sure nothing jams the fingers, then reactivate",
    15: "automatic release completed: reactivate the gripper",
}


class RobotiqURCapGripper(Gripper):
    """One socket to the URCap; any thread may call it.

    Each request-reply exchange takes ``_lock``; an operation of several exchanges (activate, a
    move) takes ``_op_lock`` as well, so operations never interleave, while a reading such as
    ``width_m`` (the scripted perception reads it every frame) waits one exchange, not a whole move.
    """

    def __init__(
        self,
        cfg: RobotiqURCapConfig,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.cfg = cfg
        self.name = f"RobotiqURCapGripper({cfg.host}:{cfg.port})"
        self._clock = clock
        self._sleep = sleep
        self._sock: socket.socket | None = None
        self._buf = b""
        self._lock = threading.RLock()  # one request and its reply
        self._op_lock = threading.Lock()  # one multi-exchange operation (activate, open, grasp)

    def closing_speed_mps(self) -> float:
        """The 2F-85's closing speed at the ``speed`` register: its manual gives 20 mm/s at 0 and
        150 mm/s at 255, taken as linear in between."""
        return 0.020 + (0.150 - 0.020) * self.cfg.speed / 255.0

    # -- protocol -----------------------------------------------------------------------------
    def _connect(self) -> socket.socket:
        if self._sock is None:
            try:
                self._sock = socket.create_connection((self.cfg.host, self.cfg.port), timeout=self.cfg.connect_timeout_s)
            except OSError as exc:
                raise HardwareError(
                    f"Cannot reach the Robotiq gripper at {self.cfg.host}:{self.cfg.port} ({exc}): check that the Robotiq "
                    "Grippers URCap is installed and the gripper is connected, and that gripper.host/port are right."
                ) from exc
            self._buf = b""
        return self._sock

    def _command(self, line: str, register: str | None = None) -> str:
        """Send one request, return its reply (``register``: the one a GET reads; None for a SET).

        Blocks up to ``gripper.connect_timeout_s``. Raises ``HardwareError`` on a time-out or a
        closed link (and drops the socket, so the next call reconnects).
        """
        with self._lock:
            sock = self._connect()
            try:
                sock.sendall(line.encode() + b"\n")
                return self._read_reply(sock, register)
            except OSError as exc:  # socket.timeout and ConnectionError are OSErrors
                self._drop()
                raise HardwareError(
                    f"The Robotiq URCap at {self.cfg.host}:{self.cfg.port} did not answer {' '.join(line.split()[:2])} ({exc}): "
                    "check that the gripper is connected and the URCap is running, then retry."
                ) from exc

    def _read_reply(self, sock: socket.socket, register: str | None) -> str:
        """One reply, by what the protocol sends rather than by a line end.

        The URCap answers every request with one reply and no line end (``ack``; ``VAR value``);
        other servers end it with ``\\n``. A line end, when one comes, ends the reply; otherwise
        ``ack`` is complete as it stands, and a ``VAR value`` (or anything else) once no more bytes
        follow within ``REPLY_SETTLE_S`` (the URCap writes a reply in one send). A line end that
        trails a reply already taken is skipped before the next one.
        """
        deadline = time.monotonic() + self.cfg.connect_timeout_s  # socket time, not the injected clock
        while True:
            self._buf = self._buf.lstrip(b"\r\n\t ")
            if b"\n" in self._buf:
                reply, self._buf = self._buf.split(b"\n", 1)
                return reply.decode(errors="replace").strip()
            state = _reply_state(self._buf, register)
            if state == _COMPLETE:
                reply, self._buf = self._buf, b""
                return reply.decode(errors="replace")
            # A complete-looking GET reply may still grow (more digits, a line end); wait briefly.
            settle = state != _PARTIAL
            timeout_s = REPLY_SETTLE_S if settle else deadline - time.monotonic()
            if timeout_s <= 0:
                raise socket.timeout("timed out")
            sock.settimeout(timeout_s)
            try:
                chunk = sock.recv(256)
            except socket.timeout:
                if not settle:
                    raise
                reply, self._buf = self._buf, b""
                return reply.decode(errors="replace").strip()
            if not chunk:
                raise ConnectionError("connection closed by the URCap")
            self._buf += chunk

    def _set(self, **registers: int) -> None:
        line = "SET " + " ".join(f"{k} {int(v)}" for k, v in registers.items())
        reply = self._command(line)
        if reply != "ack":
            raise HardwareError(f"The Robotiq URCap refused {line!r} (reply {reply!r}): reactivate the gripper and retry.")

    def _get(self, register: str) -> int:
        reply = self._command(f"GET {register}", register)
        parts = reply.split()
        if len(parts) != 2 or parts[0] != register or not parts[1].lstrip("-").isdigit():
            raise HardwareError(f"The Robotiq URCap answered {reply!r} to GET {register}: check gripper.port points at the URCap socket.")
        return int(parts[1])

    def _check_fault(self) -> None:
        code = self._get("FLT")
        if code:
            what = FAULTS.get(code, "an unknown fault")
            raise HardwareError(f"The Robotiq gripper reports fault {code}: {what}.")

    def _wait(self, register: str, done: Callable[[int], bool], timeout_s: float, what: str) -> int:
        deadline = self._clock() + timeout_s
        while True:
            value = self._get(register)
            if done(value):
                return value
            if self._clock() >= deadline:
                self._check_fault()
                raise HardwareError(
                    f"The Robotiq gripper did not {what} within {timeout_s:g} s ({register} = {value}): check that nothing "
                    "blocks the fingers and the gripper is powered, then retry."
                )
            self._sleep(self.cfg.poll_interval_s)

    # -- Gripper API ----------------------------------------------------------------------------
    def activate(self) -> None:
        """Activate unless already active (a reset would drop a held object).

        Blocks up to ``gripper.activate_timeout_s``; raises ``HardwareError`` on a fault or time-out.
        """
        with self._op_lock:
            if self._get("STA") == STA_ACTIVE and self._get("FLT") == 0:
                logger.info("%s already active", self.name)
                return
            self._set(ACT=0, ATR=0)
            self._wait("STA", lambda v: v == STA_RESET, self.cfg.activate_timeout_s, "reset")
            self._set(ACT=1)
            self._wait("STA", lambda v: v == STA_ACTIVE, self.cfg.activate_timeout_s, "finish activating")
            self._check_fault()
            logger.info("%s activated", self.name)

    def _move(self, pos: int) -> GripResult:
        with self._op_lock:
            self._set(POS=pos, SPE=self.cfg.speed, FOR=self.cfg.force, GTO=1)
            deadline = self._clock() + self.cfg.timeout_s
            self._wait("PRE", lambda v: v == pos, self.cfg.timeout_s, f"accept the target position {pos}")
            left = max(0.0, deadline - self._clock())
            obj = self._wait("OBJ", lambda v: v != OBJ_MOVING, left, "finish its move")
            self._check_fault()
            width = width_from_pos(self._get("POS"), self.cfg)
        return GripResult(object_detected=obj in OBJ_ON_OBJECT, width_m=width)

    def open(self) -> GripResult:
        """Open to the calibrated open position. Blocks up to ``gripper.timeout_s``."""
        return self._move(self.cfg.open_pos)

    def grasp(self) -> GripResult:
        """Close to the calibrated closed position or until an object stops the fingers."""
        return self._move(self.cfg.closed_pos)

    def width_m(self) -> float:
        return width_from_pos(self._get("POS"), self.cfg)

    def status(self) -> dict[str, int]:
        """STA, FLT, POS and OBJ, read only (for ``handover doctor``)."""
        with self._lock:
            return {r: self._get(r) for r in ("STA", "FLT", "POS", "OBJ")}

    def _drop(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock = None

    def close(self) -> None:
        with self._lock:
            self._drop()
