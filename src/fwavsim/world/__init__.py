"""Procedural scenes: generation (:mod:`fwavsim.world.scene`), MuJoCo geometry and the
semantic registry (:mod:`fwavsim.world.build`), classes (:mod:`fwavsim.world.semantics`)."""

from fwavsim.world.build import SCENE_GROUP, FreeSpace, SceneModel, add_scene
from fwavsim.world.scene import Scene, SceneObject, generate_scene
from fwavsim.world.semantics import CLASSES

__all__ = [
    "CLASSES",
    "SCENE_GROUP",
    "FreeSpace",
    "Scene",
    "SceneModel",
    "SceneObject",
    "add_scene",
    "generate_scene",
]
