"""Procedural scenes as plain data: objects made of primitive geoms, each an instance of a
semantic class, some moving on paths (kinematic bodies), generated from a seed.

:func:`generate_scene` builds a :class:`Scene` from a :class:`~fwavsim.config.schema.
SceneConfig`: an indoor room (floor, walls with doorways, ceiling, furniture, obstacles,
moving objects) or an outdoor area (trees, posts, buildings, moving objects), or nothing
but the ground. :func:`fwavsim.world.build.add_scene` turns it into MuJoCo geometry.
Objects never overlap each other (footprints are placed by rejection) nor a keep-out
sphere around the spawn point; moving objects' paths keep out of it too.

Units: m, rad. Frames: world z-up; an object's frame has its origin on the floor at the
footprint centre, yawed about z.
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from fwavsim.world.appearance import Appearance, draw_appearance, pattern_stream
from fwavsim.world.semantics import CLASS_BY_NAME, class_table

BOX, CYLINDER, SPHERE, CAPSULE = "box", "cylinder", "sphere", "capsule"
# Mean diffuse reflectivity per class (painted walls, wood, mixed obstacles, clothing,
# foliage; orders of magnitude of near-infrared reflectance at 905 nm).
REFLECTIVITY = {
    "structure": 0.6,
    "furniture": 0.4,
    "obstacle": 0.5,
    "dynamic": 0.3,
    "vegetation": 0.25,
    "other": 0.5,
    "unlabelled": 0.5,
}
GROUND_REFLECTIVITY = 0.3
POSTER_M = 0.006  # poster thickness [m]
CLUTTER_GREY = (0.6, 0.6, 0.6)  # distractors' colour before the appearance draws theirs


@dataclass(frozen=True)
class Part:
    """A primitive geom in its object's frame: MuJoCo ``size`` convention (box half-sizes;
    cylinder/capsule radius and half-length along local z; sphere radius)."""

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)  # extrinsic x-y-z [rad]
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)

    def rotation(self) -> np.ndarray:
        """The part's rotation in its object's frame (3 x 3)."""
        return _euler_matrix(self.euler)

    def half_size(self) -> np.ndarray:
        """Half edge lengths [m] of the part's bounding box in its own frame (cylinders and
        capsules along their local z)."""
        if self.kind == BOX:
            return np.array(self.size[:3])
        if self.kind == SPHERE:
            return np.full(3, self.size[0])
        r, h = self.size[0], self.size[1] + (self.size[0] if self.kind == CAPSULE else 0.0)
        return np.array([r, r, h])

    def recoloured(self, rgb) -> Part:
        """The part in colour ``rgb`` (0-1), its alpha kept."""
        return Part(self.kind, self.size, self.pos, self.euler, (*map(float, rgb), self.rgba[3]))

    def local_extent(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned bounds (lo, hi) of the part in its object's frame [m] (exact for
        parts rotated about z only, an enclosing box otherwise)."""
        half_world = np.abs(self.rotation()) @ self.half_size()
        pos = np.asarray(self.pos)
        return pos - half_world, pos + half_world


