"""Fractal gradient-noise turbulence (seed paper eq. 5, corrected; references sheet sec. 6).

``v(p, t) = v_mean + s * sum_i A_i N(q_i)``, ``q_i = (p - v_drift_i t) / lambda_i + o_i``:
``K`` octaves of 3-D, 3-component improved Perlin noise ``N`` (Perlin 2002; quintic fade,
so the field is C2), each frozen pattern advected with its drift velocity ``v_drift_i``
(the mean wind by default: Taylor's frozen turbulence) and shifted by a random lattice
offset ``o_i`` so that the octaves do not share lattice points. fBm defaults: scales
``lambda_i = lambda_0 / l^i`` and amplitudes ``A_i = g^i`` with lacunarity ``l = 2`` and gain
``g = l^(-H)``, ``H = 1/3``, whose 1-D spectrum falls as ``k^-(2H+1) = k^-5/3`` inside the
octave band. ``s`` scales the turbulent part to a requested standard deviation, measured
on the field itself at random points (not assumed: one octave of Perlin noise has a
standard deviation near 0.27, and sums differ).

Divergence-free variant: the velocity is the curl of a noise vector potential,
``sum_i A_i lambda_i curl_p N(q_i) = sum_i A_i (curl_q N)(q_i)``, so every octave keeps its
amplitude share and the field is exactly solenoidal.

Each velocity component uses its own permutation table, drawn from the field's random
generator: a seed gives one field, sampled anywhere, at any time, without stepping.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Improved-noise gradient set: the 12 cube-edge directions, 4 of them twice (hash & 15).
_GRADIENTS = np.array(
    [
        [1, 1, 0],
        [-1, 1, 0],
        [1, -1, 0],
        [-1, -1, 0],
        [1, 0, 1],
        [-1, 0, 1],
        [1, 0, -1],
        [-1, 0, -1],
        [0, 1, 1],
        [0, -1, 1],
        [0, 1, -1],
        [0, -1, -1],
        [1, 1, 0],
        [0, -1, 1],
        [-1, 1, 0],
        [0, -1, -1],
    ],
    dtype=np.float64,
)


def permutation_tables(rng: np.random.Generator, n: int = 3) -> np.ndarray:
    """``n`` independent doubled permutation tables of 0..255, shape (n, 512), uint8
    (1.5 kB for three: they stay in L1 cache between physics steps)."""
    tables = np.empty((n, 512), dtype=np.uint8)
    for i in range(n):
        perm = rng.permutation(256)
        tables[i, :256] = perm
        tables[i, 256:] = perm
    return tables


@njit(cache=True, inline="always")
def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@njit(cache=True, inline="always")
def _dfade(t):
    return 30.0 * t * t * (t * (t - 2.0) + 1.0)


@njit(cache=True)
def noise_and_gradient(perm, x, y, z):
    """Improved Perlin noise at (x, y, z) and its gradient: (n, dn/dx, dn/dy, dn/dz).

    Zero on lattice points, bounded (about +-1), C2 (quintic fade).
    """
    fx, fy, fz = math.floor(x), math.floor(y), math.floor(z)
    ix, iy, iz = int(fx) & 255, int(fy) & 255, int(fz) & 255
    x -= fx
    y -= fy
    z -= fz
    u, v, w = _fade(x), _fade(y), _fade(z)
    du, dv, dw = _dfade(x), _dfade(y), _dfade(z)
    value = gx_sum = gy_sum = gz_sum = 0.0
    for cx in range(2):
        wx = u if cx else 1.0 - u
        dwx = du if cx else -du
        for cy in range(2):
            wy = v if cy else 1.0 - v
            dwy = dv if cy else -dv
            for cz in range(2):
                wz = w if cz else 1.0 - w
                dwz = dw if cz else -dw
                h = perm[perm[perm[ix + cx] + iy + cy] + iz + cz] & 15
                g0, g1, g2 = _GRADIENTS[h, 0], _GRADIENTS[h, 1], _GRADIENTS[h, 2]
                corner = g0 * (x - cx) + g1 * (y - cy) + g2 * (z - cz)
                weight = wx * wy * wz
                value += weight * corner
                gx_sum += dwx * wy * wz * corner + weight * g0
                gy_sum += wx * dwy * wz * corner + weight * g1
                gz_sum += wx * wy * dwz * corner + weight * g2
    return value, gx_sum, gy_sum, gz_sum


def corner_gradients(perm: np.ndarray) -> np.ndarray:
    """Gradient of each last-level hash entry, ``_GRADIENTS[perm[c, i] & 15]``, for tables
    ``perm`` (n, 512): shape (n, 512, 3), int8 (4.6 kB for three). The plain form reads a
    corner's gradient here in one step instead of a table lookup and a gradient lookup."""
    return np.ascontiguousarray(_GRADIENTS[perm & 15].astype(np.float64))


@njit(cache=True, inline="always")
def _grad_dot(g, h, x, y, z):
    return g[h, 0] * x + g[h, 1] * y + g[h, 2] * z


