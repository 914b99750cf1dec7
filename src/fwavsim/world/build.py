"""Scenes into MuJoCo (MjSpec) and back: geometry, the semantic registry of the compiled
model, moving objects' poses, and a free-space map.

Static objects become world bodies; moving ones mocap bodies (kinematic: they push, nothing
pushes them) whose poses :meth:`SceneModel.move` sets from their paths. Scene geoms are in
geom group :data:`SCENE_GROUP` (the ground plane too), so sensors can ray-cast the scene
without the vehicle; they collide with the vehicle and not with each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from scipy import ndimage

from fwavsim.world.appearance import Texture, texture_image
from fwavsim.world.scene import (
    BOX,
    CAPSULE,
    CYLINDER,
    GROUND_REFLECTIVITY,
    SPHERE,
    Scene,
    SceneObject,
)

SCENE_GROUP = 2  # geom group of the scene and the ground
SCENE_CONTYPE, SCENE_CONAFFINITY = 2, 0  # collide with geoms whose conaffinity has bit 2
_GEOM = {
    BOX: mujoco.mjtGeom.mjGEOM_BOX,
    CYLINDER: mujoco.mjtGeom.mjGEOM_CYLINDER,
    SPHERE: mujoco.mjtGeom.mjGEOM_SPHERE,
    CAPSULE: mujoco.mjtGeom.mjGEOM_CAPSULE,
}


def _quat_yaw(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


def _quat_euler(euler) -> list[float]:
    q = np.zeros(4)
    mujoco.mju_euler2Quat(q, np.asarray(euler, float), "XYZ")
    return q.tolist()


def add_scene(spec: mujoco.MjSpec, scene: Scene) -> None:
    """Add every object of ``scene`` to ``spec``: body ``obj/<name>``, geoms
    ``obj/<name>/<k>``. With an appearance, textured objects (and the ``ground`` geom, if
    the spec has one) get their materials, and its lights and ambient light replace the
    default light (see :func:`has_lights`)."""
    look = scene.appearance
    materials: dict[tuple[Texture, bool], str] = {}

    def material(tex: Texture, plane: bool = False) -> str:
        """The material of ``tex``: on a plane (the ground) a 2-D texture repeating every
        ``tile_m``; on a primitive a cube map, one tile per face (a 2-D texture on a box
        is projected along its z axis and streaks every vertical face)."""
        if (tex, plane) not in materials:
            name = f"appearance/{len(materials)}"
            image = texture_image(tex, look.texture_px)
            kind = mujoco.mjtTexture.mjTEXTURE_2D if plane else mujoco.mjtTexture.mjTEXTURE_CUBE
            t = spec.add_texture(
                name=name, type=kind, width=image.shape[1], height=image.shape[0], nchannel=3
            )
            t.data = image.tobytes()
            m = spec.add_material(
                name=name,
                rgba=[1.0, 1.0, 1.0, 1.0],
                texuniform=plane,
                texrepeat=[1.0 / tex.tile_m] * 2,
                specular=0.2,
            )
            m.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
            materials[tex, plane] = name
        return materials[tex, plane]

    for obj in scene.objects:
        body = spec.worldbody.add_body(
            name=f"obj/{obj.name}", pos=list(obj.position), quat=_quat_yaw(obj.yaw)
        )
        if obj.path is not None:
            body.mocap = True
        tex = None if look is None else look.textures.get(obj.instance_id)
        for k, part in enumerate(obj.parts):
            size = list(part.size) + [0.0] * (3 - len(part.size))
            geom = body.add_geom(
                name=f"obj/{obj.name}/{k}",
                type=_GEOM[part.kind],
                size=size,
                pos=list(part.pos),
                quat=_quat_euler(part.euler),
                rgba=list(part.rgba),
                group=SCENE_GROUP,
                contype=SCENE_CONTYPE,
                conaffinity=SCENE_CONAFFINITY,
            )
            if tex is not None:
                geom.material, geom.rgba = material(tex), [1.0, 1.0, 1.0, part.rgba[3]]
    if look is None:
        return
    ground = spec.geom("ground")
    if ground is not None and look.ground is not None:
        ground.material, ground.rgba = material(look.ground, plane=True), [1.0, 1.0, 1.0, 1.0]
    # The headlight (it follows the rendering camera) carries the ambient light only.
    spec.visual.headlight.ambient = [look.ambient] * 3
    spec.visual.headlight.diffuse = [0.0] * 3
    spec.visual.headlight.specular = [0.0] * 3
    for light in look.lights:
        spot = light.kind == "spot"
        spec.worldbody.add_light(
            pos=list(light.pos),
            dir=[0.0, 0.0, -1.0],
            diffuse=list(light.rgb),
            specular=[0.1] * 3,
            cutoff=60.0,
            exponent=2.0,
            type=mujoco.mjtLightType.mjLIGHT_SPOT if spot else mujoco.mjtLightType.mjLIGHT_POINT,
        )


def has_lights(scene: Scene | None) -> bool:
    """Whether ``scene`` brings its own lights (an appearance): then the builder adds none."""
    return scene is not None and scene.appearance is not None


@dataclass
class SceneModel:
    """The scene in a compiled model: ``geom_instance`` / ``geom_class`` (ngeom,) give each
    geom's instance id and class id (0: not a scene object, e.g. the vehicle or ground);
    ``objects[i - 1]`` is instance ``i``; ``body`` its body id, ``mocap`` its mocap index
    (-1 for static objects)."""

    scene: Scene
    geom_instance: np.ndarray
    geom_class: np.ndarray
    body: np.ndarray
    mocap: np.ndarray
    geom_reflectivity: np.ndarray  # (ngeom,) diffuse reflectivity (LiDAR intensity)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, scene: Scene) -> SceneModel:
        """The :class:`SceneModel` of ``scene`` in ``model`` (compiled from a spec that
        :func:`add_scene` gave ``scene``): its bodies and geoms found by name, each geom's
        instance, class and reflectivity; the ``ground`` geom gets class 1 (structure)."""
        inst = np.zeros(model.ngeom, dtype=np.int32)
        klass = np.zeros(model.ngeom, dtype=np.int32)
        refl = np.full(model.ngeom, GROUND_REFLECTIVITY)
        body = np.zeros(len(scene.objects), dtype=np.int32)
        mocap = np.full(len(scene.objects), -1, dtype=np.int32)
        for i, obj in enumerate(scene.objects):
            b = model.body(f"obj/{obj.name}").id
            body[i] = b
            mocap[i] = model.body_mocapid[b]
            for k in range(len(obj.parts)):
                g = model.geom(f"obj/{obj.name}/{k}").id
                inst[g], klass[g], refl[g] = obj.instance_id, obj.class_id, obj.reflectivity
        ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        if ground >= 0:
            klass[ground] = 1  # structure, no instance (the floor has no box)
        return cls(scene, inst, klass, body, mocap, refl)

    def move(self, data: mujoco.MjData, t: float) -> None:
        """Set every moving object's mocap pose to its path's pose at time ``t`` [s]."""
        q, euler = self._quat, self._euler
        for k, path in self._moving:
            pos, yaw, swing = path.pose(t)
            data.mocap_pos[k] = pos
            euler[0], euler[2] = swing, yaw
            mujoco.mju_euler2Quat(q, euler, "XYZ")
            data.mocap_quat[k] = q

    def __post_init__(self) -> None:
        objects = self.scene.objects
        self._moving = [
            (int(self.mocap[i]), o.path) for i, o in enumerate(objects) if o.path is not None
        ]
        self._quat, self._euler = np.zeros(4), np.zeros(3)
        local = [o.local_box() for o in objects]
        self._centre = np.array([c for c, _ in local]).reshape(-1, 3)
        self._size = 2 * np.array([h for _, h in local]).reshape(-1, 3)
        self._ids = np.array([[o.instance_id, o.class_id] for o in objects], float).reshape(-1, 2)

    def boxes(self, data: mujoco.MjData, rows: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Oriented bounding box of every instance now (from the scene's ground truth, not
        from any sensor data), or of the objects ``rows`` only (indices into the scene's
        objects, instance id - 1): rows of instance id, class id, centre (3) [m], size (3)
        (full edge lengths) [m], quaternion w, x, y, z (box-to-world), world frame."""
        body = self.body[rows]
        rot = data.xmat[body].reshape(-1, 3, 3)
        centre = data.xpos[body] + np.einsum("nij,nj->ni", rot, self._centre[rows])
        return np.hstack([self._ids[rows], centre, self._size[rows], data.xquat[body]])