@dataclass
class Path:
    """A closed path of a moving object: waypoints (n, 3) [m] traversed at ``speed_m_s``,
    back to the first; or a swing about ``pivot`` (pendulum-like, amplitude [rad] and
    period [s]) when ``swing`` is set."""

    waypoints: np.ndarray | None = None
    speed_m_s: float = 0.5
    swing: tuple[float, float] | None = None  # (amplitude_rad, period_s)
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    phase_s: float = 0.0

    def record(self) -> dict:
        """The path as plain data (``scene.json``)."""
        return {
            "waypoints_m": None
            if self.waypoints is None
            else np.asarray(self.waypoints, float).tolist(),
            "speed_m_s": float(self.speed_m_s),
            "swing": None if self.swing is None else [float(v) for v in self.swing],
            "pivot_m": [float(v) for v in self.pivot],
            "phase_s": float(self.phase_s),
        }

    @classmethod
    def from_record(cls, record: dict) -> Path:
        """The path back from :meth:`record`."""
        waypoints = record["waypoints_m"]
        return cls(
            waypoints=None if waypoints is None else np.array(waypoints, float),
            speed_m_s=record["speed_m_s"],
            swing=None if record["swing"] is None else tuple(record["swing"]),
            pivot=tuple(record["pivot_m"]),
            phase_s=record["phase_s"],
        )

    def pose(self, t: float) -> tuple[np.ndarray, float, float]:
        """(position [m] (world), yaw [rad] about world z, swing angle about the local x axis
        [rad]) at time ``t`` [s]."""
        t = t + self.phase_s
        if self.swing is not None:
            amplitude, period = self.swing
            return (
                np.asarray(self.pivot, float),
                0.0,
                amplitude * math.sin(2 * math.pi * t / period),
            )
        pts, d, seg, cum, yaw = self._segments
        s = (t * self.speed_m_s) % cum[-1]
        i = min(bisect.bisect_right(cum, s), len(seg) - 1)
        u = (s - (cum[i] - seg[i])) / seg[i] if seg[i] > 0 else 0.0
        return pts[i] + u * d[i], yaw[i], 0.0

    @cached_property
    def _segments(self) -> tuple:
        """The closed polyline once (poses are asked for every few physics steps): segment
        starts and vectors (n, 3) [m]; lengths, cumulative lengths [m] and headings [rad]
        as lists (scalar lookups are faster on lists)."""
        pts = np.asarray(self.waypoints, float)
        d = np.diff(np.vstack([pts, pts[:1]]), axis=0)
        seg = np.linalg.norm(d, axis=1)
        yaw = [math.atan2(y, x) for x, y in d[:, :2]]
        return pts, d, seg.tolist(), np.cumsum(seg).tolist(), yaw


@dataclass
class SceneObject:
    """One instance: ``name``, semantic ``class_name``, parts in its frame, its pose
    (position of the frame origin [m] and yaw about z [rad], world) and, for a moving
    object, its path."""

    name: str
    class_name: str
    parts: list[Part]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    path: Path | None = None
    instance_id: int = 0
    reflectivity: float = 0.5  # diffuse LiDAR reflectivity in [0, 1]

    @property
    def class_id(self) -> int:
        """The semantic class id of ``class_name`` (:data:`fwavsim.world.semantics.CLASSES`)."""
        return CLASS_BY_NAME[self.class_name].id

    def pose_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(origin [m], rotation 3 x 3) of the object's frame in the world at time ``t`` [s]:
        its path's pose (yaw about z after the swing about x, as the simulator poses it), or
        its fixed pose."""
        if self.path is None:
            return np.asarray(self.position, float), _euler_matrix((0.0, 0.0, self.yaw))
        pos, yaw, swing = self.path.pose(t)
        return np.asarray(pos, float), _euler_matrix((swing, 0.0, yaw))

    def local_box(self) -> tuple[np.ndarray, np.ndarray]:
        """(centre, half-size) of the object's bounding box in its own frame [m]."""
        lo, hi = zip(*(p.local_extent() for p in self.parts))
        lo, hi = np.min(lo, axis=0), np.max(hi, axis=0)
        return (lo + hi) / 2, (hi - lo) / 2


