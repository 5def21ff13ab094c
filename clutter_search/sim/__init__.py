"""Simulated fridge shelf in pybullet (DIRECT): objects, scenes, a Bumblebee2, ground truth.

Entry points: :class:`SimWorld` builds a :class:`SceneSpec` (see
:data:`SCENES`, :func:`random_scene`) with a :class:`SimBumblebee2` stereo
camera; :func:`render_model_views` renders the object database's model views.
"""

# first: pybullet imported without its banner on stdout (every sim module imports it)
from clutter_search.sim.pybullet_quiet import pybullet  # noqa: F401  isort: skip
from clutter_search.sim.camera import Bumblebee2Config, LightConfig, SimBumblebee2
from clutter_search.sim.models import render_model_views
from clutter_search.sim.objects import ALL_TYPES, DISTRACTOR_TYPES, OBJECT_TYPES, TEXTURELESS_TYPES, ObjectType
from clutter_search.sim.scenes import SCENES, ObjectPlacement, SceneSpec, random_scene, scene_by_name
from clutter_search.sim.world import InstanceTruth, SimWorld

__all__ = [
    "ALL_TYPES",
    "DISTRACTOR_TYPES",
    "OBJECT_TYPES",
    "SCENES",
    "TEXTURELESS_TYPES",
    "Bumblebee2Config",
    "InstanceTruth",
    "LightConfig",
    "ObjectPlacement",
    "ObjectType",
    "SceneSpec",
    "SimBumblebee2",
    "SimWorld",
    "random_scene",
    "render_model_views",
    "scene_by_name",
]
