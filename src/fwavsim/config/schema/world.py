"""The world around the vehicle: the scene (``scene``) and its appearance
randomisation (``scene.appearance``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from fwavsim.config.schema.base import Strict

# A room or outdoor area [m]: its objects (at most 200 of a kind) are placed in it.
RoomSize = Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)]
FurnitureKind = Literal["table", "chair", "shelf", "sofa", "cabinet"]
ObstacleKind = Literal["pillar", "box", "pole", "lamp"]


TextureFamily = Literal["noise", "stripes", "checker", "wood"]
TileSize = Annotated[float, Field(ge=0.01, le=100.0)]
Fraction = Annotated[float, Field(ge=0.0, le=1.0)]


def _ordered(name: str, pair) -> None:
    if pair[0] > pair[1]:
        raise ValueError(f"{name}={list(pair)}: must be (low, high) with low <= high")


class AppearanceConfig(Strict):
    """Appearance randomisation of the scene (``fwavsim.world.appearance``): procedural
    textures of ``families`` in colours within each class's range (``flat_fraction`` of
    the objects keep a flat colour, drawn in their class's range), lights, the camera's
    exposure and distractor objects of class ``other``; each range is (low, high), drawn
    per scene from the appearance stream (``seed``; None: the scene's own). Recorded in
    ``scene.json``."""

    families: tuple[TextureFamily, ...] = Field(
        ("noise", "stripes", "checker", "wood"),
        min_length=1,
        description="texture families drawn from",
    )
    flat_fraction: float = Field(0.2, ge=0.0, le=1.0, description="objects without texture")
    texture_px: int = Field(128, ge=8, le=1024, description="texture tile edge [px]")
    tile_m: tuple[TileSize, TileSize] = Field(
        (0.2, 1.5),
        description="edge of one texture tile on the ground [m] (objects: one tile per face)",
    )
    lights: tuple[Annotated[int, Field(ge=1, le=8)], Annotated[int, Field(ge=1, le=8)]] = Field(
        (2, 5), description="number of lights"
    )
    light_intensity: tuple[Fraction, Fraction] = Field((0.5, 1.0), description="diffuse, 0-1")
    light_temperature_k: tuple[
        Annotated[float, Field(ge=1500.0, le=15000.0)],
        Annotated[float, Field(ge=1500.0, le=15000.0)],
    ] = Field((2700.0, 6500.0), description="colour temperature [K]")
    ambient: tuple[Fraction, Fraction] = Field((0.1, 0.35), description="ambient light, 0-1")
    exposure_ev: tuple[
        Annotated[float, Field(ge=-4.0, le=4.0)], Annotated[float, Field(ge=-4.0, le=4.0)]
    ] = Field(
        (-1.0, 1.0),
        description="camera exposure offset [EV]: the auto-exposure "
        "target (or the fixed exposure) times 2**ev",
    )
    distractors: tuple[Annotated[int, Field(ge=0, le=100)], Annotated[int, Field(ge=0, le=100)]] = (
        Field((0, 6), description="clutter objects on the floor")
    )
    posters: tuple[Annotated[int, Field(ge=0, le=50)], Annotated[int, Field(ge=0, le=50)]] = Field(
        (0, 4), description="posters on the walls (rooms)"
    )
    seed: int | None = Field(None, ge=0, lt=2**63, description="None: from the scene's seed")

    @model_validator(mode="after")
    def _ranges(self) -> AppearanceConfig:
        for name in (
            "tile_m",
            "lights",
            "light_intensity",
            "light_temperature_k",
            "ambient",
            "exposure_ev",
            "distractors",
            "posters",
        ):
            _ordered(name, getattr(self, name))
        if len(set(self.families)) != len(self.families):
            raise ValueError(f"families={list(self.families)}: each at most once")
        return self


class SceneConfig(Strict):
    """The world around the vehicle (``fwavsim.world``): the ground alone (``empty``), a
    furnished ``room`` or an ``outdoor`` area, generated from ``seed`` (None: the
    episode's scene stream) around the initial position; no object comes within
    ``keep_out_m`` (horizontally) of it or of any reference waypoint."""

    type: Literal["empty", "room", "outdoor"] = "empty"
    ground: bool = True
    ground_height_m: float = Field(0.0, ge=-1e4, le=1e4, description="|z| <= 10 km")
    seed: int | None = Field(None, ge=0, lt=2**63, description="None: from the episode seed")
    seed_per_episode: bool = Field(
        False, description="episode i of a run takes scene seed ``seed + i`` (needs seed)"
    )
    room_size_m: tuple[RoomSize, RoomSize, RoomSize] = Field(
        (8.0, 6.0, 3.0), description="room (or outdoor area) x, y, height [m]"
    )
    wall_thickness_m: float = Field(0.15, gt=0.0, le=1.0)
    doorways: int = Field(2, ge=0, le=4)
    furniture: dict[FurnitureKind, Annotated[int, Field(ge=0, le=50)]] = Field(
        default_factory=lambda: {"table": 2, "chair": 4, "shelf": 2, "sofa": 1, "cabinet": 1}
    )
    obstacles: dict[ObstacleKind, Annotated[int, Field(ge=0, le=50)]] = Field(
        default_factory=lambda: {"pillar": 1, "box": 3, "pole": 1, "lamp": 2}
    )
    dynamic_objects: int = Field(3, ge=0, le=20, description="walking people, carts, swings")
    trees: int = Field(12, ge=0, le=200, description="outdoor")
    buildings: int = Field(3, ge=0, le=50, description="outdoor")
    posts: int = Field(6, ge=0, le=200, description="outdoor")
    keep_out_m: float = Field(0.6, ge=0.1, le=10.0, description="free radius around spawn")
    appearance: AppearanceConfig | None = Field(
        None, description="appearance randomisation; None: flat class colours, one light"
    )

    @model_validator(mode="after")
    def _room_fits(self) -> SceneConfig:
        if self.seed_per_episode and self.seed is None:
            raise ValueError("seed_per_episode needs seed")
        if self.appearance is not None and self.type == "empty":
            raise ValueError("appearance needs a room or an outdoor scene (type)")
        if self.type == "room" and min(self.room_size_m[:2]) < 2 * self.keep_out_m + 0.5:
            raise ValueError(
                f"room_size_m={self.room_size_m}: x and y must be >= 2 keep_out_m + 0.5 m"
            )
        return self
