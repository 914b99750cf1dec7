"""Wind fields behind one protocol, :class:`WindField`: ``sample(points, t) -> velocities``."""

from fwavsim.wind.base import ConstantWind, WindField, turbulence_sigma
from fwavsim.wind.fractal import FractalNoiseWind
from fwavsim.wind.gust import Gust, GustWind, SumWind

__all__ = [
    "ConstantWind",
    "FractalNoiseWind",
    "Gust",
    "GustWind",
    "SumWind",
    "WindField",
    "turbulence_sigma",
]
