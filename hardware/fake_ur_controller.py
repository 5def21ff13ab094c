"""Loopback Universal Robots controller emulator that the real ur_rtde client accepts.

Run as ``python -m hardware.fake_ur_controller --host 127.0.0.1``; it prints
``ready HOST`` once every port is open and serves until interrupted. The
emulator itself is the package ``hardware.ur_emulator`` (RTDE, dashboard,
robot model, sockets, admin channel); ``hardware.ur_emulator.process.EmulatorProcess``
runs this entry in a child process.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from hardware.ur_emulator.admin import ADMIN_PORT
from hardware.ur_emulator.server import FakeURController


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--host", default="127.0.0.1", help="loopback address to bind (127.x.y.z)")
    parser.add_argument("--port-offset", type=int, default=0, help="added to 29999/30001-30004")
    parser.add_argument("--admin-port", type=int, default=ADMIN_PORT)
    parser.add_argument("--contact-distance", type=float, default=0.03, help="metres of travel before contact")
    parser.add_argument("--safety-box", type=float, nargs=6, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
                        help="the controller's safety limits: the box (m, base) a pose must lie in for "
                             "isPoseWithinSafetyLimits (default: every reachable pose)")
    parser.add_argument("--time-scale", type=float, default=1.0, help="run moves this many times faster")
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s fake-ur: %(message)s")
    controller = FakeURController(args.host, args.port_offset, args.admin_port)
    controller.robot.state.contact_distance_m = args.contact_distance
    controller.robot.state.time_scale = args.time_scale
    if args.safety_box is not None:
        controller.robot.state.safety_box_base = (tuple(args.safety_box[:3]), tuple(args.safety_box[3:]))
    try:
        controller.start()
    except OSError as exc:
        print(f"fake UR controller: cannot bind {args.host}: {exc}", file=sys.stderr)
        return 1
    print(f"ready {args.host}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        controller.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
