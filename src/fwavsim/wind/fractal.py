"""The fractal gradient-noise wind field (see :mod:`fwavsim.wind.noise` for the model)."""

from __future__ import annotations

import numpy as np

from fwavsim.wind.noise import corner_gradients, fractal_noise, permutation_tables

CALIBRATION_POINTS = 16384  # random points at which the field's own std is measured


class FractalNoiseWind:
    """Mean wind plus fBm gradient-noise turbulence of standard deviation ``sigma_m_s``.

    Parameters (SI units)
    ---------------------
    mean_m_s : mean wind vector [m/s].
    sigma_m_s : requested standard deviation of each turbulent component [m/s], reached
        by measuring the unscaled field at ``CALIBRATION_POINTS`` random points.
    largest_scale_m : lambda_0, the spatial scale of the first octave [m].
    octaves : K >= 1; lacunarity (> 1) and hurst (H > 0) give
        ``lambda_i = lambda_0 / lacunarity^i`` and ``A_i = lacunarity^(-H i)``.
    drift_m_s : velocity of the frozen pattern, one vector for all octaves or (K, 3);
        ``None`` = the mean wind (Taylor's frozen turbulence).
    divergence_free : velocity as the curl of a noise vector potential.
    rng : the field's own random generator (permutations, octave offsets, calibration).
    """

    uniform = False

    def __init__(
        self,
        rng: np.random.Generator,
        *,
        mean_m_s=(0.0, 0.0, 0.0),
        sigma_m_s: float = 0.5,
        largest_scale_m: float = 4.0,
        octaves: int = 6,
        lacunarity: float = 2.0,
        hurst: float = 1.0 / 3.0,
        drift_m_s=None,
        divergence_free: bool = False,
    ):
        if octaves < 1:
            raise ValueError(f"octaves must be >= 1, got {octaves}")
        if largest_scale_m <= 0.0 or lacunarity <= 1.0 or hurst <= 0.0 or sigma_m_s < 0.0:
            raise ValueError(
                "need largest_scale_m > 0, lacunarity > 1, hurst > 0 and sigma_m_s >= 0"
            )
        self.mean = np.asarray(mean_m_s, dtype=float).reshape(3)
        self.sigma = float(sigma_m_s)
        i = np.arange(octaves, dtype=float)
        self.scales_m = largest_scale_m / lacunarity**i
        self.amplitudes = lacunarity ** (-hurst * i)
        drift = self.mean if drift_m_s is None else np.asarray(drift_m_s, dtype=float)
        self.drift = np.ascontiguousarray(np.broadcast_to(drift, (octaves, 3)), dtype=float)
        self.divergence_free = bool(divergence_free)
        self._inv_scales = 1.0 / self.scales_m
        self._perm = permutation_tables(rng)
        self._grad = corner_gradients(self._perm)
        self._offsets = rng.uniform(0.0, 256.0, (octaves, 3))
        # Calibration on the field itself, over many largest-scale cells.
        points = rng.uniform(0.0, 32.0 * largest_scale_m, (CALIBRATION_POINTS, 3))
        raw = self._turbulence(points, 0.0)
        self.raw_std = float(np.sqrt(np.mean(raw.var(axis=0))))
        self.gain = self.sigma / self.raw_std if self.raw_std > 0.0 else 0.0

    @property
    def turbulence_sigma_m_s(self) -> float:
        """Standard deviation of each turbulent component [m/s] (as calibrated)."""
        return self.sigma

    def kernel_arrays(self) -> tuple:
        """The arrays the compiled step loop samples this field with
        (:func:`fwavsim.sim.kernels.advance`): permutations, corner gradients, 1/scales,
        amplitudes, drift, offsets and (gain, mean x, y, z, curl)."""
        return (
            self._perm,
            self._grad,
            self._inv_scales,
            self.amplitudes,
            self.drift,
            self._offsets,
            np.array([self.gain, *self.mean, float(self.divergence_free)]),
        )

    def _turbulence(self, points: np.ndarray, t: float) -> np.ndarray:
        out = np.empty((len(points), 3))
        fractal_noise(
            np.ascontiguousarray(points, dtype=float),
            float(t),
            self._perm,
            self._grad,
            self._inv_scales,
            self.amplitudes,
            self.drift,
            self._offsets,
            self.divergence_free,
            out,
        )
        return out

    def sample(self, points: np.ndarray, t: float) -> np.ndarray:
        """Wind [m/s] at ``points`` (N, 3) [m] and time ``t`` [s]."""
        return self.mean + self.gain * self._turbulence(points, t)
