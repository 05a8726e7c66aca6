"""A loopback stand-in for the Robotiq URCap socket (127.0.0.1, ephemeral port), for tests only.

It answers as the Robotiq Grippers URCap does, byte for byte: a request is one line; a ``SET VAR v
...`` is answered with the three bytes ``ack`` and a ``GET VAR`` with ``VAR value``, with no line
end (public clients of port 63352 check ``data == b'ack'`` on one ``recv``). ``line_end=b"\\n"``
is the variant of a server that ends its replies. It simulates the 2F-85's registers in real time:
activation delay, finger travel, an object that stops the fingers while closing (fixed, or asked of
a probe such as the scripted person), a fault code, a gripper that never finishes, and a URCap
that dies mid-run (``kill``).
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class FakeGripperBehaviour:
    activation_s: float = 0.05  # ACT 1 -> STA 3
    echo_delay_s: float = 0.01  # GTO 1 -> PRE echoes POS
    stroke_s: float = 0.1  # 0 -> 255 travel time
    object_pos: int | None = None  # closing stops here (OBJ 2)
    fault_on_move: int = 0  # FLT set when a move starts
    stuck: bool = False  # fingers never arrive (OBJ stays 0)
    never_activates: bool = False  # STA stays 1
    start_active: bool = False
    # Appended to every reply: the real URCap sends none; b"\n" is the line-ended variant.
    line_end: bytes = b""
    # Asked when a closing move starts: the register position where an object stops the fingers,
    # or None when there is nothing between them (overrides object_pos when given).
    object_pos_probe: Callable[[], int | None] | None = None


class FakeURCap:
    """Serve one client at a time on 127.0.0.1; ``port`` is the ephemeral port chosen."""

    def __init__(self, behaviour: FakeGripperBehaviour | None = None) -> None:
        self.b = behaviour or FakeGripperBehaviour()
        self.reg = {k: 0 for k in ("ACT", "GTO", "ATR", "POS", "SPE", "FOR", "STA", "PRE", "OBJ", "FLT")}
        if self.b.start_active:
            self.reg.update(ACT=1, STA=3, OBJ=3)
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._act_t: float | None = None
        self._move: tuple[float, int, int] | None = None  # (t0, start pos, requested pos)
        self._object_pos: int | None = self.b.object_pos
        self._conn: socket.socket | None = None
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind(("127.0.0.1", 0))
        self._srv.listen(4)
        self.port = self._srv.getsockname()[1]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True, name="fake-urcap")
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        try:
            self._srv.shutdown(socket.SHUT_RDWR)  # wakes the blocked accept()
        except OSError:
            pass
        self._srv.close()
        self._thread.join(2.0)

    def kill(self) -> None:
        """The URCap dies mid-run: the open connection is cut and nothing listens any more."""
        self._stop.set()
        conn = self._conn
        if conn is not None:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self.close()

    def __enter__(self) -> "FakeURCap":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- register simulation --------------------------------------------------------------------
    def _update(self) -> None:
        now = time.monotonic()
        r = self.reg
        if self._act_t is not None:
            if self.b.never_activates:
                r["STA"] = 1
            elif now - self._act_t >= self.b.activation_s:
                r["STA"], self._act_t = 3, None
            else:
                r["STA"] = 1
        if self._move is not None:
            t0, start, goal = self._move
            if now - t0 >= self.b.echo_delay_s:
                r["PRE"] = goal
            if self.b.stuck:
                r["OBJ"] = 0
                return
            travelled = int((now - t0) / self.b.stroke_s * 255)
            stop, obj = goal, 3
            if goal > start and self._object_pos is not None and start < self._object_pos < goal:
                stop, obj = self._object_pos, 2
            if goal >= start:
                pos = min(start + travelled, stop)
            else:
                pos = max(start - travelled, stop)
            r["POS"] = pos
            if pos == stop and r["PRE"] == goal:
                r["OBJ"], self._move = obj, None
            else:
                r["OBJ"] = 0

    def _handle(self, line: str) -> str:
        parts = line.split()
        with self._lock:
            self.lines.append(line)
            if parts and parts[0] == "GET" and len(parts) == 2 and parts[1] in self.reg:
                self._update()
                return f"{parts[1]} {self.reg[parts[1]]}"
            if parts and parts[0] == "SET" and len(parts) % 2 == 1:
                pairs = dict(zip(parts[1::2], (int(v) for v in parts[2::2])))
                self._update()
                for k, v in pairs.items():
                    if k != "POS":  # SET POS is the request; GET POS reports where the fingers are
                        self.reg[k] = v
                if pairs.get("ACT") == 0:
                    self.reg.update(STA=0, GTO=0, OBJ=0, FLT=0)
                    self._act_t = None
                elif pairs.get("ACT") == 1:
                    self._act_t = time.monotonic()
                if pairs.get("GTO") == 1:
                    if self.reg["STA"] != 3:
                        self.reg["FLT"] = 7  # moving before activation
                    else:
                        if self.b.fault_on_move:
                            self.reg["FLT"] = self.b.fault_on_move
                        goal = pairs.get("POS", self.reg["POS"])
                        if self.b.object_pos_probe is not None and goal > self.reg["POS"]:
                            self._object_pos = self.b.object_pos_probe()
                        self._move = (time.monotonic(), self.reg["POS"], goal)
                        self.reg["OBJ"] = 0
                return "ack"
            return "?"

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._srv.accept()
            except OSError:
                return
            self._conn = conn
            with conn:
                buf = b""
                while not self._stop.is_set():
                    try:
                        chunk = conn.recv(1024)
                    except OSError:
                        break
                    if not chunk:
                        break
                    buf += chunk
                    while b"\n" in buf:
                        raw, buf = buf.split(b"\n", 1)
                        try:
                            conn.sendall(self._handle(raw.decode().strip()).encode() + self.b.line_end)
                        except OSError:
                            break
