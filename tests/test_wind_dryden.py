"""Dryden and von Karman turbulence per MIL-F-8785C (issue 3): scale lengths and
intensities against hand calculation, spectra of generated series (Welch) against the
analytic forms, variance, the altitude rules and the hover rule."""

import itertools
import math

import numpy as np
import pytest
from scipy import signal

from fwavsim.wind.dryden import (
    DrydenWind,
    TurbulenceScales,
    TurbulenceSeries,
    filter_coefficients,
    low_altitude_scales,
    spectrum,
)

FT = 0.3048


def test_scales_and_intensities_by_hand():
    # h = 50 ft = 15.24 m, W20 = 10 m/s.
    # base = 0.177 + 0.000823 * 50 = 0.21815
    # L_w = h = 50 ft = 15.24 m
    # L_u = L_v = 50 / 0.21815^1.2 ft = 50 / 0.160896 ft = 310.76 ft = 94.72 m
    # sigma_w = 0.1 * 10 = 1.0 m/s; sigma_u = sigma_v = 1.0 / 0.21815^0.4 = 1.8385 m/s
    s = low_altitude_scales(50 * FT, 10.0)
    assert s.length_m[2] == pytest.approx(15.24, rel=1e-9)
    assert s.length_m[0] == s.length_m[1] == pytest.approx(94.72, rel=2e-4)
    assert s.sigma_m_s[2] == pytest.approx(1.0, rel=1e-12)
    assert s.sigma_m_s[0] == s.sigma_m_s[1] == pytest.approx(1.8385, rel=2e-4)
    # h = 500 ft: base = 0.5885, L_u = 500 / 0.5885^1.2 = 944.7 ft, sigma_u/sigma_w = 1.236
    s = low_altitude_scales(500 * FT, 5.0)
    assert s.length_m[0] / FT == pytest.approx(500 / 0.5885**1.2, rel=1e-9)
    assert s.length_m[0] / FT == pytest.approx(944.7, rel=1e-3)
    assert s.sigma_m_s[0] / s.sigma_m_s[2] == pytest.approx(1.2362, rel=1e-3)


def test_altitude_rules():
    # Below 10 ft the 10 ft values apply; above 1000 ft the altitude is refused.
    assert low_altitude_scales(1.0, 5.0) == low_altitude_scales(10 * FT, 5.0)
    assert low_altitude_scales(0.0, 5.0).length_m[2] == pytest.approx(10 * FT)
    with pytest.raises(ValueError, match="above the low-altitude range"):
        low_altitude_scales(1001 * FT, 5.0)
    with pytest.raises(ValueError, match="wind20_m_s"):
        low_altitude_scales(10.0, -1.0)
    with pytest.raises(ValueError, match="unknown turbulence model"):
        TurbulenceSeries(
            "kolmogorov", low_altitude_scales(10, 5), 5.0, 0.01, np.random.default_rng(0)
        )


NPERSEG = 2**13


def _welch_vs(model, reference, seed=1, n=400_000, dt=0.02, speed=5.0):
    """Per log-frequency bin: (sigma ratio, Welch/reference ratios, tolerances). A bin's
    tolerance is 4 standard errors of the Welch estimate, 1/sqrt(segments * frequencies
    in the bin) (overlap not counted: conservative), plus 2 % for the model."""
    scales = low_altitude_scales(1.0, 5.0)  # L_u = L_v = 23.05 m, L_w = 3.05 m
    series = TurbulenceSeries(model, scales, speed, dt, np.random.default_rng(seed)).generate(n)
    segments = n // NPERSEG
    out = []
    for i in range(3):
        f, p = signal.welch(series[:, i], fs=1 / dt, nperseg=NPERSEG)
        ref = reference(model, i, f, scales, speed)
        ratios, tolerances = [], []
        for a, b in itertools.pairwise(np.geomspace(0.02, 5.0, 12)):  # Hz
            m = (f >= a) & (f < b)
            ratios.append(p[m].mean() / ref[m].mean())
            tolerances.append(4.0 / math.sqrt(segments * m.sum()) + 0.02)
        out.append(
            (series[:, i].std() / scales.sigma_m_s[i], np.array(ratios), np.array(tolerances))
        )
    return out


