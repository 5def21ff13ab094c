"""The driver's own halt path: a plain-socket connection to the UR dashboard server (port 29999).

``URArm`` keeps one open from connect to close, in its own process and
independent of the ur_rtde client process, so a halt (``stop``) gets out on
every fault, also when that process hangs or has died. Plain sockets with a
timeout on every call: nothing here can block longer than ``timeout_s``, and
nothing holds the GIL (ur_rtde's DashboardClient may do both on a dead link).
"""

from __future__ import annotations

import logging
import socket
import time

logger = logging.getLogger(__name__)

DASHBOARD_PORT = 29999


class DashboardHalt:
    """One dashboard connection to host: ``stop`` and ``program_running``, each bounded by timeout_s."""

    def __init__(self, host: str, timeout_s: float = 2.0) -> None:
        self.host, self.timeout_s = host, timeout_s
        self._sock: socket.socket | None = None
        self._reader = None
        self._connect()

    def _connect(self) -> None:
        self.close()
        self._sock = socket.create_connection((self.host, DASHBOARD_PORT), timeout=self.timeout_s)
        self._reader = self._sock.makefile("rb")
        self._reader.readline()  # "Connected: Universal Robots Dashboard Server"

    def request(self, line: str) -> str:
        """Send one dashboard command and return its reply line; one reconnect if the link broke (OSError)."""
        for attempt in (1, 2):
            try:
                if self._sock is None:
                    self._connect()
                self._sock.sendall((line + "\n").encode())
                reply = self._reader.readline()
                if not reply:
                    raise ConnectionError("dashboard server closed the connection")
                return reply.decode(errors="replace").strip()
            except OSError:
                self.close()
                if attempt == 2:
                    raise
        raise AssertionError("unreachable")

    def program_running(self) -> bool:
        """Whether a program runs (``running``: "Program running: true/false")."""
        return self.request("running").lower().endswith("true")

    def halt(self, confirm_timeout_s: float) -> tuple[bool, str]:
        """Send ``stop``, then wait up to confirm_timeout_s for the program to stop: (confirmed, what happened)."""
        try:
            reply = self.request("stop")
            if reply.lower().startswith("failed"):  # e.g. out of remote control: the dashboard may not stop
                return False, f"dashboard stop refused: {reply!r}"
            deadline = time.monotonic() + confirm_timeout_s
            while True:
                if not self.program_running():
                    return True, f"dashboard stop: {reply!r}; program stopped"
                if time.monotonic() > deadline:
                    return False, f"dashboard stop: {reply!r}; program still running after {confirm_timeout_s} s"
                time.sleep(0.02)
        except OSError as exc:
            return False, f"dashboard unreachable ({type(exc).__name__}: {exc})"

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock, self._reader = None, None
