"""The simulated fridge shelf: pybullet (DIRECT) world, camera and ground truth.

World frame: z up, ground at z = 0; the shelf frame is a pure translation of
it (``shelf2world``), its compartment floor ``SHELF_FLOOR_HEIGHT_M`` above
the ground. The compartment (floor, back, side walls, ceiling) has a second
level of the same height above it; both are panels with a faint plastic
grain so stereo finds texture on them. Object poses are of the object frame
(bounding-box centre, z up, front toward -y at yaw 0; see meshes.py).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet as p

from clutter_search.interfaces import ShelfGeometry
from clutter_search.kinematics import matrix_from_pos_quat, quat_from_matrix
from clutter_search.sim.camera import Bumblebee2Config, LightConfig, RenderResult, SimBumblebee2
from clutter_search.sim.glossy import GlossyBody, apply_washout
from clutter_search.sim.meshes import create_textured_visual, hull_points
from clutter_search.sim.objects import ObjectType, object_type
from clutter_search.sim.scenes import SceneSpec
from clutter_search.sim.shelf import BOARD_M, build_shelf

logger = logging.getLogger(__name__)

#: Height of the compartment floor above the ground, metres.
SHELF_FLOOR_HEIGHT_M = 0.80
#: Physics rate; settle() steps at this rate.
TIME_STEP_S = 1.0 / 240.0
#: Where removed objects go: a row on the ground behind the camera (shelf frame, metres).
_PARK_XY_M = (-0.6, -1.6)


@dataclass(frozen=True)
class InstanceTruth:
    """Ground truth of one object instance in the left image.

    pose_shelf: 4x4 float64 object -> shelf. bbox_px: (x0, y0, x1, y1)
    inclusive pixel bounds of its visible pixels, or None when none is
    visible. visible_fraction: visible pixels / pixels it would cover with
    nothing in front (0 when hidden or out of view).
    """

    key: str
    name: str
    instance: int
    pose_shelf: np.ndarray
    bbox_px: tuple[int, int, int, int] | None
    visible_fraction: float


def pose_from_xyz_yaw(x: float, y: float, z: float, yaw_rad: float) -> np.ndarray:
    """4x4 float64 pose: translation and rotation about z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    pose = np.eye(4)
    pose[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    pose[:3, 3] = (x, y, z)
    return pose


def _convex_mask(points_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """HxW bool: pixel centres (integer u, v) inside the convex hull of Nx2 points."""
    hull = cv2.convexHull(points_px.astype(np.float32)).reshape(-1, 2).astype(np.float64)
    mask = np.zeros((height, width), bool)
    x0, y0 = np.maximum(np.floor(hull.min(axis=0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(hull.max(axis=0)).astype(int), [width - 1, height - 1])
    if x1 < x0 or y1 < y0:
        return mask
    us, vs = np.meshgrid(np.arange(x0, x1 + 1, dtype=np.float64), np.arange(y0, y1 + 1, dtype=np.float64))
    inside = np.ones(us.shape, bool)
    area2 = np.sum(hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1])
    sign = 1.0 if area2 >= 0 else -1.0
    for (ax, ay), (bx, by) in zip(hull, np.roll(hull, -1, axis=0)):
        inside &= sign * ((bx - ax) * (vs - ay) - (by - ay) * (us - ax)) >= 0
    mask[y0 : y1 + 1, x0 : x1 + 1] = inside
    return mask


def _check_placements(scene: SceneSpec, shelf: ShelfGeometry) -> None:
    """ValueError naming the instance unless every placement stands inside the compartment."""
    for pl in scene.placements:
        obj = object_type(pl.type_name)
        if pl.level not in (0, 1):
            raise ValueError(f"scene {scene.name!r}: {pl.key} level must be 0 or 1, got {pl.level}")
        if not (0.0 < pl.x_m < shelf.width_m and 0.0 < pl.y_m < shelf.depth_m):
            raise ValueError(
                f"scene {scene.name!r}: {pl.key} at ({pl.x_m}, {pl.y_m}) m is outside the "
                f"{shelf.width_m} x {shelf.depth_m} m compartment"
            )
        if obj.size_m[2] >= shelf.height_m:
            raise ValueError(
                f"scene {scene.name!r}: {pl.key} is {obj.size_m[2]} m tall, the compartment {shelf.height_m} m"
            )


class SimWorld:
    """A shelf with objects in pybullet DIRECT, a simulated Bumblebee2 and ground truth.

    Use as a context manager (or call close()). The scene's objects are
    created at their placements and settled under gravity before the world
    is returned.
    """

    def __init__(
        self,
        scene: SceneSpec,
        *,
        shelf: ShelfGeometry = ShelfGeometry(),
        camera_config: Bumblebee2Config = Bumblebee2Config(),
        noise: bool = False,
        light: LightConfig = LightConfig(),
        settle_steps: int = 240,
    ) -> None:
        _check_placements(scene, shelf)
        self.scene = scene
        self.shelf = shelf
        # the scene's lamp (camera_effects: brightness drawn per scene when the lamp effect is on)
        light = camera_config.effects.scene_light(light, scene.name)
        self.light = light
        self.client = p.connect(p.DIRECT)
        try:
            self._setup(scene, camera_config, noise, light, settle_steps)
        except BaseException:
            self.close()
            raise

    def _setup(
        self, scene: SceneSpec, camera_config: Bumblebee2Config, noise: bool, light: LightConfig, settle_steps: int
    ) -> None:
        self.shelf2world = np.eye(4)
        self.shelf2world[2, 3] = SHELF_FLOOR_HEIGHT_M
        self._world2shelf = np.linalg.inv(self.shelf2world)
        p.setGravity(0, 0, -9.81, physicsClientId=self.client)
        p.setTimeStep(TIME_STEP_S, physicsClientId=self.client)
        self.shelf_body_ids: list[int] = []
        self._build_shelf()
        self._bodies: dict[str, int] = {}
        self._types: dict[str, ObjectType] = {}
        self._instances: dict[str, int] = {}
        self._parked: dict[str, int] = {}  # key -> parking slot
        for pl in scene.placements:
            self._add_object(pl.type_name, pl.instance, pl.x_m, pl.y_m, pl.yaw_deg, pl.level)
        self.camera = SimBumblebee2(
            self.client, camera_config, self.shelf2world, light, noise=noise, postprocess=self._postprocess,
        )
        self.cam2shelf = self.camera.cam2shelf
        if settle_steps:
            self.settle(settle_steps)

    # -- construction -----------------------------------------------------

    def _build_shelf(self) -> None:
        self.shelf_body_ids = build_shelf(self.client, self.shelf, self.shelf2world, SHELF_FLOOR_HEIGHT_M)

    def _add_object(self, type_name: str, instance: int, x: float, y: float, yaw_deg: float, level: int) -> int:
        obj = object_type(type_name)
        key = f"{type_name}#{instance}"
        z = level * (self.shelf.height_m + BOARD_M) + 0.5 * obj.size_m[2] + 1e-3
        pose = self.shelf2world @ pose_from_xyz_yaw(x, y, z, math.radians(yaw_deg))
        body = self._create_body(obj, pose)
        self._bodies[key] = body
        self._types[key] = obj
        self._instances[key] = instance
        return body

    def _create_body(self, obj: ObjectType, pose_world: np.ndarray) -> int:
        w, d, h = obj.size_m
        if obj.shape == "box":
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[w / 2, d / 2, h / 2], physicsClientId=self.client)
        else:
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=w / 2, height=h, physicsClientId=self.client)
        vis, tex = create_textured_visual(self.client, obj)
        body = p.createMultiBody(
            obj.mass_kg,
            col,
            vis,
            basePosition=pose_world[:3, 3].tolist(),
            baseOrientation=quat_from_matrix(pose_world[:3, :3]),
            physicsClientId=self.client,
        )
        p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=self.client)
        p.changeDynamics(
            body, -1, lateralFriction=0.6, rollingFriction=0.001, spinningFriction=0.001, physicsClientId=self.client
        )
        return body

    # -- access -------------------------------------------------------------

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect the pybullet client (idempotent)."""
        if self.client is not None and self.client >= 0:
            try:
                p.disconnect(physicsClientId=self.client)
            except p.error:
                pass
            self.client = -1

    def instance_keys(self) -> list[str]:
        """Keys ``name#instance`` of all objects, in scene order (removed ones included)."""
        return list(self._bodies)

    def body_id(self, key: str) -> int:
        """pybullet body unique id of an instance."""
        try:
            return self._bodies[key]
        except KeyError:
            raise KeyError(f"no instance {key!r}; have {', '.join(self._bodies)}") from None

    def object_type(self, key: str) -> ObjectType:
        """The ObjectType of an instance."""
        self.body_id(key)
        return self._types[key]

    def key_of_body(self, body_id: int) -> str | None:
        """Instance key of a pybullet body id, or None (shelf, arm, ...)."""
        for key, b in self._bodies.items():
            if b == body_id:
                return key
        return None

    def pose_shelf(self, key: str) -> np.ndarray:
        """4x4 float64: object frame -> shelf frame, now."""
        pos, quat = p.getBasePositionAndOrientation(self.body_id(key), physicsClientId=self.client)
        return self._world2shelf @ matrix_from_pos_quat(pos, quat)

    def set_pose_shelf(self, key: str, pose_shelf: np.ndarray) -> None:
        """Teleport an instance to a pose (4x4, object -> shelf), at rest."""
        pose = self.shelf2world @ pose_shelf
        body = self.body_id(key)
        p.resetBasePositionAndOrientation(
            body, pose[:3, 3].tolist(), quat_from_matrix(pose[:3, :3]), physicsClientId=self.client
        )
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def in_shelf(self, key: str) -> bool:
        """Whether the instance's centre is inside the compartment (either level);
        False once removed, or when an arm has taken it out."""
        x, y, z = self.pose_shelf(key)[:3, 3]
        s = self.shelf
        return 0.0 <= x <= s.width_m and 0.0 <= y <= s.depth_m and 0.0 <= z <= 2 * s.height_m + BOARD_M

    def remove(self, key: str) -> None:
        """Teleport an instance out of the shelf (onto the ground behind the camera)."""
        obj = self.object_type(key)
        slot = self._parked.setdefault(key, len(self._parked))
        x = _PARK_XY_M[0] + 0.25 * slot
        ground_z = -SHELF_FLOOR_HEIGHT_M + 0.5 * obj.size_m[2] + 1e-3
        self.set_pose_shelf(key, pose_from_xyz_yaw(x, _PARK_XY_M[1], ground_z, 0.0))

    def settle(self, steps: int = 240) -> None:
        """Step the physics ``steps`` times (``TIME_STEP_S`` each)."""
        for _ in range(int(steps)):
            p.stepSimulation(physicsClientId=self.client)

    # -- rendering and truth -------------------------------------------------

    def _glossy_bodies(self) -> list[GlossyBody]:
        return [GlossyBody(self._bodies[k], t, self.pose_shelf(k)) for k, t in self._types.items() if t.glossy]

    def _postprocess(self, render: RenderResult, cam2world: np.ndarray) -> np.ndarray:
        bodies = self._glossy_bodies()
        if not bodies:
            return render.bgr
        return apply_washout(render, self.camera.config.K, self._world2shelf @ cam2world, bodies, self.light)

    def _left_render(self) -> RenderResult:
        """The left view for the current state: the camera's render of it, made once per state."""
        return self.camera.render("left")

    def depth_truth(self) -> np.ndarray:
        """HxW float32 metric z in the left camera (far plane where nothing was hit)."""
        return self._left_render().z_m.copy()

    def segmentation(self) -> np.ndarray:
        """HxW int32 pybullet body id per left-image pixel (-1: nothing);
        map ids to keys with :meth:`key_of_body`."""
        return self._left_render().seg.copy()

    def silhouette(self, key: str) -> np.ndarray:
        """HxW bool: the pixels the instance would cover in the left image
        with nothing else in the world (projection of its convex mesh)."""
        obj = self.object_type(key)
        w, h = self.camera.config.image_size
        pts_obj = hull_points(obj)
        shelf2cam = np.linalg.inv(self.cam2shelf)
        obj2cam = shelf2cam @ self.pose_shelf(key)
        pts = pts_obj @ obj2cam[:3, :3].T + obj2cam[:3, 3]
        if np.any(pts[:, 2] <= self.camera.config.near_m):
            return np.zeros((h, w), bool)  # behind the camera (parked objects)
        uv = pts @ self.camera.config.K.T
        uv = uv[:, :2] / uv[:, 2:3]
        return _convex_mask(uv, w, h)

    def ground_truth(self) -> list[InstanceTruth]:
        """Per instance (scene order): pose, visible bbox and visible fraction in the left image."""
        seg = self._left_render().seg
        truths = []
        for key, body in self._bodies.items():
            visible = seg == body
            n_visible = int(visible.sum())
            bbox = None
            fraction = 0.0
            if n_visible:
                ys, xs = np.nonzero(visible)
                bbox = (int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max()))
                alone = int(self.silhouette(key).sum())
                fraction = min(1.0, n_visible / alone) if alone else 0.0
            truths.append(
                InstanceTruth(
                    key, self._types[key].name, self._instances[key], self.pose_shelf(key), bbox, round(fraction, 4)
                )
            )
        return truths
