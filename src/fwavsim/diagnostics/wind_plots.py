"""Pictures of an episode's wind field (``fwavsim wind plot``): a horizontal slice, the time
series at the initial position, and the measured spectrum against its reference (the
Kolmogorov -5/3 line for fractal noise, the MIL-F-8785C spectrum for Dryden, the filter
spectrum for von Karman)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt
import numpy as np
from scipy import signal

from fwavsim.config.schema import EpisodeConfig
from fwavsim.pipeline import make_wind
from fwavsim.sim.seeding import component_rng, episode_seed_sequence
from fwavsim.wind.dryden import (
    DrydenWind,
    TurbulenceSeries,
    filter_coefficients,
    spectrum,
)
from fwavsim.wind.fractal import FractalNoiseWind
from fwavsim.wind.gust import SumWind


def _turbulent_part(field):
    if isinstance(field, FractalNoiseWind | DrydenWind):
        return field
    if isinstance(field, SumWind):
        return next((f for f in field.fields if isinstance(f, FractalNoiseWind | DrydenWind)), None)
    return None


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_wind(cfg: EpisodeConfig, out_dir: str | Path, *, episode: int = 0) -> list[Path]:
    """Write ``slice.png``, ``series.png`` and ``spectrum.png`` for episode ``episode``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    root = episode_seed_sequence(cfg.seed, episode)
    field = make_wind(cfg, component_rng(root, "wind"))
    centre = np.asarray(cfg.initial.position_m, dtype=float)
    dt = cfg.sim.dt_s
    paths = []

    # Time series at the initial position (time-series fields are stepped through time).
    plot_dt = max(dt, 1e-3)
    times = np.arange(0.0, cfg.duration_s, plot_dt)
    series = np.array([field.sample(centre[None, :], t)[0] for t in times])
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, name in enumerate("xyz"):
        ax.plot(times, series[:, i], lw=0.8, label=f"v_{name}")
    ax.set(xlabel="t [s]", ylabel="wind [m/s]", title=f"wind at {centre.round(2).tolist()} m")
    ax.legend()
    paths.append(_save(fig, out_dir / "series.png"))

    # Horizontal slice at the initial altitude, t = 0 (a fresh field: time-series models
    # start again at t = 0).
    field = make_wind(cfg, component_rng(root, "wind"))
    half = 2.0
    xs = np.linspace(centre[0] - half, centre[0] + half, 41)
    ys = np.linspace(centre[1] - half, centre[1] + half, 41)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, centre[2])])
    v = field.sample(pts, 0.0)
    speed = np.linalg.norm(v, axis=1).reshape(gx.shape)
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    mesh = ax.pcolormesh(gx, gy, speed, shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="speed [m/s]")
    step = 3
    ax.quiver(
        gx[::step, ::step],
        gy[::step, ::step],
        v[:, 0].reshape(gx.shape)[::step, ::step],
        v[:, 1].reshape(gx.shape)[::step, ::step],
        color="w",
        scale_units="xy",
    )
    ax.set(
        xlabel="x [m]",
        ylabel="y [m]",
        aspect="equal",
        title=f"horizontal slice at z = {centre[2]:.2f} m, t = 0",
    )
    paths.append(_save(fig, out_dir / "slice.png"))

    # Spectrum against its reference.
    turbulent = _turbulent_part(make_wind(cfg, component_rng(root, "wind")))
    fig, ax = plt.subplots(figsize=(7, 5))
    if isinstance(turbulent, FractalNoiseWind):
        lam_min = turbulent.scales_m[-1]
        dx = lam_min / 4
        spectra = []
        for k in range(8):  # 8 parallel lines along x, averaged
            line = (
                centre
                + np.array([0.0, 3.7 * k * turbulent.scales_m[0], 0.0])
                + np.outer(np.arange(2**15) * dx, [1.0, 0.0, 0.0])
            )
            u = turbulent.sample(line, 0.0)[:, 0]
            f, p = signal.welch(u - u.mean(), fs=1 / dx, nperseg=2**13)
            spectra.append(p)
        p = np.mean(spectra, axis=0)
        edges = np.geomspace(f[1], f[-1], 60)
        centres, means = [], []
        for a, b in itertools.pairwise(edges):
            m = (f >= a) & (f < b)
            if m.any():
                centres.append(np.sqrt(a * b))
                means.append(p[m].mean())
        f, p = np.array(centres), np.array(means)
        ax.loglog(f, p, "o-", ms=3, label="measured (along x, 8 lines, log bins)")
        k0 = 0.5 / turbulent.scales_m[0]
        band = (f > k0) & (f < 0.5 / lam_min)
        if band.any():
            ref = p[band][0] * (f[band] / f[band][0]) ** (-5 / 3)
            ax.loglog(f[band], ref, "k--", label="-5/3")
        ax.set(
            xlabel="wavenumber [cycles/m]",
            ylabel="PSD [(m/s)^2 m]",
            title="fractal turbulence: 1-D spectrum",
        )
    elif isinstance(turbulent, DrydenWind):
        s = turbulent.series
        # A long series at a coarse step resolves the spectrum's corner at V / (2 pi L).
        plot_step = min(0.05, s.scales.length_m[2] / s.speed / 20)
        long = TurbulenceSeries(
            s.model, s.scales, s.speed, plot_step, component_rng(root, "wind plot")
        )
        y = long.generate(2**17)
        f, p = signal.welch(y[:, 0], fs=1.0 / plot_step, nperseg=2**12)
        length, sigma = s.scales.length_m[0], s.scales.sigma_m_s[0]
        ax.loglog(f[1:], p[1:], label="measured u")
        if s.model == "dryden":
            ref = (
                2
                * math.pi
                * spectrum("dryden", 0, 2 * math.pi * f[1:] / s.speed, length, sigma)
                / s.speed
            )
            label = "MIL-F-8785C Dryden"
        else:
            num, den = filter_coefficients("von_karman", 0, length, sigma, s.speed)
            _, h = signal.freqs(num, den, worN=2 * math.pi * f[1:])
            ref, label = 2 * math.pi * np.abs(h) ** 2, "von Karman filter"
        ax.loglog(f[1:], ref, "k--", label=label)
        ax.set(
            xlabel="frequency [Hz]",
            ylabel="PSD [(m/s)^2/Hz]",
            title=f"{s.model}: longitudinal spectrum at V = {s.speed:.2f} m/s",
        )
    else:
        ax.text(0.5, 0.5, "no turbulence in this wind field", ha="center", va="center")
        ax.set_axis_off()
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    paths.append(_save(fig, out_dir / "spectrum.png"))
    return paths
