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


def substream_key(rng: np.random.Generator, name: str) -> int:
    """A 64-bit key of the named sub-stream of ``rng``'s seed (as :func:`component_rng`
    derives one from the episode's), without drawing from ``rng``: a component's second
    random source (a camera's pixel noise beside its vibration) stays independent of the
    first, and switching it on or off leaves the first's draws as they were."""
    seq = rng.bit_generator.seed_seq
    key = zlib.crc32(name.encode("utf-8"))
    child = np.random.SeedSequence(entropy=seq.entropy, spawn_key=(*seq.spawn_key, key))
    return int(child.generate_state(1, np.uint64)[0])
