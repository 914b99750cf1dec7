"""Fractal gradient-noise turbulence: noise properties, intensity, spectrum, continuity,
divergence, determinism and frozen advection (issue 3; tolerances stated per test)."""

import itertools

import numpy as np
import pytest
from scipy import signal

from fwavsim.wind.fractal import FractalNoiseWind
from fwavsim.wind.noise import noise_and_gradient, permutation_tables


def test_noise_is_zero_on_lattice_bounded_and_has_exact_gradient():
    rng = np.random.default_rng(0)
    perm = permutation_tables(rng)[0]
    for p in rng.integers(-300, 300, (50, 3)).astype(float):
        assert noise_and_gradient(perm, *p)[0] == 0.0
    points = rng.uniform(-100, 100, (20000, 3))
    values = np.array([noise_and_gradient(perm, *p)[0] for p in points])
    assert np.abs(values).max() <= 1.0
    assert 0.2 < values.std() < 0.35  # about 0.27 (reference sheet), never assumed
    h = 1e-6
    for p in points[:20]:
        _, *grad = noise_and_gradient(perm, *p)
        fd = [
            (noise_and_gradient(perm, *(p + h * e))[0] - noise_and_gradient(perm, *(p - h * e))[0])
            / (2 * h)
            for e in np.eye(3)
        ]
        np.testing.assert_allclose(grad, fd, atol=1e-7)


@pytest.mark.parametrize("divergence_free", [False, True])
@pytest.mark.parametrize("sigma", [0.3, 1.2])
def test_requested_intensity_within_5_percent(sigma, divergence_free):
    field = FractalNoiseWind(
        np.random.default_rng(11),
        sigma_m_s=sigma,
        largest_scale_m=5.0,
        octaves=6,
        divergence_free=divergence_free,
    )
    # Independent of the calibration points: other points, other region, later time.
    points = np.random.default_rng(99).uniform(-400.0, -100.0, (40000, 3))
    v = field.sample(points, 3.7)
    std = np.sqrt(np.mean(v.var(axis=0)))
    assert std == pytest.approx(sigma, rel=0.05)


def _line_slope(hurst, divergence_free=False, octaves=10, lines=3, n=2**16):
    lam0 = 16.0
    field = FractalNoiseWind(
        np.random.default_rng(3),
        sigma_m_s=1.0,
        largest_scale_m=lam0,
        octaves=octaves,
        hurst=hurst,
        divergence_free=divergence_free,
    )
    dx = lam0 / 2 ** (octaves - 1) / 4
    spectra = []
    for k in range(lines):
        start = np.random.default_rng(100 + k).uniform(0.0, 3000.0, 3)
        u = field.sample(start + np.outer(np.arange(n) * dx, [1.0, 0.0, 0.0]), 0.0)[:, 0]
        freq, power = signal.welch(u, fs=1.0 / dx, nperseg=2**14)
        spectra.append(power)
    power = np.mean(spectra, axis=0)
    # Inside the octave band: one octave's 1-D spectrum is flat up to k lambda ~ 0.3 and
    # falls steeply past ~0.5, so the band is [0.5/lambda_0, 0.5/lambda_0 * 2^(K-4)].
    edges = np.geomspace(0.5 / lam0, 0.5 / lam0 * 2 ** (octaves - 4), 25)
    k_bin, p_bin = [], []
    for a, b in itertools.pairwise(edges):
        m = (freq >= a) & (freq < b)
        if m.any():
            k_bin.append(np.sqrt(a * b))
            p_bin.append(power[m].mean())
    return np.polyfit(np.log(k_bin), np.log(p_bin), 1)[0]


@pytest.mark.parametrize("hurst,divergence_free", [(1 / 3, False), (0.6, False), (1 / 3, True)])
def test_in_band_spectrum_slope(hurst, divergence_free):
    """fBm with gain l^-H: 1-D spectrum slope -(2H + 1) within +-0.15 (-5/3 for H = 1/3)."""
    assert _line_slope(hurst, divergence_free) == pytest.approx(-(2 * hurst + 1), abs=0.15)


def test_continuous_across_lattice_cells():
    """C1 field: along a line crossing many lattice cells of every octave, the change per
    step h stays below (max |dv/dx|) * h, and halving h halves the largest change."""
    field = FractalNoiseWind(
        np.random.default_rng(5), sigma_m_s=1.0, largest_scale_m=2.0, octaves=5
    )
    for h in (1e-4, 5e-5):
        x = np.arange(0.0, 20.0, h)  # crosses ~160 cells of the finest octave
        v = field.sample(np.column_stack([x, np.full_like(x, 0.37), np.full_like(x, 1.91)]), 0.0)
        jumps = np.abs(np.diff(v, axis=0)).max()
        slope = np.abs(np.diff(v, axis=0) / h).max()
        assert jumps <= slope * h * (1 + 1e-9)
        if h == 1e-4:
            first = jumps
    assert jumps == pytest.approx(first / 2, rel=0.05)


def test_divergence_free_variant_has_no_divergence():
    field = FractalNoiseWind(
        np.random.default_rng(7),
        sigma_m_s=1.0,
        largest_scale_m=3.0,
        octaves=5,
        divergence_free=True,
    )
    plain = FractalNoiseWind(
        np.random.default_rng(7), sigma_m_s=1.0, largest_scale_m=3.0, octaves=5
    )
    points = np.random.default_rng(8).uniform(0.0, 50.0, (500, 3))
    h = 1e-5

    def jacobian(f):
        cols = []
        for e in np.eye(3):
            cols.append((f.sample(points + h * e, 0.0) - f.sample(points - h * e, 0.0)) / (2 * h))
        return np.stack(cols, axis=2)  # [point, component, direction]

    jac = jacobian(field)
    divergence = np.trace(jac, axis1=1, axis2=2)
    scale = np.sqrt(np.mean(jac**2))
    assert np.abs(divergence).max() < 1e-5 * scale
    plain_div = np.trace(jacobian(plain), axis1=1, axis2=2)
    assert np.sqrt(np.mean(plain_div**2)) > 0.1 * scale  # the plain field is not solenoidal


def test_same_seed_same_field_other_seed_other_field():
    points = np.random.default_rng(1).uniform(0.0, 30.0, (100, 3))
    a = FractalNoiseWind(np.random.default_rng(42)).sample(points, 1.0)
    b = FractalNoiseWind(np.random.default_rng(42)).sample(points, 1.0)
    c = FractalNoiseWind(np.random.default_rng(43)).sample(points, 1.0)
    assert np.array_equal(a, b) and not np.allclose(a, c)


def test_frozen_pattern_advects_with_the_mean_wind():
    mean = np.array([3.0, -1.0, 0.2])
    field = FractalNoiseWind(np.random.default_rng(2), mean_m_s=mean, sigma_m_s=0.5)
    points = np.random.default_rng(3).uniform(0.0, 20.0, (50, 3))
    t = 2.5
    np.testing.assert_allclose(
        field.sample(points + mean * t, t), field.sample(points, 0.0), atol=1e-9
    )
    # Sampled anywhere at any time without stepping: the order of calls does not matter.
    later = field.sample(points, 7.0)
    field.sample(points, 1.0)
    np.testing.assert_array_equal(field.sample(points, 7.0), later)


def test_bad_parameters_refused():
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="octaves"):
        FractalNoiseWind(rng, octaves=0)
    with pytest.raises(ValueError, match="largest_scale_m > 0"):
        FractalNoiseWind(rng, largest_scale_m=-1.0)