@dataclass
class Scene:
    """A generated scene: objects (instance ids from 1), the spawn point it keeps free,
    the region it spans (lo, hi corners) [m], the integer seed it was drawn from (None:
    from the episode's stream) and its drawn appearance (None: the parts' flat colours)."""

    objects: list[SceneObject] = field(default_factory=list)
    spawn: tuple[float, float, float] = (0.0, 0.0, 1.0)
    keep_out_m: float = 0.5
    keep_points: np.ndarray = field(default_factory=lambda: np.zeros((1, 3)))
    bounds: tuple[np.ndarray, np.ndarray] = (np.full(3, -5.0), np.full(3, 5.0))
    kind: str = "empty"
    seed: int | None = None
    appearance: Appearance | None = None

    def record(self) -> dict:
        """The scene as plain JSON-ready data (``scene.json`` of an episode): kind, bounds
        [m], and per object its instance and class ids, pose (position [m], yaw [rad]),
        whether it moves, reflectivity and parts (kind, MuJoCo size [m], position [m] and
        extrinsic x-y-z Euler angles [rad] in the object's frame, RGBA); the appearance
        (:meth:`~fwavsim.world.appearance.Appearance.record`) or None."""
        return {
            "kind": self.kind,
            "seed": self.seed,
            "bounds_m": [np.asarray(b, float).tolist() for b in self.bounds],
            "classes": class_table(),
            "objects": [
                {
                    "instance": o.instance_id,
                    "name": o.name,
                    "class_id": o.class_id,
                    "class": o.class_name,
                    "position_m": list(map(float, o.position)),
                    "yaw_rad": float(o.yaw),
                    "moving": o.path is not None,
                    "path": None if o.path is None else o.path.record(),
                    "reflectivity": float(o.reflectivity),
                    "parts": [
                        {
                            "kind": p.kind,
                            "size_m": list(map(float, p.size)),
                            "pos_m": list(map(float, p.pos)),
                            "euler_rad": list(map(float, p.euler)),
                            "rgba": list(map(float, p.rgba)),
                        }
                        for p in o.parts
                    ],
                }
                for o in self.objects
            ],
            "appearance": None if self.appearance is None else self.appearance.record(),
        }

    @classmethod
    def from_record(cls, record: dict) -> Scene:
        """The scene back from :meth:`record`: geometry, poses and moving objects' paths."""
        objects = [
            SceneObject(
                name=o["name"],
                class_name=o["class"],
                parts=[
                    Part(
                        p["kind"],
                        tuple(p["size_m"]),
                        tuple(p["pos_m"]),
                        tuple(p["euler_rad"]),
                        tuple(p["rgba"]),
                    )
                    for p in o["parts"]
                ],
                position=tuple(o["position_m"]),
                yaw=o["yaw_rad"],
                path=None if o["path"] is None else Path.from_record(o["path"]),
                instance_id=o["instance"],
                reflectivity=o["reflectivity"],
            )
            for o in record["objects"]
        ]
        lo, hi = (np.asarray(b, float) for b in record["bounds_m"])
        look = record.get("appearance")
        return cls(
            objects=objects,
            bounds=(lo, hi),
            kind=record["kind"],
            seed=record.get("seed"),
            appearance=None if look is None else Appearance.from_record(look),
        )

    def add(self, obj: SceneObject, rng: np.random.Generator | None = None) -> SceneObject:
        """Append ``obj`` as the next instance; with ``rng``, draw its reflectivity around
        its class's (:data:`REFLECTIVITY`, +-0.1)."""
        obj.instance_id = len(self.objects) + 1
        if rng is not None:
            obj.reflectivity = float(
                np.clip(REFLECTIVITY[obj.class_name] + rng.uniform(-0.1, 0.1), 0.05, 1.0)
            )
        self.objects.append(obj)
        return obj

    @property
    def dynamic(self) -> list[SceneObject]:
        """The moving objects (those with a path), in instance order."""
        return [o for o in self.objects if o.path is not None]


def _euler_matrix(euler) -> np.ndarray:
    rx, ry, rz = euler
    cx, sx, cy, sy, cz, sz = (
        math.cos(rx),
        math.sin(rx),
        math.cos(ry),
        math.sin(ry),
        math.cos(rz),
        math.sin(rz),
    )
    x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return z @ y @ x


# ----------------------------------------------------------------------------- furniture
def _rgba(rng: np.random.Generator, base, spread: float = 0.08):
    c = np.clip(np.asarray(base) + rng.uniform(-spread, spread, 3), 0.0, 1.0)
    return (*c.tolist(), 1.0)


def table(rng) -> list[Part]:
    """A table's parts: a top 0.8-1.6 m (x) by 0.6-0.9 m (y), 0.70-0.78 m high, on four legs."""
    w, d, h = rng.uniform(0.8, 1.6), rng.uniform(0.6, 0.9), rng.uniform(0.7, 0.78)
    wood = _rgba(rng, (0.55, 0.38, 0.22))
    top = 0.02
    legs = [
        Part(
            BOX,
            (0.025, 0.025, (h - 2 * top) / 2),
            (sx * (w / 2 - 0.05), sy * (d / 2 - 0.05), (h - 2 * top) / 2),
            rgba=wood,
        )
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    return [Part(BOX, (w / 2, d / 2, top), (0, 0, h - top), rgba=wood), *legs]


def chair(rng) -> list[Part]:
    """A chair's parts: a square seat 0.40-0.48 m wide, 0.43-0.47 m high, on four legs,
    and a 0.44 m back at its -x edge."""
    s, h = rng.uniform(0.4, 0.48), rng.uniform(0.43, 0.47)
    c = _rgba(rng, (0.3, 0.3, 0.35))
    legs = [
        Part(BOX, (0.015, 0.015, h / 2), (sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), h / 2), rgba=c)
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    back = Part(BOX, (0.015, s / 2, 0.22), (-s / 2 + 0.015, 0, h + 0.22), rgba=c)
    return [Part(BOX, (s / 2, s / 2, 0.02), (0, 0, h), rgba=c), back, *legs]


def shelf(rng) -> list[Part]:
    """A bookshelf's parts: 0.8-1.2 m (x) by 0.3-0.4 m (y), 1.5-2.0 m high; two sides, five
    boards and a back panel at its -y face."""
    w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.5, 2.0)
    c = _rgba(rng, (0.7, 0.68, 0.6))
    sides = [
        Part(BOX, (0.015, d / 2, h / 2), (sx * (w / 2 - 0.015), 0, h / 2), rgba=c) for sx in (-1, 1)
    ]
    boards = [
        Part(BOX, (w / 2, d / 2, 0.012), (0, 0, z), rgba=c) for z in np.linspace(0.05, h - 0.012, 5)
    ]
    return [*sides, *boards, Part(BOX, (w / 2, 0.005, h / 2), (0, -d / 2 + 0.005, h / 2), rgba=c)]


