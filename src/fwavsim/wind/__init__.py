"""Wind fields behind one protocol, :class:`WindField`: ``sample(points, t) -> velocities``."""

from fwavsim.wind.base import ConstantWind, WindField

__all__ = ["ConstantWind", "WindField"]
