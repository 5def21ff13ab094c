"""What a real device's settings still lack before an episode may move it.

``URArmConfig()`` and ``BB2CaptureConfig()`` construct without a rig: their
defaults are placeholders (the nominal shelf-to-base transform, no gripper,
no drop pose, the nominal home pose, no calibration) that are right for tests and the dry run and
wrong for any real cell. An episode with ``ur:HOST`` or ``bumblebee2``
refuses them (``wiring.run_spec``); each message says how to obtain the
value, with the section of docs/hardware.md that explains it.
"""

from __future__ import annotations

import numpy as np

from hardware.bumblebee2 import BB2CaptureConfig
from hardware.ur_config import DEFAULT_HOME_Q, DEFAULT_SHELF2BASE, URArmConfig

#: The first-run checklist; messages point at its sections.
DOC = "docs/hardware.md"

NO_ARM_CONFIG = (f"arm ur:HOST: no arm config; write one (URArmConfig fields as JSON) and pass it with "
                 f"--arm-config arm.json ({DOC}#the-arm-config)")
PLACEHOLDER_SHELF2BASE = (f"arm config: shelf2base is the placeholder DEFAULT_SHELF2BASE, not your rig's; "
                          f"measure it ({DOC}#measure-shelf2base)")
NO_GRIPPER = (f"arm config: no gripper configured (gripper_output is null), so a remove would grasp "
              f"nothing and report success; set it to the digital output that switches the suction, "
              f"\"standard:N\" or \"tool:N\" ({DOC}#gripper-and-drop-pose)")
PLACEHOLDER_HOME_Q = (f"arm config: home_q is the simulated rig's home (DEFAULT_HOME_Q; with your shelf it may "
                      f"stand over the compartment or in the camera's view); jog the arm to a pose clear of both, "
                      f"read its joints with `clutter-search arm check ur:HOST --no-move` and put them in home_q "
                      f"({DOC}#gripper-and-drop-pose)")
NO_DROP_Q = (f"arm config: a gripper is configured but drop_q is null, so objects would be released in front "
             f"of the shelf; jog the arm to the release pose, read its joints with `clutter-search arm check "
             f"ur:HOST --no-move` and put them in drop_q ({DOC}#gripper-and-drop-pose)")
NO_CALIBRATION = (f"camera bumblebee2: no stereo calibration; record raw board pairs and run "
                  f"`clutter-search calibrate`, then pass --calib calib.yml ({DOC}#stereo-calibration)")
NO_CAM2SHELF = (f"no cam2shelf: the simulated rig's camera mounting would be assumed; measure it with "
                f"`clutter-search calibrate extrinsics` and pass --cam2shelf cam2shelf.yml ({DOC}#measure-cam2shelf)")


def ur_arm_gaps(config: URArmConfig | None) -> list[str]:
    """Messages for each placeholder a real UR arm must not run with; [] when config is complete."""
    if config is None:
        return [NO_ARM_CONFIG, *ur_arm_gaps(URArmConfig())]
    gaps = []
    if np.allclose(config.shelf2base, DEFAULT_SHELF2BASE, rtol=0.0, atol=1e-9):
        gaps.append(PLACEHOLDER_SHELF2BASE)
    if np.allclose(config.home_q, DEFAULT_HOME_Q, rtol=0.0, atol=1e-9):
        gaps.append(PLACEHOLDER_HOME_Q)
    if config.gripper_output is None:
        gaps.append(NO_GRIPPER)
    elif config.drop_q is None:
        gaps.append(NO_DROP_Q)
    return gaps


def bumblebee2_gaps(config: BB2CaptureConfig | None) -> list[str]:
    """Messages for what a Bumblebee2 episode lacks; [] when config is complete."""
    if config is None or config.calibration_path is None:
        return [NO_CALIBRATION]
    return []
