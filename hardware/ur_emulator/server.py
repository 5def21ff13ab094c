"""The emulator's sockets: one listener per port on a loopback host, the script ports, and the connection faults.

``FakeURController`` binds RTDE (30004), the dashboard (29999), the script
ports (30001-30003) and the admin channel, each connection served on a
thread of its own, and runs the ``RobotModel``'s controller loop. A script
is "run" when it arrives. ``drop_connection`` closes every port (the admin
channel stays) until ``clear_faults``.

ur_rtde's RTDEControlInterface always uses ports 30004/30003/29999, so
parallel emulators need distinct loopback addresses (127.x.y.z), not port
offsets; ``port_offset`` exists for other clients.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading

from hardware.ur_emulator.admin import ADMIN_PORT, serve_admin
from hardware.ur_emulator.dashboard import DASHBOARD_PORT, serve_dashboard
from hardware.ur_emulator.robot import RobotModel
from hardware.ur_emulator.rtde import RTDE_PORT, serve_rtde

logger = logging.getLogger(__name__)

SCRIPT_PORTS = (30001, 30002, 30003)


class FakeURController:
    """The emulator: servers on one host, a 250 Hz controller loop, and fault injection."""

    def __init__(self, host: str = "127.0.0.1", port_offset: int = 0, admin_port: int = ADMIN_PORT) -> None:
        self.host = host
        self.port_offset = port_offset
        self.admin_port = admin_port
        self.robot = RobotModel()
        self._listeners: dict[int, socket.socket] = {}
        self._conns: set[socket.socket] = set()
        self._conns_lock = threading.Lock()
        self._stop = threading.Event()
        self._handlers = {RTDE_PORT: self._serve_rtde, DASHBOARD_PORT: self._serve_dashboard}
        for port in SCRIPT_PORTS:
            self._handlers[port] = self._serve_script

    @property
    def ports_open(self) -> bool:
        """False while a ``drop_connection`` fault holds the ports closed."""
        return bool(self._listeners)

    # ------------------------------------------------------------------ servers

    def start(self) -> None:
        """Open every port and start the controller loop."""
        self._open_listeners()
        admin = self._listen(self.admin_port)
        threading.Thread(target=self._accept_loop, args=(admin, self._serve_admin, None), daemon=True).start()
        threading.Thread(target=self.robot.run, args=(self._stop,), daemon=True).start()
        logger.info("fake UR controller on %s (offset %d, admin %d)", self.host, self.port_offset, self.admin_port)

    def shutdown(self) -> None:
        self._stop.set()
        self._close_listeners()
        self._drop_connections()

    def _listen(self, port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((self.host, port))
        s.listen(8)
        return s

    def _open_listeners(self) -> None:
        for port, handler in self._handlers.items():
            s = self._listen(port + self.port_offset)
            self._listeners[port] = s
            threading.Thread(target=self._accept_loop, args=(s, handler, port), daemon=True).start()

    def _close_listeners(self) -> None:
        for s in self._listeners.values():
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self._listeners.clear()

    def _drop_connections(self) -> None:
        with self._conns_lock:
            conns, self._conns = self._conns, set()
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def _accept_loop(self, listener: socket.socket, handler, port: int | None) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if port is not None:
                with self._conns_lock:
                    self._conns.add(conn)
            threading.Thread(target=self._run_handler, args=(handler, conn, port), daemon=True).start()

    def _run_handler(self, handler, conn: socket.socket, port: int | None) -> None:
        try:
            handler(conn, port)
        except (OSError, ConnectionError, struct.error, ValueError) as exc:
            logger.debug("connection on %s ended: %s", port, exc)
        finally:
            with self._conns_lock:
                self._conns.discard(conn)
            conn.close()

    # ----------------------------------------------------------------- handlers

    def _serve_rtde(self, conn: socket.socket, port: int | None) -> None:
        serve_rtde(conn, self.robot, self._stop)

    def _serve_dashboard(self, conn: socket.socket, port: int | None) -> None:
        serve_dashboard(conn, self.robot)

    def _serve_admin(self, conn: socket.socket, port: int | None) -> None:
        serve_admin(conn, self)

    def _serve_script(self, conn: socket.socket, port: int | None) -> None:
        # A script ends when the sender closes, or when a pause follows its final ``end``.
        conn.settimeout(0.05)
        buf = b""
        while not self._stop.is_set():
            try:
                chunk = conn.recv(65536)
                if not chunk:
                    if buf:
                        self.robot.start_script(buf.decode(errors="replace"), port)
                    return
                buf += chunk
            except TimeoutError:
                if buf.rstrip().endswith(b"end"):
                    self.robot.start_script(buf.decode(errors="replace"), port)
                    buf = b""

    # ------------------------------------------------------------------- faults

    def inject(self, fault: str) -> None:
        """Inject one of ``robot.FAULTS``; ``drop_connection`` also closes every port and connection."""
        self.robot.inject(fault)
        if fault == "drop_connection":
            self._close_listeners()
            self._drop_connections()

    def clear_faults(self) -> None:
        """Back to a healthy controller (ports open, stream on, remote, safety normal); keeps the record."""
        self.robot.clear_faults()
        if not self._listeners:
            self._open_listeners()

    def reset(self) -> None:
        """Clear faults, stop the program and forget the recorded commands."""
        self.robot.reset()
        self.clear_faults()
