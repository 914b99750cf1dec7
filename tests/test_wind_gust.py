"""1-cos gusts and sums of fields (issue 3): shape, peak and timing exact."""

import math

import numpy as np
import pytest

from fwavsim.wind import ConstantWind, FractalNoiseWind, Gust, GustWind, SumWind


def test_gust_shape_peak_and_timing_exact():
    gust = Gust(start_s=1.0, duration_s=0.4, amplitude_m_s=2.5, direction=(0.0, 3.0, 4.0))
    field = GustWind([gust])
    p = np.zeros((2, 3))
    assert np.array_equal(field.sample(p, 0.999), np.zeros((2, 3)))
    assert np.array_equal(field.sample(p, 1.401), np.zeros((2, 3)))
    np.testing.assert_allclose(field.sample(p, 1.2)[0], [0.0, 1.5, 2.0], atol=1e-15)  # peak
    for t in np.linspace(1.0, 1.4, 9):
        expected = 2.5 * (1 - math.cos(2 * math.pi * (t - 1.0) / 0.4)) / 2
        assert np.linalg.norm(field.sample(p, t)[1]) == pytest.approx(expected, abs=1e-12)
    # Zero slope at both ends (C1 onto still air).
    h = 1e-6
    assert np.linalg.norm(field.sample(p, 1.0 + h)[0]) < 1e-9
    assert np.linalg.norm(field.sample(p, 1.4 - h)[0]) < 1e-9


def test_gust_from_length_and_sequence():
    g = Gust.from_length(0.5, length_m=6.0, speed_m_s=3.0, amplitude_m_s=1.0)
    assert g.duration_s == pytest.approx(2.0)
    seq = GustWind([g, Gust(1.0, 1.0, -0.5)])  # overlapping gusts add
    v = seq.sample(np.zeros((1, 3)), 1.5)[0, 0]
    assert v == pytest.approx(g.velocity(1.5)[0] - 0.5 * 1.0, abs=1e-12)


def test_bad_gusts_refused():
    with pytest.raises(ValueError, match="duration_s"):
        Gust(0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="direction"):
        Gust(0.0, 1.0, 1.0, direction=(0.0, 0.0, 0.0))


def test_sum_of_fields():
    turbulence = FractalNoiseWind(np.random.default_rng(1), sigma_m_s=0.4)
    total = SumWind([ConstantWind((1.0, 0.0, 0.0)), turbulence, GustWind([Gust(0.0, 2.0, 1.0)])])
    points = np.random.default_rng(2).uniform(0, 10, (20, 3))
    expected = turbulence.sample(points, 1.0) + np.array([1.0 + 1.0, 0.0, 0.0])
    np.testing.assert_allclose(total.sample(points, 1.0), expected, atol=1e-12)
    assert not total.uniform and not total.constant
    assert SumWind([ConstantWind(), ConstantWind((0, 1, 0))]).constant
