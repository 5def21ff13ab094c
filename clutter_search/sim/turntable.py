"""A simulated learning rig: one object alone on the shelf floor in front of the camera, turned by the world.

For ``clutter-search db learn --camera sim``. The camera looks at the
object as the model views of ``db build-sim`` do (the scene camera's pitch,
the object's centre on the left camera's optical axis) but from
``distance_m``; :meth:`SimTurntable.turn` sets the object's yaw so that the
view angle (0: front face toward the camera, counter-clockwise seen from
above) is the one asked for.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

from clutter_search.interfaces import StereoCamera
from clutter_search.sim.camera import Bumblebee2Config
from clutter_search.sim.objects import object_type
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec
from clutter_search.sim.world import SimWorld, pose_from_xyz_yaw

#: Where the object stands in the compartment (shelf frame, metres): centred, its front 15 cm behind the edge.
STAND_XY_M = (0.30, 0.15)


class SimTurntable:
    """A SimWorld holding only ``type_name`` at :data:`STAND_XY_M`; a context manager.

    distance_m: camera (left optical centre) to the object's centre, metres.
    camera_config: the camera; its mounting is replaced by the rig's. others: more things standing on the
    shelf (what an operator must not leave there). offset_m: the object stands this far to the right of
    the camera's axis, metres (an operator who put it off-centre).
    """

    def __init__(self, type_name: str, distance_m: float = 0.5, *,
                 camera_config: Bumblebee2Config = Bumblebee2Config(), noise: bool = True,
                 others: Sequence[ObjectPlacement] = (), offset_m: float = 0.0) -> None:
        self.type = object_type(type_name)
        x, y = STAND_XY_M
        pitch = math.radians(camera_config.pitch_deg)
        rig = (x + 0.5 * camera_config.baseline_m, y - distance_m * math.cos(pitch),
               0.5 * self.type.size_m[2] + distance_m * math.sin(pitch))
        self.xy_m = (x + offset_m, y)
        scene = SceneSpec(f"learn-{type_name}", (ObjectPlacement(type_name, 0, *self.xy_m, 0.0), *others))
        self.world = SimWorld(scene, camera_config=replace(camera_config, rig_xyz_shelf_m=rig), noise=noise,
                              settle_steps=0)
        self.key = scene.placements[0].key

    @property
    def camera(self) -> StereoCamera:
        return self.world.camera

    def turn(self, angle_deg: float) -> None:
        """Stand the object at the view angle ``angle_deg`` (degrees), at rest on the floor."""
        x, y = self.xy_m
        self.world.set_pose_shelf(self.key, pose_from_xyz_yaw(x, y, 0.5 * self.type.size_m[2] + 1e-3,
                                                              math.radians(angle_deg)))

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> SimTurntable:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
