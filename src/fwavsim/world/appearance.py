"""Appearance randomisation: procedural textures, colours within each class's range, lights,
camera exposure and distractor objects, so that segmenting the camera's images is a task
and not a colour lookup.

Everything is drawn from the appearance stream (its own, after the geometry is drawn), so
the same seed gives the same pixels, and a different appearance never moves a labelled
object: only distractors (class ``other``: clutter on the floor, posters on the walls)
add geometry, and they are drawn after every other object. The draws are plain data,
recorded in ``scene.json`` (:meth:`Appearance.record`), and the texture images are a pure
function of their record (:func:`texture_image`), so a recorded scene renders the same.

Textures are tileable RGB images in four families: ``noise`` (fractal value noise),
``stripes``, ``checker`` and ``wood`` (grain lines bent by noise). A family can be held out
of training and used for a shifted test set (``fwavsim.studies.perception.data``).

Units: m, rad; colours linear 0-1 as MuJoCo takes them (its renderer writes them as the
image's values).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import ndimage

FAMILIES = ("noise", "stripes", "checker", "wood")

# Each class's colour range: boxes in HSV (hue, saturation, value: (low, high) each) of
# which one is picked per object. Walls and ceilings are paints, furniture woods, greys and
# fabrics; people wear anything.
# fmt: off
CLASS_HSV: dict[str, list[tuple[tuple[float, float], ...]]] = {
    "structure": [((0.0, 1.0), (0.0, 0.25), (0.45, 0.95))],
    "furniture": [((0.04, 0.11), (0.35, 0.75), (0.2, 0.7)), ((0.0, 1.0), (0.0, 0.1), (0.2, 0.9)),
                  ((0.5, 0.7), (0.2, 0.5), (0.25, 0.6))],
    "obstacle": [((0.0, 1.0), (0.15, 0.8), (0.3, 0.9))],
    "dynamic": [((0.0, 1.0), (0.1, 0.9), (0.15, 0.9))],
    "vegetation": [((0.18, 0.42), (0.35, 0.9), (0.15, 0.65))],
    "other": [((0.0, 1.0), (0.0, 1.0), (0.1, 1.0))],
    "floor": [((0.0, 1.0), (0.0, 0.3), (0.2, 0.8)), ((0.05, 0.11), (0.3, 0.7), (0.25, 0.65))],
}
# fmt: on


@dataclass(frozen=True)
class Texture:
    """A procedural texture: ``family``, its two colours (linear RGB 0-1), ``scale``
    (features across one tile), ``angle`` (stripes and grain, a multiple of 45 deg so the
    tile repeats seamlessly), ``seed`` of its noise, and ``tile_m``: the edge of one tile
    on the ground [m] (objects wear one tile per face: a cube map)."""

    family: str
    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    scale: int
    angle_deg: int
    seed: int
    tile_m: float

    def record(self) -> dict:
        """The texture as its ``scene.json`` record (a plain dict of its fields)."""
        return asdict(self)

    @classmethod
    def from_record(cls, r: dict) -> Texture:
        """The texture of a :meth:`record` dict (as read back from ``scene.json``)."""
        return cls(
            r["family"],
            tuple(r["rgb1"]),
            tuple(r["rgb2"]),
            int(r["scale"]),
            int(r["angle_deg"]),
            int(r["seed"]),
            float(r["tile_m"]),
        )


@dataclass(frozen=True)
class Light:
    """A light: ``kind`` (``point`` or ``spot``, pointing down), position [m] (world), diffuse
    colour (linear RGB, intensity included)."""

    kind: str
    pos: tuple[float, float, float]
    rgb: tuple[float, float, float]

    def record(self) -> dict:
        """The light as its ``scene.json`` record: ``kind``, ``pos`` (world, z up) [m], ``rgb``."""
        return asdict(self)


@dataclass
class Appearance:
    """A scene's drawn appearance: textures by instance id (absent: the flat colour of
    the parts), the ground's, the lights, the ambient light and the camera's exposure
    offset [EV] (the auto-exposure target times ``2**exposure_ev``)."""

    families: tuple[str, ...]
    textures: dict[int, Texture] = field(default_factory=dict)
    ground: Texture | None = None
    lights: list[Light] = field(default_factory=list)
    ambient: float = 0.1
    exposure_ev: float = 0.0
    texture_px: int = 128
    seed: int = 0

    def record(self) -> dict:
        """The appearance as its ``scene.json`` record (textures keyed by instance id as a
        string); :meth:`from_record` reads it back."""
        return {
            "families": list(self.families),
            "seed": self.seed,
            "texture_px": self.texture_px,
            "exposure_ev": self.exposure_ev,
            "ambient": self.ambient,
            "lights": [x.record() for x in self.lights],
            "ground": None if self.ground is None else self.ground.record(),
            "textures": {str(k): t.record() for k, t in sorted(self.textures.items())},
        }

    @classmethod
    def from_record(cls, r: dict) -> Appearance:
        """The appearance of a :meth:`record` dict (as read back from ``scene.json``)."""
        return cls(
            families=tuple(r["families"]),
            seed=r["seed"],
            texture_px=r["texture_px"],
            exposure_ev=r["exposure_ev"],
            ambient=r["ambient"],
            lights=[Light(x["kind"], tuple(x["pos"]), tuple(x["rgb"])) for x in r["lights"]],
            ground=None if r["ground"] is None else Texture.from_record(r["ground"]),
            textures={int(k): Texture.from_record(t) for k, t in r["textures"].items()},
        )


def _periodic_noise(rng: np.random.Generator, size: int, base: int, octaves: int = 4):
    """Fractal value noise on a ``size`` x ``size`` tile that wraps at its edges, in
    [0, 1]: ``octaves`` random grids of ``base * 2**o`` cells, cubic-spline upsampled with
    wrap-around, amplitude halving per octave."""
    total = np.zeros((size, size))
    weight = 0.0
    for o in range(octaves):
        cells = min(base * 2**o, size)
        grid = rng.random((cells, cells))
        total += (
            0.5**o
            * ndimage.zoom(grid, size / cells, order=3, mode="grid-wrap", grid_mode=True)[
                :size, :size
            ]
        )
        weight += 0.5**o
    total /= weight
    lo, hi = total.min(), total.max()
    return (total - lo) / (hi - lo) if hi > lo else total


def texture_image(t: Texture, size: int = 128) -> np.ndarray:
    """The texture's tile (size, size, 3) as uint8, a pure function of ``t``. Stripes and
    grain run at ``t.angle_deg`` with a whole number of periods across the tile."""
    rng = np.random.default_rng(t.seed)
    v, u = np.mgrid[0:size, 0:size] / size
    # A wave vector of whole cycles along x and y: the tile repeats seamlessly.
    a = math.radians(t.angle_deg)
    kx, ky = round(math.cos(a)), round(math.sin(a))
    along = kx * u + ky * v
    if t.family == "noise":
        w = _periodic_noise(rng, size, max(2, t.scale))
    elif t.family == "stripes":
        w = 0.5 + 0.5 * np.tanh(4.0 * np.sin(2 * math.pi * t.scale * along))
    elif t.family == "checker":
        w = ((np.floor(t.scale * u) + np.floor(t.scale * v)) % 2).astype(float)
    elif t.family == "wood":
        bend = _periodic_noise(rng, size, 2, octaves=3)
        phase = t.scale * (along + 0.35 * bend) % 1.0
        w = np.clip(np.abs(2 * phase - 1) ** 3 + 0.25 * _periodic_noise(rng, size, 16, 2), 0, 1)
    else:
        raise ValueError(f"texture family {t.family!r}: one of {FAMILIES}")
    rgb = (1 - w)[..., None] * np.asarray(t.rgb1) + w[..., None] * np.asarray(t.rgb2)
    return np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)


def class_colour(rng: np.random.Generator, class_name: str) -> tuple[float, float, float]:
    """A colour (RGB 0-1) within ``class_name``'s range (:data:`CLASS_HSV`)."""
    boxes = CLASS_HSV.get(class_name, CLASS_HSV["other"])
    box = boxes[int(rng.integers(len(boxes)))]
    h, s, v = (rng.uniform(lo, hi) for lo, hi in box)
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v))