def sofa(rng) -> list[Part]:
    """A sofa's parts: a seat 1.6-2.2 m (x) by 0.80-0.95 m (y), 0.42 m high, a back at its -y
    edge (to 0.82 m) and two armrests."""
    w, d = rng.uniform(1.6, 2.2), rng.uniform(0.8, 0.95)
    c = _rgba(rng, (0.35, 0.4, 0.55))
    return [
        Part(BOX, (w / 2, d / 2, 0.21), (0, 0, 0.21), rgba=c),
        Part(BOX, (w / 2, 0.1, 0.2), (0, -d / 2 + 0.1, 0.62), rgba=c),
        *[Part(BOX, (0.1, d / 2, 0.12), (sx * (w / 2 - 0.1), 0, 0.54), rgba=c) for sx in (-1, 1)],
    ]


def cabinet(rng) -> list[Part]:
    """A cabinet: one box 0.5-1.0 m (x) by 0.4-0.6 m (y), 0.8-1.2 m high."""
    w, d, h = rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.6), rng.uniform(0.8, 1.2)
    return [Part(BOX, (w / 2, d / 2, h / 2), (0, 0, h / 2), rgba=_rgba(rng, (0.82, 0.8, 0.75)))]


FURNITURE = {"table": table, "chair": chair, "shelf": shelf, "sofa": sofa, "cabinet": cabinet}


def pillar(rng, height) -> list[Part]:
    """A pillar: a cylinder of radius 0.12-0.25 m from the floor to ``height`` [m] (the ceiling)."""
    r = rng.uniform(0.12, 0.25)
    return [Part(CYLINDER, (r, height / 2), (0, 0, height / 2), rgba=_rgba(rng, (0.8, 0.8, 0.78)))]


def crate(rng, height) -> list[Part]:
    """A crate: a cube of edge 0.25-0.6 m on the floor (``height`` is not used)."""
    a = rng.uniform(0.25, 0.6)
    return [Part(BOX, (a / 2, a / 2, a / 2), (0, 0, a / 2), rgba=_rgba(rng, (0.72, 0.55, 0.3)))]


def pole(rng, height) -> list[Part]:
    """A pole: a cylinder of radius 0.025 m, 1.2-2.5 m high (at most ``height`` [m])."""
    h = min(height, rng.uniform(1.2, 2.5))
    return [Part(CYLINDER, (0.025, h / 2), (0, 0, h / 2), rgba=_rgba(rng, (0.4, 0.4, 0.42)))]


def lamp(rng, height) -> list[Part]:
    """A lamp's parts hanging from the ceiling at ``height`` [m]: a cord and a shade."""
    cord = rng.uniform(0.4, 0.9)
    return [
        Part(CYLINDER, (0.006, cord / 2), (0, 0, height - cord / 2), rgba=(0.1, 0.1, 0.1, 1)),
        Part(SPHERE, (0.15,), (0, 0, height - cord - 0.12), rgba=(0.95, 0.9, 0.7, 1)),
    ]


OBSTACLES = {"pillar": pillar, "box": crate, "pole": pole, "lamp": lamp}