def _analytic_per_hz(model, i, f, scales, speed):
    # One-sided per Hz: 2 pi Phi(omega) with Phi(omega) = Phi(Omega = omega / V) / V.
    return (
        2
        * math.pi
        * spectrum(model, i, 2 * math.pi * f / speed, scales.length_m[i], scales.sigma_m_s[i])
        / speed
    )


def _filter_per_hz(model, i, f, scales, speed):
    num, den = filter_coefficients(model, i, scales.length_m[i], scales.sigma_m_s[i], speed)
    _, h = signal.freqs(num, den, worN=2 * math.pi * f)
    return 2 * math.pi * np.abs(h) ** 2


def test_dryden_welch_spectrum_matches_mil_f_8785c():
    """Tolerances: sigma within 10 % (8000 s of data, ~1700 time constants of u); spectrum
    per log bin within its statistical tolerance (see _welch_vs; 5-13 % above 0.2 Hz)."""
    for std_ratio, ratios, tolerances in _welch_vs("dryden", _analytic_per_hz):
        assert std_ratio == pytest.approx(1.0, abs=0.10)
        assert np.all(np.abs(ratios - 1) < tolerances), (ratios, tolerances)


def test_von_karman_filter_error_and_welch_spectrum():
    """The rational filters approximate von Karman within 3.3 % (u) and 4.5 % (v, w) for
    omega T <= 10; the generated series follows its filter like the Dryden one does."""
    length, sigma, speed = 20.0, 1.0, 4.0
    for i, bound in ((0, 0.034), (1, 0.046), (2, 0.046)):
        omega = np.geomspace(1e-3, 10.0, 400) * speed / length
        num, den = filter_coefficients("von_karman", i, length, sigma, speed)
        _, h = signal.freqs(num, den, worN=omega)
        exact = spectrum("von_karman", i, omega / speed, length, sigma) / speed
        assert np.abs(np.abs(h) ** 2 / exact - 1).max() < bound
    for std_ratio, ratios, tolerances in _welch_vs("von_karman", _filter_per_hz):
        assert std_ratio == pytest.approx(1.0, abs=0.10)
        assert np.all(np.abs(ratios - 1) < tolerances), (ratios, tolerances)


def test_spectra_integrate_to_sigma_squared():
    omega = np.geomspace(1e-6, 1e5, 400_001)
    for model, i in itertools.product(("dryden", "von_karman"), range(3)):
        area = np.trapezoid(spectrum(model, i, omega, 30.0, 1.7), omega)
        assert area == pytest.approx(1.7**2, rel=0.01)


def test_hover_rule_and_determinism():
    scales = low_altitude_scales(2.0, 4.0)
    hover = TurbulenceSeries("dryden", scales, 0.0, 0.01, np.random.default_rng(5))
    assert hover.speed == 1.0  # V_eff = max(V, v_floor = 1 m/s)
    a = TurbulenceSeries("dryden", scales, 3.0, 0.01, np.random.default_rng(5)).generate(100)
    b = TurbulenceSeries("dryden", scales, 3.0, 0.01, np.random.default_rng(5)).generate(100)
    assert np.array_equal(a, b)


@pytest.mark.parametrize(
    ("mean", "airspeed", "expected"),
    [((2.0, 0.0, 0.0), None, 2.0), ((0.3, 0.0, 0.0), None, 1.0), ((0.0, 0.0, 0.0), 5.0, 5.0)],
)
def test_taylor_airspeed_rule(mean, airspeed, expected):
    """Taylor's hypothesis runs at the given airspeed (a cruising vehicle), else at the mean
    wind speed (hover), floored at v_floor: the u filter's discrete pole is e^(-V dt / L)."""
    scales = TurbulenceScales((10.0, 10.0, 3.0), (1.0, 1.0, 1.0))
    wind = DrydenWind(
        "dryden", scales, np.random.default_rng(0), mean_m_s=mean, dt_s=1e-3, airspeed_m_s=airspeed
    )
    assert wind.series.speed == expected
    pole = np.linalg.eigvals(wind.series._phi[0, :1, :1])[0]
    assert pole == pytest.approx(np.exp(-expected * 1e-3 / 10.0), rel=1e-12)
