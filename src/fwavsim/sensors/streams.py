"""Counter-based random streams for the sensors' compiled passes: the noise of every pixel
or ray is drawn inside the pass that uses it, from a key and its index, instead of as a
numpy array first (numpy's float32 normals for a 640 x 480 camera frame took ~25 ms, most
of the frame's cost; a scan's float64 normals 0.4 ms, a third of the LiDAR's own work).

splitmix64's output function of ``key + index x its odd constant`` gives 64 independent
bits per index (the construction of SplitMix, Steele et al. 2014, which passes BigCrush).
A standard normal is one of 65536 equiprobable quantiles picked by 16 of them: the
N(0, 1) distribution to 1/65536 in probability, its tails cut at 4.3 sigma, which the
sensors' noise models (Gaussian limits of shot noise, range noise) allow. Tested in
tests/test_camera.py: mean, std, fourth moment, independence, reproducibility. Keys come
from the component's seed (:func:`fwavsim.sim.seeding.substream_key`).
"""

from __future__ import annotations

import functools

import numpy as np
from numba import njit

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
LOW16 = np.uint64(0xFFFF)


@functools.cache
def normal_table() -> np.ndarray:
    """The 65536 equiprobable standard-normal quantiles, float32."""
    from scipy.special import ndtri

    return ndtri((np.arange(65536) + 0.5) / 65536).astype(np.float32)


@njit(cache=True, inline="always")
def counter_bits(key, index):
    """64 random bits for ``index`` of stream ``key`` (both uint64)."""
    z = key + index * _GAMMA
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def frame_seed(key, n):
    """The stream of a component's ``n``-th frame, scan or cast, from its key."""
    return counter_bits(np.uint64(key), np.uint64(n))


@njit(cache=True)
def gaussian_pairs(seed, n, table, out):
    """``out[i] = (a, b)``: the two normals the camera draws for index ``i`` of stream
    ``seed`` (uint64; bits 0-15 and 16-31), for the generator's tests."""
    s = np.uint64(seed)
    for i in range(n):
        z = counter_bits(s, np.uint64(i))
        out[i, 0] = table[z & LOW16]
        out[i, 1] = table[(z >> np.uint64(16)) & LOW16]
