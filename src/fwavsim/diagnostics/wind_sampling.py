"""Where the wind is sampled on a wing: per strip, once per wing (centre of pressure) or at
the root, CP and tip with quadratic interpolation (``sim.wind_sampling``), and how much each
shortcut changes the cycle-mean loads against per-strip sampling.

The vehicle is tethered at its hover trim in a fractal turbulence field; every sampling
scheme sees the same field (same seed) at the same wing positions, so the differences of the
per-wingbeat mean aerodynamic force and moment are the sampling error alone. Forces are
given relative to the weight ``W``, moments relative to ``W R`` (``R`` the wing length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fwavsim.config.loader import load_vehicle
from fwavsim.sim.records import CYCLE_COLUMNS
from fwavsim.sim.simulator import WIND_SAMPLING, Simulator
from fwavsim.sim.trim import run_wingbeats, trim
from fwavsim.vehicle.builder import build_vehicle
from fwavsim.wind.fractal import FractalNoiseWind

_FORCE = [CYCLE_COLUMNS.index(f"aero_force_{a}") for a in "xyz"]
_TORQUE = [CYCLE_COLUMNS.index(f"aero_torque_{a}") for a in "xyz"]
SETTLE_CYCLES = 3  # wingbeats dropped before comparing (servo and wake transients)


@dataclass
class SamplingError:
    """Largest change, over the compared wingbeats and the three axes, of the cycle-mean
    aerodynamic force (``force_rel``, / W) and moment about the CoM (``moment_rel``,
    / (W R)) against per-strip sampling; ``force_spread_rel`` is the cycle-to-cycle
    standard deviation of the per-strip force (/ W) per axis: what the turbulence does."""

    sampling: str
    force_rel: float
    moment_rel: float
    force_spread_rel: tuple[float, float, float]


def sampling_study(
    vehicle: str = "fwavsim-default",
    *,
    sigma_m_s: float = 0.5,
    largest_scale_m: float = 4.0,
    mean_m_s: tuple[float, float, float] = (2.0, 0.0, 0.0),
    wingbeats: int = 30,
    seed: int = 0,
) -> list[SamplingError]:
    """Sampling error of each scheme against ``"strips"`` (see the module docstring) for a
    fractal field of ``sigma_m_s`` [m/s], ``largest_scale_m`` [m] and mean ``mean_m_s``
    [m/s], over ``wingbeats`` wingbeats after :data:`SETTLE_CYCLES`."""
    cfg = load_vehicle(vehicle)
    command = trim(cfg, derivatives=False).command
    weight = cfg.total_mass_kg * 9.81
    moment_scale = weight * cfg.wing.length_m
    total = SETTLE_CYCLES + wingbeats
    means = {}
    for sampling in WIND_SAMPLING:
        field = FractalNoiseWind(
            np.random.default_rng(seed),
            mean_m_s=mean_m_s,
            sigma_m_s=sigma_m_s,
            largest_scale_m=largest_scale_m,
        )
        model = build_vehicle(cfg, fixed_base=True, ground=False)
        sim = Simulator(model, field, command=command, wind_sampling=sampling)
        means[sampling] = run_wingbeats(sim, total, command.frequency_hz)[SETTLE_CYCLES:]
    ref = means["strips"]
    spread = tuple(float(s) for s in ref[:, _FORCE].std(axis=0) / weight)
    return [
        SamplingError(
            sampling,
            float(np.abs(rows[:, _FORCE] - ref[:, _FORCE]).max() / weight),
            float(np.abs(rows[:, _TORQUE] - ref[:, _TORQUE]).max() / moment_scale),
            spread,
        )
        for sampling, rows in means.items()
        if sampling != "strips"
    ]
