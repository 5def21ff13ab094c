"""The tool's part of URArm: TCP and payload set and read back, and the suction gripper with its vacuum switch.

A mixin of ``hardware.ur_arm.URArm``: it uses ``hardware.ur_channel.CommandChannel``'s
``_call`` (one request to the ur_rtde child, watched), ``_check_state`` / ``_state``
(the latest controller snapshot) and ``_raise`` (latch a fault and halt).
Frames: ``tcp_pose_flange`` and the payload's centre of gravity are in the
flange frame (metres, axis-angle).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from clutter_search.interfaces import ArmFault
from hardware.ur_config import URArmConfig, gripper_output_channel

logger = logging.getLogger(__name__)


class ToolControl:
    """setTcp / setPayload with read-back, the gripper output and the vacuum switch."""

    config: URArmConfig
    _state: dict
    #: whether the cup holds an object (the payload includes it)
    _holding: bool = False

    def _set_tool(self) -> None:
        """setTcp and setPayload from the config, read back; a controller that differs is refused."""
        tcp = np.asarray(self.config.tcp_pose_flange, dtype=float)
        self._call("setTcp", tcp)
        reported = np.asarray(self._call("getTCPOffset"), dtype=float)
        if reported.shape != (6,) or not np.allclose(reported, tcp, atol=1e-6):
            self._raise(ArmFault(f"the controller reports TCP offset {np.round(reported, 4).tolist()} after "
                                 f"setTcp({tcp.tolist()}): something else sets the tool", code="tool_mismatch"))
        self._set_payload(holding=False)

    def _set_payload(self, holding: bool) -> None:
        mass, cog = self.config.payload(holding)
        self._call("setPayload", mass, cog)
        deadline = time.monotonic() + self.config.stream_timeout_s + 0.5
        while True:
            self._check_state()
            got_mass, got_cog = self._state["payload_kg"], self._state["payload_cog"]
            if got_mass is None:
                logger.warning("the controller's RTDE has no payload outputs: setPayload(%.3f kg) not read back",
                               mass)
                return
            if abs(got_mass - mass) < 1e-4 and np.allclose(got_cog, cog, atol=1e-5):
                return
            if time.monotonic() > deadline:
                self._raise(ArmFault(f"the controller reports payload {got_mass:.3f} kg at "
                                     f"{np.round(got_cog, 4).tolist()} m after setPayload({mass:.3f}, "
                                     f"{np.round(cog, 4).tolist()})", code="tool_mismatch"))
            time.sleep(self.config.state_period_s)

    def _suction(self, on: bool) -> None:
        """Switch the gripper output; switching it off releases a held object (the payload drops back)."""
        kind, number = gripper_output_channel(self.config.gripper_output)
        self._call("io.setToolDigitalOut" if kind == "tool" else "io.setStandardDigitalOut", number, on)
        time.sleep(self.config.gripper_settle_s)
        if not on and self._holding:
            self._holding = False
            self._set_payload(holding=False)

    def _wait_vacuum(self) -> bool:
        """True once the vacuum switch reports vacuum (within vacuum_timeout_s); then the object is payload.

        Without a switch (vacuum_digital_in None) the grasp is taken as made, unchecked.
        """
        index, ok = self.config.vacuum_digital_in, True
        if index is not None:
            deadline = time.monotonic() + self.config.vacuum_timeout_s
            while not (ok := bool(self._state["digital_in"] >> index & 1)) and time.monotonic() < deadline:
                time.sleep(self.config.state_period_s)
                self._check_state()
        if ok:
            self._holding = True
            self._set_payload(holding=True)
        return ok
