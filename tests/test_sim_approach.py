"""A simulated episode (pybullet world, rendered stereo, real perception and map, the simulated UR5e) whose
first remove meets an obstacle the camera never saw, in the part of the way in its map did not know free.

A coffee can the database does not know stands in front and to the left of a milk carton: from the camera,
left of the arm, it hides part of the arm's straight way to the milk's face, so the map knows that way free
only part of the way (unknown segments do not block here, ``StateConfig.segments_block=False``, so the
planner goes for the milk at once; the can is clear of the arm's straight way). After the step's capture a
thin box is put on the arm's way in, 10 cm in front of the face, past where the map knew the way free: the
arm meets it at its guarded (touch) speed, holds nothing, reports ``blocked`` and is home again; the loop
goes on. The same with the map's knowledge thrown away (``free_to_m`` as if the way were known free: the
blind approach of old) meets it at the arm's cartesian speed.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

import clutter_search.wiring as wiring
from clutter_search.episode_log import read_episode
from clutter_search.kinematics import quat_from_matrix
from clutter_search.objectdb import ObjectDB, default_db_path, load_db
from clutter_search.search import SearchConfig
from clutter_search.search_state import GridMapper, StateConfig
from clutter_search.sim.arm_config import SimArmConfig
from clutter_search.sim.scenes import ObjectPlacement, SceneSpec

SCENE = SceneSpec("hidden-way", (
    ObjectPlacement("milk_carton", 0, 0.52, 0.30),
    ObjectPlacement("coffee_can", 0, 0.41, 0.10),  # unknown to the database: an unknown segment beside the way
))
#: the obstacle's front stands this far before the face, shelf y, m
IN_FRONT_M = 0.10
#: (width, depth, height) of the obstacle, m: thin enough to stand in the part of the way not known free
OBSTACLE_SIZE_M = (0.04, 0.02, 0.22)


class ObstacleOnTheWay:
    """Wraps the simulated arm: before the first remove, a box appears on its way in, IN_FRONT_M before the face.

    ``ignore_map``: hand the arm free_to_m as if the map knew the whole way free (the blind approach of old).
    Records what the arm was told and did.
    """

    def __init__(self, arm, ignore_map: bool) -> None:
        self.arm, self.ignore_map = arm, ignore_map
        self.obstacle: int | None = None
        self.told: dict = {}

    def remove(self, point_shelf, name, *, free_to_m=None):
        if self.obstacle is None:
            self.obstacle = self._place(np.asarray(point_shelf, dtype=float))
            self.told = {"point": np.asarray(point_shelf, dtype=float), "free_to_m": free_to_m}
            start = self._obstacle_shelf()
            if self.ignore_map:
                free_to_m = 1.0
        result = self.arm.remove(point_shelf, name, free_to_m=free_to_m)
        if "moved_m" not in self.told:
            self.told.update(result=result, hit_speed_mps=self.arm.motion.hit_speed_mps,
                             moved_m=float(np.linalg.norm(self._obstacle_shelf()[:2] - start[:2])),
                             home=np.allclose(self.arm.joint_positions(), self.arm.home_q, atol=1e-2),
                             held=self.arm.motion.attached)
        return result

    def _place(self, face: np.ndarray) -> int:
        w, d, h = OBSTACLE_SIZE_M
        centre = np.array([face[0], face[1] - IN_FRONT_M + d / 2, h / 2 + 1e-3])
        pose = self.arm.shelf2world.copy()
        pose[:3, 3] = (self.arm.shelf2world @ np.append(centre, 1.0))[:3]
        client = self.arm.client
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[w / 2, d / 2, h / 2], physicsClientId=client)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[w / 2, d / 2, h / 2], rgbaColor=[0.8, 0.2, 0.8, 1],
                                  physicsClientId=client)
        return p.createMultiBody(0.1, col, vis, pose[:3, 3].tolist(), quat_from_matrix(pose[:3, :3]),
                                 physicsClientId=client)

    def _obstacle_shelf(self) -> np.ndarray:
        pos = p.getBasePositionAndOrientation(self.obstacle, physicsClientId=self.arm.client)[0]
        return (np.linalg.inv(self.arm.shelf2world) @ np.append(pos, 1.0))[:3]

    def push(self, *args, **kwargs):
        return self.arm.push(*args, **kwargs)

    def __getattr__(self, name):
        if name == "arm":
            raise AttributeError(name)
        return getattr(self.arm, name)


def episode(tmp_path, monkeypatch, ignore_map: bool):
    """Run the two-step episode with the obstacle; (the wrapper's record, the log's first step)."""
    wrapped = {}
    wrap_devices = wiring.wrap_devices

    def with_obstacle(camera, arm, specs):
        camera, arm = wrap_devices(camera, arm, specs)
        wrapped["arm"] = ObstacleOnTheWay(arm, ignore_map)
        return camera, wrapped["arm"]

    monkeypatch.setattr(wiring, "wrap_devices", with_obstacle)
    monkeypatch.setattr(wiring, "GridMapper", lambda shelf, sizes: GridMapper(
        shelf, sizes, config=StateConfig(segments_block=False)))
    full = load_db(default_db_path())
    db = ObjectDB(full.path, tuple(e for e in full if e.name != "coffee_can"))
    spec = wiring.EpisodeSpec(scene=SCENE, planner="closest-first", resolution="full", arm_config=SimArmConfig(),
                              config=SearchConfig(frames=1, max_steps=1, save_images=False))
    _, run_dir = wiring.run_spec(spec, tmp_path, run_id="blind" if ignore_map else "guarded", db=db)
    return wrapped["arm"].told, read_episode(run_dir).steps[0]


@pytest.mark.parametrize("ignore_map", [False, True], ids=["map-says-where-free", "blind-of-old"])
def test_an_obstacle_where_the_map_did_not_know_free_is_met_at_touch_speed(tmp_path, monkeypatch, ignore_map):
    told, step = episode(tmp_path, monkeypatch, ignore_map)
    face_y = float(told["point"][1])
    # the map knew the way free only up to before where the obstacle stands: it is truly unseen there
    assert step["action"]["kind"] == "remove" and step["action"]["key"].startswith("milk_carton")
    assert told["free_to_m"] is not None and told["free_to_m"] == pytest.approx(step["approach_free_m"], abs=1e-4)
    assert told["free_to_m"] < face_y - IN_FRONT_M - 0.01, (told, face_y)
    result = told["result"]
    assert not result.ok and result.removed_count == 0 and result.fault.startswith("blocked: ")
    assert step["result"]["ok"] is False and step["result"]["fault"].startswith("blocked: ")
    assert told["held"] is None and told["home"]  # holds nothing, back home
    cfg = SimArmConfig()
    if not ignore_map:
        assert told["hit_speed_mps"] == pytest.approx(cfg.guarded_speed_mps)
        assert f"met at {cfg.guarded_speed_mps:.2f} m/s" in result.fault
    else:
        # the way of old: at the cartesian speed into the obstacle, which it shoves further
        assert told["hit_speed_mps"] == pytest.approx(cfg.cartesian_speed_mps)
    assert told["moved_m"] < 0.05