class FreeSpace:
    """Occupancy of the static scene on a voxel grid of ``resolution_m`` [m], from every
    part's world bounding box (conservative); moving objects are not in it.

    :meth:`is_free` (a sphere of ``clearance_m`` around a point is clear of objects and
    inside the scene bounds) and :meth:`reachable` (a path of free voxels links two
    points, flood fill) serve trajectory and episode code.
    """

    def __init__(self, scene: Scene, resolution_m: float = 0.05, ground_m: float = 0.0):
        lo, hi = scene.bounds
        self.lo, self.res = np.asarray(lo, float), float(resolution_m)
        shape = np.maximum(np.ceil((np.asarray(hi) - self.lo) / self.res).astype(int), 1)
        self.occupied = np.zeros(shape, dtype=bool)
        self.scene = scene
        for obj in scene.objects:
            if obj.path is not None:
                continue
            for part in obj.parts:
                plo, phi = _world_extent(obj, part)
                a = np.clip(np.floor((plo - self.lo) / self.res).astype(int), 0, shape)
                b = np.clip(np.ceil((phi - self.lo) / self.res).astype(int), 0, shape)
                self.occupied[a[0] : b[0], a[1] : b[1], a[2] : b[2]] = True

        # Distance [m] from each voxel to the nearest occupied one (0 inside objects).
        self.clearance = ndimage.distance_transform_edt(~self.occupied) * self.res

    def _index(self, p) -> np.ndarray:
        return np.floor((np.asarray(p, float) - self.lo) / self.res).astype(int)

    def _inside(self, i) -> bool:
        return bool(np.all(i >= 0) and np.all(i < self.occupied.shape))

    def is_free(self, point, clearance_m: float = 0.1) -> bool:
        """Whether a sphere of ``clearance_m`` [m] around ``point`` [m] is free (to the
        grid's resolution)."""
        i = self._index(point)
        return self._inside(i) and bool(self.clearance[tuple(i)] > clearance_m)

    def reachable(self, start, goal, clearance_m: float = 0.1) -> bool:
        """Whether free space (``clearance_m`` kept from objects) connects ``start`` and
        ``goal`` [m] (6-connected flood fill)."""
        a, b = self._index(start), self._index(goal)
        if not (self.is_free(start, clearance_m) and self.is_free(goal, clearance_m)):
            return False
        labels, _ = ndimage.label(self.clearance > clearance_m)
        return bool(labels[tuple(a)] == labels[tuple(b)])


def _world_extent(obj: SceneObject, part) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = part.local_extent()
    c, h = (lo + hi) / 2, (hi - lo) / 2
    cz, sz = math.cos(obj.yaw), math.sin(obj.yaw)
    rot = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    centre = np.asarray(obj.position) + rot @ c
    half = np.abs(rot) @ h
    return centre - half, centre + half
