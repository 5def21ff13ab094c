"""The emulator in a child process, on a loopback address of its own (tests, demos, fault_latency)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys

from hardware.ur_emulator.admin import AdminClient
from hardware.ur_emulator.rtde import RTDE_PORT


def free_loopback_host(port: int = RTDE_PORT, seed: int | None = None) -> str:
    """A 127.x.y.z address whose ``port`` is free: emulators in parallel runs do not collide."""
    base = os.getpid() if seed is None else seed
    for k in range(2, 250):
        host = f"127.{(base >> 8) % 250 + 2}.{base % 250 + 1}.{k}"
        with socket.socket() as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
        return host
    raise RuntimeError("no free loopback address for the emulator")


class EmulatorProcess:
    """``python -m hardware.fake_ur_controller`` in a child process.

    ``with EmulatorProcess() as emu:`` gives its address, ``emu.host``, and its admin channel, ``emu.admin``.
    """

    def __init__(self, host: str | None = None, *, time_scale: float = 1.0) -> None:
        self.host = host or free_loopback_host()
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "hardware.fake_ur_controller", "--host", self.host, "--time-scale", str(time_scale)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        line = self._proc.stdout.readline()
        if not line.startswith("ready"):
            self._proc.kill()
            raise RuntimeError(f"emulator did not start: {self._proc.stderr.read()}")
        self.admin = AdminClient(self.host)

    def close(self) -> None:
        self.admin.close()
        self._proc.kill()
        self._proc.wait()

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
