"""Measure fault-to-ArmFault latency of URArm against the emulator, per injected fault.

Run as ``python -m hardware.fault_latency [--host 127.0.0.9] [--repeat 3]``.
Starts the emulator in its own process, and for each fault starts a slow
moveL, injects the fault and times how long URArm takes to raise ArmFault.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from clutter_search.interfaces import ArmFault
from hardware.ur_arm import URArm
from hardware.ur_config import URArmConfig
from hardware.ur_emulator.admin import AdminClient
from hardware.ur_emulator.process import EmulatorProcess
from hardware.ur_emulator.robot import FAULTS
from hardware.ur_plan import Step


def measure(host: str, admin: AdminClient, fault: str) -> tuple[float, str]:
    """Seconds from injection to ArmFault, and the fault code."""
    admin.request("reset")
    admin.request("clear_faults")  # the last run's fault stays in the emulator until cleared
    admin.request("set", q=list(URArmConfig().home_q))  # each slow move starts at home, inside the workspace
    with URArm(host) as arm:
        target = arm.tcp_pose().copy()
        target[2] -= 0.3
        out: dict = {}

        def move() -> None:
            try:
                arm._run(Step("moveL", target, 0.02, 0.5, "slow move"))
            except ArmFault as exc:
                out["t"], out["code"] = time.monotonic(), exc.code

        thread = threading.Thread(target=move)
        thread.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        admin.request("fault", fault=fault)
        thread.join(timeout=30.0)
        return out.get("t", float("inf")) - t0, out.get("code", "none")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default=None, help="loopback address (default: a free 127.x.y.z)")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    with EmulatorProcess(args.host) as emu:
        for fault in (f for f in FAULTS if f != "reduced"):  # reduced mode is a warning, not a stop
            runs = [measure(emu.host, emu.admin, fault) for _ in range(args.repeat)]
            lat = sorted(r[0] for r in runs)
            codes = sorted({r[1] for r in runs})
            print(f"{fault:16s} -> {','.join(codes):16s} latency min {lat[0]:.3f} s  max {lat[-1]:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
