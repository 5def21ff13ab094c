"""Settings of the simulated UR5e (:class:`~clutter_search.sim.arm.SimArm`): mount, speeds, approaches, pushes.

Positions are metres in the shelf frame (x right, y into the shelf, z up from
the compartment floor); speeds are of the tcp unless a name says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from clutter_search.approach_plan import ApproachSettings
from clutter_search.sim import ur5e


@dataclass(frozen=True)
class SimArmConfig:
    """Mounting, speeds and motion parameters of the simulated UR5e."""

    #: origin of the robot base (DH frame 0), shelf frame, m
    base_xyz_shelf: tuple[float, float, float] = (0.30, -0.65, -0.20)
    #: base frame turned about shelf z, rad; -pi/2: at q = 0 the arm points into the shelf
    base_yaw_rad: float = -math.pi / 2
    #: tcp position of the home pose (clear of the camera's view), the cup facing away from the base, m
    home_tcp_shelf: tuple[float, float, float] = (0.75, -0.50, 0.0)
    #: transit and opening poses, push height and standoff, the turned/tilted approaches tried: shared with the
    #: real arm (``URArmConfig.approach``)
    approach: ApproachSettings = field(default_factory=ApproachSettings)
    #: the suction rod: 20 cm long so the wrist stays near the opening when reaching a face 30 cm deep
    tool: ur5e.ToolGeometry = field(default_factory=lambda: ur5e.ToolGeometry(radius_m=0.015, length_m=0.20))
    #: joint moves run at this fraction of the UR5e's joint speed limits
    joint_speed_fraction: float = 0.7
    #: speed of straight moves through the opening (approach, pull out, back out), m/s
    cartesian_speed_mps: float = 0.25
    #: speed of straight moves in front of the shelf (transit, carry to the drop zone), m/s
    free_speed_mps: float = 0.4
    #: speed of the remove's creep to the face, the lift and the moves near a touched body, m/s
    guarded_speed_mps: float = 0.05
    #: spacing of the IK waypoints along a straight tcp line, m
    waypoint_step_m: float = 0.01
    #: the remove's approach creeps at guarded speed from this far before the face, m
    approach_gap_m: float = 0.02
    #: a held object is lifted this much before it is pulled out, m
    lift_m: float = 0.01
    #: a held object is pulled out until its back is this far in front of the opening (y = 0), m
    pull_clearance_m: float = 0.03
    #: centre of the drop-zone rectangle beside the shelf; its z is the zone's surface height, m
    drop_zone_shelf: tuple[float, float, float] = (0.90, -0.40, -0.10)
    #: half sizes (x, y) of the drop-zone rectangle, m
    drop_zone_half_m: tuple[float, float] = (0.15, 0.15)
    #: a held object is let go with its bottom this far above the drop-zone surface, m
    drop_clearance_m: float = 0.03
    #: add a static tray at the drop zone
    drop_tray: bool = True
    #: hand each object dropped in the zone to ``world.remove`` (or delete its body) so drops do not pile up
    clear_dropped: bool = True
    #: arm poses this far apart along an approach are checked against the static bodies, m
    approach_check_step_m: float = 0.05
    #: with no collision-free approach, fault (``unreachable``) instead of taking the first reachable one
    refuse_colliding_approach: bool = True
    #: a push stops once the body turned this far about z (thesis 2-3: 3 frees a glossy face); None: full distance
    push_stop_turn_deg: float | None = 3.0
    #: a push also stops once the body tilts this far, before it falls over, deg
    push_max_tilt_deg: float = 4.0
    #: speed of the push's creep and stroke, m/s
    push_speed_mps: float = 0.03
    #: a push whose touched body ends (its far side along the push) more than this before the contact point met
    #: another object in front: ``blocked``, m. Not the real arm's ``URArmConfig.push_obstruction_m``, which
    #: measures where the touch stopped: the simulation knows the body it met, the real arm only its stop.
    push_body_short_m: float = 0.02
    #: a remove whose tool tip is stopped more than this before the face met something in front: ``blocked``, m
    remove_obstruction_m: float = 0.025
    #: after the first touch the cup moves this fraction of the body's half-width off its centre (turns it); 0: stays
    push_offcentre_fraction: float = 0.6
    #: the cup backs off the face this far before moving across the stroke, m
    push_retreat_m: float = 0.01
    #: a normal force on the cup of at least this is a touch, N
    contact_force_n: float = 0.5
    #: IK position residual accepted, m
    ik_pos_tol_m: float = 1e-4
    #: IK rotation residual accepted, rad
    ik_rot_tol_rad: float = 1e-3
    #: a straight line whose joint waypoints jump more than this passes a singularity (``unreachable``), rad
    max_joint_step_rad: float = 0.25
    #: pybullet position-control gain of the joint motors
    position_gain: float = 0.3
    #: after a trajectory, the joints get at most this long (sim time) to reach its last waypoint, s
    settle_timeout_s: float = 0.5
    #: a dropped object gets at most this long (sim time) to come to rest, s
    drop_settle_s: float = 1.5
    #: first IK seed of the ready pose in front of the shelf's middle (elbow up, wrist up), rad
    ready_seed_q: tuple[float, ...] = (0.0, -1.0, 1.6, -0.6, 1.5708, 0.0)