def person(rng) -> list[Part]:
    """A person's parts, 1.55-1.85 m tall: a capsule body (radius 0.17 m) and a head sphere
    (radius 0.11 m)."""
    h = rng.uniform(1.55, 1.85)
    c = _rgba(rng, (0.3, 0.3, 0.6), 0.15)
    return [
        Part(CAPSULE, (0.17, (h - 0.55) / 2), (0, 0, 0.17 + (h - 0.55) / 2), rgba=c),
        Part(SPHERE, (0.11,), (0, 0, h - 0.11), rgba=(0.85, 0.7, 0.6, 1)),
    ]


def cart(rng) -> list[Part]:
    """A cart's parts: two 0.9 m (x) by 0.6 m (y) shelves at 0.3 m and 0.8 m on four posts."""
    c = _rgba(rng, (0.6, 0.6, 0.65))
    return [
        Part(BOX, (0.45, 0.3, 0.04), (0, 0, 0.8), rgba=c),
        Part(BOX, (0.45, 0.3, 0.04), (0, 0, 0.3), rgba=c),
        *[
            Part(CYLINDER, (0.015, 0.4), (sx * 0.42, sy * 0.27, 0.45), rgba=c)
            for sx in (-1, 1)
            for sy in (-1, 1)
        ],
    ]


def swinging(rng, height) -> list[Part]:
    """A weight on a rod hanging from a pivot at ``height`` [m] (its frame origin)."""
    rod = rng.uniform(0.5, 0.9)
    return [
        Part(CYLINDER, (0.01, rod / 2), (0, 0, -rod / 2), rgba=(0.2, 0.2, 0.2, 1)),
        Part(SPHERE, (0.12,), (0, 0, -rod - 0.1), rgba=_rgba(rng, (0.8, 0.2, 0.2))),
    ]


