"""The real arm's way in is never blind: the real ur_rtde client against the loopback emulator, with an object
nobody told the arm about standing 10 cm in front of the face (the emulator's ``obstacle_box_base``).

The emulator stops a move under contact detection where the TCP meets the box (a contact, recorded with the
move's commanded speed) and turns any other move into it into a collision: a protective stop, as a real UR's
collision detection does. So the test tells a touch from a move at move speed into the object.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from clutter_search.interfaces import ArmFault
from conftest import KNOWN_FREE_M, patient_config
from hardware.ur_arm import URArm
from hardware.ur_config import URArmConfig
from hardware.ur_emulator.robot import EVENT_COLLISION

pytestmark = pytest.mark.hardware

#: the object's face, where perception put it (shelf frame, m)
FACE = np.array([0.30, 0.20, 0.08])
#: (lo, hi) corners, shelf frame, of what stands in front of it: its front 10 cm before the face
OBSTACLE_SHELF = ((0.26, 0.10, 0.0), (0.34, 0.14, 0.16))
MOVES = ("moveL", "moveJ")


def in_base(config: URArmConfig, lo, hi) -> list[list[float]]:
    """The (lo, hi) corners in base of the shelf-frame box lo..hi (the rig's shelf2base only turns axes)."""
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    base = (np.asarray(config.shelf2base) @ corners.T).T[:, :3]
    return [base.min(axis=0).tolist(), base.max(axis=0).tolist()]


def to_shelf(config: URArmConfig, pose_base) -> np.ndarray:
    """The position (3,) m, shelf frame, of a UR pose (6,) in base."""
    return (np.linalg.inv(config.shelf2base) @ np.append(np.asarray(pose_base)[:3], 1.0))[:3]


@pytest.fixture
def obstacle(controller):
    """The emulator with the unexpected object in place and no face of its own (only the box is met)."""
    host, admin = controller
    config = patient_config(gripper_output="standard:2", gripper_settle_s=0.05)
    admin.request("set", contact_distance_m=None, obstacle_box_base=in_base(config, *OBSTACLE_SHELF))
    return host, admin, config


def test_an_unexpected_object_before_the_face_is_met_at_touch_speed_and_blocks_the_remove(obstacle):
    host, admin, config = obstacle
    with URArm(host, config) as arm:
        # the map knows the way free only to the opening: the rest is covered by the touch
        result = arm.remove(FACE, "milk", free_to_m=0.0)
        assert not result.ok and result.removed_count == 0, result
        gap = re.match(r"blocked: the touch stopped (\d+) mm before the object's face", result.fault)
        grasp_y = FACE[1] - config.grasp_standoff_m
        assert gap and abs(int(gap[1]) - (grasp_y - OBSTACLE_SHELF[0][1]) * 1e3) <= 2, result.fault
        assert arm._fault is None  # not a fault: the arm takes the next command
    commands = admin.commands()
    contacts = [c for c in commands if c["name"] == "contactDetected"]
    assert len(contacts) == 1 and not [c for c in commands if c["cmd"] == EVENT_COLLISION]
    # met at the touch speed, at the object's front
    assert contacts[0]["speed"] == pytest.approx(config.touch_speed_mps)
    assert to_shelf(config, contacts[0]["pose"])[1] == pytest.approx(OBSTACLE_SHELF[0][1], abs=1e-3)
    # in front of the shelf by joints, at move speed only to the opening, the touch from there; back to the
    # opening, out in front of the shelf, home
    sent = [c for c in commands if c["name"] in MOVES]
    assert [c["name"] for c in sent] == ["moveJ", "moveL", "moveL", "moveL", "moveL", "moveJ"]
    assert sent[1]["speed"] == pytest.approx(config.move_speed_mps)
    assert to_shelf(config, sent[1]["target"])[1] == pytest.approx(0.0, abs=1e-9)
    assert sent[2]["speed"] == pytest.approx(config.touch_speed_mps)
    np.testing.assert_allclose(sent[3]["target"], sent[1]["target"], atol=1e-9)
    state = admin.request("state")
    np.testing.assert_allclose(state["q"], config.home_q, atol=1e-6)
    assert state["safety_mode"] == 1 and not state["moving"]
    # holds nothing: the suction went off before backing out, the payload never took the object's mass
    assert state["digital_out"] == 0
    assert {c["mass"] for c in commands if c["name"] == "setPayload"} == {config.payload_mass_kg}


def test_the_blind_approach_of_old_meets_the_same_object_at_move_speed(obstacle):
    """What the arm did before the map was asked (and does where the map wrongly says free): a collision."""
    host, admin, config = obstacle
    with URArm(host, config) as arm:
        with pytest.raises(ArmFault) as info:
            arm.remove(FACE, "milk", free_to_m=KNOWN_FREE_M)
    assert info.value.code == "protective_stop"
    collisions = [c for c in admin.commands() if c["cmd"] == EVENT_COLLISION]
    assert len(collisions) == 1 and collisions[0]["speed"] == pytest.approx(config.move_speed_mps)
    assert not [c for c in admin.commands() if c["name"] == "contactDetected"]


def test_a_push_meeting_an_unexpected_object_before_its_contact_is_blocked_and_pushes_nothing(obstacle):
    host, admin, config = obstacle
    contact = np.array([0.30, 0.23, 0.05])  # a segment's face about 3 cm before it, 13 cm behind the object
    with URArm(host, config) as arm:
        result = arm.push(contact, np.array([0.0, 1.0, 0.0]), 0.04, free_to_m=0.02)
        assert not result.ok and result.fault.startswith("blocked: the touch stopped"), result
    commands = admin.commands()
    contacts = [c for c in commands if c["name"] == "contactDetected"]
    assert len(contacts) == 1 and contacts[0]["speed"] == pytest.approx(config.touch_speed_mps)
    assert not [c for c in commands if c["cmd"] == EVENT_COLLISION]
    sent = [c for c in commands if c["name"] in MOVES]
    # transit, opening, as far as known free, the touch; no stroke: back off, out, transit, home
    assert [c["name"] for c in sent] == ["moveJ"] + ["moveL"] * 6 + ["moveJ"]
    assert to_shelf(config, sent[2]["target"])[1] == pytest.approx(0.02, abs=1e-9)
    np.testing.assert_allclose(sent[4]["target"], sent[2]["target"], atol=1e-9)
    np.testing.assert_allclose(admin.request("state")["q"], config.home_q, atol=1e-6)
