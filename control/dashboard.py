"""A read-only probe of the UR dashboard server (TCP port 29999), plain text protocol.

Used by ``handover doctor`` and to pick the servo rate from the PolyScope version. A raw socket
is used rather than ur-rtde's DashboardClient so that every call has a hard time-out and an
unreachable host costs no more than ``timeout_s``.
"""

from __future__ import annotations

import logging
import re
import socket
import time
from dataclasses import dataclass

logger = logging.getLogger(__name__)

DASHBOARD_PORT = 29999


@dataclass(frozen=True)
class DashboardInfo:
    """What the dashboard says; ``None`` where the controller does not know the command (CB3)."""

    polyscope_version: tuple[int, int] | None
    remote_control: bool | None
    robot_mode: str | None
    safety_status: str | None


class DashboardProbe:
    """One connection to the dashboard server. Blocks at most ``timeout_s`` in all.

    Raises ``OSError`` (``socket.timeout`` included) when the host cannot be reached.
    """

    def __init__(self, host: str, *, timeout_s: float, port: int = DASHBOARD_PORT) -> None:
        self.host = host
        self.port = port
        self._deadline = time.monotonic() + timeout_s
        self._sock = socket.create_connection((host, port), timeout=self._remaining())
        self._buf = b""
        self._readline()  # "Connected: Universal Robots Dashboard Server"

    def _remaining(self) -> float:
        left = self._deadline - time.monotonic()
        if left <= 0:
            raise socket.timeout(f"dashboard server at {self.host} did not answer in time")
        return left

    def _readline(self) -> str:
        while b"\n" not in self._buf:
            self._sock.settimeout(self._remaining())
            chunk = self._sock.recv(1024)
            if not chunk:
                raise ConnectionError(f"dashboard server at {self.host} closed the connection")
            self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        return line.decode(errors="replace").strip()

    def ask(self, command: str) -> str:
        self._sock.settimeout(self._remaining())
        self._sock.sendall(command.encode() + b"\n")
        return self._readline()

    def info(self) -> DashboardInfo:
        version = parse_polyscope_version(self.ask("PolyscopeVersion"))
        remote: bool | None = None
        answer = self.ask("is in remote control").lower()
        if answer in ("true", "false"):
            remote = answer == "true"
        robot_mode = _after_colon(self.ask("robotmode"))
        safety = self.ask("safetystatus")
        if "could not understand" in safety.lower():
            safety = self.ask("safetymode")
        return DashboardInfo(version, remote, robot_mode, _after_colon(safety))

    def close(self) -> None:
        try:
            self._sock.close()
        except OSError:
            pass


def parse_polyscope_version(text: str) -> tuple[int, int] | None:
    """``URSoftware 5.11.1.108318 (Dec 13 2021)`` -> (5, 11); None when there is no version."""
    m = re.search(r"(\d+)\.(\d+)", text)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _after_colon(text: str) -> str | None:
    if "could not understand" in text.lower():
        return None
    return text.split(":", 1)[1].strip() if ":" in text else text.strip()