# ----------------------------------------------------------------------------- placement
class _Placer:
    """Rejection placement of yawed footprints (2-D oriented rectangles) in a region."""

    def __init__(self, lo, hi, keep_points, keep_out, rng, margin=0.15):
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        self.points = np.asarray(keep_points, float)[:, :2]
        self.keep_out, self.rng, self.margin = keep_out, rng, margin
        self.taken: list[np.ndarray] = []  # corners (4, 2) of placed footprints

    @staticmethod
    def _corners(c, half, yaw):
        r = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        return c + (np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * half) @ r.T

    @staticmethod
    def _separated(a, b):
        """Separating-axis test of two convex polygons (corner arrays)."""
        for poly in (a, b):
            for i in range(len(poly)):
                edge = poly[(i + 1) % len(poly)] - poly[i]
                axis = np.array([-edge[1], edge[0]])
                pa, pb = a @ axis, b @ axis
                if pa.max() < pb.min() or pb.max() < pa.min():
                    return True
        return False

    def place(self, half, against_wall=False, tries=200):
        """A free (centre, yaw) for a footprint of half-sizes ``half`` or None."""
        half = np.asarray(half) + self.margin / 2
        for _ in range(tries):
            yaw = self.rng.choice([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
            yaw += self.rng.uniform(-0.15, 0.15) * (not against_wall)
            reach = (
                np.abs(np.array([[math.cos(yaw), math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]))
                @ half
            )
            lo, hi = self.lo + reach, self.hi - reach
            if np.any(lo >= hi):
                return None
            c = self.rng.uniform(lo, hi)
            if against_wall:  # push to the nearest wall
                k = int(self.rng.integers(2))
                c[k] = lo[k] if self.rng.random() < 0.5 else hi[k]
            corners = self._corners(c, half, yaw)
            clear = all(_outside_by(p, corners, self.keep_out) for p in self.points)
            if clear and all(self._separated(corners, t) for t in self.taken):
                self.taken.append(corners)
                return c, yaw
        return None


def _outside_by(point, corners, radius) -> bool:
    """Whether ``point`` lies outside the convex polygon ``corners`` (4, 2), farther than
    ``radius`` from it."""
    edge = np.roll(corners, -1, axis=0) - corners
    rel = point - corners
    side = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    if np.all(side >= 0) or np.all(side <= 0):
        return False  # inside
    d = np.inf
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        ab = b - a
        u = np.clip(np.dot(point - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        d = min(d, float(np.linalg.norm(point - (a + u * ab))))
    return d > radius


def _path_clear(points: np.ndarray, keep_points, clearance: float) -> bool:
    """Whether the closed polyline ``points`` keeps ``clearance`` from every keep point
    (2-D)."""
    loop = np.vstack([points[:, :2], points[:1, :2]])
    for p in np.asarray(keep_points, float)[:, :2]:
        for a, b in itertools.pairwise(loop):
            ab = b - a
            u = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0)
            if np.linalg.norm(p - (a + u * ab)) < clearance:
                return False
    return True


def generate_scene(
    cfg,
    spawn,
    rng: np.random.Generator,
    keep_points=(),
    *,
    appearance_rng: np.random.Generator | None = None,
    seed: int | None = None,
) -> Scene:
    """The scene of ``cfg`` (:class:`fwavsim.config.schema.SceneConfig`) centred on the
    spawn point ``spawn`` [m], its geometry drawn from ``rng``. No object comes within
    ``cfg.keep_out_m`` (horizontally) of the spawn or of any of ``keep_points`` (e.g. the
    reference waypoints). With ``cfg.appearance``, the appearance and its distractors are
    drawn from ``appearance_rng`` afterwards (the geometry does not depend on it).
    ``seed`` is recorded."""
    points = np.vstack(
        [np.asarray(spawn, float)[None, :3], np.asarray(keep_points, float).reshape(-1, 3)]
    )
    scene = Scene(
        spawn=tuple(float(x) for x in spawn),
        keep_out_m=cfg.keep_out_m,
        kind=cfg.type,
        keep_points=points,
        seed=seed,
    )
    if cfg.type == "room":
        _room(scene, cfg, rng)
    elif cfg.type == "outdoor":
        _outdoor(scene, cfg, rng)
    look = cfg.appearance
    if look is not None:
        if appearance_rng is None:
            raise ValueError("scene.appearance needs an appearance stream")
        pattern = pattern_stream(appearance_rng)
        add_distractors(scene, appearance_rng, look)
        scene.appearance = draw_appearance(
            scene, look, appearance_rng, pattern, look.seed if look.seed is not None else -1
        )
    return scene


def add_distractors(scene: Scene, rng: np.random.Generator, cfg) -> None:
    """Add objects of class ``other`` to ``scene`` (after all others, so no labelled object
    moves): clutter on the floor (small boxes, cylinders, balls) where it finds room, and,
    in a room, posters on the inner faces of the walls' full-height segments. Counts are
    drawn in ``cfg.distractors`` and ``cfg.posters``
    (:class:`~fwavsim.config.schema.AppearanceConfig`)."""
    lo, hi = scene.bounds
    ground = float(lo[2])
    placer = _Placer(lo[:2], hi[:2], scene.keep_points, scene.keep_out_m, rng)
    for o in scene.objects:  # footprints of what stands on the floor
        if o.path is None and not o.name.startswith(("wall_", "ceiling")):
            centre, half = o.local_box()
            c, s = math.cos(o.yaw), math.sin(o.yaw)
            xy = np.asarray(o.position[:2]) + np.array([[c, -s], [s, c]]) @ centre[:2]
            placer.taken.append(placer._corners(xy, half[:2] + placer.margin / 2, o.yaw))
    for i in range(int(rng.integers(cfg.distractors[0], cfg.distractors[1] + 1))):
        colour = (*CLUTTER_GREY, 1.0)
        kind = ("box", "cylinder", "ball")[int(rng.integers(3))]
        if kind == "box":
            a = rng.uniform(0.04, 0.18, 3)
            part = Part(BOX, tuple(a), (0, 0, a[2]), rgba=colour)
        elif kind == "cylinder":
            r, h = rng.uniform(0.03, 0.15), rng.uniform(0.03, 0.25)
            part = Part(CYLINDER, (r, h), (0, 0, h), rgba=colour)
        else:
            r = rng.uniform(0.04, 0.15)
            part = Part(SPHERE, (r,), (0, 0, r), rgba=colour)
        _place(scene, placer, SceneObject(f"clutter_{i}", "other", [part]), ground, rng)
    if scene.kind != "room":
        return
    walls = [o for o in scene.objects if o.name.startswith("wall_")]
    used: dict[str, list[tuple[float, float]]] = {w.name: [] for w in walls}
    height = float(hi[2] - lo[2])
    for i in range(int(rng.integers(cfg.posters[0], cfg.posters[1] + 1))):
        for _ in range(20):
            wall = walls[int(rng.integers(len(walls)))]
            full = [
                p
                for p in wall.parts
                if abs(p.pos[2] - p.size[2]) < 1e-9 and 2 * p.size[2] >= height - 1e-9
            ]
            t = 2 * wall.parts[0].size[1]
            inner = max(p.pos[0] + p.size[0] for p in wall.parts) - t  # half the inner face
            part = full[int(rng.integers(len(full)))]
            w, h = rng.uniform(0.3, 1.2), rng.uniform(0.3, 1.0)
            a = max(part.pos[0] - part.size[0], -inner) + w / 2 + 0.05
            b = min(part.pos[0] + part.size[0], inner) - w / 2 - 0.05
            if a >= b or height - h / 2 - 0.2 <= h / 2 + 0.6:
                continue
            x = rng.uniform(a, b)
            if any(x - w / 2 < e and s < x + w / 2 for s, e in used[wall.name]):
                continue
            used[wall.name].append((x - w / 2, x + w / 2))
            z = rng.uniform(h / 2 + 0.6, height - h / 2 - 0.2)
            poster = Part(
                BOX,
                (w / 2, POSTER_M / 2, h / 2),
                (x, t / 2 + POSTER_M / 2, z),
                rgba=(*CLUTTER_GREY, 1.0),
            )
            scene.add(SceneObject(f"poster_{i}", "other", [poster], wall.position, wall.yaw), rng)
            break


def _room(scene: Scene, cfg, rng) -> None:
    lx, ly, lz = cfg.room_size_m
    t = cfg.wall_thickness_m
    g = cfg.ground_height_m
    cx, cy = scene.spawn[0], scene.spawn[1]
    scene.bounds = (
        np.array([cx - lx / 2, cy - ly / 2, g]),
        np.array([cx + lx / 2, cy + ly / 2, g + lz]),
    )
    wall = (0.85, 0.83, 0.8, 1.0)
    scene.add(
        SceneObject(
            "ceiling",
            "structure",
            [Part(BOX, (lx / 2 + t, ly / 2 + t, t / 2), (0, 0, lz + t / 2), rgba=wall)],
            (cx, cy, g),
        ),
        rng,
    )
    doors = set(rng.choice(4, size=min(cfg.doorways, 4), replace=False).tolist())
    for k, (length, offset, yaw) in enumerate(
        (
            (lx, (0, -ly / 2 - t / 2), 0.0),
            (ly, (lx / 2 + t / 2, 0), math.pi / 2),
            (lx, (0, ly / 2 + t / 2), math.pi),
            (ly, (-lx / 2 - t / 2, 0), -math.pi / 2),
        )
    ):
        full = length / 2 + t
        if k in doors and length > 2.0:
            door_w, door_h = 0.9, min(2.1, lz - 0.1)
            d0 = rng.uniform(-full + 0.5 + door_w / 2, full - 0.5 - door_w / 2)
            a, b = -full, d0 - door_w / 2
            c, e = d0 + door_w / 2, full
            parts = [
                Part(BOX, ((b - a) / 2, t / 2, lz / 2), ((a + b) / 2, 0, lz / 2), rgba=wall),
                Part(BOX, ((e - c) / 2, t / 2, lz / 2), ((c + e) / 2, 0, lz / 2), rgba=wall),
                Part(
                    BOX,
                    (door_w / 2, t / 2, (lz - door_h) / 2),
                    (d0, 0, door_h + (lz - door_h) / 2),
                    rgba=wall,
                ),
            ]
        else:
            parts = [Part(BOX, (full, t / 2, lz / 2), (0, 0, lz / 2), rgba=wall)]
        ox, oy = offset
        scene.add(SceneObject(f"wall_{k}", "structure", parts, (cx + ox, cy + oy, g), yaw), rng)
    placer = _Placer(
        scene.bounds[0][:2], scene.bounds[1][:2], scene.keep_points, scene.keep_out_m, rng
    )
    _furnish(scene, cfg, rng, placer, lz)
    _movers(scene, cfg, rng, lz)


def _place(scene, placer, obj, ground_m, rng, against_wall=False) -> None:
    """Put ``obj`` on the floor where ``placer`` finds room, or leave it out (no room left:
    the scene then has fewer objects)."""
    _, half = obj.local_box()
    spot = placer.place(half[:2], against_wall=against_wall)
    if spot is not None:
        (x, y), yaw = spot
        obj.position, obj.yaw = (float(x), float(y), ground_m), float(yaw)
        scene.add(obj, rng)


def _furnish(scene, cfg, rng, placer, height) -> None:
    g = cfg.ground_height_m
    for kind, count in cfg.furniture.items():
        for i in range(count):
            obj = SceneObject(f"{kind}_{i}", "furniture", FURNITURE[kind](rng))
            _place(scene, placer, obj, g, rng, against_wall=kind in ("shelf", "sofa", "cabinet"))
    for kind, count in cfg.obstacles.items():
        for i in range(count):
            obj = SceneObject(f"{kind}_{i}", "obstacle", OBSTACLES[kind](rng, height))
            _place(scene, placer, obj, g, rng)


def _movers(scene, cfg, rng, height) -> None:
    lo, hi = scene.bounds
    g = cfg.ground_height_m
    kinds = ["person", "cart", "swing"]
    for i in range(cfg.dynamic_objects):
        kind = kinds[i % 3]
        for _ in range(100):
            if kind == "swing" and cfg.type == "room":
                pivot = np.array([*rng.uniform(lo[:2] + 0.8, hi[:2] - 0.8), g + height])
                parts = swinging(rng, height)
                reach = np.linalg.norm(scene.keep_points[:, :2] - pivot[:2], axis=1)
                clear = reach.min() > scene.keep_out_m + 1.2  # rod + weight + swing
                if clear:
                    path = Path(
                        swing=(rng.uniform(0.3, 0.7), rng.uniform(1.5, 3.0)),
                        pivot=tuple(pivot),
                        phase_s=rng.uniform(0, 3),
                    )
                    scene.add(
                        SceneObject(f"swing_{i}", "dynamic", parts, tuple(pivot), path=path), rng
                    )
                    break
                continue
            if kind == "swing":
                kind = "person"
            parts = person(rng) if kind == "person" else cart(rng)
            margin = 0.6
            pts = rng.uniform(lo[:2] + margin, hi[:2] - margin, (int(rng.integers(2, 5)), 2))
            pts = np.column_stack([pts, np.full(len(pts), g)])
            if _path_clear(pts, scene.keep_points, scene.keep_out_m + 0.5):
                path = Path(
                    waypoints=pts, speed_m_s=rng.uniform(0.4, 1.2), phase_s=rng.uniform(0, 5)
                )
                scene.add(
                    SceneObject(f"{kind}_{i}", "dynamic", parts, tuple(pts[0]), path=path), rng
                )
                break


def tree(rng) -> list[Part]:
    """A tree's parts: a trunk of radius 0.08-0.25 m, 2.5-6.0 m high, and a sphere crown of
    radius 0.8-1.8 m."""
    h, r = rng.uniform(2.5, 6.0), rng.uniform(0.08, 0.25)
    crown = rng.uniform(0.8, 1.8)
    return [
        Part(CYLINDER, (r, h / 2), (0, 0, h / 2), rgba=(0.4, 0.28, 0.15, 1)),
        Part(SPHERE, (crown,), (0, 0, h + crown * 0.6), rgba=_rgba(rng, (0.2, 0.5, 0.2))),
    ]


def building(rng) -> list[Part]:
    """A building: one box 4-10 m (x) by 4-10 m (y), 4-15 m high."""
    w, d, h = rng.uniform(4, 10), rng.uniform(4, 10), rng.uniform(4, 15)
    return [Part(BOX, (w / 2, d / 2, h / 2), (0, 0, h / 2), rgba=_rgba(rng, (0.7, 0.68, 0.65)))]


def _outdoor(scene: Scene, cfg, rng) -> None:
    lx, ly, lz = cfg.room_size_m
    cx, cy = scene.spawn[0], scene.spawn[1]
    g = cfg.ground_height_m
    scene.bounds = (
        np.array([cx - lx / 2, cy - ly / 2, g]),
        np.array([cx + lx / 2, cy + ly / 2, g + lz]),
    )
    placer = _Placer(
        scene.bounds[0][:2],
        scene.bounds[1][:2],
        scene.keep_points,
        scene.keep_out_m,
        rng,
        margin=0.5,
    )
    for kind, make, cls, count in (
        ("tree", tree, "vegetation", cfg.trees),
        ("building", building, "structure", cfg.buildings),
        ("post", lambda r: pole(r, 3.0), "obstacle", cfg.posts),
    ):
        for i in range(count):
            _place(scene, placer, SceneObject(f"{kind}_{i}", cls, make(rng)), g, rng)
    _movers(scene, cfg, rng, lz)