@njit(cache=True, inline="always")
def _value3(perm, grad, ix, iy, iz, x, y, z, u, v, w):
    """Noise value of one component in Perlin's reference form: the corner hashes share
    their first two permutation levels (6 lookups), the last level is the gradient table
    ``grad`` (:func:`corner_gradients`); trilinear blend with fade weights."""
    a = perm[ix] + iy
    aa = perm[a] + iz
    ab = perm[a + 1] + iz
    b = perm[ix + 1] + iy
    ba = perm[b] + iz
    bb = perm[b + 1] + iz
    x1, y1, z1 = x - 1.0, y - 1.0, z - 1.0
    n000 = _grad_dot(grad, aa, x, y, z)
    n100 = _grad_dot(grad, ba, x1, y, z)
    n010 = _grad_dot(grad, ab, x, y1, z)
    n110 = _grad_dot(grad, bb, x1, y1, z)
    n001 = _grad_dot(grad, aa + 1, x, y, z1)
    n101 = _grad_dot(grad, ba + 1, x1, y, z1)
    n011 = _grad_dot(grad, ab + 1, x, y1, z1)
    n111 = _grad_dot(grad, bb + 1, x1, y1, z1)
    x00 = n000 + u * (n100 - n000)
    x10 = n010 + u * (n110 - n010)
    x01 = n001 + u * (n101 - n001)
    x11 = n011 + u * (n111 - n011)
    y0 = x00 + v * (x10 - x00)
    y1_ = x01 + v * (x11 - x01)
    return y0 + w * (y1_ - y0)


@njit(cache=True, inline="always")
def _lattice_point(i, x, y, z, t, inv_scales, drift, offsets):
    """Octave ``i``'s lattice coordinates of the point (x, y, z) [m] at time t [s]: the
    frozen pattern drifting at ``drift[i]``, scaled by 1/lambda_i, shifted by its offset."""
    k = inv_scales[i]
    return (
        (x - drift[i, 0] * t) * k + offsets[i, 0],
        (y - drift[i, 1] * t) * k + offsets[i, 1],
        (z - drift[i, 2] * t) * k + offsets[i, 2],
    )


@njit(cache=True)
def fractal_plain(x, y, z, t, perm, grad, inv_scales, amplitudes, drift, offsets):
    """Unscaled turbulent velocity (3 components) at (x, y, z) [m], time t [s].

    The three components share each octave's lattice cell and fade weights (only their
    permutation tables differ), each evaluated in Perlin's reference form (shared hash
    levels, trilinear blend). ``perm`` (3, 512) and ``grad`` (3, 512, 3)
    (:func:`corner_gradients`), ``inv_scales`` = 1/lambda_i [1/m], ``drift`` (K, 3) [m/s],
    ``offsets`` (K, 3) lattice offsets.
    """
    ox = oy = oz = 0.0
    for i in range(inv_scales.size):
        qx, qy, qz = _lattice_point(i, x, y, z, t, inv_scales, drift, offsets)
        fx, fy, fz = math.floor(qx), math.floor(qy), math.floor(qz)
        ix, iy, iz = int(fx) & 255, int(fy) & 255, int(fz) & 255
        rx, ry, rz = qx - fx, qy - fy, qz - fz
        u, v, w = _fade(rx), _fade(ry), _fade(rz)
        a = amplitudes[i]
        ox += a * _value3(perm[0], grad[0], ix, iy, iz, rx, ry, rz, u, v, w)
        oy += a * _value3(perm[1], grad[1], ix, iy, iz, rx, ry, rz, u, v, w)
        oz += a * _value3(perm[2], grad[2], ix, iy, iz, rx, ry, rz, u, v, w)
    return ox, oy, oz


@njit(cache=True)
def fractal_curl(x, y, z, t, perm, inv_scales, amplitudes, drift, offsets):
    """The divergence-free form of :func:`fractal_plain` (its arguments but ``grad``): the curl of
    three noise potentials from their analytic gradients (:func:`noise_and_gradient`)."""
    ox = oy = oz = 0.0
    for i in range(inv_scales.size):
        qx, qy, qz = _lattice_point(i, x, y, z, t, inv_scales, drift, offsets)
        _, _, g0y, g0z = noise_and_gradient(perm[0], qx, qy, qz)
        _, g1x, _, g1z = noise_and_gradient(perm[1], qx, qy, qz)
        _, g2x, g2y, _ = noise_and_gradient(perm[2], qx, qy, qz)
        a = amplitudes[i]
        ox += a * (g2y - g1z)
        oy += a * (g0z - g2x)
        oz += a * (g1x - g0y)
    return ox, oy, oz


@njit(cache=True)
def fractal_noise(points, t, perm, grad, inv_scales, amplitudes, drift, offsets, curl, out):
    """Turbulent part ``sum_i A_i N(q_i)`` (or its curl form) at ``points`` (N, 3) and time
    ``t`` [s] into ``out`` (N, 3), unscaled (arguments as :func:`fractal_plain`)."""
    # One loop per form: a form branch inside the point loop costs about 40 %.
    if curl:
        for j in range(points.shape[0]):
            out[j, 0], out[j, 1], out[j, 2] = fractal_curl(
                points[j, 0],
                points[j, 1],
                points[j, 2],
                t,
                perm,
                inv_scales,
                amplitudes,
                drift,
                offsets,
            )
    else:
        for j in range(points.shape[0]):
            out[j, 0], out[j, 1], out[j, 2] = fractal_plain(
                points[j, 0],
                points[j, 1],
                points[j, 2],
                t,
                perm,
                grad,
                inv_scales,
                amplitudes,
                drift,
                offsets,
            )