def draw_texture(
    rng: np.random.Generator, pattern: np.random.Generator, class_name: str, families, tile_m
) -> Texture:
    """A texture in ``class_name``'s colours (drawn from ``rng``: the second colour is the
    first made lighter or darker and shifted in hue a little) of a family among
    ``families`` (its pattern: family, scale, angle, noise seed and tile, drawn from
    ``pattern``, so that other families change nothing else of a scene)."""
    rgb1 = class_colour(rng, class_name)
    h, s, v = colorsys.rgb_to_hsv(*rgb1)
    v2 = float(np.clip(v * rng.uniform(0.45, 1.6), 0.03, 1.0))
    rgb2 = colorsys.hsv_to_rgb((h + rng.uniform(-0.05, 0.05)) % 1.0, s, v2)
    family = str(families[int(pattern.integers(len(families)))])
    scale = int(pattern.integers(*SCALES[family]) * (2 if family == "checker" else 1))
    return Texture(
        family=family,
        rgb1=rgb1,
        rgb2=tuple(float(c) for c in rgb2),
        scale=scale,
        angle_deg=int(pattern.choice([0, 45, 90, 135])),
        seed=int(pattern.integers(2**31)),
        tile_m=float(pattern.uniform(*tile_m)),
    )


# Features across a tile per family: (low, high + 1) for integers(); checker cells in
# pairs (an even count tiles without a double cell at the seam).
SCALES = {"noise": (2, 9), "stripes": (2, 11), "checker": (1, 5), "wood": (3, 13)}


