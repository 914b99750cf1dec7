"""Wind sampling on the wings: the accuracy of the shortcuts and the ``auto`` rule."""

import numpy as np
import pytest

from fwavsim.diagnostics.wind_sampling import sampling_study
from fwavsim.pipeline import build_episode
from fwavsim.sim.simulator import auto_wind_sampling
from fwavsim.wind import ConstantWind
from fwavsim.wind.fractal import FractalNoiseWind

from .conftest import short_episode

ALLOWANCE = 0.005  # the turbulence issue: a sampling shortcut may change cycle-mean loads
# by less than 0.5 % (forces / weight, moments / (weight x wing length)) at default settings


def test_span_quadratic_is_within_the_allowance_at_default_settings():
    """Default fractal field (sigma 0.5 m/s, lambda_0 4 m, 6 octaves), 2 m/s mean wind,
    tethered default vehicle at trim, 30 wingbeats: the quadratic scheme, which ``auto``
    uses there, stays inside the allowance; one sample per wing does not (documented)."""
    results = {r.sampling: r for r in sampling_study()}
    quad, cp = results["span_quadratic"], results["centre_of_pressure"]
    assert quad.force_rel < ALLOWANCE and quad.moment_rel < ALLOWANCE
    assert cp.force_rel > 3 * quad.force_rel  # the study resolves the difference
    assert min(quad.force_spread_rel) > 10 * quad.force_rel  # turbulence >> sampling error


def test_small_scale_turbulence_needs_strips():
    """With lambda_0 = 1 m the smallest scale (3 cm) is below the wing length: the
    quadratic scheme is then outside the allowance (about 1 %), and ``auto`` samples every strip."""
    results = {r.sampling: r for r in sampling_study(largest_scale_m=1.0, wingbeats=10)}
    assert results["span_quadratic"].force_rel > ALLOWANCE
    field = FractalNoiseWind(np.random.default_rng(0), largest_scale_m=1.0)
    assert auto_wind_sampling(field, 0.08) == "strips"


@pytest.mark.parametrize(
    ("wind", "sampling", "expected"),
    [
        ({"type": "fractal", "sigma_m_s": 0.5}, "auto", "span_quadratic"),
        ({"type": "fractal", "sigma_m_s": 0.5, "largest_scale_m": 1.0}, "auto", "strips"),
        ({"type": "constant", "velocity_m_s": [1, 0, 0]}, "auto", "strips"),
        ({"type": "fractal", "sigma_m_s": 0.5}, "strips", "strips"),
        ({"type": "fractal", "sigma_m_s": 0.5}, "centre_of_pressure", "centre_of_pressure"),
    ],
)
def test_episode_uses_the_configured_sampling(wind, sampling, expected):
    cfg = short_episode(wind=wind, sim={"wind_sampling": sampling})
    assert build_episode(cfg).sim.wind_sampling == expected


def test_auto_rule_threshold():
    field = FractalNoiseWind(np.random.default_rng(0), largest_scale_m=4.0, octaves=6)
    assert field.scales_m.min() == 0.125
    assert auto_wind_sampling(field, 0.125 / 1.5) == "span_quadratic"
    assert auto_wind_sampling(field, 0.125 / 1.4) == "strips"
    assert auto_wind_sampling(ConstantWind((1.0, 0.0, 0.0)), 0.08) == "strips"
