"""Semantic classes of scene objects (LiDAR labels, camera segmentation).

Every scene geom belongs to one instance (an object: a table, a wall segment, a walking
person) of one class. Class 0 is unlabelled (the ego vehicle, anything not from the
scene generator).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SemanticClass:
    """A class: ``id`` (>= 0), ``name`` and display colour ``rgb`` (0-1)."""

    id: int
    name: str
    rgb: tuple[float, float, float]


CLASSES: tuple[SemanticClass, ...] = (
    SemanticClass(0, "unlabelled", (0.5, 0.5, 0.5)),
    SemanticClass(1, "structure", (0.75, 0.72, 0.68)),
    SemanticClass(2, "furniture", (0.55, 0.35, 0.2)),
    SemanticClass(3, "obstacle", (0.85, 0.45, 0.1)),
    SemanticClass(4, "dynamic", (0.2, 0.45, 0.9)),
    SemanticClass(5, "vegetation", (0.2, 0.6, 0.25)),
    SemanticClass(6, "other", (0.8, 0.3, 0.7)),  # distractors (appearance randomisation)
)
CLASS_BY_NAME = {c.name: c for c in CLASSES}


def class_table() -> list[dict]:
    """The semantic classes as records (id, name, rgb), for metadata files."""
    return [{"id": c.id, "name": c.name, "rgb": list(c.rgb)} for c in CLASSES]
