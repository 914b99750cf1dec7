"""Random streams. Every random source draws from a ``numpy.random.Generator`` derived
from the episode seed and the component's name, so the same config and seed give the
same output and adding a component does not change another one's stream."""

from __future__ import annotations

import zlib

import numpy as np


def episode_seed_sequence(seed: int, index: int) -> np.random.SeedSequence:
    """The root seed sequence of episode ``index`` of a run with base ``seed``."""
    return np.random.SeedSequence(entropy=seed, spawn_key=(index,))


def component_rng(root: np.random.SeedSequence, component: str) -> np.random.Generator:
    """An independent generator for ``component`` (stable across runs and versions)."""
    key = zlib.crc32(component.encode("utf-8"))
    child = np.random.SeedSequence(entropy=root.entropy, spawn_key=(*root.spawn_key, key))
    return np.random.default_rng(child)