def colour_temperature_rgb(kelvin: float) -> tuple[float, float, float]:
    """The colour of a black body at ``kelvin`` (1000-40000 K), normalised to its
    brightest channel: Tanner Helland's fit of the CIE 1964 data (good to a few percent;
    no library holds it)."""
    t = kelvin / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = (
        99.4708025861 * math.log(t) - 161.1195681661
        if t <= 66
        else (288.1221695283 * (t - 60) ** -0.0755148492)
    )
    b = (
        255.0
        if t >= 66
        else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10) - 305.0447927307)
    )
    rgb = np.clip(np.array([r, g, b]), 0.0, 255.0)
    return tuple(float(c) for c in rgb / rgb.max())


def pattern_stream(rng: np.random.Generator) -> np.random.Generator:
    """The texture patterns' own stream, seeded from ``rng`` (its first draw, before the
    scene's distractors and :func:`draw_appearance`), so the same seed with other texture
    families gives the same scene in other patterns: the same distractors, colours,
    lights and exposure."""
    return np.random.default_rng(rng.integers(2**63))


def draw_appearance(
    scene, cfg, rng: np.random.Generator, pattern: np.random.Generator, seed: int
) -> Appearance:
    """Draw the appearance of ``scene`` (a :class:`~fwavsim.world.scene.Scene` whose
    objects, its distractors included, are all generated) from ``rng`` for ``cfg``
    (:class:`~fwavsim.config.schema.AppearanceConfig`), the texture patterns from
    ``pattern`` (:func:`pattern_stream`). ``seed`` is recorded (the stream's seed)."""
    families = tuple(cfg.families)
    app = Appearance(families=families, texture_px=cfg.texture_px, seed=seed)
    # The walls of a room share one paint (a texture or a flat colour).
    shared: dict[str, Texture | tuple] = {}
    for obj in scene.objects:
        key = "wall" if obj.name.startswith("wall_") else obj.name
        if key not in shared:
            flat = rng.random() < cfg.flat_fraction
            shared[key] = (
                class_colour(rng, obj.class_name)
                if flat
                else draw_texture(rng, pattern, obj.class_name, families, cfg.tile_m)
            )
        look = shared[key]
        if isinstance(look, Texture):
            app.textures[obj.instance_id] = look
        else:
            obj.parts = [p.recoloured(look) for p in obj.parts]
    app.ground = draw_texture(
        rng, pattern, "floor" if scene.kind == "room" else "vegetation", families, cfg.tile_m
    )
    lo, hi = (np.asarray(b, float) for b in scene.bounds)
    for _ in range(int(rng.integers(cfg.lights[0], cfg.lights[1] + 1))):
        kind = "spot" if rng.random() < 0.4 else "point"
        xy = rng.uniform(lo[:2] + 0.3, hi[:2] - 0.3)
        z = hi[2] - rng.uniform(0.1, 0.4) if scene.kind == "room" else lo[2] + rng.uniform(4, 8)
        colour = np.asarray(colour_temperature_rgb(rng.uniform(*cfg.light_temperature_k)))
        rgb = colour * rng.uniform(*cfg.light_intensity)
        app.lights.append(
            Light(kind, (float(xy[0]), float(xy[1]), float(z)), tuple(float(c) for c in rgb))
        )
    app.ambient = float(rng.uniform(*cfg.ambient))
    app.exposure_ev = float(rng.uniform(*cfg.exposure_ev))
    return app
