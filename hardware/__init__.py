"""Real devices: Bumblebee2 capture, a UR arm over RTDE, and a loopback UR controller emulator.

Entry points pick real devices through ``make_arm`` and ``make_camera``
(simulated ones are built by the entry points from ``clutter_search.sim``);
imports are lazy so that ``hardware.rtde_worker`` (a spawned child process)
starts without numpy, OpenCV or pybullet.
"""

from __future__ import annotations

from typing import Any

ARM_SPECS = "ur:HOST | dry-run"
CAMERA_SPECS = "bumblebee2 | replay:DIR"


def make_arm(spec: str, *, config: Any = None):
    """An Arm for ``spec``: ``ur:HOST`` (URArm) or ``dry-run`` (DryRunArm); config: a URArmConfig or None."""
    if spec.startswith("ur:"):
        host = spec[3:]
        if not host:
            raise ValueError(f"arm spec {spec!r}: expected ur:HOST")
        from hardware.ur_arm import URArm

        return URArm(host, config)
    if spec == "dry-run":
        from hardware.dry_run import DryRunArm

        return DryRunArm(config)
    raise ValueError(f"arm spec {spec!r}: expected {ARM_SPECS}")


def make_camera(spec: str, *, config: Any = None):
    """A StereoCamera for ``spec``: ``bumblebee2`` (config: a BB2CaptureConfig or None) or ``replay:DIR``."""
    if spec == "bumblebee2":
        from hardware.bumblebee2 import Bumblebee2

        return Bumblebee2(config)
    if spec.startswith("replay:"):
        from hardware.replay import ReplayCamera

        return ReplayCamera(spec[len("replay:") :])
    raise ValueError(f"camera spec {spec!r}: expected {CAMERA_SPECS}")
