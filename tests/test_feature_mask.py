"""Where perception looks for features: the image of the compartment (perception_cycle.compartment_mask).

Checked against the simulator's ground truth: every pixel of every object's
silhouette (its whole convex outline, occluded parts too) on random scenes
lies inside the mask, and the mask leaves out a large part of the image
(the shelf's walls), so it is worth having.
"""

from __future__ import annotations

import numpy as np
import pytest

from clutter_search.interfaces import ShelfGeometry
from clutter_search.perception_cycle import compartment_mask
from clutter_search.sim import Bumblebee2Config, SimWorld, random_scene, scene_by_name
from clutter_search.stereo import StereoRectifier


@pytest.mark.parametrize("scene", [scene_by_name("fridge-default"), random_scene(71, 10), random_scene(72, 12)])
def test_every_object_silhouette_is_inside_the_mask(scene):
    config = Bumblebee2Config().at_resolution(512, 384)
    with SimWorld(scene, camera_config=config) as world:
        rect = StereoRectifier(world.camera.calibration)
        mask = compartment_mask(world.shelf, world.cam2shelf, rect.K_rect, rect.image_size)
        assert mask is not None and mask.shape == (384, 512) and mask.dtype == np.uint8
        assert 0.3 < mask.mean() < 0.7  # the walls around the compartment are left out
        for key in world.instance_keys():
            silhouette = world.silhouette(key)
            assert silhouette.any(), key
            assert mask[silhouette].all(), f"{key}: {int((mask[silhouette] == 0).sum())} silhouette pixels outside"


def test_no_mask_when_the_box_fills_the_image_or_is_behind_the_camera():
    rect = StereoRectifier(Bumblebee2Config().at_resolution(512, 384).calibration())
    shelf = ShelfGeometry()
    # camera at the middle of the compartment looking in: corners behind it
    inside = np.eye(4)
    inside[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]
    inside[:3, 3] = [0.3, 0.2, 0.15]
    assert compartment_mask(shelf, inside, rect.K_rect, rect.image_size) is None
    # a huge compartment seen from its front: it covers every pixel
    front = inside.copy()
    huge = ShelfGeometry(width_m=50.0, depth_m=50.0, height_m=50.0)
    front[:3, 3] = [25.0, -0.3, 25.0]
    assert compartment_mask(huge, front, rect.K_rect, rect.image_size) is None
